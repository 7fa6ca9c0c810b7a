//! The coarse point sets of DMCF's HRNet (docs/design/dmcf.md, "Coarse point sets"): the
//! corners of the lattice cells that hold each point shifted by ± the hysteresis, on a
//! lattice anchored at the points' centroid, each corner once, in first-seen order.

use std::collections::HashSet;

use super::HYSTERESIS;

/// Fan-in of the reduction tree the GPU sums `P0` with (`reduce_points`/`reduce_parts` in
/// `shaders/dmcf_points.wgsl`).
pub const FAN: usize = 16;

/// Per-axis sums, minima and maxima of `points`, reduced in the GPU's fixed order: blocks
/// of [`FAN`] points in index order, each summed from its first element, then the blocks'
/// results likewise, level by level until one is left (`None` for no points). The order,
/// not the hardware, fixes the sum's bits; min and max are exact in any order.
pub fn reduce_points(points: &[[f32; 3]]) -> Option<[[f32; 3]; 3]> {
    let mut level: Vec<[[f32; 3]; 3]> = points.iter().map(|&p| [p, p, p]).collect();
    if level.is_empty() {
        return None;
    }
    // A tree of one level at least, as on the GPU (a block of one is that element).
    loop {
        level = level
            .chunks(FAN)
            .map(|block| {
                let mut r = block[0];
                for q in &block[1..] {
                    for k in 0..3 {
                        r[0][k] += q[0][k];
                        r[1][k] = r[1][k].min(q[1][k]);
                        r[2][k] = r[2][k].max(q[2][k]);
                    }
                }
                r
            })
            .collect();
        if level.len() == 1 {
            return Some(level[0]);
        }
    }
}

/// The centroid: the tree sum of [`reduce_points`] divided by the count (f32, correctly
/// rounded), bitwise what the GPU's `lattice_setup` computes. TF's own reduction order is
/// unspecified; on the fixture's first step this one is within an ulp of the f64 mean.
pub fn centroid(points: &[[f32; 3]]) -> [f32; 3] {
    let n = points.len() as f32;
    reduce_points(points).map_or([0.0; 3], |r| r[0].map(|s| s / n))
}

/// The cell offsets of a corner list, x slowest and z fastest.
const CORNERS: [[i32; 3]; 8] = [
    [0, 0, 0],
    [0, 0, 1],
    [0, 1, 0],
    [0, 1, 1],
    [1, 0, 0],
    [1, 0, 1],
    [1, 1, 0],
    [1, 1, 1],
];

/// `grid_pos(points, spacing, centralize, hyst)`: every point's lower cells
/// `floor((p − c)/v − h)` first, then the upper cells `floor((p − c)/v + h)`, each
/// replaced by its 8 corners; duplicates dropped keeping the first; a node is
/// `fl(g·v) + c`.
pub fn lattice_cpu(points: &[[f32; 3]], spacing: f32) -> Vec<[f32; 3]> {
    let c = centroid(points);
    let q = |p: &[f32; 3], shift: f32| -> [i32; 3] {
        std::array::from_fn(|k| ((p[k] - c[k]) / spacing + shift).floor() as i32)
    };
    let cells = points
        .iter()
        .map(|p| q(p, -HYSTERESIS))
        .chain(points.iter().map(|p| q(p, HYSTERESIS)));
    let mut seen = HashSet::new();
    let mut nodes = Vec::new();
    for cell in cells {
        for o in CORNERS {
            let g = [cell[0] + o[0], cell[1] + o[1], cell[2] + o[2]];
            if seen.insert(g) {
                nodes.push(std::array::from_fn(|k| g[k] as f32 * spacing + c[k]));
            }
        }
    }
    nodes
}
