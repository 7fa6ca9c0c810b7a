//! The paper's pretrained network against Open3D's own rollouts (fixtures/dlf).

mod common;

use lfluids::gpu::Gpu;
use lfluids::gpu::wgpu;
use lfluids::sim::reference::{RolloutFixture, max_position_error};
use lfluids::sim::{NetworkConfig, ParticleSet, SimError, Simulator, Weights, cpu::step_cpu};

fn weights() -> Weights {
    Weights::load(
        &common::fixture("dlf_pretrained.safetensors"),
        &NetworkConfig::default(),
    )
    .expect("pretrained weights")
}

/// The simulator on a fixture's initial state and boundary.
fn simulator<'g>(gpu: &'g Gpu, w: &Weights, fx: &RolloutFixture) -> Simulator<'g> {
    Simulator::new(
        gpu,
        w,
        ParticleSet {
            boundary_positions: &fx.box_positions,
            boundary_normals: &fx.box_normals,
            positions: &fx.fluid_positions0,
            velocities: &fx.fluid_velocities0,
        },
    )
    .expect("simulator")
}

/// Steps the GPU simulator through the fixture, checking every kept step up to `last`
/// against `tolerance(step)`; returns the per-step errors.
fn check_rollout(name: &str, last: i32, tolerance: impl Fn(i32) -> f32) -> Vec<(i32, f32)> {
    let fx = RolloutFixture::load(&common::fixture(name)).expect("fixture");
    let gpu = common::gpu();
    let w = weights();
    let mut sim = simulator(&gpu, &w, &fx);
    let mut errors = Vec::new();
    for step in 1..=last {
        sim.step().expect("step");
        if step == 1 {
            // The importance weight's n: fluid neighbours at x*, self excluded, exactly.
            let counts: Vec<f32> = sim
                .fluid_neighbor_counts()
                .iter()
                .map(|&c| c as f32)
                .collect();
            assert_eq!(
                counts, fx.n_fluid_neighbors_step1,
                "{name}: neighbour counts at step 1"
            );
        }
        let k = fx
            .trajectory_steps
            .iter()
            .position(|&s| s == step)
            .expect("kept step");
        let err = max_position_error(&sim.positions(), &fx.trajectory[k]);
        eprintln!("{name}: step {step}: max position error {err:.3e} m");
        assert!(
            err <= tolerance(step),
            "{name}: step {step}: max position error {err:e} m > {:e}",
            tolerance(step)
        );
        errors.push((step, err));
    }
    errors
}

#[test]
fn small_rollout_matches_open3d_for_20_steps() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_pretrained.safetensors");
    lf_test_support::require_shared!("fixtures/dlf/dlf_rollout_small.safetensors");
    // 1e-5 m at step 1, 1e-4 m at step 20 (Open3D itself differs by 3.4e-6 m at step 20
    // between one and two threads); in between the bound grows linearly.
    check_rollout("dlf_rollout_small.safetensors", 20, |s| {
        if s == 1 {
            1e-5
        } else {
            1e-5 + (s - 1) as f32 * (9e-5 / 19.0)
        }
    });
}

#[test]
fn full_rollout_matches_open3d_over_steps_1_to_5() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_pretrained.safetensors");
    lf_test_support::require_shared!("fixtures/dlf/dlf_rollout_full.safetensors");
    check_rollout("dlf_rollout_full.safetensors", 5, |_| 1e-4);
}

#[test]
fn gpu_step_matches_cpu_twin() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_pretrained.safetensors");
    lf_test_support::require_shared!("fixtures/dlf/dlf_rollout_small.safetensors");
    let fx =
        RolloutFixture::load(&common::fixture("dlf_rollout_small.safetensors")).expect("fixture");
    let gpu = common::gpu();
    let w = weights();
    let mut sim = simulator(&gpu, &w, &fx);
    sim.step().expect("step");
    let cpu = step_cpu(
        &w,
        &fx.box_positions,
        &fx.box_normals,
        &fx.fluid_positions0,
        &fx.fluid_velocities0,
    );
    assert_eq!(sim.fluid_neighbor_counts(), cpu.n_fluid_neighbors);
    let ex = max_position_error(&sim.positions(), &cpu.x);
    let ev = max_position_error(&sim.velocities(), &cpu.v);
    eprintln!("gpu vs cpu twin: position {ex:.3e} m, velocity {ev:.3e} m/s");
    // Both orders of summation round differently; one step moves ~2 cm, f32 ulp ~1e-7 m.
    assert!(ex <= 2e-6, "position {ex:e}");
    assert!(ev <= 1e-4, "velocity {ev:e}");
    // And the CPU twin itself against Open3D.
    let e1 = max_position_error(&cpu.x, &fx.trajectory[1]);
    assert!(e1 <= 1e-5, "cpu twin vs open3d: {e1:e}");
}

#[test]
fn same_inputs_same_bits() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_pretrained.safetensors");
    lf_test_support::require_shared!("fixtures/dlf/dlf_rollout_small.safetensors");
    let fx =
        RolloutFixture::load(&common::fixture("dlf_rollout_small.safetensors")).expect("fixture");
    let gpu = common::gpu();
    let w = weights();
    let run = || {
        let mut sim = simulator(&gpu, &w, &fx);
        for _ in 0..3 {
            sim.step().expect("step");
        }
        (sim.positions(), sim.velocities())
    };
    let (a, b) = (run(), run());
    assert!(
        a.0.iter()
            .flatten()
            .zip(b.0.iter().flatten())
            .all(|(x, y)| x.to_bits() == y.to_bits())
    );
    assert!(
        a.1.iter()
            .flatten()
            .zip(b.1.iter().flatten())
            .all(|(x, y)| x.to_bits() == y.to_bits())
    );
}

#[test]
fn buffers_past_the_binding_limit_are_a_clear_error() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_pretrained.safetensors");
    lf_test_support::require_shared!("fixtures/dlf/dlf_rollout_full.safetensors");
    // A device whose largest storage binding (4 MiB) holds the 8,000-particle example's
    // buffers but not its 6.3 MB of fluid neighbour geometry.
    let (device, queue, info) = pollster::block_on(async {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
        let adapter = instance
            .request_adapter(&Default::default())
            .await
            .expect("adapter");
        let limits = wgpu::Limits {
            max_storage_buffer_binding_size: 4 << 20,
            ..wgpu::Limits::default()
        };
        let desc = wgpu::DeviceDescriptor {
            required_limits: limits,
            ..Default::default()
        };
        let (device, queue) = adapter.request_device(&desc).await.expect("device");
        (device, queue, adapter.get_info())
    });
    let gpu = Gpu::from_device(device, queue, info);
    let fx =
        RolloutFixture::load(&common::fixture("dlf_rollout_full.safetensors")).expect("fixture");
    let mut sim = simulator(&gpu, &weights(), &fx);
    match sim.step() {
        Err(SimError::TooLarge { what, bytes, limit }) => {
            assert_eq!((what, limit), ("the fluid neighbour geometry", 4 << 20));
            assert!(bytes > limit);
        }
        other => panic!("expected TooLarge, got {other:?}"),
    }
}
