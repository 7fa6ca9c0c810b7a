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

use lf_sph::DfsphConfig;

use crate::CliResult;

mod bench;
mod dam_break;
mod example;
mod solvers;

pub use bench::{BenchArgs, bench};
use dam_break::{DamBreakArgs, dam_break};
pub(crate) use example::scene_particles;
use example::{ExampleArgs, example};
pub(crate) use solvers::{PAPER_VOLUME_FACTOR, dfsph};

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

/// Our solver's and the peer's set-up, for a run beside SPlisHSPlasH (`example`,
/// `bench-sph`).
#[derive(clap::Args)]
pub struct SphArgs {
    #[command(flatten)]
    viscosity: ViscosityArgs,
    /// Fluid particle volume over (2r)³: 0.8 is lf_sph's and SPlisHSPlasH 2.4.0's (the
    /// paper's data), 1.0 is SPlisHSPlasH 2.19's (any other than 0.8 runs on the CPU only).
    #[arg(long, default_value_t = PAPER_VOLUME_FACTOR)]
    volume_factor: f32,
    /// The peer's Bender & Koschier 2017 viscosity (the paper's: 0.01; 0 = none, for a
    /// like-for-like run against `--viscosity-method none`).
    #[arg(long, default_value_t = 0.01)]
    peer_viscosity: f64,
}

impl SphArgs {
    /// Refuses what no solver can run, before any work (the peer's run included).
    fn check(&self) -> CliResult {
        let f = self.volume_factor;
        if !(f.is_finite() && f > 0.0) {
            return Err(format!("--volume-factor must be a positive number, got {f}").into());
        }
        Ok(())
    }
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
