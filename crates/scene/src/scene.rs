//! `Scene`: a scene file turned into particles the way DLF's `run_network.py` does it.
//!
//! * Walls: each OBJ is surface-sampled (`surface::sample_surface`: normals = −triangle
//!   normal), negated again if `invert_normals`, then translated (f32 add, as numpy does).
//!   All walls are concatenated in file order into one `Boundary`.
//! * Fluids: each OBJ is volume-sampled once at load (`volume::sample_volume`), translated,
//!   and given its constant velocity. A fluid is added at every frame in
//!   `range(start, stop, step)`; the example's `0, 1, 1` means "once, at frame 0".
//! * Removal: `RemovalBounds::from_boundary` (DLF's `min_y`), applied every
//!   `REMOVAL_INTERVAL` frames by the rollout loop.
//!
//! Normal direction: with faces oriented outward (a normal OBJ; DLF's `Box.obj` is), the
//! negation makes container normals point into the container, where the fluid is; that
//! is what the release's `example_scene.json` does (no `invert_normals`). An obstacle
//! standing in the fluid needs `invert_normals: true` so its normals point out of it.

use std::path::{Path, PathBuf};

use crate::error::{ErrorKind, SceneError};
use crate::json::{FluidJson, SceneJson, WallJson, parse_scene_json};
use crate::mesh::Mesh;
use crate::particles::{Boundary, Fluid, RemovalBounds};
use crate::rng::derive_seed;
use crate::surface::{boundary_particle_count, sample_surface};
use crate::volume::sample_volume_observed;

/// DLF's `PARTICLE_RADIUS`.
pub const DEFAULT_PARTICLE_RADIUS: f64 = 0.025;

/// Default particle limit of a scene (`--particles-max`): 40× the paper's scenes (≈ 10k
/// fluid + 40k boundary). Beyond it a scene is a mistake more likely than a plan, and
/// sampling it could exhaust the memory before any step.
pub const DEFAULT_PARTICLES_MAX: usize = 2_000_000;

/// Estimated particles of a scene, before sampling: scenes above this show progress.
pub const PROGRESS_PARTICLES: usize = 200_000;

/// How [`Scene::load_with`] samples a scene.
pub struct LoadOptions<'a> {
    /// Refuse (before sampling) a scene estimated to exceed this many particles: each
    /// wall's DLF count from its area, each fluid's volume / (2r)³ once.
    pub particles_max: usize,
    /// Told `(estimated particles sampled so far, estimated total)` as sampling goes, for
    /// a progress bar; called only for scenes above [`PROGRESS_PARTICLES`].
    pub progress: Option<&'a mut dyn FnMut(usize, usize)>,
}

impl Default for LoadOptions<'_> {
    fn default() -> Self {
        Self {
            particles_max: DEFAULT_PARTICLES_MAX,
            progress: None,
        }
    }
}

/// One wall entry, loaded and sampled.
#[derive(Clone, Debug)]
pub struct Wall {
    /// The mesh path as written in the scene, and as resolved against the scene's directory.
    pub path: String,
    pub resolved_path: PathBuf,
    pub translation: [f32; 3],
    pub invert_normals: bool,
    /// The mesh as loaded (untranslated).
    pub mesh: Mesh,
    /// This wall's boundary particles: translated, normals final.
    pub particles: Boundary,
}

/// One fluid entry, loaded and sampled.
#[derive(Clone, Debug)]
pub struct FluidBody {
    pub path: String,
    pub resolved_path: PathBuf,
    pub translation: [f32; 3],
    pub velocity: [f32; 3],
    pub start: u32,
    pub stop: u32,
    pub step: u32,
    /// The particles added at each emission: translated, with `velocity`.
    pub particles: Fluid,
}

impl FluidBody {
    /// Whether `frame` is in Python's `range(start, stop, step)`.
    pub fn emits_at(&self, frame: u32) -> bool {
        frame >= self.start && frame < self.stop && (frame - self.start).is_multiple_of(self.step)
    }

    /// The frames at which this body is added.
    pub fn emission_frames(&self) -> impl Iterator<Item = u32> + '_ {
        (self.start..self.stop).step_by(self.step as usize)
    }

    /// More than one emission: an emitter rather than an initial body.
    pub fn is_emitter(&self) -> bool {
        self.emission_frames().nth(1).is_some()
    }
}

/// A loaded scene: walls, fluid bodies and the concatenated boundary.
#[derive(Clone, Debug)]
pub struct Scene {
    /// The scene file (as given to `load`), used in messages.
    pub file: PathBuf,
    pub name: Option<String>,
    pub particle_radius: f64,
    pub seed: u64,
    pub walls: Vec<Wall>,
    pub fluids: Vec<FluidBody>,
    boundary: Boundary,
}

impl Scene {
    /// Reads, validates and samples a scene file. Mesh paths are relative to its directory.
    /// Refuses scenes above [`DEFAULT_PARTICLES_MAX`]; see [`Scene::load_with`].
    pub fn load(path: impl AsRef<Path>) -> Result<Scene, SceneError> {
        Scene::load_with(path, LoadOptions::default())
    }

    /// [`Scene::load`] with a particle limit and progress of the caller's.
    pub fn load_with(path: impl AsRef<Path>, opts: LoadOptions<'_>) -> Result<Scene, SceneError> {
        let path = path.as_ref();
        let text = crate::error::read_text(path)?;
        let base = path.parent().unwrap_or(Path::new(""));
        let json = parse_scene_json(&text, path)?;
        Scene::from_json_with(json, path, base, opts)
    }

    /// Like `load`, from text: `file` names it in messages, `base_dir` resolves mesh paths.
    pub fn from_json_str(text: &str, file: &Path, base_dir: &Path) -> Result<Scene, SceneError> {
        let json = parse_scene_json(text, file)?;
        Scene::from_json(json, file, base_dir)
    }

    /// Builds a scene from already parsed JSON.
    pub fn from_json(json: SceneJson, file: &Path, base_dir: &Path) -> Result<Scene, SceneError> {
        Scene::from_json_with(json, file, base_dir, LoadOptions::default())
    }

    /// [`Scene::from_json`] with a particle limit and progress of the caller's.
    pub fn from_json_with(
        json: SceneJson,
        file: &Path,
        base_dir: &Path,
        mut opts: LoadOptions<'_>,
    ) -> Result<Scene, SceneError> {
        let ctx = Ctx { file, base_dir };
        let particle_radius = json.particle_radius.unwrap_or(DEFAULT_PARTICLE_RADIUS);
        if !(particle_radius.is_finite() && particle_radius > 0.0) {
            return Err(ctx.invalid(
                "particle_radius",
                format!("a positive radius in m, got {particle_radius}"),
            ));
        }
        let seed = json.seed.unwrap_or(0);

        // Meshes first (cheap), then the estimate, and only then the sampling, which for
        // a mistaken scene could run for minutes and exhaust the memory.
        let wall_meshes = (json.walls.iter().enumerate())
            .map(|(i, w)| ctx.mesh(format!("walls[{i}].path"), &w.path))
            .collect::<Result<Vec<_>, _>>()?;
        let fluid_meshes = (json.fluids.iter().enumerate())
            .map(|(i, f)| ctx.mesh(format!("fluids[{i}].path"), &f.path))
            .collect::<Result<Vec<_>, _>>()?;
        let wall_counts: Vec<usize> = (wall_meshes.iter())
            .map(|(_, m)| boundary_particle_count(m.area(), particle_radius))
            .collect();
        let fluid_counts: Vec<usize> = (fluid_meshes.iter())
            .map(|(_, m)| {
                (m.signed_volume().abs() / (2.0 * particle_radius).powi(3)).round() as usize
            })
            .collect();
        let (boundary_n, fluid_n): (usize, usize) =
            (wall_counts.iter().sum(), fluid_counts.iter().sum());
        if boundary_n.saturating_add(fluid_n) > opts.particles_max {
            return Err(SceneError::new(
                file,
                None,
                ErrorKind::TooManyParticles {
                    boundary: boundary_n,
                    fluid: fluid_n,
                    max: opts.particles_max,
                },
            ));
        }
        let total = boundary_n + fluid_n;
        let mut progress = opts.progress.take().filter(|_| total > PROGRESS_PARTICLES);
        let mut report = |done: usize| {
            if let Some(p) = progress.as_mut() {
                p(done, total);
            }
        };
        let mut done = 0;
        report(done);
        let mut walls = Vec::with_capacity(json.walls.len());
        for (i, (w, (resolved, mesh))) in json.walls.iter().zip(wall_meshes).enumerate() {
            walls.push(ctx.wall(
                i,
                w,
                particle_radius,
                derive_seed(seed, i as u64),
                resolved,
                mesh,
            )?);
            done += wall_counts[i];
            report(done);
        }
        let mut fluids = Vec::with_capacity(json.fluids.len());
        for (i, (f, (resolved, mesh))) in json.fluids.iter().zip(fluid_meshes).enumerate() {
            let count = fluid_counts[i] as f64;
            let mut on_slice = |part: f64| report(done + (part * count) as usize);
            fluids.push(ctx.fluid(i, f, particle_radius, resolved, mesh, &mut on_slice)?);
            done += fluid_counts[i];
        }

        let mut boundary = Boundary::default();
        for w in &walls {
            boundary.append(&w.particles);
        }
        Ok(Scene {
            file: file.to_path_buf(),
            name: json.name,
            particle_radius,
            seed,
            walls,
            fluids,
            boundary,
        })
    }

    /// All wall particles, walls in file order.
    pub fn boundary(&self) -> &Boundary {
        &self.boundary
    }

    /// The fluid present before the first step: what `emit(0)` adds.
    pub fn initial_fluid(&self) -> Fluid {
        self.emit(0).unwrap_or_default()
    }

    /// The particles added at `frame` (every fluid whose range contains it, in file order),
    /// to be appended after the existing ones before that frame's step; `None` if none.
    pub fn emit(&self, frame: u32) -> Option<Fluid> {
        let mut out = Fluid::default();
        for f in self.fluids.iter().filter(|f| f.emits_at(frame)) {
            out.append(&f.particles);
        }
        (!out.is_empty()).then_some(out)
    }

    /// Whether any fluid is added after frame 0.
    pub fn has_emitters(&self) -> bool {
        self.fluids
            .iter()
            .any(|f| f.emission_frames().any(|t| t > 0))
    }

    /// DLF's removal threshold over this scene's boundary (`None` without walls).
    pub fn removal_bounds(&self) -> Option<RemovalBounds> {
        RemovalBounds::from_boundary(&self.boundary)
    }
}

struct Ctx<'a> {
    file: &'a Path,
    base_dir: &'a Path,
}

impl Ctx<'_> {
    fn invalid(&self, field: impl Into<String>, expected: String) -> SceneError {
        SceneError::new(
            self.file,
            Some(field.into()),
            ErrorKind::Invalid { expected },
        )
    }

    fn vec3(&self, field: String, v: [f64; 3]) -> Result<[f32; 3], SceneError> {
        let mut out = [0.0f32; 3];
        for k in 0..3 {
            let x = v[k] as f32;
            if !x.is_finite() {
                return Err(SceneError::new(
                    self.file,
                    Some(format!("{field}[{k}]")),
                    ErrorKind::NonFinite { value: v[k] },
                ));
            }
            out[k] = x;
        }
        Ok(out)
    }

    fn mesh(&self, field: String, path: &str) -> Result<(PathBuf, Mesh), SceneError> {
        let resolved = self.base_dir.join(path);
        let text = std::fs::read_to_string(&resolved).map_err(|source| {
            SceneError::new(
                self.file,
                Some(field.clone()),
                ErrorKind::Io {
                    path: path.into(),
                    source,
                },
            )
        })?;
        let mesh =
            Mesh::from_obj_str(&text, Path::new(path)).map_err(|e| e.in_scene(self.file, field))?;
        Ok((resolved, mesh))
    }

    fn wall(
        &self,
        i: usize,
        w: &WallJson,
        radius: f64,
        seed: u64,
        resolved_path: PathBuf,
        mesh: Mesh,
    ) -> Result<Wall, SceneError> {
        let translation = self.vec3(format!("walls[{i}].translation"), w.translation)?;
        let area = mesh.area();
        if boundary_particle_count(area, radius) == 0 {
            return Err(SceneError::new(
                self.file,
                Some(format!("walls[{i}].path")),
                ErrorKind::ZeroArea {
                    path: w.path.clone().into(),
                    area,
                    radius,
                },
            ));
        }
        let mut particles = sample_surface(&mesh, radius, seed);
        for p in &mut particles.positions {
            *p = add(*p, translation);
        }
        if w.invert_normals {
            for n in &mut particles.normals {
                *n = n.map(|c| -c);
            }
        }
        Ok(Wall {
            path: w.path.clone(),
            resolved_path,
            translation,
            invert_normals: w.invert_normals,
            mesh,
            particles,
        })
    }

    fn fluid(
        &self,
        i: usize,
        f: &FluidJson,
        radius: f64,
        resolved_path: PathBuf,
        mesh: Mesh,
        on_slice: &mut dyn FnMut(f64),
    ) -> Result<FluidBody, SceneError> {
        let translation = self.vec3(format!("fluids[{i}].translation"), f.translation)?;
        let velocity = self.vec3(format!("fluids[{i}].velocity"), f.velocity)?;
        if f.step == 0 {
            return Err(self.invalid(
                format!("fluids[{i}].step"),
                "a step >= 1 (frames between emissions), got 0".into(),
            ));
        }
        if f.stop <= f.start {
            return Err(self.invalid(
                format!("fluids[{i}].stop"),
                format!(
                    "stop > start so that range(start, stop, step) is not empty, got start {} stop {}",
                    f.start, f.stop
                ),
            ));
        }
        let field = format!("fluids[{i}].path");
        let local = sample_volume_observed(&mesh, radius, on_slice).map_err(|c| {
            SceneError::new(
                self.file,
                Some(field.clone()),
                ErrorKind::OpenMesh {
                    path: f.path.clone().into(),
                    boundary_edges: c.boundary_edges,
                    nonmanifold_edges: c.nonmanifold_edges,
                    misoriented_edges: c.misoriented_edges,
                },
            )
        })?;
        if local.is_empty() {
            return Err(SceneError::new(
                self.file,
                Some(field),
                ErrorKind::NoFluidParticles {
                    path: f.path.clone().into(),
                    radius,
                },
            ));
        }
        let positions: Vec<[f32; 3]> = local.iter().map(|&p| add(p, translation)).collect();
        let particles = Fluid {
            velocities: vec![velocity; positions.len()],
            positions,
        };
        Ok(FluidBody {
            path: f.path.clone(),
            resolved_path,
            translation,
            velocity,
            start: f.start,
            stop: f.stop,
            step: f.step,
            particles,
        })
    }
}

fn add(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
