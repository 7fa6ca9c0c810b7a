//! GPU CConv backward (docs/design/cconv.md, "Backward") for the scalar loss `Σ out·G`:
//! gradients w.r.t. the kernel, the bias and the input features; none w.r.t. positions, the
//! window or ψ. Every kernel is barrier-free and atomic-free in floats, summing in a fixed
//! order, so the same inputs give the same bits. Stages, all recorded into one encoder:
//!
//! 1. the inverted neighbour lists ([`lf_grid::CsrTranspose`], ascending i per input j);
//! 2. the pair geometry `vec4(u, a)` along the forward lists ([`CConvGeometry`]), unless
//!    the caller brings the forward's;
//! 3. `cconv_backward_scale.wgsl`: `G'_i = G_i/ψ_i` (normalize) or `G_i`;
//! 4. `cconv_backward_bias.wgsl`: chunk sums of G, then the chunk sums in order;
//! 5. without the feature gradient: per chunk of output points, the forward's column fill
//!    (`cconv_columns.wgsl`), then `cconv_backward_kernel.wgsl` continues each
//!    `grad_kernel[t,o]` running sum over it (register-tiled, [`super::grad_kernel`]);
//! 6. with it, as Open3D's transposed conv: `cconv_backward_permute.wgsl` puts the pairs'
//!    geometry in inverted-list order, the forward's column fill walks the inverted lists
//!    with `G'` as features (transposed columns `T [N_in, cells·C_out]`, chunked), and the
//!    shared GEMM multiplies them with the transposed kernel `[cells·C_out, C_in]`. The
//!    kernel gradient is then `Σ_j f_j ⊗ T_j` over the same chunks
//!    (`cconv_backward_kernel.wgsl` with T as its columns, `cconv_backward_kernel_t.wgsl`
//!    around it), so step 5's refill of the forward's columns is not needed.
//!
//! CPU twins: [`crate::cpu`].

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, TexelRows, dispatch, wgpu};
use lf_grid::CsrTranspose;

use super::CConvOptions;
use super::geometry::{CConvGeometry, GeometryInputs};
use super::gpu::{
    COLUMNS_CAP_BYTES, Columns, FillParams, FillVariant, fill_pipeline, geometry_binding,
    texel_features,
};
use super::grad_kernel::{KernelGrad, KernelGradChunk, KernelGradTile};
use crate::MatView;
use crate::cpu::{BIAS_CHUNK, CConvGrads, transposed_kernel};
use crate::gemm::{Gemm, GemmEpilogue, Rows};

const SCALE: Shader = lf_gpu::shader!("cconv_backward_scale");
const BIAS: Shader = lf_gpu::shader!("cconv_backward_bias");
const PERMUTE: Shader = lf_gpu::shader!("cconv_backward_permute");
const KERNEL_T: Shader = lf_gpu::shader!("cconv_backward_kernel_t");

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct KernelTParams {
    n: u32,
    cin: u32,
    cout: u32,
    stride: u32,
    offset: u32,
    relu: u32,
    _pad: [u32; 2],
}

impl KernelTParams {
    /// `n` threads over the forward's feature view of `inp`.
    fn new(o: &CConvOptions, inp: &CConvBackwardInputs<'_>, n: usize) -> Self {
        let fv = inp.inp_features;
        KernelTParams {
            n: n as u32,
            cin: o.in_channels as u32,
            cout: o.out_channels as u32,
            stride: fv.stride,
            offset: fv.offset,
            relu: inp.relu as u32,
            _pad: [0; 2],
        }
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct ScaleParams {
    n_out: u32,
    cout: u32,
    flags: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct BiasParams {
    n_out: u32,
    cout: u32,
    chunks: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct PermuteParams {
    n_pairs: u32,
    _pad: [u32; 3],
}

/// What one backward call reads: the forward's inputs and the upstream gradient.
pub struct CConvBackwardInputs<'a> {
    pub inp_positions: &'a GpuBuf<[f32; 4]>,
    /// `[N_in, C_in]` features as the forward read them (possibly a channel slice).
    pub inp_features: MatView<'a>,
    pub n_in: usize,
    /// The forward applied ReLU to the features as it filled its columns (the network's
    /// layers after the first): the kernel gradient then sees `relu(F)`. The feature
    /// gradient stays the one w.r.t. `relu(F)`; the caller applies ReLU's mask.
    pub relu: bool,
    pub out_positions: &'a GpuBuf<[f32; 4]>,
    pub n_out: usize,
    /// Forward CSR lists (output point → input neighbours) and their total pair count.
    pub row_splits: &'a GpuBuf<u32>,
    pub index: &'a GpuBuf<u32>,
    pub n_pairs: usize,
    /// `G = ∂L/∂out`, `[N_out, C_out]` contiguous.
    pub upstream: &'a GpuBuf<f32>,
    /// Compute the feature gradient (the costliest part); off for inputs that need none,
    /// e.g. the boundary's normals.
    pub grad_features: bool,
    /// The lists' geometry under these options, already recorded in this submission
    /// (e.g. the forward's); `None`: the backward computes its own.
    pub geometry: Option<&'a CConvGeometry>,
}

/// Lengths stay multiples of 4, so buffers can be bound as `array<vec4<f32>>`.
fn grow(gpu: &Gpu, buf: &mut GpuBuf<f32>, needed: usize, label: &str) {
    if buf.len < needed {
        let len = needed.max(buf.len + buf.len / 2).next_multiple_of(4);
        *buf = gpu.zeros(label, len);
    }
}

/// The backward of one CConv layer, its kernel resident, scratch and results reused
/// across calls. Results: `grad_kernel [L·C_out]`, `grad_bias [C_out]`,
/// `grad_inp_features [N_in·C_in]` (first N_in rows live).
pub struct CConvBackward {
    pub opts: CConvOptions,
    pub grad_kernel: GpuBuf<f32>,
    pub grad_bias: GpuBuf<f32>,
    pub grad_inp_features: GpuBuf<f32>,
    /// The inverted lists of the last call.
    pub transpose: CsrTranspose,
    /// `Wᵀ [cells·C_out, C_in]` for the feature gradient.
    gemm_t: Gemm,
    geometry: CConvGeometry,
    /// Pair geometry in inverted-list order, and the transposed columns of one chunk.
    geom_t: GpuBuf<[f32; 4]>,
    columns_t: Columns,
    chunk_rows_t: usize,
    g_scaled: GpuBuf<f32>,
    /// The refill's columns: texels where the kernel gradient's tile reads them.
    columns: Columns,
    bias_partials: GpuBuf<f32>,
    psi_unused: GpuBuf<f32>,
    chunk_rows: usize,
    pipes: [wgpu::ComputePipeline; 4],
    /// The texel copies of the features and of G' ([`texel_features`]; G' also for the
    /// kernel gradient) and of the permuted geometry, for the refill and transposed fill.
    feat_texels: TexelRows,
    geom_t_texels: Option<TexelRows>,
    /// False: the transposed fill reads its geometry from the buffer ([`Self::set_texels`]).
    geom_t_texels_allowed: bool,
    g_texels: TexelRows,
    kernel_grad: KernelGrad,
    /// The kernel gradient from the transposed columns (`[cells·C_out, C_in]`, then laid
    /// out as the kernel): its G' is the features as the forward read them, contiguous.
    kernel_grad_t: KernelGrad,
    grad_kernel_t: GpuBuf<f32>,
    feat_plain: GpuBuf<f32>,
    feat_plain_texels: TexelRows,
    kernel_t_pipes: [wgpu::ComputePipeline; 2],
    kernel_t_slots: [ParamSlot<KernelTParams>; 2],
    scale_slot: ParamSlot<ScaleParams>,
    bias_slots: [ParamSlot<BiasParams>; 2],
    fill_slots: Vec<ParamSlot<FillParams>>,
    permute_slot: ParamSlot<PermuteParams>,
    fill_t_slots: Vec<ParamSlot<FillParams>>,
}

/// Whether the refill writes texel columns: a private-column fill and a kernel-gradient
/// tile of whole texels (4 rows).
fn refill_as_texels(gpu: &Gpu, o: &CConvOptions, tile: KernelGradTile, chunk_rows: usize) -> bool {
    tile.tm.is_multiple_of(4) && Columns::texels_fit(gpu, o, chunk_rows * o.column_len())
}

/// A kernel-gradient tile that can read texel columns (rows a multiple of 4) where
/// `texels`.
fn texel_tile(tile: KernelGradTile, texels: bool) -> KernelGradTile {
    if texels && !tile.tm.is_multiple_of(4) {
        KernelGradTile { tm: 4, ..tile }
    } else {
        tile
    }
}

/// The transposed conv's options: `C_in`, `C_out` swapped (its columns are `cells·C_out`).
fn transposed_opts(o: &CConvOptions) -> CConvOptions {
    CConvOptions {
        in_channels: o.out_channels,
        out_channels: o.in_channels,
        ..o.clone()
    }
}

impl CConvBackward {
    /// `kernel [K_d, K_h, K_w, C_in, C_out]` row-major, the forward's.
    pub fn new(gpu: &Gpu, opts: CConvOptions, kernel: &[f32]) -> Self {
        let (l, cout) = (opts.column_len(), opts.out_channels);
        assert_eq!(
            kernel.len(),
            l * cout,
            "kernel must be [K_d,K_h,K_w,C_in,C_out]"
        );
        let cap = gpu.max_binding_bytes().min(COLUMNS_CAP_BYTES);
        let (cin, cells) = (opts.in_channels, opts.cells());
        let ot = transposed_opts(&opts);
        let gemm_t = Gemm::new(
            gpu,
            &transposed_kernel(kernel, cells, cin, cout),
            &vec![0.0; cin],
            cells * cout,
            cin,
        );
        let chunk_rows_t = ((cap / (4 * ot.column_len() as u64)) as usize).max(1);
        let t_texels =
            Columns::texels_apply(gpu, &ot, gemm_t.variant(), chunk_rows_t * ot.column_len());
        let kernel_grad = KernelGrad::new(gpu, l, cout, KernelGradTile::for_gpu(gpu, cout));
        let tile_t = texel_tile(KernelGradTile::for_gpu(gpu, cin), t_texels);
        let kernel_grad_t = KernelGrad::new(gpu, ot.column_len(), cin, tile_t);
        let chunk_rows = ((cap / (4 * l as u64)) as usize).max(1);
        let refill_texels = refill_as_texels(gpu, &opts, kernel_grad.tile(), chunk_rows);
        Self {
            grad_kernel: gpu.zeros("cconv.bwd.grad_kernel", l * cout),
            grad_bias: gpu.zeros("cconv.bwd.grad_bias", cout),
            grad_inp_features: gpu.zeros("cconv.bwd.grad_inp", 1),
            transpose: CsrTranspose::new(gpu),
            gemm_t,
            geometry: CConvGeometry::new(gpu),
            geom_t: gpu.zeros("cconv.bwd.geom_t", 1),
            columns_t: Columns::new(gpu, t_texels),
            chunk_rows_t,
            g_scaled: gpu.zeros("cconv.bwd.g_scaled", 1),
            columns: Columns::new(gpu, refill_texels),
            bias_partials: gpu.zeros("cconv.bwd.bias_partials", 1),
            psi_unused: gpu.zeros("cconv.bwd.psi", 1),
            chunk_rows,
            pipes: [
                gpu.pipeline(&SCALE, "main"),
                gpu.pipeline(&BIAS, "partial"),
                gpu.pipeline(&BIAS, "total"),
                gpu.pipeline(&PERMUTE, "main"),
            ],
            feat_texels: TexelRows::new(gpu, "cconv.bwd.feat_texels", 0),
            geom_t_texels: None,
            geom_t_texels_allowed: true,
            g_texels: TexelRows::new(gpu, "cconv.bwd.g_texels", 0),
            kernel_grad,
            kernel_grad_t,
            grad_kernel_t: gpu.zeros("cconv.bwd.grad_kernel_t", l * cout),
            feat_plain: gpu.zeros("cconv.bwd.feat_plain", 1),
            feat_plain_texels: TexelRows::new(gpu, "cconv.bwd.feat_plain_texels", 0),
            kernel_t_pipes: [
                gpu.pipeline(&KERNEL_T, "features"),
                gpu.pipeline(&KERNEL_T, "to_kernel"),
            ],
            kernel_t_slots: [
                ParamSlot::new(gpu, "cconv.bwd.kernel_t", KernelTParams::zeroed()),
                ParamSlot::new(gpu, "cconv.bwd.kernel_t", KernelTParams::zeroed()),
            ],
            scale_slot: ParamSlot::new(gpu, "cconv.bwd.scale", ScaleParams::zeroed()),
            bias_slots: [
                ParamSlot::new(gpu, "cconv.bwd.bias", BiasParams::zeroed()),
                ParamSlot::new(gpu, "cconv.bwd.bias", BiasParams::zeroed()),
            ],
            fill_slots: Vec::new(),
            permute_slot: ParamSlot::new(gpu, "cconv.bwd.permute", PermuteParams::zeroed()),
            fill_t_slots: Vec::new(),
            opts,
        }
    }

    /// Output points per column chunk (tests force small chunks; results do not change).
    pub fn set_chunk_rows(&mut self, rows: usize) {
        assert!(rows > 0);
        self.chunk_rows = rows;
        self.chunk_rows_t = rows;
    }

    /// Gives both fills texel operands (the default where they fit: their columns where
    /// the kernel gradient's tile or the transposed GEMM reads them, and the geometry) or
    /// storage buffers only (tests compare both).
    pub fn set_texels(&mut self, gpu: &Gpu, on: bool) {
        let ot = transposed_opts(&self.opts);
        assert!(
            !on || (refill_as_texels(gpu, &self.opts, self.kernel_grad.tile(), 1)
                && Columns::texels_apply(gpu, &ot, self.gemm_t.variant(), 4)),
            "texel columns need private-column fills, a 4-row kernel-gradient tile and a register GEMM"
        );
        self.columns = Columns::new(gpu, on);
        self.columns_t = Columns::new(gpu, on);
        let tile_t = texel_tile(self.kernel_grad_t.tile(), on);
        if tile_t != self.kernel_grad_t.tile() {
            let (lt, cin) = (
                transposed_opts(&self.opts).column_len(),
                self.opts.in_channels,
            );
            self.kernel_grad_t = KernelGrad::new(gpu, lt, cin, tile_t);
        }
        self.geometry.set_texels(on);
        self.geom_t_texels_allowed = on;
        if !on {
            self.geom_t_texels = None;
        }
    }

    /// The register tile of both kernel-gradient stages (any tile gives the same bits);
    /// columns are texels only where the tile reads them so.
    pub fn set_kernel_grad_tile(&mut self, gpu: &Gpu, tile: KernelGradTile) {
        let o = &self.opts;
        let (l, cout, cin) = (o.column_len(), o.out_channels, o.in_channels);
        self.kernel_grad = KernelGrad::new(gpu, l, cout, tile);
        let texels = refill_as_texels(gpu, o, tile, self.chunk_rows);
        self.columns = Columns::new(gpu, texels);
        let ot = transposed_opts(o);
        self.kernel_grad_t = KernelGrad::new(gpu, ot.column_len(), cin, tile);
        let t_texels = tile.tm.is_multiple_of(4)
            && Columns::texels_apply(
                gpu,
                &ot,
                self.gemm_t.variant(),
                self.chunk_rows_t * ot.column_len(),
            );
        self.columns_t = Columns::new(gpu, t_texels);
    }

    pub fn kernel_grad_tile(&self) -> KernelGradTile {
        self.kernel_grad.tile()
    }

    /// Replaces the kernel the feature gradient multiplies with (e.g. after an update).
    pub fn set_kernel(&mut self, gpu: &Gpu, kernel: &[f32]) {
        let o = &self.opts;
        let (cin, cout, cells) = (o.in_channels, o.out_channels, o.cells());
        let wt = transposed_kernel(kernel, cells, cin, cout);
        self.gemm_t.set_weights(gpu, &wt, &vec![0.0; cin]);
    }

    /// Records all three gradients into `encoder`, stage by stage as the module comment
    /// lists them. Uniforms are written at record time: record once per submission.
    pub fn record(
        &mut self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        inp: &CConvBackwardInputs<'_>,
    ) {
        self.prepare(gpu, inp);
        self.transpose.record(
            gpu,
            encoder,
            inp.row_splits,
            inp.index,
            inp.n_out,
            inp.n_in,
            inp.n_pairs,
        );
        // With the feature gradient, the kernel gradient comes from its transposed columns.
        let from_t = inp.grad_features && inp.n_in > 0;
        if !from_t && inp.n_out == 0 {
            // No output points: the kernel gradient is an empty sum.
            encoder.clear_buffer(&self.grad_kernel.buffer, 0, None);
        }
        let mut pass = encoder.begin_compute_pass(&Default::default());
        if inp.geometry.is_none() {
            let gi = GeometryInputs {
                inp_positions: inp.inp_positions,
                out_positions: inp.out_positions,
                n_out: inp.n_out,
                row_splits: inp.row_splits,
                index: inp.index,
            };
            self.geometry.record(gpu, &mut pass, &self.opts, &gi);
        }
        let g_texels = self.scale(gpu, &mut pass, inp);
        self.bias(gpu, &mut pass, inp);
        if from_t {
            self.permute(gpu, &mut pass, inp);
            let f_texels = self.kernel_t_features(gpu, &mut pass, inp);
            self.transposed_conv(gpu, &mut pass, inp, g_texels, f_texels);
            self.kernel_t_layout(gpu, &mut pass, inp);
        } else {
            self.kernel_grad_refill(gpu, &mut pass, inp, g_texels);
        }
    }

    /// Checks the inputs' lengths; sizes the feature gradient and the refill's columns.
    fn prepare(&mut self, gpu: &Gpu, inp: &CConvBackwardInputs<'_>) {
        let o = &self.opts;
        let (cin, cout, l) = (o.in_channels, o.out_channels, o.column_len());
        let (n_in, n_out) = (inp.n_in, inp.n_out);
        assert!(inp.out_positions.len >= n_out && inp.row_splits.len > n_out);
        assert!(inp.inp_positions.len >= n_in && inp.upstream.len >= n_out * cout);
        assert!(inp.index.len >= inp.n_pairs);
        let fv = inp.inp_features;
        assert!(
            n_in == 0 || (n_in - 1) * fv.stride as usize + fv.offset as usize + cin <= fv.buf.len
        );
        grow(
            gpu,
            &mut self.grad_inp_features,
            n_in * cin,
            "cconv.bwd.grad_inp",
        );
        let rows_cap = self.chunk_rows.min(n_out).max(1);
        // Chunks set past the device's texture size put their columns in buffers.
        if self.columns.is_texels() && !Columns::texels_fit(gpu, o, rows_cap * l) {
            self.columns = Columns::new(gpu, false);
        }
        self.columns.ensure(gpu, "cconv.bwd.columns", rows_cap * l);
    }

    /// Stage 3 (`cconv_backward_scale`): ψ and `G'`, then `G'` as texels, once, for the
    /// kernel gradient and the transposed fill where they fit (returned: whether).
    fn scale(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        inp: &CConvBackwardInputs<'_>,
    ) -> bool {
        let o = &self.opts;
        let (n_out, cout) = (inp.n_out, o.out_channels);
        grow(gpu, &mut self.g_scaled, n_out * cout, "cconv.bwd.g_scaled");
        let geom = &inp.geometry.unwrap_or(&self.geometry).geom;
        let window = o.window.is_some() as u32;
        self.scale_slot.set(
            gpu,
            ScaleParams {
                n_out: n_out as u32,
                cout: cout as u32,
                flags: window | (o.normalize as u32) << 2,
                _pad: 0,
            },
        );
        let p_scale = &self.pipes[0];
        let b = self.scale_slot.bind(
            gpu,
            p_scale,
            &[
                geom.binding(),
                inp.row_splits.binding(),
                inp.upstream.binding(),
                self.g_scaled.binding(),
            ],
        );
        dispatch(pass, p_scale, b, n_out as u32);
        let g_rows = n_out * cout / 4;
        let g_texels = cout.is_multiple_of(4) && TexelRows::fits(gpu, g_rows);
        if g_texels {
            self.g_texels.ensure(gpu, "cconv.bwd.g_texels", g_rows);
            self.g_texels
                .record_pack(gpu, pass, 0, &self.g_scaled, 0, g_rows);
        }
        g_texels
    }

    /// Stage 4 (`cconv_backward_bias`): `grad_bias` as chunk sums of G, then their sum
    /// in order.
    fn bias(&mut self, gpu: &Gpu, pass: &mut wgpu::ComputePass<'_>, inp: &CConvBackwardInputs<'_>) {
        let (n_out, cout) = (inp.n_out, self.opts.out_channels);
        let bias_chunks = n_out.div_ceil(BIAS_CHUNK).max(1);
        grow(
            gpu,
            &mut self.bias_partials,
            bias_chunks * cout,
            "cconv.bwd.bias_partials",
        );
        let bp = BiasParams {
            n_out: n_out as u32,
            cout: cout as u32,
            chunks: bias_chunks as u32,
            _pad: 0,
        };
        let [_, p_partial, p_total, _] = &self.pipes;
        let stages = [
            (
                p_partial,
                bias_chunks * cout,
                inp.upstream,
                &self.bias_partials,
            ),
            (p_total, cout, &self.bias_partials, &self.grad_bias),
        ];
        for (slot, (pipe, threads, src, dst)) in self.bias_slots.iter_mut().zip(stages) {
            slot.set(gpu, bp);
            let b = slot.bind(gpu, pipe, &[src.binding(), dst.binding()]);
            dispatch(pass, pipe, b, threads as u32);
        }
    }

    /// Stage 5, without the feature gradient: per chunk of output points, the forward's
    /// column fill, then `cconv_backward_kernel` continues the running sums over it.
    fn kernel_grad_refill(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        inp: &CConvBackwardInputs<'_>,
        g_texels: bool,
    ) {
        let o = &self.opts;
        let (fv, n_out) = (inp.inp_features, inp.n_out);
        let geometry = inp.geometry.unwrap_or(&self.geometry);
        // Window, alignment and ReLU as the forward; no ψ write.
        let window = o.window.is_some() as u32;
        let fill_flags = window | (o.align_corners as u32) << 1 | (inp.relu as u32) << 3;
        let texels = texel_features(gpu, o, &fv);
        if texels {
            let rows = fv.buf.len / 4;
            self.feat_texels.ensure(gpu, "cconv.bwd.feat_texels", rows);
            self.feat_texels.record_pack(gpu, pass, 0, fv.buf, 0, rows);
        }
        let feat = if texels {
            wgpu::BindingResource::TextureView(self.feat_texels.view())
        } else {
            fv.buf.binding()
        };
        // The forward's own fill variant (private columns where C_in % 4 == 0: the same
        // sums, about 2× faster on lavapipe than the scalar one).
        let (geom_in, geom_texels) = geometry_binding(o, &geometry.geom, geometry.texels.as_ref());
        let p_fill = &fill_pipeline(
            gpu,
            o,
            FillVariant {
                feat_texels: texels,
                geom_texels,
                col_texels: self.columns.is_texels(),
            },
        );
        for (c, row0) in (0..n_out).step_by(self.chunk_rows).enumerate() {
            let rows = self.chunk_rows.min(n_out - row0);
            let fp = FillParams::for_chunk(o, &fv, row0, rows, fill_flags);
            while self.fill_slots.len() <= c {
                self.fill_slots
                    .push(ParamSlot::new(gpu, "cconv.bwd.fill", fp));
            }
            let s = &mut self.fill_slots[c];
            s.set(gpu, fp);
            let b = s.bind(
                gpu,
                p_fill,
                &[
                    geom_in.clone(),
                    feat.clone(),
                    inp.row_splits.binding(),
                    inp.index.binding(),
                    self.columns.binding(),
                    self.psi_unused.binding(),
                ],
            );
            dispatch(pass, p_fill, b, rows as u32 * fp.n_groups);
            let chunk = KernelGradChunk {
                columns: self.columns.as_ref(),
                g_scaled: &self.g_scaled,
                g_texels: g_texels.then_some(&self.g_texels),
                grad_kernel: &self.grad_kernel,
                row0,
                rows,
                first: c == 0,
            };
            self.kernel_grad.record(gpu, pass, c, &chunk);
        }
    }

    /// Stage 6, first (`cconv_backward_permute`): the pairs' geometry in inverted-list
    /// order, as texels too where they fit.
    fn permute(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        inp: &CConvBackwardInputs<'_>,
    ) {
        let n_pairs = inp.n_pairs;
        let geom = &inp.geometry.unwrap_or(&self.geometry).geom;
        if self.geom_t.len < n_pairs {
            self.geom_t = gpu.zeros("cconv.bwd.geom_t", n_pairs.max(self.geom_t.len * 3 / 2));
        }
        self.permute_slot.set(
            gpu,
            PermuteParams {
                n_pairs: n_pairs as u32,
                _pad: [0; 3],
            },
        );
        let p_permute = &self.pipes[3];
        let b = self.permute_slot.bind(
            gpu,
            p_permute,
            &[
                geom.binding(),
                self.transpose.pair.binding(),
                self.geom_t.binding(),
            ],
        );
        dispatch(pass, p_permute, b, n_pairs as u32);
        if self.geom_t_texels_allowed && TexelRows::fits(gpu, n_pairs) {
            let t = self
                .geom_t_texels
                .get_or_insert_with(|| TexelRows::new(gpu, "cconv.bwd.geom_t_texels", n_pairs));
            t.ensure(gpu, "cconv.bwd.geom_t_texels", n_pairs);
            t.record_pack(gpu, pass, 0, &self.geom_t, 0, n_pairs);
        } else {
            self.geom_t_texels = None;
        }
    }

    /// Stage 6 (`cconv_backward_kernel_t` `features`): the transposed kernel gradient's
    /// G', the features as the forward read them, contiguous; as texels too where
    /// C_in % 4 == 0 and they fit (returned: whether).
    fn kernel_t_features(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        inp: &CConvBackwardInputs<'_>,
    ) -> bool {
        let (n_in, cin) = (inp.n_in, self.opts.in_channels);
        grow(
            gpu,
            &mut self.feat_plain,
            n_in * cin,
            "cconv.bwd.feat_plain",
        );
        let p_feat = &self.kernel_t_pipes[0];
        self.kernel_t_slots[0].set(gpu, KernelTParams::new(&self.opts, inp, n_in));
        let b = self.kernel_t_slots[0].bind(
            gpu,
            p_feat,
            &[inp.inp_features.buf.binding(), self.feat_plain.binding()],
        );
        dispatch(pass, p_feat, b, (n_in * cin) as u32);
        let f_rows = n_in * cin / 4;
        let f_texels = cin.is_multiple_of(4) && TexelRows::fits(gpu, f_rows);
        if f_texels {
            self.feat_plain_texels
                .ensure(gpu, "cconv.bwd.feat_plain_texels", f_rows);
            self.feat_plain_texels
                .record_pack(gpu, pass, 0, &self.feat_plain, 0, f_rows);
        }
        f_texels
    }

    /// Stage 6: `grad_inp_features` as the transposed conv over the inverted lists. Per
    /// chunk of input points: the forward's column fill with `G'` as features, the GEMM
    /// with `Wᵀ`, and the kernel gradient's running sums over the same columns.
    fn transposed_conv(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        inp: &CConvBackwardInputs<'_>,
        g_texels: bool,
        f_texels: bool,
    ) {
        let o = &self.opts;
        let (cin, cout, n_in) = (o.in_channels, o.out_channels, inp.n_in);
        let ot = transposed_opts(o);
        let lt = ot.column_len();
        let rows_cap = self.chunk_rows_t.min(n_in);
        if self.columns_t.is_texels() && !Columns::texels_fit(gpu, &ot, rows_cap * lt) {
            self.columns_t = Columns::new(gpu, false);
        }
        self.columns_t
            .ensure(gpu, "cconv.bwd.columns_t", rows_cap * lt);
        let gv = MatView::full(&self.g_scaled, cout);
        let g_feat = g_texels && texel_features(gpu, &ot, &gv);
        let g = if g_feat {
            wgpu::BindingResource::TextureView(self.g_texels.view())
        } else {
            self.g_scaled.binding()
        };
        let (geom_t, geom_t_texels) =
            geometry_binding(&ot, &self.geom_t, self.geom_t_texels.as_ref());
        let p_fill_t = &fill_pipeline(
            gpu,
            &ot,
            FillVariant {
                feat_texels: g_feat,
                geom_texels: geom_t_texels,
                col_texels: self.columns_t.is_texels(),
            },
        );
        let t = &self.transpose;
        for (c, row0) in (0..n_in).step_by(self.chunk_rows_t).enumerate() {
            let rows = self.chunk_rows_t.min(n_in - row0);
            // No window/ψ or ReLU: a_ij is in the geometry, G' is already ψ-scaled.
            let fp = FillParams::for_chunk(&ot, &gv, row0, rows, 0);
            while self.fill_t_slots.len() <= c {
                self.fill_t_slots
                    .push(ParamSlot::new(gpu, "cconv.bwd.fill_t", fp));
            }
            let s = &mut self.fill_t_slots[c];
            s.set(gpu, fp);
            let b = s.bind(
                gpu,
                p_fill_t,
                &[
                    geom_t.clone(),
                    g.clone(),
                    t.row_splits.binding(),
                    t.query.binding(),
                    self.columns_t.binding(),
                    self.psi_unused.binding(),
                ],
            );
            dispatch(pass, p_fill_t, b, rows as u32 * fp.n_groups);
            let r = Rows {
                a: self.columns_t.a_operand(lt),
                a_row0: 0,
                out: MatView::full(&self.grad_inp_features, cin),
                out_row0: row0,
                rows,
                psi: None,
            };
            self.gemm_t
                .record_rows(gpu, pass, c, &r, &GemmEpilogue::default());
            let chunk = KernelGradChunk {
                columns: self.columns_t.as_ref(),
                g_scaled: &self.feat_plain,
                g_texels: f_texels.then_some(&self.feat_plain_texels),
                grad_kernel: &self.grad_kernel_t,
                row0,
                rows,
                first: c == 0,
            };
            self.kernel_grad_t.record(gpu, pass, c, &chunk);
        }
    }

    /// Stage 6, last (`cconv_backward_kernel_t` `to_kernel`): the transposed columns'
    /// kernel gradient `[cells·C_out, C_in]` laid out as the kernel's `[cells, C_in, C_out]`.
    fn kernel_t_layout(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        inp: &CConvBackwardInputs<'_>,
    ) {
        let n = self.opts.column_len() * self.opts.out_channels;
        let p_layout = &self.kernel_t_pipes[1];
        self.kernel_t_slots[1].set(gpu, KernelTParams::new(&self.opts, inp, n));
        let b = self.kernel_t_slots[1].bind(
            gpu,
            p_layout,
            &[self.grad_kernel_t.binding(), self.grad_kernel.binding()],
        );
        dispatch(pass, p_layout, b, n as u32);
    }

    /// Reads the gradients of the last call back (blocking).
    pub fn read(&self, gpu: &Gpu, n_in: usize) -> CConvGrads {
        CConvGrads {
            kernel: gpu.read(&self.grad_kernel),
            bias: gpu.read(&self.grad_bias),
            inp_features: gpu.read_range(&self.grad_inp_features, 0, n_in * self.opts.in_channels),
        }
    }
}
