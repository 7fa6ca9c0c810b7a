// Grid build: counting sort of data points into hashed cells of edge = radius.
// histogram -> (grid_scan, in place over cell_start) -> scatter -> order.
// Integer atomics only count; `order` removes their nondeterministic order.
//!include grid_cell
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
// Bucket members in the atomics' order, before `order`.
@group(0) @binding(6) var<storage, read_write> scattered: array<u32>;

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
    scattered[atomicLoad(&cell_start[bucket_of(j)]) + rank[j]] = j;
}

// One invocation per point: its place in its bucket is the number of members with a
// smaller index, so buckets come out in ascending j whatever order the atomics gave, and
// the positions are gathered in that order so queries read candidates contiguously.
// O(bucket size) per invocation: an insertion sort with one invocation per bucket was cut
// short on lavapipe for a 3,000-point bucket (gallivm bounds the iterations of a loop).
@compute @workgroup_size(64)
fn order(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = flat_index(gid, nwg);
    if (j >= params.n_points) { return; }
    let b = bucket_of(j);
    let start = atomicLoad(&cell_start[b]);
    let end = atomicLoad(&cell_start[b + 1u]);
    var r = 0u;
    for (var k = start; k < end; k++) {
        r += select(0u, 1u, scattered[k] < j);
    }
    sorted_index[start + r] = j;
    sorted_pos[start + r] = positions[j];
}
