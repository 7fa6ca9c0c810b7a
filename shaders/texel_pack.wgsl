// Copies vec4 rows src[first .. first + count] to texels (i % 1024, i / 1024) of a storage
// texture, inside a compute pass (where copy_buffer_to_texture cannot be recorded), for
// kernels that read them with textureLoad: on lavapipe a texel fetch is one vector
// gather, a storage-buffer load a loop over the SIMD lanes (lf-gpu's TexelRows).
//!include index

struct Params {
    first: u32,
    count: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> src: array<vec4<f32>>;
@group(0) @binding(2) var dst: texture_storage_2d<rgba32float, write>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = flat_index(gid, nwg);
    if (k >= P.count) { return; }
    let i = P.first + k;
    textureStore(dst, vec2<u32>(i & 1023u, i >> 10u), src[i]);
}
