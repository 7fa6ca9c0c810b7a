//! One pipeline per stage with its parameter slot, and the recording of a [`Stage`] on
//! the solver's buffers.

use lf_gpu::{Gpu, ParamSlot, TexelRows, Variant, dispatch, wgpu};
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

    /// Records `stage` into `pass`.
    pub(super) fn record(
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
