//! Training DMCF's network (docs/design/dmcf.md, "Training"): its loss and the CPU twin of
//! one training sample, an unroll of a window of steps from a ground-truth state with the
//! loss on every step, and its gradient with respect to every parameter. As in DMCF's
//! TensorFlow code (and the CConv paper's Open3D op), the gradient flows through values
//! (positions and velocities from step to step) but not through the geometry: each step's
//! neighbour lists, lattices and boundary window are held fixed.
//!
//! Per step `ℓ = 128 · mean_i(exp(−0.025·n_i) · sqrt(‖x'_i − gt_i‖² + 1e−9))`, n_i the
//! fluid neighbours of fluid particle i in the fluid conv's search (self included); per
//! sample `L = Σ_t w_t ℓ_t / Σ_t w_t` with the window's weights `w_t` (1, or DMCF's blend
//! ramping a longer window in).

use std::collections::BTreeMap;

use lf_sim::dmcf::backward::backward_step_cpu;
use lf_sim::dmcf::cpu::{
    FLUID, Geometry, NetworkTrace, boundary_window, input_features, network_masked_cpu,
};
use lf_sim::dmcf::{DT, Dmcf, EXTENTS, OUT_SCALE, advect_cpu};

use crate::loss::LOSS_CHUNK;
use crate::loss::chunked_sum_cpu;

/// The loss's scale (`fac`).
pub const LOSS_SCALE: f32 = 128.0;
/// `neighbor_scale`: a particle's weight is `exp(−0.025·n)`.
pub const NEIGHBOR_SCALE: f32 = 0.025;
const EPS: f32 = 1e-9;

/// `exp(−0.025·n)` in f32.
pub fn importance(n: f32) -> f32 {
    (-NEIGHBOR_SCALE * n).exp()
}

fn d2(p: &[f32; 3], g: &[f32; 3]) -> ([f32; 3], f32) {
    let d = [p[0] - g[0], p[1] - g[1], p[2] - g[2]];
    (d, (d[0] * d[0] + d[1] * d[1]) + d[2] * d[2])
}

/// One step's loss ℓ (the mean summed in the engine's chunked order).
pub fn step_loss_cpu(pred: &[[f32; 3]], gt: &[[f32; 3]], n: &[f32]) -> f32 {
    assert!(!pred.is_empty(), "the mean of no particles");
    let terms: Vec<f32> = pred
        .iter()
        .zip(gt)
        .zip(n)
        .map(|((p, g), &n)| importance(n) * (d2(p, g).1 + EPS).sqrt())
        .collect();
    LOSS_SCALE * chunked_sum_cpu(&terms, LOSS_CHUNK) / pred.len() as f32
}

/// `∂(upstream·ℓ)/∂pred`: `(128·upstream/N)·w_i·d/sqrt(d² + ε)`.
pub fn step_loss_grad_cpu(
    pred: &[[f32; 3]],
    gt: &[[f32; 3]],
    n: &[f32],
    upstream: f32,
) -> Vec<[f32; 3]> {
    let scale = LOSS_SCALE * upstream / pred.len() as f32;
    pred.iter()
        .zip(gt)
        .zip(n)
        .map(|((p, g), &n)| {
            let (d, d2) = d2(p, g);
            let c = scale * importance(n) / (d2 + EPS).sqrt();
            d.map(|x| c * x)
        })
        .collect()
}

/// What one step holds fixed when differentiated or re-run for a check: its geometry, the
/// kept boundary's features and (for checks) its ReLU patterns.
#[derive(Clone, Debug)]
pub struct Frozen {
    pub geometry: Geometry,
    pub f_bound: Vec<f32>,
    pub masks: NetworkTrace,
}

/// One unrolled step's values for the backward.
struct Step {
    f_fluid: Vec<f32>,
    frozen: Frozen,
}

/// A training sample's loss, every parameter's gradient and each step's fixed part.
pub struct SampleCpu {
    pub loss: f32,
    pub grads: BTreeMap<String, Vec<f32>>,
    /// The loss's gradient with respect to the initial state (geometry held fixed).
    pub grad_x0: Vec<[f32; 3]>,
    pub grad_v0: Vec<[f32; 3]>,
    pub steps: Vec<Frozen>,
}

/// The scene a sample rolls out in: the static boundary.
#[derive(Clone, Copy)]
pub struct Boundary<'a> {
    pub positions: &'a [[f32; 3]],
    pub normals: &'a [[f32; 3]],
}

/// The unroll from `(x0, v0)` over `targets.len()` steps, each step's loss weighted by
/// `weights`, and its gradient. With `frozen`, each step reuses that step's geometry and
/// ReLU patterns (checks of the gradient); without, it finds its own.
pub fn sample_cpu(
    w: &Dmcf,
    boundary: Boundary<'_>,
    state: (&[[f32; 3]], &[[f32; 3]]),
    targets: &[Vec<[f32; 3]>],
    weights: &[f32],
    frozen: Option<&[Frozen]>,
) -> SampleCpu {
    assert_eq!(targets.len(), weights.len(), "one weight per unrolled step");
    let loss = |t: usize, pred: &[[f32; 3]], n: &[f32]| {
        let l = step_loss_cpu(pred, &targets[t], n);
        (l, step_loss_grad_cpu(pred, &targets[t], n, 1.0))
    };
    unroll_cpu(w, boundary, state, weights, &loss, frozen)
}

/// A step's loss: `(t, x'_t, n_t)` → `(ℓ_t, ∂ℓ_t/∂x'_t)`.
pub type StepLossFn<'a> = dyn Fn(usize, &[[f32; 3]], &[f32]) -> (f32, Vec<[f32; 3]>) + 'a;

/// [`sample_cpu`] with any per-step loss (checks use a linear one).
pub fn unroll_cpu(
    w: &Dmcf,
    boundary: Boundary<'_>,
    (x0, v0): (&[[f32; 3]], &[[f32; 3]]),
    weights: &[f32],
    step_loss: &StepLossFn<'_>,
    frozen: Option<&[Frozen]>,
) -> SampleCpu {
    let total: f32 = weights.iter().sum();
    let (mut x, mut v) = (x0.to_vec(), v0.to_vec());
    let mut steps = Vec::with_capacity(weights.len());
    let mut loss = 0.0f32;
    let mut step_grads = Vec::with_capacity(weights.len());
    for t in 0..weights.len() {
        let (x_star, v_star) = advect_cpu(&x, &v);
        let fixed = match frozen {
            Some(f) => f[t].clone(),
            None => {
                let kept = boundary_window(&x_star, boundary.positions);
                let pick = |p: &[[f32; 3]]| -> Vec<[f32; 3]> {
                    kept.iter().map(|&i| p[i as usize]).collect()
                };
                let geometry = Geometry::new(&x_star, &pick(boundary.positions));
                let f_bound = input_features(&[], &pick(boundary.normals)).1;
                let masks = NetworkTrace {
                    layers: Vec::new(),
                    ascc: Vec::new(),
                };
                Frozen {
                    geometry,
                    f_bound,
                    masks,
                }
            }
        };
        let f_fluid = input_features(&v_star, &[]).0;
        let masks = frozen.map(|_| &fixed.masks);
        let net = network_masked_cpu(w, &fixed.geometry, &f_fluid, &fixed.f_bound, masks);
        let x_new: Vec<[f32; 3]> = (0..x.len())
            .map(|i| std::array::from_fn(|k| x_star[i][k] + OUT_SCALE * net.ascc[3 * i + k]))
            .collect();
        let v_new = x_new
            .iter()
            .zip(&x)
            .map(|(x1, x0)| std::array::from_fn(|k| (x1[k] - x0[k]) / DT))
            .collect();
        let fluid = fixed.geometry.list(FLUID, 0, 0.5 * EXTENTS[0], false);
        let n: Vec<f32> = (0..x.len())
            .map(|i| fluid.neighbors(i).len() as f32)
            .collect();
        let (l, g) = step_loss(t, &x_new, &n);
        loss += weights[t] * l;
        step_grads.push(g);
        let frozen_step = Frozen {
            masks: if frozen.is_some() {
                fixed.masks.clone()
            } else {
                net
            },
            ..fixed
        };
        steps.push(Step {
            f_fluid,
            frozen: frozen_step,
        });
        (x, v) = (x_new, v_new);
    }

    // Backward, last step first. x' = x* + s·o(v*), x* = x + dt·v*, v* = v + dt·g and
    // v' = (x' − x)/dt: the effective gradient on x' is gx' + gv'/dt.
    let mut grads: BTreeMap<String, Vec<f32>> = BTreeMap::new();
    let n_fluid = x0.len();
    let (mut gx, mut gv) = (vec![[0.0f32; 3]; n_fluid], vec![[0.0f32; 3]; n_fluid]);
    for (t, s) in steps.iter().enumerate().rev() {
        let u = weights[t] / total;
        let gl = &step_grads[t];
        let ge: Vec<[f32; 3]> = (0..n_fluid)
            .map(|i| std::array::from_fn(|k| gx[i][k] + u * gl[i][k] + gv[i][k] / DT))
            .collect();
        let f = &s.frozen;
        let b = backward_step_cpu(w, &f.geometry, (&s.f_fluid, &f.f_bound), &f.masks, &ge);
        for (name, g) in b.params {
            match grads.get_mut(&name) {
                Some(acc) => acc.iter_mut().zip(&g).for_each(|(a, g)| *a += g),
                None => {
                    grads.insert(name, g);
                }
            }
        }
        for i in 0..n_fluid {
            for k in 0..3 {
                let g_star = DT * ge[i][k] + b.v_star[i][k];
                gx[i][k] = ge[i][k] - gv[i][k] / DT;
                gv[i][k] = g_star;
            }
        }
    }
    SampleCpu {
        loss: loss / total,
        grads,
        grad_x0: gx,
        grad_v0: gv,
        steps: steps.into_iter().map(|s| s.frozen).collect(),
    }
}
