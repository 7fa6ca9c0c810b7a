// The GEMM of gemm.wgsl for real GPUs: the same sums (ascending t, no split-K) and the
// same epilogue, with 64×64 output blocks per workgroup staged through workgroup memory
// in K-steps of 16, so A and B are read once per block with coalesced loads. Each of the
// 256 invocations owns a 4×4 micro-tile. (Software adapters pay for the barriers; they
// take gemm.wgsl.)

struct Params {
    m: u32,
    k: u32,
    n: u32,
    nv4: u32,        // B row length / 4 (B padded to whole 64-column blocks)
    a_stride: u32,
    a_offset: u32,
    a_row0: u32,
    out_stride: u32,
    out_offset: u32,
    out_row0: u32,
    res_stride: u32,
    res_offset: u32,
    flags: u32,      // 1 relu on A, 2 accumulate, 4 residual, 8 divide by psi
    col_tiles: u32,
    relu_floor: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;
@group(0) @binding(5) var<storage, read> residual: array<f32>;
@group(0) @binding(6) var<storage, read> psi: array<f32>;

const BM: u32 = 64u;
const BN: u32 = 64u;
const BK: u32 = 16u;
var<workgroup> As: array<f32, 1024>;   // [BK][BM]
var<workgroup> Bs: array<f32, 1024>;   // [BK][BN]

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) tid: u32) {
    let wg = wid.x + wid.y * nwg.x;
    let ct = wg % P.col_tiles;
    let row0 = (wg / P.col_tiles) * BM;
    let col0 = ct * BN;
    let ldb = P.nv4 * 4u;
    let tx = tid % 16u;
    let ty = tid / 16u;
    var acc: array<array<f32, 4>, 4>;
    for (var k0 = 0u; k0 < P.k; k0 += BK) {
        for (var l = 0u; l < 4u; l++) {
            let e = l * 256u + tid;
            // A: 16 consecutive k of one row per 16 invocations (coalesced along k).
            let m = e / BK;
            let kk = e % BK;
            var av = 0.0;
            if (row0 + m < P.m && k0 + kk < P.k) {
                av = max(a[(P.a_row0 + row0 + m) * P.a_stride + P.a_offset + k0 + kk], P.relu_floor);
            }
            As[kk * BM + m] = av;
            // B: 64 consecutive columns of one k row.
            let bk = e / BN;
            let bn = e % BN;
            var bv = 0.0;
            if (k0 + bk < P.k) { bv = b[(k0 + bk) * ldb + col0 + bn]; }
            Bs[bk * BN + bn] = bv;
        }
        workgroupBarrier();
        let kend = min(BK, P.k - k0);
        for (var kk = 0u; kk < kend; kk++) {
            var av: array<f32, 4>;
            var bv: array<f32, 4>;
            for (var i = 0u; i < 4u; i++) { av[i] = As[kk * BM + ty * 4u + i]; }
            for (var j = 0u; j < 4u; j++) { bv[j] = Bs[kk * BN + tx * 4u + j]; }
            for (var i = 0u; i < 4u; i++) {
                for (var j = 0u; j < 4u; j++) { acc[i][j] = acc[i][j] + av[i] * bv[j]; }
            }
        }
        workgroupBarrier();
    }
    for (var i = 0u; i < 4u; i++) {
        let row = row0 + ty * 4u + i;
        if (row >= P.m) { continue; }
        let grow = P.out_row0 + row;
        var p = 1.0;
        var divide = false;
        if ((P.flags & 8u) != 0u) { p = psi[row]; divide = p != 0.0; }
        for (var j = 0u; j < 4u; j++) {
            let col = col0 + tx * 4u + j;
            if (col >= P.n) { continue; }
            var val = acc[i][j];
            if (divide) { val = val / p; }
            val = val + bias[col];
            let idx = grow * P.out_stride + P.out_offset + col;
            if ((P.flags & 2u) != 0u) { val = out[idx] + val; }
            if ((P.flags & 4u) != 0u) { val = val + residual[grow * P.res_stride + P.res_offset + col]; }
            out[idx] = val;
        }
    }
}
