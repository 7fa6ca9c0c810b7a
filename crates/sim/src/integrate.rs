//! The explicit position arithmetic around the network, on the GPU and its CPU twins.

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, dispatch, shader, wgpu};

pub(crate) const INTEGRATE: lf_gpu::Shader = shader!("integrate");
pub(crate) const CORRECT: lf_gpu::Shader = shader!("correct");

/// CPU twin of `integrate.wgsl`: returns `(x*, v*)`.
pub fn integrate_cpu(
    x: &[[f32; 3]],
    v: &[[f32; 3]],
    dt: f32,
    g: [f32; 3],
) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    x.iter()
        .zip(v)
        .map(|(x, v)| {
            let vs = [v[0] + dt * g[0], v[1] + dt * g[1], v[2] + dt * g[2]];
            let xs = [0, 1, 2].map(|a| x[a] + (dt * (vs[a] + v[a])) / 2.0);
            (xs, vs)
        })
        .unzip()
}

/// CPU twin of `correct.wgsl`: `x_new = x* + h/128`, `v_new = (x_new − x)/dt`.
pub fn correct_cpu(
    x: &[[f32; 3]],
    x_star: &[[f32; 3]],
    h: &[f32],
    dt: f32,
) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    x.iter()
        .zip(x_star)
        .enumerate()
        .map(|(i, (x, xs))| {
            let xn = [0, 1, 2].map(|a| xs[a] + h[3 * i + a] * (1.0 / 128.0));
            let vn = [0, 1, 2].map(|a| (xn[a] - x[a]) / dt);
            (xn, vn)
        })
        .unzip()
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct IntegrateParams {
    gravity: [f32; 3],
    dt: f32,
    n: u32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CorrectParams {
    dt: f32,
    n: u32,
    _pad: [u32; 2],
}

/// The two integrator dispatches for a fixed set of particle buffers.
pub struct Integrator {
    integrate: (wgpu::ComputePipeline, wgpu::BindGroup),
    correct: (wgpu::ComputePipeline, wgpu::BindGroup),
    n: u32,
}

/// Particle state buffers the integrator reads and writes (positions/velocities as vec4).
pub struct IntegratorBuffers<'a> {
    /// The state, overwritten by `correct`.
    pub x: &'a GpuBuf<[f32; 4]>,
    pub v: &'a GpuBuf<[f32; 4]>,
    /// Written by `integrate`: x* and the first features `[1, v*]` (`[n, 4]`).
    pub x_star: &'a GpuBuf<[f32; 4]>,
    pub feat0: &'a GpuBuf<f32>,
    /// The last layer's output, `[n, 3]`.
    pub h: &'a GpuBuf<f32>,
}

impl Integrator {
    pub fn new(gpu: &Gpu, b: &IntegratorBuffers<'_>, n: usize, dt: f32, gravity: [f32; 3]) -> Self {
        let n = n as u32;
        let integrate_params = gpu.uniform(
            "integrate params",
            &IntegrateParams {
                gravity,
                dt,
                n,
                _pad: [0; 3],
            },
        );
        let correct_params = gpu.uniform(
            "correct params",
            &CorrectParams {
                dt,
                n,
                _pad: [0; 2],
            },
        );
        let ip = gpu.pipeline(&INTEGRATE, "main");
        let ib = gpu.bind(
            &ip,
            &[
                b.x.binding(),
                b.v.binding(),
                b.x_star.binding(),
                b.feat0.binding(),
                integrate_params.as_entire_binding(),
            ],
        );
        let cp = gpu.pipeline(&CORRECT, "main");
        let cb = gpu.bind(
            &cp,
            &[
                b.x.binding(),
                b.v.binding(),
                b.x_star.binding(),
                b.h.binding(),
                correct_params.as_entire_binding(),
            ],
        );
        // Bind groups keep their uniform buffers alive.
        Self {
            integrate: (ip, ib),
            correct: (cp, cb),
            n,
        }
    }

    pub fn record_integrate(&self, pass: &mut wgpu::ComputePass<'_>) {
        dispatch(pass, &self.integrate.0, &self.integrate.1, self.n);
    }

    pub fn record_correct(&self, pass: &mut wgpu::ComputePass<'_>) {
        dispatch(pass, &self.correct.0, &self.correct.1, self.n);
    }
}
