//! The "transform, then gather" path of a CConv layer (`shaders/cconv_gather.wgsl`):
//! `G = relu?(F)·W_s` for every input point and kernel cell (one GEMM with
//! `B[c, s·oc + o] = W[s, c, o0 + o]`), then each output point sums `w_k·(a_ij·G_j[s_k])`
//! over its neighbours. The same sum as the column path in another order; it moves
//! `8·C_out` floats per neighbour instead of `16·C_in`, so it wins when C_out is much
//! smaller than C_in. Output channels are chunked so `G` fits one storage binding.

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, TexelRows, Variant, dispatch, wgpu};

use super::geometry::CConvGeometry;
use super::{CConvInputs, CConvOptions};
use crate::MatView;
use crate::gemm::{AOperand, Gemm, GemmEpilogue, GemmVariant};

const GATHER: Shader = lf_gpu::shader!("cconv_gather");

/// The gather shader: with `texels` it reads the geometry and `G` as texels (read-only
/// storage textures at bindings 1 and 4; on lavapipe each storage vec4 load is a loop
/// over the SIMD lanes), and each invocation owns `gq` vec4 groups of output channels
/// (named accumulators, unrolled), sharing one neighbour's index, geometry and weights.
/// Every output channel gets the same products in the same order whatever `gq` and
/// `texels`, so the same bits.
fn gather_shader(texels: bool, gq: u32) -> Variant {
    let each = |f: &dyn Fn(u32) -> String| (0..gq).map(|e| f(e) + "\n").collect::<String>();
    GATHER
        .variant()
        .define("TEXELS", texels)
        .set("GQ", gq)
        .set(
            "ACC_INIT",
            each(&|e| format!("    var acc{e} = vec4<f32>(0.0);")),
        )
        .set(
            "ACC_NEAREST",
            each(&|e| format!("            acc{e} = acc{e} + a * g_at(cb + {e}u);")),
        )
        .set(
            "ACC_LINEAR",
            each(&|e| format!("            acc{e} = acc{e} + c.w * (a * g_at(cb + {e}u));")),
        )
        .set(
            "STORE",
            each(&|e| format!("    store(i, q + {e}u, acc{e}, psi, divide);")),
        )
}

/// Every gather shader the layer can request ([`gather_groups`] gives 1 or 4).
#[cfg(test)]
pub(crate) fn gather_variants() -> Vec<Variant> {
    let gq = [1, 4].into_iter();
    gq.flat_map(|gq| [false, true].map(|t| gather_shader(t, gq)))
        .collect()
}

/// Vec4 groups of output channels per gather invocation for `oc4` groups in a chunk:
/// 4 where they divide, else 1.
fn gather_groups(oc4: usize) -> u32 {
    if oc4.is_multiple_of(4) { 4 } else { 1 }
}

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
    /// `G` as texels, packed after each chunk's transform, where the geometry has texels.
    g_texels: Option<TexelRows>,
    slots: Vec<ParamSlot<Params>>,
    tiled: bool,
}

/// Output channels per chunk for `n_in` input points, or `None` if not even 4 fit.
pub(crate) fn chunk_channels(gpu: &Gpu, opts: &CConvOptions, n_in: usize) -> Option<usize> {
    let per_channel = (n_in.max(1) * opts.cells() * 4) as u64;
    let fit = (gpu.max_binding_bytes() / per_channel) as usize / 4 * 4;
    (fit >= 4).then(|| fit.min(opts.out_channels.div_ceil(4) * 4))
}

impl Transform {
    /// `tiled`: the chunks' GEMMs are the workgroup-tiled kernel (as the layer's), else
    /// the adapter's register tile.
    pub(crate) fn new(gpu: &Gpu, kernel: &[f32], bias: &[f32], tiled: bool) -> Self {
        Self {
            tiled,
            kernel: kernel.to_vec(),
            bias: gpu.upload("cconv.transform.bias", bias),
            dummy: gpu.zeros("cconv.transform.dummy", 4),
            oc: 0,
            gemms: Vec::new(),
            g: gpu.zeros("cconv.transform.g", 1),
            g_texels: None,
            slots: Vec::new(),
        }
    }

    /// Replaces the kernel and bias (an optimiser step), rewriting the chunks' B in place
    /// so their GEMMs, `G` and the bind groups are kept.
    pub(crate) fn set_weights(
        &mut self,
        gpu: &Gpu,
        opts: &CConvOptions,
        kernel: &[f32],
        bias: &[f32],
    ) {
        self.kernel = kernel.to_vec();
        gpu.write(&self.bias, bias);
        let (oc, cells) = (self.oc, opts.cells());
        let zeros = vec![0.0f32; cells * oc];
        for c in 0..self.gemms.len() {
            let b = self.chunk_b(opts, c * oc, oc);
            self.gemms[c].set_weights(gpu, &b, &zeros);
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
        feat_texels: Option<&TexelRows>,
        out: MatView<'_>,
        epi: &GemmEpilogue<'_>,
    ) {
        let (cin, cout, cells) = (opts.in_channels, opts.out_channels, opts.cells());
        if oc != self.oc {
            let zeros = vec![0.0f32; cells * oc];
            self.gemms = (0..cout)
                .step_by(oc)
                .map(|o0| {
                    let b = self.chunk_b(opts, o0, oc);
                    let v = if self.tiled {
                        GemmVariant::TILED
                    } else {
                        GemmVariant::for_gpu_and_width(gpu, cells * oc)
                    };
                    Gemm::with_variant(gpu, &b, &zeros, cin, cells * oc, v)
                })
                .collect();
            self.oc = oc;
        }
        let g_rows = n_in * cells * oc / 4;
        let texels = geometry.texels.is_some() && TexelRows::fits(gpu, g_rows);
        // A register tile reads A from the features' texels and, with texel geometry,
        // writes G's texels itself; the tiled kernel (real GPUs) reads and writes buffers.
        let direct = texels && !self.tiled;
        assert!(
            feat_texels.is_none() || !self.tiled,
            "the tiled GEMM reads A from a buffer"
        );
        if !direct && self.g.len < n_in * cells * oc {
            self.g = gpu.zeros("cconv.transform.g", n_in * cells * oc);
        }
        let g_view = MatView::full(&self.g, cells * oc);
        let transform_epi = GemmEpilogue {
            relu_a: epi.relu_a,
            ..Default::default()
        };
        let [kd, kh, kw] = opts.kernel_size.map(|k| k as u32);
        let res = epi.residual.unwrap_or(MatView::full(&self.dummy, 0));
        if texels {
            let t = self
                .g_texels
                .get_or_insert_with(|| TexelRows::new(gpu, "cconv.transform.g_texels", g_rows));
            t.ensure(gpu, "cconv.transform.g_texels", g_rows);
        }
        let gq = gather_groups(oc / 4);
        let gather = gpu.pipeline(&gather_shader(texels, gq), "main");
        let fv = inp.inp_features;
        let a = || match feat_texels {
            Some(t) => AOperand::Texels {
                texels: t,
                stride: fv.stride,
                offset: fv.offset,
            },
            None => AOperand::Buffer(fv),
        };
        for (c, gemm) in self.gemms.iter_mut().enumerate() {
            match (direct, &self.g_texels) {
                (true, Some(gt)) if n_in > 0 => {
                    gemm.record_to_texels(gpu, pass, a(), n_in, gt, epi.relu_a)
                }
                (false, _) if n_in > 0 => {
                    gemm.record_operand(gpu, pass, a(), n_in, g_view, &transform_epi)
                }
                _ => {}
            }
            let (geom, g) = match (texels, &mut self.g_texels, &geometry.texels) {
                (true, Some(gt), Some(geo)) => {
                    // One pack per chunk: each chunk's slot holds its own parameters.
                    if !direct {
                        gt.record_pack(gpu, pass, c, &self.g, 0, g_rows);
                    }
                    (
                        wgpu::BindingResource::TextureView(geo.view()),
                        wgpu::BindingResource::TextureView(gt.view()),
                    )
                }
                _ => (geometry.geom.binding(), self.g.binding()),
            };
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
                &gather,
                &[
                    geom,
                    inp.row_splits.binding(),
                    inp.index.binding(),
                    g,
                    self.bias.binding(),
                    out.buf.binding(),
                    res.buf.binding(),
                ],
            );
            dispatch(pass, &gather, bind, (inp.n_out * oc / 4) as u32 / gq);
        }
    }
}
