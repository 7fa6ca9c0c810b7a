//! Dense layer, torch `Linear`: `y = x·Wᵀ + b` with `W [out, in]` as stored in the
//! state_dict. It runs on the shared GEMM with `B = Wᵀ [in, out]`.

use lf_gpu::{Gpu, wgpu};

use crate::MatView;
use crate::gemm::{Gemm, GemmEpilogue};

pub use crate::cpu::dense_cpu;

pub struct Dense {
    pub in_features: usize,
    pub out_features: usize,
    gemm: Gemm,
}

/// `Wᵀ`: `[out, in]` → `[in, out]`.
pub(crate) fn transpose(weight: &[f32], out_f: usize, in_f: usize) -> Vec<f32> {
    assert_eq!(weight.len(), out_f * in_f, "weight must be [out, in]");
    let mut wt = vec![0.0f32; in_f * out_f];
    for o in 0..out_f {
        for i in 0..in_f {
            wt[i * out_f + o] = weight[o * in_f + i];
        }
    }
    wt
}

impl Dense {
    /// `weight [out_features, in_features]` (torch layout), `bias [out_features]`.
    pub fn new(
        gpu: &Gpu,
        weight: &[f32],
        bias: &[f32],
        in_features: usize,
        out_features: usize,
    ) -> Self {
        let wt = transpose(weight, out_features, in_features);
        Self {
            in_features,
            out_features,
            gemm: Gemm::new(gpu, &wt, bias, in_features, out_features),
        }
    }

    /// Replaces the weight `[out, in]` and bias in place (an optimiser step).
    pub fn set_weights(&mut self, gpu: &Gpu, weight: &[f32], bias: &[f32]) {
        let wt = transpose(weight, self.out_features, self.in_features);
        self.gemm.set_weights(gpu, &wt, bias);
    }

    /// Records `y[0..rows] (=|+=) relu?(x)·Wᵀ + b (+ residual)` into `pass`.
    pub fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        x: MatView<'_>,
        rows: usize,
        y: MatView<'_>,
        epi: &GemmEpilogue<'_>,
    ) {
        self.gemm.record(gpu, pass, x, rows, y, epi);
    }
}
