//! The GPU inversion of neighbour lists against its CPU twin, including a data point that
//! is in thousands of lists (one invocation per list would loop that long).
mod common;

use common::{Rng, gpu};
use lf_grid::{Csr, CsrTranspose, transpose_csr_cpu};

fn check(csr: &Csr, n_data: usize) {
    let gpu = gpu();
    let rs = gpu.upload("row_splits", &csr.row_splits);
    let ix = gpu.upload("index", &csr.index);
    let mut t = CsrTranspose::new(gpu);
    let mut enc = gpu.encoder();
    t.record(gpu, &mut enc, &rs, &ix, csr.rows(), n_data, csr.index.len());
    gpu.submit(enc);
    assert_eq!(t.read(gpu), transpose_csr_cpu(csr, n_data));
}

#[test]
fn long_and_random_lists() {
    let mut rng = Rng::new(3);
    // 3,000 queries that all see data point 0, plus a few random others each.
    let mut csr = Csr {
        row_splits: vec![0],
        index: Vec::new(),
    };
    for _ in 0..3000 {
        let mut row: Vec<u32> = (0..5).map(|_| 1 + rng.next_u32() % 500).collect();
        row.push(0);
        row.sort_unstable();
        row.dedup();
        csr.index.extend(row);
        csr.row_splits.push(csr.index.len() as u32);
    }
    check(&csr, 501);
    // Empty lists and unreferenced data points.
    check(
        &Csr {
            row_splits: vec![0, 0, 0],
            index: vec![],
        },
        4,
    );
}
