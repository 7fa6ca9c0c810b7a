//! Fixed-radius neighbour search (docs/design/cconv.md, "Neighbour search"): for each query
//! point, the data points within the radius, as CSR lists.
//!
//! On the GPU: a [`Grid`] counting-sorts the data points into hashed cells of edge = radius
//! (build once for static boundary points, every step for fluid points); a
//! [`NeighborSearch`] turns a query set into `row_splits` / `index` buffers over a grid.
//! A step that needs fluid→fluid and boundary→fluid lists:
//!
//! ```text
//! fluid_grid.record_build(gpu, &mut enc, &x_star, n_fluid, radius)?;
//! ff.record_count(gpu, &mut enc, &fluid_grid, &x_star, n_fluid, true)?;
//! bf.record_count(gpu, &mut enc, &boundary_grid, &x_star, n_fluid, true)?;
//! gpu.submit(enc);
//! read_totals(gpu, &mut [&mut ff, &mut bf])?;   // the one readback (two u32)
//! ff.record_fill(gpu, &mut enc2, &fluid_grid, &x_star)?;
//! bf.record_fill(gpu, &mut enc2, &boundary_grid, &x_star)?;
//! // ... bind ff.row_splits_binding(), ff.index_binding() in the CConv kernels
//! ```
//!
//! Every GPU stage has a CPU twin in [`cpu`]: [`neighbors_cpu`] (the whole search),
//! [`counting_sort_cpu`] (the grid build), [`exclusive_scan_cpu`] ([`Scan`]) and
//! [`transpose_csr_cpu`] ([`CsrTranspose`]).

mod bind;
pub mod cell;
pub mod cpu;
mod grid;
pub mod scan;
mod search;
mod transpose;

pub use cpu::{
    Csr, SortedCells, TransposedCsr, counting_sort_cpu, exclusive_scan_cpu, neighbors_by_cells_cpu,
    neighbors_cpu, transpose_csr_cpu,
};
pub use grid::Grid;
pub use scan::Scan;
pub use search::{NeighborSearch, read_totals};
pub use transpose::CsrTranspose;

use std::fmt;

/// A grid build the inputs cannot support.
#[derive(Debug, Clone, PartialEq)]
pub enum GridError {
    /// The radius (cell edge) must be finite and positive.
    InvalidRadius(f32),
    /// `n` points asked for but the positions buffer holds `len`.
    TooFewPositions {
        n: usize,
        len: usize,
    },
    TooManyPoints(usize),
}

impl fmt::Display for GridError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GridError::InvalidRadius(r) => write!(f, "grid radius must be finite and > 0, got {r}"),
            GridError::TooFewPositions { n, len } => write!(
                f,
                "grid build of {n} points from a positions buffer of {len}"
            ),
            GridError::TooManyPoints(n) => {
                write!(f, "grid build of {n} points exceeds the u32 index range")
            }
        }
    }
}

impl std::error::Error for GridError {}

/// A neighbour search used out of order or with inputs it cannot support.
#[derive(Debug)]
pub enum SearchError {
    TooFewQueries {
        n: usize,
        len: usize,
    },
    TooManyQueries(usize),
    /// `read_total` before `record_count`.
    NotCounted,
    /// `record_fill` before the total was read back.
    TotalNotRead,
    /// `record_fill` with another query buffer than `record_count`.
    QueriesChanged,
    /// Mapping the staging buffer with the total failed.
    Readback(lf_gpu::ReadbackError),
}

impl fmt::Display for SearchError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SearchError::TooFewQueries { n, len } => {
                write!(f, "search of {n} queries from a buffer of {len}")
            }
            SearchError::TooManyQueries(n) => {
                write!(f, "search of {n} queries exceeds the u32 index range")
            }
            SearchError::NotCounted => write!(f, "neighbour total read before record_count"),
            SearchError::TotalNotRead => write!(
                f,
                "record_fill before the neighbour total was read (read_total)"
            ),
            SearchError::QueriesChanged => {
                write!(f, "record_fill with another query buffer than record_count")
            }
            SearchError::Readback(e) => write!(f, "reading the neighbour total back failed: {e}"),
        }
    }
}

impl std::error::Error for SearchError {}
