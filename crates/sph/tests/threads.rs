//! The CPU solver gives the same bits on any number of threads: every per-particle sum is
//! computed by one thread in row order, and reductions stay sequential.

use glam::{DVec3, Vec3};
use lf_scene::{BoxFaces, Mesh};
use lf_sph::{DfsphConfig, Solver, sample_boundary};

const R: f32 = 0.025;

/// 12×12×8 = 1,152 particles (more than a loop keeps on one thread) thrown sideways into
/// a box, with every non-pressure force on.
fn splash(threads: usize) -> Solver {
    let body = Mesh::cuboid(DVec3::ZERO, DVec3::new(0.6, 0.4, 0.6), BoxFaces::ALL);
    let fluid: Vec<Vec3> = lf_scene::sample_volume(&body, R as f64)
        .unwrap()
        .into_iter()
        .map(Vec3::from_array)
        .collect();
    assert_eq!(fluid.len(), 1152);
    let walls = Mesh::cuboid(DVec3::splat(-0.1), DVec3::new(0.9, 0.8, 0.7), BoxFaces::ALL);
    let cfg = DfsphConfig {
        viscosity: 0.01,
        surface_tension: 0.2,
        xsph_fluid: 0.05,
        ..DfsphConfig::default()
    };
    let n = fluid.len();
    let mut s = Solver::new(
        cfg,
        sample_boundary(&walls, R, 1),
        fluid,
        vec![Vec3::new(1.5, -0.5, 0.3); n],
    );
    s.set_threads(threads);
    s
}

#[test]
fn same_bits_on_one_two_and_three_threads() {
    let bits = |s: &Solver| {
        let mut b: Vec<u32> = Vec::new();
        for v in [s.positions(), s.velocities()] {
            b.extend(v.iter().flat_map(|p| p.to_array()).map(f32::to_bits));
        }
        b.extend(s.densities().iter().map(|d| d.to_bits()));
        b
    };
    let mut runs: Vec<Solver> = [1, 2, 3].into_iter().map(splash).collect();
    for _ in 0..15 {
        let stats: Vec<_> = runs.iter_mut().map(|s| s.step()).collect();
        assert!(stats.iter().all(|s| *s == stats[0]), "{stats:?}");
    }
    let want = bits(&runs[0]);
    assert_ne!(want, bits(&splash(1)), "the particles moved");
    for s in &runs[1..] {
        assert!(
            bits(s) == want,
            "a threaded run differs from the one-thread run"
        );
    }
}
