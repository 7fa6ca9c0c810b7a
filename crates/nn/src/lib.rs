//! Network layers of the CConv paper (Ummenhofer et al. 2020): the continuous
//! convolution exactly as Open3D computes it, dense layers and the GEMM both share.
//! Every GPU stage has a CPU twin with the same semantics (spec `cconv.md`).

pub mod cconv;
pub mod dense;
pub mod dense_backward;
pub mod gemm;
mod view;

pub use cconv::{
    CConvBackward, CConvBackwardInputs, CConvGeometry, CConvGrads, CConvInputs, CConvLayer,
    CConvOptions, ColumnsRef, ConvPath, CoordinateMapping, GeometryInputs, Interpolation,
    KernelGrad, KernelGradChunk, KernelGradTile, Window, cconv_backward_cpu, cconv_forward_cpu,
    cconv_forward_transform_cpu,
};
pub use dense::{Dense, dense_cpu};
pub use dense_backward::{
    DENSE_BWD_CHUNK, DenseBackward, DenseBackwardInputs, DenseGrads, dense_grad_input_cpu,
    dense_grad_params_cpu,
};
pub use gemm::{ALoad, AOperand, CpuView, Gemm, GemmEpilogue, GemmVariant, gemm_cpu};
pub use view::{MatView, MatViewMut};
