// CConv neighbour geometry (docs/design/cconv.md, "The layer's sum", "Coordinate mappings",
// "Window and normalisation"), once per CSR entry: for output point i and neighbour j, the
// continuous filter coordinates u of x_j − y_i (input minus output) and the window
// importance a_ij (poly6, or with PEAK the peak window of DMCF's antisymmetric conv),
// stored as vec4(u, a). Every layer that shares the positions, the lists
// and the mapping reads it, so the mapping (sqrt, atan, divisions) runs once per step
// rather than once per layer and channel group. Mirrors crates/nn/src/cconv/mapping.rs.
//!include index

struct Params {
    n_out: u32,
    kw: u32,
    kh: u32,
    kd: u32,
    mapping: u32,     // 0 volume preserving, 1 radial, 2 identity
    flags: u32,       // 1 window, 2 align_corners
    inv_e: f32,       // fl(1/extent)
    scale2: f32,      // fl(2·inv_e)
    rr: f32,          // fl(r·r), r = fl(0.5·extent)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    offset: vec3<f32>,
    _pad3: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> inp_pos: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> out_pos: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> row_splits: array<u32>;
@group(0) @binding(4) var<storage, read> nbr_index: array<u32>;
@group(0) @binding(5) var<storage, read_write> geom: array<vec4<f32>>;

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

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n_out) { return; }
    let y = out_pos[i].xyz;
    for (var nb = row_splits[i]; nb < row_splits[i + 1u]; nb++) {
        let x = inp_pos[nbr_index[nb]].xyz;
        let d = vec3<f32>(x.x - y.x, x.y - y.y, x.z - y.z);
        var imp = 1.0;
        if ((P.flags & 1u) != 0u) {
            let delta = (d.x * d.x + d.y * d.y) + d.z * d.z;
//!if PEAK
            // DMCF's peak window (1 − √q)², unclamped, in the reference's order.
            let q = delta / P.rr;
            imp = (1.0 - 2.0 * sqrt(q)) + q;
//!else
            let t = 1.0 - delta / P.rr;
            imp = clamp((t * t) * t, 0.0, 1.0);
//!endif
        }
        let p = map_to_cube(d);
        let u = vec3<f32>(filter_coordinate(p.x, P.kw, P.offset.x),
                          filter_coordinate(p.y, P.kh, P.offset.y),
                          filter_coordinate(p.z, P.kd, P.offset.z));
        geom[nb] = vec4<f32>(u, imp);
    }
}
