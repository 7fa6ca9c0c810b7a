//! Training noise (Sanchez-Gonzalez et al. 2020, §"Training noise"): the inputs of a
//! sample, `x0` and `v0`, are perturbed with Gaussian noise while the targets stay the
//! ground truth, so the network learns to undo small errors of the kind a rollout
//! accumulates (particles too close, a particle inside a wall) instead of seeing only
//! the solver's clean states. Off by default: the paper trains without it.

use crate::{Sample, SplitMix64};

/// Standard deviations per component: `position` in m on `x0`, `velocity` in m/s on `v0`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrainingNoise {
    pub position: f32,
    pub velocity: f32,
}

impl TrainingNoise {
    pub fn is_off(&self) -> bool {
        self.position == 0.0 && self.velocity == 0.0
    }

    /// A clear error for a negative or non-finite deviation.
    pub fn validate(&self) -> Result<(), crate::TrainError> {
        for (name, s) in [("position", self.position), ("velocity", self.velocity)] {
            if !(s.is_finite() && s >= 0.0) {
                return Err(crate::TrainError::Noise { name, sigma: s });
            }
        }
        Ok(())
    }

    /// Adds the noise to `s.x0` and `s.v0` in place, particle by particle, x then y then
    /// z, positions first; a zero deviation draws nothing (the stream is unchanged).
    pub fn apply(&self, s: &mut Sample, rng: &mut SplitMix64) {
        for (sigma, field) in [(self.position, &mut s.x0), (self.velocity, &mut s.v0)] {
            if sigma == 0.0 {
                continue;
            }
            for p in field.iter_mut() {
                for c in p.iter_mut() {
                    *c = (*c as f64 + sigma as f64 * rng.normal()) as f32;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: usize) -> Sample {
        let p: Vec<[f32; 3]> = (0..n).map(|i| [i as f32, 0.5, -1.0]).collect();
        Sample {
            x0: p.clone(),
            v0: p.clone(),
            targets: vec![p.clone(); 3],
            box_positions: p.clone(),
            box_normals: p,
        }
    }

    #[test]
    fn perturbs_only_the_inputs_with_the_asked_deviations() {
        let clean = sample(20_000);
        let mut s = clean.clone();
        let noise = TrainingNoise {
            position: 0.002,
            velocity: 0.05,
        };
        noise.apply(&mut s, &mut SplitMix64::new(1));
        assert_eq!(
            (&s.targets, &s.box_positions, &s.box_normals),
            (&clean.targets, &clean.box_positions, &clean.box_normals)
        );
        for (got, want, sigma) in [
            (&s.x0, &clean.x0, noise.position),
            (&s.v0, &clean.v0, noise.velocity),
        ] {
            let d: Vec<f64> = got
                .iter()
                .zip(want)
                .flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]) as f64))
                .collect();
            let rms = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
            // 60k draws: the sample deviation is within 1 % of σ (±3 standard errors).
            assert!(
                (rms / sigma as f64 - 1.0).abs() < 0.01,
                "rms {rms}, σ {sigma}"
            );
        }
    }

    #[test]
    fn zero_noise_draws_nothing_and_bad_deviations_are_refused() {
        let mut s = sample(10);
        let mut rng = SplitMix64::new(5);
        TrainingNoise::default().apply(&mut s, &mut rng);
        assert_eq!(s, sample(10));
        assert_eq!(rng.state(), SplitMix64::new(5).state());
        let only_v = TrainingNoise {
            position: 0.0,
            velocity: 0.1,
        };
        only_v.apply(&mut s, &mut rng);
        assert_eq!(s.x0, sample(10).x0);
        assert_ne!(s.v0, sample(10).v0);
        for bad in [-0.1, f32::NAN, f32::INFINITY] {
            let e = TrainingNoise {
                position: bad,
                velocity: 0.0,
            }
            .validate()
            .unwrap_err()
            .to_string();
            assert!(e.contains("position"), "{e}");
        }
    }
}
