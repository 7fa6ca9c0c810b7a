//! The training graph: the chain's GPU stages against their twins; the CPU twin's
//! gradient against finite differences of the function it differentiates (the two-step
//! loss with the neighbour geometry frozen, as the paper's op); the GPU graph against the
//! twin; batches; determinism.

mod common;

use common::{gpu, rel_l2, sample};
use lf_sim::{NetworkConfig, Weights};
use lf_train::chain::{Block, GradOps, axpy_cpu, relu_mask_cpu, unroll_cpu};
use lf_train::graph_cpu::{
    grads_from_traces_cpu, sample_grads_cpu, sample_traces_cpu, sample_traces_ordered_cpu,
    traces_loss_cpu,
};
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

    // The unroll's arithmetic (a division by dt: WGSL allows 2.5 ulp, so compare to that).
    let (g1, g2, df0) = (
        random(&mut rng, 3 * n),
        random(&mut rng, 3 * n),
        random(&mut rng, 4 * n),
    );
    let bufs = [
        gpu.upload("g1", &g1),
        gpu.upload("g2", &g2),
        gpu.upload("df0", &df0),
    ];
    let dh3 = gpu.zeros::<f32>("dh3", 3 * n);
    let mut enc = gpu.encoder();
    ops.unroll(&gpu, &mut enc, n, 0.02, &bufs[0], &bufs[1], &bufs[2], &dh3);
    gpu.submit(enc);
    let got = gpu.read(&dh3);
    let want = unroll_cpu(&g1, &g2, &df0, 0.02);
    for (g, w) in got.iter().zip(&want) {
        assert!(
            (g - w).abs() <= 4.0 * f32::EPSILON * w.abs().max(1.0),
            "unroll {g} vs {w}"
        );
    }
}

/// Each tensor's gradient from the CPU twin against a central difference of the frozen
/// two-step loss along a random direction in that tensor, Richardson-extrapolated.
#[test]
fn twin_gradient_matches_finite_differences() {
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
    let s = sample(5, 3);
    // With the loss's wall weight on (A = 2): the sample's particles near the floor and
    // walls weigh 3, the rest 1, so the weighted and the plain terms are both checked.
    let wall_weight = 2.0;
    let base = sample_grads_cpu(&w, &s, wall_weight);
    let frozen = sample_traces_cpu(&w, &s, None);
    assert_eq!(traces_loss_cpu(&s, &frozen, wall_weight), base.loss);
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
            traces_loss_cpu(&s, &sample_traces_cpu(&wp, &s, Some(&frozen)), wall_weight) as f64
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

#[test]
fn gpu_graph_matches_twin_and_is_deterministic() {
    let gpu = gpu();
    let w = Weights::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/fixtures/dlf/dlf_pretrained.safetensors"),
        &NetworkConfig::default(),
    )
    .expect("pretrained weights");
    let s = sample(7, 4);
    let boundary = SceneBoundary::new(&gpu, &w.config, &s.box_positions, &s.box_normals).unwrap();
    let mut graph = TrainGraph::new(&gpu, &w);
    let loss = graph.accumulate(&boundary, &s, 1.0, true).unwrap();
    // The twin sums each forward conv in the order the adapter's layer took, and its
    // activations match the GPU's to f32 rounding.
    let order = graph.conv_order();
    let mut traces = sample_traces_ordered_cpu(&w, &s, None, &order);
    for (k, t) in traces.iter_mut().enumerate() {
        for (i, (g, h)) in graph.activations(k).into_iter().zip(&mut t.h).enumerate() {
            let e = rel_l2(&g, h);
            eprintln!("step {} h{i}: rel L2 {e:.2e}", k + 1);
            assert!(e <= 1e-5, "step {} h{i}: {e:.3e}", k + 1);
            // The backward is compared at the GPU's activations: ReLU's derivative jumps
            // at 0, and an activation within rounding of 0 (the pretrained network on
            // this sample has a dozen below 1e-5) may take the other side in either
            // order, which moves a gradient by that unit's whole upstream (one such
            // flip in step 2's h0 moved conv0's kernel gradient by 4.5e-4).
            *h = g;
        }
    }
    let twin = grads_from_traces_cpu(&w, &s, &traces, 0.0);
    let grads = graph.read_grads();
    let (x1, x2) = graph.predictions();
    let flat = |v: &[[f32; 3]]| -> Vec<f32> { v.iter().flatten().copied().collect() };
    let lerr = ((loss.loss - twin.loss) / twin.loss).abs();
    eprintln!(
        "loss GPU {} twin {} (rel {lerr:.2e}); x1 rel {:.2e}, x2 rel {:.2e}",
        loss.loss,
        twin.loss,
        rel_l2(&flat(&x1), &flat(&twin.x1_pred)),
        rel_l2(&flat(&x2), &flat(&twin.x2_pred))
    );
    assert!(lerr <= 1e-5);
    let mut worst = 0.0f64;
    for ((name, _), (g, t)) in w
        .config
        .parameter_shapes()
        .iter()
        .zip(grads.iter().zip(&twin.grads))
    {
        let e = rel_l2(g, t);
        eprintln!("{name}: rel L2 {e:.2e}");
        worst = worst.max(e);
    }
    assert!(worst <= 1e-4, "worst {worst:.3e}");

    // The loss's wall weight reaches the GPU graph as the twin's (the activations do not
    // depend on it), and changes the loss (this sample has particles at the walls).
    let mut walled = TrainGraph::new(&gpu, &w);
    walled.wall_weight = 2.0;
    let wl = walled.accumulate(&boundary, &s, 1.0, true).unwrap();
    let wtwin = grads_from_traces_cpu(&w, &s, &traces, 2.0);
    let wlerr = ((wl.loss - wtwin.loss) / wtwin.loss).abs();
    eprintln!(
        "wall weight 2: loss GPU {} twin {} (rel {wlerr:.2e})",
        wl.loss, wtwin.loss
    );
    assert!(wlerr <= 1e-5);
    assert!(
        wl.loss > 1.05 * loss.loss,
        "{} against {}",
        wl.loss,
        loss.loss
    );
    for ((name, _), (g, t)) in w
        .config
        .parameter_shapes()
        .iter()
        .zip(walled.read_grads().iter().zip(&wtwin.grads))
    {
        let e = rel_l2(g, t);
        assert!(e <= 1e-4, "wall weight 2: {name}: {e:.3e}");
    }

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
