//! `lf train` and `lf eval` on a tiny generated dataset: a run stopped part way and
//! resumed ends with the same weights, bit for bit, as an uninterrupted one (and the same
//! log); `eval` reports the paper's metrics as JSON; bad input gives one clear error and
//! touches nothing.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn lf(args: &[&str]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lf"));
    cmd.args(args);
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        cmd.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    cmd.output().expect("running lf")
}

fn ok(run: Output) -> String {
    let err = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(run.status.success(), "lf failed:\n{err}");
    String::from_utf8_lossy(&run.stdout).into_owned()
}

fn error_line(run: &Output) -> String {
    let err = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    lines[0].to_string()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lf-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Three small scenes (two train, one valid) of 0.2 s: 11 frames, ≈ 100 particles each.
fn dataset(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    ok(lf(&[
        "generate",
        "--out",
        data.to_str().unwrap(),
        "--scenes",
        "3",
        "--seconds",
        "0.2",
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
    ]));
    data
}

fn train(data: &Path, out: &Path, iterations: u32) -> Output {
    train_with(data, out, iterations, &[])
}

fn train_with(data: &Path, out: &Path, iterations: u32, extra: &[&str]) -> Output {
    let iterations = iterations.to_string();
    let mut args = vec![
        "train",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--preset",
        "tiny",
        "--iterations",
        &iterations,
        "--batch",
        "2",
        "--seed",
        "7",
        "--checkpoint-every",
        "2",
        "--validate-every",
        "3",
        "--valid-stride",
        "4",
    ];
    args.extend_from_slice(extra);
    lf(&args)
}

#[test]
fn resume_is_exact_and_eval_reports_metrics() {
    let dir = scratch("resume");
    let data = dataset(&dir);
    let (whole, split) = (dir.join("whole"), dir.join("split"));
    ok(train(&data, &whole, 6));
    ok(train(&data, &split, 4));
    // A kill after iteration 4's log line but before its checkpoint leaves a later line;
    // the resumed run drops it and redoes the iteration.
    let log = split.join("metrics.jsonl");
    let mut text = std::fs::read_to_string(&log).unwrap();
    text.push_str("{\"iteration\":5,\"loss\":1.0}\n");
    std::fs::write(&log, text).unwrap();
    let resumed = train(&data, &split, 6);
    assert!(String::from_utf8_lossy(&resumed.stderr).contains("resuming"));
    ok(resumed);
    let read = |p: &Path| std::fs::read(p).unwrap();
    assert_eq!(
        read(&whole.join("model.safetensors")),
        read(&split.join("model.safetensors"))
    );
    assert_eq!(
        read(&whole.join("checkpoint.safetensors")),
        read(&split.join("checkpoint.safetensors"))
    );
    let strip = |p: &Path| -> Vec<serde_json::Value> {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                let o = v.as_object_mut().unwrap();
                o.remove("seconds");
                // Every run also validates at its last iteration (4 for the first part).
                if !o["iteration"].as_u64().unwrap().is_multiple_of(3) {
                    o.remove("validation");
                }
                v
            })
            .collect()
    };
    let lines = strip(&whole.join("metrics.jsonl"));
    assert_eq!(lines, strip(&log));
    assert_eq!(lines.len(), 6);
    assert!(lines[2]["validation"]["n2"].as_f64().unwrap() > 0.0);
    assert!(
        lines[2]["validation"]["sequence_mean_nearest_distance"]
            .as_f64()
            .unwrap()
            > 0.0
    );

    // The metrics as an MCAP channel, one message per iteration.
    let mcap_bytes = read(&whole.join("metrics.mcap"));
    let msgs: Vec<_> = mcap::MessageStream::new(&mcap_bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    assert_eq!(msgs.len(), 6);
    assert_eq!(msgs[0].channel.topic, "/train/metrics");
    let last: serde_json::Value = serde_json::from_slice(&msgs[5].data).unwrap();
    assert_eq!(last["iteration"].as_u64(), Some(6));

    let model = whole.join("model.safetensors");
    // `lf eval` of the model on `copies` repetitions of `--data <data>`: its report.
    let eval = |copies: usize, name: &str| -> serde_json::Value {
        let report = dir.join(name);
        let mut args = vec!["eval", "--model", model.to_str().unwrap()];
        for _ in 0..copies {
            args.extend(["--data", data.to_str().unwrap()]);
        }
        args.extend(["--max-frames", "6", "--out", report.to_str().unwrap()]);
        ok(lf(&args));
        serde_json::from_slice(&read(&report)).unwrap()
    };
    let r = eval(1, "eval.json");
    let o = &r["overall"];
    assert_eq!(o["windows"].as_u64(), Some(9), "{r}");
    for k in [
        "n1",
        "n2",
        "n1_gravity_only",
        "n2_gravity_only",
        "sequence_mean_nearest_distance",
    ] {
        assert!(
            o[k].as_f64().is_some_and(|x| x.is_finite() && x > 0.0),
            "{k}: {r}"
        );
    }
    // Stability of each scene's sequence rollout: the most particles outside in a frame,
    // the first frame with one (null when none left), and their sum overall.
    let mut outside = 0;
    let mut one_step = std::collections::BTreeMap::new();
    for sc in r["scenes"].as_array().unwrap() {
        assert_eq!(sc["sequence_frames"].as_u64(), Some(5), "{sc}");
        let most = sc["sequence_most_outside"].as_u64().unwrap();
        assert_eq!(
            most == 0,
            sc["sequence_first_outside_frame"].is_null(),
            "{sc}"
        );
        outside += most;
        for k in ["n1_outside", "n1_outside_gravity_only"] {
            *one_step.entry(k).or_insert(0) += sc[k].as_u64().unwrap();
        }
    }
    assert_eq!(o["sequence_most_outside"].as_u64(), Some(outside), "{r}");
    // One step's outside counts from ground-truth states: summed over the scenes.
    for (k, n) in one_step {
        assert_eq!(o[k].as_u64(), Some(n), "{k}: {r}");
    }
    // Repeated `--data` pools the scenes: the same dataset twice doubles the windows and
    // the particles outside, and keeps the window-weighted means.
    let t = eval(2, "eval_twice.json");
    let t = &t["overall"];
    assert_eq!(t["windows"].as_u64(), Some(18), "{t}");
    assert_eq!(
        t["sequence_most_outside"].as_u64(),
        Some(2 * outside),
        "{t}"
    );
    for k in [
        "n1",
        "n2",
        "n1_gravity_only",
        "sequence_mean_nearest_distance",
    ] {
        let (a, b) = (o[k].as_f64().unwrap(), t[k].as_f64().unwrap());
        assert!((a - b).abs() <= 1e-12 * a.abs(), "{k}: {a} once, {b} twice");
    }
    assert!(lines[2]["validation"]["sequence_most_outside"].is_u64());
    assert!(lines[2]["validation"]["n1_outside"].is_u64());
    assert_eq!(
        r["network"]["layer_channels"],
        serde_json::json!([8, 16, 16, 3])
    );

    // `--init` starts a new run from a model: with no iterations it writes that model
    // back unchanged. Repeated `--data` pools the datasets' scenes.
    let init = dir.join("init");
    let (d, m, o) = (
        data.to_str().unwrap(),
        model.to_str().unwrap(),
        init.to_str().unwrap(),
    );
    let run = lf(&[
        "train",
        "--data",
        d,
        "--data",
        d,
        "--out",
        o,
        "--preset",
        "tiny",
        "--init",
        m,
        "--iterations",
        "0",
    ]);
    assert!(
        String::from_utf8_lossy(&run.stderr).contains("4 scenes"),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    ok(run);
    assert_eq!(read(&init.join("model.safetensors")), read(&model));
    let e = error_line(&lf(&[
        "train",
        "--data",
        d,
        "--out",
        dir.join("init_small").to_str().unwrap(),
        "--preset",
        "small",
        "--init",
        m,
    ]));
    assert!(e.contains("--init") && e.contains("another network"), "{e}");

    // A checkpoint of another preset is refused and left as it is.
    let before = read(&whole.join("checkpoint.safetensors"));
    let run = lf(&[
        "train",
        "--data",
        data.to_str().unwrap(),
        "--out",
        whole.to_str().unwrap(),
        "--preset",
        "small",
        "--iterations",
        "8",
    ]);
    let e = error_line(&run);
    assert!(
        e.contains("checkpoint.safetensors") && e.contains("another network"),
        "{e}"
    );
    assert_eq!(read(&whole.join("checkpoint.safetensors")), before);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A training option kept in the checkpoint: `flags` change the run, a resume without
/// them keeps the checkpoint's setting and ends with the same bits as an uninterrupted
/// run, and `bad` is refused, naming `flag`, before a run directory is made.
fn option_resumes_exactly(name: &str, flags: &[&str], bad: &[&str], flag: &str) {
    let dir = scratch(name);
    let data = dataset(&dir);
    let (clean, whole, split) = (dir.join("clean"), dir.join("whole"), dir.join("split"));
    ok(train(&data, &clean, 3));
    ok(train_with(&data, &whole, 3, flags));
    ok(train_with(&data, &split, 2, flags));
    let resumed = train(&data, &split, 3);
    assert!(String::from_utf8_lossy(&resumed.stderr).contains("resuming"));
    ok(resumed);
    let model = |d: &Path| std::fs::read(d.join("model.safetensors")).unwrap();
    assert_eq!(model(&whole), model(&split));
    assert_ne!(model(&whole), model(&clean), "{flags:?} changed nothing");

    let e = error_line(&train_with(&data, &dir.join("bad"), 1, bad));
    assert!(e.contains(flag), "{e}");
    assert!(
        !dir.join("bad").exists(),
        "a refused run made its directory"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Training noise.
#[test]
fn noisy_training_resumes_exactly() {
    option_resumes_exactly(
        "noise",
        &["--noise-position", "0.002", "--noise-velocity", "0.05"],
        &["--noise-velocity=-1"],
        "--noise-velocity",
    );
}

/// Impact-weighted draws.
#[test]
fn impact_weighted_training_resumes_exactly() {
    option_resumes_exactly(
        "impact",
        &["--impact-share", "0.75"],
        &["--impact-share", "1.5"],
        "--impact-share",
    );
}

/// Pushforward: inputs from the network's own rollout.
#[test]
fn pushforward_training_resumes_exactly() {
    option_resumes_exactly(
        "pushforward",
        &["--pushforward", "2"],
        &["--pushforward", "17"],
        "--pushforward",
    );
}

/// The loss's wall weight.
#[test]
fn wall_weighted_training_resumes_exactly() {
    option_resumes_exactly(
        "wall",
        &["--wall-weight", "4"],
        &["--wall-weight=-1"],
        "--wall-weight",
    );
}

/// The unroll's step decay: its own change beside the unroll's, kept in the checkpoint.
#[test]
fn step_decayed_training_resumes_exactly() {
    let flags = ["--unroll", "3", "--step-decay", "0.5"];
    option_resumes_exactly("decay", &flags, &["--step-decay", "0"], "--step-decay");
    let dir = scratch("decay-apart");
    let data = dataset(&dir);
    let (uniform, decayed) = (dir.join("uniform"), dir.join("decayed"));
    ok(train_with(&data, &uniform, 2, &flags[..2]));
    ok(train_with(&data, &decayed, 2, &flags));
    let model = |d: &Path| std::fs::read(d.join("model.safetensors")).unwrap();
    assert_ne!(
        model(&uniform),
        model(&decayed),
        "the decay changed nothing"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Gradients through the unrolled steps' geometry (issue 32, item 5): a change of the
/// model, kept in the checkpoint (the resumed half is given no flag); a CConv flag, so
/// GNS refuses it by name.
#[test]
fn training_through_positions_resumes_exactly() {
    option_resumes_exactly(
        "through",
        &["--through-positions"],
        &["--through-positions", "--arch", "gns"],
        "--through-positions",
    );
}

/// An unroll of three steps, every step in the loss; scenes too short for an unroll of
/// eight (11 frames have 3 windows of 9) still train, and none of 8 frames is refused.
#[test]
fn unrolled_training_resumes_exactly() {
    option_resumes_exactly("unroll", &["--unroll", "3"], &["--unroll", "1"], "--unroll");
    let dir = scratch("unroll-short");
    let data = dataset(&dir);
    ok(train_with(&data, &dir.join("eight"), 1, &["--unroll", "8"]));
    for f in std::fs::read_dir(data.join("train")).unwrap() {
        let f = f.unwrap().path();
        let (mut frames, _) = lf_data::read_dataset(&f).unwrap();
        frames.positions.truncate(8);
        frames.velocities.truncate(8);
        frames.frame_ids.truncate(8);
        let source = lf_data::DatasetSource {
            format: "truncated".into(),
            files: vec![f.clone()],
            fps: 50.0,
        };
        lf_data::write_dataset(&f, &frames, &source).unwrap();
    }
    let e = error_line(&train_with(
        &data,
        &dir.join("short"),
        1,
        &["--unroll", "8"],
    ));
    assert!(e.contains("9 frames") && e.contains("--data"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_datasets_are_named() {
    let dir = scratch("bad");
    let out = dir.join("run");
    // Missing directory.
    let e = error_line(&lf(&[
        "train",
        "--data",
        dir.join("nope").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]));
    assert!(e.contains("nope"), "{e}");
    // A truncated scene file.
    let data = dataset(&dir);
    let f = data.join("train/scene_00000.mcap");
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
    let e = error_line(&lf(&[
        "train",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]));
    assert!(e.contains("scene_00000.mcap"), "{e}");
    // Another file type where a scene should be.
    std::fs::write(&f, b"not an mcap file").unwrap();
    let e = error_line(&lf(&[
        "train",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]));
    assert!(e.contains("scene_00000.mcap"), "{e}");
    // Unknown preset, zero batch.
    let e = error_line(&lf(&[
        "train",
        "--data",
        data.to_str().unwrap(),
        "--preset",
        "huge",
    ]));
    assert!(e.contains("--preset") && e.contains("huge"), "{e}");
    assert!(!out.exists(), "a failed run created its directory");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `lf average`: the element-wise mean of its inputs' weights (the f64 mean rounded to
/// f32 once), the same model twice its own bits; a model of another network is refused,
/// naming its file, and nothing is written.
#[test]
fn average_writes_the_mean_of_its_inputs() {
    use lf_sim::{NetworkConfig, Weights};
    let dir = scratch("average");
    let small = NetworkConfig {
        layer_channels: vec![16, 32, 32, 3],
        ..NetworkConfig::default()
    };
    let write = |name: &str, w: &Weights| {
        let p = dir.join(name);
        std::fs::write(&p, w.to_bytes()).unwrap();
        p.to_str().unwrap().to_string()
    };
    let models: Vec<Weights> = (1..=3).map(|s| lf_train::init_weights(&small, s)).collect();
    let paths: Vec<String> = models
        .iter()
        .enumerate()
        .map(|(i, w)| write(&format!("m{i}.safetensors"), w))
        .collect();
    let out = dir.join("mean.safetensors");
    let run = |inputs: &[&str], out: &Path| {
        let mut args = vec!["average", "--out", out.to_str().unwrap()];
        args.extend_from_slice(inputs);
        lf(&args)
    };
    ok(run(&[&paths[0], &paths[1], &paths[2]], &out));
    let mean = Weights::load_described(&out).unwrap();
    assert_eq!(mean.config, small);
    for (name, got) in &mean.tensors {
        for (i, g) in got.iter().enumerate() {
            let sum: f64 = models.iter().map(|m| m.get(name)[i] as f64).sum();
            assert_eq!(*g, (sum / 3.0) as f32, "{name}[{i}]");
        }
    }
    let twice = dir.join("twice.safetensors");
    ok(run(&[&paths[0], &paths[0]], &twice));
    assert_eq!(Weights::load_described(&twice).unwrap(), models[0]);

    let tiny = NetworkConfig {
        layer_channels: vec![8, 16, 16, 3],
        ..NetworkConfig::default()
    };
    let other = write("other.safetensors", &lf_train::init_weights(&tiny, 4));
    let refused = dir.join("refused.safetensors");
    let e = error_line(&run(&[&paths[0], &other], &refused));
    assert!(
        e.contains("other.safetensors") && e.contains("another network"),
        "{e}"
    );
    let e = error_line(&run(&[&paths[0], "missing.safetensors"], &refused));
    assert!(e.contains("missing.safetensors"), "{e}");
    assert!(!refused.exists(), "a refused average wrote its file");
    let _ = std::fs::remove_dir_all(&dir);
}
