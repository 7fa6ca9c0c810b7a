// LayerNorm backward to its parameters: g_scale[c] = Σ_r gy[r, c]·x̂[r, c],
// g_offset[c] = Σ_r gy[r, c], x̂ = (x − μ)·rstd from the forward's stats. One invocation
// per column, one dispatch per chunk of rows, each continuing its running sums (flag 1:
// first chunk, start from 0), so every sum is one chain in ascending r whatever the chunk,
// with bounded loops and no atomics. CPU twin: layer_norm_grad_params_cpu.
//!include index

struct Params {
    row0: u32,
    rows: u32,
    cols: u32,
    x_stride: u32,
    x_offset: u32,
    g_stride: u32,
    g_offset: u32,
    flags: u32, // 1 first chunk
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> stats: array<f32>;
@group(0) @binding(3) var<storage, read> gy: array<f32>;
@group(0) @binding(4) var<storage, read_write> g_scale: array<f32>;
@group(0) @binding(5) var<storage, read_write> g_offset: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let c = flat_index(gid, nwg);
    if (c >= P.cols) { return; }
    var gs = 0.0;
    var go = 0.0;
    if ((P.flags & 1u) == 0u) {
        gs = g_scale[c];
        go = g_offset[c];
    }
    for (var i = 0u; i < P.rows; i++) {
        let r = P.row0 + i;
        let xh = (x[r * P.x_stride + P.x_offset + c] - stats[2u * r]) * stats[2u * r + 1u];
        let g = gy[r * P.g_stride + P.g_offset + c];
        gs = gs + g * xh;
        go = go + g;
    }
    g_scale[c] = gs;
    g_offset[c] = go;
}
