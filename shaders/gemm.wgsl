// out[r, o] = (acc / ψ_r)^[normalize] + bias[o], acc = Σ_{t ascending} relu?(A[r, t]) · B[t, o]
// then optionally out_old + (...) (accumulate) and + residual[r, o].
// Barrier-free register tiling for software adapters (lavapipe runs invocations as SIMD
// lanes and pays heavily for barriers): each invocation owns TM rows × TNV·4 columns.
// The column tile comes from the workgroup id, so B and bias loads are uniform across
// lanes; lanes differ only in their A rows. B is read as texels (vec4 i of the padded B at
// texel (i % 1024, i / 1024)): lavapipe (Mesa 22.3) loads a storage buffer lane by lane
// even at a uniform offset, and B's loads, one per TM FMAs, bound the kernel on hosts
// where that loop is slow (see gemm.rs).
// No split-K: each output is one sequential sum over ascending t, like the reference.

const TM: u32 = {{TM}}u;
const TNV: u32 = {{TNV}}u;

struct Params {
    m: u32,          // rows in this dispatch
    k: u32,          // reduction length
    n: u32,          // output columns
    nv4: u32,        // B / bias row length in vec4 (n padded to 4·TNV by the host)
    a_stride: u32,
    a_offset: u32,
    a_row0: u32,
    out_stride: u32,
    out_offset: u32,
    out_row0: u32,   // also the residual's row origin
    res_stride: u32,
    res_offset: u32,
    flags: u32,      // 1 relu on A, 2 accumulate, 4 residual, 8 divide by psi
    col_tiles: u32,
    relu_floor: f32, // 0 with relu, else the lowest f32 so max() is the identity
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
//!if A_VEC4
// A as vec4 rows (4-aligned rows): one 16-byte load per row and 4 reduction steps.
@group(0) @binding(1) var<storage, read> a: array<vec4<f32>>;
fn load_a4(i: u32) -> vec4<f32> { return a[i >> 2u]; }
fn load_a1(i: u32) -> f32 { return a[i >> 2u][i & 3u]; }
//!elif A_TEXELS
// A as texels of a TexelRows (vec4 i >> 2 at texel (v % 1024, v / 1024)), for the conv
// layers' columns, which the fill writes as texels: on lavapipe a texel fetch is one
// vector gather where a storage-buffer load loops over the SIMD lanes, and the A loads,
// one per row and 4 reduction steps, took half of conv1's GEMM time.
@group(0) @binding(1) var a_tex: texture_storage_2d<rgba32float, read>;
fn load_a4(i: u32) -> vec4<f32> {
    let v = i >> 2u;
    return textureLoad(a_tex, vec2<u32>(v & 1023u, v >> 10u));
}
fn load_a1(i: u32) -> f32 { return load_a4(i)[i & 3u]; }
//!else
// Scalar A loads (any stride).
@group(0) @binding(1) var<storage, read> a: array<f32>;
fn load_a4(i: u32) -> vec4<f32> { return vec4<f32>(a[i], a[i + 1u], a[i + 2u], a[i + 3u]); }
fn load_a1(i: u32) -> f32 { return a[i]; }
//!endif
@group(0) @binding(2) var b_tex: texture_storage_2d<rgba32float, read>;
fn load_b(i: u32) -> vec4<f32> { return textureLoad(b_tex, vec2<u32>(i & 1023u, i >> 10u)); }
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;
//!if OUT_TEXELS
// The output as texels of a TexelRows (vec4 v of row r at texel (out_row0 + r)·n/4 + v,
// n % 4 == 0), without the epilogue's options: for the transform path's G, which its
// gather reads as texels. On lavapipe the storage epilogue's scalar stores loop over the
// lanes, and G is as large as the columns.
@group(0) @binding(4) var out_tex: texture_storage_2d<rgba32float, write>;
//!else
// Storage output with the epilogue's options.
@group(0) @binding(4) var<storage, read_write> out: array<f32>;
@group(0) @binding(5) var<storage, read> residual: array<f32>;
@group(0) @binding(6) var<storage, read> psi: array<f32>;
//!endif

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
    let row_base = rb * 64u * TM + lane;
    // Whole workgroups only (the subgroup variants exchange B across lanes): rows past
    // m are clamped below and never stored.
    if (rb * 64u * TM >= P.m) { return; }

    // The accumulation, acc[r·TNV + v] = Σ_{t ascending} max(A[row r, t], lo)·B[t, col v],
    // every tile index unrolled into named registers by gemm.rs (lavapipe keeps named
    // vectors in registers but spills indexed arrays).
{{ACC}}

//!if OUT_TEXELS
    for (var r = 0u; r < TM; r++) {
        let row = row_base + r * 64u;
        if (row >= P.m) { continue; }
        for (var v = 0u; v < TNV; v++) {
            if ((bcol + v) * 4u >= P.n) { continue; }
            let t = (P.out_row0 + row) * (P.n / 4u) + bcol + v;
            textureStore(out_tex, vec2<u32>(t & 1023u, t >> 10u), acc[r * TNV + v] + bias[bcol + v]);
        }
    }
//!else
    for (var r = 0u; r < TM; r++) {
        let row = row_base + r * 64u;
        if (row >= P.m) { continue; }
        let grow = P.out_row0 + row;
        var p = 1.0;
        var divide = false;
        if ((P.flags & 8u) != 0u) { p = psi[row]; divide = p != 0.0; }
        for (var v = 0u; v < TNV; v++) {
            let bsv = bias[bcol + v];
            for (var e = 0u; e < 4u; e++) {
                let col = (bcol + v) * 4u + e;
                if (col >= P.n) { continue; }
                var val = acc[r * TNV + v][e];
                if (divide) { val = val / p; }
                val = val + bsv[e];
                let idx = grow * P.out_stride + P.out_offset + col;
                if ((P.flags & 2u) != 0u) { val = out[idx] + val; }
                if ((P.flags & 4u) != 0u) { val = val + residual[grow * P.res_stride + P.res_offset + col]; }
                out[idx] = val;
            }
        }
    }
//!endif
}
