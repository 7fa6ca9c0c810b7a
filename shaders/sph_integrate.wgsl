// Symplectic Euler halves: mode 0, integrate_velocities (v += h a, the non-pressure
// accelerations); mode 1, integrate_positions (x += h v). dst is v or x, src a or v.
//!include sph_common

@group(0) @binding(1) var<storage, read> src: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> state: array<f32>;
@group(0) @binding(3) var<storage, read_write> dst: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    dst[i] = vec4<f32>(dst[i].xyz + state[STATE_H] * src[i].xyz, 0.0);
}
