//! Prints search timings on the current adapter (no assertions on time): run with
//! `cargo test -p lf-grid --test timing -- --nocapture`.
mod common;

use std::time::Instant;

use common::{RADIUS, Rng, fluid_block, gpu, to_vec4};
use lf_grid::{Grid, NeighborSearch, neighbors_cpu};

/// `n` points on the walls of the cube [−0.1, 1.1]³ (a closed box around the fluid).
fn box_walls(n: usize, rng: &mut Rng) -> Vec<[f32; 3]> {
    let side = ((n as f64 / 6.0).sqrt().ceil()) as usize + 1;
    let h = 1.2 / (side - 1) as f32;
    let mut pts = Vec::new();
    for a in 0..side {
        for b in 0..side {
            let (u, v) = (-0.1 + a as f32 * h, -0.1 + b as f32 * h);
            for w in [-0.1, 1.1] {
                pts.extend([[u, v, w], [u, w, v], [w, u, v]]);
            }
        }
    }
    for i in (1..pts.len()).rev() {
        pts.swap(i, rng.next_u32() as usize % (i + 1));
    }
    pts.truncate(n);
    pts
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

#[test]
fn print_search_timings() {
    let gpu = gpu();
    let mut rng = Rng::new(12);
    let fluid = fluid_block(&mut rng, [20, 20, 20], [0.0; 3]);
    let boundary = box_walls(38_706, &mut rng);
    assert_eq!((fluid.len(), boundary.len()), (8000, 38_706));
    let fbuf = gpu.upload("fluid", &to_vec4(&fluid));
    let bbuf = gpu.upload("boundary", &to_vec4(&boundary));
    let (mut fgrid, mut bgrid) = (Grid::new(gpu), Grid::new(gpu));
    let (mut ff, mut bf) = (NeighborSearch::new(gpu), NeighborSearch::new(gpu));
    let reps = 10;
    for (name, data, dbuf, grid, search) in [
        ("fluid->fluid", &fluid, &fbuf, &mut fgrid, &mut ff),
        ("boundary->fluid", &boundary, &bbuf, &mut bgrid, &mut bf),
    ] {
        // Warm-up: pipeline compilation and first allocations.
        grid.build(gpu, dbuf, data.len(), RADIUS).expect("build");
        search
            .search(gpu, grid, &fbuf, fluid.len(), true)
            .expect("search");
        gpu.wait();
        let (mut build, mut count, mut fill) = (0.0, 0.0, 0.0);
        for _ in 0..reps {
            let t = Instant::now();
            grid.build(gpu, dbuf, data.len(), RADIUS).expect("build");
            gpu.wait();
            build += ms(t);
            let t = Instant::now();
            let mut enc = gpu.encoder();
            search
                .record_count(gpu, &mut enc, grid, &fbuf, fluid.len(), true)
                .expect("count");
            gpu.submit(enc);
            search.read_total(gpu).expect("total");
            count += ms(t);
            let t = Instant::now();
            let mut enc = gpu.encoder();
            search
                .record_fill(gpu, &mut enc, grid, &fbuf)
                .expect("fill");
            gpu.submit(enc);
            gpu.wait();
            fill += ms(t);
        }
        let r = reps as f64;
        let t = Instant::now();
        let cpu = neighbors_cpu(data, &fluid, RADIUS, true);
        let brute = ms(t);
        assert_eq!(search.total() as usize, cpu.index.len());
        eprintln!(
            "{name}: {} queries over {} points, {} neighbours ({:.1}/query): build {:.2} ms, count+scan+readback {:.2} ms, \
             fill {:.2} ms, search total {:.2} ms (CPU brute force {:.0} ms) on {}",
            fluid.len(),
            data.len(),
            search.total(),
            search.total() as f64 / fluid.len() as f64,
            build / r,
            count / r,
            fill / r,
            (build + count + fill) / r,
            brute,
            gpu.info.name
        );
    }
}
