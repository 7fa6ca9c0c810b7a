//! GNS (`lf_sim::gns`, LagrangeBench's GNS) as a [`DifferentiableStep`] on the CPU,
//! generic over f32 and f64 (docs/design/gns.md, "Differentiable rollouts"). In f32 its
//! forward is `lf_sim::gns::cpu::step_cpu` (summed in other orders); in f64 it is the
//! function the finite-difference tests differentiate.
//!
//! The state is [`Frames`]: the fluid's last `history + 1` positions `F_0 … F_h`, oldest
//! first. The graph's nodes are the fluid then, with `GnsConfig::wall_particles`, the
//! boundary points (a still history: `X_t = b` for every frame t). Forward, as the
//! engine's twin:
//! * node features `[(X_{t+1} − X_t − v̄)/σ_v (t < h), clamp((X_h − lo)/r, ±1),
//!   clamp((hi − X_h)/r, ±1), embedding(type)]`, edges every pair (i receiver, j sender)
//!   with `‖X_h,i − X_h,j‖² ≤ r²`, self-pairs included, edge features `d = ±(X_h,i −
//!   X_h,j)/r` and `‖d‖`;
//! * encoder MLPs (LayerNorm), `blocks` interaction blocks (edge MLP on `[v_j, v_i, e]`,
//!   node MLP on `[v_i, Σ_j m_ij]`, both in the config's concatenation order, LayerNorm,
//!   residuals), the decoder MLP to the normalised acceleration `â`;
//! * `a = ā + â·σ_a`, `x' = F_h + (F_h − F_{h−1}) + a` (fluid only), and the history
//!   shifted: the output is `F_1 … F_h, x'`.
//!
//! Backward from `∂L/∂(F_1 … F_h, x')`, each line's adjoint in reverse: the shift
//! (`∂F_{t+1} += ∂out_t`), the integrator (`∂F_h += 2·∂x'`, `∂F_{h−1} −= ∂x'`,
//! `∂â = σ_a·∂x'`), the decoder, the blocks (the residuals, the aggregation's scatter, the
//! concatenations), the encoders, to the features' gradients; then the features'
//! position terms: the velocity differences (`±1/σ_v` into `X_{t+1}`, `X_t`), the wall
//! distances (`±1/r` where the clamp is not active, and into the container's bounds),
//! the edges (`∂d + ∂‖d‖·d/‖d‖`, `±1/r` into receiver and sender). A wall node's
//! gradients over all frames sum into its boundary point's. With
//! `GnsConfig::bounds_from_boundary` the bounds are the boundary's bounding box, whose
//! gradients go to the (first) extreme point of each axis.
//!
//! Frozen within a step: the graph (its edges, from the input state). GNS has no window:
//! an edge's features are `d` and `‖d‖ ≤ 1`, not zero, at the radius, so the rollout's
//! loss jumps where a pair enters or leaves the radius, and the gradient is that of the
//! piecewise-smooth function between such events.

use std::collections::HashMap;

use lf_grid::Csr;
use lf_nn::cpu::Real;
use lf_nn::graph::LAYER_NORM_EPS;
use lf_sim::gns::{Displacement, FLUID, Gns, GnsConfig, SOLID_WALL};

use super::layers_cpu::neighbors_generic_cpu;
use super::state::add3;
use super::{Boundary, DiffError, DifferentiableStep, Frames, StepGrads};

/// A term of GNS's backward left out on purpose, so that a test can show that the
/// finite-difference check fails without it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GnsDroppedTerm {
    /// The edge features' position terms (the relative displacement and its norm).
    EdgePositions,
    /// The velocity features' position terms (the history's differences).
    VelocityHistory,
    /// The wall distances' position terms.
    WallDistances,
}

/// A GNS step in `T`, its parameters held in `T` (in `GnsConfig::parameter_shapes`
/// order, haiku's layouts).
#[derive(Clone, Debug)]
pub struct GnsStepCpu<T> {
    pub config: GnsConfig,
    /// `(name, tensor)` in `parameter_shapes` order; tests perturb them in place.
    pub params: Vec<(String, Vec<T>)>,
    /// A backward term to leave out (`None`: the whole gradient).
    pub dropped: Option<GnsDroppedTerm>,
    index: HashMap<String, usize>,
}

/// One MLP's forward record.
#[derive(Clone, Debug)]
struct MlpTape<T> {
    /// Each linear layer's input as read (before the ReLU of the layers after the first).
    inputs: Vec<Vec<T>>,
    /// With a LayerNorm: each row's `x̂ = (y − μ)·rstd` and `rstd`.
    norm: Option<(Vec<T>, Vec<T>)>,
    /// The MLP's result (the LayerNorm's output, or the last layer's).
    result: Vec<T>,
}

/// One interaction block's record.
#[derive(Clone, Debug)]
struct BlockTape<T> {
    edge: MlpTape<T>,
    node: MlpTape<T>,
}

/// The container's walls as the features see them, and where their gradients go.
#[derive(Clone, Debug)]
pub(crate) struct Walls<T> {
    pub lo: [T; 3],
    pub hi: [T; 3],
    /// With `bounds_from_boundary`: the boundary point giving each axis's lo and hi.
    pub extremes: Option<([usize; 3], [usize; 3])>,
}

/// One step's forward with what its backward needs.
struct Trace<T> {
    /// Node positions, newest frame `[N]` (fluid then walls).
    x: Vec<[T; 3]>,
    csr: Csr,
    /// The receiver (row) of each edge.
    receivers: Vec<usize>,
    types: Vec<u32>,
    walls: Walls<T>,
    encoder_node: MlpTape<T>,
    encoder_edge: MlpTape<T>,
    blocks: Vec<BlockTape<T>>,
    decoder: MlpTape<T>,
    out: Frames<T>,
}

/// `relu?(a)·w + b` for `rows` rows, `w [in, out]` (haiku's layout).
fn linear<T: Real>(a: &[T], rows: usize, w: &[T], b: &[T], relu: bool) -> Vec<T> {
    let n_out = b.len();
    let n_in = w.len() / n_out;
    assert_eq!(a.len(), rows * n_in, "linear layer input");
    let mut y = vec![T::zero(); rows * n_out];
    for r in 0..rows {
        let yr = &mut y[r * n_out..(r + 1) * n_out];
        yr.copy_from_slice(b);
        for c in 0..n_in {
            let mut v = a[r * n_in + c];
            if relu && v <= T::zero() {
                v = T::zero();
            }
            if v == T::zero() {
                continue;
            }
            let wr = &w[c * n_out..(c + 1) * n_out];
            for (y, &w) in yr.iter_mut().zip(wr) {
                *y = *y + v * w;
            }
        }
    }
    y
}

fn add_into<T: Real>(a: &mut [T], b: &[T]) {
    assert_eq!(a.len(), b.len());
    a.iter_mut().zip(b).for_each(|(a, &b)| *a = *a + b);
}

impl<T: Real> GnsStepCpu<T> {
    /// The step of `gns` with its weights converted to `T`.
    pub fn new(gns: &Gns) -> Self {
        let params: Vec<(String, Vec<T>)> = gns
            .config
            .parameter_shapes()
            .into_iter()
            .map(|(name, _)| {
                let t = gns.get(&name).iter().map(|&v| T::of(v)).collect();
                (name, t)
            })
            .collect();
        let index = params
            .iter()
            .enumerate()
            .map(|(k, p)| (p.0.clone(), k))
            .collect();
        Self {
            config: gns.config.clone(),
            params,
            dropped: None,
            index,
        }
    }

    fn at(&self, name: &str) -> usize {
        *self
            .index
            .get(name)
            .unwrap_or_else(|| panic!("no parameter `{name}`"))
    }

    fn get(&self, name: &str) -> &[T] {
        &self.params[self.at(name)].1
    }

    /// The parameter tensor `name`, for perturbation.
    pub fn param_mut(&mut self, name: &str) -> &mut Vec<T> {
        let k = self.at(name);
        &mut self.params[k].1
    }

    /// The MLP `name` on `x` (`rows` rows), then its LayerNorm if `norm`.
    fn mlp(&self, name: &str, x: Vec<T>, rows: usize, norm: bool) -> MlpTape<T> {
        let mut inputs = Vec::with_capacity(self.config.mlp_layers);
        let mut a = x;
        for k in 0..self.config.mlp_layers {
            let w = self.get(&format!("{name}.linear_{k}.w"));
            let b = self.get(&format!("{name}.linear_{k}.b"));
            let y = linear(&a, rows, w, b, k > 0);
            inputs.push(a);
            a = y;
        }
        if !norm {
            return MlpTape {
                inputs,
                norm: None,
                result: a,
            };
        }
        let l = self.config.latent;
        let scale = self.get(&format!("{name}.layer_norm.scale"));
        let offset = self.get(&format!("{name}.layer_norm.offset"));
        let eps = T::of(LAYER_NORM_EPS);
        let inv_l = T::one() / T::of(l as f32);
        let mut xhat = vec![T::zero(); rows * l];
        let mut rstd = vec![T::zero(); rows];
        let mut out = vec![T::zero(); rows * l];
        for r in 0..rows {
            let y = &a[r * l..(r + 1) * l];
            let mean = y.iter().fold(T::zero(), |s, &v| s + v) * inv_l;
            let var = y
                .iter()
                .fold(T::zero(), |s, &v| s + (v - mean) * (v - mean))
                * inv_l;
            let rs = T::one() / (var + eps).sqrt();
            rstd[r] = rs;
            for c in 0..l {
                let xh = (y[c] - mean) * rs;
                xhat[r * l + c] = xh;
                out[r * l + c] = scale[c] * xh + offset[c];
            }
        }
        MlpTape {
            inputs,
            norm: Some((xhat, rstd)),
            result: out,
        }
    }

    /// The backward of the MLP `name` from `g` (of its result) to its input; parameter
    /// gradients added into `grads`.
    fn mlp_backward(&self, name: &str, tape: &MlpTape<T>, g: &[T], grads: &mut [Vec<T>]) -> Vec<T> {
        let mut g = g.to_vec();
        if let Some((xhat, rstd)) = &tape.norm {
            let l = self.config.latent;
            let inv_l = T::one() / T::of(l as f32);
            let scale = self.get(&format!("{name}.layer_norm.scale"));
            let (ks, ko) = (
                self.at(&format!("{name}.layer_norm.scale")),
                self.at(&format!("{name}.layer_norm.offset")),
            );
            let mut gy = vec![T::zero(); g.len()];
            for (r, &rs) in rstd.iter().enumerate() {
                let (gr, xr) = (&g[r * l..(r + 1) * l], &xhat[r * l..(r + 1) * l]);
                let mut s1 = T::zero();
                let mut s2 = T::zero();
                for c in 0..l {
                    grads[ks][c] = grads[ks][c] + gr[c] * xr[c];
                    grads[ko][c] = grads[ko][c] + gr[c];
                    let gxh = gr[c] * scale[c];
                    s1 = s1 + gxh;
                    s2 = s2 + gxh * xr[c];
                }
                let (m1, m2) = (s1 * inv_l, s2 * inv_l);
                for c in 0..l {
                    gy[r * l + c] = rs * (gr[c] * scale[c] - m1 - xr[c] * m2);
                }
            }
            g = gy;
        }
        for k in (0..self.config.mlp_layers).rev() {
            let kw = self.at(&format!("{name}.linear_{k}.w"));
            let kb = self.at(&format!("{name}.linear_{k}.b"));
            let w = &self.params[kw].1;
            let n_out = self.params[kb].1.len();
            let n_in = w.len() / n_out;
            let a = &tape.inputs[k];
            let rows = a.len() / n_in;
            let relu = k > 0;
            let mut ga = vec![T::zero(); rows * n_in];
            for r in 0..rows {
                let gr = &g[r * n_out..(r + 1) * n_out];
                for (o, &gv) in gr.iter().enumerate() {
                    grads[kb][o] = grads[kb][o] + gv;
                }
                for c in 0..n_in {
                    let v = a[r * n_in + c];
                    let alive = !relu || v > T::zero();
                    if !alive {
                        continue;
                    }
                    let wr = &w[c * n_out..(c + 1) * n_out];
                    let mut s = T::zero();
                    for o in 0..n_out {
                        s = s + wr[o] * gr[o];
                        let gw = &mut grads[kw][c * n_out + o];
                        *gw = *gw + v * gr[o];
                    }
                    ga[r * n_in + c] = s;
                }
            }
            g = ga;
        }
        g
    }

    fn check(&self, b: &Boundary<T>, s: &Frames<T>) -> Result<(), DiffError> {
        let h = self.config.history;
        if s.frames.len() != h + 1 {
            return Err(DiffError::Shape(format!(
                "{} frames; this GNS reads history + 1 = {}",
                s.frames.len(),
                h + 1
            )));
        }
        let n = s.n();
        if let Some(f) = s.frames.iter().find(|f| f.len() != n) {
            return Err(DiffError::Shape(format!(
                "frames of {} and {} particles",
                n,
                f.len()
            )));
        }
        if b.points.len() != b.normals.len() {
            return Err(DiffError::Shape(format!(
                "{} boundary points but {} normals",
                b.points.len(),
                b.normals.len()
            )));
        }
        let pts: Vec<[f32; 3]> = b
            .points
            .iter()
            .map(|p| p.map(|v| v.to_f64() as f32))
            .collect();
        self.config
            .check_container(&pts)
            .map_err(|e| DiffError::Shape(e.to_string()))
    }

    fn trace(&self, b: &Boundary<T>, s: &Frames<T>) -> Result<Trace<T>, DiffError> {
        self.check(b, s)?;
        let c = &self.config;
        let (h, l) = (c.history, c.latent);
        let n = s.n();
        let walls_pts: &[[T; 3]] = if c.wall_particles { &b.points } else { &[] };
        let nn = n + walls_pts.len();
        let x: Vec<[T; 3]> = s.frames[h].iter().chain(walls_pts).copied().collect();
        let mut types = vec![FLUID; n];
        types.resize(nn, SOLID_WALL);
        let r = T::of(c.radius);
        let (vm, vs, am, as_) = c.effective_stats();
        let walls = walls_of(&self.config, b);
        let (one, emb) = (T::one(), c.embedding_width());
        let width = c.node_inputs();
        let clamp = |v: T| {
            if v < -one {
                -one
            } else if v > one {
                one
            } else {
                v
            }
        };
        let mut node = vec![T::zero(); nn * width];
        for i in 0..nn {
            let row = &mut node[i * width..(i + 1) * width];
            for t in 0..h {
                for a in 0..3 {
                    // A wall node's frames are all its point: velocity 0.
                    let v = if i < n {
                        s.frames[t + 1][i][a] - s.frames[t][i][a]
                    } else {
                        T::zero()
                    };
                    row[3 * t + a] = (v - T::of(vm[a])) / T::of(vs[a]);
                }
            }
            for a in 0..3 {
                row[3 * h + a] = clamp((x[i][a] - walls.lo[a]) / r);
                row[3 * h + 3 + a] = clamp((walls.hi[a] - x[i][a]) / r);
            }
            if emb > 0 {
                let t = types[i] as usize;
                row[3 * h + 6..].copy_from_slice(&self.get("embedding")[t * emb..(t + 1) * emb]);
            }
        }
        let csr = neighbors_generic_cpu(&x, &x, c.radius, false);
        let ne = csr.index.len();
        let mut receivers = Vec::with_capacity(ne);
        for i in 0..nn {
            receivers.extend(std::iter::repeat_n(
                i,
                (csr.row_splits[i + 1] - csr.row_splits[i]) as usize,
            ));
        }
        let mut edge = vec![T::zero(); ne * 4];
        for (k, (&i, &j)) in receivers.iter().zip(&csr.index).enumerate() {
            let j = j as usize;
            let d: [T; 3] = std::array::from_fn(|a| match c.displacement {
                Displacement::ReceiverMinusSender => (x[i][a] - x[j][a]) / r,
                Displacement::SenderMinusReceiver => (x[j][a] - x[i][a]) / r,
            });
            edge[4 * k..4 * k + 3].copy_from_slice(&d);
            edge[4 * k + 3] = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        }
        let encoder_node = self.mlp("encoder.node", node, nn, true);
        let encoder_edge = self.mlp("encoder.edge", edge, ne, true);
        let mut v = encoder_node.result.clone();
        let mut e = encoder_edge.result.clone();
        let [so, ro, eo] = c.concat_order.edge_rows(l);
        let [vc, ac] = c.concat_order.node_cols(l);
        let mut blocks = Vec::with_capacity(c.blocks);
        for bk in 0..c.blocks {
            let mut ein = vec![T::zero(); ne * 3 * l];
            for (k, (&i, &j)) in receivers.iter().zip(&csr.index).enumerate() {
                let j = j as usize;
                let row = &mut ein[k * 3 * l..(k + 1) * 3 * l];
                row[so..so + l].copy_from_slice(&v[j * l..(j + 1) * l]);
                row[ro..ro + l].copy_from_slice(&v[i * l..(i + 1) * l]);
                row[eo..eo + l].copy_from_slice(&e[k * l..(k + 1) * l]);
            }
            let et = self.mlp(&format!("processor.{bk}.edge"), ein, ne, true);
            let mut nin = vec![T::zero(); nn * 2 * l];
            for i in 0..nn {
                nin[i * 2 * l + vc..i * 2 * l + vc + l].copy_from_slice(&v[i * l..(i + 1) * l]);
            }
            for (k, &i) in receivers.iter().enumerate() {
                let at = i * 2 * l + ac;
                add_into(&mut nin[at..at + l], &et.result[k * l..(k + 1) * l]);
            }
            let nt = self.mlp(&format!("processor.{bk}.node"), nin, nn, true);
            add_into(&mut v, &nt.result);
            add_into(&mut e, &et.result);
            blocks.push(BlockTape { edge: et, node: nt });
        }
        let decoder = self.mlp("decoder", v, nn, false);
        let acc = &decoder.result;
        let mut frames: Vec<Vec<[T; 3]>> = s.frames[1..].to_vec();
        frames.push(
            (0..n)
                .map(|i| {
                    std::array::from_fn(|a| {
                        let acc = T::of(am[a]) + acc[3 * i + a] * T::of(as_[a]);
                        let vel = (s.frames[h][i][a] - s.frames[h - 1][i][a]) + acc;
                        s.frames[h][i][a] + vel
                    })
                })
                .collect(),
        );
        Ok(Trace {
            x,
            csr,
            receivers,
            types,
            walls,
            encoder_node,
            encoder_edge,
            blocks,
            decoder,
            out: Frames { frames },
        })
    }
}

impl<T: Real> DifferentiableStep for GnsStepCpu<T> {
    type T = T;
    type State = Frames<T>;

    fn parameters(&self) -> Vec<(String, usize)> {
        self.params
            .iter()
            .map(|(n, t)| (n.clone(), t.len()))
            .collect()
    }

    fn forward(&mut self, b: &Boundary<T>, s: &Frames<T>) -> Result<Frames<T>, DiffError> {
        Ok(self.trace(b, s)?.out)
    }

    fn backward(
        &mut self,
        b: &Boundary<T>,
        s: &Frames<T>,
        grad_out: &Frames<T>,
    ) -> Result<StepGrads<T, Frames<T>>, DiffError> {
        let t = self.trace(b, s)?;
        let c = &self.config;
        let (h, l) = (c.history, c.latent);
        let n = s.n();
        if grad_out.frames.len() != h + 1 || grad_out.frames.iter().any(|f| f.len() != n) {
            return Err(DiffError::Shape(format!(
                "output gradient of {} frames of {} particles for a state of {} of {n}",
                grad_out.frames.len(),
                grad_out.n(),
                h + 1
            )));
        }
        let nn = t.x.len();
        let ne = t.csr.index.len();
        let mut grads: Vec<Vec<T>> = self
            .params
            .iter()
            .map(|(_, p)| vec![T::zero(); p.len()])
            .collect();
        let (gx, g_acc) = output_adjoint(c, grad_out, nn);
        let mut gv = self.mlp_backward("decoder", &t.decoder, &g_acc, &mut grads);
        let mut ge = vec![T::zero(); ne * l];
        let [so, ro, eo] = c.concat_order.edge_rows(l);
        let [vc, ac] = c.concat_order.node_cols(l);
        for (bk, bt) in t.blocks.iter().enumerate().rev() {
            // v_out = v + LN(node MLP([v, Σ m])).
            let g_nin =
                self.mlp_backward(&format!("processor.{bk}.node"), &bt.node, &gv, &mut grads);
            for i in 0..nn {
                let at = i * 2 * l + vc;
                add_into(&mut gv[i * l..(i + 1) * l], &g_nin[at..at + l]);
            }
            // e_out = e + m, and m's receiver sums fed the node MLP.
            let mut gm = ge.clone();
            for (k, &i) in t.receivers.iter().enumerate() {
                let at = i * 2 * l + ac;
                add_into(&mut gm[k * l..(k + 1) * l], &g_nin[at..at + l]);
            }
            // m = LN(edge MLP([v_j, v_i, e])).
            let g_ein =
                self.mlp_backward(&format!("processor.{bk}.edge"), &bt.edge, &gm, &mut grads);
            for (k, (&i, &j)) in t.receivers.iter().zip(&t.csr.index).enumerate() {
                let j = j as usize;
                let row = &g_ein[k * 3 * l..(k + 1) * 3 * l];
                add_into(&mut ge[k * l..(k + 1) * l], &row[eo..eo + l]);
                add_into(&mut gv[j * l..(j + 1) * l], &row[so..so + l]);
                add_into(&mut gv[i * l..(i + 1) * l], &row[ro..ro + l]);
            }
        }
        let g_node = self.mlp_backward("encoder.node", &t.encoder_node, &gv, &mut grads);
        let g_edge = self.mlp_backward("encoder.edge", &t.encoder_edge, &ge, &mut grads);
        let width = c.node_inputs();
        let emb = c.embedding_width();
        if emb > 0 {
            let k = self.at("embedding");
            let off = 3 * h + 6;
            for (i, &ty) in t.types.iter().enumerate() {
                for q in 0..emb {
                    let g = &mut grads[k][ty as usize * emb + q];
                    *g = *g + g_node[i * width + off + q];
                }
            }
        }
        let (state, g_points) = feature_adjoint(
            c,
            self.dropped,
            &Nodes {
                x: &t.x,
                n,
                receivers: &t.receivers,
                senders: &t.csr.index,
                walls: &t.walls,
                points: b.points.len(),
            },
            &g_node,
            &g_edge,
            gx,
        );
        Ok(StepGrads {
            state,
            boundary_points: g_points,
            boundary_normals: vec![[T::zero(); 3]; b.points.len()],
            weights: grads,
        })
    }
}

/// The walls the features measure to: the config's bounds, or with
/// `bounds_from_boundary` and a boundary, its bounding box.
pub(crate) fn walls_of<T: Real>(c: &GnsConfig, b: &Boundary<T>) -> Walls<T> {
    if !c.bounds_from_boundary || b.points.is_empty() {
        return Walls {
            lo: c.bounds.map(|a| T::of(a[0])),
            hi: c.bounds.map(|a| T::of(a[1])),
            extremes: None,
        };
    }
    let (mut lo_i, mut hi_i) = ([0usize; 3], [0usize; 3]);
    for (k, p) in b.points.iter().enumerate() {
        for a in 0..3 {
            if p[a] < b.points[lo_i[a]][a] {
                lo_i[a] = k;
            }
            if p[a] > b.points[hi_i[a]][a] {
                hi_i[a] = k;
            }
        }
    }
    Walls {
        lo: std::array::from_fn(|a| b.points[lo_i[a]][a]),
        hi: std::array::from_fn(|a| b.points[hi_i[a]][a]),
        extremes: Some((lo_i, hi_i)),
    }
}

/// The node side of a step that the features' position terms read.
pub(crate) struct Nodes<'a, T> {
    /// Node positions, newest frame `[N]` (fluid then walls).
    pub x: &'a [[T; 3]],
    /// Fluid nodes (the first `n`).
    pub n: usize,
    /// Each edge's receiver and sender.
    pub receivers: &'a [usize],
    pub senders: &'a [u32],
    pub walls: &'a Walls<T>,
    /// Boundary points (wall nodes or not).
    pub points: usize,
}

/// The start of the backward from `grad_out = ∂L/∂(F_1 … F_h, x')`: the history shift and
/// the integrator `x' = F_h + (F_h − F_{h−1}) + ā + â·σ_a`. Returns `∂L/∂` each node's
/// position in each input frame so far (`[h + 1][nn]`) and `∂L/∂â` (`[nn, 3]`, zero on the
/// wall nodes, whose predictions are discarded).
pub(crate) fn output_adjoint<T: Real>(
    c: &GnsConfig,
    grad_out: &Frames<T>,
    nn: usize,
) -> (Vec<Vec<[T; 3]>>, Vec<T>) {
    let h = c.history;
    let n = grad_out.n();
    let (_, _, _, as_) = c.effective_stats();
    let mut gx = vec![vec![[T::zero(); 3]; nn]; h + 1];
    // The history shift: output frame t is input frame t + 1.
    for tt in 0..h {
        add3(&mut gx[tt + 1][..n], &grad_out.frames[tt]);
    }
    let mut g_acc = vec![T::zero(); nn * 3];
    for i in 0..n {
        for a in 0..3 {
            let g = grad_out.frames[h][i][a];
            gx[h][i][a] = gx[h][i][a] + g + g;
            gx[h - 1][i][a] = gx[h - 1][i][a] - g;
            g_acc[3 * i + a] = g * T::of(as_[a]);
        }
    }
    (gx, g_acc)
}

/// The features' position terms, from the gradients of the node features `g_node`
/// (`[nn, node_inputs]`) and the edge features `g_edge` (`[E, 4]`), added to `gx`; then
/// the fluid's frames' gradients and the boundary points' (a wall node's frames summed,
/// the bounding box's extremes).
pub(crate) fn feature_adjoint<T: Real>(
    c: &GnsConfig,
    dropped: Option<GnsDroppedTerm>,
    nodes: &Nodes<'_, T>,
    g_node: &[T],
    g_edge: &[T],
    mut gx: Vec<Vec<[T; 3]>>,
) -> (Frames<T>, Vec<[T; 3]>) {
    let h = c.history;
    let nn = nodes.x.len();
    let n = nodes.n;
    let width = c.node_inputs();
    let (_, vs, _, _) = c.effective_stats();
    let zero3 = [T::zero(); 3];
    let r = T::of(c.radius);
    let one = T::one();
    if dropped != Some(GnsDroppedTerm::VelocityHistory) {
        for i in 0..nn {
            for tt in 0..h {
                for a in 0..3 {
                    let g = g_node[i * width + 3 * tt + a] / T::of(vs[a]);
                    gx[tt + 1][i][a] = gx[tt + 1][i][a] + g;
                    gx[tt][i][a] = gx[tt][i][a] - g;
                }
            }
        }
    }
    let walls = nodes.walls;
    let (mut g_lo, mut g_hi) = (zero3, zero3);
    if dropped != Some(GnsDroppedTerm::WallDistances) {
        let inside = |u: T| -one < u && u < one;
        for i in 0..nn {
            for a in 0..3 {
                let xi = nodes.x[i][a];
                if inside((xi - walls.lo[a]) / r) {
                    let g = g_node[i * width + 3 * h + a] / r;
                    gx[h][i][a] = gx[h][i][a] + g;
                    g_lo[a] = g_lo[a] - g;
                }
                if inside((walls.hi[a] - xi) / r) {
                    let g = g_node[i * width + 3 * h + 3 + a] / r;
                    gx[h][i][a] = gx[h][i][a] - g;
                    g_hi[a] = g_hi[a] + g;
                }
            }
        }
    }
    if dropped != Some(GnsDroppedTerm::EdgePositions) {
        let sign = match c.displacement {
            Displacement::ReceiverMinusSender => one,
            Displacement::SenderMinusReceiver => -one,
        };
        let x = nodes.x;
        for (k, (&i, &j)) in nodes.receivers.iter().zip(nodes.senders).enumerate() {
            let j = j as usize;
            let d: [T; 3] = std::array::from_fn(|a| sign * (x[i][a] - x[j][a]) / r);
            let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let ge = &g_edge[4 * k..4 * k + 4];
            for a in 0..3 {
                // ‖d‖'s gradient d/‖d‖; a self-edge's d is 0 whatever the positions.
                let mut gd = ge[a];
                if norm > T::zero() {
                    gd = gd + ge[3] * d[a] / norm;
                }
                let g = sign * gd / r;
                gx[h][i][a] = gx[h][i][a] + g;
                gx[h][j][a] = gx[h][j][a] - g;
            }
        }
    }
    // Fluid frames; a wall node's frames are all its boundary point.
    let mut g_points = vec![zero3; nodes.points];
    for frame in &gx {
        for (w, g) in frame[n..].iter().enumerate() {
            for a in 0..3 {
                g_points[w][a] = g_points[w][a] + g[a];
            }
        }
    }
    if let Some((lo_i, hi_i)) = walls.extremes {
        for a in 0..3 {
            g_points[lo_i[a]][a] = g_points[lo_i[a]][a] + g_lo[a];
            g_points[hi_i[a]][a] = g_points[hi_i[a]][a] + g_hi[a];
        }
    }
    let frames = gx
        .into_iter()
        .map(|mut f| {
            f.truncate(n);
            f
        })
        .collect();
    (Frames { frames }, g_points)
}
