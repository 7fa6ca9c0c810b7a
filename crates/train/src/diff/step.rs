//! The trait every differentiable simulator step implements.

use super::{Boundary, DiffError, StepGrads, StepState};

/// One step of a simulator as a differentiable function
/// `(s, boundary, θ) ↦ s'` (`s = (x, v)` for CConv, the last frames of positions for
/// GNS), with its neighbour lists (or graph, or any other discrete structure) built from
/// the input state and held fixed in its backward.
///
/// [`DifferentiableStep::backward`] is given the step's *input* state and recomputes the
/// forward itself before the backward (the rollout keeps only input states,
/// [`super::rollout_backward`]), so an implementation keeps at most one step's
/// activations.
pub trait DifferentiableStep {
    /// The scalar type of states and gradients (f32 or f64).
    type T;

    /// The state a step reads and returns, and the type of its gradient:
    /// [`super::State`] (CConv), [`super::Frames`] (GNS).
    type State: StepState;

    /// The names and lengths of the parameter tensors, in the order of
    /// [`StepGrads::weights`].
    fn parameters(&self) -> Vec<(String, usize)>;

    /// The state after one step from `state`.
    fn forward(
        &mut self,
        boundary: &Boundary<Self::T>,
        state: &Self::State,
    ) -> Result<Self::State, DiffError>;

    /// Given `grad_out = ∂L/∂s'` (`(∂L/∂x', ∂L/∂v')` for CConv) of the step from
    /// `state`, the gradients of its inputs: `∂L/∂s`, `∂L/∂(boundary points and normals)`
    /// and `∂L/∂θ`.
    fn backward(
        &mut self,
        boundary: &Boundary<Self::T>,
        state: &Self::State,
        grad_out: &Self::State,
    ) -> Result<StepGrads<Self::T, Self::State>, DiffError>;
}
