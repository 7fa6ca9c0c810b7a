//! Adam as `torch.optim.Adam(params, lr, eps=1e-6)` computes it, over one flat f32
//! parameter buffer (all tensors back to back). GPU kernel `adam.wgsl`, CPU twin
//! [`adam_step_cpu`], and the state (m, v, t) for checkpoints.

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, dispatch, shader, wgpu};

const ADAM: lf_gpu::Shader = shader!("adam");

/// Adam's hyper-parameters; the default is the paper's (torch defaults but eps 1e-6).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-6,
        }
    }
}

/// Optimiser state: the moments and the number of steps taken.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamState {
    pub step: u64,
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

impl AdamState {
    pub fn new(n: usize) -> Self {
        Self {
            step: 0,
            m: vec![0.0; n],
            v: vec![0.0; n],
        }
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct AdamParams {
    n: u32,
    one_minus_beta1: f32,
    beta2: f32,
    one_minus_beta2: f32,
    bc2_sqrt: f32,
    eps: f32,
    neg_step_size: f32,
    _pad: u32,
}

impl AdamParams {
    /// Step `t` (1-based) scalars, in f64 like torch's Python floats, rounded once to f32
    /// as torch does when it hands a Python scalar to an f32 kernel.
    fn new(cfg: &AdamConfig, n: usize, t: u64, lr: f64) -> Self {
        let bc1 = 1.0 - cfg.beta1.powf(t as f64);
        let bc2 = 1.0 - cfg.beta2.powf(t as f64);
        Self {
            n: n as u32,
            one_minus_beta1: (1.0 - cfg.beta1) as f32,
            beta2: cfg.beta2 as f32,
            one_minus_beta2: (1.0 - cfg.beta2) as f32,
            bc2_sqrt: bc2.sqrt() as f32,
            eps: cfg.eps as f32,
            neg_step_size: (-(lr / bc1)) as f32,
            _pad: 0,
        }
    }
}

/// CPU twin of `adam.wgsl`: one step at learning rate `lr`, advancing `state.step`.
pub fn adam_step_cpu(
    cfg: &AdamConfig,
    state: &mut AdamState,
    params: &mut [f32],
    grads: &[f32],
    lr: f64,
) {
    assert_eq!(params.len(), grads.len());
    assert_eq!(params.len(), state.m.len());
    assert_eq!(params.len(), state.v.len());
    state.step += 1;
    let k = AdamParams::new(cfg, params.len(), state.step, lr);
    for i in 0..params.len() {
        let g = grads[i];
        let m = state.m[i] + k.one_minus_beta1 * (g - state.m[i]);
        let v = state.v[i] * k.beta2 + k.one_minus_beta2 * g * g;
        state.m[i] = m;
        state.v[i] = v;
        let denom = v.sqrt() / k.bc2_sqrt + k.eps;
        params[i] += k.neg_step_size * (m / denom);
    }
}

/// Adam on the GPU for a parameter buffer of `n` elements; m and v live on the device.
pub struct Adam {
    pub config: AdamConfig,
    step: u64,
    m: GpuBuf<f32>,
    v: GpuBuf<f32>,
    slot: ParamSlot<AdamParams>,
    pipeline: wgpu::ComputePipeline,
}

impl Adam {
    /// A fresh optimiser (zero moments, step 0) for `n` parameters.
    pub fn new(gpu: &Gpu, config: AdamConfig, n: usize) -> Self {
        Self::from_state(gpu, config, &AdamState::new(n))
    }

    /// Restores an optimiser from a checkpointed [`AdamState`].
    pub fn from_state(gpu: &Gpu, config: AdamConfig, state: &AdamState) -> Self {
        assert_eq!(state.m.len(), state.v.len());
        let n = state.m.len();
        assert!(n <= u32::MAX as usize, "Adam over {n} parameters");
        Self {
            config,
            step: state.step,
            m: gpu.upload("adam m", &state.m),
            v: gpu.upload("adam v", &state.v),
            slot: ParamSlot::new(gpu, "adam params", AdamParams::zeroed()),
            pipeline: gpu.pipeline(&ADAM, "main"),
        }
    }

    pub fn len(&self) -> usize {
        self.m.len
    }

    pub fn is_empty(&self) -> bool {
        self.m.len == 0
    }

    /// Steps taken so far (torch's `state['step']`).
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// Reads the moments back for a checkpoint (blocking).
    pub fn state(&self, gpu: &Gpu) -> AdamState {
        AdamState {
            step: self.step,
            m: gpu.read(&self.m),
            v: gpu.read(&self.v),
        }
    }

    /// One step at learning rate `lr`: updates `params` in place from `grads` and submits.
    /// It submits on its own because the step's scalars travel in one uniform that a
    /// second step in the same submission would overwrite.
    pub fn step(&mut self, gpu: &Gpu, params: &GpuBuf<f32>, grads: &GpuBuf<f32>, lr: f64) {
        let n = self.len();
        assert_eq!(params.len, n, "parameter buffer length");
        assert_eq!(grads.len, n, "gradient buffer length");
        self.step += 1;
        self.slot
            .set(gpu, AdamParams::new(&self.config, n, self.step, lr));
        if n == 0 {
            return;
        }
        let bind = self
            .slot
            .bind(
                gpu,
                &self.pipeline,
                &[
                    params.binding(),
                    grads.binding(),
                    self.m.binding(),
                    self.v.binding(),
                ],
            )
            .clone();
        let mut enc = gpu.encoder();
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
            dispatch(&mut pass, &self.pipeline, &bind, n as u32);
        }
        gpu.submit(enc);
    }
}
