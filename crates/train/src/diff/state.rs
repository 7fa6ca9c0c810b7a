//! What a differentiable step reads and returns: the fluid state, the boundary, and the
//! gradients of one step's inputs.
//!
//! A step's state is its own type ([`super::DifferentiableStep::State`], any
//! [`StepState`]): [`State`] (positions and velocities) for CConv, [`Frames`] (the last
//! `history + 1` frames of positions) for GNS, whose velocity history is the frames'
//! differences.

use lf_nn::cpu::Real;

/// What a rollout needs of a step's state type: a zero gradient of a state's shape, and
/// the sum of two gradients. A state's gradient has the state's own type.
pub trait StepState: Clone {
    /// The zero state (or zero gradient) of `self`'s shape.
    fn zeros_like(&self) -> Self;
    /// `self += o`, component-wise.
    fn add_assign(&mut self, o: &Self);
}

/// The fluid's state between steps: positions and velocities, `[n]` each. Gradients of a
/// state (`∂L/∂x`, `∂L/∂v`) use the same type.
#[derive(Clone, Debug, PartialEq)]
pub struct State<T> {
    pub x: Vec<[T; 3]>,
    pub v: Vec<[T; 3]>,
}

impl<T: Real> State<T> {
    /// The zero state (or zero gradient) of `n` particles.
    pub fn zeros(n: usize) -> Self {
        Self {
            x: vec![[T::zero(); 3]; n],
            v: vec![[T::zero(); 3]; n],
        }
    }

    /// An f32 state in `T`.
    pub fn of(x: &[[f32; 3]], v: &[[f32; 3]]) -> Self {
        Self {
            x: of3(x),
            v: of3(v),
        }
    }

    pub fn n(&self) -> usize {
        self.x.len()
    }

    /// `self += o`, component-wise.
    pub fn add_assign(&mut self, o: &Self) {
        add3(&mut self.x, &o.x);
        add3(&mut self.v, &o.v);
    }
}

impl<T: Real> StepState for State<T> {
    fn zeros_like(&self) -> Self {
        Self::zeros(self.n())
    }

    fn add_assign(&mut self, o: &Self) {
        State::add_assign(self, o);
    }
}

/// A state as GNS reads it: the last `history + 1` frames of the fluid's positions,
/// oldest first (`[history + 1][n]`, as `lf_sim::gns::GnsState::frames`); the frames'
/// differences are the velocity history in frame units. Gradients (`∂L/∂` each frame)
/// use the same type.
#[derive(Clone, Debug, PartialEq)]
pub struct Frames<T> {
    pub frames: Vec<Vec<[T; 3]>>,
}

impl<T: Real> Frames<T> {
    /// f32 frames in `T`.
    pub fn of(frames: &[Vec<[f32; 3]>]) -> Self {
        Self {
            frames: frames.iter().map(|f| of3(f)).collect(),
        }
    }

    /// Particles per frame.
    pub fn n(&self) -> usize {
        self.frames.first().map_or(0, Vec::len)
    }

    /// The newest positions.
    pub fn positions(&self) -> &[[T; 3]] {
        self.frames.last().expect("frames")
    }
}

impl<T: Real> StepState for Frames<T> {
    fn zeros_like(&self) -> Self {
        Self {
            frames: self
                .frames
                .iter()
                .map(|f| vec![[T::zero(); 3]; f.len()])
                .collect(),
        }
    }

    fn add_assign(&mut self, o: &Self) {
        assert_eq!(self.frames.len(), o.frames.len(), "frames of one history");
        for (a, b) in self.frames.iter_mut().zip(&o.frames) {
            add3(a, b);
        }
    }
}

/// Static boundary points with their normals (the obstacle conv's features), `[m]` each.
#[derive(Clone, Debug, PartialEq)]
pub struct Boundary<T> {
    pub points: Vec<[T; 3]>,
    pub normals: Vec<[T; 3]>,
}

impl<T: Real> Boundary<T> {
    pub fn of(points: &[[f32; 3]], normals: &[[f32; 3]]) -> Self {
        assert_eq!(points.len(), normals.len(), "a normal per boundary point");
        Self {
            points: of3(points),
            normals: of3(normals),
        }
    }
}

/// The gradients of one step's inputs, given the gradient of its output state (`S` the
/// step's state type).
#[derive(Clone, Debug, PartialEq)]
pub struct StepGrads<T, S = State<T>> {
    /// `∂L/∂x`, `∂L/∂v` (or `∂L/∂` each frame) of the step's input state.
    pub state: S,
    /// `∂L/∂b` of the boundary points `[m]`.
    pub boundary_points: Vec<[T; 3]>,
    /// `∂L/∂n_b` of the boundary normals `[m]` (CConv's obstacle conv's input features;
    /// zero for a network that does not read them, as GNS).
    pub boundary_normals: Vec<[T; 3]>,
    /// `∂L/∂θ`, one tensor per parameter in the step's parameter order.
    pub weights: Vec<Vec<T>>,
}

pub(crate) fn of3<T: Real>(p: &[[f32; 3]]) -> Vec<[T; 3]> {
    p.iter().map(|p| p.map(T::of)).collect()
}

pub(crate) fn add3<T: Real>(a: &mut [[T; 3]], b: &[[T; 3]]) {
    assert_eq!(a.len(), b.len());
    for (a, b) in a.iter_mut().zip(b) {
        for c in 0..3 {
            a[c] = a[c] + b[c];
        }
    }
}
