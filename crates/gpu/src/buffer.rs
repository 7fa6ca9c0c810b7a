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

    /// The same buffer seen as elements of `U` (a handle, no copy): e.g. `[f32; 4]` rows
    /// as the floats a stage over flat matrices reads.
    pub fn cast<U: Pod>(&self) -> GpuBuf<U> {
        let bytes = self.len * std::mem::size_of::<T>();
        assert_eq!(
            bytes % std::mem::size_of::<U>(),
            0,
            "a cast that splits an element"
        );
        GpuBuf::wrap(self.buffer.clone(), bytes / std::mem::size_of::<U>())
    }

    pub fn binding(&self) -> wgpu::BindingResource<'_> {
        self.buffer.as_entire_binding()
    }
}
