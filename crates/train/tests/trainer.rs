//! The training loop's guards: a non-finite loss stops the iteration before the update,
//! naming the iteration, scene and frame, and leaves the weights as they were; two
//! trainers with the same seed take the same steps bit for bit.

mod common;

use common::{gpu, sample};
use lf_sim::{NetworkConfig, ParticleSet, Simulator};
use lf_train::dataset::{Scene, rotate_y};
use lf_train::{TrainError, Trainer, init_weights};

fn scene(seed: u64) -> Scene {
    let s = sample(4, seed);
    let mut x2 = s.targets[1].clone();
    x2.iter_mut().for_each(|p| p[1] -= 0.01);
    Scene {
        path: format!("synthetic-{seed}").into(),
        positions: vec![s.x0.clone(), s.targets[0].clone(), s.targets[1].clone(), x2],
        velocities: vec![s.v0.clone(); 4],
        box_positions: s.box_positions,
        box_normals: s.box_normals,
    }
}

fn config() -> NetworkConfig {
    NetworkConfig {
        layer_channels: vec![4, 8, 8, 3],
        ..NetworkConfig::default()
    }
}

#[test]
fn same_seed_same_steps_and_non_finite_loss_stops() {
    let gpu = gpu();
    let scenes = [scene(1), scene(2)];
    let w = init_weights(&config(), 3);
    let mut a = Trainer::new(&gpu, w.clone(), 3, 9);
    let mut b = Trainer::new(&gpu, w.clone(), 3, 9);
    for _ in 0..3 {
        let (sa, sb) = (a.step(&scenes).unwrap(), b.step(&scenes).unwrap());
        assert_eq!(sa.loss.to_bits(), sb.loss.to_bits());
        assert!(sa.loss.is_finite() && sa.loss > 0.0);
    }
    assert_eq!(a.weights, b.weights);
    assert_ne!(a.weights, w, "three Adam steps changed nothing");

    let mut bad = scene(4);
    bad.positions[1][5][0] = f32::NAN;
    bad.positions[2][5][0] = f32::NAN;
    let before = a.weights.clone();
    let it = a.iteration;
    match a.step(std::slice::from_ref(&bad)) {
        Err(TrainError::NonFinite {
            iteration, scene, ..
        }) => {
            assert_eq!(iteration, it);
            assert_eq!(scene, "synthetic-4");
        }
        other => panic!("expected a non-finite loss, got {other:?}"),
    }
    assert_eq!(
        a.weights, before,
        "the failed iteration updated the weights"
    );
    assert_eq!(a.iteration, it);
}

/// `k` frames of a scene that moves: each frame's positions shifted and the boundary of
/// `sample`, so a rollout from frame k−1 differs from frame k.
fn moving_scene(frames: usize, seed: u64) -> Scene {
    let s = sample(4, seed);
    let positions: Vec<Vec<[f32; 3]>> = (0..frames)
        .map(|f| {
            s.x0.iter()
                .map(|p| [p[0] + 0.004 * f as f32, p[1] - 0.002 * (f * f) as f32, p[2]])
                .collect()
        })
        .collect();
    let velocities = (0..frames)
        .map(|f| vec![[0.2, -0.2 * f as f32, 0.0]; s.x0.len()])
        .collect();
    Scene {
        path: format!("moving-{seed}").into(),
        positions,
        velocities,
        box_positions: s.box_positions,
        box_normals: s.box_normals,
    }
}

#[test]
fn pushforward_inputs_are_the_networks_own_rollout() {
    let gpu = gpu();
    let scene = moving_scene(7, 5);
    let w = init_weights(&config(), 7);
    let mut t = Trainer::new(&gpu, w.clone(), 2, 11);
    let angle = 0.7;
    let clean = rotate_y(&scene.sample(4, 2), angle);
    assert_eq!(
        t.window_sample(&scene, 4, angle).unwrap(),
        clean,
        "pushforward 0 is the paper's sample"
    );

    // The network's own rollout of `steps` from frame `from`, rotated like the sample.
    let rollout = |from: usize, steps: usize| {
        let start = rotate_y(&scene.sample(from, 2), angle);
        let mut sim = Simulator::new(
            &gpu,
            &w,
            ParticleSet {
                boundary_positions: &clean.box_positions,
                boundary_normals: &clean.box_normals,
                positions: &start.x0,
                velocities: &start.v0,
            },
        )
        .unwrap();
        (0..steps).for_each(|_| sim.step().unwrap());
        (sim.positions(), sim.velocities())
    };

    t.pushforward = 2;
    let got = t.window_sample(&scene, 4, angle).unwrap();
    assert_eq!((got.x0.clone(), got.v0.clone()), rollout(2, 2));
    assert_ne!(
        got.x0, clean.x0,
        "the rollout reproduced the ground truth: a vacuous check"
    );
    assert_eq!(
        (&got.targets, &got.box_positions, &got.box_normals),
        (&clean.targets, &clean.box_positions, &clean.box_normals),
        "the targets and the boundary stay the ground truth's"
    );
    // Window 1 has one frame before it, window 0 none.
    let one = t.window_sample(&scene, 1, angle).unwrap();
    assert_eq!((one.x0, one.v0), rollout(0, 1));
    assert_eq!(
        t.window_sample(&scene, 0, angle).unwrap(),
        rotate_y(&scene.sample(0, 2), angle)
    );

    // Training with it is seeded like any other run, and the checkpoint keeps the steps.
    let scenes = [scene];
    let back = resumes_exactly(&gpu, &mut t, &scenes, "pushforward");
    assert_eq!(back.pushforward, 2);
}

/// One step, a checkpoint, a trainer loaded from it: both take the next step bit for bit
/// alike. Returns the loaded trainer.
fn resumes_exactly<'g>(
    gpu: &'g lf_gpu::Gpu,
    t: &mut Trainer,
    scenes: &[Scene],
    name: &str,
) -> Trainer<'g> {
    t.step(scenes).unwrap();
    let dir = std::env::temp_dir().join(format!("lf-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("checkpoint.safetensors");
    t.save(&path).unwrap();
    let mut back = Trainer::load(gpu, &path, Some(&config())).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    let (a, b) = (t.step(scenes).unwrap(), back.step(scenes).unwrap());
    assert_eq!(a.loss.to_bits(), b.loss.to_bits());
    assert_eq!(t.weights, back.weights);
    back
}

#[test]
fn unroll_windows_score_every_step_and_resume() {
    let gpu = gpu();
    let scene = moving_scene(7, 6);
    let w = init_weights(&config(), 8);
    let mut t = Trainer::new(&gpu, w, 2, 12);
    assert_eq!(t.unroll, 2, "the paper's unroll by default");
    t.unroll = 3;
    t.pushforward = 1;
    let got = t.window_sample(&scene, 3, 0.4).unwrap();
    let want: Vec<_> = (3..6)
        .map(|f| rotate_y(&scene.sample(f, 1), 0.4).targets.remove(0))
        .collect();
    assert_eq!(got.targets, want, "the ground truth of frames k+1 … k+3");
    assert_eq!(scene.unroll_windows(3), 4);

    let scenes = [scene];
    let back = resumes_exactly(&gpu, &mut t, &scenes, "unroll");
    assert_eq!(back.unroll, 3);
    assert!(
        !back.through_positions,
        "the paper's frozen geometry by default"
    );
    // Training through the geometry is kept in the checkpoint and resumes exactly, and it
    // changes the step (the positions' terms reach the weights).
    let twins = || {
        let mut t = Trainer::new(&gpu, init_weights(&config(), 8), 2, 12);
        t.unroll = 3;
        t
    };
    let (mut frozen, mut through) = (twins(), twins());
    through.through_positions = true;
    frozen.step(&scenes).unwrap();
    through.step(&scenes).unwrap();
    assert_ne!(
        through.weights, frozen.weights,
        "the option changes nothing"
    );
    let back = resumes_exactly(&gpu, &mut through, &scenes, "through-positions");
    assert!(back.through_positions);
    // An unroll outside 2..=8 is refused before any work.
    t.unroll = 9;
    let err = t.step(&scenes).unwrap_err().to_string();
    assert!(err.contains("unroll of 9 steps"), "{err}");
    // So is a step decay outside (0, 1].
    t.unroll = 3;
    t.step_decay = 0.0;
    let err = t.step(&scenes).unwrap_err().to_string();
    assert!(err.contains("step decay of 0"), "{err}");
}
