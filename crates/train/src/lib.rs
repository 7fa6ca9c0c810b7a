//! Training of the paper's network (docs/design/cconv.md, "Backward", "Training loss and
//! optimiser"): the training graph (the paper's two-step unroll, or N steps) on the GPU
//! with its CPU twin, the Adam optimiser (GPU kernel with CPU twin), the step-wise
//! learning-rate schedule, and a seeded, deterministic parameter initialisation.

mod adam;
mod average;
pub mod checkpoint;
/// The backward's element-wise stages (in lf-nn, shared with the other networks' backward).
pub use lf_nn::chain;
pub mod dataset;
pub mod diff;
pub mod dmcf;
pub mod dmcf_trainer;
pub mod gns;
mod graph;
pub mod graph_cpu;
mod init;
pub mod loss;
pub mod metrics;
mod noise;
pub mod parallel;
pub mod run;
mod sample;
mod schedule;
mod trainer;

pub use adam::{Adam, AdamConfig, AdamState, adam_step_cpu};
pub use average::average_weights;
pub use graph::{SampleLoss, SceneBoundary, TrainGraph};
pub use init::{init_dmcf, init_gns, init_weights};
/// The project's seeded generator (shared with scene sampling).
pub use lf_scene::rng::SplitMix64;
pub use noise::TrainingNoise;
pub use sample::{Sample, SampleGrads};
pub use schedule::{ExponentialDecay, LrSchedule};
pub use trainer::{IterationStats, MAX_PUSHFORWARD, TrainError, Trainer, UNROLL_STEPS};
