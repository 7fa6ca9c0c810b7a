// One relaxed Jacobi update (omega = 0.5, non-negative) after sph_pressure_accel:
// p <- max(p - 0.5 (s - Ap) alpha, 0), residual min(s - Ap, 0), error_i = -rho0 residual.
//   mode 0, divergence_solve_update: s = -densityAdv, Ap = h aij_pj, residual 0 when the
//           particle is deficient (< 20 neighbours).
//   mode 1, pressure_solve_update:   s = 1 - densityAdv, Ap = h^2 aij_pj.
// aij_pj = V sum_f (a_i - a_j).grad W_ij + sum_b V_b a_i.grad W_ib (compute_aij_pj).
//!include sph_common
//!include sph_neighbors

// The neighbour field at binding 8, as texels of a TexelRows where the device has them.
//!if TEXELS
@group(0) @binding(8) var pressure_accel_tex: texture_storage_2d<rgba32float, read>;
fn pressure_accel_at(j: u32) -> vec3<f32> { return textureLoad(pressure_accel_tex, vec2<u32>(j & 1023u, j >> 10u)).xyz; }
//!else
@group(0) @binding(8) var<storage, read> pressure_accel: array<vec4<f32>>;
fn pressure_accel_at(j: u32) -> vec3<f32> { return pressure_accel[j].xyz; }
//!endif
@group(0) @binding(9) var<storage, read> density_adv: array<f32>;
@group(0) @binding(10) var<storage, read> factor: array<f32>;
@group(0) @binding(11) var<storage, read> state: array<f32>;
@group(0) @binding(12) var<storage, read_write> p_rho2: array<f32>;
@group(0) @binding(13) var<storage, read_write> error: array<f32>;

fn aij_pj(i: u32) -> f32 {
    let xi = xj(i);
    let ai = pressure_accel_at(i);
    var s = 0.0;
    for (var k = ff_splits[i]; k < ff_splits[i + 1u]; k++) {
        let j = ff_index[k];
        s += dot(ai - pressure_accel_at(j), kernel_grad_w(xi - xj(j)));
    }
    s *= P.volume;
    for (var k = fb_splits[i]; k < fb_splits[i + 1u]; k++) {
        let b = fb_index[k];
        s += vb[b] * dot(ai, kernel_grad_w(xi - xbj(b)));
    }
    return s;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let divergence = P.mode == 0u;
    let scale = select(state[STATE_H2], state[STATE_H], divergence);
    let ap = aij_pj(i) * scale;
    let s_i = select(1.0 - density_adv[i], -density_adv[i], divergence);
    var residuum = min(s_i - ap, 0.0);
    p_rho2[i] = max(p_rho2[i] - 0.5 * (s_i - ap) * factor[i], 0.0);
    if (divergence && neighbor_count(i) < MIN_NEIGHBORS_DIVERGENCE) { residuum = 0.0; }
    error[i] = -(P.density0 * residuum);
}
