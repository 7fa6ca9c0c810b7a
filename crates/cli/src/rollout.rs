//! `lf rollout`: scene + model → MCAP, one `foxglove.PointCloud` per frame. `--method`
//! picks the simulator instead: a DFSPH setting, or `auto`, the cheapest that stays
//! within `--tolerance` of a tight DFSPH reference (crate::auto). `--guard` runs the
//! boundary guard after each network step.

use std::collections::BTreeMap;
use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};
use lf_data::{BOUNDARY_TOPIC, FLUID_TOPIC, RolloutWriter};
use lf_gpu::{Gpu, GpuBuf};
use lf_render::Positions;
use lf_scene::{Fluid, REMOVAL_INTERVAL, remove_out_of_scene};
use lf_sim::reference::{ContainerBox, GRAVITY, momentum_drift};
use lf_sim::{Network, ParticleSet};

use crate::auto::{AUTO_METADATA, Plan};
use crate::chart::suite::Method;
use crate::chart::suite::guard::Guard;
use crate::chart::{Candidate, DfsphRun, FPS, NetworkRun};
use crate::import_model::load_network;
use crate::{CliResult, load_scene, open_gpu, scene_fits_model, workspace_path};

/// The paper's example scene.
const DEFAULT_SCENE: &str = "assets/scenes/example.json";

/// The container's faces in `ContainerBox::crossed_faces` order.
const FACES: [&str; 6] = ["x-", "x+", "y-", "y+", "z-", "z+"];

#[derive(clap::Args)]
pub struct Args {
    /// Scene JSON in the CConv release's format.
    #[arg(long, default_value_os_t = workspace_path(DEFAULT_SCENE))]
    scene: PathBuf,
    /// Model file (safetensors; its metadata names the architecture, e.g. the paper's
    /// pretrained weights or one `lf train` wrote), or a checkpoint `lf import-model`
    /// reads (a PyTorch .pt, a TensorFlow ckpt.index), converted in memory. Default: the
    /// model this project trained (assets/models/README.md).
    #[arg(long, default_value_os_t = default_model())]
    model: PathBuf,
    /// Network steps (frames at 50 fps) to run.
    #[arg(long, default_value_t = 250)]
    frames: u32,
    /// Output MCAP file, written atomically.
    #[arg(long, default_value = "out/rollout.mcap")]
    out: PathBuf,
    /// Refuse a scene estimated (from its meshes' areas and volumes, before sampling) to
    /// have more particles than this, fluid emitted over the rollout included.
    #[arg(long, default_value_t = lf_scene::DEFAULT_PARTICLES_MAX)]
    particles_max: usize,
    /// Also draw every frame as DIR/frame_NNNNN.png on the same device as the steps
    /// (with `lf render`'s camera options below).
    #[arg(long, value_name = "DIR")]
    render: Option<PathBuf>,
    /// Run the boundary guard after each network step: no particle's step may cross the
    /// boundary particles' surface (`lf suite --guard`'s rule and path: the guard's CPU
    /// twin on the read-back positions). Off by default; networks only.
    #[arg(long)]
    guard: bool,
    #[command(flatten)]
    method: crate::auto::MethodArgs,
    #[command(flatten)]
    view: crate::render::ViewArgs,
    #[command(flatten)]
    live: crate::live::LiveArgs,
}

/// What steps the rollout: a network one step a frame, or a DFSPH solver one 1/50 s frame
/// at a time (`lf chart`'s runners).
enum Stepper<'g> {
    Network(NetworkRun<'g>),
    Dfsph(DfsphRun<'g>),
}

impl Stepper<'_> {
    /// Steps to frame `frame`.
    fn step(&mut self, frame: u32) -> CliResult {
        match self {
            Stepper::Network(n) => n.advance(frame as usize),
            Stepper::Dfsph(d) => d.advance(frame as usize),
        }
    }

    fn positions(&self) -> Vec<[f32; 3]> {
        match self {
            Stepper::Network(n) => n.positions(),
            Stepper::Dfsph(d) => d.positions(),
        }
    }

    fn velocities(&self) -> Vec<[f32; 3]> {
        match self {
            Stepper::Network(n) => n.sim.velocities(),
            Stepper::Dfsph(d) => d.velocities(),
        }
    }

    fn set_fluid(&mut self, x: &[[f32; 3]], v: &[[f32; 3]]) -> CliResult {
        match self {
            Stepper::Network(n) => {
                n.sim.set_fluid(x, v);
                Ok(())
            }
            Stepper::Dfsph(d) => d.set_fluid(x, v),
        }
    }

    /// The positions on the device, where the simulator keeps them there.
    fn device_positions(&self) -> Option<&GpuBuf<[f32; 4]>> {
        match self {
            Stepper::Network(n) => Some(n.sim.positions_buffer()),
            Stepper::Dfsph(_) => None,
        }
    }
}

/// The model this project trained, shipped in the repository.
pub fn default_model() -> PathBuf {
    workspace_path("assets/models/cconv_small.safetensors")
}

fn speeds(v: &[[f32; 3]]) -> Vec<f32> {
    v.iter()
        .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
        .collect()
}

pub fn run(adapter: Option<&str>, a: Args) -> CliResult {
    // Every refusal before the first step: a bad --out is not found after the rollout.
    lf_data::atomic::check_target(&a.out).map_err(|e| format!("--out: {e}"))?;
    let plan = crate::auto::plan(&a.method, &default_model())?;
    if matches!(plan, Plan::Model) {
        crate::check_default(&a.model, &default_model(), "--model")?;
    }
    crate::check_default(&a.scene, &workspace_path(DEFAULT_SCENE), "--scene")?;
    if a.guard && matches!(plan, Plan::Dfsph(_)) {
        return Err(
            "--guard: the boundary guard runs after a network's step; --method \
                    names a DFSPH setting"
                .into(),
        );
    }
    // Before the model and the scene load, so a client can connect meanwhile.
    crate::live::start(&a.live, &crate::live::POINT_CLOUD_TOPICS)?;
    let mut net: Option<(PathBuf, Box<dyn Network>)> = match plan {
        Plan::Model => Some((a.model.clone(), load_network(&a.model)?)),
        _ => None,
    };
    let scene = load_scene(&a.scene, a.particles_max)?;
    if let Some((path, n)) = &net {
        scene_fits_model(&scene, n.as_ref(), path)?;
    }
    let emitted: usize = (scene.fluids.iter())
        .map(|f| {
            f.particles.len()
                * f.emission_frames()
                    .filter(|&t| t > 0 && t < a.frames)
                    .count()
        })
        .sum();
    let total = scene.boundary().len() + scene.initial_fluid().len() + emitted;
    if total > a.particles_max {
        return Err(format!(
            "{}: {total} particles over {} frames ({} boundary, the rest fluid, emitters \
             included), more than --particles-max {}",
            a.scene.display(),
            a.frames,
            scene.boundary().len(),
            a.particles_max
        )
        .into());
    }
    let gpu = open_gpu(adapter)?;
    let (method, auto) = match plan {
        Plan::Model => {
            let path = a.model.clone();
            (
                Method::Model {
                    path,
                    guard: a.guard,
                },
                None,
            )
        }
        Plan::Dfsph(m) => (m, None),
        Plan::Auto(o) => {
            let d = crate::auto::decide(&gpu, &scene, &a.scene, o, a.frames, a.guard)?;
            net = d.network;
            (d.method, Some(d.metadata))
        }
    };
    // The decimal the f32 dt stands for (0.02, not 0.019999999552965164): frame k is at
    // k·0.02 s exactly, where k·(0.02f32 as f64) would put frame 2 at 39 999 999 ns. A
    // network's frame is its step, a DFSPH solver's 1/50 s.
    let decimal = |v: f32| -> f64 { v.to_string().parse().expect("a float prints as a float") };
    let dt: f64 = match &net {
        Some((_, n)) => decimal(n.dt()),
        None => 1.0 / FPS,
    };
    let boundary = scene.boundary();
    let removal = scene.removal_bounds();
    let mut fluid: Fluid = scene.initial_fluid();
    if fluid.is_empty() && !scene.has_emitters() {
        eprintln!(
            "note: {} has no fluid at frame 0 and no emitter: every frame is empty",
            a.scene.display()
        );
    }
    let mut settings = BTreeMap::from([
        ("scene".to_string(), a.scene.display().to_string()),
        ("frames".to_string(), a.frames.to_string()),
        ("dt".to_string(), dt.to_string()),
        ("method".to_string(), method.id()),
        (
            "particle_radius".to_string(),
            scene.particle_radius.to_string(),
        ),
        ("boundary_particles".to_string(), boundary.len().to_string()),
        (
            "initial_fluid_particles".to_string(),
            fluid.len().to_string(),
        ),
        ("adapter".to_string(), gpu.describe()),
        (
            "engine".to_string(),
            format!("lfluids {}", env!("CARGO_PKG_VERSION")),
        ),
    ]);
    match (&net, &method) {
        (Some((path, n)), Method::Model { guard, .. }) => {
            settings.insert("model".into(), path.display().to_string());
            settings.insert("architecture".into(), n.architecture().to_string());
            // The network's own radius, which the scene's was checked to equal.
            settings.insert("particle_radius".into(), n.particle_radius().to_string());
            settings.insert("boundary_guard".into(), guard.to_string());
        }
        (_, Method::Dfsph { setting, .. }) => {
            settings.insert("architecture".into(), "dfsph".into());
            settings.insert("dfsph".into(), setting.json().to_string());
        }
        _ => unreachable!("a network method has its network"),
    }
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let mut out = RolloutWriter::create(&a.out, settings)?;
    if let Some(evidence) = auto {
        out.write_metadata(AUTO_METADATA, evidence)?;
    }
    // --live: every frame the file gets, as the file gets it.
    out.set_sink(crate::live::frame_sink());
    out.write_frame(
        BOUNDARY_TOPIC,
        0.0,
        &boundary.positions,
        &[
            (
                "nx",
                &boundary.normals.iter().map(|n| n[0]).collect::<Vec<_>>(),
            ),
            (
                "ny",
                &boundary.normals.iter().map(|n| n[1]).collect::<Vec<_>>(),
            ),
            (
                "nz",
                &boundary.normals.iter().map(|n| n[2]).collect::<Vec<_>>(),
            ),
        ],
    )?;
    // `--guard`'s discs: one per boundary point, of the sampling's spacing (2 r).
    let guard = matches!(method, Method::Model { guard: true, .. }).then(|| Guard::of(&scene));
    let mut sim = stepper(&gpu, &scene, &method, net.as_ref(), &fluid, guard.as_ref())?;
    let mut drawn = (a.render.as_deref())
        .map(|dir| match &net {
            Some((_, n)) => {
                crate::render::rollout_frames(&gpu, &a.view, dir, boundary, &fluid, n.as_ref())
            }
            None => frames_at_radius(&gpu, &a.view, dir, &scene, &fluid),
        })
        .transpose()?;
    eprintln!(
        "scene {}: {} fluid, {} boundary particles; {} frames",
        a.scene.display(),
        fluid.len(),
        boundary.len(),
        a.frames
    );
    let bar = ProgressBar::new(a.frames as u64).with_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} frames {msg} [{elapsed_precise} < {eta_precise}]",
        )
        .expect("valid template"),
    );
    out.write_frame(
        FLUID_TOPIC,
        0.0,
        &fluid.positions,
        &[("speed", &speeds(&fluid.velocities))],
    )?;
    if let Some(d) = drawn.as_mut() {
        d.write(
            0,
            Positions::Host(&fluid.positions),
            Some(&speeds(&fluid.velocities)),
        )?;
    }
    // Stability: particles outside the boundary's bounding box (the container), per frame;
    // a scene without walls has no container to leave.
    let container = (!boundary.is_empty()).then(|| ContainerBox::of(&boundary.positions));
    let mut worst_outside = (0usize, 0u32, [0usize; 6]);
    // The first frame with a particle outside, how many, and one of them: its index, the
    // face it crossed and its speed towards that face when the step began (how fast a
    // particle the model failed to stop).
    let mut first_outside: Option<(u32, usize, usize, &str, f32)> = None;
    // The fastest particle of any frame (frame 0 included) and its frame: the energy an
    // impact puts into the jets, which the walls must then stop.
    let top_speed = |v: &[[f32; 3]]| speeds(v).into_iter().fold(0.0f32, f32::max);
    let mut fastest = (top_speed(&fluid.velocities), 0u32);
    // Momentum drift per step ([`momentum_drift`]) over the steps the fluid kept its
    // particles, and over those that began with every particle beyond any network's reach
    // of the walls (DMCF's coarsest window, 0.4 m): there only the network's own
    // interactions act.
    let mut drift = Drift::default();
    let mut drift_free = Drift::default();
    // DLF's loop order (run_network.py): add emitted fluid, drop fallen particles every
    // REMOVAL_INTERVAL steps, then step. Frame k of the file is the state after k steps.
    for step in 0..a.frames {
        let mut changed = false;
        if let Some(new) = scene.emit(step).filter(|_| step > 0) {
            fluid.append(&new);
            changed = true;
        }
        if let (Some(bounds), true) = (removal, step % REMOVAL_INTERVAL == 0) {
            changed |=
                remove_out_of_scene(&mut fluid.positions, &mut fluid.velocities, &bounds) > 0;
        }
        if changed {
            sim.set_fluid(&fluid.positions, &fluid.velocities)?;
        }
        sim.step(step + 1)?;
        let before_x = std::mem::replace(&mut fluid.positions, sim.positions());
        // The velocities the step began with, for the first leaver's speed.
        let before = std::mem::replace(&mut fluid.velocities, sim.velocities());
        let frame = step + 1;
        if !changed && before.len() == fluid.velocities.len() {
            let d = momentum_drift(&before, &fluid.velocities, GRAVITY, dt);
            drift.add(d, frame);
            if container.is_some_and(|c| c.clearance(&before_x) > FREE_CLEARANCE) {
                drift_free.add(d, frame);
            }
        }
        if let Some(i) = fluid
            .positions
            .iter()
            .flatten()
            .position(|c| !c.is_finite())
        {
            // Dropping the writer removes the partial file: no half-written output.
            return Err(format!(
                "rollout diverged at frame {frame}: particle {} is not finite",
                i / 3
            )
            .into());
        }
        let outside = container.map_or(0, |c| c.count_outside(&fluid.positions));
        if let (Some(container), true) = (container, outside > worst_outside.0) {
            worst_outside = (outside, frame, container.crossed_faces(&fluid.positions));
        }
        if let (Some(container), true) = (container, outside > 0 && first_outside.is_none()) {
            let (i, (a, upper)) = (fluid.positions.iter())
                .enumerate()
                .find_map(|(i, p)| container.face_crossed(p).map(|f| (i, f)))
                .expect("a particle is outside");
            let towards = if upper { before[i][a] } else { -before[i][a] };
            first_outside = Some((frame, outside, i, FACES[2 * a + upper as usize], towards));
        }
        let speed = speeds(&fluid.velocities);
        let top = speed.iter().copied().fold(0.0f32, f32::max);
        if top > fastest.0 {
            fastest = (top, frame);
        }
        out.write_frame(
            FLUID_TOPIC,
            frame as f64 * dt,
            &fluid.positions,
            &[("speed", &speed)],
        )?;
        if let Some(d) = drawn.as_mut() {
            // The simulator's own positions buffer, drawn where it is.
            let at = match sim.device_positions() {
                Some(b) => Positions::Device(b),
                None => Positions::Host(&fluid.positions),
            };
            d.write(frame as usize, at, Some(&speed))?;
        }
        bar.set_message(format!("{} particles", fluid.len()));
        bar.inc(1);
    }
    bar.finish();
    out.finish()?;
    if let Some(d) = drawn {
        d.finish()?;
    }
    match worst_outside {
        _ if container.is_none() => {
            eprintln!("no walls: every frame finite, no container to stay inside")
        }
        (0, _, _) => {
            eprintln!("stable: every frame finite, every particle inside the container")
        }
        (k, f, faces) => {
            let (f0, k0, i, face, towards) =
                first_outside.expect("some frame had particles outside");
            let sides: Vec<String> = FACES
                .iter()
                .zip(faces)
                .filter(|(_, c)| *c > 0)
                .map(|(s, c)| format!("{c} beyond {s}"))
                .collect();
            eprintln!(
                "{k} particles outside the container at frame {f} (the most of any frame: {}); \
                 the first left at frame {f0} ({k0}; particle {i} through {face}, \
                 {towards:.2} m/s towards it before that step)",
                sides.join(", ")
            )
        }
    }
    if fluid.is_empty() && a.frames > 0 {
        eprintln!("the last frame has no fluid particles");
    }
    eprintln!(
        "fastest particle: {:.2} m/s at frame {}",
        fastest.0, fastest.1
    );
    if let Some(line) = drift.line() {
        let free = match drift_free.line() {
            Some(f) => format!("; {f} over the steps beyond {FREE_CLEARANCE} m of every wall"),
            None => String::new(),
        };
        eprintln!("momentum drift beyond gravity, per particle and step: {line}{free}");
    }
    eprintln!("wrote {}", a.out.display());
    Ok(())
}

/// Beyond this distance from every wall (m) no network's window reaches a boundary point.
const FREE_CLEARANCE: f32 = 0.4;

/// Per-step momentum drifts: their count, sum and largest (with its frame).
#[derive(Default)]
struct Drift {
    steps: u32,
    sum: f64,
    max: (f64, u32),
}

impl Drift {
    fn add(&mut self, d: f64, frame: u32) {
        self.steps += 1;
        self.sum += d;
        if d > self.max.0 {
            self.max = (d, frame);
        }
    }

    fn line(&self) -> Option<String> {
        (self.steps > 0).then(|| {
            format!(
                "mean {:.3e} m/s, largest {:.3e} at frame {} ({} steps)",
                self.sum / self.steps as f64,
                self.max.0,
                self.max.1,
                self.steps
            )
        })
    }
}

/// The stepper of `method` on `scene` from `fluid`: a network (`net`, one step a frame,
/// guarded by `guard` where the method asks for it) or a DFSPH solver.
fn stepper<'g>(
    gpu: &'g Gpu,
    scene: &lf_scene::Scene,
    method: &Method,
    net: Option<&(PathBuf, Box<dyn Network>)>,
    fluid: &Fluid,
    guard: Option<&'g Guard>,
) -> CliResult<Stepper<'g>> {
    match method {
        Method::Model { .. } => {
            let (path, net) = net.expect("a network method has its network");
            let boundary = scene.boundary();
            let set = ParticleSet {
                boundary_positions: &boundary.positions,
                boundary_normals: &boundary.normals,
                positions: &fluid.positions,
                velocities: &fluid.velocities,
            };
            let sim = net
                .simulator(gpu, set)
                .map_err(|e| format!("{}: {e}", path.display()))?;
            Ok(Stepper::Network(NetworkRun {
                gpu,
                sim,
                steps: 0,
                steps_per_frame: 1,
                dt: net.dt() as f64,
                guard,
            }))
        }
        Method::Dfsph {
            gpu: on_gpu,
            setting,
        } => {
            let start = crate::chart::suite::start_particles(scene)?;
            let g = on_gpu.then_some(gpu);
            let cfg = setting.config(scene.particle_radius as f32);
            Ok(Stepper::Dfsph(DfsphRun::new(g, cfg, &start)?))
        }
    }
}

/// `--render`'s frames for a DFSPH rollout: as `render::rollout_frames`, at the scene's
/// particle radius (no network to ask).
fn frames_at_radius<'g>(
    gpu: &'g Gpu,
    view: &crate::render::ViewArgs,
    dir: &std::path::Path,
    scene: &lf_scene::Scene,
    fluid: &Fluid,
) -> CliResult<crate::render::FrameWriter<'g>> {
    let boundary = scene.boundary();
    let bounds = lf_render::bounds(&boundary.positions)
        .or_else(|| lf_render::bounds(&fluid.positions))
        .unwrap_or((glam::Vec3::splat(-0.5), glam::Vec3::splat(0.5)));
    let walls = lf_render::Boundary {
        positions: &boundary.positions,
        normals: Some(&boundary.normals),
    };
    crate::render::FrameWriter::new(
        gpu,
        view,
        (dir, "--render"),
        walls,
        scene.particle_radius as f32,
        bounds,
    )
}
