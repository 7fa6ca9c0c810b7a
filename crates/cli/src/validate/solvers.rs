//! The CPU and GPU DFSPH behind one interface, and SPlisHSPlasH 2.19's fluid volume.

use glam::Vec3;
use lf_gpu::Gpu;
use lf_sph::{DfsphConfig, DfsphSolver, Solver, StepStats};

use crate::open_gpu;

use super::SolverKind;

/// The GPU DFSPH on `gpu`, or the CPU one. `volume_factor`: the fluid particle volume
/// over (2r)³; anything but 0.8 (the solver's, `DfsphConfig::volume`) runs on the CPU only.
pub(crate) fn dfsph<'g>(
    gpu: Option<&'g Gpu>,
    cfg: DfsphConfig,
    volume_factor: f32,
    boundary: Vec<Vec3>,
    x: Vec<Vec3>,
    v: Vec<Vec3>,
) -> crate::CliResult<Box<dyn DfsphSolver + 'g>> {
    if volume_factor == PAPER_VOLUME_FACTOR {
        let threads = lf_sph::par::default_threads();
        let rows = |v: &[Vec3]| -> Vec<[f32; 3]> { v.iter().map(|p| p.to_array()).collect() };
        let (b, x, v) = (rows(&boundary), rows(&x), rows(&v));
        return Ok(lf_sph::dfsph_solver(gpu, cfg, &b, &x, &v, threads)?);
    }
    if gpu.is_some() {
        return Err(
            format!("--volume-factor {volume_factor} runs on the CPU only (--solver cpu)").into(),
        );
    }
    let d = 2.0 * cfg.particle_radius;
    // factor·d·d·d is DfsphConfig::volume's product, to the bit, at the paper's factor.
    let volume = volume_factor * d * d * d;
    Ok(Box::new(
        Solver::new(cfg, boundary, x, v).with_fluid_volume(volume),
    ))
}

/// Fluid particle volume over (2r)³ in `lf_sph` (`DfsphConfig::volume`, SPlisHSPlasH
/// 2.4.0's `FluidModel::initMasses`, which made the paper's data): a 2r lattice starts
/// at 0.8 ρ0 and compacts.
pub(crate) const PAPER_VOLUME_FACTOR: f32 = 0.8;

/// SPlisHSPlasH 2.19 (pysplishsplash) reports `FluidModel::getVolume` = (2r)³ (1.25e-4 m³
/// at r = 0.025, mass 0.125 kg): its 2r lattice is at ρ0 from the start.
pub(super) const SPLISHSPLASH_219_VOLUME_FACTOR: f32 = 1.0;

pub(super) fn open_solver_gpu(
    adapter: Option<&str>,
    kind: SolverKind,
) -> crate::CliResult<Option<Gpu>> {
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

/// A solver's state as vectors (this module's analyses compute with glam).
pub(crate) fn state_vectors(s: &dyn DfsphSolver) -> (Vec<Vec3>, Vec<Vec3>) {
    let (x, v) = s.state();
    let vectors = |v: Vec<[f32; 3]>| v.into_iter().map(Vec3::from).collect();
    (vectors(x), vectors(v))
}
