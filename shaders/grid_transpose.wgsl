// Inversion of CSR neighbour lists (host: crates/grid/src/transpose.rs). `count` and
// `fill` run per query i over its forward pairs; integer atomics only count and claim
// slots. `sort` then orders each data point's list by forward pair index (= ascending i),
// so the result does not depend on the order the atomics were served in.
//!include index

struct Params {
    n_queries: u32,
    n_data: u32,
    _pad0: u32,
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
        t_query[e] = i;
        t_pair[e] = nb;
    }
}

@compute @workgroup_size(64)
fn sort(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = flat_index(gid, nwg);
    if (j >= P.n_data) { return; }
    let begin = atomicLoad(&t_splits[j]);
    let end = atomicLoad(&t_splits[j + 1u]);
    // Insertion sort by pair index; keys are distinct, so the order is unique.
    for (var a = begin + 1u; a < end; a++) {
        let kp = t_pair[a];
        let kq = t_query[a];
        var b = a;
        while (b > begin && t_pair[b - 1u] > kp) {
            t_pair[b] = t_pair[b - 1u];
            t_query[b] = t_query[b - 1u];
            b--;
        }
        t_pair[b] = kp;
        t_query[b] = kq;
    }
}
