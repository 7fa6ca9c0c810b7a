//! The WGSL stages of the GPU solver (`shaders/sph_*.wgsl`) and their uniform parameters.
//! Every stage is prepended with `sph_common.wgsl` (constants, cubic spline, state
//! record); neighbour-sum stages also with `sph_neighbors.wgsl` (bindings 1–7).

use bytemuck::{Pod, Zeroable};
use lf_gpu::Shader;

macro_rules! sph_shader {
    ($name:literal) => {
        Shader {
            name: $name,
            source: concat!(
                include_str!("../../../../shaders/sph_common.wgsl"),
                include_str!(concat!("../../../../shaders/", $name, ".wgsl"))
            ),
        }
    };
    ($name:literal, neighbors) => {
        Shader {
            name: $name,
            source: concat!(
                include_str!("../../../../shaders/sph_common.wgsl"),
                include_str!("../../../../shaders/sph_neighbors.wgsl"),
                include_str!(concat!("../../../../shaders/", $name, ".wgsl"))
            ),
        }
    };
}

/// The fluid and boundary positions of a neighbour-sum stage as texels of [`TexelRows`]
/// (read-only storage textures at bindings 1 and 2) instead of storage buffers: the same
/// values, so the same sums. On lavapipe a storage-buffer load loops over the SIMD lanes,
/// an image load gathers.
const XB_TEXELS: &str = "@group(0) @binding(1) var x_tex: texture_storage_2d<rgba32float, read>;
@group(0) @binding(2) var xb_tex: texture_storage_2d<rgba32float, read>;
fn xj(j: u32) -> vec3<f32> { return textureLoad(x_tex, vec2<u32>(j & 1023u, j >> 10u)).xyz; }
fn xbj(b: u32) -> vec3<f32> { return textureLoad(xb_tex, vec2<u32>(b & 1023u, b >> 10u)).xyz; }
";

/// `shader` (a neighbour-sum stage) reading the positions, and its neighbour field at
/// binding 8 where it has one (`//F8_BEGIN`), as texels where `texels`.
pub(crate) fn positions_as(shader: &Shader, texels: bool) -> Shader {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    static CACHE: OnceLock<Mutex<HashMap<&'static str, Shader>>> = OnceLock::new();
    if !texels {
        return *shader;
    }
    let mut cache = CACHE.get_or_init(Default::default).lock().unwrap();
    *cache.entry(shader.name).or_insert_with(|| {
        let mut src = shader.source.to_string();
        let (b, e) = (
            src.find("//XB_BEGIN").unwrap(),
            src.find("//XB_END").unwrap(),
        );
        src.replace_range(b..e, XB_TEXELS);
        // The stage's neighbour field at binding 8 (velocities or pressure accelerations).
        if let Some(b) = src.find("//F8_BEGIN ") {
            let e = src.find("//F8_END").unwrap();
            let name = src[b + 11..].split_whitespace().next().unwrap().to_string();
            src.replace_range(
                b..e,
                &format!(
                    "@group(0) @binding(8) var {name}_tex: texture_storage_2d<rgba32float, read>;\n\
                     fn {name}_at(j: u32) -> vec3<f32> {{ return textureLoad({name}_tex, vec2<u32>(j & 1023u, j >> 10u)).xyz; }}\n"
                ),
            );
        }
        // Leaked once per stage: the pipeline cache keys on `'static` names.
        Shader {
            name: Box::leak(format!("{}_texels", shader.name).into_boxed_str()),
            source: Box::leak(src.into_boxed_str()),
        }
    })
}

pub(crate) const BOUNDARY_VOLUMES: Shader = sph_shader!("sph_boundary_volumes");
pub(crate) const DENSITIES: Shader = sph_shader!("sph_densities", neighbors);
pub(crate) const FACTOR: Shader = sph_shader!("sph_factor", neighbors);
pub(crate) const SOLVE_INIT: Shader = sph_shader!("sph_solve_init", neighbors);
pub(crate) const PRESSURE_ACCEL: Shader = sph_shader!("sph_pressure_accel", neighbors);
pub(crate) const SOLVE_UPDATE: Shader = sph_shader!("sph_solve_update", neighbors);
pub(crate) const SOLVE_FINISH: Shader = sph_shader!("sph_solve_finish");
pub(crate) const NON_PRESSURE: Shader = sph_shader!("sph_non_pressure", neighbors);
pub(crate) const CFL: Shader = sph_shader!("sph_cfl");
pub(crate) const INTEGRATE: Shader = sph_shader!("sph_integrate");
pub(crate) const REDUCE: Shader = sph_shader!("sph_reduce");

/// `sph_common.wgsl`'s `Params` (96 bytes; `gravity` is a vec3 at offset 48).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub(crate) struct Params {
    pub n: u32,
    pub n_boundary: u32,
    pub mode: u32,
    pub len: u32,
    pub volume: f32,
    pub density0: f32,
    pub radius: f32,
    pub kernel_k: f32,
    pub kernel_l: f32,
    pub w_zero: f32,
    pub xsph_fluid: f32,
    pub xsph_boundary: f32,
    pub gravity: [f32; 3],
    pub particle_radius: f32,
    pub cfl_factor: f32,
    pub cfl_min: f32,
    pub cfl_max: f32,
    pub dst_offset: u32,
    pub viscosity: f32,
    pub viscosity_boundary: f32,
    pub surface_tension: f32,
    pub surface_tension_boundary: f32,
}

impl Params {
    pub(crate) fn with_mode(self, mode: u32) -> Self {
        Params { mode, ..self }
    }
}

/// `sph_non_pressure.wgsl` mode bits.
pub(crate) const NON_PRESSURE_XSPH: u32 = 1;
pub(crate) const NON_PRESSURE_VISCOSITY: u32 = 2;
pub(crate) const NON_PRESSURE_SURFACE_TENSION: u32 = 4;

/// Slots of the `state` record (`sph_common.wgsl`).
pub(crate) const STATE_H: usize = 0;
pub(crate) const STATE_ERROR_SUM: usize = 4;
/// Entries of `state`: h, 1/h, h², 1/h², error sum, padding.
pub(crate) const STATE_LEN: usize = 8;

/// `sph_reduce.wgsl` modes.
pub(crate) const REDUCE_SUM: u32 = 0;
pub(crate) const REDUCE_MAX: u32 = 1;
pub(crate) const REDUCE_CFL: u32 = 2;
/// Entries per invocation of one reduction level (a power of two: see `sph_reduce.wgsl`).
pub const REDUCE_CHUNK: usize = 256;

/// The state record for step size `h`, rounded as the CPU solver rounds it.
pub(crate) fn state_for(h: f32) -> [f32; STATE_LEN] {
    [h, 1.0 / h, h * h, 1.0 / (h * h), 0.0, 0.0, 0.0, 0.0]
}
