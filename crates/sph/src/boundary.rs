//! Akinci et al. 2012 boundary particles (SPlisHSPlasH `BoundaryModel_Akinci2012`): static
//! surface samples with volumes `V_b = 1/Σ_k W(x_b − x_k)` (k over the same boundary set,
//! including b itself, i.e. `W(0)`), velocity 0.

use glam::{DVec3, Vec3};
use lf_scene::Mesh;

use crate::kernel::CubicKernel;
use crate::neighbors::{Csr, UniformGrid};

/// CPU twin of the `boundary_volumes` stage: `V_b = 1/(W(0) + Σ_{k≠b} W(x_b − x_k))`, the
/// sum over `neighbors` (boundary→boundary, self excluded) in row order.
pub fn boundary_volumes(kernel: &CubicKernel, x: &[Vec3], neighbors: &Csr, volume: &mut [f32]) {
    for (b, vb) in volume.iter_mut().enumerate() {
        let xb = x[b];
        let mut delta = kernel.w_zero();
        for &k in neighbors.neighbors(b) {
            delta += kernel.w(xb - x[k as usize]);
        }
        *vb = 1.0 / delta;
    }
}

/// Static boundary particles for the solver, with their grid and Akinci volumes.
pub struct StaticBoundary {
    pub positions: Vec<Vec3>,
    pub volumes: Vec<f32>,
    pub(crate) grid: UniformGrid,
}

impl StaticBoundary {
    /// Volumes computed with `kernel` (its support radius is the search radius).
    pub fn new(positions: Vec<Vec3>, kernel: &CubicKernel) -> Self {
        let grid = UniformGrid::new(&positions, kernel.radius);
        let bb = grid.search(&positions, &positions, kernel.radius, true);
        let mut volumes = vec![0.0; positions.len()];
        boundary_volumes(kernel, &positions, &bb, &mut volumes);
        StaticBoundary {
            positions,
            volumes,
            grid,
        }
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// Solver boundary particles sampled on `mesh` with `lf_scene::sample_surface` at
/// `radius·SOLVER_BOUNDARY_SAMPLING` (see there).
///
/// SPlisHSPlasH samples its own boundary particles (the network's `box.bgeo` points are
/// not used by the simulator); this is our stand-in.
pub fn sample_boundary(mesh: &Mesh, particle_radius: f32, seed: u64) -> Vec<Vec3> {
    let r = particle_radius as f64 * SOLVER_BOUNDARY_SAMPLING;
    lf_scene::sample_surface(mesh, r, seed)
        .positions
        .into_iter()
        .map(Vec3::from_array)
        .collect()
}

/// Scale of the sampling radius of solver boundary particles relative to the particle
/// radius. 1.0 = the network's density (`int(1.9·area/(π r²))` points, mean spacing ≈ 1.3r,
/// minimum ≈ 0.8r), already much finer than the fluid spacing 2r and the support 4r; the
/// rest-column test holds the fluid with it (no particle leaves the box).
pub const SOLVER_BOUNDARY_SAMPLING: f64 = 1.0;

/// A regular square lattice of spacing `spacing` on the faces of the axis-aligned box
/// `[min, max]` (edges and corners once), `top` selects the +y face. An alternative to
/// [`sample_boundary`] when a deterministic, perfectly regular wall is wanted.
pub fn box_lattice(min: Vec3, max: Vec3, spacing: f32, top: bool) -> Vec<Vec3> {
    let (lo, hi) = (min.as_dvec3(), max.as_dvec3());
    let n = ((hi - lo) / spacing as f64)
        .round()
        .as_ivec3()
        .max(glam::IVec3::ONE);
    let mut out = Vec::new();
    for i in 0..=n.x {
        for j in 0..=n.y {
            for k in 0..=n.z {
                let on_x = i == 0 || i == n.x;
                let on_z = k == 0 || k == n.z;
                let on_y = j == 0 || (top && j == n.y);
                if on_x || on_y || on_z {
                    let t = DVec3::new(i as f64, j as f64, k as f64) / n.as_dvec3();
                    out.push((lo + (hi - lo) * t).as_vec3());
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_wall_volume() {
        // An infinite plane lattice of spacing s: Σ_k W ≈ (1/s²)·∫W over a plane through
        // the centre, so V_b ≈ s²·(thickness-like constant). Check against the direct
        // 2D sum and the analytic plane integral ∫∫ W(√(x²+y²)) dx dy.
        let r = 0.025f32;
        let kernel = CubicKernel::for_particle_radius(r);
        let s = r; // lattice spacing r
        let n = 20;
        let mut pts = Vec::new();
        for i in -n..=n {
            for j in -n..=n {
                pts.push(Vec3::new(i as f32 * s, 0.0, j as f32 * s));
            }
        }
        let b = StaticBoundary::new(pts, &kernel);
        let centre = b.positions.iter().position(|p| *p == Vec3::ZERO).unwrap();
        // Plane integral of the cubic spline: 2π∫ W(ρ) ρ dρ, numerically in f64.
        let h = kernel.radius as f64;
        let steps = 100_000;
        let mut integral = 0.0;
        for m in 0..steps {
            let rho = (m as f64 + 0.5) / steps as f64 * h;
            integral += kernel.w_scalar(rho as f32) as f64 * rho * (h / steps as f64);
        }
        integral *= 2.0 * std::f64::consts::PI;
        let expected = (s as f64 * s as f64) / integral;
        let got = b.volumes[centre] as f64;
        eprintln!("flat wall V_b = {got:e}, s²/∫W = {expected:e}");
        assert!((got / expected - 1.0).abs() < 0.01, "{got} vs {expected}");
        // Edge particles see fewer neighbours: larger volumes.
        assert!(b.volumes[0] as f64 > got);
    }

    #[test]
    fn lattice_box_faces() {
        let p = box_lattice(Vec3::ZERO, Vec3::splat(1.0), 0.5, true);
        assert_eq!(p.len(), 26, "all but the centre");
        let open = box_lattice(Vec3::ZERO, Vec3::splat(1.0), 0.5, false);
        assert_eq!(open.len(), 25, "also without the top face's centre");
    }
}
