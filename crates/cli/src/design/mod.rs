//! `lf design TASK.json`: inverse design through differentiable rollouts of the learned
//! simulator (issue 32, items 3 and 4; docs/design.md). A task is a scene, parameters
//! that place the fluid or shape an obstacle, and a loss of the rollout's final state;
//! Adam descends the loss's gradient (`lf_train::diff`), `--cem` runs the cross-entropy
//! method with the same simulator budget, and the initial and final designs are
//! simulated by DFSPH (`lf_sph`) to check that the design holds in the true simulator.

mod cup;
mod obstacle;
mod optimize;
mod output;
mod problem;
mod task;

use std::path::PathBuf;
use std::time::Instant;

use serde_json::json;

use crate::CliResult;
use optimize::{Record, adam, cem};
use problem::Problem;
use task::Task;

#[derive(clap::Args)]
pub struct Args {
    /// The design file (JSON; assets/design/ has examples, docs/design.md its fields).
    pub task: PathBuf,
    /// Output folder: design.jsonl, design.mcap, best_scene.json (+ OBJ), best_rollout.mcap,
    /// summary.json.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Adam iterations (default: the file's `iterations`).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Also run the cross-entropy method with the same simulator budget.
    #[arg(long)]
    pub cem: bool,
    /// Step the learned simulator on the GPU (`lf_train::diff::CConvStepGpu` or
    /// `DmcfStepGpu`, the adapter from LF_ADAPTER or the first one) instead of its CPU
    /// twin; DFSPH stays on the CPU.
    #[arg(long)]
    pub gpu: bool,
    /// The learned simulator's model file instead of the task's `model`: the CConv
    /// paper's architecture or DMCF's (its published network, e.g. from `lf import-model`).
    #[arg(long)]
    pub model: Option<PathBuf>,
}

pub fn run(a: Args) -> CliResult {
    let mut task = Task::load(&a.task)?;
    if let Some(m) = &a.model {
        task.common.model = m.clone();
    }
    if let Some(dir) = &a.out
        && dir.exists()
        && !dir.is_dir()
    {
        return Err(format!("{}: --out must be a folder", dir.display()).into());
    }
    let iterations = a.iterations.unwrap_or(task.common.iterations);
    if iterations == 0 {
        return Err("--iterations: expected at least 1".into());
    }
    // The adapter lives as long as the process (the GPU step borrows it).
    let gpu: Option<&'static lf_gpu::Gpu> = if a.gpu {
        Some(Box::leak(Box::new(crate::open_gpu(None)?)))
    } else {
        None
    };
    let (name, file, steps, n_params) = (
        task.task_name(),
        task.file.display().to_string(),
        task.common.steps,
        task.init.len(),
    );
    let mut problem = Problem::with_gpu(task, gpu)?;
    println!(
        "simulator: {}; task `{name}` ({file}), {steps} steps, {n_params} parameters",
        problem.simulator()
    );
    let init = problem.task.init.clone();
    println!(
        "{} fluid particles, {} boundary points, model {}",
        problem.fluid.len(),
        problem.scene(&init).boundary.points.len(),
        problem.task.common.model.display()
    );

    // One forward rollout's time, for the gradient iteration's cost in forward rollouts.
    let t0 = Instant::now();
    let initial_loss = problem.loss_at(&init)?;
    let t_forward = t0.elapsed().as_secs_f64();

    let lr = problem.task.common.learning_rate;
    let result = adam(&mut problem, &init, iterations, lr);
    let ratio = result.seconds_per_gradient / t_forward;
    let k = problem.task.common.steps;
    println!(
        "one gradient iteration (forward K, recomputed forward K, backward K) took {:.2} s = {ratio:.2} forward rollouts of {:.2} s",
        result.seconds_per_gradient, t_forward
    );
    let mut cem_result = None;
    if a.cem && result.error.is_none() {
        // The same budget in forward rollouts: N gradient iterations at the measured
        // ratio, plus the one forward evaluation of Adam's last update.
        let budget = (iterations as f64 * ratio).ceil() as usize + 1;
        cem_result = Some(cem(&mut problem, &init, budget)?);
    }

    // The best design, its rollout and the check in DFSPH.
    let best = result.best_params.clone();
    let final_loss = result.best_loss;
    println!("DFSPH check (lf_sph, the paper's settings) of the initial and the final design …");
    let (d_init, frac_d_init) = problem.dfsph_eval(&init);
    let (d_final, frac_d_final) = problem.dfsph_eval(&best);
    let found = final_loss < initial_loss && d_final < d_init;
    let mut summary = json!({
        "task": problem.task.task_name(),
        "name": problem.task.common.name,
        "file": problem.task.file.display().to_string(),
        "steps": k,
        "particles": problem.fluid.len(),
        "iterations": iterations,
        "parameters": problem.task.names,
        "initial": {"params": init, "learned_loss": initial_loss, "dfsph_loss": d_init},
        "final": {"params": best, "learned_loss": final_loss, "dfsph_loss": d_final,
                  "iteration": result.best_iteration},
        "found": found,
        "gradient_iteration_in_forward_rollouts": ratio,
        "forward_rollout_s": t_forward,
        "gradient_iteration_s": result.seconds_per_gradient,
    });
    if matches!(problem.task.kind, task::Kind::Contain { .. }) {
        // The fraction of the fluid outside the target after the rollout, beside the loss.
        let (_, frac_init) = problem.learned_eval(&init)?;
        let (_, frac_final) = problem.learned_eval(&best)?;
        summary["initial"]["learned_fraction_outside"] = json!(frac_init);
        summary["initial"]["dfsph_fraction_outside"] = json!(frac_d_init);
        summary["final"]["learned_fraction_outside"] = json!(frac_final);
        summary["final"]["dfsph_fraction_outside"] = json!(frac_d_final);
        let pct = |f: Option<f32>| format!("{:.1}%", 100.0 * f.unwrap_or(f32::NAN));
        println!(
            "fraction of the fluid outside the target after {:.2} s (learned, DFSPH): initial {}, {}; final {}, {}",
            k as f32 * problem.dt,
            pct(frac_init),
            pct(frac_d_init),
            pct(frac_final),
            pct(frac_d_final)
        );
    }
    if let task::Kind::Identify(t) = &problem.task.kind {
        let truth = [t.true_velocity, t.true_offset].concat();
        let err = best
            .iter()
            .zip(&truth)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f32>()
            .sqrt();
        summary["truth"] = json!(truth);
        summary["final"]["error_to_truth"] = json!(err);
        println!(
            "truth {:?}, found {:?} (|error| {err:.4})",
            truth,
            fmt(&best)
        );
    }
    println!("loss            learned       DFSPH");
    println!("initial design  {initial_loss:<12.5}  {d_init:.5}");
    println!(
        "final design    {final_loss:<12.5}  {d_final:.5}   (iteration {})",
        result.best_iteration
    );
    println!(
        "design {}: the DFSPH loss {} ({:+.1}%)",
        if found { "found" } else { "not found" },
        if d_final < d_init {
            "improves"
        } else {
            "does not improve"
        },
        100.0 * (d_final - d_init) / d_init
    );
    if let Some(c) = &cem_result {
        let (d_cem, frac_cem) = problem.dfsph_eval(&c.best_params);
        summary["cem"] = json!({
            "rollouts": c.records.len(),
            "best_params": c.best_params,
            "learned_loss": c.best_loss,
            "dfsph_loss": d_cem,
            "dfsph_fraction_outside": frac_cem,
        });
        println!(
            "after {iterations} gradient iterations = {:.0} forward steps: Adam {final_loss:.5}, CEM ({} rollouts = {} forward steps) {:.5}; DFSPH: Adam {d_final:.5}, CEM {d_cem:.5}",
            iterations as f64 * ratio * k as f64 + k as f64,
            c.records.len(),
            c.records.len() * k,
            c.best_loss
        );
    }
    if let Some(dir) = &a.out {
        let mut records: Vec<&Record> = result.records.iter().collect();
        if let Some(c) = &cem_result {
            records.extend(c.records.iter());
        }
        output::write_all(dir, &mut problem, &records, &best, &summary)?;
        println!("wrote {}", dir.display());
    }
    if let Some(e) = result.error {
        return Err(format!(
            "{}: {e}; stopped, the best design so far is iteration {} (loss {}){}",
            problem.task.file.display(),
            result.best_iteration,
            result.best_loss,
            a.out
                .as_ref()
                .map(|d| format!(", written to {}", d.display()))
                .unwrap_or_default()
        )
        .into());
    }
    Ok(())
}

fn fmt(p: &[f32]) -> Vec<String> {
    p.iter().map(|v| format!("{v:.4}")).collect()
}

#[cfg(test)]
mod tests;

/// Tests' central differences of `loss` at `x` (step `h` per component) against `grad`:
/// (max |difference − grad|, max |difference|).
#[cfg(test)]
fn central_difference_error(
    x: &[f64],
    h: f64,
    grad: &[f32],
    loss: impl Fn(&[f64]) -> f64,
) -> (f64, f64) {
    let (mut worst, mut scale) = (0f64, 0f64);
    for k in 0..x.len() {
        let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
        xp[k] += h;
        xm[k] -= h;
        let fd = (loss(&xp) - loss(&xm)) / (2.0 * h);
        worst = worst.max((fd - grad[k] as f64).abs());
        scale = scale.max(fd.abs());
    }
    (worst, scale)
}
