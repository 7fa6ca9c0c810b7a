//! Backward of the dense layer (torch `Linear`, [`crate::Dense`]) and of the ReLU the
//! network applies to its input, for the scalar loss `Σ y·gy` with
//! `y = relu?(x)·Wᵀ + b`, `x [N, in]`, `W [out, in]`, upstream `gy = ∂L/∂y [N, out]`:
//!
//! * `grad_x = (gy·W) ⊙ [x > 0]` (mask only when the forward applied ReLU; ReLU'(0) = 0
//!   as torch), written or added into a caller's buffer: a layer input feeds the conv,
//!   the dense layer and the residual, so their gradients sum in one place;
//! * `grad_W[o, c] = Σ_n gy[n, o]·relu?(x[n, c])`, `grad_b[o] = Σ_n gy[n, o]`, each one
//!   sequential sum in ascending n.
//!
//! GPU stages: `gy·W` on the shared [`Gemm`] (`B = W` as `[k = out, n = in]`, zero bias),
//! straight into `grad_x` without ReLU, else into scratch and through
//! `shaders/dense_backward_relu.wgsl`; `shaders/dense_backward_params.wgsl` for
//! `grad_W` and `grad_b` as per-entry running sums continued over fixed row chunks (no
//! atomics, bounded loops). CPU twins: [`dense_grad_input_cpu`], [`dense_grad_params_cpu`].

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, dispatch, wgpu};

use crate::MatView;
use crate::gemm::{Gemm, GemmEpilogue};

pub use crate::cpu::{dense_grad_input_cpu, dense_grad_params_cpu};

const PARAMS: Shader = lf_gpu::shader!("dense_backward_params");
const RELU: Shader = lf_gpu::shader!("dense_backward_relu");

/// Rows per dispatch of the parameter-gradient running sums: bounds the loop in one
/// invocation. The order of each sum is ascending n whatever this is.
pub const DENSE_BWD_CHUNK: usize = 256;

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct ParamsParams {
    row0: u32,
    rows: u32,
    in_f: u32,
    out_f: u32,
    x_stride: u32,
    x_offset: u32,
    g_stride: u32,
    g_offset: u32,
    flags: u32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct ReluParams {
    rows: u32,
    in_f: u32,
    x_stride: u32,
    x_offset: u32,
    gx_stride: u32,
    gx_offset: u32,
    flags: u32,
    _pad: u32,
}

/// What one backward call reads and where `grad_x` goes.
pub struct DenseBackwardInputs<'a> {
    /// The layer input as the forward read it (before its ReLU), `[rows, in]`.
    pub x: MatView<'a>,
    /// `gy = ∂L/∂y`, `[rows, out]`.
    pub upstream: MatView<'a>,
    pub rows: usize,
    /// The forward applied ReLU to x.
    pub relu: bool,
    /// Where `grad_x [rows, in]` goes (`None`: parameter gradients only). Must be a
    /// buffer other than `x`'s and `upstream`'s.
    pub grad_x: Option<MatView<'a>>,
    /// `grad_x += ...` instead of `grad_x = ...`.
    pub accumulate: bool,
}

/// The backward of one dense layer, its weight resident. Results: `grad_weight [out, in]`
/// (torch layout) and `grad_bias [out]`; `grad_x` in the caller's buffer.
pub struct DenseBackward {
    pub in_features: usize,
    pub out_features: usize,
    pub grad_weight: GpuBuf<f32>,
    pub grad_bias: GpuBuf<f32>,
    gemm: Gemm,
    /// `gy·W` before the ReLU mask.
    scratch: GpuBuf<f32>,
    chunk_rows: usize,
    pipes: [wgpu::ComputePipeline; 2],
    param_slots: Vec<ParamSlot<ParamsParams>>,
    relu_slot: ParamSlot<ReluParams>,
}

fn last(v: &MatView<'_>, rows: usize, cols: usize) -> usize {
    (rows - 1) * v.stride as usize + v.offset as usize + cols
}

impl DenseBackward {
    /// `weight [out_features, in_features]` (torch layout), the forward's.
    pub fn new(gpu: &Gpu, weight: &[f32], in_features: usize, out_features: usize) -> Self {
        assert_eq!(
            weight.len(),
            out_features * in_features,
            "weight must be [out, in]"
        );
        Self {
            in_features,
            out_features,
            grad_weight: gpu.zeros("dense.bwd.grad_weight", out_features * in_features),
            grad_bias: gpu.zeros("dense.bwd.grad_bias", out_features),
            gemm: Self::gemm(gpu, weight, in_features, out_features),
            scratch: gpu.zeros("dense.bwd.scratch", 1),
            chunk_rows: DENSE_BWD_CHUNK,
            pipes: [gpu.pipeline(&PARAMS, "main"), gpu.pipeline(&RELU, "main")],
            param_slots: Vec::new(),
            relu_slot: ParamSlot::new(gpu, "dense.bwd.relu", ReluParams::zeroed()),
        }
    }

    /// `W [out, in]` row-major is already the GEMM's `B [k = out, n = in]` for `gy·W`.
    fn gemm(gpu: &Gpu, weight: &[f32], in_f: usize, out_f: usize) -> Gemm {
        Gemm::new(gpu, weight, &vec![0.0; in_f], out_f, in_f)
    }

    /// Replaces the weight `grad_x` multiplies with (e.g. after an update).
    pub fn set_weight(&mut self, gpu: &Gpu, weight: &[f32]) {
        assert_eq!(weight.len(), self.out_features * self.in_features);
        self.gemm = Self::gemm(gpu, weight, self.in_features, self.out_features);
    }

    /// Rows per parameter-gradient dispatch (tests force small chunks; results do not
    /// change).
    pub fn set_chunk_rows(&mut self, rows: usize) {
        assert!(rows > 0);
        self.chunk_rows = rows;
    }

    /// Records the three gradients into `encoder`. Uniforms are written at record time:
    /// record once per submission.
    pub fn record(
        &mut self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        inp: &DenseBackwardInputs<'_>,
    ) {
        let (in_f, out_f, rows) = (self.in_features, self.out_features, inp.rows);
        if rows > 0 {
            assert!(
                last(&inp.x, rows, in_f) <= inp.x.buf.len,
                "x view exceeds its buffer"
            );
            assert!(
                last(&inp.upstream, rows, out_f) <= inp.upstream.buf.len,
                "upstream view exceeds its buffer"
            );
        } else {
            // No rows: the parameter gradients are empty sums (grad_x has no rows).
            encoder.clear_buffer(&self.grad_weight.buffer, 0, None);
            encoder.clear_buffer(&self.grad_bias.buffer, 0, None);
        }
        let masked = inp.relu && inp.grad_x.is_some();
        if masked && self.scratch.len < rows * in_f {
            self.scratch = gpu.zeros("dense.bwd.scratch", rows * in_f);
        }
        let mut pass = encoder.begin_compute_pass(&Default::default());
        let [p_params, p_relu] = &self.pipes;

        // grad_x: gy·W, then the ReLU mask (which must see this layer's part alone).
        if let Some(gx) = inp.grad_x {
            if !inp.relu {
                let epi = GemmEpilogue {
                    accumulate: inp.accumulate,
                    ..Default::default()
                };
                self.gemm
                    .record(gpu, &mut pass, inp.upstream, rows, gx, &epi);
            } else if rows > 0 {
                assert!(
                    last(&gx, rows, in_f) <= gx.buf.len,
                    "grad_x view exceeds its buffer"
                );
                let s = MatView::full(&self.scratch, in_f);
                self.gemm
                    .record(gpu, &mut pass, inp.upstream, rows, s, &Default::default());
                self.relu_slot.set(
                    gpu,
                    ReluParams {
                        rows: rows as u32,
                        in_f: in_f as u32,
                        x_stride: inp.x.stride,
                        x_offset: inp.x.offset,
                        gx_stride: gx.stride,
                        gx_offset: gx.offset,
                        flags: inp.accumulate as u32,
                        _pad: 0,
                    },
                );
                let b = self.relu_slot.bind(
                    gpu,
                    p_relu,
                    &[
                        inp.x.buf.binding(),
                        self.scratch.binding(),
                        gx.buf.binding(),
                    ],
                );
                dispatch(&mut pass, p_relu, b, (rows * in_f) as u32);
            }
        }

        // grad_W and grad_b: running sums continued chunk by chunk.
        for (c, row0) in (0..rows).step_by(self.chunk_rows).enumerate() {
            let p = ParamsParams {
                row0: row0 as u32,
                rows: self.chunk_rows.min(rows - row0) as u32,
                in_f: in_f as u32,
                out_f: out_f as u32,
                x_stride: inp.x.stride,
                x_offset: inp.x.offset,
                g_stride: inp.upstream.stride,
                g_offset: inp.upstream.offset,
                flags: inp.relu as u32 | ((c == 0) as u32) << 1,
                _pad: [0; 3],
            };
            while self.param_slots.len() <= c {
                self.param_slots
                    .push(ParamSlot::new(gpu, "dense.bwd.params", p));
            }
            let s = &mut self.param_slots[c];
            s.set(gpu, p);
            let b = s.bind(
                gpu,
                p_params,
                &[
                    inp.x.buf.binding(),
                    inp.upstream.buf.binding(),
                    self.grad_weight.binding(),
                    self.grad_bias.binding(),
                ],
            );
            dispatch(&mut pass, p_params, b, (out_f * (in_f + 1)) as u32);
        }
    }

    /// Reads the parameter gradients of the last call back (blocking).
    pub fn read(&self, gpu: &Gpu) -> DenseGrads {
        DenseGrads {
            weight: gpu.read(&self.grad_weight),
            bias: gpu.read(&self.grad_bias),
        }
    }
}

/// Parameter gradients of one dense layer: `weight [out, in]`, `bias [out]`.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseGrads {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}
