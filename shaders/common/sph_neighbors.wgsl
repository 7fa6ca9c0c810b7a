// The geometry every neighbour-sum stage reads (`//!include sph_neighbors`): fluid
// positions, static Akinci boundary particles with volumes V_b, and the CSR lists of the
// fluid particles (lf-grid NeighborSearch): fluid -> fluid (self excluded) and
// fluid -> boundary. Rows are summed in list order, so a CPU twin fed the same lists
// adds the same terms in the same order.

// Positions as texels of a TexelRows (read-only storage textures) where the device has
// them: the same values, so the same sums. On lavapipe a storage-buffer load loops over
// the SIMD lanes, an image load gathers.
//!if TEXELS
@group(0) @binding(1) var x_tex: texture_storage_2d<rgba32float, read>;
@group(0) @binding(2) var xb_tex: texture_storage_2d<rgba32float, read>;
fn xj(j: u32) -> vec3<f32> { return textureLoad(x_tex, vec2<u32>(j & 1023u, j >> 10u)).xyz; }
fn xbj(b: u32) -> vec3<f32> { return textureLoad(xb_tex, vec2<u32>(b & 1023u, b >> 10u)).xyz; }
//!else
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> xb: array<vec4<f32>>;
fn xj(j: u32) -> vec3<f32> { return x[j].xyz; }
fn xbj(b: u32) -> vec3<f32> { return xb[b].xyz; }
//!endif
@group(0) @binding(3) var<storage, read> vb: array<f32>;
@group(0) @binding(4) var<storage, read> ff_splits: array<u32>;
@group(0) @binding(5) var<storage, read> ff_index: array<u32>;
@group(0) @binding(6) var<storage, read> fb_splits: array<u32>;
@group(0) @binding(7) var<storage, read> fb_index: array<u32>;

// #fluid + #boundary neighbours (Neighborhoods::count).
fn neighbor_count(i: u32) -> u32 {
    return (ff_splits[i + 1u] - ff_splits[i]) + (fb_splits[i + 1u] - fb_splits[i]);
}
