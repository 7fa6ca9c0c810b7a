//! DMCF's published Liquid3d network (fixtures/dmcf, made by a port to Open3D's ops that
//! agrees with the authors' TensorFlow code to 1.2e-7 m): the CPU twin stage by stage at
//! step 1 of the small scene, then its positions.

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
        assert_eq!(t.sets[k].len(), want.len(), "{name}: count");
        let e = max_position_error(&t.sets[k], &want);
        assert!(e <= 1e-6, "{name}: {e} m");
    }
    let h0 = tensor::<24>(&path, "step1.input_features_fluid");
    let e = relative(&t.h0[..24 * n], &flat(&h0));
    println!("input layer: {e:.2e} relative");
    assert!(e <= 1e-5, "input layer {e}");
    let hr = tensor::<32>(&path, "step1.hrnet_output_fluid");
    let e = relative(&t.hrnet[..32 * n], &flat(&hr));
    println!("hrnet: {e:.2e} relative");
    assert!(e <= 1e-5, "hrnet {e}");
    let ascc = tensor::<3>(&path, "step1.ascc_output");
    let e = relative(&t.ascc, &flat(&ascc));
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
