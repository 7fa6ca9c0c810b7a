//! A headless renderer of particle fluids on the engine's own wgpu device: the fluid as
//! lit sphere impostors coloured by speed, the boundary as small faint discs, both
//! depth-tested, into an `Rgba8Unorm` texture read back as an [`Image`]; PNG frames and
//! animated PNGs ([`write_png`], [`ApngWriter`]), every file through `lf_data::atomic`.
//!
//! The same [`lf_gpu::Gpu`] that steps the simulator renders it: [`Renderer::render`]
//! takes the positions as a host slice or as the simulator's own positions buffer
//! ([`Positions::Device`], `vec4<f32>` rows), so compute and rendering share one device
//! (`examples/render.rs`).
//!
//! The WGSL is `shaders/render_sprites.wgsl`; [`cpu`] is its twin, operation for
//! operation, and the tests compare the two on the adapter (`tests/twin.rs`; the
//! tolerance is stated there and in `docs/render.md`). Every constant both use is in
//! [`ViewUniform`], which the host fills once.

mod camera;
pub mod cpu;
mod gpu;
mod output;

pub use camera::{Camera, DEFAULT_FOV_DEG, VIEW_DIRECTION, bounds};
pub use gpu::Renderer;
pub use output::{ApngWriter, encode_png, write_png};

use std::path::PathBuf;

use bytemuck::{Pod, Zeroable};
use lf_gpu::GpuBuf;

/// The WGSL of both draws.
pub const SHADER: lf_gpu::Shader = lf_gpu::shader!("render_sprites");

/// Why a frame could not be rendered or written; each names the option or file at fault.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A setting out of range: `what` names it (`width`, `camera eye`, ...).
    #[error("{what}: {message}")]
    Invalid { what: String, message: String },
    /// Per-particle inputs of different lengths.
    #[error("{what}: {got} values for {expected} particles")]
    Length {
        what: &'static str,
        got: usize,
        expected: usize,
    },
    /// The adapter failed to hand the frame back.
    #[error("reading the rendered frame back: {0}")]
    Readback(#[from] lf_gpu::ReadbackError),
    /// Writing an output file.
    #[error(transparent)]
    Data(#[from] lf_data::Error),
    /// The PNG encoder refused a frame.
    #[error("{path}: encoding PNG: {message}")]
    Png { path: PathBuf, message: String },
}

pub(crate) fn invalid(what: impl Into<String>, message: impl Into<String>) -> RenderError {
    RenderError::Invalid {
        what: what.into(),
        message: message.into(),
    }
}

/// How particles look: sizes, the speed scale and the colours.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Style {
    /// Radius of a fluid sphere, m (the simulation's particle radius).
    pub radius: f32,
    /// Radius of a boundary disc, m.
    pub boundary_radius: f32,
    /// The speed at the top of the colormap, m/s (faster particles take its last colour).
    pub speed_max: f32,
    pub background: [u8; 3],
    pub boundary_colour: [u8; 3],
    /// Draw a boundary point only when its normal faces the eye (back-face culling: the
    /// near walls of a container do not hide the fluid). Needs the boundary's normals.
    pub cull_back_boundary: bool,
}

impl Style {
    /// The look for particles of `radius`: boundary discs of half that radius.
    pub fn for_radius(radius: f32) -> Self {
        Self {
            radius,
            boundary_radius: 0.5 * radius,
            ..Self::default()
        }
    }
}

impl Default for Style {
    fn default() -> Self {
        Self {
            radius: 0.025,
            boundary_radius: 0.0125,
            speed_max: 4.0,
            background: [16, 18, 24],
            boundary_colour: [60, 64, 76],
            cull_back_boundary: true,
        }
    }
}

/// The colormap's stops at speeds 0, ¼, ½, ¾ and 1 of `speed_max`: deep blue through
/// cyan to a warm white.
pub const COLORMAP: [[f32; 3]; 5] = [
    [0.08, 0.20, 0.62],
    [0.10, 0.42, 0.88],
    [0.18, 0.68, 0.96],
    [0.58, 0.88, 0.98],
    [1.00, 0.96, 0.86],
];

/// Fluid shading: ambient, diffuse and specular weights; the boundary's shade at a grazing
/// view (1 facing the eye).
pub const SHADE: [f32; 4] = [0.30, 0.70, 0.30, 0.55];

/// Towards the light in view space (x right, y up, z towards the eye): upper left, front.
pub const LIGHT: [f32; 3] = [-0.35, 0.60, 0.72];

/// Output size: `width`×`height` pixels, rendered at `supersample` times that in each
/// direction and box-filtered down (edge smoothing without MSAA, identical on the CPU
/// twin).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    pub width: u32,
    pub height: u32,
    pub supersample: u32,
    pub style: Style,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            width: 640,
            height: 400,
            supersample: 2,
            style: Style::default(),
        }
    }
}

impl Settings {
    /// The render pass's size: the output's times `supersample`.
    pub fn pass_size(&self) -> (u32, u32) {
        (
            self.width * self.supersample,
            self.height * self.supersample,
        )
    }

    /// Refuses a size the adapter cannot render (`max_dimension`: its largest 2-D texture)
    /// or a style that draws nothing meaningful.
    pub fn validate(&self, max_dimension: u32) -> Result<(), RenderError> {
        for (what, v) in [
            ("width", self.width),
            ("height", self.height),
            ("supersample", self.supersample),
        ] {
            if v == 0 {
                return Err(invalid(what, "expected at least 1, got 0"));
            }
        }
        let (w, h) = (
            self.width.checked_mul(self.supersample),
            self.height.checked_mul(self.supersample),
        );
        if w.is_none_or(|w| w > max_dimension) || h.is_none_or(|h| h > max_dimension) {
            return Err(invalid(
                "width/height",
                format!(
                    "{}×{} at supersample {} exceeds the adapter's largest texture, {max_dimension} \
                     pixels a side",
                    self.width, self.height, self.supersample
                ),
            ));
        }
        let s = &self.style;
        for (what, v) in [
            ("radius", s.radius),
            ("boundary radius", s.boundary_radius),
            ("speed max", s.speed_max),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(
                    what,
                    format!("expected a positive number, got {v}"),
                ));
            }
        }
        Ok(())
    }
}

/// An RGBA8 image, rows top to bottom, 4 bytes a pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

impl Image {
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 4] {
        let i = 4 * (y as usize * self.width as usize + x as usize);
        self.rgba[i..i + 4].try_into().expect("4 bytes")
    }

    /// The mean of each `k`×`k` block, rounded to nearest: `width / k` × `height / k`.
    pub fn downsample(&self, k: u32) -> Image {
        if k <= 1 {
            return self.clone();
        }
        let (w, h) = (self.width / k, self.height / k);
        let n = k * k;
        let mut rgba = Vec::with_capacity(4 * (w * h) as usize);
        for y in 0..h {
            for x in 0..w {
                let mut sum = [0u32; 4];
                for dy in 0..k {
                    for dx in 0..k {
                        let p = self.pixel(x * k + dx, y * k + dy);
                        (0..4).for_each(|c| sum[c] += p[c] as u32);
                    }
                }
                rgba.extend(sum.map(|s| ((s + n / 2) / n) as u8));
            }
        }
        Image {
            width: w,
            height: h,
            rgba,
        }
    }
}

/// The boundary: positions and, for shading and back-face culling, the normals (into the
/// fluid for a container, out of an obstacle) `lf rollout` writes on `/boundary`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Boundary<'a> {
    pub positions: &'a [[f32; 3]],
    pub normals: Option<&'a [[f32; 3]]>,
}

/// Fluid positions for [`Renderer::render`].
#[derive(Clone, Copy)]
pub enum Positions<'a> {
    /// On the host: uploaded for the frame.
    Host(&'a [[f32; 3]]),
    /// Already on the renderer's device, one `vec4<f32>` row per particle (w unused): the
    /// learned simulator's `positions_buffer()`; bound as it is, nothing is copied.
    Device(&'a GpuBuf<[f32; 4]>),
}

impl Positions<'_> {
    pub fn len(&self) -> usize {
        match self {
            Positions::Host(p) => p.len(),
            Positions::Device(b) => b.len,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The uniform block of `render_sprites.wgsl`, field for field: everything the vertex and
/// fragment stages (and [`cpu`]) read besides the particles.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct ViewUniform {
    pub eye: [f32; 4],
    pub right: [f32; 4],
    pub up: [f32; 4],
    pub back: [f32; 4],
    pub light: [f32; 4],
    pub half_vec: [f32; 4],
    pub shade: [f32; 4],
    pub boundary_colour: [f32; 4],
    pub stops: [[f32; 4]; 5],
    pub size: [f32; 2],
    pub focal: f32,
    pub near: f32,
    pub far: f32,
    pub inv_range: f32,
    pub radius: f32,
    pub boundary_radius: f32,
    pub inv_speed_max: f32,
    pub has_speed: u32,
    pub has_normals: u32,
    pub pad: u32,
}

fn v4(v: glam::Vec3) -> [f32; 4] {
    [v.x, v.y, v.z, 0.0]
}

impl ViewUniform {
    /// The block for `camera` and `style` in a pass of `width`×`height` pixels.
    pub fn new(
        camera: &Camera,
        style: &Style,
        (width, height): (u32, u32),
        has_speed: bool,
        has_normals: bool,
    ) -> Self {
        let (right, up, back) = camera.basis();
        let light = glam::Vec3::from(LIGHT).normalize();
        let half = (light + glam::Vec3::Z).normalize();
        let focal = 0.5 * height as f32 / (0.5 * camera.fov_y_deg.to_radians()).tan();
        let b = style.boundary_colour.map(|c| c as f32 / 255.0);
        Self {
            eye: v4(camera.eye),
            right: v4(right),
            up: v4(up),
            back: v4(back),
            light: v4(light),
            half_vec: v4(half),
            shade: SHADE,
            boundary_colour: [b[0], b[1], b[2], 1.0],
            stops: COLORMAP.map(|c| [c[0], c[1], c[2], 0.0]),
            size: [width as f32, height as f32],
            focal,
            near: camera.near,
            far: camera.far,
            inv_range: 1.0 / (camera.far - camera.near),
            radius: style.radius,
            boundary_radius: style.boundary_radius,
            inv_speed_max: 1.0 / style.speed_max,
            has_speed: has_speed as u32,
            has_normals: has_normals as u32,
            pad: 0,
        }
    }
}

/// Checks that per-particle values match the positions.
pub(crate) fn check_len(
    what: &'static str,
    got: Option<usize>,
    expected: usize,
) -> Result<(), RenderError> {
    match got {
        Some(got) if got != expected => Err(RenderError::Length {
            what,
            got,
            expected,
        }),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shader composes and passes naga's validation (also covered by `lf-gpu`'s check
    /// of every plain source), and the uniform block is the size WGSL lays it out at.
    #[test]
    fn shader_variants_validate() {
        let n = lf_gpu::check_variants(&[SHADER.variant()]).unwrap();
        assert_eq!(n, 1);
        assert_eq!(std::mem::size_of::<ViewUniform>(), 256);
    }

    #[test]
    fn downsample_rounds_block_means() {
        let img = Image {
            width: 2,
            height: 2,
            rgba: vec![0, 10, 255, 1, 1, 10, 255, 1, 0, 11, 255, 2, 0, 11, 254, 2],
        };
        assert_eq!(img.downsample(2).rgba, vec![0, 11, 255, 2]);
    }

    #[test]
    fn settings_refuse_zero_and_oversized() {
        let s = |width, height, supersample| Settings {
            width,
            height,
            supersample,
            ..Settings::default()
        };
        let err = s(0, 10, 1).validate(8192).unwrap_err().to_string();
        assert_eq!(err, "width: expected at least 1, got 0");
        assert!(
            s(10, 0, 1)
                .validate(8192)
                .unwrap_err()
                .to_string()
                .starts_with("height")
        );
        assert!(s(5000, 10, 2).validate(8192).is_err());
        let mut bad = s(10, 10, 1);
        bad.style.radius = -1.0;
        assert!(
            bad.validate(8192)
                .unwrap_err()
                .to_string()
                .starts_with("radius")
        );
        s(640, 400, 2).validate(8192).unwrap();
    }
}
