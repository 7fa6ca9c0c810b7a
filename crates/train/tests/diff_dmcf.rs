//! DMCF's differentiable rollouts (docs/design/dmcf.md, "Differentiable rollouts"): the
//! gradient of a 3-step rollout of the published `Liquid3d` network (../shared fixtures)
//! on a tiny scene (8 fluid particles over a 5×5 patch of floor points, the lattices
//! and the ASCC all reached) w.r.t. the initial positions and velocities, the boundary
//! points and normals and the weights, from the f64 CPU twin, against central
//! differences of the same f64 rollout (its geometry rebuilt at every perturbed state);
//! each dropped term fails the check; the f32 twin's forward is the engine's
//! (`lf_sim::dmcf::cpu::forward_step_cpu`) and its frozen-geometry weight gradient the
//! trainer's (`lf_sim::dmcf::backward::backward_step_cpu`).

mod common;

use common::diff::{Check, check_of, compare_f32, f32_boundary, f32_state, rel_max, report, worst};
use lf_sim::ParticleSet;
use lf_sim::dmcf::{DT, Dmcf, backward::backward_step_cpu, cpu::forward_step_cpu};
use lf_train::SplitMix64;
use lf_train::diff::{
    Boundary, DifferentiableStep, DmcfDroppedTerm, DmcfStepCpu, DmcfStepGpu, RolloutGrads, State,
    rollout_forward, rollout_gradient,
};

const STEPS: usize = 3;

/// The published network (`../shared/fixtures/dmcf/dmcf_liquid3d.safetensors`); `None`
/// (the test skips, or fails on CI) without the fixtures.
#[track_caller]
fn published() -> Option<Dmcf> {
    let path = lf_test_support::shared("fixtures/dmcf/dmcf_liquid3d.safetensors")?;
    Some(Dmcf::from_bytes(&std::fs::read(&path).expect("read"), &path).expect("model"))
}

/// A jittered 2×2×2 block of fluid (5 cm apart, the particle spacing the network was
/// trained on) 5–10 cm over a 5×5 patch of floor points (5 cm apart, jittered), moving
/// at up to ±0.3 m/s; the normals near +y. In f32 values, so the f32 and f64 twins start
/// from the same state.
fn tiny_scene(seed: u64) -> (Boundary<f64>, State<f64>) {
    let mut rng = SplitMix64::new(seed);
    let mut u = |a: f32| rng.uniform_f32(-a, a);
    let (mut bp, mut bn) = (Vec::new(), Vec::new());
    for i in 0..5 {
        for j in 0..5 {
            let at = |q: usize| -0.1 + 0.05 * q as f32;
            bp.push([at(i) + u(0.005), u(0.005), at(j) + u(0.005)]);
            bn.push([u(0.1), 1.0, u(0.1)]);
        }
    }
    let (mut x, mut v) = (Vec::new(), Vec::new());
    for i in 0..2 {
        for j in 0..2 {
            for l in 0..2 {
                let at = |q: usize| -0.025 + 0.05 * q as f32;
                x.push([at(i) + u(0.008), 0.075 + at(j) + u(0.008), at(l) + u(0.008)]);
                v.push([u(0.3), u(0.3), u(0.3)]);
            }
        }
    }
    (Boundary::of(&bp, &bn), State::of(&x, &v))
}

fn dot(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(a, b)| a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
        .sum()
}

/// The scalar: random linear functionals of every state's positions (weight 0.1) and of
/// the final positions and velocities (weight 1).
struct Objective {
    every: Vec<Vec<[f64; 3]>>,
    final_x: Vec<[f64; 3]>,
    final_v: Vec<[f64; 3]>,
}

impl Objective {
    fn new(n: usize, seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        let mut r = |s: f64| -> Vec<[f64; 3]> {
            (0..n)
                .map(|_| std::array::from_fn(|_| s * rng.uniform_f32(-1.0, 1.0) as f64))
                .collect()
        };
        Self {
            every: (0..=STEPS).map(|_| r(0.1)).collect(),
            final_x: r(1.0),
            final_v: r(1.0),
        }
    }

    /// `(ℓ_k, ∂ℓ_k/∂s_k)`.
    fn term(&self, k: usize, s: &State<f64>) -> Option<(f64, State<f64>)> {
        let mut g = State::zeros(s.n());
        g.x = self.every[k].clone();
        let mut l = dot(&s.x, &self.every[k]);
        if k == STEPS {
            l += dot(&s.x, &self.final_x) + dot(&s.v, &self.final_v);
            for (g, w) in g.x.iter_mut().zip(&self.final_x) {
                (0..3).for_each(|a| g[a] += w[a]);
            }
            g.v = self.final_v.clone();
        }
        Some((l, g))
    }

    /// The loss of `states` less that of `base` (the unperturbed rollout's), from the
    /// states' differences: the loss is linear in the states, and its rounding is then
    /// that of the differences, not of |L|.
    fn loss_from(&self, states: &[State<f64>], base: &[State<f64>]) -> f64 {
        let diff = |a: &[[f64; 3]], b: &[[f64; 3]]| -> Vec<[f64; 3]> {
            a.iter()
                .zip(b)
                .map(|(p, q)| std::array::from_fn(|c| p[c] - q[c]))
                .collect()
        };
        states
            .iter()
            .zip(base)
            .enumerate()
            .map(|(k, (s, b))| {
                let d = State {
                    x: diff(&s.x, &b.x),
                    v: diff(&s.v, &b.v),
                };
                self.term(k, &d).expect("every state").0
            })
            .sum()
    }
}

fn grads(
    step: &mut DmcfStepCpu<f64>,
    b: &Boundary<f64>,
    s0: &State<f64>,
    obj: &Objective,
) -> RolloutGrads<f64, State<f64>> {
    rollout_gradient(step, b, s0, STEPS, |k, s| obj.term(k, s))
        .expect("rollout gradient")
        .1
}

/// Central differences of every entry of the initial positions and velocities and of
/// every third boundary point (h = 1e-8) and normal (1e-5), and of the largest-gradient
/// and one random entry of each weight tensor (1e-6), against `g`; only the fields in
/// `only`, if given (`"x"`, `"v"`, `"boundary points"`, `"boundary normals"`,
/// `"weights"`). `LF_DIFF_H` scales the three steps. At 10× the weights' step a bias's
/// perturbation moves some ReLU's input across its kink (errors up to 1e-3 there); the
/// rounding error, about 1e-15 of the loss over h, is what limits the small steps: the
/// normals' gradient (~1e-2) needs the larger step (at 1e-8 their error is 6e-6, at 1e-5
/// 4e-9).
fn finite_differences(
    step: &DmcfStepCpu<f64>,
    b: &Boundary<f64>,
    s0: &State<f64>,
    obj: &Objective,
    g: &RolloutGrads<f64, State<f64>>,
    only: Option<&[&str]>,
) -> Vec<Check> {
    let mut step = step.clone();
    step.dropped = None;
    let k: f64 = std::env::var("LF_DIFF_H")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.0);
    let (h, hn, hw) = (1e-8 * k, 1e-5 * k, 1e-6 * k);
    let base = rollout_forward(&mut step, b, s0, STEPS).expect("rollout");
    let wants = |f: &str| only.is_none_or(|o| o.contains(&f));
    let loss = |step: &mut DmcfStepCpu<f64>, b: &Boundary<f64>, s: &State<f64>| {
        let states = rollout_forward(step, b, s, STEPS).expect("rollout");
        obj.loss_from(&states, &base)
    };
    let mut checks = Vec::new();
    type Get<S> = for<'a> fn(&'a mut S) -> &'a mut Vec<[f64; 3]>;
    let state_fields: [(&str, Get<State<f64>>); 2] = [("x", |s| &mut s.x), ("v", |s| &mut s.v)];
    for (name, get) in state_fields {
        if !wants(name) {
            continue;
        }
        let mut pairs = Vec::new();
        for i in 0..s0.n() {
            for a in 0..3 {
                let mut eval = |d: f64| {
                    let mut s = s0.clone();
                    get(&mut s)[i][a] += d;
                    loss(&mut step, b, &s)
                };
                let num = (eval(h) - eval(-h)) / (2.0 * h);
                let ana = if name == "x" {
                    g.initial.x[i][a]
                } else {
                    g.initial.v[i][a]
                };
                pairs.push((ana, num));
            }
        }
        checks.push(check_of(name.to_string(), &pairs));
    }
    let boundary_fields: [(&str, Get<Boundary<f64>>); 2] = [
        ("boundary points", |b| &mut b.points),
        ("boundary normals", |b| &mut b.normals),
    ];
    for (name, get) in boundary_fields {
        if !wants(name) {
            continue;
        }
        let mut pairs = Vec::new();
        for i in (0..b.points.len()).step_by(3) {
            for a in 0..3 {
                let mut eval = |d: f64| {
                    let mut bb = b.clone();
                    get(&mut bb)[i][a] += d;
                    loss(&mut step, &bb, s0)
                };
                let h = if name == "boundary points" { h } else { hn };
                let num = (eval(h) - eval(-h)) / (2.0 * h);
                let ana = if name == "boundary points" {
                    g.boundary_points[i][a]
                } else {
                    g.boundary_normals[i][a]
                };
                pairs.push((ana, num));
            }
        }
        checks.push(check_of(name.to_string(), &pairs));
    }
    if wants("weights") {
        let mut rng = SplitMix64::new(77);
        for (t, (name, len)) in step.parameters().iter().enumerate() {
            let largest = (0..*len)
                .max_by(|&a, &b| g.weights[t][a].abs().total_cmp(&g.weights[t][b].abs()))
                .expect("a non-empty tensor");
            let random = (rng.next_u64() % *len as u64) as usize;
            let mut pairs = Vec::new();
            for e in [largest, random] {
                let mut eval = |d: f64| {
                    let orig = step.param_mut(name)[e];
                    step.param_mut(name)[e] = orig + d;
                    let l = loss(&mut step, b, s0);
                    step.param_mut(name)[e] = orig;
                    l
                };
                let num = (eval(hw) - eval(-hw)) / (2.0 * hw);
                pairs.push((g.weights[t][e], num));
            }
            checks.push(check_of(name.clone(), &pairs));
        }
    }
    checks
}

/// The f64 twin's gradient of a 3-step rollout against central differences: every
/// tensor within 1e-6, and every tensor reached (a non-zero gradient).
#[test]
fn rollout_gradient_matches_central_differences() {
    let Some(w) = published() else { return };
    let (b, s0) = tiny_scene(11);
    let obj = Objective::new(s0.n(), 5);
    let mut step = DmcfStepCpu::<f64>::new(&w);
    let t = std::time::Instant::now();
    let g = grads(&mut step, &b, &s0, &obj);
    eprintln!("gradient: {:.3} s", t.elapsed().as_secs_f64());
    let checks = finite_differences(&step, &b, &s0, &obj, &g, None);
    eprintln!("with differences: {:.3} s", t.elapsed().as_secs_f64());
    report("twin vs differences", &checks);
    let w = worst(&checks);
    assert!(w.err < 1e-6, "{}: relative error {:.2e}", w.name, w.err);
    for c in &checks {
        assert!(c.scale > 0.0, "{}: not reached", c.name);
    }
}

/// Each dropped term moves ∂L/∂x more than 1e-3 off, three orders above the bound the
/// whole gradient meets: the check can fail.
#[test]
fn dropped_terms_fail_the_check() {
    let Some(w) = published() else { return };
    let (b, s0) = tiny_scene(11);
    let obj = Objective::new(s0.n(), 5);
    for term in [
        DmcfDroppedTerm::Positions,
        DmcfDroppedTerm::Centroid,
        DmcfDroppedTerm::AsccSums,
    ] {
        let mut step = DmcfStepCpu::<f64>::new(&w);
        step.dropped = Some(term);
        let g = grads(&mut step, &b, &s0, &obj);
        let checks = finite_differences(&step, &b, &s0, &obj, &g, Some(&["x"]));
        report(&format!("{term:?} dropped"), &checks);
        let w = worst(&checks);
        assert!(
            w.err > 1e-3,
            "without {term:?} the worst error is only {:.2e}",
            w.err
        );
    }
}

/// The f32 twin's forward is the engine's CPU twin (`forward_step_cpu`, the same
/// function summed in other orders) at every state of a rollout, each step from the same
/// input, measured against the step's correction `x' − x*` (what the network
/// contributes); the f64 twin is near both.
#[test]
fn forward_is_the_engines() {
    let Some(w) = published() else { return };
    let (b, s0) = tiny_scene(11);
    let b32 = f32_boundary(&b);
    let mut step = DmcfStepCpu::<f32>::new(&w);
    let mut step64 = DmcfStepCpu::<f64>::new(&w);
    let ours = rollout_forward(&mut step, &b32, &f32_state(&s0), STEPS).expect("rollout");
    let (mut worst_engine, mut worst_f64) = (0.0f64, 0.0f64);
    for k in 1..=STEPS {
        let input = &ours[k - 1];
        let set = ParticleSet {
            positions: &input.x,
            velocities: &input.v,
            boundary_positions: &b32.points,
            boundary_normals: &b32.normals,
        };
        let engine = forward_step_cpu(&w, set);
        let exact = step64
            .forward(&b, &State::of(&input.x, &input.v))
            .expect("step");
        let scale = engine
            .correction
            .iter()
            .flatten()
            .fold(0.0f64, |m, &c| m.max(f64::from(c).abs()));
        let flat = |p: &[[f32; 3]]| {
            p.iter()
                .flatten()
                .map(|&x| f64::from(x))
                .collect::<Vec<_>>()
        };
        let o = flat(&ours[k].x);
        let d = |a: &[f64], b: &[f64]| {
            a.iter()
                .zip(b)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        };
        worst_engine = worst_engine.max(d(&o, &flat(&engine.x_new)) / scale);
        let x64: Vec<f64> = exact.x.iter().flatten().copied().collect();
        worst_f64 = worst_f64.max(d(&o, &x64) / scale);
        // The velocity is the displacement over dt, as the engine's.
        let v = flat(&ours[k].v);
        assert!(
            d(&v, &flat(&engine.v_new)) <= 4.0 * d(&o, &flat(&engine.x_new)) / f64::from(DT) + 1e-6
        );
    }
    eprintln!(
        "per step, relative to the correction: f32 twin vs forward_step_cpu {worst_engine:.2e}, \
         f32 twin vs f64 twin {worst_f64:.2e}"
    );
    assert!(
        worst_engine < 1e-4,
        "f32 twin vs forward_step_cpu: {worst_engine:.2e}"
    );
    assert!(worst_f64 < 1e-4, "f32 twin vs f64 twin: {worst_f64:.2e}");
}

/// With the positions' terms dropped (the geometry frozen, as DMCF trains), the f32
/// step's weight gradient and `∂L/∂v*` are the trainer's backward's
/// (`backward_step_cpu`) for `L = Σ g·x'`.
#[test]
fn frozen_gradient_is_the_trainers() {
    let Some(w) = published() else { return };
    let (b, s0) = tiny_scene(11);
    let (b32, s32) = (f32_boundary(&b), f32_state(&s0));
    let mut rng = SplitMix64::new(9);
    let g: Vec<[f32; 3]> = (0..s32.n())
        .map(|_| std::array::from_fn(|_| rng.uniform_f32(-1.0, 1.0)))
        .collect();
    let mut step = DmcfStepCpu::<f32>::new(&w);
    step.dropped = Some(DmcfDroppedTerm::Positions);
    let grad_out = State {
        x: g.clone(),
        v: vec![[0.0; 3]; s32.n()],
    };
    let ours = step.backward(&b32, &s32, &grad_out).expect("backward");
    let set = ParticleSet {
        positions: &s32.x,
        velocities: &s32.v,
        boundary_positions: &b32.points,
        boundary_normals: &b32.normals,
    };
    let t = forward_step_cpu(&w, set);
    let theirs = backward_step_cpu(&w, &t.geometry, (&t.f_fluid, &t.f_bound), &t.network, &g);
    let mut worst_w = 0.0f64;
    for (k, (name, _)) in step.parameters().iter().enumerate() {
        let e = rel_max(
            ours.weights[k].iter().map(|&x| f64::from(x)),
            theirs.params[name].iter().map(|&x| f64::from(x)),
        );
        assert!(e < 1e-4, "{name}: {e:.2e}");
        worst_w = worst_w.max(e);
    }
    // ∂L/∂v = ∂L/∂v* + dt·∂L/∂x* with ∂L/∂x* = g (positions frozen).
    let gv_star =
        ours.state.v.iter().zip(&g).flat_map(|(v, g)| {
            (0..3).map(move |a| f64::from(v[a]) - f64::from(DT) * f64::from(g[a]))
        });
    let e = rel_max(
        gv_star,
        theirs.v_star.iter().flatten().map(|&x| f64::from(x)),
    );
    eprintln!("weights {worst_w:.2e}, v* {e:.2e}");
    assert!(e < 1e-4, "∂L/∂v*: {e:.2e}");
}

/// The rollout gradient of an f32 step (the f32 twin, the GPU) from the f64 scene.
fn f32_grads<S: DifferentiableStep<T = f32, State = State<f32>>>(
    step: &mut S,
    b: &Boundary<f64>,
    s0: &State<f64>,
    obj: &Objective,
) -> RolloutGrads<f32, State<f32>> {
    rollout_gradient(step, &f32_boundary(b), &f32_state(s0), STEPS, |k, s| {
        let (l, g) = obj.term(k, &State::of(&s.x, &s.v))?;
        Some((l as f32, f32_state(&g)))
    })
    .expect("rollout gradient")
    .1
}

/// f32 rounding through 3 steps: the f32 twin is 1.1e-6 off the f64 twin at worst (∂L/∂x),
/// the GPU 7.8e-6 (`conv220_2.kernel`, the smallest gradient; its stages sum in other
/// orders) (2026-12-24); allow 4× the GPU's.
const F32_BOUND: f64 = 3e-5;

/// The f32 twin's rollout gradient against the f64 twin's, every tensor (the same
/// function in f32: the floor the GPU's gradient is held to).
#[test]
fn f32_twin_is_near_f64() {
    let Some(w) = published() else { return };
    let (b, s0) = tiny_scene(11);
    let obj = Objective::new(s0.n(), 5);
    let mut twin = DmcfStepCpu::<f64>::new(&w);
    let want = grads(&mut twin, &b, &s0, &obj);
    let mut step = DmcfStepCpu::<f32>::new(&w);
    let g = f32_grads(&mut step, &b, &s0, &obj);
    let checks = compare_f32("f32 twin vs f64 twin", &g, &want, &twin.parameters());
    let w = worst(&checks);
    assert!(
        w.err < F32_BOUND,
        "{}: relative error {:.2e}",
        w.name,
        w.err
    );
}

/// The GPU step's rollout gradient (the engine's GPU step and backward, a position
/// stage per conv, the chain's rest on the host) against the f64 twin's, beside the f32
/// twin's; the same bits when run twice; each dropped term changes it as the twin's.
#[test]
fn gpu_rollout_gradient_matches_twin() {
    let Some(w) = published() else { return };
    let gpu = lf_test_support::gpu();
    let (b, s0) = tiny_scene(11);
    let obj = Objective::new(s0.n(), 5);
    let mut twin = DmcfStepCpu::<f64>::new(&w);
    let want = grads(&mut twin, &b, &s0, &obj);
    let names = twin.parameters();
    let mut cpu32 = DmcfStepCpu::<f32>::new(&w);
    let floor = compare_f32(
        "f32 twin vs f64 twin",
        &f32_grads(&mut cpu32, &b, &s0, &obj),
        &want,
        &names,
    );
    let mut step = DmcfStepGpu::new(&gpu, &w).expect("GPU step");
    assert_eq!(step.parameters(), names);
    let t = std::time::Instant::now();
    let g = f32_grads(&mut step, &b, &s0, &obj);
    let secs = t.elapsed().as_secs_f64();
    let checks = compare_f32("GPU vs f64 twin", &g, &want, &names);
    let (wf, wg) = (worst(&floor), worst(&checks));
    eprintln!(
        "GPU rollout gradient {secs:.3} s; worst: f32 twin {} {:.2e}, GPU {} {:.2e}",
        wf.name, wf.err, wg.name, wg.err
    );
    assert!(
        wg.err < F32_BOUND,
        "GPU {}: relative error {:.2e}",
        wg.name,
        wg.err
    );
    let again = f32_grads(&mut step, &b, &s0, &obj);
    assert!(
        again == g,
        "the GPU step's gradient differs between two runs"
    );
    // Each dropped term: the GPU's ∂L/∂x moves with the twin's.
    for term in [
        DmcfDroppedTerm::Positions,
        DmcfDroppedTerm::Centroid,
        DmcfDroppedTerm::AsccSums,
    ] {
        let mut twin = DmcfStepCpu::<f64>::new(&w);
        twin.dropped = Some(term);
        let want = grads(&mut twin, &b, &s0, &obj);
        step.dropped = Some(term);
        let g = f32_grads(&mut step, &b, &s0, &obj);
        let x = |v: &[[f32; 3]]| v.iter().flatten().map(|&x| x as f64).collect::<Vec<_>>();
        let e = rel_max(
            x(&g.initial.x).into_iter(),
            want.initial.x.iter().flatten().copied(),
        );
        assert!(
            e < F32_BOUND,
            "{term:?} dropped: GPU ∂L/∂x {e:.2e} from the twin's"
        );
    }
}
