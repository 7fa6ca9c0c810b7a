// compute_dfsph_factor: alpha_i = 1 / (sum_f |V grad W_ij|^2 + |sum_f V grad W_ij
// + sum_b V_b grad W_ib|^2), 0 when the sum is <= EPS. The Akinci boundary enters only
// the second (summed) term.
//!include sph_common
//!include sph_neighbors

@group(0) @binding(8) var<storage, read_write> factor: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let xi = xj(i);
    var sum_grad_p_k = 0.0;
    var grad_p_i = vec3<f32>(0.0);
    for (var k = ff_splits[i]; k < ff_splits[i + 1u]; k++) {
        let j = ff_index[k];
        let grad_p_j = -P.volume * kernel_grad_w(xi - xj(j));
        sum_grad_p_k += dot(grad_p_j, grad_p_j);
        grad_p_i -= grad_p_j;
    }
    for (var k = fb_splits[i]; k < fb_splits[i + 1u]; k++) {
        let b = fb_index[k];
        let grad_p_j = -vb[b] * kernel_grad_w(xi - xbj(b));
        grad_p_i -= grad_p_j;
    }
    sum_grad_p_k += dot(grad_p_i, grad_p_i);
    factor[i] = select(0.0, 1.0 / sum_grad_p_k, sum_grad_p_k > EPS);
}
