//! The DFSPH step on the GPU: [`GpuSolver`] runs [`crate::Solver::step`] stage by stage in
//! WGSL (`shaders/sph_*.wgsl`), each stage the twin of the function of the same name in
//! [`crate::dfsph`]:
//!
//! | stage ([`Stage`]) | shader | CPU twin |
//! |---|---|---|
//! | boundary volumes (once) | `sph_boundary_volumes` | [`crate::boundary_volumes`] |
//! | `Densities` | `sph_densities` | [`crate::compute_densities`] |
//! | `Factor` | `sph_factor` | [`crate::compute_dfsph_factor`] |
//! | `DivergenceInit` / `PressureInit` | `sph_solve_init` | [`crate::divergence_solve_init`] / [`crate::pressure_solve_init`] |
//! | `*PressureAccel` | `sph_pressure_accel` | [`crate::compute_pressure_accel`] |
//! | `DivergenceUpdate` / `PressureUpdate` | `sph_solve_update` | [`crate::divergence_solve_update`] / [`crate::pressure_solve_update`] |
//! | `DivergenceFinish` / `PressureFinish` | `sph_pressure_accel` + `sph_solve_finish` | [`crate::divergence_solve_finish`] / [`crate::pressure_solve_finish`] |
//! | `NonPressure` | `sph_non_pressure` | [`crate::clear_accelerations`] + [`crate::surface_tension_becker2007`] + [`crate::viscosity_standard`] + [`crate::xsph`] |
//! | `Cfl` | `sph_cfl` + `sph_reduce` (max) | [`crate::cfl_time_step`] |
//! | `IntegrateVelocities` / `IntegratePositions` | `sph_integrate` | [`crate::integrate_velocities`] / [`crate::integrate_positions`] |
//! | `ErrorSum` | `sph_reduce` (sum) | [`crate::reduce_sum`] (same bits) |
//!
//! Neighbour lists come from `lf-grid` (fluid gridded every step, the static boundary
//! once); their rows are in grid-cell order, so a CPU twin fed [`GpuSolver::neighborhoods`]
//! sums the same terms in the same order and differs only by rounding inside the terms.
//!
//! Device needs: [`STORAGE_BUFFERS_NEEDED`] storage buffers per stage (`Gpu::new` asks for
//! up to 16; a device handed over with `Gpu::from_device` must allow as many), lists of
//! 4 bytes per neighbour within the largest storage binding (≈ 50 neighbours per
//! particle: ≈ 600k particles in 128 MiB).
//!
//! Host synchronisation per step: one readback for the neighbour-list totals, one per
//! solver iteration whose error decides whether the solve goes on (the error sum, with
//! the step size; pressure iterations below `min_iterations` skip it when h is known).
//! The step size lives on the GPU (`state`: h, 1/h, h², 1/h²), so the CFL stage needs no
//! readback of its own.

mod reduce;
mod shaders;

pub use reduce::reduce_sum_gpu;
pub use shaders::REDUCE_CHUNK;

use std::fmt;

use bytemuck::Zeroable;
use glam::Vec3;
use lf_gpu::{Gpu, GpuBuf, ParamSlot, TexelRows, Variant, dispatch, wgpu};
use lf_grid::{Csr, Grid, GridError, NeighborSearch, SearchError, read_totals};

use crate::dfsph::SolveStats;
use crate::kernel::CubicKernel;
use crate::neighbors::Neighborhoods;
use crate::solver::{DfsphConfig, Fields, StepStats};
use reduce::Reduction;
use shaders::*;

/// A GPU step that could not run.
#[derive(Debug)]
pub enum GpuSolverError {
    Grid(GridError),
    Search(SearchError),
    /// Mapping the solver's state record for reading failed.
    Readback(String),
    /// The device allows fewer storage buffers per stage than the widest stage binds.
    StorageBuffers {
        needed: u32,
        limit: u32,
    },
    /// A buffer would exceed the device's largest storage binding.
    TooLarge {
        what: &'static str,
        bytes: u64,
        limit: u64,
    },
}

impl fmt::Display for GpuSolverError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GpuSolverError::Grid(e) => write!(f, "DFSPH grid build: {e}"),
            GpuSolverError::Search(e) => write!(f, "DFSPH neighbour search: {e}"),
            GpuSolverError::Readback(e) => write!(f, "reading the DFSPH solver state back: {e}"),
            GpuSolverError::StorageBuffers { needed, limit } => write!(
                f,
                "the DFSPH stages bind {needed} storage buffers, the device allows {limit} \
                 (max_storage_buffers_per_shader_stage)"
            ),
            GpuSolverError::TooLarge { what, bytes, limit } => write!(
                f,
                "{what} needs {bytes} bytes, more than the device's largest storage binding \
                 ({limit} bytes)"
            ),
        }
    }
}

impl std::error::Error for GpuSolverError {}

impl From<GridError> for GpuSolverError {
    fn from(e: GridError) -> Self {
        GpuSolverError::Grid(e)
    }
}

impl From<SearchError> for GpuSolverError {
    fn from(e: SearchError) -> Self {
        GpuSolverError::Search(e)
    }
}

/// One GPU stage on the solver's current buffers ([`GpuSolver::run_stage`], for the
/// stage-by-stage comparison with the CPU twins).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    Densities,
    Factor,
    DivergenceInit,
    /// `pressure_accel` from `p_rho2_v`.
    DivergencePressureAccel,
    DivergenceUpdate,
    /// Pressure acceleration of `p_rho2_v`, `v += h a`, `α ← α h`, `p̃v ← p̃v h`.
    DivergenceFinish,
    NonPressure,
    /// The CFL step size into the device's state record.
    Cfl,
    IntegrateVelocities,
    PressureInit,
    /// `pressure_accel` from `p_rho2`.
    PressureAccel,
    PressureUpdate,
    /// Pressure acceleration of `p_rho2`, `v += h a`, `p̃ ← p̃ h²`.
    PressureFinish,
    IntegratePositions,
    /// The fixed-order sum of `error` into the state record.
    ErrorSum,
}

/// Per-particle device fields (vec4 rows with w = 0 for vectors), named as [`Fields`].
struct Buffers {
    x: GpuBuf<[f32; 4]>,
    v: GpuBuf<[f32; 4]>,
    accel: GpuBuf<[f32; 4]>,
    pressure_accel: GpuBuf<[f32; 4]>,
    density: GpuBuf<f32>,
    factor: GpuBuf<f32>,
    density_adv: GpuBuf<f32>,
    p_rho2: GpuBuf<f32>,
    p_rho2_v: GpuBuf<f32>,
    error: GpuBuf<f32>,
    /// `|v + a h|²`, input of the CFL max.
    speed2: GpuBuf<f32>,
    /// h, 1/h, h², 1/h², error sum (see `sph_common.wgsl`).
    state: GpuBuf<f32>,
    xb: GpuBuf<[f32; 4]>,
    /// `x` (packed at each step's search) and `xb` as texels for the neighbour-sum
    /// stages ([`positions_as`]), where the device's textures hold them.
    texels: Option<[TexelRows; 2]>,
    /// Akinci boundary volumes `V_b`.
    vb: GpuBuf<f32>,
}

/// A pipeline with its parameter slot and thread count.
struct Kernel {
    pipe: wgpu::ComputePipeline,
    slot: ParamSlot<Params>,
    threads: u32,
}

impl Kernel {
    fn new(gpu: &Gpu, shader: Variant, params: Params, threads: usize) -> Self {
        Kernel {
            slot: ParamSlot::new(gpu, shader.shader.name, params),
            pipe: gpu.pipeline(&shader, "main"),
            threads: threads as u32,
        }
    }

    fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        resources: &[wgpu::BindingResource<'_>],
    ) {
        let bind = self.slot.bind(gpu, &self.pipe, resources);
        dispatch(pass, &self.pipe, bind, self.threads);
    }
}

struct Kernels {
    densities: Kernel,
    factor: Kernel,
    divergence_init: Kernel,
    pressure_init: Kernel,
    divergence_accel: Kernel,
    pressure_accel: Kernel,
    divergence_update: Kernel,
    pressure_update: Kernel,
    divergence_finish: Kernel,
    pressure_finish: Kernel,
    non_pressure: Kernel,
    cfl_speed: Kernel,
    integrate_velocities: Kernel,
    integrate_positions: Kernel,
    error_sum: Reduction,
    cfl_max: Reduction,
    /// Texel copies of `v` and of the pressure accelerations for the stages that sum them
    /// over neighbours (packed right before each), with the positions' texels.
    field_texels: Option<[TexelRows; 2]>,
}

/// Storage buffers of the widest stages (`sph_solve_init`, `sph_solve_update`).
pub const STORAGE_BUFFERS_NEEDED: u32 = 13;

const DIVERGENCE: u32 = 0;
const PRESSURE: u32 = 1;

impl Kernels {
    fn new(gpu: &Gpu, base: Params, n: usize, non_pressure_mode: u32, texels: bool) -> Self {
        let k = |stage: &SphStage, mode: u32| {
            Kernel::new(gpu, positions_as(stage, texels), base.with_mode(mode), n)
        };
        Kernels {
            densities: k(&DENSITIES, 0),
            factor: k(&FACTOR, 0),
            divergence_init: k(&SOLVE_INIT, DIVERGENCE),
            pressure_init: k(&SOLVE_INIT, PRESSURE),
            divergence_accel: k(&PRESSURE_ACCEL, 0),
            pressure_accel: k(&PRESSURE_ACCEL, 0),
            divergence_update: k(&SOLVE_UPDATE, DIVERGENCE),
            pressure_update: k(&SOLVE_UPDATE, PRESSURE),
            divergence_finish: k(&SOLVE_FINISH, DIVERGENCE),
            pressure_finish: k(&SOLVE_FINISH, PRESSURE),
            non_pressure: k(&NON_PRESSURE, non_pressure_mode),
            cfl_speed: k(&CFL, 0),
            integrate_velocities: k(&INTEGRATE, 0),
            integrate_positions: k(&INTEGRATE, 1),
            error_sum: Reduction::new(gpu, base, n, REDUCE_SUM, REDUCE_SUM, STATE_ERROR_SUM as u32),
            cfl_max: Reduction::new(gpu, base, n, REDUCE_MAX, REDUCE_CFL, 0),
            field_texels: texels.then(|| {
                [
                    TexelRows::new(gpu, "sph v texels", n),
                    TexelRows::new(gpu, "sph pressure_accel texels", n),
                ]
            }),
        }
    }

    /// Records `stage` into `pass`.
    fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        b: &Buffers,
        ff: &NeighborSearch,
        fb: &NeighborSearch,
        stage: Stage,
    ) {
        match stage {
            Stage::Densities => {
                self.densities
                    .record(gpu, pass, &geometry(b, ff, fb, &[b.density.binding()]))
            }
            Stage::Factor => {
                self.factor
                    .record(gpu, pass, &geometry(b, ff, fb, &[b.factor.binding()]))
            }
            Stage::DivergenceInit | Stage::PressureInit => {
                let (kernel, p) = if stage == Stage::DivergenceInit {
                    (&mut self.divergence_init, &b.p_rho2_v)
                } else {
                    (&mut self.pressure_init, &b.p_rho2)
                };
                let v = field(gpu, pass, &mut self.field_texels, 0, &b.v);
                kernel.record(
                    gpu,
                    pass,
                    &geometry(
                        b,
                        ff,
                        fb,
                        &[
                            v,
                            b.density.binding(),
                            b.state.binding(),
                            b.density_adv.binding(),
                            b.factor.binding(),
                            p.binding(),
                        ],
                    ),
                );
            }
            Stage::DivergencePressureAccel => self.divergence_accel.record(
                gpu,
                pass,
                &geometry(
                    b,
                    ff,
                    fb,
                    &[b.p_rho2_v.binding(), b.pressure_accel.binding()],
                ),
            ),
            Stage::PressureAccel => self.pressure_accel.record(
                gpu,
                pass,
                &geometry(b, ff, fb, &[b.p_rho2.binding(), b.pressure_accel.binding()]),
            ),
            Stage::DivergenceUpdate | Stage::PressureUpdate => {
                let (kernel, p) = if stage == Stage::DivergenceUpdate {
                    (&mut self.divergence_update, &b.p_rho2_v)
                } else {
                    (&mut self.pressure_update, &b.p_rho2)
                };
                let pa = field(gpu, pass, &mut self.field_texels, 1, &b.pressure_accel);
                kernel.record(
                    gpu,
                    pass,
                    &geometry(
                        b,
                        ff,
                        fb,
                        &[
                            pa,
                            b.density_adv.binding(),
                            b.factor.binding(),
                            b.state.binding(),
                            p.binding(),
                            b.error.binding(),
                        ],
                    ),
                );
            }
            Stage::DivergenceFinish | Stage::PressureFinish => {
                let divergence = stage == Stage::DivergenceFinish;
                let accel = if divergence {
                    Stage::DivergencePressureAccel
                } else {
                    Stage::PressureAccel
                };
                self.record(gpu, pass, b, ff, fb, accel);
                let (kernel, p) = if divergence {
                    (&mut self.divergence_finish, &b.p_rho2_v)
                } else {
                    (&mut self.pressure_finish, &b.p_rho2)
                };
                kernel.record(
                    gpu,
                    pass,
                    &[
                        b.pressure_accel.binding(),
                        b.state.binding(),
                        b.v.binding(),
                        p.binding(),
                        b.factor.binding(),
                    ],
                );
            }
            Stage::NonPressure => {
                let v = field(gpu, pass, &mut self.field_texels, 0, &b.v);
                self.non_pressure.record(
                    gpu,
                    pass,
                    &geometry(
                        b,
                        ff,
                        fb,
                        &[v, b.density.binding(), b.state.binding(), b.accel.binding()],
                    ),
                )
            }
            Stage::Cfl => {
                self.cfl_speed.record(
                    gpu,
                    pass,
                    &[
                        b.v.binding(),
                        b.accel.binding(),
                        b.state.binding(),
                        b.speed2.binding(),
                    ],
                );
                self.cfl_max.record(gpu, pass, &b.speed2, &b.state);
            }
            Stage::IntegrateVelocities => self.integrate_velocities.record(
                gpu,
                pass,
                &[b.accel.binding(), b.state.binding(), b.v.binding()],
            ),
            Stage::IntegratePositions => self.integrate_positions.record(
                gpu,
                pass,
                &[b.v.binding(), b.state.binding(), b.x.binding()],
            ),
            Stage::ErrorSum => self.error_sum.record(gpu, pass, &b.error, &b.state),
        }
    }
}

/// Bindings 1–7 of every neighbour-sum stage (`sph_neighbors.wgsl`), then its own.
fn geometry<'a>(
    b: &'a Buffers,
    ff: &'a NeighborSearch,
    fb: &'a NeighborSearch,
    own: &[wgpu::BindingResource<'a>],
) -> Vec<wgpu::BindingResource<'a>> {
    let (x, xb) = match &b.texels {
        Some([x, xb]) => (
            wgpu::BindingResource::TextureView(x.view()),
            wgpu::BindingResource::TextureView(xb.view()),
        ),
        None => (b.x.binding(), b.xb.binding()),
    };
    let mut r = vec![
        x,
        xb,
        b.vb.binding(),
        ff.row_splits().binding(),
        ff.index().binding(),
        fb.row_splits().binding(),
        fb.index().binding(),
    ];
    r.extend_from_slice(own);
    r
}

/// A neighbour-summed field's binding: its texel copy `which` of `texels`, packed from
/// `src` into `pass` now (the same rows every time, so one parameter slot serves every
/// pack of a submission), or `src` itself without texels.
fn field<'a>(
    gpu: &Gpu,
    pass: &mut wgpu::ComputePass<'_>,
    texels: &'a mut Option<[TexelRows; 2]>,
    which: usize,
    src: &'a GpuBuf<[f32; 4]>,
) -> wgpu::BindingResource<'a> {
    match texels {
        Some(t) => {
            let t = &mut t[which];
            t.record_pack(gpu, pass, 0, src, 0, src.len);
            wgpu::BindingResource::TextureView(t.view())
        }
        None => src.binding(),
    }
}

fn vec4s(v: &[Vec3]) -> Vec<[f32; 4]> {
    v.iter().map(|p| [p.x, p.y, p.z, 0.0]).collect()
}

fn vec3s(v: &[[f32; 4]]) -> Vec<Vec3> {
    v.iter().map(|p| Vec3::new(p[0], p[1], p[2])).collect()
}

/// DFSPH with a static Akinci boundary on the GPU: the same step, configuration and
/// statistics as the CPU [`crate::Solver`].
pub struct GpuSolver<'g> {
    gpu: &'g Gpu,
    config: DfsphConfig,
    kernel: CubicKernel,
    n: usize,
    boundary: Vec<Vec3>,
    b: Buffers,
    kernels: Kernels,
    /// The stages' base parameters and non-pressure mode (to rebuild `kernels`).
    base: Params,
    non_pressure: u32,
    boundary_grid: Grid,
    /// boundary → boundary lists (the volumes' sums), kept for inspection.
    bb: NeighborSearch,
    fluid_grid: Grid,
    ff: NeighborSearch,
    fb: NeighborSearch,
    /// The lists match the current positions (filled and submitted).
    lists_ready: bool,
    staging: wgpu::Buffer,
    time: f32,
    time_step: f32,
    steps: u64,
}

impl<'g> GpuSolver<'g> {
    /// A solver over fluid particles `positions`/`velocities` and static boundary
    /// particles `boundary`; grids the boundary and computes its Akinci volumes on the GPU.
    pub fn new(
        gpu: &'g Gpu,
        config: DfsphConfig,
        boundary: &[Vec3],
        positions: &[Vec3],
        velocities: &[Vec3],
    ) -> Result<Self, GpuSolverError> {
        let n = positions.len();
        assert_eq!(
            velocities.len(),
            n,
            "positions and velocities differ in length"
        );
        let nb = boundary.len();
        let limit = gpu.device.limits().max_storage_buffers_per_shader_stage;
        if limit < STORAGE_BUFFERS_NEEDED {
            return Err(GpuSolverError::StorageBuffers {
                needed: STORAGE_BUFFERS_NEEDED,
                limit,
            });
        }
        let bytes_limit = gpu.max_binding_bytes();
        for (what, bytes) in [
            ("the fluid positions (vec4 per particle)", 16 * n as u64),
            ("the boundary positions (vec4 per particle)", 16 * nb as u64),
        ] {
            if bytes > bytes_limit {
                return Err(GpuSolverError::TooLarge {
                    what,
                    bytes,
                    limit: bytes_limit,
                });
            }
        }
        let kernel = config.kernel();
        let cfl = config.cfl.unwrap_or_default();
        let base = Params {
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
            gravity: config.gravity.to_array(),
            particle_radius: config.particle_radius,
            cfl_factor: cfl.factor,
            cfl_min: cfl.min_time_step,
            cfl_max: cfl.max_time_step,
            viscosity: config.viscosity,
            viscosity_boundary: config.viscosity_boundary,
            surface_tension: config.surface_tension,
            surface_tension_boundary: config.surface_tension_boundary,
            ..Params::zeroed()
        };
        let zeros4 = |label| gpu.zeros::<[f32; 4]>(label, n);
        let zeros = |label| gpu.zeros::<f32>(label, n);
        let b = Buffers {
            x: gpu.upload("sph x", &vec4s(positions)),
            v: gpu.upload("sph v", &vec4s(velocities)),
            accel: zeros4("sph accel"),
            pressure_accel: zeros4("sph pressure_accel"),
            density: zeros("sph density"),
            factor: zeros("sph factor"),
            density_adv: zeros("sph density_adv"),
            p_rho2: zeros("sph p_rho2"),
            p_rho2_v: zeros("sph p_rho2_v"),
            error: zeros("sph error"),
            speed2: zeros("sph speed2"),
            state: gpu.upload("sph state", &state_for(config.time_step)),
            xb: gpu.upload("sph xb", &vec4s(boundary)),
            texels: (TexelRows::fits(gpu, n) && TexelRows::fits(gpu, nb)).then(|| {
                let xb = TexelRows::new(gpu, "sph xb texels", nb);
                xb.write(gpu, bytemuck::cast_slice(&vec4s(boundary)));
                [TexelRows::new(gpu, "sph x texels", n), xb]
            }),
            vb: gpu.zeros("sph vb", nb),
        };
        let mut non_pressure = 0;
        if config.xsph_fluid != 0.0 || config.xsph_boundary != 0.0 {
            non_pressure |= NON_PRESSURE_XSPH;
        }
        if config.viscosity != 0.0 || config.viscosity_boundary != 0.0 {
            non_pressure |= NON_PRESSURE_VISCOSITY;
        }
        if config.surface_tension != 0.0 || config.surface_tension_boundary != 0.0 {
            non_pressure |= NON_PRESSURE_SURFACE_TENSION;
        }
        let kernels = Kernels::new(gpu, base, n, non_pressure, b.texels.is_some());

        // The static boundary: gridded once, volumes from its own lists.
        let mut boundary_grid = Grid::new(gpu);
        let mut bb = NeighborSearch::new(gpu);
        boundary_grid.build(gpu, &b.xb, nb, kernel.radius)?;
        bb.search(gpu, &boundary_grid, &b.xb, nb, true)?;
        if nb > 0 {
            let mut volumes = Kernel::new(gpu, BOUNDARY_VOLUMES.shader.variant(), base, nb);
            let mut enc = gpu.encoder();
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                volumes.record(
                    gpu,
                    &mut pass,
                    &[
                        b.xb.binding(),
                        bb.row_splits().binding(),
                        bb.index().binding(),
                        b.vb.binding(),
                    ],
                );
            }
            gpu.submit(enc);
        }
        let staging = gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("sph state readback"),
            size: (STATE_LEN * 4) as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Ok(GpuSolver {
            gpu,
            time_step: config.time_step,
            config,
            kernel,
            n,
            boundary: boundary.to_vec(),
            b,
            kernels,
            base,
            non_pressure,
            boundary_grid,
            bb,
            fluid_grid: Grid::new(gpu),
            ff: NeighborSearch::new(gpu),
            fb: NeighborSearch::new(gpu),
            lists_ready: false,
            staging,
            time: 0.0,
            steps: 0,
        })
    }

    pub fn config(&self) -> &DfsphConfig {
        &self.config
    }

    pub fn kernel(&self) -> &CubicKernel {
        &self.kernel
    }

    /// Fluid particles.
    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Simulated time (f32, summed on the host as the CPU solver does).
    pub fn time(&self) -> f32 {
        self.time
    }

    /// The size the next step starts with (the last step's with CFL).
    pub fn time_step(&self) -> f32 {
        self.time_step
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    pub fn boundary_positions(&self) -> &[Vec3] {
        &self.boundary
    }

    /// Akinci volumes `V_b` as computed on the GPU (blocks).
    pub fn boundary_volumes(&self) -> Vec<f32> {
        self.gpu.read(&self.b.vb)
    }

    /// The boundary → boundary lists the volumes were summed over (blocks).
    pub fn boundary_neighborhood(&self) -> Csr {
        self.bb.read_csr(self.gpu)
    }

    /// The device the solver runs on.
    pub fn gpu(&self) -> &'g Gpu {
        self.gpu
    }

    pub fn positions(&self) -> Vec<Vec3> {
        vec3s(&self.gpu.read(&self.b.x))
    }

    pub fn velocities(&self) -> Vec<Vec3> {
        vec3s(&self.gpu.read(&self.b.v))
    }

    /// Densities computed at the start of the last step (positions before its move).
    pub fn densities(&self) -> Vec<f32> {
        self.gpu.read(&self.b.density)
    }

    /// Every per-particle field, read back (blocks).
    pub fn fields(&self) -> Fields {
        let g = self.gpu;
        let b = &self.b;
        Fields {
            positions: vec3s(&g.read(&b.x)),
            velocities: vec3s(&g.read(&b.v)),
            p_rho2: g.read(&b.p_rho2),
            p_rho2_v: g.read(&b.p_rho2_v),
            density: g.read(&b.density),
            factor: g.read(&b.factor),
            density_adv: g.read(&b.density_adv),
            accel: vec3s(&g.read(&b.accel)),
            pressure_accel: vec3s(&g.read(&b.pressure_accel)),
            error: g.read(&b.error),
        }
    }

    /// Overwrites every per-particle field (all of length [`Self::len`]); the neighbour
    /// lists must be rebuilt ([`Self::update_neighborhoods`]) before a stage reads them.
    pub fn set_fields(&mut self, f: &Fields) {
        let g = self.gpu;
        let b = &self.b;
        let n = self.n;
        for len in [
            f.positions.len(),
            f.velocities.len(),
            f.p_rho2.len(),
            f.p_rho2_v.len(),
            f.density.len(),
            f.factor.len(),
            f.density_adv.len(),
            f.accel.len(),
            f.pressure_accel.len(),
            f.error.len(),
        ] {
            assert_eq!(len, n, "a field's length differs from the particle count");
        }
        g.write(&b.x, &vec4s(&f.positions));
        g.write(&b.v, &vec4s(&f.velocities));
        g.write(&b.p_rho2, &f.p_rho2);
        g.write(&b.p_rho2_v, &f.p_rho2_v);
        g.write(&b.density, &f.density);
        g.write(&b.factor, &f.factor);
        g.write(&b.density_adv, &f.density_adv);
        g.write(&b.accel, &vec4s(&f.accel));
        g.write(&b.pressure_accel, &vec4s(&f.pressure_accel));
        g.write(&b.error, &f.error);
        self.lists_ready = false;
    }

    /// Reads the positions, velocities and pressure accelerations in the neighbour sums
    /// from storage buffers instead of texels (the default where the device's textures
    /// hold them); tests compare both. Call before the first step or
    /// [`Self::update_neighborhoods`].
    pub fn use_buffers_only(&mut self) {
        self.b.texels = None;
        self.kernels = Kernels::new(self.gpu, self.base, self.n, self.non_pressure, false);
        self.lists_ready = false;
    }

    /// Sets the step size the next step (or stage) uses, on the host and the device.
    pub fn set_time_step(&mut self, h: f32) {
        self.time_step = h;
        self.gpu.write(&self.b.state, &state_for(h));
    }

    /// The step size in the device's state record (the CFL stage's output; blocks).
    pub fn device_time_step(&self) -> f32 {
        self.gpu.read_range(&self.b.state, STATE_H, 1)[0]
    }

    /// The error sum in the device's state record ([`Stage::ErrorSum`]'s output; blocks).
    pub fn device_error_sum(&self) -> f32 {
        self.gpu.read_range(&self.b.state, STATE_ERROR_SUM, 1)[0]
    }

    /// The neighbour lists of the last step or [`Self::update_neighborhoods`] (blocks).
    pub fn neighborhoods(&self) -> Neighborhoods {
        Neighborhoods {
            fluid: self.ff.read_csr(self.gpu),
            boundary: self.fb.read_csr(self.gpu),
        }
    }

    /// Grids the fluid at its current positions and builds both lists (submitted).
    pub fn update_neighborhoods(&mut self) -> Result<(), GpuSolverError> {
        let enc = self.search()?;
        self.gpu.submit(enc);
        Ok(())
    }

    /// Runs one stage on the current buffers and waits for it.
    pub fn run_stage(&mut self, stage: Stage) -> Result<(), GpuSolverError> {
        assert!(
            self.lists_ready,
            "run_stage before update_neighborhoods (or after set_fields)"
        );
        let mut enc = self.gpu.encoder();
        self.record(&mut enc, &[stage]);
        self.gpu.submit(enc);
        self.gpu.wait();
        Ok(())
    }

    /// Count pass and the totals' readback, then the fill recorded into the returned
    /// encoder (submit it before or with the stages that read the lists).
    fn search(&mut self) -> Result<wgpu::CommandEncoder, GpuSolverError> {
        let gpu = self.gpu;
        let radius = self.kernel.radius;
        let x = &self.b.x;
        let mut enc = gpu.encoder();
        self.fluid_grid
            .record_build(gpu, &mut enc, x, self.n, radius)?;
        self.ff
            .record_count(gpu, &mut enc, &self.fluid_grid, x, self.n, true)?;
        self.fb
            .record_count(gpu, &mut enc, &self.boundary_grid, x, self.n, false)?;
        gpu.submit(enc);
        read_totals(gpu, &mut [&mut self.ff, &mut self.fb])?;
        let limit = gpu.max_binding_bytes();
        for (what, total) in [
            ("the fluid neighbour lists", self.ff.total()),
            ("the boundary neighbour lists", self.fb.total()),
        ] {
            let bytes = 4 * total as u64;
            if bytes > limit {
                return Err(GpuSolverError::TooLarge { what, bytes, limit });
            }
        }
        let mut enc = gpu.encoder();
        self.ff.record_fill(gpu, &mut enc, &self.fluid_grid, x)?;
        self.fb.record_fill(gpu, &mut enc, &self.boundary_grid, x)?;
        if let Some([xt, _]) = &mut self.b.texels {
            let mut pass = enc.begin_compute_pass(&Default::default());
            xt.record_pack(gpu, &mut pass, 0, &self.b.x, 0, self.n);
        }
        self.lists_ready = true;
        Ok(enc)
    }

    /// Records `stages` into one compute pass of `enc` (dispatches in a pass run in order).
    fn record(&mut self, enc: &mut wgpu::CommandEncoder, stages: &[Stage]) {
        let GpuSolver {
            gpu,
            b,
            kernels,
            ff,
            fb,
            ..
        } = self;
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("dfsph"),
            timestamp_writes: None,
        });
        for &stage in stages {
            kernels.record(gpu, &mut pass, b, ff, fb, stage);
        }
    }

    /// Submits `enc` with a copy of the state record and reads it back: the solver's one
    /// synchronisation per iteration.
    fn submit_and_read_state(
        &self,
        mut enc: wgpu::CommandEncoder,
    ) -> Result<[f32; STATE_LEN], GpuSolverError> {
        enc.copy_buffer_to_buffer(
            &self.b.state.buffer,
            0,
            &self.staging,
            0,
            (STATE_LEN * 4) as u64,
        );
        self.gpu.submit(enc);
        self.gpu
            .map_read(&[&self.staging])
            .map_err(GpuSolverError::Readback)?;
        let mut out = [0.0f32; STATE_LEN];
        {
            let view = self
                .staging
                .slice(..)
                .get_mapped_range()
                .map_err(|e| GpuSolverError::Readback(e.to_string()))?;
            out.copy_from_slice(bytemuck::cast_slice(&view[..]));
        }
        self.staging.unmap();
        Ok(out)
    }

    /// One DFSPH step (`TimeStepDFSPH::step`), as [`crate::Solver::step`].
    pub fn step(&mut self) -> Result<StepStats, GpuSolverError> {
        let cfg = self.config.clone();
        let n = self.n;
        let h_start = self.time_step;
        let mut enc = if n > 0 {
            self.search()?
        } else {
            self.gpu.encoder()
        };
        let mut h = h_start;
        let mut h_known = cfg.cfl.is_none();
        // Records one iteration's stages and reads the average error (and h) back.
        // Without particles the error is 0 (`average_error` of nothing) and nothing runs.
        let iterate = |s: &mut Self, enc: &mut wgpu::CommandEncoder, stages: &[Stage]| {
            if n == 0 {
                return Ok((0.0, h_start));
            }
            s.record(enc, stages);
            let state = s.submit_and_read_state(std::mem::replace(enc, s.gpu.encoder()))?;
            let avg_error = state[STATE_ERROR_SUM] / n as f32;
            Ok::<_, GpuSolverError>((avg_error, state[STATE_H]))
        };

        if n > 0 {
            let mut first = vec![Stage::Densities, Stage::Factor];
            if cfg.enable_divergence_solver {
                first.push(Stage::DivergenceInit);
            }
            self.record(&mut enc, &first);
        }
        let divergence = if cfg.enable_divergence_solver {
            let mut stats = SolveStats {
                eta: cfg.eta_v(h_start),
                ..Default::default()
            };
            let mut chk = false;
            while (!chk || stats.iterations < 1) && stats.iterations < cfg.max_iterations_v {
                let (avg_error, _) = iterate(
                    self,
                    &mut enc,
                    &[
                        Stage::DivergencePressureAccel,
                        Stage::DivergenceUpdate,
                        Stage::ErrorSum,
                    ],
                )?;
                stats.avg_error = avg_error;
                chk = stats.avg_error <= stats.eta;
                stats.iterations += 1;
            }
            if n > 0 {
                self.record(&mut enc, &[Stage::DivergenceFinish]);
            }
            Some(stats)
        } else {
            None
        };

        if n > 0 {
            let mut middle = vec![Stage::NonPressure];
            if cfg.cfl.is_some() {
                middle.push(Stage::Cfl);
            }
            middle.extend([Stage::IntegrateVelocities, Stage::PressureInit]);
            self.record(&mut enc, &middle);
        }
        let mut pressure = SolveStats {
            eta: cfg.eta(),
            ..Default::default()
        };
        let mut chk = false;
        while (!chk || pressure.iterations < cfg.min_iterations)
            && pressure.iterations < cfg.max_iterations
        {
            let stages = [Stage::PressureAccel, Stage::PressureUpdate, Stage::ErrorSum];
            // An iteration the loop continues after whatever its error (below
            // min_iterations) needs no readback when h is known: record it and go on.
            let next = pressure.iterations + 1;
            if n > 0 && h_known && next < cfg.min_iterations && next < cfg.max_iterations {
                self.record(&mut enc, &stages[..2]);
                pressure.iterations = next;
                continue;
            }
            let (avg_error, h_device) = iterate(self, &mut enc, &stages)?;
            pressure.avg_error = avg_error;
            chk = pressure.avg_error <= pressure.eta;
            pressure.iterations += 1;
            if n > 0 && !h_known {
                h = h_device;
                h_known = true;
            }
        }
        if n > 0 {
            self.record(
                &mut enc,
                &[Stage::PressureFinish, Stage::IntegratePositions],
            );
            if !h_known {
                h = self.submit_and_read_state(enc)?[STATE_H];
            } else {
                self.gpu.submit(enc);
            }
        }
        if n == 0
            && let Some(cfl) = &cfg.cfl
        {
            h = crate::dfsph::cfl_time_step(cfl, cfg.particle_radius, h, &[], &[]);
        }
        // The positions moved: the next stage needs new lists.
        self.lists_ready = false;
        self.time += h;
        self.time_step = h;
        self.steps += 1;
        Ok(StepStats {
            time_step: h,
            divergence,
            pressure,
        })
    }
}
