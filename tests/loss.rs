//! The CConv paper's training loss (spec cconv.md §9.3): CPU twin and GPU against the
//! torch fixture (fixtures/dlf/dlf_train_step.safetensors), GPU against twin, the twin's
//! gradient against finite differences, and determinism.

mod common;

use std::sync::OnceLock;

use lfluids::gpu::{Gpu, GpuBuf};
use lfluids::grid::neighbors_cpu;
use lfluids::sim::NetworkConfig;
use lfluids::sim::integrate::{correct_cpu, integrate_cpu};
use lfluids::sim::loss::{
    STEP_UPSTREAM, StepLoss, StepLossInputs, combine_sample_loss, counts_from_row_splits,
    sample_loss_cpu, step_loss_chunked_cpu, step_loss_cpu, step_loss_f64, step_loss_grad_cpu,
};
use lfluids::sim::reference::rows;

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
        let search = |x: &[[f32; 3]], v: &[[f32; 3]]| {
            let (xs, _) = integrate_cpu(x, v, dt, g);
            neighbors_cpu(&xs, &xs, r, true).row_splits
        };
        let rs1 = search(&x0, &v0);
        let rs2 = search(&x1_pred, &v1_pred);
        Case {
            x1_gt: get("x1_gt"),
            x2_gt: get("x2_gt"),
            x2_pred: get("x2_pred"),
            x1_pred,
            loss: rows::<f32, 1>(&st, &path, "loss").expect("loss")[0][0],
            rs1,
            rs2,
        }
    })
}

fn v4(x: &[[f32; 3]]) -> Vec<[f32; 4]> {
    x.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect()
}

/// One step's buffers on the GPU.
struct StepBufs {
    pred: GpuBuf<[f32; 4]>,
    gt: GpuBuf<[f32; 4]>,
    rs: GpuBuf<u32>,
}

impl StepBufs {
    fn new(gpu: &Gpu, pred: &[[f32; 3]], gt: &[[f32; 3]], rs: &[u32]) -> Self {
        Self {
            pred: gpu.upload("pred", &v4(pred)),
            gt: gpu.upload("gt", &v4(gt)),
            rs: gpu.upload("row_splits", rs),
        }
    }

    fn inputs(&self) -> StepLossInputs<'_> {
        StepLossInputs {
            pred: &self.pred,
            gt: &self.gt,
            row_splits: &self.rs,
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
    let c = case();
    let (n1, n2) = (
        counts_from_row_splits(&c.rs1),
        counts_from_row_splits(&c.rs2),
    );
    let cpu = sample_loss_cpu(&c.x1_pred, &c.x1_gt, &n1, &c.x2_pred, &c.x2_gt, &n2);
    let gpu = common::gpu();
    let n = c.x1_pred.len();
    let zeros = vec![0.0; 3 * n];
    let s1 = StepBufs::new(&gpu, &c.x1_pred, &c.x1_gt, &c.rs1);
    let s2 = StepBufs::new(&gpu, &c.x2_pred, &c.x2_gt, &c.rs2);
    let (l1, _) = gpu_step(
        &gpu,
        &s1,
        lfluids::sim::loss::LOSS_CHUNK,
        1.0,
        &zeros,
        false,
    );
    let (l2, _) = gpu_step(
        &gpu,
        &s2,
        lfluids::sim::loss::LOSS_CHUNK,
        1.0,
        &zeros,
        false,
    );
    let on_gpu = combine_sample_loss(l1, l2);
    let (e_cpu, e_gpu) = (rel(cpu, c.loss), rel(on_gpu, c.loss));
    eprintln!(
        "loss: fixture {:e}, cpu {cpu:e} (rel {e_cpu:.2e}), gpu {on_gpu:e} (rel {e_gpu:.2e}); \
         mean n1 {:.2}, n2 {:.2}",
        c.loss,
        n1.iter().sum::<f32>() / n as f32,
        n2.iter().sum::<f32>() / n as f32
    );
    assert!(e_cpu <= 1e-5, "cpu loss {cpu:e} vs fixture {:e}", c.loss);
    assert!(e_gpu <= 1e-5, "gpu loss {on_gpu:e} vs fixture {:e}", c.loss);
    // Same summation order: only exp/sqrt/÷ rounding may differ between the two.
    for (g, t) in [
        (l1, step_loss_cpu(&c.x1_pred, &c.x1_gt, &n1)),
        (l2, step_loss_cpu(&c.x2_pred, &c.x2_gt, &n2)),
    ] {
        assert!(rel(g, t) <= 1e-6, "gpu step loss {g:e} vs twin {t:e}");
    }
}

#[test]
fn multi_level_reduction_matches_its_twin() {
    let c = case();
    let n1 = counts_from_row_splits(&c.rs1);
    let gpu = common::gpu();
    let s1 = StepBufs::new(&gpu, &c.x1_pred, &c.x1_gt, &c.rs1);
    let zeros = vec![0.0; 3 * c.x1_pred.len()];
    // Chunk 5: 8,000 → 1,600 → 320 → 64 → 13 → 3 → 1, six levels.
    let (l, _) = gpu_step(&gpu, &s1, 5, 1.0, &zeros, false);
    let twin = step_loss_chunked_cpu(&c.x1_pred, &c.x1_gt, &n1, 5);
    assert!(rel(l, twin) <= 1e-6, "chunk 5: gpu {l:e} vs twin {twin:e}");
    let default = step_loss_cpu(&c.x1_pred, &c.x1_gt, &n1);
    assert!(
        rel(twin, default) <= 1e-5,
        "chunk 5 {twin:e} vs 256 {default:e}"
    );
}

#[test]
fn gpu_gradient_matches_cpu_twin() {
    let c = case();
    let (n1, n2) = (
        counts_from_row_splits(&c.rs1),
        counts_from_row_splits(&c.rs2),
    );
    let gpu = common::gpu();
    let n = c.x1_pred.len();
    let s1 = StepBufs::new(&gpu, &c.x1_pred, &c.x1_gt, &c.rs1);
    let twin1: Vec<f32> = step_loss_grad_cpu(&c.x1_pred, &c.x1_gt, &n1, STEP_UPSTREAM)
        .into_iter()
        .flatten()
        .collect();
    // Written over junk, and added onto another gradient (step 2's, standing in for
    // the chain's other contributions).
    let junk = vec![f32::NAN; 3 * n];
    let other: Vec<f32> = step_loss_grad_cpu(&c.x2_pred, &c.x2_gt, &n2, STEP_UPSTREAM)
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
    let c = case();
    let n1 = counts_from_row_splits(&c.rs1);
    let grad = step_loss_grad_cpu(&c.x1_pred, &c.x1_gt, &n1, 1.0);
    let mut p: Vec<[f64; 3]> = c.x1_pred.iter().map(|q| q.map(|v| v as f64)).collect();
    let n = p.len();
    let h = 1e-7;
    for (i, a) in [(0, 0), (1, 1), (n / 3, 2), (n / 2, 0), (n - 1, 1)] {
        let x = p[i][a];
        p[i][a] = x + h;
        let up = step_loss_f64(&p, &c.x1_gt, &n1);
        p[i][a] = x - h;
        let down = step_loss_f64(&p, &c.x1_gt, &n1);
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
    let c = case();
    let gpu = common::gpu();
    let zeros = vec![0.0; 3 * c.x2_pred.len()];
    let s2 = StepBufs::new(&gpu, &c.x2_pred, &c.x2_gt, &c.rs2);
    let (l_a, g_a) = gpu_step(&gpu, &s2, 256, STEP_UPSTREAM, &zeros, false);
    let (l_b, g_b) = gpu_step(&gpu, &s2, 256, STEP_UPSTREAM, &zeros, false);
    assert_eq!(
        l_a.to_bits(),
        l_b.to_bits(),
        "loss bits differ between runs"
    );
    let bits = |g: &[f32]| g.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert!(
        bits(&g_a) == bits(&g_b),
        "gradient bits differ between runs"
    );
    // The twin is deterministic by construction; check it too.
    let n2 = counts_from_row_splits(&c.rs2);
    assert_eq!(
        step_loss_cpu(&c.x2_pred, &c.x2_gt, &n2).to_bits(),
        step_loss_cpu(&c.x2_pred, &c.x2_gt, &n2).to_bits()
    );
}
