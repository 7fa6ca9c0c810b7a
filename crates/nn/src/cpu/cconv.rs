//! CPU twin of the CConv forward, written to follow (docs/design/cconv.md, "Columns, then
//! GEMM") literally.

use lf_grid::Csr;

use crate::cconv::CConvOptions;
use crate::cconv::mapping::{ExtentScalars, Pairs, filter_coordinates, interpolate, map_to_cube};

/// Window importance `a_ij` and interpolation pairs of neighbour `x` of output point `y`.
pub(crate) fn neighbor_geometry(
    opts: &CConvOptions,
    ex: &ExtentScalars,
    x: [f32; 3],
    y: [f32; 3],
) -> (f32, Pairs) {
    // Input minus output (docs/design/cconv.md, "The layer's sum").
    let d = [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
    let a = match opts.window {
        // δ exactly as the search computes it: (dx² + dy²) + dz².
        Some(w) => w.importance((d[0] * d[0] + d[1] * d[1]) + d[2] * d[2], ex.rr),
        None => 1.0,
    };
    let u = filter_coordinates(map_to_cube(opts.coordinate_mapping, d, ex), opts);
    (a, interpolate(u, opts))
}

/// Normalisation (docs/design/cconv.md, "Window and normalisation") then the bias: divide
/// by ψ (window importances if a window is set, else the neighbour count) when normalizing
/// and ψ ≠ 0, then add the bias.
pub(crate) fn finish_row(
    opts: &CConvOptions,
    row: &mut [f32],
    psi_window: f32,
    n_neighbors: usize,
    bias: &[f32],
) {
    if opts.normalize {
        let psi = if opts.window.is_some() {
            psi_window
        } else {
            n_neighbors as f32
        };
        if psi != 0.0 {
            row.iter_mut().for_each(|r| *r /= psi);
        }
    }
    for (r, b) in row.iter_mut().zip(bias) {
        *r += b;
    }
}

/// `out[N_out, C_out]` of one CConv layer, bias included.
///
/// `kernel` is `[K_d, K_h, K_w, C_in, C_out]` row-major (= `[L, C_out]`), `inp_feat` is
/// `[N_in, C_in]`, `csr` lists for each output point its input neighbours.
pub fn cconv_forward_cpu(
    opts: &CConvOptions,
    inp_pos: &[[f32; 3]],
    inp_feat: &[f32],
    out_pos: &[[f32; 3]],
    csr: &Csr,
    kernel: &[f32],
    bias: &[f32],
) -> Vec<f32> {
    let (cin, cout) = (opts.in_channels, opts.out_channels);
    let l = opts.column_len();
    assert_eq!(
        kernel.len(),
        l * cout,
        "kernel must be [K_d,K_h,K_w,C_in,C_out]"
    );
    assert_eq!(bias.len(), cout);
    assert_eq!(inp_feat.len(), inp_pos.len() * cin);
    assert_eq!(csr.rows(), out_pos.len());
    let ex = ExtentScalars::new(opts.extent);
    let mut out = vec![0.0f32; out_pos.len() * cout];
    let mut col = vec![0.0f32; l];
    for (i, y) in out_pos.iter().enumerate() {
        col.fill(0.0);
        let mut psi = 0.0f32;
        for &j in csr.neighbors(i) {
            let (imp, pairs) = neighbor_geometry(opts, &ex, inp_pos[j as usize], *y);
            psi += imp;
            let f = &inp_feat[j as usize * cin..][..cin];
            for k in 0..pairs.n {
                let (s, w) = (pairs.s[k] as usize, pairs.w[k]);
                for c in 0..cin {
                    col[s * cin + c] += w * (f[c] * imp);
                }
            }
        }
        let row = &mut out[i * cout..][..cout];
        for (o, r) in row.iter_mut().enumerate() {
            let mut acc = 0.0f32;
            for (t, &ct) in col.iter().enumerate() {
                acc += ct * kernel[t * cout + o];
            }
            *r = acc;
        }
        finish_row(opts, row, psi, csr.neighbors(i).len(), bias);
    }
    out
}

/// CPU twin of the transform-then-gather path (`cconv_gather.wgsl`): the same sum as
/// [`cconv_forward_cpu`] in the GPU path's order, `G_j[s] = Σ_c f_j[c]·W[s, c, :]` first,
/// then `Σ_{j, k} w_k·(a_ij·G_j[s_k])`, then `/ψ` and `+ bias`.
pub fn cconv_forward_transform_cpu(
    opts: &CConvOptions,
    inp_pos: &[[f32; 3]],
    inp_feat: &[f32],
    out_pos: &[[f32; 3]],
    csr: &Csr,
    kernel: &[f32],
    bias: &[f32],
) -> Vec<f32> {
    let (cin, cout, cells) = (opts.in_channels, opts.out_channels, opts.cells());
    assert_eq!(
        kernel.len(),
        cells * cin * cout,
        "kernel must be [K_d,K_h,K_w,C_in,C_out]"
    );
    assert_eq!(inp_feat.len(), inp_pos.len() * cin);
    let mut g = vec![0.0f32; inp_pos.len() * cells * cout];
    for (j, f) in inp_feat
        .chunks_exact(cin.max(1))
        .enumerate()
        .take(inp_pos.len())
    {
        for s in 0..cells {
            for o in 0..cout {
                let mut acc = 0.0f32;
                for c in 0..cin {
                    acc += f[c] * kernel[(s * cin + c) * cout + o];
                }
                g[(j * cells + s) * cout + o] = acc;
            }
        }
    }
    let ex = ExtentScalars::new(opts.extent);
    let mut out = vec![0.0f32; out_pos.len() * cout];
    for (i, y) in out_pos.iter().enumerate() {
        let row = &mut out[i * cout..][..cout];
        let mut psi = 0.0f32;
        for &j in csr.neighbors(i) {
            let (a, pairs) = neighbor_geometry(opts, &ex, inp_pos[j as usize], *y);
            psi += a;
            for k in 0..pairs.n {
                let gj = &g[(j as usize * cells + pairs.s[k] as usize) * cout..][..cout];
                for (r, gv) in row.iter_mut().zip(gj) {
                    *r += pairs.w[k] * (a * gv);
                }
            }
        }
        finish_row(opts, row, psi, csr.neighbors(i).len(), bias);
    }
    out
}
