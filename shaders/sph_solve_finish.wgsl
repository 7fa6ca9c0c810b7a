// End of a solve, after sph_pressure_accel of the final pressures: v += h a, then the
// fields are stored step-size independent for the next step's warm start.
//   mode 0, divergence_solve_finish: alpha *= h, p_v *= h.
//   mode 1, pressure_solve_finish:   p *= h^2.
//!include sph_common

@group(0) @binding(1) var<storage, read> pressure_accel: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> state: array<f32>;
@group(0) @binding(3) var<storage, read_write> v: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> p_rho2: array<f32>;
@group(0) @binding(5) var<storage, read_write> factor: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let h = state[STATE_H];
    v[i] = vec4<f32>(v[i].xyz + h * pressure_accel[i].xyz, 0.0);
    if (P.mode == 0u) {
        factor[i] *= h;
        p_rho2[i] *= h;
    } else {
        p_rho2[i] *= state[STATE_H2];
    }
}
