// CConv "columns" fill (spec §5.4 step 1), one output point × one group of 4 input
// channels per invocation. The invocation zeroes its slice of the column, then walks the
// point's CSR neighbours in order and accumulates Col_i[s_k·C_in + c] += w_k·(f_j[c]·a_ij).
// Every column entry has exactly one writer, summed in the reference order (neighbours,
// then k), so there are no atomics and the result is deterministic.
// Geometry mirrors crates/nn/src/cconv/mapping.rs operation by operation.
//!include index

struct Params {
    row0: u32,        // first output point of this chunk
    rows: u32,        // output points in this chunk
    cin: u32,
    n_groups: u32,    // ceil(cin / 4)
    feat_stride: u32,
    feat_offset: u32,
    col_len: u32,     // L = K_d·K_h·K_w·C_in
    kw: u32,
    kh: u32,
    kd: u32,
    mapping: u32,     // 0 volume preserving, 1 radial, 2 identity
    interp: u32,      // 0 linear, 1 linear_border, 2 nearest_neighbor
    flags: u32,       // 1 window, 2 align_corners, 4 normalize (write ψ), 8 relu on features
    inv_e: f32,       // fl(1/extent)
    scale2: f32,      // fl(2·inv_e)
    rr: f32,          // fl(r·r), r = fl(0.5·extent)
    offset: vec3<f32>,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> inp_pos: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> inp_feat: array<f32>;
@group(0) @binding(3) var<storage, read> out_pos: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> row_splits: array<u32>;
@group(0) @binding(5) var<storage, read> nbr_index: array<u32>;
//COL_BEGIN scalar column access (any C_in); the vec4 variant (C_in % 4 == 0) replaces it
@group(0) @binding(6) var<storage, read_write> columns: array<f32>;
fn col_zero(ci: u32, nc: u32) {
    for (var e = 0u; e < nc; e++) { columns[ci + e] = 0.0; }
}
fn col_add(ci: u32, nc: u32, w: f32, f: vec4<f32>) {
    for (var e = 0u; e < nc; e++) { columns[ci + e] = columns[ci + e] + w * f[e]; }
}
//COL_END
@group(0) @binding(7) var<storage, read_write> psi: array<f32>;

const C4PI: f32 = 1.2732394933700562;

fn copysign(m: f32, s: f32) -> f32 {
    return bitcast<f32>((bitcast<u32>(m) & 0x7fffffffu) | (bitcast<u32>(s) & 0x80000000u));
}

// Stage A sphere → cylinder, stage B cylinder → cube, stage C ×0.5 (ε = 1e-12 as on CPU).
fn ball_to_cube_volume_preserving(p: vec3<f32>) -> vec3<f32> {
    var x = p.x; var y = p.y; var z = p.z;
    let sq = (x * x + y * y) + z * z;
    let n = sqrt(sq);
    if (sq < 1e-12) {
        x = 0.0; y = 0.0; z = 0.0;
    } else if ((1.25 * z) * z > x * x + y * y) {
        let s = sqrt((3.0 * n) / (n + abs(z)));
        x = x * s; y = y * s; z = copysign(n, z);
    } else {
        let s = n / sqrt(x * x + y * y);
        x = x * s; y = y * s; z = z * 1.5;
    }
    let sq2 = x * x + y * y;
    if (sq2 < 1e-12) {
        x = 0.0; y = 0.0;
    } else {
        let m = sqrt(sq2);
        if (abs(y) <= abs(x)) {
            let t = copysign(m, x);
            y = (t * C4PI) * atan(y / x);
            x = t;
        } else {
            let t = copysign(m, y);
            x = (t * C4PI) * atan(x / y);
            y = t;
        }
    }
    return vec3<f32>(0.5 * x, 0.5 * y, 0.5 * z);
}

fn ball_to_cube_radial(p: vec3<f32>) -> vec3<f32> {
    let r = sqrt(p.x * p.x + p.y * p.y + p.z * p.z);
    let m = max(max(abs(p.x), abs(p.y)), abs(p.z));
    if (m < 1e-8) { return vec3<f32>(0.0); }
    let g = (0.5 * r) / m;
    return vec3<f32>(p.x * g, p.y * g, p.z * g);
}

fn map_to_cube(d: vec3<f32>) -> vec3<f32> {
    if (P.mapping == 0u) { return ball_to_cube_volume_preserving(d * P.scale2); }
    if (P.mapping == 1u) { return ball_to_cube_radial(d * P.scale2); }
    return d * P.inv_e;
}

fn filter_coordinate(p: f32, k: u32, off: f32) -> f32 {
    if ((P.flags & 2u) != 0u) { return (p + 0.5) * f32(k - 1u); }
    var v = p * f32(k) + off + f32(k / 2u);
    if ((k & 1u) == 0u) { v = v - 0.5; }
    return v;
}

// Round half away from zero (roundf); WGSL round() is half-to-even.
fn round_half_away(v: f32) -> f32 {
    let t = trunc(v);
    return select(t, t + sign(v), abs(v - t) >= 0.5);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = flat_index(gid, nwg);
    let i = id / P.n_groups;
    let g = id % P.n_groups;
    if (i >= P.rows) { return; }
    let gi = P.row0 + i;
    let c0 = g * 4u;
    let nc = min(4u, P.cin - c0);
    let cin = P.cin;
    let kk = P.kw * P.kh * P.kd;
    let cbase = i * P.col_len + c0;

    for (var s = 0u; s < kk; s++) { col_zero(cbase + s * cin, nc); }

    let y = out_pos[gi].xyz;
    let begin = row_splits[gi];
    let end = row_splits[gi + 1u];
    let relu = (P.flags & 8u) != 0u;
    let kx = vec3<u32>(P.kw, P.kh, P.kd);
    var psum = 0.0;
    for (var nb = begin; nb < end; nb++) {
        let j = nbr_index[nb];
        let x = inp_pos[j].xyz;
        let d = vec3<f32>(x.x - y.x, x.y - y.y, x.z - y.z);
        var imp = 1.0;
        if ((P.flags & 1u) != 0u) {
            let delta = (d.x * d.x + d.y * d.y) + d.z * d.z;
            let t = 1.0 - delta / P.rr;
            imp = clamp((t * t) * t, 0.0, 1.0);
        }
        psum = psum + imp;

        let p = map_to_cube(d);
        let u = vec3<f32>(filter_coordinate(p.x, P.kw, P.offset.x),
                          filter_coordinate(p.y, P.kh, P.offset.y),
                          filter_coordinate(p.z, P.kd, P.offset.z));

        // f_j[c]·imp for this invocation's channels.
        var f = vec4<f32>(0.0);
        let fb = j * P.feat_stride + P.feat_offset + c0;
        for (var e = 0u; e < nc; e++) {
            var v = inp_feat[fb + e];
            if (relu) { v = max(v, 0.0); }
            f[e] = v * imp;
        }

        if (P.interp == 2u) {
            let km = vec3<i32>(kx) - 1;
            let ix = clamp(i32(round_half_away(u.x)), 0, km.x);
            let iy = clamp(i32(round_half_away(u.y)), 0, km.y);
            let iz = clamp(i32(round_half_away(u.z)), 0, km.z);
            let s = (u32(iz) * P.kh + u32(iy)) * P.kw + u32(ix);
            col_add(cbase + s * cin, nc, 1.0, f);
            continue;
        }

        var i0: vec3<i32>;
        var i1: vec3<i32>;
        var fr: vec3<f32>;
        let border = P.interp == 1u;
        for (var a = 0u; a < 3u; a++) {
            let km = i32(kx[a]) - 1;
            if (border) {
                let fl = floor(u[a]);
                i0[a] = i32(fl);
                i1[a] = i0[a] + 1;
                fr[a] = u[a] - fl;
            } else {
                // i32() truncates toward zero, like the op's int cast.
                i0[a] = clamp(i32(u[a]), 0, km);
                i1[a] = clamp(i0[a] + 1, 0, km);
                fr[a] = clamp(u[a] - f32(i0[a]), 0.0, 1.0);
            }
        }
        for (var k = 0u; k < 8u; k++) {
            let bx = (k & 1u) != 0u;
            let by = (k & 2u) != 0u;
            let bz = (k & 4u) != 0u;
            let ix = select(i0.x, i1.x, bx);
            let iy = select(i0.y, i1.y, by);
            let iz = select(i0.z, i1.z, bz);
            var w = (select(1.0 - fr.x, fr.x, bx) * select(1.0 - fr.y, fr.y, by)) * select(1.0 - fr.z, fr.z, bz);
            var s = (u32(iz) * P.kh + u32(iy)) * P.kw + u32(ix);
            if (border) {
                let inside = all(vec3<i32>(ix, iy, iz) >= vec3<i32>(0)) && all(vec3<i32>(ix, iy, iz) < vec3<i32>(kx));
                if (!inside) { w = 0.0; s = 0u; }
            }
            // Coincident clamped corners are accumulated separately, as in the op.
            col_add(cbase + s * cin, nc, w, f);
        }
    }

    if ((P.flags & 4u) != 0u && g == 0u) {
        psi[i] = select(f32(end - begin), psum, (P.flags & 1u) != 0u);
    }
}
