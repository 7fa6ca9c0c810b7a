//! The WGSL stages of the GPU solver (`shaders/sph_*.wgsl`) and their uniform parameters.
//! Every stage includes `common/sph_common.wgsl` (constants, cubic spline, state record);
//! neighbour-sum stages also `common/sph_neighbors.wgsl` (bindings 1–7).

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Shader, Variant};

use crate::kernel::CubicKernel;
use crate::solver::DfsphConfig;

/// A solver stage; `neighbors`: it sums over neighbours, so it may read the positions (and
/// its neighbour field at binding 8) as texels (`TEXELS`).
#[derive(Clone, Copy)]
pub(crate) struct SphStage {
    pub shader: Shader,
    pub neighbors: bool,
}

macro_rules! stage {
    ($name:literal, $neighbors:expr) => {
        SphStage {
            shader: lf_gpu::shader!($name),
            neighbors: $neighbors,
        }
    };
}

/// `stage` reading the positions as texels of [`lf_gpu::TexelRows`] where `texels` (a
/// neighbour-sum stage; the others read no positions of neighbours).
pub(crate) fn positions_as(stage: &SphStage, texels: bool) -> Variant {
    let v = stage.shader.variant();
    if stage.neighbors {
        v.define("TEXELS", texels)
    } else {
        v
    }
}

pub(crate) const BOUNDARY_VOLUMES: SphStage = stage!("sph_boundary_volumes", false);
pub(crate) const DENSITIES: SphStage = stage!("sph_densities", true);
pub(crate) const FACTOR: SphStage = stage!("sph_factor", true);
pub(crate) const SOLVE_INIT: SphStage = stage!("sph_solve_init", true);
pub(crate) const PRESSURE_ACCEL: SphStage = stage!("sph_pressure_accel", true);
pub(crate) const SOLVE_UPDATE: SphStage = stage!("sph_solve_update", true);
pub(crate) const SOLVE_FINISH: SphStage = stage!("sph_solve_finish", false);
pub(crate) const NON_PRESSURE: SphStage = stage!("sph_non_pressure", true);
pub(crate) const CFL: SphStage = stage!("sph_cfl", false);
pub(crate) const INTEGRATE: SphStage = stage!("sph_integrate", false);
pub(crate) const REDUCE: SphStage = stage!("sph_reduce", false);

/// Every stage with the positions as texels and not, composed and checked by naga.
#[test]
fn shader_variants_validate() {
    let stages = [
        BOUNDARY_VOLUMES,
        DENSITIES,
        FACTOR,
        SOLVE_INIT,
        PRESSURE_ACCEL,
        SOLVE_UPDATE,
        SOLVE_FINISH,
        NON_PRESSURE,
        CFL,
        INTEGRATE,
        REDUCE,
    ];
    let all: Vec<Variant> = stages
        .iter()
        .flat_map(|s| [positions_as(s, false), positions_as(s, true)])
        .collect();
    let n = lf_gpu::check_variants(&all).unwrap_or_else(|e| panic!("{e}"));
    println!("{n} lf-sph shader variants");
}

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
    /// Every stage's parameters for `n` fluid and `nb` boundary particles (mode 0).
    pub(crate) fn new(config: &DfsphConfig, kernel: &CubicKernel, n: usize, nb: usize) -> Self {
        let cfl = config.cfl.unwrap_or_default();
        Params {
            n: n as u32,
            n_boundary: nb as u32,
            volume: config.volume(),
            density0: config.density0,
            radius: kernel.radius,
            kernel_k: kernel.k(),
            kernel_l: kernel.l(),
            w_zero: kernel.w_zero(),
            xsph_fluid: config.xsph_fluid,
            xsph_boundary: config.xsph_boundary,
            gravity: config.gravity,
            particle_radius: config.particle_radius,
            cfl_factor: cfl.factor,
            cfl_min: cfl.min_time_step,
            cfl_max: cfl.max_time_step,
            viscosity: config.viscosity,
            viscosity_boundary: config.viscosity_boundary,
            surface_tension: config.surface_tension,
            surface_tension_boundary: config.surface_tension_boundary,
            ..Params::zeroed()
        }
    }

    pub(crate) fn with_mode(self, mode: u32) -> Self {
        Params { mode, ..self }
    }
}

/// `sph_non_pressure.wgsl` mode bits.
pub(crate) const NON_PRESSURE_XSPH: u32 = 1;
pub(crate) const NON_PRESSURE_VISCOSITY: u32 = 2;
pub(crate) const NON_PRESSURE_SURFACE_TENSION: u32 = 4;

/// The non-pressure forces `config` turns on.
pub(crate) fn non_pressure_mode(config: &DfsphConfig) -> u32 {
    let mut mode = 0;
    if config.xsph_fluid != 0.0 || config.xsph_boundary != 0.0 {
        mode |= NON_PRESSURE_XSPH;
    }
    if config.viscosity != 0.0 || config.viscosity_boundary != 0.0 {
        mode |= NON_PRESSURE_VISCOSITY;
    }
    if config.surface_tension != 0.0 || config.surface_tension_boundary != 0.0 {
        mode |= NON_PRESSURE_SURFACE_TENSION;
    }
    mode
}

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
