//! CPU twin of `gemm.wgsl` and `gemm_tiled.wgsl` (the same sums).

/// Host-side matrix view for the CPU twin: element `(r, c)` is `data[r*stride + offset + c]`.
#[derive(Clone, Copy)]
pub struct CpuView<'a> {
    pub data: &'a [f32],
    pub stride: usize,
    pub offset: usize,
}

/// CPU twin of `shaders/gemm.wgsl` (same operation order, sequential ascending sum).
#[allow(clippy::too_many_arguments)]
pub fn gemm_cpu(
    a: CpuView<'_>,
    rows: usize,
    b: &[f32],
    bias: &[f32],
    k: usize,
    n: usize,
    out: &mut [f32],
    out_stride: usize,
    out_offset: usize,
    relu_a: bool,
    accumulate: bool,
    residual: Option<CpuView<'_>>,
) {
    for r in 0..rows {
        let arow = &a.data[r * a.stride + a.offset..][..k];
        for o in 0..n {
            let mut acc = 0.0f32;
            for t in 0..k {
                let av = if relu_a { arow[t].max(0.0) } else { arow[t] };
                acc += av * b[t * n + o];
            }
            let idx = r * out_stride + out_offset + o;
            let mut v = acc + bias[o];
            if accumulate {
                v += out[idx];
            }
            if let Some(res) = residual {
                v += res.data[r * res.stride + res.offset + o];
            }
            out[idx] = v;
        }
    }
}
