//! Fixed-radius neighbour search (spec `cconv.md` §6): for each query point, the data
//! points within the radius, as CSR lists.

mod cpu;

pub use cpu::{Csr, neighbors_cpu};
