//! A design task as a function of its parameters: the scene they make, the learned
//! simulator's rollout and loss with its gradient (through `lf_train::diff`), and the
//! same loss under DFSPH (`lf_sph`) for the check in the true simulator.

use glam::Vec3;
use lf_gpu::Gpu;
use lf_sim::Weights;
use lf_sim::dmcf::Dmcf;
use lf_sph::{DfsphConfig, Solver};
use lf_train::diff::{
    Boundary, CConvStepCpu, CConvStepGpu, DiffError, DifferentiableStep, DmcfStepCpu, DmcfStepGpu,
    RolloutGrads, State, StepGrads, rollout_forward, rollout_gradient,
};

use super::cup::{CupSamples, cylinder_sdf, softplus};
use super::obstacle::{HeightSamples, boundary_spacing, container_points};
use super::task::{Kind, Task};
use crate::CliResult;

pub struct Problem {
    pub task: Task,
    /// The simulator (`None` only while `loss_and_grad` holds it).
    step: Option<Step>,
    container: (Vec<[f32; 3]>, Vec<[f32; 3]>),
    /// The block's lattice before any offset.
    pub fluid: Vec<[f32; 3]>,
    /// *identify*: the observed positions at the observed steps.
    pub observed: Vec<(usize, Vec<[f32; 3]>)>,
    pub spacing: f32,
    /// The network's time step (s).
    pub dt: f32,
}

/// One evaluation's scene.
pub struct Scene {
    pub init: State<f32>,
    pub boundary: Boundary<f32>,
    pub obstacle: Option<Obstacle>,
}

/// A parametrised obstacle's sampled boundary: *direct*'s heightfield, *contain*'s cup.
pub enum Obstacle {
    Heightfield(HeightSamples),
    Cup(CupSamples),
}

impl Obstacle {
    pub fn points(&self) -> &[[f32; 3]] {
        match self {
            Obstacle::Heightfield(s) => &s.points,
            Obstacle::Cup(s) => &s.points,
        }
    }
    pub fn normals(&self) -> &[[f32; 3]] {
        match self {
            Obstacle::Heightfield(s) => &s.normals,
            Obstacle::Cup(s) => &s.normals,
        }
    }
}

/// *contain*'s loss softness: the smooth `max(d, 0)` of a particle's signed distance to
/// the target is `τ ln(1 + e^{d/τ})` with τ = this × the particle radius.
pub const CONTAIN_SOFTNESS: f64 = 0.5;

/// The learned simulator's step: the model file's network (the CConv paper's or DMCF's)
/// as its CPU twin (f32) or its GPU step (`lf design --gpu`), behind one trait.
pub enum Step {
    Cpu(CConvStepCpu<f32>),
    Gpu(Box<CConvStepGpu<'static>>),
    DmcfCpu(Box<DmcfStepCpu<f32>>),
    DmcfGpu(Box<DmcfStepGpu<'static>>),
}

/// `$body` with `$s` bound to the step inside whichever variant `$step` is.
macro_rules! each_step {
    ($step:expr, $s:ident => $body:expr) => {
        match $step {
            Step::Cpu($s) => $body,
            Step::Gpu($s) => $body,
            Step::DmcfCpu($s) => $body,
            Step::DmcfGpu($s) => $body,
        }
    };
}

impl Step {
    /// What the run's first line calls it.
    pub fn describe(&self) -> &'static str {
        match self {
            Step::Cpu(_) => "the CPU twin of the differentiable CConv step (f32)",
            Step::Gpu(_) => "the GPU differentiable CConv step (f32, on the adapter above)",
            Step::DmcfCpu(_) => "the CPU twin of DMCF's differentiable step (f32)",
            Step::DmcfGpu(_) => "DMCF's GPU differentiable step (f32, on the adapter above)",
        }
    }
}

impl DifferentiableStep for Step {
    type T = f32;
    type State = State<f32>;
    fn parameters(&self) -> Vec<(String, usize)> {
        each_step!(self, s => s.parameters())
    }
    fn forward(
        &mut self,
        boundary: &Boundary<f32>,
        state: &State<f32>,
    ) -> Result<State<f32>, DiffError> {
        each_step!(self, s => s.forward(boundary, state))
    }
    fn backward(
        &mut self,
        boundary: &Boundary<f32>,
        state: &State<f32>,
        grad_out: &State<f32>,
    ) -> Result<StepGrads<f32, State<f32>>, DiffError> {
        each_step!(self, s => s.backward(boundary, state, grad_out))
    }
}

/// The task's model as a step on `gpu` (or the CPU), with its time step and particle
/// radius: DMCF's published network or the CConv paper's, by the file's architecture.
fn load_step(task: &Task, gpu: Option<&'static Gpu>) -> CliResult<(Step, f32, f32)> {
    let path = &task.common.model;
    let field = |e: &dyn std::fmt::Display| format!("{}: field `model`: {e}", task.file.display());
    let bytes = std::fs::read(path).map_err(|e| field(&format!("{}: {e}", path.display())))?;
    let arch = lf_sim::learned::architecture_of(&bytes, path).map_err(|e| field(&e))?;
    if arch == lf_sim::dmcf::DMCF {
        let w = Dmcf::from_bytes(&bytes, path).map_err(|e| field(&e))?;
        let step = match gpu {
            None => Step::DmcfCpu(Box::new(DmcfStepCpu::new(&w))),
            Some(g) => Step::DmcfGpu(Box::new(DmcfStepGpu::new(g, &w).map_err(|e| field(&e))?)),
        };
        return Ok((step, lf_sim::dmcf::DT, lf_sim::dmcf::PARTICLE_RADIUS));
    }
    if arch != lf_sim::learned::CCONV {
        return Err(field(&format!(
            "{}: a `{arch}` network; `lf design` steps the CConv paper's architecture or \
             DMCF's (a state of positions and velocities)",
            path.display()
        ))
        .into());
    }
    let w = Weights::load_described(path).map_err(|e| field(&e))?;
    let step = match gpu {
        None => Step::Cpu(CConvStepCpu::<f32>::new(&w).map_err(|e| field(&e))?),
        Some(g) => Step::Gpu(Box::new(CConvStepGpu::new(g, &w).map_err(|e| field(&e))?)),
    };
    Ok((step, w.config.dt, w.config.particle_radius))
}

impl Problem {
    /// Loads the model and makes the observed state (*identify*); the CPU twin steps.
    #[cfg(test)]
    pub fn new(task: Task) -> CliResult<Self> {
        Self::with_gpu(task, None)
    }

    /// [`Self::new`] with the GPU step on `gpu` when given.
    pub fn with_gpu(task: Task, gpu: Option<&'static Gpu>) -> CliResult<Self> {
        let (step, dt, radius) = load_step(&task, gpu)?;
        if (radius - task.radius).abs() > 1e-6 {
            return Err(format!(
                "{}: field `model`: particle radius {radius} (this build's tasks are laid out for {})",
                task.file.display(),
                task.radius
            )
            .into());
        }
        let r = task.radius;
        let spacing = boundary_spacing(r);
        let c = &task.common.container;
        let container = container_points(c.min, c.max, spacing);
        let f = &task.common.fluid;
        let mut fluid = vec![];
        for i in 0..f.count[0] {
            for j in 0..f.count[1] {
                for k in 0..f.count[2] {
                    let d = 2.0 * r;
                    fluid.push([
                        f.min[0] + d * i as f32,
                        f.min[1] + d * j as f32,
                        f.min[2] + d * k as f32,
                    ]);
                }
            }
        }
        let mut p = Problem {
            task,
            step: Some(step),
            container,
            fluid,
            observed: vec![],
            spacing,
            dt,
        };
        if let Kind::Identify(t) = &p.task.kind {
            let truth = [t.true_velocity, t.true_offset].concat();
            let mut steps = t.observed_steps.clone();
            if steps.is_empty() {
                steps.push(p.task.common.steps);
            }
            let states = if t.observed_by == "dfsph" {
                p.dfsph_states(&truth)
            } else {
                p.rollout(&truth)?.into_iter().map(|s| s.x).collect()
            };
            p.observed = steps.iter().map(|&k| (k, states[k].clone())).collect();
        }
        Ok(p)
    }

    /// The learned simulator, in words.
    pub fn simulator(&self) -> &'static str {
        self.step.as_ref().expect("the step").describe()
    }

    /// The initial state and boundary for parameters `p`.
    pub fn scene(&self, p: &[f32]) -> Scene {
        let f = &self.task.common.fluid;
        let (x, v, obstacle) = match &self.task.kind {
            Kind::Identify(_) => {
                let x = self
                    .fluid
                    .iter()
                    .map(|q| [q[0] + p[3], q[1] + p[4], q[2] + p[5]])
                    .collect::<Vec<_>>();
                let v = vec![[p[0], p[1], p[2]]; x.len()];
                (x, v, None)
            }
            Kind::Direct { field, .. } => {
                let s = field.sample(p, self.spacing);
                (
                    self.fluid.clone(),
                    vec![f.velocity; self.fluid.len()],
                    Some(Obstacle::Heightfield(s)),
                )
            }
            Kind::Contain { cup, .. } => {
                let s = cup.sample(p, self.spacing);
                (
                    self.fluid.clone(),
                    vec![f.velocity; self.fluid.len()],
                    Some(Obstacle::Cup(s)),
                )
            }
        };
        let (mut bp, mut bn) = self.container.clone();
        if let Some(s) = &obstacle {
            bp.extend_from_slice(s.points());
            bn.extend_from_slice(s.normals());
        }
        Scene {
            init: State { x, v },
            boundary: Boundary {
                points: bp,
                normals: bn,
            },
            obstacle,
        }
    }

    /// The task's loss term of state `k`'s positions and its gradient `∂L/∂x` (`None`
    /// for a state the loss does not read).
    pub fn loss_term(&self, k: usize, x: &[[f32; 3]]) -> Option<(f32, Vec<[f32; 3]>)> {
        let n = x.len() as f64;
        match &self.task.kind {
            Kind::Identify(_) => {
                // Mean matched-particle distance to the observed state, averaged over the
                // observed states.
                let (_, obs) = self.observed.iter().find(|o| o.0 == k)?;
                let w = 1.0 / self.observed.len() as f64;
                let n = n / w;
                let mut l = 0.0f64;
                let g = x
                    .iter()
                    .zip(obs)
                    .map(|(a, b)| {
                        let d = [0, 1, 2].map(|c| (a[c] - b[c]) as f64);
                        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + 1e-12).sqrt();
                        l += len / n;
                        d.map(|c| (c / len / n) as f32)
                    })
                    .collect();
                Some((l as f32, g))
            }
            Kind::Direct { spec, .. } => {
                if k != self.task.common.steps {
                    return None;
                }
                // Horizontal distance of the centre of mass to the target.
                let (mut cx, mut cz) = (0.0f64, 0.0f64);
                for p in x {
                    cx += p[0] as f64 / n;
                    cz += p[2] as f64 / n;
                }
                let (dx, dz) = (cx - spec.target[0] as f64, cz - spec.target[1] as f64);
                let len = (dx * dx + dz * dz + 1e-12).sqrt();
                let g = [(dx / len / n) as f32, 0.0, (dz / len / n) as f32];
                Some((len as f32, vec![g; x.len()]))
            }
            Kind::Contain { spec, cup } => {
                // The last `loss_steps` states (default: the final one).
                let window = spec.loss_steps;
                if k + window <= self.task.common.steps {
                    return None;
                }
                let n = n * window as f64;
                // The mean smooth distance (m) outside the target cylinder.
                let tau = CONTAIN_SOFTNESS * self.task.radius as f64;
                let (c, y0) = (cup.center.map(|v| v as f64), cup.heights[0] as f64);
                let (rad, y1) = (spec.target.radius as f64, y0 + spec.target.height as f64);
                let mut l = 0.0f64;
                let g = x
                    .iter()
                    .map(|q| {
                        let (d, dd) = cylinder_sdf(q.map(|v| v as f64), c, rad, y0, y1);
                        let (s, ds) = softplus(d, tau);
                        l += s / n;
                        dd.map(|v| (v * ds / n) as f32)
                    })
                    .collect();
                Some((l as f32, g))
            }
        }
    }

    /// *contain*: the fraction of the particles of `x` outside the target volume.
    pub fn fraction_outside(&self, x: &[[f32; 3]]) -> Option<f32> {
        let Kind::Contain { spec, cup } = &self.task.kind else {
            return None;
        };
        let (c, y0) = (cup.center.map(|v| v as f64), cup.heights[0] as f64);
        let (rad, y1) = (spec.target.radius as f64, y0 + spec.target.height as f64);
        let out = x
            .iter()
            .filter(|q| cylinder_sdf(q.map(|v| v as f64), c, rad, y0, y1).0 > 0.0)
            .count();
        Some(out as f32 / x.len().max(1) as f32)
    }

    /// The task's loss of a rollout's positions (`xs[k]` = state k's).
    pub fn loss_of(&self, xs: &[Vec<[f32; 3]>]) -> f32 {
        xs.iter()
            .enumerate()
            .filter_map(|(k, x)| self.loss_term(k, x).map(|t| t.0))
            .sum()
    }

    /// The learned rollout's states from parameters `p` (K + 1 states).
    pub fn rollout(&mut self, p: &[f32]) -> CliResult<Vec<State<f32>>> {
        let s = self.scene(p);
        Ok(rollout_forward(
            self.step.as_mut().expect("the step"),
            &s.boundary,
            &s.init,
            self.task.common.steps,
        )?)
    }

    /// The learned simulator's loss at `p`.
    pub fn loss_at(&mut self, p: &[f32]) -> CliResult<f32> {
        let states = self.rollout(p)?;
        let xs: Vec<_> = states.into_iter().map(|s| s.x).collect();
        Ok(self.loss_of(&xs))
    }

    /// The learned loss and `∂L/∂p`: the rollout's gradient w.r.t. the initial state
    /// and the boundary, pulled back to the parameters (*identify*: `∂L/∂v0 = Σ_i ∂L/∂v_i`,
    /// `∂L/∂offset = Σ_i ∂L/∂x_i`; *direct*: the heightfield's pullback of the obstacle
    /// points' and normals' gradients).
    pub fn loss_and_grad(&mut self, p: &[f32]) -> CliResult<(f32, Vec<f32>)> {
        let s = self.scene(p);
        let k_last = self.task.common.steps;
        // The step is taken out for the call (the loss's closure borrows `self`).
        let mut step = self.step.take().expect("the step");
        let r = {
            let this = &*self;
            let mut seed = |k: usize, st: &State<f32>| {
                this.loss_term(k, &st.x).map(|(l, g)| {
                    (
                        l,
                        State {
                            x: g,
                            v: vec![[0.0; 3]; st.n()],
                        },
                    )
                })
            };
            let decay = this.task.common.gradient_decay;
            if decay == 1.0 {
                rollout_gradient(&mut step, &s.boundary, &s.init, k_last, &mut seed)
                    .map_err(crate::CliError::from)
            } else {
                decayed_gradient(&mut step, &s.boundary, &s.init, k_last, decay, &mut seed)
            }
        };
        self.step = Some(step);
        let (l, g) = r?;
        let grad = match &self.task.kind {
            Kind::Identify(_) => {
                let mut gp = vec![0f32; 6];
                for i in 0..g.initial.n() {
                    for c in 0..3 {
                        gp[c] += g.initial.v[i][c];
                        gp[3 + c] += g.initial.x[i][c];
                    }
                }
                gp
            }
            Kind::Direct { field, .. } => {
                let nc = self.container.0.len();
                let Some(Obstacle::Heightfield(o)) = s.obstacle.as_ref() else {
                    unreachable!("direct samples a heightfield")
                };
                o.pullback(field.g, &g.boundary_points[nc..], &g.boundary_normals[nc..])
            }
            Kind::Contain { cup, .. } => {
                let nc = self.container.0.len();
                let Some(Obstacle::Cup(o)) = s.obstacle.as_ref() else {
                    unreachable!("contain samples a cup")
                };
                o.pullback(
                    cup.joints(),
                    &g.boundary_points[nc..],
                    &g.boundary_normals[nc..],
                )
            }
        };
        Ok((l, grad))
    }

    /// DFSPH (`lf_sph::Solver`, the paper's settings: `DfsphConfig::default()`) from the
    /// scene of `p` for the rollout's duration; the final positions. The boundary is the
    /// same points the network sees (the container's and the obstacle's). The positions
    /// at every network step (K + 1).
    pub fn dfsph_states(&self, p: &[f32]) -> Vec<Vec<[f32; 3]>> {
        let s = self.scene(p);
        let cfg = DfsphConfig::default();
        let n_steps = (self.task.common.steps as f64 * self.dt as f64 / cfg.time_step as f64)
            .round() as usize;
        let v3 = |q: &[[f32; 3]]| q.iter().map(|&a| Vec3::from_array(a)).collect::<Vec<_>>();
        let per = (n_steps / self.task.common.steps).max(1);
        let mut solver = Solver::new(cfg, v3(&s.boundary.points), v3(&s.init.x), v3(&s.init.v));
        let read = |s: &Solver| {
            s.positions()
                .iter()
                .map(|p| p.to_array())
                .collect::<Vec<_>>()
        };
        let mut out = vec![read(&solver)];
        for _ in 0..self.task.common.steps {
            for _ in 0..per {
                solver.step();
            }
            out.push(read(&solver));
        }
        out
    }

    /// The task's loss under DFSPH at `p`, and (*contain*) the fraction of the fluid
    /// outside the target at the end.
    pub fn dfsph_eval(&self, p: &[f32]) -> (f32, Option<f32>) {
        let xs = self.dfsph_states(p);
        let last = xs.last().expect("K + 1 states");
        (self.loss_of(&xs), self.fraction_outside(last))
    }

    /// The learned simulator's loss at `p`, and (*contain*) the fraction outside.
    pub fn learned_eval(&mut self, p: &[f32]) -> CliResult<(f32, Option<f32>)> {
        let xs: Vec<_> = self.rollout(p)?.into_iter().map(|s| s.x).collect();
        let last = xs.last().expect("K + 1 states");
        Ok((self.loss_of(&xs), self.fraction_outside(last)))
    }
}

/// [`rollout_gradient`] with the adjoint damped by `decay` (0 < γ < 1) at every step
/// back: `ḡ_k = seed_k + γ·J_kᵀ ḡ_{k+1}`, so a loss term at step j reaches the boundary
/// of step k < j with weight `γ^{j−k−1}` (an exponentially truncated backpropagation
/// through time; γ = 1 is the exact gradient). The steps' backward as in
/// `lf_train::diff::rollout_backward` (each recomputes its forward from its checkpoint).
pub(super) fn decayed_gradient<S, F>(
    step: &mut S,
    boundary: &Boundary<f32>,
    init: &State<f32>,
    steps: usize,
    decay: f32,
    mut objective: F,
) -> CliResult<(f32, RolloutGrads<f32>)>
where
    S: DifferentiableStep<T = f32, State = State<f32>>,
    F: FnMut(usize, &State<f32>) -> Option<(f32, State<f32>)>,
{
    let states = rollout_forward(step, boundary, init, steps)?;
    let mut loss = 0f32;
    let seeds: Vec<Option<State<f32>>> = states
        .iter()
        .enumerate()
        .map(|(k, st)| {
            objective(k, st).map(|(l, g)| {
                loss += l;
                g
            })
        })
        .collect();
    let n = init.n();
    let m = boundary.points.len();
    let mut g = seeds[steps].clone().unwrap_or_else(|| State::zeros(n));
    let (mut bp, mut bn) = (vec![[0f32; 3]; m], vec![[0f32; 3]; m]);
    for k in (0..steps).rev() {
        let sg = step.backward(boundary, &states[k], &g)?;
        for (a, b) in bp.iter_mut().zip(&sg.boundary_points) {
            (0..3).for_each(|c| a[c] += b[c]);
        }
        for (a, b) in bn.iter_mut().zip(&sg.boundary_normals) {
            (0..3).for_each(|c| a[c] += b[c]);
        }
        g = sg.state;
        for q in g.x.iter_mut().chain(g.v.iter_mut()) {
            q.iter_mut().for_each(|c| *c *= decay);
        }
        if let Some(sd) = &seeds[k] {
            for (a, b) in g.x.iter_mut().zip(&sd.x) {
                (0..3).for_each(|c| a[c] += b[c]);
            }
            for (a, b) in g.v.iter_mut().zip(&sd.v) {
                (0..3).for_each(|c| a[c] += b[c]);
            }
        }
    }
    Ok((
        loss,
        RolloutGrads {
            initial: g,
            boundary_points: bp,
            boundary_normals: bn,
            weights: vec![],
        },
    ))
}
