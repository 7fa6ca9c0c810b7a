//! The learned simulator of Ummenhofer et al. 2020 ("Lagrangian Fluid Simulation with
//! Continuous Convolutions"): the explicit integrator, the paper's network assembled
//! from `lf-nn` layers, and the step loop on the GPU, with a CPU twin of the whole step.

pub mod boundary_guard;
mod config;
pub mod cpu;
pub mod dmcf;
pub mod gns;
pub mod integrate;
mod layers;
pub mod learned;
mod network;
pub mod reference;
mod weights;

pub use config::{ConfigError, NetworkConfig};
pub use layers::{LayerInputs, NetworkLayers, conv_options};
pub use learned::{
    ARCHITECTURE_FIELD, Architectures, CCONV, Network, ParticleSet, Simulate, load_network,
};
pub use network::{SceneBoundary, Simulator};
pub use weights::{CONFIG_KEY, Weights, WeightsError};

use std::fmt;

/// A step that could not run.
#[derive(Debug)]
pub enum SimError {
    Grid(lf_grid::GridError),
    Search(lf_grid::SearchError),
    /// A per-particle or per-pair buffer that would exceed the adapter's largest storage
    /// binding. (The CConv columns and DMCF's per-list geometry are chunked and DMCF's
    /// lattice key table is sparse; DMCF's ASCC list is not yet chunked.)
    TooLarge {
        what: &'static str,
        bytes: u64,
        limit: u64,
    },
    /// DMCF's antisymmetric layer refused its inputs.
    Ascc(lf_nn::AsccError),
    /// A step's sizes could not be read back from the GPU.
    Readback(lf_gpu::ReadbackError),
    /// A scene the network cannot model, in words (GNS in a container other than the one
    /// its wall features know).
    Scene(String),
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SimError::Grid(e) => write!(f, "neighbour grid: {e}"),
            SimError::Search(e) => write!(f, "neighbour search: {e}"),
            SimError::Ascc(e) => write!(f, "antisymmetric conv: {e}"),
            SimError::Readback(e) => write!(f, "reading a step's sizes back failed: {e}"),
            SimError::Scene(m) => write!(f, "{m}"),
            SimError::TooLarge { what, bytes, limit } => write!(
                f,
                "{what} needs {bytes} bytes, more than this adapter's largest storage binding ({limit}); use fewer particles or an adapter with larger bindings"
            ),
        }
    }
}

impl std::error::Error for SimError {}

impl From<lf_grid::GridError> for SimError {
    fn from(e: lf_grid::GridError) -> Self {
        SimError::Grid(e)
    }
}

impl From<lf_grid::SearchError> for SimError {
    fn from(e: lf_grid::SearchError) -> Self {
        SimError::Search(e)
    }
}
