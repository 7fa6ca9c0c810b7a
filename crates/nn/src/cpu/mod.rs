//! The CPU twins of this crate's WGSL stages, one file per family of `shaders/*.wgsl`
//! (as `vello_shaders` keeps `src/cpu/<stage>.rs`). Each twin sums in its stage's order, so
//! tests compare GPU and CPU term for term:
//!
//! | stage | twin |
//! |---|---|
//! | `cconv_geometry` + `cconv_columns` + `gemm` | [`cconv_forward_cpu`] |
//! | `cconv_geometry` + `cconv_gather` + `gemm` | [`cconv_forward_transform_cpu`] |
//! | `cconv_backward_scale` | [`cconv_scaled_upstream_cpu`] |
//! | `cconv_backward_bias` | [`cconv_grad_bias_cpu`] |
//! | `cconv_columns` + `cconv_backward_kernel` | [`cconv_grad_kernel_cpu`] |
//! | `cconv_backward_permute` + `cconv_columns` (transposed) | [`cconv_transposed_columns_cpu`] |
//! | `gemm` with `Wᵀ` | [`cconv_grad_inp_features_cpu`] |
//! | `cconv_backward_kernel_t` + `cconv_backward_kernel` | [`cconv_grad_kernel_transposed_cpu`] |
//! | `cconv_grad_pos_transform`, `cconv_grad_pos_pairs`, `cconv_grad_pos_gather` | [`cconv_position_transform_cpu`], [`cconv_position_pairs_cpu`], [`cconv_position_gather_cpu`] (both: [`cconv_grad_positions_cpu`]) |
//! | `gemm`, `gemm_tiled` | [`gemm_cpu`] |
//! | `gemm` + `dense_backward_relu` | [`dense_grad_input_cpu`] |
//! | `dense_backward_params` | [`dense_grad_params_cpu`] |
//! | `ascc_kernel` (assemble, `FOLD`) | [`ascc_assemble_cpu`], [`ascc_fold_cpu`] |
//! | `ascc_points` (`combine`, `outer`, `grad_features`) | [`ascc_combine_cpu`], [`ascc_outer_cpu`], [`ascc_grad_features_cpu`] |
//! | the ASCC layer (two CConvs and the above) | [`ascc_forward_cpu`], [`ascc_backward_cpu`] |
//! | `graph_segment`, `graph_gather` | [`segment_sum_cpu`], [`gather_add_cpu`] |
//! | `layer_norm`, `layer_norm_backward_input`, `layer_norm_backward_params` | [`layer_norm_cpu`], [`layer_norm_grad_input_cpu`], [`layer_norm_grad_params_cpu`] |

mod ascc;
mod cconv;
mod cconv_backward;
mod cconv_positions;
mod dense;
mod gemm;
mod graph;

pub use ascc::{
    AsccForward, AsccGrads, ascc_assemble_cpu, ascc_backward_cpu, ascc_combine_cpu, ascc_fold_cpu,
    ascc_forward_cpu, ascc_forward_full_cpu, ascc_grad_features_cpu, ascc_outer_cpu,
};
pub use cconv::{cconv_forward_cpu, cconv_forward_transform_cpu};
pub(crate) use cconv_backward::transposed_kernel;
pub use cconv_backward::{
    BIAS_CHUNK, CConvGrads, cconv_backward_cpu, cconv_grad_bias_cpu, cconv_grad_inp_features_cpu,
    cconv_grad_kernel_cpu, cconv_grad_kernel_transposed_cpu, cconv_scaled_upstream_cpu,
    cconv_transposed_columns_cpu,
};
pub use cconv_positions::{
    D, Extent, PairJet, PairsJet, PositionGrads, Real, cconv_forward_generic_cpu,
    cconv_grad_positions_cpu, cconv_position_gather_cpu, cconv_position_pairs_cpu,
    cconv_position_transform_cpu, interpolate_jet, pair_jet, window_jet,
};
pub use dense::{dense_cpu, dense_grad_input_cpu, dense_grad_params_cpu};
pub use gemm::{CpuView, gemm_cpu};
pub use graph::{
    CpuViewMut, LAYER_NORM_EPS, RowStats, csr_row_ids_cpu, gather_add_cpu, layer_norm_cpu,
    layer_norm_grad_input_cpu, layer_norm_grad_params_cpu, layer_norm_stats, segment_sum_cpu,
};
