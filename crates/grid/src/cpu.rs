//! The CPU twin: brute force, written for clarity.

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
pub fn neighbors_cpu(points: &[[f32; 3]], queries: &[[f32; 3]], radius: f32, ignore_query_points: bool) -> Csr {
    let r2 = radius * radius;
    let mut csr = Csr { row_splits: vec![0], index: Vec::new() };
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
