//! Particle sets handed to the simulation, and the out-of-scene removal rule of
//! DLF's `run_network.py`.

/// Static boundary particles with their normals (the obstacle conv's input features).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Boundary {
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
}

impl Boundary {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    pub fn append(&mut self, other: &Boundary) {
        self.positions.extend_from_slice(&other.positions);
        self.normals.extend_from_slice(&other.normals);
    }

    /// `(min, max)` over the positions; `None` when empty.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let first = *self.positions.first()?;
        Some(
            self.positions
                .iter()
                .fold((first, first), |(mut lo, mut hi), p| {
                    for k in 0..3 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                    (lo, hi)
                }),
        )
    }
}

/// Fluid particles: positions and velocities, same length.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Fluid {
    pub positions: Vec<[f32; 3]>,
    pub velocities: Vec<[f32; 3]>,
}

impl Fluid {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Appends `other` after the existing particles (DLF's `np.concatenate([pos, points])`).
    pub fn append(&mut self, other: &Fluid) {
        self.positions.extend_from_slice(&other.positions);
        self.velocities.extend_from_slice(&other.velocities);
    }
}

/// How often DLF's `run_network.py` removes fallen particles: at every step with
/// `step % 10 == 0`, after the network step.
pub const REMOVAL_INTERVAL: u32 = 10;

/// The removal rule: a particle is kept while `y > min_y` (strictly), nothing else is tested.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RemovalBounds {
    pub min_y: f32,
}

impl RemovalBounds {
    /// DLF: `min_y = min(b_y) − 0.05·(max(b_y) − min(b_y))` over all boundary points.
    /// Evaluated in f64 from the f32 points and rounded once (numpy's promotion of
    /// `0.05 * float32` differs between versions; the difference is one rounding).
    pub fn from_boundary(boundary: &Boundary) -> Option<RemovalBounds> {
        let (lo, hi) = boundary.bounds()?;
        let (lo, hi) = (lo[1] as f64, hi[1] as f64);
        Some(RemovalBounds {
            min_y: (lo - 0.05 * (hi - lo)) as f32,
        })
    }

    pub fn keeps(&self, p: [f32; 3]) -> bool {
        p[1] > self.min_y
    }
}

/// Removes, in place and order-preserving, the particles with `y <= bounds.min_y`; returns
/// how many were removed. `velocities` must be as long as `positions`.
pub fn remove_out_of_scene(
    positions: &mut Vec<[f32; 3]>,
    velocities: &mut Vec<[f32; 3]>,
    bounds: &RemovalBounds,
) -> usize {
    assert_eq!(
        positions.len(),
        velocities.len(),
        "positions and velocities differ in length"
    );
    let before = positions.len();
    let mut w = 0;
    for r in 0..before {
        if bounds.keeps(positions[r]) {
            positions[w] = positions[r];
            velocities[w] = velocities[r];
            w += 1;
        }
    }
    positions.truncate(w);
    velocities.truncate(w);
    before - w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn removal_is_strict_and_order_preserving() {
        let b = Boundary {
            positions: vec![[0.0, 0.0, 0.0], [0.0, 4.0, 0.0]],
            normals: vec![[0.0; 3]; 2],
        };
        let bounds = RemovalBounds::from_boundary(&b).unwrap();
        assert_eq!(bounds.min_y, -0.2);
        let mut p = vec![
            [0.0, 1.0, 0.0],
            [1.0, -0.2, 0.0],
            [2.0, -0.3, 0.0],
            [3.0, -0.1, 0.0],
        ];
        let mut v = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [2.0, 0.0, 0.0],
            [3.0, 0.0, 0.0],
        ];
        assert_eq!(remove_out_of_scene(&mut p, &mut v, &bounds), 2);
        assert_eq!(p, vec![[0.0, 1.0, 0.0], [3.0, -0.1, 0.0]]);
        assert_eq!(v, vec![[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]);
    }
}
