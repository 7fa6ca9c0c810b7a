//! Fixed-order reductions on the GPU (`shaders/sph_reduce.wgsl`): levels of 256-entry
//! chunks until one value is left, no atomics. The sum has exactly the bits of
//! [`crate::reduce_sum`] (its CPU twin); the max feeds the CFL step.

use bytemuck::Zeroable;
use lf_gpu::{Gpu, GpuBuf, ParamSlot, dispatch, wgpu};

use super::shaders::{Params, REDUCE, REDUCE_CHUNK, REDUCE_SUM};

/// The levels of one reduction of `len` entries into `dst[dst_offset]` (for the CFL mode:
/// the state record).
pub(crate) struct Reduction {
    pipe: wgpu::ComputePipeline,
    /// One slot per level, with the level's input length.
    levels: Vec<(ParamSlot<Params>, usize)>,
    /// Outputs of every level but the last.
    partials: Vec<GpuBuf<f32>>,
}

impl Reduction {
    /// `mode` is the intermediate levels' (sum or max), `last_mode` the last level's.
    pub(crate) fn new(
        gpu: &Gpu,
        base: Params,
        len: usize,
        mode: u32,
        last_mode: u32,
        dst_offset: u32,
    ) -> Self {
        let mut levels = Vec::new();
        let mut partials = Vec::new();
        let mut l = len.max(1);
        loop {
            let outs = l.div_ceil(REDUCE_CHUNK);
            let last = outs == 1;
            let params = Params {
                mode: if last { last_mode } else { mode },
                len: l as u32,
                dst_offset: if last { dst_offset } else { 0 },
                ..base
            };
            levels.push((ParamSlot::new(gpu, "sph reduce", params), l));
            if last {
                break;
            }
            partials.push(gpu.zeros("sph reduce partials", outs));
            l = outs;
        }
        Reduction {
            pipe: gpu.pipeline(&REDUCE.shader, "main"),
            levels,
            partials,
        }
    }

    /// Records every level: `src` (≥ len entries) → … → `dst`.
    pub(crate) fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        src: &GpuBuf<f32>,
        dst: &GpuBuf<f32>,
    ) {
        let count = self.levels.len();
        for (k, (slot, len)) in self.levels.iter_mut().enumerate() {
            let from = if k == 0 { src } else { &self.partials[k - 1] };
            let to = if k + 1 == count {
                dst
            } else {
                &self.partials[k]
            };
            let bind = slot.bind(gpu, &self.pipe, &[from.binding(), to.binding()]);
            dispatch(pass, &self.pipe, bind, len.div_ceil(REDUCE_CHUNK) as u32);
        }
    }
}

/// The GPU sum of `values` (one submission and readback): for tests of the reduction
/// against [`crate::reduce_sum`], which it matches bit for bit.
pub fn reduce_sum_gpu(gpu: &Gpu, values: &[f32]) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    let base = Params::zeroed();
    let mut reduction = Reduction::new(gpu, base, values.len(), REDUCE_SUM, REDUCE_SUM, 0);
    let src = gpu.upload("sph reduce src", values);
    let dst = gpu.zeros::<f32>("sph reduce dst", 1);
    let mut enc = gpu.encoder();
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        reduction.record(gpu, &mut pass, &src, &dst);
    }
    gpu.submit(enc);
    gpu.read(&dst)[0]
}
