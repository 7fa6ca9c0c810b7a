//! A fluid column at rest in an open box: 8×8×8 = 512 particles on SPlisHSPlasH's 2r
//! lattice (`lf_scene::sample_volume` of a 0.4 m cube, outer layers r inside the cube) in a
//! box whose walls lie 2r from the outer layers (so r outside the cube) and whose wall
//! particles come from `lf_scene::sample_surface` ([`sample_boundary`]).
//!
//! The 2r lattice with V = 0.8·(2r)³ starts at 0.8 ρ0 (Σ (2r)³W = 1.000 on the lattice), so
//! the column first compacts under gravity (its top drops ≈ 5 cm) and then comes to rest.

use glam::{DVec3, Vec3};
use lf_scene::{BoxFaces, Mesh};
use lf_sph::{DfsphConfig, Solver, StepStats, sample_boundary};

const R: f32 = 0.025;
const RHO0: f32 = 1000.0;

fn column(cfg: DfsphConfig) -> Solver {
    let cube = Mesh::cuboid(DVec3::ZERO, DVec3::splat(0.4), BoxFaces::ALL);
    let fluid: Vec<Vec3> = lf_scene::sample_volume(&cube, R as f64)
        .unwrap()
        .into_iter()
        .map(Vec3::from_array)
        .collect();
    assert_eq!(fluid.len(), 512);
    let open_box = Mesh::cuboid(
        DVec3::splat(-R as f64),
        DVec3::new(0.4 + R as f64, 0.6, 0.4 + R as f64),
        BoxFaces {
            bottom: true,
            top: false,
        },
    );
    let walls = sample_boundary(&open_box, R, 1);
    let n = fluid.len();
    Solver::new(cfg, walls, fluid, vec![Vec3::ZERO; n])
}

fn max_speed(s: &Solver) -> f32 {
    s.velocities()
        .iter()
        .map(|v| v.length())
        .fold(0.0, f32::max)
}

fn max_density(s: &Solver) -> f32 {
    s.densities().iter().cloned().fold(0.0, f32::max)
}

/// Mean density of the particles more than one support radius below the highest one (the
/// free-surface layer is under-dense by construction of SPH sums).
fn interior_density(s: &Solver) -> (f32, usize) {
    let top = s.positions().iter().map(|p| p.y).fold(f32::MIN, f32::max);
    let h = s.kernel().radius;
    let rho: Vec<f32> = s
        .positions()
        .iter()
        .zip(s.densities())
        .filter(|(p, _)| p.y < top - h)
        .map(|(_, &r)| r)
        .collect();
    (rho.iter().sum::<f32>() / rho.len() as f32, rho.len())
}

fn all_inside(s: &Solver) -> bool {
    // The wall particles sit at −r and 0.4 + r; no fluid particle may pass them.
    s.positions()
        .iter()
        .all(|p| p.x > -R && p.x < 0.4 + R && p.z > -R && p.z < 0.4 + R && p.y > -R && p.y < 0.6)
}

fn assert_converged(k: usize, st: &StepStats) {
    assert!(st.converged(), "step {k} did not converge: {st:?}");
    assert!(
        st.pressure.iterations >= 2 && st.pressure.iterations < 100,
        "{st:?}"
    );
    let d = st.divergence.unwrap();
    assert!(d.iterations >= 1 && d.iterations < 100, "{st:?}");
}

#[test]
fn column_settles_at_rest_density() {
    // XSPH 0.1 damps the compaction's sloshing so the column is at rest within the test
    // budget (0.7 s simulated); without it the same state is reached after ≈ 1 s.
    let cfg = DfsphConfig {
        xsph_fluid: 0.1,
        ..Default::default()
    };
    let mut s = column(cfg);
    let t0 = std::time::Instant::now();
    let (mut max_it_p, mut max_it_v, mut sum_it_p) = (0, 0, 0);
    let steps = 700;
    for k in 0..steps {
        let st = s.step();
        assert_converged(k, &st);
        max_it_p = max_it_p.max(st.pressure.iterations);
        max_it_v = max_it_v.max(st.divergence.unwrap().iterations);
        sum_it_p += st.pressure.iterations;
        if k >= 50 {
            // Compression beyond ρ0 is what the pressure solve removes (η = 0.01 % of ρ0
            // on average): no particle may sit more than 0.5 % above ρ0.
            assert!(
                max_density(&s) < 1.005 * RHO0,
                "step {k}: ρmax {}",
                max_density(&s)
            );
        }
    }
    let elapsed = t0.elapsed();
    let (rho, n) = interior_density(&s);
    let vmax = max_speed(&s);
    eprintln!(
        "{steps} steps in {elapsed:?}: interior ρ = {rho:.2} over {n} particles, ρmax = {:.2}, \
         vmax = {vmax:.4} m/s, pressure iterations max {max_it_p} mean {:.2}, divergence max {max_it_v}",
        max_density(&s),
        sum_it_p as f32 / steps as f32
    );
    assert!(all_inside(&s), "a particle left the box");
    assert!((rho / RHO0 - 1.0).abs() < 0.01, "interior ρ {rho}");
    // The compaction drops the top ≈ 5 cm; its free-fall speed scale √(2·g·0.05) ≈ 1 m/s.
    // At rest the speeds are the solver's residual jitter; bound them at 10 % of that scale.
    assert!(vmax < 0.1, "max speed {vmax} m/s");
}

#[test]
fn paper_settings_stay_stable_and_converge() {
    // No viscosity at all (the paper's implicit viscosity is not part of this crate yet):
    // the column compacts more slowly but every step converges and nothing leaks.
    let mut s = column(DfsphConfig::default());
    for k in 0..300 {
        let st = s.step();
        assert_converged(k, &st);
        if k >= 50 {
            assert!(
                max_density(&s) < 1.005 * RHO0,
                "step {k}: ρmax {}",
                max_density(&s)
            );
        }
    }
    let (rho, _) = interior_density(&s);
    eprintln!(
        "paper settings, 0.3 s: interior ρ = {rho:.2}, vmax = {:.4}",
        max_speed(&s)
    );
    assert!(all_inside(&s));
    assert!(rho > 0.9 * RHO0 && rho < 1.005 * RHO0, "{rho}");
}

#[test]
fn two_runs_are_bitwise_equal() {
    let run = || {
        let mut s = column(DfsphConfig {
            xsph_fluid: 0.1,
            ..Default::default()
        });
        let stats: Vec<StepStats> = (0..60).map(|_| s.step()).collect();
        (s.fields().clone(), stats)
    };
    let (a, sa) = run();
    let (b, sb) = run();
    let bits = |v: &[Vec3]| {
        v.iter()
            .flat_map(|p| p.to_array().map(f32::to_bits))
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&a.positions), bits(&b.positions));
    assert_eq!(bits(&a.velocities), bits(&b.velocities));
    assert_eq!(
        a.p_rho2.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
        b.p_rho2.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
    );
    assert_eq!(sa, sb);
}
