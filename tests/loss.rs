//! The CConv paper's training loss (docs/design/cconv.md, "Training loss and optimiser"):
//! CPU twin and GPU against the torch fixture (fixtures/dlf/dlf_train_step.safetensors),
//! GPU against twin, the twin's gradient against finite differences, the wall weight, the
//! unroll's step weights, and determinism.

mod common;

use std::sync::OnceLock;

use lfluids::gpu::{Gpu, GpuBuf};
use lfluids::grid::neighbors_cpu;
use lfluids::sim::NetworkConfig;
use lfluids::sim::integrate::{correct_cpu, integrate_cpu};
use lfluids::sim::reference::rows;
use lfluids::train::loss::{
    STEP_UPSTREAM, StepLoss, StepLossInputs, combine_sample_loss, counts_from_row_splits,
    loss_weights_cpu, sample_loss_cpu, step_loss_chunked_cpu, step_loss_cpu, step_loss_f64,
    step_loss_grad_cpu, step_terms_cpu, step_weights,
};

/// One training sample with each step's neighbour counts at its x*.
struct Case {
    x1_gt: Vec<[f32; 3]>,
    x2_gt: Vec<[f32; 3]>,
    x1_pred: Vec<[f32; 3]>,
    x2_pred: Vec<[f32; 3]>,
    loss: f32,
    /// Fluid search row splits at step 1's and step 2's x* (self excluded).
    rs1: Vec<u32>,
    rs2: Vec<u32>,
    /// Boundary search row splits there (empty rows: no fluid reaches the walls at the
    /// fixture's frames).
    brs1: Vec<u32>,
    brs2: Vec<u32>,
}

impl Case {
    /// Step k's (1 or 2) loss weights with the wall weight A.
    fn weights(&self, k: usize, wall_weight: f32) -> Vec<f32> {
        let (rs, brs) = if k == 1 {
            (&self.rs1, &self.brs1)
        } else {
            (&self.rs2, &self.brs2)
        };
        loss_weights_cpu(
            &counts_from_row_splits(rs),
            &counts_from_row_splits(brs),
            wall_weight,
        )
    }
}

fn case() -> &'static Case {
    static CASE: OnceLock<Case> = OnceLock::new();
    CASE.get_or_init(|| {
        let path = common::fixture("dlf_train_step.safetensors");
        let bytes = std::fs::read(&path).expect("dlf_train_step fixture");
        let st = safetensors::SafeTensors::deserialize(&bytes).expect("safetensors");
        let get = |name: &str| rows::<f32, 3>(&st, &path, name).expect(name);
        let (x0, v0) = (get("x0"), get("v0"));
        let x1_pred = get("x1_pred");
        let cfg = NetworkConfig::default();
        let (dt, g, r) = (cfg.dt, cfg.gravity, cfg.radius());
        // Step 2 is fed (x1_pred, v1_pred): v1_pred = (x1_pred − x0)/dt exactly as the
        // network's correction computes it (correct_cpu with h = 0 leaves x_new = x1_pred).
        let (_, v1_pred) = correct_cpu(&x0, &x1_pred, &vec![0.0; 3 * x0.len()], dt);
        let walls = get("box_positions");
        let search = |x: &[[f32; 3]], v: &[[f32; 3]]| {
            let (xs, _) = integrate_cpu(x, v, dt, g);
            (
                neighbors_cpu(&xs, &xs, r, true).row_splits,
                neighbors_cpu(&walls, &xs, r, false).row_splits,
            )
        };
        let (rs1, brs1) = search(&x0, &v0);
        let (rs2, brs2) = search(&x1_pred, &v1_pred);
        Case {
            x1_gt: get("x1_gt"),
            x2_gt: get("x2_gt"),
            x2_pred: get("x2_pred"),
            x1_pred,
            loss: rows::<f32, 1>(&st, &path, "loss").expect("loss")[0][0],
            rs1,
            rs2,
            brs1,
            brs2,
        }
    })
}

fn v4(x: &[[f32; 3]]) -> Vec<[f32; 4]> {
    x.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect()
}

/// One step's buffers on the GPU, and the wall weight.
struct StepBufs {
    pred: GpuBuf<[f32; 4]>,
    gt: GpuBuf<[f32; 4]>,
    rs: GpuBuf<u32>,
    brs: GpuBuf<u32>,
    wall_weight: f32,
}

impl StepBufs {
    fn new(gpu: &Gpu, pred: &[[f32; 3]], gt: &[[f32; 3]], rs: &[u32], brs: &[u32]) -> Self {
        Self {
            pred: gpu.upload("pred", &v4(pred)),
            gt: gpu.upload("gt", &v4(gt)),
            rs: gpu.upload("row_splits", rs),
            brs: gpu.upload("boundary_row_splits", brs),
            wall_weight: 0.0,
        }
    }

    fn inputs(&self) -> StepLossInputs<'_> {
        StepLossInputs {
            pred: &self.pred,
            gt: &self.gt,
            row_splits: &self.rs,
            boundary_row_splits: &self.brs,
            wall_weight: self.wall_weight,
        }
    }
}

/// ℓ on the GPU and `∂(upstream·ℓ)/∂pred` (written over `grad0`, or added with
/// `accumulate`).
fn gpu_step(
    gpu: &Gpu,
    b: &StepBufs,
    chunk: usize,
    upstream: f32,
    grad0: &[f32],
    accumulate: bool,
) -> (f32, Vec<f32>) {
    let n = b.pred.len;
    let mut loss = StepLoss::with_chunk(gpu, n, chunk);
    let grad = gpu.upload("grad", grad0);
    let mut enc = gpu.encoder();
    loss.record_forward(gpu, &mut enc, &b.inputs());
    loss.record_backward(gpu, &mut enc, &b.inputs(), upstream, &grad, accumulate);
    gpu.submit(enc);
    (loss.read_loss(gpu), gpu.read(&grad))
}

fn rel(a: f32, b: f32) -> f64 {
    ((a as f64 - b as f64) / b as f64).abs()
}

#[test]
fn loss_matches_the_torch_fixture_on_cpu_and_gpu() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_train_step.safetensors");
    let c = case();
    let (w1, w2) = (c.weights(1, 0.0), c.weights(2, 0.0));
    let cpu = sample_loss_cpu(&c.x1_pred, &c.x1_gt, &w1, &c.x2_pred, &c.x2_gt, &w2);
    let gpu = common::gpu();
    let n = c.x1_pred.len();
    let zeros = vec![0.0; 3 * n];
    let s1 = StepBufs::new(&gpu, &c.x1_pred, &c.x1_gt, &c.rs1, &c.brs1);
    let s2 = StepBufs::new(&gpu, &c.x2_pred, &c.x2_gt, &c.rs2, &c.brs2);
    let (l1, _) = gpu_step(
        &gpu,
        &s1,
        lfluids::train::loss::LOSS_CHUNK,
        1.0,
        &zeros,
        false,
    );
    let (l2, _) = gpu_step(
        &gpu,
        &s2,
        lfluids::train::loss::LOSS_CHUNK,
        1.0,
        &zeros,
        false,
    );
    let on_gpu = combine_sample_loss(l1, l2);
    let (e_cpu, e_gpu) = (rel(cpu, c.loss), rel(on_gpu, c.loss));
    eprintln!(
        "loss: fixture {:e}, cpu {cpu:e} (rel {e_cpu:.2e}), gpu {on_gpu:e} (rel {e_gpu:.2e}); \
         mean weight step 1 {:.4}, step 2 {:.4}",
        c.loss,
        w1.iter().sum::<f32>() / n as f32,
        w2.iter().sum::<f32>() / n as f32
    );
    assert!(e_cpu <= 1e-5, "cpu loss {cpu:e} vs fixture {:e}", c.loss);
    assert!(e_gpu <= 1e-5, "gpu loss {on_gpu:e} vs fixture {:e}", c.loss);
    // Same summation order: only exp/sqrt/÷ rounding may differ between the two.
    for (g, t) in [
        (l1, step_loss_cpu(&c.x1_pred, &c.x1_gt, &w1)),
        (l2, step_loss_cpu(&c.x2_pred, &c.x2_gt, &w2)),
    ] {
        assert!(rel(g, t) <= 1e-6, "gpu step loss {g:e} vs twin {t:e}");
    }
}

#[test]
fn multi_level_reduction_matches_its_twin() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_train_step.safetensors");
    let c = case();
    let w1 = c.weights(1, 0.0);
    let gpu = common::gpu();
    let s1 = StepBufs::new(&gpu, &c.x1_pred, &c.x1_gt, &c.rs1, &c.brs1);
    let zeros = vec![0.0; 3 * c.x1_pred.len()];
    // Chunk 5: 8,000 → 1,600 → 320 → 64 → 13 → 3 → 1, six levels.
    let (l, _) = gpu_step(&gpu, &s1, 5, 1.0, &zeros, false);
    let twin = step_loss_chunked_cpu(&c.x1_pred, &c.x1_gt, &w1, 5);
    assert!(rel(l, twin) <= 1e-6, "chunk 5: gpu {l:e} vs twin {twin:e}");
    let default = step_loss_cpu(&c.x1_pred, &c.x1_gt, &w1);
    assert!(
        rel(twin, default) <= 1e-5,
        "chunk 5 {twin:e} vs 256 {default:e}"
    );
}

#[test]
fn gpu_gradient_matches_cpu_twin() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_train_step.safetensors");
    let c = case();
    let (w1, w2) = (c.weights(1, 0.0), c.weights(2, 0.0));
    let gpu = common::gpu();
    let n = c.x1_pred.len();
    let s1 = StepBufs::new(&gpu, &c.x1_pred, &c.x1_gt, &c.rs1, &c.brs1);
    let twin1: Vec<f32> = step_loss_grad_cpu(&c.x1_pred, &c.x1_gt, &w1, STEP_UPSTREAM)
        .into_iter()
        .flatten()
        .collect();
    // Written over junk, and added onto another gradient (step 2's, standing in for
    // the chain's other contributions).
    let junk = vec![f32::NAN; 3 * n];
    let other: Vec<f32> = step_loss_grad_cpu(&c.x2_pred, &c.x2_gt, &w2, STEP_UPSTREAM)
        .into_iter()
        .flatten()
        .collect();
    let (_, written) = gpu_step(&gpu, &s1, 256, STEP_UPSTREAM, &junk, false);
    let (_, added) = gpu_step(&gpu, &s1, 256, STEP_UPSTREAM, &other, true);
    let summed: Vec<f32> = twin1.iter().zip(&other).map(|(a, b)| a + b).collect();
    // Tolerance: 4e-6 relative per entry plus 1e-6 of the largest entry (exp, sqrt and
    // ÷ are not correctly rounded on every GPU; on lavapipe the worst is ≈2e-7 of the max).
    for (what, got, want) in [("written", &written, &twin1), ("added", &added, &summed)] {
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let mut worst = 0.0f64;
        for (i, (g, w)) in got.iter().zip(want.iter()).enumerate() {
            let err = (g - w).abs();
            let tol = 4e-6 * w.abs() + 1e-6 * scale;
            assert!(err <= tol, "{what}: entry {i}: gpu {g:e} vs twin {w:e}");
            worst = worst.max(err as f64 / scale as f64);
        }
        let identical = got
            .iter()
            .zip(want.iter())
            .all(|(g, w)| g.to_bits() == w.to_bits());
        eprintln!("gradient {what}: worst |Δ|/max {worst:.2e}, bit-identical {identical}");
    }
}

#[test]
fn gradient_matches_central_differences() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_train_step.safetensors");
    let c = case();
    let w1 = c.weights(1, 0.0);
    let grad = step_loss_grad_cpu(&c.x1_pred, &c.x1_gt, &w1, 1.0);
    let mut p: Vec<[f64; 3]> = c.x1_pred.iter().map(|q| q.map(|v| v as f64)).collect();
    let n = p.len();
    let h = 1e-7;
    for (i, a) in [(0, 0), (1, 1), (n / 3, 2), (n / 2, 0), (n - 1, 1)] {
        let x = p[i][a];
        p[i][a] = x + h;
        let up = step_loss_f64(&p, &c.x1_gt, &w1);
        p[i][a] = x - h;
        let down = step_loss_f64(&p, &c.x1_gt, &w1);
        p[i][a] = x;
        let fd = (up - down) / (2.0 * h);
        let g = grad[i][a] as f64;
        eprintln!("particle {i} axis {a}: analytic {g:e}, central difference {fd:e}");
        assert!(
            (g - fd).abs() <= 1e-4 * fd.abs() + 1e-12,
            "particle {i} axis {a}: {g:e} vs {fd:e}"
        );
    }
}

#[test]
fn same_inputs_same_bits() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_train_step.safetensors");
    let c = case();
    let gpu = common::gpu();
    let zeros = vec![0.0; 3 * c.x2_pred.len()];
    let s2 = StepBufs::new(&gpu, &c.x2_pred, &c.x2_gt, &c.rs2, &c.brs2);
    let (l_a, g_a) = gpu_step(&gpu, &s2, 256, STEP_UPSTREAM, &zeros, false);
    let (l_b, g_b) = gpu_step(&gpu, &s2, 256, STEP_UPSTREAM, &zeros, false);
    assert_eq!(
        l_a.to_bits(),
        l_b.to_bits(),
        "loss bits differ between runs"
    );
    assert!(
        bits(&g_a) == bits(&g_b),
        "gradient bits differ between runs"
    );
    // The twin is deterministic by construction; check it too.
    let w2 = c.weights(2, 0.0);
    assert_eq!(
        step_loss_cpu(&c.x2_pred, &c.x2_gt, &w2).to_bits(),
        step_loss_cpu(&c.x2_pred, &c.x2_gt, &w2).to_bits()
    );
}

/// The wall weight A scales exactly the terms of the particles with boundary neighbours
/// by 1 + A, on the GPU as in the twin, and A = 0 is the paper's loss bit for bit. The
/// fixture's fluid does not reach its walls, so the boundary lists here are synthetic:
/// every third particle gets one boundary neighbour.
#[test]
fn wall_weight_scales_the_particles_at_the_walls() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_train_step.safetensors");
    let c = case();
    assert!(
        c.brs1.iter().all(|&e| e == 0) && c.brs2.iter().all(|&e| e == 0),
        "the fixture's fluid reaches its walls: the paper's loss tests would see A"
    );
    let n = c.x1_pred.len();
    let brs: Vec<u32> = (0..=n as u32).map(|i| i.div_ceil(3)).collect();
    let at_wall = |i: usize| brs[i + 1] > brs[i];
    assert!(at_wall(0) && !at_wall(1) && !at_wall(2) && at_wall(3));
    let fluid = counts_from_row_splits(&c.rs1);
    let wall_counts = counts_from_row_splits(&brs);
    let a = 3.0;
    let (paper, walled) = (
        loss_weights_cpu(&fluid, &wall_counts, 0.0),
        loss_weights_cpu(&fluid, &wall_counts, a),
    );
    assert_eq!(
        bits(&paper),
        bits(&c.weights(1, 0.0)),
        "A = 0 sees the walls"
    );
    let (tp, tw) = (
        step_terms_cpu(&c.x1_pred, &c.x1_gt, &paper),
        step_terms_cpu(&c.x1_pred, &c.x1_gt, &walled),
    );
    for i in 0..n {
        let want = if at_wall(i) { tp[i] * (1.0 + a) } else { tp[i] };
        assert!(rel(tw[i], want) <= 1e-6, "term {i}: {} vs {want}", tw[i]);
    }

    let gpu = common::gpu();
    let zeros = vec![0.0; 3 * n];
    let mut bufs = StepBufs::new(&gpu, &c.x1_pred, &c.x1_gt, &c.rs1, &brs);
    let (l0, g0) = gpu_step(&gpu, &bufs, 256, STEP_UPSTREAM, &zeros, false);
    let plain = StepBufs::new(&gpu, &c.x1_pred, &c.x1_gt, &c.rs1, &c.brs1);
    let (lp, gp) = gpu_step(&gpu, &plain, 256, STEP_UPSTREAM, &zeros, false);
    assert_eq!(
        l0.to_bits(),
        lp.to_bits(),
        "A = 0: the walls changed the loss"
    );
    assert_eq!(
        bits(&g0),
        bits(&gp),
        "A = 0: the walls changed the gradient"
    );

    bufs.wall_weight = a;
    let (l, g) = gpu_step(&gpu, &bufs, 256, STEP_UPSTREAM, &zeros, false);
    let twin = step_loss_cpu(&c.x1_pred, &c.x1_gt, &walled);
    eprintln!("A = {a}: gpu {l:e}, twin {twin:e}; A = 0: {l0:e}");
    assert!(rel(l, twin) <= 1e-6, "gpu {l:e} vs twin {twin:e}");
    assert!(rel(l, l0) > 0.1, "A = {a} left the loss at {l:e}");
    let want: Vec<f32> = step_loss_grad_cpu(&c.x1_pred, &c.x1_gt, &walled, STEP_UPSTREAM)
        .into_iter()
        .flatten()
        .collect();
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    for (i, (g, w)) in g.iter().zip(&want).enumerate() {
        assert!(
            (g - w).abs() <= 4e-6 * w.abs() + 1e-6 * scale,
            "gradient entry {i}: gpu {g:e} vs twin {w:e}"
        );
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// The unroll's step weights: the paper's 0.5 each for two steps whatever the decay, 1/N
/// exactly at γ = 1, and with γ < 1 the first two equal, each later γ times the one
/// before, summing to 1.
#[test]
fn step_weights_keep_the_first_two_steps() {
    for g in [1.0, 0.5, 0.1] {
        assert_eq!(step_weights(2, g), [0.5, 0.5]);
    }
    assert_eq!(step_weights(4, 1.0), [0.25; 4]);
    assert_eq!(step_weights(3, 1.0), [1.0 / 3.0; 3]);
    let w = step_weights(5, 0.5);
    assert_eq!(w[0], w[1]);
    for k in 2..5 {
        assert!((w[k] / w[k - 1] - 0.5).abs() < 1e-6, "{w:?}");
    }
    assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6, "{w:?}");
    let e = std::panic::catch_unwind(|| step_weights(3, 0.0)).unwrap_err();
    assert!(e.downcast_ref::<String>().unwrap().contains("step decay"));
}
