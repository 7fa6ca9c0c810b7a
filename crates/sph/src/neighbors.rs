//! Fixed-radius neighbour lists for the CPU twin: [`lf_scene::PointGrid`] (cells of edge =
//! support radius, keyed in f32), rows in ascending neighbour index.
//!
//! The GPU solver uses `lf-grid` (counting-sort grid + CSR) instead; both produce
//! [`lf_grid::Csr`] rows with the same membership rule as `lf_grid::neighbors_cpu`:
//! `(dx² + dy²) + dz² ≤ fl(radius²)`. Every stage takes its lists as arguments, so a GPU
//! comparison can feed the CPU stages the GPU's own lists (same sum order).

use glam::Vec3;
pub use lf_grid::Csr;
use lf_scene::PointGrid;

use crate::par::par_ranges;

/// Points bucketed into cubic cells of edge `cell`.
pub struct UniformGrid {
    inv_cell: f32,
    cells: PointGrid,
}

impl UniformGrid {
    pub fn new(points: &[Vec3], cell: f32) -> Self {
        let inv_cell = 1.0 / cell;
        let mut cells = PointGrid::new(cell as f64);
        for &p in points {
            cells.insert_in(cell_of(p, inv_cell), p.as_dvec3());
        }
        UniformGrid { inv_cell, cells }
    }

    /// The CSR lists of `points` (those this grid was built over) within `radius` of each
    /// query; with `exclude_self`, query `i` drops point `i` (same set queried against
    /// itself). `radius` must not exceed the cell edge.
    pub fn search(
        &self,
        points: &[Vec3],
        queries: &[Vec3],
        radius: f32,
        exclude_self: bool,
    ) -> Csr {
        self.search_threads(points, queries, radius, exclude_self, 1)
    }

    /// [`Self::search`] with the queries split over `threads` (the same lists).
    pub fn search_threads(
        &self,
        points: &[Vec3],
        queries: &[Vec3],
        radius: f32,
        exclude_self: bool,
        threads: usize,
    ) -> Csr {
        assert!(
            radius * self.inv_cell <= 1.0 + 1e-6,
            "radius exceeds the cell"
        );
        let r2 = radius * radius;
        let parts = par_ranges(threads, queries.len(), |range| {
            let mut counts = Vec::with_capacity(range.len());
            let mut index = Vec::new();
            let mut row: Vec<u32> = Vec::with_capacity(64);
            for i in range {
                let q = queries[i];
                row.clear();
                let near = self.cells.cells(cell_of(q, self.inv_cell), 0..=1);
                row.extend(near.flatten().filter(|&&j| {
                    !(exclude_self && j as usize == i) && dist2(points[j as usize], q) <= r2
                }));
                row.sort_unstable();
                index.extend_from_slice(&row);
                counts.push(row.len() as u32);
            }
            (counts, index)
        });
        let mut csr = Csr {
            row_splits: Vec::with_capacity(queries.len() + 1),
            index: Vec::with_capacity(parts.iter().map(|p| p.1.len()).sum()),
        };
        csr.row_splits.push(0);
        for (counts, index) in parts {
            for c in counts {
                let last = *csr.row_splits.last().expect("starts with 0");
                csr.row_splits.push(last + c);
            }
            csr.index.extend_from_slice(&index);
        }
        csr
    }
}

pub fn dist2(a: Vec3, b: Vec3) -> f32 {
    let d = a - b;
    (d.x * d.x + d.y * d.y) + d.z * d.z
}

/// The cell rule these lists always had: f32, saturating at i32's range.
fn cell_of(p: Vec3, inv_cell: f32) -> [i64; 3] {
    (p * inv_cell).floor().as_ivec3().to_array().map(i64::from)
}

/// The neighbourhoods one DFSPH step uses, both over the fluid particles as queries.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Neighborhoods {
    /// fluid → fluid, self excluded (CompactNSearch's convention).
    pub fluid: Csr,
    /// fluid → static boundary particles.
    pub boundary: Csr,
}

impl Neighborhoods {
    /// `#fluid + #boundary` neighbours of fluid particle `i` (the "particle deficiency"
    /// count of the divergence solver).
    pub fn count(&self, i: usize) -> usize {
        self.fluid.neighbors(i).len() + self.boundary.neighbors(i).len()
    }
}

/// Fluid→fluid and fluid→boundary lists within `radius`, the queries on `threads`.
pub fn find_neighborhoods(
    fluid: &[Vec3],
    boundary: &[Vec3],
    boundary_grid: &UniformGrid,
    radius: f32,
    threads: usize,
) -> Neighborhoods {
    let fluid_grid = UniformGrid::new(fluid, radius);
    Neighborhoods {
        fluid: fluid_grid.search_threads(fluid, fluid, radius, true, threads),
        boundary: boundary_grid.search_threads(boundary, fluid, radius, false, threads),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_brute_force() {
        let mut s = 7u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        // More points and queries than a loop keeps on one thread.
        let pts: Vec<Vec3> = (0..2500)
            .map(|_| Vec3::new(rnd(), rnd(), rnd()) * 0.5 - 0.1)
            .collect();
        let qs: Vec<Vec3> = (0..1500)
            .map(|_| Vec3::new(rnd(), rnd(), rnd()) * 0.5 - 0.1)
            .collect();
        let r = 0.1;
        let arr = |v: &[Vec3]| v.iter().map(|p| p.to_array()).collect::<Vec<_>>();
        let grid = UniformGrid::new(&pts, r);
        let got = grid.search(&pts, &qs, r, false);
        assert_eq!(got, lf_grid::neighbors_cpu(&arr(&pts), &arr(&qs), r, false));
        let own = grid.search(&pts, &pts, r, true);
        // Split over threads: the same lists.
        for threads in [2, 3] {
            assert_eq!(grid.search_threads(&pts, &qs, r, false, threads), got);
            assert_eq!(grid.search_threads(&pts, &pts, r, true, threads), own);
        }
        let brute = lf_grid::neighbors_cpu(&arr(&pts), &arr(&pts), r, true);
        assert_eq!(
            own, brute,
            "distinct random points: self = same coordinates"
        );
    }
}
