//! The fluid column at rest (`rest_column.rs`'s scene) on the GPU solver, for 2 s of
//! simulated time: 8×8×8 = 512 particles on SPlisHSPlasH's 2r lattice in an open box whose
//! wall particles come from `lf_scene::sample_surface`. The column starts at 0.8 ρ0,
//! compacts under gravity (its top drops ≈ 5 cm) and must come to rest at ρ0.

use glam::{DVec3, Vec3};
use lf_scene::{BoxFaces, Mesh};
use lf_sph::{DfsphConfig, GpuSolver, StepStats, sample_boundary};
use lf_test_support::shared_gpu as gpu;

const R: f32 = 0.025;
const RHO0: f32 = 1000.0;

fn column(cfg: DfsphConfig) -> GpuSolver<'static> {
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
    GpuSolver::new(gpu(), cfg, &walls, &fluid, &vec![Vec3::ZERO; n]).unwrap()
}

/// Mean density of the particles more than one support radius below the highest one (the
/// free-surface layer is under-dense by construction of SPH sums).
fn interior_density(x: &[Vec3], rho: &[f32], h: f32) -> (f32, usize) {
    let top = x.iter().map(|p| p.y).fold(f32::MIN, f32::max);
    let inner: Vec<f32> = x
        .iter()
        .zip(rho)
        .filter(|(p, _)| p.y < top - h)
        .map(|(_, &r)| r)
        .collect();
    (inner.iter().sum::<f32>() / inner.len() as f32, inner.len())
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
fn gpu_column_comes_to_rest_at_rest_density() {
    // XSPH damps the compaction's sloshing. The 2r cubic lattice is metastable: after the
    // first compaction it keeps rearranging, particles creeping along the walls (top still
    // sinking ≈ 7 mm/s at 2 s); with rest_column.rs's 0.1 the fastest of them still moves
    // at 0.024 m/s after 2 s, with 0.3 at 0.013 m/s. (A boundary XSPH term damps as well
    // but, acting like wall friction, holds the column up.)
    let cfg = DfsphConfig {
        xsph_fluid: 0.3,
        ..Default::default()
    };
    let mut s = column(cfg);
    let t0 = std::time::Instant::now();
    let (mut max_it_p, mut max_it_v, mut sum_it_p, mut sum_it_v) = (0, 0, 0, 0);
    let steps = 2000; // 2 s at the paper's dt = 1 ms
    for k in 0..steps {
        let st = s.step().unwrap();
        assert_converged(k, &st);
        let d = st.divergence.unwrap().iterations;
        max_it_p = max_it_p.max(st.pressure.iterations);
        max_it_v = max_it_v.max(d);
        sum_it_p += st.pressure.iterations;
        sum_it_v += d;
        if k % 500 == 499 {
            let rho = s.densities();
            let rho_max = rho.iter().cloned().fold(0.0, f32::max);
            assert!(rho_max < 1.005 * RHO0, "step {k}: ρmax {rho_max}");
        }
    }
    let elapsed = t0.elapsed();
    let x = s.positions();
    let v = s.velocities();
    let rho = s.densities();
    let (rho_in, n_in) = interior_density(&x, &rho, s.kernel().radius);
    let vmax = v.iter().map(|v| v.length()).fold(0.0, f32::max);
    eprintln!(
        "GPU column: {steps} steps ({:.3} s) in {elapsed:?} ({:.2} ms/step): interior ρ = \
         {rho_in:.2} over {n_in} particles, ρmax = {:.2}, vmax = {vmax:.5} m/s, pressure \
         iterations max {max_it_p} mean {:.2}, divergence max {max_it_v} mean {:.2}",
        s.time(),
        elapsed.as_secs_f64() * 1e3 / steps as f64,
        rho.iter().cloned().fold(0.0, f32::max),
        sum_it_p as f32 / steps as f32,
        sum_it_v as f32 / steps as f32,
    );
    // No fluid particle may pass the wall particles at −r and 0.4 + r.
    assert!(
        x.iter()
            .all(|p| p.x > -R && p.x < 0.4 + R && p.z > -R && p.z < 0.4 + R && p.y > -R),
        "a particle left the box"
    );
    assert!((s.time() - 2.0).abs() < 1e-3, "t = {}", s.time());
    assert!((rho_in / RHO0 - 1.0).abs() < 0.01, "interior ρ {rho_in}");
    assert!(vmax < 0.02, "max speed {vmax} m/s");
}

#[test]
fn gpu_column_paper_settings_stay_stable_and_converge() {
    // No damping at all (rest_column.rs's paper-settings case, on the GPU): every step
    // converges, nothing leaks and compression stays below 0.5 %.
    let mut s = column(DfsphConfig::default());
    for k in 0..300 {
        let st = s.step().unwrap();
        assert_converged(k, &st);
        if k >= 50 && k % 50 == 0 {
            let rho_max = s.densities().iter().cloned().fold(0.0, f32::max);
            assert!(rho_max < 1.005 * RHO0, "step {k}: ρmax {rho_max}");
        }
    }
    let x = s.positions();
    let (rho, _) = interior_density(&x, &s.densities(), s.kernel().radius);
    eprintln!("GPU column, paper settings, 0.3 s: interior ρ = {rho:.2}");
    assert!(
        x.iter()
            .all(|p| p.x > -R && p.x < 0.4 + R && p.z > -R && p.z < 0.4 + R && p.y > -R)
    );
    assert!(rho > 0.9 * RHO0 && rho < 1.005 * RHO0, "{rho}");
}
