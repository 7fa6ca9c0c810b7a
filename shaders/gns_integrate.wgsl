// GNS's semi-implicit step in frame units (LagrangeBench's integrate_fn), one invocation
// per fluid node: a = acc_mean + acc·acc_std, v' = (x_t − x_{t−1}) + a, x' = x_t + v',
// written over the ring's oldest slot (head) and into the nodes' current positions.
// CPU twin: gns::cpu::integrate.
//!include index

struct Params {
    n: u32,
    n_fluid: u32,
    history: u32,
    head: u32,
    acc_mean: vec4<f32>,
    acc_std: vec4<f32>,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> acc: array<f32>;
@group(0) @binding(2) var<storage, read_write> frames: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> nodes: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n_fluid) { return; }
    let slots = P.history + 1u;
    let x = frames[((P.head + P.history) % slots) * P.n + i].xyz;
    let xp = frames[((P.head + P.history - 1u) % slots) * P.n + i].xyz;
    var next = vec3<f32>(0.0);
    for (var k = 0u; k < 3u; k++) {
        let a = P.acc_mean[k] + acc[3u * i + k] * P.acc_std[k];
        let v = (x[k] - xp[k]) + a;
        next[k] = x[k] + v;
    }
    frames[P.head * P.n + i] = vec4<f32>(next, 0.0);
    nodes[i] = vec4<f32>(next, 0.0);
}
