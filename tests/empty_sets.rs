//! Zero particles is a valid state for the learned simulator: a step with no fluid (none
//! yet, or all removed) and a step with no boundary run without a panic, and fluid can
//! come and go between steps, as emitters and the removal of fallen particles make it.

mod common;

use lfluids::sim::{NetworkConfig, ParticleSet, Simulator};
use lfluids::train::init_weights;

fn tiny() -> NetworkConfig {
    NetworkConfig {
        layer_channels: vec![8, 16, 16, 3],
        ..NetworkConfig::default()
    }
}

fn walls() -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let mut p = Vec::new();
    for i in 0..30 {
        for k in 0..30 {
            p.push([i as f32 * 0.05 - 0.75, 0.0, k as f32 * 0.05 - 0.75]);
        }
    }
    let n = vec![[0.0, 1.0, 0.0]; p.len()];
    (p, n)
}

fn block(n: usize) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let x = (0..n)
        .map(|i| {
            [
                (i % 4) as f32 * 0.05,
                0.1 + (i / 4 % 4) as f32 * 0.05,
                (i / 16) as f32 * 0.05,
            ]
        })
        .collect();
    (x, vec![[0.0, 0.0, 0.0]; n])
}

#[test]
fn fluid_comes_and_goes_between_steps() {
    let gpu = common::gpu();
    let weights = init_weights(&tiny(), 1);
    let (b, bn) = walls();
    let mut sim = Simulator::new(
        &gpu,
        &weights,
        ParticleSet {
            boundary_positions: &b,
            boundary_normals: &bn,
            positions: &[],
            velocities: &[],
        },
    )
    .unwrap();
    sim.step().unwrap();
    assert!(sim.positions().is_empty() && sim.velocities().is_empty());
    assert!(sim.fluid_neighbor_counts().is_empty());
    let (x, v) = block(32);
    sim.set_fluid(&x, &v);
    sim.step().unwrap();
    let moved = sim.positions();
    assert_eq!(moved.len(), 32);
    assert!(moved.iter().flatten().all(|c| c.is_finite()));
    sim.set_fluid(&[], &[]);
    sim.step().unwrap();
    assert!(sim.positions().is_empty());
    assert_eq!(sim.steps(), 3);
}

#[test]
fn fluid_without_a_boundary_steps() {
    let gpu = common::gpu();
    let weights = init_weights(&tiny(), 2);
    let (x, v) = block(32);
    let mut sim = Simulator::new(
        &gpu,
        &weights,
        ParticleSet {
            boundary_positions: &[],
            boundary_normals: &[],
            positions: &x,
            velocities: &v,
        },
    )
    .unwrap();
    sim.step().unwrap();
    let after = sim.positions();
    assert_eq!(after.len(), 32);
    assert!(after.iter().flatten().all(|c| c.is_finite()));
}
