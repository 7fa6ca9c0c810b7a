//! `lf train` and `lf eval`: the paper's training on a dataset in the `generate` layout,
//! with validation, a JSON-lines log, atomic checkpoints and exact resume; and the
//! paper's metrics of a model on a dataset, as JSON.

use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use lf_sim::{NetworkConfig, Weights};
use lf_train::dataset::{Scene, load_split};
use lf_train::metrics::{pool, sequence_rollout, window_errors};
use lf_train::run::{Cadence, Event, RunDir, sequence_summary, validation_json};
use lf_train::{MAX_PUSHFORWARD, TrainingNoise, UNROLL_STEPS, init_weights};

use crate::{CliResult, atomic_write, open_gpu};

#[derive(clap::Args)]
pub struct TrainArgs {
    /// The network to train: cconv (Ummenhofer et al. 2020), gns (Sanchez-Gonzalez et al.
    /// 2020, LagrangeBench's recipe; its flags below) or dmcf (Prantl et al. 2022, DMCF's
    /// recipe).
    #[arg(long, default_value = "cconv")]
    pub(crate) arch: String,
    /// Dataset directory: `train/` and `valid/` inside (the `generate` layout), or one
    /// directory of scene files (then no validation). Repeat to train on several; their
    /// scenes are pooled in the order given.
    #[arg(long, required = true)]
    pub(crate) data: Vec<PathBuf>,
    /// Start a new run from these weights (a model or checkpoint file of the same
    /// network) instead of a random init; a fresh optimiser and LR schedule. Ignored when
    /// the run directory already has a checkpoint (that run is resumed).
    #[arg(long)]
    pub(crate) init: Option<PathBuf>,
    /// Run directory: checkpoint.safetensors, metrics.jsonl, model.safetensors. An existing
    /// checkpoint there is resumed.
    #[arg(long, default_value = "out/train")]
    pub(crate) out: PathBuf,
    /// Network preset: paper (32/64/64/3), small (16/32/32/3) or tiny (8/16/16/3).
    #[arg(long, default_value = "small")]
    pub(crate) preset: String,
    /// Override the preset's layer widths, e.g. 16,32,32,3 (the last must be 3).
    #[arg(long, value_delimiter = ',')]
    pub(crate) channels: Option<Vec<usize>>,
    /// Kernel cells per axis.
    #[arg(long)]
    pub(crate) kernel_size: Option<usize>,
    /// Filter radius in units of 6 particle radii (the paper's 1.5).
    #[arg(long)]
    pub(crate) radius_scale: Option<f32>,
    /// Scale the paper's LR schedule (halvings from 25k of 50k on) to this many
    /// iterations; default: the paper's 50k, or the checkpoint's when resuming.
    #[arg(long)]
    pub(crate) schedule_iterations: Option<u64>,
    /// Train until this many iterations are done in total.
    #[arg(long, default_value_t = 1000)]
    pub(crate) iterations: u64,
    /// Samples per iteration; default each recipe's: cconv 16 (the paper), gns 2
    /// (LagrangeBench), dmcf 8 (DMCF).
    #[arg(long)]
    pub(crate) batch: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Validate every k iterations (n+1/n+2 errors on every `valid-stride`-th window).
    #[arg(long, default_value_t = 100)]
    pub(crate) validate_every: u64,
    #[arg(long, default_value_t = 10)]
    pub(crate) valid_stride: usize,
    /// Frames of each validation scene's whole-sequence rollout (0: skip), scored by the
    /// mean distance from each ground-truth particle to the nearest predicted one and by
    /// the most particles outside the container in any frame.
    #[arg(long, default_value_t = 50)]
    pub(crate) valid_frames: usize,
    /// Training noise (Sanchez-Gonzalez et al. 2020): the standard deviation in m of
    /// Gaussian noise added to each input position, the targets left clean. Default 0
    /// (the paper), or the checkpoint's when resuming.
    #[arg(long)]
    pub(crate) noise_position: Option<f32>,
    /// The same on each input velocity, in m/s.
    #[arg(long)]
    pub(crate) noise_velocity: Option<f32>,
    /// Share of the draws, in expectation, weighted by each window's departure from free
    /// fall (mean |x₂ − 2x₁ + x₀ − g·dt²|, large at impacts) instead of uniform; kept in
    /// the checkpoint. Default 0 (the paper's uniform draws).
    #[arg(long)]
    pub(crate) impact_share: Option<f32>,
    /// Pushforward steps (Brandstetter et al. 2022): each window's input state is the
    /// network's own rollout of this many steps (no gradient) from the ground truth
    /// before it, so the loss teaches the answer to the states rollouts drift into; kept
    /// in the checkpoint. Default 0 (the paper: clean ground-truth inputs).
    #[arg(long)]
    pub(crate) pushforward: Option<u32>,
    /// The loss's wall weight A (beyond the paper): a particle with boundary neighbours
    /// at x* weighs 1 + A times its importance exp(−n/40), so the particles a step throws
    /// at a wall count more than their share; kept in the checkpoint. Default 0 (the
    /// paper's loss).
    #[arg(long)]
    pub(crate) wall_weight: Option<f32>,
    /// Steps of the unroll the loss scores (beyond the paper's 2, its default): longer
    /// unrolls carry the gradient back through more of an impact; kept in the
    /// checkpoint. From 2 to 8.
    #[arg(long)]
    pub(crate) unroll: Option<u32>,
    /// The unroll's step decay γ in (0, 1]: the first two steps weigh 1 in the loss and
    /// each later one γ times the one before (normalised to sum 1), so a long unroll
    /// trains stability without taking the weight off the first steps; kept in the
    /// checkpoint. Default 1 (every step 1/N).
    #[arg(long)]
    pub(crate) step_decay: Option<f32>,
    /// Beyond the paper: the gradient also flows through each unrolled step's neighbour
    /// geometry (the relative positions its convolutions saw), not only through the
    /// correction and the integrator; kept in the checkpoint (`false` turns it off on
    /// resume). Default off (the paper's frozen geometry).
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    pub(crate) through_positions: Option<bool>,
    /// Write the checkpoint every k iterations (and at the end).
    #[arg(long, default_value_t = 10)]
    pub(crate) checkpoint_every: u64,
    /// `--live`: each metrics record streams as JSON on /train/metrics, stamped at
    /// `iteration` seconds as in metrics.mcap.
    #[command(flatten)]
    pub(crate) live: crate::live::LiveArgs,
    #[command(flatten)]
    pub(crate) gns: crate::train_gns::GnsArgs,
}

impl TrainArgs {
    /// `--batch`, or the architecture's recipe's.
    pub(crate) fn batch(&self) -> usize {
        self.batch.unwrap_or(match self.arch.as_str() {
            lf_sim::gns::GNS => 2,
            lf_sim::dmcf::DMCF => 8,
            _ => 16,
        })
    }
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
) -> CliResult<NetworkConfig> {
    let layer_channels = match preset {
        "paper" => vec![32, 64, 64, 3],
        "small" => vec![16, 32, 32, 3],
        "tiny" => vec![8, 16, 16, 3],
        other => {
            return Err(format!("--preset: unknown preset `{other}` (paper, small, tiny)").into());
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
            return Err(format!("--kernel-size: {k} is outside 1..=16").into());
        }
        c.kernel_size = [k; 3];
    }
    if let Some(r) = radius_scale {
        if !(r.is_finite() && r > 0.0 && r <= 4.0) {
            return Err(format!("--radius-scale: {r} is outside (0, 4]").into());
        }
        c.radius_scale = r;
    }
    Ok(c)
}

/// The weights the trainer's backward runs on: only architectures that have one.
fn trainable<'n>(net: &'n dyn lf_sim::Network, path: &Path) -> CliResult<&'n Weights> {
    net.cconv().ok_or_else(|| {
        format!(
            "{}: architecture `{}` has no backward yet; lf train trains `{}`",
            path.display(),
            net.architecture(),
            lf_sim::CCONV
        )
        .into()
    })
}

/// The weights of `path` (model or checkpoint), which must be of network `config`.
fn init_from(path: &Path, config: &NetworkConfig) -> CliResult<Weights> {
    let net = crate::import_model::load_network(path).map_err(|e| format!("--init: {e}"))?;
    let w = trainable(net.as_ref(), path)?.clone();
    if w.config != *config {
        return Err(format!(
            "--init {}: weights of another network ({}), this run asks for {}",
            path.display(),
            w.config.to_json(),
            config.to_json()
        )
        .into());
    }
    Ok(w)
}

pub(crate) fn splits(data: &Path) -> CliResult<(Vec<Scene>, Vec<Scene>)> {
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

pub fn train(adapter: Option<&str>, a: TrainArgs) -> CliResult {
    crate::ranks::run(|group| train_ranked(adapter, a, group))
}

/// `lf train` on this process alone, or as one of `group`'s ranks (`crate::ranks`).
fn train_ranked(adapter: Option<&str>, a: TrainArgs, group: crate::ranks::Group) -> CliResult {
    if a.batch == Some(0) {
        return Err("--batch: must be at least 1".into());
    }
    match a.arch.as_str() {
        lf_sim::CCONV => {}
        lf_sim::gns::GNS => return crate::train_gns::train(adapter, a, group),
        lf_sim::dmcf::DMCF => return crate::train_dmcf::train(adapter, a, group),
        other => {
            return Err(format!(
                "--arch: `{other}` is not an architecture lf train trains ({}, {}, {})",
                lf_sim::CCONV,
                lf_sim::gns::GNS,
                lf_sim::dmcf::DMCF
            )
            .into());
        }
    }
    a.gns.refuse_with_cconv()?;
    let config = network_config(&a.preset, a.channels.clone(), a.kernel_size, a.radius_scale)?;
    for (flag, s) in [
        ("--noise-position", a.noise_position),
        ("--noise-velocity", a.noise_velocity),
    ] {
        if let Some(s) = s
            && !(s.is_finite() && s >= 0.0)
        {
            return Err(format!("{flag}: {s} is not a finite, non-negative deviation").into());
        }
    }
    if let Some(s) = a.impact_share
        && !(0.0..=1.0).contains(&s)
    {
        return Err(format!("--impact-share: {s} is not in [0, 1]").into());
    }
    if let Some(k) = a.pushforward
        && k > MAX_PUSHFORWARD
    {
        return Err(format!("--pushforward: {k} steps; at most {MAX_PUSHFORWARD}").into());
    }
    if let Some(w) = a.wall_weight
        && !(w.is_finite() && w >= 0.0)
    {
        return Err(format!("--wall-weight: {w} is not a finite A ≥ 0").into());
    }
    if let Some(k) = a.unroll
        && !UNROLL_STEPS.contains(&k)
    {
        return Err(format!(
            "--unroll: {k} steps; from {} to {}",
            UNROLL_STEPS.start(),
            UNROLL_STEPS.end()
        )
        .into());
    }
    if let Some(g) = a.step_decay
        && !(g > 0.0 && g <= 1.0)
    {
        return Err(format!("--step-decay: {g} is not in (0, 1]").into());
    }
    let ckpt = lf_train::run::checkpoint_path(&a.out);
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
    let metrics = crate::live::Topic::Json(lf_train::run::METRICS_TOPIC);
    // One live server per run: rank 0's (the others would take the same port).
    if group.as_ref().is_none_or(|g| g.rank() == 0) {
        crate::live::start(&a.live, &[metrics])?;
    }
    let gpu = crate::ranks::open_gpu(adapter, group.as_deref())?;
    let dir = RunDir::open_in(&a.out, group)?;
    let init = || init.unwrap_or_else(|| init_weights(&config, a.seed));
    let (mut trainer, resumed) = dir.resume_or_start(&gpu, &config, init, a.batch(), a.seed)?;
    if resumed {
        eprintln!(
            "resuming {} at iteration {}",
            ckpt.display(),
            trainer.iteration
        );
        if let Some(init) = &a.init {
            eprintln!("--init {}: ignored, the run resumes", init.display());
        }
    }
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
    adopt(
        a.through_positions,
        &mut trainer.through_positions,
        "gradients through the unrolled steps' geometry",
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
        )
        .into());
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
    drive(&gpu, &mut trainer, &train, &valid, &dir, &a)
}

/// The run loop of any network's trainer with the command's progress bar, validation
/// lines and live stream; says what it wrote.
pub(crate) fn drive(
    gpu: &lf_gpu::Gpu,
    trainer: &mut dyn lf_train::run::Learner,
    train: &[Scene],
    valid: &[Scene],
    dir: &RunDir,
    a: &TrainArgs,
) -> CliResult {
    // Ranks other than 0 of a split run draw no bar and write nothing.
    let bar = match dir.writes() {
        true => ProgressBar::new(a.iterations),
        false => ProgressBar::hidden(),
    };
    bar.set_position(trainer.iteration());
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} it  loss {msg}  {elapsed} eta {eta}")
            .expect("template"),
    );
    let cadence = Cadence {
        iterations: a.iterations,
        validate_every: a.validate_every,
        valid_stride: a.valid_stride,
        valid_frames: a.valid_frames,
        checkpoint_every: a.checkpoint_every,
    };
    let model = lf_train::run::run(gpu, trainer, train, valid, dir, cadence, &mut |e| match e {
        Event::Iteration(s) => {
            bar.set_position(s.iteration);
            bar.set_message(format!("{:.4}", s.loss));
        }
        Event::Validation(line) => bar.println(line),
        Event::Logged(record) => {
            let it = record["iteration"].as_u64().unwrap_or(0);
            let topic = lf_train::run::METRICS_TOPIC;
            crate::live::json(topic, it * 1_000_000_000, &record.to_string());
        }
    })?;
    bar.finish();
    if dir.writes() {
        eprintln!(
            "wrote {} and {}",
            model.display(),
            dir.checkpoint().display()
        );
    }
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
    /// `--shard I/N` / `auto`: only the scenes at positions i (in the order listed) with
    /// i mod N = I; the report names the shard, its `overall` pools its scenes only.
    #[command(flatten)]
    shard: crate::shard::ShardArgs,
}

pub fn eval(adapter: Option<&str>, a: EvalArgs) -> CliResult {
    if let Some(out) = &a.out {
        lf_data::atomic::check_target(out).map_err(|e| format!("--out: {e}"))?;
    }
    let shard = a.shard.resolve()?;
    let net = crate::import_model::load_network(&a.model)?;
    let mut scenes = Vec::new();
    for data in &a.data {
        let valid = data.join("valid");
        scenes.extend(load_split(if valid.is_dir() { &valid } else { data })?);
    }
    if let Some(s) = shard {
        let mut i = 0;
        scenes.retain(|_| (s.owns(i), i += 1).0);
    }
    let gpu = open_gpu(adapter)?;
    let mut per = Vec::new();
    let mut rows = Vec::new();
    for sc in &scenes {
        let e = window_errors(&gpu, net.as_ref(), sc, a.stride)?;
        let d = sequence_rollout(&gpu, net.as_ref(), sc, a.max_frames)?;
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
    let mut report = serde_json::json!({
        "model": a.model.display().to_string(),
        "architecture": net.architecture(),
        "network": net.config_json(),
        "adapter": gpu.describe(),
        "scenes": rows,
        "overall": overall,
    });
    if let Some(s) = shard {
        report["shard"] = s.json();
    }
    let text = serde_json::to_string_pretty(&report).expect("json");
    match &a.out {
        Some(p) => atomic_write(p, text.as_bytes())?,
        None => println!("{text}"),
    }
    Ok(())
}
