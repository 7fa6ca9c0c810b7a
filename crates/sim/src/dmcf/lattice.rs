//! The coarse point sets of DMCF's HRNet (docs/design/dmcf.md, "Coarse point sets"): the
//! corners of the lattice cells that hold each point shifted by ± the hysteresis, on a
//! lattice anchored at the points' centroid, each corner once, in first-seen order.

use std::collections::HashSet;

use super::HYSTERESIS;

/// The centroid, summed in f64 and rounded once (TF's reduction order is unspecified;
/// this is the correctly rounded mean up to the f64 sum's own error).
pub fn centroid(points: &[[f32; 3]]) -> [f32; 3] {
    let mut s = [0f64; 3];
    for p in points {
        for k in 0..3 {
            s[k] += f64::from(p[k]);
        }
    }
    let n = points.len().max(1) as f64;
    s.map(|x| (x / n) as f32)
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
