//! The solver's device fields, their sizes checked against the device, and the bindings
//! the neighbour-sum stages read them through.

use glam::Vec3;
use lf_gpu::{Gpu, GpuBuf, TexelRows, wgpu};
use lf_grid::NeighborSearch;

use super::GpuSolverError;
use super::kernels::STORAGE_BUFFERS_NEEDED;
use super::shaders::state_for;
use crate::solver::DfsphConfig;

/// Per-particle device fields (vec4 rows with w = 0 for vectors), named as [`Fields`].
pub(super) struct Buffers {
    pub(super) x: GpuBuf<[f32; 4]>,
    pub(super) v: GpuBuf<[f32; 4]>,
    pub(super) accel: GpuBuf<[f32; 4]>,
    pub(super) pressure_accel: GpuBuf<[f32; 4]>,
    pub(super) density: GpuBuf<f32>,
    pub(super) factor: GpuBuf<f32>,
    pub(super) density_adv: GpuBuf<f32>,
    pub(super) p_rho2: GpuBuf<f32>,
    pub(super) p_rho2_v: GpuBuf<f32>,
    pub(super) error: GpuBuf<f32>,
    /// `|v + a h|²`, input of the CFL max.
    pub(super) speed2: GpuBuf<f32>,
    /// h, 1/h, h², 1/h², error sum (see `sph_common.wgsl`).
    pub(super) state: GpuBuf<f32>,
    pub(super) xb: GpuBuf<[f32; 4]>,
    /// `x` (packed at each step's search) and `xb` as texels for the neighbour-sum
    /// stages ([`positions_as`]), where the device's textures hold them.
    pub(super) texels: Option<[TexelRows; 2]>,
    /// Akinci boundary volumes `V_b`.
    pub(super) vb: GpuBuf<f32>,
}

impl Buffers {
    pub(super) fn new(
        gpu: &Gpu,
        config: &DfsphConfig,
        boundary: &[Vec3],
        positions: &[Vec3],
        velocities: &[Vec3],
    ) -> Self {
        let (n, nb) = (positions.len(), boundary.len());
        let zeros4 = |label| gpu.zeros::<[f32; 4]>(label, n);
        let zeros = |label| gpu.zeros::<f32>(label, n);
        Buffers {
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
        }
    }
}

/// The device binds as many storage buffers as the widest stage and holds `n` fluid and
/// `nb` boundary positions in one binding each.
pub(super) fn check_device(gpu: &Gpu, n: usize, nb: usize) -> Result<(), GpuSolverError> {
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
    Ok(())
}

/// Bindings 1–7 of every neighbour-sum stage (`sph_neighbors.wgsl`), then its own.
pub(super) fn geometry<'a>(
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
pub(super) fn field<'a>(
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

pub(super) fn vec4s(v: &[Vec3]) -> Vec<[f32; 4]> {
    v.iter().map(|p| [p.x, p.y, p.z, 0.0]).collect()
}

pub(super) fn vec3s(v: &[[f32; 4]]) -> Vec<Vec3> {
    v.iter().map(|p| Vec3::new(p[0], p[1], p[2])).collect()
}
