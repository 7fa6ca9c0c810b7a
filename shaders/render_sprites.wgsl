// Particles as point sprites: one instanced screen-aligned quad per particle (a 4-vertex
// triangle strip), shaded as a sphere impostor with depth. Two draws share this module:
// the boundary first (`vs_boundary`/`fs_boundary`: small flat discs, faint), then the fluid
// (`vs_fluid`/`fs_fluid`: lit spheres coloured by speed). The CPU twin is
// `crates/render/src/cpu.rs`, operation for operation; every constant is in `View`, which
// the host fills once for both (`lf_render::ViewUniform`).
//
// Coverage: a pixel belongs to a sprite when its centre is inside the sprite's disc
// (`r2 <= 1`, tested in the fragment stage); the quad is one pixel wider than the disc on
// every side, so the rasteriser's edge rule never decides coverage.
// Depth: linear, (distance along the view axis − near) / (far − near), of the sphere's
// surface at the pixel; tested `less` against a cleared 1.0, so of equal depths the
// earlier particle keeps the pixel.

struct View {
    eye: vec4<f32>,
    // The camera's basis in world space: right, up and back (from the target to the eye).
    right: vec4<f32>,
    up: vec4<f32>,
    back: vec4<f32>,
    // Unit vector towards the light and the Blinn half vector, in view space (x right,
    // y up, z towards the eye).
    light: vec4<f32>,
    half_vec: vec4<f32>,
    // Fluid: ambient, diffuse, specular weights; w: the boundary's shade at grazing view.
    shade: vec4<f32>,
    boundary_colour: vec4<f32>,
    // The speed colormap: five stops at speeds 0, 1/4, 2/4, 3/4 and 1 of speed_max.
    stops: array<vec4<f32>, 5>,
    size: vec2<f32>,
    // Pixels per unit of x / depth: (height / 2) / tan(fov_y / 2).
    focal: f32,
    near: f32,
    far: f32,
    inv_range: f32,
    radius: f32,
    boundary_radius: f32,
    inv_speed_max: f32,
    has_speed: u32,
    has_normals: u32,
    pad: u32,
};

@group(0) @binding(0) var<uniform> view: View;
// Positions, one vec4 per particle (w unused): the simulator's own buffer binds here.
@group(0) @binding(1) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> speeds: array<f32>;
@group(0) @binding(3) var<storage, read> normals: array<vec4<f32>>;

struct Sprite {
    @builtin(position) clip: vec4<f32>,
    // Centre in pixels (x right, y down, the framebuffer's coordinates).
    @location(0) @interpolate(flat) centre: vec2<f32>,
    // 1 / radius in pixels.
    @location(1) @interpolate(flat) inv_r: f32,
    // Depth of the centre's front plane and the radius, both in depth units.
    @location(2) @interpolate(flat) depth: vec2<f32>,
    @location(3) @interpolate(flat) colour: vec3<f32>,
};

// A quad with no area: no fragments (a culled sprite).
fn culled() -> Sprite {
    var s: Sprite;
    s.clip = vec4<f32>(-2.0, -2.0, 0.5, 1.0);
    s.centre = vec2<f32>(0.0, 0.0);
    s.inv_r = 0.0;
    s.depth = vec2<f32>(1.0, 0.0);
    s.colour = vec3<f32>(0.0, 0.0, 0.0);
    return s;
}

// Corner `corner` (0..4 of the strip) of the quad of a sphere at `p` of `radius`; culled
// when any of the sphere is nearer than `near` or farther than `far`.
fn sprite(p: vec3<f32>, radius: f32, corner: u32, colour: vec3<f32>) -> Sprite {
    let d = p - view.eye.xyz;
    let x = d.x * view.right.x + d.y * view.right.y + d.z * view.right.z;
    let y = d.x * view.up.x + d.y * view.up.y + d.z * view.up.z;
    let w = -(d.x * view.back.x + d.y * view.back.y + d.z * view.back.z);
    if !(w - radius >= view.near && w + radius <= view.far) {
        return culled();
    }
    let inv_w = 1.0 / w;
    let cx = 0.5 * view.size.x + view.focal * x * inv_w;
    let cy = 0.5 * view.size.y - view.focal * y * inv_w;
    let r = view.focal * radius * inv_w;
    let sx = f32(corner & 1u) * 2.0 - 1.0;
    let sy = f32(corner >> 1u) * 2.0 - 1.0;
    let px = cx + sx * (r + 1.0);
    let py = cy + sy * (r + 1.0);
    var s: Sprite;
    s.clip = vec4<f32>(px * (2.0 / view.size.x) - 1.0, 1.0 - py * (2.0 / view.size.y), 0.5, 1.0);
    s.centre = vec2<f32>(cx, cy);
    s.inv_r = 1.0 / r;
    s.depth = vec2<f32>((w - view.near) * view.inv_range, radius * view.inv_range);
    s.colour = colour;
    return s;
}

// The colormap at speed `v`: piecewise linear between the five stops.
fn colormap(v: f32) -> vec3<f32> {
    let t = v * view.inv_speed_max;
    // NaN and negative speeds take the first stop.
    let u = select(0.0, min(t, 1.0), t > 0.0) * 4.0;
    let i = min(u32(u), 3u);
    let f = u - f32(i);
    let a = view.stops[i].xyz;
    let b = view.stops[i + 1u].xyz;
    return a + (b - a) * f;
}

@vertex
fn vs_fluid(@builtin(vertex_index) corner: u32, @builtin(instance_index) i: u32) -> Sprite {
    var v = 0.0;
    if view.has_speed != 0u {
        v = speeds[i];
    }
    return sprite(points[i].xyz, view.radius, corner, colormap(v));
}

@vertex
fn vs_boundary(@builtin(vertex_index) corner: u32, @builtin(instance_index) i: u32) -> Sprite {
    let p = points[i].xyz;
    var colour = view.boundary_colour.xyz;
    if view.has_normals != 0u {
        let n = normals[i].xyz;
        // Back-face culling: a wall point shows when its normal (into the fluid for the
        // container, out of an obstacle) faces the eye, so the near walls do not hide the
        // fluid.
        let e = view.eye.xyz - p;
        if !(n.x * e.x + n.y * e.y + n.z * e.z > 0.0) {
            return culled();
        }
        let facing = abs(n.x * view.back.x + n.y * view.back.y + n.z * view.back.z);
        colour = colour * (view.shade.w + (1.0 - view.shade.w) * facing);
    }
    return sprite(p, view.boundary_radius, corner, colour);
}

struct Shaded {
    @location(0) colour: vec4<f32>,
    @builtin(frag_depth) depth: f32,
};

@fragment
fn fs_fluid(s: Sprite) -> Shaded {
    let qx = (s.clip.x - s.centre.x) * s.inv_r;
    let qy = (s.clip.y - s.centre.y) * s.inv_r;
    let r2 = qx * qx + qy * qy;
    if r2 > 1.0 {
        discard;
    }
    let nz = sqrt(1.0 - r2);
    // View-space normal of the sphere: pixel y grows down, view y up.
    let nx = qx;
    let ny = -qy;
    let l = view.light;
    let h = view.half_vec;
    let diffuse = max(nx * l.x + ny * l.y + nz * l.z, 0.0);
    let s1 = max(nx * h.x + ny * h.y + nz * h.z, 0.0);
    let s2 = s1 * s1;
    let s4 = s2 * s2;
    let s8 = s4 * s4;
    let s16 = s8 * s8;
    let s32 = s16 * s16;
    let lit = view.shade.x + view.shade.y * diffuse;
    let c = s.colour * lit + vec3<f32>(view.shade.z * s32);
    var out: Shaded;
    out.colour = vec4<f32>(c, 1.0);
    out.depth = s.depth.x - s.depth.y * nz;
    return out;
}

@fragment
fn fs_boundary(s: Sprite) -> Shaded {
    let qx = (s.clip.x - s.centre.x) * s.inv_r;
    let qy = (s.clip.y - s.centre.y) * s.inv_r;
    let r2 = qx * qx + qy * qy;
    if r2 > 1.0 {
        discard;
    }
    let nz = sqrt(1.0 - r2);
    var out: Shaded;
    out.colour = vec4<f32>(s.colour, 1.0);
    out.depth = s.depth.x - s.depth.y * nz;
    return out;
}
