//! Small host-side helpers: bind groups at explicit binding numbers, a bind-group cache
//! keyed by buffer identity, and buffers that grow by ×1.5 and never shrink.

use bytemuck::Pod;
use lf_gpu::{Gpu, GpuBuf, wgpu};

/// Binds `entries` (binding number, resource) to group 0 of `pipeline`. Unlike `Gpu::bind`
/// the numbers need not be dense: entry points of one module use subsets of its bindings.
pub(crate) fn bind_at(
    gpu: &Gpu,
    pipeline: &wgpu::ComputePipeline,
    entries: &[(u32, wgpu::BindingResource<'_>)],
) -> wgpu::BindGroup {
    let entries: Vec<wgpu::BindGroupEntry<'_>> = entries
        .iter()
        .map(|(binding, resource)| wgpu::BindGroupEntry {
            binding: *binding,
            resource: resource.clone(),
        })
        .collect();
    gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: None,
        layout: &pipeline.get_bind_group_layout(0),
        entries: &entries,
    })
}

/// Bind groups rebuilt only when one of the buffers they reference changes, so repeated
/// calls with the same buffers (every simulation step) create nothing.
#[derive(Default)]
pub(crate) struct BindCache {
    key: Vec<wgpu::Buffer>,
    groups: Vec<wgpu::BindGroup>,
}

impl BindCache {
    pub(crate) fn get(
        &mut self,
        key: &[&wgpu::Buffer],
        make: impl FnOnce() -> Vec<wgpu::BindGroup>,
    ) -> &[wgpu::BindGroup] {
        let same = self.key.len() == key.len() && self.key.iter().zip(key).all(|(a, b)| a == *b);
        if !same || self.groups.is_empty() {
            self.groups = make();
            self.key = key.iter().map(|b| (*b).clone()).collect();
        }
        &self.groups
    }
}

/// Makes `buf` hold at least `needed` elements, growing by ×1.5 so a slowly rising size
/// reallocates rarely. Returns true when it reallocated (contents are not kept).
pub(crate) fn ensure_len<T: Pod>(
    gpu: &Gpu,
    buf: &mut GpuBuf<T>,
    needed: usize,
    label: &str,
) -> bool {
    if buf.len >= needed {
        return false;
    }
    let len = needed.max(buf.len + buf.len / 2);
    *buf = gpu.zeros(label, len);
    true
}

/// A 16-byte-aligned uniform created once and rewritten per call.
pub(crate) fn write_uniform<T: Pod>(gpu: &Gpu, buffer: &wgpu::Buffer, value: &T) {
    gpu.queue.write_buffer(buffer, 0, bytemuck::bytes_of(value));
}
