// Explicit integration before the network (docs/design/cconv.md, "One network step", step
// 1), and the network's first input features F0 = [1, v*]:
//   v* = v + dt·g,   x* = x + (dt·(v* + v)) / 2   (torch's evaluation order).
//!include index

struct Params {
    gravity: vec3<f32>,
    dt: f32,
    n: u32,
}

@group(0) @binding(0) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> v: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> x_star: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> feat0: array<vec4<f32>>;
@group(0) @binding(4) var<uniform> p: Params;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= p.n) { return; }
    let vi = v[i].xyz;
    let vs = vi + p.dt * p.gravity;
    let xs = x[i].xyz + (p.dt * (vs + vi)) / 2.0;
    x_star[i] = vec4<f32>(xs, 0.0);
    feat0[i] = vec4<f32>(1.0, vs);
}
