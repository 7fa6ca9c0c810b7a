//! DMCF's training sample on the CPU: the loss's gradient against an f64 evaluation, and
//! the unroll's chain (step to step through positions and velocities) against exact
//! difference quotients.

use lf_sim::dmcf::Dmcf;
use lf_test_support::Rng;
use lf_train::dmcf::{Boundary, step_loss_cpu, step_loss_grad_cpu, unroll_cpu};

/// The loss's gradient against central differences of the same loss in f64.
#[test]
fn loss_gradient_matches_f64_differences() {
    let mut rng = Rng::new(3);
    let n = 50;
    let pred: Vec<[f32; 3]> = (0..n).map(|_| [rng.sym(), rng.sym(), rng.sym()]).collect();
    let gt: Vec<[f32; 3]> = pred
        .iter()
        .map(|p| p.map(|x| x + 0.01 * rng.sym()))
        .collect();
    let counts: Vec<f32> = (0..n).map(|i| (i % 30) as f32).collect();
    let f64_loss = |p: &[[f64; 3]]| -> f64 {
        let terms: f64 = p
            .iter()
            .zip(&gt)
            .zip(&counts)
            .map(|((p, g), &c)| {
                let d2: f64 = (0..3).map(|k| (p[k] - f64::from(g[k])).powi(2)).sum();
                (-0.025 * f64::from(c)).exp() * (d2 + 1e-9).sqrt()
            })
            .sum();
        128.0 * terms / n as f64
    };
    let l32 = f64::from(step_loss_cpu(&pred, &gt, &counts));
    let p64: Vec<[f64; 3]> = pred.iter().map(|p| p.map(f64::from)).collect();
    assert!((l32 - f64_loss(&p64)).abs() <= 1e-6 * l32, "loss {l32}");
    let g = step_loss_grad_cpu(&pred, &gt, &counts, 1.0);
    for i in [0, 7, 31, 49] {
        for k in 0..3 {
            let h = 1e-7;
            let (mut a, mut b) = (p64.clone(), p64.clone());
            a[i][k] += h;
            b[i][k] -= h;
            let numeric = (f64_loss(&a) - f64_loss(&b)) / (2.0 * h);
            let e = (numeric - f64::from(g[i][k])).abs() / numeric.abs();
            assert!(e <= 1e-5, "particle {i} axis {k}: {} vs {numeric}", g[i][k]);
        }
    }
}

/// A two-step unroll with the loss `Σ_t Σ_i g_t,i · x'_t,i` on each step's frozen geometry
/// and ReLU patterns is a polynomial of degree 2 in any one tensor (each step's output is
/// linear in its inputs' values and in the tensor) and affine in v0, so central difference
/// quotients at a full-size step are its exact derivatives, up to f32 rounding of the
/// forwards (a few 1e-7 of the loss's terms). The gradient must match them within 1e-3
/// of itself plus 1e-6 of the terms, for a spread of tensors and for v0 through both steps.
#[test]
fn unroll_gradient_matches_exact_quotients() {
    let Some(dir) = lf_test_support::shared("fixtures/dmcf") else {
        return;
    };
    let path = dir.join("dmcf_liquid3d.safetensors");
    let w = Dmcf::from_bytes(&std::fs::read(&path).unwrap(), &path).unwrap();
    let mut rng = Rng::new(32);
    let [x, v, floor, normals] = lf_test_support::block_over_floor(&mut rng);
    let boundary = Boundary {
        positions: &floor,
        normals: &normals,
    };
    let g: Vec<Vec<[f32; 3]>> = (0..2)
        .map(|_| (0..64).map(|_| [rng.sym(), rng.sym(), rng.sym()]).collect())
        .collect();
    // Σ g·x' in f64 (the gradient g), the terms' size for the tolerance.
    let linear = |t: usize, pred: &[[f32; 3]], _n: &[f32]| {
        let l: f64 = pred
            .iter()
            .zip(&g[t])
            .map(|(p, g)| {
                (0..3)
                    .map(|k| f64::from(p[k]) * f64::from(g[k]))
                    .sum::<f64>()
            })
            .sum();
        (l as f32, g[t].clone())
    };
    let weights = [1.0, 1.0];
    let base = unroll_cpu(&w, boundary, (&x, &v), &weights, &linear, None);
    let frozen = base.steps.clone();
    // The loss of the frozen unroll, summed in f64 from each step's positions (the f32
    // loss would lose the digits the quotients need).
    let loss_f64 = |w: &Dmcf, v: &[[f32; 3]]| -> f64 {
        let acc = std::cell::Cell::new(0f64);
        let capture = |t: usize, pred: &[[f32; 3]], _n: &[f32]| {
            let l: f64 = pred
                .iter()
                .zip(&g[t])
                .map(|(p, g)| {
                    (0..3)
                        .map(|k| f64::from(p[k]) * f64::from(g[k]))
                        .sum::<f64>()
                })
                .sum();
            acc.set(acc.get() + l / 2.0);
            (0.0, g[t].clone())
        };
        unroll_cpu(w, boundary, (&x, v), &weights, &capture, Some(&frozen));
        acc.get()
    };
    let scale: f64 = g
        .iter()
        .flatten()
        .map(|g| g.iter().map(|x| f64::from(x.abs())).sum::<f64>())
        .sum();
    let check = |what: &str, analytic: f64, plus: f64, minus: f64| {
        let quotient = (plus - minus) / 2.0;
        let e = (quotient - analytic).abs() / (analytic.abs() + 1e-6 * scale);
        println!("{what}: analytic {analytic:.6e}, quotient {quotient:.6e}, {e:.1e}");
        assert!(
            (quotient - analytic).abs() <= 1e-3 * analytic.abs() + 1e-6 * scale,
            "{what}: analytic {analytic:e}, quotient {quotient:e}"
        );
    };
    for name in [
        "fluid_conv.kernel",
        "obs_dense.bias",
        "conv110_0.kernel",
        "conv210_2.kernel",
        "dense220_2.kernel",
        "conv300_0.kernel",
        "sym_conv0.kernel",
    ] {
        let value = w.get(name);
        let rms = (value.iter().map(|x| x * x).sum::<f32>() / value.len() as f32).sqrt();
        let d: Vec<f32> = value
            .iter()
            .map(|_| if rng.unit() < 0.5 { -rms } else { rms })
            .collect();
        let shifted = |s: f32| {
            let mut w2 = w.clone();
            let t = w2.tensors.get_mut(name).unwrap();
            t.iter_mut().zip(&d).for_each(|(x, d)| *x += s * d);
            loss_f64(&w2, &v)
        };
        let analytic: f64 = base.grads[name]
            .iter()
            .zip(&d)
            .map(|(g, d)| f64::from(*g) * f64::from(*d))
            .sum();
        check(name, analytic, shifted(1.0), shifted(-1.0));
    }
    // v0, 0.1 m/s along a random direction: through both steps' advection and features.
    let d: Vec<[f32; 3]> = (0..64)
        .map(|_| [rng.sym(), rng.sym(), rng.sym()].map(|x| 0.1 * x))
        .collect();
    let analytic: f64 = base
        .grad_v0
        .iter()
        .zip(&d)
        .map(|(g, d)| {
            (0..3)
                .map(|k| f64::from(g[k]) * f64::from(d[k]))
                .sum::<f64>()
        })
        .sum();
    let shifted = |s: f32| {
        let v2: Vec<[f32; 3]> = v
            .iter()
            .zip(&d)
            .map(|(v, d)| std::array::from_fn(|k| v[k] + s * d[k]))
            .collect();
        loss_f64(&w, &v2)
    };
    check("v0", analytic, shifted(1.0), shifted(-1.0));
}
