// haiku's LayerNorm over the last axis (create_scale, create_offset, eps), one invocation
// per row: μ = (Σ x)/n, σ² = (Σ (x − μ)²)/n (jnp.var, ascending sums), rstd = 1/sqrt(σ² + eps),
//   y = (scale·rstd)·(x − μ) + offset,
// written to out (flag 1) and/or added into add_into (flag 2: the processor's residual,
// h ← h + LN(m)); the row's (μ, rstd) go to stats for the backward. CPU twin: layer_norm_cpu.
//!include index

struct Params {
    rows: u32,
    cols: u32,
    x_stride: u32,
    x_offset: u32,
    out_stride: u32,
    out_offset: u32,
    add_stride: u32,
    add_offset: u32,
    flags: u32, // 1 out, 2 add_into
    eps: f32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> scale: array<f32>;
@group(0) @binding(3) var<storage, read> offset: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;
@group(0) @binding(5) var<storage, read_write> add_into: array<f32>;
@group(0) @binding(6) var<storage, read_write> stats: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let r = flat_index(gid, nwg);
    if (r >= P.rows) { return; }
    let base = r * P.x_stride + P.x_offset;
    let n = f32(P.cols);
    var s = 0.0;
    for (var c = 0u; c < P.cols; c++) { s = s + x[base + c]; }
    let mean = s / n;
    var v = 0.0;
    for (var c = 0u; c < P.cols; c++) {
        let d = x[base + c] - mean;
        v = v + d * d;
    }
    let rstd = 1.0 / sqrt(v / n + P.eps);
    stats[2u * r] = mean;
    stats[2u * r + 1u] = rstd;
    for (var c = 0u; c < P.cols; c++) {
        let y = (scale[c] * rstd) * (x[base + c] - mean) + offset[c];
        if ((P.flags & 1u) != 0u) { out[r * P.out_stride + P.out_offset + c] = y; }
        if ((P.flags & 2u) != 0u) {
            let a = r * P.add_stride + P.add_offset + c;
            add_into[a] = add_into[a] + y;
        }
    }
}
