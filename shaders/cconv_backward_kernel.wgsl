// CConv backward: grad_kernel[t,o] = Σ_i Col_i[t]·G'_i[o] (the GEMM Colᵀ·G'), one
// dispatch per chunk of output points whose columns cconv_columns.wgsl just filled.
// Barrier-free register tiling (as gemm.wgsl): each invocation owns TM kernel rows
// t = block + lane + 64·r and TNV·4 output channels o. The channel tile comes from the
// workgroup id, so G' loads are uniform across lanes (one load, broadcast) and the 64
// lanes read 64 consecutive column entries per row i. Each entry continues its running
// sum from the previous chunk, so every grad_kernel[t,o] is one sequential chain
// acc = acc + Col_i[t]·G'_i[o] in ascending i, whatever the chunking and the tile: no
// atomics, no split-K, no partial buffers, same order as cconv_grad_kernel_cpu.

const TM: u32 = {{TM}}u;
const TNV: u32 = {{TNV}}u;

struct Params {
    row0: u32,      // first output point of this chunk
    rows: u32,
    col_len: u32,   // L
    cout: u32,
    first: u32,     // 1: start from 0 (first chunk)
    col_tiles: u32, // ceil(cout / (4·TNV))
    gv4: u32,       // cout / 4 (vec4 loads of G'; cout % 4 == 0)
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
//!if COL_TEXELS
// The columns as texels of a TexelRows (floats 4i..4i + 4 in texel i), one fetch per 4
// consecutive kernel rows: on lavapipe a storage-buffer load loops over the SIMD lanes,
// and the column loads, one per tile row and point, bound this kernel as the A loads did
// the forward GEMM.
@group(0) @binding(1) var col_tex: texture_storage_2d<rgba32float, read>;
//!else
@group(0) @binding(1) var<storage, read> columns: array<f32>;
//!endif
//!if G_VEC4
// G' read as vec4 rows (C_out % 4 == 0), as texels of the caller's TexelRows copy: one
// lane-uniform fetch per 4 channels. As storage-buffer loads these bound the kernel on
// lavapipe, as B's did the forward GEMM's (gemm.rs).
@group(0) @binding(2) var g_tex: texture_storage_2d<rgba32float, read>;
fn load_g(i: u32, v: u32) -> vec4<f32> {
    let t = i * P.gv4 + min(v, P.gv4 - 1u);
    return textureLoad(g_tex, vec2<u32>(t & 1023u, t >> 10u));
}
//!else
// Scalar G' loads (any C_out), clamped to the last channel.
@group(0) @binding(2) var<storage, read> g_scaled: array<f32>;
fn load_g(i: u32, v: u32) -> vec4<f32> {
    let b = i * P.cout;
    let o = v * 4u;
    let l = P.cout - 1u;
    return vec4<f32>(g_scaled[b + min(o, l)], g_scaled[b + min(o + 1u, l)],
                     g_scaled[b + min(o + 2u, l)], g_scaled[b + min(o + 3u, l)]);
}
//!endif
@group(0) @binding(3) var<storage, read_write> grad_kernel: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lane: u32,
//!if SUBGROUP
        @builtin(subgroup_invocation_id) sgl: u32,
//!endif
) {
    let wg = wid.x + wid.y * nwg.x;
    let ct = wg % P.col_tiles;
    let rb = wg / P.col_tiles;
    if (rb * 64u * TM >= P.col_len) { return; }
    let t_base = rb * 64u * TM + lane;
    let vb = ct * TNV;
    var tt: array<u32, TM>; // the kernel row t of each tile row

    // The accumulation, acc[r·TNV + v] = grad_kernel[tt[r], vb + v] (unless first) +
    // Σ_{i ascending} Col_i[tt[r]]·G'_i[vb + v], every tile index unrolled into named
    // registers by grad_kernel.rs (lavapipe spills indexed arrays).
{{ACC}}

    for (var r = 0u; r < TM; r++) {
        let t = tt[r];
        if (t >= P.col_len) { continue; }
        for (var v = 0u; v < TNV; v++) {
            for (var e = 0u; e < 4u; e++) {
                let o = (vb + v) * 4u + e;
                if (o < P.cout) { grad_kernel[t * P.cout + o] = acc[r * TNV + v][e]; }
            }
        }
    }
}
