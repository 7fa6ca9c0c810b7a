// Flat invocation index of a 1-D kernel dispatched as a 2-D grid of 64-wide workgroups
// (the grid wraps at 65535 groups per dimension; see `Gpu::groups`).
fn flat_index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 64u;
}
