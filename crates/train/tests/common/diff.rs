//! Shared by the differentiable-rollout tests (`diff_rollout.rs`, `diff_gns.rs`,
//! `diff_dmcf.rs`): one tensor's comparison and its report, the relative error, the f32
//! boundary and state, and an f32 rollout gradient of a `State` step against the f64
//! twin's.

use lf_train::diff::{Boundary, RolloutGrads, State};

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

pub fn f32_state(s: &State<f64>) -> State<f32> {
    let c = |v: &Vec<[f64; 3]>| v.iter().map(|p| p.map(|x| x as f32)).collect();
    State {
        x: c(&s.x),
        v: c(&s.v),
    }
}

/// Every tensor of an f32 rollout gradient of a `State` step (CConv's, DMCF's) against
/// the f64 twin's: x0, v0, the boundary points and normals, each weight tensor.
pub fn compare_f32(
    what: &str,
    g: &RolloutGrads<f32>,
    want: &RolloutGrads<f64>,
    names: &[(String, usize)],
) -> Vec<Check> {
    let p3 = |v: &Vec<[f32; 3]>| v.iter().flatten().map(|&x| x as f64).collect::<Vec<_>>();
    let q3 = |v: &Vec<[f64; 3]>| v.iter().flatten().copied().collect::<Vec<_>>();
    let mut out = Vec::new();
    let mut push = |name: String, a: Vec<f64>, b: Vec<f64>| {
        let scale = b.iter().map(|x| x.abs()).fold(0.0, f64::max);
        out.push(Check {
            name,
            err: rel_max(a.into_iter(), b.into_iter()),
            scale,
        });
    };
    push("x0".into(), p3(&g.initial.x), q3(&want.initial.x));
    push("v0".into(), p3(&g.initial.v), q3(&want.initial.v));
    push(
        "boundary points".into(),
        p3(&g.boundary_points),
        q3(&want.boundary_points),
    );
    push(
        "boundary normals".into(),
        p3(&g.boundary_normals),
        q3(&want.boundary_normals),
    );
    for (t, (name, _)) in names.iter().enumerate() {
        push(
            name.clone(),
            g.weights[t].iter().map(|&x| x as f64).collect(),
            want.weights[t].clone(),
        );
    }
    report(what, &out);
    out
}
