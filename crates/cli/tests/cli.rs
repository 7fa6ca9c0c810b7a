//! `lf` on bad input: every failure exits non-zero with one error line on stderr that
//! names the file (and the field or tensor, where there is one), and leaves no output
//! behind: no file at `--out`, no temporary beside it, and an existing file untouched.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn workspace(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

fn small_scene() -> PathBuf {
    workspace("assets/scenes/example_small.json")
}

fn mesh(name: &str) -> String {
    workspace("assets/meshes").join(name).display().to_string()
}

/// The paper's weights under `../shared` (or `$LF_SHARED`); a test using them starts with
/// `require_shared!(PRETRAINED)` (skipped, saying so, without them).
const PRETRAINED: &str = "fixtures/dlf/dlf_pretrained.safetensors";

fn pretrained() -> PathBuf {
    lf_test_support::shared_path(PRETRAINED)
}

/// A fresh directory per test; the output goes to `out/r.mcap` under it.
struct Scratch {
    dir: PathBuf,
}

impl Scratch {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("lf-cli-test-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch { dir }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    fn write(&self, name: &str, contents: impl AsRef<[u8]>) -> PathBuf {
        let p = self.path(name);
        std::fs::write(&p, contents).unwrap();
        p
    }

    fn out(&self) -> PathBuf {
        self.dir.join("out/r.mcap")
    }

    /// A scene with the small example's box and `fluid` (path, velocity as JSON text).
    fn scene(&self, name: &str, wall: &str, fluid: &str, velocity: &str) -> PathBuf {
        self.write(
            name,
            format!(
                "{{\n  \"walls\": [{{\"path\": {wall:?}, \"translation\": [0, 0, 0]}}],\n  \"fluids\": [{{\"path\": {fluid:?}, \
                 \"velocity\": {velocity}, \"translation\": [0, 1, 0],\n    \"start\": 0, \"stop\": 1, \"step\": 1}}]\n}}\n"
            ),
        )
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

fn lf(args: &[&std::ffi::OsStr]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lf"));
    cmd.args(args);
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        // Keeps lavapipe's note about it out of stderr.
        cmd.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    cmd.output().expect("running lf")
}

/// `lf rollout` with 3 frames into `out`.
fn rollout(scene: &Path, model: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&std::ffi::OsStr> =
        vec!["rollout".as_ref(), "--scene".as_ref(), scene.as_ref()];
    args.extend([
        "--model".as_ref(),
        model.as_os_str(),
        "--frames".as_ref(),
        "3".as_ref(),
    ]);
    args.extend(["--out".as_ref(), out.as_os_str()]);
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    lf(&args)
}

/// The run failed with exactly one `error:` line containing every `needle`, and, when
/// `before_gpu`, nothing else on stderr. Returns that line.
fn assert_error(run: &Output, needles: &[&str], before_gpu: bool) -> String {
    let stderr = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(
        !run.status.success(),
        "expected failure, got success; stderr:\n{stderr}"
    );
    assert_eq!(run.status.code(), Some(1), "exit status; stderr:\n{stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    let errors: Vec<&str> = lines
        .iter()
        .copied()
        .filter(|l| l.starts_with("error:"))
        .collect();
    assert_eq!(errors.len(), 1, "one error line; stderr:\n{stderr}");
    if before_gpu {
        assert_eq!(lines.len(), 1, "only the error line; stderr:\n{stderr}");
    }
    let line = errors[0];
    for needle in needles {
        assert!(
            line.contains(needle),
            "error line lacks {needle:?}:\n{line}"
        );
    }
    eprintln!("{line}");
    line.to_string()
}

/// Nothing at `out` and no temporary in its directory (which may not exist at all).
fn assert_no_output(out: &Path) {
    assert!(!out.exists(), "{} was written", out.display());
    if let Ok(entries) = std::fs::read_dir(out.parent().unwrap()) {
        let names: Vec<_> = entries.map(|e| e.unwrap().file_name()).collect();
        assert!(names.is_empty(), "left in the output directory: {names:?}");
    }
}

/// The pretrained tensors, each passed through `edit` (None drops it), as safetensors bytes.
fn edited_weights(
    mut edit: impl FnMut(&str, Vec<usize>, Vec<f32>) -> Option<(Vec<usize>, Vec<f32>)>,
) -> Vec<u8> {
    let bytes = std::fs::read(pretrained()).expect("pretrained weights");
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> = st
        .tensors()
        .into_iter()
        .filter_map(|(name, view)| {
            let data = bytemuck::pod_collect_to_vec(view.data());
            edit(&name, view.shape().to_vec(), data).map(|(shape, data)| (name, shape, data))
        })
        .collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = tensors
        .iter()
        .map(|(name, shape, data)| {
            let view = safetensors::tensor::TensorView::new(
                safetensors::Dtype::F32,
                shape.clone(),
                bytemuck::cast_slice(data),
            )
            .unwrap();
            (name.clone(), view)
        })
        .collect();
    safetensors::serialize(views, None).unwrap()
}

fn shown(p: &Path) -> String {
    p.display().to_string()
}

// ---- scenes ----

#[test]
fn malformed_scene_json_names_file_line_and_column() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("syntax");
    let scene = s.write("bad.json", "{\n  \"walls\": [,],\n  \"fluids\": []\n}\n");
    let run = rollout(&scene, &pretrained(), &s.out(), &[]);
    assert_error(
        &run,
        &[&format!("{}:2:", shown(&scene)), "expected value"],
        true,
    );
    assert_no_output(&s.out());
}

#[test]
fn missing_scene_file_is_named() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("no-scene");
    let scene = s.path("no_such_scene.json");
    let run = rollout(&scene, &pretrained(), &s.out(), &[]);
    assert_error(&run, &[&shown(&scene), "No such file"], true);
    assert_no_output(&s.out());
}

#[test]
fn missing_mesh_names_scene_field_and_path() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("no-mesh");
    let scene = s.scene(
        "scene.json",
        "no_such_wall.obj",
        &mesh("cube_0p5m.obj"),
        "[0, 0, 0]",
    );
    let run = rollout(&scene, &pretrained(), &s.out(), &[]);
    assert_error(
        &run,
        &[
            &shown(&scene),
            "walls[0].path",
            "no_such_wall.obj",
            "No such file",
        ],
        true,
    );
    assert_no_output(&s.out());
}

#[test]
fn open_fluid_mesh_is_rejected() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("open-mesh");
    // A 0.5 m box without its top face: four boundary edges.
    s.write(
        "open_box.obj",
        "v -0.25 -0.25 -0.25\nv 0.25 -0.25 -0.25\nv 0.25 0.25 -0.25\nv -0.25 0.25 -0.25\n\
         v -0.25 -0.25 0.25\nv 0.25 -0.25 0.25\nv 0.25 0.25 0.25\nv -0.25 0.25 0.25\n\
         f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 4 1 5 8\n",
    );
    let scene = s.scene(
        "scene.json",
        &mesh("box_2x4x2.obj"),
        "open_box.obj",
        "[0, 0, 0]",
    );
    let run = rollout(&scene, &pretrained(), &s.out(), &[]);
    assert_error(
        &run,
        &[
            &shown(&scene),
            "fluids[0].path",
            "open_box.obj",
            "is not closed",
            "4 boundary edges",
        ],
        true,
    );
    assert_no_output(&s.out());
}

#[test]
fn number_out_of_json_range_names_the_field() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("inf");
    // serde_json refuses 1e999 (it would be inf) while parsing.
    let scene = s.scene(
        "scene.json",
        &mesh("box_2x4x2.obj"),
        &mesh("cube_0p5m.obj"),
        "[0.3, 1e999, 0]",
    );
    let run = rollout(&scene, &pretrained(), &s.out(), &[]);
    assert_error(
        &run,
        &[
            &format!("{}:3:", shown(&scene)),
            "fluids[0].velocity[1]",
            "out of range",
        ],
        true,
    );
    assert_no_output(&s.out());
}

#[test]
fn number_out_of_f32_range_names_the_field() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("f32-range");
    // A fine f64 that is inf as f32.
    let scene = s.scene(
        "scene.json",
        &mesh("box_2x4x2.obj"),
        &mesh("cube_0p5m.obj"),
        "[0.3, 0, -1e300]",
    );
    let run = rollout(&scene, &pretrained(), &s.out(), &[]);
    let line = assert_error(
        &run,
        &[&shown(&scene), "fluids[0].velocity[2]", "finite", "-1e300"],
        true,
    );
    assert!(line.len() < 400, "the value is printed short: {line}");
    assert_no_output(&s.out());
}

// ---- weights ----

#[test]
fn missing_weights_file_is_named() {
    let s = Scratch::new("no-weights");
    let model = s.path("nothing.safetensors");
    let run = rollout(&small_scene(), &model, &s.out(), &[]);
    assert_error(&run, &[&shown(&model), "No such file"], true);
    assert_no_output(&s.out());
}

#[test]
fn weights_missing_a_tensor_name_file_and_tensor() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("missing-tensor");
    let model = s.write(
        "w.safetensors",
        edited_weights(|n, shape, d| (n != "dense2.weight").then_some((shape, d))),
    );
    let run = rollout(&small_scene(), &model, &s.out(), &[]);
    assert_error(&run, &[&shown(&model), "`dense2.weight`", "missing"], true);
    assert_no_output(&s.out());
}

#[test]
fn misshapen_tensor_names_expected_and_found_shapes() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("shape");
    let model = s.write(
        "w.safetensors",
        edited_weights(|n, shape, d| {
            Some((
                if n == "conv1.kernel" {
                    vec![4, 4, 4, 64, 96]
                } else {
                    shape
                },
                d,
            ))
        }),
    );
    let run = rollout(&small_scene(), &model, &s.out(), &[]);
    assert_error(
        &run,
        &[
            &shown(&model),
            "`conv1.kernel`",
            "expected shape [4, 4, 4, 96, 64]",
            "found [4, 4, 4, 64, 96]",
        ],
        true,
    );
    assert_no_output(&s.out());
}

#[test]
fn nan_in_a_tensor_names_the_tensor() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("nan");
    let model = s.write(
        "w.safetensors",
        edited_weights(|n, shape, mut d| {
            if n == "dense0_fluid.bias" {
                d[5] = f32::NAN;
            }
            Some((shape, d))
        }),
    );
    let run = rollout(&small_scene(), &model, &s.out(), &[]);
    assert_error(
        &run,
        &[
            &shown(&model),
            "`dense0_fluid.bias`",
            "element 5",
            "not finite",
        ],
        true,
    );
    assert_no_output(&s.out());
}

#[test]
fn random_bytes_are_not_safetensors() {
    let s = Scratch::new("random");
    let bytes: Vec<u8> = (0u32..4096)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    let model = s.write("random.safetensors", bytes);
    let run = rollout(&small_scene(), &model, &s.out(), &[]);
    assert_error(&run, &[&shown(&model), "not a safetensors file"], true);
    assert_no_output(&s.out());
}

#[test]
fn truncated_weights_are_not_safetensors() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("truncated");
    let bytes = std::fs::read(pretrained()).unwrap();
    let model = s.write("truncated.safetensors", &bytes[..bytes.len() / 2]);
    let run = rollout(&small_scene(), &model, &s.out(), &[]);
    assert_error(&run, &[&shown(&model), "not a safetensors file"], true);
    assert_no_output(&s.out());
}

// ---- adapters ----

#[test]
fn adapters_lists_at_least_one() {
    let run = lf(&["adapters".as_ref()]);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.lines().any(|l| !l.trim().is_empty()),
        "no adapter listed"
    );
}

#[test]
fn unknown_adapter_lists_the_available_ones() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("adapter");
    let run = rollout(
        &small_scene(),
        &pretrained(),
        &s.out(),
        &["--adapter", "nonexistent-adapter-xyz"],
    );
    let line = assert_error(&run, &["nonexistent-adapter-xyz", "available: "], false);
    let listed = lf(&["adapters".as_ref()]);
    for adapter in String::from_utf8_lossy(&listed.stdout)
        .lines()
        .filter(|l| !l.trim().is_empty())
    {
        assert!(line.contains(adapter), "{adapter:?} not in: {line}");
    }
    assert_no_output(&s.out());
}

#[test]
fn rollout_help() {
    let run = lf(&["rollout".as_ref(), "--help".as_ref()]);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    for flag in ["--scene", "--model", "--frames", "--out", "--adapter"] {
        assert!(stdout.contains(flag), "help lacks {flag}:\n{stdout}");
    }
}

// ---- existing output ----

fn precious(s: &Scratch) -> (PathBuf, &'static [u8]) {
    const OLD: &[u8] = b"an earlier rollout, not to be touched";
    let out = s.out();
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    std::fs::write(&out, OLD).unwrap();
    (out, OLD)
}

fn assert_only(out: &Path, contents: &[u8]) {
    assert_eq!(
        std::fs::read(out).unwrap(),
        contents,
        "{} was changed",
        out.display()
    );
    let names: Vec<_> = std::fs::read_dir(out.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        names,
        [out.file_name().unwrap()],
        "temporaries left beside the output"
    );
}

#[test]
fn failing_run_keeps_an_existing_output() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("keep-early");
    let (out, old) = precious(&s);
    let model = s.write(
        "w.safetensors",
        edited_weights(|n, shape, d| (n != "conv3.bias").then_some((shape, d))),
    );
    let run = rollout(&small_scene(), &model, &out, &[]);
    assert_error(&run, &["`conv3.bias`", "missing"], true);
    assert_only(&out, old);
}

#[test]
fn run_failing_after_the_writer_opened_keeps_an_existing_output() {
    lf_test_support::require_shared!(PRETRAINED);
    let s = Scratch::new("keep-late");
    let (out, old) = precious(&s);
    // Valid, finite weights whose output overflows: the rollout diverges at frame 1,
    // after the boundary and frame 0 went to the temporary file.
    let model = s.write(
        "w.safetensors",
        edited_weights(|n, shape, d| {
            let d = if n == "conv3.bias" || n == "dense3.bias" {
                vec![f32::MAX; d.len()]
            } else {
                d
            };
            Some((shape, d))
        }),
    );
    let run = rollout(&small_scene(), &model, &out, &[]);
    assert_error(&run, &["rollout diverged at frame 1", "not finite"], false);
    assert_only(&out, old);
}

/// A model of one architecture where a command needs another (DMCF's where `average`
/// reads CConv's tensors): one error naming the file and the architecture, nothing written.
#[test]
fn a_model_of_another_architecture_is_named() {
    let dmcf = lf_test_support::require_shared!("fixtures/dmcf/dmcf_liquid3d.safetensors");
    let s = Scratch::new("other-arch");
    let out = s.path("out/avg.safetensors");
    let run = lf(&[
        "average".as_ref(),
        dmcf.as_ref(),
        dmcf.as_ref(),
        "--out".as_ref(),
        out.as_ref(),
    ]);
    assert_error(&run, &[&shown(&dmcf), "architecture `dmcf`"], true);
    assert_no_output(&out);
}
