// DMCF's antisymmetric kernel (docs/design/dmcf.md, "ASCC layer"), one invocation per
// entry. Kernels are [K_0, K_1, K_2, C_in, C_out] = [K_d, K_h, K_w, ...], spatial axes
// numbered 0 (z), 1 (y), 2 (x); m = C_in·C_out floats per cell. The learned half H has
// h = K_a/2 cells on the symmetry axis a and K_b on the others, and
// W = concat([−rev(H), H], axis a), rev reversing all three spatial axes:
//   W[i] =  H[i − h·e_a]   for i_a ≥ h,
//   W[i] = −H[lo(i)]       for i_a < h,   lo(i)_b = K_b − 1 − i_b (b ≠ a), lo(i)_a = h − 1 − i_a.
// FOLD: the adjoint, for the half kernel's gradient, summed over the two CConvs that read W
// (the conv's gradient a, the sums' gradient b, both laid out as W):
//   grad_H[j] = (a[up(j)] + b[up(j)]) − (a[lo(j)] + b[lo(j)]),   up(j) = j + h·e_a.
// CPU twins: crates/nn/src/cpu/ascc.rs (ascc_assemble_cpu, ascc_fold_cpu).
//!include index

struct Params {
    k: vec3<u32>,     // full kernel (K_0, K_1, K_2)
    axis: u32,        // symmetry axis a
    m: u32,           // C_in·C_out
    n: u32,           // entries written: W's (assemble) or H's (FOLD)
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
//!if FOLD
@group(0) @binding(1) var<storage, read> grad_a: array<f32>;
@group(0) @binding(2) var<storage, read> grad_b: array<f32>;
@group(0) @binding(3) var<storage, read_write> grad_half: array<f32>;
//!else
@group(0) @binding(1) var<storage, read> half: array<f32>;
@group(0) @binding(2) var<storage, read_write> full: array<f32>;
//!endif

// Flat cell of index i in a kernel of spatial shape s.
fn cell(i: vec3<u32>, s: vec3<u32>) -> u32 {
    return (i.x * s.y + i.y) * s.z + i.z;
}

// The mirrored cell lo(i) of the half (i in the lower half of W, or j in H: the same map).
fn mirror(i: vec3<u32>, h: u32) -> vec3<u32> {
    var lo = P.k - vec3<u32>(1u) - i;
    lo[P.axis] = h - 1u - i[P.axis];
    return lo;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat_index(gid, nwg);
    if (e >= P.n) { return; }
    let h = P.k[P.axis] / 2u;
    var hs = P.k;
    hs[P.axis] = h;
    let r = e % P.m;
    var c = e / P.m;
//!if FOLD
    // j: a cell of H.
    var j: vec3<u32>;
    j.z = c % hs.z; c = c / hs.z;
    j.y = c % hs.y;
    j.x = c / hs.y;
    var up = j;
    up[P.axis] = j[P.axis] + h;
    let tu = cell(up, P.k) * P.m + r;
    let tl = cell(mirror(j, h), P.k) * P.m + r;
    grad_half[e] = (grad_a[tu] + grad_b[tu]) - (grad_a[tl] + grad_b[tl]);
//!else
    // i: a cell of W.
    var i: vec3<u32>;
    i.z = c % P.k.z; c = c / P.k.z;
    i.y = c % P.k.y;
    i.x = c / P.k.y;
    if (i[P.axis] >= h) {
        var j = i;
        j[P.axis] = i[P.axis] - h;
        full[e] = half[cell(j, hs) * P.m + r];
    } else {
        full[e] = -half[cell(mirror(i, h), hs) * P.m + r];
    }
//!endif
}
