// Per-particle parts of the CConv training loss (docs/design/cconv.md, "Training loss and
// optimiser"), one invocation per particle. With d = p_i − gt_i, d² = (dx² + dy²) + dz²
// (torch's order), r = d² + 1e−9, s = sqrt(r), q = sqrt(s) and the importance
// w = exp(−n_i/40), n_i = row_splits[i+1] − row_splits[i] (fluid neighbours at x*, self
// excluded), times 1 + wall_weight where the particle has boundary neighbours at x* (times
// exactly 1 otherwise; CPU twin: loss::loss_weights_cpu):
//   `terms`: term_i = w·q   (torch: sqrt, then pow 0.5)       CPU twin: loss::step_terms_cpu
//   `grad`:  ∂(upstream·mean term)/∂p_a = ((upstream/N)·w)·0.5/(s·q)·d_a   (r^0.75 = s·q;
//            no gradient through n), written or added (flags bit 0) as [N, 3] rows.
//            CPU twin: loss::step_loss_grad_cpu
//!include index

struct Params {
    n: u32,
    flags: u32,     // grad: 1 adds into `out`, else overwrites
    upstream: f32,  // grad only
    wall_weight: f32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> pred: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> gt: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> row_splits: array<u32>;
@group(0) @binding(4) var<storage, read> boundary_row_splits: array<u32>;
// `terms`: [N]; `grad`: [N, 3].
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

struct Point {
    d: vec3<f32>,
    w: f32,
    s: f32,
}

fn point(i: u32) -> Point {
    let d = pred[i].xyz - gt[i].xyz;
    let d2 = (d.x * d.x + d.y * d.y) + d.z * d.z;
    let nf = f32(row_splits[i + 1u] - row_splits[i]);
    let at_wall = boundary_row_splits[i + 1u] > boundary_row_splits[i];
    let w = exp(-nf / 40.0) * select(1.0, 1.0 + P.wall_weight, at_wall);
    return Point(d, w, sqrt(d2 + 1e-9));
}

@compute @workgroup_size(64)
fn terms(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let p = point(i);
    out[i] = p.w * sqrt(p.s);
}

@compute @workgroup_size(64)
fn grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n) { return; }
    let p = point(i);
    let coef = ((P.upstream / f32(P.n)) * p.w) * 0.5 / (p.s * sqrt(p.s));
    var g = coef * p.d;
    if ((P.flags & 1u) != 0u) {
        g = g + vec3<f32>(out[3u * i], out[3u * i + 1u], out[3u * i + 2u]);
    }
    out[3u * i] = g.x;
    out[3u * i + 1u] = g.y;
    out[3u * i + 2u] = g.z;
}
