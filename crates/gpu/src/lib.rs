//! The engine's one door to wgpu: adapter choice, typed buffers, a pipeline cache,
//! dispatch and readback. Every other crate talks to the GPU through [`Gpu`].
//!
//! Library users who already own a `wgpu::Device` hand it over with [`Gpu::from_device`].

mod buffer;
mod context;
mod shader;
mod slot;
mod texels;

pub use buffer::GpuBuf;
pub use context::{
    ADAPTER_ENV, AdapterChoice, Gpu, GpuError, ReadbackError, dispatch, list_adapters,
};
pub use shader::{
    ComposeError, InvalidShader, Shader, Variant, VariantFailures, check_variants, validate,
};
pub use slot::ParamSlot;
pub use texels::{TEXEL_ROW, TexelRows};
pub use wgpu;

/// Threads per workgroup of every 1-D kernel; shaders declare the same number.
pub const WG: u32 = 64;
