//! Shared by lf-train's tests: the adapter, small synthetic samples and error measures.
#![allow(dead_code, unused_imports)]

pub mod diff;

pub use lf_test_support::gpu;
use lf_train::{Sample, SplitMix64};

/// `‖a − b‖ / ‖b‖` in f64.
pub fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let (mut d, mut n) = (0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        d += (*x as f64 - *y as f64).powi(2);
        n += (*y as f64).powi(2);
    }
    (d / n.max(f64::MIN_POSITIVE)).sqrt()
}

/// Boundary points of an open box `[0, 0.6] × [0, ·] × [0, 0.6]` (floor and four walls,
/// 0.04 apart) with normals into the box.
pub fn open_box() -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let (mut p, mut n) = (Vec::new(), Vec::new());
    let s = 0.04f32;
    let m = 16;
    for i in 0..m {
        for j in 0..m {
            let (a, b) = (i as f32 * s, j as f32 * s);
            p.push([a, 0.0, b]);
            n.push([0.0, 1.0, 0.0]);
            if j < 10 {
                for (pos, nor) in [
                    ([0.0, b, a], [1.0, 0.0, 0.0]),
                    ([0.6, b, a], [-1.0, 0.0, 0.0]),
                    ([a, b, 0.0], [0.0, 0.0, 1.0]),
                    ([a, b, 0.6], [0.0, 0.0, -1.0]),
                ] {
                    if b > 0.0 {
                        p.push(pos);
                        n.push(nor);
                    }
                }
            }
        }
    }
    (p, n)
}

/// A jittered `k³` block of fluid near the floor with random velocities, and ground truth
/// up to 3 cm off the ballistic path: distances well above f32's resolution of positions
/// keep the loss's rounding far below what finite differences resolve.
pub fn sample(k: usize, seed: u64) -> Sample {
    unroll_sample(k, seed, 2)
}

/// As [`sample`], with the ground truth of `steps` steps.
pub fn unroll_sample(k: usize, seed: u64, steps: usize) -> Sample {
    let mut rng = SplitMix64::new(seed);
    let mut u = |a: f32| rng.uniform_f32(-a, a);
    let (box_positions, box_normals) = open_box();
    let mut x0 = Vec::new();
    let mut v0 = Vec::new();
    for i in 0..k {
        for j in 0..k {
            for l in 0..k {
                let at = |q: usize| 0.06 + 0.05 * q as f32;
                x0.push([at(i) + u(0.005), at(j) - 0.03 + u(0.005), at(l) + u(0.005)]);
                v0.push([u(0.5), u(0.5), u(0.5)]);
            }
        }
    }
    let dt = 0.02;
    let next = |x: &[[f32; 3]], u: &mut dyn FnMut(f32) -> f32| -> Vec<[f32; 3]> {
        x.iter()
            .zip(&v0)
            .map(|(p, v)| std::array::from_fn(|a| p[a] + dt * v[a] + u(0.03)))
            .collect()
    };
    let mut targets: Vec<Vec<[f32; 3]>> = Vec::new();
    for _ in 0..steps {
        let x = next(targets.last().unwrap_or(&x0), &mut u);
        targets.push(x);
    }
    Sample {
        x0,
        v0,
        targets,
        box_positions,
        box_normals,
    }
}
