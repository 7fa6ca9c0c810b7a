// CConv backward: grad_kernel[t,o] = Σ_i Col_i[t]·G'_i[o] (the GEMM Colᵀ·G'), one
// invocation per kernel entry (t, o) and one dispatch per chunk of output points whose
// columns cconv_columns.wgsl just filled. Each invocation continues its running sum from
// the previous chunk, so the sum is one sequential chain in ascending i, whatever the
// chunking: no atomics, no partial buffers, same bits as cconv_grad_kernel_cpu's order.
//!include index

struct Params {
    row0: u32,    // first output point of this chunk
    rows: u32,
    col_len: u32, // L
    cout: u32,
    first: u32,   // 1: start from 0 (first chunk)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> columns: array<f32>;
@group(0) @binding(2) var<storage, read> g_scaled: array<f32>;
@group(0) @binding(3) var<storage, read_write> grad_kernel: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = flat_index(gid, nwg);
    if (id >= P.col_len * P.cout) { return; }
    let t = id / P.cout;
    let o = id % P.cout;
    var acc = 0.0;
    if (P.first == 0u) { acc = grad_kernel[id]; }
    for (var i = 0u; i < P.rows; i++) {
        acc = acc + columns[i * P.col_len + t] * g_scaled[(P.row0 + i) * P.cout + o];
    }
    grad_kernel[id] = acc;
}
