//! The "transform, then gather" path of a CConv layer (`shaders/cconv_gather.wgsl`):
//! `G = relu?(F)·W_s` for every input point and kernel cell (one GEMM with
//! `B[c, s·oc + o] = W[s, c, o0 + o]`), then each output point sums `w_k·(a_ij·G_j[s_k])`
//! over its neighbours. The same sum as the column path in another order; it moves
//! `8·C_out` floats per neighbour instead of `16·C_in`, so it wins when C_out is much
//! smaller than C_in. Output channels are chunked so `G` fits one storage binding.

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, dispatch, wgpu};

use super::geometry::CConvGeometry;
use super::{CConvInputs, CConvOptions};
use crate::MatView;
use crate::gemm::{Gemm, GemmEpilogue};

const GATHER: Shader = lf_gpu::shader!("cconv_gather");

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct Params {
    rows: u32,
    oc4: u32,
    o0: u32,
    n: u32,
    cells: u32,
    kw: u32,
    kh: u32,
    kd: u32,
    interp: u32,
    flags: u32,
    out_stride: u32,
    out_offset: u32,
    res_stride: u32,
    res_offset: u32,
    _pad: [u32; 2],
}

pub(crate) struct Transform {
    /// The layer's kernel `[cells, C_in, C_out]`, kept to rebuild the chunks' B.
    kernel: Vec<f32>,
    bias: GpuBuf<f32>,
    dummy: GpuBuf<f32>,
    /// Output channels per chunk (a multiple of 4) and one GEMM per chunk.
    oc: usize,
    gemms: Vec<Gemm>,
    g: GpuBuf<f32>,
    gather: wgpu::ComputePipeline,
    slots: Vec<ParamSlot<Params>>,
}

/// Output channels per chunk for `n_in` input points, or `None` if not even 4 fit.
pub(crate) fn chunk_channels(gpu: &Gpu, opts: &CConvOptions, n_in: usize) -> Option<usize> {
    let per_channel = (n_in.max(1) * opts.cells() * 4) as u64;
    let fit = (gpu.max_binding_bytes() / per_channel) as usize / 4 * 4;
    (fit >= 4).then(|| fit.min(opts.out_channels.div_ceil(4) * 4))
}

impl Transform {
    pub(crate) fn new(gpu: &Gpu, kernel: &[f32], bias: &[f32]) -> Self {
        Self {
            kernel: kernel.to_vec(),
            bias: gpu.upload("cconv.transform.bias", bias),
            dummy: gpu.zeros("cconv.transform.dummy", 4),
            oc: 0,
            gemms: Vec::new(),
            g: gpu.zeros("cconv.transform.g", 1),
            gather: gpu.pipeline(&GATHER, "main"),
            slots: Vec::new(),
        }
    }

    /// `B` of the chunk starting at output channel `o0`: `[C_in, cells·oc]`.
    fn chunk_b(&self, opts: &CConvOptions, o0: usize, oc: usize) -> Vec<f32> {
        let (cin, cout, cells) = (opts.in_channels, opts.out_channels, opts.cells());
        let mut b = vec![0.0f32; cin * cells * oc];
        for s in 0..cells {
            for c in 0..cin {
                for o in 0..oc.min(cout.saturating_sub(o0)) {
                    b[c * cells * oc + s * oc + o] = self.kernel[(s * cin + c) * cout + o0 + o];
                }
            }
        }
        b
    }

    /// Records both stages for every output chunk. `n_in` input points, `oc` from
    /// [`chunk_channels`].
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        opts: &CConvOptions,
        inp: &CConvInputs<'_>,
        n_in: usize,
        oc: usize,
        geometry: &CConvGeometry,
        out: MatView<'_>,
        epi: &GemmEpilogue<'_>,
    ) {
        let (cin, cout, cells) = (opts.in_channels, opts.out_channels, opts.cells());
        if oc != self.oc {
            let zeros = vec![0.0f32; cells * oc];
            self.gemms = (0..cout)
                .step_by(oc)
                .map(|o0| Gemm::new(gpu, &self.chunk_b(opts, o0, oc), &zeros, cin, cells * oc))
                .collect();
            self.oc = oc;
        }
        if self.g.len < n_in * cells * oc {
            self.g = gpu.zeros("cconv.transform.g", n_in * cells * oc);
        }
        let g_view = MatView::full(&self.g, cells * oc);
        let transform_epi = GemmEpilogue {
            relu_a: epi.relu_a,
            ..Default::default()
        };
        let [kd, kh, kw] = opts.kernel_size.map(|k| k as u32);
        let res = epi.residual.unwrap_or(MatView::full(&self.dummy, 0));
        for (c, gemm) in self.gemms.iter_mut().enumerate() {
            if n_in > 0 {
                gemm.record(gpu, pass, inp.inp_features, n_in, g_view, &transform_epi);
            }
            let params = Params {
                rows: inp.n_out as u32,
                oc4: (oc / 4) as u32,
                o0: (c * oc) as u32,
                n: cout as u32,
                cells: cells as u32,
                kw,
                kh,
                kd,
                interp: opts.interpolation.code(),
                flags: (opts.window.is_some() as u32)
                    | (epi.accumulate as u32) << 1
                    | (epi.residual.is_some() as u32) << 2
                    | (opts.normalize as u32) << 3,
                out_stride: out.stride,
                out_offset: out.offset,
                res_stride: res.stride,
                res_offset: res.offset,
                _pad: [0; 2],
            };
            while self.slots.len() <= c {
                self.slots
                    .push(ParamSlot::new(gpu, "cconv.gather.params", params));
            }
            let slot = &mut self.slots[c];
            slot.set(gpu, params);
            let bind = slot.bind(
                gpu,
                &self.gather,
                &[
                    geometry.geom.binding(),
                    inp.row_splits.binding(),
                    inp.index.binding(),
                    self.g.binding(),
                    self.bias.binding(),
                    out.buf.binding(),
                    res.buf.binding(),
                ],
            );
            dispatch(pass, &self.gather, bind, (inp.n_out * oc / 4) as u32);
        }
    }
}
