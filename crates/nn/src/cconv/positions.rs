//! GPU position gradients of one CConv layer (docs/design/cconv.md, "Position
//! gradients"): for the loss `L = Σ out·G`, `∂L/∂x [N_in, 3]` and `∂L/∂y [N_out, 3]`
//! through the relative position, the mapping, the interpolation weights, the window and
//! ψ, the neighbour lists held fixed. Every mapping, interpolation and window the forward
//! supports has one (nearest_neighbor's weights are piecewise constant: only the window
//! and ψ carry a gradient there). Stages, recorded into one encoder, no float atomics:
//!
//! 1. the inverted lists ([`CsrTranspose`], ascending i per input j), unless the caller
//!    brings them (e.g. the feature backward's, [`super::CConvBackward::transpose`]);
//! 2. `cconv_grad_pos_pairs.wgsl`: per pair, `v_e = ∂L/∂d_e` into a per-pair buffer
//!    (`main`), then, normalising with a window, ψ's term per output point (`beta`).
//!    Without normalisation, where rows are long enough to pay for it and the result fits
//!    one binding, `cconv_grad_pos_transform.wgsl` first forms `U_i[s, c] = Σ_o W[s, c,
//!    o]·G_i[o]` once per output point and the pairs stage reads it (its CACHED variant):
//!    `8·C_in` multiply-adds a pair instead of `8·C_in·C_out`, the same sums in the same
//!    order, so the same bits either way ([`CConvPositionGrad::set_transform`]);
//! 3. `cconv_grad_pos_gather.wgsl`: `∂L/∂y_i = −Σ v_e` over the forward row and
//!    `∂L/∂x_j = Σ v_e` over the inverted row, sequential sums in list order.
//!
//! CPU twins: [`crate::cpu::cconv_position_transform_cpu`],
//! [`crate::cpu::cconv_position_pairs_cpu`], [`crate::cpu::cconv_position_gather_cpu`].

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, dispatch, wgpu};
use lf_grid::CsrTranspose;

use super::mapping::ExtentScalars;
use super::{CConvOptions, CoordinateMapping, Interpolation, Window};
use crate::MatView;
use crate::cpu::PositionGrads;

const PAIRS: Shader = lf_gpu::shader!("cconv_grad_pos_pairs");
const GATHER: Shader = lf_gpu::shader!("cconv_grad_pos_gather");
const TRANSFORM: Shader = lf_gpu::shader!("cconv_grad_pos_transform");

/// The pairs stage (`main`, reading the transform's `U` when `cached`) or ψ's term
/// (`beta`, which binds only the lists and pairs).
fn pairs(beta: bool, cached: bool) -> lf_gpu::Variant {
    PAIRS
        .variant()
        .define("BETA", beta)
        .define("CACHED", cached)
}

/// Every variant of the pairs stage, composed and checked by naga.
#[test]
fn pairs_variants_validate() {
    let v = [(false, false), (false, true), (true, false)].map(|(b, c)| pairs(b, c));
    lf_gpu::check_variants(&v).unwrap();
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct TransformParams {
    n_out: u32,
    cells: u32,
    cin: u32,
    cout: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct PairParams {
    n_out: u32,
    kw: u32,
    kh: u32,
    kd: u32,
    mapping: u32,
    flags: u32,
    interp: u32,
    cin: u32,
    cout: u32,
    feat_stride: u32,
    feat_offset: u32,
    n_pairs: u32,
    inv_e: f32,
    scale2: f32,
    rr: f32,
    _pad1: f32,
    offset: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct GatherParams {
    n_rows: u32,
    flags: u32,
    _pad: [u32; 2],
}

/// What one call reads: the forward's inputs and the upstream gradient.
pub struct PositionGradInputs<'a> {
    pub inp_positions: &'a GpuBuf<[f32; 4]>,
    /// `[N_in, C_in]` features as the forward read them (possibly a channel slice).
    pub inp_features: MatView<'a>,
    pub n_in: usize,
    /// The forward applied ReLU to the features (the network's layers after the first).
    pub relu: bool,
    pub out_positions: &'a GpuBuf<[f32; 4]>,
    pub n_out: usize,
    /// Forward CSR lists (output point → input neighbours) and their total pair count.
    pub row_splits: &'a GpuBuf<u32>,
    pub index: &'a GpuBuf<u32>,
    pub n_pairs: usize,
    /// `G = ∂L/∂out`, `[N_out, C_out]` contiguous.
    pub upstream: &'a GpuBuf<f32>,
    /// The inverted lists of these lists, already recorded in this submission (e.g. by
    /// [`super::CConvBackward`]); `None`: this stage inverts them itself.
    pub transposed: Option<&'a CsrTranspose>,
}

/// The position-gradient stages of one layer, its kernel resident. Results (first
/// `N_in` / `N_out` rows live, `w` = 0): `grad_inp_positions`, `grad_out_positions`.
pub struct CConvPositionGrad {
    pub opts: CConvOptions,
    pub grad_inp_positions: GpuBuf<[f32; 4]>,
    pub grad_out_positions: GpuBuf<[f32; 4]>,
    /// `v_e = ∂L/∂d_e` per forward pair, `w` = 0.
    pub pair_grad: GpuBuf<[f32; 4]>,
    /// The inverted lists of the last call where this stage made them.
    pub transpose: CsrTranspose,
    /// `U [N_out, cells, C_in]` of the last call that took the transform (see
    /// [`Self::took_transform`]).
    pub transformed: GpuBuf<f32>,
    kernel: GpuBuf<f32>,
    /// `main`, `main` reading U, `beta` of the pairs stage, the gather, the transform.
    pipes: [wgpu::ComputePipeline; 5],
    /// Take the transform: `None` where it pays (the default), or always / never.
    transform: Option<bool>,
    took_transform: bool,
    transform_slot: ParamSlot<TransformParams>,
    pair_slot: ParamSlot<PairParams>,
    beta_slot: ParamSlot<PairParams>,
    gather_slots: [ParamSlot<GatherParams>; 2],
}

fn ensure(gpu: &Gpu, buf: &mut GpuBuf<[f32; 4]>, len: usize, label: &str) {
    if buf.len < len {
        *buf = gpu.zeros(label, len.max(buf.len + buf.len / 2));
    }
}

impl CConvPositionGrad {
    /// `kernel [K_d, K_h, K_w, C_in, C_out]` row-major, the forward's.
    pub fn new(gpu: &Gpu, opts: CConvOptions, kernel: &[f32]) -> Self {
        assert_eq!(
            kernel.len(),
            opts.column_len() * opts.out_channels,
            "kernel must be [K_d,K_h,K_w,C_in,C_out]"
        );
        Self {
            grad_inp_positions: gpu.zeros("cconv.pos.grad_inp", 1),
            grad_out_positions: gpu.zeros("cconv.pos.grad_out", 1),
            pair_grad: gpu.zeros("cconv.pos.pair_grad", 1),
            transpose: CsrTranspose::new(gpu),
            transformed: gpu.zeros("cconv.pos.transformed", 1),
            kernel: gpu.upload("cconv.pos.kernel", kernel),
            pipes: [
                gpu.pipeline(&pairs(false, false), "main"),
                gpu.pipeline(&pairs(false, true), "main"),
                gpu.pipeline(&pairs(true, false), "beta"),
                gpu.pipeline(&GATHER, "main"),
                gpu.pipeline(&TRANSFORM, "main"),
            ],
            transform: None,
            took_transform: false,
            transform_slot: ParamSlot::new(gpu, "cconv.pos.transform", TransformParams::zeroed()),
            pair_slot: ParamSlot::new(gpu, "cconv.pos.pairs", PairParams::zeroed()),
            beta_slot: ParamSlot::new(gpu, "cconv.pos.beta", PairParams::zeroed()),
            gather_slots: [
                ParamSlot::new(gpu, "cconv.pos.gather", GatherParams::zeroed()),
                ParamSlot::new(gpu, "cconv.pos.gather", GatherParams::zeroed()),
            ],
            opts,
        }
    }

    /// Whether to form `U` first (`cconv_grad_pos_transform.wgsl`): `None` (the default)
    /// where the pairs' corners outnumber U's entries per output point (rows longer than
    /// `cells/8` with linear interpolation) and U fits one binding; `Some` forces it
    /// (tests: both paths give the same bits). Never when normalising.
    pub fn set_transform(&mut self, transform: Option<bool>) {
        self.transform = transform;
    }

    /// Whether the last call formed `U`.
    pub fn took_transform(&self) -> bool {
        self.took_transform
    }

    /// Replaces the kernel (e.g. after an update).
    pub fn set_kernel(&mut self, gpu: &Gpu, kernel: &[f32]) {
        assert_eq!(kernel.len(), self.kernel.len);
        gpu.write(&self.kernel, kernel);
    }

    /// Records both gradients into `encoder`. Uniforms are written at record time:
    /// record once per submission.
    pub fn record(
        &mut self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        inp: &PositionGradInputs<'_>,
    ) {
        let o = &self.opts;
        let (cin, cout) = (o.in_channels, o.out_channels);
        let (n_in, n_out) = (inp.n_in, inp.n_out);
        assert!(inp.out_positions.len >= n_out && inp.row_splits.len > n_out);
        assert!(inp.inp_positions.len >= n_in && inp.upstream.len >= n_out * cout);
        assert!(inp.index.len >= inp.n_pairs);
        let fv = inp.inp_features;
        assert!(
            n_in == 0 || (n_in - 1) * fv.stride as usize + fv.offset as usize + cin <= fv.buf.len
        );
        ensure(
            gpu,
            &mut self.pair_grad,
            inp.n_pairs.max(1),
            "cconv.pos.pair_grad",
        );
        ensure(
            gpu,
            &mut self.grad_inp_positions,
            n_in.max(1),
            "cconv.pos.grad_inp",
        );
        ensure(
            gpu,
            &mut self.grad_out_positions,
            n_out.max(1),
            "cconv.pos.grad_out",
        );
        if inp.transposed.is_none() {
            self.transpose.record(
                gpu,
                encoder,
                inp.row_splits,
                inp.index,
                n_out,
                n_in,
                inp.n_pairs,
            );
        }
        let t = inp.transposed.unwrap_or(&self.transpose);
        let ex = ExtentScalars::new(o.extent);
        let [kd, kh, kw] = o.kernel_size.map(|k| k as u32);
        let flags = (o.window.is_some() as u32)
            | (o.align_corners as u32) << 1
            | (o.normalize as u32) << 2
            | (inp.relu as u32) << 3
            | ((o.window == Some(Window::Peak)) as u32) << 4;
        let pp = PairParams {
            n_out: n_out as u32,
            kw,
            kh,
            kd,
            mapping: match o.coordinate_mapping {
                CoordinateMapping::BallToCubeVolumePreserving => 0,
                CoordinateMapping::BallToCubeRadial => 1,
                CoordinateMapping::Identity => 2,
            },
            flags,
            interp: o.interpolation.code(),
            cin: cin as u32,
            cout: cout as u32,
            feat_stride: fv.stride,
            feat_offset: fv.offset,
            n_pairs: inp.n_pairs as u32,
            inv_e: ex.inv_e,
            scale2: ex.scale2,
            rr: ex.rr,
            _pad1: 0.0,
            offset: [o.offset[0], o.offset[1], o.offset[2], 0.0],
        };
        // U [N_out, cells, C_in] where the pairs' corners outnumber its entries.
        let u_len = n_out * o.cells() * cin;
        let corners = if o.interpolation == Interpolation::NearestNeighbor {
            1
        } else {
            8
        };
        let pays = inp.n_pairs * corners >= n_out * o.cells();
        let fits = 4 * u_len as u64 <= gpu.max_binding_bytes();
        let cached = !o.normalize && fits && self.transform.unwrap_or(pays) && inp.n_pairs > 0;
        self.took_transform = cached;
        if cached {
            if self.transformed.len < u_len {
                self.transformed = gpu.zeros("cconv.pos.transformed", u_len);
            }
            self.transform_slot.set(
                gpu,
                TransformParams {
                    n_out: n_out as u32,
                    cells: o.cells() as u32,
                    cin: cin as u32,
                    cout: cout as u32,
                },
            );
        }
        let mut pass = encoder.begin_compute_pass(&Default::default());
        if n_out > 0 && inp.n_pairs > 0 {
            self.pair_slot.set(gpu, pp);
            let b = if cached {
                let pipe = &self.pipes[4];
                let b = self.transform_slot.bind(
                    gpu,
                    pipe,
                    &[
                        self.kernel.binding(),
                        inp.upstream.binding(),
                        self.transformed.binding(),
                    ],
                );
                dispatch(&mut pass, pipe, b, u_len as u32);
                self.pair_slot.bind(
                    gpu,
                    &self.pipes[1],
                    &[
                        inp.inp_positions.binding(),
                        inp.out_positions.binding(),
                        inp.row_splits.binding(),
                        inp.index.binding(),
                        fv.buf.binding(),
                        self.transformed.binding(),
                        self.pair_grad.binding(),
                    ],
                )
            } else {
                self.pair_slot.bind(
                    gpu,
                    &self.pipes[0],
                    &[
                        inp.inp_positions.binding(),
                        inp.out_positions.binding(),
                        inp.row_splits.binding(),
                        inp.index.binding(),
                        fv.buf.binding(),
                        self.kernel.binding(),
                        inp.upstream.binding(),
                        self.pair_grad.binding(),
                    ],
                )
            };
            dispatch(
                &mut pass,
                &self.pipes[usize::from(cached)],
                b,
                inp.n_pairs as u32,
            );
            if o.normalize && o.window.is_some() {
                self.beta_slot.set(gpu, pp);
                let pipe = &self.pipes[2];
                let b = self.beta_slot.bind(
                    gpu,
                    pipe,
                    &[
                        inp.inp_positions.binding(),
                        inp.out_positions.binding(),
                        inp.row_splits.binding(),
                        inp.index.binding(),
                        self.pair_grad.binding(),
                    ],
                );
                dispatch(&mut pass, pipe, b, n_out as u32);
            }
        }
        let pipe = &self.pipes[3];
        let [slot_out, slot_inp] = &mut self.gather_slots;
        let stages = [
            (
                slot_out,
                n_out,
                1u32,
                inp.row_splits,
                inp.row_splits,
                &self.grad_out_positions,
            ),
            (
                slot_inp,
                n_in,
                2u32,
                &t.row_splits,
                &t.pair,
                &self.grad_inp_positions,
            ),
        ];
        for (slot, rows, flags, splits, pair, dst) in stages {
            if rows == 0 {
                continue;
            }
            slot.set(
                gpu,
                GatherParams {
                    n_rows: rows as u32,
                    flags,
                    _pad: [0; 2],
                },
            );
            let b = slot.bind(
                gpu,
                pipe,
                &[
                    splits.binding(),
                    pair.binding(),
                    self.pair_grad.binding(),
                    dst.binding(),
                ],
            );
            dispatch(&mut pass, pipe, b, rows as u32);
        }
    }

    /// Reads the results of the last submitted call back, `[N_in, 3]` and `[N_out, 3]`.
    pub fn read(&self, gpu: &Gpu, n_in: usize, n_out: usize) -> PositionGrads<f32> {
        let xyz = |buf: &GpuBuf<[f32; 4]>, n: usize| -> Vec<[f32; 3]> {
            if n == 0 {
                return Vec::new();
            }
            gpu.read_range(buf, 0, n)
                .into_iter()
                .map(|v| [v[0], v[1], v[2]])
                .collect()
        };
        PositionGrads {
            inp_positions: xyz(&self.grad_inp_positions, n_in),
            out_positions: xyz(&self.grad_out_positions, n_out),
        }
    }
}
