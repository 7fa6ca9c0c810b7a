//! Host side of `shaders/cconv_geometry.wgsl`: per CSR entry, the filter coordinates u
//! and the window importance a_ij (docs/design/cconv.md, "The layer's sum", "Coordinate
//! mappings", "Window and normalisation"), stored as `vec4(u, a)`.
//!
//! The geometry depends only on the positions, the neighbour lists and the options'
//! mapping, window, kernel size, extent and alignment, so the convolutions of one step
//! that share those (the paper's fluid convs 0–3) compute it once.

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, TexelRows, Variant, dispatch, wgpu};

use super::mapping::ExtentScalars;
use super::{CConvOptions, CoordinateMapping, Window};

const GEOMETRY: Shader = lf_gpu::shader!("cconv_geometry");

/// The geometry shader for a window: `PEAK` selects DMCF's peak window, else poly6 (the
/// source as before the peak window existed, so poly6 layers keep their bits). Without a
/// window the importance is 1 whichever.
fn geometry_shader(window: Option<Window>) -> Variant {
    GEOMETRY
        .variant()
        .define("PEAK", window == Some(Window::Peak))
}

/// Both geometry shaders.
#[cfg(test)]
pub(crate) fn geometry_variants() -> Vec<Variant> {
    vec![geometry_shader(None), geometry_shader(Some(Window::Peak))]
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct Params {
    n_out: u32,
    kw: u32,
    kh: u32,
    kd: u32,
    mapping: u32,
    flags: u32,
    inv_e: f32,
    scale2: f32,
    rr: f32,
    _pad: [u32; 3],
    offset: [f32; 3],
    _pad3: u32,
}

/// The positions and lists a geometry is computed from.
pub struct GeometryInputs<'a> {
    pub inp_positions: &'a GpuBuf<[f32; 4]>,
    pub out_positions: &'a GpuBuf<[f32; 4]>,
    pub n_out: usize,
    pub row_splits: &'a GpuBuf<u32>,
    pub index: &'a GpuBuf<u32>,
}

/// Per-neighbour geometry, reusable by every layer with the same geometric options.
pub struct CConvGeometry {
    /// `vec4(u, a)` per CSR entry, as long as the index buffer.
    pub geom: GpuBuf<[f32; 4]>,
    /// The same as texels (packed after each record) where the device's textures hold
    /// them, for the column fills: on lavapipe a texel fetch is one vector gather where a
    /// storage-buffer load loops over the SIMD lanes.
    pub texels: Option<TexelRows>,
    /// False: no texels (the fills read the buffer; tests compare both).
    texels_allowed: bool,
    /// The poly6 and peak pipelines, each made on first use.
    pipelines: [Option<wgpu::ComputePipeline>; 2],
    slot: ParamSlot<Params>,
}

impl CConvGeometry {
    pub fn new(gpu: &Gpu) -> Self {
        Self {
            geom: gpu.zeros("cconv.geometry", 1),
            texels: None,
            texels_allowed: true,
            pipelines: [None, None],
            slot: ParamSlot::new(gpu, "cconv.geometry.params", Params::zeroed()),
        }
    }

    /// Packs a texel copy of the geometry at each record (the default, where it fits) or
    /// not.
    pub fn set_texels(&mut self, on: bool) {
        self.texels_allowed = on;
        if !on {
            self.texels = None;
        }
    }

    /// Records the geometry of `inp` under `opts`. Its uniform is written at record time:
    /// record it once per submission.
    pub fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        opts: &CConvOptions,
        inp: &GeometryInputs<'_>,
    ) {
        if inp.n_out == 0 {
            return;
        }
        if self.geom.len < inp.index.len {
            self.geom = gpu.zeros("cconv.geometry", inp.index.len);
        }
        let ex = ExtentScalars::new(opts.extent);
        let [kd, kh, kw] = opts.kernel_size.map(|k| k as u32);
        let params = Params {
            n_out: inp.n_out as u32,
            kw,
            kh,
            kd,
            mapping: match opts.coordinate_mapping {
                CoordinateMapping::BallToCubeVolumePreserving => 0,
                CoordinateMapping::BallToCubeRadial => 1,
                CoordinateMapping::Identity => 2,
            },
            flags: (opts.window.is_some() as u32) | (opts.align_corners as u32) << 1,
            inv_e: ex.inv_e,
            scale2: ex.scale2,
            rr: ex.rr,
            _pad: [0; 3],
            offset: opts.offset,
            _pad3: 0,
        };
        self.slot.set(gpu, params);
        let peak = opts.window == Some(Window::Peak);
        let pipeline = self.pipelines[peak as usize]
            .get_or_insert_with(|| gpu.pipeline(&geometry_shader(opts.window), "main"));
        let bind = self.slot.bind(
            gpu,
            pipeline,
            &[
                inp.inp_positions.binding(),
                inp.out_positions.binding(),
                inp.row_splits.binding(),
                inp.index.binding(),
                self.geom.binding(),
            ],
        );
        dispatch(pass, pipeline, bind, inp.n_out as u32);
        let pairs = inp.index.len;
        if self.texels_allowed && TexelRows::fits(gpu, pairs) {
            let t = self
                .texels
                .get_or_insert_with(|| TexelRows::new(gpu, "cconv.geometry.texels", pairs));
            t.ensure(gpu, "cconv.geometry.texels", pairs);
            t.record_pack(gpu, pass, 0, &self.geom, 0, pairs);
        } else {
            self.texels = None;
        }
    }
}
