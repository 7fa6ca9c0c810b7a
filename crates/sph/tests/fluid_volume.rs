//! `Solver::with_fluid_volume`: every stage sees the volume given; the default is
//! `DfsphConfig::volume`.

use glam::Vec3;
use lf_sph::{DfsphConfig, Solver, box_lattice};

/// A 5×5×5 block at 2r spacing inside a 0.4 m box: the centre particle is 0.18 m from
/// every wall, beyond the support (0.1 m), so its density is the fluid's sum alone.
fn block(cfg: &DfsphConfig) -> Solver {
    let walls = box_lattice(Vec3::ZERO, Vec3::splat(0.4), 0.025, false);
    let x: Vec<Vec3> = (0..125)
        .map(|i| Vec3::new((i % 5) as f32, (i / 5 % 5) as f32, (i / 25) as f32) * 0.05 + 0.08)
        .collect();
    let n = x.len();
    Solver::new(cfg.clone(), walls, x, vec![Vec3::ZERO; n])
}

#[test]
fn the_fluid_volume_scales_the_fluid_density() {
    let cfg = DfsphConfig::default();
    let paper = block(&cfg);
    assert_eq!(paper.fluid_volume().to_bits(), cfg.volume().to_bits());
    let d = 2.0 * cfg.particle_radius;
    let mut a = paper;
    let mut b = block(&cfg).with_fluid_volume(d * d * d);
    a.step();
    b.step();
    // ρ = V·ρ0·Σ W (no boundary term at the centre): the densities differ by 1 / 0.8.
    let centre = 62;
    let ratio = b.densities()[centre] as f64 / a.densities()[centre] as f64;
    assert!((ratio - 1.25).abs() < 1e-6, "density ratio {ratio}");
}
