// Fixed-radius neighbour search over a built grid (docs/design/cconv.md, "Neighbour
// search"), in two passes: `count` writes each query's neighbour count into row_splits
// (grid_scan turns them into CSR row splits) and keeps the first `row_cap` neighbours of
// the row in `scratch`; `fill` copies those rows into place and searches again only the
// rows that did not fit. Both searches run the same loop, so the counts and the lists
// agree, whatever `row_cap` is. Row order: cells by (z, y, x) ascending, then ascending
// point index within a cell (the build sorted each bucket).
//!include grid_cell
//!include index

struct QueryParams {
    n_queries: u32,
    table_mask: u32,
    inv_cell: f32,
    r2: f32,
    reach: f32,
    ignore_query_points: u32,
    // Always 0: xor-ed into the squares so no compiler can fuse them into FMAs, which would
    // change the rounding of (dx*dx + dy*dy) + dz*dz.
    zero: u32,
    // Neighbours per row kept in `scratch` by `count` (rows of stride row_cap); 0 keeps none.
    row_cap: u32,
}

@group(0) @binding(0) var<storage, read> queries: array<vec4<f32>>;
//!if TEXELS
@group(0) @binding(1) var sorted_tex: texture_storage_2d<rgba32float, read>;
//!else
@group(0) @binding(1) var<storage, read> sorted_pos: array<vec4<f32>>;
//!endif
@group(0) @binding(2) var<storage, read> sorted_index: array<u32>;
@group(0) @binding(3) var<storage, read> cell_start: array<u32>;
@group(0) @binding(4) var<storage, read_write> row_splits: array<u32>;
@group(0) @binding(5) var<storage, read_write> index: array<u32>;
@group(0) @binding(6) var<uniform> params: QueryParams;
@group(0) @binding(7) var<storage, read_write> scratch: array<u32>;

const TO_SCRATCH: u32 = 1u; // the first row_cap neighbours to scratch[base..]
const TO_INDEX: u32 = 2u;   // every neighbour to index[base..]

fn square(x: f32) -> f32 {
    return bitcast<f32>(bitcast<u32>(x * x) ^ params.zero);
}

// Visits every cell in [cell_of(q - reach), cell_of(q + reach)] (3 per axis, rarely 4), so
// every point passing the f32 test is seen; the own-cell check drops hash-collision
// candidates and keeps a point from being seen twice. The cells are walked in one flat
// loop, in the same (z, y, x) order as three nested ones.
fn search_row(i: u32, mode: u32, base: u32) -> u32 {
    let q = queries[i].xyz;
    let lo = cell_of(q - vec3<f32>(params.reach), params.inv_cell);
    let hi = cell_of(q + vec3<f32>(params.reach), params.inv_cell);
    let dims = vec3<u32>(hi - lo) + vec3<u32>(1u);
    let n_cells = dims.x * dims.y * dims.z;
    var c = lo;
    var count = 0u;
    for (var t = 0u; t < n_cells; t++) {
        let h = cell_hash(c) & params.table_mask;
        let end = cell_start[h + 1u];
        for (var k = cell_start[h]; k < end; k++) {
//!if TEXELS
            let p = textureLoad(sorted_tex, vec2<u32>(k & 1023u, k >> 10u)).xyz;
//!else
            let p = sorted_pos[k].xyz;
//!endif
            if (any(cell_of(p, params.inv_cell) != c)) { continue; }
            if (params.ignore_query_points != 0u && all(p == q)) { continue; }
            let d = p - q;
            let d2 = (square(d.x) + square(d.y)) + square(d.z);
            if (d2 <= params.r2) {
                if (mode == TO_SCRATCH && count < params.row_cap) {
                    scratch[base + count] = sorted_index[k];
                } else if (mode == TO_INDEX) {
                    let slot = base + count;
                    if (slot < arrayLength(&index)) { index[slot] = sorted_index[k]; }
                }
                count++;
            }
        }
        // Next cell in (z, y, x) order.
        c.x += 1;
        if (c.x > hi.x) {
            c.x = lo.x;
            c.y += 1;
            if (c.y > hi.y) { c.y = lo.y; c.z += 1; }
        }
    }
    return count;
}

@compute @workgroup_size(64)
fn count(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= params.n_queries) { return; }
    row_splits[i] = search_row(i, TO_SCRATCH, i * params.row_cap);
}

@compute @workgroup_size(64)
fn fill(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= params.n_queries) { return; }
    let begin = row_splits[i];
    let len = row_splits[i + 1u] - begin;
    if (len > params.row_cap) {
        search_row(i, TO_INDEX, begin);
        return;
    }
    let src = i * params.row_cap;
    for (var t = 0u; t < len; t++) {
        let slot = begin + t;
        if (slot < arrayLength(&index)) { index[slot] = scratch[src + t]; }
    }
}
