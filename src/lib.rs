//! lfluids: learned Lagrangian fluids on any wgpu adapter.
//!
//! The facade re-exports the engine's crates so other wgpu apps can depend on one crate:
//! [`gpu`] (adapter, buffers, dispatch), [`grid`] (neighbour search), [`nn`] (CConv and
//! the paper's network), [`scene`] (scenes, meshes, sampling), [`data`] (MCAP files), [`sim`]
//! (the learned simulators behind [`sim::Network`]), [`sph`] (the DFSPH solvers behind
//! [`sph::DfsphSolver`]), [`train`] (the training graph and optimiser) and [`render`]
//! (point-sprite frames of the particles on the same device, PNG and APNG).
//!
//! The types a wgpu app holds: a [`gpu::Gpu`] on its own device
//! ([`gpu::Gpu::from_device`]), a particle set ([`sim::ParticleSet`]) and a simulator
//! ([`sim::Network::simulator`], whose [`sim::Simulate::positions_buffer`] stays on that
//! device).
pub use lf_data as data;
pub use lf_gpu as gpu;
pub use lf_grid as grid;
pub use lf_nn as nn;
pub use lf_render as render;
pub use lf_scene as scene;
pub use lf_sim as sim;
pub use lf_sph as sph;
pub use lf_train as train;
