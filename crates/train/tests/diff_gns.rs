//! GNS's differentiable rollouts (docs/design/gns.md, "Differentiable rollouts"): the
//! gradient of a 10-step rollout of a tiny GNS (latent 8, 2 blocks, wall particles as
//! graph nodes) w.r.t. every initial frame of positions (the history the velocities are
//! differences of), the boundary points and the weights, from the f64 CPU twin, against
//! central differences of the same f64 rollout (its graph rebuilt at every perturbed
//! state, as a rollout does); each dropped term fails the check; the f32 twin is near the
//! f64 one, and its forward is the engine's (`lf_sim::gns::cpu::step_cpu`).

mod common;

use common::diff::{Check, check_of, f32_boundary, rel_max, report, worst};
use lf_sim::gns::{Convention, Gns, GnsConfig, GnsState, cpu::step_cpu};
use lf_train::SplitMix64;
use lf_train::diff::{
    Boundary, DiffError, DifferentiableStep, Frames, GnsDroppedTerm, GnsStepCpu, GnsStepGpu,
    RolloutGrads, rollout_forward, rollout_gradient,
};

const STEPS: usize = 10;
const HISTORY: usize = 5;
const RADIUS: f32 = 0.08;

/// A tiny LagrangeBench GNS (2 linear layers per MLP) around the scene of [`tiny_scene`]:
/// latent 8, 2 blocks, an embedding of width 4, 5 velocities, radius 0.08, the walls at
/// x = 0 and y = −0.01 within a radius of the fluid's lowest and leftmost layers (their
/// distances unclamped there, clamped elsewhere), non-zero velocity and acceleration
/// means.
fn tiny_config() -> GnsConfig {
    let stats = [
        [5e-4, -1e-3, 0.0],
        [4e-3, 5e-3, 4e-3],
        [0.0, -1e-4, 2e-4],
        [2e-3, 2.5e-3, 2e-3],
    ];
    let bounds = [[0.0, 0.4], [-0.01, 0.5], [0.0, 0.4]];
    GnsConfig {
        latent: 8,
        blocks: 2,
        embedding: 4,
        history: HISTORY,
        ..GnsConfig::lagrangebench(RADIUS, bounds, stats)
    }
}

/// DeepMind's convention (the other displacement sign and concatenation order, 3 linear
/// layers per MLP), otherwise [`tiny_config`].
fn deepmind_config() -> GnsConfig {
    let c = tiny_config();
    GnsConfig {
        convention: Convention::DeepMind,
        displacement: lf_sim::gns::Displacement::SenderMinusReceiver,
        concat_order: lf_sim::gns::ConcatOrder::GraphNets,
        mlp_layers: 3,
        ..c
    }
}

/// A jittered 3×3×3 block of fluid (27 particles, 5 cm apart) just above a 4×4 patch of
/// wall points (6 cm apart, jittered), with a 6-frame history: a random velocity per
/// particle (±4 mm per frame) varied per frame by ±1 mm. In f32 values, so the f32 and
/// f64 twins start from the same state.
fn tiny_scene(seed: u64) -> (Boundary<f64>, Frames<f64>) {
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
            bn.push([0.0, 1.0, 0.0]);
        }
    }
    let mut x = Vec::new();
    let mut vel = Vec::new();
    for i in 0..3 {
        for j in 0..3 {
            for l in 0..3 {
                let at = |q: usize| 0.06 + 0.05 * q as f32;
                x.push([at(i) + u(0.008), at(j) - 0.02 + u(0.008), at(l) + u(0.008)]);
                vel.push([u(0.004), u(0.004), u(0.004)]);
            }
        }
    }
    let mut frames = vec![x];
    for _ in 0..HISTORY {
        let newest_first = frames.last().expect("a frame");
        let older = newest_first
            .iter()
            .zip(&vel)
            .map(|(p, v)| std::array::from_fn(|a| p[a] - (v[a] + u(0.001))))
            .collect();
        frames.push(older);
    }
    frames.reverse();
    (Boundary::of(&bp, &bn), Frames::of(&frames))
}

/// The scalar: random linear functionals of every state's newest positions (weight 0.1)
/// and of every frame of the final state (weight 1).
struct Objective {
    every: Vec<Vec<[f64; 3]>>,
    final_frames: Vec<Vec<[f64; 3]>>,
}

fn dot(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(a, b)| a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
        .sum()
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
            final_frames: (0..=HISTORY).map(|_| r(1.0)).collect(),
        }
    }

    /// `(ℓ_k, ∂ℓ_k/∂s_k)`.
    fn term(&self, k: usize, s: &Frames<f64>) -> Option<(f64, Frames<f64>)> {
        let n = s.n();
        let mut g = Frames {
            frames: vec![vec![[0.0; 3]; n]; HISTORY + 1],
        };
        g.frames[HISTORY] = self.every[k].clone();
        let mut l = dot(s.positions(), &self.every[k]);
        if k == STEPS {
            for (t, w) in self.final_frames.iter().enumerate() {
                l += dot(&s.frames[t], w);
                for (g, w) in g.frames[t].iter_mut().zip(w) {
                    for (g, w) in g.iter_mut().zip(w) {
                        *g += w;
                    }
                }
            }
        }
        Some((l, g))
    }

    /// The loss of `states` less that of `base` (a constant: the unperturbed rollout's),
    /// from the states' differences: the loss is linear in the states, and its rounding
    /// is then that of the differences, not of |L|.
    fn loss_from(&self, states: &[Frames<f64>], base: &[Frames<f64>]) -> f64 {
        states
            .iter()
            .zip(base)
            .enumerate()
            .map(|(k, (s, b))| {
                let d = Frames {
                    frames: s
                        .frames
                        .iter()
                        .zip(&b.frames)
                        .map(|(f, g)| {
                            f.iter()
                                .zip(g)
                                .map(|(p, q)| std::array::from_fn(|a| p[a] - q[a]))
                                .collect()
                        })
                        .collect(),
                };
                self.term(k, &d).expect("every state").0
            })
            .sum()
    }
}

/// The rollout's loss in f64 (forward only) less that of the rollout `base`.
fn loss_of(
    step: &mut GnsStepCpu<f64>,
    b: &Boundary<f64>,
    s0: &Frames<f64>,
    obj: &Objective,
    base: &[Frames<f64>],
) -> f64 {
    let states = rollout_forward(step, b, s0, STEPS).expect("rollout");
    obj.loss_from(&states, base)
}

fn grads(
    step: &mut GnsStepCpu<f64>,
    b: &Boundary<f64>,
    s0: &Frames<f64>,
    obj: &Objective,
) -> RolloutGrads<f64, Frames<f64>> {
    rollout_gradient(step, b, s0, STEPS, |k, s| obj.term(k, s))
        .expect("rollout gradient")
        .1
}

/// Central-difference steps: 1e-8 for the initial frames, 3e-7 for the boundary points
/// and normals, 3e-6 for the weights (`LF_DIFF_H` scales all three). The frames' step is
/// small because the rollout is sensitive to them (∂L/∂F ~ 300 against seeds of 1: a
/// perturbation grows through 10 steps and the velocity features divide it by σ_v ≈
/// 4e-3): the central difference's O(h²) error is 2.3e-7 at 3e-8 and 2.5e-8 at 1e-8, and
/// at 3e-7 some ReLU's kink falls inside the perturbation (the forward and backward
/// differences then each match the analytic gradient on their own side). The rounding
/// error, ≈ 1e-15/h, is ~1e-9 of the frames' gradients at 1e-8.
struct Steps {
    frames: f64,
    boundary: f64,
    weights: f64,
}

fn steps_h() -> Steps {
    let k = std::env::var("LF_DIFF_H")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.0);
    Steps {
        frames: 1e-8 * k,
        boundary: 3e-7 * k,
        weights: 3e-6 * k,
    }
}

/// Central differences of every entry of every initial frame (`frame t`), every
/// boundary point and normal, and of the `per_tensor` largest-gradient and `per_tensor`
/// random entries of each weight tensor, against `g`; only the fields in `only`, if
/// given (`"frames"`, `"boundary points"`, `"boundary normals"`, `"weights"`).
fn finite_differences(
    step: &GnsStepCpu<f64>,
    b: &Boundary<f64>,
    s0: &Frames<f64>,
    obj: &Objective,
    g: &RolloutGrads<f64, Frames<f64>>,
    per_tensor: usize,
    only: Option<&[&str]>,
) -> Vec<Check> {
    let mut step = step.clone();
    step.dropped = None;
    let h = steps_h();
    let base = rollout_forward(&mut step, b, s0, STEPS).expect("rollout");
    let wants = |f: &str| only.is_none_or(|o| o.contains(&f));
    let mut checks = Vec::new();
    if wants("frames") {
        for t in 0..=HISTORY {
            let mut pairs = Vec::new();
            for i in 0..s0.n() {
                for a in 0..3 {
                    let mut eval = |d: f64| {
                        let mut s = s0.clone();
                        s.frames[t][i][a] += d;
                        loss_of(&mut step, b, &s, obj, &base)
                    };
                    let num = (eval(h.frames) - eval(-h.frames)) / (2.0 * h.frames);
                    pairs.push((g.initial.frames[t][i][a], num));
                }
            }
            checks.push(check_of(format!("frame {t}"), &pairs));
        }
    }
    type Get = for<'a> fn(&'a mut Boundary<f64>) -> &'a mut Vec<[f64; 3]>;
    type Analytic<'a> = &'a dyn Fn(&RolloutGrads<f64, Frames<f64>>) -> &Vec<[f64; 3]>;
    let fields: [(&str, Get, Analytic); 2] = [
        ("boundary points", |b| &mut b.points, &|g| {
            &g.boundary_points
        }),
        ("boundary normals", |b| &mut b.normals, &|g| {
            &g.boundary_normals
        }),
    ];
    for (name, get, analytic) in fields {
        if !wants(name) {
            continue;
        }
        let mut pairs = Vec::new();
        for i in 0..b.points.len() {
            for a in 0..3 {
                let mut eval = |d: f64| {
                    let mut bb = b.clone();
                    get(&mut bb)[i][a] += d;
                    loss_of(&mut step, &bb, s0, obj, &base)
                };
                let num = (eval(h.boundary) - eval(-h.boundary)) / (2.0 * h.boundary);
                pairs.push((analytic(g)[i][a], num));
            }
        }
        checks.push(check_of(name.to_string(), &pairs));
    }
    if wants("weights") {
        let mut rng = SplitMix64::new(77);
        for (t, (name, len)) in step.parameters().iter().enumerate() {
            let mut order: Vec<usize> = (0..*len).collect();
            order.sort_by(|&a, &b| g.weights[t][b].abs().total_cmp(&g.weights[t][a].abs()));
            let mut entries: Vec<usize> = order[..per_tensor.min(*len)].to_vec();
            entries.extend((0..per_tensor).map(|_| (rng.next_u64() % *len as u64) as usize));
            let mut pairs = Vec::new();
            for e in entries {
                let mut eval = |d: f64| {
                    let orig = step.param_mut(name)[e];
                    step.param_mut(name)[e] = orig + d;
                    let l = loss_of(&mut step, b, s0, obj, &base);
                    step.param_mut(name)[e] = orig;
                    l
                };
                let num = (eval(h.weights) - eval(-h.weights)) / (2.0 * h.weights);
                pairs.push((g.weights[t][e], num));
            }
            checks.push(check_of(name.clone(), &pairs));
        }
    }
    checks
}

/// The edges of the scene's initial state: fluid–fluid, fluid–wall and wall–wall pairs
/// all present, and some wall distances unclamped (else the test would not reach those
/// terms).
#[test]
fn scene_reaches_every_term() {
    let (b, s0) = tiny_scene(11);
    let c = tiny_config();
    let x = s0.positions();
    let r2 = (RADIUS * RADIUS) as f64;
    let near =
        |p: &[f64; 3], q: &[f64; 3]| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>() <= r2;
    let ff = x
        .iter()
        .enumerate()
        .any(|(i, p)| x.iter().enumerate().any(|(j, q)| i != j && near(p, q)));
    let fw = x.iter().any(|p| b.points.iter().any(|q| near(p, q)));
    let ww = b.points.iter().enumerate().any(|(i, p)| {
        b.points
            .iter()
            .enumerate()
            .any(|(j, q)| i != j && near(p, q))
    });
    let unclamped = x
        .iter()
        .any(|p| (0..3).any(|a| (p[a] - c.bounds[a][0] as f64) < c.radius as f64));
    assert!(ff && fw && ww && unclamped, "{ff} {fw} {ww} {unclamped}");
}

/// The f64 twin's gradient of a 10-step rollout against central differences: every
/// tensor (every initial frame, the boundary points and normals, each weight tensor)
/// within 1e-6 (docs/design/gns.md, "Differentiable rollouts").
#[test]
fn rollout_gradient_matches_central_differences() {
    let gns = Gns::seeded(tiny_config(), 3);
    let (b, s0) = tiny_scene(11);
    let obj = Objective::new(s0.n(), 5);
    let mut step = GnsStepCpu::<f64>::new(&gns);
    let t = std::time::Instant::now();
    let g = grads(&mut step, &b, &s0, &obj);
    eprintln!("gradient: {:.3} s", t.elapsed().as_secs_f64());
    let checks = finite_differences(&step, &b, &s0, &obj, &g, 3, None);
    eprintln!("with differences: {:.3} s", t.elapsed().as_secs_f64());
    report("twin vs differences", &checks);
    let w = worst(&checks);
    assert!(w.err < 1e-6, "{}: relative error {:.2e}", w.name, w.err);
    // Every tensor is reached: a non-zero gradient everywhere but the normals (GNS does
    // not read them) and the embedding rows of types absent from the scene.
    for c in &checks {
        let zero = c.name == "boundary normals";
        assert_eq!(c.scale == 0.0, zero, "{}: scale {:.2e}", c.name, c.scale);
    }
}

/// DeepMind's convention (the other sign of the displacement, graph_nets' concatenation
/// order, 3 linear layers per MLP), and the walls measured to the boundary's bounding box
/// (`bounds_from_boundary`, its gradient into the extreme points) without wall nodes:
/// the frames, the boundary points and the weights within 1e-6.
#[test]
fn other_conventions_match_central_differences() {
    let (b, s0) = tiny_scene(11);
    let obj = Objective::new(s0.n(), 5);
    let boxed = GnsConfig {
        wall_particles: false,
        bounds_from_boundary: true,
        ..tiny_config()
    };
    for (what, cfg) in [("deepmind", deepmind_config()), ("bounding box", boxed)] {
        let mut step = GnsStepCpu::<f64>::new(&Gns::seeded(cfg, 4));
        let g = grads(&mut step, &b, &s0, &obj);
        let checks = finite_differences(
            &step,
            &b,
            &s0,
            &obj,
            &g,
            2,
            Some(&["frames", "boundary points", "weights"]),
        );
        report(what, &checks);
        let w = worst(&checks);
        assert!(
            w.err < 1e-6,
            "{what}: {}: relative error {:.2e}",
            w.name,
            w.err
        );
        let bp = checks
            .iter()
            .find(|c| c.name == "boundary points")
            .expect("checked");
        assert!(bp.scale > 0.0, "{what}: the boundary points do not enter");
    }
}

/// Each dropped term moves some initial frame's gradient far outside the bound: the
/// check can fail.
#[test]
fn dropped_terms_fail_the_check() {
    let gns = Gns::seeded(tiny_config(), 3);
    let (b, s0) = tiny_scene(11);
    let obj = Objective::new(s0.n(), 5);
    for term in [
        GnsDroppedTerm::EdgePositions,
        GnsDroppedTerm::VelocityHistory,
        GnsDroppedTerm::WallDistances,
    ] {
        let mut step = GnsStepCpu::<f64>::new(&gns);
        step.dropped = Some(term);
        let g = grads(&mut step, &b, &s0, &obj);
        let checks = finite_differences(&step, &b, &s0, &obj, &g, 0, Some(&["frames"]));
        report(&format!("{term:?} dropped"), &checks);
        let w = worst(&checks);
        assert!(
            w.err > 1e-2,
            "without {term:?} the worst error is only {:.2e}",
            w.err
        );
    }
}

fn f32_frames(s: &Frames<f64>) -> Frames<f32> {
    Frames {
        frames: s
            .frames
            .iter()
            .map(|f| f.iter().map(|p| p.map(|x| x as f32)).collect())
            .collect(),
    }
}

/// The f32 twin's forward is the engine's CPU twin (`step_cpu`, the same function
/// summed in other orders) at every state of a rollout, each step from the same input;
/// the differences are measured against the step's acceleration term `x' − 2x_h + x_{h−1}`
/// (what the network contributes), so that a wrong network shows at its own scale.
#[test]
fn forward_is_the_engines() {
    let cfg = tiny_config();
    let gns = Gns::seeded(cfg.clone(), 3);
    let (b, s0) = tiny_scene(11);
    let (b32, s32) = (f32_boundary(&b), f32_frames(&s0));
    let mut step = GnsStepCpu::<f32>::new(&gns);
    let mut step64 = GnsStepCpu::<f64>::new(&gns);
    let ours = rollout_forward(&mut step, &b32, &s32, STEPS).expect("rollout");
    let (mut worst_engine, mut worst_f64) = (0.0f64, 0.0f64);
    for k in 1..=STEPS {
        let input = &ours[k - 1];
        let state = GnsState {
            frames: input.frames.clone(),
            boundary: cfg.nodes_of(&b32.points),
        };
        let engine = step_cpu(&gns, &state);
        let exact = step64
            .forward(&b, &Frames::of(&input.frames))
            .expect("step");
        let (xh, xp) = (&input.frames[HISTORY], &input.frames[HISTORY - 1]);
        // The acceleration term's scale, from the exact step.
        let mut scale = 0.0f64;
        for i in 0..input.n() {
            for a in 0..3 {
                let acc = exact.frames[HISTORY][i][a] - 2.0 * xh[i][a] as f64 + xp[i][a] as f64;
                scale = scale.max(acc.abs());
            }
        }
        let newest = |f: &[[f32; 3]]| f.iter().flatten().map(|&x| x as f64).collect::<Vec<_>>();
        let (o, e) = (newest(&ours[k].frames[HISTORY]), newest(engine.positions()));
        let x = exact.frames[HISTORY].iter().flatten().copied();
        let d = |a: &[f64], b: &[f64]| {
            a.iter()
                .zip(b)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        };
        worst_engine = worst_engine.max(d(&o, &e) / scale);
        worst_f64 = worst_f64.max(d(&o, &x.collect::<Vec<_>>()) / scale);
        // The shifted frames are the input's, bit for bit.
        assert_eq!(&ours[k].frames[..HISTORY], &engine.frames[..HISTORY]);
    }
    eprintln!(
        "per step, relative to the acceleration term: f32 twin vs step_cpu {worst_engine:.2e}, \
         f32 twin vs f64 twin {worst_f64:.2e}"
    );
    // Positions ~0.2 (f32 ulp 1.5e-8) against an acceleration term ~2e-3: a few ulps.
    assert!(
        worst_engine < 3e-5,
        "f32 twin vs step_cpu: {worst_engine:.2e}"
    );
    assert!(worst_f64 < 3e-5, "f32 twin vs f64 twin: {worst_f64:.2e}");
}

/// The rollout gradient of an f32 step (the f32 twin, the GPU) from the f64 scene.
fn f32_grads<S: DifferentiableStep<T = f32, State = Frames<f32>>>(
    step: &mut S,
    b: &Boundary<f64>,
    s0: &Frames<f64>,
    obj: &Objective,
) -> RolloutGrads<f32, Frames<f32>> {
    let (b32, s32) = (f32_boundary(b), f32_frames(s0));
    rollout_gradient(step, &b32, &s32, STEPS, |k, s: &Frames<f32>| {
        let s64 = Frames {
            frames: s
                .frames
                .iter()
                .map(|f| f.iter().map(|p| p.map(f64::from)).collect())
                .collect(),
        };
        obj.term(k, &s64).map(|(l, g)| (l as f32, f32_frames(&g)))
    })
    .expect("rollout gradient")
    .1
}

/// Every tensor of an f32 rollout gradient against the f64 twin's.
fn compare_f32(
    what: &str,
    g: &RolloutGrads<f32, Frames<f32>>,
    want: &RolloutGrads<f64, Frames<f64>>,
    names: &[(String, usize)],
) -> Vec<Check> {
    let p3 = |v: &[[f32; 3]]| v.iter().flatten().map(|&x| x as f64).collect::<Vec<_>>();
    let q3 = |v: &[[f64; 3]]| v.iter().flatten().copied().collect::<Vec<_>>();
    let mut checks = Vec::new();
    let mut push = |name: String, a: Vec<f64>, b: Vec<f64>| {
        let scale = b.iter().map(|x| x.abs()).fold(0.0, f64::max);
        let err = rel_max(a.into_iter(), b.into_iter());
        checks.push(Check { name, err, scale });
    };
    for t in 0..=HISTORY {
        push(
            format!("frame {t}"),
            p3(&g.initial.frames[t]),
            q3(&want.initial.frames[t]),
        );
    }
    push(
        "boundary points".into(),
        p3(&g.boundary_points),
        q3(&want.boundary_points),
    );
    for (t, (name, _)) in names.iter().enumerate() {
        push(
            name.clone(),
            g.weights[t].iter().map(|&x| x as f64).collect(),
            want.weights[t].clone(),
        );
    }
    report(what, &checks);
    checks
}

/// f32 rounding through a sensitive rollout (∂L/∂F ~ 300 against seeds of 1; the f32
/// forward drifts from the f64 one by a few ulps of the acceleration term a step,
/// `forward_is_the_engines`): the f32 twin is 7.7e-5 off the f64 twin at worst
/// (2026-12-24); allow 4× that.
const F32_BOUND: f64 = 3e-4;

/// The f32 twin's rollout gradient against the f64 twin's, every tensor (the same
/// function in f32: the floor the GPU's gradient is held to).
#[test]
fn f32_twin_is_near_f64() {
    let gns = Gns::seeded(tiny_config(), 3);
    let (b, s0) = tiny_scene(11);
    let obj = Objective::new(s0.n(), 5);
    let mut twin = GnsStepCpu::<f64>::new(&gns);
    let want = grads(&mut twin, &b, &s0, &obj);
    let mut step = GnsStepCpu::<f32>::new(&gns);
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

/// The GPU step's rollout gradient (the engine's GPU step and backward, the position
/// terms on the host) against the f64 twin's, beside the f32 twin's, for LagrangeBench's
/// and DeepMind's conventions and the bounding-box walls without wall nodes; the same
/// bits when run twice; its final state near the f64 twin's as the f32 twin's is.
#[test]
fn gpu_rollout_gradient_matches_twin() {
    let gpu = lf_test_support::gpu();
    let (b, s0) = tiny_scene(11);
    let obj = Objective::new(s0.n(), 5);
    let boxed = GnsConfig {
        wall_particles: false,
        bounds_from_boundary: true,
        ..tiny_config()
    };
    let configs = [
        ("lagrangebench", tiny_config(), 3),
        ("deepmind", deepmind_config(), 4),
        ("bounding box", boxed, 4),
    ];
    for (k, (what, cfg, seed)) in configs.into_iter().enumerate() {
        let gns = Gns::seeded(cfg, seed);
        let mut twin = GnsStepCpu::<f64>::new(&gns);
        let want = grads(&mut twin, &b, &s0, &obj);
        let names = twin.parameters();
        let mut cpu32 = GnsStepCpu::<f32>::new(&gns);
        let floor = compare_f32(
            &format!("{what}: f32 twin vs f64 twin"),
            &f32_grads(&mut cpu32, &b, &s0, &obj),
            &want,
            &names,
        );
        let mut step = GnsStepGpu::new(&gpu, &gns);
        assert_eq!(step.parameters(), names);
        let t = std::time::Instant::now();
        let g = f32_grads(&mut step, &b, &s0, &obj);
        let secs = t.elapsed().as_secs_f64();
        let checks = compare_f32(&format!("{what}: GPU vs f64 twin"), &g, &want, &names);
        let (wf, wg) = (worst(&floor), worst(&checks));
        eprintln!(
            "{what}: GPU rollout gradient {secs:.3} s; worst: f32 twin {} {:.2e}, GPU {} {:.2e}",
            wf.name, wf.err, wg.name, wg.err
        );
        assert!(
            wg.err < F32_BOUND,
            "{what}: GPU {}: relative error {:.2e}",
            wg.name,
            wg.err
        );
        if k > 0 {
            continue;
        }
        assert_eq!(
            f32_grads(&mut step, &b, &s0, &obj),
            g,
            "GPU gradient not deterministic"
        );
        let (b32, s32) = (f32_boundary(&b), f32_frames(&s0));
        let s_64 = rollout_forward(&mut twin, &b, &s0, STEPS).expect("rollout");
        let final_err = |s: &Frames<f32>| {
            rel_max(
                s.frames.iter().flatten().flatten().map(|&x| x as f64),
                s_64[STEPS].frames.iter().flatten().flatten().copied(),
            )
        };
        let fg = final_err(&rollout_forward(&mut step, &b32, &s32, STEPS).expect("rollout")[STEPS]);
        let fc =
            final_err(&rollout_forward(&mut cpu32, &b32, &s32, STEPS).expect("rollout")[STEPS]);
        eprintln!("final frames vs the f64 twin: GPU {fg:.2e}, f32 twin {fc:.2e}");
        // f32 rounding amplified through 10 steps (the f32 twin's own drift): 4× it.
        assert!(
            fg < 4.0 * fc.max(1e-7),
            "final frames: GPU {fg:.2e}, f32 twin {fc:.2e}"
        );
    }
}

/// Inconsistent inputs are refused with a clear error.
#[test]
fn bad_input_is_refused() {
    let gns = Gns::seeded(tiny_config(), 3);
    let (b, s0) = tiny_scene(11);
    let mut step = GnsStepCpu::<f64>::new(&gns);
    let mut short = s0.clone();
    short.frames.remove(0);
    let e = step.forward(&b, &short).expect_err("a frame short");
    assert!(matches!(e, DiffError::Shape(_)));
    assert!(e.to_string().contains("5 frames"), "{e}");
    let mut ragged = s0.clone();
    ragged.frames[2].pop();
    let e = step.forward(&b, &ragged).expect_err("a particle short");
    assert!(e.to_string().contains("27 and 26"), "{e}");
    let g = Frames {
        frames: vec![vec![[0.0; 3]; 26]; HISTORY + 1],
    };
    let e = step.backward(&b, &s0, &g).expect_err("a gradient short");
    assert!(e.to_string().contains("output gradient"), "{e}");
}
