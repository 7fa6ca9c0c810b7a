//! Random scenes in the style of the CConv data pipeline (spec `dfsph.md` §B.5): a box
//! container of random proportions and 1–3 fluid bodies (cube, sphere, cylinder) with a
//! random scale in [0.5, 1.5], a rotation about a random axis, a random place in free space
//! and a velocity with xz ∈ U(−2,2), y ∈ U(−0.5,0.5); optionally a viscosity and a density.
//!
//! Bodies keep `gap` (default 3r) from every boundary particle and from each other:
//! DFSPH blows up when fluid starts closer than about 2r to an Akinci wall.
//!
//! Meshes are rounded through their OBJ text before sampling, so the particles here are
//! bit-identical to what `Scene::load` gives for the files `GeneratedScene::write` makes.
//! Same config and seed → same bits.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

use glam::{DQuat, DVec3};

use crate::mesh::Mesh;
use crate::particles::{Boundary, Fluid};
use crate::rng::{SplitMix64, derive_seed};
use crate::scene::DEFAULT_PARTICLE_RADIUS;
use crate::shapes;
use crate::surface::sample_surface;
use crate::volume::sample_volume;

/// A closed interval `[lo, hi]` to draw uniformly from.
pub type Range = (f64, f64);

/// The base shape of a fluid body, before the random scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BodyShape {
    Cube { edge: f64 },
    Sphere { radius: f64 },
    Cylinder { radius: f64, height: f64 },
}

impl BodyShape {
    pub fn mesh(&self) -> Mesh {
        match *self {
            BodyShape::Cube { edge } => shapes::box_mesh(DVec3::splat(edge)),
            BodyShape::Sphere { radius } => shapes::uv_sphere(radius, 24, 12),
            BodyShape::Cylinder { radius, height } => shapes::cylinder(radius, height, 24),
        }
    }

    fn name(&self) -> &'static str {
        match self {
            BodyShape::Cube { .. } => "cube",
            BodyShape::Sphere { .. } => "sphere",
            BodyShape::Cylinder { .. } => "cylinder",
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct GeneratorConfig {
    /// Container inner extents along x, y, z (m); the floor is at y = 0, x and z centred.
    pub container_size: [Range; 3],
    /// Number of fluid bodies, inclusive (the paper: 1–3).
    pub bodies: (usize, usize),
    /// Base shapes, one drawn per body.
    pub shapes: Vec<BodyShape>,
    /// Uniform scale factor applied to the base shape (the paper: 0.5–1.5).
    pub scale: Range,
    pub velocity_xz: Range,
    pub velocity_y: Range,
    /// Per-body kinematic viscosity range; `None` keeps the simulator default.
    pub viscosity: Option<Range>,
    /// Per-body rest density range (the paper: 500–2000 when varied); `None` = 1000.
    pub density: Option<Range>,
    pub particle_radius: f64,
    /// Least distance from a fluid particle to any boundary particle or to a particle of
    /// another body (m); at least 2r, see the module comment.
    pub gap: f64,
    /// Placement tries per body before giving up.
    pub max_attempts: usize,
}

impl Default for GeneratorConfig {
    fn default() -> Self {
        let r = DEFAULT_PARTICLE_RADIUS;
        GeneratorConfig {
            container_size: [(1.5, 2.5), (1.5, 2.5), (1.5, 2.5)],
            bodies: (1, 3),
            shapes: vec![
                BodyShape::Cube { edge: 0.4 },
                BodyShape::Sphere { radius: 0.25 },
                BodyShape::Cylinder {
                    radius: 0.2,
                    height: 0.4,
                },
            ],
            scale: (0.5, 1.5),
            velocity_xz: (-2.0, 2.0),
            velocity_y: (-0.5, 0.5),
            viscosity: None,
            density: None,
            particle_radius: r,
            gap: 3.0 * r,
            max_attempts: 200,
        }
    }
}

/// One placed fluid body.
#[derive(Clone, Debug, PartialEq)]
pub struct GeneratedBody {
    pub shape: BodyShape,
    pub scale: f64,
    /// Unit rotation axis and angle (rad).
    pub axis: DVec3,
    pub angle: f64,
    /// The scaled and rotated mesh, centred at the origin (what the OBJ holds).
    pub mesh: Mesh,
    pub translation: [f32; 3],
    pub velocity: [f32; 3],
    pub viscosity: Option<f64>,
    pub density: Option<f64>,
    /// Volume-sampled particles, translated, with `velocity`.
    pub particles: Fluid,
}

impl GeneratedBody {
    /// The mesh in scene coordinates.
    pub fn world_mesh(&self) -> Mesh {
        let t = DVec3::from_array(self.translation.map(f64::from));
        Mesh {
            vertices: self.mesh.vertices.iter().map(|&v| v + t).collect(),
            triangles: self.mesh.triangles.clone(),
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct GeneratedScene {
    pub seed: u64,
    pub particle_radius: f64,
    /// Closed box, faces outward, in scene coordinates (wall translation 0).
    pub container: Mesh,
    /// Container surface particles, normals pointing into the container.
    pub boundary: Boundary,
    pub bodies: Vec<GeneratedBody>,
}

/// Why a scene could not be generated or written.
#[derive(Debug)]
pub enum GenerateError {
    /// A config field is out of range.
    Config {
        field: &'static str,
        expected: String,
    },
    /// A body does not fit inside the container with `gap` clearance on some axis.
    ContainerTooSmall {
        body: usize,
        axis: char,
        body_extent: f64,
        room: f64,
    },
    /// No free place found for a body within `attempts` tries.
    NoRoom {
        body: usize,
        attempts: usize,
        particles: usize,
    },
    /// A generated mesh holds no particle at this radius.
    NoParticles { body: usize, radius: f64 },
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

impl fmt::Display for GenerateError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GenerateError::Config { field, expected } => {
                write!(f, "generator config: {field}: expected {expected}")
            }
            GenerateError::ContainerTooSmall {
                body,
                axis,
                body_extent,
                room,
            } => write!(
                f,
                "container too small: fluid body {body} spans {body_extent:.3} m along {axis} \
                 but only {room:.3} m is free there (container minus the wall gap on both sides)"
            ),
            GenerateError::NoRoom {
                body,
                attempts,
                particles,
            } => write!(
                f,
                "no free place for fluid body {body} ({particles} particles) in {attempts} \
                 attempts: the container is too crowded; use a larger container, fewer or \
                 smaller bodies, or more max_attempts"
            ),
            GenerateError::NoParticles { body, radius } => {
                write!(
                    f,
                    "fluid body {body} holds no particle at radius {radius} m"
                )
            }
            GenerateError::Io { path, source } => {
                write!(f, "cannot write {}: {source}", path.display())
            }
        }
    }
}

impl std::error::Error for GenerateError {}

fn config_err(field: &'static str, expected: impl Into<String>) -> GenerateError {
    GenerateError::Config {
        field,
        expected: expected.into(),
    }
}

fn check_range(field: &'static str, (lo, hi): Range, min: f64) -> Result<(), GenerateError> {
    if lo.is_finite() && hi.is_finite() && min <= lo && lo <= hi {
        Ok(())
    } else {
        Err(config_err(
            field,
            format!("finite lo <= hi with lo >= {min}, got ({lo}, {hi})"),
        ))
    }
}

impl GeneratorConfig {
    pub fn validate(&self) -> Result<(), GenerateError> {
        let r = self.particle_radius;
        if !(r.is_finite() && r > 0.0) {
            return Err(config_err("particle_radius", format!("> 0, got {r}")));
        }
        for (k, &range) in self.container_size.iter().enumerate() {
            let field = [
                "container_size[x]",
                "container_size[y]",
                "container_size[z]",
            ][k];
            check_range(field, range, 4.0 * r)?;
        }
        let (lo, hi) = self.bodies;
        if lo == 0 || hi < lo {
            return Err(config_err(
                "bodies",
                format!("1 <= lo <= hi, got ({lo}, {hi})"),
            ));
        }
        if self.shapes.is_empty() {
            return Err(config_err("shapes", "at least one shape"));
        }
        check_range("scale", self.scale, f64::MIN_POSITIVE)?;
        check_range("velocity_xz", self.velocity_xz, f64::MIN)?;
        check_range("velocity_y", self.velocity_y, f64::MIN)?;
        if let Some(v) = self.viscosity {
            check_range("viscosity", v, 0.0)?;
        }
        if let Some(d) = self.density {
            check_range("density", d, f64::MIN_POSITIVE)?;
        }
        // Below 2r DFSPH blows up at the first step (Akinci wall contact).
        if !(self.gap.is_finite() && self.gap >= 2.0 * r) {
            return Err(config_err(
                "gap",
                format!(
                    "at least 2 * particle_radius = {}, got {}",
                    2.0 * r,
                    self.gap
                ),
            ));
        }
        if self.max_attempts == 0 {
            return Err(config_err("max_attempts", "at least 1"));
        }
        Ok(())
    }
}

fn uniform(rng: &mut SplitMix64, (lo, hi): Range) -> f64 {
    lo + (hi - lo) * rng.next_f64()
}

/// The mesh as `Scene::load` will read it back from `to_obj` (f32 coordinates, welded).
fn through_obj(mesh: &Mesh) -> Mesh {
    Mesh::from_obj_str(&mesh.to_obj(""), Path::new("<generated>"))
        .expect("a generated mesh is valid OBJ")
}

/// A random scene: see the module comment. Fails if the config is invalid or the bodies
/// cannot be placed.
pub fn generate_scene(cfg: &GeneratorConfig, seed: u64) -> Result<GeneratedScene, GenerateError> {
    cfg.validate()?;
    let r = cfg.particle_radius;
    let mut rng = SplitMix64::new(seed);

    let size = DVec3::from_array(cfg.container_size.map(|range| uniform(&mut rng, range)));
    let lo = DVec3::new(-0.5 * size.x, 0.0, -0.5 * size.z);
    let container = through_obj(&Mesh::cuboid(lo, lo + size, crate::mesh::BoxFaces::ALL));
    // Wall 0's seed, as Scene::from_json derives it from the file's `seed`.
    let boundary = sample_surface(&container, r, derive_seed(seed, 0));

    let (nlo, nhi) = cfg.bodies;
    let count = nlo + (rng.next_u64() % (nhi - nlo + 1) as u64) as usize;
    let mut occupied = PointGrid::new(cfg.gap);
    for p in &boundary.positions {
        occupied.insert(*p);
    }
    let (cmin, cmax) = container.bounds();

    let mut bodies = Vec::with_capacity(count);
    for body in 0..count {
        let shape = cfg.shapes[(rng.next_u64() % cfg.shapes.len() as u64) as usize];
        let scale = uniform(&mut rng, cfg.scale);
        let axis = random_unit(&mut rng);
        let angle = uniform(&mut rng, (0.0, std::f64::consts::TAU));
        let rot = DQuat::from_axis_angle(axis, angle);
        let base = shape.mesh();
        let mesh = through_obj(&Mesh {
            vertices: base.vertices.iter().map(|&v| rot * (v * scale)).collect(),
            triangles: base.triangles,
        });
        let local = sample_volume(&mesh, r).expect("generated meshes are closed");
        if local.is_empty() {
            return Err(GenerateError::NoParticles { body, radius: r });
        }
        let velocity = [
            uniform(&mut rng, cfg.velocity_xz),
            uniform(&mut rng, cfg.velocity_y),
            uniform(&mut rng, cfg.velocity_xz),
        ]
        .map(|v| v as f32);
        let viscosity = cfg.viscosity.map(|range| uniform(&mut rng, range));
        let density = cfg.density.map(|range| uniform(&mut rng, range));

        let translation = place(
            &local,
            &container,
            (cmin, cmax),
            &occupied,
            cfg,
            body,
            &mut rng,
        )?;
        let positions: Vec<[f32; 3]> = local.iter().map(|&p| add(p, translation)).collect();
        for p in &positions {
            occupied.insert(*p);
        }
        bodies.push(GeneratedBody {
            shape,
            scale,
            axis,
            angle,
            mesh,
            translation,
            velocity,
            viscosity,
            density,
            particles: Fluid {
                velocities: vec![velocity; positions.len()],
                positions,
            },
        });
    }
    Ok(GeneratedScene {
        seed,
        particle_radius: r,
        container,
        boundary,
        bodies,
    })
}

/// Rejection sampling of a translation for `local` (particles relative to the body's
/// centre): every particle inside the container and at least `gap` from all occupied points.
fn place(
    local: &[[f32; 3]],
    container: &Mesh,
    (cmin, cmax): (DVec3, DVec3),
    occupied: &PointGrid,
    cfg: &GeneratorConfig,
    body: usize,
    rng: &mut SplitMix64,
) -> Result<[f32; 3], GenerateError> {
    let (plo, phi) = local.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(lo, hi), p| {
            let v = DVec3::from_array(p.map(f64::from));
            (lo.min(v), hi.max(v))
        },
    );
    // Translations that keep the particle bounds `gap` inside the container's bounds.
    let (tlo, thi) = (cmin + cfg.gap - plo, cmax - cfg.gap - phi);
    for (k, axis) in ['x', 'y', 'z'].into_iter().enumerate() {
        if tlo[k] > thi[k] {
            return Err(GenerateError::ContainerTooSmall {
                body,
                axis,
                body_extent: phi[k] - plo[k],
                room: cmax[k] - cmin[k] - 2.0 * cfg.gap,
            });
        }
    }
    for _ in 0..cfg.max_attempts {
        let t = [0, 1, 2].map(|k| uniform(rng, (tlo[k], thi[k])) as f32);
        let free = local.iter().all(|&p| {
            let q = add(p, t);
            !occupied.any_within(q, cfg.gap)
                && container.winding_number(DVec3::from_array(q.map(f64::from))) > 0.5
        });
        if free {
            return Ok(t);
        }
    }
    Err(GenerateError::NoRoom {
        body,
        attempts: cfg.max_attempts,
        particles: local.len(),
    })
}

/// Uniform on the unit sphere (Archimedes: z uniform, longitude uniform).
fn random_unit(rng: &mut SplitMix64) -> DVec3 {
    let z = uniform(rng, (-1.0, 1.0));
    let phi = uniform(rng, (0.0, std::f64::consts::TAU));
    let rho = (1.0 - z * z).max(0.0).sqrt();
    DVec3::new(rho * phi.cos(), rho * phi.sin(), z)
}

/// Same f32 addition as `Scene` uses to translate sampled particles.
fn add(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// Hash grid of points with cells `cell` wide, for "any point closer than cell" queries.
struct PointGrid {
    cell: f64,
    cells: HashMap<[i64; 3], Vec<[f32; 3]>>,
}

impl PointGrid {
    fn new(cell: f64) -> Self {
        PointGrid {
            cell,
            cells: HashMap::new(),
        }
    }

    fn key(&self, p: [f32; 3]) -> [i64; 3] {
        p.map(|c| (c as f64 / self.cell).floor() as i64)
    }

    fn insert(&mut self, p: [f32; 3]) {
        let k = self.key(p);
        self.cells.entry(k).or_default().push(p);
    }

    /// Whether any stored point is strictly closer than `d` (d <= cell) to `p`.
    fn any_within(&self, p: [f32; 3], d: f64) -> bool {
        let k = self.key(p);
        let q = DVec3::from_array(p.map(f64::from));
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(pts) = self.cells.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) else {
                        continue;
                    };
                    if pts
                        .iter()
                        .any(|s| DVec3::from_array(s.map(f64::from)).distance_squared(q) < d * d)
                    {
                        return true;
                    }
                }
            }
        }
        false
    }
}

impl GeneratedScene {
    /// All fluid particles, bodies in order (what `Scene::initial_fluid` gives back).
    pub fn fluid(&self) -> Fluid {
        let mut out = Fluid::default();
        for b in &self.bodies {
            out.append(&b.particles);
        }
        out
    }

    /// Writes `scene.json` (CConv format, runnable by `lf rollout` and DLF's
    /// `run_network.py`), `container.obj`, `fluid<i>.obj`, and `generator.json` with what the
    /// scene format cannot carry (shape, scale, rotation, viscosity, density). Returns the
    /// path of `scene.json`.
    pub fn write(&self, dir: impl AsRef<Path>) -> Result<PathBuf, GenerateError> {
        let dir = dir.as_ref();
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| GenerateError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let write = |name: &str, text: String| {
            let path = dir.join(name);
            std::fs::write(&path, text).map_err(io(&path))
        };
        write(
            "container.obj",
            self.container.to_obj("generated container (faces outward)"),
        )?;
        let mut fluids = Vec::new();
        let mut params = Vec::new();
        for (i, b) in self.bodies.iter().enumerate() {
            let name = format!("fluid{i}.obj");
            let about = format!(
                "generated {} body, scale {}, rotated {} rad about {:?}",
                b.shape.name(),
                b.scale,
                b.angle,
                b.axis.to_array()
            );
            write(&name, b.mesh.to_obj(&about))?;
            fluids.push(serde_json::json!({
                "path": name,
                "translation": b.translation.map(f64::from),
                "velocity": b.velocity.map(f64::from),
                "start": 0, "stop": 1, "step": 1,
            }));
            params.push(serde_json::json!({
                "path": name,
                "shape": format!("{:?}", b.shape),
                "scale": b.scale,
                "axis": b.axis.to_array(),
                "angle": b.angle,
                "viscosity": b.viscosity,
                "density": b.density,
            }));
        }
        let scene = serde_json::json!({
            "name": format!("generated scene, seed {}", self.seed),
            "particle_radius": self.particle_radius,
            "seed": self.seed,
            "walls": [{"path": "container.obj", "translation": [0.0, 0.0, 0.0]}],
            "fluids": fluids,
        });
        let meta = serde_json::json!({ "seed": self.seed, "fluids": params });
        let pretty = |v: &serde_json::Value| serde_json::to_string_pretty(v).expect("plain JSON");
        write("generator.json", pretty(&meta))?;
        write("scene.json", pretty(&scene))?;
        Ok(dir.join("scene.json"))
    }
}
