// Inversion of CSR neighbour lists (host: crates/grid/src/transpose.rs). `count` and
// `fill` run per query i over its forward pairs; integer atomics only count and claim
// slots in scratch lists. `order` then places each entry by its rank in its data point's
// list by forward pair index (= ascending i), so the result does not depend on the order
// the atomics were served in. Rank-by-count keeps each invocation's loop to one list's
// length (lavapipe cut a long single-invocation insertion sort short; see grid_build).
//!include index

struct Params {
    n_queries: u32,
    n_data: u32,
    n_pairs: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> row_splits: array<u32>;
@group(0) @binding(2) var<storage, read> nbr_index: array<u32>;
// Counts during `count`, then (after the scan) the inverted row splits.
@group(0) @binding(3) var<storage, read_write> t_splits: array<atomic<u32>>;
@group(0) @binding(4) var<storage, read_write> cursor: array<atomic<u32>>;
@group(0) @binding(5) var<storage, read_write> t_query: array<u32>;
@group(0) @binding(6) var<storage, read_write> t_pair: array<u32>;
// Lists in the atomics' order, before `order`.
@group(0) @binding(7) var<storage, read_write> s_query: array<u32>;
@group(0) @binding(8) var<storage, read_write> s_pair: array<u32>;

@compute @workgroup_size(64)
fn count(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n_queries) { return; }
    for (var nb = row_splits[i]; nb < row_splits[i + 1u]; nb++) {
        atomicAdd(&t_splits[nbr_index[nb]], 1u);
    }
}

@compute @workgroup_size(64)
fn fill(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i >= P.n_queries) { return; }
    for (var nb = row_splits[i]; nb < row_splits[i + 1u]; nb++) {
        let j = nbr_index[nb];
        let e = atomicLoad(&t_splits[j]) + atomicAdd(&cursor[j], 1u);
        s_query[e] = i;
        s_pair[e] = nb;
    }
}

// One invocation per entry: its place is the number of entries of its list with a
// smaller pair index (pair indices are distinct).
@compute @workgroup_size(64)
fn order(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = flat_index(gid, nwg);
    if (e >= P.n_pairs) { return; }
    let nb = s_pair[e];
    let j = nbr_index[nb];
    let begin = atomicLoad(&t_splits[j]);
    let end = atomicLoad(&t_splits[j + 1u]);
    var r = 0u;
    for (var b = begin; b < end; b++) {
        r += select(0u, 1u, s_pair[b] < nb);
    }
    t_pair[begin + r] = nb;
    t_query[begin + r] = s_query[e];
}
