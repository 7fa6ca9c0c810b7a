//! The one uniform CPU grid of points: sample elimination, the generator's placement and
//! the scene check, the DFSPH twin's neighbour lists and the rollout metric all use it.
//!
//! Cells are cubes `cell` wide, keyed `floor((p − origin) · (1/cell))` (or by the caller's
//! own rule, [`PointGrid::insert_in`]), each holding its points in insertion order. Every
//! visit goes cell by cell, z outermost and x innermost, each ascending, so sums over
//! neighbours (the elimination weights) come out in one fixed order on every machine.

use std::collections::HashMap;
use std::ops::RangeInclusive;

use foldhash::fast::FixedState;
use glam::DVec3;

/// Points bucketed into cubic cells; a hash map, so the extent need not be known.
#[derive(Clone, Debug)]
pub struct PointGrid {
    origin: DVec3,
    inv_cell: f64,
    points: Vec<DVec3>,
    cells: HashMap<[i64; 3], Vec<u32>, FixedState>,
}

impl PointGrid {
    /// An empty grid, cell `[0, 0, 0]` at the origin.
    pub fn new(cell: f64) -> Self {
        Self::with_origin(DVec3::ZERO, cell)
    }

    /// An empty grid, cell `[0, 0, 0]` at `origin`.
    pub fn with_origin(origin: DVec3, cell: f64) -> Self {
        PointGrid {
            origin,
            inv_cell: 1.0 / cell,
            points: Vec::new(),
            cells: HashMap::default(),
        }
    }

    /// A grid over `points`, indexed in their order.
    pub fn of(points: impl IntoIterator<Item = DVec3>, cell: f64) -> Self {
        let mut grid = Self::new(cell);
        for p in points {
            grid.insert(p);
        }
        grid
    }

    pub fn cell_of(&self, p: DVec3) -> [i64; 3] {
        ((p - self.origin) * self.inv_cell)
            .floor()
            .as_i64vec3()
            .to_array()
    }

    /// Adds `p`; returns its index (the number of points before it).
    pub fn insert(&mut self, p: DVec3) -> u32 {
        self.insert_in(self.cell_of(p), p)
    }

    /// Adds `p` to cell `c`, for a caller whose cells follow its own rule (the DFSPH twin
    /// keys in f32, as its lists always have).
    pub fn insert_in(&mut self, c: [i64; 3], p: DVec3) -> u32 {
        let j = self.points.len() as u32;
        self.points.push(p);
        self.cells.entry(c).or_default().push(j);
        j
    }

    pub fn points(&self) -> &[DVec3] {
        &self.points
    }

    /// The indices of the cells whose Chebyshev distance from cell `c` lies in `rings`
    /// (`0..=1`: the 3×3×3 block; `k..=k`: the shell k cells out), one slice per non-empty
    /// cell, in the fixed order of the module docs.
    pub fn cells(&self, c: [i64; 3], rings: RangeInclusive<i64>) -> impl Iterator<Item = &[u32]> {
        let (inner, outer) = rings.into_inner();
        let span = move || -outer..=outer;
        span()
            .flat_map(move |z| span().flat_map(move |y| span().map(move |x| [x, y, z])))
            .filter(move |d| d.iter().map(|k| k.abs()).max() >= Some(inner))
            .filter_map(move |d| self.cells.get(&[c[0] + d[0], c[1] + d[1], c[2] + d[2]]))
            .map(Vec::as_slice)
    }

    /// Visits `(index, point)` in [`Self::cells`] order.
    pub fn visit(&self, c: [i64; 3], rings: RangeInclusive<i64>, mut f: impl FnMut(u32, DVec3)) {
        for &j in self.cells(c, rings).flatten() {
            f(j, self.points[j as usize]);
        }
    }

    /// The 3×3×3 cells around `p`: every point within one cell width of it, and more.
    pub fn visit_near(&self, p: DVec3, f: impl FnMut(u32, DVec3)) {
        self.visit(self.cell_of(p), 0..=1, f);
    }

    /// Whether some point lies strictly closer than `d` (at most a cell) to `p`.
    pub fn any_within(&self, p: DVec3, d: f64) -> bool {
        let mut near = self.cells(self.cell_of(p), 0..=1).flatten();
        near.any(|&j| self.points[j as usize].distance_squared(p) < d * d)
    }

    /// Renumbers the points cell by cell in (z, y, x) order, keeping their order within a
    /// cell, so that each cell holds a run of indices and neighbours lie close in memory.
    /// Returns the old index of each point.
    pub fn sort_cells(&mut self) -> Vec<u32> {
        let mut cells: Vec<_> = self.cells.iter_mut().collect();
        cells.sort_unstable_by_key(|(c, _)| [c[2], c[1], c[0]]);
        let mut old = Vec::with_capacity(self.points.len());
        for j in cells.into_iter().flat_map(|(_, js)| js) {
            old.push(*j);
            *j = old.len() as u32 - 1;
        }
        self.points = old.iter().map(|&j| self.points[j as usize]).collect();
        old
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn visits_cells_z_outermost_and_shells_apart() {
        let mut g = PointGrid::with_origin(DVec3::splat(-0.5), 1.0);
        for p in [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, 0.0],
        ] {
            g.insert(DVec3::from_array(p));
        }
        g.insert(DVec3::new(2.0, 0.0, 0.0));
        assert_eq!(g.cell_of(DVec3::ZERO), [0, 0, 0]);
        let mut seen = Vec::new();
        g.visit([0, 0, 0], 0..=1, |j, _| seen.push(j));
        assert_eq!(seen, [3, 0, 1, 2]);
        seen.clear();
        g.visit([0, 0, 0], 2..=2, |j, _| seen.push(j));
        assert_eq!(seen, [4]);
        assert_eq!(g.sort_cells(), [3, 0, 4, 1, 2]);
        assert_eq!(g.points()[1], DVec3::X);
        seen.clear();
        g.visit([0, 0, 0], 0..=1, |j, _| seen.push(j));
        assert_eq!(seen, [0, 1, 3, 4]);
        assert!(g.any_within(DVec3::new(0.9, 0.0, 0.0), 0.2));
        assert!(!g.any_within(DVec3::new(0.5, 0.5, 0.5), 0.5));
    }
}
