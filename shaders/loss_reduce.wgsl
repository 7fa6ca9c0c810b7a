// One level of the loss's fixed-order sum: invocation c sums src[c·chunk ..][..chunk]
// sequentially in f32 ascending, so the loop in one invocation stays bounded (lavapipe
// cuts very long loops short). The host repeats levels until one value is left; the last
// level divides by N (torch's mean = sum / N). No atomics, no barriers, same bits every
// run. CPU twin: loss::chunked_sum_cpu.
//!include index

struct Params {
    len: u32,     // entries of src
    chunk: u32,
    count: u32,   // N, the divisor of the final level
    flags: u32,   // 1: final level (dst[0] = sum / N)
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let c = flat_index(gid, nwg);
    let start = c * P.chunk;
    if (start >= P.len) { return; }
    let end = min(start + P.chunk, P.len);
    var acc = 0.0;
    for (var i = start; i < end; i++) {
        acc = acc + src[i];
    }
    if ((P.flags & 1u) != 0u) {
        acc = acc / f32(P.count);
    }
    dst[c] = acc;
}
