//! Zero particles is a valid state: both DFSPH solvers step a scene with no fluid (and
//! fluid with no boundary) without a panic, and report it as it is.

use glam::Vec3;
use lf_sph::{DfsphConfig, GpuSolver, Solver};

const R: f32 = 0.025;

fn floor() -> Vec<Vec3> {
    let mut b = Vec::new();
    for i in 0..20 {
        for k in 0..20 {
            b.push(Vec3::new(i as f32 * 2.0 * R, 0.0, k as f32 * 2.0 * R));
        }
    }
    b
}

fn block() -> (Vec<Vec3>, Vec<Vec3>) {
    let x: Vec<Vec3> = (0..27)
        .map(|i| Vec3::new((i % 3) as f32, (i / 3 % 3) as f32 + 2.0, (i / 9) as f32) * 2.0 * R)
        .collect();
    let v = vec![Vec3::ZERO; x.len()];
    (x, v)
}

#[test]
fn the_cpu_solver_steps_an_empty_fluid_and_a_fluid_without_walls() {
    let cfg = DfsphConfig::default();
    let mut empty = Solver::new(cfg.clone(), floor(), Vec::new(), Vec::new());
    for _ in 0..3 {
        empty.step();
    }
    assert!(empty.positions().is_empty());
    let (x, v) = block();
    let mut no_walls = Solver::new(cfg, Vec::new(), x.clone(), v);
    for _ in 0..3 {
        no_walls.step();
    }
    // Falling freely: every particle moved down, none lost, all finite.
    let after = no_walls.positions();
    assert_eq!(after.len(), x.len());
    assert!(
        after
            .iter()
            .zip(&x)
            .all(|(a, b)| a.is_finite() && a.y < b.y)
    );
}

#[test]
fn the_gpu_solver_steps_an_empty_fluid_and_a_fluid_without_walls() {
    let gpu = lf_test_support::gpu();
    let cfg = DfsphConfig::default();
    let mut empty = GpuSolver::new(&gpu, cfg.clone(), &floor(), &[], &[]).unwrap();
    for _ in 0..3 {
        empty.step().unwrap();
    }
    assert!(empty.positions().is_empty());
    let (x, v) = block();
    let mut no_walls = GpuSolver::new(&gpu, cfg, &[], &x, &v).unwrap();
    for _ in 0..3 {
        no_walls.step().unwrap();
    }
    let after = no_walls.positions();
    assert_eq!(after.len(), x.len());
    assert!(
        after
            .iter()
            .zip(&x)
            .all(|(a, b)| a.is_finite() && a.y < b.y)
    );
}
