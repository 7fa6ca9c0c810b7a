//! A kernel's uniform parameters and bind group, reused across calls: the uniform is
//! rewritten only when the parameters change, the bind group rebuilt only when the bound
//! buffers change. Steady-state steps then create nothing.

use bytemuck::Pod;

use crate::Gpu;

/// A bound buffer range or texture view: what a bind group depends on.
#[derive(PartialEq)]
enum BindKey {
    Buffer(wgpu::Buffer, u64, Option<wgpu::BufferSize>),
    View(wgpu::TextureView),
}

pub struct ParamSlot<P: Pod + PartialEq> {
    uniform: wgpu::Buffer,
    params: P,
    bind: Option<(wgpu::ComputePipeline, Vec<BindKey>, wgpu::BindGroup)>,
}

impl<P: Pod + PartialEq> ParamSlot<P> {
    pub fn new(gpu: &Gpu, label: &str, params: P) -> Self {
        Self {
            uniform: gpu.uniform(label, &params),
            params,
            bind: None,
        }
    }

    /// Sets the parameters; the write is queued, so record the slot once per submission.
    pub fn set(&mut self, gpu: &Gpu, params: P) {
        if params != self.params {
            gpu.queue
                .write_buffer(&self.uniform, 0, bytemuck::bytes_of(&params));
            self.params = params;
        }
    }

    /// The bind group of `pipeline` with the uniform at binding 0 and `resources` (whole
    /// or offset buffer bindings, texture views) at bindings 1, 2, ...
    pub fn bind(
        &mut self,
        gpu: &Gpu,
        pipeline: &wgpu::ComputePipeline,
        resources: &[wgpu::BindingResource<'_>],
    ) -> &wgpu::BindGroup {
        let key: Vec<BindKey> = resources
            .iter()
            .map(|r| match r {
                wgpu::BindingResource::Buffer(b) => {
                    BindKey::Buffer(b.buffer.clone(), b.offset, b.size)
                }
                wgpu::BindingResource::TextureView(v) => BindKey::View((*v).clone()),
                _ => panic!("ParamSlot binds buffers and texture views only"),
            })
            .collect();
        // Bind groups of automatic layouts belong to their pipeline.
        if self
            .bind
            .as_ref()
            .is_none_or(|(p, k, _)| p != pipeline || *k != key)
        {
            let mut all = vec![self.uniform.as_entire_binding()];
            all.extend(resources.iter().cloned());
            self.bind = Some((pipeline.clone(), key, gpu.bind(pipeline, &all)));
        }
        &self.bind.as_ref().expect("just set").2
    }
}
