//! Training GNS (Sanchez-Gonzalez et al. 2020) the way LagrangeBench 0.2.0 trains it
//! (docs/design/gns.md, "Training"), on the engine's run loop, Adam and checkpoints:
//!
//! * a sample is a window of `history + 1` frames of a scene and the frame after it;
//! * random-walk noise on the input positions (each velocity step `N(0, σ/√history)`,
//!   summed along the window, none on the boundary), the target acceleration corrected
//!   by the last step's noise so the next position stays the ground truth's
//!   (`learning_to_simulate`'s `next_position_adjusted`);
//! * the loss: the squared error of the normalised acceleration, summed over the axes,
//!   averaged over the fluid particles and over the batch;
//! * the learning rate's exponential decay ([`ExponentialDecay`]);
//! * the normalisation statistics and the container's bounds computed from the training
//!   scenes ([`dataset_statistics`]) and stored in the model's config;
//! * pushforward (Brandstetter et al. 2022) as an option: the window's input history is
//!   the network's own rollout of `k` steps (no gradient) from the ground truth before it.
//!
//! The checkpoint ([`crate::checkpoint`]) holds every parameter (so it is a GNS model
//! file), the Adam moments and the state words: iteration, Adam step, generator state,
//! batch, seed, pushforward steps, the schedule's start, end and rate (f64 bits) and its
//! steps.

use std::path::Path;

use lf_gpu::{Gpu, GpuBuf};
use lf_sim::gns::gpu::GpuSimulator;
use lf_sim::gns::{Gns, GnsConfig, GnsState};
use lf_sim::reference::ContainerBox;
use lf_sim::{Network, Simulate};

use crate::dataset::Scene;
use crate::parallel::Collective;
use crate::run::Learner;
use crate::schedule::ExponentialDecay;
use crate::{Adam, AdamConfig, AdamState, IterationStats, SplitMix64, TrainError};

/// The most pushforward steps a GNS run may take.
pub const MAX_PUSHFORWARD: u32 = 8;

/// The windows of `scene` for a history of `h` velocities: `h + 1` input frames and the
/// target after them.
pub fn windows(scene: &Scene, h: usize) -> usize {
    scene.positions.len().saturating_sub(h + 1)
}

/// Per-axis `(mean, std)` of the fluid's velocities `x_t − x_{t−1}` and accelerations
/// `x_{t+1} − 2x_t + x_{t−1}` in frame units over every frame of `scenes` (f64 sums in
/// scene, frame, particle order), and the container's bounds: the bounding box of the
/// first scene's boundary, which, unless `any_container` (a model whose wall distances
/// are to each scene's own container, [`GnsConfig::bounds_from_boundary`]), every scene
/// must share (the wall features are then the distances to one container's walls).
#[allow(clippy::type_complexity)]
pub fn dataset_statistics(
    scenes: &[Scene],
    any_container: bool,
) -> Result<([[f32; 3]; 4], [[f32; 2]; 3]), TrainError> {
    let first = scenes
        .first()
        .ok_or_else(|| TrainError::Setting("no training scenes".into()))?;
    let bounds_of = |s: &Scene| {
        let b = ContainerBox::of(&s.box_positions);
        [0, 1, 2].map(|a| [b.lo[a], b.hi[a]])
    };
    let bounds = bounds_of(first);
    for s in scenes {
        let b = bounds_of(s);
        let same = (0..3).all(|a| (0..2).all(|k| (b[a][k] - bounds[a][k]).abs() <= 1e-4));
        if !same && !any_container {
            return Err(TrainError::invalid(
                &s.path,
                format!(
                    "/boundary spans {b:?}, {} spans {bounds:?}: GNS's wall features are \
                     distances to one container, so every training scene needs the same",
                    first.path.display()
                ),
            ));
        }
    }
    #[derive(Default)]
    struct Moments {
        n: f64,
        sum: [f64; 3],
        sq: [f64; 3],
    }
    impl Moments {
        fn add(&mut self, d: [f32; 3]) {
            self.n += 1.0;
            for ((s, q), &x) in self.sum.iter_mut().zip(&mut self.sq).zip(&d) {
                *s += x as f64;
                *q += (x as f64).powi(2);
            }
        }
        fn mean_std(&self) -> ([f32; 3], [f32; 3]) {
            let mean = self.sum.map(|s| s / self.n);
            let std = std::array::from_fn(|a| {
                (self.sq[a] / self.n - mean[a] * mean[a]).max(0.0).sqrt() as f32
            });
            (mean.map(|m| m as f32), std)
        }
    }
    let (mut vel, mut acc) = (Moments::default(), Moments::default());
    for s in scenes {
        let x = &s.positions;
        for t in 1..x.len() {
            for i in 0..x[t].len() {
                vel.add(std::array::from_fn(|a| x[t][i][a] - x[t - 1][i][a]));
                if t + 1 < x.len() {
                    acc.add(std::array::from_fn(|a| {
                        x[t + 1][i][a] - 2.0 * x[t][i][a] + x[t - 1][i][a]
                    }));
                }
            }
        }
    }
    if acc.n == 0.0 {
        return Err(TrainError::Setting(
            "the training scenes have no three consecutive frames".into(),
        ));
    }
    let ((vm, vs), (am, as_)) = (vel.mean_std(), acc.mean_std());
    // A std of 0 (a still axis) would divide by zero: a floor far below any motion.
    let floor = |s: [f32; 3]| s.map(|v| v.max(1e-8));
    Ok(([vm, floor(vs), am, floor(as_)], bounds))
}

/// Everything a GNS run carries from one iteration to the next.
pub struct GnsTrainer<'g> {
    gpu: &'g Gpu,
    pub gns: Gns,
    adam: Adam,
    params: GpuBuf<f32>,
    grads: GpuBuf<f32>,
    pub schedule: ExponentialDecay,
    pub batch: usize,
    pub seed: u64,
    /// Iterations done.
    pub iteration: u64,
    /// Pushforward steps before each window (0: clean ground-truth inputs).
    pub pushforward: u32,
    rng: SplitMix64,
}

fn flatten(g: &Gns) -> Vec<f32> {
    g.config
        .parameter_shapes()
        .iter()
        .flat_map(|(name, _)| g.get(name).iter().copied())
        .collect()
}

fn unflatten(g: &mut Gns, flat: &[f32]) {
    let mut off = 0;
    for (name, shape) in g.config.parameter_shapes() {
        let len: usize = shape.iter().product();
        g.tensors.insert(name, flat[off..off + len].to_vec());
        off += len;
    }
}

/// Adds the random-walk noise to a window's input `frames` (`[h + 1][n]`, oldest first)
/// and gives the target acceleration in frame units: each velocity step gets
/// `N(0, std/√h)` (frame 0 stays clean, so the newest frame's noise `n_h` is the sum), and
/// `a = (x_{h+1} + n_h) − 2 x̃_h + x̃_{h−1}`, so that integrating it from the noisy
/// state lands on the ground truth's next position shifted by `n_h` (the velocity's
/// noise is corrected in one step). A std of 0 draws nothing.
pub fn noised_target(
    frames: &mut [Vec<[f32; 3]>],
    next: &[[f32; 3]],
    std: f32,
    rng: &mut SplitMix64,
) -> Vec<[f32; 3]> {
    let h = frames.len() - 1;
    let n = next.len();
    let mut walk = vec![[0.0f32; 3]; n];
    if std > 0.0 {
        let step_std = std as f64 / (h as f64).sqrt();
        for frame in frames.iter_mut().skip(1) {
            for (w, x) in walk.iter_mut().zip(frame.iter_mut()) {
                for a in 0..3 {
                    w[a] += (step_std * rng.normal()) as f32;
                    x[a] += w[a];
                }
            }
        }
    }
    let (x, xp) = (&frames[h], &frames[h - 1]);
    (0..n)
        .map(|i| std::array::from_fn(|a| (next[i][a] + walk[i][a]) - 2.0 * x[i][a] + xp[i][a]))
        .collect()
}

impl<'g> GnsTrainer<'g> {
    pub fn new(gpu: &'g Gpu, gns: Gns, batch: usize, seed: u64) -> Self {
        let n = flatten(&gns).len();
        Self::restore(
            gpu,
            gns,
            batch,
            seed,
            0,
            AdamState::new(n),
            SplitMix64::new(seed),
        )
    }

    fn restore(
        gpu: &'g Gpu,
        gns: Gns,
        batch: usize,
        seed: u64,
        iteration: u64,
        adam: AdamState,
        rng: SplitMix64,
    ) -> Self {
        assert!(batch > 0, "a batch of no samples");
        let flat = flatten(&gns);
        Self {
            gpu,
            params: gpu.upload("gns train params", &flat),
            grads: gpu.zeros("gns train grads", flat.len().max(1)),
            adam: Adam::from_state(gpu, AdamConfig::default(), &adam),
            gns,
            schedule: ExponentialDecay::lagrangebench(),
            batch,
            seed,
            iteration,
            pushforward: 0,
            rng,
        }
    }

    /// The input state of window `k` of `scene` (its target is frame `k + h + 1`): frames
    /// `k ..= k + h`, or, with pushforward, the network's own rollout into them from the
    /// ground truth `pushforward` frames earlier (fewer at a scene's start).
    pub fn window(&self, scene: &Scene, k: usize) -> Result<GnsState, TrainError> {
        let h = self.gns.config.history;
        let boundary = self.gns.config.nodes_of(&scene.box_positions);
        let gns = self.gns.in_container(&scene.box_positions)?;
        let steps = (self.pushforward as usize).min(k);
        let start = k - steps;
        let mut state = GnsState {
            frames: scene.positions[start..=start + h].to_vec(),
            boundary,
        };
        if steps > 0 {
            let mut sim = GpuSimulator::from_state(self.gpu, &gns, &state);
            for _ in 0..steps {
                sim.step().map_err(|source| TrainError::Pushforward {
                    scene: scene.path.clone(),
                    frame: k,
                    source,
                })?;
            }
            state = sim.state();
        }
        Ok(state)
    }

    /// One iteration: [`Self::batch_gradient`], then one Adam step.
    pub fn step(&mut self, scenes: &[Scene]) -> Result<IterationStats, TrainError> {
        self.step_in(scenes, None)
    }

    /// [`Self::step`] with the batch split over `group`'s ranks (`crate::parallel`). The
    /// per-sample gradients are summed in batch order on the CPU as in [`Self::step`], so
    /// any number of ranks gives the plain step's bytes.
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
        let (loss, sum) = self.batch_gradient_in(scenes, group)?;
        self.gpu.write(&self.grads, &sum);
        let lr = self.schedule.lr(self.iteration);
        self.adam.step(self.gpu, &self.params, &self.grads, lr);
        let flat = self.gpu.read(&self.params);
        unflatten(&mut self.gns, &flat);
        self.iteration += 1;
        Ok(IterationStats {
            iteration: self.iteration,
            loss,
            lr,
        })
    }

    /// The batch's loss and summed gradient (flat, in [`GnsConfig::parameter_shapes`]
    /// order): `batch` windows drawn uniformly over all scenes' windows, each noised
    /// ([`noised_target`]), its loss's gradient on the GPU; a non-finite loss or gradient
    /// stops before any update.
    pub fn batch_gradient(&mut self, scenes: &[Scene]) -> Result<(f32, Vec<f32>), TrainError> {
        self.batch_gradient_in(scenes, None)
    }

    /// [`Self::batch_gradient`]; with a group, sample `b` is rank `b mod K`'s and the
    /// ranks gather the per-sample gradients (each followed by its loss) before the sum.
    fn batch_gradient_in(
        &mut self,
        scenes: &[Scene],
        group: Option<&dyn Collective>,
    ) -> Result<(f32, Vec<f32>), TrainError> {
        self.schedule.check().map_err(TrainError::Setting)?;
        let c = self.gns.config.clone();
        let h = c.history;
        let total: usize = scenes.iter().map(|s| windows(s, h)).sum();
        if total == 0 {
            return Err(TrainError::Setting(format!(
                "the training split has no windows of {} frames (a history of {h} \
                 velocities and the target)",
                h + 2
            )));
        }
        let (_, _, am, as_) = c.effective_stats();
        let shapes = c.parameter_shapes();
        let mut sum = vec![0.0f32; flatten(&self.gns).len()];
        let mut loss = 0.0f32;
        let (mut own, mut origin) = (Vec::new(), Vec::new());
        let weight = 1.0 / self.batch as f32;
        for b in 0..self.batch {
            let mut pick = (self.rng.next_u64() % total as u64) as usize;
            let scene = scenes
                .iter()
                .find(|s| {
                    let hit = pick < windows(s, h);
                    if !hit {
                        pick -= windows(s, h);
                    }
                    hit
                })
                .expect("pick < total");
            origin.push((scene, pick));
            let target = &scene.positions[pick + h + 1];
            if let Some(g) = group
                && b % g.size() != g.rank()
            {
                // Another rank's sample: only its noise's draws (their count is the
                // window's shape's, not its values', so no pushforward is needed).
                let mut frames = scene.positions[pick..=pick + h].to_vec();
                noised_target(&mut frames, target, c.noise_std, &mut self.rng);
                continue;
            }
            let mut state = self.window(scene, pick)?;
            let nf = target.len();
            let target_acc: Vec<[f32; 3]> =
                noised_target(&mut state.frames, target, c.noise_std, &mut self.rng)
                    .into_iter()
                    .map(|acc| std::array::from_fn(|a| (acc[a] - am[a]) / as_[a]))
                    .collect();
            let mut l = 0.0f32;
            let gns = self.gns.in_container(&scene.box_positions)?;
            let mut sim = GpuSimulator::from_state(self.gpu, &gns, &state);
            let (_, grads) = sim.gradients_of(|acc| {
                let mut g = vec![0.0f32; acc.len()];
                for i in 0..nf {
                    for a in 0..3 {
                        let d = acc[3 * i + a] - target_acc[i][a];
                        l += d * d / nf as f32;
                        g[3 * i + a] = 2.0 * d / nf as f32 * weight;
                    }
                }
                g
            })?;
            if group.is_some() {
                for (name, shape) in &shapes {
                    let len: usize = shape.iter().product();
                    own.extend(grads[name].iter().take(len));
                }
                own.push(l);
                continue;
            }
            if !l.is_finite() {
                return Err(TrainError::NonFinite {
                    iteration: self.iteration,
                    scene: scene.path.display().to_string(),
                    frame: pick,
                    loss: l,
                });
            }
            loss += l * weight;
            let mut off = 0;
            for (name, shape) in &shapes {
                let len: usize = shape.iter().product();
                let g = &grads[name];
                for (s, v) in sum[off..off + len].iter_mut().zip(g) {
                    *s += v;
                }
                off += len;
            }
        }
        if let Some(g) = group {
            let (n, k) = (sum.len(), g.size());
            let (width, per) = (n + 1, self.batch.div_ceil(k));
            // Ranks with fewer samples pad, so that every rank sends the same length.
            own.resize(per * width, 0.0);
            let all = g.all_gather_f32(&own);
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
        }
        if sum.iter().any(|g| !g.is_finite()) {
            return Err(TrainError::NonFinite {
                iteration: self.iteration,
                scene: "(the batch's summed gradient)".into(),
                frame: 0,
                loss,
            });
        }
        Ok((loss, sum))
    }

    /// Writes the checkpoint atomically.
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        Ok(lf_data::atomic::write(path, &self.checkpoint_bytes()?)?)
    }

    /// The checkpoint file's bytes.
    pub fn checkpoint_bytes(&self) -> Result<Vec<u8>, TrainError> {
        let adam = self.adam.state(self.gpu);
        let s = &self.schedule;
        let state = [
            self.iteration,
            adam.step,
            self.rng.state(),
            self.batch as u64,
            self.seed,
            self.pushforward as u64,
            s.start.to_bits(),
            s.end.to_bits(),
            s.rate.to_bits(),
            s.steps,
        ];
        let shapes = self.gns.config.parameter_shapes();
        let params: Vec<(String, Vec<usize>, &[f32])> = shapes
            .into_iter()
            .map(|(n, sh)| {
                let d = self.gns.get(&n);
                (n, sh, d)
            })
            .collect();
        crate::checkpoint::serialize(&params, &adam, &state, self.gns.metadata())
    }

    /// Resumes from a checkpoint; its config must be `expect` (when given).
    pub fn load(gpu: &'g Gpu, path: &Path, expect: Option<&GnsConfig>) -> Result<Self, TrainError> {
        let bytes = std::fs::read(path).map_err(TrainError::io(path))?;
        Self::from_checkpoint_bytes(gpu, &bytes, path, expect)
    }

    /// [`Self::load`] of a checkpoint's bytes (`path` names it in errors).
    pub fn from_checkpoint_bytes(
        gpu: &'g Gpu,
        bytes: &[u8],
        path: &Path,
        expect: Option<&GnsConfig>,
    ) -> Result<Self, TrainError> {
        let gns = Gns::from_bytes(bytes, path)?;
        if let Some(want) = expect
            && *want != gns.config
        {
            return Err(TrainError::invalid(
                path,
                format!(
                    "checkpoint of another network ({}), this run asks for {}",
                    gns.config.to_json(),
                    want.to_json()
                ),
            ));
        }
        let (m, v, s) = crate::checkpoint::read_state(bytes, path, flatten(&gns).len(), &[10])?;
        let bad = |what: String| TrainError::Tensor {
            path: path.to_owned(),
            name: crate::checkpoint::STATE.into(),
            expected: what,
        };
        if s[3] == 0 {
            return Err(bad("a batch of 0".into()));
        }
        let mut t = Self::restore(
            gpu,
            gns,
            s[3] as usize,
            s[4],
            s[0],
            AdamState { step: s[1], m, v },
            SplitMix64::new(s[2]),
        );
        t.pushforward = match s[5] {
            k if k <= MAX_PUSHFORWARD as u64 => k as u32,
            k => {
                return Err(bad(format!(
                    "{k} pushforward steps (at most {MAX_PUSHFORWARD})"
                )));
            }
        };
        t.schedule = ExponentialDecay {
            start: f64::from_bits(s[6]),
            end: f64::from_bits(s[7]),
            rate: f64::from_bits(s[8]),
            steps: s[9],
        };
        t.schedule.check().map_err(bad)?;
        Ok(t)
    }
}

impl Learner for GnsTrainer<'_> {
    fn iteration(&self) -> u64 {
        self.iteration
    }

    fn step(&mut self, scenes: &[Scene]) -> Result<IterationStats, TrainError> {
        GnsTrainer::step(self, scenes)
    }

    fn save(&self, path: &Path) -> Result<(), TrainError> {
        GnsTrainer::save(self, path)
    }

    fn network(&self) -> &dyn Network {
        &self.gns
    }

    fn model_bytes(&self) -> Vec<u8> {
        self.gns.to_bytes()
    }

    fn step_split(
        &mut self,
        scenes: &[Scene],
        group: &dyn Collective,
    ) -> Result<IterationStats, TrainError> {
        GnsTrainer::step_split(self, scenes, group)
    }

    fn agreement(&self) -> Result<serde_json::Value, TrainError> {
        let s = &self.schedule;
        Ok(serde_json::json!({
            "network": self.gns.config.to_json(),
            "batch": self.batch,
            "seed": self.seed,
            "iteration": self.iteration,
            "pushforward": self.pushforward,
            "lr": [s.start, s.end, s.rate, s.steps],
            "checkpoint_sha256": crate::parallel::sha256_hex(&self.checkpoint_bytes()?),
        }))
    }

    fn checkpoint_bytes(&self) -> Result<Vec<u8>, TrainError> {
        GnsTrainer::checkpoint_bytes(self)
    }
}
