// Grid geometry shared by grid_build and grid_query (`//!include grid_cell`).
// The Rust copy is crates/grid/src/cell.rs; the two must stay identical.

// Cell coordinates are clamped to ±2^20 before the f32 -> i32 conversion, so far-out
// points neither overflow nor make a query's cell range wrap. Clamping is monotone.
const CELL_LIMIT: f32 = 1048576.0;

fn cell_of(p: vec3<f32>, inv_cell: f32) -> vec3<i32> {
    return vec3<i32>(clamp(floor(p * inv_cell), vec3<f32>(-CELL_LIMIT), vec3<f32>(CELL_LIMIT)));
}

// Spatial-hash primes (Teschner et al.), then a murmur-style finaliser so masking to a
// power-of-two table keeps bits of all three coordinates.
fn cell_hash(c: vec3<i32>) -> u32 {
    let u = bitcast<vec3<u32>>(c);
    var h = (u.x * 73856093u) ^ (u.y * 19349663u) ^ (u.z * 83492791u);
    h = (h ^ (h >> 16u)) * 0x7feb352du;
    return h ^ (h >> 15u);
}
