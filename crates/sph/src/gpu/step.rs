//! The step: stages recorded into one pass per submission, the divergence and the
//! pressure solve iterating to their error tolerances, one readback per checked iteration.

use lf_gpu::wgpu;

use super::shaders::{STATE_ERROR_SUM, STATE_H, STATE_LEN};
use super::{GpuSolver, GpuSolverError, Stage};
use crate::dfsph::SolveStats;
use crate::solver::StepStats;

impl GpuSolver<'_> {
    /// Runs one stage on the current buffers and waits for it.
    pub fn run_stage(&mut self, stage: Stage) -> Result<(), GpuSolverError> {
        assert!(
            self.lists_ready,
            "run_stage before update_neighborhoods (or after set_fields)"
        );
        let mut enc = self.gpu.encoder();
        self.record(&mut enc, &[stage]);
        self.gpu.submit(enc);
        self.gpu.wait();
        Ok(())
    }

    /// Records `stages` into one compute pass of `enc` (dispatches in a pass run in order).
    fn record(&mut self, enc: &mut wgpu::CommandEncoder, stages: &[Stage]) {
        let GpuSolver {
            gpu,
            b,
            kernels,
            ff,
            fb,
            ..
        } = self;
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("dfsph"),
            timestamp_writes: None,
        });
        for &stage in stages {
            kernels.record(gpu, &mut pass, b, ff, fb, stage);
        }
    }

    /// Submits `enc` with a copy of the state record and reads it back: the solver's one
    /// synchronisation per iteration.
    fn submit_and_read_state(
        &self,
        mut enc: wgpu::CommandEncoder,
    ) -> Result<[f32; STATE_LEN], GpuSolverError> {
        enc.copy_buffer_to_buffer(
            &self.b.state.buffer,
            0,
            &self.staging,
            0,
            (STATE_LEN * 4) as u64,
        );
        self.gpu.submit(enc);
        self.gpu
            .map_read(&[&self.staging])
            .map_err(GpuSolverError::Readback)?;
        let mut out = [0.0f32; STATE_LEN];
        {
            let view = self
                .staging
                .slice(..)
                .get_mapped_range()
                .map_err(|e| GpuSolverError::Readback(e.into()))?;
            out.copy_from_slice(bytemuck::cast_slice(&view[..]));
        }
        self.staging.unmap();
        Ok(out)
    }

    /// Records one iteration's stages and reads the average error and the device's h
    /// back. Without particles the error is 0 (`average_error` of nothing) and nothing runs.
    fn iterate(
        &mut self,
        enc: &mut wgpu::CommandEncoder,
        stages: &[Stage],
    ) -> Result<(f32, f32), GpuSolverError> {
        if self.n == 0 {
            return Ok((0.0, self.time_step));
        }
        self.record(enc, stages);
        let state = self.submit_and_read_state(std::mem::replace(enc, self.gpu.encoder()))?;
        Ok((state[STATE_ERROR_SUM] / self.n as f32, state[STATE_H]))
    }

    /// The divergence solve's iterations (at least one), then its finish.
    fn divergence_solve(
        &mut self,
        enc: &mut wgpu::CommandEncoder,
    ) -> Result<SolveStats, GpuSolverError> {
        let max_iterations = self.config.max_iterations_v;
        let mut stats = SolveStats {
            eta: self.config.eta_v(self.time_step),
            ..Default::default()
        };
        let mut chk = false;
        while (!chk || stats.iterations < 1) && stats.iterations < max_iterations {
            let (avg_error, _) = self.iterate(
                enc,
                &[
                    Stage::DivergencePressureAccel,
                    Stage::DivergenceUpdate,
                    Stage::ErrorSum,
                ],
            )?;
            stats.avg_error = avg_error;
            chk = stats.avg_error <= stats.eta;
            stats.iterations += 1;
        }
        if self.n > 0 {
            self.record(enc, &[Stage::DivergenceFinish]);
        }
        Ok(stats)
    }

    /// The pressure solve's iterations (the density error, `min_iterations` at least);
    /// `h`, the step size once the host knows it, is set by the first readback.
    fn pressure_solve(
        &mut self,
        enc: &mut wgpu::CommandEncoder,
        h: &mut Option<f32>,
    ) -> Result<SolveStats, GpuSolverError> {
        let (n, min, max) = (
            self.n,
            self.config.min_iterations,
            self.config.max_iterations,
        );
        let mut pressure = SolveStats {
            eta: self.config.eta(),
            ..Default::default()
        };
        let mut chk = false;
        while (!chk || pressure.iterations < min) && pressure.iterations < max {
            let stages = [Stage::PressureAccel, Stage::PressureUpdate, Stage::ErrorSum];
            // An iteration the loop continues after whatever its error (below
            // min_iterations) needs no readback when h is known: record it and go on.
            let next = pressure.iterations + 1;
            if n > 0 && h.is_some() && next < min && next < max {
                self.record(enc, &stages[..2]);
                pressure.iterations = next;
                continue;
            }
            let (avg_error, h_device) = self.iterate(enc, &stages)?;
            pressure.avg_error = avg_error;
            chk = pressure.avg_error <= pressure.eta;
            pressure.iterations += 1;
            if n > 0 && h.is_none() {
                *h = Some(h_device);
            }
        }
        Ok(pressure)
    }

    /// One DFSPH step (`TimeStepDFSPH::step`), as [`crate::Solver::step`].
    pub fn step(&mut self) -> Result<StepStats, GpuSolverError> {
        let cfg = self.config.clone();
        let (n, h_start) = (self.n, self.time_step);
        let mut enc = if n > 0 {
            self.search()?
        } else {
            self.gpu.encoder()
        };
        if n > 0 {
            let mut first = vec![Stage::Densities, Stage::Factor];
            if cfg.enable_divergence_solver {
                first.push(Stage::DivergenceInit);
            }
            self.record(&mut enc, &first);
        }
        let divergence = if cfg.enable_divergence_solver {
            Some(self.divergence_solve(&mut enc)?)
        } else {
            None
        };
        if n > 0 {
            let mut middle = vec![Stage::NonPressure];
            if cfg.cfl.is_some() {
                middle.push(Stage::Cfl);
            }
            middle.extend([Stage::IntegrateVelocities, Stage::PressureInit]);
            self.record(&mut enc, &middle);
        }
        // With CFL the device picks h; the host learns it from a readback.
        let mut h = cfg.cfl.is_none().then_some(h_start);
        let pressure = self.pressure_solve(&mut enc, &mut h)?;
        if n > 0 {
            self.record(
                &mut enc,
                &[Stage::PressureFinish, Stage::IntegratePositions],
            );
            if h.is_none() {
                h = Some(self.submit_and_read_state(enc)?[STATE_H]);
            } else {
                self.gpu.submit(enc);
            }
        }
        // Unknown only without particles: then the CFL step size of no particles.
        let h = h.unwrap_or_else(|| {
            let cfl = cfg.cfl.as_ref().expect("h is known without CFL");
            crate::dfsph::cfl_time_step(cfl, cfg.particle_radius, h_start, &[], &[])
        });
        // The positions moved: the next stage needs new lists.
        self.lists_ready = false;
        self.time += h;
        self.time_step = h;
        self.steps += 1;
        Ok(StepStats {
            time_step: h,
            divergence,
            pressure,
        })
    }
}
