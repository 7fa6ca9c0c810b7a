//! The layers' forward and backward in any [`Real`] (f32 or f64) for the differentiable
//! step's CPU twin: the neighbour search, the CConv's backward to its features, kernel and
//! bias (its forward and position gradients are lf-nn's generic twins,
//! `cconv_forward_generic_cpu`, `cconv_grad_positions_cpu`) and the dense layer. Plain
//! sums in index order, written for clarity; the f32 instances round differently from the
//! GPU stages' orders only in the order of their sums.

use lf_grid::Csr;
use lf_nn::cconv::CConvOptions;
use lf_nn::cpu::{Extent, Real, interpolate_jet, pair_jet};

/// The lists of `lf_grid::neighbors_cpu` in `T`: for each query, the points with
/// `(dx² + dy²) + dz² ≤ fl(r·r)` (`r·r` rounded to f32, as the search), ascending; with
/// `ignore_query_points`, points equal to the query are dropped. Found through a hash of
/// cells a little wider than the radius (as `lf_grid::neighbors_by_cells_cpu`), the exact
/// test in `T` on the 27 cells around each query, so DMCF's lattices and boundary points
/// (tens of thousands of points) are searched in linear time.
pub fn neighbors_generic_cpu<T: Real>(
    points: &[[T; 3]],
    queries: &[[T; 3]],
    radius: f32,
    ignore_query_points: bool,
) -> Csr {
    use std::collections::HashMap;
    let r2 = T::of(radius * radius);
    let inv = 1.0 / (f64::from(radius) * (1.0 + 1e-5));
    let cell = |p: &[T; 3]| p.map(|c| (c.to_f64() * inv).floor() as i64);
    let mut cells: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    for (j, p) in points.iter().enumerate() {
        cells.entry(cell(p)).or_default().push(j as u32);
    }
    let mut csr = Csr {
        row_splits: vec![0],
        index: Vec::new(),
    };
    let mut row = Vec::new();
    for q in queries {
        let c = cell(q);
        row.clear();
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let Some(list) = cells.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else {
                        continue;
                    };
                    row.extend(list.iter().copied().filter(|&j| {
                        let p = &points[j as usize];
                        if ignore_query_points && p == q {
                            return false;
                        }
                        let d: [T; 3] = std::array::from_fn(|a| p[a] - q[a]);
                        (d[0] * d[0] + d[1] * d[1]) + d[2] * d[2] <= r2
                    }));
                }
            }
        }
        row.sort_unstable();
        csr.index.extend_from_slice(&row);
        csr.row_splits.push(csr.index.len() as u32);
    }
    csr
}

/// A conv's (or dense layer's) parameter gradients and its input-feature gradient.
#[derive(Clone, Debug)]
pub struct ConvParamGrads<T> {
    /// `[cells·C_in·C_out]` (conv) or `[out, in]` (dense).
    pub kernel: Vec<T>,
    pub bias: Vec<T>,
    /// `∂L/∂f [N_in, C_in]`.
    pub features: Vec<T>,
}

/// The backward of `lf_nn::cconv_forward_generic_cpu` (the paper's options: no ψ) for
/// upstream `G [N_out, C_out]`: `∂L/∂bias = Σ_i G_i`,
/// `∂L/∂W[s, c, o] = Σ_e Σ_k w_k·a_e·f_j[c]·G_i[o]` and
/// `∂L/∂f_j[c] = Σ_{e: j} a_e Σ_k w_k Σ_o W[s_k, c, o]·G_i[o]`.
pub fn conv_backward_generic_cpu<T: Real>(
    opts: &CConvOptions,
    inp_pos: &[[T; 3]],
    inp_feat: &[T],
    out_pos: &[[T; 3]],
    csr: &Csr,
    kernel: &[T],
    upstream: &[T],
) -> ConvParamGrads<T> {
    assert!(!opts.normalize, "the paper's convs do not normalise");
    let (cin, cout) = (opts.in_channels, opts.out_channels);
    assert_eq!(kernel.len(), opts.column_len() * cout);
    assert_eq!(inp_feat.len(), inp_pos.len() * cin);
    assert_eq!(upstream.len(), out_pos.len() * cout);
    let ex = Extent::<T>::new(opts.extent);
    let mut gk = vec![T::zero(); kernel.len()];
    let mut gb = vec![T::zero(); cout];
    let mut gf = vec![T::zero(); inp_feat.len()];
    for (i, &y) in out_pos.iter().enumerate() {
        let g = &upstream[i * cout..][..cout];
        for (b, &gi) in gb.iter_mut().zip(g) {
            *b = *b + gi;
        }
        for &j in csr.neighbors(i) {
            let j = j as usize;
            let jet = pair_jet(opts, &ex, inp_pos[j], y);
            let pairs = interpolate_jet(jet.u.map(|c| c.v), opts);
            let a = jet.a.v;
            for k in 0..pairs.n {
                let s = pairs.s[k] as usize;
                let wa = pairs.w[k] * a;
                for c in 0..cin {
                    let f = inp_feat[j * cin + c];
                    let row = (s * cin + c) * cout;
                    let mut acc = T::zero();
                    for o in 0..cout {
                        gk[row + o] = gk[row + o] + (wa * f) * g[o];
                        acc = acc + kernel[row + o] * g[o];
                    }
                    gf[j * cin + c] = gf[j * cin + c] + wa * acc;
                }
            }
        }
    }
    ConvParamGrads {
        kernel: gk,
        bias: gb,
        features: gf,
    }
}

/// `y = x·Wᵀ + b` for `x [rows, cin]`, `W [cout, cin]` (torch `Linear`).
pub fn dense_generic_cpu<T: Real>(x: &[T], w: &[T], b: &[T], cin: usize, cout: usize) -> Vec<T> {
    let rows = x.len() / cin;
    let mut y = vec![T::zero(); rows * cout];
    for r in 0..rows {
        for o in 0..cout {
            let mut acc = T::zero();
            for c in 0..cin {
                acc = acc + x[r * cin + c] * w[o * cin + c];
            }
            y[r * cout + o] = acc + b[o];
        }
    }
    y
}

/// The backward of [`dense_generic_cpu`] for upstream `G [rows, cout]`:
/// `∂L/∂W = Gᵀ·x`, `∂L/∂b = Σ_rows G`, `∂L/∂x = G·W`.
pub fn dense_backward_generic_cpu<T: Real>(
    x: &[T],
    w: &[T],
    upstream: &[T],
    cin: usize,
    cout: usize,
) -> ConvParamGrads<T> {
    let rows = x.len() / cin;
    let mut gw = vec![T::zero(); cout * cin];
    let mut gb = vec![T::zero(); cout];
    let mut gx = vec![T::zero(); rows * cin];
    for r in 0..rows {
        for o in 0..cout {
            let g = upstream[r * cout + o];
            gb[o] = gb[o] + g;
            for c in 0..cin {
                gw[o * cin + c] = gw[o * cin + c] + g * x[r * cin + c];
                gx[r * cin + c] = gx[r * cin + c] + g * w[o * cin + c];
            }
        }
    }
    ConvParamGrads {
        kernel: gw,
        bias: gb,
        features: gx,
    }
}
