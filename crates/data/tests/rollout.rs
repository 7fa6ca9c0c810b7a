//! Round trips of rollouts through MCAP files, and the failure paths.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use lf_data::{
    BOUNDARY_TOPIC, ErrorKind, FLUID_TOPIC, PointCloudFrame, ROLLOUT_METADATA, RolloutWriter,
    read_metadata, read_point_clouds,
};
use lf_scene::rng::SplitMix64 as Rng;

/// Uniform in [−1, 1) on 24 bits.
fn unit(rng: &mut Rng) -> f32 {
    (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
}

fn points(rng: &mut Rng, n: usize) -> Vec<[f32; 3]> {
    (0..n).map(|_| [unit(rng), unit(rng), unit(rng)]).collect()
}

fn column(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| unit(rng)).collect()
}

/// A fresh directory per test, removed on success.
struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("lf-data-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }
    fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
    fn entries(&self) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(&self.0)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = fs::remove_dir_all(&self.0);
        }
    }
}

fn settings() -> BTreeMap<String, String> {
    BTreeMap::from([
        ("scene".to_string(), "canyon.json".to_string()),
        ("dt".to_string(), "0.02".to_string()),
        (
            "model".to_string(),
            "pretrained_model_weights.safetensors".to_string(),
        ),
    ])
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn assert_frame_eq(
    got: &PointCloudFrame,
    time_s: f64,
    pos: &[[f32; 3]],
    fields: &[(&str, &[f32])],
) {
    assert_eq!(got.time_s.to_bits(), time_s.to_bits(), "time");
    assert_eq!(
        bits(got.positions.as_flattened()),
        bits(pos.as_flattened()),
        "positions"
    );
    assert_eq!(got.fields.len(), fields.len());
    for ((name, col), (want_name, want)) in got.fields.iter().zip(fields) {
        assert_eq!(name, want_name);
        assert_eq!(bits(col), bits(want), "field {name}");
    }
}

/// Writes `frames` fluid frames with speed plus one boundary frame with normals.
fn write_rollout(
    path: &Path,
    rng: &mut Rng,
    frames: usize,
    n: usize,
) -> Vec<(f64, Vec<[f32; 3]>, Vec<f32>)> {
    let mut w = RolloutWriter::create(path, settings()).unwrap();
    let boundary = points(rng, n / 2);
    let normals: Vec<Vec<f32>> = (0..3).map(|_| column(rng, n / 2)).collect();
    w.write_frame(
        BOUNDARY_TOPIC,
        0.0,
        &boundary,
        &[
            ("nx", &normals[0]),
            ("ny", &normals[1]),
            ("nz", &normals[2]),
        ],
    )
    .unwrap();
    let mut written = Vec::new();
    for k in 0..frames {
        let t = k as f64 / 50.0;
        let pos = points(rng, n);
        let speed = column(rng, n);
        w.write_frame(FLUID_TOPIC, t, &pos, &[("speed", &speed)])
            .unwrap();
        written.push((t, pos, speed));
    }
    w.finish().unwrap();

    let b = read_point_clouds(path, BOUNDARY_TOPIC).unwrap();
    assert_eq!(b.len(), 1);
    assert_frame_eq(
        &b[0],
        0.0,
        &boundary,
        &[
            ("nx", &normals[0]),
            ("ny", &normals[1]),
            ("nz", &normals[2]),
        ],
    );
    written
}

#[test]
fn rollout_round_trips_bitwise_on_two_topics() {
    let dir = Scratch::new("roundtrip");
    let path = dir.path("rollout.mcap");
    let mut rng = Rng::new(1);
    let written = write_rollout(&path, &mut rng, 5, 1000);

    let frames = read_point_clouds(&path, FLUID_TOPIC).unwrap();
    assert_eq!(frames.len(), written.len());
    for (got, (t, pos, speed)) in frames.iter().zip(&written) {
        assert_frame_eq(got, *t, pos, &[("speed", speed)]);
        assert_eq!(got.time_ns, (t * 1e9).round() as u64);
    }
    assert_eq!(dir.entries(), ["rollout.mcap"], "no temporary left behind");
}

#[test]
fn metadata_round_trips() {
    let dir = Scratch::new("metadata");
    let path = dir.path("rollout.mcap");
    let mut w = RolloutWriter::create(&path, settings()).unwrap();
    let extra = BTreeMap::from([("particles".to_string(), "3".to_string())]);
    w.write_metadata("lfluids.scene", extra.clone()).unwrap();
    w.write_frame(FLUID_TOPIC, 0.0, &[[1.0, 2.0, 3.0]; 3], &[])
        .unwrap();
    w.finish().unwrap();

    let meta = read_metadata(&path).unwrap();
    assert_eq!(
        meta,
        BTreeMap::from([
            (ROLLOUT_METADATA.to_string(), settings()),
            ("lfluids.scene".to_string(), extra),
        ])
    );
    let frames = read_point_clouds(&path, FLUID_TOPIC).unwrap();
    assert!(frames[0].fields.is_empty());
}

#[test]
fn frames_larger_than_a_chunk_round_trip() {
    let dir = Scratch::new("bigframes");
    let path = dir.path("big.mcap");
    let mut rng = Rng::new(2);
    // 100k points with speed is 1.6 MB per frame: each frame closes a 1 MiB chunk.
    let written = write_rollout(&path, &mut rng, 3, 100_000);
    let frames = read_point_clouds(&path, FLUID_TOPIC).unwrap();
    for (got, (t, pos, speed)) in frames.iter().zip(&written) {
        assert_frame_eq(got, *t, pos, &[("speed", speed)]);
    }
}

/// The records other tools (Foxglove) rely on, checked with the mcap crate directly.
#[test]
fn file_has_foxglove_schema_channels_and_sim_time_stamps() {
    let dir = Scratch::new("records");
    let path = dir.path("rollout.mcap");
    write_rollout(&path, &mut Rng::new(3), 3, 10);
    let bytes = fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("summary present");
    assert_eq!(summary.schemas.len(), 1);
    let schema = summary.schemas.values().next().unwrap();
    assert_eq!(
        (schema.name.as_str(), schema.encoding.as_str()),
        ("foxglove.PointCloud", "protobuf")
    );
    let mut topics: Vec<_> = summary
        .channels
        .values()
        .map(|c| (c.topic.clone(), c.message_encoding.clone()))
        .collect();
    topics.sort();
    assert_eq!(
        topics,
        [
            ("/boundary".to_string(), "protobuf".to_string()),
            ("/fluid".to_string(), "protobuf".to_string())
        ]
    );
    assert!(!summary.chunk_indexes.is_empty());
    assert!(
        summary
            .chunk_indexes
            .iter()
            .all(|c| c.compression == "zstd")
    );
    let times: Vec<(String, u64, u64)> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.channel.topic.clone(), m.log_time, m.publish_time)
        })
        .collect();
    assert_eq!(
        times,
        [
            ("/boundary".to_string(), 0, 0),
            ("/fluid".to_string(), 0, 0),
            ("/fluid".to_string(), 20_000_000, 20_000_000),
            ("/fluid".to_string(), 40_000_000, 40_000_000),
        ]
    );
}

#[test]
fn finish_replaces_an_existing_file() {
    let dir = Scratch::new("replace");
    let path = dir.path("rollout.mcap");
    fs::write(&path, b"previous contents").unwrap();
    write_rollout(&path, &mut Rng::new(4), 2, 10);
    assert_eq!(read_point_clouds(&path, FLUID_TOPIC).unwrap().len(), 2);
    assert_eq!(dir.entries(), ["rollout.mcap"]);
}

#[test]
fn dropped_writer_leaves_existing_file_and_no_temporary() {
    let dir = Scratch::new("dropped");
    let good = dir.path("good.mcap");
    write_rollout(&good, &mut Rng::new(5), 2, 10);
    let before = fs::read(&good).unwrap();
    {
        let mut w = RolloutWriter::create(&good, settings()).unwrap();
        w.write_frame(FLUID_TOPIC, 0.0, &[[0.0; 3]; 4], &[])
            .unwrap();
        assert_eq!(dir.entries().len(), 2, "temporary exists while writing");
        // Dropped without finish, as on an error path.
    }
    assert_eq!(fs::read(&good).unwrap(), before);
    assert_eq!(dir.entries(), ["good.mcap"]);

    // A fresh path: nothing appears at all.
    let fresh = dir.path("fresh.mcap");
    drop(RolloutWriter::create(&fresh, settings()).unwrap());
    assert_eq!(dir.entries(), ["good.mcap"]);
}

#[test]
fn invalid_frames_are_rejected_with_the_file_and_field() {
    let dir = Scratch::new("invalid");
    let path = dir.path("bad.mcap");
    let mut w = RolloutWriter::create(&path, settings()).unwrap();
    let err = w
        .write_frame(FLUID_TOPIC, 0.0, &[[0.0; 3]; 2], &[("speed", &[1.0])])
        .unwrap_err();
    assert!(matches!(err.kind(), ErrorKind::InvalidInput(_)));
    let msg = err.to_string();
    assert!(
        msg.contains("bad.mcap") && msg.contains("speed") && msg.contains("/fluid"),
        "{msg}"
    );
    let err = w.write_frame(FLUID_TOPIC, -1.0, &[], &[]).unwrap_err();
    assert!(err.to_string().contains("-1 s"), "{err}");
    drop(w);
    assert!(dir.entries().is_empty());
}

#[test]
fn truncated_file_is_a_clear_error_naming_the_file() {
    let dir = Scratch::new("truncated");
    let path = dir.path("rollout.mcap");
    write_rollout(&path, &mut Rng::new(6), 4, 200);
    let bytes = fs::read(&path).unwrap();
    let cut = dir.path("cut.mcap");
    fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();

    let err = read_point_clouds(&cut, FLUID_TOPIC).unwrap_err();
    let msg = err.to_string();
    assert_eq!(err.path(), cut);
    assert!(
        msg.contains("cut.mcap") && msg.contains("truncated"),
        "{msg}"
    );
    let err = read_metadata(&cut).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("cut.mcap") && msg.contains("truncated"),
        "{msg}"
    );
}

#[test]
fn non_mcap_file_is_a_clear_error_naming_the_file() {
    let dir = Scratch::new("notmcap");
    let path = dir.path("notes.mcap");
    fs::write(&path, "this is a text file, not a recording\n".repeat(10)).unwrap();
    for err in [
        read_point_clouds(&path, FLUID_TOPIC).unwrap_err(),
        read_metadata(&path).unwrap_err(),
    ] {
        let msg = err.to_string();
        assert!(
            msg.contains("notes.mcap") && msg.contains("not an MCAP file"),
            "{msg}"
        );
    }
    let missing = dir.path("missing.mcap");
    let err = read_point_clouds(&missing, FLUID_TOPIC).unwrap_err();
    assert!(matches!(err.kind(), ErrorKind::Io { .. }));
    assert!(err.to_string().contains("missing.mcap"), "{err}");
}

#[test]
fn missing_topic_lists_the_topics_present() {
    let dir = Scratch::new("topic");
    let path = dir.path("rollout.mcap");
    write_rollout(&path, &mut Rng::new(7), 1, 5);
    let msg = read_point_clouds(&path, "/velocity")
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("/velocity") && msg.contains("/fluid") && msg.contains("/boundary"),
        "{msg}"
    );
}

#[test]
fn every_truncation_is_an_error_not_a_partial_read() {
    let dir = Scratch::new("cuts");
    let path = dir.path("rollout.mcap");
    write_rollout(&path, &mut Rng::new(8), 3, 50);
    let bytes = fs::read(&path).unwrap();
    let cut = dir.path("cut.mcap");
    for len in (0..bytes.len())
        .step_by(bytes.len() / 40)
        .chain([bytes.len() - 1])
    {
        fs::write(&cut, &bytes[..len]).unwrap();
        for err in [
            read_point_clouds(&cut, FLUID_TOPIC)
                .map(|_| ())
                .unwrap_err(),
            read_metadata(&cut).map(|_| ()).unwrap_err(),
        ] {
            assert!(err.to_string().contains("cut.mcap"), "cut at {len}: {err}");
        }
    }
}
