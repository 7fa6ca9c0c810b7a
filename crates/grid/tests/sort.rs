//! The grid build (counting sort) against its CPU twin: bucket starts and the sorted index
//! list, exactly (including the ascending order within each bucket).
mod common;

use common::{RADIUS, Rng, fluid_block, gpu, to_vec4};
use lf_grid::{Grid, counting_sort_cpu};

fn check(points: &[[f32; 3]], grid: &mut Grid) {
    let gpu = gpu();
    let buf = gpu.upload("points", &to_vec4(points));
    grid.build(gpu, &buf, points.len(), RADIUS)
        .expect("grid build");
    assert_eq!(grid.read_sorted(gpu), counting_sort_cpu(points, RADIUS));
    // The gathered positions follow the sorted order.
    let sorted = gpu.read_range(grid.sorted_positions(), 0, points.len());
    let index = gpu.read_range(grid.sorted_index(), 0, points.len());
    for (p, j) in sorted.iter().zip(&index) {
        assert_eq!(p[..3], points[*j as usize]);
    }
}

#[test]
fn counting_sort_matches_cpu() {
    let mut rng = Rng::new(3);
    let mut grid = Grid::new(gpu());
    check(&fluid_block(&mut rng, [20, 20, 20], [0.0; 3]), &mut grid);
    // Rebuilt smaller, larger and empty into the same grid.
    check(
        &fluid_block(&mut rng, [5, 7, 3], [-1.0, 0.2, 3.0]),
        &mut grid,
    );
    check(&fluid_block(&mut rng, [30, 20, 25], [0.5; 3]), &mut grid);
    check(&[], &mut grid);
    // Many points in few cells: long buckets exercise the insertion sort.
    let crowd: Vec<[f32; 3]> = (0..3000)
        .map(|i| [(i % 3) as f32 * 0.01, 0.0, 0.0])
        .collect();
    check(&crowd, &mut grid);
}

#[test]
fn long_buckets_repeatedly() {
    let mut grid = Grid::new(gpu());
    let crowd: Vec<[f32; 3]> = (0..3000)
        .map(|i| [(i % 3) as f32 * 0.01, 0.0, 0.0])
        .collect();
    for _ in 0..30 {
        check(&crowd, &mut grid);
    }
}
