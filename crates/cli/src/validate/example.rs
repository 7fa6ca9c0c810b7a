//! `lf validate example`: the CConv example scene run by our solver and by SPlisHSPlasH 2.19.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use glam::{DVec3, Vec3};
use lf_scene::Scene;
use lf_sph::{
    CubicKernel, DfsphConfig, Particles, StaticBoundary, UniformGrid, compute_densities,
    find_neighborhoods, sample_boundary,
};
use serde_json::{Value, json};

use crate::{CliResult, fixture, workspace_path};

use super::solvers::{Iterations, SPLISHSPLASH_219_VOLUME_FACTOR, dfsph, open_solver_gpu};
use super::{SolverKind, SphArgs};

#[derive(clap::Args)]
pub struct ExampleArgs {
    /// Scene JSON (CConv format) with one wall and fluids present at frame 0.
    #[arg(long, default_value_os_t = workspace_path("assets/scenes/example.json"))]
    scene: PathBuf,
    /// Simulated seconds.
    #[arg(long, default_value_t = 2.0)]
    seconds: f64,
    /// Python with pysplishsplash (see ../shared/peers/setup.sh); runs
    /// `../shared/peers/sph_reference.py` on the scene.
    #[arg(long, env = "LF_PEERS_PYTHON")]
    peer_python: Option<PathBuf>,
    /// An `.npz` that `sph_reference.py` wrote for this scene, instead of running it (still
    /// needs --peer-python to read it; `--keep-peer` writes one).
    #[arg(long)]
    peer_npz: Option<PathBuf>,
    /// Keep the peer's `.npz` here.
    #[arg(long)]
    keep_peer: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = SolverKind::Cpu)]
    solver: SolverKind,
    #[command(flatten)]
    sph: SphArgs,
    /// Print every k-th frame (the summary covers all).
    #[arg(long, default_value_t = 5)]
    every: usize,
}

const FPS: f64 = 50.0;

/// The peer's scene JSON (`sph_reference.py`'s format) for a CConv scene file.
fn peer_scene(scene: &Path, viscosity: f64) -> CliResult<Value> {
    let text = std::fs::read_to_string(scene).map_err(|e| format!("{}: {e}", scene.display()))?;
    let js = lf_scene::parse_scene_json(&text, scene)?;
    let base = scene.parent().unwrap_or(Path::new("."));
    let abs = |p: &str| {
        let p = base.join(p);
        std::fs::canonicalize(&p).map_err(|e| format!("{}: {}: {e}", scene.display(), p.display()))
    };
    let [wall] = js.walls.as_slice() else {
        return Err(format!(
            "{}: walls: the SPlisHSPlasH peer takes exactly one wall, got {}",
            scene.display(),
            js.walls.len()
        )
        .into());
    };
    if wall.translation != [0.0; 3] {
        return Err(format!(
            "{}: walls[0].translation: the peer's box is not translated, expected [0, 0, 0]",
            scene.display()
        )
        .into());
    }
    let mut fluids = Vec::new();
    for (i, f) in js.fluids.iter().enumerate() {
        if (f.start, f.stop) != (0, 1) {
            return Err(format!(
                "{}: fluids[{i}]: emitters are not supported, expected start 0, stop 1",
                scene.display()
            )
            .into());
        }
        fluids.push(json!({
            "obj": abs(&f.path)?,
            "translation": f.translation,
            "velocity": f.velocity,
        }));
    }
    Ok(json!({
        "box": abs(&wall.path)?,
        "fluids": fluids,
        "viscosity": viscosity,
        "density": 1000,
    }))
}

/// The system's libGLdispatch, which pysplishsplash needs preloaded (peers README).
fn gl_dispatch() -> Option<String> {
    let o = Command::new("ldconfig").arg("-p").output().ok()?;
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .find(|l| l.contains("libGLdispatch.so.0"))
        .and_then(|l| l.split_whitespace().last().map(str::to_string))
}

/// Runs `sph_reference.py` on `scene` for `seconds` and writes its `.npz` to `out`;
/// returns its `s_per_sim_second`.
pub(super) fn run_peer(
    python: &Path,
    scene: &Path,
    viscosity: f64,
    seconds: f64,
    out: &Path,
) -> CliResult<f64> {
    let dir = std::env::temp_dir().join(format!("lf-validate-peer-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let scene_json = dir.join("scene.json");
    let js = peer_scene(scene, viscosity)?;
    crate::atomic_write(
        &scene_json,
        serde_json::to_string_pretty(&js).unwrap().as_bytes(),
    )?;
    let script = fixture::shared("peers/sph_reference.py");
    let mut cmd = Command::new(python);
    cmd.arg(&script)
        .arg(&scene_json)
        .arg(out)
        .args(["--seconds", &seconds.to_string()]);
    if std::env::var_os("LD_PRELOAD").is_none()
        && let Some(lib) = gl_dispatch()
    {
        cmd.env("LD_PRELOAD", lib);
    }
    eprintln!(
        "peer: {} {} ({seconds} s; SPlisHSPlasH prints its own progress)",
        script.display(),
        scene_json.display()
    );
    let seconds = crate::peer::figure(cmd, &script, "s_per_sim_second");
    let _ = std::fs::remove_dir_all(&dir);
    seconds
}

/// The peer's frames: positions and velocities per frame, and its wall seconds.
struct PeerRun {
    positions: Vec<Vec<Vec3>>,
    velocities: Vec<Vec<Vec3>>,
    wall_seconds: f64,
}

/// Reads `sph_reference.py`'s `.npz` through the peer's numpy (raw little-endian f32).
fn read_peer(python: &Path, npz: &Path) -> CliResult<PeerRun> {
    let dir = std::env::temp_dir().join(format!("lf-validate-npz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let code = "import sys, numpy as np\n\
                d = np.load(sys.argv[1])\n\
                d['pos'].astype('<f4').tofile(sys.argv[2] + '/pos')\n\
                d['vel'].astype('<f4').tofile(sys.argv[2] + '/vel')\n\
                print(d['pos'].shape[0], d['pos'].shape[1], float(d['wall_seconds']))\n";
    let o = Command::new(python)
        .args(["-c", code])
        .arg(npz)
        .arg(&dir)
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    let read = |name: &str| -> CliResult<Vec<f32>> {
        let p = dir.join(name);
        let b = std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))?;
        Ok(b.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    };
    let result = (|| {
        if !o.status.success() {
            return Err(format!(
                "cannot read {}: {}",
                npz.display(),
                String::from_utf8_lossy(&o.stderr)
            )
            .into());
        }
        let text = String::from_utf8_lossy(&o.stdout);
        let w: Vec<&str> = text.split_whitespace().collect();
        let [frames, n, wall] = w.as_slice() else {
            return Err(format!("unexpected reply reading {}: {text}", npz.display()).into());
        };
        let (frames, n): (usize, usize) = (frames.parse().unwrap(), n.parse().unwrap());
        let split = |f: Vec<f32>| -> Vec<Vec<Vec3>> {
            f.chunks_exact(3 * n)
                .map(|fr| fr.chunks_exact(3).map(Vec3::from_slice).collect())
                .collect()
        };
        let (pos, vel) = (split(read("pos")?), split(read("vel")?));
        if pos.len() != frames || vel.len() != frames {
            return Err(format!("{}: truncated arrays", npz.display()).into());
        }
        Ok(PeerRun {
            positions: pos,
            velocities: vel,
            wall_seconds: wall.parse().unwrap_or(f64::NAN),
        })
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// Mean density of `x` by our `compute_densities` (cubic kernel, Akinci boundary of
/// `boundary` with its volumes): the same function for both runs' particles.
struct DensityProbe {
    kernel: CubicKernel,
    volume: f32,
    density0: f32,
    boundary: StaticBoundary,
    grid: UniformGrid,
}

impl DensityProbe {
    /// Fluid particle volume `factor·(2r)³`.
    fn new(cfg: &DfsphConfig, factor: f32, boundary: Vec<Vec3>) -> Self {
        let kernel = cfg.kernel();
        let grid = UniformGrid::new(&boundary, kernel.radius);
        let d = 2.0 * cfg.particle_radius;
        DensityProbe {
            boundary: StaticBoundary::new(boundary, &kernel),
            grid,
            kernel,
            volume: factor * d * d * d,
            density0: cfg.density0,
        }
    }

    fn mean(&self, x: &[Vec3]) -> f64 {
        let threads = lf_sph::par::default_threads();
        let nb = find_neighborhoods(
            x,
            &self.boundary.positions,
            &self.grid,
            self.kernel.radius,
            threads,
        );
        let p = Particles {
            kernel: &self.kernel,
            volume: self.volume,
            x,
            xb: &self.boundary.positions,
            vb: &self.boundary.volumes,
            nb: &nb,
            threads,
        };
        let mut rho = vec![0.0; x.len()];
        compute_densities(&p, self.density0, &mut rho);
        rho.iter().map(|&r| r as f64).sum::<f64>() / rho.len().max(1) as f64
    }
}

fn centre_of_mass(x: &[Vec3]) -> DVec3 {
    x.iter().map(|p| p.as_dvec3()).sum::<DVec3>() / x.len().max(1) as f64
}

/// The largest particle speed, m/s.
fn max_speed(v: &[Vec3]) -> f32 {
    v.iter().map(|v| v.length()).fold(0.0, f32::max)
}

fn kinetic_energy(mass: f64, v: &[Vec3]) -> f64 {
    0.5 * mass * v.iter().map(|v| v.as_dvec3().length_squared()).sum::<f64>()
}

fn to_arrays(x: &[Vec3]) -> Vec<[f32; 3]> {
    x.iter().map(|p| p.to_array()).collect()
}

/// The example scene's particles as our solver sees them.
/// Boundary positions, fluid positions, fluid velocities.
type SceneParticles = (Vec<Vec3>, Vec<Vec3>, Vec<Vec3>);

pub(crate) fn example_particles(scene: &Path) -> CliResult<SceneParticles> {
    scene_particles(&crate::load_scene(scene, lf_scene::DEFAULT_PARTICLES_MAX)?)
}

/// The solver's particles of a loaded scene: its boundary and its fluid at frame 0.
pub(crate) fn scene_particles(s: &Scene) -> CliResult<SceneParticles> {
    let scene = &s.file;
    if s.has_emitters() {
        return Err(format!("{}: emitters are not supported here", scene.display()).into());
    }
    if s.initial_fluid().is_empty() {
        return Err(format!(
            "{}: no fluid at frame 0; this command compares or times fluid motion",
            scene.display()
        )
        .into());
    }
    let v3 = |v: &[[f32; 3]]| v.iter().map(|&p| Vec3::from_array(p)).collect::<Vec<_>>();
    let fluid = s.initial_fluid();
    // As `lf generate`: at SOLVER_BOUNDARY_SAMPLING 1 the solver's wall particles are the
    // network's boundary points.
    let boundary = if lf_sph::boundary::SOLVER_BOUNDARY_SAMPLING == 1.0 {
        v3(&s.boundary().positions)
    } else {
        let mut b = Vec::new();
        for (i, w) in s.walls.iter().enumerate() {
            let t = Vec3::from_array(w.translation);
            let sampled = sample_boundary(&w.mesh, s.particle_radius as f32, i as u64);
            b.extend(sampled.into_iter().map(|p| p + t));
        }
        b
    };
    Ok((boundary, v3(&fluid.positions), v3(&fluid.velocities)))
}

pub(super) fn example(adapter: Option<&str>, a: ExampleArgs) -> CliResult {
    let python = a.peer_python.clone().ok_or(
        "--peer-python (or LF_PEERS_PYTHON) is needed: the peer's python with pysplishsplash",
    )?;
    if !(a.seconds.is_finite() && a.seconds > 0.0) {
        return Err(format!("--seconds must be positive, got {}", a.seconds).into());
    }
    a.sph.check()?;
    let every = a.every.max(1);
    let (boundary, x, v) = example_particles(&a.scene)?;
    let mut cfg = DfsphConfig::default();
    a.sph.viscosity.apply(&mut cfg);
    let gpu = open_solver_gpu(adapter, a.solver)?;

    // The peer first (or its saved run), so a broken venv fails before our run.
    let npz = match (&a.peer_npz, &a.keep_peer) {
        (Some(p), _) => p.clone(),
        (None, Some(k)) => k.clone(),
        (None, None) => {
            std::env::temp_dir().join(format!("lf-validate-peer-{}.npz", std::process::id()))
        }
    };
    if a.peer_npz.is_none() {
        run_peer(&python, &a.scene, a.sph.peer_viscosity, a.seconds, &npz)?;
    }
    let peer = read_peer(&python, &npz);
    if a.peer_npz.is_none() && a.keep_peer.is_none() {
        let _ = std::fs::remove_file(&npz);
    }
    let peer = peer?;
    let frames = (a.seconds * FPS + 1e-9).floor() as usize;
    if peer.positions.len() < frames + 1 {
        return Err(format!(
            "the peer has {} frames, expected {} (frame 0 and {} s at {FPS} fps)",
            peer.positions.len(),
            frames + 1,
            a.seconds
        )
        .into());
    }
    if peer.positions[0].len() != x.len() {
        eprintln!(
            "note: SPlisHSPlasH sampled {} fluid particles, we have {}",
            peer.positions[0].len(),
            x.len()
        );
    }

    println!(
        "example: {} ({} fluid, {} boundary particles), {} s; ours: DFSPH dt 0.001, \
         maxError 0.01%, maxErrorV 0.1%, {}, fluid volume {}·(2r)³; SPlisHSPlasH 2.19: same \
         DFSPH settings, Bender & Koschier 2017 viscosity {}{}, volume (2r)³, its own Akinci \
         boundary sampling",
        a.scene.display(),
        x.len(),
        boundary.len(),
        a.seconds,
        a.sph.viscosity.describe(),
        a.sph.volume_factor,
        a.sph.peer_viscosity,
        if a.peer_npz.is_some() {
            " (as --peer-viscosity says: the --peer-npz file does not record it)"
        } else {
            ""
        }
    );
    // Each run's density and kinetic energy with its own particle volume and mass.
    let probe = DensityProbe::new(&cfg, a.sph.volume_factor, boundary.clone());
    let peer_probe = DensityProbe::new(&cfg, SPLISHSPLASH_219_VOLUME_FACTOR, boundary.clone());
    let d3 = (2.0 * cfg.particle_radius as f64).powi(3) * cfg.density0 as f64;
    let (mass, peer_mass) = (
        a.sph.volume_factor as f64 * d3,
        SPLISHSPLASH_219_VOLUME_FACTOR as f64 * d3,
    );
    let steps_per_frame = (1.0 / (FPS * cfg.time_step as f64)).round() as usize;
    let mut solver = dfsph(gpu.as_ref(), cfg, a.sph.volume_factor, boundary, x, v)?;
    let mut its = Iterations::default();
    println!(
        "frame     t   com_y ours  com_y peer  |Δcom| m   KE ours J  KE peer J  ΔKE/KE_max  \
         ρ̄ ours   ρ̄ peer   Δρ̄/ρ0   nearest m  v_max ours  v_max peer"
    );
    #[derive(Default)]
    struct Worst {
        com: f64,
        ke: f64,
        rho: f64,
        nearest_sum: f64,
        nearest_max: f64,
        /// The fastest particle's speed and its frame, ours and the peer's.
        speed: (f32, usize),
        peer_speed: (f32, usize),
    }
    let mut w = Worst::default();
    let ke_max = peer
        .velocities
        .iter()
        .take(frames + 1)
        .map(|v| kinetic_energy(peer_mass, v))
        .fold(0.0, f64::max);
    let mut wall = 0.0;
    for k in 0..=frames {
        if k > 0 {
            let t0 = Instant::now();
            for _ in 0..steps_per_frame {
                its.add(&solver.step()?);
            }
            wall += t0.elapsed().as_secs_f64();
        }
        let (xo, vo) = super::solvers::state_vectors(solver.as_ref());
        let (xp, vp) = (&peer.positions[k], &peer.velocities[k]);
        let (co, cp) = (centre_of_mass(&xo), centre_of_mass(xp));
        let (ko, kp) = (kinetic_energy(mass, &vo), kinetic_energy(peer_mass, vp));
        let (ro, rp) = (probe.mean(&xo), peer_probe.mean(xp));
        let nearest = lf_sim::reference::mean_nearest_distance(&to_arrays(xp), &to_arrays(&xo));
        let dcom = (co - cp).length();
        let dke = (ko - kp) / ke_max;
        let drho = (ro - rp) / 1000.0;
        w.com = w.com.max(dcom);
        w.ke = w.ke.max(dke.abs());
        w.rho = w.rho.max(drho.abs());
        w.nearest_sum += nearest;
        w.nearest_max = w.nearest_max.max(nearest);
        let (so, sp) = (max_speed(&vo), max_speed(vp));
        if so > w.speed.0 {
            w.speed = (so, k);
        }
        if sp > w.peer_speed.0 {
            w.peer_speed = (sp, k);
        }
        if k % every == 0 || k == frames {
            println!(
                "{k:>5}  {:4.2}  {:10.4}  {:10.4}  {dcom:9.2e}  {ko:10.3}  {kp:9.3}  {:+9.2}%  \
                 {ro:7.1}  {rp:7.1}  {:+6.2}%  {nearest:9.2e}  {so:10.2}  {sp:10.2}",
                k as f64 / FPS,
                co.y,
                cp.y,
                100.0 * dke,
                100.0 * drho
            );
        }
    }
    println!("ours: {} in {wall:.1} s", its.summary());
    println!(
        "over {} frames: max |Δcom| {:.3} m, max |ΔKE| {:.1}% of the peak KE ({ke_max:.2} J), \
         max |Δρ̄| {:.2}% of ρ0, mean nearest-particle distance {:.4} m (max {:.4} m); \
         fastest particle ours {:.2} m/s (frame {}), peer {:.2} m/s (frame {})",
        frames + 1,
        w.com,
        100.0 * w.ke,
        100.0 * w.rho,
        w.nearest_sum / (frames + 1) as f64,
        w.nearest_max,
        w.speed.0,
        w.speed.1,
        w.peer_speed.0,
        w.peer_speed.1
    );
    println!(
        "wall s per simulated s: ours {:.1}, SPlisHSPlasH {:.1} (this run)",
        wall / a.seconds,
        peer.wall_seconds / ((peer.positions.len() - 1) as f64 / FPS)
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_peer_scene_names_absolute_meshes() {
        let js = peer_scene(&workspace_path("assets/scenes/example.json"), 0.01).unwrap();
        assert!(js["box"].as_str().unwrap().ends_with("box_2x4x2.obj"));
        assert_eq!(js["fluids"][0]["translation"], json!([0.0, 1.0, 0.0]));
        assert_eq!(js["fluids"][0]["velocity"], json!([0.3, 0.0, 0.2]));
    }
}
