//! The parametrised geometry of `lf design`: the open container (floor and four walls) and
//! the *direct* task's obstacle, a heightfield of `G × G` node heights over a square,
//! interpolated bilinearly and sampled as boundary points with their normals. The points
//! and normals are differentiable in the heights: [`HeightSamples::pullback`] turns
//! `∂L/∂(points)` and `∂L/∂(normals)` into `∂L/∂heights`.

use lf_scene::{BoxFaces, Mesh};

/// Spacing of the boundary lattices: the mean spacing of DLF's wall sampling
/// (`lf_scene::boundary_particle_count`: `1.9·area / (π r²)` points), `r·√(π/1.9)`.
pub fn boundary_spacing(radius: f32) -> f32 {
    radius * (std::f32::consts::PI / 1.9).sqrt()
}

/// Boundary points of the open box `[min, max]` (floor and four walls, no lid) on a
/// lattice of about `spacing`, with normals pointing into the box.
pub fn container_points(
    min: [f32; 3],
    max: [f32; 3],
    spacing: f32,
) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let n = |a: usize| (((max[a] - min[a]) / spacing).round() as usize).max(1);
    let (nx, ny, nz) = (n(0), n(1), n(2));
    let at = |a: usize, i: usize, cnt: usize| min[a] + (max[a] - min[a]) * i as f32 / cnt as f32;
    let (mut p, mut q) = (Vec::new(), Vec::new());
    for i in 0..=nx {
        for k in 0..=nz {
            p.push([at(0, i, nx), min[1], at(2, k, nz)]);
            q.push([0.0, 1.0, 0.0]);
        }
    }
    for j in 1..=ny {
        let y = at(1, j, ny);
        for k in 0..=nz {
            p.push([min[0], y, at(2, k, nz)]);
            q.push([1.0, 0.0, 0.0]);
            p.push([max[0], y, at(2, k, nz)]);
            q.push([-1.0, 0.0, 0.0]);
        }
        for i in 1..nx {
            p.push([at(0, i, nx), y, min[2]]);
            q.push([0.0, 0.0, 1.0]);
            p.push([at(0, i, nx), y, max[2]]);
            q.push([0.0, 0.0, -1.0]);
        }
    }
    (p, q)
}

/// The container as a mesh (faces outward, no lid), for the scene's OBJ.
pub fn container_mesh(min: [f32; 3], max: [f32; 3]) -> Mesh {
    let d = |p: [f32; 3]| glam::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    Mesh::cuboid(
        d(min),
        d(max),
        BoxFaces {
            bottom: true,
            top: false,
        },
    )
}

/// A heightfield over the square of side `side` centred at `(center[0], center[1])` in
/// x, z: `G × G` node heights (absolute y), node `(i, k)` at index `i·G + k` (i along x,
/// k along z), bilinear between nodes.
#[derive(Clone, Debug, PartialEq)]
pub struct Heightfield {
    pub center: [f32; 2],
    pub side: f32,
    pub g: usize,
}

/// One sampled point's dependence on the heights: up to four nodes with the bilinear
/// weight `w` (∂y/∂H) and the slope weights `a = ∂h_x/∂H`, `c = ∂h_z/∂H`, and the
/// length of the unnormalised normal `m = (−h_x, 1, −h_z)`.
#[derive(Clone, Debug)]
pub(super) struct Dep {
    nodes: [(usize, f64, f64, f64); 4],
    normal: [f64; 3],
    m_len: f64,
}

/// The obstacle's boundary points and normals at given heights, with what their
/// gradient needs.
pub struct HeightSamples {
    pub points: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    /// Points per side of the sampling lattice.
    pub per_side: usize,
    deps: Vec<Dep>,
}

impl Heightfield {
    /// Samples the surface on a lattice of about `spacing` in x and z; normals point up
    /// (the side the fluid comes from).
    pub fn sample(&self, heights: &[f32], spacing: f32) -> HeightSamples {
        let h: Vec<f64> = heights.iter().map(|&h| h as f64).collect();
        let (p, n, per, deps) = self.sample64(&h, spacing);
        HeightSamples {
            points: p.iter().map(|p| p.map(|c| c as f32)).collect(),
            normals: n.iter().map(|p| p.map(|c| c as f32)).collect(),
            per_side: per,
            deps,
        }
    }

    /// [`Self::sample`] in f64: points, normals, points per side, dependences.
    #[allow(clippy::type_complexity)]
    pub(super) fn sample64(
        &self,
        heights: &[f64],
        spacing: f32,
    ) -> (Vec<[f64; 3]>, Vec<[f64; 3]>, usize, Vec<Dep>) {
        assert_eq!(heights.len(), self.g * self.g);
        let g = self.g;
        let per = ((self.side / spacing).round() as usize).max(1) + 1;
        let side = self.side as f64;
        let x0 = self.center[0] as f64 - side / 2.0;
        let z0 = self.center[1] as f64 - side / 2.0;
        let cells = (g - 1) as f64;
        let (mut points, mut normals, mut deps) = (vec![], vec![], vec![]);
        for i in 0..per {
            for k in 0..per {
                let (u, v) = (i as f64 / (per - 1) as f64, k as f64 / (per - 1) as f64);
                let (uu, vv) = (u * cells, v * cells);
                let (iu, iv) = ((uu as usize).min(g - 2), (vv as usize).min(g - 2));
                let (fu, fv) = (uu - iu as f64, vv - iv as f64);
                // ∂U/∂x = cells/side.
                let s = cells / side;
                let nodes = [
                    (
                        iu * g + iv,
                        (1.0 - fu) * (1.0 - fv),
                        -(1.0 - fv) * s,
                        -(1.0 - fu) * s,
                    ),
                    ((iu + 1) * g + iv, fu * (1.0 - fv), (1.0 - fv) * s, -fu * s),
                    (iu * g + iv + 1, (1.0 - fu) * fv, -fv * s, (1.0 - fu) * s),
                    ((iu + 1) * g + iv + 1, fu * fv, fv * s, fu * s),
                ];
                let (mut y, mut hx, mut hz) = (0.0, 0.0, 0.0);
                for &(n, w, a, c) in &nodes {
                    let h = heights[n];
                    y += w * h;
                    hx += a * h;
                    hz += c * h;
                }
                let m = [-hx, 1.0, -hz];
                let m_len = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
                let normal = m.map(|c| c / m_len);
                points.push([x0 + u * side, y, z0 + v * side]);
                normals.push(normal);
                deps.push(Dep {
                    nodes,
                    normal,
                    m_len,
                });
            }
        }
        (points, normals, per, deps)
    }

    /// The sampled surface as a mesh (its lattice, two triangles per cell), wound so
    /// that DLF's wall sampling (normals = −triangle normal) gives normals pointing up.
    pub fn mesh(&self, samples: &HeightSamples) -> Mesh {
        let per = samples.per_side;
        let vertices = samples
            .points
            .iter()
            .map(|p| glam::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
            .collect();
        let mut triangles = vec![];
        for i in 0..per - 1 {
            for k in 0..per - 1 {
                let a = (i * per + k) as u32;
                let b = ((i + 1) * per + k) as u32;
                let c = ((i + 1) * per + k + 1) as u32;
                let d = (i * per + k + 1) as u32;
                // (x, z) → (x+1, z) → (x+1, z+1) faces −y by the right-hand rule.
                triangles.push([a, b, c]);
                triangles.push([a, c, d]);
            }
        }
        Mesh {
            vertices,
            triangles,
        }
    }
}

impl HeightSamples {
    /// `∂L/∂heights` from `∂L/∂points` and `∂L/∂normals`:
    /// `∂L/∂H_k = Σ_p gy_p·w_pk − (∂L/∂m_p)_x·a_pk − (∂L/∂m_p)_z·c_pk` with
    /// `∂L/∂m = (I − n nᵀ)·gn/|m|` (the normal's normalisation).
    pub fn pullback(&self, g: usize, gp: &[[f32; 3]], gn: &[[f32; 3]]) -> Vec<f32> {
        let mut out = vec![0f64; g * g];
        for (p, d) in self.deps.iter().enumerate() {
            let gy = gp[p][1] as f64;
            let gnp = gn[p].map(|c| c as f64);
            let n = d.normal;
            let dot = gnp[0] * n[0] + gnp[1] * n[1] + gnp[2] * n[2];
            let gm = [0, 1, 2].map(|c| (gnp[c] - dot * n[c]) / d.m_len);
            for &(k, w, a, c) in &d.nodes {
                out[k] += gy * w - gm[0] * a - gm[2] * c;
            }
        }
        out.into_iter().map(|v| v as f32).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fixed pseudo-random sequence in [−1, 1).
    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    /// The heights' gradient of a random linear functional of every point and normal,
    /// against central differences of the f64 sampling (h = 1e−4 m; points are linear
    /// and normals rational in the heights, smooth everywhere).
    #[test]
    fn heightfield_gradient_matches_central_differences() {
        for g in [3usize, 5] {
            let hf = Heightfield {
                center: [0.1, -0.05],
                side: 0.4,
                g,
            };
            let mut seed = 7 + g as u64;
            let heights: Vec<f64> = (0..g * g).map(|_| 0.3 + 0.05 * lcg(&mut seed)).collect();
            let h32: Vec<f32> = heights.iter().map(|&h| h as f32).collect();
            let s = hf.sample(&h32, 0.032);
            let cp: Vec<[f32; 3]> = (0..s.points.len())
                .map(|_| [0; 3].map(|_| lcg(&mut seed) as f32))
                .collect();
            let cn: Vec<[f32; 3]> = (0..s.points.len())
                .map(|_| [0; 3].map(|_| lcg(&mut seed) as f32))
                .collect();
            let loss = |h: &[f64]| -> f64 {
                let (pts, nrm, _, _) = hf.sample64(h, 0.032);
                let mut l = 0.0;
                for p in 0..pts.len() {
                    for c in 0..3 {
                        l += cp[p][c] as f64 * pts[p][c] + cn[p][c] as f64 * nrm[p][c];
                    }
                }
                l
            };
            let grad = s.pullback(g, &cp, &cn);
            let (worst, scale) =
                crate::design::central_difference_error(&heights, 1e-4, &grad, loss);
            assert!(scale > 1.0, "the functional must depend on the heights");
            assert!(
                worst / scale < 1e-5,
                "G = {g}: heights gradient vs central differences: {worst} of {scale}"
            );
            // Dropping the normals' term must fail the same check.
            let zero = vec![[0f32; 3]; s.points.len()];
            let no_normals = s.pullback(g, &cp, &zero);
            let off = (0..g * g)
                .map(|k| (no_normals[k] - grad[k]).abs() as f64)
                .fold(0.0, f64::max);
            assert!(off / scale > 1e-2, "the normals' term matters: {off}");
        }
    }

    #[test]
    fn container_normals_point_inside() {
        let (p, n) = container_points([-0.2, 0.0, -0.2], [0.2, 0.3, 0.2], 0.032);
        let center = [0.0, 0.15, 0.0];
        assert_eq!(p.len(), n.len());
        for (p, n) in p.iter().zip(&n) {
            let dot: f32 = (0..3).map(|c| n[c] * (center[c] - p[c])).sum();
            assert!(dot > 0.0, "normal {n:?} at {p:?} points out of the box");
        }
    }
}
