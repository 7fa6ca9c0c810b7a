//! [`TexelRows`]: a buffer's vec4 rows mirrored into an `Rgba32Float` texture of
//! [`TEXEL_ROW`]-texel rows (row `i` at texel `(i % 1024, i / 1024)`), filled by a kernel
//! inside a compute pass, for kernels that read those rows with `textureLoad` from a
//! read-only storage texture (`texture_storage_2d<rgba32float, read>`). On lavapipe
//! (Mesa 22.3) a storage-buffer load loops over the SIMD lanes with a branch per lane,
//! even at a lane-uniform offset, while an image load is one vector gather; a sampled
//! texture's fetch also gathers but computes a mip level per lane, and measured 2×
//! slower than the image load at a lane-uniform row (1.48 against 0.72 ns per row and
//! invocation) and a little slower gathering (4.8 against 4.7 ns;
//! `cargo run --release -p lf-gpu --example uniform_paths`, 2-core AMD EPYC).

use bytemuck::{Pod, Zeroable};

use crate::{Gpu, GpuBuf, ParamSlot, Shader, dispatch};

/// Texels per texture row; WGSL readers use `vec2<u32>(i & 1023u, i >> 10u)`.
pub const TEXEL_ROW: u32 = 1024;

const PACK: Shader = crate::shader!("texel_pack");

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct Params {
    first: u32,
    count: u32,
    _pad: [u32; 2],
}

pub struct TexelRows {
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    pipeline: wgpu::ComputePipeline,
    /// One per pack of a submission.
    slots: Vec<ParamSlot<Params>>,
}

impl TexelRows {
    pub fn new(gpu: &Gpu, label: &str, rows: usize) -> Self {
        let texture = texture(gpu, label, rows);
        TexelRows {
            view: texture.create_view(&Default::default()),
            texture,
            pipeline: gpu.pipeline(&PACK, "main"),
            slots: Vec::new(),
        }
    }

    /// Whether the device's textures can hold `rows` rows
    /// (`TEXEL_ROW · max_texture_dimension_2d`).
    pub fn fits(gpu: &Gpu, rows: usize) -> bool {
        rows as u64 <= TEXEL_ROW as u64 * gpu.device.limits().max_texture_dimension_2d as u64
    }

    /// Rows the texture holds.
    pub fn capacity(&self) -> usize {
        let s = self.texture.size();
        (s.width * s.height) as usize
    }

    /// Reallocates (contents dropped) to hold at least `rows` rows. Panics past the
    /// device's texture height: `TEXEL_ROW · max_texture_dimension_2d` rows.
    pub fn ensure(&mut self, gpu: &Gpu, label: &str, rows: usize) {
        if rows > self.capacity() {
            self.texture = texture(gpu, label, rows);
            self.view = self.texture.create_view(&Default::default());
        }
    }

    /// The texture as a `texture_storage_2d<rgba32float, read>` binding (or a sampled one).
    pub fn view(&self) -> &wgpu::TextureView {
        &self.view
    }

    /// Writes `data` (f32, 4 per row, at most [`Self::capacity`] rows) from the host,
    /// zeros after it up to the end of the last texture row.
    pub fn write(&self, gpu: &Gpu, data: &[f32]) {
        let size = self.texture.size();
        let mut rows = vec![0.0f32; 4 * self.capacity()];
        assert!(data.len() <= rows.len(), "rows past the texture");
        rows[..data.len()].copy_from_slice(data);
        gpu.queue.write_texture(
            self.texture.as_image_copy(),
            bytemuck::cast_slice(&rows),
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(16 * size.width),
                rows_per_image: Some(size.height),
            },
            size,
        );
    }

    /// Records the copy of vec4 rows `first..first + count` of `src` (f32, 4 per row)
    /// into the texture, with parameter slot `slot` (one per pack and submission).
    pub fn record_pack<T: bytemuck::Pod>(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        slot: usize,
        src: &GpuBuf<T>,
        first: usize,
        count: usize,
    ) {
        assert!(
            16 * (first + count) <= src.len * std::mem::size_of::<T>(),
            "rows past the source buffer"
        );
        assert!(first + count <= self.capacity(), "rows past the texture");
        if count == 0 {
            return;
        }
        let params = Params {
            first: first as u32,
            count: count as u32,
            _pad: [0; 2],
        };
        while self.slots.len() <= slot {
            self.slots.push(ParamSlot::new(gpu, "texel_pack", params));
        }
        let s = &mut self.slots[slot];
        s.set(gpu, params);
        let bind = s.bind(
            gpu,
            &self.pipeline,
            &[
                src.binding(),
                wgpu::BindingResource::TextureView(&self.view),
            ],
        );
        dispatch(pass, &self.pipeline, bind, count as u32);
    }
}

fn texture(gpu: &Gpu, label: &str, rows: usize) -> wgpu::Texture {
    let height = (rows as u32).div_ceil(TEXEL_ROW).max(1);
    let limit = gpu.device.limits().max_texture_dimension_2d;
    assert!(
        height <= limit,
        "{label}: {rows} rows exceed the device's texture limit ({limit} rows of {TEXEL_ROW} texels)"
    );
    gpu.device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width: TEXEL_ROW,
            height,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::TEXTURE_BINDING
            | wgpu::TextureUsages::STORAGE_BINDING
            | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    })
}
