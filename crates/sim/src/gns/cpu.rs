//! The CPU twin of GNS: features, encoder, processor, decoder and the integrator, and the
//! backward of the network to every parameter, on `lf-nn`'s CPU twins (the GEMM's, the
//! dense backward's, the message-passing stages'), in the order the GPU runs them.

use std::collections::BTreeMap;

use lf_grid::{Csr, TransposedCsr, neighbors_by_cells_cpu, transpose_csr_cpu};
use lf_nn::graph::{
    LAYER_NORM_EPS, RowStats, csr_row_ids_cpu, gather_add_cpu, layer_norm_cpu,
    layer_norm_grad_input_cpu, layer_norm_grad_params_cpu, segment_sum_cpu,
};
use lf_nn::{CpuView, CpuViewMut, dense_grad_input_cpu, dense_grad_params_cpu, gemm_cpu};

use super::{Displacement, Gns, GnsState, SOLID_WALL};

/// The edges: CSR by receiver (row i, senders `index`), each row ascending; the rows' ids
/// and the transposed lists (per sender) the backward sums over.
#[derive(Clone, Debug)]
pub struct Graph {
    pub csr: Csr,
    pub row_ids: Vec<u32>,
    pub transposed: TransposedCsr,
}

impl Graph {
    pub fn new(csr: Csr) -> Self {
        let n = csr.rows();
        Self {
            row_ids: csr_row_ids_cpu(&csr.row_splits),
            transposed: transpose_csr_cpu(&csr, n),
            csr,
        }
    }

    /// Every pair within `radius` (`‖x_i − x_j‖² ≤ fl(r²)` in f32), each node its own
    /// neighbour (LagrangeBench's `mask_self=False`).
    pub fn radius(nodes: &[[f32; 3]], radius: f32) -> Self {
        Self::new(neighbors_by_cells_cpu(nodes, nodes, radius, false))
    }

    pub fn edges(&self) -> usize {
        self.csr.index.len()
    }
}

/// The network's inputs: `node [n, node_inputs]`, `edge [E, 4]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Features {
    pub node: Vec<f32>,
    pub edge: Vec<f32>,
}

/// LagrangeBench's `physical_feature_builder` (in f32): per node the `history` frame
/// velocities `x_{t+1} − x_t` normalised, the wall distances `(x − lo, hi − x) / r`
/// clipped to [−1, 1], the type's embedding; per edge `d = (x_i − x_j)/r` (or
/// `(x_j − x_i)/r`) and `‖d‖`. `frames` is `[history + 1][n]`, oldest first.
pub fn features_cpu(gns: &Gns, frames: &[Vec<[f32; 3]>], types: &[u32], graph: &Graph) -> Features {
    let c = &gns.config;
    let h = c.history;
    assert_eq!(frames.len(), h + 1, "GNS needs history + 1 frames");
    let n = frames[h].len();
    assert_eq!(types.len(), n);
    let (vm, vs, _, _) = c.effective_stats();
    let emb = c.embedding_width();
    let width = c.node_inputs();
    let mut node = vec![0.0f32; n * width];
    let x = &frames[h];
    let r = c.radius;
    for i in 0..n {
        let row = &mut node[i * width..(i + 1) * width];
        for t in 0..h {
            for k in 0..3 {
                let v = frames[t + 1][i][k] - frames[t][i][k];
                row[3 * t + k] = (v - vm[k]) / vs[k];
            }
        }
        for k in 0..3 {
            row[3 * h + k] = ((x[i][k] - c.bounds[k][0]) / r).clamp(-1.0, 1.0);
            row[3 * h + 3 + k] = ((c.bounds[k][1] - x[i][k]) / r).clamp(-1.0, 1.0);
        }
        if emb > 0 {
            let t = types[i] as usize;
            row[3 * h + 6..].copy_from_slice(&gns.get("embedding")[t * emb..(t + 1) * emb]);
        }
    }
    let mut edge = vec![0.0f32; graph.edges() * 4];
    for i in 0..n {
        for k in graph.csr.row_splits[i] as usize..graph.csr.row_splits[i + 1] as usize {
            let j = graph.csr.index[k] as usize;
            let d: [f32; 3] = std::array::from_fn(|a| match c.displacement {
                Displacement::ReceiverMinusSender => (x[i][a] - x[j][a]) / r,
                Displacement::SenderMinusReceiver => (x[j][a] - x[i][a]) / r,
            });
            edge[4 * k..4 * k + 3].copy_from_slice(&d);
            edge[4 * k + 3] = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        }
    }
    Features { node, edge }
}

fn cv(data: &[f32], stride: usize, offset: usize) -> CpuView<'_> {
    CpuView {
        data,
        stride,
        offset,
    }
}

fn cvm(data: &mut [f32], stride: usize, offset: usize) -> CpuViewMut<'_> {
    CpuViewMut {
        data,
        stride,
        offset,
    }
}

/// `[in, out]` → `[out, in]` (haiku's `w` to the dense twins' torch layout).
fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0f32; w.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = w[r * cols + c];
        }
    }
    t
}

/// What one MLP's forward keeps for its backward.
#[derive(Clone, Debug, Default)]
pub struct MlpTape {
    /// Each linear layer's input as read (before the ReLU of layers after the first).
    pub inputs: Vec<Vec<f32>>,
    /// The last linear layer's output.
    pub out: Vec<f32>,
    /// With a LayerNorm: its rows' statistics and its output.
    pub stats: Vec<RowStats>,
    pub normed: Vec<f32>,
}

impl MlpTape {
    /// The MLP's result: the LayerNorm's output, or the last layer's.
    pub fn result(&self) -> &[f32] {
        if self.stats.is_empty() {
            &self.out
        } else {
            &self.normed
        }
    }
}

/// `relu?(a)·w + b` for `rows` rows (`gemm_cpu`, ascending sums).
fn linear(a: &[f32], rows: usize, w: &[f32], b: &[f32], relu: bool) -> Vec<f32> {
    let (k, n) = (w.len() / b.len(), b.len());
    let mut y = vec![0.0f32; rows * n];
    gemm_cpu(
        cv(a, k, 0),
        rows,
        w,
        b,
        k,
        n,
        &mut y,
        n,
        0,
        relu,
        false,
        None,
    );
    y
}

/// The MLP `name` from its layer `first` on, `x` being that layer's input (or, for
/// `first = 1`, its pre-activation input), then its LayerNorm if it has one.
fn mlp_from(gns: &Gns, name: &str, first: usize, x: Vec<f32>, rows: usize, norm: bool) -> MlpTape {
    let layers = gns.config.mlp_layers;
    let mut tape = MlpTape::default();
    let mut a = x;
    for k in first..layers {
        let w = gns.get(&format!("{name}.linear_{k}.w"));
        let b = gns.get(&format!("{name}.linear_{k}.b"));
        let y = linear(&a, rows, w, b, k > 0);
        tape.inputs.push(a);
        a = y;
    }
    tape.out = a;
    if norm {
        let l = gns.config.latent;
        let mut normed = vec![0.0f32; rows * l];
        tape.stats = layer_norm_cpu(
            cv(&tape.out, l, 0),
            rows,
            l,
            gns.get(&format!("{name}.layer_norm.scale")),
            gns.get(&format!("{name}.layer_norm.offset")),
            LAYER_NORM_EPS,
            Some(cvm(&mut normed, l, 0)),
            None,
        );
        tape.normed = normed;
    }
    tape
}

/// One interaction block's record.
#[derive(Clone, Debug, Default)]
pub struct BlockTape {
    /// The block's input node and edge latents.
    pub v: Vec<f32>,
    pub e: Vec<f32>,
    /// The edge MLP's first layer output `pre0` (its layers ≥ 1 in `edge`).
    pub pre0: Vec<f32>,
    pub edge: MlpTape,
    /// The node MLP's input `[v_i, Σ m]` (in the convention's order) and its record.
    pub node_in: Vec<f32>,
    pub node: MlpTape,
}

/// A forward's record: the features, every stage's activations, the normalised
/// acceleration.
#[derive(Clone, Debug)]
pub struct Forward {
    pub features: Features,
    pub encoder_node: MlpTape,
    pub encoder_edge: MlpTape,
    pub blocks: Vec<BlockTape>,
    /// The processor's output node latents (the decoder's input).
    pub latent: Vec<f32>,
    pub decoder: MlpTape,
    /// `[n, 3]`, normalised.
    pub acc: Vec<f32>,
}

/// The first layer of block `b`'s edge MLP: `e·W_e + b`, then `+ P[j, ..L] + P[i, L..]`
/// with `P = v·[W_s | W_r]` (`gather_add`).
fn edge_first_layer(gns: &Gns, b: usize, v: &[f32], e: &[f32], graph: &Graph) -> Vec<f32> {
    let l = gns.config.latent;
    let n = v.len() / l;
    let (w_e, w_sr) = gns.edge_first_layer(b);
    let bias = gns.get(&format!("processor.{b}.edge.linear_0.b"));
    let mut pre0 = linear(e, graph.edges(), &w_e, bias, false);
    let p = linear(v, n, &w_sr, &vec![0.0; 2 * l], false);
    gather_add_cpu(
        l,
        cv(&p, 2 * l, 0),
        &graph.csr.index,
        Some((cv(&p, 2 * l, l), &graph.row_ids)),
        cvm(&mut pre0, l, 0),
        true,
    );
    pre0
}

/// The network on `frames` (`[history + 1][n]` of every node), the nodes' `types` and
/// the edges: the normalised acceleration of every node and what the backward needs.
pub fn forward_cpu(gns: &Gns, frames: &[Vec<[f32; 3]>], types: &[u32], graph: &Graph) -> Forward {
    let c = &gns.config;
    let l = c.latent;
    let n = types.len();
    let ne = graph.edges();
    let features = features_cpu(gns, frames, types, graph);
    let encoder_node = mlp_from(gns, "encoder.node", 0, features.node.clone(), n, true);
    let encoder_edge = mlp_from(gns, "encoder.edge", 0, features.edge.clone(), ne, true);
    let mut v = encoder_node.normed.clone();
    let mut e = encoder_edge.normed.clone();
    let [vc, ac] = c.concat_order.node_cols(l);
    let mut blocks = Vec::with_capacity(c.blocks);
    for b in 0..c.blocks {
        let pre0 = edge_first_layer(gns, b, &v, &e, graph);
        let edge = mlp_from(
            gns,
            &format!("processor.{b}.edge"),
            1,
            pre0.clone(),
            ne,
            true,
        );
        let mut node_in = vec![0.0f32; n * 2 * l];
        for i in 0..n {
            node_in[i * 2 * l + vc..i * 2 * l + vc + l].copy_from_slice(&v[i * l..(i + 1) * l]);
        }
        segment_sum_cpu(
            &graph.csr.row_splits,
            None,
            cv(&edge.normed, l, 0),
            l,
            cvm(&mut node_in, 2 * l, ac),
            false,
        );
        let node = mlp_from(
            gns,
            &format!("processor.{b}.node"),
            0,
            node_in.clone(),
            n,
            true,
        );
        let v_new: Vec<f32> = v.iter().zip(&node.normed).map(|(a, m)| a + m).collect();
        let e_new: Vec<f32> = e.iter().zip(&edge.normed).map(|(a, m)| a + m).collect();
        blocks.push(BlockTape {
            v: std::mem::replace(&mut v, v_new),
            e: std::mem::replace(&mut e, e_new),
            pre0,
            edge,
            node_in,
            node,
        });
    }
    let decoder = mlp_from(gns, "decoder", 0, v.clone(), n, false);
    Forward {
        features,
        encoder_node,
        encoder_edge,
        blocks,
        latent: v,
        acc: decoder.out.clone(),
        decoder,
    }
}

/// LagrangeBench's `integrate_fn` for `acc` (normalised): `a = mean + acc·std`,
/// `v' = (x_t − x_{t−1}) + a`, `x' = x_t + v'`.
pub fn integrate(gns: &Gns, frames: &[Vec<[f32; 3]>], acc: &[f32]) -> Vec<[f32; 3]> {
    let (_, _, am, as_) = gns.config.effective_stats();
    let h = frames.len() - 1;
    frames[h]
        .iter()
        .zip(&frames[h - 1])
        .enumerate()
        .map(|(i, (x, xp))| {
            std::array::from_fn(|k| {
                let a = am[k] + acc[3 * i + k] * as_[k];
                let v = (x[k] - xp[k]) + a;
                x[k] + v
            })
        })
        .collect()
}

/// The nodes of a state (fluid, then the boundary with a still history) and their types.
pub fn nodes(state: &GnsState) -> (Vec<Vec<[f32; 3]>>, Vec<u32>) {
    let frames: Vec<Vec<[f32; 3]>> = state
        .frames
        .iter()
        .map(|f| f.iter().chain(&state.boundary).copied().collect())
        .collect();
    let nf = state.positions().len();
    let mut types = vec![super::FLUID; nf];
    types.resize(nf + state.boundary.len(), SOLID_WALL);
    (frames, types)
}

/// One step of the CPU twin: the next state (the fluid moved, the boundary kept).
pub fn step_cpu(gns: &Gns, state: &GnsState) -> GnsState {
    let (frames, types) = nodes(state);
    let graph = Graph::radius(&frames[frames.len() - 1], gns.config.radius);
    let fwd = forward_cpu(gns, &frames, &types, &graph);
    let nf = state.positions().len();
    let next = integrate(gns, &frames, &fwd.acc);
    let mut out = state.clone();
    out.frames.remove(0);
    out.frames.push(next[..nf].to_vec());
    out
}

/// Gradients of every parameter, by name and in the parameters' layouts.
pub type Grads = BTreeMap<String, Vec<f32>>;

/// The backward of one MLP from `g` (of its result) to the input of its layer `first`
/// (for `first = 1` the gradient of `pre0`); parameter gradients into `grads`.
fn mlp_backward(
    gns: &Gns,
    name: &str,
    first: usize,
    tape: &MlpTape,
    g: &[f32],
    grads: &mut Grads,
) -> Vec<f32> {
    let c = &gns.config;
    let l = c.latent;
    let mut g = g.to_vec();
    if !tape.stats.is_empty() {
        let rows = tape.stats.len();
        let scale = gns.get(&format!("{name}.layer_norm.scale"));
        let mut gx = vec![0.0f32; rows * l];
        layer_norm_grad_input_cpu(
            cv(&tape.out, l, 0),
            &tape.stats,
            cv(&g, l, 0),
            rows,
            l,
            scale,
            cvm(&mut gx, l, 0),
            false,
        );
        let (gs, go) =
            layer_norm_grad_params_cpu(cv(&tape.out, l, 0), &tape.stats, cv(&g, l, 0), rows, l);
        grads.insert(format!("{name}.layer_norm.scale"), gs);
        grads.insert(format!("{name}.layer_norm.offset"), go);
        g = gx;
    }
    for (i, k) in (first..c.mlp_layers).enumerate().rev() {
        let w = gns.get(&format!("{name}.linear_{k}.w"));
        let out_f = gns.get(&format!("{name}.linear_{k}.b")).len();
        let in_f = w.len() / out_f;
        let x = &tape.inputs[i];
        let rows = x.len() / in_f;
        let relu = k > 0;
        let p = dense_grad_params_cpu(cv(x, in_f, 0), cv(&g, out_f, 0), rows, in_f, out_f, relu);
        grads.insert(
            format!("{name}.linear_{k}.w"),
            transpose(&p.weight, out_f, in_f),
        );
        grads.insert(format!("{name}.linear_{k}.b"), p.bias);
        let mut gx = vec![0.0f32; rows * in_f];
        let wt = transpose(w, in_f, out_f);
        dense_grad_input_cpu(
            cv(x, in_f, 0),
            cv(&g, out_f, 0),
            rows,
            &wt,
            in_f,
            out_f,
            relu,
            &mut gx,
            in_f,
            0,
            false,
        );
        g = gx;
    }
    g
}

/// The gradients of `L = Σ acc·g_acc` (`acc` the normalised output of [`forward_cpu`])
/// with respect to every parameter.
pub fn backward_cpu(
    gns: &Gns,
    fwd: &Forward,
    types: &[u32],
    graph: &Graph,
    g_acc: &[f32],
) -> Grads {
    let c = &gns.config;
    let l = c.latent;
    let n = types.len();
    let ne = graph.edges();
    let mut grads = Grads::new();
    let mut gv = mlp_backward(gns, "decoder", 0, &fwd.decoder, g_acc, &mut grads);
    let mut ge = vec![0.0f32; ne * l];
    let [vc, ac] = c.concat_order.node_cols(l);
    for (b, t) in fwd.blocks.iter().enumerate().rev() {
        // Node update: v_out = v + LN(node MLP([v, Σ m])).
        let g_in = mlp_backward(
            gns,
            &format!("processor.{b}.node"),
            0,
            &t.node,
            &gv,
            &mut grads,
        );
        for i in 0..n {
            for k in 0..l {
                gv[i * l + k] += g_in[i * 2 * l + vc + k];
            }
        }
        // e_out = e + m, and Σ m fed the node MLP: g_m = g_e_out + gather(g_Σ).
        let mut gm = ge.clone();
        gather_add_cpu(
            l,
            cv(&g_in, 2 * l, ac),
            &graph.row_ids,
            None,
            cvm(&mut gm, l, 0),
            true,
        );
        // m = LN(edge MLP): down to its first layer's output.
        let g_pre0 = mlp_backward(
            gns,
            &format!("processor.{b}.edge"),
            1,
            &t.edge,
            &gm,
            &mut grads,
        );
        // pre0 = e·W_e + bias + P[j, ..L] + P[i, L..], P = v·[W_s | W_r].
        let (w_e, w_sr) = gns.edge_first_layer(b);
        let p = dense_grad_params_cpu(cv(&t.e, l, 0), cv(&g_pre0, l, 0), ne, l, l, false);
        let g_we = transpose(&p.weight, l, l);
        grads.insert(format!("processor.{b}.edge.linear_0.b"), p.bias);
        dense_grad_input_cpu(
            cv(&t.e, l, 0),
            cv(&g_pre0, l, 0),
            ne,
            &transpose(&w_e, l, l),
            l,
            l,
            false,
            &mut ge,
            l,
            0,
            true,
        );
        let mut gp = vec![0.0f32; n * 2 * l];
        segment_sum_cpu(
            &graph.transposed.row_splits,
            Some(&graph.transposed.pair),
            cv(&g_pre0, l, 0),
            l,
            cvm(&mut gp, 2 * l, 0),
            false,
        );
        segment_sum_cpu(
            &graph.csr.row_splits,
            None,
            cv(&g_pre0, l, 0),
            l,
            cvm(&mut gp, 2 * l, l),
            false,
        );
        let psr = dense_grad_params_cpu(cv(&t.v, l, 0), cv(&gp, 2 * l, 0), n, l, 2 * l, false);
        let g_wsr = transpose(&psr.weight, 2 * l, l); // [L, 2L]
        dense_grad_input_cpu(
            cv(&t.v, l, 0),
            cv(&gp, 2 * l, 0),
            n,
            &transpose(&w_sr, l, 2 * l),
            l,
            2 * l,
            false,
            &mut gv,
            l,
            0,
            true,
        );
        let [s, r, e] = c.concat_order.edge_rows(l);
        let mut gw = vec![0.0f32; 3 * l * l];
        for t in 0..l {
            gw[(e + t) * l..(e + t + 1) * l].copy_from_slice(&g_we[t * l..(t + 1) * l]);
            gw[(s + t) * l..(s + t + 1) * l].copy_from_slice(&g_wsr[t * 2 * l..t * 2 * l + l]);
            gw[(r + t) * l..(r + t + 1) * l]
                .copy_from_slice(&g_wsr[t * 2 * l + l..(t + 1) * 2 * l]);
        }
        grads.insert(format!("processor.{b}.edge.linear_0.w"), gw);
    }
    let g_node = mlp_backward(gns, "encoder.node", 0, &fwd.encoder_node, &gv, &mut grads);
    mlp_backward(gns, "encoder.edge", 0, &fwd.encoder_edge, &ge, &mut grads);
    let emb = c.embedding_width();
    if emb > 0 {
        let width = c.node_inputs();
        let off = 3 * c.history + 6;
        let mut g = vec![0.0f32; c.particle_types * emb];
        for (i, &t) in types.iter().enumerate() {
            for k in 0..emb {
                g[t as usize * emb + k] += g_node[i * width + off + k];
            }
        }
        grads.insert("embedding".into(), g);
    }
    grads
}
