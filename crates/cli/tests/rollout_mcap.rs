//! `lf rollout` end to end: run the binary on the small example scene, read the MCAP back
//! with the `mcap` crate itself, and compare every frame with the same rollout run
//! in-process on the same adapter (bit for bit).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use lf_data::pointcloud::{FLOAT32, PointCloud, seconds_to_ns};
use lf_scene::{REMOVAL_INTERVAL, Scene, remove_out_of_scene};
use lf_sim::{NetworkConfig, ParticleSet, Simulator, Weights};

const FRAMES: u32 = 3;

fn workspace(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

fn scene_path() -> PathBuf {
    workspace("assets/scenes/example_small.json")
}

/// The paper's weights under `../shared` (or `$LF_SHARED`); a test using them starts with
/// `require_shared!(PRETRAINED)` (skipped, saying so, without them).
const PRETRAINED: &str = "fixtures/dlf/dlf_pretrained.safetensors";

fn model_path() -> PathBuf {
    lf_test_support::shared_path(PRETRAINED)
}

fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lf-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Positions and speeds of every frame 0..=FRAMES, and the adapter.
struct Expected {
    positions: Vec<Vec<[f32; 3]>>,
    speeds: Vec<Vec<f32>>,
    adapter: String,
}

/// The rollout run in-process exactly as `lf rollout` runs it (emission, removal, step).
fn in_process_rollout() -> Expected {
    let scene = Scene::load(scene_path()).expect("scene");
    let weights = Weights::load(&model_path(), &NetworkConfig::default()).expect("weights");
    let gpu = lf_test_support::gpu();
    let boundary = scene.boundary();
    let mut fluid = scene.initial_fluid();
    let speeds = |v: &[[f32; 3]]| -> Vec<f32> {
        v.iter()
            .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
            .collect()
    };
    let mut sim = Simulator::new(
        &gpu,
        &weights,
        ParticleSet {
            boundary_positions: &boundary.positions,
            boundary_normals: &boundary.normals,
            positions: &fluid.positions,
            velocities: &fluid.velocities,
        },
    )
    .expect("simulator");
    let mut frames = vec![fluid.positions.clone()];
    let mut speed = vec![speeds(&fluid.velocities)];
    for step in 0..FRAMES {
        let mut changed = false;
        if let Some(new) = scene.emit(step).filter(|_| step > 0) {
            fluid.append(&new);
            changed = true;
        }
        if let (Some(bounds), true) = (scene.removal_bounds(), step % REMOVAL_INTERVAL == 0) {
            changed |=
                remove_out_of_scene(&mut fluid.positions, &mut fluid.velocities, &bounds) > 0;
        }
        if changed {
            sim.set_fluid(&fluid.positions, &fluid.velocities);
        }
        sim.step().expect("step");
        fluid.positions = sim.positions();
        fluid.velocities = sim.velocities();
        frames.push(fluid.positions.clone());
        speed.push(speeds(&fluid.velocities));
    }
    Expected {
        positions: frames,
        speeds: speed,
        adapter: gpu.describe(),
    }
}

fn bits(v: &[[f32; 3]]) -> Vec<u32> {
    v.iter().flatten().map(|x| x.to_bits()).collect()
}

fn field_names(pc: &PointCloud) -> Vec<(String, u32, u32)> {
    pc.fields
        .iter()
        .map(|f| (f.name.clone(), f.offset, f.numeric_type))
        .collect()
}

#[test]
fn rollout_writes_foxglove_point_clouds_matching_the_engine() {
    lf_test_support::require_shared!(PRETRAINED);
    let dir = scratch_dir("rollout-mcap");
    let out = dir.join("r.mcap");
    let run = Command::new(env!("CARGO_BIN_EXE_lf"))
        .arg("rollout")
        .arg("--scene")
        .arg(scene_path())
        .arg("--model")
        .arg(model_path())
        .args(["--frames", &FRAMES.to_string()])
        .arg("--out")
        .arg(&out)
        .output()
        .expect("running lf");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "lf rollout failed: {stderr}");
    assert!(
        stderr.contains("adapter: "),
        "every command prints its adapter: {stderr}"
    );
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["r.mcap"], "only the output, no temporaries");

    let bytes = std::fs::read(&out).unwrap();

    // The summary, through the mcap crate's own reader.
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("the file has a summary");
    assert_eq!(summary.schemas.len(), 1, "{summary:?}");
    let schema = summary.schemas.values().next().unwrap();
    assert_eq!(
        (schema.name.as_str(), schema.encoding.as_str()),
        ("foxglove.PointCloud", "protobuf")
    );
    assert!(
        !schema.data.is_empty(),
        "schema carries its FileDescriptorSet"
    );
    let mut topics: Vec<_> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    topics.sort();
    assert_eq!(topics, ["/boundary", "/fluid"]);
    for c in summary.channels.values() {
        assert_eq!(c.message_encoding, "protobuf", "{}", c.topic);
        assert_eq!(
            c.schema.as_ref().map(|s| s.name.as_str()),
            Some("foxglove.PointCloud"),
            "{}",
            c.topic
        );
    }
    let stats = summary.stats.as_ref().expect("statistics");
    assert_eq!(
        stats.message_count,
        1 + FRAMES as u64 + 1,
        "one boundary + frames 0..=FRAMES"
    );

    // The settings record.
    assert_eq!(summary.metadata_indexes.len(), 1);
    let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).expect("metadata");
    assert_eq!(meta.name, "lfluids.rollout");
    let Expected {
        positions: expected,
        speeds: expected_speed,
        adapter,
    } = in_process_rollout();
    // The summary names the fastest particle of frames 1..=FRAMES, as the file has it.
    let (top, at) = (1..=FRAMES)
        .map(|k| {
            (
                expected_speed[k as usize]
                    .iter()
                    .copied()
                    .fold(0.0f32, f32::max),
                k,
            )
        })
        .fold((0.0f32, 0), |best, x| if x.0 > best.0 { x } else { best });
    let line = format!("fastest particle: {top:.2} m/s at frame {at}");
    assert!(stderr.contains(&line), "no {line:?} in {stderr}");
    let m: &BTreeMap<String, String> = &meta.metadata;
    assert_eq!(m["scene"], scene_path().display().to_string());
    assert_eq!(m["model"], model_path().display().to_string());
    assert_eq!(m["frames"], FRAMES.to_string());
    assert_eq!(m["dt"], "0.02");
    assert_eq!(m["adapter"], adapter);
    assert_eq!(m["initial_fluid_particles"], "1000");

    // Every message, streamed with the mcap crate; payloads decoded as foxglove.PointCloud.
    let scene = Scene::load(scene_path()).unwrap();
    let boundary = scene.boundary();
    let mut fluid_frames = Vec::new();
    let mut boundary_messages = 0;
    for message in mcap::MessageStream::new(&bytes).expect("message stream") {
        let message = message.expect("message");
        assert_eq!(message.log_time, message.publish_time);
        let pc = PointCloud::decode(&message.data).expect("a foxglove.PointCloud");
        assert_eq!(pc.frame_id, "world");
        assert_eq!(
            pc.time_ns().unwrap(),
            message.log_time,
            "timestamp = log_time"
        );
        let frame = pc.to_frame().unwrap();
        match message.channel.topic.as_str() {
            "/boundary" => {
                boundary_messages += 1;
                assert_eq!(message.log_time, 0);
                assert_eq!(pc.point_stride, 24);
                let want: Vec<_> = ["x", "y", "z", "nx", "ny", "nz"]
                    .iter()
                    .enumerate()
                    .map(|(i, n)| (n.to_string(), 4 * i as u32, FLOAT32))
                    .collect();
                assert_eq!(field_names(&pc), want);
                assert_eq!(
                    bits(&frame.positions),
                    bits(&boundary.positions),
                    "boundary points"
                );
                for (axis, name) in ["nx", "ny", "nz"].iter().enumerate() {
                    let col: Vec<u32> = frame
                        .field(name)
                        .unwrap()
                        .iter()
                        .map(|x| x.to_bits())
                        .collect();
                    let want: Vec<u32> =
                        boundary.normals.iter().map(|n| n[axis].to_bits()).collect();
                    assert_eq!(col, want, "boundary normals {name}");
                }
            }
            "/fluid" => {
                let k = fluid_frames.len() as u64;
                assert_eq!(message.log_time, k * 20_000_000, "frame {k} at k·0.02 s");
                assert_eq!(Some(message.log_time), seconds_to_ns(k as f64 * 0.02));
                assert_eq!(message.sequence as u64, k);
                assert_eq!(pc.point_stride, 16);
                let want: Vec<_> = ["x", "y", "z", "speed"]
                    .iter()
                    .enumerate()
                    .map(|(i, n)| (n.to_string(), 4 * i as u32, FLOAT32))
                    .collect();
                assert_eq!(field_names(&pc), want);
                fluid_frames.push(frame);
            }
            other => panic!("unexpected topic {other}"),
        }
    }
    assert_eq!(boundary_messages, 1);
    assert_eq!(fluid_frames.len(), expected.len());
    for (k, (frame, want)) in fluid_frames.iter().zip(&expected).enumerate() {
        assert_eq!(frame.positions.len(), 1000, "frame {k}");
        assert!(
            bits(&frame.positions) == bits(want),
            "frame {k}: positions differ from the in-process rollout"
        );
        let speed: Vec<u32> = frame
            .field("speed")
            .unwrap()
            .iter()
            .map(|x| x.to_bits())
            .collect();
        let want: Vec<u32> = expected_speed[k].iter().map(|x| x.to_bits()).collect();
        assert!(
            speed == want,
            "frame {k}: speeds differ from the in-process rollout"
        );
    }
    // The fluid moved: the comparison is not of three copies of frame 0.
    assert_ne!(
        bits(&fluid_frames[0].positions),
        bits(&fluid_frames[FRAMES as usize].positions)
    );

    // And lf-data's own reader agrees with the raw stream.
    let read = lf_data::read_point_clouds(&out, lf_data::FLUID_TOPIC).unwrap();
    assert_eq!(read, fluid_frames);
    std::fs::remove_dir_all(&dir).unwrap();
}
