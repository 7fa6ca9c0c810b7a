//! What a careful user does to `lf`, and what must hold (issue 26): an empty particle set
//! is a state, not a crash; a scene too large to sample is refused before sampling; every
//! output is written through one atomic writer that touches no file of the user's, leaves
//! nothing half-written on a full disk and sweeps what killed runs left; one run per run
//! or dataset directory; errors that name their cause before the first step; and only the
//! engine's own words on stderr.
//!
//! The models are the project's own (`assets/models/`), so none of this needs `../shared`.
//! The randomised kill tests run one seed here; `cargo test -p lf-cli --test robustness
//! -- --ignored` runs several.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn workspace(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

fn mesh(name: &str) -> String {
    workspace("assets/meshes").join(name).display().to_string()
}

/// A small-preset model this project trained (particle radius 0.025, as the scenes').
fn model() -> PathBuf {
    workspace("assets/models/cconv_small.safetensors")
}

struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("lf-robust-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }

    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }

    fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.path(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    /// A scene in the 2×4×2 m box (`walls: false` leaves it out) with these fluids, each
    /// `(mesh, velocity, translation, start, stop, step)`.
    fn scene(
        &self,
        name: &str,
        walls: bool,
        fluids: &[(&str, [f32; 3], [f32; 3], u32, u32, u32)],
    ) -> PathBuf {
        let walls = if walls {
            format!(
                r#"[{{"path": {:?}, "translation": [0, 0, 0]}}]"#,
                mesh("box_2x4x2.obj")
            )
        } else {
            "[]".into()
        };
        let fluids: Vec<String> = fluids
            .iter()
            .map(|(m, v, t, start, stop, step)| {
                format!(
                    r#"{{"path": {:?}, "velocity": {v:?}, "translation": {t:?}, "start": {start}, "stop": {stop}, "step": {step}}}"#,
                    mesh(m)
                )
            })
            .collect();
        self.write(
            name,
            &format!(r#"{{"walls": {walls}, "fluids": [{}]}}"#, fluids.join(", ")),
        )
    }

    /// The names in the directory, sorted.
    fn entries(&self, sub: &str) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(self.path(sub))
            .map(|r| {
                r.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

fn command(args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lf"));
    cmd.args(args);
    cmd
}

fn lf(args: &[&str]) -> Output {
    command(args).output().expect("running lf")
}

fn stderr(run: &Output) -> String {
    String::from_utf8_lossy(&run.stderr).into_owned()
}

fn ok(run: Output) -> String {
    let err = stderr(&run);
    assert!(run.status.success(), "lf failed:\n{err}");
    err
}

/// Exit status 1 and exactly one `error:` line holding every needle; returns stderr.
fn fails(run: Output, needles: &[&str]) -> String {
    let err = stderr(&run);
    assert_eq!(
        run.status.code(),
        Some(1),
        "expected a clean failure:\n{err}"
    );
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "one error line:\n{err}");
    for n in needles {
        assert!(lines[0].contains(n), "error line lacks {n:?}:\n{err}");
    }
    err
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn rollout(scene: &Path, frames: u32, out: &Path, extra: &[&str]) -> Output {
    let frames = frames.to_string();
    let model = model();
    let mut args = vec!["rollout", "--scene", s(scene), "--model", s(&model)];
    args.extend(["--frames", &frames, "--out", s(out)]);
    args.extend(extra);
    lf(&args)
}

/// Fluid particles in each frame of a rollout file.
fn fluid_counts(path: &Path) -> Vec<usize> {
    lf_data::read_point_clouds(path, lf_data::FLUID_TOPIC)
        .unwrap()
        .iter()
        .map(|f| f.positions.len())
        .collect()
}

const SLAB: &str = "emitter_slab.obj";

// ---- 1. an empty particle set ----

#[test]
fn a_scene_without_fluid_rolls_out_empty_frames() {
    let t = Scratch::new("no-fluid");
    let scene = t.scene("s.json", true, &[]);
    let out = t.path("r.mcap");
    let err = ok(rollout(&scene, 3, &out, &[]));
    assert!(err.contains("no fluid at frame 0 and no emitter"), "{err}");
    assert_eq!(fluid_counts(&out), [0, 0, 0, 0]);
}

#[test]
fn an_emitter_that_starts_later_begins_with_empty_frames() {
    let t = Scratch::new("late-emitter");
    let scene = t.scene(
        "s.json",
        true,
        &[(SLAB, [2.0, 0.0, 0.0], [-0.8, 3.0, 0.0], 2, 3, 1)],
    );
    let out = t.path("r.mcap");
    ok(rollout(&scene, 4, &out, &[]));
    // Frame k is the state after k steps; the slab joins before step 2.
    assert_eq!(fluid_counts(&out), [0, 0, 0, 72, 72]);
}

#[test]
fn fluid_that_the_removal_empties_mid_rollout_goes_on() {
    let t = Scratch::new("removed");
    // Beside the box, just above the removal height (0.2 m below its floor), falling at
    // 3 m/s: gone at the removal of step 10, and the rollout goes on empty.
    let scene = t.scene(
        "s.json",
        true,
        &[(SLAB, [0.0, -3.0, 0.0], [5.0, 0.0, 0.0], 0, 1, 1)],
    );
    let out = t.path("r.mcap");
    let err = ok(rollout(&scene, 12, &out, &[]));
    let counts = fluid_counts(&out);
    assert_eq!(counts[..11], [72; 11]);
    assert_eq!(counts[11..], [0, 0]);
    assert!(
        err.contains("the last frame has no fluid particles"),
        "{err}"
    );
}

#[test]
fn chart_refuses_a_scene_without_fluid_by_name() {
    let t = Scratch::new("chart-empty");
    let scene = t.scene("s.json", true, &[]);
    let out = t.path("chart");
    let run = lf(&[
        "chart",
        "--scene",
        s(&scene),
        "--models",
        s(&model()),
        "--seconds",
        "0.1",
        "--out",
        s(&out),
    ]);
    fails(run, &["s.json", "no fluid at frame 0"]);
    assert!(!out.exists());
}

/// A dataset scene of three frames with no fluid, and the same with the model's box.
fn empty_dataset(t: &Scratch) -> PathBuf {
    let dir = t.path("empty_data");
    std::fs::create_dir_all(&dir).unwrap();
    let frames = lf_data::Frames {
        positions: vec![Vec::new(); 3],
        velocities: vec![Vec::new(); 3],
        frame_ids: vec![0, 1, 2],
        box_positions: Some(vec![[0.0, 0.0, 0.0]]),
        box_normals: Some(vec![[0.0, 1.0, 0.0]]),
    };
    let source = lf_data::DatasetSource {
        format: "test".into(),
        files: Vec::new(),
        fps: 50.0,
    };
    lf_data::write_dataset(dir.join("scene_00000.mcap"), &frames, &source).unwrap();
    dir
}

#[test]
fn eval_and_train_refuse_a_dataset_scene_without_fluid_by_name() {
    let t = Scratch::new("eval-empty");
    let data = empty_dataset(&t);
    fails(
        lf(&["eval", "--model", s(&model()), "--data", s(&data)]),
        &["scene_00000.mcap", "no fluid particles"],
    );
    let run_dir = t.path("run");
    let run = lf(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&run_dir),
        "--preset",
        "tiny",
        "--iterations",
        "1",
    ]);
    fails(run, &["scene_00000.mcap", "no fluid particles"]);
    assert!(!run_dir.exists(), "a refused run leaves no run directory");
}

// ---- 2. scenes too large to sample ----

/// An axis-aligned cube of edge `e` centred at the origin, outward faces.
fn cube_obj(e: f32) -> String {
    let h = e / 2.0;
    let mut o = String::new();
    for x in [-h, h] {
        for y in [-h, h] {
            for z in [-h, h] {
                o += &format!("v {x} {y} {z}\n");
            }
        }
    }
    for [a, b, c, d] in [
        [1, 3, 4, 2],
        [5, 6, 8, 7],
        [1, 2, 6, 5],
        [3, 7, 8, 4],
        [1, 5, 7, 3],
        [2, 4, 8, 6],
    ] {
        o += &format!("f {a} {b} {c}\nf {a} {c} {d}\n");
    }
    o
}

#[test]
fn a_huge_fluid_is_refused_with_its_estimate_before_sampling() {
    let t = Scratch::new("huge");
    let cube = t.write("cube30.obj", &cube_obj(30.0));
    let scene = t.write(
        "s.json",
        &format!(
            r#"{{"walls": [{{"path": {:?}, "translation": [0, 0, 0]}}], "fluids": [{{"path": {:?}, "translation": [0, 0, 0], "velocity": [0, 0, 0], "start": 0, "stop": 1, "step": 1}}]}}"#,
            mesh("box_2x4x2.obj"),
            s(&cube)
        ),
    );
    let out = t.path("r.mcap");
    // 30³ m³ / (0.05 m)³ = 216 million fluid particles: minutes of sampling and more
    // memory than the machine has, were it not refused first.
    let started = Instant::now();
    fails(
        rollout(&scene, 1, &out, &[]),
        &["s.json", "about 216038706 particles", "--particles-max"],
    );
    assert!(started.elapsed() < Duration::from_secs(60));
    assert!(!out.exists());
}

#[test]
fn particles_max_counts_the_emitted_fluid_too() {
    let t = Scratch::new("cap-emitter");
    // 72 particles every frame for 10 frames beside the 38,706 of the box.
    let scene = t.scene(
        "s.json",
        true,
        &[(SLAB, [2.0, 0.0, 0.0], [-0.8, 3.0, 0.0], 0, 10, 1)],
    );
    let out = t.path("r.mcap");
    fails(
        rollout(&scene, 10, &out, &["--particles-max", "39000"]),
        &[
            "s.json",
            "39426 particles over 10 frames",
            "--particles-max 39000",
        ],
    );
    fails(
        rollout(&scene, 10, &out, &["--particles-max", "1000"]),
        &["s.json", "about 38778 particles", "1000"],
    );
    assert!(!out.exists());
}

// ---- 3. one atomic writer ----

#[test]
fn an_output_never_touches_a_users_file_of_the_temporary_name() {
    let t = Scratch::new("users-tmp");
    let users = t.write("mean.tmp", "the user's notes");
    let out = t.path("mean.safetensors");
    ok(lf(&["average", s(&model()), s(&model()), "--out", s(&out)]));
    assert_eq!(std::fs::read_to_string(&users).unwrap(), "the user's notes");
    assert_eq!(t.entries(""), ["mean.safetensors", "mean.tmp"]);
}

#[test]
fn temporaries_of_killed_writers_are_swept_by_the_next_run() {
    let t = Scratch::new("sweep");
    // What a killed rollout leaves: its PID is gone (none is above Linux's pid_max, 2^22).
    t.write(".r.mcap.tmp-4000000000-0", "half a rollout");
    let scene = t.scene("s.json", true, &[]);
    ok(rollout(&scene, 1, &t.path("r.mcap"), &[]));
    assert_eq!(t.entries(""), ["r.mcap", "s.json"]);
}

/// A 64 KiB tmpfs, unmounted on drop; None (with the reason printed) where mounting is
/// not permitted (not root, or a container without the capability).
struct FullDisk(PathBuf);

impl FullDisk {
    fn mount(name: &str) -> Option<Self> {
        let dir =
            std::env::temp_dir().join(format!("lf-robust-disk-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let run = Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=64k", "tmpfs", s(&dir)])
            .output();
        match run {
            Ok(o) if o.status.success() => Some(FullDisk(dir)),
            other => {
                eprintln!("skipped: cannot mount a small tmpfs to fill ({other:?})");
                let _ = std::fs::remove_dir(&dir);
                None
            }
        }
    }
}

impl Drop for FullDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

#[test]
fn a_full_disk_is_named_and_leaves_nothing() {
    let Some(disk) = FullDisk::mount("full") else {
        return;
    };
    // A 0.7 MB model into 64 KiB.
    let out = disk.0.join("mean.safetensors");
    fails(
        lf(&["average", s(&model()), s(&model()), "--out", s(&out)]),
        &["mean.safetensors", "No space left on device"],
    );
    // A rollout's MCAP (the box alone is 0.9 MB of points).
    let t = Scratch::new("full-rollout");
    let scene = t.scene("s.json", true, &[]);
    let out = disk.0.join("r.mcap");
    fails(
        rollout(&scene, 2, &out, &[]),
        &["r.mcap", "No space left on device"],
    );
    let left: Vec<_> = std::fs::read_dir(&disk.0)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.is_empty(), "left on the full disk: {left:?}");
}

// ---- 4. one run per directory ----

/// Waits until `dir`'s lock file names `child`'s PID (it holds the directory).
fn wait_for_lock(dir: &Path, child: &mut Child) {
    let pid = child.id().to_string();
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let text = std::fs::read_to_string(dir.join(".lf.lock")).unwrap_or_default();
        if text.lines().next() == Some(pid.as_str()) {
            return;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!(
                "the first run ended ({status}) before it was seen holding {}",
                dir.display()
            );
        }
        assert!(Instant::now() < deadline, "no lock in {}", dir.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `lf generate` of `scenes` tiny scenes (0.6–0.8 m boxes, one small cube each).
fn generate_args<'a>(out: &'a str, scenes: &'a str, seconds: &'a str) -> Vec<&'a str> {
    vec![
        "generate",
        "--out",
        out,
        "--scenes",
        scenes,
        "--seconds",
        seconds,
        "--validation",
        "1",
        "--container-x",
        "0.6,0.8",
        "--container-y",
        "0.6,0.8",
        "--container-z",
        "0.6,0.8",
        "--bodies",
        "1,1",
        "--scale",
        "0.5,0.6",
        "--shapes",
        "cube",
        "--jobs",
        "1",
    ]
}

#[test]
fn a_second_generate_or_train_in_one_directory_is_refused_with_the_holders_pid() {
    let t = Scratch::new("lock");
    let busy = t.path("busy");
    let long = generate_args(s(&busy), "3", "5");
    let mut first = command(&long).stderr(Stdio::null()).spawn().unwrap();
    wait_for_lock(&busy, &mut first);
    let pid = format!("PID {}", first.id());
    fails(lf(&long), &[s(&busy), &pid, "already running"]);
    first.kill().unwrap();
    first.wait().unwrap();

    let data = t.path("data");
    ok(lf(&generate_args(s(&data), "3", "0.2")));

    let run = t.path("run");
    let train = [
        "train",
        "--data",
        s(&data),
        "--out",
        s(&run),
        "--preset",
        "tiny",
        "--batch",
        "1",
        "--iterations",
        "1000",
        "--validate-every",
        "1000",
    ];
    let mut first = command(&train).stderr(Stdio::null()).spawn().unwrap();
    wait_for_lock(&run, &mut first);
    let pid = format!("PID {}", first.id());
    fails(lf(&train), &[s(&run), &pid, "already running"]);
    first.kill().unwrap();
    first.wait().unwrap();
}

// ---- 5. errors that name their cause, before the first step ----

#[test]
fn an_out_that_is_a_directory_is_refused_before_the_first_step() {
    let t = Scratch::new("out-dir");
    let scene = t.scene(
        "s.json",
        true,
        &[(SLAB, [0.0; 3], [0.0, 1.0, 0.0], 0, 1, 1)],
    );
    let err = fails(
        rollout(&scene, 3, &t.0, &[]),
        &["--out", s(&t.0), "is a directory"],
    );
    assert!(
        !err.contains("adapter:"),
        "refused only after opening the adapter:\n{err}"
    );
}

#[test]
fn a_scene_at_another_particle_radius_than_the_model_is_refused() {
    let t = Scratch::new("radius");
    let scene = t.write(
        "s.json",
        &format!(
            r#"{{"particle_radius": 0.03, "walls": [{{"path": {:?}, "translation": [0, 0, 0]}}], "fluids": [{{"path": {:?}, "translation": [0, 1, 0], "velocity": [0, 0, 0], "start": 0, "stop": 1, "step": 1}}]}}"#,
            mesh("box_2x4x2.obj"),
            mesh(SLAB)
        ),
    );
    let out = t.path("r.mcap");
    fails(
        rollout(&scene, 1, &out, &[]),
        &["s.json", "particle_radius is 0.03", "trained at 0.025"],
    );
    assert!(!out.exists());
}

/// `model()` with its metadata's config edited by `edit`.
fn model_with_config(t: &Scratch, edit: impl FnOnce(&mut serde_json::Value)) -> PathBuf {
    let bytes = std::fs::read(model()).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let key = "lfluids.config";
    let mut config: serde_json::Value =
        serde_json::from_str(&meta.metadata().as_ref().unwrap()[key]).unwrap();
    edit(&mut config);
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = st.tensors();
    let meta = std::collections::HashMap::from([(key.to_string(), config.to_string())]);
    let p = t.path("edited.safetensors");
    std::fs::write(&p, safetensors::serialize(views, Some(meta)).unwrap()).unwrap();
    p
}

#[test]
fn model_metadata_beyond_f32_names_the_file_and_field() {
    let t = Scratch::new("meta-f32");
    let scene = t.scene("s.json", true, &[]);
    for (field, value, named) in [
        (
            "particle_radius",
            serde_json::json!(1e39),
            "`particle_radius` is 1e39",
        ),
        (
            "gravity",
            serde_json::json!([0.0, -1e39, 0.0]),
            "`gravity[1]` is -1e39",
        ),
    ] {
        let m = model_with_config(&t, |c| c[field] = value);
        let out = t.path("r.mcap");
        let run = lf(&[
            "rollout",
            "--scene",
            s(&scene),
            "--model",
            s(&m),
            "--frames",
            "1",
            "--out",
            s(&out),
        ]);
        fails(run, &["edited.safetensors", named]);
    }
}

#[test]
fn train_init_of_another_network_leaves_no_run_directory() {
    let t = Scratch::new("init-preset");
    let data = empty_dataset(&t);
    let run_dir = t.path("run");
    // The model is the small preset; the run asks for tiny.
    let run = lf(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&run_dir),
        "--preset",
        "tiny",
        "--init",
        s(&model()),
    ]);
    fails(run, &["--init", "weights of another network"]);
    assert!(!run_dir.exists(), "a refused run leaves no run directory");
}

#[test]
fn a_scene_without_walls_is_warned_about_at_load() {
    let t = Scratch::new("no-walls");
    let scene = t.scene(
        "s.json",
        false,
        &[(SLAB, [0.0; 3], [0.0, 1.0, 0.0], 0, 1, 1)],
    );
    let err = ok(rollout(&scene, 1, &t.path("r.mcap"), &[]));
    assert!(
        err.contains("warning: ") && err.contains("has no walls"),
        "{err}"
    );
    assert!(err.contains("no container to stay inside"), "{err}");
}

#[test]
fn frames_0_reports_the_initial_fastest_speed() {
    let t = Scratch::new("frames0");
    let scene = t.scene(
        "s.json",
        true,
        &[(SLAB, [0.3, 0.0, 0.2], [0.0, 1.0, 0.0], 0, 1, 1)],
    );
    let out = t.path("r.mcap");
    let err = ok(rollout(&scene, 0, &out, &[]));
    assert!(
        err.contains("fastest particle: 0.36 m/s at frame 0"),
        "{err}"
    );
    assert_eq!(fluid_counts(&out), [72]);
}

// ---- 6. only the engine's words ----

#[test]
fn stderr_has_no_wayland_note_without_a_runtime_dir() {
    for value in [None, Some("relative/dir")] {
        let mut cmd = command(&["adapters"]);
        match value {
            None => cmd.env_remove("XDG_RUNTIME_DIR"),
            Some(v) => cmd.env("XDG_RUNTIME_DIR", v),
        };
        let run = cmd.output().unwrap();
        let err = stderr(&run);
        assert!(run.status.success(), "{err}");
        assert!(!err.contains("XDG_RUNTIME_DIR"), "{value:?}: {err}");
    }
}

// ---- killed at random points ----

/// The kill times of one seed.
fn kill_times(seed: u64, n: usize, max_ms: u64) -> Vec<u64> {
    let mut rng = lf_scene::rng::SplitMix64::new(seed);
    (0..n).map(|_| rng.next_u64() % max_ms).collect()
}

/// Runs `args`, killing it (SIGKILL) after each of `times` ms, then lets it finish.
fn run_killed(args: &[&str], times: &[u64]) {
    for &ms in times {
        let mut child = command(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(ms));
        let _ = child.kill();
        child.wait().unwrap();
    }
    ok(command(args).output().unwrap());
}

/// Every file under `dir` (relative path → bytes), without the lock file; panics on a
/// temporary, which no finished run may leave visible.
fn tree(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            assert!(
                !name.contains(".tmp-"),
                "a temporary is left: {}",
                p.display()
            );
            if p.is_dir() {
                stack.push(p);
            } else if name != ".lf.lock" {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

/// The rollout, generate and train of one seed, each killed at 3 random points and then
/// run to the end, equal byte for byte to an uninterrupted run with nothing else left.
fn killed_runs_equal_uninterrupted_ones(seed: u64) {
    let t = Scratch::new(&format!("kill-{seed}"));
    let scene = t.scene(
        "s.json",
        true,
        &[(SLAB, [2.0, 0.0, 0.0], [-0.8, 3.0, 0.0], 0, 20, 4)],
    );
    let (a, b) = (t.path("a"), t.path("b"));
    for d in [&a, &b] {
        std::fs::create_dir_all(d).unwrap();
    }
    // A rollout starts over: killed ones leave no visible file and their temporaries
    // are swept by the run that completes.
    let m = model();
    let roll = |out: &Path| {
        let mut args = vec!["rollout", "--scene", s(&scene), "--model", s(&m)];
        args.extend(["--frames", "30", "--out"]);
        args.push(s(out));
        args.iter().map(|a| a.to_string()).collect::<Vec<_>>()
    };
    let ra = roll(&a.join("r.mcap"));
    ok(command(&ra.iter().map(String::as_str).collect::<Vec<_>>())
        .output()
        .unwrap());
    let rb = roll(&b.join("r.mcap"));
    run_killed(
        &rb.iter().map(String::as_str).collect::<Vec<_>>(),
        &kill_times(seed, 3, 4000),
    );

    // generate and train resume what the killed runs finished.
    let (da, db) = (a.join("data"), b.join("data"));
    ok(lf(&generate_args(s(&da), "3", "0.2")));
    run_killed(
        &generate_args(s(&db), "3", "0.2"),
        &kill_times(seed ^ 1, 3, 6000),
    );
    let train = |data: &Path, out: &Path| {
        let v = [
            "train",
            "--data",
            s(data),
            "--out",
            s(out),
            "--preset",
            "tiny",
            "--batch",
            "1",
            "--iterations",
            "6",
            "--checkpoint-every",
            "2",
            "--validate-every",
            "3",
            "--valid-frames",
            "0",
        ];
        v.iter().map(|a| a.to_string()).collect::<Vec<_>>()
    };
    let ta = train(&da, &a.join("run"));
    ok(command(&ta.iter().map(String::as_str).collect::<Vec<_>>())
        .output()
        .unwrap());
    let tb = train(&db, &b.join("run"));
    run_killed(
        &tb.iter().map(String::as_str).collect::<Vec<_>>(),
        &kill_times(seed ^ 2, 3, 8000),
    );

    let (mut ta, mut tb) = (tree(&a), tree(&b));
    // The train log records wall seconds: its iterations are compared below.
    for tr in [&mut ta, &mut tb] {
        for log in ["run/metrics.jsonl", "run/metrics.mcap"] {
            tr.remove(Path::new(log)).expect("the train log");
        }
    }
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>());
    for (k, v) in &ta {
        assert!(v == &tb[k], "{} differs after the killed runs", k.display());
    }
    let iterations = |d: &Path| -> Vec<u64> {
        std::fs::read_to_string(d.join("run/metrics.jsonl"))
            .unwrap()
            .lines()
            .map(|l| {
                serde_json::from_str::<serde_json::Value>(l).unwrap()["iteration"]
                    .as_u64()
                    .unwrap()
            })
            .collect()
    };
    assert_eq!(iterations(&b), (1..=6).collect::<Vec<_>>());
    assert_eq!(iterations(&a), iterations(&b));
}

#[test]
fn killed_runs_equal_uninterrupted_ones_seed_0() {
    killed_runs_equal_uninterrupted_ones(0);
}

/// Several seeds: minutes. `cargo test -p lf-cli --test robustness -- --ignored`.
#[test]
#[ignore]
fn killed_runs_equal_uninterrupted_ones_seeds_1_to_5() {
    for seed in 1..=5 {
        killed_runs_equal_uninterrupted_ones(seed);
    }
}
