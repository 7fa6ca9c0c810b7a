//! The Open3D reference rollouts (`fixtures/dlf/dlf_rollout_*.safetensors`), the
//! paper's rollout metric, and the container box rollouts are judged stable against.

use std::path::Path;

use glam::DVec3;
use lf_scene::PointGrid;

use crate::WeightsError;

/// A rollout of the pretrained network computed by Open3D's own ops.
pub struct RolloutFixture {
    pub fluid_positions0: Vec<[f32; 3]>,
    pub fluid_velocities0: Vec<[f32; 3]>,
    pub box_positions: Vec<[f32; 3]>,
    pub box_normals: Vec<[f32; 3]>,
    /// `trajectory[k]` are the positions after `trajectory_steps[k]` steps.
    pub trajectory: Vec<Vec<[f32; 3]>>,
    pub trajectory_steps: Vec<i32>,
    pub n_fluid_neighbors_step1: Vec<f32>,
}

fn err(path: &Path, name: &str, message: impl Into<String>) -> WeightsError {
    WeightsError::Tensor {
        path: path.to_owned(),
        name: name.into(),
        message: message.into(),
    }
}

/// Reads one tensor as rows of `D` values.
pub fn rows<T: bytemuck::Pod, const D: usize>(
    st: &safetensors::SafeTensors<'_>,
    path: &Path,
    name: &str,
) -> Result<Vec<[T; D]>, WeightsError> {
    let view = st.tensor(name).map_err(|_| err(path, name, "missing"))?;
    let flat: Vec<T> = bytemuck::pod_collect_to_vec(view.data());
    if !flat.len().is_multiple_of(D) {
        return Err(err(
            path,
            name,
            format!("expected rows of {D}, found shape {:?}", view.shape()),
        ));
    }
    Ok(flat
        .chunks_exact(D)
        .map(|c| std::array::from_fn(|i| c[i]))
        .collect())
}

impl RolloutFixture {
    pub fn load(path: &Path) -> Result<Self, WeightsError> {
        let bytes = std::fs::read(path).map_err(|e| WeightsError::Io {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        let st =
            safetensors::SafeTensors::deserialize(&bytes).map_err(|e| WeightsError::Format {
                path: path.to_owned(),
                message: e.to_string(),
            })?;
        let traj: Vec<[f32; 3]> = rows(&st, path, "trajectory")?;
        let steps: Vec<[i32; 1]> = rows(&st, path, "trajectory_steps")?;
        let n = traj.len() / steps.len().max(1);
        Ok(Self {
            fluid_positions0: rows(&st, path, "fluid_positions0")?,
            fluid_velocities0: rows(&st, path, "fluid_velocities0")?,
            box_positions: rows(&st, path, "box_positions")?,
            box_normals: rows(&st, path, "box_normals")?,
            trajectory: traj.chunks(n.max(1)).map(|c| c.to_vec()).collect(),
            trajectory_steps: steps.into_iter().map(|[s]| s).collect(),
            // The CConv fixtures' only (DMCF's have none).
            n_fluid_neighbors_step1: match st.tensor("n_fluid_neighbors_step1") {
                Ok(_) => rows::<f32, 1>(&st, path, "n_fluid_neighbors_step1")?
                    .into_iter()
                    .map(|[c]| c)
                    .collect(),
                Err(_) => Vec::new(),
            },
        })
    }
}

/// Largest per-particle distance between two equally ordered point sets.
pub fn max_position_error(a: &[[f32; 3]], b: &[[f32; 3]]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(p, q)| {
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
        })
        .fold(0.0, f32::max)
}

/// The paper's rollout metric: the mean over `reference` particles of the distance to the
/// nearest `predicted` particle (order-free, so it suits chaotic late frames).
pub fn mean_nearest_distance(reference: &[[f32; 3]], predicted: &[[f32; 3]]) -> f64 {
    if reference.is_empty() || predicted.is_empty() {
        return f64::NAN;
    }
    // A grid of cell 0.05 m over `predicted`; search rings outward until the ring's
    // inner distance exceeds the best found.
    let cell = 0.05f64;
    let dvec = |p: &[f32; 3]| DVec3::from_array(p.map(f64::from));
    let grid = PointGrid::of(predicted.iter().map(dvec), cell);
    let mut total = 0.0;
    for p in reference.iter().map(dvec) {
        let k = grid.cell_of(p);
        let mut best = f64::INFINITY;
        for ring in 0i64.. {
            if (ring - 1).max(0) as f64 * cell > best.sqrt() {
                break;
            }
            // Far from every point (a shell of more cells than points): brute force.
            if (2 * ring + 1).pow(3) as usize > 27 + predicted.len() {
                let d2 = grid.points().iter().map(|q| q.distance_squared(p));
                best = d2.fold(f64::INFINITY, f64::min);
                break;
            }
            grid.visit(k, ring..=ring, |_, q| {
                best = best.min(q.distance_squared(p))
            });
        }
        total += best.sqrt();
    }
    total / reference.len() as f64
}

/// The container as rollouts judge stability: the bounding box of its boundary particles.
/// A fluid particle beyond any face has left it (the box is exact for box containers and
/// lenient for rounded or sloped ones).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContainerBox {
    pub lo: [f32; 3],
    pub hi: [f32; 3],
}

impl ContainerBox {
    /// The bounding box of `boundary` (an empty boundary gives an empty box: every
    /// particle is outside it).
    pub fn of(boundary: &[[f32; 3]]) -> Self {
        let (lo, hi) = boundary.iter().fold(
            ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]),
            |(lo, hi), q| {
                (
                    std::array::from_fn(|a| lo[a].min(q[a])),
                    std::array::from_fn(|a| hi[a].max(q[a])),
                )
            },
        );
        ContainerBox { lo, hi }
    }

    /// Whether `p` lies beyond a face (a non-finite coordinate does not count here;
    /// callers check finiteness first).
    pub fn is_outside(&self, p: &[f32; 3]) -> bool {
        (0..3).any(|a| p[a] < self.lo[a] || p[a] > self.hi[a])
    }

    /// How many of `x` lie outside.
    pub fn count_outside(&self, x: &[[f32; 3]]) -> usize {
        x.iter().filter(|p| self.is_outside(p)).count()
    }

    /// The first face `p` lies beyond, in the order x−, x+, y−, y+, z−, z+: its axis and
    /// whether it is the upper one.
    pub fn face_crossed(&self, p: &[f32; 3]) -> Option<(usize, bool)> {
        (0..3).find_map(|a| {
            (p[a] < self.lo[a] || p[a] > self.hi[a]).then_some((a, p[a] > self.hi[a]))
        })
    }

    /// The smallest distance of any of `x` to a face (negative for a particle outside;
    /// infinite for no particles).
    pub fn clearance(&self, x: &[[f32; 3]]) -> f32 {
        x.iter()
            .flat_map(|p| (0..3).flat_map(move |a| [p[a] - self.lo[a], self.hi[a] - p[a]]))
            .fold(f32::INFINITY, f32::min)
    }

    /// Particles beyond each face: x−, x+, y−, y+, z−, z+ (one particle may count twice).
    pub fn crossed_faces(&self, x: &[[f32; 3]]) -> [usize; 6] {
        let mut c = [0; 6];
        for p in x {
            for a in 0..3 {
                c[2 * a] += (p[a] < self.lo[a]) as usize;
                c[2 * a + 1] += (p[a] > self.hi[a]) as usize;
            }
        }
        c
    }
}

/// The gravity every simulator of the engine applies (the networks' configs, DFSPH's).
pub const GRAVITY: [f32; 3] = [0.0, -9.81, 0.0];

/// The fluid's momentum change over one step beyond gravity's, per particle, with unit
/// masses: `‖Σ_i (v'_i − v_i) − N·g·dt‖ / N` (m/s), in f64. What the step's interactions
/// added: walls push the fluid, and a network whose correction is not antisymmetric
/// (CConv) adds momentum between fluid particles too, where DMCF's cannot: away from the
/// walls its drift is rounding (issue 29, item 4).
pub fn momentum_drift(before: &[[f32; 3]], after: &[[f32; 3]], gravity: [f32; 3], dt: f64) -> f64 {
    assert_eq!(
        before.len(),
        after.len(),
        "the same particles before and after"
    );
    if before.is_empty() {
        return 0.0;
    }
    let n = before.len() as f64;
    let d: [f64; 3] = std::array::from_fn(|a| {
        let change: f64 = (before.iter().zip(after))
            .map(|(b, q)| q[a] as f64 - b[a] as f64)
            .sum();
        change - n * gravity[a] as f64 * dt
    });
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() / n
}

#[cfg(test)]
mod momentum_tests {
    use super::*;

    #[test]
    fn gravity_alone_drifts_nothing_and_a_push_is_measured() {
        let v = vec![[0.5, -1.0, 0.25]; 4];
        let dt = 0.02;
        let fallen: Vec<[f32; 3]> = (v.iter())
            .map(|p| std::array::from_fn(|a| p[a] + GRAVITY[a] * dt as f32))
            .collect();
        assert!(momentum_drift(&v, &fallen, GRAVITY, dt) < 1e-6);
        // Equal and opposite pushes conserve momentum; one push does not.
        let mut pair = fallen.clone();
        pair[0][0] += 0.3;
        pair[1][0] -= 0.3;
        assert!(momentum_drift(&v, &pair, GRAVITY, dt) < 1e-6);
        pair[2][2] += 0.4;
        let d = momentum_drift(&v, &pair, GRAVITY, dt);
        assert!((d - 0.1).abs() < 1e-6, "{d}");
        let b = ContainerBox {
            lo: [0.0; 3],
            hi: [1.0; 3],
        };
        assert_eq!(b.clearance(&[[0.5, 0.25, 0.9]]), 0.100000024);
        assert!(b.clearance(&[[1.5, 0.5, 0.5]]) < 0.0);
    }
}

#[cfg(test)]
mod nearest_tests {
    use lf_scene::rng::SplitMix64;

    #[test]
    fn the_grid_search_equals_brute_force_bit_for_bit() {
        let mut rng = SplitMix64::new(3);
        let mut cloud = |n, a: f32| -> Vec<[f32; 3]> {
            (0..n)
                .map(|_| [0; 3].map(|_| rng.uniform_f32(-a, a)))
                .collect()
        };
        // Some reference particles far from all: the brute-force path.
        let (mut reference, predicted) = (cloud(300, 0.5), cloud(400, 0.5));
        reference.extend(cloud(5, 30.0));
        let brute: f64 = (reference.iter())
            .map(|p| {
                let d2 = predicted.iter().map(|q| {
                    (0..3)
                        .map(|a| (p[a] as f64 - q[a] as f64).powi(2))
                        .sum::<f64>()
                });
                d2.fold(f64::INFINITY, f64::min).sqrt()
            })
            .sum();
        let got = super::mean_nearest_distance(&reference, &predicted);
        assert_eq!(got, brute / reference.len() as f64);
    }
}

#[cfg(test)]
mod container_tests {
    use super::ContainerBox;

    #[test]
    fn outside_is_beyond_a_face_of_the_boundary_box() {
        let b = ContainerBox::of(&[[-1.0, 0.0, -1.0], [1.0, 4.0, 1.0], [0.0, 2.0, 0.5]]);
        assert_eq!((b.lo, b.hi), ([-1.0, 0.0, -1.0], [1.0, 4.0, 1.0]));
        let x = [
            [0.0, 0.0, 0.0],   // on the floor: inside (faces are inclusive)
            [1.0, 4.0, 1.0],   // the far corner: inside
            [0.0, -1e-3, 0.0], // below the floor
            [1.5, 5.0, 0.0],   // beyond x+ and y+
            [0.0, 1.0, -1.01], // beyond z−
        ];
        assert_eq!(b.count_outside(&x), 3);
        assert_eq!(b.crossed_faces(&x), [0, 1, 1, 1, 1, 0]);
        let faces: Vec<_> = x.iter().map(|p| b.face_crossed(p)).collect();
        assert_eq!(
            faces,
            [
                None,
                None,
                Some((1, false)),
                Some((0, true)),
                Some((2, false))
            ]
        );
        assert_eq!(ContainerBox::of(&[]).count_outside(&x[..1]), 1);
    }
}
