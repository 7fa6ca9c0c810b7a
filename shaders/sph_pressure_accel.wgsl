// compute_pressure_accel: a_i = sum_f (p_i + p_j)(-V grad W_ij) + sum_b p_i (-V_b grad W_ib),
// p = "p / rho^2" (or "p_v / rho^2" in the divergence solve); fluid terms with
// |p_i + p_j| <= EPS and all boundary terms when |p_i| <= EPS are skipped, as SPlisHSPlasH.
//!include sph_common
//!include sph_neighbors

@group(0) @binding(8) var<storage, read> p_rho2: array<f32>;
@group(0) @binding(9) var<storage, read_write> pressure_accel: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let xi = xj(i);
    let p_i = p_rho2[i];
    var a = vec3<f32>(0.0);
    for (var k = ff_splits[i]; k < ff_splits[i + 1u]; k++) {
        let j = ff_index[k];
        // rho0_j / rho0 = 1: one fluid phase.
        let p_sum = p_i + p_rho2[j];
        if (abs(p_sum) > EPS) {
            let grad_p_j = -P.volume * kernel_grad_w(xi - xj(j));
            a += p_sum * grad_p_j;
        }
    }
    if (abs(p_i) > EPS) {
        for (var k = fb_splits[i]; k < fb_splits[i + 1u]; k++) {
            let b = fb_index[k];
            let grad_p_j = -vb[b] * kernel_grad_w(xi - xbj(b));
            a += p_i * grad_p_j;
        }
    }
    pressure_accel[i] = vec4<f32>(a, 0.0);
}
