//! Step timings of `GpuSolver` (and `Solver` for reference) on the CConv paper's example
//! scenes: the 0.5 m and 1 m fluid cubes (1,000 / 8,000 particles) in the 2×4×2 m box
//! (≈ 38,700 boundary particles), the stages and the neighbour search alone. Ignored by
//! default (slow on lavapipe); one at a time, so that they do not share the cores:
//! `cargo test --release -p lf-sph --test gpu_timing -- --ignored --nocapture --test-threads 1`.

use glam::Vec3;
use lf_scene::Mesh;
use lf_sph::{DfsphConfig, GpuSolver, Solver, sample_boundary};

fn mesh(name: &str) -> Mesh {
    let path = format!("{}/../../assets/meshes/{name}", env!("CARGO_MANIFEST_DIR"));
    Mesh::load_obj(&path).unwrap()
}

fn scene(cube: &str) -> (Vec<Vec3>, Vec<Vec3>, Vec<Vec3>) {
    let walls = sample_boundary(&mesh("box_2x4x2.obj"), 0.025, 1);
    let fluid: Vec<Vec3> = lf_scene::sample_volume(&mesh(cube), 0.025)
        .unwrap()
        .into_iter()
        .map(|p| Vec3::from_array(p) + Vec3::new(0.0, 1.0, 0.0))
        .collect();
    let v = vec![Vec3::new(0.3, 0.0, 0.2); fluid.len()];
    (walls, fluid, v)
}

#[test]
#[ignore]
fn example_scene_step_times() {
    let gpu = lf_test_support::gpu();
    let cfg = DfsphConfig::default();
    for (cube, steps) in [("cube_0p5m.obj", 100), ("cube_1m.obj", 40)] {
        let (walls, fluid, v) = scene(cube);
        let t = std::time::Instant::now();
        let mut g = GpuSolver::new(&gpu, cfg.clone(), &walls, &fluid, &v).unwrap();
        g.step().unwrap();
        let _ = g.positions();
        let setup = t.elapsed();
        let t = std::time::Instant::now();
        let mut it = (0, 0);
        for _ in 0..steps {
            let s = g.step().unwrap();
            it.0 += s.pressure.iterations;
            it.1 += s.divergence.map_or(0, |d| d.iterations);
        }
        let _ = g.positions();
        let gpu_ms = t.elapsed().as_secs_f64() * 1e3 / steps as f64;
        let mut c = Solver::new(cfg.clone(), walls.clone(), fluid.clone(), v.clone());
        c.step();
        let t = std::time::Instant::now();
        let cpu_steps = 5;
        for _ in 0..cpu_steps {
            c.step();
        }
        let cpu_ms = t.elapsed().as_secs_f64() * 1e3 / cpu_steps as f64;
        eprintln!(
            "{cube}: {} fluid, {} boundary particles: GpuSolver {gpu_ms:.2} ms/step \
             (setup + first step {setup:?}; mean iterations pressure {:.2}, divergence {:.2}), \
             CPU Solver {cpu_ms:.2} ms/step",
            fluid.len(),
            walls.len(),
            it.0 as f32 / steps as f32,
            it.1 as f32 / steps as f32,
        );
    }
}

/// Per-stage wall times (each stage submitted and waited for alone) on the 1 m cube.
#[test]
#[ignore]
fn example_scene_stage_times() {
    use lf_sph::gpu::Stage;
    let gpu = lf_test_support::gpu();
    let (walls, fluid, v) = scene("cube_1m.obj");
    let mut s = GpuSolver::new(&gpu, DfsphConfig::default(), &walls, &fluid, &v).unwrap();
    for _ in 0..3 {
        s.step().unwrap();
    }
    let t = std::time::Instant::now();
    for _ in 0..10 {
        s.update_neighborhoods().unwrap();
        gpu.wait();
    }
    eprintln!(
        "neighbour search (count, totals, fill) {:.3} ms",
        t.elapsed().as_secs_f64() * 1e3 / 10.0
    );
    for st in [
        Stage::Densities,
        Stage::Factor,
        Stage::DivergenceInit,
        Stage::DivergencePressureAccel,
        Stage::DivergenceUpdate,
        Stage::ErrorSum,
        Stage::NonPressure,
        Stage::IntegrateVelocities,
        Stage::PressureInit,
        Stage::PressureFinish,
    ] {
        let t = std::time::Instant::now();
        for _ in 0..10 {
            s.run_stage(st).unwrap();
        }
        eprintln!("{st:?} {:.3} ms", t.elapsed().as_secs_f64() * 1e3 / 10.0);
    }
}

/// The neighbour search alone on the example scene's first frame (the cube in mid-air:
/// no boundary neighbours yet), with the count pass keeping no rows (each row searched
/// twice, the plain count-then-fill search) and with the adaptive row capacity.
#[test]
#[ignore]
fn example_scene_search_parts() {
    use lf_grid::{Grid, NeighborSearch, read_totals};
    let gpu = lf_test_support::gpu();
    let (walls, fluid, _v) = scene("cube_1m.obj");
    let radius = 4.0 * 0.025; // the cubic spline's support, 4r
    let vec4 = |p: &[Vec3]| p.iter().map(|p| [p.x, p.y, p.z, 0.0]).collect::<Vec<_>>();
    let (x, xb) = (
        gpu.upload("x", &vec4(&fluid)),
        gpu.upload("xb", &vec4(&walls)),
    );
    let n = fluid.len();
    let mut boundary_grid = Grid::new(&gpu);
    boundary_grid.build(&gpu, &xb, walls.len(), radius).unwrap();
    let mut fluid_grid = Grid::new(&gpu);
    let time = |name: &str, f: &mut dyn FnMut()| {
        f();
        gpu.wait();
        let t = std::time::Instant::now();
        for _ in 0..40 {
            f();
            gpu.wait();
        }
        eprintln!("{name}: {:.3} ms", t.elapsed().as_secs_f64() * 1e3 / 40.0);
    };
    time("fluid grid build", &mut || {
        fluid_grid.build(&gpu, &x, n, radius).unwrap()
    });
    for (name, cap) in [("row capacity 0", Some(0)), ("adaptive row capacity", None)] {
        for (grid, fluid_to_fluid) in [(&fluid_grid, true), (&boundary_grid, false)] {
            let mut lists = NeighborSearch::new(&gpu);
            if let Some(c) = cap {
                lists.set_row_capacity(c);
            }
            let what = if fluid_to_fluid { "fluid" } else { "boundary" };
            time(
                &format!("{what} lists (count, total, fill), {name}"),
                &mut || {
                    let mut e = gpu.encoder();
                    lists
                        .record_count(&gpu, &mut e, grid, &x, n, fluid_to_fluid)
                        .unwrap();
                    gpu.submit(e);
                    read_totals(&gpu, &mut [&mut lists]).unwrap();
                    let mut e = gpu.encoder();
                    lists.record_fill(&gpu, &mut e, grid, &x).unwrap();
                    gpu.submit(e);
                },
            );
        }
    }
}
