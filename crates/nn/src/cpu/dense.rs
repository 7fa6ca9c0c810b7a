//! CPU twins of the dense layer and of `dense_backward_relu.wgsl` /
//! `dense_backward_params.wgsl`, through the GEMM's twin.

use super::gemm::{CpuView, gemm_cpu};
use crate::dense::transpose;
use crate::dense_backward::DenseGrads;

/// CPU twin: `[rows, out]` = `relu?(x [rows, in])·Wᵀ + b`.
pub fn dense_cpu(
    x: &[f32],
    rows: usize,
    weight: &[f32],
    bias: &[f32],
    in_f: usize,
    out_f: usize,
    relu: bool,
) -> Vec<f32> {
    let wt = transpose(weight, out_f, in_f);
    let mut y = vec![0.0f32; rows * out_f];
    let xv = CpuView {
        data: x,
        stride: in_f,
        offset: 0,
    };
    gemm_cpu(
        xv, rows, &wt, bias, in_f, out_f, &mut y, out_f, 0, relu, false, None,
    );
    y
}

/// The forward's `relu(x)` as both backward kernels read it (0 for x ≤ 0).
fn relu_read(v: f32, relu: bool) -> f32 {
    if relu && v <= 0.0 { 0.0 } else { v }
}

/// CPU twin of the `grad_x` stages: `grad_x[r·gx_stride + gx_offset + c] (= | +=)
/// mask(x) ⊙ (gy·W)`, `gy·W` by [`gemm_cpu`] (ascending o, zero bias) as the GPU GEMM.
#[allow(clippy::too_many_arguments)]
pub fn dense_grad_input_cpu(
    x: CpuView<'_>,
    upstream: CpuView<'_>,
    rows: usize,
    weight: &[f32],
    in_f: usize,
    out_f: usize,
    relu: bool,
    grad_x: &mut [f32],
    gx_stride: usize,
    gx_offset: usize,
    accumulate: bool,
) {
    assert_eq!(weight.len(), out_f * in_f, "weight must be [out, in]");
    let zero = vec![0.0f32; in_f];
    if !relu {
        gemm_cpu(
            upstream, rows, weight, &zero, out_f, in_f, grad_x, gx_stride, gx_offset, false,
            accumulate, None,
        );
        return;
    }
    let mut s = vec![0.0f32; rows * in_f];
    gemm_cpu(
        upstream, rows, weight, &zero, out_f, in_f, &mut s, in_f, 0, false, false, None,
    );
    for r in 0..rows {
        for c in 0..in_f {
            let mut v = s[r * in_f + c];
            if x.data[r * x.stride + x.offset + c] <= 0.0 {
                v = 0.0;
            }
            let idx = r * gx_stride + gx_offset + c;
            grad_x[idx] = if accumulate { grad_x[idx] + v } else { v };
        }
    }
}

/// CPU twin of `dense_backward_params.wgsl`: each sum sequential in ascending n.
pub fn dense_grad_params_cpu(
    x: CpuView<'_>,
    upstream: CpuView<'_>,
    rows: usize,
    in_f: usize,
    out_f: usize,
    relu: bool,
) -> DenseGrads {
    let mut weight = vec![0.0f32; out_f * in_f];
    let mut bias = vec![0.0f32; out_f];
    for n in 0..rows {
        let g = &upstream.data[n * upstream.stride + upstream.offset..][..out_f];
        let xr = &x.data[n * x.stride + x.offset..][..in_f];
        for o in 0..out_f {
            bias[o] += g[o];
            for c in 0..in_f {
                weight[o * in_f + c] += g[o] * relu_read(xr[c], relu);
            }
        }
    }
    DenseGrads { weight, bias }
}
