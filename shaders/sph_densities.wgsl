// compute_densities: rho_i = rho0 (V W(0) + sum_f V W_ij + sum_b V_b W_ib).
//!include sph_common
//!include sph_neighbors

@group(0) @binding(8) var<storage, read_write> density: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let xi = xj(i);
    var d = P.volume * P.w_zero;
    for (var k = ff_splits[i]; k < ff_splits[i + 1u]; k++) {
        let j = ff_index[k];
        d += P.volume * kernel_w(xi - xj(j));
    }
    for (var k = fb_splits[i]; k < fb_splits[i + 1u]; k++) {
        let b = fb_index[k];
        d += vb[b] * kernel_w(xi - xbj(b));
    }
    density[i] = d * P.density0;
}
