// The forward pairs' geometry vec4(u, a) in the order of the inverted lists:
// out[e] = geom[pair[e]], so the forward's column fill can walk the inverted lists for the
// feature gradient (docs/design/cconv.md, "Backward": the transposed conv samples the same
// filter location).
//!include index

struct Params {
    n_pairs: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> geom: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> pair: array<u32>;
@group(0) @binding(3) var<storage, read_write> out: array<vec4<f32>>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat_index(gid, nwg);
    if (e >= P.n_pairs) { return; }
    out[e] = geom[pair[e]];
}
