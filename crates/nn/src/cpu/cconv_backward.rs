//! CPU twins of the CConv backward (docs/design/cconv.md, "Backward") for the scalar loss
//! `Σ out·G`, with `G [N_out, C_out]` the upstream gradient. Gradients flow to the kernel,
//! the bias and the input features only: not through positions, the window or ψ (as in
//! Open3D).
//!
//! Summation orders are the GPU kernels' (`shaders/cconv_backward_*.wgsl`), so twin and
//! kernel differ only where the geometry's sqrt/atan/division do.

use lf_grid::{Csr, TransposedCsr};

use super::cconv::neighbor_geometry;
use crate::cconv::CConvOptions;
use crate::cconv::mapping::ExtentScalars;

/// Output points per partial sum of the bias gradient; `cconv_backward_bias.wgsl` uses the same.
pub const BIAS_CHUNK: usize = 256;

/// The three gradients of one layer, laid out like the forward's tensors.
#[derive(Clone, Debug, PartialEq)]
pub struct CConvGrads {
    /// `[K_d, K_h, K_w, C_in, C_out]` (= `[L, C_out]`).
    pub kernel: Vec<f32>,
    /// `[C_out]`.
    pub bias: Vec<f32>,
    /// `[N_in, C_in]`.
    pub inp_features: Vec<f32>,
}

/// `G'_i = G_i/ψ_i` when normalising (ψ ≠ 0), else `G_i`; ψ as the forward sums it.
pub fn cconv_scaled_upstream_cpu(
    opts: &CConvOptions,
    inp_pos: &[[f32; 3]],
    out_pos: &[[f32; 3]],
    csr: &Csr,
    upstream: &[f32],
) -> Vec<f32> {
    let cout = opts.out_channels;
    assert_eq!(upstream.len(), out_pos.len() * cout);
    let mut g = upstream.to_vec();
    if !opts.normalize {
        return g;
    }
    let ex = ExtentScalars::new(opts.extent);
    for (i, y) in out_pos.iter().enumerate() {
        let psi = if opts.window.is_some() {
            let mut psi = 0.0f32;
            for &j in csr.neighbors(i) {
                psi += neighbor_geometry(opts, &ex, inp_pos[j as usize], *y).0;
            }
            psi
        } else {
            csr.neighbors(i).len() as f32
        };
        if psi != 0.0 {
            g[i * cout..][..cout].iter_mut().for_each(|v| *v /= psi);
        }
    }
    g
}

/// `grad_bias[o] = Σ_i G[i,o]`: sequential sums over chunks of [`BIAS_CHUNK`] points,
/// then the chunk sums in ascending order.
pub fn cconv_grad_bias_cpu(cout: usize, upstream: &[f32]) -> Vec<f32> {
    let n = upstream.len() / cout.max(1);
    (0..cout)
        .map(|o| {
            let mut total = 0.0f32;
            for c0 in (0..n).step_by(BIAS_CHUNK) {
                let mut part = 0.0f32;
                for i in c0..(c0 + BIAS_CHUNK).min(n) {
                    part += upstream[i * cout + o];
                }
                total += part;
            }
            total
        })
        .collect()
}

/// `grad_kernel[t,o] = Σ_i Col_i[t]·G'_i[o]`, one sequential sum per entry in ascending
/// i; `Col_i` rebuilt as [`super::cconv_forward_cpu`] fills it. `g_scaled` is G' from
/// [`cconv_scaled_upstream_cpu`].
pub fn cconv_grad_kernel_cpu(
    opts: &CConvOptions,
    inp_pos: &[[f32; 3]],
    inp_feat: &[f32],
    out_pos: &[[f32; 3]],
    csr: &Csr,
    g_scaled: &[f32],
) -> Vec<f32> {
    let (cin, cout, l) = (opts.in_channels, opts.out_channels, opts.column_len());
    assert_eq!(inp_feat.len(), inp_pos.len() * cin);
    assert_eq!(g_scaled.len(), out_pos.len() * cout);
    let ex = ExtentScalars::new(opts.extent);
    let mut grad = vec![0.0f32; l * cout];
    let mut col = vec![0.0f32; l];
    for (i, y) in out_pos.iter().enumerate() {
        col.fill(0.0);
        for &j in csr.neighbors(i) {
            let (imp, pairs) = neighbor_geometry(opts, &ex, inp_pos[j as usize], *y);
            let f = &inp_feat[j as usize * cin..][..cin];
            for k in 0..pairs.n {
                let (s, w) = (pairs.s[k] as usize, pairs.w[k]);
                for c in 0..cin {
                    col[s * cin + c] += w * (f[c] * imp);
                }
            }
        }
        let gi = &g_scaled[i * cout..][..cout];
        for (t, &ct) in col.iter().enumerate() {
            for (r, &g) in grad[t * cout..][..cout].iter_mut().zip(gi) {
                *r += ct * g;
            }
        }
    }
    grad
}

/// The transposed columns of the feature gradient (docs/design/cconv.md, "Backward"), like
/// Open3D's transposed conv: per input point j,
/// `T_j[s·C_out + o] = Σ_i Σ_k w_k·(G'_i[o]·a_ij)` over j's inverted list (ascending i,
/// then k). `[N_in, cells·C_out]`.
pub fn cconv_transposed_columns_cpu(
    opts: &CConvOptions,
    inp_pos: &[[f32; 3]],
    out_pos: &[[f32; 3]],
    transposed: &TransposedCsr,
    g_scaled: &[f32],
) -> Vec<f32> {
    let (cout, lt) = (opts.out_channels, opts.cells() * opts.out_channels);
    assert_eq!(transposed.rows(), inp_pos.len());
    let ex = ExtentScalars::new(opts.extent);
    let mut cols = vec![0.0f32; inp_pos.len() * lt];
    for (j, x) in inp_pos.iter().enumerate() {
        let col = &mut cols[j * lt..][..lt];
        for (i, _nb) in transposed.entries(j) {
            let (a, pairs) = neighbor_geometry(opts, &ex, *x, out_pos[i as usize]);
            let gi = &g_scaled[i as usize * cout..][..cout];
            for k in 0..pairs.n {
                let (s, w) = (pairs.s[k] as usize, pairs.w[k]);
                for o in 0..cout {
                    col[s * cout + o] += w * (gi[o] * a);
                }
            }
        }
    }
    cols
}

/// The adjoint of the forward w.r.t. the input features (docs/design/cconv.md, "Backward"):
/// `∂L/∂f_j[c] = Σ_{i: j∈N(i)} Σ_k w_k · a_ij · Σ_o W[s_k,c,o]·G'_i[o]`, computed as the
/// GPU does: `∂L/∂f_j[c] = Σ_t T_j[t]·Wᵀ[t, c]` in ascending t (the GEMM's order) over
/// the transposed columns `t_cols` of [`cconv_transposed_columns_cpu`].
pub fn cconv_grad_inp_features_cpu(
    opts: &CConvOptions,
    kernel: &[f32],
    t_cols: &[f32],
) -> Vec<f32> {
    let (cin, cout, cells) = (opts.in_channels, opts.out_channels, opts.cells());
    assert_eq!(kernel.len(), opts.column_len() * cout);
    let lt = cells * cout;
    let wt = transposed_kernel(kernel, cells, cin, cout);
    let n_in = t_cols.len() / lt;
    let mut grad = vec![0.0f32; n_in * cin];
    for (col, row) in t_cols.chunks_exact(lt).zip(grad.chunks_exact_mut(cin)) {
        for (c, r) in row.iter_mut().enumerate() {
            let mut acc = 0.0f32;
            for (t, &v) in col.iter().enumerate() {
                acc += v * wt[t * cin + c];
            }
            *r = acc + 0.0;
        }
    }
    grad
}

/// The kernel gradient from the transposed columns the feature gradient fills anyway:
/// `grad_kernel[s,c,o] = Σ_j f_j[c]·T_j[s·C_out + o]`, one sequential sum per entry in
/// ascending j (the order of `cconv_backward_kernel.wgsl` run with `T` as its columns and
/// the features as its `G'`), the same sum as [`cconv_grad_kernel_cpu`]'s in another
/// order, without rebuilding the forward's columns.
pub fn cconv_grad_kernel_transposed_cpu(
    opts: &CConvOptions,
    inp_feat: &[f32],
    t_cols: &[f32],
) -> Vec<f32> {
    let (cin, cout, cells) = (opts.in_channels, opts.out_channels, opts.cells());
    let lt = cells * cout;
    assert_eq!(inp_feat.len() / cin.max(1), t_cols.len() / lt.max(1));
    // [cells·C_out, C_in], as the GPU sums it, then in the kernel's layout.
    let mut grad_t = vec![0.0f32; lt * cin];
    for (col, f) in t_cols.chunks_exact(lt).zip(inp_feat.chunks_exact(cin)) {
        for (&ct, r) in col.iter().zip(grad_t.chunks_exact_mut(cin)) {
            for (r, &fc) in r.iter_mut().zip(f) {
                *r += ct * fc;
            }
        }
    }
    // The inverse of the kernel's transposition is the transposition with C_in and C_out
    // swapped (`cconv_backward_kernel_t.wgsl`'s `to_kernel`).
    transposed_kernel(&grad_t, cells, cout, cin)
}

/// `Wᵀ [cells·C_out, C_in]` of a kernel `[cells·C_in, C_out]`: per cell, the transposed
/// `[C_in, C_out]` block (the transposed conv's filters, docs/design/cconv.md, "Backward").
pub fn transposed_kernel(kernel: &[f32], cells: usize, cin: usize, cout: usize) -> Vec<f32> {
    let mut wt = vec![0.0f32; cells * cout * cin];
    for s in 0..cells {
        for c in 0..cin {
            for o in 0..cout {
                wt[(s * cout + o) * cin + c] = kernel[(s * cin + c) * cout + o];
            }
        }
    }
    wt
}

/// The gradients as the GPU computes them (the inverted lists built with
/// [`lf_grid::transpose_csr_cpu`]): with `grad_features`, the feature gradient and the
/// kernel gradient from its transposed columns; without (or with no input points), the
/// kernel gradient from the forward's columns and no feature gradient (empty).
#[allow(clippy::too_many_arguments)]
pub fn cconv_backward_cpu(
    opts: &CConvOptions,
    inp_pos: &[[f32; 3]],
    inp_feat: &[f32],
    out_pos: &[[f32; 3]],
    csr: &Csr,
    kernel: &[f32],
    upstream: &[f32],
    grad_features: bool,
) -> CConvGrads {
    let g = cconv_scaled_upstream_cpu(opts, inp_pos, out_pos, csr, upstream);
    let bias = cconv_grad_bias_cpu(opts.out_channels, upstream);
    if grad_features && !inp_pos.is_empty() {
        let t = lf_grid::transpose_csr_cpu(csr, inp_pos.len());
        let t_cols = cconv_transposed_columns_cpu(opts, inp_pos, out_pos, &t, &g);
        CConvGrads {
            kernel: cconv_grad_kernel_transposed_cpu(opts, inp_feat, &t_cols),
            bias,
            inp_features: cconv_grad_inp_features_cpu(opts, kernel, &t_cols),
        }
    } else {
        CConvGrads {
            kernel: cconv_grad_kernel_cpu(opts, inp_pos, inp_feat, out_pos, csr, &g),
            bias,
            inp_features: Vec::new(),
        }
    }
}
