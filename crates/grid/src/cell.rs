//! Grid geometry shared by the GPU host code and the CPU twins: cell coordinates, the
//! bucket hash and the table size. `shaders/grid_cell.wgsl` is the WGSL copy of the same
//! functions; the two must stay identical so GPU and CPU bin every point the same way.

/// Cell coordinates are clamped to ±2^20 before the f32→i32 conversion, so huge or far-out
/// coordinates neither overflow nor make the per-query cell range (up to 2^21 wide) wrap.
/// Clamping is monotone, which keeps the query's cell range covering every neighbour.
pub const CELL_LIMIT: f32 = 1_048_576.0;

/// Largest hash table (buckets). 2^22 buckets are 16 MiB of `cell_start`.
pub const MAX_TABLE_SIZE: usize = 1 << 22;

/// Integer cell coordinates of `p` for cells of size `1 / inv_cell`: `floor(p · inv_cell)`
/// per component (one f32 product, then floor), clamped to ±[`CELL_LIMIT`].
pub fn cell_of(p: [f32; 3], inv_cell: f32) -> [i32; 3] {
    p.map(|x| (x * inv_cell).floor().clamp(-CELL_LIMIT, CELL_LIMIT) as i32)
}

/// Bucket hash of a cell (before masking with `table_size − 1`). The spatial-hash primes of
/// Teschner et al., then a murmur-style finaliser so that masking to a power-of-two table
/// keeps bits of all three coordinates.
pub fn cell_hash(c: [i32; 3]) -> u32 {
    let u = c.map(|v| v as u32);
    let mut h = u[0].wrapping_mul(73_856_093)
        ^ u[1].wrapping_mul(19_349_663)
        ^ u[2].wrapping_mul(83_492_791);
    h = (h ^ (h >> 16)).wrapping_mul(0x7feb_352d);
    h ^ (h >> 15)
}

/// Buckets for `n_points`: the next power of two ≥ n (so the load stays ≤ 1 point per
/// bucket), at least 1, at most [`MAX_TABLE_SIZE`].
pub fn table_size_for(n_points: usize) -> usize {
    n_points.max(1).next_power_of_two().min(MAX_TABLE_SIZE)
}

/// `fl(1 / cell)` for cells whose edge is the search radius.
pub fn inv_cell_for(radius: f32) -> f32 {
    1.0 / radius
}

/// How far the query's cell range reaches: slightly more than `radius`, so that every point
/// that passes the f32 test `dist² ≤ fl(r²)` (whose |Δx| can exceed r by ~1.5 ulp) lies in
/// `[cell_of(q − reach), cell_of(q + reach)]`. For a representable p with p ≤ q + reach,
/// round-to-nearest gives p ≤ fl(q + reach), and `cell_of` is monotone.
pub fn reach_for(radius: f32) -> f32 {
    (radius as f64 * (1.0 + 1.0 / (1u64 << 20) as f64)) as f32
}
