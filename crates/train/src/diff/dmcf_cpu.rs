//! DMCF (Prantl et al. 2022, the published `Liquid3d` network, `lf_sim::dmcf`) as a
//! [`DifferentiableStep`] on the CPU, generic over f32 and f64 (docs/design/dmcf.md,
//! "Differentiable rollouts"): the gradient of a step w.r.t. the fluid's positions and
//! velocities, the boundary points and normals, and every parameter.
//!
//! Forward, as `lf_sim::dmcf::cpu::forward_step_cpu` (spec dmcf.md §2): `v* = v + fl(dt·g)`,
//! `x* = x + dt·v*`; the boundary points in the fluid's box grown by 0.8 (b', n'); `P0 =
//! [x*; b']`; the lattices `P1`, `P2`, their nodes `fl(g·s) + c` with `c` the centroid of
//! P0; the input layer, the HRNet and the ASCC on them; `x' = x* + o/128` on the fluid
//! rows, `v' = (x' − x)/dt`.
//!
//! Backward, each line's adjoint in reverse. The discrete structure is the forward's and
//! is held fixed: the boundary window, each lattice's cells (which corners exist), every
//! neighbour list. What moves with the positions is what the forward computes from them:
//! * every ordinary conv's and both of the ASCC's convs' **position gradients** (relative
//!   position, ball-to-cube map, interpolation, window) at their input and output points;
//!   the ASCC's second term `f_iᵀS_i` through the sums' conv `S_i = Σ_j a_ij W(d_ij)`;
//! * the lattice nodes through the **centroid**: `∂node/∂p = I/|P0|` for every point p of
//!   P0, so a node's gradient is spread evenly over the fluid and the kept boundary;
//! * the input features `[1, v*]` and `[1, n']` (v* and the normals).
//!
//! The windows vanish at their radius (poly6 with its derivative, the ASCC's peak as
//! `(1 − √q)²`), so a pair entering or leaving a list changes nothing; a lattice corner
//! appearing or vanishing does (its features start at full weight): DMCF's step is
//! piecewise differentiable, its pieces the lattices' cells.

use lf_grid::Csr;
use lf_nn::CConvOptions;
use lf_nn::cpu::{
    Real, ascc_assemble_cpu, ascc_fold_cpu, cconv_forward_generic_cpu, cconv_grad_positions_cpu,
};
use lf_sim::dmcf::cpu::{BOUNDARY, FLUID, ListKey, list_keys};
use lf_sim::dmcf::lattice::FAN;
use lf_sim::dmcf::{
    DT, Dmcf, EXTENTS, GRAVITY, HYSTERESIS, INPUT_BRANCH, LATTICE_SPACINGS, OUT_SCALE,
    ascc_options, conv_options, hrnet_convs, parameter_shapes,
};

use super::cconv_cpu::{check_grad_out, check_shapes};
use super::layers_cpu::{ConvParamGrads, conv_backward_generic_cpu, neighbors_generic_cpu};
use super::state::add3;
use super::{Boundary, DiffError, DifferentiableStep, State, StepGrads};

/// A term of the backward left out on purpose, so that a test can show that the
/// finite-difference check fails without it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DmcfDroppedTerm {
    /// Every conv's position gradients (the geometry frozen, as in DMCF's training).
    Positions,
    /// The lattice nodes' motion with the centroid of P0.
    Centroid,
    /// The position gradient of the ASCC's `f_iᵀS_i` term (its sums' conv).
    AsccSums,
}

/// DMCF's step in `T`, its parameters held in `T` (in `parameter_shapes` order, dense
/// kernels in Keras' `[in, out]`).
#[derive(Clone, Debug)]
pub struct DmcfStepCpu<T> {
    /// `(name, tensor)` in `lf_sim::dmcf::parameter_shapes` order; tests perturb them.
    pub params: Vec<(String, Vec<T>)>,
    /// A backward term to leave out (`None`: the whole gradient).
    pub dropped: Option<DmcfDroppedTerm>,
}

/// One step's geometry in `T`: the sets (P0, P1, P2, the fluid x*, the kept boundary b'),
/// which boundary points were kept, and every list (`lf_sim::dmcf::cpu::list_keys`).
struct Geometry<T> {
    sets: [Vec<[T; 3]>; 5],
    kept: Vec<usize>,
    lists: Vec<(ListKey, Csr)>,
}

impl<T> Geometry<T> {
    fn list(&self, inp: usize, out: usize, radius: f32, ignore: bool) -> &Csr {
        let key = (inp, out, radius.to_bits(), ignore);
        &self
            .lists
            .iter()
            .find(|(k, _)| *k == key)
            .expect("every list the network reads is in list_keys")
            .1
    }

    fn rows(&self, set: usize) -> usize {
        self.sets[set].len()
    }
}

/// One step's forward with what its backward needs.
struct Trace<T> {
    geo: Geometry<T>,
    f_fluid: Vec<T>,
    f_bound: Vec<T>,
    /// Every layer's outputs by scale before their ReLU: `[h0]`, then each HRNet layer's.
    layers: Vec<Vec<Vec<T>>>,
    /// The ASCC's per-point sums `S_i = Σ_j a_ij W(d_ij)`, `[P0, C_in·C_out]`.
    sums: Vec<T>,
    out: State<T>,
}

fn relu<T: Real>(h: &[T]) -> Vec<T> {
    h.iter()
        .map(|&x| if x > T::zero() { x } else { T::zero() })
        .collect()
}

fn add_to<T: Real>(acc: &mut [T], g: &[T]) {
    acc.iter_mut().zip(g).for_each(|(a, &b)| *a = *a + b);
}

/// The centroid in the order of `lf_sim::dmcf::lattice::centroid` (blocks of [`FAN`],
/// level by level), so the f32 instance has its bits: `c = (Σ p)/n`.
fn centroid<T: Real>(points: &[[T; 3]]) -> [T; 3] {
    if points.is_empty() {
        return [T::zero(); 3];
    }
    let mut level: Vec<[T; 3]> = points.to_vec();
    loop {
        level = level
            .chunks(FAN)
            .map(|b| {
                let mut r = b[0];
                for q in &b[1..] {
                    for k in 0..3 {
                        r[k] = r[k] + q[k];
                    }
                }
                r
            })
            .collect();
        if level.len() == 1 {
            let n = T::of(points.len() as f32);
            return level[0].map(|s| s / n);
        }
    }
}

/// `lf_sim::dmcf::lattice::lattice_cpu` in `T`: the corners of the cells of
/// `floor((p − c)/s ∓ h)`, each once in first-seen order, at `fl(g·s) + c`.
fn lattice<T: Real>(points: &[[T; 3]], spacing: f32) -> Vec<[T; 3]> {
    let c = centroid(points);
    let cell = |p: &[T; 3], shift: f32| -> [i32; 3] {
        std::array::from_fn(|k| {
            ((p[k] - c[k]) / T::of(spacing) + T::of(shift))
                .floor()
                .trunc_i32()
        })
    };
    let cells = points
        .iter()
        .map(|p| cell(p, -HYSTERESIS))
        .chain(points.iter().map(|p| cell(p, HYSTERESIS)))
        .collect::<Vec<_>>();
    let mut seen = std::collections::HashSet::new();
    let mut nodes = Vec::new();
    for g in cells {
        for o in 0..8 {
            let corner = [g[0] + (o >> 2 & 1), g[1] + (o >> 1 & 1), g[2] + (o & 1)];
            if seen.insert(corner) {
                nodes.push(std::array::from_fn(|k| {
                    T::of(corner[k] as f32 * spacing) + c[k]
                }));
            }
        }
    }
    nodes
}

/// The boundary points in the fluid's box grown by the largest extent (inclusive), in
/// order (`lf_sim::dmcf::cpu::boundary_window`).
fn boundary_window<T: Real>(x_star: &[[T; 3]], boundary: &[[T; 3]]) -> Vec<usize> {
    let grow = T::of(EXTENTS[2]);
    let mut lo = [T::of(f32::INFINITY); 3];
    let mut hi = [T::of(f32::NEG_INFINITY); 3];
    for p in x_star {
        for k in 0..3 {
            lo[k] = if p[k] < lo[k] { p[k] } else { lo[k] };
            hi[k] = if p[k] > hi[k] { p[k] } else { hi[k] };
        }
    }
    let (lo, hi) = (lo.map(|l| l - grow), hi.map(|h| h + grow));
    (0..boundary.len())
        .filter(|&i| (0..3).all(|k| lo[k] <= boundary[i][k] && boundary[i][k] <= hi[k]))
        .collect()
}

/// `[1, a]` per row.
fn ones_and<T: Real>(a: &[[T; 3]]) -> Vec<T> {
    a.iter()
        .flat_map(|a| [T::one(), a[0], a[1], a[2]])
        .collect()
}

impl<T: Real> DmcfStepCpu<T> {
    /// The step of the network `w`, its weights converted to `T`.
    pub fn new(w: &Dmcf) -> Self {
        let params = parameter_shapes()
            .into_iter()
            .map(|(name, _)| {
                (
                    name.clone(),
                    w.get(&name).iter().map(|&v| T::of(v)).collect(),
                )
            })
            .collect();
        Self {
            params,
            dropped: None,
        }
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

    /// Keras' dense `y = x·K + b`, `K [in, out]`.
    fn dense(&self, name: &str, x: &[T], c_in: usize, c_out: usize) -> Vec<T> {
        let (k, b) = (
            self.get(&format!("{name}.kernel")),
            self.get(&format!("{name}.bias")),
        );
        let rows = x.len() / c_in;
        let mut y = vec![T::zero(); rows * c_out];
        for r in 0..rows {
            for o in 0..c_out {
                let mut acc = T::zero();
                for c in 0..c_in {
                    acc = acc + x[r * c_in + c] * k[c * c_out + o];
                }
                y[r * c_out + o] = acc + b[o];
            }
        }
        y
    }

    /// The backward of [`Self::dense`] for upstream `g [rows, c_out]`: kernel (`[in, out]`),
    /// bias and input gradients.
    fn dense_backward(
        &self,
        name: &str,
        x: &[T],
        g: &[T],
        c_in: usize,
        c_out: usize,
    ) -> ConvParamGrads<T> {
        let k = self.get(&format!("{name}.kernel"));
        let rows = x.len() / c_in;
        let mut gk = vec![T::zero(); c_in * c_out];
        let mut gb = vec![T::zero(); c_out];
        let mut gx = vec![T::zero(); rows * c_in];
        for r in 0..rows {
            for o in 0..c_out {
                let go = g[r * c_out + o];
                gb[o] = gb[o] + go;
                for c in 0..c_in {
                    gk[c * c_out + o] = gk[c * c_out + o] + x[r * c_in + c] * go;
                    gx[r * c_in + c] = gx[r * c_in + c] + k[c * c_out + o] * go;
                }
            }
        }
        ConvParamGrads {
            kernel: gk,
            bias: gb,
            features: gx,
        }
    }

    /// The conv `name` from set `inp` to set `out` on `geo`.
    #[allow(clippy::too_many_arguments)]
    fn conv(
        &self,
        geo: &Geometry<T>,
        name: &str,
        inp: usize,
        out: usize,
        feat: &[T],
        c_in: usize,
        c_out: usize,
        extent: f32,
    ) -> Vec<T> {
        let opts = conv_options(c_in, c_out, extent);
        cconv_forward_generic_cpu(
            &opts,
            &geo.sets[inp],
            feat,
            &geo.sets[out],
            geo.list(inp, out, opts.radius(), false),
            self.get(&format!("{name}.kernel")),
            self.get(&format!("{name}.bias")),
        )
    }

    fn trace(&self, b: &Boundary<T>, s: &State<T>) -> Result<Trace<T>, DiffError> {
        check_shapes(b, s)?;
        let n = s.n();
        if n == 0 {
            return Err(DiffError::Shape(
                "DMCF's step needs at least one fluid particle".into(),
            ));
        }
        // Advection: v* = v + fl(dt·g), x* = x + dt·v*.
        let dv = GRAVITY.map(|g| T::of(DT * g));
        let dt = T::of(DT);
        let v_star: Vec<[T; 3]> =
            s.v.iter()
                .map(|v| std::array::from_fn(|k| v[k] + dv[k]))
                .collect();
        let x_star: Vec<[T; 3]> =
            s.x.iter()
                .zip(&v_star)
                .map(|(x, v)| std::array::from_fn(|k| x[k] + dt * v[k]))
                .collect();

        // Geometry: the boundary window, P0, the lattices, the lists.
        let kept = boundary_window(&x_star, &b.points);
        let bp: Vec<[T; 3]> = kept.iter().map(|&i| b.points[i]).collect();
        let bn: Vec<[T; 3]> = kept.iter().map(|&i| b.normals[i]).collect();
        let p0: Vec<[T; 3]> = x_star.iter().chain(&bp).copied().collect();
        let p1 = lattice(&p0, LATTICE_SPACINGS[0]);
        let p2 = lattice(&p0, LATTICE_SPACINGS[1]);
        let sets = [p0, p1, p2, x_star.clone(), bp];
        let lists = list_keys()
            .into_iter()
            .map(|k @ (inp, out, r, ignore)| {
                (
                    k,
                    neighbors_generic_cpu(&sets[inp], &sets[out], f32::from_bits(r), ignore),
                )
            })
            .collect();
        let geo = Geometry { sets, kept, lists };
        let (f_fluid, f_bound) = (ones_and(&v_star), ones_and(&bn));

        // The input layer on P0: fluid conv, obstacle conv, dense (fluid rows first).
        let c = INPUT_BRANCH;
        let fluid = self.conv(&geo, "fluid_conv", FLUID, 0, &f_fluid, 4, c, EXTENTS[0]);
        let obstacle = self.conv(&geo, "obs_conv", BOUNDARY, 0, &f_bound, 4, c, EXTENTS[0]);
        let mut d = self.dense("fluid_dense", &f_fluid, 4, c);
        d.extend(self.dense("obs_dense", &f_bound, 4, c));
        let mut h0 = Vec::with_capacity(3 * c * geo.rows(0));
        for i in 0..geo.rows(0) {
            for branch in [&fluid, &obstacle, &d] {
                h0.extend_from_slice(&branch[i * c..(i + 1) * c]);
            }
        }
        let mut layers = vec![vec![h0]];

        // The HRNet: each output scale sums its input scales' convs in order, the
        // same-scale term with its dense and, where the widths match, the residual.
        for layer in hrnet_convs() {
            let h = layers.last().expect("h0");
            let inputs: Vec<Vec<T>> = h.iter().map(|x| relu(x)).collect();
            let scales = layer.iter().map(|c| c.out + 1).max().unwrap_or(0);
            let mut outputs: Vec<Vec<T>> = Vec::new();
            for s in 0..scales {
                let mut acc: Option<Vec<T>> = None;
                for sc in layer.iter().filter(|c| c.out == s) {
                    let (l, ci, co) = (sc.inp, sc.c_in, sc.c_out);
                    let mut term =
                        self.conv(&geo, &sc.name(), l, s, &inputs[l], ci, co, sc.extent());
                    if let Some(dn) = sc.dense_name() {
                        add_to(&mut term, &self.dense(&dn, &inputs[l], ci, co));
                        if h[s].len() / geo.rows(s) == co {
                            add_to(&mut term, &h[s]);
                        }
                    }
                    acc = Some(match acc {
                        None => term,
                        Some(mut a) => {
                            add_to(&mut a, &term);
                            a
                        }
                    });
                }
                outputs.push(acc.expect("every scale has a conv"));
            }
            layers.push(outputs);
        }

        // The ASCC on P0: the conv Σ_j a_ij W(d_ij)ᵀ f_j plus f_iᵀ S_i.
        let opts = ascc_options();
        let u = relu(&layers.last().expect("u")[0]);
        let full = ascc_assemble_cpu(&opts, self.get("sym_conv0.kernel")).map_err(shape)?;
        let csr = geo.list(0, 0, opts.radius(), true);
        let (co, so) = (opts.conv_options(), opts.sums_options());
        let p0 = &geo.sets[0];
        let zeros = |k: usize| vec![T::zero(); k];
        let mut o = cconv_forward_generic_cpu(&co, p0, &u, p0, csr, &full, &zeros(co.out_channels));
        let sums = cconv_forward_generic_cpu(
            &so,
            p0,
            &vec![T::one(); p0.len()],
            p0,
            csr,
            &full,
            &zeros(so.out_channels),
        );
        let (cin, cout) = (opts.in_channels, opts.out_channels);
        for i in 0..p0.len() {
            for oc in 0..cout {
                let mut acc = T::zero();
                for ch in 0..cin {
                    acc = acc + u[i * cin + ch] * sums[(i * cin + ch) * cout + oc];
                }
                o[i * cout + oc] = o[i * cout + oc] + acc;
            }
        }

        // x' = x* + o/128 on the fluid rows, v' = (x' − x)/dt.
        let mut out = State::zeros(n);
        for i in 0..n {
            for k in 0..3 {
                let xn = x_star[i][k] + T::of(OUT_SCALE) * o[3 * i + k];
                out.x[i][k] = xn;
                out.v[i][k] = (xn - s.x[i][k]) / dt;
            }
        }
        Ok(Trace {
            geo,
            f_fluid,
            f_bound,
            layers,
            sums,
            out,
        })
    }
}

fn shape(e: lf_nn::AsccError) -> DiffError {
    DiffError::Shape(format!("DMCF's ASCC: {e}"))
}

impl<T: Real> DifferentiableStep for DmcfStepCpu<T> {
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
        let n = s.n();
        check_grad_out(grad_out, n)?;
        let geo = &t.geo;
        let positions = self.dropped != Some(DmcfDroppedTerm::Positions);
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
        let mut add = |name: &str, g: &[T]| add_to(&mut weights[index(name)], g);
        // ∂L/∂ each set's positions.
        let mut g_pos: Vec<Vec<[T; 3]>> = geo
            .sets
            .iter()
            .map(|p| vec![[T::zero(); 3]; p.len()])
            .collect();
        // A conv's position gradients at its input set's and output set's points.
        #[allow(clippy::too_many_arguments)]
        let pos_grads = |g_pos: &mut Vec<Vec<[T; 3]>>,
                         opts: &CConvOptions,
                         inp: usize,
                         feat: &[T],
                         out: usize,
                         csr: &Csr,
                         kernel: &[T],
                         up: &[T]| {
            if positions {
                let (x, y) = (&geo.sets[inp], &geo.sets[out]);
                let pg = cconv_grad_positions_cpu(opts, x, feat, y, csr, kernel, up);
                add3(&mut g_pos[inp], &pg.inp_positions);
                add3(&mut g_pos[out], &pg.out_positions);
            }
        };

        // v' = (x' − x)/dt, x' = x* + o/128: ∂/∂o = ḡx'/128 on the fluid rows.
        let mut g_o = vec![T::zero(); 3 * geo.rows(0)];
        for (i, g) in new_position_grads(grad_out).iter().enumerate() {
            for k in 0..3 {
                g_o[3 * i + k] = T::of(OUT_SCALE) * g[k];
            }
        }

        // The ASCC: its conv's and its sums' kernel and position gradients, and
        // ∂/∂u = (conv term) + S_i·g_i.
        let opts = ascc_options();
        let (cin, cout) = (opts.in_channels, opts.out_channels);
        let u_pre = &t.layers.last().expect("u")[0];
        let u = relu(u_pre);
        let full = ascc_assemble_cpu(&opts, self.get("sym_conv0.kernel")).map_err(shape)?;
        let csr = geo.list(0, 0, opts.radius(), true);
        let (co, so) = (opts.conv_options(), opts.sums_options());
        let p0 = &geo.sets[0];
        let ones = vec![T::one(); p0.len()];
        let sums = &t.sums;
        let mut g_s = vec![T::zero(); p0.len() * cin * cout];
        for i in 0..p0.len() {
            for c in 0..cin {
                for o in 0..cout {
                    g_s[(i * cin + c) * cout + o] = u[i * cin + c] * g_o[i * cout + o];
                }
            }
        }
        let conv = conv_backward_generic_cpu(&co, p0, &u, p0, csr, &full, &g_o);
        let sum_grads = conv_backward_generic_cpu(&so, p0, &ones, p0, csr, &full, &g_s);
        pos_grads(&mut g_pos, &co, 0, &u, 0, csr, &full, &g_o);
        if self.dropped != Some(DmcfDroppedTerm::AsccSums) {
            pos_grads(&mut g_pos, &so, 0, &ones, 0, csr, &full, &g_s);
        }
        add(
            "sym_conv0.kernel",
            &ascc_fold_cpu(&opts, &conv.kernel, &sum_grads.kernel),
        );
        let mut g_u = conv.features;
        for i in 0..p0.len() {
            for c in 0..cin {
                let mut acc = T::zero();
                for o in 0..cout {
                    acc = acc + sums[(i * cin + c) * cout + o] * g_o[i * cout + o];
                }
                g_u[i * cin + c] = g_u[i * cin + c] + acc;
            }
        }
        // Through the ReLU of u: the gradient of the HRNet's output, before it.
        let mask = |g: &mut [T], pre: &[T]| {
            g.iter_mut().zip(pre).for_each(|(g, &p)| {
                if p <= T::zero() {
                    *g = T::zero()
                }
            })
        };
        mask(&mut g_u, u_pre);

        // The HRNet, last layer first: g_layer[s] is ∂L/∂(layer's output at scale s).
        let mut g_layer: Vec<Vec<T>> = vec![g_u];
        for (li, layer) in hrnet_convs().iter().enumerate().rev() {
            let h = &t.layers[li];
            let inputs: Vec<Vec<T>> = h.iter().map(|x| relu(x)).collect();
            let mut g_in: Vec<Vec<T>> = h.iter().map(|x| vec![T::zero(); x.len()]).collect();
            let mut g_prev: Vec<Vec<T>> = g_in.clone();
            for sc in layer {
                let (l, s, ci, co) = (sc.inp, sc.out, sc.c_in, sc.c_out);
                let g = &g_layer[s];
                let o = conv_options(ci, co, sc.extent());
                let csr = geo.list(l, s, o.radius(), false);
                let kernel = self.get(&format!("{}.kernel", sc.name()));
                let gc = conv_backward_generic_cpu(
                    &o,
                    &geo.sets[l],
                    &inputs[l],
                    &geo.sets[s],
                    csr,
                    kernel,
                    g,
                );
                pos_grads(&mut g_pos, &o, l, &inputs[l], s, csr, kernel, g);
                add(&format!("{}.kernel", sc.name()), &gc.kernel);
                add(&format!("{}.bias", sc.name()), &gc.bias);
                add_to(&mut g_in[l], &gc.features);
                if let Some(dn) = sc.dense_name() {
                    let gd = self.dense_backward(&dn, &inputs[l], g, ci, co);
                    add(&format!("{dn}.kernel"), &gd.kernel);
                    add(&format!("{dn}.bias"), &gd.bias);
                    add_to(&mut g_in[l], &gd.features);
                    if h[s].len() / geo.rows(s) == co {
                        add_to(&mut g_prev[s], g);
                    }
                }
            }
            for (l, gi) in g_in.iter_mut().enumerate() {
                mask(gi, &h[l]);
                add_to(&mut g_prev[l], gi);
            }
            g_layer = g_prev;
        }

        // The input layer: h0 = [fluid conv, obstacle conv, dense], 8 channels each.
        let c = INPUT_BRANCH;
        let g0 = &g_layer[0];
        let cols = |off: usize, rows: std::ops::Range<usize>| -> Vec<T> {
            rows.flat_map(|i| g0[i * 3 * c + off..][..c].iter().copied())
                .collect()
        };
        let all = 0..geo.rows(0);
        let (g_fl, g_ob) = (cols(0, all.clone()), cols(c, all));
        let g_df = cols(2 * c, 0..n);
        let g_db = cols(2 * c, n..geo.rows(0));
        let mut g_ff = vec![T::zero(); 4 * n];
        let mut g_fb = vec![T::zero(); t.f_bound.len()];
        for (name, set, feat, g, gf) in [
            ("fluid_conv", FLUID, &t.f_fluid, &g_fl, &mut g_ff),
            ("obs_conv", BOUNDARY, &t.f_bound, &g_ob, &mut g_fb),
        ] {
            let o = conv_options(4, c, EXTENTS[0]);
            let csr = geo.list(set, 0, o.radius(), false);
            let kernel = self.get(&format!("{name}.kernel"));
            let gc =
                conv_backward_generic_cpu(&o, &geo.sets[set], feat, &geo.sets[0], csr, kernel, g);
            pos_grads(&mut g_pos, &o, set, feat, 0, csr, kernel, g);
            add(&format!("{name}.kernel"), &gc.kernel);
            add(&format!("{name}.bias"), &gc.bias);
            add_to(gf, &gc.features);
        }
        for (name, feat, g, gf) in [
            ("fluid_dense", &t.f_fluid, &g_df, &mut g_ff),
            ("obs_dense", &t.f_bound, &g_db, &mut g_fb),
        ] {
            let gd = self.dense_backward(name, feat, g, 4, c);
            add(&format!("{name}.kernel"), &gd.kernel);
            add(&format!("{name}.bias"), &gd.bias);
            add_to(gf, &gd.features);
        }

        let g_v_star: Vec<[T; 3]> = (0..n)
            .map(|i| std::array::from_fn(|k| g_ff[4 * i + 1 + k]))
            .collect();
        let g_normals: Vec<[T; 3]> = (0..geo.kept.len())
            .map(|i| std::array::from_fn(|k| g_fb[4 * i + 1 + k]))
            .collect();
        let network = NetworkGrads {
            positions: g_pos,
            v_star: g_v_star,
            normals: g_normals,
            weights,
        };
        let centroid = self.dropped != Some(DmcfDroppedTerm::Centroid);
        Ok(input_grads(
            grad_out,
            &geo.kept,
            b.points.len(),
            network,
            centroid,
        ))
    }
}

/// `ḡx' = ∂L/∂x' + (∂L/∂v')/dt`: the whole gradient of the new positions, the velocity
/// being `(x' − x)/dt`.
pub(crate) fn new_position_grads<T: Real>(grad_out: &State<T>) -> Vec<[T; 3]> {
    let dt = T::of(DT);
    grad_out
        .x
        .iter()
        .zip(&grad_out.v)
        .map(|(x, v)| std::array::from_fn(|k| x[k] + v[k] / dt))
        .collect()
}

/// What a DMCF step's network backward gives the rest of the chain: `∂L/∂` the positions
/// of each point set (P0, P1, P2, x*, b', `lf_sim::dmcf::cpu`'s order) through the convs'
/// geometry, `∂L/∂v*` from the fluid's features `[1, v*]`, `∂L/∂n'` from the kept
/// boundary's `[1, n']`, and the parameters' gradients.
pub(crate) struct NetworkGrads<T> {
    pub positions: Vec<Vec<[T; 3]>>,
    pub v_star: Vec<[T; 3]>,
    pub normals: Vec<[T; 3]>,
    pub weights: Vec<Vec<T>>,
}

/// The step's input gradients from its network's (the CPU and GPU steps share it): the
/// lattices' nodes `fl(g·s) + c` through the centroid c of P0 (`centroid`: each point of
/// P0 moves every node by 1/|P0| of its own motion), P0's rows into x* and the kept
/// boundary, the boundary window (`kept` of `n_boundary` points) back to all points, then
/// `x* = x + dt·v*`, `v* = v + fl(dt·g)` and `v' = (x' − x)/dt`.
pub(crate) fn input_grads<T: Real>(
    grad_out: &State<T>,
    kept: &[usize],
    n_boundary: usize,
    net: NetworkGrads<T>,
    centroid: bool,
) -> StepGrads<T> {
    let n = grad_out.n();
    let dt = T::of(DT);
    let mut g_pos = net.positions;
    if centroid {
        let mut total = [T::zero(); 3];
        for p in g_pos[1].iter().chain(&g_pos[2]) {
            for k in 0..3 {
                total[k] = total[k] + p[k];
            }
        }
        let share = total.map(|t| t / T::of(g_pos[0].len() as f32));
        for p in &mut g_pos[0] {
            for k in 0..3 {
                p[k] = p[k] + share[k];
            }
        }
    }
    // x' = x* + o/128: gx* = ḡx' and the convs' terms at x* (P0's fluid rows, the fluid set).
    let mut gx_star = new_position_grads(grad_out);
    let (g_p0_fluid, g_p0_bound) = g_pos[0].split_at(n);
    add3(&mut gx_star, g_p0_fluid);
    add3(&mut gx_star, &g_pos[FLUID]);
    let mut g_points = vec![[T::zero(); 3]; n_boundary];
    let mut g_normals = vec![[T::zero(); 3]; n_boundary];
    for (k, &i) in kept.iter().enumerate() {
        for a in 0..3 {
            g_points[i][a] = g_p0_bound[k][a] + g_pos[BOUNDARY][k][a];
            g_normals[i][a] = net.normals[k][a];
        }
    }
    let mut gx = vec![[T::zero(); 3]; n];
    let mut gv = vec![[T::zero(); 3]; n];
    for i in 0..n {
        for k in 0..3 {
            gx[i][k] = gx_star[i][k] - grad_out.v[i][k] / dt;
            gv[i][k] = net.v_star[i][k] + dt * gx_star[i][k];
        }
    }
    StepGrads {
        state: State { x: gx, v: gv },
        boundary_points: g_points,
        boundary_normals: g_normals,
        weights: net.weights,
    }
}
