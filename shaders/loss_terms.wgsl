// Per-particle term of the CConv training loss (spec cconv.md §9.3):
//   term_i = exp(−n_i/40) · sqrt(sqrt(‖p_i − gt_i‖² + 1e−9)),
// n_i = row_splits[i+1] − row_splits[i] (fluid neighbours at x*, self excluded), as f32.
// The order mirrors torch: d² = (dx² + dy²) + dz², sqrt, then pow 0.5 (= sqrt).
// CPU twin: loss::step_terms_cpu.
//!include index

struct Params {
    n: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> pred: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> gt: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> row_splits: array<u32>;
@group(0) @binding(4) var<storage, read_write> terms: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let d = pred[i].xyz - gt[i].xyz;
    let d2 = (d.x * d.x + d.y * d.y) + d.z * d.z;
    let nf = f32(row_splits[i + 1u] - row_splits[i]);
    let w = exp(-nf / 40.0);
    terms[i] = w * sqrt(sqrt(d2 + 1e-9));
}
