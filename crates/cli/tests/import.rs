//! `lf import`: the shared fixtures (SPlisHSPlasH VTK, a CConv record) and a small BGEO
//! series written here become dataset files that `lf_data::read_dataset` reads back with
//! the importers' frames; bad input gives one `error:` line naming the file or flag.

use std::path::PathBuf;
use std::process::{Command, Output};

use lf_data::{find_vtk_series, read_dataset, read_dlf_record, read_vtk_series};

/// `../shared/fixtures/formats/<rel>` (or under `$LF_SHARED`), for a test that starts with
/// `require_shared!` on it (skipped, saying so, where it is missing).
fn shared(rel: &str) -> PathBuf {
    lf_test_support::shared_path("fixtures/formats").join(rel)
}

const VTK: &str = "fixtures/formats/splishsplash/vtk";
const RECORD: &str = "fixtures/formats/dlf_record.msgpack.zst";

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lf-import-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn lf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lf"))
        .args(args)
        .output()
        .expect("running lf")
}

fn ok(run: &Output) -> String {
    let err = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(run.status.success(), "lf import failed:\n{err}");
    err
}

fn one_error(run: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    for n in needles {
        assert!(lines[0].contains(n), "{n:?} not in {}", lines[0]);
    }
}

#[test]
fn vtk_directory_imports_with_the_prefix_found() {
    lf_test_support::require_shared!(VTK);
    let dir = scratch("vtk");
    let out = dir.join("vtk.mcap");
    let from = shared("splishsplash/vtk");
    let err = ok(&lf(&[
        "import",
        "--format",
        "vtk",
        "--from",
        from.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]));
    assert!(err.contains("6 frames of 1000 particles"), "{err}");
    let (frames, meta) = read_dataset(&out).unwrap();
    let want = read_vtk_series(&find_vtk_series(&from, "ParticleData_fluid0_").unwrap()).unwrap();
    assert_eq!(frames, want);
    assert_eq!(meta["source_format"], "splishsplash-vtk");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn dlf_record_imports_with_its_boundary() {
    lf_test_support::require_shared!(RECORD);
    let dir = scratch("dlf");
    let out = dir.join("sub/dlf.mcap");
    let from = shared("dlf_record.msgpack.zst");
    ok(&lf(&[
        "import",
        "--format",
        "dlf",
        "--from",
        from.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--fps",
        "25",
    ]));
    let (frames, meta) = read_dataset(&out).unwrap();
    assert_eq!(frames, read_dlf_record(&from).unwrap());
    assert!(frames.box_positions.is_some());
    assert_eq!(meta["fps"], "25");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A BGEO V5 file as partio writes it: position (x y z 1), `id` int, `velocity` vector.
fn bgeo(x: &[[f32; 3]], v: &[[f32; 3]], ids: &[i32]) -> Vec<u8> {
    let mut o = b"BgeoV".to_vec();
    for n in [5, x.len() as i32, 0, 0, 0, 2, 0, 0, 0] {
        o.extend(n.to_be_bytes());
    }
    for (name, size, ty) in [("id", 1u16, 1i32), ("velocity", 3, 5)] {
        o.extend((name.len() as u16).to_be_bytes());
        o.extend(name.as_bytes());
        o.extend(size.to_be_bytes());
        o.extend(ty.to_be_bytes());
        o.extend(vec![0u8; 4 * size as usize]);
    }
    for i in 0..x.len() {
        for c in [x[i][0], x[i][1], x[i][2], 1.0] {
            o.extend(c.to_be_bytes());
        }
        o.extend(ids[i].to_be_bytes());
        for c in v[i] {
            o.extend(c.to_be_bytes());
        }
    }
    o.extend([0x00, 0xff]);
    o
}

#[test]
fn bgeo_series_imports_sorted_by_id_and_frame() {
    let dir = scratch("bgeo");
    let src = dir.join("partio");
    std::fs::create_dir_all(&src).unwrap();
    for k in [1, 2, 11] {
        let s = k as f32;
        let x = [[s, 0.5, -0.5], [0.25, s, 2.0]];
        let v = [[0.1, 0.2, 0.3], [-s, 0.0, 1.0]];
        std::fs::write(
            src.join(format!("ParticleData_Fluid_{k}.bgeo")),
            bgeo(&x, &v, &[1, 0]),
        )
        .unwrap();
    }
    let out = dir.join("bgeo.mcap");
    ok(&lf(&[
        "import",
        "--format",
        "bgeo",
        "--from",
        src.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]));
    let (frames, meta) = read_dataset(&out).unwrap();
    assert_eq!(frames.frame_ids, [1, 2, 11]);
    // id 0 (written second) comes first.
    assert_eq!(frames.positions[2], [[0.25, 11.0, 2.0], [11.0, 0.5, -0.5]]);
    assert_eq!(frames.velocities[2][0], [-11.0, 0.0, 1.0]);
    assert_eq!(meta["source_format"], "splishsplash-partio-bgeo");

    // A second series in the same directory needs --prefix.
    std::fs::write(
        src.join("ParticleData_Other_1.bgeo"),
        bgeo(&[[0.0; 3]], &[[0.0; 3]], &[0]),
    )
    .unwrap();
    let args = |extra: &[&str]| {
        let mut v = vec![
            "import",
            "--format",
            "bgeo",
            "--from",
            src.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        v.extend_from_slice(extra);
        lf(&v)
    };
    one_error(
        &args(&[]),
        &["several series", "ParticleData_Fluid_", "--prefix"],
    );
    ok(&args(&["--prefix", "ParticleData_Other_"]));
    assert_eq!(read_dataset(&out).unwrap().0.positions[0].len(), 1);

    // A truncated frame names the file; the old output stays as it was.
    let bad = bgeo(&[[1.0; 3]], &[[0.0; 3]], &[0]);
    std::fs::write(
        src.join("ParticleData_Other_2.bgeo"),
        &bad[..bad.len() - 10],
    )
    .unwrap();
    one_error(
        &args(&["--prefix", "ParticleData_Other_"]),
        &["ParticleData_Other_2.bgeo", "truncated"],
    );
    assert_eq!(read_dataset(&out).unwrap().0.len(), 1);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_input_is_one_error_line() {
    let dir = scratch("bad");
    let out = dir.join("x.mcap");
    let o = out.to_str().unwrap();
    one_error(
        &lf(&[
            "import",
            "--format",
            "vtk",
            "--from",
            "/nonexistent/dir",
            "--out",
            o,
        ]),
        &["/nonexistent/dir"],
    );
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    one_error(
        &lf(&[
            "import",
            "--format",
            "bgeo",
            "--from",
            empty.to_str().unwrap(),
            "--out",
            o,
        ]),
        &["no `<name><k>.bgeo` frame files"],
    );
    one_error(
        &lf(&[
            "import",
            "--format",
            "dlf",
            "--from",
            empty.to_str().unwrap(),
            "--out",
            o,
        ]),
        &["not a directory"],
    );
    // A valid series with a bad flag: the shared VTK export (this case alone is skipped,
    // saying so, without it).
    if let Some(vtk) = lf_test_support::shared(VTK) {
        one_error(
            &lf(&[
                "import",
                "--format",
                "vtk",
                "--from",
                vtk.to_str().unwrap(),
                "--out",
                o,
                "--fps",
                "0",
            ]),
            &["--fps"],
        );
    }
    assert!(!out.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}
