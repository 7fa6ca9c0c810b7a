//! `lf render`: an MCAP rollout → PNG frames and an animated PNG, drawn by `lf-render`'s
//! point-sprite pass on the adapter; [`FrameWriter`] also serves `lf rollout --render`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use glam::Vec3;
use indicatif::{ProgressBar, ProgressStyle};
use lf_data::{BOUNDARY_TOPIC, FLUID_TOPIC, PointCloudFrame, ROLLOUT_METADATA};
use lf_gpu::Gpu;
use lf_render::{
    ApngWriter, Boundary, Camera, Image, Positions, Renderer, Settings, Style, write_png,
};

use crate::{CliResult, open_gpu};

/// The particle radius when the file does not name one: the paper's, and this project's.
const DEFAULT_RADIUS: f32 = 0.025;

fn positive(s: &str) -> Result<u32, String> {
    match s.parse::<i64>() {
        Ok(v) if v >= 1 && v <= u32::MAX as i64 => Ok(v as u32),
        Ok(v) => Err(format!("expected a positive whole number, got {v}")),
        Err(_) => Err(format!("expected a positive whole number, got `{s}`")),
    }
}

fn positive_f32(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("expected a positive number, got `{s}`")),
    }
}

fn degrees(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v > 0.0 && v < 180.0 => Ok(v),
        _ => Err(format!("expected degrees between 0 and 180, got `{s}`")),
    }
}

fn vec3(s: &str) -> Result<Vec3, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let parsed: Result<Vec<f32>, _> = parts.iter().map(|p| p.parse::<f32>()).collect();
    match parsed {
        Ok(v) if v.len() == 3 && v.iter().all(|c| c.is_finite()) => Ok(Vec3::new(v[0], v[1], v[2])),
        _ => Err(format!(
            "expected x,y,z (three numbers in metres), got `{s}`"
        )),
    }
}

/// The camera and look, shared by `lf render` and `lf rollout --render`.
#[derive(clap::Args, Clone, Debug)]
pub struct ViewArgs {
    /// Image width, pixels.
    #[arg(long, default_value_t = 640, value_parser = positive, value_name = "PIXELS")]
    pub width: u32,
    /// Image height, pixels.
    #[arg(long, default_value_t = 400, value_parser = positive, value_name = "PIXELS")]
    pub height: u32,
    /// Camera position x,y,z in metres. Default: a 3/4 view from the front right (+x, +z,
    /// above) that frames the boundary's bounding box (the fluid's when there is none).
    #[arg(long, value_parser = vec3, allow_hyphen_values = true, value_name = "X,Y,Z")]
    pub eye: Option<Vec3>,
    /// The point looked at, x,y,z in metres. Default: the framed box's centre.
    #[arg(long, value_parser = vec3, allow_hyphen_values = true, value_name = "X,Y,Z")]
    pub target: Option<Vec3>,
    /// Vertical field of view, degrees.
    #[arg(long, default_value_t = lf_render::DEFAULT_FOV_DEG, value_parser = degrees, value_name = "DEGREES")]
    pub fov: f32,
    /// Speed at the top of the colormap (blue → cyan → white), m/s.
    #[arg(long, default_value_t = 4.0, value_parser = positive_f32, value_name = "M/S")]
    pub speed_max: f32,
    /// Sphere radius of a fluid particle, m. Default: the particle radius the rollout
    /// names (its model's).
    #[arg(long, value_parser = positive_f32, value_name = "M")]
    pub radius: Option<f32>,
    /// Rendered at this many times the size in each direction and box-filtered down
    /// (smooth edges).
    #[arg(long, default_value_t = 2, value_parser = positive, value_name = "K")]
    pub supersample: u32,
}

impl ViewArgs {
    fn settings(&self, radius: f32) -> Settings {
        Settings {
            width: self.width,
            height: self.height,
            supersample: self.supersample,
            style: Style {
                speed_max: self.speed_max,
                ..Style::for_radius(self.radius.unwrap_or(radius))
            },
        }
    }

    /// The camera: the default framing of `bounds`, with `--eye`/`--target` in its place
    /// where given (an eye alone looks at the box's centre; a target alone keeps the
    /// default's direction and distance).
    fn camera(&self, bounds: (Vec3, Vec3)) -> CliResult<Camera> {
        let aspect = self.width as f32 / self.height as f32;
        let framed = Camera::framing(bounds.0, bounds.1, aspect, self.fov);
        let camera = match (self.eye, self.target) {
            (None, None) => framed,
            (eye, target) => {
                let target = target.unwrap_or(framed.target);
                let eye = eye.unwrap_or(target + (framed.eye - framed.target));
                Camera::look_at(eye, target, self.fov)
            }
        };
        camera
            .validate()
            .map_err(|e| format!("--eye/--target/--fov: {e}"))?;
        Ok(camera)
    }
}

/// Refuses an output directory that is a file; creates it.
pub fn prepare_dir(dir: &Path, flag: &str) -> CliResult {
    if dir.is_file() {
        return Err(format!(
            "{flag} {}: is a file; expected a directory for the frames",
            dir.display()
        )
        .into());
    }
    std::fs::create_dir_all(dir).map_err(|e| format!("{flag} {}: {e}", dir.display()))?;
    Ok(())
}

/// Renders frames on one device and writes each as `DIR/frame_NNNNN.png`, and to an
/// animated PNG when asked; keeps the time spent.
pub struct FrameWriter<'g> {
    renderer: Renderer<'g>,
    camera: Camera,
    dir: PathBuf,
    apng: Option<ApngWriter>,
    pub frames: usize,
    pub rendering: Duration,
    pub encoding: Duration,
}

impl<'g> FrameWriter<'g> {
    /// A writer for `dir` (the option `flag`), the boundary uploaded once; `bounds`
    /// frames the default camera. The directory is created once the camera and sizes
    /// are checked.
    pub fn new(
        gpu: &'g Gpu,
        view: &ViewArgs,
        (dir, flag): (&Path, &str),
        boundary: Boundary<'_>,
        radius: f32,
        bounds: (Vec3, Vec3),
    ) -> CliResult<Self> {
        let camera = view.camera(bounds)?;
        let settings = view.settings(radius);
        let mut renderer = Renderer::new(gpu, settings)?;
        renderer.set_boundary(boundary)?;
        prepare_dir(dir, flag)?;
        Ok(Self {
            renderer,
            camera,
            dir: dir.to_owned(),
            apng: None,
            frames: 0,
            rendering: Duration::ZERO,
            encoding: Duration::ZERO,
        })
    }

    /// Frame `index` of the rollout.
    pub fn write(
        &mut self,
        index: usize,
        positions: Positions<'_>,
        speeds: Option<&[f32]>,
    ) -> CliResult {
        let start = Instant::now();
        let image: Image = self.renderer.render(&self.camera, positions, speeds)?;
        let rendered = Instant::now();
        write_png(self.dir.join(format!("frame_{index:05}.png")), &image)?;
        if let Some(apng) = self.apng.as_mut() {
            apng.push(&image)?;
        }
        self.rendering += rendered - start;
        self.encoding += rendered.elapsed();
        self.frames += 1;
        Ok(())
    }

    /// Says how long the frames took.
    pub fn report(&self) {
        let s = self.renderer.settings();
        let per = |d: Duration| 1e3 * d.as_secs_f64() / self.frames.max(1) as f64;
        eprintln!(
            "rendered {} frames of {}×{} (supersample {}) into {}: {:.1} ms a frame rendering \
             and reading back, {:.1} ms encoding PNG",
            self.frames,
            s.width,
            s.height,
            s.supersample,
            self.dir.display(),
            per(self.rendering),
            per(self.encoding),
        );
    }

    /// Ends the animation, if any.
    pub fn finish(mut self) -> CliResult {
        if let Some(apng) = self.apng.take() {
            apng.finish()?;
        }
        self.report();
        Ok(())
    }
}

/// The frame writer of `lf rollout --render`: the scene's boundary, framed by its box (by
/// the fluid's without walls), spheres of the model's particle radius.
pub fn rollout_frames<'g>(
    gpu: &'g Gpu,
    view: &ViewArgs,
    dir: &Path,
    boundary: &lf_scene::Boundary,
    fluid: &lf_scene::Fluid,
    net: &dyn lf_sim::Network,
) -> CliResult<FrameWriter<'g>> {
    let bounds = lf_render::bounds(&boundary.positions)
        .or_else(|| lf_render::bounds(&fluid.positions))
        .unwrap_or((Vec3::splat(-0.5), Vec3::splat(0.5)));
    let walls = Boundary {
        positions: &boundary.positions,
        normals: Some(&boundary.normals),
    };
    FrameWriter::new(
        gpu,
        view,
        (dir, "--render"),
        walls,
        net.particle_radius(),
        bounds,
    )
}

#[derive(clap::Args)]
pub struct Args {
    /// The rollout (MCAP with `/fluid` point clouds, e.g. from `lf rollout`).
    #[arg(long)]
    rollout: PathBuf,
    /// Directory for the frames, `frame_NNNNN.png` by frame index (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Render every K-th frame (0, K, 2K, ...).
    #[arg(long, default_value_t = 1, value_parser = positive, value_name = "K")]
    every: u32,
    /// Also write the rendered frames as one animated PNG (APNG), played at the
    /// rollout's speed.
    #[arg(long, value_name = "FILE")]
    apng: Option<PathBuf>,
    #[command(flatten)]
    view: ViewArgs,
}

/// Speeds of a frame: its `speed` column, else the length of `vx, vy, vz`, else none.
fn frame_speeds(f: &PointCloudFrame) -> Option<Vec<f32>> {
    if let Some(s) = f.field("speed") {
        return Some(s.to_vec());
    }
    let (vx, vy, vz) = (f.field("vx")?, f.field("vy")?, f.field("vz")?);
    Some(
        (vx.iter().zip(vy).zip(vz))
            .map(|((x, y), z)| (x * x + y * y + z * z).sqrt())
            .collect(),
    )
}

/// The boundary's normals from its `nx, ny, nz` columns, when it has them.
pub fn normals(f: &PointCloudFrame) -> Option<Vec<[f32; 3]>> {
    let (x, y, z) = (f.field("nx")?, f.field("ny")?, f.field("nz")?);
    Some(
        (x.iter().zip(y).zip(z))
            .map(|((x, y), z)| [*x, *y, *z])
            .collect(),
    )
}

pub fn run(adapter: Option<&str>, a: Args) -> CliResult {
    if let Some(apng) = &a.apng {
        lf_data::atomic::check_target(apng).map_err(|e| format!("--apng: {e}"))?;
    }
    if a.out.is_file() {
        return Err(format!("--out {}: is a file; expected a directory", a.out.display()).into());
    }
    // The rollout is read (and refused) before anything is created.
    let fluid = lf_data::read_point_clouds(&a.rollout, FLUID_TOPIC)?;
    let boundary = match lf_data::read_point_clouds(&a.rollout, BOUNDARY_TOPIC) {
        Ok(mut b) => Some(b.swap_remove(0)),
        Err(e) => {
            eprintln!("note: {e}; drawing the fluid alone");
            None
        }
    };
    let settings = lf_data::read_metadata(&a.rollout)?;
    let radius = settings
        .get(ROLLOUT_METADATA)
        .and_then(|m| m.get("particle_radius"))
        .and_then(|r| r.parse::<f32>().ok());
    if radius.is_none() && a.view.radius.is_none() {
        eprintln!(
            "note: {} names no particle_radius; drawing spheres of {DEFAULT_RADIUS} m \
             (set --radius)",
            a.rollout.display()
        );
    }
    let radius = radius.unwrap_or(DEFAULT_RADIUS);
    let boundary_positions = boundary.as_ref().map_or(&[][..], |b| &b.positions[..]);
    let boundary_normals = boundary.as_ref().and_then(normals);
    let all: Vec<[f32; 3]> = fluid
        .iter()
        .flat_map(|f| f.positions.iter().copied())
        .collect();
    let bounds = lf_render::bounds(boundary_positions)
        .or_else(|| lf_render::bounds(&fluid[0].positions))
        .or_else(|| lf_render::bounds(&all))
        .unwrap_or((Vec3::splat(-0.5), Vec3::splat(0.5)));
    let picked: Vec<usize> = (0..fluid.len()).step_by(a.every as usize).collect();
    // Every refusal that needs no device before the device opens.
    a.view.camera(bounds)?;
    let largest = lf_gpu::wgpu::Limits::default().max_texture_dimension_2d;
    a.view.settings(radius).validate(largest)?;
    let gpu = open_gpu(adapter)?;
    let mut out = FrameWriter::new(
        &gpu,
        &a.view,
        (&a.out, "--out"),
        Boundary {
            positions: boundary_positions,
            normals: boundary_normals.as_deref(),
        },
        radius,
        bounds,
    )?;
    if let Some(path) = &a.apng {
        // The rollout's frame interval (its time stamps), times K.
        let dt = match fluid.as_slice() {
            [f0, f1, ..] => f1.time_s - f0.time_s,
            _ => 0.02,
        };
        let size = (a.view.width, a.view.height);
        let delay = dt * a.every as f64;
        out.apng = Some(ApngWriter::create(path, size, picked.len() as u32, delay)?);
    }
    eprintln!(
        "{}: {} of {} frames, {} boundary points",
        a.rollout.display(),
        picked.len(),
        fluid.len(),
        boundary_positions.len()
    );
    let bar = ProgressBar::new(picked.len() as u64).with_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} frames [{elapsed_precise} < {eta_precise}]",
        )
        .expect("valid template"),
    );
    for &k in &picked {
        let f = &fluid[k];
        let speeds = frame_speeds(f).filter(|s| s.len() == f.positions.len());
        out.write(k, Positions::Host(&f.positions), speeds.as_deref())
            .map_err(|e| format!("frame {k}: {e}"))?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    out.finish()?;
    if let Some(p) = &a.apng {
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}
