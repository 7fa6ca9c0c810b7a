// The explicit position arithmetic of the unroll, one step backwards (docs/design/cconv.md,
// "Gradient through the unroll"). Step k starts from the state (x_{k−1}, v_{k−1}):
// v*_k = v_{k−1} + dt·g, x*_k = x_{k−1} + (dt·(v*_k + v_{k−1}))/2, F0_k = [1, v*_k],
// x_k = x*_k + h3_k/128 and v_k = (x_k − x_{k−1})/dt. No gradient flows through the
// neighbour geometry or the counts. With, for state k, dx_state = ∂L/∂x_k holding v_k
// (which sums the later steps' loss gradients: Σ_{j≥k} g_j), dx_out = ∂L/∂x_k as step k's
// output (v_k's term added), step k's first features' gradient dF0_k and state k−1's own
// loss gradient g = g_{k−1}:
//   s = dt·(dx_out/2)                        (∂L/∂(v*_k + v_{k−1}), torch's order)
//   ∂L/∂v_{k−1} = (dF0_k[1..4] + s) + s      (through v*_k, then directly)
//   dx_state ← g + dx_state                  (x*_k carries x_{k−1} whole)
//   dx_out   ← dx_state + ∂L/∂v_{k−1} / dt
// and step k−1's last-layer upstream dh3 = dx_out · (1/128). Both start at g_N for the
// last state (v_N unused). For the paper's two steps this is its torch order exactly.
// CPU twin: chain::unroll_cpu.
//!include index

struct Params {
    n: u32,
    dt: f32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> g: array<f32>;              // [n, 3]
@group(0) @binding(2) var<storage, read_write> dx_state: array<f32>; // [n, 3]
@group(0) @binding(3) var<storage, read_write> dx_out: array<f32>;   // [n, 3]
@group(0) @binding(4) var<storage, read> df0: array<f32>;            // [n, 4]
@group(0) @binding(5) var<storage, read_write> dh3: array<f32>;      // [n, 3]

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = flat_index(gid, nwg);
    if (id >= 3u * P.n) { return; }
    let i = id / 3u;
    let a = id % 3u;
    let s = P.dt * (dx_out[id] / 2.0);
    let dv = (df0[4u * i + 1u + a] + s) + s;
    let dx = g[id] + dx_state[id];
    let out = dx + dv / P.dt;
    dx_state[id] = dx;
    dx_out[id] = out;
    dh3[id] = out * (1.0 / 128.0);
}
