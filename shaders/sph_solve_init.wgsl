// Start of a solve: the source term densityAdv, the factor's scaling and the warm start
// (divergence_solve_init, mode 0 / pressure_solve_init, mode 1).
//   divergence: densityAdv = Drho/Dt / rho0 (stored unclamped); alpha /= h;
//               p_v = 0.5 min(p_v_prev, 0.5) / h where the clamped, deficiency-gated
//               source is > 0, else 0.
//   pressure:   densityAdv = rho/rho0 + h Drho/Dt / rho0; alpha /= h^2;
//               p = 0.5 min(p_prev, 0.00025) / h^2 where densityAdv > 1, else 0.
//!include sph_common
//!include sph_neighbors

// The neighbour field at binding 8, as texels of a TexelRows where the device has them.
//!if TEXELS
@group(0) @binding(8) var v_tex: texture_storage_2d<rgba32float, read>;
fn v_at(j: u32) -> vec3<f32> { return textureLoad(v_tex, vec2<u32>(j & 1023u, j >> 10u)).xyz; }
//!else
@group(0) @binding(8) var<storage, read> v: array<vec4<f32>>;
fn v_at(j: u32) -> vec3<f32> { return v[j].xyz; }
//!endif
@group(0) @binding(9) var<storage, read> density: array<f32>;
@group(0) @binding(10) var<storage, read> state: array<f32>;
@group(0) @binding(11) var<storage, read_write> density_adv: array<f32>;
@group(0) @binding(12) var<storage, read_write> factor: array<f32>;
@group(0) @binding(13) var<storage, read_write> p_rho2: array<f32>;

// V sum_f (v_i - v_j).grad W_ij + sum_b V_b v_i.grad W_ib (boundary at rest).
fn velocity_divergence(i: u32) -> f32 {
    let xi = xj(i);
    let vi = v_at(i);
    var delta = 0.0;
    for (var k = ff_splits[i]; k < ff_splits[i + 1u]; k++) {
        let j = ff_index[k];
        delta += dot(vi - v_at(j), kernel_grad_w(xi - xj(j)));
    }
    delta *= P.volume;
    for (var k = fb_splits[i]; k < fb_splits[i + 1u]; k++) {
        let b = fb_index[k];
        delta += vb[b] * dot(vi, kernel_grad_w(xi - xbj(b)));
    }
    return delta;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let delta = velocity_divergence(i);
    if (P.mode == 0u) {
        density_adv[i] = delta;
        var adv = max(delta, 0.0);
        if (neighbor_count(i) < MIN_NEIGHBORS_DIVERGENCE) { adv = 0.0; }
        let inv_h = state[STATE_INV_H];
        factor[i] *= inv_h;
        p_rho2[i] = select(0.0, 0.5 * min(p_rho2[i], 0.5) * inv_h, adv > 0.0);
    } else {
        let adv = density[i] / P.density0 + state[STATE_H] * delta;
        density_adv[i] = adv;
        let inv_h2 = state[STATE_INV_H2];
        factor[i] *= inv_h2;
        p_rho2[i] = select(0.0, 0.5 * min(p_rho2[i], 0.00025) * inv_h2, adv > 1.0);
    }
}
