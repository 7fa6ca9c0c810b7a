//! Shared test set-up: one device per test binary and a small deterministic RNG.
#![allow(dead_code)]

use lf_grid::{Csr, Grid, NeighborSearch};
pub use lf_test_support::{Rng, shared_gpu as gpu};

pub const SPACING: f32 = 0.05;
pub const RADIUS: f32 = 0.1125;

/// A jittered block of `nx·ny·nz` points at fluid spacing, shuffled so that index order is
/// not spatial order (like particles after some steps).
pub fn fluid_block(rng: &mut Rng, dims: [usize; 3], origin: [f32; 3]) -> Vec<[f32; 3]> {
    let mut pts = Vec::with_capacity(dims[0] * dims[1] * dims[2]);
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                let j = |i: usize, o: f32, r: &mut Rng| {
                    o + (i as f32 + 0.4 * (r.unit() - 0.5)) * SPACING
                };
                pts.push([
                    j(x, origin[0], rng),
                    j(y, origin[1], rng),
                    j(z, origin[2], rng),
                ]);
            }
        }
    }
    for i in (1..pts.len()).rev() {
        let k = rng.next_u32() as usize % (i + 1);
        pts.swap(i, k);
    }
    pts
}

pub fn to_vec4(p: &[[f32; 3]]) -> Vec<[f32; 4]> {
    p.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect()
}

/// Builds a grid over `points`, searches `queries` and reads the lists back.
pub fn gpu_search(points: &[[f32; 3]], queries: &[[f32; 3]], radius: f32, ignore: bool) -> Csr {
    let gpu = gpu();
    let pbuf = gpu.upload("points", &to_vec4(points));
    let qbuf = gpu.upload("queries", &to_vec4(queries));
    let mut grid = Grid::new(gpu);
    grid.build(gpu, &pbuf, points.len(), radius)
        .expect("grid build");
    let mut search = NeighborSearch::new(gpu);
    search
        .search(gpu, &grid, &qbuf, queries.len(), ignore)
        .expect("search");
    search.read_csr(gpu)
}

/// Each row sorted ascending: the CPU twin lists ascending j, the GPU in cell order.
pub fn sorted_rows(csr: &Csr) -> Csr {
    let mut out = csr.clone();
    for i in 0..csr.rows() {
        let (a, b) = (csr.row_splits[i] as usize, csr.row_splits[i + 1] as usize);
        out.index[a..b].sort_unstable();
    }
    out
}

/// Asserts the GPU lists equal the brute-force twin as sets, row by row.
pub fn assert_same_sets(gpu: &Csr, cpu: &Csr) {
    assert_eq!(gpu.row_splits.len(), cpu.row_splits.len(), "row count");
    let g = sorted_rows(gpu);
    for i in 0..cpu.rows() {
        assert_eq!(g.neighbors(i), cpu.neighbors(i), "neighbours of query {i}");
    }
    assert_eq!(g, *cpu);
}
