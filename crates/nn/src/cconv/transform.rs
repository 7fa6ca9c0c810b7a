//! The "transform, then gather" path of a CConv layer (`shaders/cconv_gather.wgsl`):
//! `G = relu?(F)·W_s` for every input point and kernel cell (one GEMM with
//! `B[c, s·oc + o] = W[s, c, o0 + o]`), then each output point sums `w_k·(a_ij·G_j[s_k])`
//! over its neighbours. The same sum as the column path in another order; it moves
//! `8·C_out` floats per neighbour instead of `16·C_in`, so it wins when C_out is much
//! smaller than C_in. Output channels are chunked so `G` fits one storage binding.

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, TexelRows, dispatch, wgpu};

use super::geometry::CConvGeometry;
use super::{CConvInputs, CConvOptions};
use crate::MatView;
use crate::gemm::{Gemm, GemmEpilogue};

const GATHER: Shader = lf_gpu::shader!("cconv_gather");

/// The gather reading the geometry and `G` as texels (read-only storage textures at
/// bindings 1 and 4): the same values in the same order, so the same sums. On lavapipe
/// each of its nine vec4 loads per neighbour is otherwise a loop over the SIMD lanes.
fn gather_texels() -> Shader {
    use std::sync::OnceLock;
    static S: OnceLock<Shader> = OnceLock::new();
    *S.get_or_init(|| {
        let src = GATHER
            .source
            .replace(
                "@group(0) @binding(1) var<storage, read> geom: array<vec4<f32>>;",
                "@group(0) @binding(1) var geom_tex: texture_storage_2d<rgba32float, read>;\n\
                 fn geom_at(i: u32) -> vec4<f32> { return textureLoad(geom_tex, vec2<u32>(i & 1023u, i >> 10u)); }",
            )
            .replace(
                "@group(0) @binding(4) var<storage, read> g: array<vec4<f32>>;   // [N_in, cells, oc4]",
                "@group(0) @binding(4) var g_tex: texture_storage_2d<rgba32float, read>;\n\
                 fn g_at(i: u32) -> vec4<f32> { return textureLoad(g_tex, vec2<u32>(i & 1023u, i >> 10u)); }",
            )
            .replace("geom[nb]", "geom_at(nb)")
            .replace("g[base + nearest_cell(gm.xyz, kx) * P.oc4]", "g_at(base + nearest_cell(gm.xyz, kx) * P.oc4)")
            .replace("g[base + c.s * P.oc4]", "g_at(base + c.s * P.oc4)");
        Shader {
            name: "cconv_gather_texels",
            source: Box::leak(src.into_boxed_str()),
        }
    })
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
            g_texels: None,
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
        let g_rows = n_in * cells * oc / 4;
        let texels = geometry.texels.is_some() && TexelRows::fits(gpu, g_rows);
        if texels {
            let t = self
                .g_texels
                .get_or_insert_with(|| TexelRows::new(gpu, "cconv.transform.g_texels", g_rows));
            t.ensure(gpu, "cconv.transform.g_texels", g_rows);
        }
        let gather = if texels {
            gpu.pipeline(&gather_texels(), "main")
        } else {
            self.gather.clone()
        };
        for (c, gemm) in self.gemms.iter_mut().enumerate() {
            if n_in > 0 {
                gemm.record(gpu, pass, inp.inp_features, n_in, g_view, &transform_epi);
            }
            let (geom, g) = match (texels, &mut self.g_texels, &geometry.texels) {
                (true, Some(gt), Some(geo)) => {
                    // One pack per chunk: each chunk's slot holds its own parameters.
                    gt.record_pack(gpu, pass, c, &self.g, 0, g_rows);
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
            dispatch(pass, &gather, bind, (inp.n_out * oc / 4) as u32);
        }
    }
}
