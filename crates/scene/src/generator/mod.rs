//! Random scenes in the style of the CConv data pipeline (docs/design/dfsph.md, "Scene
//! generator"): a container of random proportions and 1–3 fluid bodies (cube, sphere,
//! cylinder, blob) with a random scale in [0.5, 1.5], a rotation about a random axis, a
//! random place in free space and a velocity with xz ∈ U(−2,2), y ∈ U(−0.5,0.5); optionally
//! a viscosity and a density, one of each per scene (the solver takes one fluid).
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

mod config;
mod placement;
mod write;

pub use config::{
    BodyShape, ContainerKind, ContainerShape, DEFAULT_BLOB, GeneratorConfig, ROUNDED_SEGMENTS,
    Range,
};
pub use placement::generate_scene;

use std::fmt;
use std::path::PathBuf;

use glam::DVec3;

use crate::mesh::Mesh;
use crate::particles::{Boundary, Fluid};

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
