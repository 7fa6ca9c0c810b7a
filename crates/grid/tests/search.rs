//! The GPU neighbour search against the brute-force twin (`neighbors_cpu`): identical
//! neighbour sets per row on fluid-like and adversarial inputs, bitwise determinism, and
//! capacity growth.
mod common;

use common::{RADIUS, Rng, assert_same_sets, fluid_block, gpu, gpu_search, to_vec4};
use lf_grid::{Grid, NeighborSearch, neighbors_cpu, read_totals};

fn check(points: &[[f32; 3]], queries: &[[f32; 3]], ignore: bool) -> lf_grid::Csr {
    let got = gpu_search(points, queries, RADIUS, ignore);
    assert_same_sets(&got, &neighbors_cpu(points, queries, RADIUS, ignore));
    got
}

#[test]
fn random_fluid_block() {
    let mut rng = Rng::new(1);
    let pts = fluid_block(&mut rng, [16, 16, 16], [0.1, -0.3, 0.7]);
    let csr = check(&pts, &pts, true);
    let mean = csr.index.len() as f32 / pts.len() as f32;
    assert!(
        (25.0..70.0).contains(&mean),
        "fluid-like density expected, mean neighbours {mean}"
    );
    check(&pts, &pts, false);
    assert_eq!(csr, documented_order(&pts, &pts, true), "row order");
}

/// The order the GPU promises within a row: cells of [cell_of(q − reach), cell_of(q + reach)]
/// by (z, y, x) ascending, ascending point index within a cell.
fn documented_order(points: &[[f32; 3]], queries: &[[f32; 3]], ignore: bool) -> lf_grid::Csr {
    use lf_grid::cell::{cell_of, inv_cell_for, reach_for};
    let inv = inv_cell_for(RADIUS);
    let mut cells: std::collections::HashMap<[i32; 3], Vec<u32>> = Default::default();
    for (j, p) in points.iter().enumerate() {
        cells.entry(cell_of(*p, inv)).or_default().push(j as u32);
    }
    let reach = reach_for(RADIUS);
    let full = neighbors_cpu(points, queries, RADIUS, ignore);
    let mut out = lf_grid::Csr {
        row_splits: vec![0],
        index: Vec::new(),
    };
    for (i, q) in queries.iter().enumerate() {
        let lo = cell_of(q.map(|x| x - reach), inv);
        let hi = cell_of(q.map(|x| x + reach), inv);
        for cz in lo[2]..=hi[2] {
            for cy in lo[1]..=hi[1] {
                for cx in lo[0]..=hi[0] {
                    for &j in cells.get(&[cx, cy, cz]).map(Vec::as_slice).unwrap_or(&[]) {
                        if full.neighbors(i).contains(&j) {
                            out.index.push(j);
                        }
                    }
                }
            }
        }
        out.row_splits.push(out.index.len() as u32);
    }
    out
}

#[test]
fn coincident_points() {
    let mut rng = Rng::new(2);
    let mut pts = fluid_block(&mut rng, [6, 6, 6], [0.0; 3]);
    // Exact duplicates of some points, and one point repeated many times.
    let dups: Vec<[f32; 3]> = pts.iter().step_by(5).copied().collect();
    pts.extend(dups);
    pts.extend(std::iter::repeat_n([0.1, 0.1, 0.1], 40));
    for ignore in [false, true] {
        let csr = check(&pts, &pts, ignore);
        // Without ignoring, every query finds itself (and its duplicates).
        if !ignore {
            for i in 0..pts.len() {
                assert!(csr.neighbors(i).contains(&(i as u32)));
            }
        }
    }
    // Queries that coincide with data points but are a different set.
    let queries: Vec<[f32; 3]> = pts.iter().step_by(3).copied().collect();
    check(&pts, &queries, true);
    check(&pts, &queries, false);
}

/// The largest-magnitude offsets d along an axis with fl(d·d) == fl(r·r) exactly.
#[test]
fn points_exactly_at_radius_are_included() {
    let r2 = RADIUS * RADIUS;
    let mut rng = Rng::new(4);
    // Coordinates in [−0.12, 0.12] on multiples of 2^-26 make q ± r exact (r = 0.1125 has
    // no bits below 2^-26 and |q ± r| < 0.25), so Δ = ±r and fl(Δ²) = fl(r²); many lie on
    // cell edges (multiples of r). Random queries elsewhere add the cases the ulp walk finds.
    let fine = |u: f32| ((u * 0.24 - 0.12) * (1u32 << 26) as f32).round() / (1u32 << 26) as f32;
    let mut queries = vec![[0.0f32; 3], [RADIUS, -RADIUS, RADIUS]];
    queries.extend((0..60).map(|_| [fine(rng.unit()), fine(rng.unit()), fine(rng.unit())]));
    queries.extend((0..50).map(|_| [rng.unit() * 2.0 - 1.0, rng.unit(), rng.unit() * 3.0]));
    let mut points = Vec::new();
    let mut expected = Vec::new(); // (query, point) pairs at exactly r² that must be found
    for (qi, q) in queries.iter().enumerate() {
        for axis in 0..3 {
            for sign in [1.0f32, -1.0] {
                // Walk the ulps around fl(q + r) for a p with dist² == r² exactly.
                let mut p = *q;
                let start = q[axis] + sign * RADIUS;
                for step in -8i32..=8 {
                    let v = f32::from_bits((start.to_bits() as i32 + step) as u32);
                    p[axis] = v;
                    if cpu_d2(p, *q) == r2 {
                        expected.push((qi, points.len()));
                        points.push(p);
                        // Its neighbour one ulp further out must not be found.
                        let mut out = p;
                        out[axis] = if sign > 0.0 {
                            v.next_up()
                        } else {
                            v.next_down()
                        };
                        if cpu_d2(out, *q) > r2 {
                            points.push(out);
                        }
                        break;
                    }
                }
            }
        }
    }
    assert!(
        expected.len() >= 62 * 6,
        "only {} exact-radius points found",
        expected.len()
    );
    let csr = check(&points, &queries, true);
    for (qi, pj) in expected {
        assert!(
            csr.neighbors(qi).contains(&(pj as u32)),
            "query {qi} misses point {pj} at exactly r"
        );
    }
}

fn cpu_d2(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    (d[0] * d[0] + d[1] * d[1]) + d[2] * d[2]
}

#[test]
fn empty_cells_one_particle_and_nothing() {
    // Two clusters with a large empty gap between them.
    let mut rng = Rng::new(5);
    let mut pts = fluid_block(&mut rng, [5, 5, 5], [0.0; 3]);
    pts.extend(fluid_block(&mut rng, [5, 5, 5], [3.0, 0.0, -2.0]));
    let queries: Vec<[f32; 3]> = (0..200)
        .map(|_| {
            [
                rng.unit() * 4.0 - 0.5,
                rng.unit() * 0.5,
                rng.unit() * 3.0 - 2.5,
            ]
        })
        .collect();
    check(&pts, &queries, true);
    // One particle, as data and as query.
    let one = [[0.3f32, -0.2, 0.9]];
    let csr = check(&one, &one, true);
    assert_eq!(csr.row_splits, vec![0, 0]);
    let csr = check(&one, &one, false);
    assert_eq!(csr.index, vec![0]);
    // Zero queries, zero points, both zero.
    assert_eq!(check(&pts, &[], true).row_splits, vec![0]);
    let csr = check(&[], &queries, true);
    assert!(csr.index.is_empty() && csr.row_splits.len() == queries.len() + 1);
    assert_eq!(check(&[], &[], false).row_splits, vec![0]);
}

#[test]
fn far_points() {
    let mut rng = Rng::new(6);
    let mut pts = fluid_block(&mut rng, [8, 8, 8], [0.0; 3]);
    for v in [1e6f32, -1e6, 3e38, -3e38] {
        pts.push([v, 0.1, 0.1]);
        pts.push([v, 0.1, 0.1 + 0.05]);
        pts.push([0.2, v, 0.2]);
        pts.push([v, v, v]);
        pts.push([v, -v, v]);
    }
    pts.push([1e6, 1e6 + 0.0625, 1e6]);
    let mut rng = Rng::new(7);
    for i in (1..pts.len()).rev() {
        pts.swap(i, rng.next_u32() as usize % (i + 1));
    }
    check(&pts, &pts, true);
    check(&pts, &pts, false);
}

#[test]
fn boundary_to_fluid_sizes_differ() {
    let mut rng = Rng::new(8);
    let fluid = fluid_block(&mut rng, [10, 12, 9], [0.05, 0.05, 0.05]);
    let boundary = box_walls(&mut rng, 0.7, 0.025);
    assert!(boundary.len() > fluid.len());
    // Boundary points as data, fluid as queries (the obstacle→fluid conv), and the reverse.
    check(&boundary, &fluid, true);
    check(&fluid, &boundary, true);
}

/// Points on the six faces of the cube [0, size]³ at `spacing`.
fn box_walls(rng: &mut Rng, size: f32, spacing: f32) -> Vec<[f32; 3]> {
    let n = (size / spacing) as usize + 1;
    let mut pts = Vec::new();
    for a in 0..n {
        for b in 0..n {
            let (u, v) = (a as f32 * spacing, b as f32 * spacing);
            for w in [0.0, size] {
                pts.push([u, v, w]);
                pts.push([u, w, v]);
                pts.push([w, u, v]);
            }
        }
    }
    let _ = rng.next_u32();
    pts
}

#[test]
fn deterministic_bitwise() {
    let gpu = gpu();
    let mut rng = Rng::new(9);
    let pts = fluid_block(&mut rng, [14, 14, 14], [0.0; 3]);
    let buf = gpu.upload("points", &to_vec4(&pts));
    let run = |grid: &mut Grid, search: &mut NeighborSearch| {
        grid.build(gpu, &buf, pts.len(), RADIUS).expect("build");
        search
            .search(gpu, grid, &buf, pts.len(), true)
            .expect("search");
        search.read_csr(gpu)
    };
    let (mut grid, mut search) = (Grid::new(gpu), NeighborSearch::new(gpu));
    let first = run(&mut grid, &mut search);
    let again = run(&mut grid, &mut search);
    let fresh = run(&mut Grid::new(gpu), &mut NeighborSearch::new(gpu));
    assert_eq!(first, again, "same objects, second run");
    assert_eq!(first, fresh, "fresh objects");
}

#[test]
fn capacity_grows_and_is_reused() {
    let gpu = gpu();
    let mut rng = Rng::new(10);
    let small = fluid_block(&mut rng, [4, 4, 4], [0.0; 3]);
    let large = fluid_block(&mut rng, [15, 15, 15], [0.0; 3]);
    let mut grid = Grid::new(gpu);
    let mut search = NeighborSearch::new(gpu);
    let mut step = |pts: &[[f32; 3]]| {
        let buf = gpu.upload("points", &to_vec4(pts));
        grid.build(gpu, &buf, pts.len(), RADIUS).expect("build");
        let total = search
            .search(gpu, &grid, &buf, pts.len(), true)
            .expect("search");
        assert_same_sets(
            &search.read_csr(gpu),
            &neighbors_cpu(pts, pts, RADIUS, true),
        );
        (total as usize, search.index_capacity())
    };
    let (t1, c1) = step(&small);
    let (t2, c2) = step(&large);
    assert!(
        t2 > c1,
        "the second search must exceed the first capacity ({t2} vs {c1})"
    );
    assert!(c2 >= t2 && c1 >= t1);
    // Smaller again: the capacity stays, nothing is reallocated.
    let (_, c3) = step(&small);
    assert_eq!(c3, c2);
}

#[test]
fn static_grid_many_query_sets_and_batched_totals() {
    let gpu = gpu();
    let mut rng = Rng::new(11);
    let boundary = box_walls(&mut rng, 0.6, 0.03);
    let bbuf = gpu.upload("boundary", &to_vec4(&boundary));
    let mut bgrid = Grid::new(gpu);
    bgrid
        .build(gpu, &bbuf, boundary.len(), RADIUS)
        .expect("build");
    let mut fgrid = Grid::new(gpu);
    let (mut ff, mut bf) = (NeighborSearch::new(gpu), NeighborSearch::new(gpu));
    for origin in [[0.02f32; 3], [0.1, 0.0, 0.2], [-0.05, 0.3, 0.1]] {
        // One step: build at x*, count both searches in one encoder, one wait, fill both.
        let fluid = fluid_block(&mut rng, [8, 9, 10], origin);
        let fbuf = gpu.upload("fluid", &to_vec4(&fluid));
        let mut enc = gpu.encoder();
        fgrid
            .record_build(gpu, &mut enc, &fbuf, fluid.len(), RADIUS)
            .expect("build");
        ff.record_count(gpu, &mut enc, &fgrid, &fbuf, fluid.len(), true)
            .expect("count");
        bf.record_count(gpu, &mut enc, &bgrid, &fbuf, fluid.len(), true)
            .expect("count");
        gpu.submit(enc);
        read_totals(gpu, &mut [&mut ff, &mut bf]).expect("totals");
        let mut enc = gpu.encoder();
        ff.record_fill(gpu, &mut enc, &fgrid, &fbuf).expect("fill");
        bf.record_fill(gpu, &mut enc, &bgrid, &fbuf).expect("fill");
        gpu.submit(enc);
        assert_same_sets(
            &ff.read_csr(gpu),
            &neighbors_cpu(&fluid, &fluid, RADIUS, true),
        );
        assert_same_sets(
            &bf.read_csr(gpu),
            &neighbors_cpu(&boundary, &fluid, RADIUS, true),
        );
    }
}

#[test]
fn misuse_is_an_error_not_a_panic() {
    let gpu = gpu();
    let buf = gpu.upload("p", &[[0.0f32; 4]; 4]);
    let mut grid = Grid::new(gpu);
    assert!(grid.build(gpu, &buf, 5, RADIUS).is_err());
    assert!(grid.build(gpu, &buf, 4, 0.0).is_err());
    assert!(grid.build(gpu, &buf, 4, f32::NAN).is_err());
    grid.build(gpu, &buf, 4, RADIUS).expect("build");
    let mut search = NeighborSearch::new(gpu);
    assert!(search.read_total(gpu).is_err());
    let mut enc = gpu.encoder();
    assert!(search.record_fill(gpu, &mut enc, &grid, &buf).is_err());
    assert!(
        search
            .record_count(gpu, &mut enc, &grid, &buf, 9, true)
            .is_err()
    );
}

/// The count pass keeps up to `row_capacity` neighbours per row for the fill to copy and
/// the fill searches the longer rows again: the lists must not depend on the capacity,
/// whether every row fits, some do, or none is kept.
#[test]
fn lists_do_not_depend_on_the_row_capacity() {
    let gpu = gpu();
    let mut rng = Rng::new(11);
    let pts = fluid_block(&mut rng, [12, 12, 12], [0.0; 3]);
    let buf = gpu.upload("points", &to_vec4(&pts));
    let mut grid = Grid::new(gpu);
    grid.build(gpu, &buf, pts.len(), RADIUS).expect("build");
    let lists = |cap: Option<u32>| {
        let mut search = NeighborSearch::new(gpu);
        if let Some(cap) = cap {
            search.set_row_capacity(cap);
        }
        search
            .search(gpu, &grid, &buf, pts.len(), true)
            .expect("search");
        (search.read_csr(gpu), search.row_capacity())
    };
    let (reference, _) = lists(Some(0));
    assert_same_sets(&reference, &neighbors_cpu(&pts, &pts, RADIUS, true));
    let longest = (0..reference.rows())
        .map(|i| reference.neighbors(i).len())
        .max()
        .unwrap() as u32;
    let shortest = (0..reference.rows())
        .map(|i| reference.neighbors(i).len())
        .min()
        .unwrap() as u32;
    assert!(shortest < longest, "rows of one length test nothing");
    for cap in [1, shortest, (shortest + longest) / 2, longest, longest + 9] {
        assert_eq!(lists(Some(cap)).0, reference, "row capacity {cap}");
        assert_eq!(lists(Some(cap)).1, cap, "a set capacity stays");
    }
    // Adaptive: twice the mean row, rounded up to 8, after the first search.
    let (adaptive, cap) = lists(None);
    assert_eq!(adaptive, reference, "adaptive row capacity");
    let mean = reference.index.len() as f64 / pts.len() as f64;
    assert_eq!(cap, ((2.0 * mean / 8.0).ceil() as u32 * 8).clamp(16, 256));
}

/// Candidates read as texels or from the sorted-position buffer: the same lists, in the
/// same order, for fluid→fluid and boundary→fluid.
#[test]
fn texel_and_buffer_candidates_give_the_same_lists() {
    let gpu = gpu();
    let mut rng = Rng::new(31);
    let fluid = fluid_block(&mut rng, [12, 12, 12], [0.05, 0.05, 0.05]);
    let walls = box_walls(&mut rng, 0.7, 0.025);
    for (points, queries) in [(&fluid, &fluid), (&fluid, &walls)] {
        let lists = |texels: bool| {
            let pbuf = gpu.upload("points", &to_vec4(points));
            let qbuf = gpu.upload("queries", &to_vec4(queries));
            let mut grid = Grid::new(gpu);
            grid.set_texels(texels);
            grid.build(gpu, &pbuf, points.len(), RADIUS).unwrap();
            assert_eq!(grid.sorted_texels().is_some(), texels);
            let mut search = NeighborSearch::new(gpu);
            search
                .search(gpu, &grid, &qbuf, queries.len(), true)
                .unwrap();
            search.read_csr(gpu)
        };
        let (t, b) = (lists(true), lists(false));
        assert!(!b.index.is_empty());
        assert_eq!(t, b);
    }
}
