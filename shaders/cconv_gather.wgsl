// CConv by "transform, then gather" (the same sum as docs/design/cconv.md, "The layer's
// sum", in another order):
//   G_j[s, o] = Σ_c f_j[c]·W[s, c, o]            (a GEMM over the input points, done before)
//   out_i[o]  = (Σ_{j∈N(i)} Σ_k w_k·(a_ij·G_j[s_k, o])) [/ψ_i] + bias[o]  [then += / residual]
// One invocation per output point and GQ·4 output channels of the current output chunk
// (GQ vec4 groups sharing each neighbour's index, geometry and weights; the host sets GQ
// and unrolls the groups). It walks the point's CSR neighbours in order with their
// precomputed geometry (u, a_ij).
// Cheaper than filling columns when C_out is small against C_in and the inputs are no
// more numerous than the outputs (the paper's fluid convs 1–3).
//!include index
//!include cconv_interp

struct Params {
    rows: u32,        // output points
    oc4: u32,         // vec4 channel groups per G cell in this chunk
    o0: u32,          // first output channel of this chunk
    n: u32,           // C_out
    cells: u32,
    kw: u32,
    kh: u32,
    kd: u32,
    interp: u32,      // 0 linear, 1 linear_border, 2 nearest_neighbor
    flags: u32,       // 1 window, 2 accumulate, 4 residual, 8 normalize
    out_stride: u32,
    out_offset: u32,
    res_stride: u32,
    res_offset: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
//!if TEXELS
@group(0) @binding(1) var geom_tex: texture_storage_2d<rgba32float, read>;
fn geom_at(i: u32) -> vec4<f32> { return textureLoad(geom_tex, vec2<u32>(i & 1023u, i >> 10u)); }
//!else
@group(0) @binding(1) var<storage, read> geom: array<vec4<f32>>;
fn geom_at(i: u32) -> vec4<f32> { return geom[i]; }
//!endif
@group(0) @binding(2) var<storage, read> row_splits: array<u32>;
@group(0) @binding(3) var<storage, read> nbr_index: array<u32>;
//!if TEXELS
@group(0) @binding(4) var g_tex: texture_storage_2d<rgba32float, read>;
fn g_at(i: u32) -> vec4<f32> { return textureLoad(g_tex, vec2<u32>(i & 1023u, i >> 10u)); }
//!else
@group(0) @binding(4) var<storage, read> g: array<vec4<f32>>;   // [N_in, cells, oc4]
fn g_at(i: u32) -> vec4<f32> { return g[i]; }
//!endif
@group(0) @binding(5) var<storage, read> bias: array<f32>;
@group(0) @binding(6) var<storage, read_write> out: array<f32>;
@group(0) @binding(7) var<storage, read> residual: array<f32>;

const GQ: u32 = {{GQ}}u;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = flat_index(gid, nwg);
    let groups = P.oc4 / GQ;
    let i = id / groups;
    let q = (id % groups) * GQ;
    if (i >= P.rows) { return; }
    let kx = vec3<u32>(P.kw, P.kh, P.kd);
    let border = P.interp == 1u;
    let begin = row_splits[i];
    let end = row_splits[i + 1u];
{{ACC_INIT}}
    var psum = 0.0;
    for (var nb = begin; nb < end; nb++) {
        let gm = geom_at(nb);
        let a = gm.w;
        psum = psum + a;
        let base = nbr_index[nb] * P.cells * P.oc4 + q;
        if (P.interp == 2u) {
            let cb = base + nearest_cell(gm.xyz, kx) * P.oc4;
{{ACC_NEAREST}}
            continue;
        }
        let t = trilinear(gm.xyz, border, kx);
        for (var k = 0u; k < 8u; k++) {
            let c = trilinear_corner(t, k, border, kx);
            let cb = base + c.s * P.oc4;
{{ACC_LINEAR}}
        }
    }
    var psi = 1.0;
    let divide = (P.flags & 8u) != 0u;
    if (divide) { psi = select(f32(end - begin), psum, (P.flags & 1u) != 0u); }
{{STORE}}
}

fn store(i: u32, q: u32, acc: vec4<f32>, psi: f32, divide: bool) {
    for (var e = 0u; e < 4u; e++) {
        let col = P.o0 + q * 4u + e;
        if (col >= P.n) { break; }
        var v = acc[e];
        if (divide && psi != 0.0) { v = v / psi; }
        v = v + bias[col];
        let idx = i * P.out_stride + P.out_offset + col;
        if ((P.flags & 2u) != 0u) { v = out[idx] + v; }
        if ((P.flags & 4u) != 0u) { v = v + residual[i * P.res_stride + P.res_offset + col]; }
        out[idx] = v;
    }
}
