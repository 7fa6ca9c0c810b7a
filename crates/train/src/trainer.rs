//! The training loop (docs/design/cconv.md, "Training loss and optimiser"): batches of
//! windows drawn with a seeded generator, randomly rotated about gravity, gradients summed
//! over the batch on the GPU ([`TrainGraph`]), Adam with the paper's schedule, checkpoints
//! that resume bit for bit.
//!
//! A checkpoint is one safetensors file: every parameter by name, `adam.m`, `adam.v`
//! (flat, `parameter_shapes` order), `checkpoint.state` (u64: iteration, Adam step,
//! generator state, batch size, seed, the schedule's length (see
//! [`LrSchedule::paper_over`]; checkpoints with 5 entries are the paper's 50k), and the
//! training noise's two deviations and the impact share as f64 bits, then the
//! pushforward steps, then the loss's wall weight as f64 bits, then the unroll's steps
//! (each absent in older checkpoints: none, 0, 0, 0, 2)) and
//! metadata `lfluids.config` (the network; the one metadata entry, so the bytes do not
//! depend on a hash map's order). It is written to a temporary name and renamed, so a
//! kill leaves the previous one intact.

use std::path::{Path, PathBuf};

use lf_gpu::{Gpu, GpuBuf};
use lf_sim::{NetworkConfig, SimError, Simulator, Weights};

use crate::dataset::{Scene, rotate_y};
use crate::{
    Adam, AdamConfig, AdamState, LrSchedule, Sample, SceneBoundary, SplitMix64, TrainGraph,
    TrainingNoise,
};

use crate::checkpoint::STATE;
use crate::parallel::Collective;

/// What an impact CDF was computed for: the scenes' paths and the unroll's steps.
type ImpactKey = (Vec<String>, u32);

/// The most pushforward steps a run may take ([`Trainer::pushforward`]): each costs a
/// network step per sample, and a window needs that many frames before it.
pub const MAX_PUSHFORWARD: u32 = 16;

/// The unroll's steps a run may take ([`Trainer::unroll`]): the paper's 2 at least (a
/// window's impact spans three frames), and at most 8 (each step keeps its activations
/// and neighbour lists on the device).
pub const UNROLL_STEPS: std::ops::RangeInclusive<u32> = 2..=8;

/// Why training could not go on: an iteration that could not be taken, or a scene,
/// split directory, checkpoint or run directory that is not what was expected. Each
/// file's variant carries its path; the Display texts are the CLI's error lines.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A non-finite loss or gradient: the iteration, the scene file and window frame.
    #[error(
        "iteration {iteration}: non-finite loss or gradient ({loss}) on {scene} frame {frame}; \
         stopped before the update, the last checkpoint is intact"
    )]
    NonFinite {
        iteration: u64,
        scene: String,
        frame: usize,
        loss: f32,
    },
    /// A file or directory that is not what was expected: `expected` says what it
    /// lacks or holds instead (a scene without a boundary, a split without scenes, a
    /// log line that is not a record, a checkpoint of another network).
    #[error("{}: {expected}", path.display())]
    Invalid { path: PathBuf, expected: String },
    /// A checkpoint without the tensor `name` (not a checkpoint?).
    #[error("{}: tensor `{name}` missing (not a checkpoint?)", path.display())]
    MissingTensor { path: PathBuf, name: String },
    /// A checkpoint tensor `name` that is not what was expected (its dtype and shape,
    /// or a setting out of range).
    #[error("{}: tensor `{name}`: {expected}", path.display())]
    Tensor {
        path: PathBuf,
        name: String,
        expected: String,
    },
    /// A training noise deviation (`name`: position or velocity) that is negative or
    /// not finite.
    #[error("training noise {name}: {sigma} is not a finite, non-negative standard deviation")]
    Noise { name: &'static str, sigma: f32 },
    /// A setting out of range (the step decay, the unroll) or a split without windows.
    #[error("{0}")]
    Setting(String),
    /// Reading or writing `path` failed.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint at `path` that safetensors cannot parse.
    #[error("{}: {source}", path.display())]
    Safetensors {
        path: PathBuf,
        #[source]
        source: safetensors::SafeTensorError,
    },
    /// A checkpoint safetensors cannot serialise.
    #[error(transparent)]
    Serialize(safetensors::SafeTensorError),
    /// A pushforward rollout of `scene` from window `frame` failed.
    #[error("{} frame {frame}: pushforward rollout: {source}", scene.display())]
    Pushforward {
        scene: PathBuf,
        frame: usize,
        #[source]
        source: SimError,
    },
    /// The ranks of a data-parallel run disagree (on the model, the settings, the data,
    /// or the weights after a step): the words name the rank and the field or file.
    #[error("{0}")]
    Ranks(String),
    /// The dataset layer (reading a scene, the lock, an atomic write, the MCAP log).
    #[error(transparent)]
    Data(#[from] lf_data::Error),
    /// A model file's weights or description.
    #[error(transparent)]
    Weights(#[from] lf_sim::WeightsError),
    /// The simulator (a boundary, a forward or backward pass, a validation rollout).
    #[error(transparent)]
    Sim(#[from] SimError),
}

impl TrainError {
    /// `path` is not what was expected: `expected` in words.
    pub fn invalid(path: &Path, expected: impl Into<String>) -> Self {
        TrainError::Invalid {
            path: path.to_owned(),
            expected: expected.into(),
        }
    }

    /// Reading or writing `path` failed with `source`.
    pub fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Self + '_ {
        move |source| TrainError::Io {
            path: path.to_owned(),
            source,
        }
    }

    fn tensor(path: &Path, name: &str, expected: impl Into<String>) -> Self {
        TrainError::Tensor {
            path: path.to_owned(),
            name: name.to_owned(),
            expected: expected.into(),
        }
    }
}

/// Everything a run carries from one iteration to the next.
pub struct Trainer<'g> {
    gpu: &'g Gpu,
    pub weights: Weights,
    graph: TrainGraph<'g>,
    adam: Adam,
    params: GpuBuf<f32>,
    pub schedule: LrSchedule,
    /// The length the paper's schedule is scaled to ([`LrSchedule::paper_over`]).
    pub schedule_iterations: u64,
    pub batch: usize,
    pub seed: u64,
    /// Iterations done.
    pub iteration: u64,
    /// Input noise per sample ([`TrainingNoise`]); none by default, as the paper.
    pub noise: TrainingNoise,
    /// Share of the draws, in expectation, that pick a window with probability
    /// proportional to its [`Scene::impact`] instead of uniformly; 0 (the paper's uniform
    /// draws) by default.
    pub impact_share: f32,
    /// Steps of the network's own rollout, without gradient, that make a window's input
    /// state (the pushforward trick, Brandstetter et al. 2022): the loss then scores the
    /// answer to the states rollouts drift into, not only to clean ground truth. 0 (the
    /// paper) by default. See [`Trainer::window_sample`].
    pub pushforward: u32,
    /// The loss's wall weight A (`crate::loss`): particles with boundary neighbours at
    /// x* weigh `1 + A` times the paper's importance. 0 (the paper's loss) by default.
    pub wall_weight: f32,
    /// Steps of the unroll that the loss scores (the paper's 2 by default): longer
    /// unrolls train through more of an impact, the gradient flowing back through every
    /// step's positions. Within [`UNROLL_STEPS`].
    pub unroll: u32,
    /// The unroll's step decay γ ∈ (0, 1] (`crate::loss::step_weights`): the first two
    /// steps weigh 1, each later one γ times the one before. 1 (every step 1/N) by
    /// default.
    pub step_decay: f32,
    /// Train through the unrolled steps' neighbour geometry
    /// ([`TrainGraph::set_through_positions`]; off, the paper's frozen geometry, by
    /// default).
    pub through_positions: bool,
    rng: SplitMix64,
    /// The windows' cumulative impact, for the scene set and unroll it was computed on.
    impact_cdf: Option<(ImpactKey, Vec<f64>)>,
}

fn flatten(w: &Weights) -> Vec<f32> {
    w.config
        .parameter_shapes()
        .iter()
        .flat_map(|(name, _)| w.get(name).iter().copied())
        .collect()
}

fn unflatten(config: &NetworkConfig, flat: &[f32]) -> Weights {
    let mut off = 0;
    let tensors = config
        .parameter_shapes()
        .into_iter()
        .map(|(name, shape)| {
            let len: usize = shape.iter().product();
            off += len;
            (name, flat[off - len..off].to_vec())
        })
        .collect();
    Weights {
        config: config.clone(),
        tensors,
    }
}

/// Iteration summary.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IterationStats {
    pub iteration: u64,
    /// `128·Σ L / batch`, the paper's total.
    pub loss: f32,
    pub lr: f64,
}

impl<'g> Trainer<'g> {
    pub fn new(gpu: &'g Gpu, weights: Weights, batch: usize, seed: u64) -> Self {
        let n = weights
            .config
            .parameter_shapes()
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum();
        Self::restore(
            gpu,
            weights,
            batch,
            seed,
            0,
            AdamState::new(n),
            SplitMix64::new(seed),
        )
    }

    fn restore(
        gpu: &'g Gpu,
        weights: Weights,
        batch: usize,
        seed: u64,
        iteration: u64,
        adam: AdamState,
        rng: SplitMix64,
    ) -> Self {
        assert!(batch > 0, "a batch of no samples");
        let params = gpu.upload("train params", &flatten(&weights));
        Self {
            gpu,
            graph: TrainGraph::new(gpu, &weights),
            adam: Adam::from_state(gpu, AdamConfig::default(), &adam),
            params,
            weights,
            schedule: LrSchedule::paper(),
            schedule_iterations: LrSchedule::PAPER_ITERATIONS,
            batch,
            seed,
            iteration,
            noise: TrainingNoise::default(),
            impact_share: 0.0,
            pushforward: 0,
            wall_weight: 0.0,
            unroll: 2,
            step_decay: 1.0,
            through_positions: false,
            rng,
            impact_cdf: None,
        }
    }

    /// Uses the paper's schedule scaled to `iterations` in all.
    pub fn set_schedule_iterations(&mut self, iterations: u64) {
        self.schedule_iterations = iterations;
        self.schedule = LrSchedule::paper_over(iterations);
    }

    /// A window index over all scenes' windows: uniform, or with probability
    /// `impact_share` weighted by the windows' impact. A share of 0 draws one number, as
    /// before the option existed.
    fn draw(&mut self, scenes: &[Scene], total: usize) -> usize {
        if self.impact_share > 0.0 && self.rng.next_f64() < self.impact_share as f64 {
            let steps = self.unroll as usize;
            let key = (
                scenes
                    .iter()
                    .map(|s| s.path.display().to_string())
                    .collect(),
                self.unroll,
            );
            if self.impact_cdf.as_ref().is_none_or(|(k, _)| *k != key) {
                let (dt, g) = (self.weights.config.dt, self.weights.config.gravity);
                let mut acc = 0.0;
                let cdf = scenes
                    .iter()
                    .flat_map(|s| (0..s.unroll_windows(steps)).map(move |k| s.impact(k, dt, g)))
                    .map(|w| {
                        acc += w;
                        acc
                    })
                    .collect();
                self.impact_cdf = Some((key, cdf));
            }
            let cdf = &self.impact_cdf.as_ref().expect("just computed").1;
            let last = *cdf.last().expect("total > 0");
            if last > 0.0 {
                let u = self.rng.next_f64() * last;
                return cdf.partition_point(|&c| c <= u).min(total - 1);
            }
        }
        (self.rng.next_u64() % total as u64) as usize
    }

    /// Window `k` of `scene` rotated by `angle` about y. With `pushforward` > 0 its input
    /// state `(x0, v0)` is instead the network's own rollout (the current weights, no
    /// gradient) of `min(pushforward, k)` steps from ground-truth frame `k − steps`,
    /// rotated the same way; the targets stay the ground truth's frames `k+1` to
    /// `k+unroll`, so the loss asks the network to bring its own drift back. Windows at the
    /// start of a scene get fewer steps (none at frame 0).
    pub fn window_sample(&self, scene: &Scene, k: usize, angle: f32) -> Result<Sample, SimError> {
        let mut sample = rotate_y(&scene.sample(k, self.unroll as usize), angle);
        let steps = (self.pushforward as usize).min(k);
        if steps > 0 {
            let start = rotate_y(&scene.sample(k - steps, 1), angle);
            let mut sim = Simulator::new(self.gpu, &self.weights, start.particle_set())?;
            for _ in 0..steps {
                sim.step()?;
            }
            sample.x0 = sim.positions();
            sample.v0 = sim.velocities();
        }
        Ok(sample)
    }

    /// One iteration: `batch` windows drawn over all scenes' windows ([`Self::draw`]),
    /// each rotated by a random angle about y, its input pushed forward
    /// ([`Self::window_sample`]) and noised when those are on; the summed gradient; one
    /// Adam step.
    pub fn step(&mut self, scenes: &[Scene]) -> Result<IterationStats, TrainError> {
        self.step_in(scenes, None)
    }

    /// [`Self::step`] with the batch split over `group`'s ranks (`crate::parallel`): the
    /// same draws on every rank, the gradient of sample `b` on rank `b mod K` alone, the
    /// per-sample gradients gathered and summed in batch order, the same Adam step.
    pub fn step_split(
        &mut self,
        scenes: &[Scene],
        group: &dyn Collective,
    ) -> Result<IterationStats, TrainError> {
        self.step_in(scenes, Some(group))
    }

    fn step_in(
        &mut self,
        scenes: &[Scene],
        group: Option<&dyn Collective>,
    ) -> Result<IterationStats, TrainError> {
        if !(self.step_decay > 0.0 && self.step_decay <= 1.0) {
            return Err(TrainError::Setting(format!(
                "a step decay of {}, not in (0, 1]",
                self.step_decay
            )));
        }
        if !UNROLL_STEPS.contains(&self.unroll) {
            return Err(TrainError::Setting(format!(
                "an unroll of {} steps (from {} to {})",
                self.unroll,
                UNROLL_STEPS.start(),
                UNROLL_STEPS.end()
            )));
        }
        let steps = self.unroll as usize;
        let total: usize = scenes.iter().map(|s| s.unroll_windows(steps)).sum();
        if total == 0 {
            return Err(TrainError::Setting(format!(
                "the training split has no windows of {} frames",
                steps + 1
            )));
        }
        let weight = 1.0 / self.batch as f32;
        self.graph.wall_weight = self.wall_weight;
        self.graph.step_decay = self.step_decay;
        if self.graph.through_positions() != self.through_positions {
            self.graph
                .set_through_positions(self.through_positions, &self.weights);
        }
        let mut loss = 0.0f32;
        // Split: this rank's per-sample gradients, each followed by its loss; every
        // sample's scene and frame (for the errors).
        let (mut own, mut origin) = (Vec::new(), Vec::new());
        for b in 0..self.batch {
            let mut pick = self.draw(scenes, total);
            let scene = scenes.iter().find(|s| {
                let hit = pick < s.unroll_windows(steps);
                if !hit {
                    pick -= s.unroll_windows(steps);
                }
                hit
            });
            let scene = scene.expect("pick < total");
            let angle = (self.rng.next_f64() * std::f64::consts::TAU) as f32;
            origin.push((scene, pick));
            if let Some(g) = group
                && b % g.size() != g.rank()
            {
                // Another rank's sample: only its noise's draws, to keep the generator
                // in step (the count is the particles', whatever the positions).
                self.noise
                    .apply(&mut scene.sample(pick, steps), &mut self.rng);
                continue;
            }
            let mut sample = self.window_sample(scene, pick, angle).map_err(|source| {
                TrainError::Pushforward {
                    scene: scene.path.clone(),
                    frame: pick,
                    source,
                }
            })?;
            self.noise.apply(&mut sample, &mut self.rng);
            let boundary = SceneBoundary::new(
                self.gpu,
                &self.weights.config,
                &sample.box_positions,
                &sample.box_normals,
            )?;
            let l = self
                .graph
                .accumulate(&boundary, &sample, weight, b == 0 || group.is_some())?;
            if group.is_some() {
                own.extend(self.gpu.read(self.graph.grads()));
                own.push(l.loss);
                continue;
            }
            if !l.loss.is_finite() {
                return Err(TrainError::NonFinite {
                    iteration: self.iteration,
                    scene: scene.path.display().to_string(),
                    frame: pick,
                    loss: l.loss,
                });
            }
            loss += l.loss * weight;
        }
        if let Some(g) = group {
            loss = self.combine(g, own, &origin, weight)?;
        }
        if !self.graph.grads_finite() {
            return Err(TrainError::NonFinite {
                iteration: self.iteration,
                scene: "(the batch's summed gradient)".into(),
                frame: 0,
                loss,
            });
        }
        let lr = self.schedule.lr(self.iteration);
        self.adam
            .step(self.gpu, &self.params, self.graph.grads(), lr);
        self.weights = unflatten(&self.weights.config, &self.gpu.read(&self.params));
        self.graph.set_weights(&self.weights);
        self.iteration += 1;
        Ok(IterationStats {
            iteration: self.iteration,
            loss,
            lr,
        })
    }

    /// Gathers every rank's per-sample gradients (`own`: this rank's, sample `b` is rank
    /// `b mod K`'s `b / K`-th) and writes their sum, in batch order, as the batch's
    /// gradient; returns the batch's loss. The same additions for any K.
    fn combine(
        &mut self,
        group: &dyn Collective,
        mut own: Vec<f32>,
        origin: &[(&Scene, usize)],
        weight: f32,
    ) -> Result<f32, TrainError> {
        let (n, k) = (self.graph.n_params(), group.size());
        let (width, per) = (n + 1, self.batch.div_ceil(k));
        // Ranks with fewer samples pad, so that every rank sends the same length.
        own.resize(per * width, 0.0);
        let all = group.all_gather_f32(&own);
        let (mut sum, mut loss) = (vec![0.0f32; n], 0.0f32);
        for (b, (scene, frame)) in origin.iter().enumerate() {
            let at = ((b % k) * per + b / k) * width;
            let v = &all[at..at + width];
            if !v[n].is_finite() {
                return Err(TrainError::NonFinite {
                    iteration: self.iteration,
                    scene: scene.path.display().to_string(),
                    frame: *frame,
                    loss: v[n],
                });
            }
            loss += v[n] * weight;
            sum.iter_mut().zip(&v[..n]).for_each(|(s, g)| *s += g);
        }
        self.gpu.write(self.graph.grads(), &sum);
        Ok(loss)
    }

    /// Writes the checkpoint atomically (temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        Ok(lf_data::atomic::write(path, &self.checkpoint_bytes()?)?)
    }

    /// The checkpoint file's bytes.
    pub fn checkpoint_bytes(&self) -> Result<Vec<u8>, TrainError> {
        let adam = self.adam.state(self.gpu);
        let state: [u64; 14] = [
            self.iteration,
            adam.step,
            self.rng.state(),
            self.batch as u64,
            self.seed,
            self.schedule_iterations,
            (self.noise.position as f64).to_bits(),
            (self.noise.velocity as f64).to_bits(),
            (self.impact_share as f64).to_bits(),
            self.pushforward as u64,
            (self.wall_weight as f64).to_bits(),
            self.unroll as u64,
            (self.step_decay as f64).to_bits(),
            self.through_positions as u64,
        ];
        let shapes = self.weights.config.parameter_shapes();
        let params: Vec<(String, Vec<usize>, &[f32])> = shapes
            .into_iter()
            .map(|(n, sh)| {
                let d = self.weights.get(&n);
                (n, sh, d)
            })
            .collect();
        crate::checkpoint::serialize(&params, &adam, &state, self.weights.metadata())
    }

    /// Resumes from a checkpoint; its network must be `expect` (when given).
    pub fn load(
        gpu: &'g Gpu,
        path: &Path,
        expect: Option<&NetworkConfig>,
    ) -> Result<Self, TrainError> {
        let bytes = std::fs::read(path).map_err(TrainError::io(path))?;
        Self::from_checkpoint_bytes(gpu, &bytes, path, expect)
    }

    /// [`Self::load`] of a checkpoint's bytes (`path` names it in errors).
    pub fn from_checkpoint_bytes(
        gpu: &'g Gpu,
        bytes: &[u8],
        path: &Path,
        expect: Option<&NetworkConfig>,
    ) -> Result<Self, TrainError> {
        let config = Weights::described_config(bytes, path)?;
        if let Some(want) = expect
            && *want != config
        {
            return Err(TrainError::invalid(
                path,
                format!(
                    "checkpoint of another network ({}), this run asks for {}",
                    config.to_json(),
                    want.to_json()
                ),
            ));
        }
        let weights = Weights::from_bytes(bytes, path, &config)?;
        // Older checkpoints' states have 5, 6, 8, 9, 10, 11, 12 or 13 entries.
        let (m, v, s) = crate::checkpoint::read_state(
            bytes,
            path,
            flatten(&weights).len(),
            &[14, 13, 12, 11, 10, 9, 8, 6, 5],
        )?;
        let state = AdamState { step: s[1], m, v };
        let mut t = Self::restore(
            gpu,
            weights,
            s[3] as usize,
            s[4],
            s[0],
            state,
            SplitMix64::new(s[2]),
        );
        t.set_schedule_iterations(s.get(5).copied().unwrap_or(LrSchedule::PAPER_ITERATIONS));
        let sigma = |k: usize| s.get(k).map_or(0.0, |&b| f64::from_bits(b) as f32);
        t.noise = TrainingNoise {
            position: sigma(6),
            velocity: sigma(7),
        };
        t.noise
            .validate()
            .map_err(|e| TrainError::tensor(path, STATE, e.to_string()))?;
        t.impact_share = sigma(8);
        if !(0.0..=1.0).contains(&t.impact_share) {
            return Err(TrainError::tensor(
                path,
                STATE,
                format!("impact share {} is not in [0, 1]", t.impact_share),
            ));
        }
        t.pushforward = match s.get(9).copied().unwrap_or(0) {
            k if k <= MAX_PUSHFORWARD as u64 => k as u32,
            k => {
                return Err(TrainError::tensor(
                    path,
                    STATE,
                    format!("{k} pushforward steps (at most {MAX_PUSHFORWARD})",),
                ));
            }
        };
        t.wall_weight = sigma(10);
        if !(t.wall_weight.is_finite() && t.wall_weight >= 0.0) {
            return Err(TrainError::tensor(
                path,
                STATE,
                format!("wall weight {} is not a finite A ≥ 0", t.wall_weight),
            ));
        }
        t.unroll = match s.get(11).copied().unwrap_or(2) {
            k if (*UNROLL_STEPS.start() as u64..=*UNROLL_STEPS.end() as u64).contains(&k) => {
                k as u32
            }
            k => {
                return Err(TrainError::tensor(
                    path,
                    STATE,
                    format!(
                        "an unroll of {k} steps (from {} to {})",
                        UNROLL_STEPS.start(),
                        UNROLL_STEPS.end()
                    ),
                ));
            }
        };
        t.step_decay = s.get(12).map_or(1.0, |&b| f64::from_bits(b) as f32);
        if !(t.step_decay > 0.0 && t.step_decay <= 1.0) {
            return Err(TrainError::tensor(
                path,
                STATE,
                format!("step decay {} is not in (0, 1]", t.step_decay),
            ));
        }
        t.through_positions = match s.get(13).copied().unwrap_or(0) {
            0 => false,
            1 => true,
            b => {
                return Err(TrainError::tensor(
                    path,
                    STATE,
                    format!("through-positions flag {b}, not 0 or 1"),
                ));
            }
        };
        Ok(t)
    }
}
