//! The DFSPH solver: configuration (the CConv paper's SPlisHSPlasH settings), fluid state,
//! static Akinci boundary and the step (docs/design/dfsph.md, "One time step") assembled
//! from the stages in [`crate::dfsph`].

use glam::Vec3;

use crate::boundary::StaticBoundary;
use crate::dfsph::*;
use crate::kernel::CubicKernel;
use crate::neighbors::{Neighborhoods, find_neighborhoods};

/// Solver settings. [`DfsphConfig::default`] is the paper's (docs/design/dfsph.md, "The
/// paper's settings").
#[derive(Clone, Debug, PartialEq)]
pub struct DfsphConfig {
    /// Particle radius r (support 4r, volume 0.8·(2r)³).
    pub particle_radius: f32,
    /// Rest density ρ0 (kg/m³).
    pub density0: f32,
    pub gravity: [f32; 3],
    /// The time step without CFL (and the first step's with it).
    pub time_step: f32,
    /// Adaptive step (`cflMethod 1`); `None` = `cflMethod 0` (the paper's).
    pub cfl: Option<Cfl>,
    /// Pressure solve: average density error bound in percent of ρ0.
    pub max_error: f32,
    pub min_iterations: u32,
    pub max_iterations: u32,
    pub enable_divergence_solver: bool,
    /// Divergence solve: bound in percent of ρ0 per second·(1/h).
    pub max_error_v: f32,
    pub max_iterations_v: u32,
    /// XSPH coefficients (0 = off, SPlisHSPlasH's module not enabled).
    pub xsph_fluid: f32,
    pub xsph_boundary: f32,
    /// Standard viscosity ([`viscosity_standard`]) coefficients `viscosity` and
    /// `viscosityBoundary` (0 = off; the paper's runs used Bender & Koschier 2017 instead,
    /// which this crate does not have).
    pub viscosity: f32,
    pub viscosity_boundary: f32,
    /// Becker & Teschner 2007 cohesion / adhesion ([`surface_tension_becker2007`]) `k`,
    /// `k_b` (0 = off; the paper's runs had none, `surfaceTensionMethod 0`).
    pub surface_tension: f32,
    pub surface_tension_boundary: f32,
}

impl Default for DfsphConfig {
    fn default() -> Self {
        DfsphConfig {
            particle_radius: 0.025,
            density0: 1000.0,
            gravity: [0.0, -9.81, 0.0],
            time_step: 0.001,
            cfl: None,
            max_error: 0.01,
            min_iterations: 2,
            max_iterations: 100,
            enable_divergence_solver: true,
            max_error_v: 0.1,
            max_iterations_v: 100,
            xsph_fluid: 0.0,
            xsph_boundary: 0.0,
            viscosity: 0.0,
            viscosity_boundary: 0.0,
            surface_tension: 0.0,
            surface_tension_boundary: 0.0,
        }
    }
}

impl DfsphConfig {
    /// Support radius `4r`.
    pub fn support_radius(&self) -> f32 {
        4.0 * self.particle_radius
    }

    /// Fluid particle volume `0.8·(2r)³` (SPlisHSPlasH `FluidModel::initMasses`).
    pub fn volume(&self) -> f32 {
        let d = 2.0 * self.particle_radius;
        0.8 * d * d * d
    }

    pub fn mass(&self) -> f32 {
        self.volume() * self.density0
    }

    pub fn kernel(&self) -> CubicKernel {
        CubicKernel::for_particle_radius(self.particle_radius)
    }

    /// Pressure solve threshold `η = maxError·0.01·ρ0`.
    pub fn eta(&self) -> f32 {
        self.max_error * 0.01 * self.density0
    }

    /// Divergence solve threshold `η_v = (1/h)·maxErrorV·0.01·ρ0`.
    pub fn eta_v(&self, h: f32) -> f32 {
        (1.0 / h) * self.max_error_v * 0.01 * self.density0
    }
}

/// What one step did: its size and both solvers' iteration counts and final errors.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepStats {
    pub time_step: f32,
    /// `None` with the divergence solver disabled.
    pub divergence: Option<SolveStats>,
    pub pressure: SolveStats,
}

impl StepStats {
    /// Both solves reached their thresholds.
    pub fn converged(&self) -> bool {
        self.pressure.converged() && self.divergence.is_none_or(|d| d.converged())
    }
}

/// Per-particle fields: the state that carries over between steps and the per-step ones,
/// named as SPlisHSPlasH's fields.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Fields {
    pub positions: Vec<Vec3>,
    pub velocities: Vec<Vec3>,
    /// "p / rho^2", stored ·h² between steps (pressure warm start).
    pub p_rho2: Vec<f32>,
    /// "p_v / rho^2", stored ·h between steps (divergence warm start).
    pub p_rho2_v: Vec<f32>,
    /// ρ of the current step (kg/m³).
    pub density: Vec<f32>,
    /// α as left by the last step (·1/h², see `pressure_solve_init`).
    pub factor: Vec<f32>,
    /// "advected density" (last solve's source term).
    pub density_adv: Vec<f32>,
    /// Non-pressure acceleration (gravity + surface tension + viscosity + XSPH).
    pub accel: Vec<Vec3>,
    /// "pressure acceleration" of the last evaluation.
    pub pressure_accel: Vec<Vec3>,
    /// Per-particle solver error (input of the reduction).
    pub error: Vec<f32>,
}

impl Fields {
    fn new(positions: Vec<Vec3>, velocities: Vec<Vec3>) -> Self {
        let n = positions.len();
        assert_eq!(
            velocities.len(),
            n,
            "positions and velocities differ in length"
        );
        Fields {
            positions,
            velocities,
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
}

/// DFSPH with a static Akinci boundary, CPU reference.
pub struct Solver {
    pub config: DfsphConfig,
    kernel: CubicKernel,
    boundary: StaticBoundary,
    /// The fluid particle volume (`DfsphConfig::volume` unless set otherwise).
    volume: f32,
    fields: Fields,
    neighborhoods: Neighborhoods,
    time: f32,
    time_step: f32,
    steps: u64,
    threads: usize,
}

impl Solver {
    /// A solver over fluid particles `positions`/`velocities` and static boundary particles
    /// `boundary` (e.g. [`crate::boundary::sample_boundary`]); computes boundary volumes.
    pub fn new(
        config: DfsphConfig,
        boundary: Vec<Vec3>,
        positions: Vec<Vec3>,
        velocities: Vec<Vec3>,
    ) -> Self {
        let kernel = config.kernel();
        let boundary = StaticBoundary::new(boundary, &kernel);
        Solver {
            time_step: config.time_step,
            volume: config.volume(),
            config,
            kernel,
            boundary,
            fields: Fields::new(positions, velocities),
            neighborhoods: Neighborhoods::default(),
            time: 0.0,
            steps: 0,
            threads: crate::par::default_threads(),
        }
    }

    /// Threads for the neighbour search and the per-particle loops (default: all the
    /// machine offers). The results are the same bits for any count.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// Another fluid particle volume than `DfsphConfig::volume`'s 0.8·(2r)³, e.g.
    /// SPlisHSPlasH 2.19's (2r)³, for a like-for-like comparison with that version.
    pub fn with_fluid_volume(mut self, volume: f32) -> Self {
        self.volume = volume;
        self
    }

    /// The fluid particle volume every stage uses (m³).
    pub fn fluid_volume(&self) -> f32 {
        self.volume
    }

    pub fn positions(&self) -> &[Vec3] {
        &self.fields.positions
    }

    pub fn velocities(&self) -> &[Vec3] {
        &self.fields.velocities
    }

    /// Densities computed at the start of the last step (positions before its move).
    pub fn densities(&self) -> &[f32] {
        &self.fields.density
    }

    pub fn fields(&self) -> &Fields {
        &self.fields
    }

    pub fn boundary(&self) -> &StaticBoundary {
        &self.boundary
    }

    pub fn kernel(&self) -> &CubicKernel {
        &self.kernel
    }

    /// The neighbour lists of the last step.
    pub fn neighborhoods(&self) -> &Neighborhoods {
        &self.neighborhoods
    }

    /// Simulated time (f32 like SPlisHSPlasH's `TimeManager`).
    pub fn time(&self) -> f32 {
        self.time
    }

    /// The size the next step starts with (the last step's with CFL).
    pub fn time_step(&self) -> f32 {
        self.time_step
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// One DFSPH step (`TimeStepDFSPH::step`).
    pub fn step(&mut self) -> StepStats {
        let cfg = &self.config;
        let rho0 = cfg.density0;
        let mut h = self.time_step;
        let f = &mut self.fields;
        self.neighborhoods = find_neighborhoods(
            &f.positions,
            &self.boundary.positions,
            &self.boundary.grid,
            self.kernel.radius,
            self.threads,
        );
        let p = Particles {
            kernel: &self.kernel,
            volume: self.volume,
            x: &f.positions,
            xb: &self.boundary.positions,
            vb: &self.boundary.volumes,
            nb: &self.neighborhoods,
            threads: self.threads,
        };

        compute_densities(&p, rho0, &mut f.density);
        compute_dfsph_factor(&p, &mut f.factor);

        let divergence = cfg.enable_divergence_solver.then(|| {
            divergence_solve_init(
                &p,
                &f.velocities,
                h,
                &mut f.density_adv,
                &mut f.factor,
                &mut f.p_rho2_v,
            );
            let eta = cfg.eta_v(h);
            let mut stats = SolveStats {
                eta,
                ..Default::default()
            };
            let mut chk = false;
            while (!chk || stats.iterations < 1) && stats.iterations < cfg.max_iterations_v {
                compute_pressure_accel(&p, &f.p_rho2_v, &mut f.pressure_accel);
                divergence_solve_update(
                    &p,
                    &f.pressure_accel,
                    &f.density_adv,
                    &f.factor,
                    h,
                    rho0,
                    &mut f.p_rho2_v,
                    &mut f.error,
                );
                stats.avg_error = average_error(&f.error);
                chk = stats.avg_error <= eta;
                stats.iterations += 1;
            }
            divergence_solve_finish(
                &p,
                h,
                &mut f.p_rho2_v,
                &mut f.factor,
                &mut f.pressure_accel,
                &mut f.velocities,
            );
            stats
        });

        // SPlisHSPlasH's order (`computeNonPressureForces`): surface tension, viscosity,
        // XSPH.
        clear_accelerations(Vec3::from(cfg.gravity), &mut f.accel);
        if cfg.surface_tension != 0.0 || cfg.surface_tension_boundary != 0.0 {
            surface_tension_becker2007(
                &p,
                rho0,
                cfg.particle_radius,
                cfg.surface_tension,
                cfg.surface_tension_boundary,
                &mut f.accel,
            );
        }
        if cfg.viscosity != 0.0 || cfg.viscosity_boundary != 0.0 {
            viscosity_standard(
                &p,
                &f.velocities,
                &f.density,
                rho0,
                cfg.viscosity,
                cfg.viscosity_boundary,
                &mut f.accel,
            );
        }
        if cfg.xsph_fluid != 0.0 || cfg.xsph_boundary != 0.0 {
            xsph(
                &p,
                &f.velocities,
                &f.density,
                rho0,
                h,
                cfg.xsph_fluid,
                cfg.xsph_boundary,
                &mut f.accel,
            );
        }
        if let Some(cfl) = &cfg.cfl {
            h = cfl_time_step(cfl, cfg.particle_radius, h, &f.velocities, &f.accel);
        }
        integrate_velocities(h, &f.accel, &mut f.velocities);

        pressure_solve_init(
            &p,
            &f.velocities,
            &f.density,
            rho0,
            h,
            &mut f.density_adv,
            &mut f.factor,
            &mut f.p_rho2,
        );
        let eta = cfg.eta();
        let mut pressure = SolveStats {
            eta,
            ..Default::default()
        };
        let mut chk = false;
        while (!chk || pressure.iterations < cfg.min_iterations)
            && pressure.iterations < cfg.max_iterations
        {
            compute_pressure_accel(&p, &f.p_rho2, &mut f.pressure_accel);
            pressure_solve_update(
                &p,
                &f.pressure_accel,
                &f.density_adv,
                &f.factor,
                h,
                rho0,
                &mut f.p_rho2,
                &mut f.error,
            );
            pressure.avg_error = average_error(&f.error);
            chk = pressure.avg_error <= eta;
            pressure.iterations += 1;
        }
        pressure_solve_finish(
            &p,
            h,
            &mut f.p_rho2,
            &mut f.pressure_accel,
            &mut f.velocities,
        );

        integrate_positions(h, &f.velocities, &mut f.positions);
        self.time += h;
        self.time_step = h;
        self.steps += 1;
        StepStats {
            time_step: h,
            divergence,
            pressure,
        }
    }
}
