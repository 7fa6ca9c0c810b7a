//! The whole-sequence validation rollout: its distance to the ground truth and its
//! stability count, on a case with a known answer. A network whose weights are all zero
//! corrects nothing, so its rollout is the integrator's free fall (its CPU twins with a zero
//! correction); with that free fall as
//! the ground truth the distance is rounding, and the particles leave through the floor
//! of the container at frames the CPU integrator predicts, in the rollout and in the
//! one-step counts of the window metrics.

mod common;

use common::{gpu, open_box};
use lf_sim::NetworkConfig;
use lf_sim::integrate::{correct_cpu, integrate_cpu};
use lf_train::dataset::Scene;
use lf_train::init_weights;
use lf_train::metrics::{sequence_rollout, window_errors};

#[test]
fn free_fall_leaves_through_the_floor_when_the_integrator_says() {
    let gpu = gpu();
    let config = NetworkConfig {
        layer_channels: vec![4, 8, 8, 3],
        ..NetworkConfig::default()
    };
    let mut w = init_weights(&config, 1);
    w.tensors.values_mut().for_each(|t| t.fill(0.0));
    // Particles at rest at heights 0.013 + 0.021·k above the floor, well inside the walls.
    let x0: Vec<[f32; 3]> = (0..12)
        .map(|k| [0.1 + 0.03 * k as f32, 0.013 + 0.021 * k as f32, 0.3])
        .collect();
    let v0 = vec![[0.0; 3]; x0.len()];
    let frames = 9;
    let (mut positions, mut velocities) = (vec![x0.clone()], vec![v0.clone()]);
    for _ in 1..frames {
        let x = positions.last().unwrap();
        let (x_star, _) = integrate_cpu(x, velocities.last().unwrap(), config.dt, config.gravity);
        let (x, v) = correct_cpu(x, &x_star, &vec![0.0; 3 * x.len()], config.dt);
        positions.push(x);
        velocities.push(v);
    }
    // The expected counts, from the CPU frames (none within 1e-5 m of the floor, so the
    // GPU's rounding cannot move a particle across it).
    let below: Vec<usize> = positions
        .iter()
        .map(|x| {
            assert!(x.iter().all(|p| p[1].abs() > 1e-5));
            x.iter().filter(|p| p[1] < 0.0).count()
        })
        .collect();
    let first = below.iter().position(|&c| c > 0).expect("some leave");
    assert!(first > 1 && below[frames - 1] > below[first], "{below:?}");
    let (box_positions, box_normals) = open_box();
    let scene = Scene {
        path: "free-fall".into(),
        positions,
        velocities,
        box_positions,
        box_normals,
    };

    let s = sequence_rollout(&gpu, &w, &scene, frames).unwrap();
    assert_eq!(s.frames, frames - 1);
    assert!(s.mean_nearest < 1e-6, "{s:?}");
    assert_eq!(s.first_outside, Some(first), "{below:?}");
    assert_eq!(s.max_outside, below[frames - 1], "{below:?}");

    // One step from each ground-truth frame: the network (no correction) and gravity
    // alone both put exactly the next frame's leavers outside.
    let e = window_errors(&gpu, &w, &scene, 1).unwrap();
    assert_eq!(e.windows, frames - 2);
    let leavers: usize = below[1..frames - 1].iter().sum();
    assert!(leavers > 0);
    assert_eq!(
        (e.n1_outside, e.n1_outside_gravity),
        (leavers, leavers),
        "{below:?}"
    );
    // A correction lifting every particle 1 cm per step (the last dense layer's bias
    // alone) keeps some of them in: the network's count is its own, not gravity's.
    let lift = 0.01;
    w.tensors.get_mut("dense3.bias").unwrap()[1] = lift * 128.0;
    let kept_below: usize = (0..frames - 2)
        .map(|k| {
            let (x_star, _) = integrate_cpu(
                &scene.positions[k],
                &scene.velocities[k],
                config.dt,
                config.gravity,
            );
            let y: Vec<f32> = x_star.iter().map(|p| p[1] + lift).collect();
            assert!(y.iter().all(|y| y.abs() > 1e-5));
            y.iter().filter(|&&y| y < 0.0).count()
        })
        .sum();
    assert!(kept_below < leavers);
    let e = window_errors(&gpu, &w, &scene, 1).unwrap();
    assert_eq!(
        (e.n1_outside, e.n1_outside_gravity),
        (kept_below, leavers),
        "{below:?}"
    );
    w.tensors.get_mut("dense3.bias").unwrap()[1] = 0.0;

    // Stopped before the first particle leaves: stable.
    let s = sequence_rollout(&gpu, &w, &scene, first).unwrap();
    assert_eq!(s.frames, first - 1);
    assert_eq!((s.max_outside, s.first_outside), (0, None));
}
