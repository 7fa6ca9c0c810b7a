//! `lf bench-sph`: wall seconds per simulated second, ours and SPlisHSPlasH's.

use std::path::PathBuf;
use std::time::Instant;

use lf_sph::DfsphConfig;

use crate::{CliResult, open_gpu, workspace_path};

use super::example::{example_particles, run_peer};
use super::solvers::{Iterations, dfsph};
use super::{SolverKind, SphArgs};

// bench-sph

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Scene JSON (CConv format).
    #[arg(long, default_value_os_t = workspace_path("assets/scenes/example.json"))]
    scene: PathBuf,
    /// Simulated seconds per run.
    #[arg(long, default_value_t = 1.0)]
    seconds: f64,
    /// Python with pysplishsplash; without it only our solvers run.
    #[arg(long, env = "LF_PEERS_PYTHON")]
    peer_python: Option<PathBuf>,
    /// Which of our solvers to time.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "cpu,gpu")]
    solvers: Vec<SolverKind>,
    #[command(flatten)]
    sph: SphArgs,
}

pub fn bench(adapter: Option<&str>, a: BenchArgs) -> CliResult {
    if !(a.seconds.is_finite() && a.seconds > 0.0) {
        return Err(format!("--seconds must be positive, got {}", a.seconds).into());
    }
    a.sph.check()?;
    let (boundary, x, v) = example_particles(&a.scene)?;
    let mut cfg = DfsphConfig::default();
    a.sph.viscosity.apply(&mut cfg);
    let steps = (a.seconds / cfg.time_step as f64).round() as usize;
    println!(
        "bench-sph: {} ({} fluid, {} boundary), {} s = {steps} steps of dt {}, maxError 0.01%, \
         maxErrorV 0.1%, {}",
        a.scene.display(),
        x.len(),
        boundary.len(),
        a.seconds,
        cfg.time_step,
        a.sph.viscosity.describe()
    );
    let gpu = if a.solvers.contains(&SolverKind::Gpu) {
        Some(open_gpu(adapter)?)
    } else {
        eprintln!("adapter: none (--solvers cpu runs the CPU reference DFSPH only)");
        None
    };
    let mut ours = Vec::new();
    for &kind in &a.solvers {
        let g = match kind {
            SolverKind::Cpu => None,
            SolverKind::Gpu => gpu.as_ref(),
        };
        let mut s = dfsph(
            g,
            cfg.clone(),
            a.sph.volume_factor,
            boundary.clone(),
            x.clone(),
            v.clone(),
        )?;
        let mut its = Iterations::default();
        let t0 = Instant::now();
        for _ in 0..steps {
            its.add(&s.step()?);
        }
        let _ = s.state();
        let secs = t0.elapsed().as_secs_f64() / a.seconds;
        let name = match (kind, g) {
            (SolverKind::Gpu, Some(g)) => format!("gpu on {}", g.describe()),
            _ => format!("cpu ({} threads)", lf_sph::par::default_threads()),
        };
        println!(
            "ours {name}: {secs:.2} s per simulated s ({:.1} ms/step; {})",
            1e3 * secs * a.seconds / steps as f64,
            its.summary()
        );
        ours.push((kind, secs));
    }
    if let Some(py) = &a.peer_python {
        let out = std::env::temp_dir().join(format!("lf-bench-sph-{}.npz", std::process::id()));
        let peer = run_peer(py, &a.scene, a.sph.peer_viscosity, a.seconds, &out);
        let _ = std::fs::remove_file(&out);
        let peer = peer?;
        println!(
            "SPlisHSPlasH 2.19 (pysplishsplash, CPU, OpenMP on all cores, Bender & Koschier \
             2017 viscosity {}): {peer:.2} s per simulated s",
            a.sph.peer_viscosity
        );
        for (kind, secs) in ours {
            println!("ratio ours {kind:?}/SPlisHSPlasH: {:.2}", secs / peer);
        }
    }
    Ok(())
}
