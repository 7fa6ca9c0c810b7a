// Dense backward, parameter gradients for the loss Σ y·gy with y = relu?(x)·Wᵀ + b:
//   grad_W[o, c] = Σ_n gy[n, o]·relu?(x[n, c]),   grad_b[o] = Σ_n gy[n, o].
// One invocation per entry (o, c), c = in standing for the bias (x ≡ 1), and one dispatch
// per chunk of rows: each invocation continues its running sum from the previous chunk,
// so every sum is one sequential chain in ascending n whatever the chunking, while the
// loop inside one invocation stays bounded (lavapipe cuts very long loops short).
// No atomics, no barriers. CPU twin: dense_grad_params_cpu (same order, same bits).
//!include index

struct Params {
    row0: u32,   // first row of this chunk
    rows: u32,   // rows in this chunk (≤ the host's chunk)
    in_f: u32,
    out_f: u32,
    x_stride: u32,
    x_offset: u32,
    g_stride: u32,
    g_offset: u32,
    flags: u32,  // 1 relu on x, 2 first chunk (start from 0)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> gy: array<f32>;
@group(0) @binding(3) var<storage, read_write> grad_w: array<f32>;
@group(0) @binding(4) var<storage, read_write> grad_b: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = flat_index(gid, nwg);
    let w = P.in_f + 1u;
    if (id >= P.out_f * w) { return; }
    let o = id / w;
    let c = id % w;
    let is_bias = c == P.in_f;
    let relu = (P.flags & 1u) != 0u;
    var acc = 0.0;
    if ((P.flags & 2u) == 0u) {
        if (is_bias) { acc = grad_b[o]; } else { acc = grad_w[o * P.in_f + c]; }
    }
    if (is_bias) {
        for (var i = 0u; i < P.rows; i++) {
            acc = acc + gy[(P.row0 + i) * P.g_stride + P.g_offset + o];
        }
        grad_b[o] = acc;
    } else {
        for (var i = 0u; i < P.rows; i++) {
            let n = P.row0 + i;
            var xv = x[n * P.x_stride + P.x_offset + c];
            // relu(x) = 0 for x ≤ 0, as the forward's max(x, 0) for non-NaN x.
            if (relu && xv <= 0.0) { xv = 0.0; }
            acc = acc + gy[n * P.g_stride + P.g_offset + o] * xv;
        }
        grad_w[o * P.in_f + c] = acc;
    }
}
