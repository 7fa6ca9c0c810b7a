//! Reads back the point clouds and metadata that `RolloutWriter` writes.
//!
//! Files are read whole into memory; rollouts are tens to hundreds of MB.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use mcap::MessageStream;
use mcap::read::LinearReader;
use mcap::records::Record;

use crate::error::{Error, Result};
use crate::pointcloud::{MESSAGE_ENCODING, PointCloud, PointCloudFrame, SCHEMA_NAME};

fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::io(path, "reading the file", e))
}

/// All `foxglove.PointCloud` frames on `topic`, in file order (the order written).
/// A topic that is not in the file is an error that lists the topics it has.
pub fn read_point_clouds(path: impl AsRef<Path>, topic: &str) -> Result<Vec<PointCloudFrame>> {
    let path = path.as_ref();
    let bytes = read_file(path)?;
    let stream = MessageStream::new(&bytes).map_err(|e| Error::mcap(path, "opening MCAP", e))?;
    let mut frames = Vec::new();
    let mut topics = BTreeSet::new();
    for message in stream {
        let message = message.map_err(|e| Error::mcap(path, "reading messages", e))?;
        let channel = &message.channel;
        if channel.topic != topic {
            topics.insert(channel.topic.clone());
            continue;
        }
        let schema = channel.schema.as_ref().map(|s| s.name.as_str());
        if channel.message_encoding != MESSAGE_ENCODING || schema != Some(SCHEMA_NAME) {
            return Err(Error::format(
                path,
                format!(
                    "topic `{topic}` has {} messages of schema {:?}, expected {MESSAGE_ENCODING} {SCHEMA_NAME}",
                    channel.message_encoding, schema
                ),
            ));
        }
        let frame = PointCloud::decode(&message.data)
            .and_then(|pc| pc.to_frame())
            .map_err(|e| {
                Error::format(
                    path,
                    format!("message {} on `{topic}`: {e}", message.sequence),
                )
            })?;
        frames.push(frame);
    }
    if frames.is_empty() {
        return Err(Error::format(
            path,
            format!("no messages on topic `{topic}` (the file has: {topics:?})"),
        ));
    }
    Ok(frames)
}

/// All Metadata records, by name. (MCAP allows repeated names; the last one wins.)
pub fn read_metadata(path: impl AsRef<Path>) -> Result<BTreeMap<String, BTreeMap<String, String>>> {
    let path = path.as_ref();
    let bytes = read_file(path)?;
    let reader = LinearReader::new(&bytes).map_err(|e| Error::mcap(path, "opening MCAP", e))?;
    let mut out = BTreeMap::new();
    // A linear scan rather than the summary index: it also validates the file end to end
    // (without decompressing chunks), so a truncated file is reported, not half-read.
    for record in reader {
        if let Record::Metadata(m) = record.map_err(|e| Error::mcap(path, "reading records", e))? {
            out.insert(m.name, m.metadata);
        }
    }
    Ok(out)
}
