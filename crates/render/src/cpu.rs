//! CPU twin of `shaders/render_sprites.wgsl` and of the draws [`crate::Renderer`] records:
//! the same sprite per particle (vertex stage), the same coverage rule, shading and depth
//! per pixel (fragment stage), the same depth test (`less` against a cleared 1.0, the
//! boundary drawn before the fluid, each in index order), and the same conversion of the
//! colour to 8 bits (round to nearest). It reads the same [`ViewUniform`].

// The twin keeps the shader's negated comparisons: they treat NaN as the shader does.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::{Boundary, Camera, Image, RenderError, Settings, ViewUniform, check_len, invalid};

/// A pass's image and, per pixel, who drew it: 0 the background, `1 + i` boundary point
/// `i`, `1 + boundary + i` fluid particle `i` (the tests find sprite edges with it).
pub struct Raster {
    pub image: Image,
    pub ids: Vec<u32>,
}

/// The flat outputs of the vertex stage for one sprite.
struct Sprite {
    centre: [f32; 2],
    r: f32,
    inv_r: f32,
    depth: [f32; 2],
    colour: [f32; 3],
}

fn dot(a: [f32; 3], b: &[f32; 4]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `sprite()` of the shader: `None` where it culls.
fn sprite(v: &ViewUniform, p: [f32; 3], radius: f32, colour: [f32; 3]) -> Option<Sprite> {
    let d = [p[0] - v.eye[0], p[1] - v.eye[1], p[2] - v.eye[2]];
    let x = dot(d, &v.right);
    let y = dot(d, &v.up);
    let w = -dot(d, &v.back);
    if !(w - radius >= v.near && w + radius <= v.far) {
        return None;
    }
    let inv_w = 1.0 / w;
    let cx = 0.5 * v.size[0] + v.focal * x * inv_w;
    let cy = 0.5 * v.size[1] - v.focal * y * inv_w;
    let r = v.focal * radius * inv_w;
    Some(Sprite {
        centre: [cx, cy],
        r,
        inv_r: 1.0 / r,
        depth: [(w - v.near) * v.inv_range, radius * v.inv_range],
        colour,
    })
}

/// `colormap()` of the shader.
fn colormap(v: &ViewUniform, speed: f32) -> [f32; 3] {
    let t = speed * v.inv_speed_max;
    let u = if t > 0.0 { t.min(1.0) } else { 0.0 } * 4.0;
    let i = (u as u32).min(3) as usize;
    let f = u - i as f32;
    let (a, b) = (v.stops[i], v.stops[i + 1]);
    [0, 1, 2].map(|c| a[c] + (b[c] - a[c]) * f)
}

/// `fs_fluid()`: the colour at disc coordinates (qx, qy), nz = sqrt(1 − r²).
fn shade_fluid(v: &ViewUniform, s: &Sprite, qx: f32, qy: f32, nz: f32) -> [f32; 3] {
    let (nx, ny) = (qx, -qy);
    let (l, h) = (&v.light, &v.half_vec);
    let diffuse = (nx * l[0] + ny * l[1] + nz * l[2]).max(0.0);
    let s1 = (nx * h[0] + ny * h[1] + nz * h[2]).max(0.0);
    let s2 = s1 * s1;
    let s4 = s2 * s2;
    let s8 = s4 * s4;
    let s16 = s8 * s8;
    let s32 = s16 * s16;
    let lit = v.shade[0] + v.shade[1] * diffuse;
    s.colour.map(|c| c * lit + v.shade[2] * s32)
}

/// The 8-bit value a `Rgba8Unorm` target stores for `c`.
fn unorm8(c: f32) -> u8 {
    (c.clamp(0.0, 1.0) * 255.0).round() as u8
}

struct Target {
    width: u32,
    height: u32,
    rgba: Vec<u8>,
    depth: Vec<f32>,
    ids: Vec<u32>,
}

impl Target {
    /// Every pixel whose centre is inside `s`'s disc, depth-tested; `lit` shades the fluid.
    fn draw(&mut self, v: &ViewUniform, s: &Sprite, id: u32, lit: bool) {
        // The quad spans the disc plus a pixel each side; pixels outside the disc are
        // discarded, so only its bounding pixels need visiting.
        let x0 = (s.centre[0] - s.r - 1.0).floor().max(0.0) as u32;
        let y0 = (s.centre[1] - s.r - 1.0).floor().max(0.0) as u32;
        let x1 = ((s.centre[0] + s.r + 1.0).ceil().max(0.0) as u32).min(self.width);
        let y1 = ((s.centre[1] + s.r + 1.0).ceil().max(0.0) as u32).min(self.height);
        for py in y0..y1 {
            for px in x0..x1 {
                let qx = (px as f32 + 0.5 - s.centre[0]) * s.inv_r;
                let qy = (py as f32 + 0.5 - s.centre[1]) * s.inv_r;
                let r2 = qx * qx + qy * qy;
                if r2 > 1.0 {
                    continue;
                }
                let nz = (1.0 - r2).sqrt();
                let depth = s.depth[0] - s.depth[1] * nz;
                let i = (py * self.width + px) as usize;
                if !(depth < self.depth[i]) {
                    continue;
                }
                let c = if lit {
                    shade_fluid(v, s, qx, qy, nz)
                } else {
                    s.colour
                };
                self.depth[i] = depth;
                self.ids[i] = id;
                self.rgba[4 * i..4 * i + 4].copy_from_slice(&[
                    unorm8(c[0]),
                    unorm8(c[1]),
                    unorm8(c[2]),
                    255,
                ]);
            }
        }
    }
}

/// The render pass at its full size (`Settings::pass_size`), before the downsample.
pub fn rasterise(
    settings: &Settings,
    camera: &Camera,
    boundary: Boundary<'_>,
    fluid: &[[f32; 3]],
    speeds: Option<&[f32]>,
) -> Result<Raster, RenderError> {
    settings.validate(u32::MAX)?;
    camera.validate()?;
    check_len("speeds", speeds.map(<[f32]>::len), fluid.len())?;
    check_len(
        "boundary normals",
        boundary.normals.map(<[[f32; 3]]>::len),
        boundary.positions.len(),
    )?;
    let normals = boundary
        .normals
        .filter(|_| settings.style.cull_back_boundary);
    let (width, height) = settings.pass_size();
    let pixels = width as usize * height as usize;
    if pixels > 1 << 28 {
        return Err(invalid(
            "width/height",
            "more than 2^28 pixels for the CPU twin",
        ));
    }
    let v = ViewUniform::new(
        camera,
        &settings.style,
        (width, height),
        speeds.is_some(),
        normals.is_some(),
    );
    let bg = settings.style.background;
    let mut t = Target {
        width,
        height,
        rgba: [bg[0], bg[1], bg[2], 255].repeat(pixels),
        depth: vec![1.0; pixels],
        ids: vec![0; pixels],
    };
    // `vs_boundary` then `fs_boundary`.
    let bc = [
        v.boundary_colour[0],
        v.boundary_colour[1],
        v.boundary_colour[2],
    ];
    for (i, &p) in boundary.positions.iter().enumerate() {
        let mut colour = bc;
        if let Some(normals) = normals {
            let n = normals[i];
            let e = [v.eye[0] - p[0], v.eye[1] - p[1], v.eye[2] - p[2]];
            if !(n[0] * e[0] + n[1] * e[1] + n[2] * e[2] > 0.0) {
                continue;
            }
            let facing = dot(n, &v.back).abs();
            colour = colour.map(|c| c * (v.shade[3] + (1.0 - v.shade[3]) * facing));
        }
        if let Some(s) = sprite(&v, p, v.boundary_radius, colour) {
            t.draw(&v, &s, 1 + i as u32, false);
        }
    }
    // `vs_fluid` then `fs_fluid`.
    let first = 1 + boundary.positions.len() as u32;
    for (i, &p) in fluid.iter().enumerate() {
        let speed = speeds.map_or(0.0, |s| s[i]);
        if let Some(s) = sprite(&v, p, v.radius, colormap(&v, speed)) {
            t.draw(&v, &s, first + i as u32, true);
        }
    }
    Ok(Raster {
        image: Image {
            width,
            height,
            rgba: t.rgba,
        },
        ids: t.ids,
    })
}

/// The frame [`crate::Renderer::render`] returns, computed on the CPU.
pub fn render(
    settings: &Settings,
    camera: &Camera,
    boundary: Boundary<'_>,
    fluid: &[[f32; 3]],
    speeds: Option<&[f32]>,
) -> Result<Image, RenderError> {
    let raster = rasterise(settings, camera, boundary, fluid, speeds)?;
    Ok(raster.image.downsample(settings.supersample))
}
