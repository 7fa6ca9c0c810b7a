// In-place exclusive prefix sum of data[0..n] into data[0..=n] (total last), barrier-free:
// each invocation runs sequentially over a CHUNK of elements. `reduce` writes chunk sums,
// the host scans those the same way (recursively), and `downsweep` rescans each chunk
// starting from its scanned chunk sum. No workgroup barriers: lavapipe pays heavily for them.
//!include index

const CHUNK: u32 = 128u; // = scan::CHUNK on the host

struct ScanParams {
    n: u32,
    chunks: u32,
    has_offsets: u32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read_write> data: array<u32>;
@group(0) @binding(1) var<storage, read_write> sums: array<u32>;
@group(0) @binding(2) var<uniform> params: ScanParams;

@compute @workgroup_size(64)
fn reduce(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = flat_index(gid, nwg);
    if (t >= params.chunks) { return; }
    let start = t * CHUNK;
    let end = min(start + CHUNK, params.n);
    var acc = 0u;
    for (var k = start; k < end; k++) { acc += data[k]; }
    sums[t] = acc;
}

@compute @workgroup_size(64)
fn downsweep(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = flat_index(gid, nwg);
    if (t >= params.chunks) { return; }
    let start = t * CHUNK;
    let end = min(start + CHUNK, params.n);
    var acc = 0u;
    if (params.has_offsets != 0u) { acc = sums[t]; }
    for (var k = start; k < end; k++) {
        let x = data[k];
        data[k] = acc;
        acc += x;
    }
    if (t + 1u == params.chunks) { data[params.n] = acc; }
}
