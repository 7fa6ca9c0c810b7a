//! `lf validate dam-break`: the surge front against Martin & Moyce (1952).

use std::time::Instant;

use glam::{DVec3, Vec3};
use lf_scene::{BoxFaces, Mesh};
use lf_sph::{DfsphConfig, sample_boundary};

use crate::CliResult;

use super::solvers::{Iterations, PAPER_VOLUME_FACTOR, dfsph, open_solver_gpu};
use super::{SolverKind, ViscosityArgs, ViscosityMethod};

const G: f64 = 9.81;

/// Martin & Moyce (1952), "Part IV. An experimental study of the collapse of liquid
/// columns on a rigid horizontal plane", Phil. Trans. R. Soc. Lond. A 244, 312–324,
/// doi:10.1098/rsta.1952.0006: surge front Z = x/a (from the back wall; Z = 1 at release)
/// against T = t·sqrt(2g/a) for the square column n² = 2 (height 2a), a = 2¼ in.
/// Pairs (T, Z) as tabulated from the paper's Tables 2 and 6 in the Ocellaris CFD code
/// (`TormodLandet/Ocellaris`, `scripts/plot_dam_break.py`); PySPH's digitisation of the
/// paper's Figure 3 (`pypr/pysph`, `pysph/examples/db_exp_data.py`, `mm_data_2`) agrees
/// with them to |ΔZ| ≲ 0.05.
pub const MARTIN_MOYCE: [(f64, f64); 15] = [
    (0.41, 1.11),
    (0.84, 1.22),
    (1.19, 1.44),
    (1.43, 1.67),
    (1.63, 1.89),
    (1.83, 2.11),
    (1.98, 2.33),
    (2.20, 2.56),
    (2.32, 2.78),
    (2.51, 3.00),
    (2.65, 3.22),
    (2.83, 3.44),
    (2.98, 3.67),
    (3.11, 3.89),
    (3.33, 4.11),
];

#[derive(clap::Args)]
pub struct DamBreakArgs {
    /// Column width a in m (height 2a, Martin & Moyce's n² = 2).
    #[arg(long, default_value_t = 0.2)]
    a: f64,
    /// Column (and tank) depth along z in m: a slab, thin against a.
    #[arg(long, default_value_t = 0.1)]
    depth: f64,
    /// Particle radius r in m (fluid spacing 2r, support 4r).
    #[arg(long, default_value_t = 0.01)]
    particle_radius: f64,
    /// Tank length in units of a (the front reaches Z ≈ 4.1 at the last data point).
    #[arg(long, default_value_t = 6.0)]
    length: f64,
    /// DFSPH time step in s (fixed, as the paper's data).
    #[arg(long, default_value_t = 0.001)]
    time_step: f32,
    #[arg(long, value_enum, default_value_t = SolverKind::Cpu)]
    solver: SolverKind,
    #[command(flatten)]
    viscosity: DamBreakViscosity,
    /// Exit with an error when the mean relative front error |ΔZ|/Z (front = farthest
    /// particle + r) exceeds this.
    #[arg(long)]
    max_mean_error: Option<f64>,
}

/// Water's viscosity is negligible here; the default runs without any.
#[derive(clap::Args)]
struct DamBreakViscosity {
    #[arg(long, value_enum, default_value_t = ViscosityMethod::None)]
    viscosity_method: ViscosityMethod,
    #[arg(long, default_value_t = 0.0)]
    viscosity: f32,
}

/// Linear interpolation of `(t, y)` samples (ascending t) at `t`.
fn interpolate(samples: &[(f64, f64)], t: f64) -> Option<f64> {
    let k = samples.partition_point(|s| s.0 < t);
    if k == 0 || k == samples.len() {
        return samples
            .get(k.min(samples.len().saturating_sub(1)))
            .filter(|s| (s.0 - t).abs() < 1e-12)
            .map(|s| s.1);
    }
    let (a, b) = (samples[k - 1], samples[k]);
    Some(a.1 + (b.1 - a.1) * (t - a.0) / (b.0 - a.0))
}

/// The `q` quantile (0..1) of `v` (nearest rank).
fn quantile(v: &mut [f32], q: f64) -> f32 {
    v.sort_by(f32::total_cmp);
    let k = ((v.len() as f64 - 1.0) * q).round() as usize;
    v[k.min(v.len() - 1)]
}

pub(super) fn dam_break(adapter: Option<&str>, a: DamBreakArgs) -> CliResult {
    let r = a.particle_radius;
    let d = 2.0 * r;
    for (flag, v) in [
        ("--a", a.a),
        ("--depth", a.depth),
        ("--particle-radius", r),
        ("--length", a.length),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(format!("{flag} must be a positive number, got {v}").into());
        }
    }
    let (nx, nz) = ((a.a / d).round() as usize, (a.depth / d).round() as usize);
    let ny = 2 * nx;
    if nx < 2 || nz < 1 {
        return Err(format!(
            "--a {} and --depth {} give fewer than 2×1 particles at spacing 2r = {d}",
            a.a, a.depth
        )
        .into());
    }
    // The column fills [0, a] × [0, 2a] × [0, depth] (particle centres at (k + ½)·2r);
    // the walls lie r outside it, as the fluid's lattice would continue.
    let a_eff = nx as f64 * d;
    let depth = nz as f64 * d;
    let mut x = Vec::with_capacity(nx * ny * nz);
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                x.push((DVec3::new(i as f64, j as f64, k as f64) * d + DVec3::splat(r)).as_vec3());
            }
        }
    }
    let length = a.length * a_eff;
    let tank = Mesh::cuboid(
        DVec3::splat(-r),
        DVec3::new(length, 2.5 * a_eff, depth + r),
        BoxFaces {
            bottom: true,
            top: false,
        },
    );
    let walls = sample_boundary(&tank, r as f32, 1);
    let mut cfg = DfsphConfig {
        particle_radius: r as f32,
        time_step: a.time_step,
        ..DfsphConfig::default()
    };
    ViscosityArgs {
        viscosity_method: a.viscosity.viscosity_method,
        viscosity: a.viscosity.viscosity,
    }
    .apply(&mut cfg);
    let t_scale = (2.0 * G / a_eff).sqrt();
    let t_end = MARTIN_MOYCE.last().unwrap().0 / t_scale;
    let gpu = open_solver_gpu(adapter, a.solver)?;
    println!(
        "dam break: column a = {a_eff:.3} m × 2a × {depth:.3} m ({nx}×{ny}×{nz} = {} particles, \
         r = {r}), tank {length:.3} m long, {} wall particles; dt = {}, {}; {:.3} s = T {:.2}",
        x.len(),
        walls.len(),
        a.time_step,
        match a.viscosity.viscosity_method {
            ViscosityMethod::None => "no viscosity".to_string(),
            _ => format!(
                "{:?} viscosity {}",
                a.viscosity.viscosity_method, a.viscosity.viscosity
            ),
        },
        t_end,
        MARTIN_MOYCE.last().unwrap().0
    );
    let n = x.len();
    let mut solver = dfsph(
        gpu.as_ref(),
        cfg,
        PAPER_VOLUME_FACTOR,
        walls,
        x,
        vec![Vec3::ZERO; n],
    )?;
    let front = |x: &[Vec3]| -> (f64, f64) {
        let mut xs: Vec<f32> = x.iter().map(|p| p.x).collect();
        let max = xs.iter().copied().fold(f32::MIN, f32::max);
        let p99 = quantile(&mut xs, 0.99);
        ((max as f64 + r) / a_eff, (p99 as f64 + r) / a_eff)
    };
    let (x0, _) = super::solvers::state_vectors(solver.as_ref());
    let f0 = front(&x0);
    let (mut zmax, mut z99) = (vec![(0.0, f0.0)], vec![(0.0, f0.1)]);
    let mut t = 0.0f64;
    let mut its = Iterations::default();
    let started = Instant::now();
    while t < t_end + a.time_step as f64 {
        let s = solver.step()?;
        its.add(&s);
        t += s.time_step as f64;
        let (x, _) = super::solvers::state_vectors(solver.as_ref());
        if x.iter().any(|p| !p.is_finite()) {
            return Err(format!("non-finite particle at t = {t:.4} s").into());
        }
        let f = front(&x);
        zmax.push((t * t_scale, f.0));
        z99.push((t * t_scale, f.1));
    }
    let wall = started.elapsed().as_secs_f64();
    println!("solver: {} in {wall:.1} s", its.summary());
    println!(
        "Martin & Moyce (1952), n² = 2: front Z = x/a vs T = t·sqrt(2g/a); \
         Z_max = (farthest particle + r)/a, Z_p99 = (99th percentile of x + r)/a"
    );
    println!("    T    Z_exp   Z_max  error    Z_p99  error");
    let (mut sum_max, mut sum_99, mut worst_max) = (0.0, 0.0, 0.0f64);
    for &(tt, z) in &MARTIN_MOYCE {
        let m = interpolate(&zmax, tt).ok_or("front series too short")?;
        let p = interpolate(&z99, tt).ok_or("front series too short")?;
        let (em, ep) = ((m - z) / z, (p - z) / z);
        sum_max += em.abs();
        sum_99 += ep.abs();
        worst_max = worst_max.max(em.abs());
        println!(
            "  {tt:4.2}  {z:5.2}   {m:5.2}  {:+5.1}%   {p:5.2}  {:+5.1}%",
            100.0 * em,
            100.0 * ep
        );
    }
    let k = MARTIN_MOYCE.len() as f64;
    let mean_max = sum_max / k;
    println!(
        "mean |ΔZ|/Z: Z_max {:.1}% (largest {:.1}%), Z_p99 {:.1}%",
        100.0 * mean_max,
        100.0 * worst_max,
        100.0 * sum_99 / k
    );
    match a.max_mean_error {
        Some(bound) if mean_max.is_nan() || mean_max > bound => Err(format!(
            "mean front error {:.1}% exceeds --max-mean-error {:.1}%",
            100.0 * mean_max,
            100.0 * bound
        )
        .into()),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_and_quantiles() {
        let s = [(0.0, 1.0), (1.0, 3.0), (2.0, 4.0)];
        assert_eq!(interpolate(&s, 0.5), Some(2.0));
        assert_eq!(interpolate(&s, 2.0), Some(4.0));
        assert_eq!(interpolate(&s, 0.0), Some(1.0));
        assert_eq!(interpolate(&s, 2.5), None);
        let mut v: Vec<f32> = (0..101).map(|i| i as f32).collect();
        assert_eq!(quantile(&mut v, 0.99), 99.0);
    }

    #[test]
    fn the_table_is_monotone() {
        assert!(
            MARTIN_MOYCE
                .windows(2)
                .all(|w| w[0].0 < w[1].0 && w[0].1 < w[1].1)
        );
    }
}
