//! Differentiable rollouts (docs/design/cconv.md, "Differentiable rollouts"; issue 32,
//! item 2): one network step as a [`DifferentiableStep`] (its forward from a state, and
//! its backward from the gradient of its output state to the gradients of its input
//! state, the boundary and the weights), and the backward of a whole rollout through K
//! such steps with memory O(K) states ([`rollout_backward`]: each step's input state is
//! kept, its forward recomputed right before its backward).
//!
//! Implementations, one file each:
//! * [`CConvStepCpu`] (`cconv_cpu.rs`): the paper's CConv network (`lf_sim::Weights`),
//!   generic over f32 and f64, written for clarity; in f64 it is the function the
//!   finite-difference tests differentiate;
//! * [`CConvStepGpu`] (`cconv_gpu.rs`): the same step on the GPU, from the simulator's
//!   forward layers and the existing backward stages (`CConvBackward`, `DenseBackward`,
//!   `CConvPositionGrad`);
//! * [`GnsStepCpu`] (`gns_cpu.rs`): GNS (`lf_sim::gns`, LagrangeBench's) on the CPU,
//!   generic over f32 and f64, its state the last frames of positions ([`Frames`]), with
//!   the gradients w.r.t. every frame, the wall nodes' boundary points and the weights
//!   (docs/design/gns.md, "Differentiable rollouts");
//! * [`GnsStepGpu`] (`gns_gpu.rs`): the same step on the GPU, from the engine's GPU step
//!   and backward, the chain's explicit arithmetic on the host;
//! * [`DmcfStepCpu`] (`dmcf_cpu.rs`): DMCF's published network (`lf_sim::dmcf`) on the
//!   CPU, generic over f32 and f64, with the gradients through every conv's and the
//!   ASCC's geometry and the lattices' centroid (docs/design/dmcf.md, "Differentiable
//!   rollouts");
//! * [`DmcfStepGpu`] (`dmcf_gpu.rs`): the same step on the GPU, from the engine's GPU
//!   step and backward and a position-gradient stage per conv
//!   (`lf_sim::dmcf::gpu_positions`), the rest of the chain on the host.
//!
//! A step's state is its own type ([`DifferentiableStep::State`], a [`StepState`]):
//! [`State`] (positions, velocities) for CConv and DMCF, [`Frames`] for GNS.
//!
//! CConv's step accepts only the paper's layer options (poly6 window, volume-preserving
//! ball-to-cube mapping, linear interpolation, aligned corners, no normalisation,
//! `ignore_query_points`) ([`check_conv_options`]); any other gives
//! [`DiffError::Options`]. DMCF's options are fixed by its network.

mod cconv_cpu;
mod cconv_gpu;
mod dmcf_cpu;
mod dmcf_gpu;
mod gns_cpu;
mod gns_gpu;
mod layers_cpu;
mod options;
mod rollout;
mod scene;
mod state;
mod step;

pub use cconv_cpu::{CConvStepCpu, DroppedTerm};
pub use cconv_gpu::CConvStepGpu;
pub use dmcf_cpu::{DmcfDroppedTerm, DmcfStepCpu};
pub use dmcf_gpu::DmcfStepGpu;
pub use gns_cpu::{GnsDroppedTerm, GnsStepCpu};
pub use gns_gpu::GnsStepGpu;
pub use layers_cpu::{
    ConvParamGrads, conv_backward_generic_cpu, dense_backward_generic_cpu, dense_generic_cpu,
    neighbors_generic_cpu,
};
pub use options::{DiffError, check_conv_options};
pub use rollout::{RolloutGrads, rollout_backward, rollout_forward, rollout_gradient};
pub use scene::block_over_floor;
pub use state::{Boundary, Frames, State, StepGrads, StepState};
pub use step::DifferentiableStep;
