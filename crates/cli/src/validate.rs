//! `lf validate`: physical checks of the DFSPH ground truth, and `lf bench-sph`: its speed
//! side by side with SPlisHSPlasH.
//!
//! - `lf validate dam-break`: a water column (Martin & Moyce's n² = 2: width a,
//!   height 2a) released against the end wall of a tank; the surge front Z = x/a against
//!   T = t·sqrt(2g/a), compared with the experiment ([`MARTIN_MOYCE`]).
//! - `lf validate example`: the CConv paper's example scene run by our solver and by
//!   SPlisHSPlasH 2.19 (`../shared/peers/sph_reference.py`) with the paper's settings:
//!   centre of mass, kinetic energy, mean density and the mean nearest-particle distance
//!   per frame.
//! - `lf bench-sph`: wall seconds per simulated second on the example scene, our CPU and
//!   GPU solvers and SPlisHSPlasH in one command, and the ratios.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use glam::{DVec3, Vec3};
use lf_gpu::Gpu;
use lf_scene::{BoxFaces, Mesh, Scene};
use lf_sph::{
    CubicKernel, DfsphConfig, GpuSolver, Particles, SolveStats, Solver, StaticBoundary, StepStats,
    UniformGrid, average_error, clear_accelerations, compute_densities, compute_dfsph_factor,
    compute_pressure_accel, divergence_solve_finish, divergence_solve_init,
    divergence_solve_update, find_neighborhoods, integrate_positions, integrate_velocities,
    pressure_solve_finish, pressure_solve_init, pressure_solve_update, sample_boundary,
    viscosity_standard, xsph,
};
use serde_json::{Value, json};

use crate::{CliResult, fixture, open_gpu, workspace_path};

const G: f64 = 9.81;

/// Martin & Moyce (1952), "Part IV. An experimental study of the collapse of liquid
/// columns on a rigid horizontal plane", Phil. Trans. R. Soc. Lond. A 244, 312–324,
/// doi:10.1098/rsta.1952.0006: surge front Z = x/a (from the back wall; Z = 1 at release)
/// against T = t·sqrt(2g/a) for the square column n² = 2 (height 2a), a = 2¼ in.
/// Pairs (T, Z) as tabulated from the paper's Tables 2 and 6 in the Ocellaris CFD code
/// (`TormodLandet/Ocellaris`, `scripts/plot_dam_break.py`); PySPH's digitisation of the
/// paper's Figure 3 (`pypr/pysph`, `pysph/examples/db_exp_data.py`, `mm_data_2`) agrees
/// with them to |ΔZ| ≲ 0.05.
pub const MARTIN_MOYCE: [(f64, f64); 15] = [
    (0.41, 1.11),
    (0.84, 1.22),
    (1.19, 1.44),
    (1.43, 1.67),
    (1.63, 1.89),
    (1.83, 2.11),
    (1.98, 2.33),
    (2.20, 2.56),
    (2.32, 2.78),
    (2.51, 3.00),
    (2.65, 3.22),
    (2.83, 3.44),
    (2.98, 3.67),
    (3.11, 3.89),
    (3.33, 4.11),
];

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    job: Job,
}

#[derive(clap::Subcommand)]
enum Job {
    /// Dam break: the surge front against Martin & Moyce (1952).
    DamBreak(DamBreakArgs),
    /// The CConv example scene side by side with SPlisHSPlasH 2.19.
    Example(ExampleArgs),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SolverKind {
    /// The CPU reference DFSPH (`lf_sph::Solver`).
    Cpu,
    /// The wgpu DFSPH (`lf_sph::GpuSolver`) on the adapter `--adapter` picks.
    Gpu,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ViscosityMethod {
    None,
    /// SPlisHSPlasH's "Standard" viscosity (kinematic viscosity ν in m²/s).
    Standard,
    /// The XSPH velocity filter (coefficient c).
    Xsph,
}

/// Non-pressure forces. SPlisHSPlasH's runs for the paper used Bender & Koschier 2017 with
/// viscosity 0.01, which we do not have; the standard viscosity is its closest stand-in
/// (both take a kinematic viscosity and damp the relative velocity of neighbours).
#[derive(clap::Args, Clone)]
pub struct ViscosityArgs {
    #[arg(long, value_enum, default_value_t = ViscosityMethod::Standard)]
    viscosity_method: ViscosityMethod,
    /// ν (m²/s) for `standard`, c for `xsph`.
    #[arg(long, default_value_t = 0.01)]
    viscosity: f32,
}

impl ViscosityArgs {
    fn apply(&self, cfg: &mut DfsphConfig) {
        match self.viscosity_method {
            ViscosityMethod::None => {}
            ViscosityMethod::Standard => cfg.viscosity = self.viscosity,
            ViscosityMethod::Xsph => cfg.xsph_fluid = self.viscosity,
        }
    }

    fn describe(&self) -> String {
        match self.viscosity_method {
            ViscosityMethod::None => "no viscosity".into(),
            ViscosityMethod::Standard => format!("standard viscosity ν = {}", self.viscosity),
            ViscosityMethod::Xsph => format!("XSPH c = {}", self.viscosity),
        }
    }
}

pub fn run(adapter: Option<&str>, a: Args) -> CliResult {
    match a.job {
        Job::DamBreak(a) => dam_break(adapter, a),
        Job::Example(a) => example(adapter, a),
    }
}

// ---------------------------------------------------------------------------------------
// Solvers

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
const SPLISHSPLASH_219_VOLUME_FACTOR: f32 = 1.0;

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

fn open_solver_gpu(adapter: Option<&str>, kind: SolverKind) -> Result<Option<Gpu>, String> {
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
struct Iterations {
    steps: u64,
    pressure: u64,
    pressure_max: u32,
    divergence: u64,
    unconverged: u64,
}

impl Iterations {
    fn add(&mut self, s: &StepStats) {
        self.steps += 1;
        self.pressure += s.pressure.iterations as u64;
        self.pressure_max = self.pressure_max.max(s.pressure.iterations);
        self.divergence += s.divergence.map_or(0, |d| d.iterations as u64);
        self.unconverged += !s.converged() as u64;
    }

    fn summary(&self) -> String {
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

// ---------------------------------------------------------------------------------------
// Dam break

#[derive(clap::Args)]
pub struct DamBreakArgs {
    /// Column width a in m (height 2a, Martin & Moyce's n² = 2).
    #[arg(long, default_value_t = 0.2)]
    a: f64,
    /// Column (and tank) depth along z in m: a slab, thin against a.
    #[arg(long, default_value_t = 0.1)]
    depth: f64,
    /// Particle radius r in m (fluid spacing 2r, support 4r).
    #[arg(long, default_value_t = 0.01)]
    particle_radius: f64,
    /// Tank length in units of a (the front reaches Z ≈ 4.1 at the last data point).
    #[arg(long, default_value_t = 6.0)]
    length: f64,
    /// DFSPH time step in s (fixed, as the paper's data).
    #[arg(long, default_value_t = 0.001)]
    time_step: f32,
    #[arg(long, value_enum, default_value_t = SolverKind::Cpu)]
    solver: SolverKind,
    #[command(flatten)]
    viscosity: DamBreakViscosity,
    /// Exit with an error when the mean relative front error |ΔZ|/Z (front = farthest
    /// particle + r) exceeds this.
    #[arg(long)]
    max_mean_error: Option<f64>,
}

/// Water's viscosity is negligible here; the default runs without any.
#[derive(clap::Args)]
struct DamBreakViscosity {
    #[arg(long, value_enum, default_value_t = ViscosityMethod::None)]
    viscosity_method: ViscosityMethod,
    #[arg(long, default_value_t = 0.0)]
    viscosity: f32,
}

/// Linear interpolation of `(t, y)` samples (ascending t) at `t`.
fn interpolate(samples: &[(f64, f64)], t: f64) -> Option<f64> {
    let k = samples.partition_point(|s| s.0 < t);
    if k == 0 || k == samples.len() {
        return samples
            .get(k.min(samples.len().saturating_sub(1)))
            .filter(|s| (s.0 - t).abs() < 1e-12)
            .map(|s| s.1);
    }
    let (a, b) = (samples[k - 1], samples[k]);
    Some(a.1 + (b.1 - a.1) * (t - a.0) / (b.0 - a.0))
}

/// The `q` quantile (0..1) of `v` (nearest rank).
fn quantile(v: &mut [f32], q: f64) -> f32 {
    v.sort_by(f32::total_cmp);
    let k = ((v.len() as f64 - 1.0) * q).round() as usize;
    v[k.min(v.len() - 1)]
}

fn dam_break(adapter: Option<&str>, a: DamBreakArgs) -> CliResult {
    let r = a.particle_radius;
    let d = 2.0 * r;
    for (flag, v) in [
        ("--a", a.a),
        ("--depth", a.depth),
        ("--particle-radius", r),
        ("--length", a.length),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(format!("{flag} must be a positive number, got {v}"));
        }
    }
    let (nx, nz) = ((a.a / d).round() as usize, (a.depth / d).round() as usize);
    let ny = 2 * nx;
    if nx < 2 || nz < 1 {
        return Err(format!(
            "--a {} and --depth {} give fewer than 2×1 particles at spacing 2r = {d}",
            a.a, a.depth
        ));
    }
    // The column fills [0, a] × [0, 2a] × [0, depth] (particle centres at (k + ½)·2r);
    // the walls lie r outside it, as the fluid's lattice would continue.
    let a_eff = nx as f64 * d;
    let depth = nz as f64 * d;
    let mut x = Vec::with_capacity(nx * ny * nz);
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                x.push((DVec3::new(i as f64, j as f64, k as f64) * d + DVec3::splat(r)).as_vec3());
            }
        }
    }
    let length = a.length * a_eff;
    let tank = Mesh::cuboid(
        DVec3::splat(-r),
        DVec3::new(length, 2.5 * a_eff, depth + r),
        BoxFaces {
            bottom: true,
            top: false,
        },
    );
    let walls = sample_boundary(&tank, r as f32, 1);
    let mut cfg = DfsphConfig {
        particle_radius: r as f32,
        time_step: a.time_step,
        ..DfsphConfig::default()
    };
    ViscosityArgs {
        viscosity_method: a.viscosity.viscosity_method,
        viscosity: a.viscosity.viscosity,
    }
    .apply(&mut cfg);
    let t_scale = (2.0 * G / a_eff).sqrt();
    let t_end = MARTIN_MOYCE.last().unwrap().0 / t_scale;
    let gpu = open_solver_gpu(adapter, a.solver)?;
    println!(
        "dam break: column a = {a_eff:.3} m × 2a × {depth:.3} m ({nx}×{ny}×{nz} = {} particles, \
         r = {r}), tank {length:.3} m long, {} wall particles; dt = {}, {}; {:.3} s = T {:.2}",
        x.len(),
        walls.len(),
        a.time_step,
        match a.viscosity.viscosity_method {
            ViscosityMethod::None => "no viscosity".to_string(),
            _ => format!(
                "{:?} viscosity {}",
                a.viscosity.viscosity_method, a.viscosity.viscosity
            ),
        },
        t_end,
        MARTIN_MOYCE.last().unwrap().0
    );
    let n = x.len();
    let mut solver = Dfsph::new(
        gpu.as_ref(),
        cfg,
        PAPER_VOLUME_FACTOR,
        walls,
        x,
        vec![Vec3::ZERO; n],
    )?;
    let front = |x: &[Vec3]| -> (f64, f64) {
        let mut xs: Vec<f32> = x.iter().map(|p| p.x).collect();
        let max = xs.iter().copied().fold(f32::MIN, f32::max);
        let p99 = quantile(&mut xs, 0.99);
        ((max as f64 + r) / a_eff, (p99 as f64 + r) / a_eff)
    };
    let (x0, _) = solver.state();
    let f0 = front(&x0);
    let (mut zmax, mut z99) = (vec![(0.0, f0.0)], vec![(0.0, f0.1)]);
    let mut t = 0.0f64;
    let mut its = Iterations::default();
    let started = Instant::now();
    while t < t_end + a.time_step as f64 {
        let s = solver.step()?;
        its.add(&s);
        t += s.time_step as f64;
        let (x, _) = solver.state();
        if x.iter().any(|p| !p.is_finite()) {
            return Err(format!("non-finite particle at t = {t:.4} s"));
        }
        let f = front(&x);
        zmax.push((t * t_scale, f.0));
        z99.push((t * t_scale, f.1));
    }
    let wall = started.elapsed().as_secs_f64();
    println!("solver: {} in {wall:.1} s", its.summary());
    println!(
        "Martin & Moyce (1952), n² = 2: front Z = x/a vs T = t·sqrt(2g/a); \
         Z_max = (farthest particle + r)/a, Z_p99 = (99th percentile of x + r)/a"
    );
    println!("    T    Z_exp   Z_max  error    Z_p99  error");
    let (mut sum_max, mut sum_99, mut worst_max) = (0.0, 0.0, 0.0f64);
    for &(tt, z) in &MARTIN_MOYCE {
        let m = interpolate(&zmax, tt).ok_or("front series too short")?;
        let p = interpolate(&z99, tt).ok_or("front series too short")?;
        let (em, ep) = ((m - z) / z, (p - z) / z);
        sum_max += em.abs();
        sum_99 += ep.abs();
        worst_max = worst_max.max(em.abs());
        println!(
            "  {tt:4.2}  {z:5.2}   {m:5.2}  {:+5.1}%   {p:5.2}  {:+5.1}%",
            100.0 * em,
            100.0 * ep
        );
    }
    let k = MARTIN_MOYCE.len() as f64;
    let mean_max = sum_max / k;
    println!(
        "mean |ΔZ|/Z: Z_max {:.1}% (largest {:.1}%), Z_p99 {:.1}%",
        100.0 * mean_max,
        100.0 * worst_max,
        100.0 * sum_99 / k
    );
    match a.max_mean_error {
        Some(bound) if mean_max.is_nan() || mean_max > bound => Err(format!(
            "mean front error {:.1}% exceeds --max-mean-error {:.1}%",
            100.0 * mean_max,
            100.0 * bound
        )),
        _ => Ok(()),
    }
}

// ---------------------------------------------------------------------------------------
// The example scene against SPlisHSPlasH

#[derive(clap::Args)]
pub struct ExampleArgs {
    /// Scene JSON (CConv format) with one wall and fluids present at frame 0.
    #[arg(long, default_value_os_t = workspace_path("assets/scenes/example.json"))]
    scene: PathBuf,
    /// Simulated seconds.
    #[arg(long, default_value_t = 2.0)]
    seconds: f64,
    /// Python with pysplishsplash (see ../shared/peers/setup.sh); runs
    /// `../shared/peers/sph_reference.py` on the scene.
    #[arg(long, env = "LF_PEERS_PYTHON")]
    peer_python: Option<PathBuf>,
    /// An `.npz` that `sph_reference.py` wrote for this scene, instead of running it (still
    /// needs --peer-python to read it; `--keep-peer` writes one).
    #[arg(long)]
    peer_npz: Option<PathBuf>,
    /// Keep the peer's `.npz` here.
    #[arg(long)]
    keep_peer: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = SolverKind::Cpu)]
    solver: SolverKind,
    #[command(flatten)]
    viscosity: ViscosityArgs,
    /// Fluid particle volume over (2r)³: 0.8 is lf_sph's and SPlisHSPlasH 2.4.0's (the
    /// paper's data), 1.0 is SPlisHSPlasH 2.19's (then the stages run under a copy of the
    /// solver's step loop, CPU only).
    #[arg(long, default_value_t = PAPER_VOLUME_FACTOR)]
    volume_factor: f32,
    /// The peer's Bender & Koschier 2017 viscosity (the paper's: 0.01; 0 = none, for a
    /// like-for-like run against `--viscosity-method none`).
    #[arg(long, default_value_t = 0.01)]
    peer_viscosity: f64,
    /// Print every k-th frame (the summary covers all).
    #[arg(long, default_value_t = 5)]
    every: usize,
}

const FPS: f64 = 50.0;

/// The peer's scene JSON (`sph_reference.py`'s format) for a CConv scene file.
fn peer_scene(scene: &Path, viscosity: f64) -> Result<Value, String> {
    let text = std::fs::read_to_string(scene).map_err(|e| format!("{}: {e}", scene.display()))?;
    let js = lf_scene::parse_scene_json(&text, scene).map_err(|e| e.to_string())?;
    let base = scene.parent().unwrap_or(Path::new("."));
    let abs = |p: &str| {
        let p = base.join(p);
        std::fs::canonicalize(&p).map_err(|e| format!("{}: {}: {e}", scene.display(), p.display()))
    };
    let [wall] = js.walls.as_slice() else {
        return Err(format!(
            "{}: walls: the SPlisHSPlasH peer takes exactly one wall, got {}",
            scene.display(),
            js.walls.len()
        ));
    };
    if wall.translation != [0.0; 3] {
        return Err(format!(
            "{}: walls[0].translation: the peer's box is not translated, expected [0, 0, 0]",
            scene.display()
        ));
    }
    let mut fluids = Vec::new();
    for (i, f) in js.fluids.iter().enumerate() {
        if (f.start, f.stop) != (0, 1) {
            return Err(format!(
                "{}: fluids[{i}]: emitters are not supported, expected start 0, stop 1",
                scene.display()
            ));
        }
        fluids.push(json!({
            "obj": abs(&f.path)?,
            "translation": f.translation,
            "velocity": f.velocity,
        }));
    }
    Ok(json!({
        "box": abs(&wall.path)?,
        "fluids": fluids,
        "viscosity": viscosity,
        "density": 1000,
    }))
}

/// The system's libGLdispatch, which pysplishsplash needs preloaded (peers README).
fn gl_dispatch() -> Option<String> {
    let o = Command::new("ldconfig").arg("-p").output().ok()?;
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .find(|l| l.contains("libGLdispatch.so.0"))
        .and_then(|l| l.split_whitespace().last().map(str::to_string))
}

/// Runs `sph_reference.py` on `scene` for `seconds` and writes its `.npz` to `out`;
/// returns its `s_per_sim_second`.
fn run_peer(
    python: &Path,
    scene: &Path,
    viscosity: f64,
    seconds: f64,
    out: &Path,
) -> Result<f64, String> {
    let dir = std::env::temp_dir().join(format!("lf-validate-peer-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let scene_json = dir.join("scene.json");
    let js = peer_scene(scene, viscosity)?;
    std::fs::write(&scene_json, serde_json::to_string_pretty(&js).unwrap())
        .map_err(|e| format!("{}: {e}", scene_json.display()))?;
    let script = fixture::shared("peers/sph_reference.py");
    let mut cmd = Command::new(python);
    cmd.arg(&script)
        .arg(&scene_json)
        .arg(out)
        .args(["--seconds", &seconds.to_string()]);
    if std::env::var_os("LD_PRELOAD").is_none()
        && let Some(lib) = gl_dispatch()
    {
        cmd.env("LD_PRELOAD", lib);
    }
    eprintln!(
        "peer: {} {} ({seconds} s; SPlisHSPlasH prints its own progress)",
        script.display(),
        scene_json.display()
    );
    let o = cmd
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    let _ = std::fs::remove_dir_all(&dir);
    let text = String::from_utf8_lossy(&o.stdout);
    if !o.status.success() {
        return Err(format!(
            "{} failed ({}): {}{}",
            script.display(),
            o.status,
            text,
            String::from_utf8_lossy(&o.stderr)
        ));
    }
    eprintln!("peer: {}", text.trim());
    text.split_whitespace()
        .find_map(|t| t.strip_prefix("s_per_sim_second="))
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| format!("no s_per_sim_second in the peer's output: {text}"))
}

/// The peer's frames: positions and velocities per frame, and its wall seconds.
struct PeerRun {
    positions: Vec<Vec<Vec3>>,
    velocities: Vec<Vec<Vec3>>,
    wall_seconds: f64,
}

/// Reads `sph_reference.py`'s `.npz` through the peer's numpy (raw little-endian f32).
fn read_peer(python: &Path, npz: &Path) -> Result<PeerRun, String> {
    let dir = std::env::temp_dir().join(format!("lf-validate-npz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let code = "import sys, numpy as np\n\
                d = np.load(sys.argv[1])\n\
                d['pos'].astype('<f4').tofile(sys.argv[2] + '/pos')\n\
                d['vel'].astype('<f4').tofile(sys.argv[2] + '/vel')\n\
                print(d['pos'].shape[0], d['pos'].shape[1], float(d['wall_seconds']))\n";
    let o = Command::new(python)
        .args(["-c", code])
        .arg(npz)
        .arg(&dir)
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    let read = |name: &str| -> Result<Vec<f32>, String> {
        let p = dir.join(name);
        let b = std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))?;
        Ok(b.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    };
    let result = (|| {
        if !o.status.success() {
            return Err(format!(
                "cannot read {}: {}",
                npz.display(),
                String::from_utf8_lossy(&o.stderr)
            ));
        }
        let text = String::from_utf8_lossy(&o.stdout);
        let w: Vec<&str> = text.split_whitespace().collect();
        let [frames, n, wall] = w.as_slice() else {
            return Err(format!(
                "unexpected reply reading {}: {text}",
                npz.display()
            ));
        };
        let (frames, n): (usize, usize) = (frames.parse().unwrap(), n.parse().unwrap());
        let split = |f: Vec<f32>| -> Vec<Vec<Vec3>> {
            f.chunks_exact(3 * n)
                .map(|fr| fr.chunks_exact(3).map(Vec3::from_slice).collect())
                .collect()
        };
        let (pos, vel) = (split(read("pos")?), split(read("vel")?));
        if pos.len() != frames || vel.len() != frames {
            return Err(format!("{}: truncated arrays", npz.display()));
        }
        Ok(PeerRun {
            positions: pos,
            velocities: vel,
            wall_seconds: wall.parse().unwrap_or(f64::NAN),
        })
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// Mean density of `x` by our `compute_densities` (cubic kernel, Akinci boundary of
/// `boundary` with its volumes): the same function for both runs' particles.
struct DensityProbe {
    kernel: CubicKernel,
    volume: f32,
    density0: f32,
    boundary: StaticBoundary,
    grid: UniformGrid,
}

impl DensityProbe {
    /// Fluid particle volume `factor·(2r)³`.
    fn new(cfg: &DfsphConfig, factor: f32, boundary: Vec<Vec3>) -> Self {
        let kernel = cfg.kernel();
        let grid = UniformGrid::new(&boundary, kernel.radius);
        let d = 2.0 * cfg.particle_radius;
        DensityProbe {
            boundary: StaticBoundary::new(boundary, &kernel),
            grid,
            kernel,
            volume: factor * d * d * d,
            density0: cfg.density0,
        }
    }

    fn mean(&self, x: &[Vec3]) -> f64 {
        let threads = lf_sph::par::default_threads();
        let nb = find_neighborhoods(
            x,
            &self.boundary.positions,
            &self.grid,
            self.kernel.radius,
            threads,
        );
        let p = Particles {
            kernel: &self.kernel,
            volume: self.volume,
            x,
            xb: &self.boundary.positions,
            vb: &self.boundary.volumes,
            nb: &nb,
            threads,
        };
        let mut rho = vec![0.0; x.len()];
        compute_densities(&p, self.density0, &mut rho);
        rho.iter().map(|&r| r as f64).sum::<f64>() / rho.len().max(1) as f64
    }
}

fn centre_of_mass(x: &[Vec3]) -> DVec3 {
    x.iter().map(|p| p.as_dvec3()).sum::<DVec3>() / x.len().max(1) as f64
}

/// The largest particle speed, m/s.
fn max_speed(v: &[Vec3]) -> f32 {
    v.iter().map(|v| v.length()).fold(0.0, f32::max)
}

fn kinetic_energy(mass: f64, v: &[Vec3]) -> f64 {
    0.5 * mass * v.iter().map(|v| v.as_dvec3().length_squared()).sum::<f64>()
}

fn to_arrays(x: &[Vec3]) -> Vec<[f32; 3]> {
    x.iter().map(|p| p.to_array()).collect()
}

/// The example scene's particles as our solver sees them.
/// Boundary positions, fluid positions, fluid velocities.
type SceneParticles = (Vec<Vec3>, Vec<Vec3>, Vec<Vec3>);

pub(crate) fn example_particles(scene: &Path) -> Result<SceneParticles, String> {
    let s = Scene::load(scene).map_err(|e| e.to_string())?;
    if s.has_emitters() {
        return Err(format!(
            "{}: emitters are not supported here",
            scene.display()
        ));
    }
    let v3 = |v: &[[f32; 3]]| v.iter().map(|&p| Vec3::from_array(p)).collect::<Vec<_>>();
    let fluid = s.initial_fluid();
    // As `lf generate`: at SOLVER_BOUNDARY_SAMPLING 1 the solver's wall particles are the
    // network's boundary points.
    let boundary = if lf_sph::boundary::SOLVER_BOUNDARY_SAMPLING == 1.0 {
        v3(&s.boundary().positions)
    } else {
        let mut b = Vec::new();
        for (i, w) in s.walls.iter().enumerate() {
            let t = Vec3::from_array(w.translation);
            let sampled = sample_boundary(&w.mesh, s.particle_radius as f32, i as u64);
            b.extend(sampled.into_iter().map(|p| p + t));
        }
        b
    };
    Ok((boundary, v3(&fluid.positions), v3(&fluid.velocities)))
}

fn example(adapter: Option<&str>, a: ExampleArgs) -> CliResult {
    let python = a.peer_python.clone().ok_or(
        "--peer-python (or LF_PEERS_PYTHON) is needed: the peer's python with pysplishsplash",
    )?;
    if !(a.seconds.is_finite() && a.seconds > 0.0) {
        return Err(format!("--seconds must be positive, got {}", a.seconds));
    }
    let every = a.every.max(1);
    let (boundary, x, v) = example_particles(&a.scene)?;
    let mut cfg = DfsphConfig::default();
    a.viscosity.apply(&mut cfg);
    let gpu = open_solver_gpu(adapter, a.solver)?;

    // The peer first (or its saved run), so a broken venv fails before our run.
    let npz = match (&a.peer_npz, &a.keep_peer) {
        (Some(p), _) => p.clone(),
        (None, Some(k)) => k.clone(),
        (None, None) => {
            std::env::temp_dir().join(format!("lf-validate-peer-{}.npz", std::process::id()))
        }
    };
    if a.peer_npz.is_none() {
        run_peer(&python, &a.scene, a.peer_viscosity, a.seconds, &npz)?;
    }
    let peer = read_peer(&python, &npz);
    if a.peer_npz.is_none() && a.keep_peer.is_none() {
        let _ = std::fs::remove_file(&npz);
    }
    let peer = peer?;
    let frames = (a.seconds * FPS + 1e-9).floor() as usize;
    if peer.positions.len() < frames + 1 {
        return Err(format!(
            "the peer has {} frames, expected {} (frame 0 and {} s at {FPS} fps)",
            peer.positions.len(),
            frames + 1,
            a.seconds
        ));
    }
    if peer.positions[0].len() != x.len() {
        eprintln!(
            "note: SPlisHSPlasH sampled {} fluid particles, we have {}",
            peer.positions[0].len(),
            x.len()
        );
    }

    println!(
        "example: {} ({} fluid, {} boundary particles), {} s; ours: DFSPH dt 0.001, \
         maxError 0.01%, maxErrorV 0.1%, {}, fluid volume {}·(2r)³; SPlisHSPlasH 2.19: same \
         DFSPH settings, Bender & Koschier 2017 viscosity {}{}, volume (2r)³, its own Akinci \
         boundary sampling",
        a.scene.display(),
        x.len(),
        boundary.len(),
        a.seconds,
        a.viscosity.describe(),
        a.volume_factor,
        a.peer_viscosity,
        if a.peer_npz.is_some() {
            " (as --peer-viscosity says: the --peer-npz file does not record it)"
        } else {
            ""
        }
    );
    // Each run's density and kinetic energy with its own particle volume and mass.
    let probe = DensityProbe::new(&cfg, a.volume_factor, boundary.clone());
    let peer_probe = DensityProbe::new(&cfg, SPLISHSPLASH_219_VOLUME_FACTOR, boundary.clone());
    let d3 = (2.0 * cfg.particle_radius as f64).powi(3) * cfg.density0 as f64;
    let (mass, peer_mass) = (
        a.volume_factor as f64 * d3,
        SPLISHSPLASH_219_VOLUME_FACTOR as f64 * d3,
    );
    let steps_per_frame = (1.0 / (FPS * cfg.time_step as f64)).round() as usize;
    let mut solver = Dfsph::new(gpu.as_ref(), cfg, a.volume_factor, boundary, x, v)?;
    let mut its = Iterations::default();
    println!(
        "frame     t   com_y ours  com_y peer  |Δcom| m   KE ours J  KE peer J  ΔKE/KE_max  \
         ρ̄ ours   ρ̄ peer   Δρ̄/ρ0   nearest m  v_max ours  v_max peer"
    );
    #[derive(Default)]
    struct Worst {
        com: f64,
        ke: f64,
        rho: f64,
        nearest_sum: f64,
        nearest_max: f64,
        /// The fastest particle's speed and its frame, ours and the peer's.
        speed: (f32, usize),
        peer_speed: (f32, usize),
    }
    let mut w = Worst::default();
    let ke_max = peer
        .velocities
        .iter()
        .take(frames + 1)
        .map(|v| kinetic_energy(peer_mass, v))
        .fold(0.0, f64::max);
    let mut wall = 0.0;
    for k in 0..=frames {
        if k > 0 {
            let t0 = Instant::now();
            for _ in 0..steps_per_frame {
                its.add(&solver.step()?);
            }
            wall += t0.elapsed().as_secs_f64();
        }
        let (xo, vo) = solver.state();
        let (xp, vp) = (&peer.positions[k], &peer.velocities[k]);
        let (co, cp) = (centre_of_mass(&xo), centre_of_mass(xp));
        let (ko, kp) = (kinetic_energy(mass, &vo), kinetic_energy(peer_mass, vp));
        let (ro, rp) = (probe.mean(&xo), peer_probe.mean(xp));
        let nearest = lf_sim::reference::mean_nearest_distance(&to_arrays(xp), &to_arrays(&xo));
        let dcom = (co - cp).length();
        let dke = (ko - kp) / ke_max;
        let drho = (ro - rp) / 1000.0;
        w.com = w.com.max(dcom);
        w.ke = w.ke.max(dke.abs());
        w.rho = w.rho.max(drho.abs());
        w.nearest_sum += nearest;
        w.nearest_max = w.nearest_max.max(nearest);
        let (so, sp) = (max_speed(&vo), max_speed(vp));
        if so > w.speed.0 {
            w.speed = (so, k);
        }
        if sp > w.peer_speed.0 {
            w.peer_speed = (sp, k);
        }
        if k % every == 0 || k == frames {
            println!(
                "{k:>5}  {:4.2}  {:10.4}  {:10.4}  {dcom:9.2e}  {ko:10.3}  {kp:9.3}  {:+9.2}%  \
                 {ro:7.1}  {rp:7.1}  {:+6.2}%  {nearest:9.2e}  {so:10.2}  {sp:10.2}",
                k as f64 / FPS,
                co.y,
                cp.y,
                100.0 * dke,
                100.0 * drho
            );
        }
    }
    println!("ours: {} in {wall:.1} s", its.summary());
    println!(
        "over {} frames: max |Δcom| {:.3} m, max |ΔKE| {:.1}% of the peak KE ({ke_max:.2} J), \
         max |Δρ̄| {:.2}% of ρ0, mean nearest-particle distance {:.4} m (max {:.4} m); \
         fastest particle ours {:.2} m/s (frame {}), peer {:.2} m/s (frame {})",
        frames + 1,
        w.com,
        100.0 * w.ke,
        100.0 * w.rho,
        w.nearest_sum / (frames + 1) as f64,
        w.nearest_max,
        w.speed.0,
        w.speed.1,
        w.peer_speed.0,
        w.peer_speed.1
    );
    println!(
        "wall s per simulated s: ours {:.1}, SPlisHSPlasH {:.1} (this run)",
        wall / a.seconds,
        peer.wall_seconds / ((peer.positions.len() - 1) as f64 / FPS)
    );
    Ok(())
}

// ---------------------------------------------------------------------------------------
// bench-sph

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Scene JSON (CConv format).
    #[arg(long, default_value_os_t = workspace_path("assets/scenes/example.json"))]
    scene: PathBuf,
    /// Simulated seconds per run.
    #[arg(long, default_value_t = 1.0)]
    seconds: f64,
    /// Python with pysplishsplash; without it only our solvers run.
    #[arg(long, env = "LF_PEERS_PYTHON")]
    peer_python: Option<PathBuf>,
    /// Which of our solvers to time.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "cpu,gpu")]
    solvers: Vec<SolverKind>,
    #[command(flatten)]
    viscosity: ViscosityArgs,
    /// Fluid particle volume over (2r)³: 0.8 is lf_sph's and SPlisHSPlasH 2.4.0's (the
    /// paper's data), 1.0 is SPlisHSPlasH 2.19's (then the stages run under a copy of the
    /// solver's step loop, CPU only).
    #[arg(long, default_value_t = PAPER_VOLUME_FACTOR)]
    volume_factor: f32,
    /// The peer's Bender & Koschier 2017 viscosity (the paper's: 0.01; 0 = none, for a
    /// like-for-like run against `--viscosity-method none`).
    #[arg(long, default_value_t = 0.01)]
    peer_viscosity: f64,
}

pub fn bench(adapter: Option<&str>, a: BenchArgs) -> CliResult {
    if !(a.seconds.is_finite() && a.seconds > 0.0) {
        return Err(format!("--seconds must be positive, got {}", a.seconds));
    }
    let (boundary, x, v) = example_particles(&a.scene)?;
    let mut cfg = DfsphConfig::default();
    a.viscosity.apply(&mut cfg);
    let steps = (a.seconds / cfg.time_step as f64).round() as usize;
    println!(
        "bench-sph: {} ({} fluid, {} boundary), {} s = {steps} steps of dt {}, maxError 0.01%, \
         maxErrorV 0.1%, {}",
        a.scene.display(),
        x.len(),
        boundary.len(),
        a.seconds,
        cfg.time_step,
        a.viscosity.describe()
    );
    let gpu = if a.solvers.contains(&SolverKind::Gpu) {
        Some(open_gpu(adapter)?)
    } else {
        eprintln!("adapter: none (--solvers cpu runs the CPU reference DFSPH only)");
        None
    };
    let mut ours = Vec::new();
    for &kind in &a.solvers {
        let g = match kind {
            SolverKind::Cpu => None,
            SolverKind::Gpu => gpu.as_ref(),
        };
        let mut s = Dfsph::new(
            g,
            cfg.clone(),
            a.volume_factor,
            boundary.clone(),
            x.clone(),
            v.clone(),
        )?;
        let mut its = Iterations::default();
        let t0 = Instant::now();
        for _ in 0..steps {
            its.add(&s.step()?);
        }
        let _ = s.state();
        let secs = t0.elapsed().as_secs_f64() / a.seconds;
        let name = match (kind, g) {
            (SolverKind::Gpu, Some(g)) => format!("gpu on {}", g.describe()),
            _ => format!("cpu ({} threads)", lf_sph::par::default_threads()),
        };
        println!(
            "ours {name}: {secs:.2} s per simulated s ({:.1} ms/step; {})",
            1e3 * secs * a.seconds / steps as f64,
            its.summary()
        );
        ours.push((kind, secs));
    }
    if let Some(py) = &a.peer_python {
        let out = std::env::temp_dir().join(format!("lf-bench-sph-{}.npz", std::process::id()));
        let peer = run_peer(py, &a.scene, a.peer_viscosity, a.seconds, &out);
        let _ = std::fs::remove_file(&out);
        let peer = peer?;
        println!(
            "SPlisHSPlasH 2.19 (pysplishsplash, CPU, OpenMP on all cores, Bender & Koschier \
             2017 viscosity {}): {peer:.2} s per simulated s",
            a.peer_viscosity
        );
        for (kind, secs) in ours {
            println!("ratio ours {kind:?}/SPlisHSPlasH: {:.2}", secs / peer);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_and_quantiles() {
        let s = [(0.0, 1.0), (1.0, 3.0), (2.0, 4.0)];
        assert_eq!(interpolate(&s, 0.5), Some(2.0));
        assert_eq!(interpolate(&s, 2.0), Some(4.0));
        assert_eq!(interpolate(&s, 0.0), Some(1.0));
        assert_eq!(interpolate(&s, 2.5), None);
        let mut v: Vec<f32> = (0..101).map(|i| i as f32).collect();
        assert_eq!(quantile(&mut v, 0.99), 99.0);
    }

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

    #[test]
    fn the_table_is_monotone() {
        assert!(
            MARTIN_MOYCE
                .windows(2)
                .all(|w| w[0].0 < w[1].0 && w[0].1 < w[1].1)
        );
    }

    #[test]
    fn the_peer_scene_names_absolute_meshes() {
        let js = peer_scene(&workspace_path("assets/scenes/example.json"), 0.01).unwrap();
        assert!(js["box"].as_str().unwrap().ends_with("box_2x4x2.obj"));
        assert_eq!(js["fluids"][0]["translation"], json!([0.0, 1.0, 0.0]));
        assert_eq!(js["fluids"][0]["velocity"], json!([0.3, 0.0, 0.2]));
    }
}
