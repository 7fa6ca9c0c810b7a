//! One pipeline per stage with its parameter slot, and the recording of a [`Stage`] on
//! the solver's buffers.

use lf_gpu::{Gpu, GpuBuf, ParamSlot, TexelRows, Variant, dispatch, wgpu};
use lf_grid::NeighborSearch;

use super::Stage;
use super::buffers::{Buffers, field, geometry};
use super::reduce::Reduction;
use super::shaders::*;

/// A pipeline with its parameter slot and thread count.
pub(super) struct Kernel {
    pipe: wgpu::ComputePipeline,
    slot: ParamSlot<Params>,
    threads: u32,
}

impl Kernel {
    pub(super) fn new(gpu: &Gpu, shader: Variant, params: Params, threads: usize) -> Self {
        Kernel {
            slot: ParamSlot::new(gpu, shader.shader.name, params),
            pipe: gpu.pipeline(&shader, "main"),
            threads: threads as u32,
        }
    }

    pub(super) fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        resources: &[wgpu::BindingResource<'_>],
    ) {
        let bind = self.slot.bind(gpu, &self.pipe, resources);
        dispatch(pass, &self.pipe, bind, self.threads);
    }
}

pub(super) struct Kernels {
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
    pub(super) fn new(
        gpu: &Gpu,
        base: Params,
        n: usize,
        non_pressure_mode: u32,
        texels: bool,
    ) -> Self {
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

    /// Records `stage` into `pass`, through the method of its group.
    pub(super) fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        b: &Buffers,
        ff: &NeighborSearch,
        fb: &NeighborSearch,
        stage: Stage,
    ) {
        use Solve::{Divergence, Pressure};
        match stage {
            Stage::Densities | Stage::Factor => self.record_density(gpu, pass, b, ff, fb, stage),
            Stage::DivergenceInit => self.record_solve_init(gpu, pass, b, ff, fb, Divergence),
            Stage::PressureInit => self.record_solve_init(gpu, pass, b, ff, fb, Pressure),
            Stage::DivergencePressureAccel => {
                self.record_pressure_accel(gpu, pass, b, ff, fb, Divergence)
            }
            Stage::PressureAccel => self.record_pressure_accel(gpu, pass, b, ff, fb, Pressure),
            Stage::DivergenceUpdate => self.record_solve_update(gpu, pass, b, ff, fb, Divergence),
            Stage::PressureUpdate => self.record_solve_update(gpu, pass, b, ff, fb, Pressure),
            Stage::DivergenceFinish => self.record_solve_finish(gpu, pass, b, ff, fb, Divergence),
            Stage::PressureFinish => self.record_solve_finish(gpu, pass, b, ff, fb, Pressure),
            Stage::NonPressure => self.record_non_pressure(gpu, pass, b, ff, fb),
            Stage::Cfl | Stage::IntegrateVelocities | Stage::IntegratePositions => {
                self.record_time_integration(gpu, pass, b, stage)
            }
            Stage::ErrorSum => self.error_sum.record(gpu, pass, &b.error, &b.state),
        }
    }

    /// `Densities`, `Factor`: neighbour sums of the positions alone, which both solves read.
    fn record_density(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        b: &Buffers,
        ff: &NeighborSearch,
        fb: &NeighborSearch,
        stage: Stage,
    ) {
        let (kernel, out) = match stage {
            Stage::Densities => (&mut self.densities, &b.density),
            _ => (&mut self.factor, &b.factor),
        };
        kernel.record(gpu, pass, &geometry(b, ff, fb, &[out.binding()]));
    }

    /// `*Init`: each solve's source term and warm start, from a neighbour sum of `v` (as texels).
    fn record_solve_init(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        b: &Buffers,
        ff: &NeighborSearch,
        fb: &NeighborSearch,
        solve: Solve,
    ) {
        let kernel = match solve {
            Solve::Divergence => &mut self.divergence_init,
            Solve::Pressure => &mut self.pressure_init,
        };
        let v = field(gpu, pass, &mut self.field_texels, 0, &b.v);
        let own = [
            v,
            b.density.binding(),
            b.state.binding(),
            b.density_adv.binding(),
            b.factor.binding(),
            solve.p(b).binding(),
        ];
        kernel.record(gpu, pass, &geometry(b, ff, fb, &own));
    }

    /// `*PressureAccel`: the acceleration of the solve's field, which update and finish read.
    fn record_pressure_accel(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        b: &Buffers,
        ff: &NeighborSearch,
        fb: &NeighborSearch,
        solve: Solve,
    ) {
        let kernel = match solve {
            Solve::Divergence => &mut self.divergence_accel,
            Solve::Pressure => &mut self.pressure_accel,
        };
        let own = [solve.p(b).binding(), b.pressure_accel.binding()];
        kernel.record(gpu, pass, &geometry(b, ff, fb, &own));
    }

    /// `*Update`: one Jacobi iteration and its error, from the accelerations (as texels).
    fn record_solve_update(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        b: &Buffers,
        ff: &NeighborSearch,
        fb: &NeighborSearch,
        solve: Solve,
    ) {
        let kernel = match solve {
            Solve::Divergence => &mut self.divergence_update,
            Solve::Pressure => &mut self.pressure_update,
        };
        let pa = field(gpu, pass, &mut self.field_texels, 1, &b.pressure_accel);
        let own = [
            pa,
            b.density_adv.binding(),
            b.factor.binding(),
            b.state.binding(),
            solve.p(b).binding(),
            b.error.binding(),
        ];
        kernel.record(gpu, pass, &geometry(b, ff, fb, &own));
    }

    /// `*Finish`: `v += h·a` from the solved field, rescaled (with α) to warm-start the next.
    fn record_solve_finish(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        b: &Buffers,
        ff: &NeighborSearch,
        fb: &NeighborSearch,
        solve: Solve,
    ) {
        self.record_pressure_accel(gpu, pass, b, ff, fb, solve);
        let kernel = match solve {
            Solve::Divergence => &mut self.divergence_finish,
            Solve::Pressure => &mut self.pressure_finish,
        };
        let own = [
            b.pressure_accel.binding(),
            b.state.binding(),
            b.v.binding(),
            solve.p(b).binding(),
            b.factor.binding(),
        ];
        kernel.record(gpu, pass, &own);
    }

    /// `NonPressure`: gravity and the optional forces, one neighbour sum of `v` (as texels).
    fn record_non_pressure(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        b: &Buffers,
        ff: &NeighborSearch,
        fb: &NeighborSearch,
    ) {
        let v = field(gpu, pass, &mut self.field_texels, 0, &b.v);
        let own = [v, b.density.binding(), b.state.binding(), b.accel.binding()];
        self.non_pressure
            .record(gpu, pass, &geometry(b, ff, fb, &own));
    }

    /// `Cfl`, `Integrate*`: element-wise, no lists; the CFL's h stays on the device, unread.
    fn record_time_integration(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        b: &Buffers,
        stage: Stage,
    ) {
        match stage {
            Stage::Cfl => {
                let own = [
                    b.v.binding(),
                    b.accel.binding(),
                    b.state.binding(),
                    b.speed2.binding(),
                ];
                self.cfl_speed.record(gpu, pass, &own);
                self.cfl_max.record(gpu, pass, &b.speed2, &b.state);
            }
            Stage::IntegrateVelocities => self.integrate_velocities.record(
                gpu,
                pass,
                &[b.accel.binding(), b.state.binding(), b.v.binding()],
            ),
            _ => self.integrate_positions.record(
                gpu,
                pass,
                &[b.v.binding(), b.state.binding(), b.x.binding()],
            ),
        }
    }
}

/// Which of the two Jacobi solves a stage belongs to: both run the same shaders, each on
/// its own pipelines (mode `DIVERGENCE` or `PRESSURE`) and its own pressure field.
#[derive(Clone, Copy)]
enum Solve {
    Divergence,
    Pressure,
}

impl Solve {
    /// The field the solve iterates: `p̃v` (divergence) or `p̃` (pressure).
    fn p(self, b: &Buffers) -> &GpuBuf<f32> {
        match self {
            Solve::Divergence => &b.p_rho2_v,
            Solve::Pressure => &b.p_rho2,
        }
    }
}
