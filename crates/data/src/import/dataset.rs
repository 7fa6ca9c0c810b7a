//! Writes imported [`Frames`] in the dataset layout (one MCAP file per scene) and reads
//! them back. See the crate docs, "Dataset layout".

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::Frames;
use crate::error::{Error, Result};
use crate::{BOUNDARY_TOPIC, FLUID_TOPIC, RolloutWriter, read_metadata, read_point_clouds};

/// Name of the Metadata record of a dataset file.
pub const DATASET_METADATA: &str = "lfluids.dataset";

/// Frame rate assumed when the source does not give times (SPlisHSPlasH's and the
/// CConv scenes' 50 fps).
pub const DEFAULT_FPS: f64 = 50.0;

/// Where the frames came from, for the metadata record.
#[derive(Debug, Clone)]
pub struct DatasetSource {
    /// e.g. `splishsplash-vtk`, `dlf-msgpack-zst`.
    pub format: String,
    pub files: Vec<PathBuf>,
    /// Frames per second: frame `k` is written at time `k / fps`.
    pub fps: f64,
}

/// Writes `frames` to the dataset file at `path` (atomically: nothing appears there
/// unless the whole file is written).
pub fn write_dataset(
    path: impl AsRef<Path>,
    frames: &Frames,
    source: &DatasetSource,
) -> Result<()> {
    let path = path.as_ref();
    if frames.is_empty() {
        return Err(Error::invalid_input(path, "no frames to write"));
    }
    if !(source.fps.is_finite() && source.fps > 0.0) {
        return Err(Error::invalid_input(
            path,
            format!("fps {} is not a positive finite rate", source.fps),
        ));
    }
    if frames.velocities.len() != frames.len() || frames.frame_ids.len() != frames.len() {
        return Err(Error::invalid_input(
            path,
            format!(
                "{} position frames but {} velocity frames and {} frame ids",
                frames.len(),
                frames.velocities.len(),
                frames.frame_ids.len()
            ),
        ));
    }
    let files: Vec<String> = source
        .files
        .iter()
        .map(|f| f.display().to_string())
        .collect();
    let boundary_points = frames.box_positions.as_ref().map_or(0, Vec::len);
    let metadata = BTreeMap::from([
        ("source_format".to_string(), source.format.clone()),
        // One per line: paths may contain commas and spaces.
        ("source_files".to_string(), files.join("\n")),
        ("frame_count".to_string(), frames.len().to_string()),
        (
            "particle_count".to_string(),
            frames.positions[0].len().to_string(),
        ),
        (
            "boundary_point_count".to_string(),
            boundary_points.to_string(),
        ),
        ("fps".to_string(), source.fps.to_string()),
    ]);
    let mut w = RolloutWriter::create_named(path, DATASET_METADATA, metadata)?;
    if let Some(b) = &frames.box_positions {
        let n = frames
            .box_normals
            .as_ref()
            .ok_or_else(|| Error::invalid_input(path, "boundary points without box_normals"))?;
        let (nx, ny, nz) = columns(n);
        w.write_frame(
            BOUNDARY_TOPIC,
            0.0,
            b,
            &[("nx", &nx), ("ny", &ny), ("nz", &nz)],
        )?;
    }
    for ((x, v), &id) in frames
        .positions
        .iter()
        .zip(&frames.velocities)
        .zip(&frames.frame_ids)
    {
        let (vx, vy, vz) = columns(v);
        w.write_frame(
            FLUID_TOPIC,
            id as f64 / source.fps,
            x,
            &[("vx", &vx), ("vy", &vy), ("vz", &vz)],
        )?;
    }
    w.finish()
}

fn columns(v: &[[f32; 3]]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    (
        v.iter().map(|p| p[0]).collect(),
        v.iter().map(|p| p[1]).collect(),
        v.iter().map(|p| p[2]).collect(),
    )
}

/// Reads a dataset file back: the frames (frame ids from the times and `fps`) and the
/// [`DATASET_METADATA`] record.
pub fn read_dataset(path: impl AsRef<Path>) -> Result<(Frames, BTreeMap<String, String>)> {
    let path = path.as_ref();
    let meta = read_metadata(path)?
        .remove(DATASET_METADATA)
        .ok_or_else(|| Error::format(path, format!("no `{DATASET_METADATA}` metadata record")))?;
    let num = |k: &str| -> Result<f64> {
        meta.get(k).and_then(|s| s.parse().ok()).ok_or_else(|| {
            Error::format(
                path,
                format!("`{DATASET_METADATA}` field `{k}` missing or not a number"),
            )
        })
    };
    let fps = num("fps")?;
    let mut frames = Frames::default();
    let field = |f: &crate::PointCloudFrame, topic: &str, name: &str| -> Result<Vec<f32>> {
        f.field(name).map(<[f32]>::to_vec).ok_or_else(|| {
            Error::format(path, format!("a frame on `{topic}` has no field `{name}`"))
        })
    };
    let zip3 = |a: Vec<f32>, b: Vec<f32>, c: Vec<f32>| -> Vec<[f32; 3]> {
        a.iter()
            .zip(&b)
            .zip(&c)
            .map(|((&x, &y), &z)| [x, y, z])
            .collect()
    };
    for f in read_point_clouds(path, FLUID_TOPIC)? {
        let v = zip3(
            field(&f, FLUID_TOPIC, "vx")?,
            field(&f, FLUID_TOPIC, "vy")?,
            field(&f, FLUID_TOPIC, "vz")?,
        );
        frames.frame_ids.push((f.time_s * fps).round() as i64);
        frames.positions.push(f.positions);
        frames.velocities.push(v);
    }
    if num("boundary_point_count")? > 0.0 {
        let b = read_point_clouds(path, BOUNDARY_TOPIC)?.swap_remove(0);
        frames.box_normals = Some(zip3(
            field(&b, BOUNDARY_TOPIC, "nx")?,
            field(&b, BOUNDARY_TOPIC, "ny")?,
            field(&b, BOUNDARY_TOPIC, "nz")?,
        ));
        frames.box_positions = Some(b.positions);
    }
    Ok((frames, meta))
}
