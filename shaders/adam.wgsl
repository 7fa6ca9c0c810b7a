// One Adam step, one invocation per parameter element, in torch.optim.Adam's order
// (single-tensor path, amsgrad off, no weight decay):
//   m = lerp(m, g, 1−β1) = m + (1−β1)·(g − m)     (torch's lerp for weight < 0.5)
//   v = v·β2 + (1−β2)·g·g                          (addcmul)
//   p = p + (−step_size)·(m / (sqrt(v)/sqrt(bc2) + eps))   (addcdiv)
// The host computes step_size = lr/bc1 and sqrt(bc2) in f64, as Python does, then rounds.
//!include index

struct Params {
    n: u32,
    one_minus_beta1: f32,
    beta2: f32,
    one_minus_beta2: f32,
    bc2_sqrt: f32,
    eps: f32,
    neg_step_size: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> param: array<f32>;
@group(0) @binding(2) var<storage, read> grad: array<f32>;
@group(0) @binding(3) var<storage, read_write> m: array<f32>;
@group(0) @binding(4) var<storage, read_write> v: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= p.n) { return; }
    let g = grad[i];
    let mi = m[i] + p.one_minus_beta1 * (g - m[i]);
    let vi = v[i] * p.beta2 + p.one_minus_beta2 * g * g;
    m[i] = mi;
    v[i] = vi;
    let denom = sqrt(vi) / p.bc2_sqrt + p.eps;
    param[i] = param[i] + p.neg_step_size * (mi / denom);
}
