//! `lf design`'s tests: tiny cases (tens of particles, a few steps), run with
//! `cargo test -p lf-cli --bin lf design`.

use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use super::optimize::{Objective, adam};
use super::problem::Problem;
use super::task::{Kind, Task};
use crate::CliResult;
use lf_train::diff::{Boundary, CConvStepCpu, State, rollout_forward, rollout_gradient};

fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/models/cconv_small.safetensors")
}

fn identify_json() -> Value {
    json!({
        "task": "identify",
        "model": model(),
        "steps": 4,
        "container": {"min": [-0.2, 0.0, -0.2], "max": [0.2, 0.4, 0.2]},
        "fluid": {"min": [-0.05, 0.1, -0.05], "count": [3, 3, 3]},
        "learning_rate": 0.05,
        "identify": {
            "velocity": [0.0, 0.0, 0.0], "offset": [0.0, 0.0, 0.0],
            "true_velocity": [0.4, -0.3, 0.2], "true_offset": [0.02, 0.0, -0.01],
            "observed_by": "learned", "observed_steps": [2, 4]
        }
    })
}

fn direct_json() -> Value {
    json!({
        "task": "direct",
        "model": model(),
        "steps": 3,
        "container": {"min": [-0.2, 0.0, -0.2], "max": [0.2, 0.5, 0.2]},
        "fluid": {"min": [-0.05, 0.3, -0.05], "count": [2, 2, 2]},
        "direct": {
            "obstacle": {"center": [0.0, 0.0], "side": 0.3,
                         "heights": [[0.2, 0.2, 0.2], [0.2, 0.22, 0.2], [0.2, 0.2, 0.2]]},
            "target": [0.1, 0.1]
        }
    })
}

/// A 2×2×2 block just above the rim of a 3-joint cup, straddling its wall (x 0.06 and
/// 0.11 m against a radius of 0.08 m), so the cup acts on the fluid within a few steps.
fn contain_json() -> Value {
    json!({
        "task": "contain",
        "model": model(),
        "steps": 3,
        "container": {"min": [-0.2, 0.0, -0.2], "max": [0.2, 0.5, 0.2]},
        "fluid": {"min": [0.06, 0.26, -0.025], "count": [2, 2, 2]},
        "learning_rate": 0.01,
        "contain": {
            "cup": {"center": [0.0, 0.0], "heights": [0.0, 0.1, 0.2],
                    "radii": [0.08, 0.08, 0.08]},
            "target": {"radius": 0.1, "height": 0.2}
        }
    })
}

fn parse(v: &Value) -> CliResult<Task> {
    Task::parse(&v.to_string(), Path::new("task.json"), 0.025)
}

fn err(v: &Value) -> String {
    parse(v).expect_err("must be refused").to_string()
}

/// The observed states (steps 2 and 4) come from the learned simulator itself from a
/// known (v0, offset), so the loss's minimum, 0, is at the truth: Adam from a guess 0.5 m/s and
/// 2 cm away recovers v0 to 0.01 m/s and the offset to 1 mm (3×3×3 particles, 4 steps;
/// measured 2026-12-24: 0.0025 m/s and 0.09 mm).
#[test]
fn identify_recovers_a_known_velocity() {
    let task = parse(&identify_json()).unwrap();
    let mut p = Problem::new(task).unwrap();
    let init = p.task.init.clone();
    let truth = [0.4f32, -0.3, 0.2, 0.02, 0.0, -0.01];
    assert!(
        p.loss_at(&truth).unwrap() < 1e-5,
        "the truth is the optimum"
    );
    let l0 = p.loss_at(&init).unwrap();
    let out = adam(&mut p, &init, 80, 0.05);
    assert!(out.error.is_none(), "{:?}", out.error);
    let b = &out.best_params;
    let dv = (0..3).map(|c| (b[c] - truth[c]).abs()).fold(0.0, f32::max);
    let dx = (3..6).map(|c| (b[c] - truth[c]).abs()).fold(0.0, f32::max);
    eprintln!(
        "identify: recovered {b:?}, truth {truth:?}: |dv| {dv}, |dx| {dx}, loss {l0} → {}",
        out.best_loss
    );
    assert!(
        dv < 0.01 && dx < 0.001,
        "recovered {b:?} for truth {truth:?} (|dv| {dv}, |dx| {dx}); loss {l0} → {}",
        out.best_loss
    );
}

/// DMCF's published network as the simulator (`--model`, `../shared/fixtures/dmcf`): the
/// task picks `DmcfStepCpu` by the file's architecture, and one Adam iteration lowers the
/// *identify* loss by more than a tenth (3×3×3 particles, 2 steps, 745 boundary points;
/// 8.8 s an iteration in release, 2026-12-24).
#[test]
fn dmcf_is_a_design_simulator() {
    let Some(dmcf) = lf_test_support::shared("fixtures/dmcf/dmcf_liquid3d.safetensors") else {
        return;
    };
    let mut v = identify_json();
    v["model"] = json!(dmcf);
    v["steps"] = json!(2);
    v["identify"]["observed_steps"] = json!([2]);
    let mut p = Problem::new(parse(&v).unwrap()).unwrap();
    assert!(p.simulator().contains("DMCF"), "{}", p.simulator());
    let init = p.task.init.clone();
    let l0 = p.loss_at(&init).unwrap();
    let out = adam(&mut p, &init, 1, 0.05);
    assert!(out.error.is_none(), "{:?}", out.error);
    eprintln!("DMCF identify: loss {l0} → {}", out.best_loss);
    assert!(out.best_loss < 0.9 * l0, "loss {l0} → {}", out.best_loss);
}

/// A model of another architecture (a GNS) is refused by name, not as a malformed CConv.
#[test]
fn other_architectures_are_refused() {
    let dir = std::env::temp_dir().join(format!("lf-design-gns-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let stats = [[0.0; 3], [1e-3; 3], [0.0; 3], [1e-3; 3]];
    let bounds = [[-0.2, 0.2], [0.0, 0.4], [-0.2, 0.2]];
    let config = lf_sim::gns::GnsConfig::lagrangebench(0.05, bounds, stats);
    let gns = lf_sim::gns::Gns::seeded(config, 1);
    let file = dir.join("gns.safetensors");
    std::fs::write(&file, gns.to_bytes()).unwrap();
    let mut v = identify_json();
    v["model"] = json!(file);
    let e = Problem::new(parse(&v).unwrap())
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("field `model`") && e.contains("`gns` network"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The gradient of the whole *direct* chain (the rollout's gradient w.r.t. the boundary,
/// pulled back to the heights) on a tiny case (8 particles, 3 steps): in f64
/// (`CConvStepCpu<f64>`, the heightfield sampled in f64) against central differences of
/// the f64 loss (h = 1e−6 m; bound 1e−6 of the largest component), and the command's f32
/// path (`Problem::loss_and_grad`) against the f64 gradient (bound 1e−4). Measured
/// 2026-12-24: 4.1e−8 and 1.1e−6.
#[test]
fn direct_gradient_matches_central_differences() {
    let mut p = Problem::new(parse(&direct_json()).unwrap()).unwrap();
    let Kind::Direct { spec, field } = p.task.kind.clone() else {
        unreachable!()
    };
    // A design the fluid reaches within the steps: the obstacle right under the block.
    let mut h = vec![0.25f32; 9];
    h[4] = 0.242;
    let base = p.scene(&h);
    let Some(super::problem::Obstacle::Heightfield(obstacle)) = base.obstacle.as_ref() else {
        unreachable!()
    };
    let nc = base.boundary.points.len() - obstacle.points.len();
    let k = p.task.common.steps;
    let w = lf_sim::Weights::load_described(&model()).unwrap();
    let mut step = CConvStepCpu::<f64>::new(&w).unwrap();
    let up = |v: &[[f32; 3]]| v.iter().map(|a| a.map(|c| c as f64)).collect::<Vec<_>>();
    let spacing = p.spacing;
    let make = |hh: &[f64]| {
        let (op, on, _, _) = field.sample64(hh, spacing);
        let mut points = up(&base.boundary.points[..nc]);
        let mut normals = up(&base.boundary.normals[..nc]);
        points.extend(op);
        normals.extend(on);
        Boundary { points, normals }
    };
    let init = State::<f64>::of(&base.init.x, &base.init.v);
    let target = spec.target;
    let loss64 = |x: &[[f64; 3]]| {
        let n = x.len() as f64;
        let cx = x.iter().map(|q| q[0]).sum::<f64>() / n - target[0] as f64;
        let cz = x.iter().map(|q| q[2]).sum::<f64>() / n - target[1] as f64;
        let len = (cx * cx + cz * cz + 1e-12).sqrt();
        (len, vec![[cx / len / n, 0.0, cz / len / n]; x.len()])
    };
    let h64: Vec<f64> = h.iter().map(|&v| v as f64).collect();
    let g = final_state_gradient(&mut step, &make(&h64), &init, k, &loss64);
    let down = |v: &[[f64; 3]]| v.iter().map(|a| a.map(|c| c as f32)).collect::<Vec<_>>();
    let grad = obstacle.pullback(
        field.g,
        &down(&g.boundary_points[nc..]),
        &down(&g.boundary_normals[nc..]),
    );
    let gmax = grad.iter().fold(0f32, |a, v| a.max(v.abs())) as f64;
    assert!(gmax > 1e-3, "the obstacle must act on the fluid: {grad:?}");
    let (_, g32) = p.loss_and_grad(&h).unwrap();
    check_pullback("direct", &h64, &grad, &g32, |hh| {
        let states = rollout_forward(&mut step, &make(hh), &init, k).unwrap();
        loss64(&states.last().unwrap().x).0
    });
}

/// The gradient of `loss(x_K)` (the final state's positions) through `k` steps.
fn final_state_gradient(
    step: &mut CConvStepCpu<f64>,
    boundary: &Boundary<f64>,
    init: &State<f64>,
    k: usize,
    loss: &dyn Fn(&[[f64; 3]]) -> (f64, Vec<[f64; 3]>),
) -> lf_train::diff::RolloutGrads<f64> {
    rollout_gradient(step, boundary, init, k, |kk, s: &State<f64>| {
        (kk == k).then(|| {
            let (l, gx) = loss(&s.x);
            (
                l,
                State {
                    x: gx,
                    v: vec![[0.0; 3]; s.n()],
                },
            )
        })
    })
    .unwrap()
    .1
}

/// A task's f64 gradient `grad` (the pullback of the rollout's) against central
/// differences (h = 1e-6) of its f64 loss at `params`, to 1e−6 of max |grad|, and the
/// command's f32 path `g32` against it, to 1e−4.
fn check_pullback(
    what: &str,
    params: &[f64],
    grad: &[f32],
    g32: &[f32],
    mut loss: impl FnMut(&[f64]) -> f64,
) {
    let gmax = grad.iter().fold(0f32, |a, v| a.max(v.abs())) as f64;
    let eps = 1e-6;
    let mut worst = 0f64;
    for i in 0..params.len() {
        let mut l = [0.0; 2];
        for (s, sign) in [1.0, -1.0].into_iter().enumerate() {
            let mut q = params.to_vec();
            q[i] += sign * eps;
            l[s] = loss(&q);
        }
        let fd = (l[0] - l[1]) / (2.0 * eps);
        worst = worst.max((fd - grad[i] as f64).abs());
    }
    let off32 = g32
        .iter()
        .zip(grad)
        .fold(0f32, |a, (x, y)| a.max((x - y).abs())) as f64;
    eprintln!(
        "{what}: grad {grad:?}; f64 |fd − grad| {worst:.3e}, f32 path − f64 {off32:.3e}, of max |grad| {gmax:.3e}"
    );
    assert!(
        worst / gmax < 1e-6,
        "f64 gradient vs central differences: {worst} of {gmax}"
    );
    assert!(off32 / gmax < 1e-4, "f32 path vs f64: {off32} of {gmax}");
}

#[test]
fn unknown_task_is_refused() {
    let mut v = identify_json();
    v["task"] = json!("levitate");
    let e = err(&v);
    assert!(
        e.contains("task.json") && e.contains("`task`") && e.contains("levitate"),
        "{e}"
    );
    assert!(e.contains("identify, direct, contain"), "{e}");
    // A known task without its section.
    v["task"] = json!("contain");
    let e = err(&v);
    assert!(e.contains("`contain`") && e.contains("missing"), "{e}");
}

#[test]
fn malformed_obstacle_is_refused() {
    let mut v = direct_json();
    v["direct"]["obstacle"]["heights"][1] = json!([0.2, 0.2]);
    let e = err(&v);
    assert!(
        e.contains("task.json") && e.contains("direct.obstacle.heights[1]"),
        "{e}"
    );
    let mut v = direct_json();
    v["direct"]["obstacle"]["side"] = json!(-1.0);
    assert!(err(&v).contains("direct.obstacle.side"), "{}", err(&v));
    let mut v = direct_json();
    v["direct"]["obstacle"]["radius"] = json!(1.0);
    let e = err(&v);
    assert!(e.contains("task.json") && e.contains("radius"), "{e}");
}

#[test]
fn obstacle_through_container_or_fluid_is_refused() {
    let mut v = direct_json();
    v["direct"]["obstacle"]["heights"][0][2] = json!(-0.1);
    let e = err(&v);
    assert!(
        e.contains("direct.obstacle.heights[0][2]") && e.contains("floor"),
        "{e}"
    );
    let mut v = direct_json();
    v["direct"]["obstacle"]["heights"][1][1] = json!(0.32);
    let e = err(&v);
    assert!(
        e.contains("direct.obstacle.heights[1][1]") && e.contains("through the fluid"),
        "{e}"
    );
    let mut v = direct_json();
    v["direct"]["obstacle"]["center"] = json!([0.1, 0.0]);
    assert!(err(&v).contains("container's walls"), "{}", err(&v));
    let mut v = identify_json();
    v["identify"]["offset"] = json!([0.0, -0.2, 0.0]);
    let e = err(&v);
    assert!(
        e.contains("identify.offset") && e.contains("through the container"),
        "{e}"
    );
}

/// An objective whose gradient turns NaN at iteration 3: Adam stops there, names it, and
/// keeps the best design so far.
#[test]
fn non_finite_gradient_stops_and_keeps_the_best() {
    struct Bowl(usize);
    impl Objective for Bowl {
        fn value(&mut self, p: &[f32]) -> CliResult<f32> {
            Ok(p[0] * p[0])
        }
        fn value_grad(&mut self, p: &[f32]) -> CliResult<(f32, Vec<f32>)> {
            self.0 += 1;
            let g = if self.0 == 4 { f32::NAN } else { 2.0 * p[0] };
            Ok((p[0] * p[0], vec![g]))
        }
        fn project(&self, _: &mut [f32]) {}
        fn scale(&self) -> Vec<f32> {
            vec![1.0]
        }
        fn cem_sigma(&self) -> f32 {
            0.1
        }
        fn cem_population(&self) -> (usize, usize) {
            (4, 1)
        }
    }
    let out = adam(&mut Bowl(0), &[1.0], 10, 0.1);
    let e = out.error.expect("stopped");
    assert!(
        e.contains("iteration 3") && e.contains("non-finite gradient"),
        "{e}"
    );
    assert_eq!(out.records.len(), 3);
    assert_eq!(out.best_iteration, 2);
    assert!(out.best_loss < 1.0);
}

/// A failed run writes nothing: the error comes before any output is opened.
#[test]
fn bad_file_writes_nothing() {
    let dir = std::env::temp_dir().join(format!("lf-design-bad-{}", std::process::id()));
    let file = dir.join("bad.json");
    std::fs::create_dir_all(&dir).unwrap();
    let mut v = direct_json();
    v["task"] = json!("levitate");
    std::fs::write(&file, v.to_string()).unwrap();
    let out = dir.join("out");
    let r = super::run(super::Args {
        task: file.clone(),
        out: Some(out.clone()),
        iterations: Some(1),
        cem: false,
        gpu: false,
        model: None,
    });
    let e = r.expect_err("refused").to_string();
    assert!(e.contains("bad.json") && e.contains("`task`"), "{e}");
    assert!(!out.exists(), "nothing written");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The whole command on the tiny *direct* case with `--cem`: every output file, one
/// JSON line per evaluated design, the DFSPH losses of both designs.
#[test]
fn direct_run_writes_every_output() {
    let dir = std::env::temp_dir().join(format!("lf-design-run-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("direct.json");
    let mut v = direct_json();
    v["direct"]["obstacle"]["heights"] =
        json!([[0.25, 0.25, 0.25], [0.25, 0.242, 0.25], [0.25, 0.25, 0.25]]);
    std::fs::write(&file, v.to_string()).unwrap();
    let out = dir.join("out");
    let summary = run_with_cem(file, &out);
    let cem_rollouts = summary["cem"]["rollouts"].as_u64().unwrap() as usize;
    let lines = std::fs::read_to_string(out.join("design.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(
        lines,
        3 + cem_rollouts,
        "2 gradient iterations, the final evaluation, CEM's rollouts"
    );
    for k in ["initial", "final"] {
        let d = summary[k]["dfsph_loss"].as_f64().unwrap();
        assert!(d.is_finite() && d > 0.0, "{k}: DFSPH loss {d}");
    }
    let frames =
        lf_data::read_point_clouds(out.join("best_rollout.mcap"), lf_data::FLUID_TOPIC).unwrap();
    assert_eq!(frames.len(), 4, "K + 1 fluid frames");
    // The best design is a scene the engine loads (its walls sampled, its fluid filled).
    let scene = lf_scene::Scene::load(out.join("best_scene.json")).unwrap();
    assert!(!scene.boundary().is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The gradient of the whole *contain* chain (the rollout's gradient w.r.t. the boundary,
/// pulled back through the cup's sampling to the radii) on the tiny case (8 particles, 3
/// steps): in f64 (`CConvStepCpu<f64>`, the cup sampled in f64, the loss in f64) against
/// central differences (h = 1e−6 m, a design whose lattice does not change within ±h;
/// bound 1e−6 of the largest component), and the command's f32 path against it (bound
/// 1e−4).
#[test]
fn contain_gradient_matches_central_differences() {
    use super::cup::{cylinder_sdf, softplus};
    let mut p = Problem::new(parse(&contain_json()).unwrap()).unwrap();
    let Kind::Contain { spec, cup } = p.task.kind.clone() else {
        unreachable!()
    };
    let r = [0.081f32, 0.0862, 0.0913];
    let base = p.scene(&r);
    let m = base.obstacle.as_ref().unwrap().points().len();
    let nc = base.boundary.points.len() - m;
    let k = p.task.common.steps;
    let w = lf_sim::Weights::load_described(&model()).unwrap();
    let mut step = CConvStepCpu::<f64>::new(&w).unwrap();
    let up = |v: &[[f32; 3]]| v.iter().map(|a| a.map(|c| c as f64)).collect::<Vec<_>>();
    let spacing = p.spacing;
    let make = |rr: &[f64]| {
        let (op, on, _) = cup.sample64(rr, spacing);
        assert_eq!(op.len(), m, "the lattice must not change within ±h");
        let mut points = up(&base.boundary.points[..nc]);
        let mut normals = up(&base.boundary.normals[..nc]);
        points.extend(op);
        normals.extend(on);
        Boundary { points, normals }
    };
    let init = State::<f64>::of(&base.init.x, &base.init.v);
    let tau = super::problem::CONTAIN_SOFTNESS * 0.025;
    let (c, y0) = (cup.center.map(|v| v as f64), cup.heights[0] as f64);
    let (rad, y1) = (spec.target.radius as f64, y0 + spec.target.height as f64);
    let loss64 = |x: &[[f64; 3]]| {
        let n = x.len() as f64;
        let mut l = 0.0;
        let g = x
            .iter()
            .map(|q| {
                let (d, dd) = cylinder_sdf(*q, c, rad, y0, y1);
                let (s, ds) = softplus(d, tau);
                l += s / n;
                dd.map(|v| v * ds / n)
            })
            .collect();
        (l, g)
    };
    let r64: Vec<f64> = r.iter().map(|&v| v as f64).collect();
    let g = final_state_gradient(&mut step, &make(&r64), &init, k, &loss64);
    let Some(super::problem::Obstacle::Cup(samples)) = base.obstacle.as_ref() else {
        unreachable!()
    };
    let down = |v: &[[f64; 3]]| v.iter().map(|a| a.map(|c| c as f32)).collect::<Vec<_>>();
    let grad = samples.pullback(
        cup.joints(),
        &down(&g.boundary_points[nc..]),
        &down(&g.boundary_normals[nc..]),
    );
    let gmax = grad.iter().fold(0f32, |a, v| a.max(v.abs())) as f64;
    assert!(gmax > 1e-4, "the cup must act on the fluid: {grad:?}");
    let (_, g32) = p.loss_and_grad(&r).unwrap();
    check_pullback("contain", &r64, &grad, &g32, |rr| {
        let states = rollout_forward(&mut step, &make(rr), &init, k).unwrap();
        loss64(&states.last().unwrap().x).0
    });
}

/// Adam on the tiny *contain* case over 10 steps (0.2 s: the block lands on and beside
/// the rim): 8 iterations of the exact gradient must cut the learned loss by a fifth
/// (measured 2026-12-24: 0.0100 → 0.00022, the rim drawn in and the middle joint let out).
#[test]
fn contain_adam_lowers_the_loss() {
    let mut v = contain_json();
    v["steps"] = json!(10);
    let mut p = Problem::new(parse(&v).unwrap()).unwrap();
    let init = p.task.init.clone();
    let l0 = p.loss_at(&init).unwrap();
    let out = adam(&mut p, &init, 8, 0.01);
    assert!(out.error.is_none(), "{:?}", out.error);
    let losses: Vec<f32> = out.records.iter().map(|r| r.loss).collect();
    eprintln!(
        "contain: loss {l0} → {} at {:?}; path {losses:?}",
        out.best_loss, out.best_params
    );
    assert!(
        out.best_loss < 0.8 * l0,
        "loss {l0} → {} ({losses:?})",
        out.best_loss
    );
}

#[test]
fn malformed_cup_is_refused() {
    let mut v = contain_json();
    v["contain"]["cup"]["radii"] = json!([0.08, 0.08]);
    let e = err(&v);
    assert!(
        e.contains("task.json") && e.contains("contain.cup.radii") && e.contains("one per joint"),
        "{e}"
    );
    let mut v = contain_json();
    v["contain"]["cup"]["heights"] = json!([0.0, 0.15, 0.1]);
    let e = err(&v);
    assert!(
        e.contains("contain.cup.heights[2]") && e.contains("intersect itself"),
        "{e}"
    );
    let mut v = contain_json();
    v["contain"]["cup"]["heights"] = json!([0.02, 0.1, 0.2]);
    let e = err(&v);
    assert!(
        e.contains("contain.cup.heights[0]") && e.contains("floor"),
        "{e}"
    );
    let mut v = contain_json();
    v["contain"]["cup"]["heights"] = json!([0.0]);
    v["contain"]["cup"]["radii"] = json!([0.08]);
    assert!(err(&v).contains("contain.cup.heights"), "{}", err(&v));
    let mut v = contain_json();
    v["contain"]["cup"]["thickness"] = json!(0.01);
    let e = err(&v);
    assert!(e.contains("task.json") && e.contains("thickness"), "{e}");
    let mut v = contain_json();
    v["contain"]["target"]["radius"] = json!(-0.1);
    assert!(err(&v).contains("contain.target.radius"), "{}", err(&v));
    let mut v = contain_json();
    v["contain"]["loss_steps"] = json!(4);
    assert!(err(&v).contains("contain.loss_steps"), "{}", err(&v));
    let mut v = contain_json();
    v["gradient_decay"] = json!(0.0);
    assert!(err(&v).contains("`gradient_decay`"), "{}", err(&v));
    v["gradient_decay"] = json!(1.5);
    assert!(err(&v).contains("`gradient_decay`"), "{}", err(&v));
}

#[test]
fn cup_through_container_or_fluid_is_refused() {
    let mut v = contain_json();
    v["contain"]["cup"]["radii"][1] = json!(-0.02);
    let e = err(&v);
    assert!(
        e.contains("contain.cup.radii[1]") && e.contains("positive"),
        "{e}"
    );
    let mut v = contain_json();
    v["contain"]["cup"]["radii"][2] = json!(0.19);
    let e = err(&v);
    assert!(
        e.contains("contain.cup.radii[2]") && e.contains("container's walls"),
        "{e}"
    );
    let mut v = contain_json();
    v["contain"]["cup"]["heights"] = json!([0.0, 0.1, 0.24]);
    let e = err(&v);
    assert!(
        e.contains("contain.cup.heights[2]") && e.contains("through the fluid"),
        "{e}"
    );
    let mut v = contain_json();
    v["container"]["max"][1] = json!(0.21);
    v["fluid"]["min"][1] = json!(0.1);
    v["fluid"]["count"] = json!([1, 1, 1]);
    let e = err(&v);
    assert!(
        e.contains("contain.cup.heights[2]") && e.contains("container's top"),
        "{e}"
    );
    // The feasible box keeps every design inside the walls.
    let t = parse(&contain_json()).unwrap();
    let mut p = vec![1.0f32, -1.0, 0.1];
    t.project(&mut p);
    assert!(
        (p[0] - 0.15).abs() < 1e-6 && (p[1] - 0.05).abs() < 1e-6,
        "{p:?}"
    );
}

/// The whole command on the tiny *contain* case with `--cem`: every output file (the cup
/// as OBJ), one JSON line per evaluated design, the DFSPH losses and the fractions outside
/// the target of both designs, K + 1 frames, and a best scene the engine loads.
#[test]
fn contain_run_writes_every_output() {
    let dir = std::env::temp_dir().join(format!("lf-design-contain-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("contain.json");
    std::fs::write(&file, contain_json().to_string()).unwrap();
    let out = dir.join("out");
    let summary = run_with_cem(file, &out);
    assert_eq!(summary["task"], "contain");
    let cem_rollouts = summary["cem"]["rollouts"].as_u64().unwrap() as usize;
    let text = std::fs::read_to_string(out.join("design.jsonl")).unwrap();
    assert_eq!(text.lines().count(), 3 + cem_rollouts);
    let first: Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    assert_eq!(first["params"]["r1"].as_f64().unwrap() as f32, 0.08);
    assert!(first["grad_norm"].as_f64().unwrap() > 0.0);
    for k in ["initial", "final"] {
        let d = summary[k]["dfsph_loss"].as_f64().unwrap();
        assert!(d.is_finite() && d > 0.0, "{k}: DFSPH loss {d}");
        for f in ["learned_fraction_outside", "dfsph_fraction_outside"] {
            let x = summary[k][f].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&x), "{k}.{f} {x}");
        }
    }
    let frames =
        lf_data::read_point_clouds(out.join("best_rollout.mcap"), lf_data::FLUID_TOPIC).unwrap();
    assert_eq!(frames.len(), 4, "K + 1 fluid frames");
    let obj = std::fs::read_to_string(out.join("obstacle.obj")).unwrap();
    assert!(obj.lines().filter(|l| l.starts_with("f ")).count() > 100);
    let scene = lf_scene::Scene::load(out.join("best_scene.json")).unwrap();
    assert!(!scene.boundary().is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The damped adjoint (`gradient_decay`): at γ = 1 it is `rollout_gradient`'s exact
/// gradient (same boundary and initial-state gradients to float rounding); below 1 it
/// differs, and on a 2-step rollout whose loss reads only the last state it is
/// `g_1 + γ·(g_full − g_1)`, where `g_1` is the boundary gradient of the last step alone.
#[test]
fn decayed_gradient_is_exact_at_one_and_damps_below() {
    use super::problem::decayed_gradient;
    let p = Problem::new(parse(&contain_json()).unwrap()).unwrap();
    let s = p.scene(&[0.081, 0.0862, 0.0913]);
    let w = lf_sim::Weights::load_described(&model()).unwrap();
    let mut step = CConvStepCpu::<f32>::new(&w).unwrap();
    let seed = |k: usize, st: &State<f32>| {
        (k == 2).then(|| {
            (
                st.x.iter().map(|q| q[0]).sum::<f32>(),
                State {
                    x: vec![[1.0, 0.0, 0.0]; st.n()],
                    v: vec![[0.0; 3]; st.n()],
                },
            )
        })
    };
    let (l1, exact) = rollout_gradient(&mut step, &s.boundary, &s.init, 2, seed).unwrap();
    let (l2, full) = decayed_gradient(&mut step, &s.boundary, &s.init, 2, 1.0, seed).unwrap();
    let (_, half) = decayed_gradient(&mut step, &s.boundary, &s.init, 2, 0.5, seed).unwrap();
    assert_eq!(l1, l2);
    let flat = |v: &[[f32; 3]]| v.iter().flatten().copied().collect::<Vec<f32>>();
    let close = |a: &[f32], b: &[f32], tol: f32| {
        let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
        let off = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(off <= tol * scale.max(1e-20), "{off} of {scale}");
        scale
    };
    let scale = close(
        &flat(&exact.boundary_points),
        &flat(&full.boundary_points),
        1e-6,
    );
    assert!(scale > 0.0, "the boundary acts on the fluid");
    close(
        &flat(&exact.boundary_normals),
        &flat(&full.boundary_normals),
        1e-6,
    );
    close(&flat(&exact.initial.x), &flat(&full.initial.x), 1e-6);
    // The last step alone: a 1-step rollout from state 1.
    let states = rollout_forward(&mut step, &s.boundary, &s.init, 1).unwrap();
    let seed1 = |k: usize, st: &State<f32>| seed(k + 1, st);
    let (_, last) = rollout_gradient(&mut step, &s.boundary, &states[1], 1, seed1).unwrap();
    let g1 = flat(&last.boundary_points);
    let expect: Vec<f32> = flat(&full.boundary_points)
        .iter()
        .zip(&g1)
        .map(|(f, a)| a + 0.5 * (f - a))
        .collect();
    let off = flat(&half.boundary_points)
        .iter()
        .zip(&expect)
        .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(off <= 1e-5 * scale, "γ = 0.5: {off} of {scale}");
    let diff = flat(&half.boundary_points)
        .iter()
        .zip(&flat(&full.boundary_points))
        .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(diff > 1e-3 * scale, "γ must matter: {diff} of {scale}");
}

/// `--gpu`: the GPU step (`CConvStepGpu`, on this host's adapter: lavapipe) against the
/// CPU twin on the tiny *contain* case: the loss (the forward) to 1e−4 relative, one step's
/// gradient w.r.t. the boundary points and normals (what the cup's pullback reads) and the
/// radii's gradient through the whole rollout to 1e−4 of the largest component (measured
/// 2026-12-24: 8.6e−7). Before the position-gradient stage went one invocation per pair,
/// this model's wide layers came back part-written on lavapipe and the radii were 2.7 % off.
#[test]
fn gpu_step_matches_the_cpu_twin() {
    let gpu = match lf_gpu::Gpu::new(&lf_gpu::AdapterChoice::resolve(None)) {
        Ok(g) => &*Box::leak(Box::new(g)),
        Err(e) => panic!("no adapter for the GPU step: {e}"),
    };
    let r = [0.081f32, 0.0862, 0.0913];
    let mut cpu = Problem::new(parse(&contain_json()).unwrap()).unwrap();
    let mut on_gpu = Problem::with_gpu(parse(&contain_json()).unwrap(), Some(gpu)).unwrap();
    // One step's boundary gradient.
    let s = cpu.scene(&r);
    let w = lf_sim::Weights::load_described(&model()).unwrap();
    let seed = |k: usize, st: &State<f32>| {
        (k == 1).then(|| {
            (
                0.0,
                State {
                    x: vec![[0.3, 1.0, -0.2]; st.n()],
                    v: vec![[0.0; 3]; st.n()],
                },
            )
        })
    };
    let mut c = CConvStepCpu::<f32>::new(&w).unwrap();
    let mut g = lf_train::diff::CConvStepGpu::new(gpu, &w).unwrap();
    let (_, a) = rollout_gradient(&mut c, &s.boundary, &s.init, 1, seed).unwrap();
    let (_, b) = rollout_gradient(&mut g, &s.boundary, &s.init, 1, seed).unwrap();
    for (name, x, y) in [
        ("points", &a.boundary_points, &b.boundary_points),
        ("normals", &a.boundary_normals, &b.boundary_normals),
    ] {
        let sc = x.iter().flatten().fold(0f32, |m, v| m.max(v.abs()));
        let off = x
            .iter()
            .flatten()
            .zip(y.iter().flatten())
            .fold(0f32, |m, (p, q)| m.max((p - q).abs()));
        assert!(
            sc > 0.0 && off <= 1e-4 * sc,
            "boundary {name}: {off} of {sc}"
        );
    }
    let (l_c, g_c) = cpu.loss_and_grad(&r).unwrap();
    let (l_g, g_g) = on_gpu.loss_and_grad(&r).unwrap();
    let gmax = g_c.iter().fold(0f32, |a, v| a.max(v.abs()));
    let off = g_c
        .iter()
        .zip(&g_g)
        .fold(0f32, |a, (x, y)| a.max((x - y).abs()));
    eprintln!(
        "gpu ({}): loss {l_g} vs cpu {l_c}; radii gradient {g_g:?} vs {g_c:?} (max off {off:.3e} of {gmax:.3e})",
        gpu.describe()
    );
    assert!(gmax > 1e-4, "the cup acts on the fluid");
    assert!((l_g - l_c).abs() <= 1e-4 * l_c.abs(), "loss {l_g} vs {l_c}");
    assert!(off <= 1e-4 * gmax, "gradient {g_g:?} vs {g_c:?}");
    let l_fwd = on_gpu.loss_at(&r).unwrap();
    assert!((l_fwd - l_g).abs() <= 1e-6 * l_g.abs(), "{l_fwd} vs {l_g}");
}

/// `lf design FILE --out OUT --iterations 2 --cem`: every output file written; the summary.
fn run_with_cem(file: std::path::PathBuf, out: &std::path::Path) -> Value {
    super::run(super::Args {
        task: file,
        out: Some(out.to_path_buf()),
        iterations: Some(2),
        cem: true,
        gpu: false,
        model: None,
    })
    .unwrap();
    for f in [
        "design.jsonl",
        "design.mcap",
        "best_scene.json",
        "container.obj",
        "obstacle.obj",
        "fluid.obj",
        "best_rollout.mcap",
        "summary.json",
    ] {
        assert!(out.join(f).is_file(), "{f} written");
    }
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}
