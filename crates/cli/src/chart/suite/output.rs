//! The suite's outputs: suite.json, suite.csv, the terminal table, the survival chart
//! (SVG and PNG) and each scene's speed–accuracy front (SVG, drawn by `lf chart`'s code).

use std::path::Path;

use serde_json::{Value, json};

use super::super::svg::{colour, escape, svg};
use super::super::{Failure as ChartFailure, Header, Row};
use super::manifest::Manifest;
use super::{SceneRun, solver_rules};
use crate::CliResult;

pub(in crate::chart) struct Report<'a> {
    pub manifest: &'a Manifest,
    pub adapter: String,
    pub seeds: usize,
    pub scenes: &'a [SceneRun],
    pub references: &'a [Value],
    pub records: &'a [Value],
}

/// One method on one scene over its seeds.
struct Summary {
    scene: String,
    method: String,
    kind: String,
    frames: usize,
    seeds: usize,
    survived: Vec<usize>,
    failures: usize,
    /// The earliest failure: kind, frame, why.
    worst: Option<(String, usize, String)>,
    speed_mean: Option<f64>,
    nearest_mean: Option<f64>,
    nearest_worst: Option<f64>,
}

fn f(v: &Value) -> Option<f64> {
    v.as_f64()
}

fn summaries(records: &[Value]) -> Vec<Summary> {
    let mut out: Vec<Summary> = Vec::new();
    for r in records {
        let (scene, method) = (
            r["scene"].as_str().unwrap_or(""),
            r["method"].as_str().unwrap_or(""),
        );
        let i = match out
            .iter()
            .position(|s| s.scene == scene && s.method == method)
        {
            Some(i) => i,
            None => {
                out.push(Summary {
                    scene: scene.into(),
                    method: method.into(),
                    kind: r["kind"].as_str().unwrap_or("").into(),
                    frames: r["frames"].as_u64().unwrap_or(0) as usize,
                    seeds: 0,
                    survived: Vec::new(),
                    failures: 0,
                    worst: None,
                    speed_mean: None,
                    nearest_mean: None,
                    nearest_worst: None,
                });
                out.len() - 1
            }
        };
        let s = &mut out[i];
        s.seeds += 1;
        s.survived
            .push(r["frames_survived"].as_u64().unwrap_or(0) as usize);
        if let Some(fl) = r["failure"].as_object() {
            s.failures += 1;
            let frame = fl["frame"].as_u64().unwrap_or(0) as usize;
            if s.worst.as_ref().is_none_or(|w| frame < w.1) {
                s.worst = Some((
                    fl["kind"].as_str().unwrap_or("").into(),
                    frame,
                    fl["why"].as_str().unwrap_or("").into(),
                ));
            }
        }
        let n = s.seeds as f64;
        let running = |old: Option<f64>, v: Option<f64>| match (old, v) {
            (None, v) => v,
            (Some(o), Some(v)) => Some(o + (v - o) / n),
            (o, None) => o,
        };
        s.speed_mean = running(s.speed_mean, f(&r["seconds_per_sim_second"]));
        let near = f(&r["mean_nearest_m"]);
        s.nearest_mean = running(s.nearest_mean, near);
        s.nearest_worst = match (s.nearest_worst, near) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
    }
    out
}

impl Summary {
    fn min(&self) -> usize {
        self.survived.iter().copied().min().unwrap_or(0)
    }
    fn max(&self) -> usize {
        self.survived.iter().copied().max().unwrap_or(0)
    }
    fn median(&self) -> f64 {
        let mut v = self.survived.clone();
        v.sort_unstable();
        match v.len() {
            0 => 0.0,
            n if n % 2 == 1 => v[n / 2] as f64,
            n => 0.5 * (v[n / 2 - 1] + v[n / 2]) as f64,
        }
    }
    fn worst_text(&self) -> String {
        self.worst.as_ref().map_or("ok".into(), |(k, fr, _)| {
            format!(
                "{}/{} failed; first: {k} at frame {fr}",
                self.failures, self.seeds
            )
        })
    }
    fn json(&self) -> Value {
        json!({
            "scene": self.scene,
            "method": self.method,
            "kind": self.kind,
            "frames": self.frames,
            "seeds": self.seeds,
            "frames_survived": {"min": self.min(), "median": self.median(), "max": self.max(),
                                "per_seed": self.survived},
            "failed_seeds": self.failures,
            "worst_failure": self.worst.as_ref().map(|(k, fr, w)| json!({"kind": k, "frame": fr, "why": w})),
            "seconds_per_sim_second_mean": self.speed_mean,
            "mean_nearest_m": {"mean": self.nearest_mean, "worst": self.nearest_worst},
        })
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn csv(records: &[Value]) -> String {
    let cols = [
        "scene",
        "method",
        "kind",
        "seed",
        "frames",
        "frames_survived",
        "failure_kind",
        "failure_frame",
        "seconds_per_sim_second",
        "wall_s",
        "simulated_s",
        "fluid_particles",
        "outside_at_end",
        "mean_nearest_m",
        "last_nearest_m",
        "max_density_ratio",
        "max_energy_ratio",
    ];
    let mut out = cols.join(",") + "\n";
    for r in records {
        let cell = |c: &str| {
            let v = match c {
                "failure_kind" => &r["failure"]["kind"],
                "failure_frame" => &r["failure"]["frame"],
                c => &r[c],
            };
            match v {
                Value::Null => String::new(),
                Value::String(s) => csv_field(s),
                v => v.to_string(),
            }
        };
        out += &(cols.iter().map(|c| cell(c)).collect::<Vec<_>>().join(",") + "\n");
    }
    out
}

impl Report<'_> {
    fn json(&self, sums: &[Summary]) -> Value {
        let m = self.manifest;
        let t = m.thresholds;
        json!({
            "suite_version": m.version,
            "manifest": m.path.display().to_string(),
            "adapter": self.adapter,
            "seeds": self.seeds,
            "jitter_m": m.jitter_m,
            "fps": super::FPS,
            "failure_rules": {
                "non-finite": "any particle coordinate not finite",
                "solver-breakdown": solver_rules(),
                "outside": {"max_outside_fraction": t.max_outside_fraction,
                            "box": "the boundary particles' bounding box"},
                "density": {"max_density_ratio": t.max_density_ratio,
                            "measure": "mean over fluid particles of sum_j (1 - r^2/h^2)^3, h = 4 particle radii, fluid neighbours only; against the reference's at the same frame, or the initial frame's where the reference has none"},
                "energy": {"max_energy_gain": t.max_energy_gain,
                           "measure": "sum of g (y - floor) + |v|^2 / 2, v from frame differences; gain over the initial state's"},
            },
            "metric": "mean over reference particles of the distance to the nearest run particle (lf chart's), mean over the frames survived",
            "scenes": self.scenes.iter().map(|s| json!({
                "name": s.name, "file": s.file, "frames": s.frames, "note": s.note,
                "skipped": s.skipped, "fluid_particles": s.fluid_particles,
            })).collect::<Vec<_>>(),
            "references": self.references,
            "summary": sums.iter().map(Summary::json).collect::<Vec<_>>(),
            "runs": self.records,
        })
    }

    fn table(&self, sums: &[Summary]) -> String {
        let mut out = format!(
            "suite v{} ({}): adapter {}; {} seeds, jitter {} m\n{:<18} {:<28} {:>7} {:>16} {:>10} {:>14}  status\n",
            self.manifest.version,
            self.manifest.path.display(),
            self.adapter,
            self.seeds,
            self.manifest.jitter_m,
            "scene",
            "method",
            "frames",
            "survived min/med/max",
            "s/sim s",
            "nearest m worst"
        );
        for s in self.scenes.iter().filter(|s| s.skipped.is_some()) {
            out += &format!(
                "{:<18} skipped: {}\n",
                s.name,
                s.skipped.as_deref().unwrap_or("")
            );
        }
        for s in sums {
            out += &format!(
                "{:<18} {:<28} {:>7} {:>16} {:>10} {:>14}  {}\n",
                s.scene,
                s.method,
                s.frames,
                format!("{}/{}/{}", s.min(), s.median(), s.max()),
                s.speed_mean.map_or("-".into(), |v| format!("{v:.3}")),
                s.nearest_worst.map_or("-".into(), |v| format!("{v:.3e}")),
                s.worst_text()
            );
        }
        out.trim_end().to_string()
    }

    /// Each scene's front through `lf chart`'s drawing: a method's speed is its mean over
    /// seeds, its accuracy its worst seed's, and it counts as failed if any seed failed.
    fn front(&self, scene: &SceneRun, sums: &[Summary]) -> String {
        let rows: Vec<Row> = sums
            .iter()
            .filter(|s| s.scene == scene.name)
            .map(|s| Row {
                name: s.method.clone(),
                kind: match s.kind.as_str() {
                    "dfsph-cpu" => "dfsph-cpu",
                    "dfsph-gpu" => "dfsph-gpu",
                    _ => "model",
                },
                settings: Value::Null,
                seconds_per_sim_second: s.speed_mean.unwrap_or(f64::NAN),
                mean_nearest_m: s.nearest_worst,
                last_nearest_m: None,
                failed: s.worst.as_ref().map(|(k, fr, _)| ChartFailure {
                    frame: *fr,
                    why: format!("{k}, {}/{} seeds", s.failures, s.seeds),
                }),
            })
            .collect();
        let reference = self
            .references
            .iter()
            .find(|r| r["scene"] == json!(scene.name));
        let h = Header {
            scene: format!("{} (suite; worst seed of {})", scene.name, self.seeds),
            scene_file: scene.file.clone(),
            adapter: self.adapter.clone(),
            cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
            seconds: scene.frames as f64 / super::FPS,
            frames: scene.frames,
            fluid_particles: scene.fluid_particles,
            reference_seconds_per_sim_second: reference
                .and_then(|r| f(&r["seconds_per_sim_second"]))
                .unwrap_or(f64::NAN),
        };
        svg(&h, &rows)
    }

    pub fn write(&self, dir: &Path) -> CliResult {
        let sums = summaries(self.records);
        let json = serde_json::to_string_pretty(&self.json(&sums)).expect("plain JSON") + "\n";
        let mut files = vec![
            ("suite.json".to_string(), json.into_bytes()),
            ("suite.csv".to_string(), csv(self.records).into_bytes()),
            (
                "survival.svg".to_string(),
                survival_svg(self, &sums).into_bytes(),
            ),
            ("survival.png".to_string(), survival_png(self, &sums)?),
        ];
        for s in self.scenes.iter().filter(|s| s.skipped.is_none()) {
            files.push((
                format!("front_{}.svg", s.name),
                self.front(s, &sums).into_bytes(),
            ));
        }
        for (name, bytes) in &files {
            crate::atomic_write(&dir.join(name), bytes)?;
        }
        println!("{}", self.table(&sums));
        eprintln!(
            "wrote {} in {}",
            files
                .iter()
                .map(|f| f.0.as_str())
                .collect::<Vec<_>>()
                .join(", "),
            dir.display()
        );
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// The survival chart: a bar per method and scene, frames survived as a fraction of the
// scene's frames; the bar is the worst seed, the whisker reaches the best.

const BAR: f64 = 16.0;
const GAP: f64 = 6.0;
const LABEL: f64 = 300.0;
const PLOT: f64 = 520.0;
const TITLE: f64 = 74.0;
/// A bar where some seed failed (the kinds' colours are `lf chart`'s).
const FAILED: &str = "#ff7f0e";

/// The bars' rows: a scene's header row (None) then its methods.
fn layout<'a>(r: &'a Report, sums: &'a [Summary]) -> Vec<(&'a str, Option<&'a Summary>)> {
    let mut rows = Vec::new();
    for s in r.scenes {
        rows.push((s.name.as_str(), None));
        rows.extend(
            sums.iter()
                .filter(|m| m.scene == s.name)
                .map(|m| (s.name.as_str(), Some(m))),
        );
    }
    rows
}

fn survival_svg(r: &Report, sums: &[Summary]) -> String {
    let rows = layout(r, sums);
    let w = LABEL + PLOT + 40.0;
    let h = TITLE + rows.len() as f64 * (BAR + GAP) + 40.0;
    let mut out = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{:.1}\" y=\"22\" text-anchor=\"middle\" font-size=\"15\">Survival: frames survived per method and scene (suite v{})</text>\n\
         <text x=\"{:.1}\" y=\"42\" text-anchor=\"middle\" fill=\"#555\">bar: worst of {} seeds; whisker: best; orange: some seed failed (else blue CPU DFSPH, green GPU DFSPH, red networks)</text>\n\
         <text x=\"{:.1}\" y=\"58\" text-anchor=\"middle\" fill=\"#555\">adapter {}</text>\n",
        w / 2.0,
        r.manifest.version,
        w / 2.0,
        r.seeds,
        w / 2.0,
        escape(&r.adapter)
    );
    for (i, (scene, m)) in rows.iter().enumerate() {
        let y = TITLE + i as f64 * (BAR + GAP);
        match m {
            None => {
                let skipped = r
                    .scenes
                    .iter()
                    .find(|s| s.name == *scene)
                    .and_then(|s| s.skipped.as_deref());
                out += &format!(
                    "<text x=\"8\" y=\"{:.1}\" font-weight=\"bold\">{}{}</text>\n",
                    y + BAR - 3.0,
                    escape(scene),
                    skipped.map_or(String::new(), |s| format!(" — skipped: {}", escape(s)))
                );
            }
            Some(m) => {
                let frac = |n: usize| n as f64 / m.frames.max(1) as f64;
                let c = if m.failures > 0 {
                    FAILED
                } else {
                    colour(&m.kind)
                };
                out += &format!(
                    "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>\n\
                     <rect x=\"{LABEL}\" y=\"{y:.1}\" width=\"{PLOT}\" height=\"{BAR}\" fill=\"#f2f2f2\"/>\n\
                     <rect x=\"{LABEL}\" y=\"{y:.1}\" width=\"{:.1}\" height=\"{BAR}\" fill=\"{c}\"/>\n\
                     <line x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"#222\" stroke-width=\"2\"/>\n\
                     <text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\">{}/{}</text>\n",
                    LABEL - 8.0,
                    y + BAR - 3.0,
                    escape(&m.method),
                    PLOT * frac(m.min()),
                    LABEL + PLOT * frac(m.min()),
                    y + BAR / 2.0,
                    LABEL + PLOT * frac(m.max()),
                    y + BAR / 2.0,
                    LABEL + PLOT + 4.0,
                    y + BAR - 4.0,
                    m.min(),
                    m.frames
                );
            }
        }
    }
    out + "</svg>\n"
}

/// The survival chart's bars in plain pixels (no text: the SVG has the labels).
fn survival_png(r: &Report, sums: &[Summary]) -> CliResult<Vec<u8>> {
    let rows = layout(r, sums);
    let (width, height) = (
        PLOT as u32 + 20,
        (rows.len() as f64 * (BAR + GAP)) as u32 + 20,
    );
    let mut rgba = vec![255u8; (width * height * 4) as usize];
    let mut fill = |x0: u32, y0: u32, w: u32, h: u32, c: [u8; 3]| {
        for y in y0..(y0 + h).min(height) {
            for x in x0..(x0 + w).min(width) {
                let i = 4 * (y * width + x) as usize;
                rgba[i..i + 3].copy_from_slice(&c);
            }
        }
    };
    let hex = |s: &str| {
        let v = u32::from_str_radix(s.trim_start_matches('#'), 16).unwrap_or(0);
        [(v >> 16) as u8, (v >> 8) as u8, v as u8]
    };
    for (i, (_, m)) in rows.iter().enumerate() {
        let y = 10 + (i as f64 * (BAR + GAP)) as u32;
        match m {
            None => fill(10, y + BAR as u32 - 2, PLOT as u32, 2, [80, 80, 80]),
            Some(m) => {
                let px = |n: usize| (PLOT * n as f64 / m.frames.max(1) as f64) as u32;
                let c = if m.failures > 0 {
                    FAILED
                } else {
                    colour(&m.kind)
                };
                fill(10, y, PLOT as u32, BAR as u32, [242, 242, 242]);
                fill(10, y, px(m.min()), BAR as u32, hex(c));
                let (a, b) = (px(m.min()), px(m.max()));
                fill(
                    10 + a,
                    y + BAR as u32 / 2 - 1,
                    (b - a).max(1),
                    2,
                    [34, 34, 34],
                );
            }
        }
    }
    let image = lf_render::Image {
        width,
        height,
        rgba,
    };
    Ok(lf_render::encode_png(&image)?)
}
