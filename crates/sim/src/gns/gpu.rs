//! GNS on the GPU: the neighbour lists from the grid's search over every node (fluid and
//! boundary, each its own neighbour), the features (`gns_node_features.wgsl`,
//! `gns_edge_features.wgsl`), the MLPs' linear layers on the shared GEMM, the message
//! passing on `lf_nn::graph`'s stages and the integrator (`gns_integrate.wgsl`). The state
//! is a ring of the last `history + 1` frames of positions. One readback per step: the
//! edge count. The node latent lives in the node MLPs' input `[v_i, Σ m]` itself, so the
//! aggregation writes its half in place.

use bytemuck::Zeroable;
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, dispatch, wgpu};
use lf_grid::{Grid, NeighborSearch, read_totals};
use lf_nn::graph::LAYER_NORM_EPS;
use lf_nn::{
    GatherAdd, GatherAddInputs, Gemm, GemmEpilogue, LayerNorm, MatView, SegmentSum,
    SegmentSumInputs,
};

use super::{Displacement, Gns, GnsState};
use crate::SimError;
use crate::learned::{ParticleSet, Simulate};

const NODE_FEATURES: Shader = lf_gpu::shader!("gns_node_features");
const EDGE_FEATURES: Shader = lf_gpu::shader!("gns_edge_features");
const INTEGRATE: Shader = lf_gpu::shader!("gns_integrate");

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
struct NodeParams {
    n: u32,
    n_fluid: u32,
    history: u32,
    head: u32,
    width: u32,
    emb: u32,
    radius: f32,
    _pad: u32,
    vel_mean: [f32; 4],
    vel_std: [f32; 4],
    lo: [f32; 4],
    hi: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
struct EdgeParams {
    n: u32,
    flags: u32,
    radius: f32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
struct IntegrateParams {
    n: u32,
    n_fluid: u32,
    history: u32,
    head: u32,
    acc_mean: [f32; 4],
    acc_std: [f32; 4],
}

fn vec4(v: [f32; 3]) -> [f32; 4] {
    [v[0], v[1], v[2], 0.0]
}

/// One MLP's layers (from its first GEMM layer on) and its LayerNorm.
pub(super) struct Mlp {
    pub layers: Vec<Gemm>,
    pub norm: Option<LayerNorm>,
}

impl Mlp {
    /// Layers `first..` of the MLP `name` (`w [in, out]` is the GEMM's B as stored).
    fn new(gpu: &Gpu, gns: &Gns, name: &str, first: usize, norm: bool) -> Self {
        let layers = (first..gns.config.mlp_layers)
            .map(|k| {
                let w = gns.get(&format!("{name}.linear_{k}.w"));
                let b = gns.get(&format!("{name}.linear_{k}.b"));
                Gemm::new(gpu, w, b, w.len() / b.len(), b.len())
            })
            .collect();
        let norm = norm.then(|| {
            LayerNorm::new(
                gpu,
                gns.get(&format!("{name}.layer_norm.scale")),
                gns.get(&format!("{name}.layer_norm.offset")),
                LAYER_NORM_EPS,
            )
        });
        Self { layers, norm }
    }

    /// The layers on `x` (`relu_first`: the first of them reads `relu(x)`), the hidden
    /// outputs alternating in `hidden`, the last into `out`.
    #[allow(clippy::too_many_arguments)]
    fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        x: MatView<'_>,
        rows: usize,
        relu_first: bool,
        hidden: [&GpuBuf<f32>; 2],
        out: MatView<'_>,
    ) {
        let last = self.layers.len() - 1;
        let mut a = x;
        for (k, g) in self.layers.iter_mut().enumerate() {
            let dst = if k == last {
                out
            } else {
                MatView::full(hidden[k % 2], g.n)
            };
            let epi = GemmEpilogue {
                relu_a: k > 0 || relu_first,
                ..Default::default()
            };
            g.record(gpu, pass, a, rows, dst, &epi);
            a = dst;
        }
    }
}

/// One interaction block: the edge MLP's first layer as two GEMMs and a gather, its other
/// layers, the aggregation, the node MLP.
pub(super) struct Block {
    edge_e: Gemm,
    edge_sr: Gemm,
    gather: GatherAdd,
    pub edge: Mlp,
    segment: SegmentSum,
    pub node: Mlp,
}

/// One block's activations. The simulator keeps one set for all blocks; a forward for
/// the backward ([`GpuSimulator::gradients`]) keeps one per block.
pub(super) struct BlockBufs {
    /// `[n, 2L]`: the block's input node latent and its aggregate, in the convention's
    /// column order (the node MLP's input).
    pub node_in: GpuBuf<f32>,
    pub node_hidden: [GpuBuf<f32>; 2],
    /// The node MLP's last linear output (its LayerNorm's input).
    pub node_out: GpuBuf<f32>,
    /// `[E, L]`: the block's input edge latent.
    pub edge: GpuBuf<f32>,
    /// The edge MLP's first linear output.
    pub pre0: GpuBuf<f32>,
    pub edge_hidden: [GpuBuf<f32>; 2],
    /// The edge MLP's last linear output (its LayerNorm's input).
    pub edge_out: GpuBuf<f32>,
}

/// Buffers sized by the node or the edge count (grown, never shrunk).
pub(super) struct Buffers {
    pub node_feat: GpuBuf<f32>,
    pub edge_feat: GpuBuf<f32>,
    pub p: GpuBuf<f32>,
    pub acc: GpuBuf<f32>,
    /// The messages `m = LN(edge MLP)` of the block being run.
    pub message: GpuBuf<f32>,
    /// Block 0's set is also the encoder's output and scratch; with a tape, set `b + 1`
    /// holds block b's output latents, the last the decoder's input.
    pub blocks: Vec<BlockBufs>,
    pub nodes: usize,
    pub edges: usize,
}

impl BlockBufs {
    fn new(gpu: &Gpu) -> Self {
        let z = |label| gpu.zeros::<f32>(label, 1);
        Self {
            node_in: z("gns.node_in"),
            node_hidden: [z("gns.node_hidden"), z("gns.node_hidden")],
            node_out: z("gns.node_out"),
            edge: z("gns.edge"),
            pre0: z("gns.pre0"),
            edge_hidden: [z("gns.edge_hidden"), z("gns.edge_hidden")],
            edge_out: z("gns.edge_out"),
        }
    }

    fn grow_nodes(&mut self, gpu: &Gpu, n: usize, l: usize) {
        grow(gpu, &mut self.node_in, n * 2 * l, "gns.node_in");
        for b in self.node_hidden.iter_mut() {
            grow(gpu, b, n * l, "gns.node_hidden");
        }
        grow(gpu, &mut self.node_out, n * l, "gns.node_out");
    }

    fn grow_edges(&mut self, gpu: &Gpu, e: usize, l: usize) {
        for (buf, label) in [
            (&mut self.edge, "gns.edge"),
            (&mut self.pre0, "gns.pre0"),
            (&mut self.edge_out, "gns.edge_out"),
        ] {
            grow(gpu, buf, e * l, label);
        }
        for b in self.edge_hidden.iter_mut() {
            grow(gpu, b, e * l, "gns.edge_hidden");
        }
    }
}

fn grow(gpu: &Gpu, buf: &mut GpuBuf<f32>, len: usize, label: &str) {
    if buf.len < len {
        *buf = gpu.zeros(label, len.max(1));
    }
}

/// The GNS state on the GPU.
pub struct GpuSimulator<'g> {
    pub(super) gpu: &'g Gpu,
    pub(super) gns: Gns,
    pub(super) n_fluid: usize,
    pub(super) n: usize,
    /// `[history + 1][n]` positions; frame t (0 = oldest) at slot `(head + t) % (history + 1)`.
    frames: GpuBuf<[f32; 4]>,
    head: usize,
    /// `[n]`: the newest positions (fluid, then the boundary).
    nodes: GpuBuf<[f32; 4]>,
    grid: Grid,
    pub(super) search: NeighborSearch,
    embedding: GpuBuf<f32>,
    pub(super) encoder_node: Mlp,
    pub(super) encoder_edge: Mlp,
    pub(super) blocks: Vec<Block>,
    pub(super) decoder: Mlp,
    pub(super) bufs: Buffers,
    /// Whether `bufs.blocks` holds a set per block (the last forward kept its record).
    tape: bool,
    pub(super) backward: Option<super::backward::Backward>,
    node_slot: ParamSlot<NodeParams>,
    edge_slot: ParamSlot<EdgeParams>,
    integrate_slot: ParamSlot<IntegrateParams>,
    pipes: [wgpu::ComputePipeline; 3],
}

impl<'g> GpuSimulator<'g> {
    /// The state of a [`ParticleSet`] ([`GnsState::from_set`]).
    pub fn new(gpu: &'g Gpu, gns: &Gns, set: ParticleSet<'_>) -> Result<Self, SimError> {
        Ok(Self::from_state(
            gpu,
            gns,
            &GnsState::from_set(&gns.config, set),
        ))
    }

    pub fn from_state(gpu: &'g Gpu, gns: &Gns, state: &GnsState) -> Self {
        let c = &gns.config;
        let l = c.latent;
        let zeros = |len: usize, label: &str| gpu.zeros::<f32>(label, len.max(1));
        let blocks = (0..c.blocks)
            .map(|b| {
                let (w_e, w_sr) = gns.edge_first_layer(b);
                let bias = gns.get(&format!("processor.{b}.edge.linear_0.b"));
                Block {
                    edge_e: Gemm::new(gpu, &w_e, bias, l, l),
                    edge_sr: Gemm::new(gpu, &w_sr, &vec![0.0; 2 * l], l, 2 * l),
                    gather: GatherAdd::new(gpu),
                    edge: Mlp::new(gpu, gns, &format!("processor.{b}.edge"), 1, true),
                    segment: SegmentSum::new(gpu),
                    node: Mlp::new(gpu, gns, &format!("processor.{b}.node"), 0, true),
                }
            })
            .collect();
        let embedding = if c.embedding_width() > 0 {
            gpu.upload("gns.embedding", gns.get("embedding"))
        } else {
            zeros(1, "gns.embedding")
        };
        let mut s = Self {
            gpu,
            gns: gns.clone(),
            n_fluid: 0,
            n: 0,
            frames: gpu.zeros("gns.frames", 1),
            head: 0,
            nodes: gpu.zeros("gns.nodes", 1),
            grid: Grid::new(gpu),
            search: NeighborSearch::new(gpu),
            embedding,
            encoder_node: Mlp::new(gpu, gns, "encoder.node", 0, true),
            encoder_edge: Mlp::new(gpu, gns, "encoder.edge", 0, true),
            blocks,
            decoder: Mlp::new(gpu, gns, "decoder", 0, false),
            bufs: Buffers {
                node_feat: zeros(1, "gns.node_feat"),
                edge_feat: zeros(1, "gns.edge_feat"),
                p: zeros(1, "gns.p"),
                acc: zeros(1, "gns.acc"),
                message: zeros(1, "gns.message"),
                blocks: vec![BlockBufs::new(gpu)],
                nodes: 0,
                edges: 0,
            },
            tape: false,
            backward: None,
            node_slot: ParamSlot::new(gpu, "gns.node_features", NodeParams::zeroed()),
            edge_slot: ParamSlot::new(gpu, "gns.edge_features", EdgeParams::zeroed()),
            integrate_slot: ParamSlot::new(gpu, "gns.integrate", IntegrateParams::zeroed()),
            pipes: [
                gpu.pipeline(&NODE_FEATURES, "main"),
                gpu.pipeline(&EDGE_FEATURES, "main"),
                gpu.pipeline(&INTEGRATE, "main"),
            ],
        };
        s.load(state);
        s
    }

    /// Replaces the state (frames and boundary nodes; their counts may change).
    pub fn set_state(&mut self, state: &GnsState) {
        self.load(state);
    }

    /// Uploads `state` (the node buffers resized for its particles).
    fn load(&mut self, state: &GnsState) {
        let (gpu, c) = (self.gpu, &self.gns.config);
        let (l, h) = (c.latent, c.history);
        assert_eq!(
            state.frames.len(),
            h + 1,
            "a GNS state has history + 1 frames"
        );
        self.n_fluid = state.positions().len();
        self.n = self.n_fluid + state.boundary.len();
        let n = self.n;
        let ring: Vec<[f32; 4]> = state
            .frames
            .iter()
            .flat_map(|f| f.iter().chain(&state.boundary).map(|p| vec4(*p)))
            .collect();
        self.frames = gpu.upload("gns.frames", &ring);
        self.head = 0;
        self.nodes = gpu.upload("gns.nodes", &ring[h * n..]);
        let b = &mut self.bufs;
        b.node_feat = gpu.zeros("gns.node_feat", (n * c.node_inputs()).max(1));
        b.p = gpu.zeros("gns.p", (n * 2 * l).max(1));
        b.acc = gpu.zeros("gns.acc", (n * 3).max(1));
        b.nodes = n;
        for set in b.blocks.iter_mut() {
            set.grow_nodes(gpu, n, l);
        }
        let norms = [&mut self.encoder_node]
            .into_iter()
            .chain(self.blocks.iter_mut().map(|b| &mut b.node));
        for m in norms {
            if let Some(ln) = m.norm.as_mut() {
                ln.reserve(gpu, n);
            }
        }
    }

    fn ensure_edges(&mut self, edges: usize) -> Result<(), SimError> {
        let gpu = self.gpu;
        let l = self.gns.config.latent;
        let bytes = (edges * l * 4) as u64;
        let limit = gpu.max_binding_bytes();
        if bytes > limit {
            return Err(SimError::TooLarge {
                what: "GNS edge latents",
                bytes,
                limit,
            });
        }
        let b = &mut self.bufs;
        if edges > b.edges {
            let cap = edges + edges / 4;
            grow(gpu, &mut b.edge_feat, cap * 4, "gns.edge_feat");
            grow(gpu, &mut b.message, cap * l, "gns.message");
            for set in b.blocks.iter_mut() {
                set.grow_edges(gpu, cap, l);
            }
            b.edges = cap;
            let norms = [&mut self.encoder_edge]
                .into_iter()
                .chain(self.blocks.iter_mut().map(|b| &mut b.edge));
            for m in norms {
                if let Some(ln) = m.norm.as_mut() {
                    ln.reserve(gpu, cap);
                }
            }
        }
        Ok(())
    }

    /// Keeps a set of activations per block (for [`GpuSimulator::gradients`]) or one for
    /// all. Set 0 is the encoder's scratch, set `b + 1` block b's input and scratch, the
    /// last the decoder's input; without a tape set 0 is all of them.
    pub(super) fn set_tape(&mut self, tape: bool) {
        let sets = if tape { self.gns.config.blocks + 2 } else { 1 };
        if self.bufs.blocks.len() != sets {
            let (gpu, l) = (self.gpu, self.gns.config.latent);
            let (n, e) = (self.bufs.nodes, self.bufs.edges);
            self.bufs.blocks.resize_with(sets, || {
                let mut s = BlockBufs::new(gpu);
                s.grow_nodes(gpu, n, l);
                s.grow_edges(gpu, e, l);
                s
            });
        }
        self.tape = tape;
    }

    /// The neighbour lists of the newest positions, then the network (and with
    /// `integrate`, the step): one submission after the count's readback.
    pub(super) fn run(&mut self, integrate: bool) -> Result<(), SimError> {
        let gpu = self.gpu;
        let n = self.n;
        let cfg = self.gns.config.clone();
        let (l, h) = (cfg.latent, cfg.history);
        let mut enc = gpu.encoder();
        self.grid
            .record_build(gpu, &mut enc, &self.nodes, n, cfg.radius)?;
        self.search
            .record_count(gpu, &mut enc, &self.grid, &self.nodes, n, false)?;
        gpu.submit(enc);
        read_totals(gpu, &mut [&mut self.search])?;
        let e = self.search.total() as usize;
        self.ensure_edges(e)?;
        let mut enc = gpu.encoder();
        self.search
            .record_fill(gpu, &mut enc, &self.grid, &self.nodes)?;
        let (vm, vs, am, as_) = cfg.effective_stats();
        let [vc, ac] = cfg.concat_order.node_cols(l);
        let tape = self.tape;
        let b = &self.bufs;
        let rs = self.search.row_splits();
        let index = self.search.index();
        let width = cfg.node_inputs();
        let full = |buf| MatView::full(buf, l);
        fn hidden(set: &BlockBufs) -> [&GpuBuf<f32>; 2] {
            [&set.node_hidden[0], &set.node_hidden[1]]
        }
        fn ehidden(set: &BlockBufs) -> [&GpuBuf<f32>; 2] {
            [&set.edge_hidden[0], &set.edge_hidden[1]]
        }
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            let [p_node, p_edge, _] = &self.pipes;
            self.node_slot.set(
                gpu,
                NodeParams {
                    n: n as u32,
                    n_fluid: self.n_fluid as u32,
                    history: h as u32,
                    head: self.head as u32,
                    width: width as u32,
                    emb: cfg.embedding_width() as u32,
                    radius: cfg.radius,
                    _pad: 0,
                    vel_mean: vec4(vm),
                    vel_std: vec4(vs),
                    lo: vec4(cfg.bounds.map(|b| b[0])),
                    hi: vec4(cfg.bounds.map(|b| b[1])),
                },
            );
            let bind = self.node_slot.bind(
                gpu,
                p_node,
                &[
                    self.frames.binding(),
                    self.embedding.binding(),
                    b.node_feat.binding(),
                ],
            );
            dispatch(&mut pass, p_node, bind, n as u32);
            self.edge_slot.set(
                gpu,
                EdgeParams {
                    n: n as u32,
                    flags: (cfg.displacement == Displacement::SenderMinusReceiver) as u32,
                    radius: cfg.radius,
                    _pad: 0,
                },
            );
            let bind = self.edge_slot.bind(
                gpu,
                p_edge,
                &[
                    self.nodes.binding(),
                    rs.binding(),
                    index.binding(),
                    b.edge_feat.binding(),
                ],
            );
            dispatch(&mut pass, p_edge, bind, n as u32);

            // Encoder: LN(MLP(features)) into block 0's input latents.
            let (s0, s1) = (&b.blocks[0], &b.blocks[if tape { 1 } else { 0 }]);
            let v1 = MatView::slice(&s1.node_in, 2 * l, vc);
            self.encoder_node.record(
                gpu,
                &mut pass,
                MatView::full(&b.node_feat, width),
                n,
                false,
                hidden(s0),
                full(&s0.node_out),
            );
            self.encoder_node.norm.as_mut().expect("LN").record(
                gpu,
                &mut pass,
                full(&s0.node_out),
                n,
                Some(v1),
                None,
            );
            self.encoder_edge.record(
                gpu,
                &mut pass,
                MatView::full(&b.edge_feat, 4),
                e,
                false,
                ehidden(s0),
                full(&s0.edge_out),
            );
            self.encoder_edge.norm.as_mut().expect("LN").record(
                gpu,
                &mut pass,
                full(&s0.edge_out),
                e,
                Some(full(&s1.edge)),
                None,
            );
        }

        for (bi, blk) in self.blocks.iter_mut().enumerate() {
            let (si, so) = if tape { (bi + 1, bi + 2) } else { (0, 0) };
            let (s, out) = (&b.blocks[si], &b.blocks[so]);
            if tape {
                // The block's output latents start as its input's (the residual).
                enc.copy_buffer_to_buffer(
                    &s.edge.buffer,
                    0,
                    &out.edge.buffer,
                    0,
                    (e * l * 4) as u64,
                );
                enc.copy_buffer_to_buffer(
                    &s.node_in.buffer,
                    0,
                    &out.node_in.buffer,
                    0,
                    (n * 2 * l * 4) as u64,
                );
            }
            let mut pass = enc.begin_compute_pass(&Default::default());
            let v = MatView::slice(&s.node_in, 2 * l, vc);
            // Edge MLP: pre0 = e·W_e + b + P[j, ..L] + P[i, L..], P = v·[W_s | W_r].
            blk.edge_e.record(
                gpu,
                &mut pass,
                full(&s.edge),
                e,
                full(&s.pre0),
                &Default::default(),
            );
            blk.edge_sr.record(
                gpu,
                &mut pass,
                v,
                n,
                MatView::full(&b.p, 2 * l),
                &Default::default(),
            );
            blk.gather.record(
                gpu,
                &mut pass,
                &GatherAddInputs {
                    row_splits: rs,
                    index,
                    rows: n,
                    cols: l,
                    a: Some(MatView::slice(&b.p, 2 * l, 0)),
                    b: Some(MatView::slice(&b.p, 2 * l, l)),
                    out: full(&s.pre0),
                    accumulate: true,
                },
            );
            let edge_mlp_out = if blk.edge.layers.is_empty() {
                &s.pre0
            } else {
                blk.edge.record(
                    gpu,
                    &mut pass,
                    full(&s.pre0),
                    e,
                    true,
                    ehidden(s),
                    full(&s.edge_out),
                );
                &s.edge_out
            };
            // m = LN(...): kept for the aggregation, added into the edge latent.
            blk.edge.norm.as_mut().expect("LN").record(
                gpu,
                &mut pass,
                full(edge_mlp_out),
                e,
                Some(full(&b.message)),
                Some(full(&out.edge)),
            );
            blk.segment.record(
                gpu,
                &mut pass,
                &SegmentSumInputs {
                    row_splits: rs,
                    rows: n,
                    perm: None,
                    x: full(&b.message),
                    cols: l,
                    out: MatView::slice(&s.node_in, 2 * l, ac),
                    accumulate: false,
                },
            );
            // Node MLP on [v, Σ m]; v += LN(...).
            blk.node.record(
                gpu,
                &mut pass,
                MatView::full(&s.node_in, 2 * l),
                n,
                false,
                hidden(s),
                full(&s.node_out),
            );
            let v_out = MatView::slice(&out.node_in, 2 * l, vc);
            blk.node.norm.as_mut().expect("LN").record(
                gpu,
                &mut pass,
                full(&s.node_out),
                n,
                None,
                Some(v_out),
            );
        }
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            let last = &b.blocks[if tape { cfg.blocks + 1 } else { 0 }];
            let v = MatView::slice(&last.node_in, 2 * l, vc);
            self.decoder.record(
                gpu,
                &mut pass,
                v,
                n,
                false,
                hidden(last),
                MatView::full(&b.acc, 3),
            );
            if integrate {
                let p_int = &self.pipes[2];
                self.integrate_slot.set(
                    gpu,
                    IntegrateParams {
                        n: n as u32,
                        n_fluid: self.n_fluid as u32,
                        history: h as u32,
                        head: self.head as u32,
                        acc_mean: vec4(am),
                        acc_std: vec4(as_),
                    },
                );
                let bind = self.integrate_slot.bind(
                    gpu,
                    p_int,
                    &[b.acc.binding(), self.frames.binding(), self.nodes.binding()],
                );
                dispatch(&mut pass, p_int, bind, self.n_fluid as u32);
            }
        }
        gpu.submit(enc);
        if integrate {
            self.head = (self.head + 1) % (h + 1);
        }
        Ok(())
    }

    /// The network alone on the current state: the normalised acceleration of every node
    /// (fluid, then boundary), `[n, 3]`.
    pub fn acceleration(&mut self) -> Result<Vec<f32>, SimError> {
        self.set_tape(false);
        self.run(false)?;
        Ok(self.gpu.read_range(&self.bufs.acc, 0, 3 * self.n))
    }

    /// The neighbour lists of the last step, as CSR.
    pub fn neighbour_lists(&self) -> lf_grid::Csr {
        self.search.read_csr(self.gpu)
    }

    /// The state read back: the fluid's position history (oldest first) and the
    /// boundary's nodes.
    pub fn state(&self) -> GnsState {
        let h = self.gns.config.history;
        let boundary = if self.n > self.n_fluid {
            self.gpu
                .read_range(&self.nodes, self.n_fluid, self.n - self.n_fluid)
                .into_iter()
                .map(|p| [p[0], p[1], p[2]])
                .collect()
        } else {
            Vec::new()
        };
        GnsState {
            frames: (0..=h).map(|t| self.frame(t)).collect(),
            boundary,
        }
    }

    /// Frame `t` of the ring (0 = oldest), fluid rows.
    fn frame(&self, t: usize) -> Vec<[f32; 3]> {
        let h = self.gns.config.history;
        let slot = (self.head + t) % (h + 1);
        self.gpu
            .read_range(&self.frames, slot * self.n, self.n_fluid)
            .into_iter()
            .map(|p| [p[0], p[1], p[2]])
            .collect()
    }
}

impl Simulate for GpuSimulator<'_> {
    fn step(&mut self) -> Result<(), SimError> {
        self.set_tape(false);
        self.run(true)
    }

    /// A new fluid at one velocity each ([`GnsState::from_set`]); the boundary is kept.
    fn set_fluid(&mut self, positions: &[[f32; 3]], velocities: &[[f32; 3]]) {
        let boundary: Vec<[f32; 3]> = self
            .gpu
            .read_range(&self.nodes, self.n_fluid, self.n - self.n_fluid)
            .into_iter()
            .map(|p| [p[0], p[1], p[2]])
            .collect();
        let set = ParticleSet {
            boundary_positions: &boundary,
            boundary_normals: &[],
            positions,
            velocities,
        };
        let state = GnsState::from_set(&self.gns.config, set);
        self.load(&state);
    }

    fn n_fluid(&self) -> usize {
        self.n_fluid
    }

    /// The nodes' positions: the fluid's `n_fluid` rows, then the boundary's.
    fn positions_buffer(&self) -> &GpuBuf<[f32; 4]> {
        &self.nodes
    }

    fn positions(&self) -> Vec<[f32; 3]> {
        self.frame(self.gns.config.history)
    }

    fn velocities(&self) -> Vec<[f32; 3]> {
        let h = self.gns.config.history;
        let dt = self.gns.config.dt;
        let (x, xp) = (self.frame(h), self.frame(h - 1));
        x.iter()
            .zip(&xp)
            .map(|(a, b)| std::array::from_fn(|k| (a[k] - b[k]) / dt))
            .collect()
    }
}
