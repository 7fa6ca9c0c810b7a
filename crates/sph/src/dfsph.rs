//! The DFSPH time step (docs/design/dfsph.md, "One time step"; SPlisHSPlasH
//! `TimeStepDFSPH.cpp`), one plain function per GPU stage. All quantities are "ρ0-free" as
//! in SPlisHSPlasH: `p̃ = p/ρ²` (the stored fields "p / rho^2" and "p_v / rho^2"), fluid
//! volume `V` equal for all fluid particles, Akinci boundary particles with volume `V_b`
//! and velocity 0.
//!
//! Every sum runs over a CSR row in row order (fluid neighbours first, then boundary),
//! every reduction through [`reduce_sum`]'s fixed tree, so results are bitwise
//! reproducible. Floating-point operation order follows SPlisHSPlasH's non-AVX code
//! (e.g. the fluid parts of `densityAdv` and `aij_pj` are summed, then multiplied by `V`).

use glam::Vec3;

use crate::kernel::CubicKernel;
use crate::neighbors::Neighborhoods;
use crate::par::par_rows;

/// SPlisHSPlasH's `m_eps` in `TimeStepDFSPH`.
pub const EPS: f32 = 1.0e-5;

/// Fewer fluid + boundary neighbours than this (3D) is a "particle deficiency": the
/// divergence solver neither warm-starts nor counts the particle's residual.
pub const MIN_NEIGHBORS_DIVERGENCE: usize = 20;

/// The read-only geometry every stage sees: the kernel, the fluid volume, fluid and
/// boundary positions, boundary volumes and the neighbour lists of the fluid particles.
#[derive(Clone, Copy)]
pub struct Particles<'a> {
    pub kernel: &'a CubicKernel,
    /// Fluid particle volume `V = 0.8·(2r)³`.
    pub volume: f32,
    pub x: &'a [Vec3],
    pub xb: &'a [Vec3],
    /// Akinci boundary volumes `V_b`.
    pub vb: &'a [f32],
    pub nb: &'a Neighborhoods,
    /// Threads for the per-particle loops (the results do not depend on it).
    pub threads: usize,
}

impl Particles<'_> {
    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
}

/// `ρ_i = ρ0 (V W(0) + Σ_f V W_ij + Σ_b V_b W_ib)`.
pub fn compute_densities(p: &Particles, density0: f32, density: &mut [f32]) {
    let k = p.kernel;
    par_rows(p.threads, density, |i, rho| {
        let xi = p.x[i];
        let mut d = p.volume * k.w_zero();
        for &j in p.nb.fluid.neighbors(i) {
            d += p.volume * k.w(xi - p.x[j as usize]);
        }
        for &b in p.nb.boundary.neighbors(i) {
            d += p.vb[b as usize] * k.w(xi - p.xb[b as usize]);
        }
        *rho = d * density0;
    });
}

/// `α_i = 1/(Σ_f |V∇W_ij|² + |Σ_f V∇W_ij + Σ_b V_b∇W_ib|²)`, 0 if the sum is ≤ [`EPS`].
pub fn compute_dfsph_factor(p: &Particles, factor: &mut [f32]) {
    let k = p.kernel;
    par_rows(p.threads, factor, |i, f| {
        let xi = p.x[i];
        let mut sum_grad_p_k = 0.0f32;
        let mut grad_p_i = Vec3::ZERO;
        for &j in p.nb.fluid.neighbors(i) {
            let grad_p_j = -p.volume * k.grad_w(xi - p.x[j as usize]);
            sum_grad_p_k += grad_p_j.length_squared();
            grad_p_i -= grad_p_j;
        }
        for &b in p.nb.boundary.neighbors(i) {
            let grad_p_j = -p.vb[b as usize] * k.grad_w(xi - p.xb[b as usize]);
            grad_p_i -= grad_p_j;
        }
        sum_grad_p_k += grad_p_i.length_squared();
        *f = if sum_grad_p_k > EPS {
            1.0 / sum_grad_p_k
        } else {
            0.0
        };
    });
}

/// `V Σ_f (v_i − v_j)·∇W_ij + Σ_b V_b v_i·∇W_ib` (boundary at rest).
fn velocity_divergence(p: &Particles, v: &[Vec3], i: usize) -> f32 {
    let k = p.kernel;
    let (xi, vi) = (p.x[i], v[i]);
    let mut delta = 0.0f32;
    for &j in p.nb.fluid.neighbors(i) {
        let j = j as usize;
        delta += (vi - v[j]).dot(k.grad_w(xi - p.x[j]));
    }
    delta *= p.volume;
    for &b in p.nb.boundary.neighbors(i) {
        let b = b as usize;
        delta += p.vb[b] * (vi - Vec3::ZERO).dot(k.grad_w(xi - p.xb[b]));
    }
    delta
}

/// Divergence source: `densityAdv_i = Dρ_i/Dt / ρ0` (stored unclamped).
pub fn compute_density_change(p: &Particles, v: &[Vec3], density_adv: &mut [f32]) {
    par_rows(p.threads, density_adv, |i, d| {
        *d = velocity_divergence(p, v, i)
    });
}

/// Pressure source: `densityAdv_i = ρ_i/ρ0 + h·(Dρ_i/Dt)/ρ0`.
pub fn compute_density_adv(
    p: &Particles,
    v: &[Vec3],
    density: &[f32],
    density0: f32,
    h: f32,
    density_adv: &mut [f32],
) {
    par_rows(p.threads, density_adv, |i, d| {
        *d = density[i] / density0 + h * velocity_divergence(p, v, i);
    });
}

/// `a_i = Σ_f (p̃_i + p̃_j)(−V∇W_ij) + Σ_b p̃_i (−V_b∇W_ib)`, terms with
/// `|p̃_i + p̃_j| ≤ EPS` (fluid) or `|p̃_i| ≤ EPS` (all boundary terms) skipped.
pub fn compute_pressure_accel(p: &Particles, p_rho2: &[f32], accel: &mut [Vec3]) {
    let k = p.kernel;
    par_rows(p.threads, accel, |i, ai| {
        let xi = p.x[i];
        let p_i = p_rho2[i];
        let mut a = Vec3::ZERO;
        for &j in p.nb.fluid.neighbors(i) {
            let j = j as usize;
            // SPlisHSPlasH multiplies p̃_j by ρ0_j/ρ0 = 1 (one fluid phase).
            let p_sum = p_i + p_rho2[j];
            if p_sum.abs() > EPS {
                let grad_p_j = -p.volume * k.grad_w(xi - p.x[j]);
                a += p_sum * grad_p_j;
            }
        }
        if p_i.abs() > EPS {
            for &b in p.nb.boundary.neighbors(i) {
                let b = b as usize;
                let grad_p_j = -p.vb[b] * k.grad_w(xi - p.xb[b]);
                a += (1.0 * p_i) * grad_p_j;
            }
        }
        *ai = a;
    });
}

/// `(A p)_i / h^s = V Σ_f (a_i − a_j)·∇W_ij + Σ_b V_b a_i·∇W_ib` (unscaled).
pub fn compute_aij_pj(p: &Particles, accel: &[Vec3], i: usize) -> f32 {
    let k = p.kernel;
    let (xi, ai) = (p.x[i], accel[i]);
    let mut aij_pj = 0.0f32;
    for &j in p.nb.fluid.neighbors(i) {
        let j = j as usize;
        aij_pj += (ai - accel[j]).dot(k.grad_w(xi - p.x[j]));
    }
    aij_pj *= p.volume;
    for &b in p.nb.boundary.neighbors(i) {
        let b = b as usize;
        aij_pj += p.vb[b] * ai.dot(k.grad_w(xi - p.xb[b]));
    }
    aij_pj
}

/// Relaxed Jacobi (ω = ½, non-negative): `p̃ ← max(p̃ − ½(s − Ap)α, 0)`; returns the
/// residual `min(s − Ap, 0)`.
fn jacobi_update(p_rho2: &mut f32, s_i: f32, aij_pj: f32, factor: f32) -> f32 {
    let residuum = (s_i - aij_pj).min(0.0);
    *p_rho2 = (*p_rho2 - 0.5 * (s_i - aij_pj) * factor).max(0.0);
    residuum
}

/// Start of the divergence solve: source term, `α ← α/h`, warm start
/// `p̃v ← ½·min(p̃v_prev, ½)/h` where the clamped, deficiency-gated source is > 0, else 0.
pub fn divergence_solve_init(
    p: &Particles,
    v: &[Vec3],
    h: f32,
    density_adv: &mut [f32],
    factor: &mut [f32],
    p_rho2_v: &mut [f32],
) {
    let inv_h = 1.0 / h;
    compute_density_change(p, v, density_adv);
    for i in 0..p.len() {
        let mut adv = density_adv[i].max(0.0);
        if p.nb.count(i) < MIN_NEIGHBORS_DIVERGENCE {
            adv = 0.0;
        }
        factor[i] *= inv_h;
        p_rho2_v[i] = if adv > 0.0 {
            0.5 * p_rho2_v[i].min(0.5) * inv_h
        } else {
            0.0
        };
    }
}

/// One divergence update after [`compute_pressure_accel`] of `p̃v`: `s = −densityAdv`,
/// `Ap = h·aij_pj`; writes each particle's error `−ρ0·residual` (0 when deficient).
#[allow(clippy::too_many_arguments)]
pub fn divergence_solve_update(
    p: &Particles,
    accel: &[Vec3],
    density_adv: &[f32],
    factor: &[f32],
    h: f32,
    density0: f32,
    p_rho2_v: &mut [f32],
    error: &mut [f32],
) {
    // The neighbour sums on all threads (parked in `error`), then the Jacobi step.
    par_rows(p.threads, error, |i, e| *e = compute_aij_pj(p, accel, i));
    for i in 0..p.len() {
        let aij_pj = error[i] * h;
        let s_i = -density_adv[i];
        let mut residuum = jacobi_update(&mut p_rho2_v[i], s_i, aij_pj, factor[i]);
        if p.nb.count(i) < MIN_NEIGHBORS_DIVERGENCE {
            residuum = 0.0;
        }
        error[i] = -(density0 * residuum);
    }
}

/// End of a solve: `v += h·a(p̃)` with the final pressures.
fn apply_pressure(p: &Particles, p_rho2: &[f32], h: f32, accel: &mut [Vec3], v: &mut [Vec3]) {
    compute_pressure_accel(p, p_rho2, accel);
    for (vi, ai) in v.iter_mut().zip(accel.iter()) {
        *vi += h * *ai;
    }
}

/// End of the divergence solve: `v += h·a(p̃v)`, `α ← α·h`, `p̃v ← p̃v·h` (stored
/// step-size independent for the next warm start).
pub fn divergence_solve_finish(
    p: &Particles,
    h: f32,
    p_rho2_v: &mut [f32],
    factor: &mut [f32],
    accel: &mut [Vec3],
    v: &mut [Vec3],
) {
    apply_pressure(p, p_rho2_v, h, accel, v);
    for f in factor.iter_mut() {
        *f *= h;
    }
    for pv in p_rho2_v.iter_mut() {
        *pv *= h;
    }
}

/// Start of the pressure solve: source term `densityAdv`, `α ← α/h²`, warm start
/// `p̃ ← ½·min(p̃_prev, 0.00025)/h²` where `densityAdv > 1`, else 0.
#[allow(clippy::too_many_arguments)]
pub fn pressure_solve_init(
    p: &Particles,
    v: &[Vec3],
    density: &[f32],
    density0: f32,
    h: f32,
    density_adv: &mut [f32],
    factor: &mut [f32],
    p_rho2: &mut [f32],
) {
    let inv_h2 = 1.0 / (h * h);
    compute_density_adv(p, v, density, density0, h, density_adv);
    for i in 0..p.len() {
        factor[i] *= inv_h2;
        p_rho2[i] = if density_adv[i] > 1.0 {
            0.5 * p_rho2[i].min(0.00025) * inv_h2
        } else {
            0.0
        };
    }
}

/// One pressure update after [`compute_pressure_accel`] of `p̃`: `s = 1 − densityAdv`,
/// `Ap = h²·aij_pj`; writes each particle's error `−ρ0·residual`.
#[allow(clippy::too_many_arguments)]
pub fn pressure_solve_update(
    p: &Particles,
    accel: &[Vec3],
    density_adv: &[f32],
    factor: &[f32],
    h: f32,
    density0: f32,
    p_rho2: &mut [f32],
    error: &mut [f32],
) {
    par_rows(p.threads, error, |i, e| *e = compute_aij_pj(p, accel, i));
    for i in 0..p.len() {
        let aij_pj = error[i] * (h * h);
        let s_i = 1.0 - density_adv[i];
        let residuum = jacobi_update(&mut p_rho2[i], s_i, aij_pj, factor[i]);
        error[i] = -(density0 * residuum);
    }
}

/// End of the pressure solve: `v += h·a(p̃)`, `p̃ ← p̃·h²`.
pub fn pressure_solve_finish(
    p: &Particles,
    h: f32,
    p_rho2: &mut [f32],
    accel: &mut [Vec3],
    v: &mut [Vec3],
) {
    apply_pressure(p, p_rho2, h, accel, v);
    for pr in p_rho2.iter_mut() {
        *pr *= h * h;
    }
}

/// Fixed-order tree sum (pairs `(2k, 2k+1)` level by level, an odd tail carried up), the
/// shape of a GPU reduction; bitwise reproducible.
pub fn reduce_sum(values: &[f32]) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    let mut level: Vec<f32> = values.to_vec();
    while level.len() > 1 {
        let next: Vec<f32> = level
            .chunks(2)
            .map(|c| if c.len() == 2 { c[0] + c[1] } else { c[0] })
            .collect();
        level = next;
    }
    level[0]
}

/// `Σ error_i / N` (0 for no particles).
pub fn average_error(error: &[f32]) -> f32 {
    if error.is_empty() {
        0.0
    } else {
        reduce_sum(error) / error.len() as f32
    }
}

/// Iterations and final average error of one solve.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SolveStats {
    pub iterations: u32,
    /// The last iteration's average error (kg/m³ for pressure, kg/(m³·s) for divergence).
    pub avg_error: f32,
    /// The stopping threshold η it was compared with.
    pub eta: f32,
}

impl SolveStats {
    /// The error reached η (false also when the iteration cap stopped the solve first).
    pub fn converged(&self) -> bool {
        self.avg_error <= self.eta
    }
}

/// `a = g` (SPlisHSPlasH `clearAccelerations` + gravity).
pub fn clear_accelerations(gravity: Vec3, accel: &mut [Vec3]) {
    accel.fill(gravity);
}

/// Becker & Teschner 2007 cohesion (`SurfaceTension_Becker2007.cpp`), with `m` the
/// particle mass and `W` evaluated at `max(|x_ij|, 2r)` (SPlisHSPlasH uses `W(2r)` when
/// particles are closer than a diameter):
/// `a_i −= (k/m_i) Σ_f m_j x_ij W_ij + (k_b/m_i) Σ_b ρ0 V_b x_ib W_ib`;
/// the boundary (adhesion) term only when `k_b ≠ 0` (SPlisHSPlasH adds it always, which
/// for `k_b = 0` changes nothing but signed zeros).
#[allow(clippy::too_many_arguments)]
pub fn surface_tension_becker2007(
    p: &Particles,
    density0: f32,
    particle_radius: f32,
    surface_tension: f32,
    surface_tension_boundary: f32,
    accel: &mut [Vec3],
) {
    let k = p.kernel;
    let diameter = 2.0 * particle_radius;
    let diameter2 = diameter * diameter;
    let w_diameter = k.w_scalar(diameter);
    let mass = p.volume * density0;
    par_rows(p.threads, accel, |i, ai| {
        let xi = p.x[i];
        for &j in p.nb.fluid.neighbors(i) {
            let xixj = xi - p.x[j as usize];
            let w = if xixj.dot(xixj) > diameter2 {
                k.w(xixj)
            } else {
                w_diameter
            };
            *ai -= (surface_tension / mass * mass * xixj) * w;
        }
        if surface_tension_boundary != 0.0 {
            for &b in p.nb.boundary.neighbors(i) {
                let b = b as usize;
                let xixj = xi - p.xb[b];
                let w = if xixj.dot(xixj) > diameter2 {
                    k.w(xixj)
                } else {
                    w_diameter
                };
                *ai += (-surface_tension_boundary / mass * density0 * p.vb[b] * xixj) * w;
            }
        }
    });
}

/// Standard viscosity (`Viscosity_Standard.cpp`, SPlisHSPlasH's "Standard" method),
/// with `d` = [`VISCOSITY_D`] and `h` the support radius:
/// `a_i += d ν Σ_f (m_j/ρ_j)·((v_i − v_j)·x_ij)/(|x_ij|² + 0.01h²)·∇W_ij`
/// ` + d ν_b Σ_b (ρ0 V_b/ρ_i)·(v_i·x_ib)/(|x_ib|² + 0.01h²)·∇W_ib`;
/// the boundary term only when `ν_b ≠ 0`. Terms are accumulated one by one, as
/// SPlisHSPlasH's non-AVX loop.
#[allow(clippy::too_many_arguments)]
pub fn viscosity_standard(
    p: &Particles,
    v: &[Vec3],
    density: &[f32],
    density0: f32,
    viscosity: f32,
    viscosity_boundary: f32,
    accel: &mut [Vec3],
) {
    let k = p.kernel;
    let d = VISCOSITY_D;
    let eps = 0.01 * (k.radius * k.radius);
    let mass = p.volume * density0;
    par_rows(p.threads, accel, |i, ai| {
        let (xi, vi) = (p.x[i], v[i]);
        for &j in p.nb.fluid.neighbors(i) {
            let j = j as usize;
            let xixj = xi - p.x[j];
            let s = d * viscosity * (mass / density[j]) * (vi - v[j]).dot(xixj)
                / (xixj.length_squared() + eps);
            *ai += s * k.grad_w(xixj);
        }
        if viscosity_boundary != 0.0 {
            for &b in p.nb.boundary.neighbors(i) {
                let b = b as usize;
                let xixj = xi - p.xb[b];
                let s = d * viscosity_boundary * (density0 * p.vb[b] / density[i]) * vi.dot(xixj)
                    / (xixj.length_squared() + eps);
                *ai += s * k.grad_w(xixj);
            }
        }
    });
}

/// The dimension factor of [`viscosity_standard`] (10 in 3D, 8 in 2D).
pub const VISCOSITY_D: f32 = 10.0;

/// XSPH (`XSPH.cpp`): `a_i −= (1/h)·c_f·Σ_f (m_j/ρ_j)(v_i − v_j)W_ij
/// + (1/h)·c_b·Σ_b (ρ0 V_b/ρ_i)(v_i − 0)W_ib`; the boundary term only when `c_b ≠ 0`.
#[allow(clippy::too_many_arguments)]
pub fn xsph(
    p: &Particles,
    v: &[Vec3],
    density: &[f32],
    density0: f32,
    h: f32,
    fluid_coefficient: f32,
    boundary_coefficient: f32,
    accel: &mut [Vec3],
) {
    let k = p.kernel;
    let inv_h = 1.0 / h;
    let mass = p.volume * density0;
    par_rows(p.threads, accel, |i, ai| {
        let (xi, vi) = (p.x[i], v[i]);
        for &j in p.nb.fluid.neighbors(i) {
            let j = j as usize;
            let s = inv_h * fluid_coefficient * (mass / density[j]);
            *ai -= (s * (vi - v[j])) * k.w(xi - p.x[j]);
        }
        if boundary_coefficient != 0.0 {
            for &b in p.nb.boundary.neighbors(i) {
                let b = b as usize;
                let s = inv_h * boundary_coefficient * (density0 * p.vb[b] / density[i]);
                *ai -= (s * (vi - Vec3::ZERO)) * k.w(xi - p.xb[b]);
            }
        }
    });
}

/// `v += h·a`.
pub fn integrate_velocities(h: f32, accel: &[Vec3], v: &mut [Vec3]) {
    for (vi, ai) in v.iter_mut().zip(accel) {
        *vi += h * *ai;
    }
}

/// `x += h·v`.
pub fn integrate_positions(h: f32, v: &[Vec3], x: &mut [Vec3]) {
    for (xi, vi) in x.iter_mut().zip(v) {
        *xi += h * *vi;
    }
}

/// CFL settings (SPlisHSPlasH `cflMethod 1`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cfl {
    pub factor: f32,
    pub min_time_step: f32,
    pub max_time_step: f32,
}

impl Default for Cfl {
    fn default() -> Self {
        Cfl {
            factor: 0.5,
            min_time_step: 0.0001,
            max_time_step: 0.005,
        }
    }
}

/// `h = factor·0.4·(2r)/√(max(0.1, max_i |v_i + a_i h|²))`, clamped to
/// `[min_time_step, max_time_step]` (`Simulation::updateTimeStepSizeCFL`; the 0.1 floor on
/// the squared speed is SPlisHSPlasH's initial `maxVel`).
pub fn cfl_time_step(cfl: &Cfl, particle_radius: f32, h: f32, v: &[Vec3], accel: &[Vec3]) -> f32 {
    let diameter = 2.0 * particle_radius;
    let mut max_vel = 0.1f32;
    for (vi, ai) in v.iter().zip(accel) {
        let vel = *vi + *ai * h;
        let m = vel.length_squared();
        if m > max_vel {
            max_vel = m;
        }
    }
    let h = cfl.factor * 0.4 * (diameter / max_vel.sqrt());
    h.min(cfl.max_time_step).max(cfl.min_time_step)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::neighbors::{UniformGrid, find_neighborhoods};

    /// A 5×5×5 block at spacing 2r without boundary: (positions, lists).
    fn block() -> (Vec<Vec3>, Neighborhoods) {
        let x: Vec<Vec3> = (0..125)
            .map(|i| Vec3::new((i % 5) as f32, (i / 5 % 5) as f32, (i / 25) as f32) * 0.05)
            .collect();
        let nb = find_neighborhoods(&x, &[], &UniformGrid::new(&[], 0.1), 0.1, 1);
        (x, nb)
    }

    #[test]
    fn cohesion_pulls_the_surface_inward_and_spares_the_centre() {
        let (x, nb) = block();
        let kernel = CubicKernel::for_particle_radius(0.025);
        let p = Particles {
            kernel: &kernel,
            volume: 1e-4,
            x: &x,
            xb: &[],
            vb: &[],
            nb: &nb,
            threads: 2,
        };
        let mut a = vec![Vec3::ZERO; x.len()];
        surface_tension_becker2007(&p, 1000.0, 0.025, 0.1, 0.0, &mut a);
        let centre = 62; // (2, 2, 2)
        assert!(a[centre].length() < 1e-3, "{}", a[centre]);
        let corner = 0; // (0, 0, 0): pulled towards the block's centre (+x, +y, +z)
        assert!(a[corner].min_element() > 0.1, "{}", a[corner]);
    }

    #[test]
    fn viscosity_ignores_rigid_translation_and_damps_shear() {
        let (x, nb) = block();
        let kernel = CubicKernel::for_particle_radius(0.025);
        let p = Particles {
            kernel: &kernel,
            volume: 1e-4,
            x: &x,
            xb: &[],
            vb: &[],
            nb: &nb,
            threads: 2,
        };
        let rho = vec![1000.0; x.len()];
        let mut a = vec![Vec3::ZERO; x.len()];
        let v = vec![Vec3::new(0.3, -0.1, 0.2); x.len()];
        viscosity_standard(&p, &v, &rho, 1000.0, 0.01, 0.0, &mut a);
        assert!(
            a.iter().all(|a| *a == Vec3::ZERO),
            "uniform flow feels no viscosity"
        );
        // One particle moving against resting neighbours is slowed down.
        let mut v = vec![Vec3::ZERO; x.len()];
        v[62] = Vec3::new(1.0, 0.0, 0.0);
        viscosity_standard(&p, &v, &rho, 1000.0, 0.01, 0.0, &mut a);
        assert!(a[62].x < 0.0 && a[63].x > 0.0, "{} {}", a[62], a[63]);
    }

    #[test]
    fn reduce_sum_is_a_fixed_tree() {
        assert_eq!(reduce_sum(&[]), 0.0);
        assert_eq!(reduce_sum(&[3.0]), 3.0);
        let v: Vec<f32> = (1..=1000).map(|i| i as f32).collect();
        assert_eq!(reduce_sum(&v), 500500.0);
        // ((a + b) + c): the odd tail is carried, not added first.
        let (a, b, c) = (1.0e8f32, 1.0, -1.0e8);
        assert_eq!(reduce_sum(&[a, b, c]), (a + b) + c);
        assert_eq!(average_error(&[1.0, 2.0, 3.0, 6.0]), 3.0);
    }

    #[test]
    fn cfl_formula_and_clamps() {
        let cfl = Cfl::default();
        // |v + a h| = 2 m/s: h = 0.5·0.4·0.05/2 = 0.005 (= the max).
        let v = [Vec3::new(2.0, 0.0, 0.0)];
        let h = cfl_time_step(&cfl, 0.025, 0.001, &v, &[Vec3::ZERO]);
        assert!((h - 0.005).abs() < 1e-7);
        let fast = [Vec3::new(40.0, 0.0, 0.0)];
        assert!((cfl_time_step(&cfl, 0.025, 0.001, &fast, &[Vec3::ZERO]) - 0.00025).abs() < 1e-8);
        assert_eq!(
            cfl_time_step(&cfl, 0.025, 0.001, &[Vec3::ZERO], &[Vec3::ZERO]),
            0.005
        );
        let very_fast = [Vec3::new(1000.0, 0.0, 0.0)];
        assert_eq!(
            cfl_time_step(&cfl, 0.025, 0.001, &very_fast, &[Vec3::ZERO]),
            0.0001
        );
    }
}
