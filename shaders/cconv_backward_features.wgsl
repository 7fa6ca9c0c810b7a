// CConv backward w.r.t. the input features (spec §7.2, the adjoint of the forward):
// ∂L/∂f_j[c] = Σ_{i: j∈N(i)} a_ij · Σ_k w_k · Σ_o W[s_k,c,o]·G'_i[o].
// A gather, one invocation per (input point j, channel c), over j's inverted list
// (crates/grid/src/transpose.rs: ascending i, with the forward pair index nb to read the
// pair's geometry vec4(u, a) that cconv_geometry.wgsl computed along the forward lists).
// Every output has one writer and a fixed order: no atomics, same bits every run.
// Mirrors cconv_grad_inp_features_cpu.
//!include index
//!include cconv_interp

struct Params {
    n_in: u32,
    cin: u32,
    cout: u32,
    interp: u32,  // 0 linear, 1 linear_border, 2 nearest_neighbor
    kw: u32,
    kh: u32,
    kd: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> geom: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> t_splits: array<u32>;
@group(0) @binding(3) var<storage, read> t_query: array<u32>;
@group(0) @binding(4) var<storage, read> t_pair: array<u32>;
@group(0) @binding(5) var<storage, read> kernel: array<f32>;
@group(0) @binding(6) var<storage, read> g_scaled: array<f32>;
@group(0) @binding(7) var<storage, read_write> grad_feat: array<f32>;

// Σ_o W[s,c,o]·G'_i[o], ascending o.
fn wg_dot(s: u32, c: u32, i: u32) -> f32 {
    let wb = (s * P.cin + c) * P.cout;
    let gb = i * P.cout;
    var d = 0.0;
    for (var o = 0u; o < P.cout; o++) { d = d + kernel[wb + o] * g_scaled[gb + o]; }
    return d;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = flat_index(gid, nwg);
    if (id >= P.n_in * P.cin) { return; }
    let j = id / P.cin;
    let c = id % P.cin;
    let kx = vec3<u32>(P.kw, P.kh, P.kd);
    var acc = 0.0;
    for (var e = t_splits[j]; e < t_splits[j + 1u]; e++) {
        let i = t_query[e];
        let gm = geom[t_pair[e]];
        var s = 0.0;
        if (P.interp == 2u) {
            s = s + 1.0 * wg_dot(nearest_cell(gm.xyz, kx), c, i);
        } else {
            let border = P.interp == 1u;
            let t = trilinear(gm.xyz, border, kx);
            for (var k = 0u; k < 8u; k++) {
                let cr = trilinear_corner(t, k, border, kx);
                s = s + cr.w * wg_dot(cr.s, c, i);
            }
        }
        acc = acc + gm.w * s;
    }
    grad_feat[id] = acc;
}
