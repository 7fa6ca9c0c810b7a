//! DMCF's antisymmetric continuous convolution (ASCC; Prantl et al. 2022; docs/design/dmcf.md,
//! "ASCC layer") on one point set, inputs = outputs, self excluded, no bias:
//!
//! `out_i = Σ_{j∈N(i)} a_ij · (f_i + f_j)ᵀ W(x_j − x_i)`, `a_ij = peak(|x_j − x_i|²/r²)`,
//!
//! with the full kernel `W = concat([−rev(H), H], sym_axis)` assembled from the learned
//! half H, so that `W(−d) = −W(d)` and `Σ_i out_i = 0`. As DMCF evaluates it, the layer is
//! two ordinary CConvs ([`CConvLayer`]) sharing one geometry: the conv of f with W, and the
//! conv of a ones feature with W read as `[cells, 1, C_in·C_out]`, which gives per point
//! `S_i = Σ_j a_ij W(d_ij)`; then `out_i += f_iᵀ S_i` (`shaders/ascc_points.wgsl`). The
//! backward ([`AsccBackward`]) runs the two convs' backward passes ([`CConvBackward`]) and
//! folds their kernel gradients onto the half (`shaders/ascc_kernel.wgsl`).
//!
//! CPU twins: [`crate::cpu::ascc_forward_cpu`], [`crate::cpu::ascc_backward_cpu`].

use std::fmt;

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, Variant, dispatch, wgpu};

use crate::MatView;
use crate::cconv::{
    CConvBackward, CConvBackwardInputs, CConvGeometry, CConvInputs, CConvLayer, CConvOptions,
    ConvPath, CoordinateMapping, GeometryInputs, Interpolation, Window,
};
use crate::cpu::{AsccGrads, ascc_assemble_cpu};
use crate::gemm::GemmEpilogue;

const KERNEL: Shader = lf_gpu::shader!("ascc_kernel");
const POINTS: Shader = lf_gpu::shader!("ascc_points");

/// Why an ASCC layer cannot be built or run as asked.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum AsccError {
    /// The symmetry axis is not a kernel axis.
    SymAxis(usize),
    /// The full kernel's size on the symmetry axis is odd or zero, so no half mirrors onto it.
    OddSymmetryAxis { axis: usize, size: usize },
    /// A tensor's size does not match the options.
    Shape {
        what: &'static str,
        expected: usize,
        got: usize,
    },
}

impl AsccError {
    /// `Ok` where `got == expected`, else [`AsccError::Shape`].
    pub(crate) fn check(what: &'static str, expected: usize, got: usize) -> Result<(), Self> {
        match got == expected {
            true => Ok(()),
            false => Err(AsccError::Shape {
                what,
                expected,
                got,
            }),
        }
    }
}

impl fmt::Display for AsccError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            AsccError::SymAxis(a) => write!(
                f,
                "ASCC: symmetry axis {a} is not a kernel axis (0 = K_d/z, 1 = K_h/y, 2 = K_w/x)"
            ),
            AsccError::OddSymmetryAxis { axis, size } => write!(
                f,
                "ASCC: the full kernel has size {size} on its symmetry axis {axis}; it must be \
                 even and nonzero to be assembled from a half by point reflection"
            ),
            AsccError::Shape {
                what,
                expected,
                got,
            } => write!(
                f,
                "ASCC: {what} has size {got} where the options need {expected}"
            ),
        }
    }
}

impl std::error::Error for AsccError {}

/// The settings of one ASCC layer. The rest is fixed as DMCF has it: volume-preserving
/// ball → cube map, linear interpolation, aligned corners, the peak window, no
/// normalisation, no bias, self excluded.
#[derive(Clone, Debug, PartialEq)]
pub struct AsccOptions {
    /// The full kernel `[K_d, K_h, K_w]`, even on the symmetry axis.
    pub kernel_size: [usize; 3],
    /// The axis of `[K_d, K_h, K_w]` the learned half is halved on (DMCF: 1, gravity).
    pub sym_axis: usize,
    pub in_channels: usize,
    pub out_channels: usize,
    /// Filter diameter; the neighbour lists have radius `extent/2`.
    pub extent: f32,
}

impl AsccOptions {
    /// DMCF's `Liquid3d` layer (spec dmcf.md §1, §5): kernel 6³ halved on axis 1, extent 0.2.
    pub fn dmcf(in_channels: usize, out_channels: usize) -> Self {
        Self {
            kernel_size: [6, 6, 6],
            sym_axis: 1,
            in_channels,
            out_channels,
            extent: 0.2,
        }
    }

    /// The options of a half kernel of shape `[h_d, h_h, h_w, C_in, C_out]` halved on
    /// `sym_axis`.
    pub fn from_half_shape(
        shape: &[usize],
        sym_axis: usize,
        extent: f32,
    ) -> Result<Self, AsccError> {
        AsccError::check("the half kernel's shape (dimensions)", 5, shape.len())?;
        if sym_axis > 2 {
            return Err(AsccError::SymAxis(sym_axis));
        }
        let mut kernel_size = [shape[0], shape[1], shape[2]];
        kernel_size[sym_axis] *= 2;
        let opts = Self {
            kernel_size,
            sym_axis,
            in_channels: shape[3],
            out_channels: shape[4],
            extent,
        };
        opts.validate()?;
        Ok(opts)
    }

    /// A symmetry axis in 0..3 with an even, nonzero size.
    pub fn validate(&self) -> Result<(), AsccError> {
        let a = self.sym_axis;
        if a > 2 {
            return Err(AsccError::SymAxis(a));
        }
        let size = self.kernel_size[a];
        if size == 0 || !size.is_multiple_of(2) {
            return Err(AsccError::OddSymmetryAxis { axis: a, size });
        }
        Ok(())
    }

    /// The learned half's shape `[K_d, K_h, K_w, C_in, C_out]` with the symmetry axis halved.
    pub fn half_shape(&self) -> [usize; 5] {
        let mut k = self.kernel_size;
        k[self.sym_axis] /= 2;
        [k[0], k[1], k[2], self.in_channels, self.out_channels]
    }

    pub fn half_len(&self) -> usize {
        self.half_shape().iter().product()
    }

    pub fn full_len(&self) -> usize {
        self.kernel_size.iter().product::<usize>() * self.in_channels * self.out_channels
    }

    /// The half kernel's length, or [`AsccError::Shape`].
    pub fn check_half(&self, len: usize) -> Result<(), AsccError> {
        self.validate()?;
        AsccError::check("half kernel", self.half_len(), len)
    }

    /// The ordinary CConv with the full kernel: `Σ_j a_ij W(d_ij)ᵀ f_j`.
    pub fn conv_options(&self) -> CConvOptions {
        CConvOptions {
            coordinate_mapping: CoordinateMapping::BallToCubeVolumePreserving,
            interpolation: Interpolation::Linear,
            window: Some(Window::Peak),
            normalize: false,
            align_corners: true,
            offset: [0.0; 3],
            ignore_query_points: true,
            extent: self.extent,
            kernel_size: self.kernel_size,
            in_channels: self.in_channels,
            out_channels: self.out_channels,
        }
    }

    /// The sums' CConv: a ones feature, W read as `[cells, 1, C_in·C_out]`, giving `S_i`.
    pub fn sums_options(&self) -> CConvOptions {
        CConvOptions {
            in_channels: 1,
            out_channels: self.in_channels * self.out_channels,
            ..self.conv_options()
        }
    }

    /// The neighbour lists' radius.
    pub fn radius(&self) -> f32 {
        0.5 * self.extent
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct KernelParams {
    k: [u32; 3],
    axis: u32,
    m: u32,
    n: u32,
    _pad: [u32; 2],
}

impl KernelParams {
    fn new(o: &AsccOptions, n: usize) -> Self {
        KernelParams {
            k: o.kernel_size.map(|k| k as u32),
            axis: o.sym_axis as u32,
            m: (o.in_channels * o.out_channels) as u32,
            n: n as u32,
            _pad: [0; 2],
        }
    }
}

fn kernel_shader(fold: bool) -> Variant {
    KERNEL.variant().define("FOLD", fold)
}

/// Every shader variant of the ASCC stages (`ascc_points.wgsl` is plain).
#[cfg(test)]
pub(crate) fn shader_variants() -> Vec<Variant> {
    vec![kernel_shader(false), kernel_shader(true)]
}

/// `ascc_kernel.wgsl`: the full kernel from the half on the GPU, and the fold of the full
/// kernel's gradients onto the half. CPU twins [`crate::cpu::ascc_assemble_cpu`],
/// [`crate::cpu::ascc_fold_cpu`].
pub struct AsccKernel {
    pub opts: AsccOptions,
    pipes: [wgpu::ComputePipeline; 2],
    slots: [ParamSlot<KernelParams>; 2],
}

impl AsccKernel {
    pub fn new(gpu: &Gpu, opts: AsccOptions) -> Result<Self, AsccError> {
        opts.validate()?;
        let slot = || ParamSlot::new(gpu, "ascc.kernel", KernelParams::zeroed());
        Ok(Self {
            pipes: [false, true].map(|f| gpu.pipeline(&kernel_shader(f), "main")),
            slots: [slot(), slot()],
            opts,
        })
    }

    /// Records `full [K_d, K_h, K_w, C_in, C_out]` ← `half` ([`AsccOptions::half_shape`]).
    pub fn record_assemble(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        half: &GpuBuf<f32>,
        full: &GpuBuf<f32>,
    ) -> Result<(), AsccError> {
        let o = &self.opts;
        AsccError::check(
            "half kernel buffer",
            o.half_len(),
            half.len.min(o.half_len()),
        )?;
        AsccError::check(
            "full kernel buffer",
            o.full_len(),
            full.len.min(o.full_len()),
        )?;
        let n = o.full_len();
        self.slots[0].set(gpu, KernelParams::new(o, n));
        let b = self.slots[0].bind(gpu, &self.pipes[0], &[half.binding(), full.binding()]);
        dispatch(pass, &self.pipes[0], b, n as u32);
        Ok(())
    }

    /// Records `grad_half` ← the fold of `grad_conv + grad_sums` (both in W's layout).
    pub fn record_fold(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        grad_conv: &GpuBuf<f32>,
        grad_sums: &GpuBuf<f32>,
        grad_half: &GpuBuf<f32>,
    ) -> Result<(), AsccError> {
        let o = &self.opts;
        for (what, buf, len) in [
            ("conv kernel gradient", grad_conv, o.full_len()),
            ("sums kernel gradient", grad_sums, o.full_len()),
            ("half kernel gradient", grad_half, o.half_len()),
        ] {
            AsccError::check(what, len, buf.len.min(len))?;
        }
        let n = o.half_len();
        self.slots[1].set(gpu, KernelParams::new(o, n));
        let b = self.slots[1].bind(
            gpu,
            &self.pipes[1],
            &[
                grad_conv.binding(),
                grad_sums.binding(),
                grad_half.binding(),
            ],
        );
        dispatch(pass, &self.pipes[1], b, n as u32);
        Ok(())
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct PointParams {
    n: u32,
    cin: u32,
    cout: u32,
    relu: u32,
    f_stride: u32,
    f_offset: u32,
    d_stride: u32,
    d_offset: u32,
}

impl PointParams {
    fn new(
        o: &AsccOptions,
        n: usize,
        relu: bool,
        f: &MatView<'_>,
        d: Option<&MatView<'_>>,
    ) -> Self {
        PointParams {
            n: n as u32,
            cin: o.in_channels as u32,
            cout: o.out_channels as u32,
            relu: relu as u32,
            f_stride: f.stride,
            f_offset: f.offset,
            d_stride: d.map_or(0, |d| d.stride),
            d_offset: d.map_or(0, |d| d.offset),
        }
    }
}

/// A view of `rows` rows of `cols` channels fits its buffer.
fn check_view(
    what: &'static str,
    v: &MatView<'_>,
    rows: usize,
    cols: usize,
) -> Result<(), AsccError> {
    if rows == 0 {
        return Ok(());
    }
    let (stride, offset) = (v.stride as usize, v.offset as usize);
    if offset + cols > stride {
        return Err(AsccError::Shape {
            what,
            expected: offset + cols,
            got: stride,
        });
    }
    let need = (rows - 1) * stride + offset + cols;
    AsccError::check(what, need, v.buf.len.min(need))
}

/// The points and lists one ASCC call reads.
pub struct AsccInputs<'a> {
    /// `[x, y, z, unused]` rows, the points (inputs and outputs alike); the features view
    /// covers as many rows as this buffer has.
    pub positions: &'a GpuBuf<[f32; 4]>,
    /// Points computed (the lists' rows).
    pub n: usize,
    /// `[N, C_in]` features, possibly a channel slice of a wider buffer (not the output's).
    pub features: MatView<'a>,
    /// Read the features through ReLU (DMCF's layer reads `relu(u)`).
    pub relu: bool,
    /// Each point's neighbours among the points: radius `extent/2`, coincident points
    /// excluded (CSR as [`CConvInputs`]).
    pub row_splits: &'a GpuBuf<u32>,
    pub index: &'a GpuBuf<u32>,
    /// The lists' geometry under [`AsccOptions::conv_options`], already recorded in this
    /// submission; `None`: the layer records its own.
    pub geometry: Option<&'a CConvGeometry>,
}

impl<'a> AsccInputs<'a> {
    fn check(&self, o: &AsccOptions) -> Result<(), AsccError> {
        let rows = self.positions.len.max(self.n);
        AsccError::check("positions buffer", rows, self.positions.len)?;
        AsccError::check(
            "row splits",
            self.n + 1,
            self.row_splits.len.min(self.n + 1),
        )?;
        check_view("features view", &self.features, rows, o.in_channels)
    }

    fn conv(&self, geometry: &'a CConvGeometry) -> CConvInputs<'a> {
        CConvInputs {
            inp_positions: self.positions,
            inp_features: self.features,
            out_positions: self.positions,
            n_out: self.n,
            row_splits: self.row_splits,
            index: self.index,
            geometry: Some(geometry),
        }
    }
}

/// Grows a ones buffer to `rows` (the sums' feature).
fn ones(gpu: &Gpu, buf: &mut GpuBuf<f32>, rows: usize) {
    if buf.len < rows {
        *buf = gpu.upload("ascc.ones", &vec![1.0f32; rows.next_multiple_of(4)]);
    }
}

fn grow(gpu: &Gpu, buf: &mut GpuBuf<f32>, len: usize, label: &str) {
    if buf.len < len {
        *buf = gpu.zeros(label, len.max(buf.len + buf.len / 2).next_multiple_of(4));
    }
}

/// One ASCC layer on the GPU, its kernel resident in its two CConvs.
pub struct AsccLayer {
    pub opts: AsccOptions,
    conv: CConvLayer,
    sums_conv: CConvLayer,
    geometry: CConvGeometry,
    ones: GpuBuf<f32>,
    /// `S [N, C_in·C_out]` of the last forward, which the backward reads.
    sums: GpuBuf<f32>,
    combine: wgpu::ComputePipeline,
    slot: ParamSlot<PointParams>,
}

impl AsccLayer {
    /// `half_kernel` in [`AsccOptions::half_shape`]'s layout.
    pub fn new(gpu: &Gpu, opts: AsccOptions, half_kernel: &[f32]) -> Result<Self, AsccError> {
        let full = ascc_assemble_cpu(&opts, half_kernel)?;
        Self::with_full_kernel(gpu, opts, &full)
    }

    /// The layer's formula with an arbitrary full kernel `[K_d, K_h, K_w, C_in, C_out]`
    /// (only an assembled one conserves; tests use another to show that).
    pub fn with_full_kernel(
        gpu: &Gpu,
        opts: AsccOptions,
        full_kernel: &[f32],
    ) -> Result<Self, AsccError> {
        opts.validate()?;
        AsccError::check("full kernel", opts.full_len(), full_kernel.len())?;
        let (co, so) = (opts.conv_options(), opts.sums_options());
        let zeros = |n: usize| vec![0.0f32; n];
        Ok(Self {
            conv: CConvLayer::new(gpu, co, full_kernel, &zeros(opts.out_channels)),
            sums_conv: CConvLayer::new(gpu, so.clone(), full_kernel, &zeros(so.out_channels)),
            geometry: CConvGeometry::new(gpu),
            ones: gpu.zeros("ascc.ones", 1),
            sums: gpu.zeros("ascc.sums", 1),
            combine: gpu.pipeline(&POINTS, "combine"),
            slot: ParamSlot::new(gpu, "ascc.combine", PointParams::zeroed()),
            opts,
        })
    }

    /// Replaces the half kernel (an optimiser step); W is assembled on the host, once, as
    /// every CConv layer takes its kernel ([`CConvLayer::set_weights`]).
    pub fn set_half_kernel(&mut self, gpu: &Gpu, half_kernel: &[f32]) -> Result<(), AsccError> {
        let full = ascc_assemble_cpu(&self.opts, half_kernel)?;
        let (cout, m) = (
            self.opts.out_channels,
            self.opts.in_channels * self.opts.out_channels,
        );
        self.conv.set_weights(gpu, &full, &vec![0.0; cout]);
        self.sums_conv.set_weights(gpu, &full, &vec![0.0; m]);
        Ok(())
    }

    /// The formulation of the conv of f (the sums' conv, one input channel, always takes
    /// the columns); both give the op's sum.
    pub fn set_path(&mut self, path: ConvPath) {
        self.conv.set_path(path);
    }

    /// Whether the last forward's conv of f summed in the transform-then-gather order.
    pub fn took_transform(&self) -> bool {
        self.conv.took_transform()
    }

    /// `S [N, C_in·C_out]` of the last recorded forward ([`AsccBackwardInputs::sums`]).
    pub fn sums(&self) -> &GpuBuf<f32> {
        &self.sums
    }

    /// Records the forward into `pass`, writing `out[0..n]` (a `[N, C_out]` view).
    /// Uniforms are written at record time: record a layer once per submission.
    pub fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        inp: &AsccInputs<'_>,
        out: MatView<'_>,
    ) -> Result<(), AsccError> {
        let o = &self.opts;
        inp.check(o)?;
        let (n, cout) = (inp.n, o.out_channels);
        check_view("output view", &out, n, cout)?;
        if n == 0 {
            return Ok(());
        }
        let m = o.in_channels * cout;
        ones(gpu, &mut self.ones, inp.positions.len);
        grow(gpu, &mut self.sums, n * m, "ascc.sums");
        let geometry = match inp.geometry {
            Some(g) => g,
            None => {
                let gi = GeometryInputs {
                    inp_positions: inp.positions,
                    out_positions: inp.positions,
                    n_out: n,
                    row_splits: inp.row_splits,
                    index: inp.index,
                };
                self.geometry.record(gpu, pass, &o.conv_options(), &gi);
                &self.geometry
            }
        };
        let ci = inp.conv(geometry);
        let relu = GemmEpilogue {
            relu_a: inp.relu,
            ..Default::default()
        };
        self.conv.record(gpu, pass, &ci, out, &relu);
        let si = CConvInputs {
            inp_features: MatView::full(&self.ones, 1),
            ..ci
        };
        let s_view = MatView::full(&self.sums, m);
        let plain = GemmEpilogue::default();
        self.sums_conv.record(gpu, pass, &si, s_view, &plain);
        let p = PointParams::new(o, n, inp.relu, &inp.features, Some(&out));
        self.slot.set(gpu, p);
        let b = self.slot.bind(
            gpu,
            &self.combine,
            &[
                inp.features.buf.binding(),
                self.sums.binding(),
                out.buf.binding(),
            ],
        );
        dispatch(pass, &self.combine, b, (n * cout) as u32);
        Ok(())
    }
}

/// What one ASCC backward reads: the forward's inputs, its sums and the upstream gradient.
pub struct AsccBackwardInputs<'a> {
    pub positions: &'a GpuBuf<[f32; 4]>,
    pub n: usize,
    /// The features as the forward read them (with `relu` as it had it).
    pub features: MatView<'a>,
    /// The forward read `relu(F)`: the gradient is then the one w.r.t. `relu(F)` (the
    /// caller applies ReLU's mask, as for [`CConvBackward`]).
    pub relu: bool,
    pub row_splits: &'a GpuBuf<u32>,
    pub index: &'a GpuBuf<u32>,
    pub n_pairs: usize,
    /// `G = ∂L/∂out`, `[N, C_out]` contiguous.
    pub upstream: &'a GpuBuf<f32>,
    /// The forward's `S` ([`AsccLayer::sums`]) for these inputs and kernel.
    pub sums: &'a GpuBuf<f32>,
    /// The lists' geometry under [`AsccOptions::conv_options`], recorded in this
    /// submission (the forward's); `None`: the backward records its own.
    pub geometry: Option<&'a CConvGeometry>,
}

/// The backward of one ASCC layer for the loss `Σ out·G`: `grad_half_kernel` (the half's
/// layout) and `grad_features [N, C_in]` (first N rows live); none w.r.t. positions.
pub struct AsccBackward {
    pub opts: AsccOptions,
    pub grad_half_kernel: GpuBuf<f32>,
    pub grad_features: GpuBuf<f32>,
    conv: CConvBackward,
    sums_conv: CConvBackward,
    kernel: AsccKernel,
    geometry: CConvGeometry,
    /// The sums' features, ones `[N, 1]` (read by a position gradient of the sums' conv).
    pub ones: GpuBuf<f32>,
    /// The sums' upstream `f_i ⊗ g_i`, `[N, C_in·C_out]` (likewise).
    pub g_sums: GpuBuf<f32>,
    pipes: [wgpu::ComputePipeline; 2],
    slots: [ParamSlot<PointParams>; 2],
}

impl AsccBackward {
    pub fn new(gpu: &Gpu, opts: AsccOptions, half_kernel: &[f32]) -> Result<Self, AsccError> {
        let full = ascc_assemble_cpu(&opts, half_kernel)?;
        let slot = || ParamSlot::new(gpu, "ascc.bwd", PointParams::zeroed());
        Ok(Self {
            grad_half_kernel: gpu.zeros("ascc.bwd.grad_half", opts.half_len().max(1)),
            grad_features: gpu.zeros("ascc.bwd.grad_features", 4),
            conv: CConvBackward::new(gpu, opts.conv_options(), &full),
            sums_conv: CConvBackward::new(gpu, opts.sums_options(), &full),
            kernel: AsccKernel::new(gpu, opts.clone())?,
            geometry: CConvGeometry::new(gpu),
            ones: gpu.zeros("ascc.bwd.ones", 1),
            g_sums: gpu.zeros("ascc.bwd.g_sums", 4),
            pipes: ["outer", "grad_features"].map(|e| gpu.pipeline(&POINTS, e)),
            slots: [slot(), slot()],
            opts,
        })
    }

    /// Replaces the kernel the feature gradient multiplies with (after an update).
    pub fn set_half_kernel(&mut self, gpu: &Gpu, half_kernel: &[f32]) -> Result<(), AsccError> {
        let full = ascc_assemble_cpu(&self.opts, half_kernel)?;
        self.conv.set_kernel(gpu, &full);
        self.sums_conv.set_kernel(gpu, &full);
        Ok(())
    }

    /// Records both gradients into `encoder`: the sums' upstream, the conv's backward (its
    /// kernel and features), the sums' kernel gradient, then `grad_f += S·g` and the fold
    /// onto the half. Record once per submission.
    pub fn record(
        &mut self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        inp: &AsccBackwardInputs<'_>,
    ) -> Result<(), AsccError> {
        let o = self.opts.clone();
        let (n, cin, cout) = (inp.n, o.in_channels, o.out_channels);
        let m = cin * cout;
        let fwd = AsccInputs {
            positions: inp.positions,
            n,
            features: inp.features,
            relu: inp.relu,
            row_splits: inp.row_splits,
            index: inp.index,
            geometry: None,
        };
        fwd.check(&o)?;
        let g = MatView::full(inp.upstream, cout);
        check_view("upstream gradient", &g, n, cout)?;
        check_view("sums", &MatView::full(inp.sums, m), n, m)?;
        AsccError::check("index", inp.n_pairs, inp.index.len.min(inp.n_pairs))?;
        let rows = inp.positions.len;
        ones(gpu, &mut self.ones, rows);
        grow(gpu, &mut self.g_sums, n * m, "ascc.bwd.g_sums");
        grow(
            gpu,
            &mut self.grad_features,
            rows * cin,
            "ascc.bwd.grad_features",
        );
        let co = o.conv_options();
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            if inp.geometry.is_none() && n > 0 {
                let gi = GeometryInputs {
                    inp_positions: inp.positions,
                    out_positions: inp.positions,
                    n_out: n,
                    row_splits: inp.row_splits,
                    index: inp.index,
                };
                self.geometry.record(gpu, &mut pass, &co, &gi);
            }
            let p = PointParams::new(&o, n, inp.relu, &inp.features, None);
            self.slots[0].set(gpu, p);
            let b = self.slots[0].bind(
                gpu,
                &self.pipes[0],
                &[
                    inp.features.buf.binding(),
                    inp.upstream.binding(),
                    self.g_sums.binding(),
                ],
            );
            dispatch(&mut pass, &self.pipes[0], b, (n * m) as u32);
        }
        let geometry = Some(inp.geometry.unwrap_or(&self.geometry));
        let ci = CConvBackwardInputs {
            inp_positions: inp.positions,
            inp_features: inp.features,
            n_in: rows,
            relu: inp.relu,
            out_positions: inp.positions,
            n_out: n,
            row_splits: inp.row_splits,
            index: inp.index,
            n_pairs: inp.n_pairs,
            upstream: inp.upstream,
            grad_features: true,
            geometry,
        };
        self.conv.record(gpu, encoder, &ci);
        let si = CConvBackwardInputs {
            inp_features: MatView::full(&self.ones, 1),
            relu: false,
            upstream: &self.g_sums,
            grad_features: false,
            ..ci
        };
        self.sums_conv.record(gpu, encoder, &si);
        let bytes = (rows * cin * 4) as u64;
        if bytes > 0 {
            encoder.copy_buffer_to_buffer(
                &self.conv.grad_inp_features.buffer,
                0,
                &self.grad_features.buffer,
                0,
                bytes,
            );
        }
        let mut pass = encoder.begin_compute_pass(&Default::default());
        let p = PointParams::new(&o, n, false, &inp.features, None);
        self.slots[1].set(gpu, p);
        let b = self.slots[1].bind(
            gpu,
            &self.pipes[1],
            &[
                inp.sums.binding(),
                inp.upstream.binding(),
                self.grad_features.binding(),
            ],
        );
        dispatch(&mut pass, &self.pipes[1], b, (n * cin) as u32);
        self.kernel.record_fold(
            gpu,
            &mut pass,
            &self.conv.grad_kernel,
            &self.sums_conv.grad_kernel,
            &self.grad_half_kernel,
        )
    }

    /// Reads the gradients of the last call back (blocking), `n` points.
    pub fn read(&self, gpu: &Gpu, n: usize) -> AsccGrads {
        AsccGrads {
            half_kernel: gpu.read_range(&self.grad_half_kernel, 0, self.opts.half_len()),
            features: gpu.read_range(&self.grad_features, 0, n * self.opts.in_channels),
        }
    }
}
