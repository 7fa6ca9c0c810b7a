//! The CPU and the GPU DFSPH behind one trait (as salva's `PressureSolver`), so a caller
//! picks one at run time: the same step semantics (`TimeStepDFSPH::step`). Particle data
//! crosses this face as `[x, y, z]` rows, as it does the learned simulators' and the GPU
//! buffers' (glam's vectors stay inside the solvers).

use glam::Vec3;
use lf_gpu::Gpu;

use crate::{DfsphConfig, GpuSolver, GpuSolverError, Solver, StepStats};

/// A DFSPH solver over a fluid and a static boundary.
pub trait DfsphSolver {
    /// One time step (its length set by the CFL rule when that is on).
    fn step(&mut self) -> Result<StepStats, GpuSolverError>;
    /// Fluid positions and velocities now (a readback on the GPU).
    fn state(&self) -> (Vec<[f32; 3]>, Vec<[f32; 3]>);
    /// Which solver this is and where it runs.
    fn describe(&self) -> String;
}

impl DfsphSolver for Solver {
    fn step(&mut self) -> Result<StepStats, GpuSolverError> {
        Ok(Solver::step(self))
    }

    fn state(&self) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        (rows(self.positions()), rows(self.velocities()))
    }

    fn describe(&self) -> String {
        "cpu (lf_sph::Solver, reference)".into()
    }
}

impl DfsphSolver for GpuSolver<'_> {
    fn step(&mut self) -> Result<StepStats, GpuSolverError> {
        GpuSolver::step(self)
    }

    fn state(&self) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        (rows(&self.positions()), rows(&self.velocities()))
    }

    fn describe(&self) -> String {
        format!("gpu (lf_sph::GpuSolver) on {}", self.gpu().describe())
    }
}

/// The GPU solver on `gpu`, or the CPU solver (on `threads` threads, the same bits for
/// any count) when there is none.
pub fn dfsph_solver<'g>(
    gpu: Option<&'g Gpu>,
    config: DfsphConfig,
    boundary: &[[f32; 3]],
    positions: &[[f32; 3]],
    velocities: &[[f32; 3]],
    threads: usize,
) -> Result<Box<dyn DfsphSolver + 'g>, GpuSolverError> {
    let vectors = |v: &[[f32; 3]]| -> Vec<Vec3> { v.iter().map(|&p| Vec3::from(p)).collect() };
    let (boundary, positions, velocities) =
        (vectors(boundary), vectors(positions), vectors(velocities));
    Ok(match gpu {
        Some(g) => Box::new(GpuSolver::new(
            g,
            config,
            &boundary,
            &positions,
            &velocities,
        )?),
        None => {
            let mut s = Solver::new(config, boundary, positions, velocities);
            s.set_threads(threads);
            Box::new(s)
        }
    })
}

fn rows(v: &[Vec3]) -> Vec<[f32; 3]> {
    v.iter().map(|p| p.to_array()).collect()
}
