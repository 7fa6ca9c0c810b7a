//! `lf-sph`: DFSPH (Bender & Koschier 2015/2017) as SPlisHSPlasH implements it
//! (docs/design/dfsph.md), the CPU reference ("twin") of the GPU solver.
//!
//! Each GPU stage has a plain function over slices here, with the same name:
//! [`boundary_volumes`], [`compute_densities`], [`compute_dfsph_factor`],
//! [`divergence_solve_init`] / [`compute_pressure_accel`] / [`divergence_solve_update`] /
//! [`divergence_solve_finish`] (the divergence solve), [`clear_accelerations`],
//! [`surface_tension_becker2007`], [`viscosity_standard`], [`xsph`],
//! [`cfl_time_step`], [`integrate_velocities`], [`pressure_solve_init`] /
//! [`pressure_solve_update`] / [`pressure_solve_finish`] (the pressure solve),
//! [`integrate_positions`] and the reduction [`reduce_sum`]. [`Solver`] chains them into
//! `TimeStepDFSPH::step`; [`GpuSolver`] runs the same step in WGSL ([`gpu`]).
//!
//! ```
//! use glam::Vec3;
//! use lf_sph::{DfsphConfig, Solver, boundary::box_lattice};
//! let cfg = DfsphConfig::default(); // r = 0.025, ρ0 = 1000, dt = 0.001, paper's errors
//! let walls = box_lattice(Vec3::ZERO, Vec3::new(0.3, 0.3, 0.3), 0.025, false);
//! let fluid: Vec<Vec3> = (0..27)
//!     .map(|i| Vec3::new((i % 3) as f32, (i / 3 % 3) as f32, (i / 9) as f32) * 0.05 + 0.1)
//!     .collect();
//! let mut solver = Solver::new(cfg, walls, fluid.clone(), vec![Vec3::ZERO; fluid.len()]);
//! let stats = solver.step();
//! assert!(stats.pressure.iterations >= 2);
//! ```
//!
//! Neighbour search here is a simple CPU uniform grid ([`neighbors`]); the GPU version
//! uses `lf-grid`. Stages take their neighbour lists as arguments.

pub mod boundary;
pub mod dfsph;
pub mod gpu;
pub mod kernel;
pub mod neighbors;
pub mod par;
pub mod pressure_solver;
pub mod solver;

pub use boundary::{StaticBoundary, boundary_volumes, box_lattice, sample_boundary};
pub use dfsph::*;
pub use gpu::{GpuSolver, GpuSolverError};
pub use kernel::CubicKernel;
pub use neighbors::{Csr, Neighborhoods, UniformGrid, find_neighborhoods};
pub use pressure_solver::{DfsphSolver, dfsph_solver};
pub use solver::{DfsphConfig, Fields, Solver, StepStats};
