//! The backward of a whole rollout through K steps of any [`DifferentiableStep`], with
//! memory O(K) states: the forward keeps each step's input state (the checkpoints), the
//! backward walks the steps last to first and has each step recompute its own forward
//! from its checkpoint before its backward, so at most one step's activations live at a
//! time.

use lf_nn::cpu::Real;

use super::state::add3;
use super::{Boundary, DiffError, DifferentiableStep, State, StepState};

/// The gradient of a scalar of a rollout's states w.r.t. everything that enters it (`S`
/// the step's state type).
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutGrads<T, S = State<T>> {
    /// `∂L/∂s_0` (`∂L/∂x_0`, `∂L/∂v_0` for CConv; `∂L/∂` each initial frame for GNS).
    pub initial: S,
    /// `∂L/∂b` (boundary points) and `∂L/∂n_b` (their normals), summed over the steps.
    pub boundary_points: Vec<[T; 3]>,
    pub boundary_normals: Vec<[T; 3]>,
    /// `∂L/∂θ` per parameter tensor, summed over the steps.
    pub weights: Vec<Vec<T>>,
}

/// The states `s_0 = init, s_1, …, s_K` of `steps` steps: the checkpoints of
/// [`rollout_backward`].
pub fn rollout_forward<S>(
    step: &mut S,
    boundary: &Boundary<S::T>,
    init: &S::State,
    steps: usize,
) -> Result<Vec<S::State>, DiffError>
where
    S: DifferentiableStep,
    S::T: Real,
{
    let mut states = vec![init.clone()];
    for _ in 0..steps {
        let next = step.forward(boundary, states.last().expect("init"))?;
        states.push(next);
    }
    Ok(states)
}

/// Given the checkpoints `states` (`s_0 … s_K`, from [`rollout_forward`]) and the
/// gradient of the scalar w.r.t. each state (`seeds[k] = ∂L/∂s_k`, `None` where `s_k`
/// does not enter it; `seeds.len() == states.len()`), the gradient w.r.t. `s_0`, the
/// boundary and the weights: for k = K−1 … 0, `ḡ_k = seeds[k] + backward_k(ḡ_{k+1})`
/// with `ḡ_K = seeds[K]`, each step's forward recomputed from `s_k`.
pub fn rollout_backward<S>(
    step: &mut S,
    boundary: &Boundary<S::T>,
    states: &[S::State],
    seeds: &[Option<S::State>],
) -> Result<RolloutGrads<S::T, S::State>, DiffError>
where
    S: DifferentiableStep,
    S::T: Real,
{
    if states.is_empty() || seeds.len() != states.len() {
        return Err(DiffError::Shape(format!(
            "{} seeds for {} states (one per state, the initial included)",
            seeds.len(),
            states.len()
        )));
    }
    let m = boundary.points.len();
    let last = states.last().expect("a state");
    let mut g = seeds
        .last()
        .expect("a seed")
        .clone()
        .unwrap_or_else(|| last.zeros_like());
    let mut out = RolloutGrads {
        initial: states[0].zeros_like(),
        boundary_points: vec![[S::T::zero(); 3]; m],
        boundary_normals: vec![[S::T::zero(); 3]; m],
        weights: step
            .parameters()
            .into_iter()
            .map(|(_, len)| vec![S::T::zero(); len])
            .collect(),
    };
    for k in (0..states.len() - 1).rev() {
        let sg = step.backward(boundary, &states[k], &g)?;
        add3(&mut out.boundary_points, &sg.boundary_points);
        add3(&mut out.boundary_normals, &sg.boundary_normals);
        for (w, d) in out.weights.iter_mut().zip(&sg.weights) {
            w.iter_mut().zip(d).for_each(|(a, &b)| *a = *a + b);
        }
        g = sg.state;
        if let Some(s) = &seeds[k] {
            g.add_assign(s);
        }
    }
    out.initial = g;
    Ok(out)
}

/// The scalar `L = Σ_k ℓ_k(s_k)` of a `steps`-step rollout from `init` and its gradients:
/// `objective(k, s_k)` returns `(ℓ_k, ∂ℓ_k/∂s_k)` for the states that enter the loss
/// (`None` for the others; k = 0 … K, 0 being `init`). The forward keeps the K + 1
/// states, the backward recomputes each step ([`rollout_backward`]).
#[allow(clippy::type_complexity)] // the step's own scalar and state types, spelled out
pub fn rollout_gradient<S, F>(
    step: &mut S,
    boundary: &Boundary<S::T>,
    init: &S::State,
    steps: usize,
    mut objective: F,
) -> Result<(S::T, RolloutGrads<S::T, S::State>), DiffError>
where
    S: DifferentiableStep,
    S::T: Real,
    F: FnMut(usize, &S::State) -> Option<(S::T, S::State)>,
{
    let states = rollout_forward(step, boundary, init, steps)?;
    let mut loss = S::T::zero();
    let seeds: Vec<Option<S::State>> = states
        .iter()
        .enumerate()
        .map(|(k, s)| {
            objective(k, s).map(|(l, g)| {
                loss = loss + l;
                g
            })
        })
        .collect();
    let grads = rollout_backward(step, boundary, &states, &seeds)?;
    Ok((loss, grads))
}
