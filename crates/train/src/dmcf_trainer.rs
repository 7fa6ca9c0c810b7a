//! Training DMCF's network with DMCF's recipe (docs/design/dmcf.md, "Training"; spec
//! dmcf.md §8) on the engine's run loop ([`crate::run`]), GPU Adam and checkpoints:
//!
//! * a sample is a window of a scene: the state `(x0, v0)` at frame k and the ground
//!   truth of frames k+1 ..= k+W, unrolled W steps by the network ([`sample_gpu`]);
//! * the loss is DMCF's `weighted_mse` on every step ([`crate::dmcf::step_loss_cpu`]),
//!   weighted by the window's weights and normalised by their sum, and averaged over the
//!   batch (`Σ_b Σ_t w_t ℓ_bt / (B · Σ_t w_t)`, DMCF's `loss_sum`);
//! * windows of 2 steps, then 3 from iteration 15,000 of 50,000, the third step's weight
//!   ramping in over 200 iterations ([`WindowSchedule`]); both numbers scale with the
//!   run's schedule length, as [`LrSchedule::paper_over`] does;
//! * Gaussian jitter of σ = 1 mm on the input positions x0 (DMCF's `jitter_inp`: frame 0's
//!   positions only; velocities and targets clean) and a rotation about y by an angle
//!   uniform in [0, 2π) of the whole window and its boundary ([`rotate_y`]);
//! * batch 8, Adam with ε = 1e-6 ([`crate::Adam`], torch's form: TF's Adam adds ε to the
//!   un-bias-corrected √v, a difference of a factor √(1 − β₂ᵗ) on ε, negligible once
//!   √v ≫ ε), learning rate 1e-3 halved after 20k, 25k, 30k, 35k, 40k and 45k of 50k
//!   ([`dmcf_schedule`], scaled to the run's schedule length);
//! * windows drawn uniformly over all scenes' windows of the current length (DMCF shuffles
//!   files and windows through a buffer; the draw here is the engine's seeded one).
//!
//! The gradient, as [`crate::dmcf::unroll_cpu`] computes it: through values (positions and
//! velocities from step to step), each step's geometry frozen. On the GPU: the window's
//! steps are run forward on one [`GpuSimulator`], each step's input state kept on the
//! host; then, last step first, the step's forward is recomputed on the simulator set to
//! its input state (the last step's is still in its buffers) and [`GpuBackward`] runs on
//! it with the chained upstream gradient `gx' + u_t·∂ℓ_t/∂x' + gv'/dt`. The per-particle
//! neighbour counts n_i of the loss (fluid neighbours of fluid i in the fluid conv's
//! search, radius 0.1 m, self included) are counted on the CPU
//! ([`fluid_neighbor_counts`], the twin's search on x*, which is bitwise the GPU's): the
//! GPU simulator keeps its lists private.
//!
//! The checkpoint ([`crate::checkpoint`]) holds every parameter under the model file's
//! names (so it is a DMCF model file), the Adam moments and 13 state words: iteration,
//! Adam step, generator state, batch, seed, the jitter σ (f32 bits), rotation (0/1), the
//! schedule's length in iterations (the LR's boundaries are rebuilt from it), the base
//! learning rate (f64 bits) and the window schedule's short, long, switch and blend.

use std::collections::BTreeMap;
use std::path::Path;

use lf_gpu::{Gpu, GpuBuf};
use lf_grid::neighbors_by_cells_cpu;
use lf_sim::dmcf::gpu::GpuSimulator;
use lf_sim::dmcf::gpu_backward::GpuBackward;
use lf_sim::dmcf::{DMCF, DT, Dmcf, EXTENTS, advect_cpu, parameter_shapes};
use lf_sim::{Network, ParticleSet, SimError, Simulate};

use crate::dataset::{Scene, rotate_y};
use crate::dmcf::{Boundary, step_loss_cpu, step_loss_grad_cpu};
use crate::parallel::Collective;
use crate::run::Learner;
use crate::{
    Adam, AdamConfig, AdamState, IterationStats, LrSchedule, Sample, SplitMix64, TrainError,
    TrainingNoise,
};

/// DMCF's run: 50 epochs of 1,000 iterations.
pub const PAPER_ITERATIONS: u64 = 50_000;
/// DMCF's batch.
pub const PAPER_BATCH: usize = 8;
/// DMCF's position jitter on the inputs, m.
pub const JITTER: f32 = 0.001;
/// The longest window a checkpoint may ask for.
pub const MAX_WINDOW: usize = 8;
/// State words of a DMCF checkpoint.
pub const STATE_WORDS: usize = 13;

/// DMCF's learning rate (`PiecewiseConstantDecay`, 1e-3 halved after each of 20k … 45k),
/// its boundaries scaled by `iterations / 50k`.
pub fn dmcf_schedule(iterations: u64, base_lr: f64) -> LrSchedule {
    let boundaries = [20_000u64, 25_000, 30_000, 35_000, 40_000, 45_000]
        .map(|b| (b as u128 * iterations as u128 / PAPER_ITERATIONS as u128) as u64)
        .to_vec();
    let factors = (0..=boundaries.len())
        .map(|k| 0.5f64.powi(k as i32))
        .collect();
    LrSchedule {
        base_lr,
        boundaries,
        factors,
    }
}

/// DMCF's growing unroll (`windows: [2, 3]`, `window_bnds: [15000]`, `time_blend: 200`):
/// `short` steps before iteration `switch`, `long` from it, the added steps' weights
/// ramping from 0 to 1 over `blend` iterations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WindowSchedule {
    pub short: usize,
    pub long: usize,
    pub switch: u64,
    pub blend: u64,
}

impl WindowSchedule {
    pub fn dmcf() -> Self {
        Self {
            short: 2,
            long: 3,
            switch: 15_000,
            blend: 200,
        }
    }

    /// DMCF's, its switch and blend scaled by `iterations / 50k` (the blend at least 1).
    pub fn dmcf_over(iterations: u64) -> Self {
        let s = Self::dmcf();
        let scale = |v: u64| (v as u128 * iterations as u128 / PAPER_ITERATIONS as u128) as u64;
        Self {
            switch: scale(s.switch),
            blend: scale(s.blend).max(1),
            ..s
        }
    }

    /// The weights of iteration `step`'s window steps (one per step), as DMCF's
    /// `time_w`: ones, and from `switch` on the last `long − short` of them
    /// `clip(a − j/diff, 0, 1)` with `a = (step − switch + 1)/blend` while `a < 1`.
    pub fn weights(&self, step: u64) -> Vec<f32> {
        if step < self.switch {
            return vec![1.0; self.short];
        }
        let mut w = vec![1.0f32; self.long];
        let a = (step - self.switch + 1) as f64 / self.blend as f64;
        let diff = self.long - self.short;
        if a < 1.0 && diff > 0 {
            for j in 0..diff {
                w[self.long - diff + j] = (a - j as f64 / diff as f64).clamp(0.0, 1.0) as f32;
            }
        }
        w
    }
}

/// `n_i`: the fluid neighbours of each fluid particle within `0.5·EXTENTS[0]` of its x*,
/// itself included (the fluid conv's list, `ignore_query_points = false`).
pub fn fluid_neighbor_counts(x_star: &[[f32; 3]]) -> Vec<f32> {
    let csr = neighbors_by_cells_cpu(x_star, x_star, 0.5 * EXTENTS[0], false);
    (0..x_star.len())
        .map(|i| csr.neighbors(i).len() as f32)
        .collect()
}

/// A training sample's loss and gradients from the GPU, in [`crate::dmcf::SampleCpu`]'s
/// layouts.
pub struct SampleGpu {
    /// `Σ_t w_t ℓ_t / Σ_t w_t`.
    pub loss: f32,
    pub grads: BTreeMap<String, Vec<f32>>,
    /// The loss's gradient with respect to the initial state (geometry held fixed).
    pub grad_x0: Vec<[f32; 3]>,
    pub grad_v0: Vec<[f32; 3]>,
    /// Each step's predicted positions.
    pub preds: Vec<Vec<[f32; 3]>>,
}

/// A fluid state: positions and velocities.
type State = (Vec<[f32; 3]>, Vec<[f32; 3]>);

/// [`crate::dmcf::sample_cpu`] on the GPU (the module doc): the unroll from `(x0, v0)`
/// over `targets.len()` steps, each step's loss weighted by `weights`, and its gradient
/// with every step's geometry frozen. `backward` must hold `w`'s kernels.
pub fn sample_gpu(
    gpu: &Gpu,
    w: &Dmcf,
    backward: &mut GpuBackward,
    boundary: Boundary<'_>,
    (x0, v0): (&[[f32; 3]], &[[f32; 3]]),
    targets: &[Vec<[f32; 3]>],
    weights: &[f32],
) -> Result<SampleGpu, SimError> {
    assert_eq!(targets.len(), weights.len(), "one weight per unrolled step");
    assert!(!weights.is_empty(), "a window of no steps");
    let total: f32 = weights.iter().sum();
    let mut sim = GpuSimulator::new(
        gpu,
        w,
        ParticleSet {
            boundary_positions: boundary.positions,
            boundary_normals: boundary.normals,
            positions: x0,
            velocities: v0,
        },
    )?;
    // Forward: each step's input state on the host, its loss and the loss's gradient.
    let mut states: Vec<State> = vec![(x0.to_vec(), v0.to_vec())];
    let mut loss = 0.0f32;
    let mut step_grads = Vec::with_capacity(weights.len());
    for (t, target) in targets.iter().enumerate() {
        let (x, v) = &states[t];
        let n = fluid_neighbor_counts(&advect_cpu(x, v).0);
        sim.step()?;
        let (x_new, v_new) = (sim.positions(), sim.velocities());
        loss += weights[t] * step_loss_cpu(&x_new, target, &n);
        step_grads.push(step_loss_grad_cpu(&x_new, target, &n, 1.0));
        states.push((x_new, v_new));
    }
    let preds: Vec<Vec<[f32; 3]>> = states[1..].iter().map(|s| s.0.clone()).collect();

    // Backward, last step first (the chain of `unroll_cpu`).
    let mut grads: BTreeMap<String, Vec<f32>> = BTreeMap::new();
    let n_fluid = x0.len();
    let (mut gx, mut gv) = (vec![[0.0f32; 3]; n_fluid], vec![[0.0f32; 3]; n_fluid]);
    let last = weights.len() - 1;
    for t in (0..weights.len()).rev() {
        if t != last {
            let (x, v) = &states[t];
            sim.set_fluid(x, v);
            sim.step()?;
        }
        let u = weights[t] / total;
        let gl = &step_grads[t];
        let ge: Vec<[f32; 3]> = (0..n_fluid)
            .map(|i| std::array::from_fn(|k| gx[i][k] + u * gl[i][k] + gv[i][k] / DT))
            .collect();
        let b = backward.backward_step(gpu, &sim, &ge)?;
        for (name, g) in b.params {
            match grads.get_mut(&name) {
                Some(acc) => acc.iter_mut().zip(&g).for_each(|(a, g)| *a += g),
                None => {
                    grads.insert(name, g);
                }
            }
        }
        for i in 0..n_fluid {
            for k in 0..3 {
                let g_star = DT * ge[i][k] + b.v_star[i][k];
                gx[i][k] = ge[i][k] - gv[i][k] / DT;
                gv[i][k] = g_star;
            }
        }
    }
    Ok(SampleGpu {
        loss: loss / total,
        grads,
        grad_x0: gx,
        grad_v0: gv,
        preds,
    })
}

/// The parameters flat, in [`parameter_shapes`] order (the Adam buffers' order).
pub fn flatten(w: &Dmcf) -> Vec<f32> {
    parameter_shapes()
        .iter()
        .flat_map(|(name, _)| w.get(name).iter().copied())
        .collect()
}

fn unflatten(w: &mut Dmcf, flat: &[f32]) {
    let mut off = 0;
    for (name, shape) in parameter_shapes() {
        let len: usize = shape.iter().product();
        w.tensors.insert(name, flat[off..off + len].to_vec());
        off += len;
    }
}

/// Everything a DMCF run carries from one iteration to the next.
pub struct DmcfTrainer<'g> {
    gpu: &'g Gpu,
    pub dmcf: Dmcf,
    adam: Adam,
    params: GpuBuf<f32>,
    grads: GpuBuf<f32>,
    backward: GpuBackward,
    /// The learning rate and the window schedule, both DMCF's over `schedule_iterations`.
    pub schedule: LrSchedule,
    pub windows: WindowSchedule,
    pub schedule_iterations: u64,
    /// σ of the input positions' jitter, m (0: none).
    pub jitter: f32,
    /// A random rotation about y per sample.
    pub rotate: bool,
    pub batch: usize,
    pub seed: u64,
    /// Iterations done.
    pub iteration: u64,
    rng: SplitMix64,
}

impl<'g> DmcfTrainer<'g> {
    /// A fresh run of `dmcf` with DMCF's recipe over its 50k iterations.
    pub fn new(gpu: &'g Gpu, dmcf: Dmcf, batch: usize, seed: u64) -> Result<Self, TrainError> {
        let n = flatten(&dmcf).len();
        let mut t = Self::restore(gpu, dmcf, batch, seed, 0, AdamState::new(n), seed)?;
        t.set_schedule_iterations(PAPER_ITERATIONS);
        Ok(t)
    }

    fn restore(
        gpu: &'g Gpu,
        dmcf: Dmcf,
        batch: usize,
        seed: u64,
        iteration: u64,
        adam: AdamState,
        rng: u64,
    ) -> Result<Self, TrainError> {
        assert!(batch > 0, "a batch of no samples");
        let flat = flatten(&dmcf);
        Ok(Self {
            gpu,
            params: gpu.upload("dmcf train params", &flat),
            grads: gpu.zeros("dmcf train grads", flat.len()),
            adam: Adam::from_state(gpu, AdamConfig::default(), &adam),
            backward: GpuBackward::new(gpu, &dmcf)?,
            dmcf,
            schedule: dmcf_schedule(PAPER_ITERATIONS, 1e-3),
            windows: WindowSchedule::dmcf(),
            schedule_iterations: PAPER_ITERATIONS,
            jitter: JITTER,
            rotate: true,
            batch,
            seed,
            iteration,
            rng: SplitMix64::new(rng),
        })
    }

    /// DMCF's LR and window schedules scaled to `iterations` in all (the base rate kept;
    /// the window schedule is a public field, which a test or caller may set after).
    pub fn set_schedule_iterations(&mut self, iterations: u64) {
        assert!(iterations > 0, "a schedule of no iterations");
        self.schedule_iterations = iterations;
        self.schedule = dmcf_schedule(iterations, self.schedule.base_lr);
        self.windows = WindowSchedule::dmcf_over(iterations);
    }

    /// Window `k` of `scene` over `steps` steps, rotated by `angle` about y.
    pub fn window_sample(scene: &Scene, k: usize, steps: usize, angle: f32) -> Sample {
        rotate_y(&scene.sample(k, steps), angle)
    }

    /// The batch's `batch` samples of `steps` steps: per sample a window drawn uniformly
    /// over all scenes' windows, an angle (when rotating) and the jitter (when on), in that
    /// order from the run's generator. Also each sample's scene and frame.
    pub fn draw(
        &mut self,
        scenes: &[Scene],
        steps: usize,
    ) -> Result<Vec<(usize, usize, Sample)>, TrainError> {
        let total: usize = scenes.iter().map(|s| s.unroll_windows(steps)).sum();
        if total == 0 {
            return Err(TrainError::Setting(format!(
                "the training split has no windows of {} frames (a state and {steps} steps' \
                 ground truth)",
                steps + 1
            )));
        }
        let noise = TrainingNoise {
            position: self.jitter,
            velocity: 0.0,
        };
        noise.validate()?;
        (0..self.batch)
            .map(|_| {
                let mut pick = (self.rng.next_u64() % total as u64) as usize;
                let si = scenes
                    .iter()
                    .position(|s| {
                        let hit = pick < s.unroll_windows(steps);
                        if !hit {
                            pick -= s.unroll_windows(steps);
                        }
                        hit
                    })
                    .expect("pick < total");
                let angle = if self.rotate {
                    (self.rng.next_f64() * std::f64::consts::TAU) as f32
                } else {
                    0.0
                };
                let mut s = Self::window_sample(&scenes[si], pick, steps, angle);
                noise.apply(&mut s, &mut self.rng);
                Ok((si, pick, s))
            })
            .collect()
    }

    /// One sample's loss and gradients ([`sample_gpu`] on the current weights).
    pub fn sample_gradient(
        &mut self,
        s: &Sample,
        weights: &[f32],
    ) -> Result<SampleGpu, TrainError> {
        let boundary = Boundary {
            positions: &s.box_positions,
            normals: &s.box_normals,
        };
        Ok(sample_gpu(
            self.gpu,
            &self.dmcf,
            &mut self.backward,
            boundary,
            (&s.x0, &s.v0),
            &s.targets,
            weights,
        )?)
    }

    /// The batch's loss and mean gradient (flat, in [`parameter_shapes`] order) for this
    /// iteration's window; a non-finite loss or gradient stops before any update.
    pub fn batch_gradient(&mut self, scenes: &[Scene]) -> Result<(f32, Vec<f32>), TrainError> {
        self.batch_gradient_in(scenes, None)
    }

    /// [`Self::batch_gradient`]; with a group, sample `b` is rank `b mod K`'s and the
    /// ranks gather the per-sample gradients (each followed by its loss) before the sum,
    /// which is then the plain one's, in the same order.
    fn batch_gradient_in(
        &mut self,
        scenes: &[Scene],
        group: Option<&dyn Collective>,
    ) -> Result<(f32, Vec<f32>), TrainError> {
        let weights = self.windows.weights(self.iteration);
        let samples = self.draw(scenes, weights.len())?;
        let shapes = parameter_shapes();
        let mut sum = vec![0.0f32; flatten(&self.dmcf).len()];
        let mut loss = 0.0f32;
        let b = 1.0 / self.batch as f32;
        let mut own = Vec::new();
        for (i, (si, k, s)) in samples.iter().enumerate() {
            if let Some(g) = group
                && i % g.size() != g.rank()
            {
                continue;
            }
            let r = self.sample_gradient(s, &weights)?;
            if group.is_some() {
                for (name, shape) in &shapes {
                    let len: usize = shape.iter().product();
                    own.extend(r.grads[name].iter().take(len));
                }
                own.push(r.loss);
                continue;
            }
            if !r.loss.is_finite() {
                return Err(TrainError::NonFinite {
                    iteration: self.iteration,
                    scene: scenes[*si].path.display().to_string(),
                    frame: *k,
                    loss: r.loss,
                });
            }
            loss += r.loss * b;
            let mut off = 0;
            for (name, shape) in &shapes {
                let len: usize = shape.iter().product();
                for (a, g) in sum[off..off + len].iter_mut().zip(&r.grads[name]) {
                    *a += g;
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
            for (i, (si, frame, _)) in samples.iter().enumerate() {
                let at = ((i % k) * per + i / k) * width;
                let v = &all[at..at + width];
                if !v[n].is_finite() {
                    return Err(TrainError::NonFinite {
                        iteration: self.iteration,
                        scene: scenes[*si].path.display().to_string(),
                        frame: *frame,
                        loss: v[n],
                    });
                }
                loss += v[n] * b;
                sum.iter_mut().zip(&v[..n]).for_each(|(s, g)| *s += g);
            }
        }
        sum.iter_mut().for_each(|g| *g *= b);
        if sum.iter().any(|g| !g.is_finite()) {
            return Err(TrainError::NonFinite {
                iteration: self.iteration,
                scene: "(the batch's mean gradient)".into(),
                frame: 0,
                loss,
            });
        }
        Ok((loss, sum))
    }

    /// One iteration: [`Self::batch_gradient`], then one Adam step.
    pub fn step(&mut self, scenes: &[Scene]) -> Result<IterationStats, TrainError> {
        self.step_in(scenes, None)
    }

    /// [`Self::step`] with the batch split over `group`'s ranks (`crate::parallel`): the
    /// same bytes as [`Self::step`] for any number of ranks.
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
        let (loss, g) = self.batch_gradient_in(scenes, group)?;
        self.gpu.write(&self.grads, &g);
        let lr = self.schedule.lr(self.iteration);
        self.adam.step(self.gpu, &self.params, &self.grads, lr);
        let flat = self.gpu.read(&self.params);
        unflatten(&mut self.dmcf, &flat);
        self.backward.set_weights(self.gpu, &self.dmcf)?;
        self.iteration += 1;
        Ok(IterationStats {
            iteration: self.iteration,
            loss,
            lr,
        })
    }

    /// The state words (the module doc).
    fn state_words(&self, adam_step: u64) -> [u64; STATE_WORDS] {
        [
            self.iteration,
            adam_step,
            self.rng.state(),
            self.batch as u64,
            self.seed,
            self.jitter.to_bits() as u64,
            self.rotate as u64,
            self.schedule_iterations,
            self.schedule.base_lr.to_bits(),
            self.windows.short as u64,
            self.windows.long as u64,
            self.windows.switch,
            self.windows.blend,
        ]
    }

    /// Writes the checkpoint atomically.
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        Ok(lf_data::atomic::write(path, &self.checkpoint_bytes()?)?)
    }

    /// The checkpoint file's bytes.
    pub fn checkpoint_bytes(&self) -> Result<Vec<u8>, TrainError> {
        let adam = self.adam.state(self.gpu);
        let state = self.state_words(adam.step);
        let params: Vec<(String, Vec<usize>, &[f32])> = parameter_shapes()
            .into_iter()
            .map(|(n, sh)| {
                let d = self.dmcf.get(&n);
                (n, sh, d)
            })
            .collect();
        crate::checkpoint::serialize(&params, &adam, &state, lf_sim::dmcf::metadata())
    }

    /// Resumes from a DMCF checkpoint.
    pub fn load(gpu: &'g Gpu, path: &Path) -> Result<Self, TrainError> {
        let bytes = std::fs::read(path).map_err(TrainError::io(path))?;
        Self::from_checkpoint_bytes(gpu, &bytes, path)
    }

    /// [`Self::load`] of a checkpoint's bytes (`path` names it in errors).
    pub fn from_checkpoint_bytes(
        gpu: &'g Gpu,
        bytes: &[u8],
        path: &Path,
    ) -> Result<Self, TrainError> {
        let arch = lf_sim::learned::architecture_of(bytes, path)?;
        if arch != DMCF {
            return Err(TrainError::invalid(
                path,
                format!("checkpoint of a `{arch}` network, this run trains `{DMCF}`"),
            ));
        }
        let dmcf = Dmcf::from_bytes(bytes, path)?;
        let n = flatten(&dmcf).len();
        let (m, v, s) = crate::checkpoint::read_state(bytes, path, n, &[STATE_WORDS])?;
        let bad = |what: String| TrainError::Tensor {
            path: path.to_owned(),
            name: crate::checkpoint::STATE.into(),
            expected: what,
        };
        if s[3] == 0 {
            return Err(bad("a batch of 0".into()));
        }
        let jitter = u32::try_from(s[5]).map(f32::from_bits).unwrap_or(f32::NAN);
        if !(jitter.is_finite() && jitter >= 0.0) {
            return Err(bad(format!("a jitter σ of {jitter} (word {})", s[5])));
        }
        if s[6] > 1 {
            return Err(bad(format!("rotation {} (0 or 1)", s[6])));
        }
        if s[7] == 0 {
            return Err(bad("a schedule of 0 iterations".into()));
        }
        let base_lr = f64::from_bits(s[8]);
        if !(base_lr.is_finite() && base_lr > 0.0) {
            return Err(bad(format!("a base learning rate of {base_lr}")));
        }
        let (short, long) = (s[9] as usize, s[10] as usize);
        if !(1..=MAX_WINDOW).contains(&short) || !(short..=MAX_WINDOW).contains(&long) || s[12] == 0
        {
            return Err(bad(format!(
                "windows of {short} then {long} steps blended over {} iterations (1 ≤ short ≤ \
                 long ≤ {MAX_WINDOW}, a blend of at least 1)",
                s[12]
            )));
        }
        let adam = AdamState { step: s[1], m, v };
        let mut t = Self::restore(gpu, dmcf, s[3] as usize, s[4], s[0], adam, s[2])?;
        t.jitter = jitter;
        t.rotate = s[6] == 1;
        t.schedule.base_lr = base_lr;
        t.set_schedule_iterations(s[7]);
        t.windows = WindowSchedule {
            short,
            long,
            switch: s[11],
            blend: s[12],
        };
        Ok(t)
    }
}

impl Learner for DmcfTrainer<'_> {
    fn iteration(&self) -> u64 {
        self.iteration
    }

    fn step(&mut self, scenes: &[Scene]) -> Result<IterationStats, TrainError> {
        DmcfTrainer::step(self, scenes)
    }

    fn save(&self, path: &Path) -> Result<(), TrainError> {
        DmcfTrainer::save(self, path)
    }

    fn network(&self) -> &dyn Network {
        &self.dmcf
    }

    fn model_bytes(&self) -> Vec<u8> {
        self.dmcf.to_bytes()
    }

    fn step_split(
        &mut self,
        scenes: &[Scene],
        group: &dyn Collective,
    ) -> Result<IterationStats, TrainError> {
        DmcfTrainer::step_split(self, scenes, group)
    }

    fn agreement(&self) -> Result<serde_json::Value, TrainError> {
        Ok(serde_json::json!({
            "network": lf_sim::dmcf::DMCF,
            "batch": self.batch,
            "seed": self.seed,
            "iteration": self.iteration,
            "schedule_iterations": self.schedule_iterations,
            "jitter": self.jitter,
            "rotate": self.rotate,
            "checkpoint_sha256": crate::parallel::sha256_hex(&self.checkpoint_bytes()?),
        }))
    }

    fn checkpoint_bytes(&self) -> Result<Vec<u8>, TrainError> {
        DmcfTrainer::checkpoint_bytes(self)
    }
}
