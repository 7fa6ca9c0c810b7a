//! Boundary surface sampling as DLF does it (`create_physics_scenes.py: obj_surface_to_particles`):
//! Open3D's `sample_points_poisson_disk(num, use_triangle_normal=True)` with
//! `num = int(1.9·area/(π·r²))`, returning the NEGATED triangle normals.
//!
//! Open3D's algorithm, reproduced here with our own RNG (so points differ from Open3D's,
//! the distribution and count do not): draw `5·num` uniform, area-weighted samples, then
//! Yuksel's weighted sample elimination (Yuksel 2015) with Open3D's constants
//! (α = 8, β = 0.5, γ = 1.5, `r_max = 2·sqrt(area/num / (2·sqrt 3))`,
//! `r_min = r_max·β·(1 − (num/candidates)^γ)`, weight `(1 − max(d, r_min)/r_max)^α`):
//! repeatedly remove the candidate with the largest summed weight until `num` remain.

use glam::DVec3;

use crate::grid::PointGrid;
use crate::mesh::Mesh;
use crate::particles::Boundary;
use crate::rng::SplitMix64;

/// Open3D's default `init_factor`: candidates per kept sample.
pub const INIT_FACTOR: usize = 5;

/// DLF's boundary particle count: `int(1.9·area/(π·r²))` ("1.9 to roughly match the number
/// of points of SPlisHSPlasH's surface sampling"), evaluated in the same f64 order.
pub fn boundary_particle_count(area: f64, radius: f64) -> usize {
    let particle_area = std::f64::consts::PI * (radius * radius);
    (1.9 * area / particle_area) as usize
}

/// Points on a mesh surface and the triangle each one lies on.
#[derive(Clone, Debug, PartialEq)]
pub struct SurfaceSamples {
    pub points: Vec<DVec3>,
    pub triangles: Vec<u32>,
}

/// Uniform area-weighted samples (Open3D's `SamplePointsUniformly` barycentrics:
/// `a = 1−√r1, b = √r1·(1−r2), c = √r1·r2`).
pub fn sample_uniform(mesh: &Mesh, count: usize, rng: &mut SplitMix64) -> SurfaceSamples {
    let mut cdf = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0;
    for a in mesh.triangle_areas() {
        total += a;
        cdf.push(total);
    }
    let mut out = SurfaceSamples {
        points: Vec::with_capacity(count),
        triangles: Vec::with_capacity(count),
    };
    if total <= 0.0 {
        return out;
    }
    for _ in 0..count {
        let u = rng.next_f64() * total;
        // First triangle whose cumulative area exceeds u: zero-area triangles are never hit.
        let t = cdf.partition_point(|&c| c <= u).min(cdf.len() - 1);
        let (r1, r2) = (rng.next_f64(), rng.next_f64());
        let s = r1.sqrt();
        let tri = mesh.triangles[t];
        let [v0, v1, v2] = tri.map(|i| mesh.vertices[i as usize]);
        out.points
            .push((1.0 - s) * v0 + (s * (1.0 - r2)) * v1 + (s * r2) * v2);
        out.triangles.push(t as u32);
    }
    out
}

/// Poisson-disk-like sampling of `count` points by weighted sample elimination from
/// `INIT_FACTOR·count` uniform candidates; deterministic given `seed`. The result is in
/// spatially coherent (grid cell) order.
pub fn sample_points_poisson_disk(mesh: &Mesh, count: usize, seed: u64) -> SurfaceSamples {
    let area = mesh.area();
    if count == 0 || area <= 0.0 {
        return SurfaceSamples {
            points: Vec::new(),
            triangles: Vec::new(),
        };
    }
    let mut rng = SplitMix64::new(seed);
    let cand = sample_uniform(mesh, INIT_FACTOR * count, &mut rng);
    let r_max = elimination_radius(area, count);
    // Reorder the candidates by grid cell so that neighbours are close in memory.
    let mut grid = candidate_grid(&cand.points, r_max);
    let order = grid.sort_cells();
    let triangles: Vec<u32> = order.iter().map(|&i| cand.triangles[i as usize]).collect();
    let keep = eliminate(&grid, count, r_max);
    SurfaceSamples {
        points: keep.iter().map(|&i| grid.points()[i as usize]).collect(),
        triangles: keep.iter().map(|&i| triangles[i as usize]).collect(),
    }
}

/// Open3D's `r_max = 2·sqrt((area/count) / (2·sqrt 3))`: twice the largest possible
/// disk radius of `count` points packed on `area`.
fn elimination_radius(area: f64, count: usize) -> f64 {
    2.0 * ((area / count as f64) / (2.0 * 3f64.sqrt())).sqrt()
}

/// DLF's wall particles for one mesh (before translation and `invert_normals`):
/// positions in f32 and normals = −(triangle normal), i.e. pointing to the side the
/// triangles face away from. For a closed mesh with outward faces they point INTO it.
pub fn sample_surface(mesh: &Mesh, radius: f64, seed: u64) -> Boundary {
    let n = boundary_particle_count(mesh.area(), radius);
    let s = sample_points_poisson_disk(mesh, n, seed);
    let tri_normals = mesh.triangle_normals();
    Boundary {
        positions: s.points.iter().map(|p| p.as_vec3().to_array()).collect(),
        normals: s
            .triangles
            .iter()
            .map(|&t| (-tri_normals[t as usize]).as_vec3().to_array())
            .collect(),
    }
}

/// Yuksel's weighted sample elimination; returns the kept candidate indices in order.
/// `grid` holds the candidates, cells sorted ([`PointGrid::sort_cells`]) and at least
/// `r_max` wide.
fn eliminate(grid: &PointGrid, count: usize, r_max: f64) -> Vec<u32> {
    let points = grid.points();
    const ALPHA: i32 = 8;
    const BETA: f64 = 0.5;
    const GAMMA: f64 = 1.5;
    let n = points.len();
    if count >= n {
        return (0..n as u32).collect();
    }
    let ratio = count as f64 / n as f64;
    let r_min = r_max * BETA * (1.0 - ratio.powf(GAMMA));
    let weight = |d2: f64| (1.0 - d2.sqrt().max(r_min) / r_max).powi(ALPHA);

    // Neighbour lists (CSR, within r_max, self excluded) and initial weights, in one pass.
    let r2 = r_max * r_max;
    let mut starts = Vec::with_capacity(n + 1);
    let mut nbrs: Vec<u32> = Vec::with_capacity(n * 20);
    let mut weights = vec![0.0f64; n];
    starts.push(0u32);
    // The candidates come in cell order, so a cell holds a run of indices and the x-adjacent
    // cells' runs join: look up a cell's 27 neighbours once, as at most 9 runs.
    let (mut cell, mut near) = (None, Vec::<std::ops::Range<usize>>::new());
    for i in 0..n {
        let p = points[i];
        let c = grid.cell_of(p);
        if cell != Some(c) {
            cell = Some(c);
            near.clear();
            for js in grid.cells(c, 0..=1) {
                let run = js[0] as usize..js[js.len() - 1] as usize + 1;
                match near.last_mut() {
                    Some(last) if last.end == run.start => last.end = run.end,
                    _ => near.push(run),
                }
            }
        }
        let mut w = 0.0;
        for j in near.iter().cloned().flatten() {
            let d2 = p.distance_squared(points[j]);
            if j != i && d2 < r2 {
                w += weight(d2);
                nbrs.push(j as u32);
            }
        }
        weights[i] = w;
        starts.push(nbrs.len() as u32);
    }

    let mut heap = IndexedMaxHeap::new(weights);
    let mut deleted = vec![false; n];
    for _ in count..n {
        let i = heap.pop() as usize;
        deleted[i] = true;
        // Removing i lowers the weight of its live neighbours by exactly its contribution.
        for &j in &nbrs[starts[i] as usize..starts[i + 1] as usize] {
            if !deleted[j as usize] {
                heap.decrease(j, weight(points[i].distance_squared(points[j as usize])));
            }
        }
    }
    (0..n as u32).filter(|&i| !deleted[i as usize]).collect()
}

/// A grid over `points` with cells at least `r` wide, so all neighbours within `r` lie in
/// the 3×3×3 cells around a point; cell [0, 0, 0] at the points' lower corner. Huge
/// sparse scenes get wider cells (at most 2²⁴ over the bounds): a bound the candidate
/// order and the weight sums were fixed under.
fn candidate_grid(points: &[DVec3], r: f64) -> PointGrid {
    const MAX_CELLS: f64 = (1u64 << 24) as f64;
    let (lo, hi) = points.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(lo, hi), &p| (lo.min(p), hi.max(p)),
    );
    let cells = ((hi - lo).max(DVec3::splat(r)) / r).ceil() + 1.0;
    let cell = r * (cells.x * cells.y * cells.z / MAX_CELLS).cbrt().max(1.0);
    let mut grid = PointGrid::with_origin(lo, cell);
    for &p in points {
        grid.insert(p);
    }
    grid
}

/// Max-heap of candidates keyed by weight, with decrease-key. Keys live in the entries
/// (no indirection on compares); ties go to the lower index, so the elimination order is
/// fully determined by the inputs. 4-ary: half the depth of a binary heap.
struct IndexedMaxHeap {
    heap: Vec<(f64, u32)>,
    pos: Vec<u32>,
}

impl IndexedMaxHeap {
    const D: usize = 4;

    fn new(key: Vec<f64>) -> Self {
        let n = key.len();
        let heap = key.into_iter().zip(0..n as u32).collect();
        let mut h = IndexedMaxHeap {
            heap,
            pos: (0..n as u32).collect(),
        };
        for i in (0..n.div_ceil(Self::D)).rev() {
            h.sift_down(i);
        }
        h
    }

    fn above(a: (f64, u32), b: (f64, u32)) -> bool {
        a.0 > b.0 || (a.0 == b.0 && a.1 < b.1)
    }

    fn sift_down(&mut self, mut i: usize) {
        let n = self.heap.len();
        let item = self.heap[i];
        loop {
            let first = Self::D * i + 1;
            if first >= n {
                break;
            }
            let mut best = first;
            for c in first + 1..(first + Self::D).min(n) {
                if Self::above(self.heap[c], self.heap[best]) {
                    best = c;
                }
            }
            if !Self::above(self.heap[best], item) {
                break;
            }
            self.heap[i] = self.heap[best];
            self.pos[self.heap[i].1 as usize] = i as u32;
            i = best;
        }
        self.heap[i] = item;
        self.pos[item.1 as usize] = i as u32;
    }

    fn pop(&mut self) -> u32 {
        let top = self.heap.swap_remove(0).1;
        self.pos[top as usize] = u32::MAX;
        if !self.heap.is_empty() {
            self.sift_down(0);
        }
        top
    }

    /// Lowers `i`'s key by `by` (≥ 0); a no-op for popped entries.
    fn decrease(&mut self, i: u32, by: f64) {
        let p = self.pos[i as usize];
        if p == u32::MAX {
            return;
        }
        self.heap[p as usize].0 -= by;
        self.sift_down(p as usize);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::BoxFaces;

    fn paper_box() -> Mesh {
        Mesh::cuboid(
            DVec3::new(-1.0, 0.0, -1.0),
            DVec3::new(1.0, 4.0, 1.0),
            BoxFaces::ALL,
        )
    }

    #[test]
    fn count_matches_dlf_formula() {
        // 2×4×2 box: area 40 m² → int(1.9·40/(π·0.025²)) = 38706 (the DLF fixture's count).
        assert_eq!(boundary_particle_count(40.0, 0.025), 38706);
        assert_eq!(boundary_particle_count(6.0, 0.025), 5805);
    }

    #[test]
    fn paper_box_is_fast_deterministic_and_well_spread() {
        let mesh = paper_box();
        let t = std::time::Instant::now();
        let b = sample_surface(&mesh, 0.025, 1);
        let dt = t.elapsed();
        eprintln!("2x4x2 box: {} boundary points in {dt:?}", b.positions.len());
        assert_eq!(b.positions.len(), 38706);
        // Test builds use opt-level 2; leave room for a loaded CI machine.
        assert!(dt.as_secs_f64() < 1.0, "sampling took {dt:?}");
        assert_eq!(b, sample_surface(&mesh, 0.025, 1), "same seed, same bits");
        assert_ne!(b.positions, sample_surface(&mesh, 0.025, 2).positions);

        // On the surface, with unit normals.
        for (p, n) in b.positions.iter().zip(&b.normals) {
            let on_x = (p[0].abs() - 1.0).abs() < 1e-6;
            let on_z = (p[2].abs() - 1.0).abs() < 1e-6;
            let on_y = p[1].abs() < 1e-6 || (p[1] - 4.0).abs() < 1e-6;
            assert!(on_x || on_y || on_z, "{p:?} off the surface");
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            assert!((len - 1.0).abs() < 1e-6);
        }

        // Blue noise: the nearest-neighbour distance is far more uniform than for white
        // noise. Mean spacing for 38706 points on 40 m² is ~0.032 m.
        let pts: Vec<DVec3> = b
            .positions
            .iter()
            .map(|p| glam::Vec3::from_array(*p).as_dvec3())
            .collect();
        let grid = candidate_grid(&pts, 0.05);
        let mut min_nn = f64::INFINITY;
        let mut close = 0usize;
        for (i, &p) in pts.iter().enumerate() {
            let mut best = f64::INFINITY;
            grid.visit_near(p, |j, q| {
                if j as usize != i {
                    best = best.min(p.distance(q));
                }
            });
            min_nn = min_nn.min(best);
            if best < 0.015 {
                close += 1;
            }
        }
        assert!(min_nn > 0.005, "min nearest-neighbour distance {min_nn}");
        assert!(
            close < pts.len() / 100,
            "{close} points closer than 0.015 m to another"
        );
    }

    #[test]
    fn normals_are_negated_triangle_normals() {
        let mesh = paper_box();
        let b = sample_surface(&mesh, 0.1, 3);
        // Outward-faced box → DLF normals point inward (toward the centre).
        for (p, n) in b.positions.iter().zip(&b.normals) {
            let to_centre = [-p[0], 2.0 - p[1], -p[2]];
            let dot: f32 = (0..3).map(|k| n[k] * to_centre[k]).sum();
            assert!(dot > 0.0);
        }
    }

    #[test]
    fn uniform_samples_skip_zero_area_triangles() {
        let mut mesh = paper_box();
        mesh.vertices.push(DVec3::new(5.0, 5.0, 5.0));
        mesh.triangles.insert(0, [8, 8, 8]);
        let s = sample_uniform(&mesh, 1000, &mut SplitMix64::new(0));
        assert!(s.triangles.iter().all(|&t| t != 0));
    }
}
