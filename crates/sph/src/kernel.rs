//! The cubic spline kernel of SPlisHSPlasH (`SPHKernels.h`, `CubicKernel`), analytic form
//! (docs/design/dfsph.md, "Kernel and particle volume"). Support radius `h = 4r`.
//!
//! SPlisHSPlasH's default is a 10000-entry precomputed table of this same function; the
//! difference is ~1e-4 relative and deliberately not reproduced (the GPU evaluates the
//! analytic form too).

use glam::Vec3;

/// `W(r) = k(6q³ − 6q² + 1)` for `q ≤ ½`, `2k(1−q)³` for `½ < q ≤ 1`, else 0, with
/// `q = |r|/h`, `k = 8/(πh³)`; `∇W = l·q(3q − 2)·r̂/h` (`q ≤ ½`), `−l(1−q)²·r̂/h`
/// (`q > ½`), `l = 48/(πh³)`, and 0 for `|r| ≤ 1e-9` or `q > 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CubicKernel {
    /// Support radius `h` (SPlisHSPlasH `m_radius`).
    pub radius: f32,
    k: f32,
    l: f32,
    w_zero: f32,
}

impl CubicKernel {
    pub fn new(radius: f32) -> Self {
        let h3 = radius * radius * radius;
        let pi = std::f32::consts::PI;
        let mut kernel = CubicKernel {
            radius,
            k: 8.0 / (pi * h3),
            l: 48.0 / (pi * h3),
            w_zero: 0.0,
        };
        kernel.w_zero = kernel.w_scalar(0.0);
        kernel
    }

    /// The kernel of particle radius `r`: support `4r` (`Simulation::setParticleRadius`).
    pub fn for_particle_radius(r: f32) -> Self {
        Self::new(4.0 * r)
    }

    /// `k = 8/(πh³)`, the scale of `W` (the GPU stages get it from here, same bits).
    pub fn k(&self) -> f32 {
        self.k
    }

    /// `l = 48/(πh³)`, the scale of `∇W`.
    pub fn l(&self) -> f32 {
        self.l
    }

    /// `W(0)` (SPlisHSPlasH `W_zero`), the self contribution.
    pub fn w_zero(&self) -> f32 {
        self.w_zero
    }

    /// `W` at distance `r = |x|`.
    pub fn w_scalar(&self, r: f32) -> f32 {
        let q = r / self.radius;
        if q <= 1.0 {
            if q <= 0.5 {
                let q2 = q * q;
                let q3 = q2 * q;
                self.k * (6.0 * q3 - 6.0 * q2 + 1.0)
            } else {
                let f = 1.0 - q;
                self.k * (2.0 * (f * f * f))
            }
        } else {
            0.0
        }
    }

    /// `W(x)`.
    pub fn w(&self, x: Vec3) -> f32 {
        self.w_scalar(x.length())
    }

    /// `∇W(x)` (gradient with respect to the first argument of `x = x_i − x_j`).
    pub fn grad_w(&self, x: Vec3) -> Vec3 {
        let rl = x.length();
        let q = rl / self.radius;
        if rl > 1.0e-9 && q <= 1.0 {
            let gradq = (x / rl) / self.radius;
            if q <= 0.5 {
                (self.l * q * (3.0 * q - 2.0)) * gradq
            } else {
                let f = 1.0 - q;
                (self.l * (-f * f)) * gradq
            }
        } else {
            Vec3::ZERO
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const R: f32 = 0.025;

    fn lattice(spacing: f32, n: i32) -> Vec<Vec3> {
        let mut out = Vec::new();
        for i in -n..=n {
            for j in -n..=n {
                for k in -n..=n {
                    out.push(Vec3::new(i as f32, j as f32, k as f32) * spacing);
                }
            }
        }
        out
    }

    #[test]
    fn values_at_breakpoints() {
        let k = CubicKernel::for_particle_radius(R);
        assert_eq!(k.radius, 0.1);
        let kk = 8.0 / (std::f32::consts::PI * 0.001);
        assert!((k.w_zero() - kk).abs() <= 1e-6 * kk);
        // Continuous at q = 1/2: k(6/8 − 6/4 + 1) = k/4 = 2k(1/2)³.
        let below = k.w_scalar(0.05 * (1.0 - 1e-6));
        assert!((below - kk / 4.0).abs() < 1e-3 * kk);
        assert!((k.w_scalar(0.05) - kk / 4.0).abs() < 1e-5 * kk);
        assert_eq!(k.w_scalar(0.1), 0.0);
        assert_eq!(k.w_scalar(0.1001), 0.0);
        assert_eq!(k.grad_w(Vec3::ZERO), Vec3::ZERO);
        assert_eq!(k.grad_w(Vec3::new(0.0, 0.11, 0.0)), Vec3::ZERO);
    }

    #[test]
    fn normalisation_on_a_2r_lattice() {
        // Σ_j V W(x_j) at a lattice point, spacing 2r = h/2.
        let k = CubicKernel::for_particle_radius(R);
        let d = 2.0 * R;
        let sum: f32 = lattice(d, 3).iter().map(|&x| d * d * d * k.w(x)).sum();
        // With V = (2r)³ the 2r lattice over-counts; SPlisHSPlasH's V = 0.8·(2r)³ makes
        // such a lattice sit slightly below rest density.
        eprintln!("Σ (2r)³ W = {sum}, Σ 0.8(2r)³ W = {}", 0.8 * sum);
        assert!((sum - 1.0).abs() < 0.03, "Σ V W = {sum}");
        // A finer lattice converges to the integral (= 1).
        let fine = R / 2.0;
        let sum_fine: f32 = lattice(fine, 9)
            .iter()
            .map(|&x| fine * fine * fine * k.w(x))
            .sum();
        assert!((sum_fine - 1.0).abs() < 1e-3, "fine Σ V W = {sum_fine}");
    }

    #[test]
    fn gradient_is_odd_and_matches_finite_differences() {
        let k = CubicKernel::for_particle_radius(R);
        let mut s = 12345u32;
        let mut rnd = || {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            (s >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
        };
        for _ in 0..200 {
            let x = Vec3::new(rnd(), rnd(), rnd()) * 0.06;
            let g = k.grad_w(x);
            assert_eq!(k.grad_w(-x), -g, "∇W(−x) = −∇W(x) exactly");
            assert!(g.dot(x) <= 0.0, "W decreases outward");
            let e = 1e-4f64;
            let w64 = |y: Vec3| k.w(y) as f64;
            for a in 0..3 {
                let mut dx = Vec3::ZERO;
                dx[a] = e as f32;
                let fd = (w64(x + dx) - w64(x - dx)) / (2.0 * e);
                let scale = k.w_zero() as f64 / k.radius as f64;
                assert!(
                    (fd - g[a] as f64).abs() < 2e-2 * scale,
                    "axis {a}: fd {fd} vs {}",
                    g[a]
                );
            }
        }
        // Σ_j ∇W(x_i − x_j) vanishes on a symmetric lattice.
        let sum = lattice(2.0 * R, 3)
            .iter()
            .fold(Vec3::ZERO, |acc, &x| acc + k.grad_w(x));
        assert!(sum.length() < 1e-3 * k.w_zero() / k.radius, "{sum}");
    }
}
