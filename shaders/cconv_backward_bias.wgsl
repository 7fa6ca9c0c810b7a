// CConv backward: grad_bias[o] = Σ_i G[i,o] in a fixed order, no atomics: `partial` sums
// a chunk of CHUNK points per (chunk, o) sequentially, `total` sums the chunk sums in
// ascending chunk order. CPU twin: cconv_grad_bias_cpu (same order, same bits).
//!include index

const CHUNK: u32 = 256u; // = BIAS_CHUNK on the host

struct Params {
    n_out: u32,
    cout: u32,
    chunks: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
// `partial` reads G and writes the chunk sums; `total` reads those and writes grad_bias.
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

@compute @workgroup_size(64)
fn partial(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = flat_index(gid, nwg);
    if (id >= P.chunks * P.cout) { return; }
    let b = id / P.cout;
    let o = id % P.cout;
    var acc = 0.0;
    for (var i = b * CHUNK; i < min(b * CHUNK + CHUNK, P.n_out); i++) {
        acc = acc + src[i * P.cout + o];
    }
    dst[id] = acc;
}

@compute @workgroup_size(64)
fn total(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = flat_index(gid, nwg);
    if (o >= P.cout) { return; }
    var acc = 0.0;
    for (var b = 0u; b < P.chunks; b++) { acc = acc + src[b * P.cout + o]; }
    dst[o] = acc;
}
