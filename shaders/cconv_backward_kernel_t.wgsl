// CConv backward, the kernel gradient from the transposed columns T (those the feature
// gradient fills): grad_kernel[s,c,o] = Σ_j f_j[c]·T_j[s·C_out + o]. It runs
// cconv_backward_kernel.wgsl with T as its columns and the features as its G', giving
// [cells·C_out, C_in]; these two entry points prepare its G' and put its result in the
// kernel's layout. CPU twin: cconv_grad_kernel_transposed_cpu.
//!include index

struct Params {
    n: u32,        // features: input points; layout: kernel entries
    cin: u32,
    cout: u32,
    stride: u32,   // features: the view's row stride
    offset: u32,   // features: the view's first channel
    relu: u32,     // features: 1 takes max(f, 0), as the forward's fill read them
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

// dst[j·C_in + c] = f_j[c] (after ReLU when the forward applied it), contiguous.
@compute @workgroup_size(64)
fn features(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat_index(gid, nwg);
    if (e >= P.n * P.cin) { return; }
    let j = e / P.cin;
    var v = src[j * P.stride + P.offset + e % P.cin];
    if (P.relu != 0u) { v = max(v, 0.0); }
    dst[e] = v;
}

// dst[(s·C_in + c)·C_out + o] = src[(s·C_out + o)·C_in + c].
@compute @workgroup_size(64)
fn to_kernel(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat_index(gid, nwg);
    if (e >= P.n) { return; }
    let o = e % P.cout;
    let c = (e / P.cout) % P.cin;
    let s = e / (P.cout * P.cin);
    dst[e] = src[(s * P.cout + o) * P.cin + c];
}
