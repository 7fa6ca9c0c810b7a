//! The CPU twins, written for clarity: [`neighbors_cpu`] (brute force, the lists of
//! `grid_build` + `grid_query`), [`counting_sort_cpu`] (`grid_build`), [`exclusive_scan_cpu`]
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
