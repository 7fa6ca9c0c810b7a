//! CPU twins of `shaders/graph_segment.wgsl` (segment sums over CSR rows, the rows' ids, the
//! gather-add of rows named per edge) and `shaders/graph_layer_norm.wgsl` (haiku's
//! LayerNorm, its input and parameter gradients): the same sums in the same order as the
//! kernels, so GPU and CPU agree to rounding of the few operations WGSL does not pin down
//! (`sqrt`).

use super::gemm::CpuView;

/// haiku's `LayerNorm` epsilon (`hk.LayerNorm(eps=1e-5)`), added to the variance.
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// A mutable row view: element `(r, c)` is `data[r·stride + offset + c]`.
pub struct CpuViewMut<'a> {
    pub data: &'a mut [f32],
    pub stride: usize,
    pub offset: usize,
}

impl CpuViewMut<'_> {
    fn at(&mut self, r: usize, c: usize) -> &mut f32 {
        &mut self.data[r * self.stride + self.offset + c]
    }
}

fn at(v: &CpuView<'_>, r: usize, c: usize) -> f32 {
    v.data[r * v.stride + v.offset + c]
}

/// CPU twin of `segment_sum`: `out[i, c] (= | +=) Σ_{k ∈ [rs[i], rs[i+1])} x[perm?(k), c]`,
/// each sum from 0 in ascending k, then added to `out` when `accumulate`. With `perm`
/// (a transposed CSR's `pair`), row k of `x` is `perm[k]`: the sum over the edges that
/// name a node as their *sender*.
pub fn segment_sum_cpu(
    row_splits: &[u32],
    perm: Option<&[u32]>,
    x: CpuView<'_>,
    cols: usize,
    mut out: CpuViewMut<'_>,
    accumulate: bool,
) {
    let rows = row_splits.len().saturating_sub(1);
    for i in 0..rows {
        for c in 0..cols {
            let mut acc = 0.0f32;
            for k in row_splits[i]..row_splits[i + 1] {
                let e = perm.map_or(k, |p| p[k as usize]) as usize;
                acc += at(&x, e, c);
            }
            let o = out.at(i, c);
            *o = if accumulate { *o + acc } else { acc };
        }
    }
}

/// CPU twin of `row_ids`: the row (receiver) of every CSR entry.
pub fn csr_row_ids_cpu(row_splits: &[u32]) -> Vec<u32> {
    let mut ids = Vec::with_capacity(*row_splits.last().unwrap_or(&0) as usize);
    for i in 0..row_splits.len().saturating_sub(1) {
        for _ in row_splits[i]..row_splits[i + 1] {
            ids.push(i as u32);
        }
    }
    ids
}

/// CPU twin of `gather_add`: `v = a[ia[e], c]` (`+ b[ib[e], c]`), then
/// `out[e, c] = v` or `out[e, c] + v` (`accumulate`), for `e < ia.len()`. The edge MLP's
/// first layer on `[v_j, v_i, e_ij]` is the GEMM of the edge part plus this gather of the
/// two node parts' GEMMs; the segment sum's backward is this with `b` absent.
pub fn gather_add_cpu(
    cols: usize,
    a: CpuView<'_>,
    ia: &[u32],
    b: Option<(CpuView<'_>, &[u32])>,
    mut out: CpuViewMut<'_>,
    accumulate: bool,
) {
    for (e, &i) in ia.iter().enumerate() {
        for c in 0..cols {
            let mut v = at(&a, i as usize, c);
            if let Some((b, ib)) = &b {
                v += at(b, ib[e] as usize, c);
            }
            let o = out.at(e, c);
            *o = if accumulate { *o + v } else { v };
        }
    }
}

/// Per-row statistics of a LayerNorm forward: the mean and `1/sqrt(var + eps)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RowStats {
    pub mean: f32,
    pub rstd: f32,
}

/// The statistics of one row as haiku computes them: `μ = (Σ x)/n`, `σ² = (Σ (x − μ)²)/n`
/// (`jnp.var`, not the fast `E[x²] − μ²`), each sum ascending.
pub fn layer_norm_stats(x: &[f32], eps: f32) -> RowStats {
    let n = x.len() as f32;
    let mean = x.iter().fold(0.0f32, |s, &v| s + v) / n;
    let var = x.iter().fold(0.0f32, |s, &v| s + (v - mean) * (v - mean)) / n;
    RowStats {
        mean,
        rstd: 1.0 / (var + eps).sqrt(),
    }
}

/// CPU twin of `layer_norm`: haiku's `LayerNorm(axis=-1, create_scale=True,
/// create_offset=True)`, `y = (scale·rstd)·(x − μ) + offset` (`inv = scale·rsqrt(σ² + eps)`,
/// `inv·(x − μ) + offset`), into `out` if given and added into `add_into` if given (the
/// processor's residual: `h ← h + LN(m)` while `m` itself goes on to the aggregation).
/// Returns each row's statistics (what the backward reads).
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_cpu(
    x: CpuView<'_>,
    rows: usize,
    cols: usize,
    scale: &[f32],
    offset: &[f32],
    eps: f32,
    mut out: Option<CpuViewMut<'_>>,
    mut add_into: Option<CpuViewMut<'_>>,
) -> Vec<RowStats> {
    assert_eq!(scale.len(), cols);
    assert_eq!(offset.len(), cols);
    let mut stats = Vec::with_capacity(rows);
    let mut row = vec![0.0f32; cols];
    for r in 0..rows {
        for (c, v) in row.iter_mut().enumerate() {
            *v = at(&x, r, c);
        }
        let s = layer_norm_stats(&row, eps);
        for c in 0..cols {
            let y = (scale[c] * s.rstd) * (row[c] - s.mean) + offset[c];
            if let Some(o) = out.as_mut() {
                *o.at(r, c) = y;
            }
            if let Some(a) = add_into.as_mut() {
                let t = a.at(r, c);
                *t += y;
            }
        }
        stats.push(s);
    }
    stats
}

/// CPU twin of `layer_norm_backward_input`: with `x̂ = (x − μ)·rstd` and `ĝ = gy·scale`,
/// `gx = rstd·(ĝ − mean(ĝ) − x̂·mean(ĝ·x̂))`, written or added (`accumulate`) into `gx`.
/// The two means are ascending sums divided by n.
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_grad_input_cpu(
    x: CpuView<'_>,
    stats: &[RowStats],
    gy: CpuView<'_>,
    rows: usize,
    cols: usize,
    scale: &[f32],
    mut gx: CpuViewMut<'_>,
    accumulate: bool,
) {
    let n = cols as f32;
    for (r, s) in stats.iter().enumerate().take(rows) {
        let (mut sg, mut sgx) = (0.0f32, 0.0f32);
        for (c, &sc) in scale.iter().enumerate().take(cols) {
            let xh = (at(&x, r, c) - s.mean) * s.rstd;
            let g = at(&gy, r, c) * sc;
            sg += g;
            sgx += g * xh;
        }
        let (mg, mgx) = (sg / n, sgx / n);
        for (c, &sc) in scale.iter().enumerate().take(cols) {
            let xh = (at(&x, r, c) - s.mean) * s.rstd;
            let g = at(&gy, r, c) * sc;
            let v = s.rstd * (g - mg - xh * mgx);
            let o = gx.at(r, c);
            *o = if accumulate { *o + v } else { v };
        }
    }
}

/// CPU twin of `layer_norm_backward_params`: `g_scale[c] = Σ_r gy[r, c]·x̂[r, c]`,
/// `g_offset[c] = Σ_r gy[r, c]`, each one sequential sum in ascending r.
pub fn layer_norm_grad_params_cpu(
    x: CpuView<'_>,
    stats: &[RowStats],
    gy: CpuView<'_>,
    rows: usize,
    cols: usize,
) -> (Vec<f32>, Vec<f32>) {
    let mut gs = vec![0.0f32; cols];
    let mut go = vec![0.0f32; cols];
    for (r, s) in stats.iter().enumerate().take(rows) {
        for c in 0..cols {
            let xh = (at(&x, r, c) - s.mean) * s.rstd;
            let g = at(&gy, r, c);
            gs[c] += g * xh;
            go[c] += g;
        }
    }
    (gs, go)
}
