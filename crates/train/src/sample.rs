//! One training sample (docs/design/cconv.md, "Training loss and optimiser"): a state, the
//! ground-truth frames that follow it and the scene's static boundary, laid out like
//! `dlf_train_step.safetensors` for the paper's two steps.

/// Frames `(x0, v0) → x1_gt → … → xN_gt` and the boundary: an unroll of N steps (the
/// paper's is 2).
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    pub x0: Vec<[f32; 3]>,
    pub v0: Vec<[f32; 3]>,
    /// The ground truth after each step: `targets[k]` is `x_{k+1}`.
    pub targets: Vec<Vec<[f32; 3]>>,
    pub box_positions: Vec<[f32; 3]>,
    pub box_normals: Vec<[f32; 3]>,
}

impl Sample {
    pub fn n_fluid(&self) -> usize {
        self.x0.len()
    }

    /// The input state with the boundary, as a learned simulator takes it.
    pub fn particle_set(&self) -> lf_sim::ParticleSet<'_> {
        lf_sim::ParticleSet {
            boundary_positions: &self.box_positions,
            boundary_normals: &self.box_normals,
            positions: &self.x0,
            velocities: &self.v0,
        }
    }

    /// The unroll's steps.
    pub fn steps(&self) -> usize {
        self.targets.len()
    }
}

/// A sample's loss and parameter gradients, tensors in `NetworkConfig::parameter_shapes`
/// order.
#[derive(Clone, Debug, PartialEq)]
pub struct SampleGrads {
    /// `L = 128·Σ_k ℓ_k/N` (the paper's `128·(0.5·ℓ1 + 0.5·ℓ2)`), before any batch division.
    pub loss: f32,
    /// Each step's predicted positions, `x1 … xN`.
    pub preds: Vec<Vec<[f32; 3]>>,
    pub grads: Vec<Vec<f32>>,
}
