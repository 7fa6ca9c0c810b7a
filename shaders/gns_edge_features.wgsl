// GNS edge inputs, one invocation per receiver i over its CSR row (senders j = index[k]):
//   d = (x_i − x_j) / r (SENDER_MINUS_RECEIVER, flag 1: (x_j − x_i) / r),  [d, ‖d‖],
// x the newest frame's positions. CPU twin: gns::cpu::features_cpu.
//!include index

struct Params {
    n: u32,
    flags: u32,
    radius: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> row_splits: array<u32>;
@group(0) @binding(3) var<storage, read> index: array<u32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let xi = x[i].xyz;
    for (var k = row_splits[i]; k < row_splits[i + 1u]; k++) {
        let xj = x[index[k]].xyz;
        var d = (xi - xj) / P.radius;
        if ((P.flags & 1u) != 0u) { d = (xj - xi) / P.radius; }
        out[4u * k] = d.x;
        out[4u * k + 1u] = d.y;
        out[4u * k + 2u] = d.z;
        out[4u * k + 3u] = sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
    }
}
