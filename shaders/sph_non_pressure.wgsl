// Non-pressure accelerations in SPlisHSPlasH's order (computeNonPressureForces):
// clear_accelerations (a = g), then with mode bit 4 Becker & Teschner 2007 cohesion
// (SurfaceTension_Becker2007.cpp; W at max(|x_ij|, 2r), m the particle mass)
//   a_i -= (k/m_i) sum_f m_j x_ij W_ij + (k_b/m_i) sum_b rho0 V_b x_ib W_ib,
// then with mode bit 2 the standard viscosity
// (Viscosity_Standard.cpp), then with mode bit 1 XSPH (XSPH.cpp, the velocity filter as an
// acceleration, h the current step size):
//   a_i += d nu sum_f (m_j/rho_j) ((v_i - v_j).x_ij) / (|x_ij|^2 + 0.01 h_k^2) grad W_ij
//        + d nu_b sum_b (rho0 V_b/rho_i) (v_i.x_ib) / (|x_ib|^2 + 0.01 h_k^2) grad W_ib
//   a_i -= (1/h) c_f sum_f (m_j/rho_j)(v_i - v_j) W_ij
//        + (1/h) c_b sum_b (rho0 V_b/rho_i) v_i W_ib
// d = 10 (3D), h_k the support radius; boundary terms only when their coefficient != 0.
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
@group(0) @binding(11) var<storage, read_write> accel: array<vec4<f32>>;

const VISCOSITY_D: f32 = 10.0;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    var a = P.gravity;
    let mass = P.volume * P.density0;
    let xi = xj(i);
    let vi = v_at(i);
    if ((P.mode & 4u) != 0u) {
        let diameter = 2.0 * P.particle_radius;
        let diameter2 = diameter * diameter;
        let w_diameter = kernel_w_scalar(diameter);
        for (var k = ff_splits[i]; k < ff_splits[i + 1u]; k++) {
            let xixj = xi - xj(ff_index[k]);
            let w = select(w_diameter, kernel_w(xixj), dot(xixj, xixj) > diameter2);
            a -= (P.surface_tension / mass * mass * xixj) * w;
        }
        if (P.surface_tension_boundary != 0.0) {
            for (var k = fb_splits[i]; k < fb_splits[i + 1u]; k++) {
                let b = fb_index[k];
                let xixj = xi - xbj(b);
                let w = select(w_diameter, kernel_w(xixj), dot(xixj, xixj) > diameter2);
                a += (-P.surface_tension_boundary / mass * P.density0 * vb[b] * xixj) * w;
            }
        }
    }
    if ((P.mode & 2u) != 0u) {
        let eps = 0.01 * (P.radius * P.radius);
        for (var k = ff_splits[i]; k < ff_splits[i + 1u]; k++) {
            let j = ff_index[k];
            let xixj = xi - xj(j);
            let s = VISCOSITY_D * P.viscosity * (mass / density[j]) * dot(vi - v_at(j), xixj)
                / (dot(xixj, xixj) + eps);
            a += s * kernel_grad_w(xixj);
        }
        if (P.viscosity_boundary != 0.0) {
            for (var k = fb_splits[i]; k < fb_splits[i + 1u]; k++) {
                let b = fb_index[k];
                let xixj = xi - xbj(b);
                let s = VISCOSITY_D * P.viscosity_boundary * (P.density0 * vb[b] / density[i])
                    * dot(vi, xixj) / (dot(xixj, xixj) + eps);
                a += s * kernel_grad_w(xixj);
            }
        }
    }
    if ((P.mode & 1u) != 0u) {
        let inv_h = state[STATE_INV_H];
        for (var k = ff_splits[i]; k < ff_splits[i + 1u]; k++) {
            let j = ff_index[k];
            let s = inv_h * P.xsph_fluid * (mass / density[j]);
            a -= (s * (vi - v_at(j))) * kernel_w(xi - xj(j));
        }
        if (P.xsph_boundary != 0.0) {
            for (var k = fb_splits[i]; k < fb_splits[i + 1u]; k++) {
                let b = fb_index[k];
                let s = inv_h * P.xsph_boundary * (P.density0 * vb[b] / density[i]);
                a -= (s * vi) * kernel_w(xi - xbj(b));
            }
        }
    }
    accel[i] = vec4<f32>(a, 0.0);
}
