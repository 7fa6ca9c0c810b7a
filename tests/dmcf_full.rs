//! DMCF's published network on the 8,000-particle example (fixtures/dmcf,
//! `dmcf_rollout_full`): the GPU step against the reference port's first five steps.

use lfluids::sim::ParticleSet;
use lfluids::sim::dmcf::Dmcf;
use lfluids::sim::learned::Network;
use lfluids::sim::reference::{RolloutFixture, max_position_error};

#[test]
#[ignore = "about a minute on lavapipe: cargo test --test dmcf_full -- --ignored"]
fn gpu_follows_the_full_rollout_for_five_steps() {
    let dir = lf_test_support::require_shared!("fixtures/dmcf");
    let fx = RolloutFixture::load(&dir.join("dmcf_rollout_full.safetensors")).expect("fixture");
    let path = dir.join("dmcf_liquid3d.safetensors");
    let w = Dmcf::from_bytes(&std::fs::read(&path).unwrap(), &path).expect("weights");
    let gpu = lf_test_support::shared_gpu();
    let mut sim = w
        .simulator(
            gpu,
            ParticleSet {
                boundary_positions: &fx.box_positions,
                boundary_normals: &fx.box_normals,
                positions: &fx.fluid_positions0,
                velocities: &fx.fluid_velocities0,
            },
        )
        .expect("simulator");
    for step in 1..=5i32 {
        let t = std::time::Instant::now();
        sim.step().expect("step");
        let k = fx
            .trajectory_steps
            .iter()
            .position(|&s| s == step)
            .expect("kept");
        let e = max_position_error(&sim.positions(), &fx.trajectory[k]);
        println!(
            "step {step}: {e:.2e} m ({:.1} s)",
            t.elapsed().as_secs_f64()
        );
        assert!(e <= 1e-4, "step {step}: {e} m");
    }
}
