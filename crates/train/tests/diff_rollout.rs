//! Differentiable rollouts (docs/design/cconv.md, "Differentiable rollouts"): the
//! gradient of a 10-step rollout of the paper's network (a tiny one) w.r.t. the initial
//! positions and velocities, the boundary points and normals and the weights, from the
//! f64 CPU twin, against central differences of the same f64 rollout (its neighbour lists
//! rebuilt at every perturbed state, as a rollout does); a dropped term fails the check.

mod common;

use common::diff::{Check, compare_f32, f32_boundary, f32_state, rel_max, report, worst};
use lf_sim::{NetworkConfig, Weights};
use lf_train::diff::{
    Boundary, CConvStepCpu, DiffError, DifferentiableStep, DroppedTerm, RolloutGrads, State,
    check_conv_options, rollout_forward, rollout_gradient,
};
use lf_train::{SplitMix64, init_weights};

pub const STEPS: usize = 10;

pub fn tiny_config() -> NetworkConfig {
    NetworkConfig {
        layer_channels: vec![4, 4, 4, 3],
        ..NetworkConfig::default()
    }
}

/// The network's weights: the seeded initialisation with every tensor (biases too) given
/// a random component, so that no term of the backward is negligible by construction.
pub fn tiny_weights(seed: u64) -> Weights {
    let f = |k: &str, d: f32| {
        std::env::var(k)
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let (ks, bs, gain) = (f("LF_KS", 0.1), f("LF_BS", 0.2), f("LF_GAIN", 0.3));
    let mut w = init_weights(&tiny_config(), seed);
    let mut rng = SplitMix64::new(seed ^ 0x5eed);
    for (name, t) in w.tensors.iter_mut() {
        if name.starts_with("conv0_obstacle") {
            // The boundary's branch strong and alive (past the ReLU) near the floor.
            let k = name.ends_with(".kernel");
            let (lo, hi) = if k { (-5.0 * ks, 5.0 * ks) } else { (0.0, bs) };
            t.iter_mut()
                .for_each(|v| *v = gain * *v + rng.uniform_f32(lo, hi));
        } else if name.ends_with(".kernel") {
            t.iter_mut()
                .for_each(|v| *v = gain * *v + rng.uniform_f32(-ks, ks));
        } else if name.ends_with(".bias") {
            t.iter_mut()
                .for_each(|v| *v += rng.uniform_f32(-0.5 * bs, bs));
        } else {
            t.iter_mut().for_each(|v| *v *= gain);
        }
    }
    w
}

/// A jittered 3×3×3 block of fluid (27 particles, 5 cm apart) just above a 4×4 patch of
/// floor points (6 cm apart) with jittered upward normals, random velocities.
pub fn tiny_scene(seed: u64) -> (Boundary<f64>, State<f64>) {
    let mut rng = SplitMix64::new(seed);
    let mut u = |a: f32| rng.uniform_f32(-a, a);
    let (mut bp, mut bn) = (Vec::new(), Vec::new());
    for i in 0..4 {
        for j in 0..4 {
            bp.push([
                0.02 + 0.06 * i as f32 + u(0.01),
                u(0.01),
                0.02 + 0.06 * j as f32 + u(0.01),
            ]);
            bn.push([u(0.2), 1.0, u(0.2)]);
        }
    }
    let (mut x, mut v) = (Vec::new(), Vec::new());
    for i in 0..3 {
        for j in 0..3 {
            for l in 0..3 {
                let at = |q: usize| 0.06 + 0.05 * q as f32;
                x.push([at(i) + u(0.008), at(j) - 0.02 + u(0.008), at(l) + u(0.008)]);
                v.push([u(0.4), u(0.4) + 0.3, u(0.4)]);
            }
        }
    }
    (Boundary::of(&bp, &bn), State::of(&x, &v))
}

/// The scalar: random linear functionals of every state's positions (weight 0.1) and of
/// the final state's positions and velocities (weight 1).
pub struct Objective {
    pub every: Vec<Vec<[f64; 3]>>,
    pub final_x: Vec<[f64; 3]>,
    pub final_v: Vec<[f64; 3]>,
}

impl Objective {
    pub fn new(n: usize, seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        let mut r = |n: usize, s: f64| -> Vec<[f64; 3]> {
            (0..n)
                .map(|_| std::array::from_fn(|_| s * rng.uniform_f32(-1.0, 1.0) as f64))
                .collect()
        };
        Self {
            every: (0..=STEPS).map(|_| r(n, 0.1)).collect(),
            final_x: r(n, 1.0),
            final_v: r(n, 0.02),
        }
    }

    fn dot(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(a, b)| a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
            .sum()
    }

    /// `(ℓ_k, ∂ℓ_k/∂s_k)`.
    pub fn term(&self, k: usize, s: &State<f64>) -> Option<(f64, State<f64>)> {
        let mut g = State {
            x: self.every[k].clone(),
            v: vec![[0.0; 3]; s.n()],
        };
        let mut l = Self::dot(&s.x, &self.every[k]);
        if k == STEPS {
            l += Self::dot(&s.x, &self.final_x) + Self::dot(&s.v, &self.final_v);
            for i in 0..s.n() {
                for a in 0..3 {
                    g.x[i][a] += self.final_x[i][a];
                    g.v[i][a] = self.final_v[i][a];
                }
            }
        }
        Some((l, g))
    }

    pub fn loss(&self, states: &[State<f64>]) -> f64 {
        states
            .iter()
            .enumerate()
            .map(|(k, s)| self.term(k, s).expect("every state").0)
            .sum()
    }
}

/// The rollout's loss in f64 (forward only).
fn loss_of(
    step: &mut CConvStepCpu<f64>,
    b: &Boundary<f64>,
    s0: &State<f64>,
    obj: &Objective,
) -> f64 {
    let states = rollout_forward(step, b, s0, STEPS).expect("rollout");
    obj.loss(&states)
}

/// Central-difference steps: `positions` for the fluid's and the boundary's positions,
/// `other` for velocities (which move x* by dt·v), normals and weights.
#[derive(Clone, Copy)]
struct Steps {
    positions: f64,
    other: f64,
}

impl Steps {
    /// 3e-7 and 3e-6, or `LF_DIFF_H` (positions; the other 10× that).
    fn from_env() -> Self {
        let positions = std::env::var("LF_DIFF_H")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(3e-7);
        Self {
            positions,
            other: 10.0 * positions,
        }
    }
}

/// Central differences (steps `h`) of every initial position, velocity, boundary point and
/// normal (only the fields named in `fields_only`, if given), and of the `per_tensor`
/// largest-gradient and `per_tensor` random entries of each weight tensor, against `g`.
#[allow(clippy::too_many_arguments)]
fn finite_differences(
    step: &CConvStepCpu<f64>,
    b: &Boundary<f64>,
    s0: &State<f64>,
    obj: &Objective,
    g: &RolloutGrads<f64>,
    h: Steps,
    per_tensor: usize,
    fields_only: Option<&[&str]>,
) -> Vec<Check> {
    let mut step = step.clone();
    step.dropped = None;
    let mut checks = Vec::new();
    let mut check = |name: String, pairs: Vec<(f64, f64)>| {
        let scale = pairs.iter().map(|p| p.1.abs()).fold(0.0, f64::max);
        let diff = pairs.iter().map(|p| (p.0 - p.1).abs()).fold(0.0, f64::max);
        checks.push(Check {
            name,
            err: diff / scale.max(1e-300),
            scale,
        });
    };
    // Positions and velocities of the fluid, boundary points and normals.
    type Get = for<'a> fn(&'a mut State<f64>, &'a mut Boundary<f64>) -> &'a mut Vec<[f64; 3]>;
    type Analytic<'a> = &'a dyn Fn(&RolloutGrads<f64>) -> &Vec<[f64; 3]>;
    let fields: [(&str, Get, Analytic, f64); 4] = [
        ("x0", |s, _| &mut s.x, &|g| &g.initial.x, h.positions),
        ("v0", |s, _| &mut s.v, &|g| &g.initial.v, h.other),
        (
            "boundary points",
            |_, b| &mut b.points,
            &|g| &g.boundary_points,
            h.positions,
        ),
        (
            "boundary normals",
            |_, b| &mut b.normals,
            &|g| &g.boundary_normals,
            h.other,
        ),
    ];
    for (name, get, analytic, h) in fields {
        if fields_only.is_some_and(|f| !f.contains(&name)) {
            continue;
        }
        let mut pairs = Vec::new();
        let len = get(&mut s0.clone(), &mut b.clone()).len();
        for i in 0..len {
            for a in 0..3 {
                let mut eval = |d: f64| {
                    let (mut s, mut bb) = (s0.clone(), b.clone());
                    get(&mut s, &mut bb)[i][a] += d;
                    loss_of(&mut step, &bb, &s, obj)
                };
                let num = (eval(h) - eval(-h)) / (2.0 * h);
                pairs.push((analytic(g)[i][a], num));
            }
        }
        check(name.to_string(), pairs);
    }
    // Weights: random entries of each tensor.
    let mut rng = SplitMix64::new(77);
    let names: Vec<(String, usize)> = step.parameters();
    for (t, (name, len)) in names.iter().enumerate() {
        let mut pairs = Vec::new();
        // The entries with the largest analytic gradients (so that the tensor's scale is
        // its own, not that of a few cells no pair visits), then random ones.
        let mut order: Vec<usize> = (0..*len).collect();
        order.sort_by(|&a, &b| g.weights[t][b].abs().total_cmp(&g.weights[t][a].abs()));
        let mut entries: Vec<usize> = order[..per_tensor.min(*len)].to_vec();
        entries.extend((0..per_tensor).map(|_| (rng.next_u64() % *len as u64) as usize));
        for e in entries {
            let mut eval = |d: f64| {
                let orig = step.param_mut(name)[e];
                step.param_mut(name)[e] = orig + d;
                let l = loss_of(&mut step, b, s0, obj);
                step.param_mut(name)[e] = orig;
                l
            };
            let num = (eval(h.other) - eval(-h.other)) / (2.0 * h.other);
            pairs.push((g.weights[t][e], num));
        }
        check(name.clone(), pairs);
    }
    checks
}

fn grads(
    step: &mut CConvStepCpu<f64>,
    b: &Boundary<f64>,
    s0: &State<f64>,
    obj: &Objective,
) -> RolloutGrads<f64> {
    rollout_gradient(step, b, s0, STEPS, |k, s| obj.term(k, s))
        .expect("rollout gradient")
        .1
}

/// The f64 twin's gradient of a 10-step rollout against central differences with
/// h = 1e-7: every tensor within 1e-6 (see the bound's reasoning in cconv.md,
/// "Differentiable rollouts").
#[test]
fn rollout_gradient_matches_central_differences() {
    let w = tiny_weights(3);
    let (b, s0) = tiny_scene(11);
    let obj = Objective::new(s0.n(), 5);
    let mut step = CConvStepCpu::<f64>::new(&w).expect("paper's options");
    let t = std::time::Instant::now();
    let g = grads(&mut step, &b, &s0, &obj);
    eprintln!("gradient: {:.3} s", t.elapsed().as_secs_f64());
    let checks = finite_differences(&step, &b, &s0, &obj, &g, Steps::from_env(), 3, None);
    eprintln!("with differences: {:.3} s", t.elapsed().as_secs_f64());
    report("twin vs differences", &checks);
    let w = worst(&checks);
    assert!(w.err < 1e-6, "{}: relative error {:.2e}", w.name, w.err);
}

/// Each dropped term moves some tensor's gradient far outside the bound: the check can
/// fail.
#[test]
fn dropped_terms_fail_the_check() {
    let w = tiny_weights(3);
    let (b, s0) = tiny_scene(11);
    let obj = Objective::new(s0.n(), 5);
    for term in [DroppedTerm::Positions, DroppedTerm::IntegratorDt] {
        let mut step = CConvStepCpu::<f64>::new(&w).expect("paper's options");
        step.dropped = Some(term);
        let g = grads(&mut step, &b, &s0, &obj);
        // The initial positions only (no weight entries): enough to fail.
        let checks = finite_differences(
            &step,
            &b,
            &s0,
            &obj,
            &g,
            Steps::from_env(),
            0,
            Some(&["x0"]),
        );
        report(&format!("{term:?} dropped"), &checks);
        let w = worst(&checks);
        assert!(
            w.err > 1e-2,
            "without {term:?} the worst error is only {:.2e}",
            w.err
        );
    }
}

/// Another layer option is refused by name; inconsistent inputs with a clear error.
#[test]
fn bad_input_is_refused() {
    let mut o = lf_sim::conv_options(&tiny_config(), 4, 4);
    assert!(check_conv_options("conv1", &o).is_ok());
    o.window = None;
    let e = check_conv_options("conv1", &o).expect_err("no window");
    assert!(matches!(e, DiffError::Options { .. }));
    assert!(
        e.to_string().contains("conv1") && e.to_string().contains("window"),
        "{e}"
    );

    let w = tiny_weights(3);
    let (b, s0) = tiny_scene(11);
    let mut step = CConvStepCpu::<f64>::new(&w).expect("paper's options");
    let states = rollout_forward(&mut step, &b, &s0, 2).expect("rollout");
    let e = lf_train::diff::rollout_backward(&mut step, &b, &states, &[None, None])
        .expect_err("a seed short");
    assert!(e.to_string().contains("2 seeds for 3 states"), "{e}");
    let mut short = s0.clone();
    short.v.pop();
    let e = step.forward(&b, &short).expect_err("a velocity short");
    assert!(
        e.to_string().contains("27 positions but 26 velocities"),
        "{e}"
    );
}

fn f32_grads<S: DifferentiableStep<T = f32, State = State<f32>>>(
    step: &mut S,
    b: &Boundary<f32>,
    s0: &State<f32>,
    obj: &Objective,
) -> RolloutGrads<f32> {
    rollout_gradient(step, b, s0, STEPS, |k, s| {
        let s64 = State::<f64>::of(&s.x, &s.v);
        obj.term(k, &s64).map(|(l, g)| (l as f32, f32_state(&g)))
    })
    .expect("rollout gradient")
    .1
}

/// The GPU step's rollout gradient against the f64 twin's, beside the f32 CPU twin's
/// (the f32 noise floor: the same function in f32, summed in another order).
#[test]
fn gpu_rollout_gradient_matches_twin() {
    let gpu = lf_test_support::gpu();
    let w = tiny_weights(3);
    let (b, s0) = tiny_scene(11);
    let obj = Objective::new(s0.n(), 5);
    let mut twin = CConvStepCpu::<f64>::new(&w).expect("paper's options");
    let want = grads(&mut twin, &b, &s0, &obj);
    let names = twin.parameters();
    let (b32, s32) = (f32_boundary(&b), f32_state(&s0));
    let mut cpu32 = CConvStepCpu::<f32>::new(&w).expect("paper's options");
    let floor = compare_f32(
        "f32 twin vs f64 twin",
        &f32_grads(&mut cpu32, &b32, &s32, &obj),
        &want,
        &names,
    );
    let mut step = lf_train::diff::CConvStepGpu::new(&gpu, &w).expect("paper's options");
    let t = std::time::Instant::now();
    let g = f32_grads(&mut step, &b32, &s32, &obj);
    eprintln!("GPU rollout gradient: {:.3} s", t.elapsed().as_secs_f64());
    let checks = compare_f32("GPU vs f64 twin", &g, &want, &names);
    let (wf, wg) = (worst(&floor), worst(&checks));
    eprintln!(
        "worst: f32 twin {} {:.2e}, GPU {} {:.2e}",
        wf.name, wf.err, wg.name, wg.err
    );
    // The same inputs give the same bits (fixed-order sums, no float atomics).
    assert_eq!(
        f32_grads(&mut step, &b32, &s32, &obj),
        g,
        "GPU gradient not deterministic"
    );
    // The forward too: the final state.
    let s_gpu = rollout_forward(&mut step, &b32, &s32, STEPS).expect("rollout");
    let s_64 = rollout_forward(&mut twin, &b, &s0, STEPS).expect("rollout");
    let fx = rel_max(
        s_gpu[STEPS].x.iter().flatten().map(|&x| x as f64),
        s_64[STEPS].x.iter().flatten().copied(),
    );
    eprintln!("final positions: {fx:.2e}");
    // f32 rounding through 10 steps: the f32 twin, the same function in f32, is itself
    // 3.4e-6 off the f64 twin (2026-12-24); the GPU sums in other orders and its sqrt,
    // atan and division are not correctly rounded, so allow 6× that.
    assert!(
        wf.err < 2e-5,
        "f32 twin {}: relative error {:.2e}",
        wf.name,
        wf.err
    );
    assert!(
        wg.err < 2e-5,
        "GPU {}: relative error {:.2e}",
        wg.name,
        wg.err
    );
    assert!(fx < 2e-5, "final positions: relative error {fx:.2e}");
}

/// The cost of forward + backward through K steps against K forward steps, on the GPU, at
/// ~1,000 particles with the paper's network (`LF_DIFF_K` steps, default 10; a block of
/// `LF_DIFF_SIDE`³ particles, default 10). Not a timed test: it prints the ratio.
#[test]
#[ignore]
fn timing_rollout_gradient_1000() {
    let gpu = lf_test_support::gpu();
    let k: usize = std::env::var("LF_DIFF_K")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let side: usize = std::env::var("LF_DIFF_SIDE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let w = init_weights(&NetworkConfig::default(), 1);
    let (b, s0) = lf_train::diff::block_over_floor(side, 2);
    let mut step = lf_train::diff::CConvStepGpu::new(&gpu, &w).expect("paper's options");
    rollout_forward(&mut step, &b, &s0, 1).expect("warm-up");
    let t = std::time::Instant::now();
    rollout_forward(&mut step, &b, &s0, k).expect("rollout");
    let fwd = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    let (_, g) = rollout_gradient(&mut step, &b, &s0, k, |kk, s| {
        (kk == k).then(|| {
            (
                0.0,
                State {
                    x: vec![[0.0, 1.0, 0.0]; s.n()],
                    v: vec![[0.0; 3]; s.n()],
                },
            )
        })
    })
    .expect("gradient");
    let both = t.elapsed().as_secs_f64();
    assert!(g.initial.x.iter().flatten().all(|v| v.is_finite()));
    step.set_profiling(true);
    let up = State {
        x: vec![[0.0, 1.0, 0.0]; s0.n()],
        v: vec![[0.0; 3]; s0.n()],
    };
    step.backward(&b, &s0, &up).expect("profiled backward");
    eprintln!("one step's backward (ms): {:?}", step.profile());
    eprintln!(
        "{} particles, {} boundary points, K = {k}: {k} forward steps {fwd:.2} s, forward + backward {both:.2} s, ratio {:.1}",
        s0.n(),
        b.points.len(),
        both / fwd
    );
}
