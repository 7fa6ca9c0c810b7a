// CConv position gradients, stage 1 (docs/design/cconv.md, "Position gradients"): for the
// loss L = Σ out·G and each forward pair e (output i, input j, d = x_j − y_i), the vector
//   v_e = ∂L/∂d_e = (h_e·∇a_e + a_e·J_uᵀ·Σ_k ∇_u w_k·H_e[s_k]) − β_i·∇a_e,
// H_e[s] = f_jᵀ·W[s]·G'_i, h_e = Σ_k w_k·H_e[s_k], G'_i = G_i/ψ_i when normalising (ψ ≠ 0),
// and β_i = (Σ_e a_e·h_e)/ψ_i only when normalising with a window (ψ_i's own gradient).
// The derivatives are forward-mode duals (struct D) carried through the forward's
// operations, value first as the geometry stage computes it. One invocation per pair
// (`main`), then, when normalising with a window, one per output point for β in list
// order (`beta`); no atomics. Mirrors
// crates/nn/src/cpu/cconv_positions.rs (cconv_position_pairs_cpu).
//!include index
//!include cconv_interp

struct Params {
    n_out: u32,
    kw: u32,
    kh: u32,
    kd: u32,
    mapping: u32,     // 0 volume preserving, 1 radial, 2 identity
    flags: u32,       // 1 window, 2 align_corners, 4 normalize, 8 relu on features, 16 peak window
    interp: u32,      // 0 linear, 1 linear_border, 2 nearest_neighbor
    cin: u32,
    cout: u32,
    feat_stride: u32,
    feat_offset: u32,
    n_pairs: u32,
    inv_e: f32,
    scale2: f32,
    rr: f32,
    _pad1: f32,
    offset: vec4<f32>,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> inp_pos: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> out_pos: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> row_splits: array<u32>;
@group(0) @binding(4) var<storage, read> nbr_index: array<u32>;
// `beta` (the BETA variant) binds the pair buffer right after the lists.
// `main`'s CACHED variant reads U_i[s, c] = Σ_o W[s, c, o]·G_i[o] from
// cconv_grad_pos_transform.wgsl instead of the kernel and the upstream gradient.
//!if BETA
@group(0) @binding(5) var<storage, read_write> pair_grad: array<vec4<f32>>;
//!else
@group(0) @binding(5) var<storage, read> feat: array<f32>;
//!if CACHED
@group(0) @binding(6) var<storage, read> transformed: array<f32>;
@group(0) @binding(7) var<storage, read_write> pair_grad: array<vec4<f32>>;
//!else
@group(0) @binding(6) var<storage, read> kernel: array<f32>;
@group(0) @binding(7) var<storage, read> upstream: array<f32>;
@group(0) @binding(8) var<storage, read_write> pair_grad: array<vec4<f32>>;
//!endif
//!endif

const C4PI: f32 = 1.2732394933700562;

// A value and its gradient w.r.t. d.
struct D {
    v: f32,
    g: vec3<f32>,
}

fn dc(v: f32) -> D { return D(v, vec3<f32>(0.0)); }
fn dadd(a: D, b: D) -> D { return D(a.v + b.v, a.g + b.g); }
fn dsub(a: D, b: D) -> D { return D(a.v - b.v, a.g - b.g); }
fn dadd_c(a: D, k: f32) -> D { return D(a.v + k, a.g); }
fn dmul(a: D, b: D) -> D { return D(a.v * b.v, a.g * b.v + a.v * b.g); }
fn dscale(a: D, k: f32) -> D { return D(a.v * k, a.g * k); }
fn ddiv(a: D, b: D) -> D {
    let v = a.v / b.v;
    return D(v, (a.g - v * b.g) / b.v);
}
fn ddiv_c(a: D, k: f32) -> D { return D(a.v / k, a.g / k); }
fn dsqrt(a: D) -> D {
    let v = sqrt(a.v);
    return D(v, a.g / (v + v));
}
fn datan(a: D) -> D {
    let den = 1.0 + a.v * a.v;
    return D(atan(a.v), a.g / den);
}
fn dneg(a: D) -> D { return D(-a.v, -a.g); }
fn dabs(a: D) -> D {
    if (a.v < 0.0) { return dneg(a); }
    return a;
}
// copysign(m, s) for m ≥ 0, by the sign bit of s.
fn dcopysign(m: D, s: f32) -> D {
    if ((bitcast<u32>(s) & 0x80000000u) != 0u) { return dneg(m); }
    return m;
}

struct D3 {
    x: D,
    y: D,
    z: D,
}

fn volume_preserving(p: D3) -> D3 {
    var x = p.x; var y = p.y; var z = p.z;
    let sq = dadd(dadd(dmul(x, x), dmul(y, y)), dmul(z, z));
    let n = dsqrt(sq);
    if (sq.v < 1e-12) {
        x = dc(0.0); y = dc(0.0); z = dc(0.0);
    } else if ((1.25 * z.v) * z.v > x.v * x.v + y.v * y.v) {
        let s = dsqrt(ddiv(dscale(n, 3.0), dadd(n, dabs(z))));
        x = dmul(x, s); y = dmul(y, s); z = dcopysign(n, z.v);
    } else {
        let s = ddiv(n, dsqrt(dadd(dmul(x, x), dmul(y, y))));
        x = dmul(x, s); y = dmul(y, s); z = dscale(z, 1.5);
    }
    let sq2 = dadd(dmul(x, x), dmul(y, y));
    if (sq2.v < 1e-12) {
        x = dc(0.0); y = dc(0.0);
    } else {
        let m = dsqrt(sq2);
        if (abs(y.v) <= abs(x.v)) {
            let t = dcopysign(m, x.v);
            y = dmul(dscale(t, C4PI), datan(ddiv(y, x)));
            x = t;
        } else {
            let t = dcopysign(m, y.v);
            x = dmul(dscale(t, C4PI), datan(ddiv(x, y)));
            y = t;
        }
    }
    return D3(dscale(x, 0.5), dscale(y, 0.5), dscale(z, 0.5));
}

fn radial(p: D3) -> D3 {
    let r = dsqrt(dadd(dadd(dmul(p.x, p.x), dmul(p.y, p.y)), dmul(p.z, p.z)));
    var m = dabs(p.x);
    if (abs(p.y.v) > m.v) { m = dabs(p.y); }
    if (abs(p.z.v) > m.v) { m = dabs(p.z); }
    if (m.v < 1e-8) { return D3(dc(0.0), dc(0.0), dc(0.0)); }
    let g = ddiv(dscale(r, 0.5), m);
    return D3(dmul(p.x, g), dmul(p.y, g), dmul(p.z, g));
}

fn map_to_cube(d: D3) -> D3 {
    if (P.mapping == 0u) {
        return volume_preserving(D3(dscale(d.x, P.scale2), dscale(d.y, P.scale2), dscale(d.z, P.scale2)));
    }
    if (P.mapping == 1u) {
        return radial(D3(dscale(d.x, P.scale2), dscale(d.y, P.scale2), dscale(d.z, P.scale2)));
    }
    return D3(dscale(d.x, P.inv_e), dscale(d.y, P.inv_e), dscale(d.z, P.inv_e));
}

fn filter_coordinate(p: D, k: u32, off: f32) -> D {
    let ka = f32(k);
    if ((P.flags & 2u) != 0u) { return dscale(dadd_c(p, 0.5), ka - 1.0); }
    var v = dadd_c(dadd_c(dscale(p, ka), off), f32(k / 2u));
    if ((k & 1u) == 0u) { v = dadd_c(v, -0.5); }
    return v;
}

// Window importance and its gradient (poly6: zero where clamped; peak: zero at d = 0).
fn window(d: D3) -> D {
    if ((P.flags & 1u) == 0u) { return dc(1.0); }
    let delta = dadd(dadd(dmul(d.x, d.x), dmul(d.y, d.y)), dmul(d.z, d.z));
    if ((P.flags & 16u) != 0u) {
        let q = ddiv_c(delta, P.rr);
        if (q.v == 0.0) { return dc(1.0); }
        return dadd(dsub(dc(1.0), dscale(dsqrt(q), 2.0)), q);
    }
    let t = dsub(dc(1.0), ddiv_c(delta, P.rr));
    let a = dmul(dmul(t, t), t);
    if (a.v < 0.0) { return dc(0.0); }
    if (a.v > 1.0) { return dc(1.0); }
    return a;
}

fn relative(x: vec3<f32>, y: vec3<f32>) -> D3 {
    return D3(D(x.x - y.x, vec3<f32>(1.0, 0.0, 0.0)),
              D(x.y - y.y, vec3<f32>(0.0, 1.0, 0.0)),
              D(x.z - y.z, vec3<f32>(0.0, 0.0, 1.0)));
}

// psi_i: Σ of the row's window values (or its length), when normalising.
fn row_psi(i: u32, y: vec3<f32>) -> f32 {
    let begin = row_splits[i];
    let end = row_splits[i + 1u];
    if ((P.flags & 1u) == 0u) { return f32(end - begin); }
    var psi = 0.0;
    for (var nb = begin; nb < end; nb++) {
        psi = psi + window(relative(inp_pos[nbr_index[nb]].xyz, y)).v;
    }
    return psi;
}

//!if !BETA
//!if CACHED
// H[s] = Σ_c f_j[c]·U_i[s, c], the inner sums U precomputed per output point.
fn cell_value(s: u32, j: u32, i: u32, psi: f32, scaled: bool) -> f32 {
    var acc = 0.0;
    let u0 = (i * (P.kw * P.kh * P.kd) + s) * P.cin;
    for (var c = 0u; c < P.cin; c++) {
        var f = feat[j * P.feat_stride + P.feat_offset + c];
        if ((P.flags & 8u) != 0u) { f = max(f, 0.0); }
        acc = acc + f * transformed[u0 + c];
    }
    return acc;
}
//!else
// H[s] = Σ_c f_j[c]·(Σ_o W[s, c, o]·G'_i[o]), inner sum over o, outer over c.
fn cell_value(s: u32, j: u32, i: u32, psi: f32, scaled: bool) -> f32 {
    var acc = 0.0;
    for (var c = 0u; c < P.cin; c++) {
        var f = feat[j * P.feat_stride + P.feat_offset + c];
        if ((P.flags & 8u) != 0u) { f = max(f, 0.0); }
        let w0 = (s * P.cin + c) * P.cout;
        var inner = 0.0;
        for (var o = 0u; o < P.cout; o++) {
            var g = upstream[i * P.cout + o];
            if (scaled) { g = g / psi; }
            inner = inner + kernel[w0 + o] * g;
        }
        acc = acc + f * inner;
    }
    return acc;
}
//!endif

// One invocation per pair (its output point by bisection of the row splits): a row's
// pairs run in parallel, so no invocation carries a whole row's C_in·C_out work per
// corner (long rows of wide layers came back part-written on lavapipe when one
// invocation walked a row). v_e goes to xyz, a_e·h_e to w (for β).
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let nb = flat_index(gid, nwg);
    if (nb >= P.n_pairs) { return; }
    var lo = 0u;
    var hi = P.n_out - 1u;
    while (lo < hi) {
        let mid = (lo + hi + 1u) / 2u;
        if (row_splits[mid] <= nb) { lo = mid; } else { hi = mid - 1u; }
    }
    let i = lo;
    let y = out_pos[i].xyz;
    let normalize = (P.flags & 4u) != 0u;
    var psi = 0.0;
    if (normalize) { psi = row_psi(i, y); }
    let scaled = normalize && psi != 0.0;
    let kx = vec3<u32>(P.kw, P.kh, P.kd);
    let km = vec3<i32>(kx) - 1;
    {
        let j = nbr_index[nb];
        let d = relative(inp_pos[j].xyz, y);
        let a = window(d);
        let p = map_to_cube(d);
        let u0 = filter_coordinate(p.x, P.kw, P.offset.x);
        let u1 = filter_coordinate(p.y, P.kh, P.offset.y);
        let u2 = filter_coordinate(p.z, P.kd, P.offset.z);
        let u = vec3<f32>(u0.v, u1.v, u2.v);
        var h = 0.0;
        var gu = vec3<f32>(0.0);
        if (P.interp == 2u) {
            // nearest_neighbor: one cell, weight 1, no gradient through the weight.
            h = cell_value(nearest_cell(u, kx), j, i, psi, scaled);
        } else {
            let border = P.interp == 1u;
            var i0 = vec3<i32>(0);
            var i1 = vec3<i32>(0);
            var f = vec3<f32>(0.0);
            var df = vec3<f32>(1.0);
            for (var ax = 0u; ax < 3u; ax++) {
                if (border) {
                    let fl = floor(u[ax]);
                    i0[ax] = i32(fl);
                    i1[ax] = i0[ax] + 1;
                    f[ax] = u[ax] - fl;
                } else {
                    i0[ax] = clamp(i32(u[ax]), 0, km[ax]);
                    i1[ax] = clamp(i0[ax] + 1, 0, km[ax]);
                    let raw = u[ax] - f32(i0[ax]);
                    f[ax] = clamp(raw, 0.0, 1.0);
                    df[ax] = select(1.0, 0.0, raw < 0.0 || raw > 1.0);
                }
            }
            for (var k = 0u; k < 8u; k++) {
                let b = vec3<bool>((k & 1u) != 0u, (k & 2u) != 0u, (k & 4u) != 0u);
                let idx = select(i0, i1, b);
                if (border && !(all(idx >= vec3<i32>(0)) && all(idx < vec3<i32>(kx)))) { continue; }
                let wa = select(vec3<f32>(1.0) - f, f, b);
                let da = select(-df, df, b);
                let w = (wa.x * wa.y) * wa.z;
                let dw = vec3<f32>((da.x * wa.y) * wa.z, (wa.x * da.y) * wa.z, (wa.x * wa.y) * da.z);
                let s = (u32(idx.z) * kx.y + u32(idx.y)) * kx.x + u32(idx.x);
                let hk = cell_value(s, j, i, psi, scaled);
                h = h + w * hk;
                gu = gu + dw * hk;
            }
        }
        let gd = (gu.x * u0.g + gu.y * u1.g) + gu.z * u2.g;
        pair_grad[nb] = vec4<f32>(h * a.g + a.v * gd, a.v * h);
    }
}

//!else
// β_i = (Σ_e a_e·h_e)/ψ_i, summed in list order, and v_e −= β_i·∇a_e: only when
// normalising with a window (ψ_i's own gradient). One invocation per output point.
@compute @workgroup_size(64)
fn beta(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n_out) { return; }
    let y = out_pos[i].xyz;
    let psi = row_psi(i, y);
    if (psi == 0.0) { return; }
    let begin = row_splits[i];
    let end = row_splits[i + 1u];
    var lsum = 0.0;
    for (var nb = begin; nb < end; nb++) {
        lsum = lsum + pair_grad[nb].w;
    }
    let beta = lsum / psi;
    for (var nb = begin; nb < end; nb++) {
        let da = window(relative(inp_pos[nbr_index[nb]].xyz, y)).g;
        pair_grad[nb] = vec4<f32>(pair_grad[nb].xyz - beta * da, pair_grad[nb].w);
    }
}
//!endif
