//! The CPU and GPU DFSPH behind one interface, and SPlisHSPlasH 2.19's fluid volume.

use glam::Vec3;
use lf_gpu::Gpu;
use lf_sph::{
    CubicKernel, DfsphConfig, GpuSolver, Particles, SolveStats, Solver, StaticBoundary, StepStats,
    UniformGrid, average_error, clear_accelerations, compute_densities, compute_dfsph_factor,
    compute_pressure_accel, divergence_solve_finish, divergence_solve_init,
    divergence_solve_update, find_neighborhoods, integrate_positions, integrate_velocities,
    pressure_solve_finish, pressure_solve_init, pressure_solve_update, viscosity_standard, xsph,
};

use crate::open_gpu;

use super::SolverKind;

/// The CPU or GPU DFSPH behind one interface.
pub(crate) enum Dfsph<'g> {
    Cpu(Box<Solver>),
    Gpu(Box<GpuSolver<'g>>),
    /// The CPU stages with another fluid particle volume ([`VolumeSolver`]).
    CpuVolume(Box<VolumeSolver>),
}

impl<'g> Dfsph<'g> {
    /// `volume_factor`: the fluid particle volume over (2r)³; anything but 0.8 (the
    /// solver's, `DfsphConfig::volume`) runs [`VolumeSolver`] (CPU only).
    pub(crate) fn new(
        gpu: Option<&'g Gpu>,
        cfg: DfsphConfig,
        volume_factor: f32,
        boundary: Vec<Vec3>,
        x: Vec<Vec3>,
        v: Vec<Vec3>,
    ) -> Result<Self, String> {
        if volume_factor != PAPER_VOLUME_FACTOR {
            if gpu.is_some() {
                return Err(format!(
                    "--volume-factor {volume_factor} runs on the CPU only (--solver cpu)"
                ));
            }
            return Ok(Dfsph::CpuVolume(Box::new(VolumeSolver::new(
                cfg,
                volume_factor,
                boundary,
                x,
                v,
            ))));
        }
        Ok(match gpu {
            None => Dfsph::Cpu(Box::new(Solver::new(cfg, boundary, x, v))),
            Some(g) => Dfsph::Gpu(Box::new(
                GpuSolver::new(g, cfg, &boundary, &x, &v).map_err(|e| e.to_string())?,
            )),
        })
    }

    pub(crate) fn step(&mut self) -> Result<StepStats, String> {
        match self {
            Dfsph::Cpu(s) => Ok(s.step()),
            Dfsph::Gpu(s) => s.step().map_err(|e| e.to_string()),
            Dfsph::CpuVolume(s) => Ok(s.step()),
        }
    }

    pub(crate) fn state(&self) -> (Vec<Vec3>, Vec<Vec3>) {
        match self {
            Dfsph::Cpu(s) => (s.positions().to_vec(), s.velocities().to_vec()),
            Dfsph::Gpu(s) => (s.positions(), s.velocities()),
            Dfsph::CpuVolume(s) => (s.x.clone(), s.v.clone()),
        }
    }
}

/// Fluid particle volume over (2r)³ in `lf_sph` (`DfsphConfig::volume`, SPlisHSPlasH
/// 2.4.0's `FluidModel::initMasses`, which made the paper's data): a 2r lattice starts
/// at 0.8 ρ0 and compacts.
pub(crate) const PAPER_VOLUME_FACTOR: f32 = 0.8;

/// SPlisHSPlasH 2.19 (pysplishsplash) reports `FluidModel::getVolume` = (2r)³ (1.25e-4 m³
/// at r = 0.025, mass 0.125 kg): its 2r lattice is at ρ0 from the start.
pub(super) const SPLISHSPLASH_219_VOLUME_FACTOR: f32 = 1.0;

/// `lf_sph::Solver::step` (no CFL, no surface tension) assembled from the same public
/// stages, with the fluid particle volume `factor·(2r)³` instead of 0.8·(2r)³: SPlisHSPlasH
/// 2.19's convention, for a like-for-like comparison with it. The stages are the
/// solver's; only this driver loop is a copy.
pub(crate) struct VolumeSolver {
    cfg: DfsphConfig,
    kernel: CubicKernel,
    volume: f32,
    boundary: StaticBoundary,
    grid: UniformGrid,
    x: Vec<Vec3>,
    v: Vec<Vec3>,
    p_rho2: Vec<f32>,
    p_rho2_v: Vec<f32>,
    density: Vec<f32>,
    factor: Vec<f32>,
    density_adv: Vec<f32>,
    accel: Vec<Vec3>,
    pressure_accel: Vec<Vec3>,
    error: Vec<f32>,
}

impl VolumeSolver {
    fn new(cfg: DfsphConfig, factor: f32, boundary: Vec<Vec3>, x: Vec<Vec3>, v: Vec<Vec3>) -> Self {
        let kernel = cfg.kernel();
        let d = 2.0 * cfg.particle_radius;
        let n = x.len();
        VolumeSolver {
            volume: factor * d * d * d,
            grid: UniformGrid::new(&boundary, kernel.radius),
            boundary: StaticBoundary::new(boundary, &kernel),
            kernel,
            cfg,
            x,
            v,
            p_rho2: vec![0.0; n],
            p_rho2_v: vec![0.0; n],
            density: vec![0.0; n],
            factor: vec![0.0; n],
            density_adv: vec![0.0; n],
            accel: vec![Vec3::ZERO; n],
            pressure_accel: vec![Vec3::ZERO; n],
            error: vec![0.0; n],
        }
    }

    fn step(&mut self) -> StepStats {
        let VolumeSolver {
            cfg,
            kernel,
            volume,
            boundary,
            grid,
            x,
            v,
            p_rho2,
            p_rho2_v,
            density,
            factor,
            density_adv,
            accel,
            pressure_accel,
            error,
        } = self;
        let (rho0, h) = (cfg.density0, cfg.time_step);
        let threads = lf_sph::par::default_threads();
        let nb = find_neighborhoods(x, &boundary.positions, grid, kernel.radius, threads);
        let p = Particles {
            kernel,
            volume: *volume,
            x,
            xb: &boundary.positions,
            vb: &boundary.volumes,
            nb: &nb,
            threads,
        };
        compute_densities(&p, rho0, density);
        compute_dfsph_factor(&p, factor);
        let divergence = cfg.enable_divergence_solver.then(|| {
            divergence_solve_init(&p, v, h, density_adv, factor, p_rho2_v);
            let mut st = SolveStats {
                eta: cfg.eta_v(h),
                ..Default::default()
            };
            let mut chk = false;
            while (!chk || st.iterations < 1) && st.iterations < cfg.max_iterations_v {
                compute_pressure_accel(&p, p_rho2_v, pressure_accel);
                divergence_solve_update(
                    &p,
                    pressure_accel,
                    density_adv,
                    factor,
                    h,
                    rho0,
                    p_rho2_v,
                    error,
                );
                st.avg_error = average_error(error);
                chk = st.avg_error <= st.eta;
                st.iterations += 1;
            }
            divergence_solve_finish(&p, h, p_rho2_v, factor, pressure_accel, v);
            st
        });
        clear_accelerations(cfg.gravity, accel);
        if cfg.viscosity != 0.0 || cfg.viscosity_boundary != 0.0 {
            viscosity_standard(
                &p,
                v,
                density,
                rho0,
                cfg.viscosity,
                cfg.viscosity_boundary,
                accel,
            );
        }
        if cfg.xsph_fluid != 0.0 || cfg.xsph_boundary != 0.0 {
            xsph(
                &p,
                v,
                density,
                rho0,
                h,
                cfg.xsph_fluid,
                cfg.xsph_boundary,
                accel,
            );
        }
        integrate_velocities(h, accel, v);
        pressure_solve_init(&p, v, density, rho0, h, density_adv, factor, p_rho2);
        let mut pressure = SolveStats {
            eta: cfg.eta(),
            ..Default::default()
        };
        let mut chk = false;
        while (!chk || pressure.iterations < cfg.min_iterations)
            && pressure.iterations < cfg.max_iterations
        {
            compute_pressure_accel(&p, p_rho2, pressure_accel);
            pressure_solve_update(
                &p,
                pressure_accel,
                density_adv,
                factor,
                h,
                rho0,
                p_rho2,
                error,
            );
            pressure.avg_error = average_error(error);
            chk = pressure.avg_error <= pressure.eta;
            pressure.iterations += 1;
        }
        pressure_solve_finish(&p, h, p_rho2, pressure_accel, v);
        integrate_positions(h, v, x);
        StepStats {
            time_step: h,
            divergence,
            pressure,
        }
    }
}

pub(super) fn open_solver_gpu(
    adapter: Option<&str>,
    kind: SolverKind,
) -> Result<Option<Gpu>, String> {
    match kind {
        SolverKind::Gpu => open_gpu(adapter).map(Some),
        SolverKind::Cpu => {
            eprintln!("adapter: none (--solver cpu runs the CPU reference DFSPH)");
            Ok(None)
        }
    }
}

/// Mean and largest iteration counts over a run.
#[derive(Default)]
pub(super) struct Iterations {
    steps: u64,
    pressure: u64,
    pressure_max: u32,
    divergence: u64,
    unconverged: u64,
}

impl Iterations {
    pub(super) fn add(&mut self, s: &StepStats) {
        self.steps += 1;
        self.pressure += s.pressure.iterations as u64;
        self.pressure_max = self.pressure_max.max(s.pressure.iterations);
        self.divergence += s.divergence.map_or(0, |d| d.iterations as u64);
        self.unconverged += !s.converged() as u64;
    }

    pub(super) fn summary(&self) -> String {
        let n = self.steps.max(1) as f64;
        format!(
            "{} steps, pressure iterations {:.1} mean / {} max, divergence {:.1} mean, {} unconverged",
            self.steps,
            self.pressure as f64 / n,
            self.pressure_max,
            self.divergence as f64 / n,
            self.unconverged
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_volume_solver_at_the_paper_volume_is_the_solver() {
        let cfg = DfsphConfig {
            xsph_fluid: 0.01,
            ..Default::default()
        };
        let walls = lf_sph::box_lattice(Vec3::ZERO, Vec3::splat(0.4), 0.025, false);
        let x: Vec<Vec3> = (0..125)
            .map(|i| Vec3::new((i % 5) as f32, (i / 5 % 5) as f32, (i / 25) as f32) * 0.05 + 0.08)
            .collect();
        let v = vec![Vec3::new(0.3, 0.0, 0.1); x.len()];
        let mut a = Solver::new(cfg.clone(), walls.clone(), x.clone(), v.clone());
        let mut b = VolumeSolver::new(cfg, PAPER_VOLUME_FACTOR, walls, x, v);
        for _ in 0..30 {
            assert_eq!(a.step(), b.step());
        }
        assert_eq!(a.positions(), &b.x[..]);
        assert_eq!(a.velocities(), &b.v[..]);
    }
}
