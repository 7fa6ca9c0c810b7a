//! Training support for the paper's network (spec `cconv.md` §9.3): the Adam optimiser
//! on the GPU with its CPU twin, the step-wise learning-rate schedule, and a seeded,
//! deterministic parameter initialisation.

mod adam;
mod init;
mod schedule;

pub use adam::{Adam, AdamConfig, AdamState, adam_step_cpu};
pub use init::init_weights;
/// The project's seeded generator (shared with scene sampling).
pub use lf_scene::rng::SplitMix64;
pub use schedule::LrSchedule;
