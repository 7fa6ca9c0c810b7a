//! `lf bench --gns`: GNS as LagrangeBench 0.2.0 defines it (latent 128, 10 blocks, 2
//! layers per MLP, type embedding 16) with the seeded weights the peer draws bit for bit
//! ([`Gns::seeded`], seed 30; no trained model is needed to time a step), on the example
//! scene's 8,000-particle fluid cube (the `dlf_rollout_full` fixture's initial state, no
//! boundary particles). The connectivity radius is by default LagrangeBench's convention,
//! about 1.45 particle spacings: 0.0725 m at the example's 0.05 m spacing (19 neighbours a
//! particle in the bulk, each its own). The example's own radius, the CConv network's
//! filter radius 0.1125 m (`--gns-radius 0.1125`: 2.25 spacings, 57 neighbours, about
//! 400k edges), needs a 206 MB edge-latent binding, over lavapipe's 128 MiB limit: a GPU's.
//!
//! Timed, each a median after warm-up: one GPU step (neighbour search, features, network,
//! integrator) and one training sample (`GpuSimulator::gradients`: the forward and the
//! backward of `L = Σ acc·w` to every parameter), and in the same command LagrangeBench's
//! `jax.jit`-ed step and `jax.jit(jax.grad(loss))` on the same particles and weights
//! (peers/gns/gns_bench.py, JAX on the CPU pinned to 2 cores).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use lf_gpu::Gpu;
use lf_sim::ParticleSet;
use lf_sim::Simulate;
use lf_sim::gns::gpu::GpuSimulator;
use lf_sim::gns::{Gns, GnsConfig, GnsState, seeded_uniform};
use lf_sim::reference::RolloutFixture;

use super::{Args, host, median};
use crate::{CliResult, fixture, workspace_path};

/// The seed of the weights and of the loss weights (the peer's fixtures' seed).
const SEED: u64 = 30;
/// The example's frame interval (CConv's 50 Hz): the history's frames `v·dt` apart.
const DT: f32 = 0.02;
/// The example's container, 2 × 4 × 2 m, shifted to start at the origin (jax_md's cell
/// list wants non-negative coordinates; the fluid is shifted with it, so every feature
/// is the unshifted scene's).
const SHIFT: [f32; 3] = [1.0, 0.0, 1.0];
const BOUNDS: [[f32; 2]; 3] = [[0.0, 2.0], [0.0, 4.0], [0.0, 2.0]];

/// The config: LagrangeBench's defaults around the example's radius and container, with
/// statistics of the order of a falling 1 m cube at 50 Hz (they change no timing).
fn config(radius: f32) -> GnsConfig {
    let stats = [
        [0.006, -0.004, 0.004],
        [0.004, 0.006, 0.004],
        [0.0, -8e-5, 0.0],
        [4e-4, 4e-4, 4e-4],
    ];
    let mut c = GnsConfig::lagrangebench(radius, BOUNDS, stats);
    c.dt = DT;
    c
}

/// The scene for the peer: the state's frames as `position_history [n, h + 1, 3]`, the
/// types, the loss weights and the config.
fn write_scene(path: &Path, gns: &Gns, state: &GnsState, w: &[f32]) -> CliResult {
    let n = state.positions().len();
    let h1 = state.frames.len();
    let mut hist = Vec::with_capacity(n * h1 * 3);
    for i in 0..n {
        for f in &state.frames {
            hist.extend_from_slice(&f[i]);
        }
    }
    let types = vec![0i32; n];
    let cfg = gns.config.to_json();
    let mut cfg = cfg.as_object().cloned().unwrap_or_default();
    cfg.insert("seed".into(), SEED.into());
    let meta = std::collections::HashMap::from([(
        lf_sim::CONFIG_KEY.to_string(),
        serde_json::Value::Object(cfg).to_string(),
    )]);
    let f32 = safetensors::Dtype::F32;
    let tensors = vec![
        (
            "position_history",
            view(f32, vec![n, h1, 3], bytemuck::cast_slice(&hist))?,
        ),
        (
            "particle_type",
            view(
                safetensors::Dtype::I32,
                vec![n],
                bytemuck::cast_slice(&types),
            )?,
        ),
        (
            "loss_weights",
            view(f32, vec![n, 3], bytemuck::cast_slice(w))?,
        ),
    ];
    let bytes = safetensors::serialize(tensors, Some(meta)).map_err(|e| format!("{e}"))?;
    std::fs::write(path, bytes).map_err(|e| format!("{}: {e}", path.display()).into())
}

fn view<'a>(
    dtype: safetensors::Dtype,
    shape: Vec<usize>,
    data: &'a [u8],
) -> CliResult<safetensors::tensor::TensorView<'a>> {
    safetensors::tensor::TensorView::new(dtype, shape, data).map_err(|e| format!("{e}").into())
}

/// Median ms of `f` over `n` runs after `warm`, and every run's ms.
fn timed(warm: usize, n: usize, mut f: impl FnMut() -> CliResult) -> CliResult<(f64, Vec<f64>)> {
    let mut times = Vec::new();
    for i in 0..warm + n {
        let t = Instant::now();
        f()?;
        if i >= warm {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok((median(times.clone()), times))
}

pub fn run(gpu: &Gpu, a: &Args) -> CliResult {
    let fx = RolloutFixture::load(&fixture::rollout_full())?;
    let x: Vec<[f32; 3]> = fx
        .fluid_positions0
        .iter()
        .map(|p| std::array::from_fn(|k| p[k] + SHIFT[k]))
        .collect();
    let v = &fx.fluid_velocities0;
    let gns = Gns::seeded(config(a.gns_radius), SEED);
    let set = ParticleSet {
        boundary_positions: &[],
        boundary_normals: &[],
        positions: &x,
        velocities: v,
    };
    let state = GnsState::from_set(&gns.config, set);
    let n = x.len();
    let steps = a.steps.max(1);
    let train_steps = steps.min(3);

    let mut sim = GpuSimulator::from_state(gpu, &gns, &state);
    let (ms, times) = timed(2, steps, || {
        sim.step()?;
        gpu.wait();
        Ok(())
    })?;
    let edges = sim.neighbour_lists().index.len();

    let w: Vec<f32> = seeded_uniform("loss_weights", SEED, 3 * n)
        .into_iter()
        .map(|u| 2.0 * u - 1.0)
        .collect();
    let mut sim = GpuSimulator::from_state(gpu, &gns, &state);
    let (train_ms, train_times) = timed(1, train_steps, || {
        sim.gradients(&w)?;
        Ok(())
    })?;

    println!("machine: {}", host());
    println!(
        "scene: the example's fluid cube, {n} particles, radius {} m, {edges} edges \
         ({:.1} a particle, each its own neighbour); GNS latent {}, {} blocks, seeded",
        a.gns_radius,
        edges as f64 / n as f64,
        gns.config.latent,
        gns.config.blocks
    );
    println!(
        "engine: {ms:.1} ms/step (median of {times:.0?} after 2 warm-up) on {}",
        gpu.describe()
    );
    println!(
        "engine: {train_ms:.1} ms per training sample (forward + backward to every \
         parameter; median of {train_times:.0?} after 1 warm-up)"
    );
    let python = a
        .gns_python
        .clone()
        .unwrap_or_else(|| workspace_path("peers/gns/.venv/bin/python"));
    if !python.exists() {
        println!(
            "peer: no LagrangeBench venv at {} (peers/gns/setup.sh makes it): the engine's \
             figures only",
            python.display()
        );
        return Ok(());
    }
    let scene: PathBuf =
        std::env::temp_dir().join(format!("lf-bench-gns-{}.safetensors", std::process::id()));
    write_scene(&scene, &gns, &state, &w)?;
    let script = workspace_path("peers/gns/gns_bench.py");
    let mut cmd = Command::new(&python);
    cmd.arg(&script).arg(&scene).args([
        "--steps",
        &steps.to_string(),
        "--train-steps",
        &train_steps.to_string(),
        "--threads",
        "2",
    ]);
    let figures = crate::peer::figures(
        cmd,
        &script,
        &["median_step_ms", "train_sample_median_ms", "edges"],
    );
    let _ = std::fs::remove_file(&scene);
    let [peer_ms, peer_train_ms, peer_edges] = figures?[..] else {
        unreachable!("three keys asked")
    };
    println!(
        "lagrangebench: {peer_ms:.1} ms/step (jax.jit of neighbour update + features + GNS + \
         integrator, {peer_edges} edges; CPU, 2 cores)"
    );
    println!("lagrangebench: {peer_train_ms:.1} ms per training sample (jax.jit(jax.grad(loss)))");
    println!("ratio engine/lagrangebench (step): {:.2}", ms / peer_ms);
    println!(
        "ratio engine/lagrangebench (training sample): {:.2}",
        train_ms / peer_train_ms
    );
    Ok(())
}
