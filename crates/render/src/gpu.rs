//! The render pipelines, targets and readback on the engine's device.

use bytemuck::Zeroable;
use lf_gpu::{Gpu, GpuBuf, wgpu};

use crate::{
    Boundary, Camera, Image, Positions, RenderError, SHADER, Settings, ViewUniform, check_len,
};

const COLOUR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// Renders frames of one size on `gpu`: boundary discs, then fluid spheres, depth-tested.
/// Holds its pipelines, targets and the boundary (uploaded once with
/// [`Renderer::set_boundary`]) between frames.
pub struct Renderer<'g> {
    gpu: &'g Gpu,
    settings: Settings,
    fluid: wgpu::RenderPipeline,
    boundary: wgpu::RenderPipeline,
    colour: wgpu::Texture,
    depth: wgpu::TextureView,
    readback: wgpu::Buffer,
    /// Bytes per row of `readback`: the image's, padded to 256 as copies require.
    padded_row: u32,
    uniform: wgpu::Buffer,
    boundary_points: GpuBuf<[f32; 4]>,
    boundary_normals: Option<GpuBuf<[f32; 4]>>,
    /// Bound where a draw reads no speeds or normals (a binding needs a buffer).
    empty: GpuBuf<[f32; 4]>,
}

fn vec4s(points: &[[f32; 3]]) -> Vec<[f32; 4]> {
    points.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect()
}

impl<'g> Renderer<'g> {
    /// Pipelines and targets for frames of `settings` on `gpu`; no boundary yet.
    pub fn new(gpu: &'g Gpu, settings: Settings) -> Result<Self, RenderError> {
        settings.validate(gpu.device.limits().max_texture_dimension_2d)?;
        let device = &gpu.device;
        let source = SHADER.variant().compose().unwrap_or_else(|e| panic!("{e}"));
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render_sprites"),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let pipeline = |vs: &str, fs: &str| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(vs),
                layout: None,
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some(vs),
                    compilation_options: Default::default(),
                    buffers: &[],
                },
                primitive: wgpu::PrimitiveState {
                    topology: wgpu::PrimitiveTopology::TriangleStrip,
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH_FORMAT,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::Less),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some(fs),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format: COLOUR_FORMAT,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let fluid = pipeline("vs_fluid", "fs_fluid");
        let boundary = pipeline("vs_boundary", "fs_boundary");
        let (width, height) = settings.pass_size();
        let size = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        let target = |label, format, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let colour = target(
            "render colour",
            COLOUR_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        );
        let depth = target(
            "render depth",
            DEPTH_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        )
        .create_view(&Default::default());
        let padded_row = (4 * width).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("render readback"),
            size: padded_row as u64 * height as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let uniform = gpu.uniform("render view", &ViewUniform::zeroed());
        Ok(Self {
            gpu,
            settings,
            fluid,
            boundary,
            colour,
            depth,
            readback,
            padded_row,
            uniform,
            boundary_points: gpu.upload("render boundary", &[]),
            boundary_normals: None,
            empty: gpu.upload("render empty", &[]),
        })
    }

    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// Uploads the boundary every later frame draws (a rollout's is static).
    pub fn set_boundary(&mut self, boundary: Boundary<'_>) -> Result<(), RenderError> {
        check_len(
            "boundary normals",
            boundary.normals.map(<[[f32; 3]]>::len),
            boundary.positions.len(),
        )?;
        self.boundary_points = self
            .gpu
            .upload("render boundary", &vec4s(boundary.positions));
        self.boundary_normals = boundary
            .normals
            .map(|n| self.gpu.upload("render boundary normals", &vec4s(n)));
        Ok(())
    }

    /// One frame of `positions` (with `speeds`, one per particle, for the colours; none:
    /// every particle takes the slowest colour) seen by `camera`, downsampled to the
    /// output size.
    pub fn render(
        &mut self,
        camera: &Camera,
        positions: Positions<'_>,
        speeds: Option<&[f32]>,
    ) -> Result<Image, RenderError> {
        let raster = self.render_pass(camera, positions, speeds)?;
        Ok(raster.downsample(self.settings.supersample))
    }

    /// The render pass's image at its full size (`Settings::pass_size`), before the
    /// downsample: what the CPU twin's `cpu::rasterise` is compared with.
    pub fn render_pass(
        &mut self,
        camera: &Camera,
        positions: Positions<'_>,
        speeds: Option<&[f32]>,
    ) -> Result<Image, RenderError> {
        camera.validate()?;
        let n = positions.len();
        check_len("speeds", speeds.map(<[f32]>::len), n)?;
        let gpu = self.gpu;
        let (width, height) = self.settings.pass_size();
        let style = &self.settings.style;
        let normals = self
            .boundary_normals
            .as_ref()
            .filter(|_| style.cull_back_boundary);
        let view = ViewUniform::new(
            camera,
            style,
            (width, height),
            speeds.is_some(),
            normals.is_some(),
        );
        gpu.queue
            .write_buffer(&self.uniform, 0, bytemuck::bytes_of(&view));
        let uploaded;
        let points = match positions {
            Positions::Host(p) => {
                uploaded = gpu.upload("render fluid", &vec4s(p));
                &uploaded
            }
            Positions::Device(b) => b,
        };
        let speeds = speeds.map(|s| gpu.upload("render speeds", s));
        let bind = |pipeline: &wgpu::RenderPipeline, entries: &[(u32, wgpu::BindingResource)]| {
            let entries: Vec<wgpu::BindGroupEntry> = entries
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
        };
        let uniform = self.uniform.as_entire_binding();
        let empty = self.empty.binding();
        let boundary_bind = bind(
            &self.boundary,
            &[
                (0, uniform.clone()),
                (1, self.boundary_points.binding()),
                (3, normals.map_or(empty.clone(), |b| b.binding())),
            ],
        );
        let fluid_bind = bind(
            &self.fluid,
            &[
                (0, uniform),
                (1, points.binding()),
                (
                    2,
                    speeds
                        .as_ref()
                        .map_or(empty, |b| b.buffer.as_entire_binding()),
                ),
            ],
        );
        let colour_view = self.colour.create_view(&Default::default());
        let bg = style.background.map(|c| c as f64 / 255.0);
        let mut enc = gpu.encoder();
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("render sprites"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &colour_view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r: bg[0],
                            g: bg[1],
                            b: bg[2],
                            a: 1.0,
                        }),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &self.depth,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                ..Default::default()
            });
            let nb = self.boundary_points.len as u32;
            if nb > 0 {
                pass.set_pipeline(&self.boundary);
                pass.set_bind_group(0, &boundary_bind, &[]);
                pass.draw(0..4, 0..nb);
            }
            if n > 0 {
                pass.set_pipeline(&self.fluid);
                pass.set_bind_group(0, &fluid_bind, &[]);
                pass.draw(0..4, 0..n as u32);
            }
        }
        enc.copy_texture_to_buffer(
            self.colour.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &self.readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(self.padded_row),
                    rows_per_image: Some(height),
                },
            },
            wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
        );
        gpu.submit(enc);
        gpu.map_read(&[&self.readback])?;
        let mapped = self
            .readback
            .slice(..)
            .get_mapped_range()
            .map_err(lf_gpu::ReadbackError::View)?;
        let row = 4 * width as usize;
        let mut rgba = Vec::with_capacity(row * height as usize);
        for y in 0..height as usize {
            let start = y * self.padded_row as usize;
            rgba.extend_from_slice(&mapped[start..start + row]);
        }
        drop(mapped);
        self.readback.unmap();
        Ok(Image {
            width,
            height,
            rgba,
        })
    }
}
