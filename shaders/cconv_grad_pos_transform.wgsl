// CConv position gradients, stage 1a (docs/design/cconv.md, "Position gradients"): the
// upstream gradient pulled through the kernel once per output point,
//   U_i[s, c] = Σ_o W[s, c, o]·G_i[o]   (o ascending from 0),
// which the pairs stage's CACHED variant reads for H_e[s] = Σ_c f_j[c]·U_i[s, c]: C_in
// multiply-adds a cell of a pair instead of C_in·C_out. The sums are the ones the pairs
// stage forms itself, in its order, so either way gives the same v_e. Without
// normalisation only (ψ_i would scale G_i). One invocation per entry of U [N_out, cells,
// C_in]. Mirrors crates/nn/src/cpu/cconv_positions.rs (cconv_position_transform_cpu).
//!include index

struct Params {
    n_out: u32,
    cells: u32,
    cin: u32,
    cout: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> kernel: array<f32>;
@group(0) @binding(2) var<storage, read> upstream: array<f32>;
@group(0) @binding(3) var<storage, read_write> transformed: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat_index(gid, nwg);
    let per_row = P.cells * P.cin;
    if (e >= P.n_out * per_row) { return; }
    let i = e / per_row;
    let w0 = (e % per_row) * P.cout;
    var inner = 0.0;
    for (var o = 0u; o < P.cout; o++) {
        inner = inner + kernel[w0 + o] * upstream[i * P.cout + o];
    }
    transformed[e] = inner;
}
