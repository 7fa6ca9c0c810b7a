//! Importers against the shared fixtures (one SPlisHSPlasH run in several formats) and
//! their expected decoded contents, plus the dataset round trip and failure paths.

use std::path::PathBuf;

use lf_data::{
    DATASET_METADATA, DatasetSource, Frames, find_vtk_series, read_dataset, read_dlf_record,
    read_vtk_frame, read_vtk_series, write_dataset,
};
use safetensors::SafeTensors;

/// `../shared/fixtures/formats/<rel>` (or under `$LF_SHARED`), for a test that starts with
/// `require_shared!` on what it reads (skipped, saying so, where it is missing).
fn fixture(rel: &str) -> PathBuf {
    lf_test_support::shared_path("fixtures/formats").join(rel)
}

const VTK: &str = "fixtures/formats/splishsplash/vtk";
const EXPECTED: &str = "fixtures/formats/expected.safetensors";
const RECORD: &str = "fixtures/formats/dlf_record.msgpack.zst";

struct Expected {
    positions: Vec<Vec<[f32; 3]>>,
    velocities: Vec<Vec<[f32; 3]>>,
    frame_ids: Vec<i64>,
    box_positions: Vec<[f32; 3]>,
    box_normals: Vec<[f32; 3]>,
}

fn expected() -> Expected {
    let bytes = std::fs::read(fixture("expected.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let f32s = |name: &str| -> (Vec<usize>, Vec<f32>) {
        let t = st.tensor(name).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
        let v = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        (t.shape().to_vec(), v)
    };
    let rows =
        |v: &[f32]| -> Vec<[f32; 3]> { v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect() };
    let frames = |name: &str| {
        let (shape, v) = f32s(name);
        v.chunks_exact(shape[1] * 3).map(rows).collect::<Vec<_>>()
    };
    let ids = st.tensor("frame_ids").unwrap();
    assert_eq!(ids.dtype(), safetensors::Dtype::I32);
    Expected {
        positions: frames("positions"),
        velocities: frames("velocities"),
        frame_ids: ids
            .data()
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as i64)
            .collect(),
        box_positions: rows(&f32s("box_positions").1),
        box_normals: rows(&f32s("box_normals").1),
    }
}

fn assert_close(what: &str, got: &[Vec<[f32; 3]>], want: &[Vec<[f32; 3]>]) {
    assert_eq!(got.len(), want.len(), "{what}: frame count");
    for (f, (g, w)) in got.iter().zip(want).enumerate() {
        assert_eq!(g.len(), w.len(), "{what}: frame {f} particle count");
        for (i, (a, b)) in g.iter().zip(w).enumerate() {
            for k in 0..3 {
                assert!(
                    (a[k] - b[k]).abs() <= 1e-6,
                    "{what}: frame {f} particle {i}: {a:?} vs {b:?}"
                );
            }
        }
    }
}

fn vtk_files() -> Vec<PathBuf> {
    find_vtk_series(fixture("splishsplash/vtk"), "ParticleData_fluid0_").unwrap()
}

#[test]
fn vtk_series_matches_expected() {
    lf_test_support::require_shared!(VTK);
    lf_test_support::require_shared!(EXPECTED);
    let files = vtk_files();
    assert_eq!(files.len(), 6);
    let frames = read_vtk_series(&files).unwrap();
    let e = expected();
    assert_close("positions", &frames.positions, &e.positions);
    assert_close("velocities", &frames.velocities, &e.velocities);
    assert_eq!(frames.frame_ids, e.frame_ids);
    assert_eq!(frames.box_positions, None);
}

#[test]
fn dlf_record_matches_expected() {
    lf_test_support::require_shared!(RECORD);
    lf_test_support::require_shared!(EXPECTED);
    let frames = read_dlf_record(fixture("dlf_record.msgpack.zst")).unwrap();
    let e = expected();
    assert_close("positions", &frames.positions, &e.positions);
    assert_close("velocities", &frames.velocities, &e.velocities);
    // The record stores `frame_id` 0..5 (its own 0-based count); expected.safetensors
    // lists the VTK files' 1-based `<k>`. Same frames, so the reader keeps the record's ids.
    let shifted: Vec<i64> = e.frame_ids.iter().map(|k| k - 1).collect();
    assert_eq!(frames.frame_ids, shifted);
    assert_eq!(frames.box_positions.as_deref(), Some(&e.box_positions[..]));
    assert_eq!(frames.box_normals.as_deref(), Some(&e.box_normals[..]));
}

fn round_trip(frames: &Frames, format: &str, files: Vec<PathBuf>, name: &str) {
    let dir = std::env::temp_dir().join(format!("lf-data-import-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("scene.mcap");
    let source = DatasetSource {
        format: format.into(),
        files: files.clone(),
        fps: 50.0,
    };
    write_dataset(&out, frames, &source).unwrap();
    let (back, meta) = read_dataset(&out).unwrap();
    assert_eq!(&back, frames, "{name}: frames differ after the round trip");
    assert_eq!(meta["source_format"], format);
    assert_eq!(meta["frame_count"], frames.len().to_string());
    assert_eq!(
        meta["particle_count"],
        frames.positions[0].len().to_string()
    );
    assert_eq!(meta["fps"], "50");
    assert_eq!(meta["source_files"].lines().count(), files.len());
    let times: Vec<f64> = lf_data::read_point_clouds(&out, lf_data::FLUID_TOPIC)
        .unwrap()
        .iter()
        .map(|f| f.time_s)
        .collect();
    let want: Vec<f64> = frames.frame_ids.iter().map(|&k| k as f64 / 50.0).collect();
    assert_eq!(times, want);
    assert!(
        lf_data::read_metadata(&out)
            .unwrap()
            .contains_key(DATASET_METADATA)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn vtk_round_trip_through_dataset() {
    lf_test_support::require_shared!(VTK);
    let files = vtk_files();
    let frames = read_vtk_series(&files).unwrap();
    round_trip(&frames, "splishsplash-vtk", files, "vtk");
}

#[test]
fn dlf_round_trip_through_dataset_with_boundary() {
    lf_test_support::require_shared!(RECORD);
    let file = fixture("dlf_record.msgpack.zst");
    let frames = read_dlf_record(&file).unwrap();
    assert!(frames.box_positions.is_some());
    round_trip(&frames, "dlf-msgpack-zst", vec![file], "dlf");
}

/// Writes `bytes` to a scratch file named `name` and returns its path.
fn scratch(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lf-data-import-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn vtk_bytes() -> Vec<u8> {
    std::fs::read(&vtk_files()[0]).unwrap()
}

#[test]
fn vtk_truncated_names_file_and_section() {
    lf_test_support::require_shared!(VTK);
    let b = vtk_bytes();
    let p = scratch("trunc_1.vtk", &b[..b.len() / 2]);
    let e = read_vtk_frame(&p).unwrap_err().to_string();
    assert!(e.contains("trunc_1.vtk") && e.contains("truncated"), "{e}");
    assert!(e.contains("attribute `id`") || e.contains("CELL"), "{e}");
}

#[test]
fn vtk_wrong_header_is_reported() {
    lf_test_support::require_shared!(VTK);
    let mut b = vtk_bytes();
    b[2..5].copy_from_slice(b"xyz");
    let p = scratch("magic_1.vtk", &b);
    let e = read_vtk_frame(&p).unwrap_err().to_string();
    assert!(
        e.contains("magic_1.vtk") && e.contains("not a legacy VTK file"),
        "{e}"
    );
}

#[test]
fn vtk_missing_attribute_is_named() {
    lf_test_support::require_shared!(VTK);
    // Renaming the array in its FIELD header removes `velocity` but keeps the layout.
    let mut b = vtk_bytes();
    let at = b.windows(9).position(|w| w == b"velocity ").unwrap();
    b[at..at + 8].copy_from_slice(b"velocitx");
    let p = scratch("novel_1.vtk", &b);
    let e = read_vtk_frame(&p).unwrap_err().to_string();
    assert!(
        e.contains("novel_1.vtk") && e.contains("attribute `velocity` missing"),
        "{e}"
    );
}

#[test]
fn dlf_truncated_and_wrong_magic_are_reported() {
    lf_test_support::require_shared!(RECORD);
    let b = std::fs::read(fixture("dlf_record.msgpack.zst")).unwrap();
    let p = scratch("trunc.msgpack.zst", &b[..b.len() / 2]);
    let e = read_dlf_record(&p).unwrap_err().to_string();
    assert!(e.contains("trunc.msgpack.zst") && e.contains("zstd"), "{e}");
    let p = scratch("plain.msgpack.zst", b"\x96\x80");
    let e = read_dlf_record(&p).unwrap_err().to_string();
    assert!(e.contains("plain.msgpack.zst") && e.contains("zstd"), "{e}");
}

#[test]
fn dlf_missing_key_and_truncated_msgpack_are_named() {
    // A frame map without `pos`.
    let rec = zstd::encode_all(&b"\x91\x81\xa3vel\xc0"[..], 1).unwrap();
    let p = scratch("novel.msgpack.zst", &rec);
    let e = read_dlf_record(&p).unwrap_err().to_string();
    assert!(
        e.contains("novel.msgpack.zst") && e.contains("key `pos` missing"),
        "{e}"
    );
    // A valid zstd stream whose msgpack array promises more frames than it has (from the
    // fixture: this half is skipped without it).
    lf_test_support::require_shared!(RECORD);
    let raw =
        zstd::decode_all(&std::fs::read(fixture("dlf_record.msgpack.zst")).unwrap()[..]).unwrap();
    let rec = zstd::encode_all(&raw[..raw.len() - 100], 1).unwrap();
    let p = scratch("short.msgpack.zst", &rec);
    let e = read_dlf_record(&p).unwrap_err().to_string();
    assert!(
        e.contains("short.msgpack.zst") && e.contains("truncated msgpack"),
        "{e}"
    );
}

/// `_7` and `_07` both read as frame 7: either file could be that frame, so the series is
/// refused with both named (as the BGEO series always was).
#[test]
fn vtk_series_with_a_repeated_frame_number_is_refused() {
    lf_test_support::require_shared!(VTK);
    let dir = std::env::temp_dir().join(format!("lf-data-import-repeat-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for name in ["f_6.vtk", "f_7.vtk", "f_07.vtk"] {
        std::fs::write(dir.join(name), vtk_bytes()).unwrap();
    }
    let e = find_vtk_series(&dir, "f_").unwrap_err().to_string();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(
        e.contains("frame 7 appears twice") && e.contains("f_7.vtk") && e.contains("f_07.vtk"),
        "{e}"
    );
}
