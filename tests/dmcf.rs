//! DMCF's published Liquid3d network (fixtures/dmcf, made by a port to Open3D's ops that
//! agrees with the authors' TensorFlow code to 1.2e-7 m): the CPU twin stage by stage at
//! step 1 of the small scene, then its positions.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use lfluids::sim::ParticleSet;
use lfluids::sim::dmcf::{self, Dmcf, cpu::forward_step_cpu};
use lfluids::sim::learned::{Network, architecture_of, load_network};
use lfluids::sim::reference::{RolloutFixture, max_position_error, rows};

fn fixture(name: &str) -> PathBuf {
    lf_test_support::shared_path("fixtures/dmcf").join(name)
}

fn weights(path: &Path) -> Dmcf {
    let bytes = std::fs::read(path).expect("weights");
    Dmcf::from_bytes(&bytes, path).expect("DMCF weights")
}

fn tensor<const D: usize>(path: &Path, name: &str) -> Vec<[f32; D]> {
    let bytes = std::fs::read(path).expect("fixture");
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("safetensors");
    rows(&st, path, name).expect(name)
}

fn flat<const D: usize>(v: &[[f32; D]]) -> Vec<f32> {
    v.iter().flatten().copied().collect()
}

/// max |a − b| / max |b|.
fn relative(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0f32, |m, x| m.max(x.abs()));
    a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

#[test]
fn cpu_twin_matches_step1_stage_by_stage() {
    lf_test_support::require_shared!("fixtures/dmcf");
    let path = fixture("dmcf_rollout_small.safetensors");
    let fx = RolloutFixture::load(&path).expect("fixture");
    let w = weights(&fixture("dmcf_liquid3d.safetensors"));
    let set = ParticleSet {
        boundary_positions: &fx.box_positions,
        boundary_normals: &fx.box_normals,
        positions: &fx.fluid_positions0,
        velocities: &fx.fluid_velocities0,
    };
    let t = forward_step_cpu(&w, set);
    let n = fx.fluid_positions0.len();

    let advected = tensor::<3>(&path, "step1.advected_positions");
    assert_eq!(t.x_star, advected, "advection is exact");
    let kept: Vec<u32> = tensor::<1>(&path, "step1.box_kept_index")
        .iter()
        .map(|[i]| i.to_bits())
        .collect();
    assert_eq!(t.boundary_kept, kept, "boundary window");
    for (k, name) in [
        (1, "step1.coarse_positions_stride2"),
        (2, "step1.coarse_positions_stride4"),
    ] {
        let want = tensor::<3>(&path, name);
        assert_eq!(t.geometry.sets[k].len(), want.len(), "{name}: count");
        let e = max_position_error(&t.geometry.sets[k], &want);
        assert!(e <= 1e-6, "{name}: {e} m");
    }
    let h0 = tensor::<24>(&path, "step1.input_features_fluid");
    let e = relative(&t.network.h0()[..24 * n], &flat(&h0));
    println!("input layer: {e:.2e} relative");
    assert!(e <= 1e-5, "input layer {e}");
    let hr = tensor::<32>(&path, "step1.hrnet_output_fluid");
    let e = relative(&t.network.hrnet()[..32 * n], &flat(&hr));
    println!("hrnet: {e:.2e} relative");
    assert!(e <= 1e-5, "hrnet {e}");
    let ascc = tensor::<3>(&path, "step1.ascc_output");
    let e = relative(&t.network.ascc, &flat(&ascc));
    println!("ascc: {e:.2e} relative");
    assert!(e <= 1e-5, "ascc {e}");
    let e = max_position_error(&t.x_new, &fx.trajectory[1]);
    println!("step 1 positions: {e:.2e} m");
    assert!(e <= 1e-5, "step 1: {e} m");
}

#[test]
fn release_file_is_recognised_and_validated() {
    lf_test_support::require_shared!("fixtures/dmcf");
    let path = fixture("dmcf_liquid3d.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(architecture_of(&bytes, &path).unwrap(), dmcf::DMCF);
    let net = load_network(&path).expect("loads as DMCF");
    assert_eq!(net.architecture(), dmcf::DMCF);
    assert_eq!(dmcf::parameter_shapes().len(), 49);
    let floats: usize = dmcf::parameter_shapes()
        .iter()
        .map(|(_, s)| s.iter().product::<usize>())
        .sum();
    assert_eq!(floats, 275_084);
}

/// The twin through the fixture's 20 steps (≤ 1e-4 m at step 20; about 4 s a step here).
#[test]
#[ignore = "about 90 s: cargo test --test dmcf -- --ignored"]
fn cpu_twin_follows_the_small_rollout() {
    lf_test_support::require_shared!("fixtures/dmcf");
    let fx = RolloutFixture::load(&fixture("dmcf_rollout_small.safetensors")).expect("fixture");
    let w = weights(&fixture("dmcf_liquid3d.safetensors"));
    let (mut x, mut v) = (fx.fluid_positions0.clone(), fx.fluid_velocities0.clone());
    for step in 1..=20 {
        (x, v) = w.step_cpu(ParticleSet {
            boundary_positions: &fx.box_positions,
            boundary_normals: &fx.box_normals,
            positions: &x,
            velocities: &v,
        });
        let e = max_position_error(&x, &fx.trajectory[step]);
        println!("step {step}: {e:.2e} m");
        let tol = if step == 1 { 1e-5 } else { 1e-4 };
        assert!(e <= tol, "step {step}: {e} m");
    }
}

/// The GPU step on the small scene: ≤ 1e-5 m at step 1, ≤ 1e-4 m after (2 steps here,
/// the fixture's 20 behind `--ignored`).
#[test]
fn gpu_follows_the_small_rollout() {
    gpu_small_rollout(2);
}

#[test]
#[ignore = "minutes on lavapipe: cargo test --test dmcf -- --ignored"]
fn gpu_follows_the_whole_small_rollout() {
    gpu_small_rollout(20);
}

fn gpu_small_rollout(steps: usize) {
    lf_test_support::require_shared!("fixtures/dmcf");
    let fx = RolloutFixture::load(&fixture("dmcf_rollout_small.safetensors")).expect("fixture");
    let w = weights(&fixture("dmcf_liquid3d.safetensors"));
    let gpu = lf_test_support::shared_gpu();
    let mut sim = w
        .simulator(
            gpu,
            ParticleSet {
                boundary_positions: &fx.box_positions,
                boundary_normals: &fx.box_normals,
                positions: &fx.fluid_positions0,
                velocities: &fx.fluid_velocities0,
            },
        )
        .expect("simulator");
    for step in 1..=steps {
        let t = std::time::Instant::now();
        sim.step().expect("step");
        let e = max_position_error(&sim.positions(), &fx.trajectory[step]);
        println!(
            "step {step}: {e:.2e} m ({:.1} s)",
            t.elapsed().as_secs_f64()
        );
        let tol = if step == 1 { 1e-5 } else { 1e-4 };
        assert!(e <= tol, "step {step}: {e} m");
    }
}

/// The release's tensors with `edit` applied, written to a temporary file.
fn edited_release(
    label: &str,
    edit: impl FnOnce(&mut Vec<(String, Vec<usize>, Vec<f32>)>),
) -> PathBuf {
    let path = fixture("dmcf_liquid3d.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> = st
        .tensors()
        .into_iter()
        .map(|(name, v)| {
            (
                name,
                v.shape().to_vec(),
                bytemuck::pod_collect_to_vec(v.data()),
            )
        })
        .collect();
    edit(&mut tensors);
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = tensors
        .iter()
        .map(|(n, s, d)| {
            let view = safetensors::tensor::TensorView::new(
                safetensors::Dtype::F32,
                s.clone(),
                bytemuck::cast_slice(d),
            )
            .unwrap();
            (n.clone(), view)
        })
        .collect();
    let out = std::env::temp_dir().join(format!(
        "lf-dmcf-{}-{label}.safetensors",
        std::process::id()
    ));
    std::fs::write(&out, safetensors::serialize(views, None).unwrap()).unwrap();
    out
}

#[test]
fn bad_weights_name_the_file_and_tensor() {
    lf_test_support::require_shared!("fixtures/dmcf");
    // A missing tensor (the file still reads as DMCF by its half kernel).
    let missing = edited_release("missing", |t| t.retain(|(n, _, _)| n != "conv210_1.kernel"));
    let e = load_network(&missing).err().expect("refused").to_string();
    assert!(
        e.contains(&*missing.to_string_lossy())
            && e.contains("`conv210_1.kernel`")
            && e.contains("missing"),
        "{e}"
    );
    // A half kernel whose symmetry axis is odd (4 of a 7-wide kernel, say).
    let odd = edited_release("odd", |t| {
        let h = t
            .iter_mut()
            .find(|(n, _, _)| n == "sym_conv0.kernel")
            .unwrap();
        h.1 = vec![6, 4, 6, 32, 3];
        h.2 = vec![0.0; 6 * 4 * 6 * 32 * 3];
    });
    let e = load_network(&odd).err().expect("refused").to_string();
    assert!(
        e.contains("`sym_conv0.kernel`") && e.contains("expected shape [6, 3, 6, 32, 3]"),
        "{e}"
    );
    // A non-finite weight.
    let nan = edited_release("nan", |t| {
        let d = t
            .iter_mut()
            .find(|(n, _, _)| n == "dense300_0.bias")
            .unwrap();
        d.2[5] = f32::NAN;
    });
    let e = load_network(&nan).err().expect("refused").to_string();
    assert!(
        e.contains("`dense300_0.bias`") && e.contains("element 5 is not finite"),
        "{e}"
    );
    for p in [missing, odd, nan] {
        std::fs::remove_file(p).ok();
    }
}

/// The backward against difference quotients of the network on the forward's geometry
/// with its ReLU patterns held (`network_masked_cpu`): the network is then linear in each
/// tensor and in v*, so the quotient along a random direction (each entry ± the tensor's
/// RMS, the whole RMS as the step) is the exact directional derivative, up to f32
/// rounding of two forwards (a few 1e-7 of the loss's terms Σ|g·Δx|): within 1e-3 of it
/// plus 2e-7 of the terms, for every tensor and for v*.
#[test]
fn backward_matches_difference_quotients() {
    use lfluids::sim::dmcf::backward::backward_step_cpu;
    use lfluids::sim::dmcf::cpu::network_masked_cpu;
    lf_test_support::require_shared!("fixtures/dmcf");
    let w = weights(&fixture("dmcf_liquid3d.safetensors"));
    let mut rng = lf_test_support::Rng::new(29);
    let [x, v, floor, normals] = lf_test_support::block_over_floor(&mut rng);
    let set = ParticleSet {
        boundary_positions: &floor,
        boundary_normals: &normals,
        positions: &x,
        velocities: &v,
    };
    let t = forward_step_cpu(&w, set);
    let g: Vec<[f32; 3]> = (0..64).map(|_| [rng.sym(), rng.sym(), rng.sym()]).collect();
    let grads = backward_step_cpu(&w, &t.geometry, (&t.f_fluid, &t.f_bound), &t.network, &g);
    // Σ g·Δx in f64 over the f32 corrections, the ReLU patterns of the base point.
    let loss = |w: &Dmcf, f_fluid: &[f32]| -> f64 {
        let o = network_masked_cpu(w, &t.geometry, f_fluid, &t.f_bound, Some(&t.network)).ascc;
        let mut sum = 0f64;
        for (i, g) in g.iter().enumerate() {
            for k in 0..3 {
                sum += f64::from(g[k]) * f64::from(dmcf::OUT_SCALE * o[3 * i + k]);
            }
        }
        sum
    };
    let base = loss(&w, &t.f_fluid);
    // The size of the loss's terms, Σ|g·Δx|: two f32 forwards' rounding is a few 1e-7 of it.
    let scale: f64 = g
        .iter()
        .zip(&t.correction)
        .map(|(g, d)| (0..3).map(|k| f64::from(g[k] * d[k]).abs()).sum::<f64>())
        .sum();
    let dot = |a: &[f32], b: &[f32]| -> f64 {
        a.iter()
            .zip(b)
            .map(|(a, b)| f64::from(*a) * f64::from(*b))
            .sum()
    };
    let mut worst = 0f64;
    let mut check = |what: &str, analytic: f64, shifted: f64| {
        let quotient = shifted - base;
        let e = (quotient - analytic).abs() / (analytic.abs() + 1e-3 * scale);
        println!("{what}: analytic {analytic:.6e}, quotient {quotient:.6e}, {e:.1e}");
        worst = worst.max(e);
        assert!(
            (quotient - analytic).abs() <= 1e-3 * analytic.abs() + 2e-7 * scale,
            "{what}: analytic {analytic:e}, quotient {quotient:e}, terms {scale:e}"
        );
    };
    assert_eq!(grads.params.len(), 49, "a gradient for every tensor");
    for (name, grad) in &grads.params {
        let value = w.get(name);
        let rms = (value.iter().map(|x| x * x).sum::<f32>() / value.len() as f32).sqrt();
        let d: Vec<f32> = value
            .iter()
            .map(|_| if rng.unit() < 0.5 { -rms } else { rms })
            .collect();
        let mut shifted = w.clone();
        let tensor = shifted.tensors.get_mut(name).unwrap();
        tensor.iter_mut().zip(&d).for_each(|(x, d)| *x += d);
        check(name, dot(grad, &d), loss(&shifted, &t.f_fluid));
    }
    // v*: the velocity columns of the fluid's input features, 0.1 m/s along a random direction.
    let d: Vec<f32> = (0..64 * 3).map(|_| 0.1 * rng.sym()).collect();
    let grad_v: Vec<f32> = grads.v_star.iter().flatten().copied().collect();
    let mut f = t.f_fluid.clone();
    for i in 0..64 {
        for k in 0..3 {
            f[4 * i + 1 + k] += d[3 * i + k];
        }
    }
    check("v*", dot(&grad_v, &d), loss(&w, &f));
    println!("worst relative difference {worst:.1e}");
}

use lf_test_support::Rng;
use lfluids::sim::Simulate;
use lfluids::sim::dmcf::cpu::boundary_window;
use lfluids::sim::dmcf::gpu::GpuSimulator;
use lfluids::sim::dmcf::lattice::{centroid, lattice_cpu};
use lfluids::sim::dmcf::points::{advect_gpu, divide_gpu, lattices_gpu, window_gpu};
use lfluids::sim::dmcf::{DT, LATTICE_SPACINGS, OUT_SCALE, advect_cpu};

fn bits<const D: usize>(v: &[[f32; D]]) -> Vec<[u32; D]> {
    v.iter().map(|p| p.map(f32::to_bits)).collect()
}

/// P0 = [x*; b'] of the fixture's step 1, by the twin.
fn fixture_p0(fx: &RolloutFixture) -> Vec<[f32; 3]> {
    let (x_star, _) = advect_cpu(&fx.fluid_positions0, &fx.fluid_velocities0);
    let kept = boundary_window(&x_star, &fx.box_positions);
    let b = kept.iter().map(|&i| fx.box_positions[i as usize]);
    x_star.iter().copied().chain(b).collect()
}

#[test]
fn gpu_point_stages_are_the_twins_on_the_fixture() {
    lf_test_support::require_shared!("fixtures/dmcf");
    let path = fixture("dmcf_rollout_small.safetensors");
    let fx = RolloutFixture::load(&path).expect("fixture");
    let gpu = lf_test_support::shared_gpu();
    let (x, v) = (&fx.fluid_positions0, &fx.fluid_velocities0);
    let (xs, vs) = advect_cpu(x, v);
    let (gx, gv) = advect_gpu(gpu, x, v).expect("advect");
    assert_eq!(bits(&gx), bits(&xs), "x*");
    assert_eq!(bits(&gv), bits(&vs), "v*");
    let kept = window_gpu(gpu, &xs, &fx.box_positions).expect("window");
    assert_eq!(kept, boundary_window(&xs, &fx.box_positions), "window");
    let p0 = fixture_p0(&fx);
    let gpu_sets = lattices_gpu(gpu, &p0, &p0).expect("lattices");
    let c = centroid(&p0);
    for (k, name) in [
        (0, "step1.coarse_positions_stride2"),
        (1, "step1.coarse_positions_stride4"),
    ] {
        let twin = lattice_cpu(&p0, LATTICE_SPACINGS[k]);
        assert_eq!(bits(&gpu_sets[k]), bits(&twin), "{name}: GPU against twin");
        let want = tensor::<3>(&path, name);
        assert_eq!(gpu_sets[k].len(), want.len(), "{name}: count");
        let e = max_position_error(&gpu_sets[k], &want);
        println!("{name}: {} points, {e:.2e} m from the fixture", want.len());
        assert!(e <= 1e-6, "{name}: {e} m");
    }
    println!("centroid: tree {c:?}, f64 sum {:?}", mean_f64(&p0));
}

/// The centroid summed in f64 and rounded once (the twin's order before the GPU's).
fn mean_f64(p: &[[f32; 3]]) -> [f32; 3] {
    let mut s = [0f64; 3];
    for q in p {
        for k in 0..3 {
            s[k] += q[k] as f64;
        }
    }
    s.map(|x| (x / p.len() as f64) as f32)
}

#[test]
fn gpu_point_stages_are_the_twins_on_random_inputs() {
    let gpu = lf_test_support::shared_gpu();
    for (seed, n) in [(1u64, 1usize), (2, 17), (3, 300), (4, 5000)] {
        let mut rng = Rng::new(seed);
        let x = rng.points(n, -1.5, 2.5);
        let v = rng.points(n, -4.0, 4.0);
        let (xs, vs) = advect_cpu(&x, &v);
        let (gx, gv) = advect_gpu(gpu, &x, &v).expect("advect");
        assert_eq!(
            (bits(&gx), bits(&gv)),
            (bits(&xs), bits(&vs)),
            "advect n={n}"
        );
        // Boundary points around the fluid, some exactly on the window's faces.
        let mut b = rng.points(3 * n + 5, -4.0, 5.0);
        let lo = boundary_window(&xs, &[[f32::MIN; 3]]);
        assert!(lo.is_empty());
        let (mn, mx) = xs.iter().fold(([f32::MAX; 3], [f32::MIN; 3]), |(a, z), p| {
            (
                std::array::from_fn(|k| a[k].min(p[k])),
                std::array::from_fn(|k| z[k].max(p[k])),
            )
        });
        b.push([mn[0] - 0.8, mx[1] + 0.8, mn[2] - 0.8]);
        b.push([mx[0] + 0.8, mn[1] - 0.8, mx[2] + 0.8]);
        let kept = window_gpu(gpu, &xs, &b).expect("window");
        assert_eq!(kept, boundary_window(&xs, &b), "window n={n}");
        // The lattices: points on lattice planes and a cloud; tables sized for the
        // points, then for too little (the step grows them).
        let mut p0 = rng.points(n, -1.0, 1.0);
        p0.extend((0..n / 4).map(|i| [0.05 * i as f32, 0.1 * (i % 7) as f32, 0.0]));
        for sized_for in [&p0[..], &p0[..1]] {
            let g = lattices_gpu(gpu, &p0, sized_for).expect("lattices");
            for k in 0..2 {
                let twin = lattice_cpu(&p0, LATTICE_SPACINGS[k]);
                assert_eq!(bits(&g[k]), bits(&twin), "lattice {k}, n={n}");
            }
        }
    }
}

/// Bytes a dense key table over the box of `points` in cells of the finer lattice would
/// take (at least: the box's extent in whole cells, 4 bytes a cell), as the lattices had
/// before the sparse table (docs/design/dmcf.md, "Where it runs").
fn dense_table_bytes(points: &[[f32; 3]]) -> f64 {
    let (lo, hi) = points
        .iter()
        .fold(([f32::MAX; 3], [f32::MIN; 3]), |(a, z), p| {
            (
                std::array::from_fn(|k| a[k].min(p[k])),
                std::array::from_fn(|k| z[k].max(p[k])),
            )
        });
    let v = LATTICE_SPACINGS[0] as f64;
    4.0 * (0..3)
        .map(|k| ((hi[k] - lo[k]) as f64 / v).floor())
        .product::<f64>()
}

/// Particles far off (as the full example's lost ones fly, whose box stopped its step 103
/// when the key table was dense over it): the sparse table holds O(points), so the
/// lattices of a box of far more cells than the largest storage binding holds are built,
/// bit for bit the twin's, and a step with such a particle runs: its point sets the
/// twin's, two runs the same bits, positions within 1e-5 m of the twin's step.
#[test]
fn gpu_lattices_of_far_off_particles_are_the_twins() {
    let gpu = lf_test_support::shared_gpu();
    let limit = gpu.max_binding_bytes() as f64;
    let mut rng = Rng::new(43);
    let mut p0 = rng.points(500, -1.0, 1.0);
    p0.push([-9.2, -24.8, 9.3]);
    p0.push([1000.0, 1000.0, 1000.0]);
    let dense = dense_table_bytes(&p0);
    println!("lattices alone: a dense table of {dense:.2e} bytes (binding {limit:.2e})");
    assert!(dense > limit);
    let a = lattices_gpu(gpu, &p0, &p0).expect("lattices");
    let b = lattices_gpu(gpu, &p0, &p0[..1]).expect("lattices, grown");
    for k in 0..2 {
        let twin = lattice_cpu(&p0, LATTICE_SPACINGS[k]);
        assert_eq!(bits(&a[k]), bits(&twin), "lattice {k}");
        assert_eq!(bits(&b[k]), bits(&twin), "lattice {k}, grown");
    }

    lf_test_support::require_shared!("fixtures/dmcf");
    let w = weights(&fixture("dmcf_liquid3d.safetensors"));
    let [mut x, mut v, floor, normals] = lf_test_support::block_over_floor(&mut rng);
    // One particle 150 m below the floor and 20 m off, falling and flying sideways.
    x.push([20.0, -150.0, -20.0]);
    v.push([4.0, -25.0, -4.0]);
    let set = ParticleSet {
        boundary_positions: &floor,
        boundary_normals: &normals,
        positions: &x,
        velocities: &v,
    };
    let mut sim = GpuSimulator::new(gpu, &w, set).expect("simulator");
    let t = sim.step_traced().expect("step");
    let (xs, _) = advect_cpu(&x, &v);
    let kept = boundary_window(&xs, &floor);
    let p0: Vec<[f32; 3]> = xs
        .iter()
        .copied()
        .chain(kept.iter().map(|&i| floor[i as usize]))
        .collect();
    assert_eq!(bits(&t.sets[0]), bits(&p0), "P0");
    let dense = dense_table_bytes(&p0);
    println!(
        "a step: P0 of {} points, a dense table of {dense:.2e} bytes",
        p0.len()
    );
    assert!(dense > limit);
    for k in 0..2 {
        let twin = lattice_cpu(&p0, LATTICE_SPACINGS[k]);
        println!("P{}: {} points", k + 1, twin.len());
        assert_eq!(bits(&t.sets[k + 1]), bits(&twin), "P{}", k + 1);
    }
    let (xt, _) = w.step_cpu(set);
    let e = max_position_error(&sim.positions(), &xt);
    println!("step 1: {e:.2e} m from the twin's");
    assert!(e <= 1e-5, "{e} m");
    sim.step().expect("step 2");
    let mut again = GpuSimulator::new(gpu, &w, set).expect("simulator");
    again.step().expect("step");
    again.step().expect("step 2");
    let finite = sim
        .positions()
        .iter()
        .all(|p| p.iter().all(|c| c.is_finite()));
    assert!(finite, "step 2: a position is not finite");
    assert_eq!(
        bits(&again.positions()),
        bits(&sim.positions()),
        "positions"
    );
    assert_eq!(
        bits(&again.velocities()),
        bits(&sim.velocities()),
        "velocities"
    );
}

/// `div_rn` (the GPU's correctly rounded division) against the CPU's `/`, bit for bit:
/// random operands over the whole range, subnormals, results that overflow or underflow.
#[test]
fn gpu_division_is_correctly_rounded() {
    let gpu = lf_test_support::shared_gpu();
    let mut rng = Rng::new(7);
    let finite = |rng: &mut Rng| loop {
        let f = f32::from_bits(rng.next_u32());
        if f.is_finite() {
            return f;
        }
    };
    let mut a = Vec::new();
    let mut b = Vec::new();
    for _ in 0..200_000 {
        a.push(finite(&mut rng));
        b.push(finite(&mut rng));
    }
    for _ in 0..50_000 {
        // Ordinary magnitudes (the stages' own: positions over spacings, counts, dt).
        a.push(rng.uniform(-3.0, 3.0));
        b.push([0.05, 0.1, DT, 3.0, 20491.0][rng.next_u32() as usize % 5]);
    }
    let specials = [
        0.0,
        -0.0,
        1.0,
        f32::MIN_POSITIVE,
        1e-45,
        3e-39,
        f32::MAX,
        -f32::MAX,
        f32::INFINITY,
        f32::NAN,
        0.1,
        3.0,
    ];
    for &x in &specials {
        for &y in &specials {
            a.push(x);
            b.push(y);
        }
    }
    let q = divide_gpu(gpu, &a, &b);
    let mut wrong = 0;
    for i in 0..a.len() {
        let want = a[i] / b[i];
        let same = q[i].to_bits() == want.to_bits() || (q[i].is_nan() && want.is_nan());
        if !same {
            if wrong < 10 {
                println!("{:e} / {:e}: {:e}, not {:e}", a[i], b[i], q[i], want);
            }
            wrong += 1;
        }
    }
    assert_eq!(wrong, 0, "{wrong} of {} quotients differ", a.len());
}

/// One GPU step on the small scene twice: the same bits; its point sets the twin's, bit
/// for bit, and its correction the twin's formula on its own ASCC output.
#[test]
fn gpu_step_is_deterministic_and_its_point_sets_are_the_twins() {
    lf_test_support::require_shared!("fixtures/dmcf");
    let fx = RolloutFixture::load(&fixture("dmcf_rollout_small.safetensors")).expect("fixture");
    let w = weights(&fixture("dmcf_liquid3d.safetensors"));
    let gpu = lf_test_support::shared_gpu();
    let set = ParticleSet {
        boundary_positions: &fx.box_positions,
        boundary_normals: &fx.box_normals,
        positions: &fx.fluid_positions0,
        velocities: &fx.fluid_velocities0,
    };
    let mut a = GpuSimulator::new(gpu, &w, set).expect("simulator");
    let t = a.step_traced().expect("step");
    let (x, v) = (&fx.fluid_positions0, &fx.fluid_velocities0);
    let (xs, vs) = advect_cpu(x, v);
    assert_eq!((bits(&t.x_star), bits(&t.v_star)), (bits(&xs), bits(&vs)));
    assert_eq!(t.boundary_kept, boundary_window(&xs, &fx.box_positions));
    let p0 = fixture_p0(&fx);
    assert_eq!(bits(&t.sets[0]), bits(&p0), "P0");
    for k in 0..2 {
        let twin = lattice_cpu(&p0, LATTICE_SPACINGS[k]);
        assert_eq!(bits(&t.sets[k + 1]), bits(&twin), "P{}", k + 1);
    }
    let (xa, va) = (a.positions(), a.velocities());
    let x_new: Vec<[f32; 3]> = (0..x.len())
        .map(|i| std::array::from_fn(|k| xs[i][k] + OUT_SCALE * t.ascc[3 * i + k]))
        .collect();
    let v_new: Vec<[f32; 3]> = (0..x.len())
        .map(|i| std::array::from_fn(|k| (x_new[i][k] - x[i][k]) / DT))
        .collect();
    assert_eq!(
        (bits(&xa), bits(&va)),
        (bits(&x_new), bits(&v_new)),
        "correction"
    );
    let mut b = w.simulator(gpu, set).expect("simulator");
    b.step().expect("step");
    assert_eq!(bits(&b.positions()), bits(&xa), "positions, second run");
    assert_eq!(bits(&b.velocities()), bits(&va), "velocities, second run");
    let e = max_position_error(&xa, &fx.trajectory[1]);
    println!("step 1: {e:.2e} m from the fixture");
    assert!(e <= 1e-5);
}

/// ‖a − b‖₂ / ‖b‖₂ in f64.
fn relative_l2(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let (mut d, mut n) = (0f64, 0f64);
    for (x, y) in a.iter().zip(b) {
        d += (f64::from(*x) - f64::from(*y)).powi(2);
        n += f64::from(*y).powi(2);
    }
    (d / n.max(f64::MIN_POSITIVE)).sqrt()
}

/// The GPU step's forward and backward (`GpuBackward`) against the twin
/// (`backward_step_cpu`) on the twin's geometry, which is the GPU's bit for bit (checked):
/// relative L2 ≤ 1e-4 per tensor and for ∂/∂v*. Both run the same stages in the same order,
/// so they differ only in the order of the layers' inner sums (GEMMs, the transposed
/// convs' neighbour order, the kernel gradients' chunked running sums) and in the
/// geometry's sqrt/atan/division, a few ulps per term, grown by the network's depth and
/// cancellation in the longer sums (measured on lavapipe ≤ 4.5e-6 on the block, ≤ 2.8e-5
/// on the small scene, where a ReLU that flips between the two forwards also counts), so
/// 1e-4 leaves room without letting a wrong term through (without the residual the block
/// gives 0.67). Then a second simulator and backward: the same bits.
fn gpu_backward_matches_the_twin_on(set: ParticleSet<'_>, w: &Dmcf, rng: &mut Rng, what: &str) {
    use lfluids::sim::dmcf::backward::backward_step_cpu;
    use lfluids::sim::dmcf::gpu_backward::GpuBackward;
    let gpu = lf_test_support::shared_gpu();
    let n = set.positions.len();
    let g: Vec<[f32; 3]> = (0..n).map(|_| [rng.sym(), rng.sym(), rng.sym()]).collect();
    let t = forward_step_cpu(w, set);
    let cpu = backward_step_cpu(w, &t.geometry, (&t.f_fluid, &t.f_bound), &t.network, &g);
    let mut runs = Vec::new();
    for run in 0..2 {
        let mut sim = GpuSimulator::new(gpu, w, set).expect("simulator");
        let mut bwd = GpuBackward::new(gpu, w).expect("backward");
        if run == 0 {
            // Warm-up: pipelines and buffers; the timed pair below reuses them.
            let tr = sim.step_traced().expect("step");
            for k in 0..3 {
                assert_eq!(bits(&tr.sets[k]), bits(&t.geometry.sets[k]), "P{k}");
            }
            bwd.backward_step(gpu, &sim, &g).expect("backward");
            sim.set_fluid(set.positions, set.velocities);
        }
        let start = std::time::Instant::now();
        sim.step().expect("step");
        let _ = sim.positions();
        let fwd = start.elapsed();
        let grads = bwd.backward_step(gpu, &sim, &g).expect("backward");
        let total = start.elapsed();
        if run == 0 {
            println!(
                "{what}: forward {:.3} s, backward with readback {:.3} s (warm)",
                fwd.as_secs_f64(),
                (total - fwd).as_secs_f64()
            );
        }
        runs.push(grads);
    }
    let gpu_grads = &runs[0];
    assert_eq!(gpu_grads.params.len(), 49, "a gradient for every tensor");
    let mut worst: BTreeMap<&str, f64> = BTreeMap::new();
    for (name, c) in &cpu.params {
        let e = relative_l2(&gpu_grads.params[name], c);
        let group = if name == "sym_conv0.kernel" {
            "ascc half kernel"
        } else {
            match (name.contains("conv"), name.ends_with(".bias")) {
                (true, false) => "conv kernels",
                (true, true) => "conv biases",
                (false, false) => "dense kernels",
                (false, true) => "dense biases",
            }
        };
        let m = worst.entry(group).or_default();
        *m = m.max(e);
        assert!(e <= 1e-4, "{what}: {name}: relative L2 {e:.2e}");
    }
    let e = relative_l2(&flat(&gpu_grads.v_star), &flat(&cpu.v_star));
    worst.insert("v*", e);
    let list: Vec<String> = worst.iter().map(|(k, e)| format!("{k} {e:.1e}")).collect();
    println!("{what}: largest relative L2 per group: {}", list.join(", "));
    assert!(e <= 1e-4, "{what}: ∂/∂v*: relative L2 {e:.2e}");
    let bits_of = |g: &lfluids::sim::dmcf::backward::StepGrads| {
        let mut b: Vec<(String, Vec<u32>)> = g
            .params
            .iter()
            .map(|(k, v)| (k.clone(), v.iter().map(|x| x.to_bits()).collect()))
            .collect();
        b.push((
            "v*".into(),
            flat(&g.v_star).iter().map(|x| x.to_bits()).collect(),
        ));
        b
    };
    assert!(
        bits_of(&runs[0]) == bits_of(&runs[1]),
        "{what}: second run's bits"
    );
}

#[test]
fn gpu_backward_matches_the_twin_on_a_block() {
    lf_test_support::require_shared!("fixtures/dmcf");
    let w = weights(&fixture("dmcf_liquid3d.safetensors"));
    let mut rng = Rng::new(31);
    let [x, v, floor, normals] = lf_test_support::block_over_floor(&mut rng);
    let set = ParticleSet {
        boundary_positions: &floor,
        boundary_normals: &normals,
        positions: &x,
        velocities: &v,
    };
    gpu_backward_matches_the_twin_on(set, &w, &mut rng, "64-particle block");
}

#[test]
#[ignore = "about 130 s on lavapipe with 2 cores (the twin's backward and the GPU's on 20,491 rows); run with --ignored"]
fn gpu_backward_matches_the_twin_on_the_small_scene() {
    lf_test_support::require_shared!("fixtures/dmcf");
    let fx = RolloutFixture::load(&fixture("dmcf_rollout_small.safetensors")).expect("fixture");
    let w = weights(&fixture("dmcf_liquid3d.safetensors"));
    let set = ParticleSet {
        boundary_positions: &fx.box_positions,
        boundary_normals: &fx.box_normals,
        positions: &fx.fluid_positions0,
        velocities: &fx.fluid_velocities0,
    };
    gpu_backward_matches_the_twin_on(set, &w, &mut Rng::new(37), "small scene, step 1");
}

/// A list's geometry chunked over its receivers (as one past the largest storage binding
/// is: the full example's 250 steps) gives the unchunked step's bits: three steps of the
/// block over a floor with every ordinary list cut into many chunks against one binding
/// each, positions, velocities and the ASCC output compared bit for bit.
#[test]
fn gpu_chunked_geometry_gives_the_unchunked_bits() {
    lf_test_support::require_shared!("fixtures/dmcf");
    let w = weights(&fixture("dmcf_liquid3d.safetensors"));
    let mut rng = Rng::new(41);
    let [x, v, floor, normals] = lf_test_support::block_over_floor(&mut rng);
    let set = ParticleSet {
        boundary_positions: &floor,
        boundary_normals: &normals,
        positions: &x,
        velocities: &v,
    };
    let gpu = lf_test_support::shared_gpu();
    let mut whole = GpuSimulator::new(gpu, &w, set).expect("simulator");
    let mut chunked = GpuSimulator::new(gpu, &w, set).expect("simulator");
    // 4 KiB: 256 pairs a chunk.
    chunked.set_geometry_chunk_bytes(4096);
    for step in 1..=3 {
        let a = whole.step_traced().expect("step");
        let b = chunked.step_traced().expect("chunked step");
        assert!(whole.geometry_chunks().iter().all(|&c| c == 0));
        let chunks = chunked.geometry_chunks();
        println!("step {step}: chunks per list {chunks:?}");
        // Every ordinary list chunked (the ASCC's, the one without, keeps one binding).
        assert_eq!(chunks.iter().filter(|&&c| c == 0).count(), 1, "{chunks:?}");
        assert!(chunks.iter().filter(|&&c| c > 2).count() >= 8, "{chunks:?}");
        assert_eq!(a.ascc.len(), b.ascc.len());
        let same = a
            .ascc
            .iter()
            .zip(&b.ascc)
            .all(|(p, q)| p.to_bits() == q.to_bits());
        assert!(same, "step {step}: ASCC output");
        assert_eq!(
            bits(&whole.positions()),
            bits(&chunked.positions()),
            "step {step}"
        );
        assert_eq!(
            bits(&whole.velocities()),
            bits(&chunked.velocities()),
            "step {step}"
        );
    }
}

/// Where the GPU's small rollout and the twin's part, and whether that is rounding grown
/// by the flow (docs/design/dmcf.md, "Accuracy"), over the impact: from the fixture's
/// state at step 14 (v = (x14 − x13)/dt, the step's own formula), per step to 20: the
/// GPU's and the twin's distance to the fixture, their distance to each other, the twin's
/// one step from the GPU's own state against the GPU's step (what one step adds), and a
/// second twin run from positions moved by ±1e-7 m (about one ulp at 1 m) against the
/// first.
#[test]
#[ignore = "about 10 minutes on lavapipe: cargo test --test dmcf -- --ignored gpu_and_twin_part"]
fn gpu_and_twin_part_by_rounding_grown_by_the_flow() {
    use lfluids::sim::learned::Simulate;
    const START: usize = 14;
    lf_test_support::require_shared!("fixtures/dmcf");
    let fx = RolloutFixture::load(&fixture("dmcf_rollout_small.safetensors")).expect("fixture");
    let w = weights(&fixture("dmcf_liquid3d.safetensors"));
    let gpu = lf_test_support::shared_gpu();
    let set = |x: &'_ [[f32; 3]], v: &'_ [[f32; 3]]| -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        w.step_cpu(ParticleSet {
            boundary_positions: &fx.box_positions,
            boundary_normals: &fx.box_normals,
            positions: x,
            velocities: v,
        })
    };
    let (x0, xb) = (&fx.trajectory[START], &fx.trajectory[START - 1]);
    let v0: Vec<[f32; 3]> = x0
        .iter()
        .zip(xb)
        .map(|(a, b)| std::array::from_fn(|k| (a[k] - b[k]) / dmcf::DT))
        .collect();
    let mut sim = GpuSimulator::new(
        gpu,
        &w,
        ParticleSet {
            boundary_positions: &fx.box_positions,
            boundary_normals: &fx.box_normals,
            positions: x0,
            velocities: &v0,
        },
    )
    .expect("simulator");
    let mut rng = Rng::new(43);
    let (mut xt, mut vt) = (x0.clone(), v0.clone());
    let mut xp: Vec<[f32; 3]> = xt
        .iter()
        .map(|p| p.map(|c| c + if rng.sym() < 0.0 { -1e-7 } else { 1e-7 }))
        .collect();
    let mut vp = vt.clone();
    let (mut xg, mut vg) = (xt.clone(), vt.clone());
    let mut last = (f32::NAN, f32::NAN);
    for step in START + 1..=20 {
        let (x1, _) = set(&xg, &vg);
        sim.step().expect("step");
        (xg, vg) = (sim.positions(), sim.velocities());
        (xt, vt) = set(&xt, &vt);
        (xp, vp) = set(&xp, &vp);
        let gt = max_position_error(&xg, &xt);
        let pt = max_position_error(&xp, &xt);
        let one = max_position_error(&x1, &xg);
        println!(
            "step {step}: GPU {:.2e}, twin {:.2e}, perturbed twin {:.2e} m from the fixture; \
             GPU-twin {gt:.2e} (x{:.1}), one step {one:.2e}; perturbed-twin {pt:.2e} (x{:.1})",
            max_position_error(&xg, &fx.trajectory[step]),
            max_position_error(&xt, &fx.trajectory[step]),
            max_position_error(&xp, &fx.trajectory[step]),
            gt / last.0,
            pt / last.1,
        );
        last = (gt, pt);
        // One step from the same state adds only rounding: far below the 1e-4 m budget.
        assert!(one <= 1e-5, "step {step}: one step {one} m");
    }
}
