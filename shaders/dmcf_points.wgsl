// DMCF's per-step point stages (docs/design/dmcf.md, "Where it runs"), each bitwise the
// CPU twin of a function in crates/sim/src/dmcf/: the advection (`advect_cpu`), the
// boundary window (`boundary_window`), the centroid and the two lattices (`lattice_cpu`,
// `reduce_points`; the sparse key table's stages are `lattice::unique_first_hashed`) and
// the correction. Only operations whose result is defined to the bit:
// IEEE adds, subtractions, min and max, floor, products kept apart from the adds they
// feed (`unfused`: no fma contraction), division by integer long division (`div_rn`:
// WGSL's `/` is accurate to 2.5 ulp only), integer atomics. Counts that only the GPU
// knows (|b'|, |P0|) are read from `sizes`; every dispatch covers the upper bound.
//!include index

// Fan-in of the reduction tree (= dmcf::points::FAN on the host).
const FAN: u32 = 16u;
// Slots of `sizes` (= the host's).
const S_N: u32 = 0u;
const S_KEPT: u32 = 1u;
const S_P0: u32 = 2u;
const S_LAT: u32 = 3u; // + lattice

struct Params {
    dv: vec4<f32>,      // fl(dt·g)
    n: u32,             // fluid points N
    m: u32,             // boundary points M
    upper: u32,         // N + M, the capacity of P0
    zero: u32,          // 0, opaque to the compiler
    dt: f32,
    grow: f32,          // the window's margin, e_2
    hyst: f32,          // the lattice's hysteresis, in cells
    out_scale: f32,
    spacing: vec4<f32>, // x, y: the two lattices' spacings; z: an experiment's shift of c.y
    caps: vec4<u32>,    // x, y: slots of each key table; z, w: rows of each lattice buffer
}

// A reduction tree level: blocks of FAN inputs, from `in_offset` (or the points) to
// `out_offset`; its input count is sizes[count_slot] divided (rounding up) `level` times.
struct Level {
    in_offset: u32,
    out_offset: u32,
    level: u32,
    count_slot: u32,
}

// Per-axis sum, minimum and maximum of a block.
struct Part {
    s: vec4<f32>,
    lo: vec4<f32>,
    hi: vec4<f32>,
}

// Where the lattices lie: the centroid, their anchor.
struct Info {
    c: vec4<f32>,
}

struct Lattice {
    s: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> x: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> v: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> xs: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> ff: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> sizes: array<u32>;
@group(0) @binding(6) var<storage, read> boundary: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> normals: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> wflags: array<u32>;
@group(0) @binding(9) var<storage, read_write> p0: array<vec4<f32>>;
@group(0) @binding(10) var<storage, read_write> bset: array<vec4<f32>>;
@group(0) @binding(11) var<storage, read_write> fb: array<vec4<f32>>;
@group(0) @binding(12) var<storage, read_write> kept: array<u32>;
@group(0) @binding(13) var<storage, read_write> parts: array<Part>;
@group(0) @binding(14) var<uniform> lv: Level;
@group(0) @binding(15) var<storage, read> pts: array<vec4<f32>>;
@group(0) @binding(16) var<storage, read_write> info: Info;
@group(0) @binding(17) var<uniform> lat: Lattice;
@group(0) @binding(18) var<storage, read_write> cells: array<vec4<i32>>;
@group(0) @binding(19) var<storage, read_write> table: array<atomic<u32>>;
@group(0) @binding(20) var<storage, read_write> lflags: array<u32>;
@group(0) @binding(21) var<storage, read_write> lout: array<vec4<f32>>;
@group(0) @binding(22) var<storage, read> ascc: array<f32>;
@group(0) @binding(23) var<storage, read> da: array<f32>;
@group(0) @binding(24) var<storage, read> db: array<f32>;
@group(0) @binding(25) var<storage, read_write> dq: array<f32>;

// `a` rounded as it is, never fused with the add it feeds: the xor with a zero the
// compiler cannot see keeps a product a product.
fn unfused(a: f32) -> f32 {
    return bitcast<f32>(bitcast<u32>(a) ^ p.zero);
}

fn unfused3(a: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(unfused(a.x), unfused(a.y), unfused(a.z));
}

// A finite non-zero f32's significand with the hidden bit (in [2^23, 2^24)) and its biased
// exponent, subnormals normalised (exponent ≤ 0).
fn unpack(u: u32) -> vec2<i32> {
    let e = i32((u >> 23u) & 0xffu);
    let m = u & 0x7fffffu;
    if (e == 0) {
        let s = countLeadingZeros(m) - 8u;
        return vec2<i32>(i32(m << s), 1 - i32(s));
    }
    return vec2<i32>(i32(m | 0x800000u), e);
}

// a / b correctly rounded (to nearest, ties to even), as the CPU's `/`, by long division
// of the significands. NaN and infinite operands, a zero divisor: the hardware's `/`.
fn div_rn(a: f32, b: f32) -> f32 {
    let ua = bitcast<u32>(a);
    let ub = bitcast<u32>(b);
    let sign = (ua ^ ub) & 0x80000000u;
    if ((ua & 0x7f800000u) == 0x7f800000u || (ub & 0x7f800000u) == 0x7f800000u
        || (ub & 0x7fffffffu) == 0u) {
        return a / b;
    }
    if ((ua & 0x7fffffffu) == 0u) {
        return bitcast<f32>(sign);
    }
    let A = unpack(ua);
    let B = unpack(ub);
    var ma = u32(A.x);
    let mb = u32(B.x);
    var e = A.y - B.y + 127;
    if (ma < mb) {
        ma = ma << 1u;
        e = e - 1;
    }
    // ma/mb in [1, 2): 26 quotient bits (24, a guard and a round bit), then the remainder.
    var q = 0u;
    var r = ma;
    for (var i = 0u; i < 26u; i++) {
        q = q << 1u;
        if (r >= mb) {
            r = r - mb;
            q = q | 1u;
        }
        r = r << 1u;
    }
    let sticky = r != 0u;
    if (e >= 255) {
        return bitcast<f32>(sign | 0x7f800000u);
    }
    var s = 2u;
    var base = 0u;
    if (e >= 1) {
        base = u32(e - 1) << 23u;
    } else {
        s = u32(3 - e);
        if (s > 26u) {
            return bitcast<f32>(sign);
        }
    }
    let m = q >> s;
    let guard = (q >> (s - 1u)) & 1u;
    let rest = (q & ((1u << (s - 1u)) - 1u)) != 0u || sticky;
    var up = 0u;
    if (guard == 1u && (rest || (m & 1u) == 1u)) {
        up = 1u;
    }
    // The carry of a rounded-up significand moves into the exponent (to infinity at the top).
    return bitcast<f32>(sign | (base + m + up));
}

fn div3(a: vec3<f32>, b: f32) -> vec3<f32> {
    return vec3<f32>(div_rn(a.x, b), div_rn(a.y, b), div_rn(a.z, b));
}

// Symplectic Euler: v* = v + fl(dt·g), x* = x + fl(dt·v*); x* is P0's first N rows too,
// and the fluid's input features are [1, v*].
@compute @workgroup_size(64)
fn advect(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= p.n) { return; }
    let vs = v[i].xyz + p.dv.xyz;
    let xn = x[i].xyz + unfused3(p.dt * vs);
    xs[i] = vec4<f32>(xn, 0.0);
    p0[i] = vec4<f32>(xn, 0.0);
    ff[i] = vec4<f32>(1.0, vs);
}

fn level_count() -> u32 {
    var n = sizes[lv.count_slot];
    for (var k = 0u; k < lv.level; k++) {
        n = (n + FAN - 1u) / FAN;
    }
    return n;
}

// Level 0 of the tree: each block of FAN points summed in index order (from its first).
@compute @workgroup_size(64)
fn reduce_points(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = flat_index(gid, nwg);
    let n = level_count();
    let start = t * FAN;
    if (start >= n) { return; }
    let end = min(start + FAN, n);
    var s = pts[start].xyz;
    var lo = s;
    var hi = s;
    for (var k = start + 1u; k < end; k++) {
        let q = pts[k].xyz;
        s = s + q;
        lo = min(lo, q);
        hi = max(hi, q);
    }
    parts[lv.out_offset + t] = Part(vec4<f32>(s, 0.0), vec4<f32>(lo, 0.0), vec4<f32>(hi, 0.0));
}

// Levels 1..: each block of FAN results likewise; the last level writes parts[0].
@compute @workgroup_size(64)
fn reduce_parts(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let t = flat_index(gid, nwg);
    let n = level_count();
    let start = t * FAN;
    if (start >= n) { return; }
    let end = min(start + FAN, n);
    var r = parts[lv.in_offset + start];
    for (var k = start + 1u; k < end; k++) {
        let q = parts[lv.in_offset + k];
        r.s = r.s + q.s;
        r.lo = min(r.lo, q.lo);
        r.hi = max(r.hi, q.hi);
    }
    parts[lv.out_offset + t] = r;
}

// The window: boundary point k is kept iff min x* − e2 ≤ b_k ≤ max x* + e2 on every axis.
@compute @workgroup_size(64)
fn window_flags(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = flat_index(gid, nwg);
    if (k >= p.m) { return; }
    let r = parts[0];
    let lo = r.lo.xyz - vec3<f32>(p.grow);
    let hi = r.hi.xyz + vec3<f32>(p.grow);
    let b = boundary[k].xyz;
    wflags[k] = select(0u, 1u, all(lo <= b) && all(b <= hi));
}

// The kept points in order (`wflags` scanned): P0's rows after the fluid, b', n' and the
// kept indices; |b'| and |P0| into `sizes`.
@compute @workgroup_size(64)
fn window_scatter(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = flat_index(gid, nwg);
    if (k == 0u) {
        sizes[S_KEPT] = wflags[p.m];
        sizes[S_P0] = p.n + wflags[p.m];
    }
    if (k >= p.m) { return; }
    let j = wflags[k];
    if (wflags[k + 1u] == j) { return; }
    let b = vec4<f32>(boundary[k].xyz, 0.0);
    p0[p.n + j] = b;
    bset[j] = b;
    fb[j] = vec4<f32>(1.0, normals[k].xyz);
    kept[j] = k;
}

fn cell_of(q: vec3<f32>, c: vec3<f32>, spacing: f32, shift: f32) -> vec3<i32> {
    return vec3<i32>(floor(div3(q - c, spacing) + vec3<f32>(shift)));
}

// One invocation: the centroid c = Σ/|P0| (the tree's sum).
@compute @workgroup_size(64)
fn lattice_setup(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    if (flat_index(gid, nwg) != 0u) { return; }
    let r = parts[0];
    let nf = f32(sizes[S_P0]);
    var c = div3(r.s.xyz, nf);
    // An experiment's shift of the anchor along y (spacing.z, 0 for the network).
    if (p.spacing.z != 0.0) { c.y = c.y + p.spacing.z; }
    info.c = vec4<f32>(c, 0.0);
}

// The list L of spec §3: entry i < |P0| is point i's lower cell, entry |P0| + i its upper.
@compute @workgroup_size(64)
fn lattice_cells(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    let n0 = sizes[S_P0];
    if (i >= n0) { return; }
    let sp = p.spacing[lat.s];
    let d = div3(p0[i].xyz - info.c.xyz, sp);
    cells[i] = vec4<i32>(vec3<i32>(floor(d - vec3<f32>(p.hyst))), 0);
    cells[n0 + i] = vec4<i32>(vec3<i32>(floor(d + vec3<f32>(p.hyst))), 0);
}

// Corner o of a cell: x slowest, z fastest.
fn corner(o: u32) -> vec3<i32> {
    return vec3<i32>(i32((o >> 2u) & 1u), i32((o >> 1u) & 1u), i32(o & 1u));
}

// The key table's hash of a corner (= lattice::key_hash): Teschner's spatial-hash primes,
// then murmur3's finaliser. Only where a key sits depends on it, never which candidate
// holds it.
fn key_hash(g: vec3<i32>) -> u32 {
    let u = bitcast<vec3<u32>>(g);
    var h = (u.x * 73856093u) ^ (u.y * 19349663u) ^ (u.z * 83492791u);
    h = (h ^ (h >> 16u)) * 0x85ebca6bu;
    h = (h ^ (h >> 13u)) * 0xc2b2ae35u;
    return h ^ (h >> 16u);
}

// The corner candidate j = 8·entry + corner stands for.
fn candidate_key(j: u32) -> vec3<i32> {
    return cells[j >> 3u].xyz + corner(j & 7u);
}

fn lattice_live(e: u32) -> bool {
    return e < 2u * sizes[S_P0];
}

// Candidate j = 8·entry + corner claims its corner's key in the sparse table (open
// addressing, linear probing from key_hash mod the slots; a slot holds !j of a candidate,
// 0 meaning empty): an empty slot is taken by a compare-and-swap, a slot whose candidate
// has the same corner keeps the maximum of !j, i.e. the first candidate, whatever order
// the atomics ran in. A slot's corner never changes once taken. The table has twice the
// slots of the candidates, so every key finds one (a probe of all the slots at most).
@compute @workgroup_size(64)
fn lattice_claim(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat_index(gid, nwg);
    if (!lattice_live(e)) { return; }
    let g = cells[e].xyz;
    let cap = p.caps[lat.s];
    for (var o = 0u; o < 8u; o++) {
        let j = 8u * e + o;
        let k = g + corner(o);
        var h = key_hash(k) % cap;
        var probes = 0u;
        loop {
            let r = atomicCompareExchangeWeak(&table[h], 0u, ~j);
            if (r.exchanged) { break; }
            // A weak exchange may fail on an empty slot: try the slot again.
            if (r.old_value == 0u) { continue; }
            if (all(candidate_key(~r.old_value) == k)) {
                atomicMax(&table[h], ~j);
                break;
            }
            probes = probes + 1u;
            if (probes >= cap) { break; }
            h = select(h + 1u, 0u, h + 1u == cap);
        }
    }
}

// The slot that holds the corner k (claimed by a candidate of the same lattice's claim):
// the same probe sequence, to the first slot whose candidate has corner k.
fn slot_of(k: vec3<i32>) -> u32 {
    let cap = p.caps[lat.s];
    var h = key_hash(k) % cap;
    for (var probes = 0u; probes < cap; probes++) {
        let t = atomicLoad(&table[h]);
        if (t == 0u || all(candidate_key(~t) == k)) { break; }
        h = select(h + 1u, 0u, h + 1u == cap);
    }
    return h;
}

// A candidate is kept iff it is its key's first; every candidate of the upper bound
// writes its flag (0 beyond the live ones).
@compute @workgroup_size(64)
fn lattice_flag(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat_index(gid, nwg);
    if (e >= 2u * p.upper) { return; }
    let live = lattice_live(e);
    var g = vec3<i32>(0);
    if (live) { g = cells[e].xyz; }
    for (var o = 0u; o < 8u; o++) {
        var f = 0u;
        if (live) {
            let j = 8u * e + o;
            f = select(0u, 1u, atomicLoad(&table[slot_of(g + corner(o))]) == ~j);
        }
        lflags[8u * e + o] = f;
    }
}

// The kept candidates in candidate order (`lflags` scanned): node fl(fl(g)·v) + c.
@compute @workgroup_size(64)
fn lattice_compact(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat_index(gid, nwg);
    if (e == 0u) {
        sizes[S_LAT + lat.s] = lflags[16u * p.upper];
    }
    if (!lattice_live(e)) { return; }
    let g = cells[e].xyz;
    let sp = p.spacing[lat.s];
    let c = info.c.xyz;
    let cap = p.caps[2u + lat.s];
    for (var o = 0u; o < 8u; o++) {
        let j = 8u * e + o;
        let slot = lflags[j];
        if (lflags[j + 1u] > slot && slot < cap) {
            let node = unfused3(vec3<f32>(g + corner(o)) * sp) + c;
            lout[slot] = vec4<f32>(node, 0.0);
        }
    }
}

// x' = x* + fl(OUT_SCALE·o), v' = (x' − x)/dt (a true division); overwrites x and v.
@compute @workgroup_size(64)
fn correct(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= p.n) { return; }
    let o = vec3<f32>(ascc[3u * i], ascc[3u * i + 1u], ascc[3u * i + 2u]);
    let xn = xs[i].xyz + unfused3(p.out_scale * o);
    let vn = div3(xn - x[i].xyz, p.dt);
    x[i] = vec4<f32>(xn, 0.0);
    v[i] = vec4<f32>(vn, 0.0);
}

// For the tests: dq = div_rn(da, db) element by element.
@compute @workgroup_size(64)
fn divide(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= arrayLength(&dq)) { return; }
    dq[i] = div_rn(da[i], db[i]);
}
