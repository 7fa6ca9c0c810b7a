//! `lf suite`: every method on a fixed, versioned set of scenes, until each run's end or
//! its failure.
//!
//! The manifest (`assets/suite/suite.json`) names the scenes, their frames, the seeds, the
//! start jitter, the CPU and GPU DFSPH settings and the failure thresholds. For each scene
//! a tight CPU DFSPH reference (`lf chart`'s) runs unperturbed; then each method (each
//! DFSPH setting, each `--models` network) runs from `seeds` starts jittered by up to
//! `jitter_m` per coordinate, frame by frame at 50 fps, until the scene's last frame or a
//! failure: non-finite state, solver breakdown, too many particles outside the container's
//! bounding box, mean density blown up against the reference's, or energy gained. Each
//! finished run is written to `DIR/runs/<key>.json` at once, so a killed suite resumes;
//! the summary (spread and worst over seeds) goes to `suite.json`, `suite.csv`, the
//! terminal, `survival.svg`/`survival.png` and `front_<scene>.svg`. Lives under `chart` to
//! share its candidates, reference and metric.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::Vec3;
use lf_gpu::Gpu;
use lf_sim::reference::ContainerBox;
use lf_sim::{Network, ParticleSet};
use serde_json::{Value, json};

use super::{
    Candidate, DfsphRun, DfsphSetting, FPS, MAX_UNCONVERGED_STEPS, NetworkRun, REFERENCE,
    REFERENCE_MAX_ITERATIONS, steps_per_frame,
};
use crate::import_model::load_network;
use crate::validate::scene_particles;
use crate::{CliResult, open_gpu, workspace_path};

pub(crate) mod guard;
mod manifest;
mod output;
mod scaling;
mod shard;

use manifest::Manifest;
pub(crate) use manifest::Thresholds;

/// Gravity along -y, as DFSPH and the networks use it, for the potential energy.
const GRAVITY: f64 = 9.81;

#[derive(clap::Args)]
pub struct Args {
    /// The suite's manifest (scenes, frames, seeds, thresholds).
    #[arg(long, default_value_os_t = workspace_path("assets/suite/suite.json"))]
    manifest: PathBuf,
    /// Network weight files (safetensors), comma-separated.
    #[arg(long, value_delimiter = ',')]
    models: Vec<PathBuf>,
    /// Methods: dfsph-cpu (each of the manifest's CPU settings), dfsph-gpu (each GPU
    /// setting), models (each --models network); comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "dfsph-cpu,dfsph-gpu,models"
    )]
    methods: Vec<String>,
    /// Only these manifest scenes (by name), comma-separated.
    #[arg(long, value_delimiter = ',')]
    scenes: Vec<String>,
    /// Cap every scene's frames at this many.
    #[arg(long)]
    frames_max: Option<usize>,
    /// Seeds per method and scene (default: the manifest's).
    #[arg(long)]
    seeds: Option<usize>,
    /// Output directory; a rerun into it resumes.
    #[arg(long, default_value = "out/suite")]
    out: PathBuf,
    /// Refuse a scene estimated (before sampling) to have more particles than this.
    #[arg(long, default_value_t = lf_scene::DEFAULT_PARTICLES_MAX)]
    particles_max: usize,
    /// Also run each network with the boundary guard after every step (method
    /// `model-NAME+guard`; the guard's CPU twin on the read-back positions).
    #[arg(long)]
    guard: bool,
    /// Instead of the scenes: each method's cost as the work grows (generated scenes at
    /// --scaling-sizes fluid particles, and the smallest in boxes grown by
    /// --scaling-boxes), a few steps each; writes scaling.{json,csv,svg,png} to --out.
    #[arg(long)]
    scaling: bool,
    /// Fluid particles of the scaling runs' fluid series, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1000,8000,64000")]
    scaling_sizes: Vec<usize>,
    /// Box sides of the container series, as multiples of the smallest fluid's box.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    scaling_boxes: Vec<f64>,
    /// Timed steps per scaling run (after one untimed).
    #[arg(long, default_value_t = 3)]
    scaling_steps: usize,
    /// `--shard I/N` / `auto`: only the selected scenes at positions i with i mod N = I,
    /// into --out as a shard directory (runs/ and shard.json, no summary).
    #[command(flatten)]
    shard: crate::shard::ShardArgs,
    /// Join these `--shard` directories (comma-separated) into --out (a new directory):
    /// their records checked and copied, the summary written; give the shards' flags.
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["shard", "scaling"])]
    merge: Vec<PathBuf>,
    /// Set by --merge for its inner run: every record must come from the shards.
    #[arg(skip)]
    merging: bool,
}

/// One method of the suite (and a candidate of `lf rollout --method auto`).
#[derive(Clone, Debug)]
pub(crate) enum Method {
    Dfsph {
        gpu: bool,
        setting: DfsphSetting,
    },
    /// A network; `guard`: with the boundary guard after each step (`--guard`).
    Model {
        path: PathBuf,
        guard: bool,
    },
}

impl Method {
    /// The method's id: in run keys, the CSV and the charts.
    pub(crate) fn id(&self) -> String {
        match self {
            Method::Dfsph { gpu, setting } => format!(
                "dfsph-{}-{}-{}",
                if *gpu { "gpu" } else { "cpu" },
                setting.dt,
                setting.max_error
            ),
            Method::Model { path, guard } => format!(
                "model-{}{}",
                model_name(path),
                if *guard { "+guard" } else { "" }
            ),
        }
    }

    /// Refuses two methods of one id (two model files of one name), naming both files.
    pub(crate) fn check_unique(methods: &[Method]) -> CliResult {
        for (i, a) in methods.iter().enumerate() {
            if let Some(b) = methods[..i].iter().find(|b| b.id() == a.id()) {
                let file = |m: &Method| match m {
                    Method::Model { path, .. } => path.display().to_string(),
                    Method::Dfsph { .. } => m.id(),
                };
                return Err(format!(
                    "--models: {} and {} both make the method `{}`; give them different names",
                    file(b),
                    file(a),
                    a.id()
                )
                .into());
            }
        }
        Ok(())
    }

    pub(crate) fn kind(&self) -> &'static str {
        match self {
            Method::Dfsph { gpu: false, .. } => "dfsph-cpu",
            Method::Dfsph { gpu: true, .. } => "dfsph-gpu",
            Method::Model { .. } => "model",
        }
    }

    pub(crate) fn settings(&self) -> Value {
        match self {
            Method::Dfsph { setting, .. } => setting.json(),
            Method::Model { path, guard } => {
                json!({"model": path.display().to_string(), "boundary_guard": guard})
            }
        }
    }
}

/// The file name of a run's record: only letters, digits, `-`, `_`, `.`.
fn key(method: &str, scene: &str, seed: usize) -> String {
    let clean = |s: &str| {
        s.chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                    c
                } else {
                    '_'
                }
            })
            .collect::<String>()
    };
    format!("{}__{}__seed{seed}", clean(method), clean(scene))
}

/// A model file's name in method ids: its stem, with its folder's name before the
/// trainer's generic stems (`run/model.safetensors` → `run_model`), so the models of two
/// runs stay apart.
pub(crate) fn model_name(path: &Path) -> String {
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    let parent = path
        .parent()
        .and_then(|p| p.file_name())
        .map(|p| p.to_string_lossy());
    match parent {
        Some(dir) if stem == "model" || stem == "checkpoint" => format!("{dir}_{stem}"),
        _ => stem.into_owned(),
    }
}

fn parse_methods(a: &Args, m: &Manifest) -> CliResult<Vec<Method>> {
    let mut out = Vec::new();
    for name in &a.methods {
        match name.trim() {
            "dfsph-cpu" => out.extend(m.dfsph_cpu.iter().map(|&setting| Method::Dfsph {
                gpu: false,
                setting,
            })),
            "dfsph-gpu" => out.extend(
                m.dfsph_gpu
                    .iter()
                    .map(|&setting| Method::Dfsph { gpu: true, setting }),
            ),
            "models" => {
                for p in &a.models {
                    out.push(Method::Model {
                        path: p.clone(),
                        guard: false,
                    });
                    if a.guard {
                        out.push(Method::Model {
                            path: p.clone(),
                            guard: true,
                        });
                    }
                }
            }
            other => {
                return Err(format!(
                    "--methods: unknown method {other:?}; expected dfsph-cpu, dfsph-gpu or models"
                )
                .into());
            }
        }
    }
    if a.methods.iter().any(|m| m.trim() == "models") && a.models.is_empty() {
        eprintln!("note: --methods names models but no --models were given");
    }
    if out.is_empty() {
        return Err("--methods: no method to run".into());
    }
    Method::check_unique(&out)?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// Failure criteria

/// The per-unit-mass energy of a frame: g·(y − floor) + ½|v|² summed over particles.
fn energy(x: &[[f32; 3]], v: &[[f32; 3]], floor: f32) -> f64 {
    x.iter()
        .zip(v)
        .map(|(p, v)| {
            GRAVITY * (p[1] - floor) as f64
                + 0.5 * v.iter().map(|c| (*c as f64).powi(2)).sum::<f64>()
        })
        .sum()
}

/// The mean over particles of Σ_j (1 − r²/h²)³ over fluid particles within `h` (itself
/// included): a density up to a constant factor, which the ratio to the reference's
/// cancels. Walls are left out, as they are the same for the run and its reference.
fn mean_density(x: &[[f32; 3]], h: f32) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    let cell = |p: &[f32; 3]| {
        [
            (p[0] / h).floor() as i64,
            (p[1] / h).floor() as i64,
            (p[2] / h).floor() as i64,
        ]
    };
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    for (i, p) in x.iter().enumerate() {
        if p.iter().all(|c| c.is_finite()) {
            grid.entry(cell(p)).or_default().push(i as u32);
        }
    }
    let h2 = h * h;
    let mut sum = 0.0f64;
    for p in x.iter().filter(|p| p.iter().all(|c| c.is_finite())) {
        let c = cell(p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(js) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else {
                        continue;
                    };
                    for &j in js {
                        let q = x[j as usize];
                        let r2 = (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f32>();
                        if r2 < h2 {
                            sum += (1.0 - (r2 / h2) as f64).powi(3);
                        }
                    }
                }
            }
        }
    }
    sum / x.len() as f64
}

/// A named, timed failure.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Failure {
    /// non-finite, solver-breakdown, outside, density, energy
    pub(crate) kind: &'static str,
    pub(crate) frame: usize,
    pub(crate) why: String,
}

/// The reference's frames and densities, for a scene where it ran.
pub(crate) struct Reference {
    frames: Vec<Vec<[f32; 3]>>,
    density: Vec<f64>,
}

/// What a run leaves: its record for `runs/<key>.json`.
pub(crate) struct Outcome {
    pub(crate) frames_survived: usize,
    pub(crate) failure: Option<Failure>,
    pub(crate) wall_s: f64,
    pub(crate) simulated_s: f64,
    pub(crate) outside_at_end: usize,
    /// Per frame survived, the mean nearest distance to the reference's frame (m).
    pub(crate) nearest: Vec<f64>,
    pub(crate) max_density_ratio: f64,
    pub(crate) max_energy_ratio: f64,
    /// Fluid particles at the last frame (more than at the start where an emitter added).
    pub(crate) fluid_at_end: usize,
}

impl Outcome {
    /// The mean over the frames survived of the mean nearest distance; `None` if none.
    pub(crate) fn mean_nearest(&self) -> Option<f64> {
        (!self.nearest.is_empty())
            .then(|| self.nearest.iter().sum::<f64>() / self.nearest.len() as f64)
    }

    /// Wall seconds of stepping per simulated second; `None` if nothing was simulated.
    pub(crate) fn seconds_per_sim_second(&self) -> Option<f64> {
        (self.simulated_s > 0.0).then(|| self.wall_s / self.simulated_s)
    }
}

pub(crate) struct Checks<'a> {
    pub(crate) container: ContainerBox,
    pub(crate) thresholds: Thresholds,
    pub(crate) h: f32,
    pub(crate) reference: Option<&'a Reference>,
    /// The scene, where it has emitters: their fluid is added before each emission
    /// frame's step (as `lf rollout` does).
    pub(crate) emitter: Option<&'a lf_scene::Scene>,
}

impl<'a> Checks<'a> {
    /// The suite's checks of a run on `scene` (no reference yet): its container, the
    /// density's support h = 4 r, its emitters.
    pub(crate) fn of(scene: &'a lf_scene::Scene, thresholds: Thresholds) -> Self {
        Checks {
            container: ContainerBox::of(&scene.boundary().positions),
            thresholds,
            h: 4.0 * scene.particle_radius as f32,
            reference: None,
            emitter: scene.has_emitters().then_some(scene),
        }
    }
}

/// Runs `c` up to `frames` frames from `x0`/`v0`, checking each frame.
pub(crate) fn run_checked(
    c: &mut dyn Candidate,
    frames: usize,
    x0: &[[f32; 3]],
    v0: &[[f32; 3]],
    checks: &Checks,
    mut on_frame: impl FnMut(&[[f32; 3]]),
) -> Outcome {
    let t = checks.thresholds;
    let floor = checks.container.lo[1];
    let mut e0 = energy(x0, v0, floor);
    let d0 = mean_density(x0, checks.h);
    let mut prev = x0.to_vec();
    let mut t_last = 0.0f64;
    let mut o = Outcome {
        frames_survived: 0,
        failure: None,
        wall_s: 0.0,
        simulated_s: 0.0,
        outside_at_end: checks.container.count_outside(x0),
        nearest: Vec::new(),
        max_density_ratio: 1.0,
        max_energy_ratio: 1.0,
        fluid_at_end: x0.len(),
    };
    for k in 1..=frames {
        // Frame k - 1's emission (frame 0's is the start): appended before the step to
        // frame k, its energy added to the initial, its positions to the last frame's (its
        // first velocity then comes out as its own). Not timed: the DFSPH solver is remade
        // to grow, which is this engine's interface, not the method's cost.
        let emitted = (k > 1)
            .then_some(checks.emitter)
            .flatten()
            .and_then(|s| s.emit((k - 1) as u32));
        let mut added = Ok(());
        if let Some(new) = emitted {
            added = c.add_fluid(&new.positions, &new.velocities);
            e0 += energy(&new.positions, &new.velocities, floor);
            prev.extend_from_slice(&new.positions);
        }
        let t0 = Instant::now();
        let stepped = added.and_then(|_| c.advance(k));
        c.sync();
        o.wall_s += t0.elapsed().as_secs_f64();
        let fail = |kind, why: String| {
            Some(Failure {
                kind,
                frame: k,
                why,
            })
        };
        let x = c.positions();
        o.fluid_at_end = x.len();
        let mut failure = stepped
            .err()
            .and_then(|e| fail("solver-breakdown", e.to_string()));
        if failure.is_none()
            && let Some(i) = x.iter().position(|p| !p.iter().all(|c| c.is_finite()))
        {
            failure = fail("non-finite", format!("particle {i} is not finite"));
        }
        if failure.is_none() {
            o.outside_at_end = checks.container.count_outside(&x);
            if o.outside_at_end as f64 > t.max_outside_fraction * x.len() as f64 {
                failure = fail(
                    "outside",
                    format!(
                        "{} of {} particles outside the container's bounding box",
                        o.outside_at_end,
                        x.len()
                    ),
                );
            }
        }
        if failure.is_none() {
            let base = checks
                .reference
                .and_then(|r| r.density.get(k - 1).copied())
                .unwrap_or(d0);
            let ratio = mean_density(&x, checks.h) / base.max(1e-30);
            o.max_density_ratio = o.max_density_ratio.max(ratio);
            if ratio > t.max_density_ratio {
                failure = fail(
                    "density",
                    format!("mean density {ratio:.3} × the reference's"),
                );
            }
        }
        // DFSPH lands on the first state at t ≥ k/fps: the velocity divides by the time
        // actually stepped since the last frame.
        let (t_prev, t_now) = (t_last, c.time());
        let dt = (t_now - t_prev).max(1e-9) as f32;
        if failure.is_none() {
            let v: Vec<[f32; 3]> = x
                .iter()
                .zip(&prev)
                .map(|(a, b)| std::array::from_fn(|i| (a[i] - b[i]) / dt))
                .collect();
            let e = energy(&x, &v, floor);
            let ratio = e / e0.max(1e-30);
            o.max_energy_ratio = o.max_energy_ratio.max(ratio);
            if e > (1.0 + t.max_energy_gain) * e0 {
                failure = fail(
                    "energy",
                    format!("kinetic + potential energy {ratio:.3} × the initial"),
                );
            }
        }
        if failure.is_some() {
            o.failure = failure;
            break;
        }
        o.frames_survived = k;
        if let Some(r) = checks.reference.and_then(|r| r.frames.get(k - 1)) {
            o.nearest
                .push(lf_sim::reference::mean_nearest_distance(r, &x));
        }
        on_frame(&x);
        prev = x;
        t_last = t_now;
    }
    o.simulated_s = c.time();
    o
}

/// Seeded jitter of up to `amplitude` per coordinate (splitmix64); seed 0 of a jitter 0
/// is the scene itself.
fn jitter(x: &[Vec3], seed: usize, amplitude: f64) -> Vec<Vec3> {
    let mut s = 0x9E37_79B9_7F4A_7C15u64.wrapping_mul(seed as u64 + 1);
    let mut next = || {
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        let u = ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64;
        ((2.0 * u - 1.0) * amplitude) as f32
    };
    x.iter()
        .map(|p| *p + Vec3::new(next(), next(), next()))
        .collect()
}

// ---------------------------------------------------------------------------------------
// The command

/// A scene as the suite runs it, or why it does not.
struct SceneRun {
    name: String,
    file: String,
    sha256: String,
    frames: usize,
    note: Option<String>,
    skipped: Option<String>,
    /// Methods that do not run on this scene (id, why): a model trained at another
    /// particle radius.
    skipped_methods: Vec<(String, String)>,
    fluid_particles: usize,
}

fn read_record(path: &Path) -> Option<Value> {
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str(&text).ok()
}

/// Writes a run's record and hands back the record as read back, so that a resumed suite
/// (which reads it) and this one summarise the same numbers to the last digit.
fn write_record(path: &Path, v: &Value) -> CliResult<Value> {
    let text = serde_json::to_string_pretty(v).expect("plain JSON") + "\n";
    crate::atomic_write(path, text.as_bytes())?;
    Ok(serde_json::from_str(&text).expect("our own JSON"))
}

pub(crate) fn outcome_json(
    method: &Method,
    scene: &str,
    seed: usize,
    frames: usize,
    n: usize,
    o: &Outcome,
) -> Value {
    let mean = o.mean_nearest();
    json!({
        "method": method.id(),
        "kind": method.kind(),
        "settings": method.settings(),
        "scene": scene,
        "seed": seed,
        "frames": frames,
        "frames_survived": o.frames_survived,
        "failure": o.failure.as_ref().map(|f| json!({"kind": f.kind, "frame": f.frame, "why": f.why})),
        "wall_s": o.wall_s,
        "simulated_s": o.simulated_s,
        "seconds_per_sim_second": if o.simulated_s > 0.0 { Some(o.wall_s / o.simulated_s) } else { None },
        "fluid_particles": n,
        "fluid_particles_at_end": o.fluid_at_end,
        "outside_at_end": o.outside_at_end,
        "mean_nearest_m": mean,
        "last_nearest_m": o.nearest.last(),
        "max_density_ratio": o.max_density_ratio,
        "max_energy_ratio": o.max_energy_ratio,
    })
}

pub fn run(adapter: Option<&str>, a: Args) -> CliResult {
    if a.out.exists() && !a.out.is_dir() {
        return Err(format!("--out {}: exists and is not a directory", a.out.display()).into());
    }
    let manifest = Manifest::load(&a.manifest)?;
    let methods = parse_methods(&a, &manifest)?;
    if let Some(unknown) = a
        .scenes
        .iter()
        .find(|s| !manifest.scenes.iter().any(|e| &e.name == *s))
    {
        return Err(format!(
            "--scenes: {unknown:?} is not a scene of {} ({})",
            manifest.path.display(),
            manifest
                .scenes
                .iter()
                .map(|s| s.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )
        .into());
    }
    if a.frames_max == Some(0) || a.seeds == Some(0) {
        return Err("--frames-max and --seeds: expected at least 1".into());
    }
    let seeds = a.seeds.unwrap_or(manifest.seeds);
    let mut models: Vec<(PathBuf, Box<dyn Network>, u32)> = Vec::new();
    for m in methods.iter() {
        if let Method::Model { path, .. } = m {
            if models.iter().any(|l| &l.0 == path) {
                continue;
            }
            let w = load_network(path).map_err(|e| format!("--models: {e}"))?;
            let n = steps_per_frame(path, w.dt())?;
            models.push((path.clone(), w, n));
        }
    }
    let shard = a.shard.resolve()?;
    if shard.is_some() && a.scaling {
        return Err("--shard: not with --scaling".into());
    }
    if !a.merge.is_empty() {
        return shard::merge(adapter, a, &manifest, &methods, seeds);
    }
    let shard_settings = match shard {
        Some(s) => {
            let v = shard::settings_json(&a, &manifest, &methods, seeds)?;
            shard::check_existing(&a.out, s, &v)?;
            Some((s, v))
        }
        None => None,
    };
    if a.scaling {
        if a.scaling_sizes.is_empty() || a.scaling_sizes.contains(&0) {
            return Err("--scaling-sizes: expected particle counts ≥ 1".into());
        }
        if a.scaling_boxes
            .iter()
            .any(|b| !(b.is_finite() && *b >= 1.0))
        {
            return Err("--scaling-boxes: expected multiples ≥ 1".into());
        }
        if a.scaling_steps == 0 {
            return Err("--scaling-steps: expected at least 1".into());
        }
        std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
        let _lock = lf_data::DirLock::acquire(&a.out, "lf suite --scaling")?;
        let gpu = open_gpu(adapter)?;
        let o = scaling::Options {
            out: &a.out,
            sizes: &a.scaling_sizes,
            boxes: &a.scaling_boxes,
            steps: a.scaling_steps,
            particles_max: a.particles_max,
        };
        return scaling::run(&gpu, &methods, &models, o);
    }
    std::fs::create_dir_all(a.out.join("runs")).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let _lock = lf_data::DirLock::acquire(&a.out, "lf suite")?;
    let gpu = open_gpu(adapter)?;

    let mut scenes = Vec::new();
    let mut records = Vec::new();
    let mut references = Vec::new();
    for entry in manifest
        .scenes
        .iter()
        .filter(|s| a.scenes.is_empty() || a.scenes.contains(&s.name))
        .enumerate()
        .filter(|(i, _)| shard.is_none_or(|s| s.owns(*i as u64)))
        .map(|(_, e)| e)
    {
        let frames = a.frames_max.map_or(entry.frames, |m| m.min(entry.frames));
        let mut sr = SceneRun {
            name: entry.name.clone(),
            file: entry.file.display().to_string(),
            sha256: entry.sha256.clone(),
            frames,
            note: entry.note.clone(),
            skipped: None,
            skipped_methods: Vec::new(),
            fluid_particles: 0,
        };
        if entry.gpu_only && gpu.is_software() {
            sr.skipped = Some(format!(
                "GPU only: skipped on the software adapter {}",
                gpu.describe()
            ));
            eprintln!("{}: {}", sr.name, sr.skipped.as_ref().unwrap());
            scenes.push(sr);
            continue;
        }
        let scene = crate::load_scene(&entry.file, a.particles_max)
            .map_err(|e| format!("{}: scenes {:?}: {e}", manifest.path.display(), entry.name))?;
        let particles = start_particles(&scene)
            .map_err(|e| format!("{}: scenes {:?}: {e}", manifest.path.display(), entry.name))?;
        sr.fluid_particles = particles.1.len();
        run_scene(
            &a,
            &manifest,
            &methods,
            &models,
            &gpu,
            &scene,
            &particles,
            &mut sr,
            seeds,
            &mut records,
            &mut references,
        )?;
        scenes.push(sr);
    }
    if let Some((s, settings)) = &shard_settings {
        let adapter = gpu.describe();
        return shard::write_manifest(&a.out, *s, settings, &adapter, &methods, &scenes, seeds);
    }
    let report = output::Report {
        manifest: &manifest,
        adapter: gpu.describe(),
        seeds,
        scenes: &scenes,
        references: &references,
        records: &records,
    };
    report.write(&a.out)
}

#[allow(clippy::too_many_arguments)]
fn run_scene(
    a: &Args,
    manifest: &Manifest,
    methods: &[Method],
    models: &[(PathBuf, Box<dyn Network>, u32)],
    gpu: &Gpu,
    scene: &lf_scene::Scene,
    particles: &(Vec<Vec3>, Vec<Vec3>, Vec<Vec3>),
    sr: &mut SceneRun,
    seeds: usize,
    records: &mut Vec<Value>,
    references: &mut Vec<Value>,
) -> CliResult {
    let runs = a.out.join("runs");
    let radius = scene.particle_radius as f32;
    let guard_discs = guard::Guard::of(scene);
    let checks0 = Checks::of(scene, manifest.thresholds);
    let n = particles.1.len();
    // A model trained at another particle radius than the scene's does not run on it: the
    // method is skipped there with a note, and the suite goes on.
    let unfit: Vec<Option<String>> = methods
        .iter()
        .map(|m| match m {
            Method::Dfsph { .. } => None,
            Method::Model { path, .. } => {
                let (_, net, _) = models.iter().find(|m| &m.0 == path).expect("loaded");
                crate::scene_fits_model(scene, net.as_ref(), path)
                    .err()
                    .map(|e| e.to_string())
            }
        })
        .collect();
    for (m, why) in methods.iter().zip(&unfit) {
        if let Some(why) = why {
            eprintln!("{} {}: skipped ({why})", sr.name, m.id());
            sr.skipped_methods.push((m.id(), why.clone()));
        }
    }
    let pending: Vec<(usize, usize)> = (0..methods.len())
        .filter(|&m| unfit[m].is_none())
        .flat_map(|m| (0..seeds).map(move |s| (m, s)))
        .filter(|&(m, s)| {
            let r = read_record(&runs.join(key(&methods[m].id(), &sr.name, s) + ".json"));
            r.is_none_or(|r| r["frames"] != json!(sr.frames))
        })
        .collect();
    if let (true, Some(&(m, s))) = (a.merging, pending.first()) {
        return Err(format!(
            "--merge: the shards hold no record of {} on {} seed {s}",
            methods[m].id(),
            sr.name
        )
        .into());
    }
    // The reference: its record resumes like a run's, its frames only when some run needs them.
    let ref_path = runs.join(key("reference", &sr.name, 0) + ".json");
    let mut reference = None;
    let ref_record = match read_record(&ref_path) {
        Some(r) if r["frames"] == json!(sr.frames) && pending.is_empty() => r,
        _ => {
            let (r, o) = run_reference(particles, radius, sr.frames, &checks0)?;
            eprintln!(
                "{} reference: {} of {} frames{}",
                sr.name,
                o.frames_survived,
                sr.frames,
                o.failure
                    .as_ref()
                    .map(|f| format!(", failed at frame {} ({}: {})", f.frame, f.kind, f.why))
                    .unwrap_or_default()
            );
            let method = Method::Dfsph {
                gpu: false,
                setting: REFERENCE,
            };
            reference = Some(r);
            // A rerun recomputes the same frames; the first record (its timing) stays.
            match read_record(&ref_path) {
                Some(r) if r["frames"] == json!(sr.frames) => r,
                _ => {
                    let mut r = outcome_json(&method, &sr.name, 0, sr.frames, n, &o);
                    r["method"] = json!("reference");
                    r["settings"]["max_iterations"] = json!(REFERENCE_MAX_ITERATIONS);
                    write_record(&ref_path, &r)?
                }
            }
        }
    };
    references.push(ref_record);
    let checks = Checks {
        reference: reference.as_ref(),
        ..checks0
    };
    for (mi, method) in methods.iter().enumerate() {
        if unfit[mi].is_some() {
            continue;
        }
        for seed in 0..seeds {
            let path = runs.join(key(&method.id(), &sr.name, seed) + ".json");
            if !pending.contains(&(mi, seed)) {
                records.push(read_record(&path).expect("read above"));
                continue;
            }
            let x = jitter(&particles.1, seed, manifest.jitter_m);
            let start = (particles.0.clone(), x, particles.2.clone());
            let o = run_method(
                gpu,
                method,
                models,
                scene,
                &start,
                sr.frames,
                &checks,
                &guard_discs,
            )?;
            eprintln!(
                "{} {} seed {seed}: {} of {} frames, {:.3} s per simulated s{}",
                sr.name,
                method.id(),
                o.frames_survived,
                sr.frames,
                o.wall_s / o.simulated_s.max(1e-30),
                o.failure
                    .as_ref()
                    .map(|f| format!(", failed at frame {} ({}: {})", f.frame, f.kind, f.why))
                    .unwrap_or_default()
            );
            let r = outcome_json(method, &sr.name, seed, sr.frames, n, &o);
            records.push(write_record(&path, &r)?);
        }
    }
    Ok(())
}

/// A scene's start as the suite runs it: the DFSPH boundary and frame 0's fluid (x, v).
/// An emitter scene starts from frame 0's fluid; the rest is added as it is emitted.
pub(crate) fn start_particles(
    scene: &lf_scene::Scene,
) -> CliResult<(Vec<Vec3>, Vec<Vec3>, Vec<Vec3>)> {
    let mut frame0 = scene.clone();
    frame0.fluids.retain(|f| f.emits_at(0));
    for f in &mut frame0.fluids {
        f.stop = f.start + 1;
    }
    scene_particles(&frame0)
}

/// The reference (`lf chart`'s tight CPU DFSPH) from `particles`, unperturbed, for
/// `frames` frames, checked by `checks`: its frames and densities, and its outcome.
pub(crate) fn run_reference(
    particles: &(Vec<Vec3>, Vec<Vec3>, Vec<Vec3>),
    radius: f32,
    frames: usize,
    checks: &Checks,
) -> CliResult<(Reference, Outcome)> {
    let mut cfg = REFERENCE.config(radius);
    cfg.max_iterations = REFERENCE_MAX_ITERATIONS;
    cfg.max_iterations_v = REFERENCE_MAX_ITERATIONS;
    let mut c = DfsphRun::new(None, cfg, particles)?;
    let to3 = |v: &[Vec3]| v.iter().map(|p| p.to_array()).collect::<Vec<_>>();
    let mut out = Vec::new();
    let o = run_checked(
        &mut c,
        frames,
        &to3(&particles.1),
        &to3(&particles.2),
        checks,
        |x| out.push(x.to_vec()),
    );
    let density = out.iter().map(|x| mean_density(x, checks.h)).collect();
    Ok((
        Reference {
            frames: out,
            density,
        },
        o,
    ))
}

/// Runs `method` on `scene` from `start` (the DFSPH boundary, the fluid's x and v) for
/// `frames` frames, each checked by `checks`. `models`: the loaded networks (path,
/// network, steps per frame); `guard`: the scene's boundary guard, for a guarded network.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_method(
    gpu: &Gpu,
    method: &Method,
    models: &[(PathBuf, Box<dyn Network>, u32)],
    scene: &lf_scene::Scene,
    start: &(Vec<Vec3>, Vec<Vec3>, Vec<Vec3>),
    frames: usize,
    checks: &Checks,
    guard: &guard::Guard,
) -> CliResult<Outcome> {
    let to3 = |v: &[Vec3]| v.iter().map(|p| p.to_array()).collect::<Vec<_>>();
    let (xs, v0) = (to3(&start.1), to3(&start.2));
    Ok(match method {
        Method::Dfsph {
            gpu: on_gpu,
            setting,
        } => {
            let g = on_gpu.then_some(gpu);
            let cfg = setting.config(scene.particle_radius as f32);
            let mut c = DfsphRun::new(g, cfg, start)?;
            run_checked(&mut c, frames, &xs, &v0, checks, |_| {})
        }
        Method::Model { path, guard: on } => {
            let (_, net, steps) = models.iter().find(|m| &m.0 == path).expect("loaded");
            let boundary = scene.boundary();
            let set = ParticleSet {
                boundary_positions: &boundary.positions,
                boundary_normals: &boundary.normals,
                positions: &xs,
                velocities: &v0,
            };
            let sim = net
                .simulator(gpu, set)
                .map_err(|e| format!("{}: {e}", path.display()))?;
            let mut c = NetworkRun {
                gpu,
                sim,
                steps: 0,
                steps_per_frame: *steps,
                dt: net.dt() as f64,
                guard: on.then_some(guard),
            };
            run_checked(&mut c, frames, &xs, &v0, checks, |_| {})
        }
    })
}

/// The failure rule that `lf chart`'s DFSPH runner applies itself.
pub(crate) fn solver_rules() -> Value {
    json!({"max_unconverged_steps_in_a_row": MAX_UNCONVERGED_STEPS})
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_runs_models_keep_apart_and_one_name_twice_is_refused() {
        let m = |p: &str| Method::Model {
            path: p.into(),
            guard: false,
        };
        assert_eq!(
            m("assets/models/cconv_small.safetensors").id(),
            "model-cconv_small"
        );
        assert_eq!(m("runs/tiny/model.safetensors").id(), "model-tiny_model");
        let two = [
            m("runs/tiny/model.safetensors"),
            m("runs/small/model.safetensors"),
        ];
        Method::check_unique(&two).unwrap();
        let same = [m("a/net.safetensors"), m("b/net.safetensors")];
        let e = Method::check_unique(&same).unwrap_err().to_string();
        assert!(
            e.contains("a/net.safetensors") && e.contains("b/net.safetensors"),
            "{e}"
        );
    }

    #[test]
    fn keys_are_file_names_and_jitter_is_seeded() {
        assert_eq!(key("model-a b", "x/y", 2), "model-a_b__x_y__seed2");
        let x = vec![Vec3::ZERO; 4];
        assert_eq!(jitter(&x, 1, 1e-6), jitter(&x, 1, 1e-6));
        assert_ne!(jitter(&x, 1, 1e-6), jitter(&x, 2, 1e-6));
        assert!(
            jitter(&x, 3, 1e-6)
                .iter()
                .all(|p| p.abs().max_element() <= 1e-6)
        );
        assert_eq!(jitter(&x, 0, 0.0), x);
    }

    #[test]
    fn density_of_a_lattice_rises_when_it_is_compressed() {
        let lattice = |s: f32| {
            let mut x = Vec::new();
            for i in 0..6 {
                for j in 0..6 {
                    for k in 0..6 {
                        x.push([i as f32 * s, j as f32 * s, k as f32 * s]);
                    }
                }
            }
            x
        };
        let a = mean_density(&lattice(0.05), 0.1);
        let b = mean_density(&lattice(0.04), 0.1);
        assert!(b > 1.3 * a, "{a} {b}");
    }
}
