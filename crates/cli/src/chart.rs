//! `lf chart`: speed against accuracy of several simulators on one scene.
//!
//! Every candidate (CPU DFSPH at each `--dfsph` setting, the GPU DFSPH with `--gpu`, each
//! `--models` network) starts from the scene's initial state and runs `--seconds`; its
//! positions at the 50 fps frames are compared with a tight CPU DFSPH reference by the
//! paper's metric (mean distance from each reference particle to the nearest candidate
//! particle). Speed is wall seconds of stepping per simulated second. A candidate that
//! goes unstable is recorded as failed at its frame and charted apart; the command goes
//! on. Writes `chart.json`, `chart.csv` and `chart.svg` (log-log scatter) to `--out`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::Vec3;
use lf_gpu::Gpu;
use lf_scene::Scene;
use lf_sim::reference::ContainerBox;
use lf_sim::{Simulator, Weights};
use lf_sph::DfsphConfig;
use serde_json::{Value, json};

use crate::validate::{Dfsph, PAPER_VOLUME_FACTOR, scene_particles};
use crate::{CliResult, open_gpu, workspace_path};

/// Frames are sampled as the network steps: 50 per second.
const FPS: f64 = 50.0;

/// `lf generate`'s default `--max-unconverged-steps`: this many capped solves in a row
/// mean the DFSPH solve has broken down.
const MAX_UNCONVERGED_STEPS: u32 = 20;

/// More than this fraction of particles outside the container's bounding box is a
/// failure (a few splashing through a corner is not).
const MAX_OUTSIDE_FRACTION: f64 = 0.01;

/// The reference DFSPH: half the paper's time step and a tenth of its error bounds.
const REFERENCE: DfsphSetting = DfsphSetting {
    dt: 0.0005,
    max_error: 0.001,
    max_error_v: 0.01,
};

/// The paper's DFSPH setting (SPlisHSPlasH's runs that made its data), run on the GPU
/// with `--gpu`.
const PAPER: DfsphSetting = DfsphSetting {
    dt: 0.001,
    max_error: 0.01,
    max_error_v: 0.1,
};

/// The reference may iterate this long: its tight bounds, not the iteration cap, decide.
const REFERENCE_MAX_ITERATIONS: u32 = 1000;

/// Kinematic viscosity of every DFSPH run: `lf validate`'s stand-in for the paper's
/// Bender & Koschier 2017 viscosity 0.01.
const VISCOSITY: f32 = 0.01;

#[derive(clap::Args)]
pub struct Args {
    /// Scene JSON (CConv format, no emitters).
    #[arg(long, default_value_os_t = workspace_path("assets/scenes/example_small.json"))]
    scene: PathBuf,
    /// Simulated seconds per run.
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    seconds: f64,
    /// Output directory for chart.json, chart.csv and chart.svg.
    #[arg(long, default_value = "out/chart")]
    out: PathBuf,
    /// Network weight files (safetensors), comma-separated.
    #[arg(long, value_delimiter = ',', default_values_os_t = [crate::fixture::pretrained()])]
    models: Vec<PathBuf>,
    /// CPU DFSPH settings as DT:MAXERR pairs (s, % of ρ0), comma-separated: the paper's
    /// first, then cheaper ones that may fail. maxErrorV stays the paper's 0.1 %.
    #[arg(long, default_value = "0.001:0.01,0.002:0.1,0.004:1,0.008:1")]
    dfsph: String,
    /// Also run the GPU DFSPH at the paper's setting on the adapter.
    #[arg(long)]
    gpu: bool,
    /// Refuse a scene estimated (before sampling) to have more particles than this.
    #[arg(long, default_value_t = lf_scene::DEFAULT_PARTICLES_MAX)]
    particles_max: usize,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct DfsphSetting {
    dt: f32,
    /// Pressure solve bound, % of ρ0.
    max_error: f32,
    /// Divergence solve bound, % of ρ0 per second.
    max_error_v: f32,
}

impl DfsphSetting {
    fn config(&self, particle_radius: f32) -> DfsphConfig {
        DfsphConfig {
            particle_radius,
            time_step: self.dt,
            max_error: self.max_error,
            max_error_v: self.max_error_v,
            viscosity: VISCOSITY,
            ..DfsphConfig::default()
        }
    }

    fn label(&self) -> String {
        format!("{}:{}", self.dt, self.max_error)
    }

    fn json(&self) -> Value {
        json!({
            "dt_s": decimal(self.dt),
            "max_error_percent": decimal(self.max_error),
            "max_error_v_percent": decimal(self.max_error_v),
            "viscosity": decimal(VISCOSITY),
        })
    }
}

/// The decimal an f32 stands for (0.001, not 0.0010000000474974513), for the outputs.
fn decimal(v: f32) -> f64 {
    v.to_string().parse().expect("a float prints as a float")
}

/// `DT:MAXERR,...` with positive finite numbers.
fn parse_dfsph(text: &str) -> Result<Vec<DfsphSetting>, String> {
    let bad = |pair: &str, why: &str| {
        format!(
            "--dfsph: {why} in {pair:?}; expected DT:MAXERR pairs (seconds:percent), e.g. 0.001:0.01,0.004:1"
        )
    };
    text.split(',')
        .map(|pair| {
            let (dt, err) = pair.split_once(':').ok_or_else(|| bad(pair, "no ':'"))?;
            let num = |s: &str| {
                s.trim()
                    .parse::<f32>()
                    .ok()
                    .filter(|v| v.is_finite() && *v > 0.0)
                    .ok_or_else(|| bad(pair, &format!("{s:?} is not a positive number")))
            };
            Ok(DfsphSetting {
                dt: num(dt)?,
                max_error: num(err)?,
                max_error_v: PAPER.max_error_v,
            })
        })
        .collect()
}

// ---------------------------------------------------------------------------------------
// Running a candidate

/// A simulator advanced one 50 fps frame at a time.
trait Candidate {
    /// Steps up to frame `k`; an error is a failure of the method.
    fn advance(&mut self, k: usize) -> Result<(), String>;
    /// Waits for queued GPU work, so the clock sees all of it.
    fn sync(&self);
    /// Simulated seconds stepped so far.
    fn time(&self) -> f64;
    fn positions(&self) -> Vec<[f32; 3]>;
}

struct DfsphRun<'g> {
    solver: Dfsph<'g>,
    gpu: Option<&'g Gpu>,
    t: f64,
    dt: f64,
    unconverged_run: u32,
}

impl<'g> DfsphRun<'g> {
    fn new(
        gpu: Option<&'g Gpu>,
        cfg: DfsphConfig,
        (boundary, x, v): &(Vec<Vec3>, Vec<Vec3>, Vec<Vec3>),
    ) -> Result<Self, String> {
        let dt = cfg.time_step as f64;
        let solver = Dfsph::new(
            gpu,
            cfg,
            PAPER_VOLUME_FACTOR,
            boundary.clone(),
            x.clone(),
            v.clone(),
        )?;
        Ok(DfsphRun {
            solver,
            gpu,
            t: 0.0,
            dt,
            unconverged_run: 0,
        })
    }
}

impl Candidate for DfsphRun<'_> {
    fn advance(&mut self, k: usize) -> Result<(), String> {
        // As `lf generate` (and SPlisHSPlasH's export): the first state at t ≥ k/fps; half
        // a step absorbs the rounding of summed f32 steps.
        while self.t + 0.5 * self.dt < k as f64 / FPS {
            let s = self.solver.step()?;
            self.t += s.time_step as f64;
            self.unconverged_run = if s.converged() {
                0
            } else {
                self.unconverged_run + 1
            };
            if self.unconverged_run >= MAX_UNCONVERGED_STEPS {
                return Err(format!(
                    "DFSPH did not converge for {MAX_UNCONVERGED_STEPS} steps in a row"
                ));
            }
        }
        Ok(())
    }

    fn sync(&self) {
        if let Some(g) = self.gpu {
            g.wait();
        }
    }

    fn time(&self) -> f64 {
        self.t
    }

    fn positions(&self) -> Vec<[f32; 3]> {
        self.solver.state().0.iter().map(|p| p.to_array()).collect()
    }
}

struct NetworkRun<'g> {
    sim: Simulator<'g>,
    steps_per_frame: u32,
    dt: f64,
}

impl Candidate for NetworkRun<'_> {
    fn advance(&mut self, _k: usize) -> Result<(), String> {
        for _ in 0..self.steps_per_frame {
            self.sim
                .step()
                .map_err(|e| format!("network step failed: {e}"))?;
        }
        Ok(())
    }

    fn sync(&self) {
        self.sim.gpu().wait();
    }

    fn time(&self) -> f64 {
        self.sim.steps() as f64 * self.dt
    }

    fn positions(&self) -> Vec<[f32; 3]> {
        self.sim.positions()
    }
}

/// Network steps per 50 fps frame: the model's dt must divide the frame.
fn steps_per_frame(model: &Path, dt: f32) -> Result<u32, String> {
    let n = (1.0 / (FPS * dt as f64)).round();
    if n < 1.0 || (n * dt as f64 * FPS - 1.0).abs() > 1e-4 {
        return Err(format!(
            "{}: the model's dt {dt} s does not divide a 1/{FPS} s frame",
            model.display()
        ));
    }
    Ok(n as u32)
}

#[derive(Clone, Debug)]
struct Failure {
    frame: usize,
    why: String,
}

/// The container: the boundary points' bounding box.
struct Container(ContainerBox);

impl Container {
    /// Why the frame counts as a failure, if it does.
    fn unstable(&self, x: &[[f32; 3]]) -> Option<String> {
        if let Some(i) = x.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Some(format!("particle {i} is not finite"));
        }
        let outside = self.0.count_outside(x);
        (outside as f64 > MAX_OUTSIDE_FRACTION * x.len() as f64).then(|| {
            format!(
                "{outside} of {} particles left the container's bounding box",
                x.len()
            )
        })
    }
}

/// What a run left: its stepping wall time and simulated time, and how it ended.
struct Run {
    wall: f64,
    simulated: f64,
    failure: Option<Failure>,
}

impl Run {
    fn seconds_per_sim_second(&self) -> f64 {
        self.wall / self.simulated
    }
}

/// Runs `c` for `frames` frames, handing each stable frame's positions to `on_frame`;
/// only the stepping is timed.
fn simulate(
    c: &mut dyn Candidate,
    frames: usize,
    container: &Container,
    mut on_frame: impl FnMut(&[[f32; 3]]),
) -> Run {
    let mut wall = 0.0;
    let mut failure = None;
    for k in 1..=frames {
        let t0 = Instant::now();
        let stepped = c.advance(k);
        c.sync();
        wall += t0.elapsed().as_secs_f64();
        let x = c.positions();
        if let Some(why) = stepped.err().or_else(|| container.unstable(&x)) {
            failure = Some(Failure { frame: k, why });
            break;
        }
        on_frame(&x);
    }
    Run {
        wall,
        simulated: c.time(),
        failure,
    }
}

// ---------------------------------------------------------------------------------------
// Rows

struct Row {
    name: String,
    kind: &'static str,
    settings: Value,
    seconds_per_sim_second: f64,
    /// Over the frames before any failure; `None` if there were none.
    mean_nearest_m: Option<f64>,
    last_nearest_m: Option<f64>,
    failed: Option<Failure>,
}

/// Runs a candidate against the reference frames and scores it.
fn score(
    c: &mut dyn Candidate,
    reference: &[Vec<[f32; 3]>],
    container: &Container,
) -> (Run, Vec<f64>) {
    let mut nearest = Vec::new();
    let run = simulate(c, reference.len(), container, |x| {
        let r = &reference[nearest.len()];
        nearest.push(lf_sim::reference::mean_nearest_distance(r, x));
    });
    (run, nearest)
}

fn row(name: String, kind: &'static str, settings: Value, run: Run, nearest: &[f64]) -> Row {
    let mean = (!nearest.is_empty()).then(|| nearest.iter().sum::<f64>() / nearest.len() as f64);
    eprintln!(
        "{name}: {:.3} s per simulated s{}",
        run.seconds_per_sim_second(),
        run.failure
            .as_ref()
            .map(|f| format!(", failed at frame {} ({})", f.frame, f.why))
            .unwrap_or_default()
    );
    Row {
        name,
        kind,
        settings,
        seconds_per_sim_second: run.seconds_per_sim_second(),
        mean_nearest_m: mean,
        last_nearest_m: nearest.last().copied(),
        failed: run.failure,
    }
}

// ---------------------------------------------------------------------------------------
// The command

/// Everything the command reads, checked before anything runs or is written.
struct Inputs {
    scene: Scene,
    particles: (Vec<Vec3>, Vec<Vec3>, Vec<Vec3>),
    models: Vec<(PathBuf, Weights, u32)>,
    dfsph: Vec<DfsphSetting>,
    frames: usize,
}

fn read_inputs(a: &Args) -> Result<Inputs, String> {
    if a.out.exists() && !a.out.is_dir() {
        return Err(format!(
            "--out {}: exists and is not a directory",
            a.out.display()
        ));
    }
    if !(a.seconds.is_finite() && a.seconds > 0.0) {
        return Err(format!("--seconds must be positive, got {}", a.seconds));
    }
    let frames = (a.seconds * FPS + 1e-9).floor() as usize;
    if frames == 0 {
        return Err(format!(
            "--seconds {} is less than one frame (1/{FPS} s)",
            a.seconds
        ));
    }
    let dfsph = parse_dfsph(&a.dfsph)?;
    let scene =
        crate::load_scene(&a.scene, a.particles_max).map_err(|e| format!("--scene: {e}"))?;
    let particles = scene_particles(&scene).map_err(|e| format!("--scene: {e}"))?;
    let models = a
        .models
        .iter()
        .map(|m| {
            let w = Weights::load_described(m).map_err(|e| format!("--models: {e}"))?;
            crate::scene_fits_model(&scene, &w, m)?;
            let n = steps_per_frame(m, w.config.dt)?;
            Ok((m.clone(), w, n))
        })
        .collect::<Result<_, String>>()?;
    Ok(Inputs {
        scene,
        particles,
        models,
        dfsph,
        frames,
    })
}

pub fn run(adapter: Option<&str>, a: Args) -> CliResult {
    let inputs = read_inputs(&a)?;
    let gpu = open_gpu(adapter)?;
    let boundary = inputs.scene.boundary();
    let container = Container(ContainerBox::of(&boundary.positions));
    let radius = inputs.scene.particle_radius as f32;
    let n_fluid = inputs.particles.1.len();
    eprintln!(
        "scene {}: {n_fluid} fluid, {} boundary particles; {} s = {} frames",
        a.scene.display(),
        boundary.len(),
        a.seconds,
        inputs.frames
    );

    let mut reference_cfg = REFERENCE.config(radius);
    reference_cfg.max_iterations = REFERENCE_MAX_ITERATIONS;
    reference_cfg.max_iterations_v = REFERENCE_MAX_ITERATIONS;
    let mut reference = Vec::with_capacity(inputs.frames);
    let mut solver = DfsphRun::new(None, reference_cfg, &inputs.particles)?;
    let ref_run = simulate(&mut solver, inputs.frames, &container, |x| {
        reference.push(x.to_vec())
    });
    if let Some(f) = ref_run.failure {
        return Err(format!(
            "the reference DFSPH (dt {} s, maxError {} %, maxErrorV {} %) failed at frame {} \
             ({}); no chart without it",
            REFERENCE.dt, REFERENCE.max_error, REFERENCE.max_error_v, f.frame, f.why
        ));
    }
    eprintln!(
        "reference: {:.3} s per simulated s",
        ref_run.seconds_per_sim_second()
    );

    let mut rows = Vec::new();
    let gpu_setting = a.gpu.then_some((Some(&gpu), PAPER));
    for (g, s) in inputs.dfsph.iter().map(|&s| (None, s)).chain(gpu_setting) {
        let mut c = DfsphRun::new(g, s.config(radius), &inputs.particles)?;
        let (run, nearest) = score(&mut c, &reference, &container);
        let (name, kind) = match g {
            None => (format!("DFSPH cpu {}", s.label()), "dfsph-cpu"),
            Some(_) => (format!("DFSPH gpu {}", s.label()), "dfsph-gpu"),
        };
        rows.push(row(name, kind, s.json(), run, &nearest));
    }
    let fluid = inputs.scene.initial_fluid();
    for (path, weights, steps) in &inputs.models {
        let sim = Simulator::new(
            &gpu,
            weights,
            &boundary.positions,
            &boundary.normals,
            &fluid.positions,
            &fluid.velocities,
        )
        .map_err(|e| format!("{}: {e}", path.display()))?;
        let mut c = NetworkRun {
            sim,
            steps_per_frame: *steps,
            dt: weights.config.dt as f64,
        };
        let (run, nearest) = score(&mut c, &reference, &container);
        let stem = path.file_stem().unwrap_or_default().to_string_lossy();
        let settings =
            json!({"model": path.display().to_string(), "dt_s": decimal(weights.config.dt)});
        rows.push(row(
            format!("CConv {stem}"),
            "cconv",
            settings,
            run,
            &nearest,
        ));
    }

    let header = Header {
        scene: scene_name(&inputs.scene, &a.scene),
        scene_file: a.scene.display().to_string(),
        adapter: gpu.describe(),
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        seconds: a.seconds,
        frames: inputs.frames,
        fluid_particles: n_fluid,
        reference_seconds_per_sim_second: ref_run.seconds_per_sim_second(),
    };
    println!("{}", table(&header, &rows));
    write_outputs(&a.out, &header, &rows)
}

fn scene_name(scene: &Scene, path: &Path) -> String {
    scene.name.clone().unwrap_or_else(|| {
        path.file_stem()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned()
    })
}

/// What the chart says about its run besides the rows.
struct Header {
    scene: String,
    scene_file: String,
    adapter: String,
    cpus: usize,
    seconds: f64,
    frames: usize,
    fluid_particles: usize,
    reference_seconds_per_sim_second: f64,
}

// ---------------------------------------------------------------------------------------
// Outputs

fn write_outputs(dir: &Path, h: &Header, rows: &[Row]) -> CliResult {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let json = serde_json::to_string_pretty(&chart_json(h, rows)).expect("plain JSON");
    for (name, text) in [
        ("chart.json", json + "\n"),
        ("chart.csv", csv(rows)),
        ("chart.svg", svg(h, rows)),
    ] {
        crate::atomic_write(&dir.join(name), text.as_bytes())?;
    }
    eprintln!(
        "wrote chart.json, chart.csv, chart.svg in {}",
        dir.display()
    );
    Ok(())
}

/// "failed at frame k (why)", or "ok".
fn status(r: &Row) -> String {
    r.failed.as_ref().map_or("ok".into(), |f| {
        format!("failed at frame {} ({})", f.frame, f.why)
    })
}

fn reference_settings() -> Value {
    let mut s = REFERENCE.json();
    s["max_iterations"] = json!(REFERENCE_MAX_ITERATIONS);
    s
}

fn chart_json(h: &Header, rows: &[Row]) -> Value {
    json!({
        "scene": h.scene,
        "scene_file": h.scene_file,
        "adapter": h.adapter,
        "cpus": h.cpus,
        "seconds": h.seconds,
        "frames": h.frames,
        "fps": FPS,
        "fluid_particles": h.fluid_particles,
        "metric": "mean over reference particles of the distance to the nearest candidate \
                   particle, per frame 1..=frames; mean and last over the frames before any \
                   failure",
        "reference": {
            "kind": "dfsph-cpu",
            "settings": reference_settings(),
            "seconds_per_sim_second": h.reference_seconds_per_sim_second,
        },
        "failure_rules": {
            "max_unconverged_steps": MAX_UNCONVERGED_STEPS,
            "max_outside_fraction": MAX_OUTSIDE_FRACTION,
        },
        "rows": rows.iter().map(|r| json!({
            "name": r.name,
            "kind": r.kind,
            "settings": r.settings,
            "seconds_per_sim_second": r.seconds_per_sim_second,
            "mean_nearest_m": r.mean_nearest_m,
            "last_nearest_m": r.last_nearest_m,
            "failed": r.failed.as_ref().map(|f| json!({"frame": f.frame, "why": f.why})),
        })).collect::<Vec<_>>(),
    })
}

/// A CSV field, quoted when it holds a separator or a quote.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn settings_text(v: &Value) -> String {
    v.as_object()
        .into_iter()
        .flatten()
        .map(|(k, v)| format!("{k}={}", v.as_str().map_or(v.to_string(), str::to_string)))
        .collect::<Vec<_>>()
        .join(" ")
}

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| v.to_string())
}

fn csv(rows: &[Row]) -> String {
    let mut out = String::from(
        "name,kind,settings,seconds_per_sim_second,mean_nearest_m,last_nearest_m,failed\n",
    );
    for r in rows {
        let failed = r.failed.as_ref().map_or(String::new(), |_| status(r));
        let fields = [
            r.name.clone(),
            r.kind.to_string(),
            settings_text(&r.settings),
            r.seconds_per_sim_second.to_string(),
            opt(r.mean_nearest_m),
            opt(r.last_nearest_m),
            failed,
        ];
        let line: Vec<String> = fields.iter().map(|f| csv_field(f)).collect();
        out += &(line.join(",") + "\n");
    }
    out
}

fn table(h: &Header, rows: &[Row]) -> String {
    let mut out = format!(
        "chart: {} ({} fluid particles), {} s = {} frames; adapter {}; {} CPUs\n\
         reference: CPU DFSPH dt {} s, maxError {} %, maxErrorV {} %: {:.3} s per simulated s\n\
         {:<28} {:<10} {:>12} {:>15} {:>15}  status\n",
        h.scene,
        h.fluid_particles,
        h.seconds,
        h.frames,
        h.adapter,
        h.cpus,
        REFERENCE.dt,
        REFERENCE.max_error,
        REFERENCE.max_error_v,
        h.reference_seconds_per_sim_second,
        "method",
        "kind",
        "s/sim s",
        "mean nearest m",
        "last nearest m"
    );
    let cell = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.3e}"));
    for r in rows {
        out += &format!(
            "{:<28} {:<10} {:>12.4} {:>15} {:>15}  {}\n",
            r.name,
            r.kind,
            r.seconds_per_sim_second,
            cell(r.mean_nearest_m),
            cell(r.last_nearest_m),
            status(r)
        );
    }
    out.trim_end().to_string()
}

// ---------------------------------------------------------------------------------------
// SVG

const W: f64 = 900.0;
const LEFT: f64 = 90.0;
const RIGHT: f64 = 40.0;
/// Below the title lines: the failed methods' rows, then the plot.
const TOP: f64 = 84.0;
/// Each failed method's row above the plot, so their labels never overlap.
const FAILED_ROW: f64 = 18.0;
const PLOT_HEIGHT: f64 = 420.0;
const BOTTOM: f64 = 70.0;

/// A log10 axis over whole decades `lo..=hi` mapped to pixels `p0..p1`.
struct LogAxis {
    lo: i32,
    hi: i32,
    p0: f64,
    p1: f64,
}

impl LogAxis {
    /// The decades around `values` (positive, finite ones), at least one.
    fn around(values: impl Iterator<Item = f64>, p0: f64, p1: f64) -> Self {
        let logs: Vec<f64> = values
            .filter(|v| v.is_finite() && *v > 0.0)
            .map(f64::log10)
            .collect();
        let lo = logs.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if logs.is_empty() {
            (-3, 0)
        } else {
            (lo.floor() as i32, hi.ceil() as i32)
        };
        LogAxis {
            lo,
            hi: hi.max(lo + 1),
            p0,
            p1,
        }
    }

    fn px(&self, v: f64) -> f64 {
        let f = (v.max(1e-300).log10() - self.lo as f64) / (self.hi - self.lo) as f64;
        self.p0 + f.clamp(0.0, 1.0) * (self.p1 - self.p0)
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn colour(kind: &str) -> &'static str {
    match kind {
        "dfsph-cpu" => "#1f77b4",
        "dfsph-gpu" => "#2ca02c",
        _ => "#d62728",
    }
}

/// Gridlines and `10^k` labels at each decade of both axes.
fn svg_axes(out: &mut String, x: &LogAxis, y: &LogAxis) {
    let (top, bottom) = (y.p1, y.p0);
    for k in x.lo..=x.hi {
        let px = x.px(10f64.powi(k));
        *out += &format!(
            "<line x1=\"{px:.1}\" y1=\"{top:.1}\" x2=\"{px:.1}\" y2=\"{bottom:.1}\" stroke=\"#ddd\"/>\n\
             <text x=\"{px:.1}\" y=\"{:.1}\" text-anchor=\"middle\">10<tspan dy=\"-7\" font-size=\"10\">{k}</tspan></text>\n",
            bottom + 20.0
        );
    }
    for k in y.lo..=y.hi {
        let py = y.px(10f64.powi(k));
        *out += &format!(
            "<line x1=\"{:.1}\" y1=\"{py:.1}\" x2=\"{:.1}\" y2=\"{py:.1}\" stroke=\"#ddd\"/>\n\
             <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">10<tspan dy=\"-7\" font-size=\"10\">{k}</tspan></text>\n",
            x.p0,
            x.p1,
            x.p0 - 8.0,
            py + 4.0
        );
    }
    *out += &format!(
        "<rect x=\"{:.1}\" y=\"{top:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" stroke=\"#444\"/>\n\
         <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">wall s per simulated s (stepping only)</text>\n\
         <text transform=\"translate({:.1},{:.1}) rotate(-90)\" text-anchor=\"middle\">mean nearest distance to the reference (m)</text>\n",
        x.p0,
        x.p1 - x.p0,
        bottom - top,
        0.5 * (x.p0 + x.p1),
        bottom + 48.0,
        x.p0 - 60.0,
        0.5 * (top + bottom)
    );
}

/// A marker with its label; the label goes left of markers in the plot's right quarter
/// so it stays on the page.
fn svg_point(out: &mut String, (px, py): (f64, f64), r: &Row, filled: bool, label: &str) {
    let c = colour(r.kind);
    let fill = if filled { c } else { "white" };
    let (lx, anchor) = if px > LEFT + 0.75 * (W - RIGHT - LEFT) {
        (px - 8.0, "end")
    } else {
        (px + 8.0, "start")
    };
    *out += &format!(
        "<circle cx=\"{px:.1}\" cy=\"{py:.1}\" r=\"5\" fill=\"{fill}\" stroke=\"{c}\" stroke-width=\"2\"/>\n\
         <text x=\"{lx:.1}\" y=\"{:.1}\" text-anchor=\"{anchor}\" font-size=\"11\" fill=\"{c}\">{}</text>\n",
        py - 6.0,
        escape(label)
    );
}

fn svg(h: &Header, rows: &[Row]) -> String {
    let (failed, ok): (Vec<&Row>, Vec<&Row>) = rows.iter().partition(|r| r.failed.is_some());
    let plot_top = TOP + FAILED_ROW * failed.len() as f64 + 10.0;
    let height = plot_top + PLOT_HEIGHT + BOTTOM;
    let x = LogAxis::around(
        rows.iter().map(|r| r.seconds_per_sim_second),
        LEFT,
        W - RIGHT,
    );
    let y = LogAxis::around(
        ok.iter().filter_map(|r| r.mean_nearest_m),
        plot_top + PLOT_HEIGHT,
        plot_top,
    );
    let mut out = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{height}\" \
         viewBox=\"0 0 {W} {height}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{:.1}\" y=\"24\" text-anchor=\"middle\" font-size=\"15\">Speed against accuracy: {}</text>\n\
         <text x=\"{:.1}\" y=\"44\" text-anchor=\"middle\">{} fluid particles, {} s; adapter {}; {} CPUs</text>\n\
         <text x=\"{:.1}\" y=\"62\" text-anchor=\"middle\" fill=\"#555\">reference: CPU DFSPH dt {} s, maxError {} %, maxErrorV {} %; hollow markers above the plot failed</text>\n",
        W / 2.0,
        escape(&h.scene),
        W / 2.0,
        h.fluid_particles,
        h.seconds,
        escape(&h.adapter),
        h.cpus,
        W / 2.0,
        REFERENCE.dt,
        REFERENCE.max_error,
        REFERENCE.max_error_v
    );
    svg_axes(&mut out, &x, &y);
    for (i, r) in failed.iter().enumerate() {
        let py = TOP + FAILED_ROW * (i as f64 + 0.5);
        if i == 0 {
            out += &format!(
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\" fill=\"#555\">failed</text>\n",
                LEFT - 8.0,
                py + 4.0
            );
        }
        let frame = r.failed.as_ref().map_or(0, |f| f.frame);
        let label = format!("{}: failed at frame {frame}", r.name);
        svg_point(
            &mut out,
            (x.px(r.seconds_per_sim_second), py),
            r,
            false,
            &label,
        );
    }
    for r in ok {
        let at = (
            x.px(r.seconds_per_sim_second),
            y.px(r.mean_nearest_m.unwrap_or(f64::NAN)),
        );
        svg_point(&mut out, at, r, true, &r.name);
    }
    out + "</svg>\n"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dfsph_pairs_parse_and_bad_ones_name_the_flag() {
        let s = parse_dfsph("0.001:0.01,0.004:1").unwrap();
        assert_eq!(s[0], PAPER);
        assert_eq!((s[1].dt, s[1].max_error), (0.004, 1.0));
        for bad in ["0.001", "0.001:x", "0:1", "0.001:-1", ""] {
            let e = parse_dfsph(bad).unwrap_err();
            assert!(e.starts_with("--dfsph"), "{e}");
        }
    }

    #[test]
    fn log_axes_span_whole_decades() {
        let a = LogAxis::around([0.03, 2.0].into_iter(), 0.0, 300.0);
        assert_eq!((a.lo, a.hi), (-2, 1));
        assert_eq!(a.px(0.1), 100.0);
        let one = LogAxis::around([1.0].into_iter(), 0.0, 1.0);
        assert_eq!((one.lo, one.hi), (0, 1));
    }
}
