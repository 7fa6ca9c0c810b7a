// DMCF's antisymmetric CConv (docs/design/dmcf.md, "ASCC layer"): the per-point stages
// around its two ordinary CConvs. S_i = Σ_j a_ij W(x_j − x_i) is a [C_in, C_out] matrix per
// point, row i of S [N, C_in·C_out] (entry c·C_out + o), the CConv of a ones feature with W
// read as [cells, 1, C_in·C_out]. One invocation per element written; bindings a and b
// are read, dst is written; every sum runs in ascending channel order from 0, then is
// added to dst once. CPU twins: crates/nn/src/cpu/ascc.rs.
//   combine:       dst[i,o] += Σ_c f_i[c]·S_i[c,o]      (dst: the output view, holding the
//                                                          conv Σ_j a_ij W(d_ij)ᵀ f_j; a = f, b = S)
//   outer:         dst[i, c·C_out + o] = f_i[c]·g_i[o]  (the sums' upstream; a = f, b = G)
//   grad_features: dst[i,c] += Σ_o S_i[c,o]·g_i[o]      (dst: the conv's feature gradient;
//                                                          a = S, b = G)
// f is a strided view (f_stride, f_offset), with ReLU where `relu` is set (the network's
// ASCC reads relu(u)); G = ∂L/∂out is [N, C_out] contiguous.
//!include index

struct Params {
    n: u32,
    cin: u32,
    cout: u32,
    relu: u32,
    f_stride: u32,
    f_offset: u32,
    d_stride: u32,   // combine: the output view
    d_offset: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> dst: array<f32>;

fn feature(i: u32, c: u32) -> f32 {
    let v = a[i * P.f_stride + P.f_offset + c];
    return select(v, max(v, 0.0), P.relu != 0u);
}

@compute @workgroup_size(64)
fn combine(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat_index(gid, nwg);
    if (e >= P.n * P.cout) { return; }
    let i = e / P.cout;
    let o = e % P.cout;
    let m = P.cin * P.cout;
    var acc = 0.0;
    for (var c = 0u; c < P.cin; c++) {
        acc = acc + feature(i, c) * b[i * m + c * P.cout + o];
    }
    let d = i * P.d_stride + P.d_offset + o;
    dst[d] = dst[d] + acc;
}

@compute @workgroup_size(64)
fn outer(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat_index(gid, nwg);
    let m = P.cin * P.cout;
    if (e >= P.n * m) { return; }
    let i = e / m;
    let c = (e % m) / P.cout;
    let o = e % P.cout;
    dst[e] = feature(i, c) * b[i * P.cout + o];
}

@compute @workgroup_size(64)
fn grad_features(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat_index(gid, nwg);
    if (e >= P.n * P.cin) { return; }
    let i = e / P.cin;
    let c = e % P.cin;
    let m = P.cin * P.cout;
    var acc = 0.0;
    for (var o = 0u; o < P.cout; o++) {
        acc = acc + a[i * m + c * P.cout + o] * b[i * P.cout + o];
    }
    dst[e] = dst[e] + acc;
}
