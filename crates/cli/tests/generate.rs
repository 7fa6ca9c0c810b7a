//! `lf generate`: a tiny dataset is written in the documented layout and reads back with
//! `lf_data::read_dataset`; a rerun skips finished scenes and regenerates missing ones bit
//! for bit; a killed run leaves no half-written file; bad input gives one clear `error:`
//! line and writes nothing; a solver that does not converge stops the run and keeps its
//! frames in `failed/`; the GPU solver gives the CPU reference's data.
//!
//! Scenes are small (≈ 200 fluid, ≈ 3,000 boundary particles, 0.1 s): a run takes well
//! under a second on the CPU solver.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use lf_scene::{GeneratorConfig, generate_scene};

/// A fresh directory per test, removed when the test passes.
struct Scratch {
    dir: PathBuf,
}

impl Scratch {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("lf-generate-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch { dir }
    }

    fn out(&self) -> PathBuf {
        self.dir.join("data")
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Small containers and one small body: the options every run here shares.
const SMALL: &[&str] = &[
    "--container-x",
    "0.6,0.8",
    "--container-y",
    "0.6,0.8",
    "--container-z",
    "0.6,0.8",
    "--bodies",
    "1,1",
    "--scale",
    "0.6,0.8",
];

/// The generator config `SMALL` stands for.
fn small_config() -> GeneratorConfig {
    GeneratorConfig {
        container_size: [(0.6, 0.8); 3],
        bodies: (1, 1),
        scale: (0.6, 0.8),
        ..GeneratorConfig::default()
    }
}

fn lf(args: &[&str]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lf"));
    cmd.args(args);
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        cmd.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    cmd.output().expect("running lf")
}

/// `lf generate --out out --scenes 2 --seconds 0.1 --validation 1` + SMALL, each
/// replaced where `extra` names the flag, + `extra`.
fn generate(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["generate", "--out", out.to_str().unwrap()];
    let base = ["--scenes", "2", "--seconds", "0.1", "--validation", "1"];
    for pair in base.chunks(2).chain(SMALL.chunks(2)) {
        if !extra.contains(&pair[0]) {
            args.extend_from_slice(pair);
        }
    }
    args.extend_from_slice(extra);
    lf(&args)
}

fn stderr(run: &Output) -> String {
    String::from_utf8_lossy(&run.stderr).into_owned()
}

fn assert_ok(run: &Output) -> String {
    let err = stderr(run);
    assert!(run.status.success(), "lf generate failed:\n{err}");
    err
}

/// Exit 1 with exactly one `error:` line holding every needle; returns that line.
fn assert_error(run: &Output, needles: &[&str]) -> String {
    let err = stderr(run);
    assert_eq!(run.status.code(), Some(1), "exit status; stderr:\n{err}");
    let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "one error line; stderr:\n{err}");
    for n in needles {
        assert!(
            errors[0].contains(n),
            "error line lacks {n:?}:\n{}",
            errors[0]
        );
    }
    eprintln!("{}", errors[0]);
    errors[0].to_string()
}

/// Every file under `dir`, relative, sorted.
fn files(dir: &Path) -> Vec<String> {
    fn walk(base: &Path, d: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                out.push(p.strip_prefix(base).unwrap().display().to_string());
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// 0.1 s at 50 fps: frames 0 (the initial state) to 5.
const FRAMES: usize = 6;

#[test]
fn writes_a_readable_dataset_and_resumes() {
    let s = Scratch::new("dataset");
    let out = s.out();
    let err = assert_ok(&generate(&out, &[]));
    assert!(err.contains("2 to do, 0 done"), "{err}");
    let mcaps: Vec<String> = files(&out)
        .into_iter()
        .filter(|f| f.ends_with(".mcap"))
        .collect();
    assert_eq!(mcaps, ["train/scene_00000.mcap", "valid/scene_00001.mcap"]);

    for (i, (file, split)) in [
        ("train/scene_00000.mcap", "train"),
        ("valid/scene_00001.mcap", "valid"),
    ]
    .into_iter()
    .enumerate()
    {
        let (frames, meta) = lf_data::read_dataset(out.join(file)).unwrap();
        assert_eq!(frames.len(), FRAMES, "{file}");
        assert_eq!(frames.frame_ids, (0..FRAMES as i64).collect::<Vec<_>>());
        assert_eq!(meta["frame_count"], FRAMES.to_string());
        assert_eq!(meta["fps"], "50");
        assert_eq!(meta["status"], "complete");
        assert_eq!(meta["seed"], i.to_string());
        assert_eq!(meta["split"], split);
        assert_eq!(meta["source_format"], "lfluids-generate");
        // Frame 0 is the generator's scene, bit for bit, and the boundary its points.
        let scene = generate_scene(&small_config(), i as u64).unwrap();
        let fluid = scene.fluid();
        assert_eq!(frames.positions[0], fluid.positions);
        assert_eq!(frames.velocities[0], fluid.velocities);
        assert_eq!(
            frames.box_positions.as_ref(),
            Some(&scene.boundary.positions)
        );
        assert_eq!(frames.box_normals.as_ref(), Some(&scene.boundary.normals));
        assert_eq!(meta["particle_count"], fluid.len().to_string());
        // The fluid moved: gravity over 0.1 s changes every velocity by about 1 m/s.
        let dv = (frames.velocities[5].iter().zip(&frames.velocities[0]))
            .map(|(a, b)| (a[1] - b[1]).abs())
            .fold(0.0f32, f32::max);
        assert!(dv > 0.3, "{file}: largest vy change {dv}");
        assert!(
            frames
                .positions
                .iter()
                .flatten()
                .flatten()
                .all(|c| c.is_finite())
        );
        // The scene and solver settings ride along as JSON.
        let scene_meta: serde_json::Value = serde_json::from_str(&meta["scene"]).unwrap();
        assert_eq!(scene_meta["bodies"].as_array().unwrap().len(), 1);
        let settings: serde_json::Value = serde_json::from_str(&meta["settings"]).unwrap();
        assert_eq!(settings["solver"]["time_step"], 0.001);
        assert_eq!(settings["solver"]["max_error_percent"], 0.01);
        let stats: serde_json::Value = serde_json::from_str(&meta["solver_stats"]).unwrap();
        assert_eq!(stats["steps"], 100);
        assert!(out.join(format!("scenes/scene_{i:05}/scene.json")).exists());
    }
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(manifest["train"][0]["file"], "train/scene_00000.mcap");
    assert_eq!(manifest["valid"][0]["seed"], 1);
    assert_eq!(manifest["settings"]["frames_per_scene"], FRAMES);

    // Resume: finished scenes are skipped and left untouched.
    let train = out.join("train/scene_00000.mcap");
    let valid = out.join("valid/scene_00001.mcap");
    let (bytes, mtime) = (
        std::fs::read(&train).unwrap(),
        std::fs::metadata(&train).unwrap().modified().unwrap(),
    );
    let err = assert_ok(&generate(&out, &[]));
    assert!(err.contains("0 to do, 2 done"), "{err}");
    assert_eq!(std::fs::read(&train).unwrap(), bytes);
    assert_eq!(
        std::fs::metadata(&train).unwrap().modified().unwrap(),
        mtime
    );

    // A killed run leaves a temporary and a missing file: the rerun removes the one and
    // writes the other, the same bits as before (same seed, same settings).
    let valid_bytes = std::fs::read(&valid).unwrap();
    std::fs::remove_file(&valid).unwrap();
    let stale = out.join("valid/.scene_00001.mcap.tmp-4000000000-0");
    std::fs::write(&stale, b"half a file").unwrap();
    let err = assert_ok(&generate(&out, &[]));
    assert!(err.contains("1 to do, 1 done"), "{err}");
    assert!(!stale.exists(), "stale temporary left");
    assert_eq!(std::fs::read(&valid).unwrap(), valid_bytes);

    // Two scenes at once (--jobs 2, not part of the settings): the same files.
    let parallel = s.dir.join("parallel");
    assert_ok(&generate(&parallel, &["--jobs", "2"]));
    for f in ["train/scene_00000.mcap", "valid/scene_00001.mcap"] {
        assert!(
            std::fs::read(out.join(f)).unwrap() == std::fs::read(parallel.join(f)).unwrap(),
            "{f} differs with --jobs 2"
        );
    }

    // Different settings do not mix into the same directory.
    let run = generate(&out, &["--seed", "7"]);
    assert_error(&run, &["dataset.json", "settings.first_seed", "0", "7"]);
    assert_eq!(std::fs::read(&train).unwrap(), bytes);
}

#[test]
fn bad_input_is_refused_before_anything_is_written() {
    let s = Scratch::new("bad");
    let out = s.out();
    let cases: &[(&[&str], &[&str])] = &[
        (&["--scenes", "0"], &["--scenes"]),
        (&["--seconds", "0"], &["--seconds", "positive"]),
        (&["--seconds", "-1"], &["--seconds", "positive"]),
        (
            &["--seconds", "0.01"],
            &["--seconds", "shorter than one frame"],
        ),
        (&["--container-x", "0,0"], &["--container-x", "expected"]),
        (&["--container-y", "-1,0.8"], &["--container-y", "expected"]),
        (
            &["--container-z", "0.8,0.6"],
            &["--container-z", "lo <= hi"],
        ),
        (&["--scale", "0,0"], &["--scale"]),
        (&["--bodies", "0,2"], &["--bodies"]),
        (&["--particle-radius", "-0.025"], &["--particle-radius"]),
        (&["--gap", "0.01"], &["--gap", "2 * particle_radius"]),
        (&["--time-step", "0"], &["--time-step", "positive"]),
        (
            &["--time-step", "0.0007"],
            &["--time-step", "does not divide"],
        ),
        (
            &["--time-step", "0.01"],
            &["--time-step", "CFL stability limit", "--cfl"],
        ),
        (&["--validation", "3"], &["--validation", "only 2 scenes"]),
        (&["--max-error", "-1"], &["--max-error"]),
        (&["--particles-max", "0"], &["--particles-max"]),
        (
            &["--particles-max", "1000"],
            &["--particles-max 1000", "particles"],
        ),
    ];
    for (extra, needles) in cases {
        let run = generate(&out, extra);
        assert_error(&run, needles);
        assert!(!out.exists(), "{extra:?}: wrote {}", out.display());
    }
    // The default containers (up to 2.5 m) hold tens of thousands of boundary points.
    let run = lf(&[
        "generate",
        "--out",
        out.to_str().unwrap(),
        "--scenes",
        "1",
        "--seconds",
        "1",
        "--particles-max",
        "20000",
    ]);
    assert_error(&run, &["--particles-max 20000", "boundary"]);
    assert!(!out.exists());
    // --out naming a file.
    let file = s.dir.join("file");
    std::fs::write(&file, b"x").unwrap();
    let run = generate(&file, &[]);
    assert_error(&run, &["--out", "not a directory"]);
    assert_eq!(std::fs::read(&file).unwrap(), b"x");
}

#[test]
fn a_time_step_above_the_limit_with_cfl_only_warns() {
    let s = Scratch::new("cfl");
    let out = s.out();
    let err = assert_ok(&generate(&out, &["--time-step", "0.01", "--cfl"]));
    assert!(
        err.contains("warning:") && err.contains("CFL stability limit"),
        "{err}"
    );
    let (frames, meta) = lf_data::read_dataset(out.join("train/scene_00000.mcap")).unwrap();
    assert_eq!(frames.len(), FRAMES);
    let stats: serde_json::Value = serde_json::from_str(&meta["solver_stats"]).unwrap();
    // Adaptive steps (≤ 0.005 s after the first): fewer than the fixed 0.001 s would take.
    assert!(stats["steps"].as_u64().unwrap() < 100, "{stats}");
}

#[test]
fn a_solver_that_does_not_converge_stops_and_keeps_its_frames() {
    let s = Scratch::new("diverge");
    let out = s.out();
    // Error bounds of 0: no solve can reach them.
    let strict = [
        "--max-error",
        "0",
        "--max-error-v",
        "0",
        "--max-unconverged-steps",
        "5",
    ];
    let run = generate(&out, &strict);
    let line = assert_error(
        &run,
        &[
            "scene_00000 (seed 0), frame ",
            "did not converge",
            "failed/scene_00000.mcap",
        ],
    );
    // "... frame K: ...; frames 0-(K-1) are kept in ..."
    let k: usize = line
        .split("frame ")
        .nth(1)
        .and_then(|t| t.split(':').next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no frame number in {line}"));
    assert!((1..FRAMES).contains(&k), "{line}");
    assert!(line.contains(&format!("frames 0-{}", k - 1)), "{line}");
    let failed = out.join("failed/scene_00000.mcap");
    let (frames, meta) = lf_data::read_dataset(&failed).unwrap();
    assert_eq!(frames.len(), k, "the frames before the failure are kept");
    assert_eq!(meta["status"], "failed");
    assert_eq!(meta["failed_at_frame"], k.to_string());
    assert!(
        meta["error"].contains("did not converge"),
        "{}",
        meta["error"]
    );
    assert_eq!(
        files(&out.join("train")).len() + files(&out.join("valid")).len(),
        0,
        "no half-written file"
    );
    // The rerun skips the failed scene and goes on with the next one (which may fail too).
    let run = generate(&out, &strict);
    assert!(stderr(&run).contains("skipping"), "{}", stderr(&run));
    if run.status.success() {
        assert!(out.join("valid/scene_00001.mcap").exists());
    } else {
        assert_error(&run, &["scene_00001 (seed 1)", "did not converge"]);
        assert!(out.join("failed/scene_00001.mcap").exists());
    }
    assert!(failed.exists());

    // --keep-going: both scenes fail, both are reported, the run does not stop at the first.
    let out = s.dir.join("keep-going");
    let mut args = strict.to_vec();
    args.push("--keep-going");
    let run = generate(&out, &args);
    let err = stderr(&run);
    assert_eq!(err.matches("failed: scene_0000").count(), 2, "{err}");
    assert_error(&run, &["2 scenes failed", "scene_00000, scene_00001"]);
    assert!(out.join("failed/scene_00001.mcap").exists());
}

/// A draw that cannot be placed stops the run, or with --keep-going is one failed scene
/// among the others.
#[test]
fn unplaceable_scenes_stop_or_are_skipped() {
    let s = Scratch::new("crowded");
    let crowded = ["--bodies", "3,3", "--scale", "0.8,0.8"];
    let out = s.dir.join("strict");
    assert_error(
        &generate(&out, &crowded),
        &["scene_00000 (seed 0)", "no free place"],
    );
    let out = s.dir.join("keep-going");
    let mut args = crowded.to_vec();
    args.push("--keep-going");
    let run = generate(&out, &args);
    let err = stderr(&run);
    assert_eq!(err.matches("no free place").count(), 2, "{err}");
    assert_error(&run, &["2 scenes failed", "scene_00000, scene_00001"]);
}

/// `--solver gpu` on whatever adapter there is (lavapipe here): the same dataset as the
/// CPU reference up to rounding. Skipped without an adapter.
#[test]
fn gpu_solver_matches_the_cpu_reference() {
    if !lf(&["adapters"]).status.success() {
        eprintln!("skipped: no wgpu adapter");
        return;
    }
    let s = Scratch::new("gpu");
    let (cpu, gpu) = (s.dir.join("cpu"), s.dir.join("gpu"));
    assert_ok(&generate(&cpu, &[]));
    let err = assert_ok(&generate(&gpu, &["--solver", "gpu"]));
    assert!(err.contains("adapter:"), "{err}");
    for file in ["train/scene_00000.mcap", "valid/scene_00001.mcap"] {
        let (a, _) = lf_data::read_dataset(cpu.join(file)).unwrap();
        let (b, meta) = lf_data::read_dataset(gpu.join(file)).unwrap();
        assert!(
            meta["solver_kind"].starts_with("gpu"),
            "{}",
            meta["solver_kind"]
        );
        assert_eq!(a.len(), b.len());
        let max = (a.positions.iter().flatten())
            .zip(b.positions.iter().flatten())
            .map(|(p, q)| (0..3).map(|k| (p[k] - q[k]).abs()).fold(0.0f32, f32::max))
            .fold(0.0f32, f32::max);
        eprintln!("{file}: gpu vs cpu max position difference {max:.2e} m");
        assert!(max < 1e-3, "{file}: {max}");
    }
}

/// SIGKILL in the middle of a scene: no `.mcap` appears, only the hidden temporary, which
/// the rerun removes while it writes the scene in full.
#[test]
fn a_killed_run_leaves_no_half_written_file() {
    let s = Scratch::new("kill");
    let out = s.out();
    let mut args = vec!["generate", "--out", out.to_str().unwrap()];
    args.extend_from_slice(&["--scenes", "1", "--seconds", "1", "--validation", "0"]);
    args.extend_from_slice(SMALL);
    let mut child = Command::new(env!("CARGO_BIN_EXE_lf"))
        .args(&args)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let train = out.join("train");
    let temporary = || {
        std::fs::read_dir(&train).ok().is_some_and(|d| {
            d.flatten().any(|e| {
                e.file_name()
                    .to_string_lossy()
                    .starts_with(".scene_00000.mcap.tmp-")
            })
        })
    };
    let t0 = std::time::Instant::now();
    while !temporary() && t0.elapsed().as_secs() < 20 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    let status = child.wait().unwrap();
    assert!(
        !status.success(),
        "the run finished before it could be killed"
    );
    assert!(
        !train.join("scene_00000.mcap").exists(),
        "half-written file"
    );
    assert!(temporary(), "the killed run's temporary");

    let err = assert_ok(&lf(&args));
    assert!(err.contains("1 to do, 0 done"), "{err}");
    let names: Vec<String> = files(&train);
    assert_eq!(names, ["scene_00000.mcap"]);
    let (frames, _) = lf_data::read_dataset(train.join("scene_00000.mcap")).unwrap();
    assert_eq!(frames.len(), 51);
}

#[test]
fn rounded_and_sloped_containers_obstacles_blobs_viscosity_and_density() {
    let s = Scratch::new("shapes");
    let out = s.out();
    let flags = [
        "--scenes",
        "2",
        "--seconds",
        "0.04",
        "--validation",
        "0",
        "--container-x",
        "1,1.1",
        "--container-y",
        "0.8,0.9",
        "--container-z",
        "1,1.1",
        "--containers",
        "rounded,sloped",
        "--obstacles",
        "1,1",
        "--obstacle-shapes",
        "sphere",
        "--obstacle-scale",
        "0.5,0.5",
        "--shapes",
        "blob,cube",
        "--scale",
        "0.5,0.6",
        "--viscosity",
        "0.01,0.02",
        "--density",
        "800,900",
    ];
    assert_ok(&generate(&out, &flags));
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("dataset.json")).unwrap()).unwrap();
    let g = &manifest["settings"]["generator"];
    assert_eq!(g["containers"], serde_json::json!(["Rounded", "Sloped"]));
    assert_eq!(g["obstacles"], serde_json::json!([1, 1]));
    assert_eq!(g["viscosity"], serde_json::json!([0.01, 0.02]));
    let cfg = GeneratorConfig {
        container_size: [(1.0, 1.1), (0.8, 0.9), (1.0, 1.1)],
        containers: vec![
            lf_scene::ContainerKind::Rounded,
            lf_scene::ContainerKind::Sloped,
        ],
        obstacles: (1, 1),
        obstacle_shapes: vec![lf_scene::BodyShape::Sphere { radius: 0.25 }],
        obstacle_scale: (0.5, 0.5),
        shapes: vec![
            lf_scene::DEFAULT_BLOB,
            lf_scene::BodyShape::Cube { edge: 0.4 },
        ],
        scale: (0.5, 0.6),
        viscosity: Some((0.01, 0.02)),
        density: Some((800.0, 900.0)),
        bodies: (1, 1),
        ..GeneratorConfig::default()
    };
    for seed in 0..2u64 {
        let (frames, meta) =
            lf_data::read_dataset(out.join(format!("train/scene_0000{seed}.mcap"))).unwrap();
        assert_eq!(meta["status"], "complete");
        let scene = generate_scene(&cfg, seed).unwrap();
        assert_eq!(frames.positions[0], scene.fluid().positions);
        // The boundary holds the container's and the obstacle's points.
        assert_eq!(
            frames.box_positions.as_ref(),
            Some(&scene.boundary.positions)
        );
        assert!(scene.boundary.len() > scene.obstacles[0].boundary.len());
        let m: serde_json::Value = serde_json::from_str(&meta["scene"]).unwrap();
        assert_eq!(m["obstacles"].as_array().unwrap().len(), 1);
        let nu = m["viscosity"].as_f64().unwrap();
        let rho = m["density"].as_f64().unwrap();
        assert!((0.01..=0.02).contains(&nu) && (800.0..=900.0).contains(&rho));
        assert!(["rounded", "sloped"].contains(&m["container"]["shape"].as_str().unwrap()));
        assert!(
            frames
                .positions
                .iter()
                .flatten()
                .flatten()
                .all(|c| c.is_finite())
        );
        // The written scene is the scene: its walls reload to the same boundary.
        let loaded =
            lf_scene::Scene::load(out.join(format!("scenes/scene_0000{seed}/scene.json"))).unwrap();
        assert_eq!(loaded.boundary(), &scene.boundary);
    }
    // Bad values of the new flags name the flag.
    let bad = Scratch::new("shapes-bad");
    for (extra, needles) in [
        (&["--corner-radius", "0.5,2"][..], &["--corner-radius"][..]),
        (&["--slope-deg", "10,80"], &["--slope-deg"]),
        (&["--obstacles", "3,1"], &["--obstacles"]),
        (&["--viscosity", "-1,1"], &["--viscosity"]),
        (&["--density", "0,1000"], &["--density"]),
    ] {
        assert_error(&generate(&bad.out(), extra), needles);
        assert!(!bad.out().exists());
    }
}
