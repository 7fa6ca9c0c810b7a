//! Shared by the differentiable-rollout tests (`diff_rollout.rs`, `diff_gns.rs`): one
//! tensor's comparison and its report, the relative error, the f32 boundary.

use lf_train::diff::Boundary;

/// One tensor's comparison: max |analytic − numeric| / max |numeric| over its checked
/// entries.
pub struct Check {
    pub name: String,
    pub err: f64,
    pub scale: f64,
}

/// The comparison of `(analytic, numeric)` pairs.
pub fn check_of(name: String, pairs: &[(f64, f64)]) -> Check {
    let scale = pairs.iter().map(|p| p.1.abs()).fold(0.0, f64::max);
    let diff = pairs.iter().map(|p| (p.0 - p.1).abs()).fold(0.0, f64::max);
    Check {
        name,
        err: diff / scale.max(1e-300),
        scale,
    }
}

pub fn worst(checks: &[Check]) -> &Check {
    checks
        .iter()
        .max_by(|a, b| a.err.total_cmp(&b.err))
        .expect("checks")
}

pub fn report(what: &str, checks: &[Check]) {
    for c in checks {
        eprintln!(
            "{what}: {:<34} err {:.2e} (scale {:.2e})",
            c.name, c.err, c.scale
        );
    }
}

/// `max |a − b| / max |b|`.
pub fn rel_max(a: impl Iterator<Item = f64>, b: impl Iterator<Item = f64>) -> f64 {
    let (mut diff, mut scale) = (0.0f64, 0.0f64);
    for (a, b) in a.zip(b) {
        diff = diff.max((a - b).abs());
        scale = scale.max(b.abs());
    }
    diff / scale.max(1e-300)
}

pub fn f32_boundary(b: &Boundary<f64>) -> Boundary<f32> {
    let c = |v: &Vec<[f64; 3]>| v.iter().map(|p| p.map(|x| x as f32)).collect();
    Boundary {
        points: c(&b.points),
        normals: c(&b.normals),
    }
}
