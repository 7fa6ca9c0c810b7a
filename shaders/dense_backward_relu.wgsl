// Dense backward through the ReLU the forward applied to x:
//   grad_x[n, c] (= | +=) (x[n, c] ≤ 0 ? 0 : s[n, c]),  s = gy·W from the GEMM.
// ReLU'(0) = 0 as torch's threshold_backward. The mask applies to this layer's
// contribution only, so accumulating into a gradient shared with other consumers of x
// (conv, residual) stays exact. CPU twin: dense_grad_input_cpu.
//!include index

struct Params {
    rows: u32,
    in_f: u32,
    x_stride: u32,
    x_offset: u32,
    gx_stride: u32,
    gx_offset: u32,
    flags: u32, // 1 accumulate
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> s: array<f32>; // [rows, in_f] contiguous
@group(0) @binding(3) var<storage, read_write> grad_x: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = flat_index(gid, nwg);
    if (id >= P.rows * P.in_f) { return; }
    let n = id / P.in_f;
    let c = id % P.in_f;
    var v = s[id];
    if (x[n * P.x_stride + P.x_offset + c] <= 0.0) { v = 0.0; }
    let idx = n * P.gx_stride + P.gx_offset + c;
    if ((P.flags & 1u) != 0u) { v = grad_x[idx] + v; }
    grad_x[idx] = v;
}
