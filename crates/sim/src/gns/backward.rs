//! The backward of GNS on the GPU, stage for stage [`super::cpu::backward_cpu`]: a forward
//! that keeps each block's activations ([`GpuSimulator::set_tape`]), then the MLPs through
//! [`DenseBackward`] and [`LayerNormBackward`], the aggregation's backward as a
//! [`GatherAdd`] of the receivers' gradients onto their edges, the first edge layer's node
//! part as [`SegmentSum`]s per sender (over the transposed lists, [`CsrTranspose`]) and per
//! receiver, and the embedding's as a segment sum over the nodes grouped by type. Strided
//! additions of one view into another are segment sums over rows of one entry.

use lf_gpu::{Gpu, GpuBuf, wgpu};
use lf_grid::CsrTranspose;
use lf_nn::{
    DenseBackward, DenseBackwardInputs, GatherAdd, GatherAddInputs, LayerNormBackward,
    LayerNormBackwardInputs, MatView, SegmentSum, SegmentSumInputs,
};

use super::cpu::Grads;
use super::gpu::{GpuSimulator, Mlp};
use super::{FLUID, Gns, SOLID_WALL};
use crate::SimError;

/// `[in, out]` ↔ `[out, in]`.
fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0f32; w.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = w[r * cols + c];
        }
    }
    t
}

/// One MLP's backward (its layers from `first` on).
struct MlpBackward {
    name: String,
    first: usize,
    latent: usize,
    layers: Vec<DenseBackward>,
    norm: Option<LayerNormBackward>,
}

impl MlpBackward {
    fn new(gpu: &Gpu, gns: &Gns, name: &str, first: usize, norm: bool) -> Self {
        let layers = (first..gns.config.mlp_layers)
            .map(|k| {
                let w = gns.get(&format!("{name}.linear_{k}.w"));
                let out = gns.get(&format!("{name}.linear_{k}.b")).len();
                let inp = w.len() / out;
                DenseBackward::new(gpu, &transpose(w, inp, out), inp, out)
            })
            .collect();
        Self {
            name: name.into(),
            first,
            latent: gns.config.latent,
            layers,
            norm: norm.then(|| LayerNormBackward::new(gpu, gns.config.latent)),
        }
    }

    /// From `upstream` (of the MLP's result) down to the input of its layer `first`:
    /// `inputs[i]` is layer `first + i`'s input as the forward read it, `ln_x` the
    /// LayerNorm's input; the gradients pass through `scratch` (two buffers of
    /// `[rows, latent]`); the last lands in `grad_input` (written or added).
    #[allow(clippy::too_many_arguments)]
    fn record(
        &mut self,
        gpu: &Gpu,
        enc: &mut wgpu::CommandEncoder,
        mlp: &Mlp,
        rows: usize,
        upstream: MatView<'_>,
        ln_x: MatView<'_>,
        inputs: &[MatView<'_>],
        scratch: [&GpuBuf<f32>; 2],
        grad_input: Option<(MatView<'_>, bool)>,
    ) {
        let l = self.latent;
        let mut g = upstream;
        let mut next = 0;
        if let (Some(nb), Some(nf)) = (self.norm.as_mut(), mlp.norm.as_ref()) {
            let last_layer = self.layers.is_empty();
            let (dst, acc) = match (last_layer, grad_input) {
                (true, Some((gi, acc))) => (Some(gi), acc),
                (true, None) => (None, false),
                (false, _) => (Some(MatView::full(scratch[0], l)), false),
            };
            let mut pass = enc.begin_compute_pass(&Default::default());
            nb.record(
                gpu,
                &mut pass,
                &nf.scale,
                &LayerNormBackwardInputs {
                    x: ln_x,
                    stats: &nf.stats,
                    upstream: g,
                    rows,
                    grad_x: dst,
                    accumulate: acc,
                },
            );
            g = MatView::full(scratch[0], l);
            next = 1;
        }
        let n_layers = self.layers.len();
        for i in (0..n_layers).rev() {
            let k = self.first + i;
            let (dst, acc) = if i == 0 {
                match grad_input {
                    Some((gi, acc)) => (Some(gi), acc),
                    None => (None, false),
                }
            } else {
                (Some(MatView::full(scratch[next % 2], l)), false)
            };
            self.layers[i].record(
                gpu,
                enc,
                &DenseBackwardInputs {
                    x: inputs[i],
                    upstream: g,
                    rows,
                    relu: k > 0,
                    grad_x: dst,
                    accumulate: acc,
                },
            );
            if let Some(d) = dst {
                g = d;
            }
            next += 1;
        }
    }

    /// The parameter gradients of the last record, haiku's layouts.
    fn read(&self, gpu: &Gpu, grads: &mut Grads) {
        for (i, d) in self.layers.iter().enumerate() {
            let k = self.first + i;
            let g = d.read(gpu);
            let w = transpose(&g.weight, d.out_features, d.in_features);
            grads.insert(format!("{}.linear_{k}.w", self.name), w);
            grads.insert(format!("{}.linear_{k}.b", self.name), g.bias);
        }
        if let Some(nb) = &self.norm {
            let (s, o) = nb.read(gpu);
            grads.insert(format!("{}.layer_norm.scale", self.name), s);
            grads.insert(format!("{}.layer_norm.offset", self.name), o);
        }
    }
}

struct BlockBackward {
    node: MlpBackward,
    add_v: SegmentSum,
    gather: GatherAdd,
    edge: MlpBackward,
    edge_e: DenseBackward,
    send: SegmentSum,
    recv: SegmentSum,
    edge_sr: DenseBackward,
}

/// The backward's stages and gradient buffers, kept by the simulator between calls.
pub(crate) struct Backward {
    encoder_node: MlpBackward,
    encoder_edge: MlpBackward,
    blocks: Vec<BlockBackward>,
    decoder: MlpBackward,
    transpose: CsrTranspose,
    embedding: SegmentSum,
    identity: GpuBuf<u32>,
    /// The nodes grouped by type: `[types + 1]` splits, the nodes ascending in each.
    type_splits: GpuBuf<u32>,
    type_nodes: GpuBuf<u32>,
    g_acc: GpuBuf<f32>,
    /// `[n, 2L]`: the node latent's gradient in its columns (the rest scratch).
    gv: GpuBuf<f32>,
    g_in: GpuBuf<f32>,
    gp: GpuBuf<f32>,
    node_scratch: [GpuBuf<f32>; 2],
    g_feat: GpuBuf<f32>,
    /// `[e, 4]`: the edge features' gradient (what `lf_train::diff`'s position terms read).
    g_edge_feat: GpuBuf<f32>,
    g_emb: GpuBuf<f32>,
    ge: GpuBuf<f32>,
    gm: GpuBuf<f32>,
    g_pre0: GpuBuf<f32>,
    edge_scratch: [GpuBuf<f32>; 2],
    nodes: usize,
    edges: usize,
}

impl Backward {
    fn new(gpu: &Gpu, gns: &Gns) -> Self {
        let c = &gns.config;
        let blocks = (0..c.blocks)
            .map(|b| {
                let (w_e, w_sr) = gns.edge_first_layer(b);
                let l = c.latent;
                BlockBackward {
                    node: MlpBackward::new(gpu, gns, &format!("processor.{b}.node"), 0, true),
                    add_v: SegmentSum::new(gpu),
                    gather: GatherAdd::new(gpu),
                    edge: MlpBackward::new(gpu, gns, &format!("processor.{b}.edge"), 1, true),
                    edge_e: DenseBackward::new(gpu, &transpose(&w_e, l, l), l, l),
                    send: SegmentSum::new(gpu),
                    recv: SegmentSum::new(gpu),
                    edge_sr: DenseBackward::new(gpu, &transpose(&w_sr, l, 2 * l), l, 2 * l),
                }
            })
            .collect();
        let z = |label| gpu.zeros::<f32>(label, 1);
        Self {
            encoder_node: MlpBackward::new(gpu, gns, "encoder.node", 0, true),
            encoder_edge: MlpBackward::new(gpu, gns, "encoder.edge", 0, true),
            blocks,
            decoder: MlpBackward::new(gpu, gns, "decoder", 0, false),
            transpose: CsrTranspose::new(gpu),
            embedding: SegmentSum::new(gpu),
            identity: gpu.zeros("gns.bwd.identity", 1),
            type_splits: gpu.zeros("gns.bwd.type_splits", 1),
            type_nodes: gpu.zeros("gns.bwd.type_nodes", 1),
            g_acc: z("gns.bwd.g_acc"),
            gv: z("gns.bwd.gv"),
            g_in: z("gns.bwd.g_in"),
            gp: z("gns.bwd.gp"),
            node_scratch: [z("gns.bwd.node_scratch"), z("gns.bwd.node_scratch")],
            g_feat: z("gns.bwd.g_feat"),
            g_edge_feat: z("gns.bwd.g_edge_feat"),
            g_emb: gpu.zeros(
                "gns.bwd.g_emb",
                (c.particle_types * c.embedding_width()).max(1),
            ),
            ge: z("gns.bwd.ge"),
            gm: z("gns.bwd.gm"),
            g_pre0: z("gns.bwd.g_pre0"),
            edge_scratch: [z("gns.bwd.edge_scratch"), z("gns.bwd.edge_scratch")],
            nodes: 0,
            edges: 0,
        }
    }

    fn size(&mut self, gpu: &Gpu, gns: &Gns, n: usize, n_fluid: usize, e: usize) {
        let l = gns.config.latent;
        if n != self.nodes {
            self.nodes = n;
            let ids: Vec<u32> = (0..=n as u32).collect();
            self.identity = gpu.upload("gns.bwd.identity", &ids);
            // Fluid nodes have type FLUID, the rest SOLID_WALL (ascending within each).
            let types = gns.config.particle_types;
            let mut splits = vec![0u32; types + 1];
            for t in 0..types {
                let count = match t as u32 {
                    FLUID => n_fluid,
                    SOLID_WALL => n - n_fluid,
                    _ => 0,
                };
                splits[t + 1] = splits[t] + count as u32;
            }
            self.type_splits = gpu.upload("gns.bwd.type_splits", &splits);
            self.type_nodes = gpu.upload("gns.bwd.type_nodes", &ids[..n.max(1)]);
            let z = |len: usize, label| gpu.zeros::<f32>(label, len.max(1));
            self.g_acc = z(3 * n, "gns.bwd.g_acc");
            self.gv = z(n * 2 * l, "gns.bwd.gv");
            self.g_in = z(n * 2 * l, "gns.bwd.g_in");
            self.gp = z(n * 2 * l, "gns.bwd.gp");
            self.node_scratch = [
                z(n * l, "gns.bwd.node_scratch"),
                z(n * l, "gns.bwd.node_scratch"),
            ];
            self.g_feat = z(n * gns.config.node_inputs(), "gns.bwd.g_feat");
        }
        if e > self.edges {
            self.edges = e;
            let z = |label| gpu.zeros::<f32>(label, (e * l).max(1));
            self.ge = z("gns.bwd.ge");
            self.gm = z("gns.bwd.gm");
            self.g_pre0 = z("gns.bwd.g_pre0");
            self.edge_scratch = [z("gns.bwd.edge_scratch"), z("gns.bwd.edge_scratch")];
            self.g_edge_feat = gpu.zeros("gns.bwd.g_edge_feat", (e * 4).max(1));
        }
    }
}

impl GpuSimulator<'_> {
    /// The gradients of the last [`Self::gradients`]' loss with respect to the network's
    /// input features: the nodes' `[n, node_inputs]` and the edges' `[e, 4]` (in the
    /// order of [`Self::neighbour_lists`]); `None` before any backward.
    pub fn feature_gradients(&self) -> Option<(Vec<f32>, Vec<f32>)> {
        let bw = self.backward.as_ref()?;
        let width = self.gns.config.node_inputs();
        let e = self.search.total() as usize;
        Some((
            self.gpu.read_range(&bw.g_feat, 0, self.n * width),
            self.gpu.read_range(&bw.g_edge_feat, 0, 4 * e),
        ))
    }

    /// The network's forward on the current state and the gradients of `L = Σ acc·g_acc`
    /// (`g_acc [n, 3]`, every node) with respect to every parameter, on the GPU. Returns
    /// the normalised acceleration and the gradients (haiku's layouts).
    pub fn gradients(&mut self, g_acc: &[f32]) -> Result<(Vec<f32>, Grads), SimError> {
        self.gradients_of(|_| g_acc.to_vec())
    }

    /// As [`Self::gradients`] for a loss of the forward's own output: `g_acc_of` gets the
    /// normalised acceleration `[n, 3]` and gives `∂L/∂acc` (a trainer's MSE), one
    /// forward for both.
    pub fn gradients_of(
        &mut self,
        g_acc_of: impl FnOnce(&[f32]) -> Vec<f32>,
    ) -> Result<(Vec<f32>, Grads), SimError> {
        self.set_tape(true);
        self.run(false)?;
        let g_acc = g_acc_of(&self.gpu.read_range(&self.bufs.acc, 0, 3 * self.n));
        assert_eq!(g_acc.len(), 3 * self.n, "g_acc must be [n, 3]");
        let gpu = self.gpu;
        let gns = self.gns.clone();
        let c = &gns.config;
        let (l, n) = (c.latent, self.n);
        let e = self.search.total() as usize;
        let mut bw = self
            .backward
            .take()
            .unwrap_or_else(|| Backward::new(gpu, &gns));
        bw.size(gpu, &gns, n, self.n_fluid, e);
        gpu.write(&bw.g_acc, &g_acc);
        let [vc, ac] = c.concat_order.node_cols(l);
        let width = c.node_inputs();
        let sets = &self.bufs.blocks;
        let rs = self.search.row_splits();
        let index = self.search.index();
        let mut enc = gpu.encoder();
        bw.transpose.record(gpu, &mut enc, rs, index, n, n, e);
        let full = |b| MatView::full(b, l);
        let gv = MatView::slice(&bw.gv, 2 * l, vc);
        let ns = [&bw.node_scratch[0], &bw.node_scratch[1]];
        let es = [&bw.edge_scratch[0], &bw.edge_scratch[1]];
        /// The inputs of `count` layers: `first`, then the hidden outputs alternating in `h`.
        fn hidden_inputs<'a>(
            first: MatView<'a>,
            h: &'a [GpuBuf<f32>; 2],
            l: usize,
            count: usize,
        ) -> Vec<MatView<'a>> {
            let mut v = vec![first];
            for k in 1..count {
                v.push(MatView::full(&h[(k - 1) % 2], l));
            }
            v
        }
        let layers = c.mlp_layers;

        // Decoder: acc = MLP(v).
        let last = &sets[c.blocks + 1];
        bw.decoder.record(
            gpu,
            &mut enc,
            &self.decoder,
            n,
            MatView::full(&bw.g_acc, 3),
            MatView::full(&bw.g_acc, 3),
            &hidden_inputs(
                MatView::slice(&last.node_in, 2 * l, vc),
                &last.node_hidden,
                l,
                layers,
            ),
            ns,
            Some((gv, false)),
        );
        // ge starts at 0: nothing after the processor reads the edge latents.
        enc.clear_buffer(&bw.ge.buffer, 0, None);
        for (b, (blk, fwd)) in bw.blocks.iter_mut().zip(&self.blocks).enumerate().rev() {
            let s = &sets[b + 1];
            // Node update: v_out = v + LN(node MLP([v, Σ m])).
            blk.node.record(
                gpu,
                &mut enc,
                &fwd.node,
                n,
                gv,
                full(&s.node_out),
                &hidden_inputs(MatView::full(&s.node_in, 2 * l), &s.node_hidden, l, layers),
                ns,
                Some((MatView::full(&bw.g_in, 2 * l), false)),
            );
            enc.copy_buffer_to_buffer(&bw.ge.buffer, 0, &bw.gm.buffer, 0, (e * l * 4) as u64);
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                blk.add_v.record(
                    gpu,
                    &mut pass,
                    &SegmentSumInputs {
                        row_splits: &bw.identity,
                        rows: n,
                        perm: None,
                        x: MatView::slice(&bw.g_in, 2 * l, vc),
                        cols: l,
                        out: gv,
                        accumulate: true,
                    },
                );
                // g_m = g_e_out + the aggregate's gradient at each edge's receiver.
                blk.gather.record(
                    gpu,
                    &mut pass,
                    &GatherAddInputs {
                        row_splits: rs,
                        index,
                        rows: n,
                        cols: l,
                        a: None,
                        b: Some(MatView::slice(&bw.g_in, 2 * l, ac)),
                        out: full(&bw.gm),
                        accumulate: true,
                    },
                );
            }
            let ln_x = if layers > 1 { &s.edge_out } else { &s.pre0 };
            let edge_inputs = hidden_inputs(full(&s.pre0), &s.edge_hidden, l, layers - 1);
            blk.edge.record(
                gpu,
                &mut enc,
                &fwd.edge,
                e,
                full(&bw.gm),
                full(ln_x),
                &edge_inputs,
                es,
                Some((full(&bw.g_pre0), false)),
            );
            // pre0 = e·W_e + bias + P[j, ..L] + P[i, L..], P = v·[W_s | W_r].
            blk.edge_e.record(
                gpu,
                &mut enc,
                &DenseBackwardInputs {
                    x: full(&s.edge),
                    upstream: full(&bw.g_pre0),
                    rows: e,
                    relu: false,
                    grad_x: Some(full(&bw.ge)),
                    accumulate: true,
                },
            );
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                blk.send.record(
                    gpu,
                    &mut pass,
                    &SegmentSumInputs {
                        row_splits: &bw.transpose.row_splits,
                        rows: n,
                        perm: Some(&bw.transpose.pair),
                        x: full(&bw.g_pre0),
                        cols: l,
                        out: MatView::slice(&bw.gp, 2 * l, 0),
                        accumulate: false,
                    },
                );
                blk.recv.record(
                    gpu,
                    &mut pass,
                    &SegmentSumInputs {
                        row_splits: rs,
                        rows: n,
                        perm: None,
                        x: full(&bw.g_pre0),
                        cols: l,
                        out: MatView::slice(&bw.gp, 2 * l, l),
                        accumulate: false,
                    },
                );
            }
            blk.edge_sr.record(
                gpu,
                &mut enc,
                &DenseBackwardInputs {
                    x: MatView::slice(&s.node_in, 2 * l, vc),
                    upstream: MatView::full(&bw.gp, 2 * l),
                    rows: n,
                    relu: false,
                    grad_x: Some(gv),
                    accumulate: true,
                },
            );
        }
        let s0 = &sets[0];
        bw.encoder_node.record(
            gpu,
            &mut enc,
            &self.encoder_node,
            n,
            gv,
            full(&s0.node_out),
            &hidden_inputs(
                MatView::full(&self.bufs.node_feat, width),
                &s0.node_hidden,
                l,
                layers,
            ),
            ns,
            Some((MatView::full(&bw.g_feat, width), false)),
        );
        bw.encoder_edge.record(
            gpu,
            &mut enc,
            &self.encoder_edge,
            e,
            full(&bw.ge),
            full(&s0.edge_out),
            &hidden_inputs(
                MatView::full(&self.bufs.edge_feat, 4),
                &s0.edge_hidden,
                l,
                layers,
            ),
            es,
            Some((MatView::full(&bw.g_edge_feat, 4), false)),
        );
        let emb = c.embedding_width();
        if emb > 0 {
            let mut pass = enc.begin_compute_pass(&Default::default());
            bw.embedding.record(
                gpu,
                &mut pass,
                &SegmentSumInputs {
                    row_splits: &bw.type_splits,
                    rows: c.particle_types,
                    perm: Some(&bw.type_nodes),
                    x: MatView::slice(&bw.g_feat, width, 3 * c.history + 6),
                    cols: emb,
                    out: MatView::full(&bw.g_emb, emb),
                    accumulate: false,
                },
            );
        }
        gpu.submit(enc);

        let acc = gpu.read_range(&self.bufs.acc, 0, 3 * n);
        let mut grads = Grads::new();
        bw.decoder.read(gpu, &mut grads);
        bw.encoder_node.read(gpu, &mut grads);
        bw.encoder_edge.read(gpu, &mut grads);
        let [rs_, rr, re] = c.concat_order.edge_rows(l);
        for (b, blk) in bw.blocks.iter().enumerate() {
            blk.node.read(gpu, &mut grads);
            blk.edge.read(gpu, &mut grads);
            let ge = blk.edge_e.read(gpu);
            let gsr = blk.edge_sr.read(gpu);
            let (g_we, g_wsr) = (
                transpose(&ge.weight, l, l),
                transpose(&gsr.weight, 2 * l, l),
            );
            let mut gw = vec![0.0f32; 3 * l * l];
            for t in 0..l {
                gw[(re + t) * l..(re + t + 1) * l].copy_from_slice(&g_we[t * l..(t + 1) * l]);
                gw[(rs_ + t) * l..(rs_ + t + 1) * l]
                    .copy_from_slice(&g_wsr[t * 2 * l..t * 2 * l + l]);
                gw[(rr + t) * l..(rr + t + 1) * l]
                    .copy_from_slice(&g_wsr[t * 2 * l + l..(t + 1) * 2 * l]);
            }
            grads.insert(format!("processor.{b}.edge.linear_0.w"), gw);
            grads.insert(format!("processor.{b}.edge.linear_0.b"), ge.bias);
        }
        if emb > 0 {
            grads.insert(
                "embedding".into(),
                gpu.read_range(&bw.g_emb, 0, c.particle_types * emb),
            );
        }
        self.backward = Some(bw);
        Ok((acc, grads))
    }
}
