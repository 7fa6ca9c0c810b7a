// boundary_volumes (Akinci et al. 2012): V_b = 1 / (W(0) + sum_{k != b} W(x_b - x_k)), k
// over the boundary's own CSR lists (boundary -> boundary, self excluded). Run once.
//!include sph_common

@group(0) @binding(1) var<storage, read> xb: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> bb_splits: array<u32>;
@group(0) @binding(3) var<storage, read> bb_index: array<u32>;
@group(0) @binding(4) var<storage, read_write> vb: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let b = flat_index(gid, nwg);
    if (b >= P.n_boundary) { return; }
    let x_b = xb[b].xyz;
    var delta = P.w_zero;
    for (var k = bb_splits[b]; k < bb_splits[b + 1u]; k++) {
        delta += kernel_w(x_b - xb[bb_index[k]].xyz);
    }
    vb[b] = 1.0 / delta;
}
