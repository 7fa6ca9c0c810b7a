//! The CPU twins, written for clarity: [`neighbors_cpu`] (brute force, the lists of
//! `grid_build` + `grid_query`; [`neighbors_by_cells_cpu`] finds the same faster), [`counting_sort_cpu`] (`grid_build`), [`exclusive_scan_cpu`]
//! (`grid_scan`) and [`transpose_csr_cpu`] (`grid_transpose`).

use crate::cell::{cell_hash, cell_of, inv_cell_for, table_size_for};

/// Neighbour lists in compressed sparse rows: the neighbours of query `i` are
/// `index[row_splits[i] as usize..row_splits[i + 1] as usize]`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Csr {
    pub row_splits: Vec<u32>,
    pub index: Vec<u32>,
}

impl Csr {
    pub fn neighbors(&self, i: usize) -> &[u32] {
        &self.index[self.row_splits[i] as usize..self.row_splits[i + 1] as usize]
    }
    pub fn rows(&self) -> usize {
        self.row_splits.len().saturating_sub(1)
    }
}

/// Squared distance as Open3D's CPU search computes it: `(dx² + dy²) + dz²` in f32.
pub fn dist2(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    (d[0] * d[0] + d[1] * d[1]) + d[2] * d[2]
}

/// All `j` with `‖points[j] − queries[i]‖² ≤ fl(radius²)`, in ascending `j`. With
/// `ignore_query_points`, points whose coordinates equal the query's exactly are dropped.
pub fn neighbors_cpu(
    points: &[[f32; 3]],
    queries: &[[f32; 3]],
    radius: f32,
    ignore_query_points: bool,
) -> Csr {
    let r2 = radius * radius;
    let mut csr = Csr {
        row_splits: vec![0],
        index: Vec::new(),
    };
    for q in queries {
        for (j, p) in points.iter().enumerate() {
            if ignore_query_points && p == q {
                continue;
            }
            if dist2(*p, *q) <= r2 {
                csr.index.push(j as u32);
            }
        }
        csr.row_splits.push(csr.index.len() as u32);
    }
    csr
}

/// The lists of [`neighbors_cpu`], found through a hash of cells instead of all pairs:
/// the same exact f32 test on the candidates of the 27 cells around each query, each row
/// sorted ascending, so the result equals the brute force's (a test checks it). For CPU
/// twins of networks whose searches are too many or too large for all pairs.
pub fn neighbors_by_cells_cpu(
    points: &[[f32; 3]],
    queries: &[[f32; 3]],
    radius: f32,
    ignore_query_points: bool,
) -> Csr {
    use std::collections::HashMap;
    let r2 = radius * radius;
    // Wider than the radius by more than f32 rounding of a distance, so every point the
    // exact test accepts lies within one cell of its query on every axis.
    let inv = 1.0 / (f64::from(radius) * (1.0 + 1e-5));
    let cell = |p: [f32; 3]| p.map(|c| (f64::from(c) * inv).floor() as i64);
    let mut cells: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    for (j, &p) in points.iter().enumerate() {
        cells.entry(cell(p)).or_default().push(j as u32);
    }
    let mut csr = Csr {
        row_splits: vec![0],
        index: Vec::new(),
    };
    let mut row = Vec::new();
    for &q in queries {
        let c = cell(q);
        row.clear();
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let Some(list) = cells.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else {
                        continue;
                    };
                    row.extend(list.iter().copied().filter(|&j| {
                        let p = points[j as usize];
                        !(ignore_query_points && p == q) && dist2(p, q) <= r2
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

/// CPU twin of the GPU scan ([`crate::Scan`]): the exclusive prefix sum of `counts` with
/// the total appended (length n + 1), in wrapping u32 arithmetic like the kernel.
pub fn exclusive_scan_cpu(counts: &[u32]) -> Vec<u32> {
    let mut out = Vec::with_capacity(counts.len() + 1);
    let mut acc = 0u32;
    out.push(0);
    for &c in counts {
        acc = acc.wrapping_add(c);
        out.push(acc);
    }
    out
}

/// The counting sort of data points into hashed grid buckets, as [`crate::Grid`] leaves it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SortedCells {
    /// Bucket `h` holds `sorted_index[cell_start[h]..cell_start[h + 1]]`; length T + 1.
    pub cell_start: Vec<u32>,
    /// Point indices grouped by bucket, ascending within each bucket.
    pub sorted_index: Vec<u32>,
}

/// CPU twin of [`crate::Grid`]'s build: cells of edge `radius`, `table_size_for(n)` buckets.
pub fn counting_sort_cpu(points: &[[f32; 3]], radius: f32) -> SortedCells {
    let table = table_size_for(points.len());
    let inv_cell = inv_cell_for(radius);
    let bucket = |p: [f32; 3]| (cell_hash(cell_of(p, inv_cell)) as usize) & (table - 1);
    let mut counts = vec![0u32; table];
    for p in points {
        counts[bucket(*p)] += 1;
    }
    let cell_start = exclusive_scan_cpu(&counts);
    let mut fill = cell_start.clone();
    let mut sorted_index = vec![0u32; points.len()];
    // Visiting points in ascending j makes each bucket ascending: the stable order the GPU
    // restores with its per-bucket sort.
    for (j, p) in points.iter().enumerate() {
        let b = bucket(*p);
        sorted_index[fill[b] as usize] = j as u32;
        fill[b] += 1;
    }
    SortedCells {
        cell_start,
        sorted_index,
    }
}

/// Inverted lists: the entries of data point j are `row_splits[j]..row_splits[j + 1]`;
/// entry e names query `query[e]` and forward pair `pair[e]` (`csr.index[pair[e]] == j`).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TransposedCsr {
    pub row_splits: Vec<u32>,
    pub query: Vec<u32>,
    pub pair: Vec<u32>,
}

impl TransposedCsr {
    pub fn rows(&self) -> usize {
        self.row_splits.len().saturating_sub(1)
    }
    /// `(query i, pair nb)` entries of data point j, ascending i.
    pub fn entries(&self, j: usize) -> impl Iterator<Item = (u32, u32)> + '_ {
        let r = self.row_splits[j] as usize..self.row_splits[j + 1] as usize;
        self.query[r.clone()]
            .iter()
            .copied()
            .zip(self.pair[r].iter().copied())
    }
}

/// CPU twin of [`crate::CsrTranspose`]: inverts `csr` over `n_data` data points, ascending
/// i in every list (visiting the pairs in forward order makes each list ascending).
pub fn transpose_csr_cpu(csr: &Csr, n_data: usize) -> TransposedCsr {
    let mut counts = vec![0u32; n_data];
    for &j in &csr.index {
        counts[j as usize] += 1;
    }
    let row_splits = exclusive_scan_cpu(&counts);
    let mut cursor = row_splits.clone();
    let mut query = vec![0u32; csr.index.len()];
    let mut pair = vec![0u32; csr.index.len()];
    for i in 0..csr.rows() {
        for nb in csr.row_splits[i]..csr.row_splits[i + 1] {
            let j = csr.index[nb as usize] as usize;
            let e = cursor[j] as usize;
            cursor[j] += 1;
            query[e] = i as u32;
            pair[e] = nb;
        }
    }
    TransposedCsr {
        row_splits,
        query,
        pair,
    }
}

#[cfg(test)]
mod by_cells {
    use super::*;

    /// Random points plus points at exactly the radius (and one ulp beyond) along each axis
    /// and on cell faces, with and without self: the lists equal the brute force's.
    #[test]
    fn equals_brute_force() {
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut unit = || {
            s ^= s >> 12;
            s ^= s << 25;
            s ^= s >> 27;
            (s.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40) as f32 / (1u32 << 24) as f32
        };
        let r = 0.1f32;
        let mut pts: Vec<[f32; 3]> = (0..600)
            .map(|_| [unit() - 0.5, unit() - 0.5, unit() - 0.5])
            .collect();
        for k in 0..3 {
            for d in [r, -r, f32::from_bits(r.to_bits() + 1), 2.0 * r, -2.0 * r] {
                let mut p = [0.0f32; 3];
                p[k] = d;
                pts.push(p);
            }
        }
        pts.push([0.0; 3]);
        let queries: Vec<[f32; 3]> = pts.iter().step_by(3).copied().collect();
        for ignore in [false, true] {
            for radius in [r, 2.0 * r, 0.4] {
                assert_eq!(
                    neighbors_by_cells_cpu(&pts, &queries, radius, ignore),
                    neighbors_cpu(&pts, &queries, radius, ignore),
                    "radius {radius}, ignore {ignore}"
                );
            }
        }
    }
}
