//! `lf suite` on tiny manifests (0.2 m fluid cubes, 64 particles, in a 0.6 m box, 10
//! frames): every output written, a failure named with its kind and frame, a rerun into
//! the same directory resuming (skipping finished runs, same suite.json), and bad input
//! refused with one error naming the file and field.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn lf() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_lf"));
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    c
}

fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/models/cconv_small.safetensors")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lf-suite-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A closed axis-aligned box `lo..hi` as OBJ, faces oriented outward (as the assets').
fn box_obj(lo: [f32; 3], hi: [f32; 3]) -> String {
    let mut s = String::new();
    for i in 0..8 {
        let c = |a: usize| if i >> a & 1 == 1 { hi[a] } else { lo[a] };
        s += &format!("v {} {} {}\n", c(0), c(1), c(2));
    }
    for f in [
        [1, 5, 7],
        [1, 7, 3],
        [2, 4, 8],
        [2, 8, 6],
        [1, 2, 6],
        [1, 6, 5],
        [3, 7, 8],
        [3, 8, 4],
        [1, 3, 4],
        [1, 4, 2],
        [5, 6, 8],
        [5, 8, 7],
    ] {
        s += &format!("f {} {} {}\n", f[0], f[1], f[2]);
    }
    s
}

/// A scene `name`.json: the 0.2 m cube at height `y` with `velocity`, in the 0.6 m box.
fn scene(dir: &Path, name: &str, y: f32, velocity: [f32; 3]) {
    std::fs::write(
        dir.join("box.obj"),
        box_obj([-0.3, 0.0, -0.3], [0.3, 0.6, 0.3]),
    )
    .unwrap();
    std::fs::write(dir.join("cube.obj"), box_obj([-0.1; 3], [0.1; 3])).unwrap();
    let v = format!("[{}, {}, {}]", velocity[0], velocity[1], velocity[2]);
    std::fs::write(
        dir.join(format!("{name}.json")),
        format!(
            r#"{{"name": "{name}", "walls": [{{"path": "box.obj", "translation": [0, 0, 0]}}],
                "fluids": [{{"path": "cube.obj", "velocity": {v}, "translation": [0, {y}, 0],
                             "start": 0, "stop": 1, "step": 1}}]}}"#
        ),
    )
    .unwrap();
}

/// A manifest over `scenes` (name, file), 10 frames each, 2 seeds.
fn manifest(dir: &Path, scenes: &[(&str, &str)], max_density_ratio: f64) -> PathBuf {
    let list: Vec<String> = scenes
        .iter()
        .map(|(n, f)| format!(r#"{{"name": "{n}", "file": "{f}", "frames": 10}}"#))
        .collect();
    let path = dir.join("suite.json");
    std::fs::write(
        &path,
        format!(
            r#"{{"version": 1, "seeds": 2, "jitter_m": 1e-6,
                "thresholds": {{"max_outside_fraction": 0.01, "max_density_ratio": {max_density_ratio},
                               "max_energy_gain": 0.1}},
                "dfsph": {{"cpu": "0.004:1", "gpu": ""}},
                "scenes": [{}]}}"#,
            list.join(", ")
        ),
    )
    .unwrap();
    path
}

fn suite(manifest: &Path, out: &Path, methods: &str) -> Output {
    let o = lf()
        .args(["suite", "--methods", methods])
        .arg("--manifest")
        .arg(manifest)
        .arg("--models")
        .arg(model())
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    eprintln!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn runs_every_method_scene_and_seed_writes_the_outputs_and_resumes() {
    let dir = temp_dir("run");
    scene(&dir, "a", 0.3, [0.3, 0.0, 0.2]);
    scene(&dir, "b", 0.35, [0.0, 0.0, 0.0]);
    let m = manifest(&dir, &[("a", "a.json"), ("b", "b.json")], 1.5);
    let out = dir.join("out");
    let o = suite(&m, &out, "dfsph-cpu,models");
    assert!(o.status.success(), "lf suite failed");
    for f in [
        "suite.json",
        "suite.csv",
        "survival.svg",
        "survival.png",
        "front_a.svg",
        "front_b.svg",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let png = std::fs::read(out.join("survival.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let js = read_json(&out.join("suite.json"));
    let runs = js["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2 * 2 * 2, "2 scenes × 2 methods × 2 seeds");
    assert_eq!(js["summary"].as_array().unwrap().len(), 4);
    assert_eq!(js["references"].as_array().unwrap().len(), 2);
    for r in runs {
        assert!(r["seconds_per_sim_second"].as_f64().unwrap() > 0.0, "{r}");
        if r["failure"].is_null() {
            assert_eq!(r["frames_survived"], 10, "{r}");
            assert!(r["mean_nearest_m"].as_f64().unwrap() >= 0.0, "{r}");
        }
    }
    let methods: Vec<&str> = js["summary"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["method"].as_str().unwrap())
        .collect();
    assert_eq!(
        methods,
        [
            "dfsph-cpu-0.004-1",
            "model-cconv_small",
            "dfsph-cpu-0.004-1",
            "model-cconv_small"
        ]
    );
    let csv = std::fs::read_to_string(out.join("suite.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + runs.len(), "{csv}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("survived min/med/max"), "{stdout}");
    let svg = std::fs::read_to_string(out.join("survival.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("model-cconv_small"));
    assert_eq!(std::fs::read_dir(out.join("runs")).unwrap().count(), 8 + 2);

    // A rerun skips every finished run and writes the same suite.json.
    let first = std::fs::read_to_string(out.join("suite.json")).unwrap();
    let o = suite(&m, &out, "dfsph-cpu,models");
    assert!(o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !err.contains(" seed ") && !err.contains("reference:"),
        "{err}"
    );
    let second = std::fs::read_to_string(out.join("suite.json")).unwrap();
    if second != first {
        let diff: Vec<_> = first
            .lines()
            .zip(second.lines())
            .filter(|(a, b)| a != b)
            .collect();
        panic!("suite.json changed on the rerun: {diff:?}");
    }

    // A run killed before its record was written reruns alone.
    std::fs::remove_file(out.join("runs/model-cconv_small__b__seed1.json")).unwrap();
    let o = suite(&m, &out, "dfsph-cpu,models");
    assert!(o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.matches(" seed ").count(), 1, "{err}");
    assert!(err.contains("b model-cconv_small seed 1"), "{err}");
    assert_eq!(
        read_json(&out.join("suite.json"))["runs"]
            .as_array()
            .unwrap()
            .len(),
        8
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn failures_are_named_with_their_kind_and_frame() {
    let dir = temp_dir("fail");
    // The fluid starts above the box: outside it from the first frame.
    scene(&dir, "outside", 2.0, [0.0, 0.0, 0.0]);
    scene(&dir, "inside", 0.3, [0.0, 0.0, 0.0]);
    let m = manifest(&dir, &[("outside", "outside.json")], 1.5);
    let out = dir.join("out");
    assert!(suite(&m, &out, "dfsph-cpu").status.success());
    let js = read_json(&out.join("suite.json"));
    for r in js["runs"].as_array().unwrap() {
        assert_eq!(r["failure"]["kind"], "outside", "{r}");
        assert_eq!(r["failure"]["frame"], 1, "{r}");
        assert_eq!(r["frames_survived"], 0, "{r}");
    }
    let s = &js["summary"][0];
    assert_eq!(s["failed_seeds"], 2, "{s}");
    assert_eq!(s["worst_failure"]["kind"], "outside", "{s}");

    // A density bound of 0 fails every run at its first frame.
    let m = manifest(&dir, &[("inside", "inside.json")], 0.0);
    let out = dir.join("out0");
    assert!(suite(&m, &out, "dfsph-cpu").status.success());
    let js = read_json(&out.join("suite.json"));
    for r in js["runs"].as_array().unwrap() {
        assert_eq!(r["failure"]["kind"], "density", "{r}");
        assert_eq!(r["failure"]["frame"], 1, "{r}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_names_the_file_and_field_and_writes_nothing() {
    let dir = temp_dir("bad");
    scene(&dir, "a", 0.3, [0.0, 0.0, 0.0]);
    let out = dir.join("out");
    let refused = |manifest: &Path, methods: &str, expect: &[&str]| {
        let o = suite(manifest, &out, methods);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert_eq!(err.matches("error:").count(), 1, "{err}");
        for e in expect {
            assert!(err.contains(e), "{e:?} not in {err}");
        }
        assert!(!out.exists(), "{} was created", out.display());
    };
    let good = manifest(&dir, &[("a", "a.json")], 1.5);
    refused(&good, "dfsph-cpu,bogus", &["--methods", "\"bogus\""]);

    let missing = manifest(&dir, &[("a", "a.json"), ("b", "nowhere.json")], 1.5);
    let m = missing.display().to_string();
    refused(
        &missing,
        "dfsph-cpu",
        &[&m, "scenes[1].file", "nowhere.json"],
    );

    let text = std::fs::read_to_string(&good).unwrap();
    std::fs::write(&good, text.replace(r#", "frames": 10"#, "")).unwrap();
    refused(&good, "dfsph-cpu", &[&m, "scenes[0].frames", "missing"]);

    std::fs::write(&good, "{\"version\": 1,").unwrap();
    refused(&good, "dfsph-cpu", &[&m, "malformed manifest"]);
    let _ = std::fs::remove_dir_all(&dir);
}
