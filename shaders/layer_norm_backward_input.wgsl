// LayerNorm backward to its input, one invocation per row, from the forward's (μ, rstd):
//   x̂ = (x − μ)·rstd, ĝ = gy·scale,  gx = rstd·(ĝ − mean(ĝ) − x̂·mean(ĝ·x̂)),
// written or added (flag 1) into gx; the means are ascending sums divided by n.
// CPU twin: layer_norm_grad_input_cpu.
//!include index

struct Params {
    rows: u32,
    cols: u32,
    x_stride: u32,
    x_offset: u32,
    g_stride: u32,
    g_offset: u32,
    gx_stride: u32,
    gx_offset: u32,
    flags: u32, // 1 accumulate
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> stats: array<f32>;
@group(0) @binding(3) var<storage, read> gy: array<f32>;
@group(0) @binding(4) var<storage, read> scale: array<f32>;
@group(0) @binding(5) var<storage, read_write> gx: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = flat_index(gid, nwg);
    if (r >= P.rows) { return; }
    let mean = stats[2u * r];
    let rstd = stats[2u * r + 1u];
    let xb = r * P.x_stride + P.x_offset;
    let gb = r * P.g_stride + P.g_offset;
    var sg = 0.0;
    var sgx = 0.0;
    for (var c = 0u; c < P.cols; c++) {
        let xh = (x[xb + c] - mean) * rstd;
        let g = gy[gb + c] * scale[c];
        sg = sg + g;
        sgx = sgx + g * xh;
    }
    let n = f32(P.cols);
    let mg = sg / n;
    let mgx = sgx / n;
    for (var c = 0u; c < P.cols; c++) {
        let xh = (x[xb + c] - mean) * rstd;
        let g = gy[gb + c] * scale[c];
        var v = rstd * (g - mg - xh * mgx);
        let o = r * P.gx_stride + P.gx_offset + c;
        if ((P.flags & 1u) != 0u) { v = gx[o] + v; }
        gx[o] = v;
    }
}
