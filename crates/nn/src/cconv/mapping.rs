//! One neighbour's geometry (docs/design/cconv.md, "Coordinate mappings" to "Window and
//! normalisation"): relative position → unit cube (ball_to_cube maps) → continuous filter
//! coordinates → interpolation pairs `(s_k, w_k)`; and the windows (poly6, peak). Float operation
//! order follows Open3D's CPU op literally; the WGSL in `shaders/cconv_columns.wgsl`
//! mirrors every function here.

use super::{CConvOptions, CoordinateMapping, Interpolation};

/// `fl(4/π)` as Open3D rounds the double constant.
pub const C4PI: f32 = (4.0f64 / std::f64::consts::PI) as f32;
/// Degenerate-radius threshold of the CPU volume-preserving map (CUDA uses 1e-8).
pub const EPS_VOLUME: f32 = 1e-12;
/// Degenerate threshold of the radial map (CPU and CUDA alike).
pub const EPS_RADIAL: f32 = 1e-8;

/// Scalars derived once from the extent, in the op's own f32 order.
#[derive(Clone, Copy, Debug)]
pub struct ExtentScalars {
    /// `fl(1/extent)`.
    pub inv_e: f32,
    /// `fl(2·inv_e)`: the ball_to_cube scaling (not `1/(extent/2)`).
    pub scale2: f32,
    /// Search radius `fl(0.5·extent)` and `fl(r·r)`, the window's divisor.
    pub radius: f32,
    pub rr: f32,
}

impl ExtentScalars {
    pub fn new(extent: f32) -> Self {
        let inv_e = 1.0 / extent;
        let radius = 0.5 * extent;
        Self {
            inv_e,
            scale2: 2.0 * inv_e,
            radius,
            rr: radius * radius,
        }
    }
}

fn copysign(m: f32, s: f32) -> f32 {
    m.copysign(s)
}

/// Stage A (sphere → cylinder, axis z), stage B (cylinder → cube) and stage C (×0.5).
pub fn ball_to_cube_volume_preserving(p: [f32; 3]) -> [f32; 3] {
    let [mut x, mut y, mut z] = p;
    // Stage A.
    let sq = (x * x + y * y) + z * z;
    let n = sq.sqrt();
    if sq < EPS_VOLUME {
        x = 0.0;
        y = 0.0;
        z = 0.0;
    } else if (1.25 * z) * z > x * x + y * y {
        let s = ((3.0 * n) / (n + z.abs())).sqrt();
        x *= s;
        y *= s;
        z = copysign(n, z);
    } else {
        let s = n / (x * x + y * y).sqrt();
        x *= s;
        y *= s;
        z *= 1.5;
    }
    // Stage B: z untouched.
    let sq = x * x + y * y;
    if sq < EPS_VOLUME {
        x = 0.0;
        y = 0.0;
    } else {
        let m = sq.sqrt();
        if y.abs() <= x.abs() {
            let t = copysign(m, x);
            y = (t * C4PI) * (y / x).atan();
            x = t;
        } else {
            let t = copysign(m, y);
            x = (t * C4PI) * (x / y).atan();
            y = t;
        }
    }
    // Stage C.
    [0.5 * x, 0.5 * y, 0.5 * z]
}

/// Stretches each ray so the unit sphere lands on [−0.5, 0.5]³.
pub fn ball_to_cube_radial(p: [f32; 3]) -> [f32; 3] {
    let [x, y, z] = p;
    let r = (x * x + y * y + z * z).sqrt();
    let m = x.abs().max(y.abs()).max(z.abs());
    if m < EPS_RADIAL {
        return [0.0; 3];
    }
    let g = (0.5 * r) / m;
    [x * g, y * g, z * g]
}

/// `d = inp − out` → point in [−0.5, 0.5]³ (inside the filter's support).
pub fn map_to_cube(mapping: CoordinateMapping, d: [f32; 3], ex: &ExtentScalars) -> [f32; 3] {
    match mapping {
        CoordinateMapping::BallToCubeVolumePreserving => {
            ball_to_cube_volume_preserving(d.map(|v| v * ex.scale2))
        }
        CoordinateMapping::BallToCubeRadial => ball_to_cube_radial(d.map(|v| v * ex.scale2)),
        CoordinateMapping::Identity => d.map(|v| v * ex.inv_e),
    }
}

/// Cube point → continuous filter coordinates `u` per axis (x uses K_w, y K_h, z K_d).
pub fn filter_coordinates(p: [f32; 3], opts: &CConvOptions) -> [f32; 3] {
    let k = opts.filter_size_xyz();
    let mut u = [0.0f32; 3];
    for a in 0..3 {
        let ka = k[a] as f32;
        u[a] = if opts.align_corners {
            (p[a] + 0.5) * (ka - 1.0)
        } else {
            let mut v = p[a] * ka + opts.offset[a] + (k[a] / 2) as f32;
            if k[a].is_multiple_of(2) {
                v -= 0.5;
            }
            v
        };
    }
    u
}

/// Up to 8 `(flat spatial index s, weight w_k)` pairs, in the op's order `k = 0..7`
/// (bit 0 → x, bit 1 → y, bit 2 → z). `n` says how many are live (8 or 1).
pub struct Pairs {
    pub s: [u32; 8],
    pub w: [f32; 8],
    pub n: usize,
}

/// Round half away from zero (C `roundf`, Eigen `round`).
pub fn round_half_away(v: f32) -> f32 {
    v.round()
}

pub fn interpolate(u: [f32; 3], opts: &CConvOptions) -> Pairs {
    let k = opts.filter_size_xyz();
    let flat = |ix: i32, iy: i32, iz: i32| {
        ((iz as u32 * k[1] as u32) + iy as u32) * k[0] as u32 + ix as u32
    };
    let mut out = Pairs {
        s: [0; 8],
        w: [0.0; 8],
        n: 8,
    };
    match opts.interpolation {
        Interpolation::NearestNeighbor => {
            let i: [i32; 3] =
                std::array::from_fn(|a| (round_half_away(u[a]) as i32).clamp(0, k[a] as i32 - 1));
            out.s[0] = flat(i[0], i[1], i[2]);
            out.w[0] = 1.0;
            out.n = 1;
        }
        Interpolation::Linear => {
            let mut i0 = [0i32; 3];
            let mut i1 = [0i32; 3];
            let mut f = [0.0f32; 3];
            for a in 0..3 {
                let km = k[a] as i32 - 1;
                // `as i32` truncates toward zero, as the op's int cast does.
                i0[a] = (u[a] as i32).clamp(0, km);
                i1[a] = (i0[a] + 1).clamp(0, km);
                f[a] = (u[a] - i0[a] as f32).clamp(0.0, 1.0);
            }
            for c in 0..8 {
                let (bx, by, bz) = (c & 1 != 0, c & 2 != 0, c & 4 != 0);
                let wx = if bx { f[0] } else { 1.0 - f[0] };
                let wy = if by { f[1] } else { 1.0 - f[1] };
                let wz = if bz { f[2] } else { 1.0 - f[2] };
                out.w[c] = (wx * wy) * wz;
                out.s[c] = flat(
                    if bx { i1[0] } else { i0[0] },
                    if by { i1[1] } else { i0[1] },
                    if bz { i1[2] } else { i0[2] },
                );
            }
        }
        Interpolation::LinearBorder => {
            let mut i0 = [0i32; 3];
            let mut f = [0.0f32; 3];
            for a in 0..3 {
                let fl = u[a].floor();
                i0[a] = fl as i32;
                f[a] = u[a] - fl;
            }
            for c in 0..8 {
                let b = [c & 1 != 0, c & 2 != 0, c & 4 != 0];
                let idx: [i32; 3] = std::array::from_fn(|a| i0[a] + b[a] as i32);
                let inside = (0..3).all(|a| idx[a] >= 0 && idx[a] < k[a] as i32);
                if inside {
                    let wa: [f32; 3] =
                        std::array::from_fn(|a| if b[a] { f[a] } else { 1.0 - f[a] });
                    out.w[c] = (wa[0] * wa[1]) * wa[2];
                    out.s[c] = flat(idx[0], idx[1], idx[2]);
                }
            }
        }
    }
    out
}

/// poly6 window on the squared distance δ: `clamp((1 − δ/rr)³, 0, 1)`, cube as `(t·t)·t`.
pub fn poly6(delta: f32, rr: f32) -> f32 {
    let t = 1.0 - delta / rr;
    ((t * t) * t).clamp(0.0, 1.0)
}

/// DMCF's peak window on the squared distance δ (docs/design/dmcf.md, "ASCC layer"):
/// with `q = δ/rr`, `(1 − 2·√q) + q` = (1 − √q)², unclamped (q ≤ 1 for neighbours), in
/// the reference's order (`s = sqrt(q); 1 − 2·s + q`).
pub fn peak(delta: f32, rr: f32) -> f32 {
    let q = delta / rr;
    (1.0 - 2.0 * q.sqrt()) + q
}
