//! `lf rollout --method …`: which simulator a rollout runs, and `--method auto
//! --tolerance D`, the cheapest that a scene needs (issue 31, item 3).
//!
//! Auto runs every candidate (the CPU DFSPH at each of `lf chart`'s settings, the GPU DFSPH
//! at the same settings with `--gpu-dfsph`, each `--models` network, guarded with
//! `--guard`) on a calibration window of the user's scene (its first second, or
//! `--calibration-seconds`), checked frame by frame by `lf suite`'s failure rules (v1
//! thresholds) against `lf chart`'s tight CPU DFSPH reference, through the suite's own
//! runner (`chart::suite::run_method`, `run_reference`). It discards the candidates that
//! fail or whose mean nearest distance to the reference (the paper's metric, averaged over
//! the window's frames) exceeds D, and takes the cheapest of the rest by wall seconds per
//! simulated second. The table it decided from goes to the terminal and, with the choice
//! and the reason, into the rollout's MCAP as the metadata record `lfluids.auto`.
//!
//! Each candidate runs once, from the scene's own start (no jitter): the choice is as
//! repeatable as the runs are, and its timings are this adapter's.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use lf_gpu::Gpu;
use lf_scene::Scene;
use lf_sim::Network;
use serde_json::{Value, json};

use crate::CliResult;
use crate::chart::suite::guard::Guard;
use crate::chart::suite::{
    Checks, Method, Outcome, Thresholds, outcome_json, run_method, run_reference, start_particles,
};
use crate::chart::{
    DEFAULT_DFSPH, DfsphSetting, FPS, REFERENCE, REFERENCE_MAX_ITERATIONS, parse_dfsph,
    steps_per_frame,
};
use crate::import_model::load_network;

/// The MCAP metadata record with auto's choice and its evidence.
pub const AUTO_METADATA: &str = "lfluids.auto";

#[derive(clap::Args)]
pub struct MethodArgs {
    /// What simulates the scene: `model` (the --model network), `auto` (the cheapest
    /// candidate within --tolerance of a tight DFSPH reference on a calibration window), or
    /// a DFSPH setting named as `lf suite` names it, `dfsph-cpu-DT-MAXERR` or
    /// `dfsph-gpu-DT-MAXERR` (s, % of ρ0; e.g. dfsph-cpu-0.004-1); a DFSPH frame is 1/50 s.
    #[arg(long, default_value = "model")]
    method: String,
    /// --method auto: the largest mean distance (m) from each reference particle to the
    /// nearest particle of a candidate, averaged over the calibration window's frames.
    #[arg(long, value_name = "D")]
    tolerance: Option<f64>,
    /// --method auto: candidate networks, comma-separated (default: the shipped model).
    #[arg(long, value_delimiter = ',')]
    models: Vec<PathBuf>,
    /// --method auto: candidate DFSPH settings as DT:MAXERR pairs (default: `lf chart`'s,
    /// 0.001:0.01,0.002:0.1,0.004:1,0.008:1).
    #[arg(long)]
    dfsph: Option<String>,
    /// --method auto: also the GPU DFSPH at each DFSPH setting.
    #[arg(long)]
    gpu_dfsph: bool,
    /// --method auto: simulated seconds of the calibration window (the scene's start;
    /// default 1, capped at the rollout's --frames).
    #[arg(long)]
    calibration_seconds: Option<f64>,
    /// --method auto: where no candidate meets --tolerance, use the closest (and say so)
    /// instead of refusing.
    #[arg(long)]
    best_effort: bool,
}

/// What `--method` asks for, every flag checked.
pub enum Plan {
    /// The `--model` network.
    Model,
    /// One DFSPH setting.
    Dfsph(Method),
    Auto(AutoOptions),
}

pub struct AutoOptions {
    tolerance: f64,
    /// (path, network, steps per 50 fps frame), loaded.
    models: Vec<(PathBuf, Box<dyn Network>, u32)>,
    dfsph: Vec<DfsphSetting>,
    gpu_dfsph: bool,
    calibration_seconds: f64,
    best_effort: bool,
}

/// The accepted `--method` values, for its errors.
const METHODS: &str =
    "model, auto, dfsph-cpu-DT-MAXERR or dfsph-gpu-DT-MAXERR (e.g. dfsph-cpu-0.004-1)";

/// Reads `--method` and the auto flags; refuses an unknown method and auto's flags
/// without `--method auto`. Loads auto's candidate networks (a bad file is named here,
/// before anything runs).
pub fn plan(a: &MethodArgs, default_model: &Path) -> CliResult<Plan> {
    let method = a.method.trim();
    if method != "auto" {
        let given = [
            (a.tolerance.is_some(), "--tolerance"),
            (!a.models.is_empty(), "--models"),
            (a.dfsph.is_some(), "--dfsph"),
            (a.gpu_dfsph, "--gpu-dfsph"),
            (a.calibration_seconds.is_some(), "--calibration-seconds"),
            (a.best_effort, "--best-effort"),
        ];
        if let Some((_, flag)) = given.iter().find(|(g, _)| *g) {
            return Err(
                format!("{flag} is an option of --method auto (--method is {method:?})").into(),
            );
        }
    }
    match method {
        "model" => return Ok(Plan::Model),
        "auto" => {}
        other => {
            let dfsph = |prefix: &str| other.strip_prefix(prefix);
            let (gpu, rest) = match (dfsph("dfsph-cpu-"), dfsph("dfsph-gpu-")) {
                (Some(r), _) => (false, r),
                (_, Some(r)) => (true, r),
                _ => {
                    return Err(
                        format!("--method: unknown method {other:?}; expected {METHODS}").into(),
                    );
                }
            };
            let bad = || format!("--method {other:?}: expected {METHODS}");
            let (dt, err) = rest.split_once('-').ok_or_else(bad)?;
            let setting = parse_dfsph(&format!("{dt}:{err}")).map_err(|_| bad())?[0];
            return Ok(Plan::Dfsph(Method::Dfsph { gpu, setting }));
        }
    }
    let tolerance = a
        .tolerance
        .ok_or("--method auto needs --tolerance D (m, the mean nearest distance it may keep)")?;
    if !(tolerance.is_finite() && tolerance > 0.0) {
        return Err(
            format!("--tolerance: expected a positive distance in m, got {tolerance}").into(),
        );
    }
    let calibration_seconds = a.calibration_seconds.unwrap_or(1.0);
    if !(calibration_seconds.is_finite() && calibration_seconds * FPS >= 1.0 - 1e-9) {
        return Err(format!(
            "--calibration-seconds: expected at least one frame (1/{FPS} s), got {calibration_seconds}"
        )
        .into());
    }
    let dfsph = parse_dfsph(a.dfsph.as_deref().unwrap_or(DEFAULT_DFSPH))?;
    let paths = if a.models.is_empty() {
        vec![default_model.to_path_buf()]
    } else {
        a.models.clone()
    };
    let mut models: Vec<(PathBuf, Box<dyn Network>, u32)> = Vec::new();
    for p in paths {
        if models.iter().any(|m| m.0 == p) {
            continue;
        }
        let w = load_network(&p).map_err(|e| format!("--models: {e}"))?;
        let n = steps_per_frame(&p, w.dt()).map_err(|e| format!("--models: {e}"))?;
        models.push((p, w, n));
    }
    let named: Vec<Method> = (models.iter())
        .map(|(path, _, _)| Method::Model {
            path: path.clone(),
            guard: false,
        })
        .collect();
    Method::check_unique(&named)?;
    Ok(Plan::Auto(AutoOptions {
        tolerance,
        models,
        dfsph,
        gpu_dfsph: a.gpu_dfsph,
        calibration_seconds,
        best_effort: a.best_effort,
    }))
}

/// Auto's choice: the method, its network where it is one, and the metadata record.
pub struct Decision {
    pub method: Method,
    pub network: Option<(PathBuf, Box<dyn Network>)>,
    pub metadata: BTreeMap<String, String>,
}

/// A candidate's line of the table.
struct Row {
    method: Method,
    /// Its calibration run, or why it did not run.
    outcome: Result<Outcome, String>,
    verdict: Verdict,
}

#[derive(Clone, Copy, PartialEq, Debug)]
enum Verdict {
    Within,
    Over,
    Failed,
    Skipped,
}

impl Verdict {
    fn word(self) -> &'static str {
        match self {
            Verdict::Within => "within",
            Verdict::Over => "over",
            Verdict::Failed => "failed",
            Verdict::Skipped => "skipped",
        }
    }
}

fn verdict(o: &Outcome, tolerance: f64) -> Verdict {
    match (&o.failure, o.mean_nearest()) {
        (Some(_), _) | (None, None) => Verdict::Failed,
        (None, Some(d)) if d <= tolerance => Verdict::Within,
        (None, Some(_)) => Verdict::Over,
    }
}

/// The index of the cheapest row within tolerance, if any.
fn cheapest(rows: &[Row]) -> Option<usize> {
    let cost = |r: &Row| {
        (r.outcome.as_ref().ok())
            .and_then(Outcome::seconds_per_sim_second)
            .unwrap_or(f64::INFINITY)
    };
    (0..rows.len())
        .filter(|&i| rows[i].verdict == Verdict::Within)
        .min_by(|&a, &b| cost(&rows[a]).total_cmp(&cost(&rows[b])))
}

/// The row nearest to meeting the tolerance: of those that did not fail, the smallest mean
/// distance; where all failed, the one that survived the most frames (then the smallest
/// distance). `None` where nothing ran.
fn closest(rows: &[Row]) -> Option<usize> {
    let key = |r: &Row| {
        let o = r.outcome.as_ref().ok()?;
        let d = o.mean_nearest().unwrap_or(f64::INFINITY);
        Some((o.failure.is_some(), std::cmp::Reverse(o.frames_survived), d))
    };
    (0..rows.len())
        .filter_map(|i| key(&rows[i]).map(|k| (i, k)))
        .min_by(|(_, a), (_, b)| (a.0, a.1).cmp(&(b.0, b.1)).then(a.2.total_cmp(&b.2)))
        .map(|(i, _)| i)
}

fn table(rows: &[Row], frames: usize, tolerance: f64) -> String {
    let mut s = format!(
        "{:<28} {:>10} {:>16} {:>9}  status (tolerance {tolerance} m)\n",
        "method", "s/sim s", "mean nearest m", "frames"
    );
    for r in rows {
        match &r.outcome {
            Err(why) => s += &format!("{:<28} skipped: {why}\n", r.method.id()),
            Ok(o) => {
                let cost = o
                    .seconds_per_sim_second()
                    .map_or("-".into(), |c| format!("{c:.3}"));
                let near = o.mean_nearest().map_or("-".into(), |d| format!("{d:.3e}"));
                let status = match (&o.failure, r.verdict) {
                    (Some(f), _) => {
                        format!("failed: {} at frame {} ({})", f.kind, f.frame, f.why)
                    }
                    (None, Verdict::Within) => "within".to_string(),
                    (None, _) => "over the tolerance".to_string(),
                };
                s += &format!(
                    "{:<28} {cost:>10} {near:>16} {:>9}  {status}\n",
                    r.method.id(),
                    format!("{}/{frames}", o.frames_survived)
                );
            }
        }
    }
    s
}

/// Calibrates every candidate on the first frames of `scene` and picks one. `rollout_frames`:
/// the rollout's length, which caps the window. Prints the table; refuses (after printing
/// it) where no candidate meets the tolerance, unless `--best-effort`.
pub fn decide(
    gpu: &Gpu,
    scene: &Scene,
    scene_path: &Path,
    o: AutoOptions,
    rollout_frames: u32,
    guard: bool,
) -> CliResult<Decision> {
    let mut frames = (o.calibration_seconds * FPS + 1e-9).floor() as usize;
    if frames > rollout_frames as usize {
        eprintln!(
            "note: the calibration window ({frames} frames) is capped at the rollout's \
             {rollout_frames} frames"
        );
        frames = rollout_frames as usize;
    }
    if frames == 0 {
        return Err("--method auto: the rollout has no frames to calibrate on".into());
    }
    let radius = scene.particle_radius as f32;
    let start = start_particles(scene).map_err(|e| format!("--method auto: {e}"))?;
    let checks0 = Checks::of(scene, Thresholds::V1);
    eprintln!(
        "auto: calibrating on the first {frames} frames ({} s) of {} against the reference \
         (CPU DFSPH dt {} s, maxError {} %, maxErrorV {} %)",
        frames as f64 / FPS,
        scene_path.display(),
        REFERENCE.dt,
        REFERENCE.max_error,
        REFERENCE.max_error_v
    );
    let (reference, ref_outcome) = run_reference(&start, radius, frames, &checks0)?;
    if let Some(f) = &ref_outcome.failure {
        return Err(format!(
            "--method auto: the reference DFSPH failed at frame {} ({}: {}); nothing to \
             calibrate against",
            f.frame, f.kind, f.why
        )
        .into());
    }
    let checks = Checks {
        reference: Some(&reference),
        ..checks0
    };
    let guard_discs = Guard::of(scene);
    let mut methods: Vec<Method> = Vec::new();
    let on = if o.gpu_dfsph {
        &[false, true][..]
    } else {
        &[false][..]
    };
    for &gpu in on {
        methods.extend(
            o.dfsph
                .iter()
                .map(|&setting| Method::Dfsph { gpu, setting }),
        );
    }
    methods.extend(o.models.iter().map(|(path, _, _)| Method::Model {
        path: path.clone(),
        guard,
    }));
    let mut rows = Vec::new();
    for method in methods {
        let unfit = match &method {
            Method::Model { path, .. } => {
                let (_, net, _) = o.models.iter().find(|m| &m.0 == path).expect("loaded");
                crate::scene_fits_model(scene, net.as_ref(), path)
                    .err()
                    .map(|e| e.to_string())
            }
            Method::Dfsph { .. } => None,
        };
        let outcome = match unfit {
            Some(why) => Err(why),
            None => Ok(run_method(
                gpu,
                &method,
                &o.models,
                scene,
                &start,
                frames,
                &checks,
                &guard_discs,
            )?),
        };
        let verdict = outcome
            .as_ref()
            .map_or(Verdict::Skipped, |r| verdict(r, o.tolerance));
        if let Ok(r) = &outcome {
            eprintln!(
                "auto: {}: {} of {frames} frames, {} s per simulated s, mean nearest {} m: {}",
                method.id(),
                r.frames_survived,
                r.seconds_per_sim_second()
                    .map_or("-".into(), |c| format!("{c:.3}")),
                r.mean_nearest().map_or("-".into(), |d| format!("{d:.3e}")),
                verdict.word()
            );
        }
        rows.push(Row {
            method,
            outcome,
            verdict,
        });
    }
    let text = table(&rows, frames, o.tolerance);
    print!("{text}");
    let describe = |i: usize| {
        let r = &rows[i];
        let out = r.outcome.as_ref().expect("ran");
        format!(
            "{} ({} s per simulated s, mean nearest {} m{})",
            r.method.id(),
            out.seconds_per_sim_second()
                .map_or("-".into(), |c| format!("{c:.3}")),
            out.mean_nearest()
                .map_or("-".into(), |d| format!("{d:.3e}")),
            out.failure
                .as_ref()
                .map(|f| format!(", failed: {} at frame {}", f.kind, f.frame))
                .unwrap_or_default()
        )
    };
    let (chosen, met, reason) = match cheapest(&rows) {
        Some(i) => {
            let within = rows.iter().filter(|r| r.verdict == Verdict::Within).count();
            let reason = format!(
                "the cheapest of the {within} of {} candidates that did not fail and stayed \
                 within {} m of the reference on the first {frames} frames: {}",
                rows.len(),
                o.tolerance,
                describe(i)
            );
            eprintln!("auto: chose {reason}");
            (i, true, reason)
        }
        None => {
            let Some(i) = closest(&rows) else {
                return Err("--method auto: no candidate could run on this scene".into());
            };
            let what = format!(
                "no candidate stays within --tolerance {} m of the reference on the first \
                 {frames} frames without failing; the closest is {}",
                o.tolerance,
                describe(i)
            );
            if !o.best_effort {
                return Err(format!(
                    "{what}; pass a larger --tolerance, or --best-effort to use the closest"
                )
                .into());
            }
            eprintln!("warning: {what}; --best-effort: using it");
            (i, false, format!("--best-effort: {what}"))
        }
    };
    let candidates: Vec<Value> = rows
        .iter()
        .map(|r| match &r.outcome {
            Ok(out) => {
                let mut v = outcome_json(&r.method, "calibration", 0, frames, start.1.len(), out);
                v["verdict"] = json!(r.verdict.word());
                v
            }
            Err(why) => json!({
                "method": r.method.id(),
                "kind": r.method.kind(),
                "settings": r.method.settings(),
                "verdict": "skipped",
                "why": why,
            }),
        })
        .collect();
    let method = rows[chosen].method.clone();
    let t = Thresholds::V1;
    let metadata = BTreeMap::from([
        ("method".to_string(), "auto".to_string()),
        ("chosen".to_string(), method.id()),
        ("met_tolerance".to_string(), met.to_string()),
        ("best_effort".to_string(), o.best_effort.to_string()),
        ("reason".to_string(), reason),
        ("tolerance_m".to_string(), o.tolerance.to_string()),
        (
            "calibration_seconds".to_string(),
            (frames as f64 / FPS).to_string(),
        ),
        ("calibration_frames".to_string(), frames.to_string()),
        (
            "reference".to_string(),
            json!({
                "solver": "dfsph-cpu",
                "settings": REFERENCE.json(),
                "max_iterations": REFERENCE_MAX_ITERATIONS,
                "seconds_per_sim_second": ref_outcome.seconds_per_sim_second(),
            })
            .to_string(),
        ),
        (
            "failure_rules".to_string(),
            json!({
                "max_outside_fraction": t.max_outside_fraction,
                "max_density_ratio": t.max_density_ratio,
                "max_energy_gain": t.max_energy_gain,
                "max_unconverged_steps_in_a_row": crate::chart::suite::solver_rules()
                    ["max_unconverged_steps_in_a_row"],
            })
            .to_string(),
        ),
        (
            "candidates".to_string(),
            Value::Array(candidates).to_string(),
        ),
        ("table".to_string(), text),
    ]);
    let network = match &method {
        Method::Model { path, .. } => {
            let i = o.models.iter().position(|m| &m.0 == path).expect("loaded");
            let (p, net, _) = o.models.into_iter().nth(i).expect("there");
            Some((p, net))
        }
        Method::Dfsph { .. } => None,
    };
    Ok(Decision {
        method,
        network,
        metadata,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chart::PAPER;

    fn outcome(failed: bool, frames: usize, nearest: &[f64], wall: f64) -> Outcome {
        Outcome {
            frames_survived: frames,
            failure: failed.then(|| crate::chart::suite::Failure {
                kind: "outside",
                frame: frames + 1,
                why: "test".into(),
            }),
            wall_s: wall,
            simulated_s: 1.0,
            outside_at_end: 0,
            nearest: nearest.to_vec(),
            max_density_ratio: 1.0,
            max_energy_ratio: 1.0,
            fluid_at_end: 1,
        }
    }

    fn row(o: Outcome, tol: f64) -> Row {
        let verdict = verdict(&o, tol);
        Row {
            method: Method::Dfsph {
                gpu: false,
                setting: PAPER,
            },
            outcome: Ok(o),
            verdict,
        }
    }

    #[test]
    fn the_cheapest_within_wins_and_the_closest_is_named_otherwise() {
        let tol = 0.02;
        let rows = vec![
            row(outcome(false, 50, &[0.01, 0.01], 8.0), tol),
            row(outcome(false, 50, &[0.015, 0.015], 2.0), tol),
            // Cheaper, but failed: never chosen however close.
            row(outcome(true, 11, &[0.001], 0.5), tol),
            // Cheaper, but over the tolerance.
            row(outcome(false, 50, &[0.05], 1.0), tol),
        ];
        assert_eq!(rows[2].verdict, Verdict::Failed);
        assert_eq!(rows[3].verdict, Verdict::Over);
        assert_eq!(cheapest(&rows), Some(1));
        // At a tolerance nothing meets, the closest that did not fail.
        let tight: Vec<Row> = rows
            .into_iter()
            .map(|r| row(r.outcome.unwrap(), 1e-4))
            .collect();
        assert_eq!(cheapest(&tight), None);
        assert_eq!(closest(&tight), Some(0));
        // All failed: the one that survived longest.
        let failed = vec![
            row(outcome(true, 3, &[0.001], 1.0), tol),
            row(outcome(true, 9, &[0.5], 1.0), tol),
        ];
        assert_eq!((cheapest(&failed), closest(&failed)), (None, Some(1)));
    }

    #[test]
    fn methods_parse_and_unknown_ones_are_refused() {
        let args = |method: &str, tol: Option<f64>| MethodArgs {
            method: method.into(),
            tolerance: tol,
            models: Vec::new(),
            dfsph: None,
            gpu_dfsph: false,
            calibration_seconds: None,
            best_effort: false,
        };
        let none = Path::new("/nonexistent/model.safetensors");
        assert!(matches!(plan(&args("model", None), none), Ok(Plan::Model)));
        match plan(&args("dfsph-gpu-0.004-1", None), none) {
            Ok(Plan::Dfsph(Method::Dfsph { gpu, setting })) => {
                assert!(gpu);
                assert_eq!((setting.dt, setting.max_error), (0.004, 1.0));
                assert_eq!(setting.max_error_v, PAPER.max_error_v);
            }
            _ => panic!("dfsph-gpu-0.004-1"),
        }
        for bad in [
            "dfsph",
            "sph",
            "dfsph-cpu-0.004",
            "dfsph-cpu-x-1",
            "dfsph-tpu-0.001-1",
        ] {
            let e = plan(&args(bad, None), none).err().expect(bad).to_string();
            assert!(e.starts_with("--method"), "{e}");
            assert!(e.contains("expected model, auto"), "{e}");
        }
        let e = plan(&args("model", Some(0.01)), none)
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("--tolerance is an option of --method auto"),
            "{e}"
        );
        let e = plan(&args("auto", None), none).err().unwrap().to_string();
        assert!(e.contains("needs --tolerance"), "{e}");
        let e = plan(&args("auto", Some(-1.0)), none)
            .err()
            .unwrap()
            .to_string();
        assert!(e.starts_with("--tolerance"), "{e}");
        let e = plan(&args("auto", Some(0.01)), none)
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.starts_with("--models") && e.contains("/nonexistent"),
            "{e}"
        );
    }
}
