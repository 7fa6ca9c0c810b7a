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

/// The centroid and the corner candidates of spec §3, in its order: every point's lower
/// cell `floor((p − c)/v − h)` first, then the upper cells `floor((p − c)/v + h)`, each
/// replaced by its 8 corners (candidate `8·entry + corner`).
pub fn corner_candidates(points: &[[f32; 3]], spacing: f32) -> ([f32; 3], Vec<[i32; 3]>) {
    let c = centroid(points);
    let q = |p: &[f32; 3], shift: f32| -> [i32; 3] {
        std::array::from_fn(|k| ((p[k] - c[k]) / spacing + shift).floor() as i32)
    };
    let cells = points
        .iter()
        .map(|p| q(p, -HYSTERESIS))
        .chain(points.iter().map(|p| q(p, HYSTERESIS)));
    let corners = cells
        .flat_map(|cell| CORNERS.map(|o| [cell[0] + o[0], cell[1] + o[1], cell[2] + o[2]]))
        .collect();
    (c, corners)
}

/// `grid_pos(points, spacing, centralize, hyst)`: the corner candidates
/// ([`corner_candidates`]), duplicates dropped keeping the first; a node is `fl(g·v) + c`.
pub fn lattice_cpu(points: &[[f32; 3]], spacing: f32) -> Vec<[f32; 3]> {
    let (c, corners) = corner_candidates(points, spacing);
    let mut seen = HashSet::new();
    corners
        .into_iter()
        .filter(|g| seen.insert(*g))
        .map(|g| std::array::from_fn(|k| g[k] as f32 * spacing + c[k]))
        .collect()
}

/// Slots of a lattice's sparse key table for a P0 of at most `upper` points: twice its
/// 16 candidates a point, so the load stays at most 1/2, within `max_slots` (one storage
/// binding of u32; the candidates' flags, one u32 each, fit it, so the table still holds
/// every key).
pub fn table_slots(upper: usize, max_slots: usize) -> usize {
    (32 * upper).min(max_slots).max(1)
}

/// The key table's hash of a corner (`key_hash` in `shaders/dmcf_points.wgsl`): the
/// spatial-hash primes of Teschner et al., then murmur3's 32-bit finaliser.
pub fn key_hash(g: [i32; 3]) -> u32 {
    let u = g.map(|v| v as u32);
    let mut h = u[0].wrapping_mul(73_856_093)
        ^ u[1].wrapping_mul(19_349_663)
        ^ u[2].wrapping_mul(83_492_791);
    h = (h ^ (h >> 16)).wrapping_mul(0x85eb_ca6b);
    h = (h ^ (h >> 13)).wrapping_mul(0xc2b2_ae35);
    h ^ (h >> 16)
}

/// The GPU's sparse key table (`lattice_claim`, `lattice_flag`): every candidate claims
/// its corner in a table of `slots` (open addressing, linear probing from
/// `key_hash mod slots`; a slot holds `!j` of a candidate j, 0 empty; an empty slot is
/// taken, one whose candidate has the same corner keeps the larger `!j`), the claims made
/// in `order` (a permutation of the candidates: the GPU's invocations interleave in any);
/// then a candidate is kept iff its corner's slot holds it. The flags are `tf.unique`'s
/// first occurrences in every order, the slots of the keys are not. `None` when the
/// table cannot hold every corner.
pub fn unique_first_hashed(
    corners: &[[i32; 3]],
    slots: usize,
    order: impl IntoIterator<Item = usize>,
) -> Option<Vec<bool>> {
    let mut table = vec![0u32; slots];
    let slot_of = |table: &[u32], k: [i32; 3]| -> Option<usize> {
        let mut h = key_hash(k) as usize % slots;
        for _ in 0..slots {
            let t = table[h];
            if t == 0 || corners[!t as usize] == k {
                return Some(h);
            }
            h = (h + 1) % slots;
        }
        None
    };
    for j in order {
        let h = slot_of(&table, corners[j])?;
        table[h] = table[h].max(!(j as u32));
    }
    (0..corners.len())
        .map(|j| slot_of(&table, corners[j]).map(|h| table[h] == !(j as u32)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sparse table's flags are the first occurrences whatever the claims' order and
    /// however full the table (down to one slot a key), and give [`lattice_cpu`]'s nodes.
    #[test]
    fn hashed_table_keeps_the_first_candidate_in_any_order() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut points: Vec<[f32; 3]> = (0..300)
            .map(|_| std::array::from_fn(|_| (next() % 2000) as f32 / 1000.0 - 1.0))
            .collect();
        // A point far off and points on lattice planes.
        points.push([900.0, -4000.0, 12.5]);
        points.extend((0..40).map(|i| [0.05 * i as f32, 0.1 * (i % 7) as f32, 0.0]));
        for spacing in [0.05f32, 0.1] {
            let (c, corners) = corner_candidates(&points, spacing);
            let mut seen = HashSet::new();
            let want: Vec<bool> = corners.iter().map(|g| seen.insert(*g)).collect();
            let distinct = seen.len();
            let mut shuffled: Vec<usize> = (0..corners.len()).collect();
            for i in (1..shuffled.len()).rev() {
                shuffled.swap(i, next() as usize % (i + 1));
            }
            let n = corners.len();
            let orders: [Vec<usize>; 3] = [(0..n).collect(), (0..n).rev().collect(), shuffled];
            for slots in [
                table_slots(points.len(), usize::MAX),
                distinct + 1,
                distinct,
            ] {
                for order in &orders {
                    let flags = unique_first_hashed(&corners, slots, order.iter().copied());
                    assert_eq!(flags.as_ref(), Some(&want), "{slots} slots");
                }
            }
            assert_eq!(unique_first_hashed(&corners, distinct - 1, 0..n), None);
            let nodes: Vec<[f32; 3]> = corners
                .iter()
                .zip(&want)
                .filter(|(_, keep)| **keep)
                .map(|(g, _)| std::array::from_fn(|k| g[k] as f32 * spacing + c[k]))
                .collect();
            let bits = |v: &[[f32; 3]]| -> Vec<[u32; 3]> {
                v.iter().map(|p| p.map(f32::to_bits)).collect()
            };
            assert_eq!(bits(&nodes), bits(&lattice_cpu(&points, spacing)));
        }
    }
}
