// CConv "columns" fill (docs/design/cconv.md, "Columns, then GEMM", step 1), one output
// point × one group of GW input channels per invocation. The invocation zeroes its slice of
// the column, then walks the point's CSR neighbours in order and accumulates
// Col_i[s_k·C_in + c] += w_k·(f_j[c]·a_ij). Every column entry has exactly one writer,
// summed in the reference order (neighbours, then k), so there are no atomics and the
// result is deterministic. The neighbour geometry (filter coordinates u and window a_ij per
// CSR entry) comes from cconv_geometry.wgsl; interpolation mirrors
// crates/nn/src/cconv/mapping.rs.
//!include index
//!include cconv_interp

const GW: u32 = {{GW}}u; // channels per invocation

struct Params {
    row0: u32,        // first output point of this chunk
    rows: u32,        // output points in this chunk
    cin: u32,
    n_groups: u32,    // ceil(cin / GW)
    feat_stride: u32,
    feat_offset: u32,
    col_len: u32,     // L = K_d·K_h·K_w·C_in
    kw: u32,
    kh: u32,
    kd: u32,
    interp: u32,      // 0 linear, 1 linear_border, 2 nearest_neighbor
    flags: u32,       // 1 window, 4 normalize (write ψ), 8 relu on features
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
// The private-column variants may read the geometry and the features as texels of a
// TexelRows (read-only storage textures); the sums are the same whichever.
//!if GEOM_TEXELS
@group(0) @binding(1) var geom_tex: texture_storage_2d<rgba32float, read>;
//!else
@group(0) @binding(1) var<storage, read> geom: array<vec4<f32>>;
//!endif
//!if FEAT_TEXELS
@group(0) @binding(2) var feat_tex: texture_storage_2d<rgba32float, read>;
//!else
@group(0) @binding(2) var<storage, read> inp_feat: array<f32>;
//!endif
@group(0) @binding(3) var<storage, read> row_splits: array<u32>;
@group(0) @binding(4) var<storage, read> nbr_index: array<u32>;
//!if PRIVATE
// Private columns (C_in % 4 == 0, at most 64 cells), from cconv/gpu.rs.
{{COL}}
//!else
// Scalar column access (any C_in).
@group(0) @binding(5) var<storage, read_write> columns: array<f32>;
var<private> f: vec4<f32>; // this neighbour's f_j[c]·a_ij, channels c0 + e
fn feat_load(fb: u32, nc: u32, relu: bool, imp: f32) {
    f = vec4<f32>(0.0);
    for (var e = 0u; e < nc; e++) {
        var v = inp_feat[fb + e];
        if (relu) { v = max(v, 0.0); }
        f[e] = v * imp;
    }
}
fn col_init(cbase: u32, cin: u32, nc: u32, kk: u32) {
    for (var s = 0u; s < kk; s++) {
        for (var e = 0u; e < nc; e++) { columns[cbase + s * cin + e] = 0.0; }
    }
}
fn col_add(cbase: u32, s: u32, cin: u32, nc: u32, w: f32) {
    let ci = cbase + s * cin;
    for (var e = 0u; e < nc; e++) { columns[ci + e] = columns[ci + e] + w * f[e]; }
}
fn col_finish(cbase: u32, cin: u32, nc: u32, kk: u32) {}
//!endif
@group(0) @binding(6) var<storage, read_write> psi: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = flat_index(gid, nwg);
    let i = id / P.n_groups;
    let g = id % P.n_groups;
    if (i >= P.rows) { return; }
    let gi = P.row0 + i;
    let c0 = g * GW;
    let nc = min(GW, P.cin - c0);
    let cin = P.cin;
    let kk = P.kw * P.kh * P.kd;
    let cbase = i * P.col_len + c0;

    col_init(cbase, cin, nc, kk);

    let begin = row_splits[gi];
    let end = row_splits[gi + 1u];
    let relu = (P.flags & 8u) != 0u;
    let kx = vec3<u32>(P.kw, P.kh, P.kd);
    var psum = 0.0;
    for (var nb = begin; nb < end; nb++) {
        let j = nbr_index[nb];
//!if GEOM_TEXELS
        let gm = textureLoad(geom_tex, vec2<u32>(nb & 1023u, nb >> 10u));
//!else
        let gm = geom[nb];
//!endif
        let u = gm.xyz;
        let imp = gm.w;
        psum = psum + imp;

        // f_j[c]·imp for this invocation's channels.
        feat_load(j * P.feat_stride + P.feat_offset + c0, nc, relu, imp);

        if (P.interp == 2u) {
            col_add(cbase, nearest_cell(u, kx), cin, nc, 1.0);
            continue;
        }
        let border = P.interp == 1u;
        let t = trilinear(u, border, kx);
        for (var k = 0u; k < 8u; k++) {
            let c = trilinear_corner(t, k, border, kx);
            // Coincident clamped corners are accumulated separately, as in the op.
            col_add(cbase, c.s, cin, nc, c.w);
        }
    }

    col_finish(cbase, cin, nc, kk);
    if ((P.flags & 4u) != 0u && g == 0u) {
        psi[i] = select(f32(end - begin), psum, (P.flags & 1u) != 0u);
    }
}
