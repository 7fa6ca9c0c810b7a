//! One scene's ground truth: the DFSPH run, frame by frame, into its dataset file.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use glam::DVec3;
use indicatif::ProgressBar;
use lf_data::{DatasetSource, DatasetWriter};
use lf_gpu::Gpu;
use lf_scene::GeneratedScene;
use lf_scene::rng::derive_seed;
use lf_sph::{DfsphConfig, StepStats};
use serde_json::{Value, json};

use super::settings::scene_json;
use super::{Args, Failure, Job};

/// Fluid farther than this many particle radii outside the container has escaped: the
/// wall (boundary particles on the mesh, support 4r) no longer reaches it.
const ESCAPE_RADII: f64 = 4.0;

/// How a scene's simulation ended.
pub(super) enum Ended {
    /// All frames written to the scene's path.
    Complete,
    /// The solver failed; the frames before it went to the failed path.
    Failed(Failure),
    /// `stop` was raised (another scene failed): nothing written.
    Stopped,
}

/// Runs one scene and writes its file to `paths.0`, or on a solver failure the frames so
/// far to `paths.1`.
#[allow(clippy::too_many_arguments)]
pub(super) fn simulate(
    a: &Args,
    sph: &DfsphConfig,
    settings: &Value,
    job: &Job,
    scene: &GeneratedScene,
    (path, failed_path): &(PathBuf, PathBuf),
    gpu: Option<&Gpu>,
    bar: &ProgressBar,
    stop: &AtomicBool,
) -> crate::CliResult<(Ended, RunStats)> {
    let fluid = scene.fluid();
    // The solver samples its own wall particles (as SPlisHSPlasH does); at
    // SOLVER_BOUNDARY_SAMPLING 1 they are the network's points, so reuse them.
    let solver_boundary: Vec<[f32; 3]> = if lf_sph::boundary::SOLVER_BOUNDARY_SAMPLING == 1.0 {
        scene.boundary.positions.clone()
    } else {
        // Every wall: the container and the obstacles, seeded as the scene samples them.
        (scene.wall_meshes().iter().enumerate())
            .flat_map(|(i, m)| {
                lf_sph::sample_boundary(m, sph.particle_radius, derive_seed(scene.seed, i as u64))
            })
            .map(|p| p.to_array())
            .collect()
    };
    let solver_boundary_n = solver_boundary.len();
    // The solver `--solver` names; `gpu` is the adapter opened for `--solver gpu`.
    let mut solver = lf_sph::dfsph_solver(
        gpu,
        sph.clone(),
        &solver_boundary,
        &fluid.positions,
        &fluid.velocities,
        // --jobs scenes at once share the cores.
        (lf_sph::par::default_threads() / a.jobs).max(1),
    )?;
    let source = DatasetSource {
        format: "lfluids-generate".into(),
        files: vec![],
        fps: a.fps,
    };
    // Frames stream to a temporary beside `path`; on failure the same file is finished
    // with the failure in its metadata and moved to `failed_path` instead.
    // --live: this scene's frames as the file gets them, unless another scene has the
    // stream (--jobs N).
    let mut out = DatasetWriter::create_with_sink(
        path,
        source,
        Some((&scene.boundary.positions, &scene.boundary.normals)),
        crate::live::frame_sink(),
    )?;
    out.write_frame(0, &fluid.positions, &fluid.velocities)?;
    bar.inc(1);

    let (cmin, cmax) = scene.container.bounds();
    let margin = ESCAPE_RADII * scene.particle_radius;
    let (lo, hi) = (cmin - margin, cmax + margin);
    let min_step = sph.cfl.map_or(sph.time_step, |c| c.min_time_step) as f64;
    let mut stats = RunStats::default();
    let mut t = 0.0f64;
    let mut failure = None;
    'frames: for k in 1..=a.frame_periods() {
        if stop.load(Ordering::Relaxed) {
            // Dropping the writer deletes its temporary.
            return Ok((Ended::Stopped, stats));
        }
        let t_frame = k as f64 / a.fps;
        // SPlisHSPlasH exports the first state at t ≥ k/fps; half the least step absorbs
        // the rounding of summed f32 steps.
        while t + 0.5 * min_step < t_frame {
            // A step that cannot run (a GPU error) is a failure too: keep the frames so far.
            let s = match solver.step() {
                Ok(s) => s,
                Err(e) => {
                    failure = Some(Failure {
                        frame: k,
                        message: format!("DFSPH step {} failed: {e}", stats.steps + 1),
                    });
                    break 'frames;
                }
            };
            t += s.time_step as f64;
            stats.add(&s);
            if !s.converged() {
                stats.unconverged_run += 1;
                if stats.unconverged_run >= a.max_unconverged_steps {
                    failure = Some(Failure {
                        frame: k,
                        message: format!(
                            "DFSPH did not converge for {} steps in a row (step {}: {})",
                            stats.unconverged_run,
                            stats.steps,
                            describe_solve(&s)
                        ),
                    });
                    break 'frames;
                }
            } else {
                stats.unconverged_run = 0;
            }
        }
        let (x, v) = solver.state();
        if let Some(i) = x
            .iter()
            .chain(&v)
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            failure = Some(Failure {
                frame: k,
                message: format!(
                    "DFSPH diverged: particle {} has a non-finite position or velocity",
                    i % x.len().max(1)
                ),
            });
            break;
        }
        let outside = |p: &[f32; 3]| {
            let q = DVec3::from_array(p.map(f64::from));
            q.cmplt(lo).any() || q.cmpgt(hi).any()
        };
        if let Some(i) = x.iter().position(outside) {
            failure = Some(Failure {
                frame: k,
                message: format!(
                    "DFSPH failed: {} fluid particles went through the container wall \
                     (more than {margin} m outside it; first: particle {i} at {:?})",
                    x.iter().filter(|p| outside(p)).count(),
                    x[i]
                ),
            });
            break;
        }
        out.write_frame(k as i64, &x, &v)?;
        bar.inc(1);
    }

    let mut meta = BTreeMap::from([
        ("generator".to_string(), "lf generate".to_string()),
        (
            "engine".to_string(),
            format!("lfluids {}", env!("CARGO_PKG_VERSION")),
        ),
        ("seed".to_string(), job.seed.to_string()),
        ("scene_index".to_string(), job.index.to_string()),
        ("split".to_string(), job.split.to_string()),
        ("seconds".to_string(), a.seconds.to_string()),
        ("solver_kind".to_string(), solver.describe()),
        (
            "solver_boundary_point_count".to_string(),
            solver_boundary_n.to_string(),
        ),
        ("scene".to_string(), scene_json(scene).to_string()),
        ("settings".to_string(), settings.to_string()),
        ("solver_stats".to_string(), stats.json().to_string()),
    ]);
    match failure {
        None => {
            meta.insert("status".into(), "complete".into());
            out.finish(meta)?;
            Ok((Ended::Complete, stats))
        }
        Some(f) => {
            meta.insert("status".into(), "failed".into());
            meta.insert("failed_at_frame".into(), f.frame.to_string());
            meta.insert("error".into(), f.message.clone());
            out.finish_at(failed_path, meta)?;
            Ok((Ended::Failed(f), stats))
        }
    }
}

fn describe_solve(s: &StepStats) -> String {
    let mut parts = vec![format!(
        "pressure: {} iterations, average density error {:.3e} kg/m³, bound {:.3e}",
        // + 0.0 prints a zero sum as 0, not -0.
        s.pressure.iterations,
        s.pressure.avg_error + 0.0,
        s.pressure.eta
    )];
    if let Some(d) = s.divergence {
        parts.push(format!(
            "divergence: {} iterations, error {:.3e} kg/(m³·s), bound {:.3e}",
            d.iterations,
            d.avg_error + 0.0,
            d.eta
        ));
    }
    parts.join("; ")
}

/// Iteration counts over a scene, kept in its metadata.
#[derive(Default)]
pub(super) struct RunStats {
    steps: u64,
    unconverged: u64,
    unconverged_run: u32,
    pressure_iterations: u64,
    pressure_max: u32,
    divergence_iterations: u64,
    divergence_max: u32,
}

impl RunStats {
    fn add(&mut self, s: &StepStats) {
        self.steps += 1;
        self.unconverged += u64::from(!s.converged());
        self.pressure_iterations += u64::from(s.pressure.iterations);
        self.pressure_max = self.pressure_max.max(s.pressure.iterations);
        if let Some(d) = s.divergence {
            self.divergence_iterations += u64::from(d.iterations);
            self.divergence_max = self.divergence_max.max(d.iterations);
        }
    }

    pub(super) fn summary(&self) -> String {
        format!(
            "{} steps, pressure iterations mean {:.1} max {}, divergence mean {:.1} max {}, \
             {} unconverged",
            self.steps,
            self.pressure_iterations as f64 / self.steps.max(1) as f64,
            self.pressure_max,
            self.divergence_iterations as f64 / self.steps.max(1) as f64,
            self.divergence_max,
            self.unconverged
        )
    }

    fn json(&self) -> Value {
        let mean = |n: u64| n as f64 / self.steps.max(1) as f64;
        json!({
            "steps": self.steps,
            "unconverged_steps": self.unconverged,
            "pressure_iterations_mean": mean(self.pressure_iterations),
            "pressure_iterations_max": self.pressure_max,
            "divergence_iterations_mean": mean(self.divergence_iterations),
            "divergence_iterations_max": self.divergence_max,
        })
    }
}
