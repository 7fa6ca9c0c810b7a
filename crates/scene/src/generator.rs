//! Random scenes in the style of the CConv data pipeline (spec `dfsph.md` §B.5): a
//! container of random proportions and 1–3 fluid bodies (cube, sphere, cylinder, blob)
//! with a random scale in [0.5, 1.5], a rotation about a random axis, a random place in
//! free space and a velocity with xz ∈ U(−2,2), y ∈ U(−0.5,0.5); optionally a viscosity
//! and a density, one of each per scene (the solver takes one fluid).
//!
//! Containers ([`ContainerKind`]): a box (the default), a box with rounded vertical edges
//! (up to a cylinder tank), or a box with a tilted floor. Optional static obstacles (the
//! body shapes, scaled and rotated) float inside the container, clear of its walls and of
//! each other; their surface particles' normals point out of the obstacle, into the fluid
//! (`invert_normals: true` in the written scene). Every mesh is closed.
//!
//! Bodies keep `gap` (default 3r) from every boundary particle and from each other:
//! DFSPH blows up when fluid starts closer than about 2r to an Akinci wall.
//!
//! Meshes are rounded through their OBJ text before sampling, so the particles here are
//! bit-identical to what `Scene::load` gives for the files `GeneratedScene::write` makes.
//! Same config and seed → same bits. The draws of the original generator (box size, body
//! count, per body shape, scale, rotation, velocity, place) come from the scene seed's
//! stream as before; everything added since (container kind and shape, obstacles, blob
//! noise, viscosity, density) from a second stream derived from the seed, so the default
//! configuration gives the same scenes as before those options existed.

use std::fmt;
use std::path::{Path, PathBuf};

use glam::{DQuat, DVec3};

use crate::grid::PointGrid;
use crate::mesh::Mesh;
use crate::particles::{Boundary, Fluid};
use crate::rng::{SplitMix64, derive_seed};
use crate::scene::DEFAULT_PARTICLE_RADIUS;
use crate::shapes;
use crate::surface::sample_surface;
use crate::volume::sample_volume;

/// A closed interval `[lo, hi]` to draw uniformly from.
pub type Range = (f64, f64);

/// The base shape of a fluid body or obstacle, before the random scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BodyShape {
    Cube {
        edge: f64,
    },
    Sphere {
        radius: f64,
    },
    Cylinder {
        radius: f64,
        height: f64,
    },
    /// A sphere with seeded low-frequency radial noise, radius within
    /// `radius·[1 − amplitude, 1 + amplitude]` ([`shapes::blob`]); each body draws its own
    /// noise seed.
    Blob {
        radius: f64,
        amplitude: f64,
    },
}

/// The blob `lf generate --shapes blob` uses: as large as the default sphere, ±30 %.
pub const DEFAULT_BLOB: BodyShape = BodyShape::Blob {
    radius: 0.25,
    amplitude: 0.3,
};

impl BodyShape {
    /// The mesh; a blob's noise is that of seed 0 (see [`BodyShape::mesh_seeded`]).
    pub fn mesh(&self) -> Mesh {
        self.mesh_seeded(0)
    }

    /// The mesh, a blob's noise drawn from `seed` (other shapes ignore it).
    pub fn mesh_seeded(&self, seed: u64) -> Mesh {
        match *self {
            BodyShape::Cube { edge } => shapes::box_mesh(DVec3::splat(edge)),
            BodyShape::Sphere { radius } => shapes::uv_sphere(radius, 24, 12),
            BodyShape::Cylinder { radius, height } => shapes::cylinder(radius, height, 24),
            BodyShape::Blob { radius, amplitude } => shapes::blob(radius, amplitude, seed, 32, 16),
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            BodyShape::Cube { .. } => "cube",
            BodyShape::Sphere { .. } => "sphere",
            BodyShape::Cylinder { .. } => "cylinder",
            BodyShape::Blob { .. } => "blob",
        }
    }

    /// An upper bound of the enclosed volume (m³) before scaling.
    pub fn volume_bound(&self) -> f64 {
        use std::f64::consts::PI;
        match *self {
            BodyShape::Cube { edge } => edge.powi(3),
            BodyShape::Sphere { radius } => 4.0 / 3.0 * PI * radius.powi(3),
            BodyShape::Cylinder { radius, height } => PI * radius * radius * height,
            BodyShape::Blob { radius, amplitude } => {
                4.0 / 3.0 * PI * (radius * (1.0 + amplitude)).powi(3)
            }
        }
    }

    /// An upper bound of the surface area (m²) before scaling (a blob's noise adds some
    /// area over its bounding sphere's; twice that bounds it for amplitudes up to 0.9).
    pub fn area_bound(&self) -> f64 {
        use std::f64::consts::PI;
        match *self {
            BodyShape::Cube { edge } => 6.0 * edge * edge,
            BodyShape::Sphere { radius } => 4.0 * PI * radius * radius,
            BodyShape::Cylinder { radius, height } => 2.0 * PI * radius * (radius + height),
            BodyShape::Blob { radius, amplitude } => {
                8.0 * PI * (radius * (1.0 + amplitude)).powi(2)
            }
        }
    }
}

/// The kinds of container to draw from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ContainerKind {
    /// An axis-aligned box.
    Box,
    /// A box whose vertical edges are rounded ([`shapes::rounded_box`]).
    Rounded,
    /// A box whose floor is a tilted plane ([`shapes::sloped_box`]).
    Sloped,
}

/// A drawn container: its kind and the parameters drawn for it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ContainerShape {
    Box,
    /// Vertical edges rounded with radius `corner_radius` (m); at half the smaller
    /// horizontal side the short sides are half circles (a square box: a cylinder tank).
    Rounded {
        corner_radius: f64,
    },
    /// The floor rises by `angle` (rad) along the horizontal direction `azimuth` (rad from
    /// +x towards +z); its lowest corner is at y = 0.
    Sloped {
        angle: f64,
        azimuth: f64,
    },
}

impl ContainerShape {
    pub fn name(&self) -> &'static str {
        match self {
            ContainerShape::Box => "box",
            ContainerShape::Rounded { .. } => "rounded",
            ContainerShape::Sloped { .. } => "sloped",
        }
    }
}

/// Facets per rounded corner of a rounded container.
pub const ROUNDED_SEGMENTS: u32 = 8;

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
    /// Container kinds, one drawn per scene (default: boxes only).
    pub containers: Vec<ContainerKind>,
    /// Corner radius of a rounded container as a share of half its smaller horizontal
    /// side (1 = half circles), drawn per scene.
    pub corner_radius: Range,
    /// Floor tilt of a sloped container in degrees, drawn per scene; the rise across the
    /// floor is kept to at most 40 % of the height (the tilt shrinks to fit).
    pub slope_deg: Range,
    /// Number of static obstacles, inclusive (default none).
    pub obstacles: (usize, usize),
    /// Base shapes of the obstacles, one drawn per obstacle.
    pub obstacle_shapes: Vec<BodyShape>,
    /// Uniform scale of an obstacle's base shape.
    pub obstacle_scale: Range,
    /// Kinematic viscosity range of the standard viscosity (`lf_sph::DfsphConfig::
    /// viscosity`), one value per scene; `None` keeps the simulator default (none).
    pub viscosity: Option<Range>,
    /// Rest density range (the paper: 500–2000 when varied), one value per scene;
    /// `None` = the simulator's 1000.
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
            containers: vec![ContainerKind::Box],
            corner_radius: (0.25, 1.0),
            slope_deg: (5.0, 20.0),
            obstacles: (0, 0),
            obstacle_shapes: vec![
                BodyShape::Cube { edge: 0.4 },
                BodyShape::Sphere { radius: 0.25 },
                BodyShape::Cylinder {
                    radius: 0.2,
                    height: 0.4,
                },
            ],
            obstacle_scale: (0.5, 1.0),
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
    /// The noise seed of a blob (0 for the other shapes).
    pub shape_seed: u64,
    pub scale: f64,
    /// Unit rotation axis and angle (rad).
    pub axis: DVec3,
    pub angle: f64,
    /// The scaled and rotated mesh, centred at the origin (what the OBJ holds).
    pub mesh: Mesh,
    pub translation: [f32; 3],
    pub velocity: [f32; 3],
    /// The scene's viscosity and density (the same for every body).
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

/// One placed static obstacle.
#[derive(Clone, Debug, PartialEq)]
pub struct GeneratedObstacle {
    pub shape: BodyShape,
    /// The noise seed of a blob (0 for the other shapes).
    pub shape_seed: u64,
    pub scale: f64,
    pub axis: DVec3,
    pub angle: f64,
    /// The scaled and rotated mesh, centred at the origin (what the OBJ holds), faces out.
    pub mesh: Mesh,
    pub translation: [f32; 3],
    /// Surface particles, translated, normals pointing out of the obstacle.
    pub boundary: Boundary,
}

impl GeneratedObstacle {
    /// The mesh in scene coordinates.
    pub fn world_mesh(&self) -> Mesh {
        translated(&self.mesh, self.translation)
    }
}

fn translated(mesh: &Mesh, t: [f32; 3]) -> Mesh {
    let t = DVec3::from_array(t.map(f64::from));
    Mesh {
        vertices: mesh.vertices.iter().map(|&v| v + t).collect(),
        triangles: mesh.triangles.clone(),
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct GeneratedScene {
    pub seed: u64,
    pub particle_radius: f64,
    /// The container's kind and drawn parameters.
    pub container_shape: ContainerShape,
    /// Closed container, faces outward, in scene coordinates (wall translation 0).
    pub container: Mesh,
    /// Static obstacles inside the container (walls 1.. of the written scene).
    pub obstacles: Vec<GeneratedObstacle>,
    /// All wall particles in wall order: the container's (normals into the container),
    /// then each obstacle's (normals out of it); what `Scene::boundary` gives back.
    pub boundary: Boundary,
    pub bodies: Vec<GeneratedBody>,
    /// The scene's kinematic viscosity and rest density, when the config draws them.
    pub viscosity: Option<f64>,
    pub density: Option<f64>,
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
    /// No free place for an obstacle within `attempts` tries (or it cannot fit at all).
    NoRoomForObstacle { obstacle: usize, attempts: usize },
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
            GenerateError::NoRoomForObstacle { obstacle, attempts } => write!(
                f,
                "no free place for obstacle {obstacle} in {attempts} attempts: it must stay \
                 2·gap clear of the container walls and the other obstacles; use a larger \
                 container, fewer or smaller obstacles, or more max_attempts"
            ),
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
        if self.containers.is_empty() {
            return Err(config_err("containers", "at least one container kind"));
        }
        let (lo, hi) = self.corner_radius;
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= 1.0) {
            return Err(config_err(
                "corner_radius",
                format!("0 <= lo <= hi <= 1 (shares of half the smaller side), got ({lo}, {hi})"),
            ));
        }
        let (lo, hi) = self.slope_deg;
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi < 60.0) {
            return Err(config_err(
                "slope_deg",
                format!("0 <= lo <= hi < 60 degrees, got ({lo}, {hi})"),
            ));
        }
        let (lo, hi) = self.obstacles;
        if hi < lo {
            return Err(config_err(
                "obstacles",
                format!("lo <= hi, got ({lo}, {hi})"),
            ));
        }
        if hi > 0 {
            if self.obstacle_shapes.is_empty() {
                return Err(config_err("obstacle_shapes", "at least one shape"));
            }
            check_range("obstacle_scale", self.obstacle_scale, f64::MIN_POSITIVE)?;
        }
        for (field, list) in [
            ("shapes", &self.shapes),
            ("obstacle_shapes", &self.obstacle_shapes),
        ] {
            for sh in list {
                if let BodyShape::Blob { radius, amplitude } = *sh
                    && !(radius.is_finite() && radius > 0.0 && (0.0..0.9).contains(&amplitude))
                {
                    return Err(config_err(
                        field,
                        format!(
                            "a blob with radius > 0 and amplitude in [0, 0.9), got radius \
                             {radius}, amplitude {amplitude}"
                        ),
                    ));
                }
            }
        }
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

/// Index of the second random stream (`derive_seed(seed, EXTRA_STREAM)`): far from the
/// wall indices that seed the surface sampling.
const EXTRA_STREAM: u64 = 0x6C66_5F67_656E_5F32;

/// The container mesh of `shape` over the box `[lo, hi]`, faces outward.
fn container_mesh(shape: ContainerShape, lo: DVec3, hi: DVec3) -> Mesh {
    match shape {
        ContainerShape::Box => Mesh::cuboid(lo, hi, crate::mesh::BoxFaces::ALL),
        ContainerShape::Rounded { corner_radius } => {
            shapes::rounded_box(lo, hi, corner_radius, ROUNDED_SEGMENTS)
        }
        ContainerShape::Sloped { angle, azimuth } => shapes::sloped_box(lo, hi, angle, azimuth),
    }
}

/// Draws the container's shape from the extra stream.
fn draw_container(cfg: &GeneratorConfig, size: DVec3, extra: &mut SplitMix64) -> ContainerShape {
    let kind = cfg.containers[(extra.next_u64() % cfg.containers.len() as u64) as usize];
    match kind {
        ContainerKind::Box => ContainerShape::Box,
        ContainerKind::Rounded => {
            let share = uniform(extra, cfg.corner_radius);
            ContainerShape::Rounded {
                corner_radius: share * 0.5 * size.x.min(size.z),
            }
        }
        ContainerKind::Sloped => {
            let azimuth = uniform(extra, (0.0, std::f64::consts::TAU));
            let mut angle = uniform(extra, cfg.slope_deg).to_radians();
            // Keep the rise across the floor to 40 % of the height.
            let run = azimuth.cos().abs() * size.x + azimuth.sin().abs() * size.z;
            let max = (0.4 * size.y / run).atan();
            if angle > max {
                angle = max;
            }
            ContainerShape::Sloped { angle, azimuth }
        }
    }
}

/// A body or obstacle mesh: base shape (a blob with its seed) scaled, rotated, rounded
/// through OBJ text.
fn shaped_mesh(shape: BodyShape, shape_seed: u64, scale: f64, rot: DQuat) -> Mesh {
    let base = shape.mesh_seeded(shape_seed);
    through_obj(&Mesh {
        vertices: base.vertices.iter().map(|&v| rot * (v * scale)).collect(),
        triangles: base.triangles,
    })
}

/// A random scene: see the module comment. Fails if the config is invalid or the bodies
/// cannot be placed.
pub fn generate_scene(cfg: &GeneratorConfig, seed: u64) -> Result<GeneratedScene, GenerateError> {
    cfg.validate()?;
    let r = cfg.particle_radius;
    let mut rng = SplitMix64::new(seed);
    let mut extra = SplitMix64::new(derive_seed(seed, EXTRA_STREAM));

    let size = DVec3::from_array(cfg.container_size.map(|range| uniform(&mut rng, range)));
    let lo = DVec3::new(-0.5 * size.x, 0.0, -0.5 * size.z);
    let container_shape = draw_container(cfg, size, &mut extra);
    let container = through_obj(&container_mesh(container_shape, lo, lo + size));
    // Wall 0's seed, as Scene::from_json derives it from the file's `seed`.
    let mut boundary = sample_surface(&container, r, derive_seed(seed, 0));
    let (cmin, cmax) = container.bounds();

    let viscosity = cfg.viscosity.map(|range| uniform(&mut extra, range));
    let density = cfg.density.map(|range| uniform(&mut extra, range));

    let obstacles = place_obstacles(cfg, seed, &container, &boundary, &mut extra)?;
    let obstacle_meshes: Vec<(Mesh, DVec3, DVec3)> = obstacles
        .iter()
        .map(|o| {
            let m = o.world_mesh();
            let (lo, hi) = m.bounds();
            (m, lo, hi)
        })
        .collect();
    for o in &obstacles {
        boundary.append(&o.boundary);
    }

    let (nlo, nhi) = cfg.bodies;
    let count = nlo + (rng.next_u64() % (nhi - nlo + 1) as u64) as usize;
    let mut occupied = PointGrid::of(boundary.positions.iter().map(|&p| dvec(p)), cfg.gap);

    let mut bodies = Vec::with_capacity(count);
    for body in 0..count {
        let shape = cfg.shapes[(rng.next_u64() % cfg.shapes.len() as u64) as usize];
        let scale = uniform(&mut rng, cfg.scale);
        let axis = random_unit(&mut rng);
        let angle = uniform(&mut rng, (0.0, std::f64::consts::TAU));
        let shape_seed = match shape {
            BodyShape::Blob { .. } => extra.next_u64(),
            _ => 0,
        };
        let mesh = shaped_mesh(
            shape,
            shape_seed,
            scale,
            DQuat::from_axis_angle(axis, angle),
        );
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

        let free = Free {
            container: &container,
            bounds: (cmin, cmax),
            occupied: &occupied,
            obstacles: &obstacle_meshes,
        };
        let translation = place(&local, &free, cfg, body, &mut rng)?;
        let positions: Vec<[f32; 3]> = local.iter().map(|&p| add(p, translation)).collect();
        for &p in &positions {
            occupied.insert(dvec(p));
        }
        bodies.push(GeneratedBody {
            shape,
            shape_seed,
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
        container_shape,
        container,
        obstacles,
        boundary,
        bodies,
        viscosity,
        density,
    })
}

/// Draws and places the obstacles (extra stream): each one's surface particles inside the
/// container and at least 2·gap from the container's and the other obstacles' particles,
/// so fluid can pass between them. Sampled as `Scene::load` samples wall `1 + i`.
fn place_obstacles(
    cfg: &GeneratorConfig,
    seed: u64,
    container: &Mesh,
    container_points: &Boundary,
    extra: &mut SplitMix64,
) -> Result<Vec<GeneratedObstacle>, GenerateError> {
    let (lo, hi) = cfg.obstacles;
    if hi == 0 {
        return Ok(Vec::new());
    }
    let count = lo + (extra.next_u64() % (hi - lo + 1) as u64) as usize;
    let clearance = 2.0 * cfg.gap;
    let mut taken = PointGrid::of(
        container_points.positions.iter().map(|&p| dvec(p)),
        clearance,
    );
    let (cmin, cmax) = container.bounds();
    let mut out = Vec::with_capacity(count);
    for i in 0..count {
        let shape =
            cfg.obstacle_shapes[(extra.next_u64() % cfg.obstacle_shapes.len() as u64) as usize];
        let scale = uniform(extra, cfg.obstacle_scale);
        let axis = random_unit(extra);
        let angle = uniform(extra, (0.0, std::f64::consts::TAU));
        let shape_seed = match shape {
            BodyShape::Blob { .. } => extra.next_u64(),
            _ => 0,
        };
        let mesh = shaped_mesh(
            shape,
            shape_seed,
            scale,
            DQuat::from_axis_angle(axis, angle),
        );
        let mut local = sample_surface(&mesh, cfg.particle_radius, derive_seed(seed, 1 + i as u64));
        // Out of the obstacle, into the fluid (`invert_normals`).
        for n in &mut local.normals {
            *n = n.map(|c| -c);
        }
        let (plo, phi) = point_bounds(&local.positions);
        let (tlo, thi) = (cmin + clearance - plo, cmax - clearance - phi);
        if (0..3).any(|k| tlo[k] > thi[k]) || local.positions.is_empty() {
            return Err(GenerateError::NoRoomForObstacle {
                obstacle: i,
                attempts: 0,
            });
        }
        let mut placed = None;
        for _ in 0..cfg.max_attempts {
            let t = [0, 1, 2].map(|k| uniform(extra, (tlo[k], thi[k])) as f32);
            let free = local.positions.iter().all(|&p| {
                let q = dvec(add(p, t));
                !taken.any_within(q, clearance) && container.winding_number(q) > 0.5
            });
            if free {
                placed = Some(t);
                break;
            }
        }
        let Some(t) = placed else {
            return Err(GenerateError::NoRoomForObstacle {
                obstacle: i,
                attempts: cfg.max_attempts,
            });
        };
        for p in &mut local.positions {
            *p = add(*p, t);
            taken.insert(dvec(*p));
        }
        out.push(GeneratedObstacle {
            shape,
            shape_seed,
            scale,
            axis,
            angle,
            mesh,
            translation: t,
            boundary: local,
        });
    }
    Ok(out)
}

fn point_bounds(points: &[[f32; 3]]) -> (DVec3, DVec3) {
    points.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(lo, hi), &p| (lo.min(dvec(p)), hi.max(dvec(p))),
    )
}

/// What a fluid body must avoid: the outside of the container, the occupied points, the
/// inside of each obstacle (world mesh and its bounds).
struct Free<'a> {
    container: &'a Mesh,
    bounds: (DVec3, DVec3),
    occupied: &'a PointGrid,
    obstacles: &'a [(Mesh, DVec3, DVec3)],
}

impl Free<'_> {
    fn admits(&self, q: [f32; 3], gap: f64) -> bool {
        let v = dvec(q);
        !self.occupied.any_within(v, gap)
            && self.container.winding_number(v) > 0.5
            && self.obstacles.iter().all(|(m, lo, hi)| {
                v.cmplt(*lo).any() || v.cmpgt(*hi).any() || m.winding_number(v) < 0.5
            })
    }
}

/// Rejection sampling of a translation for `local` (particles relative to the body's
/// centre): every particle inside the container, outside the obstacles and at least
/// `gap` from all occupied points.
fn place(
    local: &[[f32; 3]],
    free: &Free<'_>,
    cfg: &GeneratorConfig,
    body: usize,
    rng: &mut SplitMix64,
) -> Result<[f32; 3], GenerateError> {
    let (cmin, cmax) = free.bounds;
    let (plo, phi) = point_bounds(local);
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
        if local.iter().all(|&p| free.admits(add(p, t), cfg.gap)) {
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

fn dvec(p: [f32; 3]) -> DVec3 {
    DVec3::from_array(p.map(f64::from))
}

/// Same f32 addition as `Scene` uses to translate sampled particles.
fn add(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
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

    /// The container's kind, drawn parameters and bounds, as JSON.
    pub fn container_json(&self) -> serde_json::Value {
        let (lo, hi) = self.container.bounds();
        let mut v = serde_json::json!({
            "shape": self.container_shape.name(),
            "min": lo.to_array(),
            "max": hi.to_array(),
        });
        match self.container_shape {
            ContainerShape::Box => {}
            ContainerShape::Rounded { corner_radius } => {
                v["corner_radius"] = corner_radius.into();
            }
            ContainerShape::Sloped { angle, azimuth } => {
                v["slope_angle"] = angle.into();
                v["slope_azimuth"] = azimuth.into();
            }
        }
        v
    }

    /// The wall meshes in scene coordinates, in wall order: the container, then each
    /// obstacle (whose sampled normals are to be inverted).
    pub fn wall_meshes(&self) -> Vec<Mesh> {
        std::iter::once(self.container.clone())
            .chain(self.obstacles.iter().map(GeneratedObstacle::world_mesh))
            .collect()
    }

    /// Writes `scene.json` (CConv format, runnable by `lf rollout` and DLF's
    /// `run_network.py`), `container.obj`, `obstacle<i>.obj` (walls with `invert_normals`),
    /// `fluid<i>.obj`, and `generator.json` with what the scene format cannot carry
    /// (container kind, shapes, scales, rotations, blob seeds, viscosity, density). Returns
    /// the path of `scene.json`.
    pub fn write(&self, dir: impl AsRef<Path>) -> Result<PathBuf, GenerateError> {
        self.write_with(dir, |path, bytes| std::fs::write(path, bytes))
    }

    /// [`GeneratedScene::write`] with each file written by `write_file` (e.g. an atomic
    /// writer), `scene.json` last, so a scene whose `scene.json` exists is complete.
    pub fn write_with(
        &self,
        dir: impl AsRef<Path>,
        mut write_file: impl FnMut(&Path, &[u8]) -> std::io::Result<()>,
    ) -> Result<PathBuf, GenerateError> {
        let dir = dir.as_ref();
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| GenerateError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let mut write = |name: &str, text: String| {
            let path = dir.join(name);
            write_file(&path, text.as_bytes()).map_err(io(&path))
        };
        write(
            "container.obj",
            self.container.to_obj(&format!(
                "generated {} container (faces outward)",
                self.container_shape.name()
            )),
        )?;
        let mut walls = vec![serde_json::json!({
            "path": "container.obj", "translation": [0.0, 0.0, 0.0],
        })];
        let mut obstacles = Vec::new();
        for (i, o) in self.obstacles.iter().enumerate() {
            let name = format!("obstacle{i}.obj");
            let about = format!(
                "generated {} obstacle, scale {}, rotated {} rad about {:?} (faces outward; \
                 the scene inverts its normals so they point into the fluid)",
                o.shape.name(),
                o.scale,
                o.angle,
                o.axis.to_array()
            );
            write(&name, o.mesh.to_obj(&about))?;
            walls.push(serde_json::json!({
                "path": name,
                "translation": o.translation.map(f64::from),
                "invert_normals": true,
            }));
            obstacles.push(serde_json::json!({
                "path": name,
                "shape": format!("{:?}", o.shape),
                "shape_seed": o.shape_seed,
                "scale": o.scale,
                "axis": o.axis.to_array(),
                "angle": o.angle,
            }));
        }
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
                "shape_seed": b.shape_seed,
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
            "walls": walls,
            "fluids": fluids,
        });
        let meta = serde_json::json!({
            "seed": self.seed,
            "container": self.container_json(),
            "obstacles": obstacles,
            "viscosity": self.viscosity,
            "density": self.density,
            "fluids": params,
        });
        let pretty = |v: &serde_json::Value| serde_json::to_string_pretty(v).expect("plain JSON");
        write("generator.json", pretty(&meta))?;
        write("scene.json", pretty(&scene))?;
        Ok(dir.join("scene.json"))
    }
}
