//! CPU twins of DMCF's antisymmetric continuous convolution (docs/design/dmcf.md, "ASCC
//! layer"): the kernel assembly and its adjoint (`shaders/ascc_kernel.wgsl`), the per-point
//! stages (`shaders/ascc_points.wgsl`), and the layer's forward and backward as the GPU
//! layer runs them: the two ordinary CConvs of [`super::cconv_forward_cpu`] and
//! [`super::cconv_backward_cpu`] around those stages, every sum in the GPU's order.

use lf_grid::Csr;

use super::Real;
use super::cconv::cconv_forward_cpu;
use super::cconv_backward::cconv_backward_cpu;
use crate::ascc::{AsccError, AsccOptions};

/// `dst` (W's layout) from `src` (H's), or H's adjoint: the index maps of
/// `ascc_kernel.wgsl`. Returns, per cell of W, the cell of H it reads and the sign.
fn source_cell(opts: &AsccOptions, i: [usize; 3]) -> (usize, bool) {
    let (k, a) = (opts.kernel_size, opts.sym_axis);
    let h = k[a] / 2;
    let mut hs = k;
    hs[a] = h;
    let flat = |j: [usize; 3]| (j[0] * hs[1] + j[1]) * hs[2] + j[2];
    if i[a] >= h {
        let mut j = i;
        j[a] -= h;
        (flat(j), false)
    } else {
        let mut j: [usize; 3] = std::array::from_fn(|b| k[b] - 1 - i[b]);
        j[a] = h - 1 - i[a];
        (flat(j), true)
    }
}

/// The full kernel `W = concat([−rev(H), H], sym_axis)` `[K_d, K_h, K_w, C_in, C_out]` from
/// the learned half `H` ([`AsccOptions::half_shape`]); an error where H's length does not
/// match the options. Generic over [`Real`] for the differentiable step's f64 twin (a
/// copy with signs, the same in every precision).
pub fn ascc_assemble_cpu<T: Real>(opts: &AsccOptions, half: &[T]) -> Result<Vec<T>, AsccError> {
    opts.check_half(half.len())?;
    let k = opts.kernel_size;
    let m = opts.in_channels * opts.out_channels;
    let mut full = vec![T::zero(); opts.full_len()];
    for i0 in 0..k[0] {
        for i1 in 0..k[1] {
            for i2 in 0..k[2] {
                let (src, neg) = source_cell(opts, [i0, i1, i2]);
                let dst = ((i0 * k[1] + i1) * k[2] + i2) * m;
                for r in 0..m {
                    let v = half[src * m + r];
                    full[dst + r] = if neg { -v } else { v };
                }
            }
        }
    }
    Ok(full)
}

/// The half kernel's gradient from the full kernel's gradients of the two CConvs that read
/// W (the conv's `grad_conv` and the sums' `grad_sums`, both in W's layout):
/// `grad_H[j] = (a[up] + b[up]) − (a[lo] + b[lo])` (the adjoint of [`ascc_assemble_cpu`],
/// in `ascc_kernel.wgsl`'s `FOLD` order), in any [`Real`].
pub fn ascc_fold_cpu<T: Real>(opts: &AsccOptions, grad_conv: &[T], grad_sums: &[T]) -> Vec<T> {
    assert_eq!(grad_conv.len(), opts.full_len());
    assert_eq!(grad_sums.len(), opts.full_len());
    let k = opts.kernel_size;
    let m = opts.in_channels * opts.out_channels;
    // Every cell of H is read by exactly one cell of each half of W.
    let mut up = vec![usize::MAX; opts.half_len() / m.max(1)];
    let mut lo = up.clone();
    for i0 in 0..k[0] {
        for i1 in 0..k[1] {
            for i2 in 0..k[2] {
                let (src, neg) = source_cell(opts, [i0, i1, i2]);
                let cell = (i0 * k[1] + i1) * k[2] + i2;
                if neg {
                    lo[src] = cell;
                } else {
                    up[src] = cell;
                }
            }
        }
    }
    let mut grad = vec![T::zero(); opts.half_len()];
    for (j, (&u, &l)) in up.iter().zip(&lo).enumerate() {
        for r in 0..m {
            let (tu, tl) = (u * m + r, l * m + r);
            grad[j * m + r] = (grad_conv[tu] + grad_sums[tu]) - (grad_conv[tl] + grad_sums[tl]);
        }
    }
    grad
}

/// `ascc_points.wgsl`'s `combine`: `out[i,o] += Σ_c f_i[c]·S_i[c,o]`.
pub fn ascc_combine_cpu(opts: &AsccOptions, features: &[f32], sums: &[f32], out: &mut [f32]) {
    let (cin, cout) = (opts.in_channels, opts.out_channels);
    for (i, row) in out.chunks_exact_mut(cout).enumerate() {
        let f = &features[i * cin..][..cin];
        let s = &sums[i * cin * cout..][..cin * cout];
        for (o, r) in row.iter_mut().enumerate() {
            let mut acc = 0.0f32;
            for c in 0..cin {
                acc += f[c] * s[c * cout + o];
            }
            *r += acc;
        }
    }
}

/// `ascc_points.wgsl`'s `outer`: the sums' upstream gradient `G_S[i, c·C_out + o] = f_i[c]·g_i[o]`.
pub fn ascc_outer_cpu(opts: &AsccOptions, features: &[f32], upstream: &[f32]) -> Vec<f32> {
    let (cin, cout) = (opts.in_channels, opts.out_channels);
    let n = upstream.len() / cout;
    let mut gs = vec![0.0f32; n * cin * cout];
    for i in 0..n {
        for c in 0..cin {
            for o in 0..cout {
                gs[(i * cin + c) * cout + o] = features[i * cin + c] * upstream[i * cout + o];
            }
        }
    }
    gs
}

/// `ascc_points.wgsl`'s `grad_features`: `grad[i,c] += Σ_o S_i[c,o]·g_i[o]`.
pub fn ascc_grad_features_cpu(
    opts: &AsccOptions,
    sums: &[f32],
    upstream: &[f32],
    grad: &mut [f32],
) {
    let (cin, cout) = (opts.in_channels, opts.out_channels);
    for (i, row) in grad.chunks_exact_mut(cin).enumerate() {
        let g = &upstream[i * cout..][..cout];
        for (c, r) in row.iter_mut().enumerate() {
            let mut acc = 0.0f32;
            for o in 0..cout {
                acc += sums[(i * cin + c) * cout + o] * g[o];
            }
            *r += acc;
        }
    }
}

/// One ASCC forward: the output and the per-point kernel sums S the backward reads.
#[derive(Clone, Debug, PartialEq)]
pub struct AsccForward {
    /// `[N, C_out]`.
    pub output: Vec<f32>,
    /// `S [N, C_in·C_out]`, `S_i[c, o] = Σ_j a_ij W(x_j − x_i)[c, o]`.
    pub sums: Vec<f32>,
}

/// The gradients of one ASCC layer for the loss `Σ out·G`.
#[derive(Clone, Debug, PartialEq)]
pub struct AsccGrads {
    /// `[K_d, K_h, K_w, C_in, C_out]` with the symmetry axis halved (the learned half's layout).
    pub half_kernel: Vec<f32>,
    /// `[N, C_in]`.
    pub features: Vec<f32>,
}

/// Checks the point data against the options: `positions` `[N]`, `features [N, C_in]`,
/// `csr` with N rows (the lists of the points among themselves, self excluded).
fn check_points(
    opts: &AsccOptions,
    positions: &[[f32; 3]],
    features: &[f32],
    csr: &Csr,
) -> Result<(), AsccError> {
    let n = positions.len();
    AsccError::check("features", n * opts.in_channels, features.len())?;
    AsccError::check("neighbour lists' rows", n, csr.rows())
}

/// The forward with an arbitrary full kernel `W [K_d, K_h, K_w, C_in, C_out]`:
/// `out_i = Σ_j a_ij (f_i + f_j)ᵀ W(x_j − x_i)`, evaluated as the GPU layer does, the conv
/// `Σ_j a_ij W(d_ij)ᵀ f_j` plus `f_iᵀ S_i`. With the assembled kernel this is the ASCC
/// ([`ascc_forward_cpu`]); another W (tests: one that is not antisymmetric) gives the same
/// formula without its conservation.
pub fn ascc_forward_full_cpu(
    opts: &AsccOptions,
    positions: &[[f32; 3]],
    features: &[f32],
    csr: &Csr,
    full_kernel: &[f32],
) -> Result<AsccForward, AsccError> {
    opts.validate()?;
    AsccError::check("full kernel", opts.full_len(), full_kernel.len())?;
    check_points(opts, positions, features, csr)?;
    let n = positions.len();
    let (co, so) = (opts.conv_options(), opts.sums_options());
    let mut output = cconv_forward_cpu(
        &co,
        positions,
        features,
        positions,
        csr,
        full_kernel,
        &vec![0.0; co.out_channels],
    );
    let sums = cconv_forward_cpu(
        &so,
        positions,
        &vec![1.0; n],
        positions,
        csr,
        full_kernel,
        &vec![0.0; so.out_channels],
    );
    ascc_combine_cpu(opts, features, &sums, &mut output);
    Ok(AsccForward { output, sums })
}

/// DMCF's ASCC forward from the learned half kernel `H`: `W` assembled by
/// [`ascc_assemble_cpu`], then [`ascc_forward_full_cpu`]. `csr` lists each point's
/// neighbours among the points (radius `extent/2`, coincident points excluded).
pub fn ascc_forward_cpu(
    opts: &AsccOptions,
    positions: &[[f32; 3]],
    features: &[f32],
    csr: &Csr,
    half_kernel: &[f32],
) -> Result<AsccForward, AsccError> {
    opts.validate()?;
    let full = ascc_assemble_cpu(opts, half_kernel)?;
    ascc_forward_full_cpu(opts, positions, features, csr, &full)
}

/// The gradients w.r.t. the half kernel and the features for the loss `Σ out·G`
/// (`upstream` G `[N, C_out]`), as the GPU computes them: the conv's backward (kernel and
/// features, from its transposed columns), the sums' kernel gradient with upstream
/// `f_i ⊗ g_i`, `grad_f_i = (conv term) + S_i·g_i`, and the fold to the half.
pub fn ascc_backward_cpu(
    opts: &AsccOptions,
    positions: &[[f32; 3]],
    features: &[f32],
    csr: &Csr,
    half_kernel: &[f32],
    upstream: &[f32],
) -> Result<AsccGrads, AsccError> {
    opts.validate()?;
    let full = ascc_assemble_cpu(opts, half_kernel)?;
    check_points(opts, positions, features, csr)?;
    let n = positions.len();
    AsccError::check("upstream gradient", n * opts.out_channels, upstream.len())?;
    let (co, so) = (opts.conv_options(), opts.sums_options());
    let ones = vec![1.0f32; n];
    let sums = cconv_forward_cpu(
        &so,
        positions,
        &ones,
        positions,
        csr,
        &full,
        &vec![0.0; so.out_channels],
    );
    let gs = ascc_outer_cpu(opts, features, upstream);
    let conv = cconv_backward_cpu(
        &co, positions, features, positions, csr, &full, upstream, true,
    );
    let s = cconv_backward_cpu(&so, positions, &ones, positions, csr, &full, &gs, false);
    let mut grad_f = conv.inp_features;
    ascc_grad_features_cpu(opts, &sums, upstream, &mut grad_f);
    Ok(AsccGrads {
        half_kernel: ascc_fold_cpu(opts, &conv.kernel, &s.kernel),
        features: grad_f,
    })
}
