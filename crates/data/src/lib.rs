//! MCAP rollouts and datasets of particle fluids, readable in Foxglove.
//!
//! # File layout
//!
//! A rollout is an [MCAP](https://mcap.dev) file (zstd-compressed chunks of about 1 MiB,
//! with summary and message/chunk/metadata indexes) holding:
//!
//! - **One schema**: name `foxglove.PointCloud`, encoding `protobuf`, data a serialized
//!   `google.protobuf.FileDescriptorSet` with `google/protobuf/timestamp.proto`,
//!   `foxglove/Vector3.proto`, `foxglove/Quaternion.proto`, `foxglove/Pose.proto`,
//!   `foxglove/PackedElementField.proto` and `foxglove/PointCloud.proto`, as the Foxglove
//!   SDK (`foxglove` crate) ships them (fields 1–6 of PointCloud), dependencies first.
//! - **One channel per topic**, message encoding `protobuf`. By convention:
//!   - [`FLUID_TOPIC`] `/fluid`: fluid particles, one message per frame, fields
//!     `x, y, z` and then e.g. `speed` (rollouts) or `vx, vy, vz` (datasets).
//!   - [`BOUNDARY_TOPIC`] `/boundary`: boundary points with their inward normals
//!     `nx, ny, nz`, written once at time 0 when the boundary is static.
//!
//!   Any topic and any set of named per-point f32 fields may be written.
//! - **Messages**: each a `foxglove.PointCloud`, encoded by the Foxglove SDK, with
//!   - `timestamp` = simulation time (seconds + nanoseconds), and the MCAP record's
//!     `log_time` = `publish_time` = the same time in nanoseconds;
//!   - `frame_id` = `"world"`, `pose` = identity (position 0, orientation w = 1);
//!   - `fields` = `x, y, z` at byte offsets 0, 4, 8, then the extra fields at 12, 16, ...,
//!     all `FLOAT32` (NumericType 7), little-endian;
//!   - `point_stride` = 4 × number of fields; `data` = the points packed back to back
//!     (point count = `data.len() / point_stride`).
//! - **Metadata records**: [`ROLLOUT_METADATA`] `lfluids.rollout` holds the run's settings
//!   as string key/value pairs (what they are is up to the caller: scene, model, dt, ...).
//!   Other file kinds name their own record (see [`RolloutWriter::create_named`]).
//!
//! Files are written under a temporary name in the same directory and renamed into place
//! by [`RolloutWriter::finish`]; a writer dropped before that deletes its temporary file.
//!
//! # Dataset layout
//!
//! Sequences imported from other tools ([`import`]: SPlisHSPlasH VTK and partio BGEO, CConv
//! `.msgpack.zst` records) are written by [`write_dataset`] as one file per scene, in the
//! layout above:
//!
//! - `/fluid`: one message per frame at time `frame_id / fps` (the sources give no
//!   times; `fps` defaults to 50), fields `x, y, z, vx, vy, vz`, particles in id order;
//! - `/boundary`: once at time 0 with `nx, ny, nz`, only when the source has a boundary;
//! - metadata [`DATASET_METADATA`] `lfluids.dataset`: `source_format`, `source_files`
//!   (one per line), `frame_count`, `particle_count` (of the first frame),
//!   `boundary_point_count` and `fps`. [`read_dataset`] reads it all back.
//!
//! [`DatasetWriter`] writes the same layout frame by frame (the metadata record goes last,
//! when the frame count is known; MCAP readers find it anywhere), for simulations too long
//! to hold in memory; [`write_dataset`] is built on it.
//!
//! # Generated datasets (`lf generate`)
//!
//! A directory, one dataset file per scene:
//!
//! ```text
//! DIR/dataset.json               settings (generator, solver, seconds, fps, seeds) and the
//!                                split: "train"/"valid" lists of {index, seed, file, scene}
//! DIR/train/scene_00000.mcap     scene i uses seed first_seed + i
//! DIR/valid/scene_00018.mcap     the last `validation` scenes
//! DIR/failed/scene_00007.mcap    frames before a solver failure (status "failed")
//! DIR/scenes/scene_00000/        scene.json + OBJ meshes (the CConv scene format)
//! ```
//!
//! Each file holds frames `0 ..= seconds·fps`, frame k at `k / fps` s (frame 0 the initial
//! state), all with the same particles in the same order, and `/boundary` = the network's
//! wall points (Poisson-disk; normals into the fluid: into the container, out of each
//! obstacle). Its `lfluids.dataset` record has, besides the fields above (`source_format`
//! = `lfluids-generate`): `status` (`complete` or `failed`, then also `failed_at_frame`
//! and `error`), `seed`, `scene_index`, `split`, `seconds`, `solver_kind`,
//! `solver_boundary_point_count`, and as JSON text `scene` (container bounds, and for a
//! rounded or sloped container its `shape` and drawn parameters; per body shape, blob
//! seed, scale, rotation axis and angle, translation, velocity, particle count;
//! `obstacles`, `viscosity` and `density` when drawn), `settings` (the run's settings, as
//! in `dataset.json`) and `solver_stats` (steps, unconverged steps, mean and max solver
//! iterations). A file in `train/` or `valid/` exists only once complete.
//!
//! # Example
//! ```no_run
//! # fn main() -> lf_data::Result<()> {
//! use std::collections::BTreeMap;
//! let settings = BTreeMap::from([("dt".to_string(), "0.02".to_string())]);
//! let mut w = lf_data::RolloutWriter::create("out.mcap", settings)?;
//! let (x, speed) = (vec![[0.0f32, 1.0, 0.0]], vec![0.5f32]);
//! w.write_frame(lf_data::FLUID_TOPIC, 0.0, &x, &[("speed", &speed)])?;
//! w.finish()?;
//! let frames = lf_data::read_point_clouds("out.mcap", lf_data::FLUID_TOPIC)?;
//! assert_eq!(frames[0].field("speed"), Some(&[0.5f32][..]));
//! # Ok(()) }
//! ```

pub mod atomic;
mod error;
pub mod import;
pub mod json_log;
pub mod lock;
pub mod model_import;
pub mod pointcloud;
pub mod protobuf;
mod reader;
mod writer;

pub use error::{Error, ErrorKind, Result};
pub use import::Frames;
pub use import::bgeo::{
    BgeoAttribute, BgeoPoints, BgeoType, find_bgeo_series, read_bgeo, read_bgeo_frame,
    read_bgeo_series,
};
pub use import::dataset::{
    BoundaryPoints, DATASET_METADATA, DatasetSource, DatasetWriter, read_dataset, write_dataset,
};
pub use import::dlf_msgpack::read_dlf_record;
pub use import::vtk::{find_vtk_series, read_vtk_frame, read_vtk_series};
pub use json_log::write_json_log;
pub use lock::DirLock;
pub use model_import::{
    Architecture, ImportError, ImportErrorKind, ImportedModel, SourceFormat, import_model,
};
pub use pointcloud::{PointCloudError, PointCloudFrame};
pub use reader::{read_metadata, read_point_clouds};
pub use writer::{FrameSink, RolloutWriter};

/// Topic of the fluid particles.
pub const FLUID_TOPIC: &str = "/fluid";
/// Topic of the boundary points and normals.
pub const BOUNDARY_TOPIC: &str = "/boundary";
/// Name of the Metadata record with a rollout's settings.
pub const ROLLOUT_METADATA: &str = "lfluids.rollout";
