//! Message passing on neighbour lists (a graph network's edges in CSR by receiver,
//! `crates/grid`'s lists): the stages the GEMM does not cover, each a small kernel without
//! atomics and with its sums in the lists' order, so the bits are the same every run.
//!
//! | stage | kernel | CPU twin |
//! |---|---|---|
//! | Σ of edges per receiver (or per sender, over a transposed CSR) | `graph_segment.wgsl` ([`SegmentSum`]) | [`segment_sum_cpu`] |
//! | `out[e] (+)= a[sender(e)] + b[receiver(e)]` | `graph_gather.wgsl` ([`GatherAdd`]) | [`gather_add_cpu`] |
//! | haiku's LayerNorm (with the residual added in the same pass) | `layer_norm.wgsl` ([`LayerNorm`]) | [`layer_norm_cpu`] |
//! | its input gradient | `layer_norm_backward_input.wgsl` ([`LayerNormBackward`]) | [`layer_norm_grad_input_cpu`] |
//! | its parameter gradients | `layer_norm_backward_params.wgsl` ([`LayerNormBackward`]) | [`layer_norm_grad_params_cpu`] |
//!
//! The MLPs' linear layers are the shared [`crate::Gemm`] (ReLU on its A operand as it is
//! read) and their backward [`crate::DenseBackward`]. An edge MLP on `[v_j, v_i, e_ij]` is
//! not gathered into an `[E, 3·latent]` buffer: its first layer is `e_ij·W_e + b` (a GEMM
//! over the edges) plus `(v·[W_s | W_r])[j, ·] + (…)[i, ·]` (one GEMM over the nodes, then
//! [`GatherAdd`]), a third of the edge-side work. Its backward: the node part's gradient is
//! the [`SegmentSum`] of the edge gradients per sender (a transposed CSR, its `pair` as
//! the permutation) and per receiver; the segment sum's own backward is [`GatherAdd`] of
//! the receiver's gradient onto each edge (docs/design/gns.md).

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, dispatch, wgpu};

use crate::MatView;

pub use crate::cpu::{
    CpuViewMut, LAYER_NORM_EPS, RowStats, csr_row_ids_cpu, gather_add_cpu, layer_norm_cpu,
    layer_norm_grad_input_cpu, layer_norm_grad_params_cpu, layer_norm_stats, segment_sum_cpu,
};

const SEGMENT: Shader = lf_gpu::shader!("graph_segment");
const GATHER: Shader = lf_gpu::shader!("graph_gather");
const LN: Shader = lf_gpu::shader!("layer_norm");
const LN_BWD_INPUT: Shader = lf_gpu::shader!("layer_norm_backward_input");
const LN_BWD_PARAMS: Shader = lf_gpu::shader!("layer_norm_backward_params");

/// Rows per dispatch of the LayerNorm parameter gradients' running sums (bounds one
/// invocation's loop; the order of each sum is ascending rows whatever this is).
pub const LN_BWD_CHUNK: usize = 1024;

/// The plain shaders of this module, for [`crate`]'s `shader_variants_validate`.
#[cfg(test)]
pub(crate) fn shader_variants() -> Vec<lf_gpu::Variant> {
    [SEGMENT, GATHER, LN, LN_BWD_INPUT, LN_BWD_PARAMS]
        .iter()
        .map(|s| s.variant())
        .collect()
}

fn end(v: &MatView<'_>, rows: usize, cols: usize) -> usize {
    (rows - 1) * v.stride as usize + v.offset as usize + cols
}

fn check(v: &MatView<'_>, rows: usize, cols: usize, what: &str) {
    if rows > 0 {
        assert!(
            end(v, rows, cols) <= v.buf.len,
            "{what} view exceeds its buffer"
        );
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct SegmentParams {
    rows: u32,
    cols: u32,
    x_stride: u32,
    x_offset: u32,
    out_stride: u32,
    out_offset: u32,
    flags: u32,
    _pad: u32,
}

/// What one [`SegmentSum`] reads and writes.
pub struct SegmentSumInputs<'a> {
    /// `[rows + 1]` CSR row splits.
    pub row_splits: &'a GpuBuf<u32>,
    pub rows: usize,
    /// Row k of `x` is `perm[k]` (a transposed CSR's `pair`), else k.
    pub perm: Option<&'a GpuBuf<u32>>,
    /// `[entries, cols]` rows per CSR entry (or per `perm` target).
    pub x: MatView<'a>,
    pub cols: usize,
    /// `[rows, cols]`; a buffer other than `x`'s.
    pub out: MatView<'a>,
    pub accumulate: bool,
}

/// `out[i] (= | +=) Σ_{k ∈ row i} x[perm?(k)]` (`graph_segment.wgsl`). One slot: record
/// once per submission.
pub struct SegmentSum {
    pipe: wgpu::ComputePipeline,
    slot: ParamSlot<SegmentParams>,
    dummy: GpuBuf<u32>,
}

impl SegmentSum {
    pub fn new(gpu: &Gpu) -> Self {
        Self {
            pipe: gpu.pipeline(&SEGMENT, "main"),
            slot: ParamSlot::new(gpu, "graph.segment", SegmentParams::zeroed()),
            dummy: gpu.zeros("graph.segment.dummy", 1),
        }
    }

    pub fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        s: &SegmentSumInputs<'_>,
    ) {
        if s.rows == 0 || s.cols == 0 {
            return;
        }
        assert!(s.row_splits.len > s.rows, "row_splits must be [rows + 1]");
        check(&s.out, s.rows, s.cols, "out");
        let p = SegmentParams {
            rows: s.rows as u32,
            cols: s.cols as u32,
            x_stride: s.x.stride,
            x_offset: s.x.offset,
            out_stride: s.out.stride,
            out_offset: s.out.offset,
            flags: s.accumulate as u32 | (s.perm.is_some() as u32) << 1,
            _pad: 0,
        };
        self.slot.set(gpu, p);
        let perm = s.perm.unwrap_or(&self.dummy);
        let b = self.slot.bind(
            gpu,
            &self.pipe,
            &[
                s.x.buf.binding(),
                s.row_splits.binding(),
                perm.binding(),
                s.out.buf.binding(),
            ],
        );
        dispatch(pass, &self.pipe, b, (s.rows * s.cols) as u32);
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct GatherParams {
    rows: u32,
    cols: u32,
    a_stride: u32,
    a_offset: u32,
    b_stride: u32,
    b_offset: u32,
    out_stride: u32,
    out_offset: u32,
    flags: u32,
    _pad: [u32; 3],
}

/// What one [`GatherAdd`] reads and writes.
pub struct GatherAddInputs<'a> {
    /// CSR by receiver: `[rows + 1]` splits and each entry's sender.
    pub row_splits: &'a GpuBuf<u32>,
    pub index: &'a GpuBuf<u32>,
    pub rows: usize,
    pub cols: usize,
    /// Read at each entry's sender.
    pub a: Option<MatView<'a>>,
    /// Read at each entry's receiver (its row).
    pub b: Option<MatView<'a>>,
    /// `[entries, cols]`; a buffer other than `a`'s and `b`'s.
    pub out: MatView<'a>,
    pub accumulate: bool,
}

/// `out[k] (= | +=) a[index[k]] + b[i]` over the entries k of each row i
/// (`graph_gather.wgsl`). One slot: record once per submission.
pub struct GatherAdd {
    pipe: wgpu::ComputePipeline,
    slot: ParamSlot<GatherParams>,
    dummy: GpuBuf<f32>,
}

impl GatherAdd {
    pub fn new(gpu: &Gpu) -> Self {
        Self {
            pipe: gpu.pipeline(&GATHER, "main"),
            slot: ParamSlot::new(gpu, "graph.gather", GatherParams::zeroed()),
            dummy: gpu.zeros("graph.gather.dummy", 1),
        }
    }

    pub fn record(&mut self, gpu: &Gpu, pass: &mut wgpu::ComputePass<'_>, g: &GatherAddInputs<'_>) {
        if g.rows == 0 || g.cols == 0 {
            return;
        }
        assert!(g.row_splits.len > g.rows, "row_splits must be [rows + 1]");
        assert!(g.a.is_some() || g.b.is_some(), "gather of nothing");
        if let Some(b) = &g.b {
            check(b, g.rows, g.cols, "b");
        }
        let none = MatView::full(&self.dummy, 0);
        let (a, b) = (g.a.unwrap_or(none), g.b.unwrap_or(none));
        let p = GatherParams {
            rows: g.rows as u32,
            cols: g.cols as u32,
            a_stride: a.stride,
            a_offset: a.offset,
            b_stride: b.stride,
            b_offset: b.offset,
            out_stride: g.out.stride,
            out_offset: g.out.offset,
            flags: g.accumulate as u32 | (g.a.is_some() as u32) << 1 | (g.b.is_some() as u32) << 2,
            _pad: [0; 3],
        };
        self.slot.set(gpu, p);
        let bind = self.slot.bind(
            gpu,
            &self.pipe,
            &[
                a.buf.binding(),
                b.buf.binding(),
                g.row_splits.binding(),
                g.index.binding(),
                g.out.buf.binding(),
            ],
        );
        dispatch(pass, &self.pipe, bind, (g.rows * g.cols) as u32);
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct LnParams {
    rows: u32,
    cols: u32,
    x_stride: u32,
    x_offset: u32,
    out_stride: u32,
    out_offset: u32,
    add_stride: u32,
    add_offset: u32,
    flags: u32,
    eps: f32,
    _pad: [u32; 2],
}

/// haiku's LayerNorm with its `scale` and `offset` resident (`layer_norm.wgsl`); each
/// call leaves the rows' `(μ, rstd)` in [`LayerNorm::stats`] for the backward. One slot:
/// record once per submission.
pub struct LayerNorm {
    pub cols: usize,
    pub eps: f32,
    pub scale: GpuBuf<f32>,
    pub offset: GpuBuf<f32>,
    /// `[rows, 2]`: each row's mean and `1/sqrt(var + eps)`, grown as needed.
    pub stats: GpuBuf<f32>,
    pipe: wgpu::ComputePipeline,
    slot: ParamSlot<LnParams>,
    dummy: GpuBuf<f32>,
}

impl LayerNorm {
    pub fn new(gpu: &Gpu, scale: &[f32], offset: &[f32], eps: f32) -> Self {
        assert_eq!(scale.len(), offset.len(), "scale and offset must be [cols]");
        Self {
            cols: scale.len(),
            eps,
            scale: gpu.upload("layer_norm.scale", scale),
            offset: gpu.upload("layer_norm.offset", offset),
            stats: gpu.zeros("layer_norm.stats", 2),
            pipe: gpu.pipeline(&LN, "main"),
            slot: ParamSlot::new(gpu, "layer_norm", LnParams::zeroed()),
            dummy: gpu.zeros("layer_norm.dummy", 1),
        }
    }

    /// Replaces `scale` and `offset` (an optimiser step).
    pub fn set_params(&self, gpu: &Gpu, scale: &[f32], offset: &[f32]) {
        assert_eq!(scale.len(), self.cols);
        assert_eq!(offset.len(), self.cols);
        gpu.write(&self.scale, scale);
        gpu.write(&self.offset, offset);
    }

    /// Grows [`LayerNorm::stats`] to `rows` (before recording: bind groups name buffers).
    pub fn reserve(&mut self, gpu: &Gpu, rows: usize) {
        if self.stats.len < 2 * rows {
            self.stats = gpu.zeros("layer_norm.stats", 2 * rows.max(1));
        }
    }

    /// Records `y = LN(x)` into `out` and/or `add_into += y`, for `rows` rows. `out` and
    /// `add_into` must be buffers other than `x`'s.
    pub fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        x: MatView<'_>,
        rows: usize,
        out: Option<MatView<'_>>,
        add_into: Option<MatView<'_>>,
    ) {
        if rows == 0 {
            return;
        }
        assert!(
            self.stats.len >= 2 * rows,
            "LayerNorm::reserve({rows}) first"
        );
        check(&x, rows, self.cols, "x");
        for v in out.iter().chain(add_into.iter()) {
            check(v, rows, self.cols, "out");
        }
        let none = MatView::full(&self.dummy, 0);
        let (o, a) = (out.unwrap_or(none), add_into.unwrap_or(none));
        let p = LnParams {
            rows: rows as u32,
            cols: self.cols as u32,
            x_stride: x.stride,
            x_offset: x.offset,
            out_stride: o.stride,
            out_offset: o.offset,
            add_stride: a.stride,
            add_offset: a.offset,
            flags: out.is_some() as u32 | (add_into.is_some() as u32) << 1,
            eps: self.eps,
            _pad: [0; 2],
        };
        self.slot.set(gpu, p);
        let bind = self.slot.bind(
            gpu,
            &self.pipe,
            &[
                x.buf.binding(),
                self.scale.binding(),
                self.offset.binding(),
                o.buf.binding(),
                a.buf.binding(),
                self.stats.binding(),
            ],
        );
        dispatch(pass, &self.pipe, bind, rows as u32);
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct LnInputParams {
    rows: u32,
    cols: u32,
    x_stride: u32,
    x_offset: u32,
    g_stride: u32,
    g_offset: u32,
    gx_stride: u32,
    gx_offset: u32,
    flags: u32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct LnParamsParams {
    row0: u32,
    rows: u32,
    cols: u32,
    x_stride: u32,
    x_offset: u32,
    g_stride: u32,
    g_offset: u32,
    flags: u32,
}

/// What one [`LayerNormBackward`] reads.
pub struct LayerNormBackwardInputs<'a> {
    /// The forward's input and the statistics it left (`[rows, 2]`).
    pub x: MatView<'a>,
    pub stats: &'a GpuBuf<f32>,
    /// `∂L/∂y`, `[rows, cols]`.
    pub upstream: MatView<'a>,
    pub rows: usize,
    /// Where `∂L/∂x` goes (a buffer other than the inputs'), written or added.
    pub grad_x: Option<MatView<'a>>,
    pub accumulate: bool,
}

/// The backward of one [`LayerNorm`]: `grad_scale`, `grad_offset` (`[cols]`) here, the
/// input gradient in the caller's buffer. Record once per submission.
pub struct LayerNormBackward {
    pub cols: usize,
    pub grad_scale: GpuBuf<f32>,
    pub grad_offset: GpuBuf<f32>,
    chunk_rows: usize,
    pipes: [wgpu::ComputePipeline; 2],
    input_slot: ParamSlot<LnInputParams>,
    param_slots: Vec<ParamSlot<LnParamsParams>>,
}

impl LayerNormBackward {
    pub fn new(gpu: &Gpu, cols: usize) -> Self {
        Self {
            cols,
            grad_scale: gpu.zeros("layer_norm.bwd.grad_scale", cols),
            grad_offset: gpu.zeros("layer_norm.bwd.grad_offset", cols),
            chunk_rows: LN_BWD_CHUNK,
            pipes: [
                gpu.pipeline(&LN_BWD_INPUT, "main"),
                gpu.pipeline(&LN_BWD_PARAMS, "main"),
            ],
            input_slot: ParamSlot::new(gpu, "layer_norm.bwd.input", LnInputParams::zeroed()),
            param_slots: Vec::new(),
        }
    }

    /// Rows per parameter-gradient dispatch (tests force small chunks; results do not change).
    pub fn set_chunk_rows(&mut self, rows: usize) {
        assert!(rows > 0);
        self.chunk_rows = rows;
    }

    /// Records both gradients; `scale` is the forward's (its resident buffer).
    pub fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        scale: &GpuBuf<f32>,
        inp: &LayerNormBackwardInputs<'_>,
    ) {
        let (rows, cols) = (inp.rows, self.cols);
        check(&inp.x, rows, cols, "x");
        check(&inp.upstream, rows, cols, "upstream");
        assert!(inp.stats.len >= 2 * rows, "stats must be [rows, 2]");
        let [p_input, p_params] = &self.pipes;
        if let (Some(gx), true) = (inp.grad_x, rows > 0) {
            check(&gx, rows, cols, "grad_x");
            self.input_slot.set(
                gpu,
                LnInputParams {
                    rows: rows as u32,
                    cols: cols as u32,
                    x_stride: inp.x.stride,
                    x_offset: inp.x.offset,
                    g_stride: inp.upstream.stride,
                    g_offset: inp.upstream.offset,
                    gx_stride: gx.stride,
                    gx_offset: gx.offset,
                    flags: inp.accumulate as u32,
                    _pad: [0; 3],
                },
            );
            let b = self.input_slot.bind(
                gpu,
                p_input,
                &[
                    inp.x.buf.binding(),
                    inp.stats.binding(),
                    inp.upstream.buf.binding(),
                    scale.binding(),
                    gx.buf.binding(),
                ],
            );
            dispatch(pass, p_input, b, rows as u32);
        }
        // No rows: empty sums (one dispatch of zero rows clears them).
        let chunks: Vec<usize> = if rows == 0 {
            vec![0]
        } else {
            (0..rows).step_by(self.chunk_rows).collect()
        };
        for (c, &row0) in chunks.iter().enumerate() {
            let p = LnParamsParams {
                row0: row0 as u32,
                rows: self.chunk_rows.min(rows - row0) as u32,
                cols: cols as u32,
                x_stride: inp.x.stride,
                x_offset: inp.x.offset,
                g_stride: inp.upstream.stride,
                g_offset: inp.upstream.offset,
                flags: (c == 0) as u32,
            };
            while self.param_slots.len() <= c {
                self.param_slots
                    .push(ParamSlot::new(gpu, "layer_norm.bwd.params", p));
            }
            let s = &mut self.param_slots[c];
            s.set(gpu, p);
            let b = s.bind(
                gpu,
                p_params,
                &[
                    inp.x.buf.binding(),
                    inp.stats.binding(),
                    inp.upstream.buf.binding(),
                    self.grad_scale.binding(),
                    self.grad_offset.binding(),
                ],
            );
            dispatch(pass, p_params, b, cols as u32);
        }
    }

    /// Reads `(grad_scale, grad_offset)` back (blocking).
    pub fn read(&self, gpu: &Gpu) -> (Vec<f32>, Vec<f32>) {
        (gpu.read(&self.grad_scale), gpu.read(&self.grad_offset))
    }
}
