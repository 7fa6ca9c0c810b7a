//! Writes rollouts: one `foxglove.PointCloud` message per frame and topic.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};

use crate::ROLLOUT_METADATA;
use crate::atomic::AtomicFile;
use crate::error::{Error, Result};
use crate::pointcloud::{self, MESSAGE_ENCODING, PointCloud};

/// Uncompressed chunk size. Foxglove loads whole chunks when it seeks, so chunks stay
/// around a megabyte (a 60k-particle frame with speed); larger frames get a chunk each.
const CHUNK_SIZE: u64 = 1 << 20;

struct ChannelState {
    id: u16,
    sequence: u32,
}

/// Gets every frame a writer writes, after the file has it: the topic, the time in
/// nanoseconds (the record's `log_time`) and the encoded `foxglove.PointCloud`, the very
/// bytes of the file's message. E.g. `lf rollout --live` streams them to Foxglove; what it
/// does cannot change the file.
pub type FrameSink = Box<dyn FnMut(&str, u64, &[u8]) + Send>;

/// Writes an MCAP file of point clouds; the file appears at its path only after
/// [`finish`](Self::finish). Dropping the writer without `finish` deletes the partial
/// output and leaves any existing file at the path as it was.
pub struct RolloutWriter {
    path: PathBuf,
    mcap: Option<Writer<AtomicFile>>,
    schema_id: u16,
    channels: BTreeMap<String, ChannelState>,
    sink: Option<FrameSink>,
}

impl RolloutWriter {
    /// Starts a rollout at `path` with the run's settings as the
    /// [`ROLLOUT_METADATA`] metadata record.
    pub fn create(path: impl AsRef<Path>, metadata: BTreeMap<String, String>) -> Result<Self> {
        Self::create_named(path, ROLLOUT_METADATA, metadata)
    }

    /// Like [`create`](Self::create) but names the metadata record, for other file kinds
    /// (datasets) that share this layout.
    pub fn create_named(
        path: impl AsRef<Path>,
        metadata_name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<Self> {
        let mut writer = Self::create_bare(path)?;
        writer.write_metadata(metadata_name, metadata)?;
        Ok(writer)
    }

    /// A writer with the schema but no metadata record yet, for files whose metadata is
    /// only known at the end (e.g. a dataset's frame count); MCAP allows metadata records
    /// anywhere before the summary.
    pub(crate) fn create_bare(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let file = AtomicFile::create(&path)?;
        let options = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .chunk_size(Some(CHUNK_SIZE))
            .library(concat!("lf-data/", env!("CARGO_PKG_VERSION")));
        let mut mcap = options
            .create(file)
            .map_err(|e| Error::mcap(&path, "writing the MCAP header", e))?;
        let (name, encoding, data) = pointcloud::schema();
        let schema_id = mcap
            .add_schema(name, encoding, &data)
            .map_err(|e| Error::mcap(&path, "writing the foxglove.PointCloud schema", e))?;
        Ok(Self {
            path,
            mcap: Some(mcap),
            schema_id,
            channels: BTreeMap::new(),
            sink: None,
        })
    }

    /// Sends every frame written from now on to `sink` too (see [`FrameSink`]); `None`
    /// stops it.
    pub fn set_sink(&mut self, sink: Option<FrameSink>) {
        self.sink = sink;
    }

    /// The final path of the file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Adds another MCAP Metadata record (e.g. the scene or the model's settings).
    pub fn write_metadata(&mut self, name: &str, metadata: BTreeMap<String, String>) -> Result<()> {
        let record = Metadata {
            name: name.to_string(),
            metadata,
        };
        let path = &self.path;
        self.mcap
            .as_mut()
            .expect("writer present until finish")
            .write_metadata(&record)
            .map_err(|e| Error::mcap(path, format!("writing metadata `{name}`"), e))
    }

    /// Writes one frame on `topic`: a point cloud at simulation time `time_s` with the
    /// positions as `x, y, z` and then `fields`, each one f32 per point (e.g.
    /// `[("speed", &speed)]`, or `nx, ny, nz` for boundary normals). The channel is created
    /// on a topic's first frame; frames should come in time order.
    pub fn write_frame(
        &mut self,
        topic: &str,
        time_s: f64,
        positions: &[[f32; 3]],
        fields: &[(&str, &[f32])],
    ) -> Result<()> {
        let path = &self.path;
        let time_ns = pointcloud::seconds_to_ns(time_s).ok_or_else(|| {
            Error::invalid_input(
                path,
                format!("frame time {time_s} s on `{topic}` is not a non-negative finite time"),
            )
        })?;
        let encoded = PointCloud::from_columns(time_ns, positions, fields)
            .and_then(|cloud| cloud.encode())
            .map_err(|e| Error::invalid_input(path, format!("frame on `{topic}`: {e}")))?;
        let mcap = self.mcap.as_mut().expect("writer present until finish");
        let channel = match self.channels.get_mut(topic) {
            Some(c) => c,
            None => {
                let id = mcap
                    .add_channel(self.schema_id, topic, MESSAGE_ENCODING, &BTreeMap::new())
                    .map_err(|e| Error::mcap(path, format!("adding channel `{topic}`"), e))?;
                self.channels
                    .entry(topic.to_string())
                    .or_insert(ChannelState { id, sequence: 0 })
            }
        };
        let header = MessageHeader {
            channel_id: channel.id,
            sequence: channel.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        channel.sequence = channel.sequence.wrapping_add(1);
        mcap.write_to_known_channel(&header, &encoded)
            .map_err(|e| Error::mcap(path, format!("writing a frame on `{topic}`"), e))?;
        if let Some(sink) = self.sink.as_mut() {
            sink(topic, time_ns, &encoded);
        }
        Ok(())
    }

    /// Writes the summary and index, syncs, and moves the file into place.
    pub fn finish(self) -> Result<()> {
        let path = self.path.clone();
        self.finish_at(&path)
    }

    /// Like [`finish`](Self::finish) but moves the file to `path` (on the same
    /// filesystem as [`path`](Self::path)).
    pub fn finish_at(mut self, path: &Path) -> Result<()> {
        let mut mcap = self.mcap.take().expect("writer present until finish");
        mcap.finish()
            .map_err(|e| Error::mcap(path, "writing the MCAP summary", e))?;
        let mut file = mcap.into_inner();
        file.retarget(path);
        file.commit()
    }
}

impl Drop for RolloutWriter {
    fn drop(&mut self) {
        if let Some(mcap) = self.mcap.take() {
            // Not finished: skip writing a summary (mcap's Drop would) and let the
            // AtomicFile delete the temporary.
            drop(mcap.into_inner());
        }
    }
}
