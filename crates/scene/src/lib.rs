//! `lf-scene`: scene files in the CConv release's JSON format (DeepLagrangianFluids
//! `scripts/run_network.py`), OBJ meshes, boundary and fluid particle sampling, emitters.
//!
//! ```no_run
//! use lf_scene::{Scene, REMOVAL_INTERVAL, remove_out_of_scene};
//! let scene = Scene::load("assets/scenes/example.json")?;
//! let boundary = scene.boundary(); // positions + normals pointing into the fluid side
//! let bounds = scene.removal_bounds().unwrap();
//! let mut fluid = lf_scene::Fluid::default();
//! for frame in 0..250 {
//!     if let Some(new) = scene.emit(frame) {
//!         fluid.append(&new);
//!     }
//!     // ... network step on (fluid, boundary) ...
//!     if frame % REMOVAL_INTERVAL == 0 {
//!         remove_out_of_scene(&mut fluid.positions, &mut fluid.velocities, &bounds);
//!     }
//! }
//! # Ok::<(), lf_scene::SceneError>(())
//! ```
//!
//! Conventions (see each module): surface normals are DLF's, `−(triangle normal)`, flipped
//! again by `invert_normals`; for an outward-faced container they point into it. Fluid
//! bodies are a 2r grid inside a closed mesh. Same file → same particles, bit for bit.

pub mod assets;
pub mod error;
pub mod generator;
pub mod grid;
pub mod json;
pub mod mesh;
pub mod particles;
pub mod rng;
pub mod scene;
pub mod shapes;
pub mod surface;
pub mod volume;

pub use error::{ErrorKind, SceneError};
pub use generator::{
    BodyShape, ContainerKind, ContainerShape, DEFAULT_BLOB, GenerateError, GeneratedBody,
    GeneratedObstacle, GeneratedScene, GeneratorConfig, generate_scene,
};
pub use grid::PointGrid;
pub use json::{FluidJson, SceneJson, WallJson, parse_scene_json};
pub use mesh::{BoxFaces, Closedness, Mesh};
pub use particles::{Boundary, Fluid, REMOVAL_INTERVAL, RemovalBounds, remove_out_of_scene};
pub use scene::{
    DEFAULT_PARTICLE_RADIUS, DEFAULT_PARTICLES_MAX, FluidBody, LoadOptions, PROGRESS_PARTICLES,
    Scene, Wall,
};
pub use surface::{boundary_particle_count, sample_points_poisson_disk, sample_surface};
pub use volume::{sample_volume, sample_volume_observed};
