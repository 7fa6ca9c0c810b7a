//! `lf generate`: N seeded random scenes × T seconds of DFSPH → a dataset directory.
//!
//! ```text
//! DIR/dataset.json               the plan: split, seeds, generator and solver settings
//! DIR/train/scene_00000.mcap     one dataset file per finished scene (lf_data layout)
//! DIR/valid/scene_00018.mcap     the last K scenes
//! DIR/failed/scene_00007.mcap    a scene whose solver failed: the frames before it
//! DIR/scenes/scene_00000/        the scene as CConv JSON + OBJ (`lf rollout --scene`)
//! ```
//!
//! Scene `i` uses seed `seed + i`. Frame `k` (k = 0 ..= seconds·fps) is the state at
//! `k / fps` s, frame 0 the initial one. Files are written under a temporary name and
//! renamed when complete, so a killed run leaves no half-written `.mcap`; a rerun skips
//! every scene whose file exists (in its split or in `failed/`) and removes the
//! temporaries a killed run left.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use glam::{DVec3, Vec3};
use indicatif::{ProgressBar, ProgressStyle};
use lf_data::{DatasetSource, DatasetWriter};
use lf_gpu::Gpu;
use lf_scene::generator::Range;
use lf_scene::rng::derive_seed;
use lf_scene::{
    BodyShape, ContainerKind, DEFAULT_BLOB, GenerateError, GeneratedScene, GeneratorConfig,
    boundary_particle_count, generate_scene,
};
use lf_sph::{Cfl, DfsphConfig, GpuSolver, Solver, StepStats};
use serde_json::{Value, json};

use crate::{CliResult, open_gpu};

/// Default `--particles-max`: 40× the paper's scenes (≈ 10k fluid + 40k boundary). Beyond
/// it a scene is a mistake more likely than a plan: at about 6 ms per step per 1,000
/// fluid particles, the CPU solver needs hours per simulated second.
pub const DEFAULT_PARTICLES_MAX: usize = 2_000_000;

/// Fluid farther than this many particle radii outside the container has escaped: the
/// wall (boundary particles on the mesh, support 4r) no longer reaches it.
const ESCAPE_RADII: f64 = 4.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SolverKind {
    /// The CPU reference DFSPH (`lf_sph::Solver`).
    Cpu,
    /// The wgpu DFSPH (`lf_sph::GpuSolver`) on the adapter `--adapter` picks.
    Gpu,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum ShapeName {
    Cube,
    Sphere,
    Cylinder,
    Blob,
}

impl ShapeName {
    fn shape(self) -> BodyShape {
        let base = GeneratorConfig::default();
        match self {
            ShapeName::Cube => base.shapes[0],
            ShapeName::Sphere => base.shapes[1],
            ShapeName::Cylinder => base.shapes[2],
            ShapeName::Blob => DEFAULT_BLOB,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum ContainerName {
    Box,
    Rounded,
    Sloped,
}

#[derive(clap::Args)]
pub struct Args {
    /// Dataset directory; an existing one made with the same settings is resumed.
    #[arg(long)]
    out: PathBuf,
    /// Number of scenes.
    #[arg(long)]
    scenes: u64,
    /// Simulated seconds per scene (the paper: 16).
    #[arg(long, allow_hyphen_values = true)]
    seconds: f64,
    /// Seed of scene 0; scene i uses seed + i.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Share of the scenes (the last ones) that go to valid/ (the paper: 20 of 220).
    #[arg(long, default_value_t = 0.1, conflicts_with = "validation")]
    validation_fraction: f64,
    /// Number of validation scenes, instead of --validation-fraction.
    #[arg(long)]
    validation: Option<u64>,
    /// Most particles (fluid + boundary) one scene may have.
    #[arg(long, default_value_t = DEFAULT_PARTICLES_MAX)]
    particles_max: usize,
    /// Which DFSPH runs the scenes.
    #[arg(long, value_enum, default_value_t = SolverKind::Cpu)]
    solver: SolverKind,
    /// Frames per second written (the paper: 50).
    #[arg(long, default_value_t = 50.0, allow_hyphen_values = true)]
    fps: f64,
    /// DFSPH time step in s (the paper: 0.001, 20 steps per 50 fps frame).
    #[arg(long, default_value_t = 0.001, allow_hyphen_values = true)]
    time_step: f32,
    /// Adaptive time step (SPlisHSPlasH cflMethod 1, factor 0.5, 0.0001–0.005 s); the
    /// paper used a fixed one.
    #[arg(long)]
    cfl: bool,
    /// Pressure solve bound: average density error in percent of the rest density (the
    /// paper: 0.01).
    #[arg(long, default_value_t = 0.01, allow_hyphen_values = true)]
    max_error: f32,
    /// Divergence solve bound in percent of the rest density per second (the paper: 0.1).
    #[arg(long, default_value_t = 0.1, allow_hyphen_values = true)]
    max_error_v: f32,
    /// Stop when this many steps in a row end with a pressure or divergence solve above
    /// its error bound (SPlisHSPlasH goes on after a capped solve; a long run of them
    /// means the solve has broken down).
    #[arg(long, default_value_t = 20)]
    max_unconverged_steps: u32,
    /// Scenes simulated at once (the CPU solver splits the cores between them).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// After a scene fails, go on with the next one (and exit 1 at the end) instead of
    /// stopping.
    #[arg(long)]
    keep_going: bool,
    /// Container inner extent along x in m, drawn from LO,HI.
    #[arg(long, value_parser = parse_range, default_value = "1.5,2.5", allow_hyphen_values = true)]
    container_x: Range,
    /// Container inner extent along y (height) in m, LO,HI.
    #[arg(long, value_parser = parse_range, default_value = "1.5,2.5", allow_hyphen_values = true)]
    container_y: Range,
    /// Container inner extent along z in m, LO,HI.
    #[arg(long, value_parser = parse_range, default_value = "1.5,2.5", allow_hyphen_values = true)]
    container_z: Range,
    /// Fluid bodies per scene, LO,HI inclusive.
    #[arg(long, value_parser = parse_count_range, default_value = "1,3")]
    bodies: (usize, usize),
    /// Body shapes to draw from: cube (0.4 m edge), sphere (0.25 m radius), cylinder
    /// (0.2 m radius, 0.4 m high), blob (a 0.25 m sphere with ±30 % seeded radial noise),
    /// before the scale.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "cube,sphere,cylinder"
    )]
    shapes: Vec<ShapeName>,
    /// Container kinds to draw from: box, rounded (vertical edges rounded, up to a
    /// cylinder tank), sloped (tilted floor).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "box")]
    containers: Vec<ContainerName>,
    /// Corner radius of a rounded container as a share of half its smaller horizontal
    /// side, LO,HI (1 = half circles).
    #[arg(long, value_parser = parse_range, default_value = "0.25,1", allow_hyphen_values = true)]
    corner_radius: Range,
    /// Floor tilt of a sloped container in degrees, LO,HI (the rise stays within 40 % of
    /// the height).
    #[arg(long, value_parser = parse_range, default_value = "5,20", allow_hyphen_values = true)]
    slope_deg: Range,
    /// Static obstacles per scene, LO,HI inclusive (boundary particles, normals out of
    /// the obstacle).
    #[arg(long, value_parser = parse_count_range, default_value = "0,0")]
    obstacles: (usize, usize),
    /// Obstacle shapes to draw from (as --shapes).
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "cube,sphere,cylinder"
    )]
    obstacle_shapes: Vec<ShapeName>,
    /// Uniform scale of an obstacle's shape, LO,HI.
    #[arg(long, value_parser = parse_range, default_value = "0.5,1", allow_hyphen_values = true)]
    obstacle_scale: Range,
    /// Kinematic viscosity (standard SPH viscosity, `DfsphConfig::viscosity`), one value
    /// per scene drawn from LO,HI; default none.
    #[arg(long, value_parser = parse_range, allow_hyphen_values = true)]
    viscosity: Option<Range>,
    /// Rest density in kg/m³, one value per scene drawn from LO,HI; default 1000.
    #[arg(long, value_parser = parse_range, allow_hyphen_values = true)]
    density: Option<Range>,
    /// Uniform scale of a body, LO,HI.
    #[arg(long, value_parser = parse_range, default_value = "0.5,1.5", allow_hyphen_values = true)]
    scale: Range,
    /// Initial velocity along x and z in m/s, LO,HI.
    #[arg(long, value_parser = parse_range, default_value = "-2,2", allow_hyphen_values = true)]
    velocity_xz: Range,
    /// Initial velocity along y in m/s, LO,HI.
    #[arg(long, value_parser = parse_range, default_value = "-0.5,0.5", allow_hyphen_values = true)]
    velocity_y: Range,
    /// Particle radius in m (support 4r).
    #[arg(long, default_value_t = lf_scene::DEFAULT_PARTICLE_RADIUS, allow_hyphen_values = true)]
    particle_radius: f64,
    /// Least distance from fluid to the walls and between bodies, in m (default 3r).
    #[arg(long, allow_hyphen_values = true)]
    gap: Option<f64>,
    /// Placement tries per body.
    #[arg(long, default_value_t = 200)]
    max_attempts: usize,
}

fn parse_range(s: &str) -> Result<Range, String> {
    let (lo, hi) = s
        .split_once(',')
        .ok_or_else(|| format!("expected LO,HI (e.g. 1.5,2.5), got {s:?}"))?;
    let num = |t: &str| {
        t.trim()
            .parse::<f64>()
            .map_err(|_| format!("{t:?} is not a number"))
    };
    Ok((num(lo)?, num(hi)?))
}

fn parse_count_range(s: &str) -> Result<(usize, usize), String> {
    let (lo, hi) = s
        .split_once(',')
        .ok_or_else(|| format!("expected LO,HI (e.g. 1,3), got {s:?}"))?;
    let num = |t: &str| {
        t.trim()
            .parse::<usize>()
            .map_err(|_| format!("{t:?} is not a whole number"))
    };
    Ok((num(lo)?, num(hi)?))
}

/// The flag a generator config field comes from, for error messages.
fn flag_of(field: &str) -> &str {
    match field {
        "container_size[x]" => "--container-x",
        "container_size[y]" => "--container-y",
        "container_size[z]" => "--container-z",
        "bodies" => "--bodies",
        "shapes" => "--shapes",
        "scale" => "--scale",
        "velocity_xz" => "--velocity-xz",
        "velocity_y" => "--velocity-y",
        "particle_radius" => "--particle-radius",
        "containers" => "--containers",
        "corner_radius" => "--corner-radius",
        "slope_deg" => "--slope-deg",
        "obstacles" => "--obstacles",
        "obstacle_shapes" => "--obstacle-shapes",
        "obstacle_scale" => "--obstacle-scale",
        "viscosity" => "--viscosity",
        "density" => "--density",
        "gap" => "--gap",
        "max_attempts" => "--max-attempts",
        other => other,
    }
}

impl Args {
    fn generator(&self) -> GeneratorConfig {
        GeneratorConfig {
            container_size: [self.container_x, self.container_y, self.container_z],
            bodies: self.bodies,
            shapes: self.shapes.iter().map(|s| s.shape()).collect(),
            scale: self.scale,
            velocity_xz: self.velocity_xz,
            velocity_y: self.velocity_y,
            containers: (self.containers.iter())
                .map(|c| match c {
                    ContainerName::Box => ContainerKind::Box,
                    ContainerName::Rounded => ContainerKind::Rounded,
                    ContainerName::Sloped => ContainerKind::Sloped,
                })
                .collect(),
            corner_radius: self.corner_radius,
            slope_deg: self.slope_deg,
            obstacles: self.obstacles,
            obstacle_shapes: self.obstacle_shapes.iter().map(|s| s.shape()).collect(),
            obstacle_scale: self.obstacle_scale,
            viscosity: self.viscosity,
            density: self.density,
            particle_radius: self.particle_radius,
            gap: self.gap.unwrap_or(3.0 * self.particle_radius),
            max_attempts: self.max_attempts,
        }
    }

    fn solver_config(&self) -> DfsphConfig {
        DfsphConfig {
            particle_radius: self.particle_radius as f32,
            time_step: self.time_step,
            cfl: self.cfl.then(Cfl::default),
            max_error: self.max_error,
            max_error_v: self.max_error_v,
            ..DfsphConfig::default()
        }
    }

    fn validation_count(&self) -> u64 {
        self.validation
            .unwrap_or_else(|| (self.scenes as f64 * self.validation_fraction).round() as u64)
    }

    /// Frames per scene after frame 0.
    fn frame_periods(&self) -> u64 {
        // The tolerance keeps 0.1 s × 50 fps (= 5.000000000000001) at 5.
        (self.seconds * self.fps + 1e-9).floor() as u64
    }
}

/// Everything that decides a scene's data: a resumed run must match it exactly.
fn settings_json(a: &Args, gen_cfg: &GeneratorConfig, sph: &DfsphConfig) -> Value {
    json!({
        "scenes": a.scenes,
        "seconds": a.seconds,
        "first_seed": a.seed,
        "validation": a.validation_count(),
        "fps": a.fps,
        "frames_per_scene": a.frame_periods() + 1,
        "particles_max": a.particles_max,
        "max_unconverged_steps": a.max_unconverged_steps,
        "generator": generator_json(gen_cfg),
        "solver": solver_json(sph),
    })
}

fn generator_json(c: &GeneratorConfig) -> Value {
    let mut v = json!({
        "container_size": c.container_size.map(|(lo, hi)| [lo, hi]),
        "bodies": [c.bodies.0, c.bodies.1],
        "shapes": c.shapes.iter().map(|s| format!("{s:?}")).collect::<Vec<_>>(),
        "scale": [c.scale.0, c.scale.1],
        "velocity_xz": [c.velocity_xz.0, c.velocity_xz.1],
        "velocity_y": [c.velocity_y.0, c.velocity_y.1],
        "particle_radius": c.particle_radius,
        "gap": c.gap,
        "max_attempts": c.max_attempts,
    });
    // Options added later appear only when used, so that a directory made before them
    // resumes with the same settings.
    let d = GeneratorConfig::default();
    if c.containers != [ContainerKind::Box] {
        v["containers"] = json!(
            c.containers
                .iter()
                .map(|k| format!("{k:?}"))
                .collect::<Vec<_>>()
        );
        if c.containers.contains(&ContainerKind::Rounded) {
            v["corner_radius"] = json!([c.corner_radius.0, c.corner_radius.1]);
        }
        if c.containers.contains(&ContainerKind::Sloped) {
            v["slope_deg"] = json!([c.slope_deg.0, c.slope_deg.1]);
        }
    }
    if c.obstacles != d.obstacles {
        v["obstacles"] = json!([c.obstacles.0, c.obstacles.1]);
        v["obstacle_shapes"] = json!(
            c.obstacle_shapes
                .iter()
                .map(|s| format!("{s:?}"))
                .collect::<Vec<_>>()
        );
        v["obstacle_scale"] = json!([c.obstacle_scale.0, c.obstacle_scale.1]);
    }
    if let Some((lo, hi)) = c.viscosity {
        v["viscosity"] = json!([lo, hi]);
    }
    if let Some((lo, hi)) = c.density {
        v["density"] = json!([lo, hi]);
    }
    v
}

/// The solver settings of one scene: `base` with the scene's drawn viscosity and rest
/// density (one value each per scene: the solver has one fluid phase).
fn scene_solver_config(base: &DfsphConfig, scene: &GeneratedScene) -> DfsphConfig {
    let mut c = base.clone();
    if let Some(nu) = scene.viscosity {
        c.viscosity = nu as f32;
    }
    if let Some(rho) = scene.density {
        c.density0 = rho as f32;
    }
    c
}

fn solver_json(c: &DfsphConfig) -> Value {
    // The decimal an f32 stands for (0.001, not 0.0010000000474974513).
    let d = |x: f32| -> f64 { x.to_string().parse().expect("a float prints as a float") };
    json!({
        "method": "DFSPH (SPlisHSPlasH TimeStepDFSPH), Akinci 2012 boundary",
        "particle_radius": d(c.particle_radius),
        "density0": d(c.density0),
        "gravity": c.gravity.to_array().map(d),
        "time_step": d(c.time_step),
        "cfl": c.cfl.map(|k| json!({
            "factor": d(k.factor),
            "min_time_step": d(k.min_time_step),
            "max_time_step": d(k.max_time_step),
        })),
        "max_error_percent": d(c.max_error),
        "min_iterations": c.min_iterations,
        "max_iterations": c.max_iterations,
        "enable_divergence_solver": c.enable_divergence_solver,
        "max_error_v_percent": d(c.max_error_v),
        "max_iterations_v": c.max_iterations_v,
        "xsph_fluid": d(c.xsph_fluid),
        "xsph_boundary": d(c.xsph_boundary),
    })
}

/// The first field (as a dotted path) where two JSON values differ.
fn first_difference(old: &Value, new: &Value, at: &str) -> Option<(String, String, String)> {
    match (old, new) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: std::collections::BTreeSet<_> = a.keys().chain(b.keys()).collect();
            keys.into_iter().find_map(|k| {
                let path = if at.is_empty() {
                    k.clone()
                } else {
                    format!("{at}.{k}")
                };
                first_difference(
                    a.get(k).unwrap_or(&Value::Null),
                    b.get(k).unwrap_or(&Value::Null),
                    &path,
                )
            })
        }
        _ if old == new => None,
        _ => Some((at.to_string(), old.to_string(), new.to_string())),
    }
}

/// Upfront refusals: sizes, counts and the time step, before any scene is generated.
fn check_args(a: &Args, gen_cfg: &GeneratorConfig) -> CliResult {
    if a.scenes == 0 {
        return Err("--scenes: expected at least 1 scene".into());
    }
    if !(a.fps.is_finite() && a.fps > 0.0) {
        return Err(format!("--fps: expected a positive rate, got {}", a.fps));
    }
    if !(a.seconds.is_finite() && a.seconds > 0.0) {
        return Err(format!(
            "--seconds: expected a positive duration, got {}",
            a.seconds
        ));
    }
    if a.frame_periods() == 0 {
        return Err(format!(
            "--seconds: {} s is shorter than one frame (1/{} s)",
            a.seconds, a.fps
        ));
    }
    if a.frame_periods() > u32::MAX as u64 {
        return Err(format!("--seconds: {} s is too many frames", a.seconds));
    }
    if !(0.0..=1.0).contains(&a.validation_fraction) {
        return Err(format!(
            "--validation-fraction: expected a share in [0, 1], got {}",
            a.validation_fraction
        ));
    }
    if a.validation_count() > a.scenes {
        return Err(format!(
            "--validation: {} validation scenes but only {} scenes",
            a.validation_count(),
            a.scenes
        ));
    }
    if a.seed.checked_add(a.scenes - 1).is_none() {
        return Err(format!(
            "--seed: {} + {} scenes overflows a 64-bit seed",
            a.seed, a.scenes
        ));
    }
    if a.particles_max == 0 {
        return Err("--particles-max: expected at least 1".into());
    }
    if a.jobs == 0 {
        return Err("--jobs: expected at least 1".into());
    }
    if a.max_unconverged_steps == 0 {
        return Err("--max-unconverged-steps: expected at least 1".into());
    }
    // The generator's own message would print f64::MIN_POSITIVE in full.
    let (lo, hi) = gen_cfg.scale;
    if !(lo.is_finite() && hi.is_finite() && 0.0 < lo && lo <= hi) {
        return Err(format!("--scale: expected 0 < lo <= hi, got ({lo}, {hi})"));
    }
    gen_cfg.validate().map_err(|e| match e {
        GenerateError::Config { field, expected } => {
            format!("{}: expected {expected}", flag_of(field))
        }
        other => other.to_string(),
    })?;
    if !(a.time_step.is_finite() && a.time_step > 0.0) {
        return Err(format!(
            "--time-step: expected a positive step in s, got {}",
            a.time_step
        ));
    }
    for (flag, e) in [
        ("--max-error", a.max_error),
        ("--max-error-v", a.max_error_v),
    ] {
        if !(e.is_finite() && e >= 0.0) {
            return Err(format!(
                "{flag}: expected a non-negative error in percent, got {e}"
            ));
        }
    }
    let periods = 1.0 / (a.fps * a.time_step as f64);
    if !a.cfl && (periods - periods.round()).abs() > 1e-3 {
        let n = periods.ceil();
        return Err(format!(
            "--time-step: {} s does not divide the frame period 1/{} s, so frames would not \
             fall on k/fps; use 1/(fps·n) s, e.g. {:.6} s (n = {n}), or --cfl",
            a.time_step,
            a.fps,
            1.0 / (a.fps * n)
        ));
    }

    // Particle counts: the most the config can make, so an absurd request fails in
    // milliseconds, not after minutes of sampling.
    let r = gen_cfg.particle_radius;
    let [x, y, z] = gen_cfg.container_size.map(|(_, hi)| hi);
    // A sloped floor is larger than a flat one by 1/cos(tilt); obstacles add their area.
    let tilt = if gen_cfg.containers.contains(&ContainerKind::Sloped) {
        gen_cfg.slope_deg.1.to_radians()
    } else {
        0.0
    };
    let obstacle_area = gen_cfg.obstacles.1 as f64
        * gen_cfg.obstacle_scale.1.powi(2)
        * (gen_cfg.obstacle_shapes.iter())
            .map(BodyShape::area_bound)
            .fold(0.0, f64::max);
    let boundary_max = boundary_particle_count(
        2.0 * (x * y + y * z + z * x) + x * z * (1.0 / tilt.cos() - 1.0) + obstacle_area,
        r,
    );
    let fluid_max = gen_cfg.bodies.1 as f64 * {
        let s = gen_cfg.scale.1.powi(3);
        gen_cfg
            .shapes
            .iter()
            .map(|sh| shape_volume(sh) * s)
            .fold(0.0, f64::max)
            // Volume sampling on a 2r grid: one particle per (2r)³, plus the surface layer.
            / (2.0 * r).powi(3)
            * 1.2
    };
    // No more fluid than fills the container.
    let fluid_max = fluid_max.min(x * y * z / (2.0 * r).powi(3));
    let total_max = boundary_max as f64 + fluid_max;
    if total_max > a.particles_max as f64 {
        return Err(format!(
            "a scene can have up to about {} particles ({boundary_max} boundary at the \
             largest container, {} fluid), more than --particles-max {}; use smaller \
             --container-x/-y/-z or --scale, fewer --bodies, a larger --particle-radius, \
             or raise --particles-max",
            total_max.round(),
            fluid_max.round(),
            a.particles_max
        ));
    }

    // CFL stability: h ≤ 0.4·(2r)/v_max (SPlisHSPlasH's CFL with factor 1), v_max the
    // fastest initial speed plus a free fall over the tallest container.
    let (vxz, vy) = (
        a.velocity_xz.0.abs().max(a.velocity_xz.1.abs()),
        a.velocity_y.0.abs().max(a.velocity_y.1.abs()),
    );
    let g = DfsphConfig::default().gravity.length() as f64;
    let v_max = (2.0 * vxz * vxz + vy * vy).sqrt() + (2.0 * g * y).sqrt();
    let limit = 0.4 * 2.0 * r / v_max;
    if a.time_step as f64 > limit {
        let msg = format!(
            "--time-step {} s is above the CFL stability limit 0.4·2r/v_max = {limit:.5} s \
             (r = {r} m, v_max ≈ {v_max:.2} m/s: initial speed plus a fall of {y} m)",
            a.time_step
        );
        if a.cfl {
            eprintln!("warning: {msg}; --cfl shrinks the steps after the first, which runs at it");
        } else {
            return Err(format!("{msg}; use a smaller --time-step or --cfl"));
        }
    }
    Ok(())
}

fn shape_volume(s: &BodyShape) -> f64 {
    s.volume_bound()
}

/// Checks a generated scene against the issue's bad-input rules: a closed container,
/// every body inside it and clear of the walls, and the particle limit.
fn check_scene(s: &GeneratedScene, particles_max: usize) -> Result<(), String> {
    let closed = s.container.closedness();
    if !closed.is_closed() {
        return Err(format!(
            "the container is not closed ({} open, {} non-manifold, {} misoriented edges)",
            closed.boundary_edges, closed.nonmanifold_edges, closed.misoriented_edges
        ));
    }
    let r = s.particle_radius;
    let walls = PointGrid::new(&s.boundary.positions, 2.0 * r);
    for (b, body) in s.bodies.iter().enumerate() {
        for (i, p) in body.particles.positions.iter().enumerate() {
            let q = DVec3::from_array(p.map(f64::from));
            if s.container.winding_number(q) < 0.5 {
                return Err(format!(
                    "fluid body {b}: particle {i} at {p:?} lies outside the container"
                ));
            }
            // 2r is what DFSPH survives (see lf_scene::generator); the 0.1% absorbs f32
            // rounding of points the generator placed exactly at the gap.
            if let Some(d) = walls.nearest_within(q, 2.0 * r * 0.999) {
                return Err(format!(
                    "fluid body {b}: particle {i} at {p:?} overlaps the container wall \
                     ({d:.4} m from a wall particle, less than 2r = {} m)",
                    2.0 * r
                ));
            }
        }
    }
    let fluid: usize = s.bodies.iter().map(|b| b.particles.len()).sum();
    let total = fluid + s.boundary.len();
    if total > particles_max {
        return Err(format!(
            "{total} particles ({fluid} fluid, {} boundary) exceed --particles-max {particles_max}",
            s.boundary.len()
        ));
    }
    Ok(())
}

/// Uniform grid over points with cells `cell` wide, for "any point within d ≤ cell".
struct PointGrid {
    cell: f64,
    cells: std::collections::HashMap<[i64; 3], Vec<DVec3>>,
}

impl PointGrid {
    fn new(points: &[[f32; 3]], cell: f64) -> Self {
        let mut cells: std::collections::HashMap<[i64; 3], Vec<DVec3>> = Default::default();
        for p in points {
            let q = DVec3::from_array(p.map(f64::from));
            cells.entry(Self::key(q, cell)).or_default().push(q);
        }
        PointGrid { cell, cells }
    }

    fn key(q: DVec3, cell: f64) -> [i64; 3] {
        (q / cell).floor().as_i64vec3().to_array()
    }

    /// The distance to some point closer than `d` (d ≤ cell), if any.
    fn nearest_within(&self, q: DVec3, d: f64) -> Option<f64> {
        let k = Self::key(q, self.cell);
        let mut best: Option<f64> = None;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(pts) = self.cells.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) else {
                        continue;
                    };
                    for p in pts {
                        let dist = p.distance(q);
                        if dist < d && best.is_none_or(|b| dist < b) {
                            best = Some(dist);
                        }
                    }
                }
            }
        }
        best
    }
}

/// Fluid positions and velocities.
type State = (Vec<[f32; 3]>, Vec<[f32; 3]>);

/// A DFSPH that `generate` can drive: the CPU reference or (later) the GPU solver, with
/// the same step semantics (`lf_sph::Solver::step`).
trait GroundTruth {
    fn step(&mut self) -> Result<StepStats, String>;
    /// Positions and velocities now (a readback on the GPU).
    fn state(&mut self) -> Result<State, String>;
    fn describe(&self) -> String;
}

struct CpuSolver(Solver);

impl GroundTruth for CpuSolver {
    fn step(&mut self) -> Result<StepStats, String> {
        Ok(self.0.step())
    }

    fn state(&mut self) -> Result<State, String> {
        let arr = |v: &[Vec3]| v.iter().map(|p| p.to_array()).collect();
        Ok((arr(self.0.positions()), arr(self.0.velocities())))
    }

    fn describe(&self) -> String {
        "cpu (lf_sph::Solver, reference)".into()
    }
}

struct GpuGroundTruth<'g>(GpuSolver<'g>, &'g Gpu);

impl GroundTruth for GpuGroundTruth<'_> {
    fn step(&mut self) -> Result<StepStats, String> {
        self.0.step().map_err(|e| e.to_string())
    }

    fn state(&mut self) -> Result<State, String> {
        let arr = |v: Vec<Vec3>| v.iter().map(|p| p.to_array()).collect();
        Ok((arr(self.0.positions()), arr(self.0.velocities())))
    }

    fn describe(&self) -> String {
        format!("gpu (lf_sph::GpuSolver) on {}", self.1.describe())
    }
}

/// The solver `--solver` names; `gpu` is the adapter opened for `--solver gpu`. The CPU
/// solver gets `threads` (the same bits on any count).
fn make_solver<'g>(
    gpu: Option<&'g Gpu>,
    cfg: DfsphConfig,
    boundary: Vec<Vec3>,
    x: Vec<Vec3>,
    v: Vec<Vec3>,
    threads: usize,
) -> Result<Box<dyn GroundTruth + 'g>, String> {
    Ok(match gpu {
        None => {
            let mut s = Solver::new(cfg, boundary, x, v);
            s.set_threads(threads);
            Box::new(CpuSolver(s))
        }
        Some(g) => Box::new(GpuGroundTruth(
            GpuSolver::new(g, cfg, &boundary, &x, &v).map_err(|e| e.to_string())?,
            g,
        )),
    })
}

/// One scene of the plan.
struct Job {
    index: u64,
    seed: u64,
    split: &'static str,
}

impl Job {
    fn name(&self) -> String {
        format!("scene_{:05}", self.index)
    }
}

/// Why a scene's simulation stopped before its last frame.
struct Failure {
    /// The frame that could not be produced.
    frame: u64,
    message: String,
}

pub fn run(adapter: Option<&str>, a: Args) -> CliResult {
    let gen_cfg = a.generator();
    check_args(&a, &gen_cfg)?;
    let sph = a.solver_config();
    // Opened before anything is written, so a missing adapter leaves no directory.
    let gpu = match a.solver {
        SolverKind::Gpu => Some(open_gpu(adapter)?),
        SolverKind::Cpu => {
            eprintln!("adapter: none (--solver cpu runs the CPU reference DFSPH)");
            None
        }
    };
    let settings = settings_json(&a, &gen_cfg, &sph);
    let validation = a.validation_count();
    let plan: Vec<Job> = (0..a.scenes)
        .map(|i| Job {
            index: i,
            seed: a.seed + i,
            split: if i >= a.scenes - validation {
                "valid"
            } else {
                "train"
            },
        })
        .collect();

    let dir = &a.out;
    if dir.exists() && !dir.is_dir() {
        return Err(format!(
            "{}: --out exists and is not a directory",
            dir.display()
        ));
    }
    let manifest_path = dir.join("dataset.json");
    if manifest_path.exists() {
        let old: Value = std::fs::read_to_string(&manifest_path)
            .map_err(|e| format!("{}: {e}", manifest_path.display()))
            .and_then(|t| {
                serde_json::from_str(&t).map_err(|e| format!("{}: {e}", manifest_path.display()))
            })?;
        let old_settings = old.get("settings").cloned().unwrap_or(Value::Null);
        if let Some((field, was, now)) = first_difference(&old_settings, &settings, "settings") {
            return Err(format!(
                "{}: field `{field}` is {was}, this run asks for {now}; resume with the \
                 same settings or use another --out",
                manifest_path.display()
            ));
        }
    }
    for sub in ["train", "valid", "failed", "scenes"] {
        let d = dir.join(sub);
        std::fs::create_dir_all(&d).map_err(|e| format!("{}: {e}", d.display()))?;
        remove_stale_temporaries(&d);
    }
    remove_stale_temporaries(dir);
    write_manifest(&manifest_path, &a, &settings, &plan)?;

    let scene_file = |j: &Job| dir.join(j.split).join(format!("{}.mcap", j.name()));
    let failed_file = |j: &Job| dir.join("failed").join(format!("{}.mcap", j.name()));
    let mut todo = Vec::new();
    let (mut done, mut failed_before) = (0, Vec::new());
    for j in &plan {
        if scene_file(j).exists() {
            done += 1;
        } else if failed_file(j).exists() {
            failed_before.push(failed_file(j));
        } else {
            todo.push(j);
        }
    }
    let frames = a.frame_periods() + 1;
    eprintln!(
        "generate: {} scenes ({} train, {validation} valid) × {} s = {frames} frames each at {} fps; \
         solver {}; {} to do, {done} done{}",
        a.scenes,
        a.scenes - validation,
        a.seconds,
        a.fps,
        match a.solver {
            SolverKind::Cpu => "cpu",
            SolverKind::Gpu => "gpu",
        },
        todo.len(),
        if failed_before.is_empty() {
            String::new()
        } else {
            format!(", {} failed before (skipped)", failed_before.len())
        }
    );
    for f in &failed_before {
        eprintln!(
            "skipping {}: it failed in an earlier run (delete it to retry)",
            f.display()
        );
    }

    let bar = ProgressBar::new(todo.len() as u64 * frames).with_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} frames {msg} [{elapsed_precise} < {eta_precise}]",
        )
        .expect("valid template"),
    );
    let stop = AtomicBool::new(false);
    let failed_now = Mutex::new(Vec::new());
    let first_error: Mutex<Option<String>> = Mutex::new(None);
    let run_one = |j: &Job| -> Result<(), String> {
        bar.set_message(format!("{} (seed {})", j.name(), j.seed));
        let start = Instant::now();
        let scene = match generate_scene(&gen_cfg, j.seed) {
            Ok(scene) => scene,
            // An unplaceable draw is one scene's failure: with --keep-going, go on.
            Err(e) if a.keep_going => {
                failed_now.lock().expect("no panics").push(j.name());
                bar.suspend(|| eprintln!("failed: {} (seed {}): {e}", j.name(), j.seed));
                bar.inc(frames);
                return Ok(());
            }
            Err(e) => return Err(format!("{} (seed {}): {e}", j.name(), j.seed)),
        };
        check_scene(&scene, a.particles_max)
            .map_err(|e| format!("{} (seed {}): {e}", j.name(), j.seed))?;
        scene
            .write(dir.join("scenes").join(j.name()))
            .map_err(|e| e.to_string())?;
        let fluid_n = scene.fluid().len();
        let paths = (scene_file(j), failed_file(j));
        let (ended, stats) = simulate(
            &a,
            &scene_solver_config(&sph, &scene),
            &settings,
            j,
            &scene,
            &paths,
            gpu.as_ref(),
            &bar,
            &stop,
        )?;
        let secs = start.elapsed().as_secs_f64();
        match ended {
            // suspend, not println: println prints nothing when the bar is hidden (no TTY).
            Ended::Complete => bar.suspend(|| {
                eprintln!(
                    "{}/{}.mcap: seed {}, {fluid_n} fluid, {} boundary particles, {frames} \
                     frames, {secs:.2} s; {}",
                    j.split,
                    j.name(),
                    j.seed,
                    scene.boundary.len(),
                    stats.summary()
                )
            }),
            // Another scene failed: this one's temporary is gone, a rerun redoes it.
            Ended::Stopped => {}
            Ended::Failed(f) => {
                let what = format!(
                    "{} (seed {}), frame {}: {}; frames 0-{} are kept in {}",
                    j.name(),
                    j.seed,
                    f.frame,
                    f.message,
                    f.frame - 1,
                    paths.1.display()
                );
                failed_now.lock().expect("no panics").push(j.name());
                if !a.keep_going {
                    return Err(format!(
                        "{what}; stopped (a rerun skips this scene and goes on with the \
                         others; --keep-going does not stop)"
                    ));
                }
                bar.suspend(|| eprintln!("failed: {what}"));
                // The frames it did not get still count as done for the bar.
                bar.inc(frames - f.frame);
            }
        }
        Ok(())
    };
    // Scenes are independent: --jobs workers take them from one queue.
    let queue = Mutex::new(todo.into_iter());
    let worker = || {
        while !stop.load(Ordering::Relaxed) {
            let Some(j) = queue.lock().expect("no panics").next() else {
                break;
            };
            if let Err(e) = run_one(j) {
                stop.store(true, Ordering::Relaxed);
                first_error.lock().expect("no panics").get_or_insert(e);
            }
        }
    };
    std::thread::scope(|s| {
        for _ in 1..a.jobs {
            s.spawn(worker);
        }
        worker();
    });
    if let Some(e) = first_error.into_inner().expect("no panics") {
        bar.abandon();
        return Err(e);
    }
    let failed_now = failed_now.into_inner().expect("no panics");
    bar.finish_and_clear();
    let complete = plan.iter().filter(|j| scene_file(j).exists()).count();
    let failed = failed_before.len() + failed_now.len();
    eprintln!(
        "wrote {} ({complete} scenes complete{})",
        dir.display(),
        if failed == 0 {
            String::new()
        } else {
            format!(", {failed} failed, in failed/")
        }
    );
    if !failed_now.is_empty() {
        return Err(format!(
            "{} scenes failed in this run ({}); see the `failed:` lines above",
            failed_now.len(),
            failed_now.join(", ")
        ));
    }
    Ok(())
}

/// How a scene's simulation ended.
enum Ended {
    /// All frames written to the scene's path.
    Complete,
    /// The solver failed; the frames before it went to the failed path.
    Failed(Failure),
    /// `stop` was raised (another scene failed): nothing written.
    Stopped,
}

/// Runs one scene and writes its file to `paths.0`, or on a solver failure the frames so
/// far to `paths.1`.
#[allow(clippy::too_many_arguments)]
fn simulate(
    a: &Args,
    sph: &DfsphConfig,
    settings: &Value,
    job: &Job,
    scene: &GeneratedScene,
    (path, failed_path): &(PathBuf, PathBuf),
    gpu: Option<&Gpu>,
    bar: &ProgressBar,
    stop: &AtomicBool,
) -> Result<(Ended, RunStats), String> {
    let fluid = scene.fluid();
    let v3 = |v: &[[f32; 3]]| v.iter().map(|&p| Vec3::from_array(p)).collect::<Vec<_>>();
    // The solver samples its own wall particles (as SPlisHSPlasH does); at
    // SOLVER_BOUNDARY_SAMPLING 1 they are the network's points, so reuse them.
    let solver_boundary = if lf_sph::boundary::SOLVER_BOUNDARY_SAMPLING == 1.0 {
        v3(&scene.boundary.positions)
    } else {
        // Every wall: the container and the obstacles, seeded as the scene samples them.
        (scene.wall_meshes().iter().enumerate())
            .flat_map(|(i, m)| {
                lf_sph::sample_boundary(m, sph.particle_radius, derive_seed(scene.seed, i as u64))
            })
            .collect()
    };
    let solver_boundary_n = solver_boundary.len();
    let mut solver = make_solver(
        gpu,
        sph.clone(),
        solver_boundary,
        v3(&fluid.positions),
        v3(&fluid.velocities),
        // --jobs scenes at once share the cores.
        (lf_sph::par::default_threads() / a.jobs).max(1),
    )?;
    let source = DatasetSource {
        format: "lfluids-generate".into(),
        files: vec![],
        fps: a.fps,
    };
    // Frames stream to a temporary beside `path`; on failure the same file is finished
    // with the failure in its metadata and moved to `failed_path` instead.
    let mut out = DatasetWriter::create(
        path,
        source,
        Some((&scene.boundary.positions, &scene.boundary.normals)),
    )
    .map_err(|e| e.to_string())?;
    out.write_frame(0, &fluid.positions, &fluid.velocities)
        .map_err(|e| e.to_string())?;
    bar.inc(1);

    let (cmin, cmax) = scene.container.bounds();
    let margin = ESCAPE_RADII * scene.particle_radius;
    let (lo, hi) = (cmin - margin, cmax + margin);
    let min_step = sph.cfl.map_or(sph.time_step, |c| c.min_time_step) as f64;
    let mut stats = RunStats::default();
    let mut t = 0.0f64;
    let mut failure = None;
    'frames: for k in 1..=a.frame_periods() {
        if stop.load(Ordering::Relaxed) {
            // Dropping the writer deletes its temporary.
            return Ok((Ended::Stopped, stats));
        }
        let t_frame = k as f64 / a.fps;
        // SPlisHSPlasH exports the first state at t ≥ k/fps; half the least step absorbs
        // the rounding of summed f32 steps.
        while t + 0.5 * min_step < t_frame {
            // A step that cannot run (a GPU error) is a failure too: keep the frames so far.
            let s = match solver.step() {
                Ok(s) => s,
                Err(e) => {
                    failure = Some(Failure {
                        frame: k,
                        message: format!("DFSPH step {} failed: {e}", stats.steps + 1),
                    });
                    break 'frames;
                }
            };
            t += s.time_step as f64;
            stats.add(&s);
            if !s.converged() {
                stats.unconverged_run += 1;
                if stats.unconverged_run >= a.max_unconverged_steps {
                    failure = Some(Failure {
                        frame: k,
                        message: format!(
                            "DFSPH did not converge for {} steps in a row (step {}: {})",
                            stats.unconverged_run,
                            stats.steps,
                            describe_solve(&s)
                        ),
                    });
                    break 'frames;
                }
            } else {
                stats.unconverged_run = 0;
            }
        }
        let (x, v) = match solver.state() {
            Ok(state) => state,
            Err(e) => {
                failure = Some(Failure {
                    frame: k,
                    message: format!("reading the solver state failed: {e}"),
                });
                break;
            }
        };
        if let Some(i) = x
            .iter()
            .chain(&v)
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            failure = Some(Failure {
                frame: k,
                message: format!(
                    "DFSPH diverged: particle {} has a non-finite position or velocity",
                    i % x.len().max(1)
                ),
            });
            break;
        }
        let outside = |p: &[f32; 3]| {
            let q = DVec3::from_array(p.map(f64::from));
            q.cmplt(lo).any() || q.cmpgt(hi).any()
        };
        if let Some(i) = x.iter().position(outside) {
            failure = Some(Failure {
                frame: k,
                message: format!(
                    "DFSPH failed: {} fluid particles went through the container wall \
                     (more than {margin} m outside it; first: particle {i} at {:?})",
                    x.iter().filter(|p| outside(p)).count(),
                    x[i]
                ),
            });
            break;
        }
        out.write_frame(k as i64, &x, &v)
            .map_err(|e| e.to_string())?;
        bar.inc(1);
    }

    let mut meta = BTreeMap::from([
        ("generator".to_string(), "lf generate".to_string()),
        (
            "engine".to_string(),
            format!("lfluids {}", env!("CARGO_PKG_VERSION")),
        ),
        ("seed".to_string(), job.seed.to_string()),
        ("scene_index".to_string(), job.index.to_string()),
        ("split".to_string(), job.split.to_string()),
        ("seconds".to_string(), a.seconds.to_string()),
        ("solver_kind".to_string(), solver.describe()),
        (
            "solver_boundary_point_count".to_string(),
            solver_boundary_n.to_string(),
        ),
        ("scene".to_string(), scene_json(scene).to_string()),
        ("settings".to_string(), settings.to_string()),
        ("solver_stats".to_string(), stats.json().to_string()),
    ]);
    match failure {
        None => {
            meta.insert("status".into(), "complete".into());
            out.finish(meta).map_err(|e| e.to_string())?;
            Ok((Ended::Complete, stats))
        }
        Some(f) => {
            meta.insert("status".into(), "failed".into());
            meta.insert("failed_at_frame".into(), f.frame.to_string());
            meta.insert("error".into(), f.message.clone());
            out.finish_at(failed_path, meta)
                .map_err(|e| e.to_string())?;
            Ok((Ended::Failed(f), stats))
        }
    }
}

fn describe_solve(s: &StepStats) -> String {
    let mut parts = vec![format!(
        "pressure: {} iterations, average density error {:.3e} kg/m³, bound {:.3e}",
        // + 0.0 prints a zero sum as 0, not -0.
        s.pressure.iterations,
        s.pressure.avg_error + 0.0,
        s.pressure.eta
    )];
    if let Some(d) = s.divergence {
        parts.push(format!(
            "divergence: {} iterations, error {:.3e} kg/(m³·s), bound {:.3e}",
            d.iterations,
            d.avg_error + 0.0,
            d.eta
        ));
    }
    parts.join("; ")
}

/// Iteration counts over a scene, kept in its metadata.
#[derive(Default)]
struct RunStats {
    steps: u64,
    unconverged: u64,
    unconverged_run: u32,
    pressure_iterations: u64,
    pressure_max: u32,
    divergence_iterations: u64,
    divergence_max: u32,
}

impl RunStats {
    fn add(&mut self, s: &StepStats) {
        self.steps += 1;
        self.unconverged += u64::from(!s.converged());
        self.pressure_iterations += u64::from(s.pressure.iterations);
        self.pressure_max = self.pressure_max.max(s.pressure.iterations);
        if let Some(d) = s.divergence {
            self.divergence_iterations += u64::from(d.iterations);
            self.divergence_max = self.divergence_max.max(d.iterations);
        }
    }

    fn summary(&self) -> String {
        format!(
            "{} steps, pressure iterations mean {:.1} max {}, divergence mean {:.1} max {}, \
             {} unconverged",
            self.steps,
            self.pressure_iterations as f64 / self.steps.max(1) as f64,
            self.pressure_max,
            self.divergence_iterations as f64 / self.steps.max(1) as f64,
            self.divergence_max,
            self.unconverged
        )
    }

    fn json(&self) -> Value {
        let mean = |n: u64| n as f64 / self.steps.max(1) as f64;
        json!({
            "steps": self.steps,
            "unconverged_steps": self.unconverged,
            "pressure_iterations_mean": mean(self.pressure_iterations),
            "pressure_iterations_max": self.pressure_max,
            "divergence_iterations_mean": mean(self.divergence_iterations),
            "divergence_iterations_max": self.divergence_max,
        })
    }
}

fn scene_json(s: &GeneratedScene) -> Value {
    let (lo, hi) = s.container.bounds();
    let container = match s.container_shape {
        lf_scene::ContainerShape::Box => json!({ "min": lo.to_array(), "max": hi.to_array() }),
        _ => s.container_json(),
    };
    let mut v = json!({
        "seed": s.seed,
        "particle_radius": s.particle_radius,
        "container": container,
        "bodies": s.bodies.iter().map(|b| json!({
            "shape": format!("{:?}", b.shape),
            "shape_seed": b.shape_seed,
            "scale": b.scale,
            "axis": b.axis.to_array(),
            "angle": b.angle,
            "translation": b.translation,
            "velocity": b.velocity,
            "particles": b.particles.len(),
        })).collect::<Vec<_>>(),
    });
    // Only when present.
    if !s.obstacles.is_empty() {
        v["obstacles"] = json!(
            s.obstacles
                .iter()
                .map(|o| json!({
                    "shape": format!("{:?}", o.shape),
                    "shape_seed": o.shape_seed,
                    "scale": o.scale,
                    "axis": o.axis.to_array(),
                    "angle": o.angle,
                    "translation": o.translation,
                    "boundary_points": o.boundary.len(),
                }))
                .collect::<Vec<_>>()
        );
    }
    if let Some(nu) = s.viscosity {
        v["viscosity"] = json!(nu);
    }
    if let Some(rho) = s.density {
        v["density"] = json!(rho);
    }
    v
}

fn write_manifest(path: &Path, a: &Args, settings: &Value, plan: &[Job]) -> CliResult {
    let list = |split: &str| -> Vec<Value> {
        plan.iter()
            .filter(|j| j.split == split)
            .map(|j| {
                json!({
                    "index": j.index,
                    "seed": j.seed,
                    "file": format!("{}/{}.mcap", j.split, j.name()),
                    "scene": format!("scenes/{}/scene.json", j.name()),
                })
            })
            .collect()
    };
    let manifest = json!({
        "format": "lfluids-dataset 1",
        "about": "one MCAP file per scene in the lf_data dataset layout: /fluid x,y,z,vx,vy,vz \
                  per frame at k/fps s (frame 0 = initial state), /boundary x,y,z,nx,ny,nz at 0 s, \
                  metadata lfluids.dataset; a scene is complete when its file exists; failed/ \
                  holds scenes whose solver failed, with the frames before the failure",
        "settings": settings,
        "solver_kind": match a.solver { SolverKind::Cpu => "cpu", SolverKind::Gpu => "gpu" },
        "engine": format!("lfluids {}", env!("CARGO_PKG_VERSION")),
        "train": list("train"),
        "valid": list("valid"),
    });
    let text = serde_json::to_string_pretty(&manifest).expect("plain JSON") + "\n";
    let mut f = lf_data::atomic::AtomicFile::create(path).map_err(|e| e.to_string())?;
    std::io::Write::write_all(&mut f, text.as_bytes())
        .map_err(|e| format!("{}: {e}", path.display()))?;
    f.commit().map_err(|e| e.to_string())
}

/// Deletes `.scene_*.mcap.tmp-<pid>-<n>` and `.dataset.json.tmp-...` files (AtomicFile's
/// temporaries) of processes that no longer run: what a killed run leaves. Live ones
/// belong to a concurrent run.
fn remove_stale_temporaries(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some((target, tail)) = name
            .strip_prefix('.')
            .and_then(|rest| rest.split_once(".tmp-"))
        else {
            continue;
        };
        let ours =
            target == "dataset.json" || (target.starts_with("scene_") && target.ends_with(".mcap"));
        let pid = tail.split('-').next().and_then(|p| p.parse::<u32>().ok());
        let alive = pid
            .is_some_and(|p| p == std::process::id() || Path::new(&format!("/proc/{p}")).exists());
        if ours && pid.is_some() && !alive {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> GeneratedScene {
        let cfg = GeneratorConfig {
            container_size: [(0.6, 0.8); 3],
            bodies: (1, 1),
            scale: (0.6, 0.8),
            ..GeneratorConfig::default()
        };
        generate_scene(&cfg, 0).unwrap()
    }

    fn shift(s: &mut GeneratedScene, d: [f32; 3]) {
        for p in &mut s.bodies[0].particles.positions {
            *p = [p[0] + d[0], p[1] + d[1], p[2] + d[2]];
        }
    }

    #[test]
    fn a_generated_scene_passes() {
        check_scene(&small(), DEFAULT_PARTICLES_MAX).unwrap();
    }

    #[test]
    fn fluid_on_a_wall_is_refused_naming_the_body() {
        let mut s = small();
        // Lowest particle one radius above the floor (y = 0): inside, but on the wall.
        let r = s.particle_radius as f32;
        let min_y = (s.bodies[0].particles.positions.iter())
            .map(|p| p[1])
            .fold(f32::INFINITY, f32::min);
        shift(&mut s, [0.0, r - min_y, 0.0]);
        let e = check_scene(&s, DEFAULT_PARTICLES_MAX).unwrap_err();
        assert!(
            e.contains("fluid body 0") && e.contains("overlaps the container wall"),
            "{e}"
        );
    }

    #[test]
    fn fluid_outside_the_container_is_refused() {
        let mut s = small();
        shift(&mut s, [5.0, 0.0, 0.0]);
        let e = check_scene(&s, DEFAULT_PARTICLES_MAX).unwrap_err();
        assert!(
            e.contains("fluid body 0") && e.contains("outside the container"),
            "{e}"
        );
    }

    #[test]
    fn an_open_container_is_refused() {
        let mut s = small();
        s.container.triangles.pop();
        let e = check_scene(&s, DEFAULT_PARTICLES_MAX).unwrap_err();
        assert!(e.contains("container is not closed"), "{e}");
    }

    #[test]
    fn the_particle_limit_counts_fluid_and_boundary() {
        let s = small();
        let n = s.fluid().len() + s.boundary.len();
        check_scene(&s, n).unwrap();
        let e = check_scene(&s, n - 1).unwrap_err();
        assert!(
            e.contains(&format!("exceed --particles-max {}", n - 1)),
            "{e}"
        );
    }

    #[test]
    fn settings_differences_name_the_field() {
        let a = json!({"x": 1, "g": {"y": [1, 2]}});
        let b = json!({"x": 1, "g": {"y": [1, 3]}});
        let d = first_difference(&a, &b, "settings").unwrap();
        assert_eq!(d, ("settings.g.y".into(), "[1,2]".into(), "[1,3]".into()));
        assert!(first_difference(&a, &a, "").is_none());
    }
}
