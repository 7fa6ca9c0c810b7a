//! The paper's CConv network step as a [`DifferentiableStep`] on the CPU, generic over
//! f32 and f64 (docs/design/cconv.md, "One network step", "Differentiable rollouts").
//!
//! Forward, as `lf_sim::cpu::forward_step_cpu`: `v* = v + dt·g`,
//! `x* = x + (dt·(v* + v))/2`, lists at x* (fluid → fluid without self, boundary →
//! fluid), `F0 = [1, v*]`, `h0 = [conv0_obstacle(n_b; b → x*), conv0_fluid(F0; x* → x*),
//! dense0_fluid(F0)]`, `h_i = conv_i(relu h_{i−1}) + dense_i(relu h_{i−1}) [+ h_{i−1}]`,
//! `x' = x* + h_L/128`, `v' = (x' − x)/dt`.
//!
//! Backward from `(gx', gv')`, the adjoint of each line in reverse:
//! * `v' = (x' − x)/dt`: `ḡx' = gx' + gv'/dt`, `gx = −gv'/dt`;
//! * `x' = x* + h_L/128`: `gx* = ḡx'`, `gh_L = ḡx'/128`;
//! * each later layer: the conv's and the dense layer's feature, kernel and bias
//!   gradients, the ReLU mask, the residual, and the conv's **position gradients** at its
//!   input and output points (both x*) into `gx*`;
//! * the first layer: the obstacle conv's gradients w.r.t. the boundary points (its
//!   inputs), the normals (its features) and x* (its outputs); the fluid conv's w.r.t.
//!   `F0` and x* (both ends); the dense layer's w.r.t. `F0`;
//! * `F0 = [1, v*]`: `gv* = gF0[:, 1..4]`;
//! * `x* = x + (dt·(v* + v))/2`: `gx += gx*`, `gv* += (dt/2)·gx*`, `gv += (dt/2)·gx*`;
//! * `v* = v + dt·g`: `gv += gv*`.
//!
//! The neighbour lists are those of the forward at x*, fixed in the backward; the window
//! vanishes at the radius with its derivative, so the rollout is continuously
//! differentiable across a pair entering or leaving a list.

use lf_grid::Csr;
use lf_nn::cpu::{Real, cconv_forward_generic_cpu, cconv_grad_positions_cpu};
use lf_sim::{NetworkConfig, Weights, conv_options};

use super::layers_cpu::{
    conv_backward_generic_cpu, dense_backward_generic_cpu, dense_generic_cpu, neighbors_generic_cpu,
};
use super::state::add3;
use super::{Boundary, DiffError, DifferentiableStep, State, StepGrads, check_conv_options};

/// A term of the backward left out on purpose, so that a test can show that the
/// finite-difference check fails without it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DroppedTerm {
    /// Every conv's position gradients (the geometry frozen, as in the paper's training).
    Positions,
    /// The integrator's `(dt/2)·gx*` into `∂L/∂v` and `∂L/∂v*`.
    IntegratorDt,
}

/// The paper's network step in `T`, its parameters held in `T` (in
/// `NetworkConfig::parameter_shapes` order).
#[derive(Clone, Debug)]
pub struct CConvStepCpu<T> {
    pub config: NetworkConfig,
    /// `(name, tensor)` in `parameter_shapes` order; tests perturb them in place.
    pub params: Vec<(String, Vec<T>)>,
    /// A backward term to leave out (`None`: the whole gradient).
    pub dropped: Option<DroppedTerm>,
}

/// One step's forward with what its backward needs.
struct Trace<T> {
    x_star: Vec<[T; 3]>,
    feat0: Vec<T>,
    ff: Csr,
    bf: Csr,
    /// `h0`, then every later layer's output.
    h: Vec<Vec<T>>,
    out: State<T>,
}

fn relu<T: Real>(h: &[T]) -> Vec<T> {
    h.iter()
        .map(|&x| if x > T::zero() { x } else { T::zero() })
        .collect()
}

fn flat<T: Copy>(p: &[[T; 3]]) -> Vec<T> {
    p.iter().flatten().copied().collect()
}

impl<T: Real> CConvStepCpu<T> {
    /// The step of `w`'s network with its weights converted to `T`; refuses conv options
    /// other than the paper's ([`check_conv_options`]).
    pub fn new(w: &Weights) -> Result<Self, DiffError> {
        let cfg = &w.config;
        check_options(cfg)?;
        let params = cfg
            .parameter_shapes()
            .into_iter()
            .map(|(name, _)| {
                let t = w.get(&name).iter().map(|&v| T::of(v)).collect();
                (name, t)
            })
            .collect();
        Ok(Self {
            config: cfg.clone(),
            params,
            dropped: None,
        })
    }

    fn get(&self, name: &str) -> &[T] {
        &self
            .params
            .iter()
            .find(|p| p.0 == name)
            .unwrap_or_else(|| panic!("no parameter `{name}`"))
            .1
    }

    /// The parameter tensor `name`, for perturbation.
    pub fn param_mut(&mut self, name: &str) -> &mut Vec<T> {
        &mut self
            .params
            .iter_mut()
            .find(|p| p.0 == name)
            .unwrap_or_else(|| panic!("no parameter `{name}`"))
            .1
    }

    fn trace(&self, b: &Boundary<T>, s: &State<T>) -> Result<Trace<T>, DiffError> {
        check_shapes(b, s)?;
        let cfg = &self.config;
        let ch = &cfg.layer_channels;
        let n = s.n();
        let dt = T::of(cfg.dt);
        let g = cfg.gravity.map(T::of);
        let two = T::of(2.0);
        let mut x_star = Vec::with_capacity(n);
        let mut feat0 = Vec::with_capacity(4 * n);
        for (x, v) in s.x.iter().zip(&s.v) {
            let vs: [T; 3] = std::array::from_fn(|a| v[a] + dt * g[a]);
            x_star.push(std::array::from_fn(|a| x[a] + (dt * (vs[a] + v[a])) / two));
            feat0.extend([T::one(), vs[0], vs[1], vs[2]]);
        }
        let radius = cfg.radius();
        let ff = neighbors_generic_cpu(&x_star, &x_star, radius, true);
        let bf = neighbors_generic_cpu(&b.points, &x_star, radius, true);
        let normals = flat(&b.normals);
        let conv = |name: &str, cin, cout, inp: &[[T; 3]], feat: &[T], csr: &Csr| {
            cconv_forward_generic_cpu(
                &conv_options(cfg, cin, cout),
                inp,
                feat,
                &x_star,
                csr,
                self.get(&format!("{name}.kernel")),
                self.get(&format!("{name}.bias")),
            )
        };
        let dense = |name: &str, cin, cout, feat: &[T]| {
            dense_generic_cpu(
                feat,
                self.get(&format!("{name}.weight")),
                self.get(&format!("{name}.bias")),
                cin,
                cout,
            )
        };
        let c0 = ch[0];
        let obstacle = conv("conv0_obstacle", 3, c0, &b.points, &normals, &bf);
        let fluid = conv("conv0_fluid", 4, c0, &x_star, &feat0, &ff);
        let d0 = dense("dense0_fluid", 4, c0, &feat0);
        let mut h0 = Vec::with_capacity(3 * c0 * n);
        for i in 0..n {
            for br in [&obstacle, &fluid, &d0] {
                h0.extend_from_slice(&br[i * c0..(i + 1) * c0]);
            }
        }
        let mut h = vec![h0];
        let mut cin = 3 * c0;
        for (i, &cout) in ch.iter().enumerate().skip(1) {
            let prev = h.last().expect("h0");
            let r = relu(prev);
            let c = conv(&format!("conv{i}"), cin, cout, &x_star, &r, &ff);
            let d = dense(&format!("dense{i}"), cin, cout, &r);
            let mut next: Vec<T> = c.iter().zip(&d).map(|(&a, &b)| a + b).collect();
            if cin == cout {
                next.iter_mut().zip(prev).for_each(|(y, &x)| *y = *y + x);
            }
            h.push(next);
            cin = cout;
        }
        let hl = h.last().expect("h_L");
        let inv128 = T::of(1.0 / 128.0);
        let mut out = State::zeros(n);
        for i in 0..n {
            for a in 0..3 {
                let xn = x_star[i][a] + hl[3 * i + a] * inv128;
                out.x[i][a] = xn;
                out.v[i][a] = (xn - s.x[i][a]) / dt;
            }
        }
        Ok(Trace {
            x_star,
            feat0,
            ff,
            bf,
            h,
            out,
        })
    }
}

pub(crate) fn check_options(cfg: &NetworkConfig) -> Result<(), DiffError> {
    let ch = &cfg.layer_channels;
    if ch.len() < 2 || *ch.last().expect("layers") != 3 {
        return Err(DiffError::Shape(format!(
            "layer_channels {ch:?}: the network must end in 3 channels (Δx)"
        )));
    }
    check_conv_options("conv0_fluid", &conv_options(cfg, 4, ch[0]))?;
    check_conv_options("conv0_obstacle", &conv_options(cfg, 3, ch[0]))?;
    let mut cin = 3 * ch[0];
    for (i, &cout) in ch.iter().enumerate().skip(1) {
        check_conv_options(&format!("conv{i}"), &conv_options(cfg, cin, cout))?;
        cin = cout;
    }
    Ok(())
}

/// An output gradient of the state's shape: `n` particles' positions and velocities.
pub(crate) fn check_grad_out<T>(grad_out: &State<T>, n: usize) -> Result<(), DiffError> {
    if grad_out.x.len() != n || grad_out.v.len() != n {
        return Err(DiffError::Shape(format!(
            "output gradient of {} positions and {} velocities for a state of {n}",
            grad_out.x.len(),
            grad_out.v.len()
        )));
    }
    Ok(())
}

pub(crate) fn check_shapes<T>(b: &Boundary<T>, s: &State<T>) -> Result<(), DiffError> {
    if s.x.len() != s.v.len() {
        return Err(DiffError::Shape(format!(
            "{} positions but {} velocities",
            s.x.len(),
            s.v.len()
        )));
    }
    if b.points.len() != b.normals.len() {
        return Err(DiffError::Shape(format!(
            "{} boundary points but {} normals",
            b.points.len(),
            b.normals.len()
        )));
    }
    Ok(())
}

impl<T: Real> DifferentiableStep for CConvStepCpu<T> {
    type T = T;
    type State = State<T>;

    fn parameters(&self) -> Vec<(String, usize)> {
        self.params
            .iter()
            .map(|(n, t)| (n.clone(), t.len()))
            .collect()
    }

    fn forward(&mut self, b: &Boundary<T>, s: &State<T>) -> Result<State<T>, DiffError> {
        Ok(self.trace(b, s)?.out)
    }

    fn backward(
        &mut self,
        b: &Boundary<T>,
        s: &State<T>,
        grad_out: &State<T>,
    ) -> Result<StepGrads<T>, DiffError> {
        let t = self.trace(b, s)?;
        let cfg = &self.config;
        let ch = &cfg.layer_channels;
        let n = s.n();
        check_grad_out(grad_out, n)?;
        let positions = self.dropped != Some(DroppedTerm::Positions);
        let dt = T::of(cfg.dt);
        let inv128 = T::of(1.0 / 128.0);
        let mut weights: Vec<Vec<T>> = self
            .params
            .iter()
            .map(|(_, p)| vec![T::zero(); p.len()])
            .collect();
        let index = |name: &str| {
            self.params
                .iter()
                .position(|p| p.0 == name)
                .expect("a parameter")
        };
        let mut add = |name: &str, g: &[T]| {
            let w = &mut weights[index(name)];
            w.iter_mut().zip(g).for_each(|(a, &b)| *a = *a + b);
        };
        // Correction: x' = x* + h_L/128, v' = (x' − x)/dt.
        let mut gx = vec![[T::zero(); 3]; n];
        let mut gx_star = vec![[T::zero(); 3]; n];
        let mut dh = vec![T::zero(); 3 * n];
        for i in 0..n {
            for a in 0..3 {
                let gv = grad_out.v[i][a] / dt;
                let gxn = grad_out.x[i][a] + gv;
                gx[i][a] = -gv;
                gx_star[i][a] = gxn;
                dh[3 * i + a] = gxn * inv128;
            }
        }
        // Layers after the first, last to first: dh_i → dh_{i−1}.
        for i in (1..ch.len()).rev() {
            let (cin, cout) = (if i == 1 { 3 * ch[0] } else { ch[i - 1] }, ch[i]);
            let prev = &t.h[i - 1];
            let r = relu(prev);
            let opts = conv_options(cfg, cin, cout);
            let conv = format!("conv{i}");
            let kernel = self.get(&format!("{conv}.kernel"));
            let gc = conv_backward_generic_cpu(&opts, &t.x_star, &r, &t.x_star, &t.ff, kernel, &dh);
            if positions {
                let pg =
                    cconv_grad_positions_cpu(&opts, &t.x_star, &r, &t.x_star, &t.ff, kernel, &dh);
                add3(&mut gx_star, &pg.inp_positions);
                add3(&mut gx_star, &pg.out_positions);
            }
            let dense = format!("dense{i}");
            let gd = dense_backward_generic_cpu(
                &r,
                self.get(&format!("{dense}.weight")),
                &dh,
                cin,
                cout,
            );
            let mut d_prev = vec![T::zero(); n * cin];
            for (q, dp) in d_prev.iter_mut().enumerate() {
                let mut g = if prev[q] > T::zero() {
                    gc.features[q] + gd.features[q]
                } else {
                    T::zero()
                };
                if cin == cout {
                    g = g + dh[q];
                }
                *dp = g;
            }
            add(&format!("{conv}.kernel"), &gc.kernel);
            add(&format!("{conv}.bias"), &gc.bias);
            add(&format!("{dense}.weight"), &gd.kernel);
            add(&format!("{dense}.bias"), &gd.bias);
            dh = d_prev;
        }
        // First layer: h0 = [obstacle conv, fluid conv, dense], C0 channels each.
        let c0 = ch[0];
        let w0 = 3 * c0;
        let cols = |off: usize| -> Vec<T> {
            dh.chunks_exact(w0)
                .flat_map(|r| r[off..off + c0].iter().copied())
                .collect()
        };
        let (g_ob, g_fl, g_d) = (cols(0), cols(c0), cols(2 * c0));
        let normals = flat(&b.normals);
        let ob_opts = conv_options(cfg, 3, c0);
        let ob_kernel = self.get("conv0_obstacle.kernel");
        let go = conv_backward_generic_cpu(
            &ob_opts, &b.points, &normals, &t.x_star, &t.bf, ob_kernel, &g_ob,
        );
        let mut g_points = vec![[T::zero(); 3]; b.points.len()];
        if positions {
            let pg = cconv_grad_positions_cpu(
                &ob_opts, &b.points, &normals, &t.x_star, &t.bf, ob_kernel, &g_ob,
            );
            add3(&mut g_points, &pg.inp_positions);
            add3(&mut gx_star, &pg.out_positions);
        }
        let fl_opts = conv_options(cfg, 4, c0);
        let fl_kernel = self.get("conv0_fluid.kernel");
        let gf = conv_backward_generic_cpu(
            &fl_opts, &t.x_star, &t.feat0, &t.x_star, &t.ff, fl_kernel, &g_fl,
        );
        if positions {
            let pg = cconv_grad_positions_cpu(
                &fl_opts, &t.x_star, &t.feat0, &t.x_star, &t.ff, fl_kernel, &g_fl,
            );
            add3(&mut gx_star, &pg.inp_positions);
            add3(&mut gx_star, &pg.out_positions);
        }
        let gd = dense_backward_generic_cpu(&t.feat0, self.get("dense0_fluid.weight"), &g_d, 4, c0);
        add("conv0_obstacle.kernel", &go.kernel);
        add("conv0_obstacle.bias", &go.bias);
        add("conv0_fluid.kernel", &gf.kernel);
        add("conv0_fluid.bias", &gf.bias);
        add("dense0_fluid.weight", &gd.kernel);
        add("dense0_fluid.bias", &gd.bias);
        // F0 = [1, v*]; x* = x + (dt·(v* + v))/2; v* = v + dt·g.
        let half_dt = if self.dropped == Some(DroppedTerm::IntegratorDt) {
            T::zero()
        } else {
            dt / T::of(2.0)
        };
        let mut gv = vec![[T::zero(); 3]; n];
        for i in 0..n {
            for a in 0..3 {
                let q = 4 * i + 1 + a;
                let gvs = (gf.features[q] + gd.features[q]) + half_dt * gx_star[i][a];
                gx[i][a] = gx[i][a] + gx_star[i][a];
                gv[i][a] = gvs + half_dt * gx_star[i][a];
            }
        }
        Ok(StepGrads {
            state: State { x: gx, v: gv },
            boundary_points: g_points,
            boundary_normals: go
                .features
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect(),
            weights,
        })
    }
}
