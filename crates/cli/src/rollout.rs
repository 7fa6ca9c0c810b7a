//! `lf rollout`: scene + model → MCAP, one `foxglove.PointCloud` per frame.

use std::collections::BTreeMap;
use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};
use lf_data::{BOUNDARY_TOPIC, FLUID_TOPIC, RolloutWriter};
use lf_render::Positions;
use lf_scene::{Fluid, REMOVAL_INTERVAL, remove_out_of_scene};
use lf_sim::ParticleSet;
use lf_sim::reference::ContainerBox;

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
    #[command(flatten)]
    view: crate::render::ViewArgs,
    #[command(flatten)]
    live: crate::live::LiveArgs,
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
    crate::check_default(&a.model, &default_model(), "--model")?;
    crate::check_default(&a.scene, &workspace_path(DEFAULT_SCENE), "--scene")?;
    // Before the model and the scene load, so a client can connect meanwhile.
    crate::live::start(&a.live, &crate::live::POINT_CLOUD_TOPICS)?;
    let net = load_network(&a.model)?;
    let scene = load_scene(&a.scene, a.particles_max)?;
    scene_fits_model(&scene, net.as_ref(), &a.model)?;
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
    // The decimal the f32 dt stands for (0.02, not 0.019999999552965164): frame k is at
    // k·0.02 s exactly, where k·(0.02f32 as f64) would put frame 2 at 39 999 999 ns.
    let dt: f64 = net
        .dt()
        .to_string()
        .parse()
        .expect("a float prints as a float");
    let boundary = scene.boundary();
    let removal = scene.removal_bounds();
    let mut fluid: Fluid = scene.initial_fluid();
    if fluid.is_empty() && !scene.has_emitters() {
        eprintln!(
            "note: {} has no fluid at frame 0 and no emitter: every frame is empty",
            a.scene.display()
        );
    }
    let settings = BTreeMap::from([
        ("scene".to_string(), a.scene.display().to_string()),
        ("model".to_string(), a.model.display().to_string()),
        ("frames".to_string(), a.frames.to_string()),
        ("dt".to_string(), dt.to_string()),
        ("architecture".to_string(), net.architecture().to_string()),
        (
            "particle_radius".to_string(),
            net.particle_radius().to_string(),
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
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    let mut out = RolloutWriter::create(&a.out, settings)?;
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
    let set = ParticleSet {
        boundary_positions: &boundary.positions,
        boundary_normals: &boundary.normals,
        positions: &fluid.positions,
        velocities: &fluid.velocities,
    };
    let mut sim = net.simulator(&gpu, set)?;
    let mut drawn = (a.render.as_deref())
        .map(|dir| crate::render::rollout_frames(&gpu, &a.view, dir, boundary, &fluid, &*net))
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
            sim.set_fluid(&fluid.positions, &fluid.velocities);
        }
        sim.step()?;
        fluid.positions = sim.positions();
        // The velocities the step began with, for the first leaver's speed.
        let before = std::mem::replace(&mut fluid.velocities, sim.velocities());
        let frame = step + 1;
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
            d.write(
                frame as usize,
                Positions::Device(sim.positions_buffer()),
                Some(&speed),
            )?;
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
    eprintln!("wrote {}", a.out.display());
    Ok(())
}
