//! The *contain* task's obstacle: a cup standing on the container's floor, the surface of
//! revolution of a profile of `J` joints (heights fixed by the file, radii the
//! parameters) about a vertical axis, open at the top; its bottom is the floor. Sampled
//! as rings of boundary points about `spacing` apart along the profile and around the
//! axis, with normals pointing into the cup. The points and normals are differentiable in
//! the radii: [`CupSamples::pullback`] turns `∂L/∂(points)` and `∂L/∂(normals)` into
//! `∂L/∂radii`.
//!
//! The lattice (rings per segment, points per ring) follows the radii, so the density of
//! the points stays that of the container's walls at every design; the gradient is the
//! one of the sampling with the lattice held fixed (the counts change by whole points
//! where a segment or a ring crosses a multiple of the spacing).

use lf_scene::Mesh;

/// The cup's axis `(x, z)`, and its joints' absolute heights (y, strictly increasing,
/// the first on the floor).
#[derive(Clone, Debug, PartialEq)]
pub struct Cup {
    pub center: [f32; 2],
    pub heights: Vec<f32>,
}

/// One sampled point's dependence on the radii: the segment `j` (joints `j`, `j + 1`),
/// the profile parameter `t` (the ring's radius is `(1 − t) r_j + t r_{j+1}`), the
/// point's angle, and the profile normal `(n_ρ, n_y)` with the length of its
/// unnormalised form `m = (−Δy, Δr)`.
#[derive(Clone, Debug)]
pub(super) struct CupDep {
    seg: usize,
    t: f64,
    cos: f64,
    sin: f64,
    n2: [f64; 2],
    m_len: f64,
}

/// The cup's boundary points and normals at given radii, with what their gradient needs.
pub struct CupSamples {
    pub points: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    deps: Vec<CupDep>,
}

/// Points around a mesh ring of the OBJ.
const MESH_SEGMENTS: usize = 48;

impl Cup {
    pub fn joints(&self) -> usize {
        self.heights.len()
    }

    /// Samples the surface at `radii` (one per joint) on rings about `spacing` apart.
    pub fn sample(&self, radii: &[f32], spacing: f32) -> CupSamples {
        let r: Vec<f64> = radii.iter().map(|&v| v as f64).collect();
        let (p, n, deps) = self.sample64(&r, spacing);
        CupSamples {
            points: p.iter().map(|p| p.map(|c| c as f32)).collect(),
            normals: n.iter().map(|p| p.map(|c| c as f32)).collect(),
            deps,
        }
    }

    /// [`Self::sample`] in f64: points, normals, dependences. Segment `j` has
    /// `n_j = max(1, round(L_j / spacing))` rings at `t = k / n_j` (k from 0, from 1 on
    /// the lowest segment, whose first ring would lie on the floor's points; the last
    /// segment adds the rim, t = 1); a ring of radius ρ has `max(6, round(2πρ / spacing))`
    /// points, every other ring turned by half a point.
    #[allow(clippy::type_complexity)]
    pub(super) fn sample64(
        &self,
        radii: &[f64],
        spacing: f32,
    ) -> (Vec<[f64; 3]>, Vec<[f64; 3]>, Vec<CupDep>) {
        let j_n = self.joints();
        assert_eq!(radii.len(), j_n, "a radius per joint");
        let s = spacing as f64;
        let (cx, cz) = (self.center[0] as f64, self.center[1] as f64);
        let (mut points, mut normals, mut deps) = (vec![], vec![], vec![]);
        let mut ring = 0usize;
        for j in 0..j_n - 1 {
            let (r0, r1) = (radii[j], radii[j + 1]);
            let (y0, y1) = (self.heights[j] as f64, self.heights[j + 1] as f64);
            let (dr, dy) = (r1 - r0, y1 - y0);
            let m_len = (dr * dr + dy * dy).sqrt();
            let n2 = [-dy / m_len, dr / m_len];
            let n_rings = ((m_len / s).round() as usize).max(1);
            let first = usize::from(j == 0);
            let last = if j == j_n - 2 { n_rings } else { n_rings - 1 };
            for k in first..=last {
                let t = k as f64 / n_rings as f64;
                let rho = (1.0 - t) * r0 + t * r1;
                let y = (1.0 - t) * y0 + t * y1;
                let count = ((std::f64::consts::TAU * rho / s).round() as usize).max(6);
                let phase = if ring % 2 == 1 { 0.5 } else { 0.0 };
                for m in 0..count {
                    let th = std::f64::consts::TAU * (m as f64 + phase) / count as f64;
                    let (sin, cos) = th.sin_cos();
                    points.push([cx + rho * cos, y, cz + rho * sin]);
                    normals.push([n2[0] * cos, n2[1], n2[0] * sin]);
                    deps.push(CupDep {
                        seg: j,
                        t,
                        cos,
                        sin,
                        n2,
                        m_len,
                    });
                }
                ring += 1;
            }
        }
        (points, normals, deps)
    }

    /// The surface as a mesh at `radii` (rings of [`MESH_SEGMENTS`] vertices at the
    /// joints), wound so that DLF's wall sampling (normals = −triangle normal) gives
    /// normals pointing into the cup.
    pub fn mesh(&self, radii: &[f32]) -> Mesh {
        let (cx, cz) = (self.center[0] as f64, self.center[1] as f64);
        let mut vertices = vec![];
        for (r, y) in radii.iter().zip(&self.heights) {
            for m in 0..MESH_SEGMENTS {
                let th = std::f64::consts::TAU * m as f64 / MESH_SEGMENTS as f64;
                vertices.push(glam::DVec3::new(
                    cx + *r as f64 * th.cos(),
                    *y as f64,
                    cz + *r as f64 * th.sin(),
                ));
            }
        }
        let mut triangles = vec![];
        let at = |j: usize, m: usize| (j * MESH_SEGMENTS + m % MESH_SEGMENTS) as u32;
        for j in 0..self.joints() - 1 {
            for m in 0..MESH_SEGMENTS {
                // (j, m) → (j, m+1) → (j+1, m+1) faces the axis; reversed faces out.
                let (a, b, c, d) = (at(j, m), at(j, m + 1), at(j + 1, m + 1), at(j + 1, m));
                triangles.push([a, c, b]);
                triangles.push([a, d, c]);
            }
        }
        Mesh {
            vertices,
            triangles,
        }
    }
}

impl CupSamples {
    /// `∂L/∂radii` from `∂L/∂points` and `∂L/∂normals`. A point is
    /// `(c_x + ρ cos θ, y, c_z + ρ sin θ)` with `ρ = (1 − t) r_j + t r_{j+1}`, so
    /// `∂L/∂ρ = gp_x cos θ + gp_z sin θ`; its normal is `(n_ρ cos θ, n_y, n_ρ sin θ)` with
    /// `(n_ρ, n_y) = m/|m|`, `m = (−Δy, Δr)`, `Δr = r_{j+1} − r_j`, so
    /// `∂L/∂Δr = [(I − n nᵀ) ḡ]_y / |m|` with `ḡ = (gn_x cos θ + gn_z sin θ, gn_y)`.
    pub fn pullback(&self, joints: usize, gp: &[[f32; 3]], gn: &[[f32; 3]]) -> Vec<f32> {
        let mut out = vec![0f64; joints];
        for (p, d) in self.deps.iter().enumerate() {
            let g_rho = gp[p][0] as f64 * d.cos + gp[p][2] as f64 * d.sin;
            out[d.seg] += g_rho * (1.0 - d.t);
            out[d.seg + 1] += g_rho * d.t;
            let gbar = [
                gn[p][0] as f64 * d.cos + gn[p][2] as f64 * d.sin,
                gn[p][1] as f64,
            ];
            let dot = gbar[0] * d.n2[0] + gbar[1] * d.n2[1];
            let g_dr = (gbar[1] - dot * d.n2[1]) / d.m_len;
            out[d.seg + 1] += g_dr;
            out[d.seg] -= g_dr;
        }
        out.into_iter().map(|v| v as f32).collect()
    }
}

/// The signed distance (m) of `p` to the target: the vertical cylinder of `radius` about
/// `center` (x, z) from `y0` to `y1` (negative inside), and its gradient w.r.t. `p`.
pub fn cylinder_sdf(
    p: [f64; 3],
    center: [f64; 2],
    radius: f64,
    y0: f64,
    y1: f64,
) -> (f64, [f64; 3]) {
    let (ex, ez) = (p[0] - center[0], p[2] - center[1]);
    let rho = (ex * ex + ez * ez).sqrt();
    // ∂ρ/∂(x, z); any unit direction on the axis itself.
    let (ux, uz) = if rho > 1e-12 {
        (ex / rho, ez / rho)
    } else {
        (1.0, 0.0)
    };
    let dr = rho - radius;
    let (dy, sy) = if p[1] - y1 > y0 - p[1] {
        (p[1] - y1, 1.0)
    } else {
        (y0 - p[1], -1.0)
    };
    if dr > 0.0 || dy > 0.0 {
        let (a, b) = (dr.max(0.0), dy.max(0.0));
        let d = (a * a + b * b).sqrt();
        (d, [a * ux / d, b * sy / d, a * uz / d])
    } else if dr > dy {
        (dr, [ux, 0.0, uz])
    } else {
        (dy, [0.0, sy, 0.0])
    }
}

/// `τ·ln(1 + e^{d/τ})` and its derivative `σ(d/τ)`: a smooth `max(d, 0)`.
pub fn softplus(d: f64, tau: f64) -> (f64, f64) {
    let u = d / tau;
    let v = if u > 30.0 { u } else { u.exp().ln_1p() };
    (tau * v, 1.0 / (1.0 + (-u).exp()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    fn cup() -> Cup {
        Cup {
            center: [0.03, -0.02],
            heights: vec![0.0, 0.1, 0.17, 0.3],
        }
    }

    /// The radii's gradient of a random linear functional of every point and normal,
    /// against central differences of the f64 sampling (h = 1e−6 m, a design where no
    /// count changes within ±h); dropping the normals' term fails the same check.
    #[test]
    fn cup_gradient_matches_central_differences() {
        let c = cup();
        let radii = [0.1f64, 0.083, 0.131, 0.177];
        let r32: Vec<f32> = radii.iter().map(|&v| v as f32).collect();
        let s = c.sample(&r32, 0.032);
        let mut seed = 11;
        let cp: Vec<[f32; 3]> = (0..s.points.len())
            .map(|_| [0; 3].map(|_| lcg(&mut seed) as f32))
            .collect();
        let cn: Vec<[f32; 3]> = (0..s.points.len())
            .map(|_| [0; 3].map(|_| lcg(&mut seed) as f32))
            .collect();
        let loss = |r: &[f64]| -> f64 {
            let (pts, nrm, _) = c.sample64(r, 0.032);
            assert_eq!(pts.len(), cp.len(), "the lattice must not change within ±h");
            let mut l = 0.0;
            for p in 0..pts.len() {
                for k in 0..3 {
                    l += cp[p][k] as f64 * pts[p][k] + cn[p][k] as f64 * nrm[p][k];
                }
            }
            l
        };
        let grad = s.pullback(c.joints(), &cp, &cn);
        let (worst, scale) = crate::design::central_difference_error(&radii, 1e-6, &grad, loss);
        assert!(scale > 1.0, "the functional must depend on the radii");
        assert!(
            worst / scale < 1e-5,
            "radii gradient vs central differences: {worst} of {scale}"
        );
        let zero = vec![[0f32; 3]; s.points.len()];
        let no_normals = s.pullback(c.joints(), &cp, &zero);
        let off = (0..radii.len())
            .map(|k| (no_normals[k] - grad[k]).abs() as f64)
            .fold(0.0, f64::max);
        assert!(off / scale > 1e-2, "the normals' term matters: {off}");
    }

    /// Normals point into the cup (toward the axis, and up where the cup widens), the
    /// points lie on the profile, the density is about the spacing, and the mesh's
    /// triangles face out (so DLF's sampling, −triangle normal, faces in).
    #[test]
    fn cup_points_normals_and_mesh_face_the_inside() {
        let c = cup();
        let radii = [0.08f32, 0.08, 0.15, 0.2];
        let s = c.sample(&radii, 0.032);
        for (p, n) in s.points.iter().zip(&s.normals) {
            let (ex, ez) = (p[0] - c.center[0], p[2] - c.center[1]);
            let rho = (ex * ex + ez * ez).sqrt();
            assert!(
                n[0] * ex + n[2] * ez < 0.0,
                "normal {n:?} at {p:?} points out"
            );
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            assert!((len - 1.0).abs() < 1e-5);
            // The widening segments' normals point up.
            if p[1] > 0.171 {
                assert!(n[1] > 0.0, "{n:?} at {p:?}");
            }
            assert!(rho > 0.079 && rho < 0.2001, "{rho}");
        }
        // Area over spacing² within 25 %.
        let mut area = 0.0;
        for j in 0..3 {
            let (r0, r1) = (radii[j] as f64, radii[j + 1] as f64);
            let dy = (c.heights[j + 1] - c.heights[j]) as f64;
            area += std::f64::consts::PI * (r0 + r1) * ((r1 - r0).powi(2) + dy * dy).sqrt();
        }
        let expect = area / 0.032f64.powi(2);
        let got = s.points.len() as f64;
        assert!(
            (got / expect - 1.0).abs() < 0.25,
            "{got} points for {expect}"
        );
        let m = c.mesh(&radii);
        for t in &m.triangles {
            let [a, b, cc] = t.map(|i| m.vertices[i as usize]);
            let nrm = (b - a).cross(cc - a);
            let mid = (a + b + cc) / 3.0;
            let out = glam::DVec3::new(mid.x - c.center[0] as f64, 0.0, mid.z - c.center[1] as f64);
            assert!(nrm.dot(out) > 0.0, "triangle {t:?} faces in");
        }
    }

    /// The target's signed distance: its gradient against central differences outside,
    /// inside and above; zero on the surface; negative inside.
    #[test]
    fn cylinder_sdf_and_its_gradient() {
        let (c, r, y0, y1) = ([0.1, -0.1], 0.12, 0.0, 0.3);
        assert!(cylinder_sdf([0.1, 0.1, -0.1], c, r, y0, y1).0 < 0.0);
        assert!(cylinder_sdf([0.1 + r, 0.1, -0.1], c, r, y0, y1).0.abs() < 1e-12);
        for p in [
            [0.35, 0.1, 0.05],
            [0.15, 0.1, -0.08],
            [0.12, 0.28, -0.1],
            [0.3, 0.45, 0.0],
            [0.1, 0.5, -0.12],
        ] {
            let (_, g) = cylinder_sdf(p, c, r, y0, y1);
            for k in 0..3 {
                let (mut a, mut b) = (p, p);
                a[k] += 1e-7;
                b[k] -= 1e-7;
                let fd = (cylinder_sdf(a, c, r, y0, y1).0 - cylinder_sdf(b, c, r, y0, y1).0) / 2e-7;
                assert!((fd - g[k]).abs() < 1e-6, "{p:?} axis {k}: {fd} vs {}", g[k]);
            }
        }
        let (v, dv) = softplus(0.1, 0.0125);
        assert!((v - 0.1).abs() < 1e-4 && (dv - 1.0).abs() < 1e-3);
        assert!(softplus(-0.1, 0.0125).0 < 1e-5);
    }
}
