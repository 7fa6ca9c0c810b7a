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
    /// e.g. `splishsplash-vtk`, `splishsplash-partio-bgeo`, `dlf-msgpack-zst`.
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
    let boundary = match (&frames.box_positions, &frames.box_normals) {
        (Some(b), Some(n)) => Some((b.as_slice(), n.as_slice())),
        (Some(_), None) => {
            return Err(Error::invalid_input(
                path,
                "boundary points without box_normals",
            ));
        }
        (None, _) => None,
    };
    let mut w = DatasetWriter::create(path, source.clone(), boundary)?;
    for ((x, v), &id) in frames
        .positions
        .iter()
        .zip(&frames.velocities)
        .zip(&frames.frame_ids)
    {
        w.write_frame(id, x, v)?;
    }
    w.finish(BTreeMap::new())
}

/// Static boundary points and their inward normals, one per point.
pub type BoundaryPoints<'a> = (&'a [[f32; 3]], &'a [[f32; 3]]);

/// Writes a dataset file frame by frame, so a long simulation never holds all its frames
/// in memory. Like [`write_dataset`], the file appears at its path only on
/// [`finish`](Self::finish); dropping the writer (an error, a panic) deletes the partial
/// output. The [`DATASET_METADATA`] record is written last, when the frame count is known.
pub struct DatasetWriter {
    w: RolloutWriter,
    source: DatasetSource,
    frames: usize,
    particle_count: Option<usize>,
    boundary_points: usize,
}

impl DatasetWriter {
    /// Starts the file at `path`; `boundary` = static points and their inward normals,
    /// written once on `/boundary` at time 0.
    pub fn create(
        path: impl AsRef<Path>,
        source: DatasetSource,
        boundary: Option<BoundaryPoints<'_>>,
    ) -> Result<Self> {
        Self::create_with_sink(path, source, boundary, None)
    }

    /// Like [`create`](Self::create), with every frame (the boundary's included) also
    /// sent to `sink` (see [`FrameSink`](crate::FrameSink)).
    pub fn create_with_sink(
        path: impl AsRef<Path>,
        source: DatasetSource,
        boundary: Option<BoundaryPoints<'_>>,
        sink: Option<crate::FrameSink>,
    ) -> Result<Self> {
        let path = path.as_ref();
        if !(source.fps.is_finite() && source.fps > 0.0) {
            return Err(Error::invalid_input(
                path,
                format!("fps {} is not a positive finite rate", source.fps),
            ));
        }
        if let Some((b, n)) = boundary
            && b.len() != n.len()
        {
            return Err(Error::invalid_input(
                path,
                format!("{} boundary points but {} normals", b.len(), n.len()),
            ));
        }
        let mut w = RolloutWriter::create_bare(path)?;
        w.set_sink(sink);
        let mut boundary_points = 0;
        if let Some((b, n)) = boundary {
            let (nx, ny, nz) = columns(n);
            w.write_frame(
                BOUNDARY_TOPIC,
                0.0,
                b,
                &[("nx", &nx), ("ny", &ny), ("nz", &nz)],
            )?;
            boundary_points = b.len();
        }
        Ok(Self {
            w,
            source,
            frames: 0,
            particle_count: None,
            boundary_points,
        })
    }

    /// The final path of the file.
    pub fn path(&self) -> &Path {
        self.w.path()
    }

    /// Frames written so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Writes frame `frame_id` (at time `frame_id / fps`): positions and velocities.
    pub fn write_frame(
        &mut self,
        frame_id: i64,
        positions: &[[f32; 3]],
        velocities: &[[f32; 3]],
    ) -> Result<()> {
        if positions.len() != velocities.len() {
            return Err(Error::invalid_input(
                self.w.path(),
                format!(
                    "frame {frame_id}: {} positions but {} velocities",
                    positions.len(),
                    velocities.len()
                ),
            ));
        }
        let (vx, vy, vz) = columns(velocities);
        self.w.write_frame(
            FLUID_TOPIC,
            frame_id as f64 / self.source.fps,
            positions,
            &[("vx", &vx), ("vy", &vy), ("vz", &vz)],
        )?;
        self.particle_count.get_or_insert(positions.len());
        self.frames += 1;
        Ok(())
    }

    /// Writes the [`DATASET_METADATA`] record (the standard fields of the crate docs plus
    /// `extra`, e.g. the scene and solver settings; the standard fields win on a clash) and
    /// moves the file into place. At least one frame is required.
    pub fn finish(self, extra: BTreeMap<String, String>) -> Result<()> {
        let path = self.w.path().to_path_buf();
        self.finish_at(&path, extra)
    }

    /// Like [`finish`](Self::finish) but puts the file at `path` (same filesystem as
    /// [`path`](Self::path)), e.g. a partial sequence moved aside after a solver failure.
    pub fn finish_at(self, path: &Path, extra: BTreeMap<String, String>) -> Result<()> {
        let mut w = self.w;
        let Some(particle_count) = self.particle_count else {
            return Err(Error::invalid_input(w.path(), "no frames to write"));
        };
        let files: Vec<String> = (self.source.files.iter())
            .map(|f| f.display().to_string())
            .collect();
        let mut metadata = extra;
        metadata.extend([
            ("source_format".to_string(), self.source.format.clone()),
            // One per line: paths may contain commas and spaces.
            ("source_files".to_string(), files.join("\n")),
            ("frame_count".to_string(), self.frames.to_string()),
            ("particle_count".to_string(), particle_count.to_string()),
            (
                "boundary_point_count".to_string(),
                self.boundary_points.to_string(),
            ),
            ("fps".to_string(), self.source.fps.to_string()),
        ]);
        w.write_metadata(DATASET_METADATA, metadata)?;
        w.finish_at(path)
    }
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
