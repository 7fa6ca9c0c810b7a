// Grid build: counting sort of data points into hashed cells of edge = radius.
// histogram -> (grid_scan, in place over cell_start) -> scatter -> sort_buckets.
// Integer atomics only count; the per-bucket sort removes their nondeterministic order.
//!include index

struct BuildParams {
    n_points: u32,
    table_mask: u32,
    inv_cell: f32,
    table_size: u32,
}

@group(0) @binding(0) var<storage, read> positions: array<vec4<f32>>;
// Counts per bucket, then (after the scan) bucket starts; length table_size + 1.
@group(0) @binding(1) var<storage, read_write> cell_start: array<atomic<u32>>;
// Each point's slot within its bucket, as the histogram's atomicAdd handed it out.
@group(0) @binding(2) var<storage, read_write> rank: array<u32>;
@group(0) @binding(3) var<storage, read_write> sorted_index: array<u32>;
@group(0) @binding(4) var<storage, read_write> sorted_pos: array<vec4<f32>>;
@group(0) @binding(5) var<uniform> params: BuildParams;

fn bucket_of(j: u32) -> u32 {
    return cell_hash(cell_of(positions[j].xyz, params.inv_cell)) & params.table_mask;
}

@compute @workgroup_size(64)
fn histogram(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = flat_index(gid, nwg);
    if (j >= params.n_points) { return; }
    rank[j] = atomicAdd(&cell_start[bucket_of(j)], 1u);
}

@compute @workgroup_size(64)
fn scatter(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = flat_index(gid, nwg);
    if (j >= params.n_points) { return; }
    sorted_index[atomicLoad(&cell_start[bucket_of(j)]) + rank[j]] = j;
}

// One invocation per bucket: insertion sort by point index (buckets hold ~10 points), so
// the in-cell order is ascending j whatever order the atomics gave; then gather positions
// into sorted order so queries read candidates contiguously.
@compute @workgroup_size(64)
fn sort_buckets(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let b = flat_index(gid, nwg);
    if (b >= params.table_size) { return; }
    let start = atomicLoad(&cell_start[b]);
    let end = atomicLoad(&cell_start[b + 1u]);
    for (var k = start + 1u; k < end; k++) {
        let v = sorted_index[k];
        var m = k;
        while (m > start && sorted_index[m - 1u] > v) {
            sorted_index[m] = sorted_index[m - 1u];
            m--;
        }
        sorted_index[m] = v;
    }
    for (var k = start; k < end; k++) {
        sorted_pos[k] = positions[sorted_index[k]];
    }
}
