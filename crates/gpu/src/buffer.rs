//! Typed storage buffers: a `wgpu::Buffer` that remembers its element type and length.

use std::marker::PhantomData;

use bytemuck::Pod;

/// A storage buffer of `len` elements of `T`. Zero-length buffers have
/// `EMPTY_BUFFER_BYTES` of storage so they can still be bound.
pub struct GpuBuf<T: Pod> {
    pub buffer: wgpu::Buffer,
    pub len: usize,
    _t: PhantomData<T>,
}

impl<T: Pod> GpuBuf<T> {
    pub(crate) fn wrap(buffer: wgpu::Buffer, len: usize) -> Self {
        Self {
            buffer,
            len,
            _t: PhantomData,
        }
    }

    /// Size in bytes of the live elements.
    pub fn bytes(&self) -> u64 {
        (self.len * std::mem::size_of::<T>()) as u64
    }

    pub fn binding(&self) -> wgpu::BindingResource<'_> {
        self.buffer.as_entire_binding()
    }
}
