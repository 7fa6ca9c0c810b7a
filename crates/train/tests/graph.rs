//! The training graph: the chain's GPU stages against their twins; the CPU twin's
//! gradient against finite differences of the function it differentiates (the loss of the
//! paper's two-step unroll and of a three-step one, the neighbour geometry frozen, as the
//! paper's op); the GPU graph against the twin, over both unrolls; batches; determinism;
//! and the graph trained through the geometry against the f64 differentiable rollout.

mod common;

use common::{gpu, rel_l2, sample, unroll_sample};
use lf_sim::{NetworkConfig, Weights};
use lf_train::chain::{Block, GradOps, axpy_cpu, relu_mask_cpu, unroll_cpu};
use lf_train::graph_cpu::{
    grads_from_traces_cpu, sample_grads_cpu, sample_traces_cpu, sample_traces_ordered_cpu,
    traces_loss_cpu,
};
use lf_train::loss::LossOptions;
use lf_train::{SceneBoundary, SplitMix64, TrainGraph, init_weights};

fn small_config() -> NetworkConfig {
    NetworkConfig {
        layer_channels: vec![4, 8, 8, 3],
        ..NetworkConfig::default()
    }
}

fn random(rng: &mut SplitMix64, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.uniform_f32(-1.0, 1.0)).collect()
}

#[test]
fn chain_stages_match_twins() {
    let gpu = gpu();
    let mut rng = SplitMix64::new(5);
    let mut ops = GradOps::new(&gpu);
    let n = 130;
    // axpy: a column block, then a flat accumulation at an offset.
    let src = random(&mut rng, n * 10);
    let dst0 = random(&mut rng, n * 10 + 7);
    let (sb, db) = (gpu.upload("src", &src), gpu.upload("dst", &dst0));
    let blocks = [
        (Block::columns(n, 10, 3, 4), 1.0, false),
        (Block::flat(n * 10, 7), 0.25, true),
        (Block::flat(n * 3, 2), 1.0 / 128.0, false),
    ];
    let mut want = dst0.clone();
    let mut enc = gpu.encoder();
    for (b, s, acc) in &blocks {
        ops.axpy(&gpu, &mut enc, b, *s, &sb, &db, *acc);
        axpy_cpu(b, *s, &src, &mut want, *acc);
    }
    gpu.submit(enc);
    ops.submitted();
    assert_eq!(gpu.read(&db), want, "axpy");

    // ReLU mask, with and without the residual; h has exact zeros.
    let mut h = random(&mut rng, n * 5);
    h[..40].iter_mut().for_each(|v| *v = 0.0);
    let (a, r) = (random(&mut rng, n * 5), random(&mut rng, n * 5));
    let (hb, ab, rb) = (
        gpu.upload("h", &h),
        gpu.upload("a", &a),
        gpu.upload("r", &r),
    );
    let out = gpu.zeros::<f32>("out", n * 5);
    for residual in [None, Some(&r)] {
        let mut enc = gpu.encoder();
        ops.relu_mask(&gpu, &mut enc, n * 5, &hb, &ab, residual.map(|_| &rb), &out);
        gpu.submit(enc);
        ops.submitted();
        assert_eq!(
            gpu.read(&out),
            relu_mask_cpu(&h, &a, residual.map(|r| r.as_slice()))
        );
    }

    // The unroll's arithmetic, twice in a row as a three-step unroll runs it (a division
    // by dt: WGSL allows 2.5 ulp, so compare to that).
    let (g, mut dx_state, mut dx_out) = (
        random(&mut rng, 3 * n),
        random(&mut rng, 3 * n),
        random(&mut rng, 3 * n),
    );
    let df0 = random(&mut rng, 4 * n);
    let bufs = [
        gpu.upload("g", &g),
        gpu.upload("dx state", &dx_state),
        gpu.upload("dx out", &dx_out),
        gpu.upload("df0", &df0),
    ];
    let dh3 = gpu.zeros::<f32>("dh3", 3 * n);
    let close = |got: &[f32], want: &[f32], what: &str| {
        for (g, w) in got.iter().zip(want) {
            assert!(
                (g - w).abs() <= 4.0 * f32::EPSILON * w.abs().max(1.0),
                "unroll {what}: {g} vs {w}"
            );
        }
    };
    for _ in 0..2 {
        let mut enc = gpu.encoder();
        ops.unroll(
            &gpu, &mut enc, n, 0.02, &bufs[0], &bufs[1], &bufs[2], &bufs[3], &dh3,
        );
        gpu.submit(enc);
        ops.submitted();
        let want = unroll_cpu(&g, &mut dx_state, &mut dx_out, &df0, 0.02);
        close(&gpu.read(&dh3), &want, "dh3");
        close(&gpu.read(&bufs[1]), &dx_state, "dx_state");
        close(&gpu.read(&bufs[2]), &dx_out, "dx_out");
    }
}

/// Each tensor's gradient from the CPU twin against a central difference of the frozen
/// two-step loss along a random direction in that tensor, Richardson-extrapolated.
#[test]
fn twin_gradient_matches_finite_differences() {
    twin_matches_finite_differences(2, 1.0);
}

/// The same over an unroll of three steps: the gradient flows back through two steps'
/// position arithmetic and step 2's features. With a step decay of ½ the steps weigh
/// 0.4, 0.4 and 0.2, so a step's gradient scaled by another's weight shows.
#[test]
fn unroll_of_three_matches_finite_differences() {
    twin_matches_finite_differences(3, 0.5);
}

fn twin_matches_finite_differences(steps: usize, step_decay: f32) {
    let cfg = small_config();
    let mut w = init_weights(&cfg, 11);
    // Zero biases put every output without neighbours exactly on ReLU's kink, where a
    // finite difference sees one side only. Biases of magnitude 0.3–1 keep ReLU inputs
    // away from 0, so a perturbation of 1e-3 flips almost no mask.
    let mut rng = SplitMix64::new(13);
    for (name, t) in w.tensors.iter_mut() {
        if name.ends_with(".bias") {
            t.iter_mut().for_each(|b| {
                let m = rng.uniform_f32(0.3, 1.0);
                *b = if rng.next_u64() & 1 == 0 { m } else { -m };
            });
        }
    }
    let s = unroll_sample(5, 3, steps);
    // With the loss's wall weight on (A = 2): the sample's particles near the floor and
    // walls weigh 3, the rest 1, so the weighted and the plain terms are both checked.
    let opts = LossOptions {
        wall_weight: 2.0,
        step_decay,
    };
    let base = sample_grads_cpu(&w, &s, opts);
    let frozen = sample_traces_cpu(&w, &s, None);
    assert_eq!(traces_loss_cpu(&s, &frozen, opts), base.loss);
    let at_walls = |t: &lf_train::graph_cpu::StepTrace| {
        t.bf.row_splits.windows(2).filter(|r| r[1] > r[0]).count()
    };
    for t in &frozen {
        let k = at_walls(t);
        assert!(
            k > 0 && k < t.x_new.len(),
            "{k} of {} at the walls",
            t.x_new.len()
        );
    }
    let mut rng = SplitMix64::new(17);
    let mut worst = 0.0f64;
    for ((name, _), g) in cfg.parameter_shapes().iter().zip(&base.grads) {
        let d = random(&mut rng, g.len());
        let analytic: f64 = g.iter().zip(&d).map(|(a, b)| *a as f64 * *b as f64).sum();
        let loss_at = |eps: f32| {
            let mut wp: Weights = w.clone();
            let t = wp.tensors.get_mut(name).unwrap();
            t.iter_mut().zip(&d).for_each(|(p, di)| *p += eps * di);
            traces_loss_cpu(&s, &sample_traces_cpu(&wp, &s, Some(&frozen)), opts) as f64
        };
        let central = |eps: f32| (loss_at(eps) - loss_at(-eps)) / (2.0 * eps as f64);
        // f32 positions (x* + Δx rounded to ~3e-8 m) put a noise floor of a few 1e-3
        // relative under any f32 difference quotient here; measured over step sizes
        // 4e-3..4e-2 the scatter stays below 1.2e-2, while a wrong term in the chain
        // (a lost branch, scale or sign) is off by O(1).
        let eps = 4e-3;
        let fd = (4.0 * central(eps / 2.0) - central(eps)) / 3.0;
        let err = (fd - analytic).abs() / analytic.abs().max(1e-3);
        eprintln!("{name}: analytic {analytic:.6e}, finite difference {fd:.6e}, rel {err:.2e}");
        worst = worst.max(err);
    }
    assert!(worst < 1.5e-2, "worst relative difference {worst:.3e}");
}

/// The paper's weights under `../shared` (a test using them starts with
/// `require_shared!(PRETRAINED)`).
const PRETRAINED: &str = "fixtures/dlf/dlf_pretrained.safetensors";

fn pretrained() -> Weights {
    Weights::load(
        &lf_test_support::shared_path(PRETRAINED),
        &NetworkConfig::default(),
    )
    .expect("pretrained weights")
}

/// The GPU graph's forward of its last sample, every step checked against the twin's own
/// (each forward conv summed in the order the adapter's layer took): every activation and
/// prediction to f32 rounding, the neighbour lists row for row but for the few rows a
/// rounding-level shift of x* moves a neighbour across the radius (as sets: the GPU lists
/// go in grid-cell order). The backward is then
/// compared at the GPU's forward: ReLU's derivative jumps at 0, and an activation within
/// rounding of 0 (the pretrained network on these samples has a dozen below 1e-5) may take
/// the other side in either order, which moves a gradient by that unit's whole upstream
/// (one such flip in step 2's h0 moved conv0's kernel gradient by 4.5e-4); a neighbour
/// across the radius changes a loss weight exp(−n/40) by 2.5 %.
fn gpu_traces_checked(
    graph: &TrainGraph,
    w: &Weights,
    s: &lf_train::Sample,
) -> Vec<lf_train::graph_cpu::StepTrace> {
    let twin = sample_traces_ordered_cpu(w, s, None, &graph.conv_order());
    let flat = |v: &[[f32; 3]]| -> Vec<f32> { v.iter().flatten().copied().collect() };
    let rows_differ = |a: &lf_grid::Csr, b: &lf_grid::Csr| {
        // As sets: the GPU lists go in grid-cell order, the twin's in index order.
        let row = |c: &lf_grid::Csr, i: usize| {
            let mut r = c.index[c.row_splits[i] as usize..c.row_splits[i + 1] as usize].to_vec();
            r.sort_unstable();
            r
        };
        (0..a.row_splits.len() - 1)
            .filter(|&i| row(a, i) != row(b, i))
            .count()
    };
    (0..twin.len())
        .map(|k| {
            let (g, t) = (graph.trace(k), &twin[k]);
            for (i, (gh, th)) in g.h.iter().zip(&t.h).enumerate() {
                let e = rel_l2(gh, th);
                eprintln!("step {} h{i}: rel L2 {e:.2e}", k + 1);
                assert!(e <= 1e-5, "step {} h{i}: {e:.3e}", k + 1);
            }
            let e = rel_l2(&flat(&g.x_new), &flat(&t.x_new));
            assert!(e <= 1e-6, "step {} x: {e:.3e}", k + 1);
            let n = t.x_new.len();
            let (df, db) = (rows_differ(&g.ff, &t.ff), rows_differ(&g.bf, &t.bf));
            eprintln!(
                "step {}: x rel {e:.2e}, rows whose lists differ: fluid {df}, boundary {db} of {n}",
                k + 1
            );
            assert!(
                100 * (df + db) <= n,
                "step {}: {df} + {db} rows of {n}",
                k + 1
            );
            g
        })
        .collect()
}

/// The GPU graph's loss, predictions and gradients against the twin's at its forward.
fn check_against_twin(
    graph: &TrainGraph,
    loss: &lf_train::SampleLoss,
    twin: &lf_train::SampleGrads,
    w: &Weights,
) {
    let lerr = ((loss.loss - twin.loss) / twin.loss).abs();
    eprintln!("loss GPU {} twin {} (rel {lerr:.2e})", loss.loss, twin.loss);
    assert!(lerr <= 1e-5);
    let mut worst = 0.0f64;
    for ((name, _), (g, t)) in w
        .config
        .parameter_shapes()
        .iter()
        .zip(graph.read_grads().iter().zip(&twin.grads))
    {
        let e = rel_l2(g, t);
        eprintln!("{name}: rel L2 {e:.2e}");
        worst = worst.max(e);
    }
    assert!(worst <= 1e-4, "worst {worst:.3e}");
}

#[test]
fn gpu_graph_matches_twin_and_is_deterministic() {
    lf_test_support::require_shared!(PRETRAINED);
    let gpu = gpu();
    let w = pretrained();
    let s = sample(7, 4);
    let boundary = SceneBoundary::new(&gpu, &w.config, &s.box_positions, &s.box_normals).unwrap();
    let mut graph = TrainGraph::new(&gpu, &w);
    let loss = graph.accumulate(&boundary, &s, 1.0, true).unwrap();
    let traces = gpu_traces_checked(&graph, &w, &s);
    let twin = grads_from_traces_cpu(&w, &s, &traces, LossOptions::PAPER);
    check_against_twin(&graph, &loss, &twin, &w);
    let grads = graph.read_grads();

    // The loss's wall weight reaches the GPU graph as the twin's, and changes the loss
    // (this sample has particles at the walls).
    let walled = LossOptions {
        wall_weight: 2.0,
        ..LossOptions::PAPER
    };
    let wl = options_match_twin(&gpu, &w, &boundary, &s, &traces, walled);
    assert!(
        wl.loss > 1.05 * loss.loss,
        "{} against {}",
        wl.loss,
        loss.loss
    );

    // Same inputs, same bits; a batch of two at weight ½ each is the mean of the two.
    let again = TrainGraph::new(&gpu, &w);
    let mut again = again;
    again.accumulate(&boundary, &s, 1.0, true).unwrap();
    assert_eq!(bits(&again.read_grads()), bits(&grads), "two runs differ");
    let s2 = sample(7, 5);
    let mut single = TrainGraph::new(&gpu, &w);
    single.accumulate(&boundary, &s2, 1.0, true).unwrap();
    let g2 = single.read_grads();
    graph.accumulate(&boundary, &s, 0.5, true).unwrap();
    graph.accumulate(&boundary, &s2, 0.5, false).unwrap();
    for ((a, b), m) in grads.iter().zip(&g2).zip(graph.read_grads()) {
        let mean: Vec<f32> = a.iter().zip(b).map(|(a, b)| 0.5 * a + 0.5 * b).collect();
        assert!(rel_l2(&m, &mean) <= 1e-6);
    }
    // A sample of another size in between (the graph resizes, keeping its grids and
    // neighbour searches): the first sample again gives the same bits as a fresh graph.
    let other = sample(5, 6);
    assert_ne!(other.n_fluid(), s.n_fluid());
    graph.accumulate(&boundary, &other, 1.0, true).unwrap();
    graph.accumulate(&boundary, &s, 1.0, true).unwrap();
    assert_eq!(bits(&graph.read_grads()), bits(&grads), "after a resize");
    // Profiling submits each phase alone: the same bits, and a time per phase (per step
    // its search and 4 layers; the loss; per step 4 layer backwards; the unroll).
    graph.set_profiling(true);
    graph.accumulate(&boundary, &s, 1.0, true).unwrap();
    assert_eq!(bits(&graph.read_grads()), bits(&grads), "profiling");
    let profile = graph.profile();
    assert_eq!(profile.len(), 2 * 5 + 1 + 2 * 4 + 1, "{profile:?}");
    assert!(profile.iter().all(|(_, ms)| ms.is_finite() && *ms >= 0.0));
}

fn bits(v: &[Vec<f32>]) -> Vec<u32> {
    v.iter().flatten().map(|x| x.to_bits()).collect()
}

/// An unroll of three steps on the GPU against the twin, and a graph that switches
/// between unrolls gives each the bits of a fresh graph.
#[test]
fn gpu_unroll_of_three_matches_twin() {
    lf_test_support::require_shared!(PRETRAINED);
    let gpu = gpu();
    let w = pretrained();
    let s = unroll_sample(7, 4, 3);
    let boundary = SceneBoundary::new(&gpu, &w.config, &s.box_positions, &s.box_normals).unwrap();
    let mut graph = TrainGraph::new(&gpu, &w);
    let loss = graph.accumulate(&boundary, &s, 1.0, true).unwrap();
    assert_eq!(loss.per_step.len(), 3);
    let traces = gpu_traces_checked(&graph, &w, &s);
    let twin = grads_from_traces_cpu(&w, &s, &traces, LossOptions::PAPER);
    check_against_twin(&graph, &loss, &twin, &w);
    let grads = graph.read_grads();
    // The first two targets alone: the paper's two-step sample, scored apart.
    let two = lf_train::Sample {
        targets: s.targets[..2].to_vec(),
        ..s.clone()
    };
    let mut fresh = TrainGraph::new(&gpu, &w);
    fresh.accumulate(&boundary, &two, 1.0, true).unwrap();
    graph.accumulate(&boundary, &two, 1.0, true).unwrap();
    assert_eq!(bits(&graph.read_grads()), bits(&fresh.read_grads()));
    assert_ne!(bits(&fresh.read_grads()), bits(&grads));
    graph.accumulate(&boundary, &s, 1.0, true).unwrap();
    assert_eq!(
        bits(&graph.read_grads()),
        bits(&grads),
        "back to three steps"
    );

    // The step decay reaches the GPU graph as the twin's: steps weighing 0.4, 0.4, 0.2
    // instead of a third each.
    let decayed = LossOptions {
        step_decay: 0.5,
        ..LossOptions::PAPER
    };
    let dl = options_match_twin(&gpu, &w, &boundary, &s, &traces, decayed);
    assert_eq!(
        dl.per_step, loss.per_step,
        "each step's ℓ is the decay's own"
    );
    assert_ne!(dl.loss, loss.loss);
}

/// A fresh GPU graph under the loss options `opts` against the twin at `traces` (the
/// activations do not depend on them): the loss to 1e-5, every gradient to 1e-4.
fn options_match_twin(
    gpu: &lf_gpu::Gpu,
    w: &Weights,
    boundary: &SceneBoundary,
    s: &lf_train::Sample,
    traces: &[lf_train::graph_cpu::StepTrace],
    opts: LossOptions,
) -> lf_train::SampleLoss {
    let mut graph = TrainGraph::new(gpu, w);
    graph.wall_weight = opts.wall_weight;
    graph.step_decay = opts.step_decay;
    let got = graph.accumulate(boundary, s, 1.0, true).unwrap();
    eprintln!("{opts:?}:");
    check_against_twin(&graph, &got, &grads_from_traces_cpu(w, s, traces, opts), w);
    got
}

/// Training through positions (issue 32, item 5): the GPU graph's gradient of the unrolled
/// loss, with the later steps' neighbour geometry differentiated, against the f64
/// differentiable rollout (`lf_train::diff::CConvStepCpu`, which differentiates every
/// position term) of the same loss (each step's importance weights from the GPU's own
/// neighbour counts, held fixed as in the graph). The frozen graph (the paper's) misses
/// those terms and fails the same bound.
#[test]
fn through_positions_matches_the_differentiable_rollout() {
    use lf_train::diff::{Boundary, CConvStepCpu, DifferentiableStep, State, rollout_gradient};
    use lf_train::loss::{counts_from_row_splits, loss_weights_cpu, step_weights};
    let gpu = gpu();
    let w = init_weights(&small_config(), 21);
    for (steps, seed) in [(2, 5), (3, 9)] {
        let s = unroll_sample(3, seed, steps);
        let n = s.n_fluid();
        let boundary =
            SceneBoundary::new(&gpu, &w.config, &s.box_positions, &s.box_normals).unwrap();
        let mut graph = TrainGraph::new(&gpu, &w);
        let frozen_loss = graph.accumulate(&boundary, &s, 1.0, true).unwrap();
        let frozen = graph.read_grads();
        graph.set_through_positions(true, &w);
        let loss = graph.accumulate(&boundary, &s, 1.0, true).unwrap();
        assert_eq!(
            loss, frozen_loss,
            "the forward does not depend on the option"
        );
        let through = graph.read_grads();
        assert_eq!(
            graph.accumulate(&boundary, &s, 1.0, true).unwrap(),
            loss,
            "deterministic loss"
        );
        assert_eq!(graph.read_grads(), through, "deterministic gradient");

        // The paper's loss in f64: L = 128 · Σ_k γ_k · mean_i w_ki · (‖x_k − gt_k‖² + ε)^¼.
        let importance: Vec<Vec<f32>> = (0..steps)
            .map(|k| {
                let t = graph.trace(k);
                loss_weights_cpu(
                    &counts_from_row_splits(&t.ff.row_splits),
                    &counts_from_row_splits(&t.bf.row_splits),
                    0.0,
                )
            })
            .collect();
        let gamma = step_weights(steps, 1.0);
        let mut twin = CConvStepCpu::<f64>::new(&w).expect("paper's options");
        let b = Boundary::<f64>::of(&s.box_positions, &s.box_normals);
        let init = State::<f64>::of(&s.x0, &s.v0);
        let (l64, g64) = rollout_gradient(&mut twin, &b, &init, steps, |k, st| {
            let k = k.checked_sub(1)?;
            let scale = 128.0 * gamma[k] as f64 / n as f64;
            let mut g = State::zeros(n);
            let mut l = 0.0;
            for i in 0..n {
                let d: [f64; 3] = std::array::from_fn(|a| st.x[i][a] - s.targets[k][i][a] as f64);
                let r = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + 1e-9;
                let wi = scale * importance[k][i] as f64;
                l += wi * r.powf(0.25);
                for a in 0..3 {
                    g.x[i][a] = wi * 0.5 * d[a] / r.powf(0.75);
                }
            }
            Some((l, g))
        })
        .expect("rollout gradient");
        let lerr = (loss.loss as f64 - l64).abs() / l64;
        eprintln!(
            "{steps} steps: loss GPU {} f64 {l64} (rel {lerr:.2e})",
            loss.loss
        );
        assert!(lerr < 1e-5, "loss: {lerr:.2e}");
        let names = twin.parameters();
        let worst = |grads: &[Vec<f32>]| {
            w.config
                .parameter_shapes()
                .iter()
                .zip(grads)
                .map(|((name, _), g)| {
                    let j = names.iter().position(|(m, _)| m == name).expect("a tensor");
                    let want: Vec<f32> = g64.weights[j].iter().map(|&v| v as f32).collect();
                    (rel_l2(g, &want), name.clone())
                })
                .fold((0.0, String::new()), |a, b| if b.0 > a.0 { b } else { a })
        };
        let (e, name) = worst(&through);
        let (ef, fname) = worst(&frozen);
        eprintln!("{steps} steps: through positions {name} {e:.2e}; frozen {fname} {ef:.2e}");
        // f32 rounding: the graph against the f64 twin of the same function (the frozen
        // graph's own check against its f32 twin allows the same).
        assert!(e <= 1e-4, "through positions, {name}: {e:.3e}");
        assert!(
            ef > 10.0 * 1e-4,
            "the frozen graph is as close ({fname}: {ef:.3e}): the test cannot fail"
        );
    }
}

/// A graph that trained through positions on a larger sample first gives the same bits as
/// a fresh one: nothing of an earlier sample's buffers leaks into the next.
#[test]
fn through_positions_is_independent_of_earlier_samples() {
    let gpu = gpu();
    let w = init_weights(&small_config(), 21);
    let (small, mut large) = (unroll_sample(3, 5, 3), unroll_sample(4, 6, 3));
    // Another boundary too (each scene has its own).
    let keep = |v: &[[f32; 3]]| -> Vec<[f32; 3]> { v.iter().step_by(2).copied().collect() };
    large.box_positions = keep(&large.box_positions);
    large.box_normals = keep(&large.box_normals);
    let run = |samples: &[&lf_train::Sample]| {
        let mut graph = TrainGraph::new(&gpu, &w);
        graph.set_through_positions(true, &w);
        // Batches of two: the first sample writes the gradient, the second adds to it.
        let mut last = Vec::new();
        for pair in samples.chunks(2) {
            for (i, s) in pair.iter().enumerate() {
                let b =
                    SceneBoundary::new(&gpu, &w.config, &s.box_positions, &s.box_normals).unwrap();
                graph.accumulate(&b, s, 0.5, i == 0).unwrap();
            }
            last = graph.read_grads();
        }
        last
    };
    assert_eq!(
        run(&[&large, &small, &small, &large]),
        run(&[&small, &large])
    );
    assert_eq!(
        run(&[&small, &large, &large, &small]),
        run(&[&large, &small])
    );
    // New weights reach the position stages as they reach a fresh graph.
    let w1 = init_weights(&small_config(), 22);
    let b = SceneBoundary::new(&gpu, &w.config, &small.box_positions, &small.box_normals).unwrap();
    let mut updated = TrainGraph::new(&gpu, &w);
    updated.set_through_positions(true, &w);
    updated.accumulate(&b, &small, 1.0, true).unwrap();
    updated.set_weights(&w1);
    updated.accumulate(&b, &small, 1.0, true).unwrap();
    let mut fresh = TrainGraph::new(&gpu, &w1);
    fresh.set_through_positions(true, &w1);
    fresh.accumulate(&b, &small, 1.0, true).unwrap();
    assert_eq!(updated.read_grads(), fresh.read_grads(), "set_weights");
}
