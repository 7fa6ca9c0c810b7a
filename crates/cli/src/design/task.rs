//! The design file (`lf design TASK.json`): its JSON, read with every field checked, and
//! the feasible box of the parameters (docs/design.md, "Task files").

use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde_json::Value;

use super::cup::Cup;
use super::obstacle::Heightfield;
use crate::CliResult;

/// The container, the fluid block and the run's settings, shared by every task.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Common {
    /// Model file (safetensors), relative to the task file.
    pub model: PathBuf,
    /// Network steps of the rollout (1/50 s each).
    pub steps: usize,
    pub container: BoxSpec,
    pub fluid: FluidSpec,
    #[serde(default = "default_iterations")]
    pub iterations: usize,
    #[serde(default = "default_lr")]
    pub learning_rate: f64,
    /// CEM: the initial standard deviation of every parameter, the population and the
    /// elite count.
    #[serde(default = "default_sigma")]
    pub cem_sigma: f32,
    #[serde(default = "default_population")]
    pub cem_population: usize,
    #[serde(default = "default_elites")]
    pub cem_elites: usize,
    #[serde(default)]
    pub name: Option<String>,
    /// The gradient's damping per step back (0 < γ ≤ 1; 1, the default, is the exact
    /// gradient): `ḡ_k = seed_k + γ·J_kᵀ ḡ_{k+1}` (docs/design.md, "Optimisers").
    #[serde(default = "default_decay")]
    pub gradient_decay: f32,
}

fn default_decay() -> f32 {
    1.0
}

fn default_iterations() -> usize {
    20
}
fn default_lr() -> f64 {
    0.02
}
fn default_sigma() -> f32 {
    0.05
}
fn default_population() -> usize {
    8
}
fn default_elites() -> usize {
    2
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    pub min: [f32; 3],
    pub max: [f32; 3],
}

/// A block of `count` particles on a lattice of spacing 2r from `min`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidSpec {
    pub min: [f32; 3],
    pub count: [usize; 3],
    /// The initial velocity (the *direct* task; *identify* optimises its own).
    #[serde(default)]
    pub velocity: [f32; 3],
}

/// *identify*: the unknown initial velocity and offset of the block.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Identify {
    /// The initial guess.
    pub velocity: [f32; 3],
    pub offset: [f32; 3],
    /// The truth the observed state is simulated from.
    pub true_velocity: [f32; 3],
    pub true_offset: [f32; 3],
    /// Which simulator makes the observed state: `dfsph` (the task) or `learned` (a
    /// synthetic case whose optimum is exact).
    #[serde(default = "default_observed")]
    pub observed_by: String,
    /// The steps whose states are observed (default: the last). From one state, an
    /// offset and a velocity that move the block alike are indistinguishable in free
    /// flight; two observed times separate them.
    #[serde(default)]
    pub observed_steps: Vec<usize>,
}

fn default_observed() -> String {
    "dfsph".into()
}

/// *direct*: a heightfield obstacle and a target point on the floor (x, z).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Direct {
    pub obstacle: HeightfieldSpec,
    pub target: [f32; 2],
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeightfieldSpec {
    /// Centre of the square (x, z) and its side.
    pub center: [f32; 2],
    pub side: f32,
    /// `G × G` absolute node heights (rows along x, columns along z).
    pub heights: Vec<Vec<f32>>,
}

/// *contain*: a cup (a revolved profile) and the target volume the fluid should end in.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contain {
    pub cup: CupSpec,
    pub target: TargetSpec,
    /// The loss averages the last `loss_steps` states (default 1: the final state).
    #[serde(default = "default_loss_steps")]
    pub loss_steps: usize,
}

fn default_loss_steps() -> usize {
    1
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CupSpec {
    /// The axis (x, z).
    pub center: [f32; 2],
    /// The joints' heights above the container's floor, strictly increasing, the first 0
    /// (the cup stands on the floor, which is its bottom).
    pub heights: Vec<f32>,
    /// The joints' radii (the parameters' initial values).
    pub radii: Vec<f32>,
}

/// A vertical cylinder on the cup's axis, from the floor to `height` above it.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    pub radius: f32,
    pub height: f32,
}

#[derive(Clone, Debug)]
pub enum Kind {
    Identify(Identify),
    Direct { spec: Direct, field: Heightfield },
    Contain { spec: Contain, cup: Cup },
}

/// A checked design file.
#[derive(Clone, Debug)]
pub struct Task {
    pub file: PathBuf,
    pub common: Common,
    pub kind: Kind,
    /// The initial parameters and their feasible box.
    pub init: Vec<f32>,
    pub lo: Vec<f32>,
    pub hi: Vec<f32>,
    pub names: Vec<String>,
    /// The parameters' scales for the optimisers (*identify*: 1 m/s for the velocity,
    /// 0.1 m for the offset; *direct*: 1 m).
    pub scale: Vec<f32>,
    pub radius: f32,
}

/// The tasks this build implements, for the unknown-task error.
pub const TASKS: &str = "identify, direct, contain";

fn err(file: &Path, field: &str, msg: impl std::fmt::Display) -> crate::CliError {
    format!("{}: field `{field}`: {msg}", file.display()).into()
}

fn finite3(file: &Path, field: &str, v: &[f32]) -> CliResult {
    if v.iter().all(|c| c.is_finite()) {
        Ok(())
    } else {
        Err(err(file, field, format!("{v:?} is not finite")))
    }
}

impl Task {
    /// Reads and checks `file` for a network of particle radius `radius`.
    pub fn load(file: &Path) -> CliResult<Self> {
        let text = std::fs::read_to_string(file)
            .map_err(|e| format!("{}: cannot read the design file: {e}", file.display()))?;
        Self::parse(
            &text,
            file,
            lf_sim::NetworkConfig::default().particle_radius,
        )
    }

    pub fn parse(text: &str, file: &Path, radius: f32) -> CliResult<Self> {
        let mut v: Value = serde_json::from_str(text)
            .map_err(|e| format!("{}: not valid JSON: {e}", file.display()))?;
        let obj = v
            .as_object_mut()
            .ok_or_else(|| format!("{}: expected a JSON object", file.display()))?;
        let task = obj
            .remove("task")
            .ok_or_else(|| err(file, "task", format!("missing; expected one of {TASKS}")))?;
        let task = task
            .as_str()
            .ok_or_else(|| err(file, "task", format!("expected a string, one of {TASKS}")))?
            .to_string();
        let sub = |obj: &mut serde_json::Map<String, Value>, name: &str| -> CliResult<Value> {
            obj.remove(name)
                .ok_or_else(|| err(file, name, format!("missing: the `{name}` task's settings")))
        };
        let section = match task.as_str() {
            "identify" | "direct" | "contain" => sub(obj, &task)?,
            other => {
                return Err(err(
                    file,
                    "task",
                    format!("unknown task `{other}`; expected one of {TASKS}"),
                ));
            }
        };
        let common: Common =
            serde_json::from_value(v).map_err(|e| format!("{}: {e}", file.display()))?;
        let model = if common.model.is_relative() {
            file.parent().unwrap_or(Path::new(".")).join(&common.model)
        } else {
            common.model.clone()
        };
        let common = Common { model, ..common };
        check_common(file, &common, radius)?;
        let r = radius;
        let c = &common.container;
        let f = &common.fluid;
        let fmax = fluid_max(f, r);
        let (kind, init, lo, hi, names) = match task.as_str() {
            "identify" => {
                let t: Identify = serde_json::from_value(section)
                    .map_err(|e| format!("{}: field `identify`: {e}", file.display()))?;
                for (name, v) in [
                    ("identify.velocity", t.velocity),
                    ("identify.offset", t.offset),
                    ("identify.true_velocity", t.true_velocity),
                    ("identify.true_offset", t.true_offset),
                ] {
                    finite3(file, name, &v)?;
                }
                if !["dfsph", "learned"].contains(&t.observed_by.as_str()) {
                    return Err(err(
                        file,
                        "identify.observed_by",
                        format!("`{}`; expected dfsph or learned", t.observed_by),
                    ));
                }
                if t.observed_steps.iter().any(|&k| k == 0 || k > common.steps) {
                    return Err(err(
                        file,
                        "identify.observed_steps",
                        format!(
                            "{:?}: each step must lie in 1..={}",
                            t.observed_steps, common.steps
                        ),
                    ));
                }
                // The offset keeps the block a particle radius inside the walls.
                let olo: Vec<f32> = (0..3).map(|a| c.min[a] + 2.0 * r - f.min[a]).collect();
                let ohi: Vec<f32> = (0..3).map(|a| c.max[a] - 2.0 * r - fmax[a]).collect();
                for (name, o) in [
                    ("identify.offset", t.offset),
                    ("identify.true_offset", t.true_offset),
                ] {
                    for a in 0..3 {
                        if o[a] < olo[a] || o[a] > ohi[a] {
                            return Err(err(
                                file,
                                name,
                                format!(
                                    "{o:?} puts the fluid through the container (component {a} must lie in [{}, {}])",
                                    olo[a], ohi[a]
                                ),
                            ));
                        }
                    }
                }
                let vmax = 10.0;
                for (name, v) in [
                    ("identify.velocity", t.velocity),
                    ("identify.true_velocity", t.true_velocity),
                ] {
                    if v.iter().any(|c| c.abs() > vmax) {
                        return Err(err(
                            file,
                            name,
                            format!("{v:?}: each component must lie in [−{vmax}, {vmax}] m/s"),
                        ));
                    }
                }
                let init = [t.velocity, t.offset].concat();
                let lo = [vec![-vmax; 3], olo].concat();
                let hi = [vec![vmax; 3], ohi].concat();
                let names = ["vx", "vy", "vz", "ox", "oy", "oz"]
                    .map(String::from)
                    .to_vec();
                (Kind::Identify(t), init, lo, hi, names)
            }
            "contain" => contain(file, &common, section, r)?,
            _ => {
                let t: Direct = serde_json::from_value(section)
                    .map_err(|e| format!("{}: field `direct`: {e}", file.display()))?;
                let o = &t.obstacle;
                let g = o.heights.len();
                if !(2..=9).contains(&g) {
                    return Err(err(
                        file,
                        "direct.obstacle.heights",
                        format!("{g} rows; expected G rows of G heights, 2 ≤ G ≤ 9"),
                    ));
                }
                for (i, row) in o.heights.iter().enumerate() {
                    if row.len() != g {
                        return Err(err(
                            file,
                            &format!("direct.obstacle.heights[{i}]"),
                            format!("{} heights; expected {g} (a square grid)", row.len()),
                        ));
                    }
                }
                finite3(file, "direct.obstacle.center", &o.center)?;
                finite3(file, "direct.target", &t.target)?;
                if !(o.side.is_finite() && o.side > 0.0) {
                    return Err(err(
                        file,
                        "direct.obstacle.side",
                        format!("{}; expected a positive length", o.side),
                    ));
                }
                let half = o.side / 2.0;
                for a in [0usize, 1] {
                    let ax = [0, 2][a];
                    if o.center[a] - half < c.min[ax] || o.center[a] + half > c.max[ax] {
                        return Err(err(
                            file,
                            "direct.obstacle",
                            format!(
                                "the square (centre {:?}, side {}) goes through the container's walls",
                                o.center, o.side
                            ),
                        ));
                    }
                }
                for a in [0usize, 1] {
                    let ax = [0, 2][a];
                    if t.target[a] < c.min[ax] || t.target[a] > c.max[ax] {
                        return Err(err(
                            file,
                            "direct.target",
                            format!("{:?} lies outside the container's floor", t.target),
                        ));
                    }
                }
                let field = Heightfield {
                    center: o.center,
                    side: o.side,
                    g,
                };
                // Every height stays above the floor and below the container's top; a
                // node under the fluid block stays below it.
                let floor = c.min[1] + 2.0 * r;
                let top = c.max[1] - 2.0 * r;
                let under_fluid = fluid_bottom_clearance(&field, f, r);
                let lo = vec![floor; g * g];
                let mut hi = vec![top; g * g];
                for (k, limit) in under_fluid.iter().enumerate() {
                    if let Some(l) = limit {
                        hi[k] = hi[k].min(*l);
                    }
                }
                let init: Vec<f32> = o.heights.iter().flatten().copied().collect();
                for (k, h) in init.iter().enumerate() {
                    let field_name = format!("direct.obstacle.heights[{}][{}]", k / g, k % g);
                    if !h.is_finite() {
                        return Err(err(file, &field_name, format!("{h} is not finite")));
                    }
                    if *h < lo[k] || *h > hi[k] {
                        let why = if *h < lo[k] {
                            "puts the obstacle through the container's floor"
                        } else if under_fluid[k].is_some_and(|l| *h > l) {
                            "puts the obstacle through the fluid block"
                        } else {
                            "puts the obstacle above the container's top"
                        };
                        return Err(err(
                            file,
                            &field_name,
                            format!("{h} m {why} (allowed [{}, {}])", lo[k], hi[k]),
                        ));
                    }
                }
                let names = (0..g * g).map(|k| format!("h{}{}", k / g, k % g)).collect();
                (Kind::Direct { spec: t, field }, init, lo, hi, names)
            }
        };
        Ok(Task {
            file: file.to_path_buf(),
            common,
            kind,
            init,
            lo,
            hi,
            scale: match task.as_str() {
                "identify" => vec![1.0, 1.0, 1.0, 0.1, 0.1, 0.1],
                _ => vec![1.0; names.len()],
            },
            names,
            radius: r,
        })
    }

    pub fn task_name(&self) -> &'static str {
        match self.kind {
            Kind::Identify(_) => "identify",
            Kind::Direct { .. } => "direct",
            Kind::Contain { .. } => "contain",
        }
    }

    /// Projects parameters onto the feasible box.
    pub fn project(&self, p: &mut [f32]) {
        for (k, v) in p.iter_mut().enumerate() {
            *v = v.clamp(self.lo[k], self.hi[k]);
        }
    }
}

type Parsed = (Kind, Vec<f32>, Vec<f32>, Vec<f32>, Vec<String>);

/// The *contain* section: the cup's profile and its feasible radii, and the target.
fn contain(file: &Path, common: &Common, section: Value, r: f32) -> CliResult<Parsed> {
    let t: Contain = serde_json::from_value(section)
        .map_err(|e| format!("{}: field `contain`: {e}", file.display()))?;
    let c = &common.container;
    let cs = &t.cup;
    let j = cs.heights.len();
    if !(2..=9).contains(&j) {
        return Err(err(
            file,
            "contain.cup.heights",
            format!("{j} joints; expected 2 to 9"),
        ));
    }
    if cs.radii.len() != j {
        return Err(err(
            file,
            "contain.cup.radii",
            format!(
                "{} radii for {j} heights; expected one per joint",
                cs.radii.len()
            ),
        ));
    }
    finite3(file, "contain.cup.center", &cs.center)?;
    for (k, h) in cs.heights.iter().enumerate() {
        let name = format!("contain.cup.heights[{k}]");
        if !h.is_finite() {
            return Err(err(file, &name, format!("{h} is not finite")));
        }
        if k == 0 && *h != 0.0 {
            return Err(err(
                file,
                &name,
                format!("{h}; expected 0 (the cup stands on the floor, which is its bottom)"),
            ));
        }
        if k > 0 && *h <= cs.heights[k - 1] {
            return Err(err(
                file,
                &name,
                format!(
                    "{h} m is not above heights[{}] ({} m): the profile would fold back and intersect itself (expected strictly increasing heights)",
                    k - 1,
                    cs.heights[k - 1]
                ),
            ));
        }
    }
    let floor = c.min[1];
    let rim = floor + cs.heights[j - 1];
    if rim > c.max[1] - 2.0 * r {
        return Err(err(
            file,
            &format!("contain.cup.heights[{}]", j - 1),
            format!(
                "{} m puts the cup through the container's top (at most {:.4} m above the floor)",
                cs.heights[j - 1],
                c.max[1] - 2.0 * r - floor
            ),
        ));
    }
    // The block is poured into the cup from above: the rim stays two radii below it.
    if rim > common.fluid.min[1] - 2.0 * r {
        return Err(err(
            file,
            &format!("contain.cup.heights[{}]", j - 1),
            format!(
                "{} m puts the cup's rim through the fluid block (the block is poured from above: at most {:.4} m above the floor)",
                cs.heights[j - 1],
                common.fluid.min[1] - 2.0 * r - floor
            ),
        ));
    }
    // Radii: at least two particle radii; the widest ring two radii inside the walls.
    let lo = 2.0 * r;
    let hi = [
        cs.center[0] - c.min[0],
        c.max[0] - cs.center[0],
        cs.center[1] - c.min[2],
        c.max[2] - cs.center[1],
    ]
    .into_iter()
    .fold(f32::INFINITY, f32::min)
        - 2.0 * r;
    if hi < lo {
        return Err(err(
            file,
            "contain.cup.center",
            format!(
                "{:?} leaves no room for a cup of radius {lo} m inside the container's walls",
                cs.center
            ),
        ));
    }
    for (k, v) in cs.radii.iter().enumerate() {
        let name = format!("contain.cup.radii[{k}]");
        if !v.is_finite() {
            return Err(err(file, &name, format!("{v} is not finite")));
        }
        if *v < lo {
            let why = if *v <= 0.0 {
                "a joint's radius must be positive (a negative one puts the profile through the axis)"
            } else {
                "narrower than a particle diameter"
            };
            return Err(err(
                file,
                &name,
                format!("{v} m: {why} (allowed [{lo:.4}, {hi:.4}])"),
            ));
        }
        if *v > hi {
            return Err(err(
                file,
                &name,
                format!(
                    "{v} m puts the cup through the container's walls (allowed [{lo:.4}, {hi:.4}])"
                ),
            ));
        }
    }
    if t.loss_steps == 0 || t.loss_steps > common.steps {
        return Err(err(
            file,
            "contain.loss_steps",
            format!("{}; expected 1 to `steps` ({})", t.loss_steps, common.steps),
        ));
    }
    let tg = &t.target;
    for (name, v) in [
        ("contain.target.radius", tg.radius),
        ("contain.target.height", tg.height),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(err(file, name, format!("{v}; expected a positive length")));
        }
    }
    let cup = Cup {
        center: cs.center,
        heights: cs.heights.iter().map(|h| floor + h).collect(),
    };
    let init = cs.radii.clone();
    let names = (0..j).map(|k| format!("r{k}")).collect();
    Ok((
        Kind::Contain { spec: t, cup },
        init,
        vec![lo; j],
        vec![hi; j],
        names,
    ))
}

/// The block's last lattice point per axis.
pub fn fluid_max(f: &FluidSpec, r: f32) -> [f32; 3] {
    [0, 1, 2].map(|a| f.min[a] + 2.0 * r * (f.count[a].saturating_sub(1)) as f32)
}

/// For each node of the heightfield, the highest it may be so that the surface stays two
/// radii below the fluid block's bottom where the block is above the node's cells
/// (`None` for a node whose cells the block does not cover).
fn fluid_bottom_clearance(hf: &Heightfield, f: &FluidSpec, r: f32) -> Vec<Option<f32>> {
    let g = hf.g;
    let fmax = fluid_max(f, r);
    let (bx0, bx1) = (f.min[0] - r, fmax[0] + r);
    let (bz0, bz1) = (f.min[2] - r, fmax[2] + r);
    let limit = f.min[1] - 2.0 * r;
    let cell = hf.side / (g - 1) as f32;
    let x0 = hf.center[0] - hf.side / 2.0;
    let z0 = hf.center[1] - hf.side / 2.0;
    (0..g * g)
        .map(|k| {
            let (i, j) = (k / g, k % g);
            // The node's support: the cells around it.
            let (nx0, nx1) = (x0 + (i as f32 - 1.0) * cell, x0 + (i as f32 + 1.0) * cell);
            let (nz0, nz1) = (z0 + (j as f32 - 1.0) * cell, z0 + (j as f32 + 1.0) * cell);
            let overlap = nx0 < bx1 && nx1 > bx0 && nz0 < bz1 && nz1 > bz0;
            overlap.then_some(limit)
        })
        .collect()
}

fn check_common(file: &Path, c: &Common, r: f32) -> CliResult {
    finite3(file, "container.min", &c.container.min)?;
    finite3(file, "container.max", &c.container.max)?;
    finite3(file, "fluid.min", &c.fluid.min)?;
    finite3(file, "fluid.velocity", &c.fluid.velocity)?;
    if (0..3).any(|a| c.container.max[a] - c.container.min[a] < 8.0 * r) {
        return Err(err(
            file,
            "container",
            "expected max − min of at least 4 particle diameters on every axis",
        ));
    }
    let n: usize = c.fluid.count.iter().product();
    if n == 0 || n > 20_000 {
        return Err(err(
            file,
            "fluid.count",
            format!("{:?}: expected 1 to 20,000 particles", c.fluid.count),
        ));
    }
    let fmax = fluid_max(&c.fluid, r);
    for (a, top) in fmax.iter().enumerate() {
        if c.fluid.min[a] < c.container.min[a] + 2.0 * r || *top > c.container.max[a] - 2.0 * r {
            return Err(err(
                file,
                "fluid",
                "the block goes through the container (keep 2 radii inside its walls)",
            ));
        }
    }
    if c.steps == 0 || c.steps > 500 {
        return Err(err(
            file,
            "steps",
            format!("{}; expected 1 to 500", c.steps),
        ));
    }
    if c.iterations == 0 {
        return Err(err(file, "iterations", "expected at least 1"));
    }
    if !(c.learning_rate.is_finite() && c.learning_rate > 0.0) {
        return Err(err(file, "learning_rate", "expected a positive number"));
    }
    if !(c.gradient_decay > 0.0 && c.gradient_decay <= 1.0) {
        return Err(err(
            file,
            "gradient_decay",
            format!("{}; expected 0 < γ ≤ 1", c.gradient_decay),
        ));
    }
    if !(c.cem_sigma.is_finite() && c.cem_sigma > 0.0) {
        return Err(err(file, "cem_sigma", "expected a positive number"));
    }
    if c.cem_elites == 0 || c.cem_elites > c.cem_population {
        return Err(err(
            file,
            "cem_elites",
            "expected 1 ≤ cem_elites ≤ cem_population",
        ));
    }
    Ok(())
}
