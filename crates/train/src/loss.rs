//! The CConv paper's training loss (docs/design/cconv.md, "Training loss and optimiser") on
//! the GPU, with CPU twins.
//!
//! Per step, `ℓ = mean_i[w_i · sqrt(‖p_i − gt_i‖² + 1e−9)^0.5]` with the importance
//! `w_i = exp(−n_i/40)`, n_i the fluid neighbours of particle i at that step's x* (self
//! excluded, f32, no gradient through n); per sample `L = 128 · (0.5·ℓ1 + 0.5·ℓ2)` (a
//! batch divides by its size later). An unroll of N steps (beyond the paper's two) weighs
//! each step 1/N: `L = 128 · Σ_k ℓ_k/N`, or, with a step decay γ < 1, the paper's two
//! steps 1 and each later step γ times the one before, normalised to sum 1
//! ([`step_weights`]): longer unrolls then train stability without taking the loss's
//! weight off the first steps.
//!
//! An option beyond the paper, the wall weight A: a particle with boundary neighbours at
//! x* weighs `w_i·(1 + A)`, so the few particles a rollout throws at a wall count more
//! than their share. A = 0 (the paper's loss) multiplies by exactly 1: the same bits.
//!
//! Float order (CPU twins and shaders alike, all f32): `d = p − gt`,
//! `d² = (dx² + dy²) + dz²`, `s = sqrt(d² + 1e−9)`, term `= w · sqrt(s)` (torch
//! takes sqrt, then pow 0.5). The mean sums the terms in f32 in fixed chunks of
//! [`LOSS_CHUNK`], each chunk sequentially in ascending i, then the chunk sums the same
//! way, level by level until one is left, and divides that by N. Torch's own mean uses a
//! different (vectorised, cascaded) order, so the twins agree with it to rounding
//! (≈1e−6 relative for 8,000 particles), not bits.
//!
//! GPU stages: `shaders/loss_point.wgsl` (`terms`: per-particle terms; `grad`: ∂(u·ℓ)/∂p
//! for an upstream scalar u, into a caller's `[N, 3]` buffer) and `shaders/loss_reduce.wgsl`
//! (one level of the chunked sum per dispatch). n comes from a neighbour
//! search's `row_splits` (`n_i = rs[i+1] − rs[i]`), the boundary neighbours likewise from
//! the boundary search's.

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, dispatch, wgpu};

const POINT: Shader = lf_gpu::shader!("loss_point");
const REDUCE: Shader = lf_gpu::shader!("loss_reduce");

/// Entries per invocation of one reduction level: bounds the loop in one invocation.
pub const LOSS_CHUNK: usize = 256;
/// The sample loss's overall scale and each step's weight: `L = 128·(0.5·ℓ1 + 0.5·ℓ2)`.
pub const LOSS_SCALE: f32 = 128.0;
pub const STEP_WEIGHT: f32 = 0.5;
/// The upstream scalar of each step's ℓ in `L`: `∂L/∂ℓ_k = 128 · 0.5 = 64` (exact).
pub const STEP_UPSTREAM: f32 = LOSS_SCALE * STEP_WEIGHT;
const EPS: f32 = 1e-9;

/// `exp(−n/40)` in f32, negation first, then the division (torch's `-n / 40`).
pub fn importance(n: f32) -> f32 {
    (-n / 40.0).exp()
}

/// The per-particle weights `w_i` from the fluid and boundary neighbour counts at x* and
/// the wall weight A: `exp(−n/40)`, times `1 + A` where the particle has boundary
/// neighbours (`loss_point.wgsl`'s `point`).
pub fn loss_weights_cpu(fluid: &[f32], boundary: &[f32], wall_weight: f32) -> Vec<f32> {
    assert_eq!(fluid.len(), boundary.len());
    fluid
        .iter()
        .zip(boundary)
        .map(|(&n, &nb)| importance(n) * if nb > 0.0 { 1.0 + wall_weight } else { 1.0 })
        .collect()
}

/// Neighbour counts from a CSR's `row_splits` (length N + 1), as f32.
pub fn counts_from_row_splits(row_splits: &[u32]) -> Vec<f32> {
    row_splits
        .windows(2)
        .map(|w| (w[1] - w[0]) as f32)
        .collect()
}

fn diff(p: &[f32; 3], g: &[f32; 3]) -> ([f32; 3], f32) {
    let d = [p[0] - g[0], p[1] - g[1], p[2] - g[2]];
    (d, (d[0] * d[0] + d[1] * d[1]) + d[2] * d[2])
}

/// CPU twin of `loss_point.wgsl`'s `terms`: the per-particle terms `w·sqrt(sqrt(d² + ε))`,
/// `w` from [`loss_weights_cpu`].
pub fn step_terms_cpu(pred: &[[f32; 3]], gt: &[[f32; 3]], w: &[f32]) -> Vec<f32> {
    assert_eq!(pred.len(), gt.len());
    assert_eq!(pred.len(), w.len());
    pred.iter()
        .zip(gt)
        .zip(w)
        .map(|((p, g), &w)| {
            let (_, d2) = diff(p, g);
            w * (d2 + EPS).sqrt().sqrt()
        })
        .collect()
}

/// CPU twin of the `loss_reduce.wgsl` levels: sums of `chunk` consecutive values in f32,
/// each ascending, repeated until one value is left. An empty input sums to 0.
pub fn chunked_sum_cpu(values: &[f32], chunk: usize) -> f32 {
    assert!(chunk >= 2, "a chunk of {chunk} never reduces");
    let mut level: Vec<f32> = values.to_vec();
    loop {
        let next: Vec<f32> = level
            .chunks(chunk)
            .map(|c| c.iter().fold(0.0f32, |a, &v| a + v))
            .collect();
        if next.len() <= 1 {
            return next.first().copied().unwrap_or(0.0);
        }
        level = next;
    }
}

/// One step's loss ℓ with an explicit reduction chunk (the GPU's, for tests forcing
/// several levels).
pub fn step_loss_chunked_cpu(pred: &[[f32; 3]], gt: &[[f32; 3]], w: &[f32], chunk: usize) -> f32 {
    assert!(!pred.is_empty(), "the mean of no particles");
    chunked_sum_cpu(&step_terms_cpu(pred, gt, w), chunk) / pred.len() as f32
}

/// CPU twin of [`StepLoss::record_forward`]: one step's loss ℓ, `w` from
/// [`loss_weights_cpu`].
pub fn step_loss_cpu(pred: &[[f32; 3]], gt: &[[f32; 3]], w: &[f32]) -> f32 {
    step_loss_chunked_cpu(pred, gt, w, LOSS_CHUNK)
}

/// CPU twin of `loss_point.wgsl`'s `grad`: `∂(upstream·ℓ)/∂pred` as `[N, 3]` rows (no gradient
/// through the weights). With r = d² + ε, s = sqrt(r), q = sqrt(s):
/// `((upstream / N)·w)·0.5 / (s·q) · d_a`, since `∂ r^¼/∂p_a = ½·d_a / r^¾`.
pub fn step_loss_grad_cpu(
    pred: &[[f32; 3]],
    gt: &[[f32; 3]],
    w: &[f32],
    upstream: f32,
) -> Vec<[f32; 3]> {
    assert_eq!(pred.len(), gt.len());
    assert_eq!(pred.len(), w.len());
    let count = pred.len() as f32;
    pred.iter()
        .zip(gt)
        .zip(w)
        .map(|((p, g), &w)| {
            let (d, d2) = diff(p, g);
            let s = (d2 + EPS).sqrt();
            let q = s.sqrt();
            let coef = ((upstream / count) * w) * 0.5 / (s * q);
            d.map(|da| coef * da)
        })
        .collect()
}

/// What a loss weighs beyond the paper's: the wall weight A and the step decay γ.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossOptions {
    pub wall_weight: f32,
    pub step_decay: f32,
}

impl LossOptions {
    /// The paper's loss: A = 0, every step 1/N.
    pub const PAPER: Self = Self {
        wall_weight: 0.0,
        step_decay: 1.0,
    };
}

/// The weight of each of an unroll's `steps`: the first two 1, step k > 2 `γ^(k−2)` for
/// the step decay γ = `decay` ∈ (0, 1], normalised to sum 1. γ = 1 gives exactly 1/N each
/// (the paper's 0.5 for its two, whatever γ).
pub fn step_weights(steps: usize, decay: f32) -> Vec<f32> {
    assert!(steps > 0, "an unroll of no steps");
    assert!(
        decay > 0.0 && decay <= 1.0,
        "a step decay of {decay}, not in (0, 1]"
    );
    let raw: Vec<f32> = (0..steps)
        .map(|k| decay.powi(k.saturating_sub(1) as i32))
        .collect();
    let sum: f32 = raw.iter().sum();
    raw.iter().map(|r| r / sum).collect()
}

/// The upstream scalar of a step's ℓ whose weight is `weight` ([`step_weights`]):
/// `128·weight` ([`STEP_UPSTREAM`] for the paper's two).
pub fn step_upstream(weight: f32) -> f32 {
    LOSS_SCALE * weight
}

/// `L = 128·(Σ_k w_k·ℓ_k)` in f32, the terms summed in step order: for the paper's two
/// steps `128·(0.5·ℓ1 + 0.5·ℓ2)`, torch's order.
pub fn combine_steps_loss(losses: &[f32], weights: &[f32]) -> f32 {
    assert_eq!(losses.len(), weights.len(), "a weight per step");
    let sum = losses
        .iter()
        .zip(weights)
        .map(|(&l, &w)| w * l)
        .reduce(|a, b| a + b)
        .expect("at least one step");
    LOSS_SCALE * sum
}

/// `L = 128·(0.5·ℓ1 + 0.5·ℓ2)` in f32, torch's order.
pub fn combine_sample_loss(l1: f32, l2: f32) -> f32 {
    combine_steps_loss(&[l1, l2], &step_weights(2, 1.0))
}

/// One sample's loss from both steps' predictions, ground truth and weights.
pub fn sample_loss_cpu(
    x1_pred: &[[f32; 3]],
    x1_gt: &[[f32; 3]],
    w1: &[f32],
    x2_pred: &[[f32; 3]],
    x2_gt: &[[f32; 3]],
    w2: &[f32],
) -> f32 {
    combine_sample_loss(
        step_loss_cpu(x1_pred, x1_gt, w1),
        step_loss_cpu(x2_pred, x2_gt, w2),
    )
}

/// ℓ evaluated in f64 throughout, with the weights `w` as given (a reference for
/// finite-difference checks).
pub fn step_loss_f64(pred: &[[f64; 3]], gt: &[[f32; 3]], w: &[f32]) -> f64 {
    let total: f64 = pred
        .iter()
        .zip(gt)
        .zip(w)
        .map(|((p, g), &w)| {
            let d2: f64 = (0..3).map(|a| (p[a] - g[a] as f64).powi(2)).sum();
            w as f64 * (d2 + 1e-9).sqrt().sqrt()
        })
        .sum();
    total / pred.len() as f64
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct ReduceParams {
    len: u32,
    chunk: u32,
    count: u32,
    flags: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
/// `loss_point.wgsl`'s parameters (`terms` reads `n` and `wall_weight`).
struct PointParams {
    n: u32,
    flags: u32,
    upstream: f32,
    wall_weight: f32,
}

/// What the loss reads: predicted and ground-truth positions (`[N]` vec4, w ignored, as
/// the simulator's state buffers), the fluid and the boundary search's `row_splits` at
/// x* (≥ N + 1 entries each) and the wall weight A (0: the paper's loss).
pub struct StepLossInputs<'a> {
    pub pred: &'a GpuBuf<[f32; 4]>,
    pub gt: &'a GpuBuf<[f32; 4]>,
    pub row_splits: &'a GpuBuf<u32>,
    pub boundary_row_splits: &'a GpuBuf<u32>,
    pub wall_weight: f32,
}

/// One step's loss ℓ and its gradient for N particles. Results: [`StepLoss::loss`]
/// (`[1]`); the gradient goes to a caller's buffer.
pub struct StepLoss {
    pub n: usize,
    /// ℓ, written by [`StepLoss::record_forward`].
    pub loss: GpuBuf<f32>,
    terms: GpuBuf<f32>,
    /// Outputs of every reduction level but the last (which writes `loss`).
    partials: Vec<GpuBuf<f32>>,
    chunk: usize,
    pipes: [wgpu::ComputePipeline; 3],
    terms_slot: ParamSlot<PointParams>,
    reduce_slots: Vec<ParamSlot<ReduceParams>>,
    grad_slot: ParamSlot<PointParams>,
}

impl StepLoss {
    pub fn new(gpu: &Gpu, n: usize) -> Self {
        Self::with_chunk(gpu, n, LOSS_CHUNK)
    }

    /// With an explicit reduction chunk (tests force several levels; the CPU twin is
    /// [`step_loss_chunked_cpu`]).
    pub fn with_chunk(gpu: &Gpu, n: usize, chunk: usize) -> Self {
        assert!(n > 0, "the mean of no particles");
        assert!(chunk >= 2, "a chunk of {chunk} never reduces");
        // Level lengths N → ⌈N/chunk⌉ → … → 1; every level but the last needs a buffer.
        let mut lens = vec![n.div_ceil(chunk)];
        while *lens.last().expect("nonempty") > 1 {
            lens.push(lens.last().expect("nonempty").div_ceil(chunk));
        }
        let partials = lens[..lens.len() - 1]
            .iter()
            .map(|&l| gpu.zeros("loss.partials", l))
            .collect();
        let reduce_slots = lens
            .iter()
            .map(|_| ParamSlot::new(gpu, "loss.reduce", ReduceParams::zeroed()))
            .collect();
        Self {
            n,
            loss: gpu.zeros("loss.value", 1),
            terms: gpu.zeros("loss.terms", n),
            partials,
            chunk,
            pipes: [
                gpu.pipeline(&POINT, "terms"),
                gpu.pipeline(&REDUCE, "main"),
                gpu.pipeline(&POINT, "grad"),
            ],
            terms_slot: ParamSlot::new(gpu, "loss.terms", PointParams::zeroed()),
            reduce_slots,
            grad_slot: ParamSlot::new(gpu, "loss.grad", PointParams::zeroed()),
        }
    }

    fn check(&self, inp: &StepLossInputs<'_>) {
        assert!(inp.pred.len >= self.n, "pred has fewer than N rows");
        assert!(inp.gt.len >= self.n, "gt has fewer than N rows");
        assert!(
            inp.row_splits.len > self.n,
            "row_splits needs N + 1 entries"
        );
        assert!(
            inp.boundary_row_splits.len > self.n,
            "boundary_row_splits needs N + 1 entries"
        );
        assert!(
            inp.wall_weight.is_finite() && inp.wall_weight >= 0.0,
            "wall weight {} is not a finite A ≥ 0",
            inp.wall_weight
        );
    }

    /// Records the terms and the reduction to ℓ in [`StepLoss::loss`]. Uniforms are
    /// written at record time: record once per submission.
    pub fn record_forward(
        &mut self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        inp: &StepLossInputs<'_>,
    ) {
        self.check(inp);
        let n = self.n as u32;
        let mut pass = encoder.begin_compute_pass(&Default::default());
        let [p_terms, p_reduce, _] = &self.pipes;
        self.terms_slot.set(
            gpu,
            PointParams {
                n,
                wall_weight: inp.wall_weight,
                ..PointParams::zeroed()
            },
        );
        let b = self.terms_slot.bind(
            gpu,
            p_terms,
            &[
                inp.pred.binding(),
                inp.gt.binding(),
                inp.row_splits.binding(),
                inp.boundary_row_splits.binding(),
                self.terms.binding(),
            ],
        );
        dispatch(&mut pass, p_terms, b, n);
        // Dispatches in one pass run in order (wgpu inserts the storage barriers).
        let levels = self.reduce_slots.len();
        let mut len = self.n;
        for (k, slot) in self.reduce_slots.iter_mut().enumerate() {
            let last = k + 1 == levels;
            slot.set(
                gpu,
                ReduceParams {
                    len: len as u32,
                    chunk: self.chunk as u32,
                    count: n,
                    flags: last as u32,
                },
            );
            let src = if k == 0 {
                &self.terms
            } else {
                &self.partials[k - 1]
            };
            let dst = if last { &self.loss } else { &self.partials[k] };
            let outs = len.div_ceil(self.chunk);
            let b = slot.bind(gpu, p_reduce, &[src.binding(), dst.binding()]);
            dispatch(&mut pass, p_reduce, b, outs as u32);
            len = outs;
        }
    }

    /// Records `grad = ∂(upstream·ℓ)/∂pred` (`+=` with `accumulate`) into `grad`
    /// (`[N, 3]` f32 rows), for the backward chain. Independent of the forward.
    pub fn record_backward(
        &mut self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        inp: &StepLossInputs<'_>,
        upstream: f32,
        grad: &GpuBuf<f32>,
        accumulate: bool,
    ) {
        self.check(inp);
        assert!(grad.len >= 3 * self.n, "grad needs N·3 entries");
        let n = self.n as u32;
        let mut pass = encoder.begin_compute_pass(&Default::default());
        let p_grad = &self.pipes[2];
        self.grad_slot.set(
            gpu,
            PointParams {
                n,
                flags: accumulate as u32,
                upstream,
                wall_weight: inp.wall_weight,
            },
        );
        let b = self.grad_slot.bind(
            gpu,
            p_grad,
            &[
                inp.pred.binding(),
                inp.gt.binding(),
                inp.row_splits.binding(),
                inp.boundary_row_splits.binding(),
                grad.binding(),
            ],
        );
        dispatch(&mut pass, p_grad, b, n);
    }

    /// Reads ℓ back (blocking).
    pub fn read_loss(&self, gpu: &Gpu) -> f32 {
        gpu.read(&self.loss)[0]
    }
}
