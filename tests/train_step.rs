//! The training graph on the GPU against the paper's own training step
//! (`dlf_train_step.safetensors`: PyTorch + Open3D, pretrained weights, SPlisHSPlasH
//! ground truth, 8,000 particles): the loss, both steps' predictions and every
//! parameter's gradient.

mod common;

use lfluids::sim::reference::rows;
use lfluids::sim::{NetworkConfig, Weights};
use lfluids::train::{Sample, SceneBoundary, TrainGraph};

/// `‖a − b‖/‖b‖`; a zero reference must be matched exactly (conv0_obstacle's kernel: at
/// frames 10–12 no fluid particle is within reach of the walls, so Open3D's is all zeros).
fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    let d: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
        .sum();
    let n: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    if n == 0.0 {
        return if d == 0.0 { 0.0 } else { f64::INFINITY };
    }
    (d / n).sqrt()
}

#[test]
fn gradients_match_open3d_training_step() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_pretrained.safetensors");
    lf_test_support::require_shared!("fixtures/dlf/dlf_train_step.safetensors");
    let gpu = common::gpu();
    let cfg = NetworkConfig::default();
    let w = Weights::load(&common::fixture("dlf_pretrained.safetensors"), &cfg).unwrap();
    let path = common::fixture("dlf_train_step.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let get = |name: &str| rows::<f32, 3>(&st, &path, name).unwrap();
    let s = Sample {
        x0: get("x0"),
        v0: get("v0"),
        targets: vec![get("x1_gt"), get("x2_gt")],
        box_positions: get("box_positions"),
        box_normals: get("box_normals"),
    };
    let want_loss = rows::<f32, 1>(&st, &path, "loss").unwrap()[0][0];
    let boundary = SceneBoundary::new(&gpu, &cfg, &s.box_positions, &s.box_normals).unwrap();
    let mut graph = TrainGraph::new(&gpu, &w);
    let t = std::time::Instant::now();
    let loss = graph.accumulate(&boundary, &s, 1.0, true).unwrap();
    eprintln!(
        "one sample forward + backward: {:.2} s",
        t.elapsed().as_secs_f64()
    );
    let preds = graph.predictions();
    let (x1, x2) = (&preds[0], &preds[1]);
    let flat = |v: &[[f32; 3]]| -> Vec<f32> { v.iter().flatten().copied().collect() };
    let lerr = ((loss.loss - want_loss) / want_loss).abs() as f64;
    let e1 = rel_l2(&flat(x1), &flat(&get("x1_pred")));
    let e2 = rel_l2(&flat(x2), &flat(&get("x2_pred")));
    eprintln!(
        "loss {} vs {want_loss} (rel {lerr:.2e}); x1 rel {e1:.2e}, x2 rel {e2:.2e}",
        loss.loss
    );
    assert!(lerr <= 1e-5, "loss rel err {lerr:.3e}");
    let mut worst = (0.0f64, String::new());
    for ((name, _), g) in cfg.parameter_shapes().iter().zip(graph.read_grads()) {
        let want: Vec<f32> =
            bytemuck::pod_collect_to_vec(st.tensor(&format!("grad.{name}")).unwrap().data());
        let e = rel_l2(&g, &want);
        eprintln!("grad.{name}: rel L2 {e:.2e}");
        // A NaN becomes the worst, so the assertion below fails on it.
        if e.is_nan() || e > worst.0 {
            worst = (e, name.clone());
        }
    }
    assert!(
        worst.0 <= 1e-3,
        "worst gradient {}: rel L2 {:.3e}",
        worst.1,
        worst.0
    );
}
