// Input of the CFL step (cfl_time_step): |v_i + a_i h|^2 with the non-pressure
// accelerations and the step size before the update; sph_reduce (modes 1, 2) takes the max.
//!include sph_common

@group(0) @binding(1) var<storage, read> v: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> accel: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> state: array<f32>;
@group(0) @binding(4) var<storage, read_write> speed2: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let vel = v[i].xyz + accel[i].xyz * state[STATE_H];
    speed2[i] = dot(vel, vel);
}
