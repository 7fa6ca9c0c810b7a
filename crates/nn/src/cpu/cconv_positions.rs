//! CPU twins of the CConv position gradients (docs/design/cconv.md, "Position
//! gradients"): for the scalar loss `L = Σ out·G`, the derivative w.r.t. the input points'
//! positions and the output points' positions, through the relative position, the
//! ball-to-cube mapping, the interpolation weights and the window (and ψ when
//! normalising), with the neighbour lists held fixed.
//!
//! Generic over [`Real`] (f32 and f64): the f32 instance sums in the order of
//! `shaders/cconv_grad_pos_pairs.wgsl` and `shaders/cconv_grad_pos_gather.wgsl`, the
//! f64 instance is the same function in double precision for finite differences
//! (evaluated on the f32 options' constants, so it is the same map, but for 4/π, exact in
//! f64 so that the map is continuous: [`Real::four_over_pi`]). The derivatives are
//! forward-mode duals ([`D`]) carried through the forward's own operations, so every
//! branch of the mapping has its exact derivative.
//!
//! Stages (and their WGSL):
//! 1. [`cconv_position_pairs_cpu`] (`cconv_grad_pos_pairs.wgsl`): per forward pair e
//!    (output i, input j), `v_e = ∂L/∂d_e` with `d_e = x_j − y_i`;
//! 2. [`cconv_position_gather_cpu`] (`cconv_grad_pos_gather.wgsl`, `outputs`, `inputs`):
//!    `∂L/∂y_i = −Σ_{e ∈ row i} v_e` along the forward lists and
//!    `∂L/∂x_j = Σ_{e ∈ inverted row j} v_e` along the inverted lists (ascending i), both
//!    sequential sums from 0 in list order, so no atomics and the same bits every run.

use std::fmt::Debug;
use std::ops::{Add, Div, Mul, Neg, Sub};

use lf_grid::{Csr, TransposedCsr};

use crate::cconv::mapping::{C4PI, EPS_RADIAL, EPS_VOLUME, ExtentScalars};
use crate::cconv::{CConvOptions, CoordinateMapping, Interpolation, Window};

/// The float types the position-gradient twins run in.
pub trait Real:
    Copy
    + PartialOrd
    + Debug
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    fn of(v: f32) -> Self;
    fn to_f64(self) -> f64;
    fn sqrt(self) -> Self;
    fn atan(self) -> Self;
    fn floor(self) -> Self;
    /// Truncation toward zero to an integer (the op's int cast).
    fn trunc_i32(self) -> i32;
    /// Rounding half away from zero to an integer.
    fn round_i32(self) -> i32;
    fn is_sign_negative(self) -> bool;
    /// `4/π` of the volume-preserving map's square stage: the op's `fl(4/π)` in f32, but
    /// 4/π in f64, so that the f64 map is continuous where the stage switches branch
    /// (`|x| = |y|`, the square's diagonals). With the f32 constant both branches differ
    /// there by one rounding of 4/π (2.7e-8 of a cell coordinate); DMCF's lattices have
    /// node pairs on those diagonals exactly, whose rounding residues then flip the
    /// branch under any perturbation, which finite differences in f64 would see.
    fn four_over_pi() -> Self;
    fn zero() -> Self {
        Self::of(0.0)
    }
    fn one() -> Self {
        Self::of(1.0)
    }
    fn abs(self) -> Self {
        if self < Self::zero() { -self } else { self }
    }
}

macro_rules! real {
    ($t:ty, $four_over_pi:expr) => {
        impl Real for $t {
            fn four_over_pi() -> Self {
                $four_over_pi
            }
            fn of(v: f32) -> Self {
                v as $t
            }
            fn to_f64(self) -> f64 {
                self as f64
            }
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            fn atan(self) -> Self {
                <$t>::atan(self)
            }
            fn floor(self) -> Self {
                <$t>::floor(self)
            }
            fn trunc_i32(self) -> i32 {
                self as i32
            }
            fn round_i32(self) -> i32 {
                <$t>::round(self) as i32
            }
            fn is_sign_negative(self) -> bool {
                <$t>::is_sign_negative(self)
            }
        }
    };
}
real!(f32, C4PI);
real!(f64, 4.0 / std::f64::consts::PI);

/// A value and its gradient w.r.t. the relative position `d` (forward-mode dual). Each
/// operation computes the value exactly as the forward does and the gradient in a fixed
/// order the WGSL copies (`shaders/cconv_grad_pos_pairs.wgsl`, `struct D`).
#[derive(Clone, Copy, Debug)]
pub struct D<T> {
    pub v: T,
    pub g: [T; 3],
}

impl<T: Real> D<T> {
    pub fn c(v: T) -> Self {
        Self {
            v,
            g: [T::zero(); 3],
        }
    }
    fn seed(v: T, axis: usize) -> Self {
        let mut g = [T::zero(); 3];
        g[axis] = T::one();
        Self { v, g }
    }
    fn add(self, o: Self) -> Self {
        Self {
            v: self.v + o.v,
            g: std::array::from_fn(|i| self.g[i] + o.g[i]),
        }
    }
    fn sub(self, o: Self) -> Self {
        Self {
            v: self.v - o.v,
            g: std::array::from_fn(|i| self.g[i] - o.g[i]),
        }
    }
    fn add_c(self, k: T) -> Self {
        Self {
            v: self.v + k,
            g: self.g,
        }
    }
    fn mul(self, o: Self) -> Self {
        Self {
            v: self.v * o.v,
            g: std::array::from_fn(|i| self.g[i] * o.v + self.v * o.g[i]),
        }
    }
    /// `self·k`, value `v·k`.
    fn scale(self, k: T) -> Self {
        Self {
            v: self.v * k,
            g: self.g.map(|g| g * k),
        }
    }
    fn div(self, o: Self) -> Self {
        let v = self.v / o.v;
        Self {
            v,
            g: std::array::from_fn(|i| (self.g[i] - v * o.g[i]) / o.v),
        }
    }
    fn div_c(self, k: T) -> Self {
        Self {
            v: self.v / k,
            g: self.g.map(|g| g / k),
        }
    }
    fn sqrt(self) -> Self {
        let v = self.v.sqrt();
        Self {
            v,
            g: self.g.map(|g| g / (v + v)),
        }
    }
    fn atan(self) -> Self {
        let den = T::one() + self.v * self.v;
        Self {
            v: self.v.atan(),
            g: self.g.map(|g| g / den),
        }
    }
    fn neg(self) -> Self {
        Self {
            v: -self.v,
            g: self.g.map(|g| -g),
        }
    }
    fn abs(self) -> Self {
        if self.v < T::zero() { self.neg() } else { self }
    }
    /// `copysign(m, s)` for `m ≥ 0` (by the sign bit of s, as the op's copysign).
    fn copysign(self, s: T) -> Self {
        if s.is_sign_negative() {
            self.neg()
        } else {
            self
        }
    }
}

/// [`ExtentScalars`] in `T` (the f32 values, so the f64 twin maps the same way).
#[derive(Clone, Copy, Debug)]
pub struct Extent<T> {
    pub inv_e: T,
    pub scale2: T,
    pub rr: T,
}

impl<T: Real> Extent<T> {
    pub fn new(extent: f32) -> Self {
        let ex = ExtentScalars::new(extent);
        Self {
            inv_e: T::of(ex.inv_e),
            scale2: T::of(ex.scale2),
            rr: T::of(ex.rr),
        }
    }
}

fn volume_preserving<T: Real>(p: [D<T>; 3]) -> [D<T>; 3] {
    let [mut x, mut y, mut z] = p;
    let zero = D::c(T::zero());
    let eps = T::of(EPS_VOLUME);
    // Stage A, sphere → cylinder.
    let sq = (x.mul(x).add(y.mul(y))).add(z.mul(z));
    let n = sq.sqrt();
    if sq.v < eps {
        x = zero;
        y = zero;
        z = zero;
    } else if (T::of(1.25) * z.v) * z.v > x.v * x.v + y.v * y.v {
        let s = (n.scale(T::of(3.0)).div(n.add(z.abs()))).sqrt();
        x = x.mul(s);
        y = y.mul(s);
        z = n.copysign(z.v);
    } else {
        let s = n.div(x.mul(x).add(y.mul(y)).sqrt());
        x = x.mul(s);
        y = y.mul(s);
        z = z.scale(T::of(1.5));
    }
    // Stage B, cylinder → cube; z untouched.
    let sq = x.mul(x).add(y.mul(y));
    if sq.v < eps {
        x = zero;
        y = zero;
    } else {
        let m = sq.sqrt();
        if y.v.abs() <= x.v.abs() {
            let t = m.copysign(x.v);
            y = t.scale(T::four_over_pi()).mul(y.div(x).atan());
            x = t;
        } else {
            let t = m.copysign(y.v);
            x = t.scale(T::four_over_pi()).mul(x.div(y).atan());
            y = t;
        }
    }
    // Stage C.
    [x, y, z].map(|c| c.scale(T::of(0.5)))
}

fn radial<T: Real>(p: [D<T>; 3]) -> [D<T>; 3] {
    let [x, y, z] = p;
    let r = x.mul(x).add(y.mul(y)).add(z.mul(z)).sqrt();
    // max(|x|, |y|, |z|), the first of equal magnitudes.
    let mut m = x.abs();
    if y.v.abs() > m.v {
        m = y.abs();
    }
    if z.v.abs() > m.v {
        m = z.abs();
    }
    if m.v < T::of(EPS_RADIAL) {
        return [D::c(T::zero()); 3];
    }
    let g = r.scale(T::of(0.5)).div(m);
    [x.mul(g), y.mul(g), z.mul(g)]
}

/// One pair's window importance and filter coordinates with their gradients w.r.t. `d`.
#[derive(Clone, Copy, Debug)]
pub struct PairJet<T> {
    /// `a_ij` (1 without a window) and `∂a/∂d`.
    pub a: D<T>,
    /// Continuous filter coordinates `u` (x, y, z) and `∂u_axis/∂d`.
    pub u: [D<T>; 3],
}

/// The window of a pair at relative position `d` (value as the forward, gradient
/// `∂a/∂d`): poly6's gradient is zero where the clamp holds; the peak window's is taken
/// as zero at `d = 0`, where the cone `(1 − |d|/r)²` has none.
pub fn window_jet<T: Real>(window: Option<Window>, d: [D<T>; 3], rr: T) -> D<T> {
    let Some(w) = window else {
        return D::c(T::one());
    };
    let delta = d[0].mul(d[0]).add(d[1].mul(d[1])).add(d[2].mul(d[2]));
    match w {
        Window::Poly6 => {
            let t = D::c(T::one()).sub(delta.div_c(rr));
            let a = t.mul(t).mul(t);
            if a.v < T::zero() {
                D::c(T::zero())
            } else if a.v > T::one() {
                D::c(T::one())
            } else {
                a
            }
        }
        Window::Peak => {
            let q = delta.div_c(rr);
            if q.v == T::zero() {
                return D::c(T::one());
            }
            D::c(T::one()).sub(q.sqrt().scale(T::of(2.0))).add(q)
        }
    }
}

/// The forward's geometry of output point `y` and neighbour `x` (input minus output),
/// with gradients w.r.t. `d = x − y`.
pub fn pair_jet<T: Real>(opts: &CConvOptions, ex: &Extent<T>, x: [T; 3], y: [T; 3]) -> PairJet<T> {
    let d: [D<T>; 3] = std::array::from_fn(|a| D::seed(x[a] - y[a], a));
    let a = window_jet(opts.window, d, ex.rr);
    let p = match opts.coordinate_mapping {
        CoordinateMapping::BallToCubeVolumePreserving => {
            volume_preserving(d.map(|c| c.scale(ex.scale2)))
        }
        CoordinateMapping::BallToCubeRadial => radial(d.map(|c| c.scale(ex.scale2))),
        CoordinateMapping::Identity => d.map(|c| c.scale(ex.inv_e)),
    };
    let k = opts.filter_size_xyz();
    let u = std::array::from_fn(|ax| {
        let ka = T::of(k[ax] as f32);
        if opts.align_corners {
            p[ax].add_c(T::of(0.5)).scale(ka - T::one())
        } else {
            let mut v = p[ax]
                .scale(ka)
                .add_c(T::of(opts.offset[ax]))
                .add_c(T::of((k[ax] / 2) as f32));
            if k[ax].is_multiple_of(2) {
                v = v.add_c(T::of(-0.5));
            }
            v
        }
    });
    PairJet { a, u }
}

/// Interpolation pairs with the weights' gradients w.r.t. `u`: `dw[k][axis]`. The
/// weights are as the forward's (`mapping::interpolate`); a clamped fraction
/// (linear outside `[0, 1]`) and nearest_neighbor's constant weight have gradient 0.
pub struct PairsJet<T> {
    pub s: [u32; 8],
    pub w: [T; 8],
    pub dw: [[T; 3]; 8],
    pub n: usize,
}

pub fn interpolate_jet<T: Real>(u: [T; 3], opts: &CConvOptions) -> PairsJet<T> {
    let k = opts.filter_size_xyz();
    let flat = |ix: i32, iy: i32, iz: i32| {
        ((iz as u32 * k[1] as u32) + iy as u32) * k[0] as u32 + ix as u32
    };
    let mut out = PairsJet {
        s: [0; 8],
        w: [T::zero(); 8],
        dw: [[T::zero(); 3]; 8],
        n: 8,
    };
    let (zero, one) = (T::zero(), T::one());
    match opts.interpolation {
        Interpolation::NearestNeighbor => {
            let i: [i32; 3] = std::array::from_fn(|a| u[a].round_i32().clamp(0, k[a] as i32 - 1));
            out.s[0] = flat(i[0], i[1], i[2]);
            out.w[0] = one;
            out.n = 1;
        }
        Interpolation::Linear | Interpolation::LinearBorder => {
            let border = opts.interpolation == Interpolation::LinearBorder;
            let mut i0 = [0i32; 3];
            let mut i1 = [0i32; 3];
            let mut f = [zero; 3];
            let mut df = [zero; 3];
            for a in 0..3 {
                let km = k[a] as i32 - 1;
                if border {
                    let fl = u[a].floor();
                    i0[a] = fl.trunc_i32();
                    i1[a] = i0[a] + 1;
                    f[a] = u[a] - fl;
                    df[a] = one;
                } else {
                    i0[a] = u[a].trunc_i32().clamp(0, km);
                    i1[a] = (i0[a] + 1).clamp(0, km);
                    let raw = u[a] - T::of(i0[a] as f32);
                    let clamped = raw < zero || raw > one;
                    f[a] = if raw < zero {
                        zero
                    } else if raw > one {
                        one
                    } else {
                        raw
                    };
                    df[a] = if clamped { zero } else { one };
                }
            }
            for c in 0..8 {
                let b = [c & 1 != 0, c & 2 != 0, c & 4 != 0];
                let idx: [i32; 3] = std::array::from_fn(|a| if b[a] { i1[a] } else { i0[a] });
                if border && !(0..3).all(|a| idx[a] >= 0 && idx[a] < k[a] as i32) {
                    continue;
                }
                let wa: [T; 3] = std::array::from_fn(|a| if b[a] { f[a] } else { one - f[a] });
                let da: [T; 3] = std::array::from_fn(|a| if b[a] { df[a] } else { -df[a] });
                out.w[c] = (wa[0] * wa[1]) * wa[2];
                out.dw[c] = [
                    (da[0] * wa[1]) * wa[2],
                    (wa[0] * da[1]) * wa[2],
                    (wa[0] * wa[1]) * da[2],
                ];
                out.s[c] = flat(idx[0], idx[1], idx[2]);
            }
        }
    }
    out
}

/// ψ_i as the forward sums it (window importances in list order, else the count).
fn psi<T: Real>(opts: &CConvOptions, ex: &Extent<T>, inp: &[[T; 3]], y: [T; 3], nbrs: &[u32]) -> T {
    if opts.window.is_some() {
        let mut psi = T::zero();
        for &j in nbrs {
            psi = psi + pair_jet(opts, ex, inp[j as usize], y).a.v;
        }
        psi
    } else {
        T::of(nbrs.len() as f32)
    }
}

/// `H[s] = Σ_c f[c]·(Σ_o W[s, c, o]·g[o])`: inner sum over o, outer over c, ascending.
fn cell_value<T: Real>(kernel: &[T], s: usize, f: &[T], g: &[T], cout: usize) -> T {
    let cin = f.len();
    let mut acc = T::zero();
    for (c, &fc) in f.iter().enumerate() {
        let w = &kernel[(s * cin + c) * cout..][..cout];
        let mut inner = T::zero();
        for (&wo, &go) in w.iter().zip(g) {
            inner = inner + wo * go;
        }
        acc = acc + fc * inner;
    }
    acc
}

/// `cconv_grad_pos_transform.wgsl`: `U_i[s, c] = Σ_o W[s, c, o]·G_i[o]` (o ascending from
/// 0), `[N_out, cells, C_in]`, the inner sums of [`cconv_position_pairs_cpu`]'s cells
/// formed once per output point (without normalisation, where `G'` is `G`).
pub fn cconv_position_transform_cpu<T: Real>(
    opts: &CConvOptions,
    kernel: &[T],
    upstream: &[T],
) -> Vec<T> {
    let (cin, cout, cells) = (opts.in_channels, opts.out_channels, opts.cells());
    assert!(
        !opts.normalize,
        "the transform is of the unnormalised upstream"
    );
    assert_eq!(kernel.len(), cells * cin * cout);
    let n_out = upstream.len() / cout;
    let mut u = vec![T::zero(); n_out * cells * cin];
    for i in 0..n_out {
        let g = &upstream[i * cout..][..cout];
        for sc in 0..cells * cin {
            let w = &kernel[sc * cout..][..cout];
            let mut inner = T::zero();
            for (&wo, &go) in w.iter().zip(g) {
                inner = inner + wo * go;
            }
            u[i * cells * cin + sc] = inner;
        }
    }
    u
}

/// Stage 1: per forward pair e, `v_e = ∂L/∂d_e` (`[n_pairs]`, forward CSR order):
///
/// `v_e = (h_e·∇a_e + a_e·J_uᵀ·Σ_k ∇_u w_k·H_e[s_k]) − β_i·∇a_e`,
///
/// with `G'_i = G_i/ψ_i` (normalising, ψ_i ≠ 0) else `G_i`, `H_e[s] = f_jᵀ·W[s]·G'_i`,
/// `h_e = Σ_k w_k·H_e[s_k]` and, only when normalising with a window (ψ_i ≠ 0),
/// `β_i = (Σ_e a_e·h_e)/ψ_i` (ψ's own dependence on the window).
pub fn cconv_position_pairs_cpu<T: Real>(
    opts: &CConvOptions,
    inp_pos: &[[T; 3]],
    inp_feat: &[T],
    out_pos: &[[T; 3]],
    csr: &Csr,
    kernel: &[T],
    upstream: &[T],
) -> Vec<[T; 3]> {
    let (cin, cout) = (opts.in_channels, opts.out_channels);
    assert_eq!(
        kernel.len(),
        opts.column_len() * cout,
        "kernel must be [K_d,K_h,K_w,C_in,C_out]"
    );
    assert_eq!(inp_feat.len(), inp_pos.len() * cin);
    assert_eq!(upstream.len(), out_pos.len() * cout);
    assert_eq!(csr.rows(), out_pos.len());
    let ex = Extent::<T>::new(opts.extent);
    let mut v = vec![[T::zero(); 3]; csr.index.len()];
    let mut g = vec![T::zero(); cout];
    for (i, &y) in out_pos.iter().enumerate() {
        let nbrs = csr.neighbors(i);
        let psi = if opts.normalize {
            psi(opts, &ex, inp_pos, y, nbrs)
        } else {
            T::zero()
        };
        let scaled = opts.normalize && psi != T::zero();
        for (go, &u) in g.iter_mut().zip(&upstream[i * cout..][..cout]) {
            *go = if scaled { u / psi } else { u };
        }
        let base = csr.row_splits[i] as usize;
        let mut lsum = T::zero();
        for (e, &j) in nbrs.iter().enumerate() {
            let jet = pair_jet(opts, &ex, inp_pos[j as usize], y);
            let u = jet.u.map(|c| c.v);
            let pairs = interpolate_jet(u, opts);
            let f = &inp_feat[j as usize * cin..][..cin];
            let mut h = T::zero();
            let mut gu = [T::zero(); 3];
            for k in 0..pairs.n {
                let hk = cell_value(kernel, pairs.s[k] as usize, f, &g, cout);
                h = h + pairs.w[k] * hk;
                for (a, gua) in gu.iter_mut().enumerate() {
                    *gua = *gua + pairs.dw[k][a] * hk;
                }
            }
            let a = jet.a;
            v[base + e] = std::array::from_fn(|b| {
                let gd = (gu[0] * jet.u[0].g[b] + gu[1] * jet.u[1].g[b]) + gu[2] * jet.u[2].g[b];
                h * a.g[b] + a.v * gd
            });
            lsum = lsum + a.v * h;
        }
        if scaled && opts.window.is_some() {
            let beta = lsum / psi;
            for (e, &j) in nbrs.iter().enumerate() {
                let da = window_jet(
                    opts.window,
                    std::array::from_fn(|a| D::seed(inp_pos[j as usize][a] - y[a], a)),
                    ex.rr,
                )
                .g;
                let ve = &mut v[base + e];
                for b in 0..3 {
                    ve[b] = ve[b] - beta * da[b];
                }
            }
        }
    }
    v
}

/// Stage 2: `g_out[i] = −Σ_{e ∈ row i} v_e` and `g_inp[j] = Σ_{(i, e) ∈ inverted row j} v_e`,
/// each a sequential sum from 0 in list order (the inverted lists ascend in i).
pub fn cconv_position_gather_cpu<T: Real>(
    csr: &Csr,
    transposed: &TransposedCsr,
    pair_grads: &[[T; 3]],
) -> PositionGrads<T> {
    let sum = |entries: &mut dyn Iterator<Item = usize>| {
        let mut acc = [T::zero(); 3];
        for e in entries {
            for b in 0..3 {
                acc[b] = acc[b] + pair_grads[e][b];
            }
        }
        acc
    };
    let out_positions = (0..csr.rows())
        .map(|i| {
            let r = csr.row_splits[i] as usize..csr.row_splits[i + 1] as usize;
            sum(&mut r.into_iter()).map(|c| -c)
        })
        .collect();
    let inp_positions = (0..transposed.rows())
        .map(|j| sum(&mut transposed.entries(j).map(|(_, e)| e as usize)))
        .collect();
    PositionGrads {
        inp_positions,
        out_positions,
    }
}

/// `∂L/∂x` `[N_in, 3]` and `∂L/∂y` `[N_out, 3]` of `L = Σ out·G`.
#[derive(Clone, Debug, PartialEq)]
pub struct PositionGrads<T> {
    pub inp_positions: Vec<[T; 3]>,
    pub out_positions: Vec<[T; 3]>,
}

/// The position gradients of one CConv layer for upstream `G [N_out, C_out]` (both
/// stages, the inverted lists from [`lf_grid::transpose_csr_cpu`]). Every option the
/// forward supports has one (docs/design/cconv.md, "Position gradients").
pub fn cconv_grad_positions_cpu<T: Real>(
    opts: &CConvOptions,
    inp_pos: &[[T; 3]],
    inp_feat: &[T],
    out_pos: &[[T; 3]],
    csr: &Csr,
    kernel: &[T],
    upstream: &[T],
) -> PositionGrads<T> {
    let v = cconv_position_pairs_cpu(opts, inp_pos, inp_feat, out_pos, csr, kernel, upstream);
    let t = lf_grid::transpose_csr_cpu(csr, inp_pos.len());
    cconv_position_gather_cpu(csr, &t, &v)
}

/// The forward in `T` (bias included), the function [`cconv_grad_positions_cpu`]
/// differentiates: `out_i = (Σ_j a_ij Σ_k w_k Σ_c W[s_k, c, :]·f_j[c]) / ψ_i^[normalize] + b`,
/// on the same geometry. In f64 it is what the finite differences evaluate.
pub fn cconv_forward_generic_cpu<T: Real>(
    opts: &CConvOptions,
    inp_pos: &[[T; 3]],
    inp_feat: &[T],
    out_pos: &[[T; 3]],
    csr: &Csr,
    kernel: &[T],
    bias: &[T],
) -> Vec<T> {
    let (cin, cout) = (opts.in_channels, opts.out_channels);
    assert_eq!(kernel.len(), opts.column_len() * cout);
    let ex = Extent::<T>::new(opts.extent);
    let mut out = vec![T::zero(); out_pos.len() * cout];
    for (i, &y) in out_pos.iter().enumerate() {
        let row = &mut out[i * cout..][..cout];
        let mut psi = T::zero();
        for &j in csr.neighbors(i) {
            let jet = pair_jet(opts, &ex, inp_pos[j as usize], y);
            psi = psi + jet.a.v;
            let pairs = interpolate_jet(jet.u.map(|c| c.v), opts);
            let f = &inp_feat[j as usize * cin..][..cin];
            for k in 0..pairs.n {
                let s = pairs.s[k] as usize;
                for (o, r) in row.iter_mut().enumerate() {
                    let mut acc = T::zero();
                    for (c, &fc) in f.iter().enumerate() {
                        acc = acc + kernel[(s * cin + c) * cout + o] * fc;
                    }
                    *r = *r + pairs.w[k] * (jet.a.v * acc);
                }
            }
        }
        if opts.normalize {
            let psi = if opts.window.is_some() {
                psi
            } else {
                T::of(csr.neighbors(i).len() as f32)
            };
            if psi != T::zero() {
                row.iter_mut().for_each(|r| *r = *r / psi);
            }
        }
        for (r, &b) in row.iter_mut().zip(bias) {
            *r = *r + b;
        }
    }
    out
}
