// Position correction after the network (docs/design/cconv.md, "One network step", step 5):
//   Δx = h/128 (exact),  x_new = x* + Δx,  v_new = (x_new − x) / dt.
// `h` is the last layer's output, 3 channels per particle. Overwrites x and v.
//!include index

struct Params {
    dt: f32,
    n: u32,
}

@group(0) @binding(0) var<storage, read_write> x: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read_write> v: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> x_star: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> h: array<f32>;
@group(0) @binding(4) var<uniform> p: Params;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= p.n) { return; }
    let dx = vec3<f32>(h[3u * i], h[3u * i + 1u], h[3u * i + 2u]) * (1.0 / 128.0);
    let xn = x_star[i].xyz + dx;
    let vn = (xn - x[i].xyz) / p.dt;
    x[i] = vec4<f32>(xn, 0.0);
    v[i] = vec4<f32>(vn, 0.0);
}
