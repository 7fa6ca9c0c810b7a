// Interpolation of continuous filter coordinates u (docs/design/cconv.md, "Interpolation"),
// shared by the column fill and the gather. `interp`: 0 linear, 1 linear_border, 2
// nearest_neighbor; `kx` is (K_w, K_h, K_d). Mirrors crates/nn/src/cconv/mapping.rs.

struct Trilinear {
    i0: vec3<i32>,
    i1: vec3<i32>,
    fr: vec3<f32>,
}

struct Corner {
    s: u32,   // flat cell (iz·K_h + iy)·K_w + ix
    w: f32,
}

// Round half away from zero (roundf); WGSL round() is half-to-even.
fn round_half_away(v: f32) -> f32 {
    let t = trunc(v);
    return select(t, t + sign(v), abs(v - t) >= 0.5);
}

// The one cell of nearest_neighbor.
fn nearest_cell(u: vec3<f32>, kx: vec3<u32>) -> u32 {
    let km = vec3<i32>(kx) - 1;
    let ix = clamp(i32(round_half_away(u.x)), 0, km.x);
    let iy = clamp(i32(round_half_away(u.y)), 0, km.y);
    let iz = clamp(i32(round_half_away(u.z)), 0, km.z);
    return (u32(iz) * kx.y + u32(iy)) * kx.x + u32(ix);
}

fn trilinear(u: vec3<f32>, border: bool, kx: vec3<u32>) -> Trilinear {
    var t: Trilinear;
    for (var a = 0u; a < 3u; a++) {
        let km = i32(kx[a]) - 1;
        if (border) {
            let fl = floor(u[a]);
            t.i0[a] = i32(fl);
            t.i1[a] = t.i0[a] + 1;
            t.fr[a] = u[a] - fl;
        } else {
            // i32() truncates toward zero, like the op's int cast.
            t.i0[a] = clamp(i32(u[a]), 0, km);
            t.i1[a] = clamp(t.i0[a] + 1, 0, km);
            t.fr[a] = clamp(u[a] - f32(t.i0[a]), 0.0, 1.0);
        }
    }
    return t;
}

// Corner k = 0..7 (bit 0: x, bit 1: y, bit 2: z); weights multiplied left to right.
// linear_border gives corners outside the kernel weight 0 at cell 0.
fn trilinear_corner(t: Trilinear, k: u32, border: bool, kx: vec3<u32>) -> Corner {
    let bx = (k & 1u) != 0u;
    let by = (k & 2u) != 0u;
    let bz = (k & 4u) != 0u;
    let ix = select(t.i0.x, t.i1.x, bx);
    let iy = select(t.i0.y, t.i1.y, by);
    let iz = select(t.i0.z, t.i1.z, bz);
    var c: Corner;
    c.w = (select(1.0 - t.fr.x, t.fr.x, bx) * select(1.0 - t.fr.y, t.fr.y, by)) * select(1.0 - t.fr.z, t.fr.z, bz);
    c.s = (u32(iz) * kx.y + u32(iy)) * kx.x + u32(ix);
    if (border) {
        let inside = all(vec3<i32>(ix, iy, iz) >= vec3<i32>(0)) && all(vec3<i32>(ix, iy, iz) < vec3<i32>(kx));
        if (!inside) { c.w = 0.0; c.s = 0u; }
    }
    return c;
}
