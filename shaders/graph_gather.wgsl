// Gather-add along CSR rows (receiver i, entries k with sender index[k]):
//   v = a[index[k], c] (A, flag 2) + b[i, c] (B, flag 4),  out[k, c] (= | +=) v.
// The edge MLP's first layer on [v_j, v_i, e_ij] is the GEMM of the edge part plus this
// gather of the node parts' GEMMs (sender part a, receiver part b); the segment sum's
// backward is this with B alone. One invocation per (i, c), the row's entries in order.
// CPU twin: gather_add_cpu (with the rows' ids as ib).
//!include index

struct Params {
    rows: u32,
    cols: u32,
    a_stride: u32,
    a_offset: u32,
    b_stride: u32,
    b_offset: u32,
    out_stride: u32,
    out_offset: u32,
    flags: u32, // 1 accumulate, 2 a, 4 b
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> row_splits: array<u32>;
@group(0) @binding(4) var<storage, read> index: array<u32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = flat_index(gid, nwg);
    if (id >= P.rows * P.cols) { return; }
    let i = id / P.cols;
    let c = id % P.cols;
    let use_a = (P.flags & 2u) != 0u;
    let use_b = (P.flags & 4u) != 0u;
    var bv = 0.0;
    if (use_b) { bv = b[i * P.b_stride + P.b_offset + c]; }
    for (var k = row_splits[i]; k < row_splits[i + 1u]; k++) {
        var v = 0.0;
        if (use_a) {
            v = a[index[k] * P.a_stride + P.a_offset + c];
            if (use_b) { v = v + bv; }
        } else {
            v = bv;
        }
        let o = k * P.out_stride + P.out_offset + c;
        if ((P.flags & 1u) != 0u) { v = out[o] + v; }
        out[o] = v;
    }
}
