//! A training run in its directory: the lock, resume from the checkpoint, the iteration
//! loop with its validation cadence, the JSON-lines log (and its MCAP copy) and atomic
//! checkpoints. `lf train` parses its flags and calls [`RunDir::open`] and [`run`].
//!
//! ```text
//! DIR/checkpoint.safetensors  weights, Adam state and the run's settings (resumed)
//! DIR/metrics.jsonl           one JSON object per iteration; validation every k
//! DIR/metrics.mcap            the same log as MCAP channel /train/metrics
//! DIR/model.safetensors       the final weights
//! DIR/.lf.lock                held while a run is in the directory
//! ```
//!
//! A data-parallel run ([`RunDir::open_in`], `crate::parallel`) has one directory for all
//! its ranks: rank 0 locks it, resumes from it and writes it; the others get rank 0's
//! checkpoint bytes at the start and write nothing.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::Instant;

use lf_data::DirLock;
use lf_gpu::Gpu;
use lf_sim::{Network, NetworkConfig, Weights};

use crate::dataset::Scene;
use crate::metrics::{SequenceScore, WindowErrors, pool, sequence_rollout, window_errors};
use crate::parallel::{Collective, Timed};
use crate::{IterationStats, TrainError, Trainer};

/// A run directory, locked for this process (or, in a data-parallel run, for rank 0).
pub struct RunDir {
    pub path: PathBuf,
    _lock: Option<DirLock>,
    group: Option<Rc<dyn Collective>>,
}

impl RunDir {
    /// Creates (if needed) and locks `path`: a second run into it is refused with the
    /// holder's PID, since two would interleave the log and overwrite each other's
    /// checkpoints.
    pub fn open(path: &Path) -> Result<Self, TrainError> {
        if path.exists() && !path.is_dir() {
            return Err(TrainError::invalid(path, "exists and is not a directory"));
        }
        std::fs::create_dir_all(path).map_err(TrainError::io(path))?;
        let lock = DirLock::acquire(path, "lf train")?;
        Ok(Self {
            path: path.to_owned(),
            _lock: Some(lock),
            group: None,
        })
    }

    /// [`Self::open`] for a run whose batches `group`'s ranks share (`None`: this process
    /// alone): rank 0 opens and locks it, the others only name it.
    pub fn open_in(path: &Path, group: Option<Rc<dyn Collective>>) -> Result<Self, TrainError> {
        let Some(group) = group else {
            return Self::open(path);
        };
        let mut dir = match group.rank() {
            0 => Self::open(path)?,
            _ => Self {
                path: path.to_owned(),
                _lock: None,
                group: None,
            },
        };
        dir.group = Some(group);
        Ok(dir)
    }

    /// The ranks the run's batches are split over, if any.
    pub fn group(&self) -> Option<&dyn Collective> {
        self.group.as_deref()
    }

    /// Whether this process writes the directory (all but ranks other than 0).
    pub fn writes(&self) -> bool {
        self.group().is_none_or(|g| g.rank() == 0)
    }

    pub fn checkpoint(&self) -> PathBuf {
        checkpoint_path(&self.path)
    }

    pub fn log(&self) -> PathBuf {
        self.path.join("metrics.jsonl")
    }

    /// The checkpoint's trainer (its log trimmed to the iterations it covers), or a new
    /// trainer of `init` (the log started afresh).
    pub fn resume_or_start<'g>(
        &self,
        gpu: &'g Gpu,
        config: &NetworkConfig,
        init: impl FnOnce() -> Weights,
        batch: usize,
        seed: u64,
    ) -> Result<(Trainer<'g>, bool), TrainError> {
        let ckpt = self.checkpoint();
        let (t, resumed) = if !self.writes() {
            // Replaced by rank 0's below; nothing of this rank's own is read.
            (None, false)
        } else if ckpt.exists() {
            let t = Trainer::load(gpu, &ckpt, Some(config))?;
            trim_log(&self.log(), t.iteration)?;
            (Some(t), true)
        } else {
            let _ = std::fs::remove_file(self.log());
            (Some(Trainer::new(gpu, init(), batch, seed)), false)
        };
        let asked = serde_json::json!({"network": config.to_json(), "batch": batch, "seed": seed});
        let resumed = self.share_flag(resumed);
        let t = self.share(&asked, t, |b| {
            Trainer::from_checkpoint_bytes(gpu, b, &ckpt, Some(config))
        })?;
        Ok((t, resumed))
    }

    /// Every rank's copy of rank 0's `trainer` (which rank 0 passes; the others, which
    /// write nothing, pass None): its checkpoint bytes, sent to every rank and read back
    /// with `load`. First the ranks' own `asked` (the network, batch and seed each was
    /// given) must agree, since rank 0's alone are used. Outside a split run: `trainer`.
    pub fn share<T: Learner>(
        &self,
        asked: &serde_json::Value,
        trainer: Option<T>,
        load: impl FnOnce(&[u8]) -> Result<T, TrainError>,
    ) -> Result<T, TrainError> {
        let Some(group) = self.group() else {
            return Ok(trainer.expect("this process writes"));
        };
        crate::parallel::agree(group, asked, &[])?;
        let mut bytes = match &trainer {
            Some(t) => t.checkpoint_bytes()?,
            None => Vec::new(),
        };
        group.broadcast(&mut bytes);
        match trainer {
            Some(t) => Ok(t),
            None => load(&bytes),
        }
    }

    /// Rank 0's `flag` on every rank (whether it resumed, for the words each prints).
    pub fn share_flag(&self, flag: bool) -> bool {
        let Some(group) = self.group() else {
            return flag;
        };
        let mut b = vec![flag as u8];
        group.broadcast(&mut b);
        b == [1]
    }
}

/// Where a run directory keeps its checkpoint.
pub fn checkpoint_path(dir: &Path) -> PathBuf {
    dir.join("checkpoint.safetensors")
}

/// How often a run validates and checkpoints.
#[derive(Clone, Copy, Debug)]
pub struct Cadence {
    /// Train until this many iterations are done in total.
    pub iterations: u64,
    /// Validate every k iterations (and at the last).
    pub validate_every: u64,
    /// Every k-th window of the validation scenes.
    pub valid_stride: usize,
    /// Frames of each validation scene's whole-sequence rollout (≤ 1: none).
    pub valid_frames: usize,
    /// Checkpoint every k iterations (and at the last).
    pub checkpoint_every: u64,
}

/// Topic of the metrics log in `metrics.mcap` (and of `lf train --live`).
pub const METRICS_TOPIC: &str = "/train/metrics";

/// What the loop tells its caller (a progress bar, a terminal, a live view).
pub enum Event<'a> {
    Iteration(&'a IterationStats),
    /// A validation's line, in words.
    Validation(String),
    /// The iteration's record, just appended to `metrics.jsonl` as this JSON.
    Logged(&'a serde_json::Value),
}

/// The mean over scenes of their sequence distances, and the sum over scenes of each
/// one's most particles outside the container in any frame (0: every rollout stayed in).
pub fn sequence_summary(d: &[SequenceScore]) -> (f64, usize) {
    let mean = d.iter().map(|s| s.mean_nearest).sum::<f64>() / d.len() as f64;
    (mean, d.iter().map(|s| s.max_outside).sum())
}

/// The validation errors as the log writes them.
pub fn validation_json(e: &WindowErrors) -> serde_json::Value {
    serde_json::json!({
        "windows": e.windows,
        "n1": e.n1, "n2": e.n2,
        "n1_gravity_only": e.n1_gravity, "n2_gravity_only": e.n2_gravity,
        "n1_outside": e.n1_outside, "n1_outside_gravity_only": e.n1_outside_gravity,
    })
}

/// What [`run`] trains, whatever the network: an iteration at a time, its checkpoint,
/// and the network as it stands (validated, and written as the model).
pub trait Learner {
    /// Iterations done.
    fn iteration(&self) -> u64;
    /// One iteration: a batch, its summed gradient, one optimiser step.
    fn step(&mut self, scenes: &[Scene]) -> Result<IterationStats, TrainError>;
    /// Writes the checkpoint atomically.
    fn save(&self, path: &Path) -> Result<(), TrainError>;
    /// The network with the current weights.
    fn network(&self) -> &dyn Network;
    /// The model file of the current weights.
    fn model_bytes(&self) -> Vec<u8>;
    /// [`Self::step`] with the batch split over `group`'s ranks, giving the same bytes for
    /// any number of ranks (`crate::parallel`). The learners without it refuse.
    fn step_split(
        &mut self,
        _scenes: &[Scene],
        _group: &dyn Collective,
    ) -> Result<IterationStats, TrainError> {
        Err(TrainError::Setting(
            "this trainer has no data-parallel (MPI) step".into(),
        ))
    }
    /// What every rank of a split run must agree on: the network, its weights and
    /// optimiser state, and the settings, as one JSON object of named fields.
    fn agreement(&self) -> Result<serde_json::Value, TrainError> {
        Err(TrainError::Setting(
            "this trainer has no data-parallel (MPI) step".into(),
        ))
    }
    /// The checkpoint's bytes (compared across ranks after steps).
    fn checkpoint_bytes(&self) -> Result<Vec<u8>, TrainError> {
        Err(TrainError::Setting(
            "this trainer has no data-parallel (MPI) step".into(),
        ))
    }
}

impl Learner for Trainer<'_> {
    fn iteration(&self) -> u64 {
        self.iteration
    }

    fn step(&mut self, scenes: &[Scene]) -> Result<IterationStats, TrainError> {
        Trainer::step(self, scenes)
    }

    fn save(&self, path: &Path) -> Result<(), TrainError> {
        Trainer::save(self, path)
    }

    fn network(&self) -> &dyn Network {
        &self.weights
    }

    fn model_bytes(&self) -> Vec<u8> {
        self.weights.to_bytes()
    }

    fn step_split(
        &mut self,
        scenes: &[Scene],
        group: &dyn Collective,
    ) -> Result<IterationStats, TrainError> {
        Trainer::step_split(self, scenes, group)
    }

    fn agreement(&self) -> Result<serde_json::Value, TrainError> {
        // The checkpoint holds the weights, the optimiser and every setting; the named
        // ones go in the clear, so that a difference names its flag.
        Ok(serde_json::json!({
            "network": self.weights.config.to_json(),
            "batch": self.batch,
            "seed": self.seed,
            "iteration": self.iteration,
            "schedule_iterations": self.schedule_iterations,
            "noise_position": self.noise.position,
            "noise_velocity": self.noise.velocity,
            "impact_share": self.impact_share,
            "pushforward": self.pushforward,
            "wall_weight": self.wall_weight,
            "unroll": self.unroll,
            "step_decay": self.step_decay,
            "checkpoint_sha256": crate::parallel::sha256_hex(&self.checkpoint_bytes()?),
        }))
    }

    fn checkpoint_bytes(&self) -> Result<Vec<u8>, TrainError> {
        Trainer::checkpoint_bytes(self)
    }
}

/// Trains `trainer` on `train` to `cadence.iterations`, validating on `valid`, logging
/// and checkpointing into `dir`; writes the final model. Resumes where the trainer is.
/// With the directory's group ([`RunDir::open_in`]), every batch is split over its ranks
/// ([`Learner::step_split`]), which first agree on the model, settings and data; only
/// rank 0 validates and writes, and the log gains each step's seconds and the seconds
/// spent communicating.
pub fn run(
    gpu: &Gpu,
    trainer: &mut dyn Learner,
    train: &[Scene],
    valid: &[Scene],
    dir: &RunDir,
    cadence: Cadence,
    on: &mut dyn FnMut(Event<'_>),
) -> Result<PathBuf, TrainError> {
    let (ckpt, log_path) = (dir.checkpoint(), dir.log());
    let group = dir.group();
    if let Some(g) = group {
        let mut agreed = trainer.agreement()?;
        agreed["iterations"] = cadence.iterations.into();
        agreed["checkpoint_every"] = cadence.checkpoint_every.into();
        crate::parallel::agree(g, &agreed, train)?;
    }
    if !dir.writes() {
        return follow(
            gpu,
            trainer,
            train,
            group.expect("a follower has a group"),
            cadence,
        );
    }
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(TrainError::io(&log_path))?;
    let t0 = Instant::now();
    while trainer.iteration() < cadence.iterations {
        let t_step = Instant::now();
        let (s, comm) = match group {
            Some(g) => {
                let timed = Timed::new(g);
                (
                    trainer.step_split(train, &timed)?,
                    Some(timed.seconds.get()),
                )
            }
            None => (trainer.step(train)?, None),
        };
        on(Event::Iteration(&s));
        let mut line = serde_json::json!({
            "iteration": s.iteration, "loss": s.loss, "lr": s.lr,
            "seconds": t0.elapsed().as_secs_f64(),
        });
        if let (Some(g), Some(comm)) = (group, comm) {
            line["ranks"] = g.size().into();
            line["step_seconds"] = t_step.elapsed().as_secs_f64().into();
            line["comm_seconds"] = comm.into();
        }
        let last = s.iteration == cadence.iterations;
        if !valid.is_empty() && (s.iteration % cadence.validate_every == 0 || last) {
            let (j, words) = validate(gpu, trainer.network(), valid, cadence)?;
            on(Event::Validation(format!(
                "iteration {}: {words}",
                s.iteration
            )));
            line["validation"] = j;
        }
        writeln!(log, "{line}").map_err(TrainError::io(&log_path))?;
        on(Event::Logged(&line));
        if s.iteration % cadence.checkpoint_every == 0 || last {
            if let Some(g) = group {
                let state = trainer.checkpoint_bytes()?;
                crate::parallel::check_same_state(g, &state, &gpu.describe(), s.iteration)?;
            }
            log.flush().map_err(TrainError::io(&log_path))?;
            trainer.save(&ckpt)?;
            write_metrics_mcap(&log_path, &dir.path.join("metrics.mcap"))?;
        }
    }
    trainer.save(&ckpt)?;
    let model = dir.path.join("model.safetensors");
    lf_data::atomic::write(&model, &trainer.model_bytes())?;
    Ok(model)
}

/// A rank other than 0 of a split run: the same steps and the same checks at the
/// checkpoints as rank 0, nothing written. Returns the model's path (rank 0's).
fn follow(
    gpu: &Gpu,
    trainer: &mut dyn Learner,
    train: &[Scene],
    group: &dyn Collective,
    cadence: Cadence,
) -> Result<PathBuf, TrainError> {
    while trainer.iteration() < cadence.iterations {
        let s = trainer.step_split(train, group)?;
        if s.iteration % cadence.checkpoint_every == 0 || s.iteration == cadence.iterations {
            let state = trainer.checkpoint_bytes()?;
            crate::parallel::check_same_state(group, &state, &gpu.describe(), s.iteration)?;
        }
    }
    Ok(PathBuf::new())
}

/// The validation line: the n+1/n+2 errors (and the sequence rollouts) over `valid`.
fn validate(
    gpu: &Gpu,
    net: &dyn Network,
    valid: &[Scene],
    cadence: Cadence,
) -> Result<(serde_json::Value, String), TrainError> {
    let per: Vec<WindowErrors> = valid
        .iter()
        .map(|sc| window_errors(gpu, net, sc, cadence.valid_stride))
        .collect::<Result<_, _>>()?;
    let v = pool(&per);
    let mut j = validation_json(&v);
    let mut seq = String::new();
    if cadence.valid_frames > 1 {
        let d: Vec<SequenceScore> = valid
            .iter()
            .map(|sc| sequence_rollout(gpu, net, sc, cadence.valid_frames))
            .collect::<Result<_, _>>()?;
        let (mean, outside) = sequence_summary(&d);
        j["sequence_mean_nearest_distance"] = mean.into();
        j["sequence_most_outside"] = outside.into();
        seq = format!(", sequence {mean:.3e} m, {outside} particles outside at worst");
    }
    let words = format!(
        "validation n+1 {:.3e} m, n+2 {:.3e} m (gravity only {:.3e}, {:.3e}), \
         {} outside after one step (gravity only {}){seq}",
        v.n1, v.n2, v.n1_gravity, v.n2_gravity, v.n1_outside, v.n1_outside_gravity
    );
    Ok((j, words))
}

/// Keeps the log lines of iterations a checkpoint covers (a resumed run redoes the rest).
/// A last line without its newline is a write that a kill cut short and goes; any other
/// line that is not a log record is refused, never silently dropped.
pub fn trim_log(path: &Path, upto: u64) -> Result<(), TrainError> {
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
                TrainError::invalid(
                    path,
                    format!(
                        "line {} is not a log record with an `iteration`; \
                         repair or remove the file to resume",
                        i + 1
                    ),
                )
            })?;
        if it <= upto {
            kept.push_str(l);
            kept.push('\n');
        }
    }
    Ok(lf_data::atomic::write(path, kept.as_bytes())?)
}

/// The JSON-lines log as an MCAP channel `/train/metrics`, one message per line stamped
/// at `iteration` seconds (wall time restarts on resume; iterations do not), rewritten
/// whole (atomically) at each checkpoint.
fn write_metrics_mcap(log: &Path, out: &Path) -> Result<(), TrainError> {
    let text = std::fs::read_to_string(log).map_err(TrainError::io(log))?;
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
    Ok(lf_data::write_json_log(out, METRICS_TOPIC, &records)?)
}
