// Fixed-radius neighbour search over a built grid (spec cconv.md §6.1), in two passes:
// `count` writes each query's neighbour count into row_splits (grid_scan turns them into
// CSR row splits), `fill` writes the neighbour indices. Both run the same loop, so the
// counts and the lists agree. Row order: cells by (z, y, x) ascending, then ascending
// point index within a cell (the build sorted each bucket).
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
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> queries: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> sorted_pos: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> sorted_index: array<u32>;
@group(0) @binding(3) var<storage, read> cell_start: array<u32>;
@group(0) @binding(4) var<storage, read_write> row_splits: array<u32>;
@group(0) @binding(5) var<storage, read_write> index: array<u32>;
@group(0) @binding(6) var<uniform> params: QueryParams;

fn square(x: f32) -> f32 {
    return bitcast<f32>(bitcast<u32>(x * x) ^ params.zero);
}

// Visits every cell in [cell_of(q - reach), cell_of(q + reach)] (3 per axis, rarely 4), so
// every point passing the f32 test is seen; the own-cell check drops hash-collision
// candidates and keeps a point from being seen twice.
fn search_row(i: u32, write: bool, base: u32) -> u32 {
    let q = queries[i].xyz;
    let lo = cell_of(q - vec3<f32>(params.reach), params.inv_cell);
    let hi = cell_of(q + vec3<f32>(params.reach), params.inv_cell);
    var count = 0u;
    for (var cz = lo.z; cz <= hi.z; cz++) {
        for (var cy = lo.y; cy <= hi.y; cy++) {
            for (var cx = lo.x; cx <= hi.x; cx++) {
                let c = vec3<i32>(cx, cy, cz);
                let h = cell_hash(c) & params.table_mask;
                let end = cell_start[h + 1u];
                for (var k = cell_start[h]; k < end; k++) {
                    let p = sorted_pos[k].xyz;
                    if (any(cell_of(p, params.inv_cell) != c)) { continue; }
                    if (params.ignore_query_points != 0u && all(p == q)) { continue; }
                    let d = p - q;
                    let d2 = (square(d.x) + square(d.y)) + square(d.z);
                    if (d2 <= params.r2) {
                        if (write) {
                            let slot = base + count;
                            if (slot < arrayLength(&index)) { index[slot] = sorted_index[k]; }
                        }
                        count++;
                    }
                }
            }
        }
    }
    return count;
}

@compute @workgroup_size(64)
fn count(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= params.n_queries) { return; }
    row_splits[i] = search_row(i, false, 0u);
}

@compute @workgroup_size(64)
fn fill(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= params.n_queries) { return; }
    search_row(i, true, row_splits[i]);
}
