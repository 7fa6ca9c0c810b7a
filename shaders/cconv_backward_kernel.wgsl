// CConv backward: grad_kernel[t,o] = Σ_i Col_i[t]·G'_i[o] (the GEMM Colᵀ·G'), one
// dispatch per chunk of output points whose columns cconv_columns.wgsl just filled.
// Barrier-free register tiling (as gemm.wgsl): each invocation owns TM kernel rows
// t = block + lane + 64·r and TNV·4 output channels o. The channel tile comes from the
// workgroup id, so G' loads are uniform across lanes (one load, broadcast) and the 64
// lanes read 64 consecutive column entries per row i. Each entry continues its running
// sum from the previous chunk, so every grad_kernel[t,o] is one sequential chain
// acc = acc + Col_i[t]·G'_i[o] in ascending i, whatever the chunking and the tile: no
// atomics, no split-K, no partial buffers, same order as cconv_grad_kernel_cpu.

const TM: u32 = 4u;
const TNV: u32 = 2u;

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
@group(0) @binding(1) var<storage, read> columns: array<f32>;
//G_BEGIN scalar G' loads (any C_out), clamped to the last channel; the vec4 variant replaces this
@group(0) @binding(2) var<storage, read> g_scaled: array<f32>;
fn load_g(i: u32, v: u32) -> vec4<f32> {
    let b = i * P.cout;
    let o = v * 4u;
    let l = P.cout - 1u;
    return vec4<f32>(g_scaled[b + min(o, l)], g_scaled[b + min(o + 1u, l)],
                     g_scaled[b + min(o + 2u, l)], g_scaled[b + min(o + 3u, l)]);
}
//G_END
@group(0) @binding(3) var<storage, read_write> grad_kernel: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lane: u32) {
    let wg = wid.x + wid.y * nwg.x;
    let ct = wg % P.col_tiles;
    let rb = wg / P.col_tiles;
    if (rb * 64u * TM >= P.col_len) { return; }
    let t_base = rb * 64u * TM + lane;
    let vb = ct * TNV;
    var tt: array<u32, TM>; // the kernel row t of each tile row

    //ACC_BEGIN reference loop form; the host replaces it with the same sums unrolled
    var tc: array<u32, TM>;
    for (var r = 0u; r < TM; r++) {
        tt[r] = t_base + r * 64u;
        tc[r] = min(tt[r], P.col_len - 1u);
    }
    var acc: array<vec4<f32>, TM * TNV>;
    for (var r = 0u; r < TM; r++) {
        for (var v = 0u; v < TNV; v++) {
            var a = vec4<f32>(0.0);
            if (P.first == 0u) {
                for (var e = 0u; e < 4u; e++) {
                    a[e] = grad_kernel[tc[r] * P.cout + min((vb + v) * 4u + e, P.cout - 1u)];
                }
            }
            acc[r * TNV + v] = a;
        }
    }
    for (var i = 0u; i < P.rows; i++) {
        let cb = i * P.col_len;
        var gv: array<vec4<f32>, TNV>;
        for (var v = 0u; v < TNV; v++) { gv[v] = load_g(P.row0 + i, vb + v); }
        for (var r = 0u; r < TM; r++) {
            let c = columns[cb + tc[r]];
            for (var v = 0u; v < TNV; v++) { acc[r * TNV + v] = acc[r * TNV + v] + c * gv[v]; }
        }
    }
    //ACC_END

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
