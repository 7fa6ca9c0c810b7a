//! Training data: scenes in the dataset layout (`lf generate`, or imported; see lf-data's
//! "Dataset layout"), each a sequence of frames with a static boundary, read whole and
//! cut into the paper's windows of three consecutive frames (or of N + 1 for an unroll of N
//! steps).

use std::path::{Path, PathBuf};

use lf_data::read_dataset;

use crate::{Sample, TrainError};

/// One scene: frames of positions and velocities and the boundary with its normals.
pub struct Scene {
    pub path: PathBuf,
    pub positions: Vec<Vec<[f32; 3]>>,
    pub velocities: Vec<Vec<[f32; 3]>>,
    pub box_positions: Vec<[f32; 3]>,
    pub box_normals: Vec<[f32; 3]>,
}

impl Scene {
    /// Reads and checks one dataset file: a boundary, at least three frames, and the same
    /// particle count in every frame (the windows need it).
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let (f, _) = read_dataset(path)?;
        let at = |what: &str| TrainError::invalid(path, what);
        let (Some(box_positions), Some(box_normals)) = (f.box_positions, f.box_normals) else {
            return Err(at("no /boundary points (the network needs the container)"));
        };
        if f.positions.len() < 3 {
            return Err(at(&format!(
                "{} frames; a training window needs 3",
                f.positions.len()
            )));
        }
        let n = f.positions[0].len();
        for (k, (x, v)) in f.positions.iter().zip(&f.velocities).enumerate() {
            if x.len() != n || v.len() != n {
                return Err(at(&format!(
                    "frame {k} has {} positions and {} velocities, frame 0 has {n} particles",
                    x.len(),
                    v.len()
                )));
            }
            if x.iter().chain(v).flatten().any(|c| !c.is_finite()) {
                return Err(at(&format!("frame {k} has a non-finite value")));
            }
        }
        if n == 0 {
            return Err(at("no fluid particles"));
        }
        Ok(Self {
            path: path.to_owned(),
            positions: f.positions,
            velocities: f.velocities,
            box_positions,
            box_normals,
        })
    }

    /// Windows `(k, k+1, k+2)`: one per frame but the last two.
    pub fn windows(&self) -> usize {
        self.unroll_windows(2)
    }

    /// Windows `(k, …, k+steps)` of an unroll of `steps`: one per frame but the last
    /// `steps` (none when the scene is shorter).
    pub fn unroll_windows(&self, steps: usize) -> usize {
        self.positions.len().saturating_sub(steps)
    }

    /// How far window `k` is from free fall: the mean over particles of
    /// `|x_{k+2} − 2·x_{k+1} + x_k − g·dt²|`, the part of the motion the network has to
    /// supply (large at impacts on walls and between bodies, zero in free flight).
    pub fn impact(&self, k: usize, dt: f32, gravity: [f32; 3]) -> f64 {
        let (a, b, c) = (
            &self.positions[k],
            &self.positions[k + 1],
            &self.positions[k + 2],
        );
        let g: [f64; 3] = gravity.map(|v| v as f64 * dt as f64 * dt as f64);
        let sum: f64 = (0..a.len())
            .map(|i| {
                (0..3)
                    .map(|d| {
                        let e = c[i][d] as f64 - 2.0 * b[i][d] as f64 + a[i][d] as f64 - g[d];
                        e * e
                    })
                    .sum::<f64>()
                    .sqrt()
            })
            .sum();
        sum / a.len() as f64
    }

    /// Frame `k` with the boundary, as a learned simulator takes it.
    pub fn frame(&self, k: usize) -> lf_sim::ParticleSet<'_> {
        lf_sim::ParticleSet {
            boundary_positions: &self.box_positions,
            boundary_normals: &self.box_normals,
            positions: &self.positions[k],
            velocities: &self.velocities[k],
        }
    }

    /// The training sample of an unroll of `steps` starting at frame `k`.
    pub fn sample(&self, k: usize, steps: usize) -> Sample {
        Sample {
            x0: self.positions[k].clone(),
            v0: self.velocities[k].clone(),
            targets: self.positions[k + 1..=k + steps].to_vec(),
            box_positions: self.box_positions.clone(),
            box_normals: self.box_normals.clone(),
        }
    }
}

/// The `.mcap` files of a split directory, sorted by name.
pub fn scene_files(dir: &Path) -> Result<Vec<PathBuf>, TrainError> {
    let rd = std::fs::read_dir(dir).map_err(TrainError::io(dir))?;
    let mut files: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(TrainError::invalid(dir, "no .mcap scene files"));
    }
    Ok(files)
}

/// Every scene of a split directory.
pub fn load_split(dir: &Path) -> Result<Vec<Scene>, TrainError> {
    scene_files(dir)?.iter().map(|p| Scene::load(p)).collect()
}

/// `sample` rotated by `angle` about the gravity (y) axis: positions, velocities, ground
/// truth, boundary and normals alike (the paper's augmentation).
pub fn rotate_y(s: &Sample, angle: f32) -> Sample {
    let (sn, cs) = angle.sin_cos();
    let r = |p: &Vec<[f32; 3]>| -> Vec<[f32; 3]> {
        p.iter()
            .map(|q| [cs * q[0] + sn * q[2], q[1], -sn * q[0] + cs * q[2]])
            .collect()
    };
    Sample {
        x0: r(&s.x0),
        v0: r(&s.v0),
        targets: s.targets.iter().map(r).collect(),
        box_positions: r(&s.box_positions),
        box_normals: r(&s.box_normals),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Free fall has no impact; a particle stopped dead by a wall has its whole
    /// `v·dt + g·dt²` of departure.
    #[test]
    fn impact_is_the_departure_from_free_fall() {
        let (dt, g) = (0.02f32, [0.0f32, -9.81, 0.0]);
        let fall = |k: usize, v: f32| {
            let t = k as f32 * dt;
            [0.1, 1.0 + v * t + 0.5 * g[1] * t * t, 0.0]
        };
        let mut scene = Scene {
            path: PathBuf::from("test"),
            positions: (0..3).map(|k| vec![fall(k, -2.0), fall(k, 0.5)]).collect(),
            velocities: vec![vec![[0.0; 3]; 2]; 3],
            box_positions: Vec::new(),
            box_normals: Vec::new(),
        };
        assert!(scene.impact(0, dt, g) < 1e-6, "{}", scene.impact(0, dt, g));
        // The first particle stops at frame 1: x₂ = x₁.
        scene.positions[2][0] = scene.positions[1][0];
        let x = &scene.positions;
        let want = ((x[1][0][1] - x[0][0][1]) as f64 + (g[1] * dt * dt) as f64).abs() / 2.0;
        let got = scene.impact(0, dt, g);
        assert!((got - want).abs() < 1e-6, "{got} against {want}");
    }
}
