// Gradient of upstream · mean_i(term_i) w.r.t. pred (term_i as in loss_terms.wgsl; no
// gradient through n): with r = d² + 1e−9, s = sqrt(r), q = sqrt(s),
//   ∂/∂p_a = ((upstream / N) · w) · 0.5 / (s · q) · d_a      (r^0.75 = s·q).
// Written (or added, flags bit 0) as [N, 3] rows for the backward chain.
// CPU twin: loss::step_loss_grad_cpu.
//!include index

struct Params {
    n: u32,
    flags: u32,     // 1: grad += ..., else grad = ...
    upstream: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> pred: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> gt: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> row_splits: array<u32>;
@group(0) @binding(4) var<storage, read_write> grad: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let d = pred[i].xyz - gt[i].xyz;
    let d2 = (d.x * d.x + d.y * d.y) + d.z * d.z;
    let nf = f32(row_splits[i + 1u] - row_splits[i]);
    let w = exp(-nf / 40.0);
    let s = sqrt(d2 + 1e-9);
    let q = sqrt(s);
    let coef = ((P.upstream / f32(P.n)) * w) * 0.5 / (s * q);
    var g = coef * d;
    if ((P.flags & 1u) != 0u) {
        g = g + vec3<f32>(grad[3u * i], grad[3u * i + 1u], grad[3u * i + 2u]);
    }
    grad[3u * i] = g.x;
    grad[3u * i + 1u] = g.y;
    grad[3u * i + 2u] = g.z;
}
