//! The small element-wise stages that join the layers' backward passes into the network's
//! (docs/design/cconv.md, "Backward", "Gradient through the unroll"): strided
//! copy/scale/accumulate of gradient blocks, ReLU's mask with the residual, and the
//! unroll's position arithmetic. GPU kernels (`shaders/grad_*.wgsl`) with their CPU twins,
//! which compute the same f32 expressions.

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, dispatch, wgpu};

const AXPY: Shader = lf_gpu::shader!("grad_axpy");
const RELU_MASK: Shader = lf_gpu::shader!("grad_relu_mask");
const UNROLL: Shader = lf_gpu::shader!("grad_unroll");

/// A `[rows, width]` block of a row-major matrix with `stride` floats per row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Block {
    pub rows: usize,
    pub width: usize,
    pub src_stride: usize,
    pub src_off: usize,
    pub dst_stride: usize,
    pub dst_off: usize,
}

impl Block {
    /// `len` contiguous floats from `src[0..]` to `dst[dst_off..]`.
    pub fn flat(len: usize, dst_off: usize) -> Self {
        Self {
            rows: 1,
            width: len,
            src_stride: len,
            src_off: 0,
            dst_stride: len,
            dst_off,
        }
    }

    /// Columns `off..off + width` of a `[rows, stride]` matrix into a contiguous one.
    pub fn columns(rows: usize, stride: usize, off: usize, width: usize) -> Self {
        Self {
            rows,
            width,
            src_stride: stride,
            src_off: off,
            dst_stride: width,
            dst_off: 0,
        }
    }

    fn src_index(&self, r: usize, c: usize) -> usize {
        r * self.src_stride + self.src_off + c
    }

    fn dst_index(&self, r: usize, c: usize) -> usize {
        r * self.dst_stride + self.dst_off + c
    }
}

/// CPU twin of `grad_axpy.wgsl`: `dst[block] (= | +=) scale·src[block]`.
pub fn axpy_cpu(b: &Block, scale: f32, src: &[f32], dst: &mut [f32], accumulate: bool) {
    for r in 0..b.rows {
        for c in 0..b.width {
            let d = b.dst_index(r, c);
            let v = scale * src[b.src_index(r, c)];
            dst[d] = if accumulate { dst[d] + v } else { v };
        }
    }
}

/// CPU twin of `grad_relu_mask.wgsl`: `(h > 0 ? a : 0) [+ r]`.
pub fn relu_mask_cpu(h: &[f32], a: &[f32], residual: Option<&[f32]>) -> Vec<f32> {
    (0..h.len())
        .map(|i| {
            let v = if h[i] > 0.0 { a[i] } else { 0.0 };
            residual.map_or(v, |r| v + r[i])
        })
        .collect()
}

/// CPU twin of `grad_unroll.wgsl`: one step back through the unroll's position
/// arithmetic. From state k−1's own loss gradient `g [n, 3]`, state k's `dx_state`
/// (`∂L/∂x_k` holding v_k) and `dx_out` (`∂L/∂x_k` as step k's output) and step k's first
/// features' gradient `df0 [n, 4]`: state k−1's `dx_state` and `dx_out` (in place) and
/// step k−1's last-layer upstream `∂L/∂h3` (returned).
pub fn unroll_cpu(
    g: &[f32],
    dx_state: &mut [f32],
    dx_out: &mut [f32],
    df0: &[f32],
    dt: f32,
) -> Vec<f32> {
    (0..g.len())
        .map(|id| {
            let (i, a) = (id / 3, id % 3);
            let s = dt * (dx_out[id] / 2.0);
            let dv = (df0[4 * i + 1 + a] + s) + s;
            let dx = g[id] + dx_state[id];
            let out = dx + dv / dt;
            dx_state[id] = dx;
            dx_out[id] = out;
            out * (1.0 / 128.0)
        })
        .collect()
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct AxpyParams {
    rows: u32,
    width: u32,
    src_stride: u32,
    src_off: u32,
    dst_stride: u32,
    dst_off: u32,
    scale: f32,
    flags: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct MaskParams {
    len: u32,
    flags: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct UnrollParams {
    n: u32,
    dt: f32,
}

/// A pool of parameter slots, one per dispatch of a submission.
struct Pool<P: Pod + PartialEq> {
    slots: Vec<ParamSlot<P>>,
    next: usize,
    label: &'static str,
}

impl<P: Pod + PartialEq + Zeroable> Pool<P> {
    fn new(label: &'static str) -> Self {
        Self {
            slots: Vec::new(),
            next: 0,
            label,
        }
    }

    fn take(&mut self, gpu: &Gpu, p: P) -> &mut ParamSlot<P> {
        if self.next == self.slots.len() {
            self.slots
                .push(ParamSlot::new(gpu, self.label, P::zeroed()));
        }
        self.next += 1;
        let s = &mut self.slots[self.next - 1];
        s.set(gpu, p);
        s
    }
}

/// The chain's GPU stages. Each call records one dispatch with its own uniform; call
/// [`GradOps::submitted`] after submitting the encoder so the slots are reused.
pub struct GradOps {
    pipes: [wgpu::ComputePipeline; 3],
    axpy: Pool<AxpyParams>,
    mask: Pool<MaskParams>,
    unroll: Pool<UnrollParams>,
}

impl GradOps {
    pub fn new(gpu: &Gpu) -> Self {
        Self {
            pipes: [
                gpu.pipeline(&AXPY, "main"),
                gpu.pipeline(&RELU_MASK, "main"),
                gpu.pipeline(&UNROLL, "main"),
            ],
            axpy: Pool::new("grad.axpy"),
            mask: Pool::new("grad.relu_mask"),
            unroll: Pool::new("grad.unroll"),
        }
    }

    /// The encoder holding the recorded dispatches was submitted: slots may be rewritten.
    pub fn submitted(&mut self) {
        self.axpy.next = 0;
        self.mask.next = 0;
        self.unroll.next = 0;
    }

    /// `dst[block] (= | +=) scale·src[block]`.
    #[allow(clippy::too_many_arguments)]
    pub fn axpy(
        &mut self,
        gpu: &Gpu,
        enc: &mut wgpu::CommandEncoder,
        b: &Block,
        scale: f32,
        src: &GpuBuf<f32>,
        dst: &GpuBuf<f32>,
        accumulate: bool,
    ) {
        if b.rows * b.width == 0 {
            return;
        }
        assert!(
            b.src_index(b.rows - 1, b.width - 1) < src.len,
            "axpy source"
        );
        assert!(
            b.dst_index(b.rows - 1, b.width - 1) < dst.len,
            "axpy target"
        );
        let p = AxpyParams {
            rows: b.rows as u32,
            width: b.width as u32,
            src_stride: b.src_stride as u32,
            src_off: b.src_off as u32,
            dst_stride: b.dst_stride as u32,
            dst_off: b.dst_off as u32,
            scale,
            flags: accumulate as u32,
        };
        let pipe = &self.pipes[0];
        let bind = self
            .axpy
            .take(gpu, p)
            .bind(gpu, pipe, &[src.binding(), dst.binding()]);
        let mut pass = enc.begin_compute_pass(&Default::default());
        dispatch(&mut pass, pipe, bind, (b.rows * b.width) as u32);
    }

    /// `out[0..len] = (h > 0 ? a : 0) [+ residual]`.
    #[allow(clippy::too_many_arguments)]
    pub fn relu_mask(
        &mut self,
        gpu: &Gpu,
        enc: &mut wgpu::CommandEncoder,
        len: usize,
        h: &GpuBuf<f32>,
        a: &GpuBuf<f32>,
        residual: Option<&GpuBuf<f32>>,
        out: &GpuBuf<f32>,
    ) {
        assert!(h.len >= len && a.len >= len && out.len >= len);
        let r = residual.unwrap_or(a);
        assert!(r.len >= len);
        let p = MaskParams {
            len: len as u32,
            flags: residual.is_some() as u32,
        };
        let pipe = &self.pipes[1];
        let bind = self.mask.take(gpu, p).bind(
            gpu,
            pipe,
            &[h.binding(), a.binding(), r.binding(), out.binding()],
        );
        let mut pass = enc.begin_compute_pass(&Default::default());
        dispatch(&mut pass, pipe, bind, len as u32);
    }

    /// One step back through the unroll (`grad_unroll.wgsl`): updates `dx_state` and
    /// `dx_out` from state k to k−1 and writes step k−1's last-layer upstream into `dh3`.
    #[allow(clippy::too_many_arguments)]
    pub fn unroll(
        &mut self,
        gpu: &Gpu,
        enc: &mut wgpu::CommandEncoder,
        n: usize,
        dt: f32,
        g: &GpuBuf<f32>,
        dx_state: &GpuBuf<f32>,
        dx_out: &GpuBuf<f32>,
        df0: &GpuBuf<f32>,
        dh3: &GpuBuf<f32>,
    ) {
        for (b, len) in [(g, 3), (dx_state, 3), (dx_out, 3), (df0, 4), (dh3, 3)] {
            assert!(b.len >= len * n, "an unroll buffer shorter than {len}·n");
        }
        let pipe = &self.pipes[2];
        let bind = self
            .unroll
            .take(gpu, UnrollParams { n: n as u32, dt })
            .bind(
                gpu,
                pipe,
                &[
                    g.binding(),
                    dx_state.binding(),
                    dx_out.binding(),
                    df0.binding(),
                    dh3.binding(),
                ],
            );
        let mut pass = enc.begin_compute_pass(&Default::default());
        dispatch(&mut pass, pipe, bind, (3 * n) as u32);
    }
}
