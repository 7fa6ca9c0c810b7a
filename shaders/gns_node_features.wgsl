// GNS node inputs (LagrangeBench's physical_feature_builder, f32), one invocation per node:
//   [(x_{t+1} − x_t − vel_mean) / vel_std for the H velocities, oldest first;
//    clip((x − lo) / r, −1, 1), clip((hi − x) / r, −1, 1);  embedding[type]],
// frames in a ring of H + 1 slots ([slot][n] vec4), frame t (0 = oldest) at slot
// (head + t) % (H + 1). Nodes below n_fluid are fluid (type 0), the rest the boundary
// (type 1, LagrangeBench's SOLID_WALL). CPU twin: gns::cpu::features_cpu.
//!include index

struct Params {
    n: u32,
    n_fluid: u32,
    history: u32,
    head: u32,
    width: u32,
    emb: u32,
    radius: f32,
    _pad: u32,
    vel_mean: vec4<f32>,
    vel_std: vec4<f32>,
    lo: vec4<f32>,
    hi: vec4<f32>,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> frames: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> embedding: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

fn frame(t: u32, i: u32) -> vec3<f32> {
    return frames[((P.head + t) % (P.history + 1u)) * P.n + i].xyz;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let base = i * P.width;
    for (var t = 0u; t < P.history; t++) {
        let v = frame(t + 1u, i) - frame(t, i);
        for (var k = 0u; k < 3u; k++) {
            out[base + 3u * t + k] = (v[k] - P.vel_mean[k]) / P.vel_std[k];
        }
    }
    let x = frame(P.history, i);
    let b = base + 3u * P.history;
    for (var k = 0u; k < 3u; k++) {
        out[b + k] = clamp((x[k] - P.lo[k]) / P.radius, -1.0, 1.0);
        out[b + 3u + k] = clamp((P.hi[k] - x[k]) / P.radius, -1.0, 1.0);
    }
    var ty = 0u;
    if (i >= P.n_fluid) { ty = 1u; }
    for (var k = 0u; k < P.emb; k++) {
        out[b + 6u + k] = embedding[ty * P.emb + k];
    }
}
