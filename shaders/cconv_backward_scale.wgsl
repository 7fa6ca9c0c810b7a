// CConv backward, step 1 (docs/design/cconv.md, "Backward"): G'_i = G_i/ψ_i when
// normalising (ψ ≠ 0), else G_i, one invocation per output point. ψ is summed exactly as
// the column fill sums it: window importances in CSR order from 0, else the neighbour
// count. No gradient flows through ψ or the window (Open3D's backward treats them as
// constants).
//!include index

struct Params {
    n_out: u32,
    cout: u32,
    flags: u32,   // 1 window, 4 normalize
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> geom: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> row_splits: array<u32>;
@group(0) @binding(3) var<storage, read> upstream: array<f32>;
@group(0) @binding(4) var<storage, read_write> g_scaled: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n_out) { return; }
    let begin = row_splits[i];
    let end = row_splits[i + 1u];
    var psi = f32(end - begin);
    if ((P.flags & 1u) != 0u) {
        psi = 0.0;
        for (var nb = begin; nb < end; nb++) { psi = psi + geom[nb].w; }
    }
    let scale = (P.flags & 4u) != 0u && psi != 0.0;
    for (var o = 0u; o < P.cout; o++) {
        let g = upstream[i * P.cout + o];
        g_scaled[i * P.cout + o] = select(g, g / psi, scale);
    }
}
