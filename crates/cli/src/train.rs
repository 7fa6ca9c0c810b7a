//! `lf train` and `lf eval`: the paper's training on a dataset in the `generate` layout,
//! with validation, a JSON-lines log, atomic checkpoints and exact resume; and the
//! paper's metrics of a model on a dataset, as JSON.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use lf_sim::{NetworkConfig, Weights};
use lf_train::dataset::{Scene, load_split};
use lf_train::metrics::{SequenceScore, WindowErrors, pool, sequence_rollout, window_errors};
use lf_train::{MAX_PUSHFORWARD, Trainer, TrainingNoise, UNROLL_STEPS, init_weights};

use crate::{CliResult, atomic_write, open_gpu};

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Dataset directory: `train/` and `valid/` inside (the `generate` layout), or one
    /// directory of scene files (then no validation). Repeat to train on several; their
    /// scenes are pooled in the order given.
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// Start a new run from these weights (a model or checkpoint file of the same
    /// network) instead of a random init; a fresh optimiser and LR schedule. Ignored when
    /// the run directory already has a checkpoint (that run is resumed).
    #[arg(long)]
    init: Option<PathBuf>,
    /// Run directory: checkpoint.safetensors, metrics.jsonl, model.safetensors. An existing
    /// checkpoint there is resumed.
    #[arg(long, default_value = "out/train")]
    out: PathBuf,
    /// Network preset: paper (32/64/64/3), small (16/32/32/3) or tiny (8/16/16/3).
    #[arg(long, default_value = "small")]
    preset: String,
    /// Override the preset's layer widths, e.g. 16,32,32,3 (the last must be 3).
    #[arg(long, value_delimiter = ',')]
    channels: Option<Vec<usize>>,
    /// Kernel cells per axis.
    #[arg(long)]
    kernel_size: Option<usize>,
    /// Filter radius in units of 6 particle radii (the paper's 1.5).
    #[arg(long)]
    radius_scale: Option<f32>,
    /// Scale the paper's LR schedule (halvings from 25k of 50k on) to this many
    /// iterations; default: the paper's 50k, or the checkpoint's when resuming.
    #[arg(long)]
    schedule_iterations: Option<u64>,
    /// Train until this many iterations are done in total.
    #[arg(long, default_value_t = 1000)]
    iterations: u64,
    #[arg(long, default_value_t = 16)]
    batch: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Validate every k iterations (n+1/n+2 errors on every `valid-stride`-th window).
    #[arg(long, default_value_t = 100)]
    validate_every: u64,
    #[arg(long, default_value_t = 10)]
    valid_stride: usize,
    /// Frames of each validation scene's whole-sequence rollout (0: skip), scored by the
    /// mean distance from each ground-truth particle to the nearest predicted one and by
    /// the most particles outside the container in any frame.
    #[arg(long, default_value_t = 50)]
    valid_frames: usize,
    /// Training noise (Sanchez-Gonzalez et al. 2020): the standard deviation in m of
    /// Gaussian noise added to each input position, the targets left clean. Default 0
    /// (the paper), or the checkpoint's when resuming.
    #[arg(long)]
    noise_position: Option<f32>,
    /// The same on each input velocity, in m/s.
    #[arg(long)]
    noise_velocity: Option<f32>,
    /// Share of the draws, in expectation, weighted by each window's departure from free
    /// fall (mean |x₂ − 2x₁ + x₀ − g·dt²|, large at impacts) instead of uniform; kept in
    /// the checkpoint. Default 0 (the paper's uniform draws).
    #[arg(long)]
    impact_share: Option<f32>,
    /// Pushforward steps (Brandstetter et al. 2022): each window's input state is the
    /// network's own rollout of this many steps (no gradient) from the ground truth
    /// before it, so the loss teaches the answer to the states rollouts drift into; kept
    /// in the checkpoint. Default 0 (the paper: clean ground-truth inputs).
    #[arg(long)]
    pushforward: Option<u32>,
    /// The loss's wall weight A (beyond the paper): a particle with boundary neighbours
    /// at x* weighs 1 + A times its importance exp(−n/40), so the particles a step throws
    /// at a wall count more than their share; kept in the checkpoint. Default 0 (the
    /// paper's loss).
    #[arg(long)]
    wall_weight: Option<f32>,
    /// Steps of the unroll the loss scores (beyond the paper's 2, its default): longer
    /// unrolls carry the gradient back through more of an impact; kept in the
    /// checkpoint. From 2 to 8.
    #[arg(long)]
    unroll: Option<u32>,
    /// The unroll's step decay γ in (0, 1]: the first two steps weigh 1 in the loss and
    /// each later one γ times the one before (normalised to sum 1), so a long unroll
    /// trains stability without taking the weight off the first steps; kept in the
    /// checkpoint. Default 1 (every step 1/N).
    #[arg(long)]
    step_decay: Option<f32>,
    /// Write the checkpoint every k iterations (and at the end).
    #[arg(long, default_value_t = 10)]
    checkpoint_every: u64,
}

/// Sets an option the checkpoint keeps to the flag's value, saying so when that changes it.
fn adopt<T: Copy + PartialEq + std::fmt::Display>(flag: Option<T>, kept: &mut T, what: &str) {
    if let Some(v) = flag
        && v != *kept
    {
        eprintln!("{what}: {v} (was {kept})");
        *kept = v;
    }
}

/// The network of a preset with the user's overrides.
pub fn network_config(
    preset: &str,
    channels: Option<Vec<usize>>,
    kernel: Option<usize>,
    radius_scale: Option<f32>,
) -> Result<NetworkConfig, String> {
    let layer_channels = match preset {
        "paper" => vec![32, 64, 64, 3],
        "small" => vec![16, 32, 32, 3],
        "tiny" => vec![8, 16, 16, 3],
        other => {
            return Err(format!(
                "--preset: unknown preset `{other}` (paper, small, tiny)"
            ));
        }
    };
    let mut c = NetworkConfig {
        layer_channels,
        ..NetworkConfig::default()
    };
    if let Some(ch) = channels {
        if ch.len() < 2 || ch.contains(&0) || ch.last() != Some(&3) {
            return Err(
                "--channels: at least two positive widths, the last 3 (a position correction)"
                    .into(),
            );
        }
        c.layer_channels = ch;
    }
    if let Some(k) = kernel {
        if !(1..=16).contains(&k) {
            return Err(format!("--kernel-size: {k} is outside 1..=16"));
        }
        c.kernel_size = [k; 3];
    }
    if let Some(r) = radius_scale {
        if !(r.is_finite() && r > 0.0 && r <= 4.0) {
            return Err(format!("--radius-scale: {r} is outside (0, 4]"));
        }
        c.radius_scale = r;
    }
    Ok(c)
}

/// The weights of `path` (model or checkpoint), which must be of network `config`.
fn init_from(path: &Path, config: &NetworkConfig) -> Result<Weights, String> {
    let w = Weights::load_described(path).map_err(|e| format!("--init: {e}"))?;
    if w.config != *config {
        return Err(format!(
            "--init {}: weights of another network ({}), this run asks for {}",
            path.display(),
            w.config.to_json(),
            config.to_json()
        ));
    }
    Ok(w)
}

fn splits(data: &Path) -> Result<(Vec<Scene>, Vec<Scene>), String> {
    let train_dir = data.join("train");
    if train_dir.is_dir() {
        let valid_dir = data.join("valid");
        let valid = if valid_dir.is_dir() {
            load_split(&valid_dir)?
        } else {
            Vec::new()
        };
        Ok((load_split(&train_dir)?, valid))
    } else {
        Ok((load_split(data)?, Vec::new()))
    }
}

/// Keeps the log lines of iterations a checkpoint covers (a resumed run redoes the rest).
/// A last line without its newline is a write that a kill cut short and goes; any other
/// line that is not a log record is refused, never silently dropped.
fn trim_log(path: &Path, upto: u64) -> Result<(), String> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let complete = text
        .strip_suffix('\n')
        .unwrap_or_else(|| match text.rfind('\n') {
            Some(i) => &text[..i],
            None => "",
        });
    let mut kept = String::new();
    for (i, l) in complete.lines().enumerate() {
        let it = serde_json::from_str::<serde_json::Value>(l)
            .ok()
            .and_then(|v| v.get("iteration").and_then(|i| i.as_u64()))
            .ok_or_else(|| {
                format!(
                    "{}: line {} is not a log record with an `iteration`; \
                     repair or remove the file to resume",
                    path.display(),
                    i + 1
                )
            })?;
        if it <= upto {
            kept.push_str(l);
            kept.push('\n');
        }
    }
    atomic_write(path, kept.as_bytes())
}

/// The JSON-lines log as an MCAP channel `/train/metrics`, one message per line stamped
/// at `iteration` seconds (wall time restarts on resume; iterations do not), rewritten
/// whole (atomically) at each checkpoint.
fn write_metrics_mcap(log: &Path, out: &Path) -> Result<(), String> {
    let text = std::fs::read_to_string(log).map_err(|e| format!("{}: {e}", log.display()))?;
    let records: Vec<(u64, String)> = text
        .lines()
        .map(|l| {
            let it = serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v.get("iteration").and_then(|s| s.as_u64()))
                .unwrap_or(0);
            (it * 1_000_000_000, l.to_string())
        })
        .collect();
    lf_data::write_json_log(out, "/train/metrics", &records).map_err(|e| e.to_string())
}

/// The mean over scenes of their sequence distances, and the sum over scenes of each
/// one's most particles outside the container in any frame (0: every rollout stayed in).
fn sequence_summary(d: &[SequenceScore]) -> (f64, usize) {
    let mean = d.iter().map(|s| s.mean_nearest).sum::<f64>() / d.len() as f64;
    (mean, d.iter().map(|s| s.max_outside).sum())
}

fn validation_json(e: &WindowErrors) -> serde_json::Value {
    serde_json::json!({
        "windows": e.windows,
        "n1": e.n1, "n2": e.n2,
        "n1_gravity_only": e.n1_gravity, "n2_gravity_only": e.n2_gravity,
        "n1_outside": e.n1_outside, "n1_outside_gravity_only": e.n1_outside_gravity,
    })
}

pub fn train(adapter: Option<&str>, a: TrainArgs) -> CliResult {
    let config = network_config(&a.preset, a.channels, a.kernel_size, a.radius_scale)?;
    if a.batch == 0 {
        return Err("--batch: must be at least 1".into());
    }
    for (flag, s) in [
        ("--noise-position", a.noise_position),
        ("--noise-velocity", a.noise_velocity),
    ] {
        if let Some(s) = s
            && !(s.is_finite() && s >= 0.0)
        {
            return Err(format!(
                "{flag}: {s} is not a finite, non-negative deviation"
            ));
        }
    }
    if let Some(s) = a.impact_share
        && !(0.0..=1.0).contains(&s)
    {
        return Err(format!("--impact-share: {s} is not in [0, 1]"));
    }
    if let Some(k) = a.pushforward
        && k > MAX_PUSHFORWARD
    {
        return Err(format!(
            "--pushforward: {k} steps; at most {MAX_PUSHFORWARD}"
        ));
    }
    if let Some(w) = a.wall_weight
        && !(w.is_finite() && w >= 0.0)
    {
        return Err(format!("--wall-weight: {w} is not a finite A ≥ 0"));
    }
    if let Some(k) = a.unroll
        && !UNROLL_STEPS.contains(&k)
    {
        return Err(format!(
            "--unroll: {k} steps; from {} to {}",
            UNROLL_STEPS.start(),
            UNROLL_STEPS.end()
        ));
    }
    if let Some(g) = a.step_decay
        && !(g > 0.0 && g <= 1.0)
    {
        return Err(format!("--step-decay: {g} is not in (0, 1]"));
    }
    let ckpt = a.out.join("checkpoint.safetensors");
    let log_path = a.out.join("metrics.jsonl");
    // Everything that can refuse the run does so before the run directory exists.
    let init = match (&a.init, ckpt.exists()) {
        (Some(path), false) => Some(init_from(path, &config)?),
        _ => None,
    };
    let (mut train, mut valid) = (Vec::new(), Vec::new());
    for d in &a.data {
        let (t, v) = splits(d)?;
        train.extend(t);
        valid.extend(v);
    }
    let gpu = open_gpu(adapter)?;
    if a.out.exists() && !a.out.is_dir() {
        return Err(format!(
            "{}: --out exists and is not a directory",
            a.out.display()
        ));
    }
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    // One run per directory: two would interleave metrics.jsonl and each other's checkpoints.
    let _lock = lf_data::DirLock::acquire(&a.out, "lf train").map_err(|e| e.to_string())?;
    let mut trainer = if ckpt.exists() {
        let t = Trainer::load(&gpu, &ckpt, Some(&config))?;
        eprintln!("resuming {} at iteration {}", ckpt.display(), t.iteration);
        if let Some(init) = &a.init {
            eprintln!("--init {}: ignored, the run resumes", init.display());
        }
        trim_log(&log_path, t.iteration)?;
        t
    } else {
        let weights = init.unwrap_or_else(|| init_weights(&config, a.seed));
        let _ = std::fs::remove_file(&log_path);
        Trainer::new(&gpu, weights, a.batch, a.seed)
    };
    if let Some(n) = a.schedule_iterations {
        if n == 0 {
            return Err("--schedule-iterations: must be at least 1".into());
        }
        if n != trainer.schedule_iterations {
            eprintln!(
                "LR schedule scaled to {n} iterations (was {})",
                trainer.schedule_iterations
            );
        }
        trainer.set_schedule_iterations(n);
    }
    let noise = TrainingNoise {
        position: a.noise_position.unwrap_or(trainer.noise.position),
        velocity: a.noise_velocity.unwrap_or(trainer.noise.velocity),
    };
    if noise != trainer.noise {
        eprintln!(
            "training noise: position σ {} m, velocity σ {} m/s (was {}, {})",
            noise.position, noise.velocity, trainer.noise.position, trainer.noise.velocity
        );
    }
    trainer.noise = noise;
    adopt(
        a.impact_share,
        &mut trainer.impact_share,
        "impact-weighted share of the draws",
    );
    adopt(
        a.pushforward,
        &mut trainer.pushforward,
        "pushforward steps before each window",
    );
    adopt(
        a.wall_weight,
        &mut trainer.wall_weight,
        "the loss's wall weight A",
    );
    adopt(
        a.unroll,
        &mut trainer.unroll,
        "steps of the unroll the loss scores",
    );
    adopt(
        a.step_decay,
        &mut trainer.step_decay,
        "the unroll's step decay",
    );
    let windows: usize = train
        .iter()
        .map(|s| s.unroll_windows(trainer.unroll as usize))
        .sum();
    if windows == 0 {
        return Err(format!(
            "--data: no training scene has the {} frames an unroll of {} steps needs",
            trainer.unroll + 1,
            trainer.unroll
        ));
    }
    eprintln!(
        "training {} → {} iterations, batch {}, {} scenes / {windows} windows ({} validation scenes), network {}",
        trainer.iteration,
        a.iterations,
        trainer.batch,
        train.len(),
        valid.len(),
        config.to_json()
    );
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(|e| format!("{}: {e}", log_path.display()))?;
    let bar = ProgressBar::new(a.iterations);
    bar.set_position(trainer.iteration);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} it  loss {msg}  {elapsed} eta {eta}")
            .expect("template"),
    );
    let t0 = Instant::now();
    while trainer.iteration < a.iterations {
        let s = trainer.step(&train).map_err(|e| e.to_string())?;
        bar.set_position(s.iteration);
        bar.set_message(format!("{:.4}", s.loss));
        let mut line = serde_json::json!({
            "iteration": s.iteration, "loss": s.loss, "lr": s.lr,
            "seconds": t0.elapsed().as_secs_f64(),
        });
        if !valid.is_empty() && (s.iteration % a.validate_every == 0 || s.iteration == a.iterations)
        {
            let per: Vec<WindowErrors> = valid
                .iter()
                .map(|sc| window_errors(&gpu, &trainer.weights, sc, a.valid_stride))
                .collect::<Result<_, _>>()
                .map_err(|e| e.to_string())?;
            let v = pool(&per);
            let mut j = validation_json(&v);
            let mut seq = String::new();
            if a.valid_frames > 1 {
                let d: Vec<SequenceScore> = valid
                    .iter()
                    .map(|sc| sequence_rollout(&gpu, &trainer.weights, sc, a.valid_frames))
                    .collect::<Result<_, _>>()
                    .map_err(|e| e.to_string())?;
                let (mean, outside) = sequence_summary(&d);
                j["sequence_mean_nearest_distance"] = mean.into();
                j["sequence_most_outside"] = outside.into();
                seq = format!(", sequence {mean:.3e} m, {outside} particles outside at worst");
            }
            bar.println(format!(
                "iteration {}: validation n+1 {:.3e} m, n+2 {:.3e} m (gravity only {:.3e}, {:.3e}), \
                 {} outside after one step (gravity only {}){seq}",
                s.iteration,
                v.n1,
                v.n2,
                v.n1_gravity,
                v.n2_gravity,
                v.n1_outside,
                v.n1_outside_gravity
            ));
            line["validation"] = j;
        }
        writeln!(log, "{line}").map_err(|e| format!("{}: {e}", log_path.display()))?;
        if s.iteration % a.checkpoint_every == 0 || s.iteration == a.iterations {
            log.flush().map_err(|e| e.to_string())?;
            trainer.save(&ckpt)?;
            write_metrics_mcap(&log_path, &a.out.join("metrics.mcap"))?;
        }
    }
    bar.finish();
    trainer.save(&ckpt)?;
    let model = a.out.join("model.safetensors");
    atomic_write(&model, &trainer.weights.to_bytes())?;
    eprintln!("wrote {} and {}", model.display(), ckpt.display());
    Ok(())
}

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Model weights (safetensors; the network config is read from the file's metadata).
    #[arg(long)]
    model: PathBuf,
    /// Dataset root (its `valid/` is used) or one directory of scene files; repeat to
    /// pool several, as `train`'s validation line pools its datasets' `valid/` scenes.
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// Every k-th window for the n+1/n+2 errors.
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// Frames of each scene's whole-sequence rollout.
    #[arg(long, default_value_t = 100)]
    max_frames: usize,
    /// JSON output file (atomic); stdout when absent.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn eval(adapter: Option<&str>, a: EvalArgs) -> CliResult {
    if let Some(out) = &a.out {
        lf_data::atomic::check_target(out).map_err(|e| format!("--out: {e}"))?;
    }
    let weights = Weights::load_described(&a.model).map_err(|e| e.to_string())?;
    let mut scenes = Vec::new();
    for data in &a.data {
        let valid = data.join("valid");
        scenes.extend(load_split(if valid.is_dir() { &valid } else { data })?);
    }
    let gpu = open_gpu(adapter)?;
    let mut per = Vec::new();
    let mut rows = Vec::new();
    for sc in &scenes {
        let e = window_errors(&gpu, &weights, sc, a.stride).map_err(|e| e.to_string())?;
        let d = sequence_rollout(&gpu, &weights, sc, a.max_frames).map_err(|e| e.to_string())?;
        let mut j = validation_json(&e);
        j["scene"] = sc.path.display().to_string().into();
        j["sequence_frames"] = d.frames.into();
        j["sequence_mean_nearest_distance"] = d.mean_nearest.into();
        j["sequence_most_outside"] = d.max_outside.into();
        j["sequence_first_outside_frame"] = d.first_outside.into();
        rows.push(j);
        per.push((e, d));
    }
    let all = pool(&per.iter().map(|p| p.0).collect::<Vec<_>>());
    let mut overall = validation_json(&all);
    let (mean, outside) = sequence_summary(&per.iter().map(|p| p.1).collect::<Vec<_>>());
    overall["sequence_mean_nearest_distance"] = mean.into();
    overall["sequence_most_outside"] = outside.into();
    let report = serde_json::json!({
        "model": a.model.display().to_string(),
        "network": weights.config.to_json(),
        "adapter": gpu.describe(),
        "scenes": rows,
        "overall": overall,
    });
    let text = serde_json::to_string_pretty(&report).expect("json");
    match &a.out {
        Some(p) => atomic_write(p, text.as_bytes())?,
        None => println!("{text}"),
    }
    Ok(())
}
