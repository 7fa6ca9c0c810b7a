// Segment sum over CSR rows (the aggregation of a graph network's messages per receiver):
//   out[i, c] (= | +=) Σ_{k ∈ [row_splits[i], row_splits[i+1])} x[perm?(k), c],
// one invocation per (i, c), each sum from 0 in ascending k, then added to out when
// accumulating. With PERM (flag 2) row k of x is perm[k]: over a transposed CSR (pair
// indices) this sums the edges that name a node as their sender. No atomics: the order
// is the lists' order, so the bits are the same every run. CPU twin: segment_sum_cpu.
//!include index

struct Params {
    rows: u32,
    cols: u32,
    x_stride: u32,
    x_offset: u32,
    out_stride: u32,
    out_offset: u32,
    flags: u32, // 1 accumulate, 2 perm
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> row_splits: array<u32>;
@group(0) @binding(3) var<storage, read> perm: array<u32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = flat_index(gid, nwg);
    if (id >= P.rows * P.cols) { return; }
    let i = id / P.cols;
    let c = id % P.cols;
    let use_perm = (P.flags & 2u) != 0u;
    var acc = 0.0;
    for (var k = row_splits[i]; k < row_splits[i + 1u]; k++) {
        var e = k;
        if (use_perm) { e = perm[k]; }
        acc = acc + x[e * P.x_stride + P.x_offset + c];
    }
    let o = i * P.out_stride + P.out_offset + c;
    if ((P.flags & 1u) != 0u) { acc = out[o] + acc; }
    out[o] = acc;
}
