//! CPU twins of the CConv backward against Open3D's gradients (the four fixture cases)
//! and against central differences of an f64 evaluation of the loss.
mod common;

use common::{CASES, Case, Rng, fixture, loss_f64, random_case, rel_err};
use lf_nn::{
    CConvOptions, CoordinateMapping, Interpolation, Window, cconv_backward_cpu, cconv_forward_cpu,
};

/// With `grad_features` the kernel gradient comes from the transposed columns, else from
/// the forward's columns (and no feature gradient).
fn grads_gf(c: &Case, grad_features: bool) -> lf_nn::CConvGrads {
    cconv_backward_cpu(
        &c.opts,
        &c.inp_pos,
        &c.inp_feat,
        &c.out_pos,
        &c.csr,
        &c.kernel,
        &c.upstream,
        grad_features,
    )
}

fn grads(c: &Case) -> lf_nn::CConvGrads {
    grads_gf(c, true)
}

#[test]
fn fixture_gradients() {
    lf_test_support::require_shared!(common::FIXTURE);
    for name in CASES {
        let c = fixture(name);
        let g = grads(&c);
        let [wk, wb, wf] = c.want.as_ref().unwrap();
        let e = [
            rel_err(&g.kernel, wk),
            rel_err(&g.bias, wb),
            rel_err(&g.inp_features, wf),
        ];
        eprintln!(
            "{name}: CPU rel err kernel {:.3e}, bias {:.3e}, inp_features {:.3e}",
            e[0], e[1], e[2]
        );
        assert!(e.iter().all(|&e| e <= 1e-4), "{name}: {e:?}");
        // The kernel gradient from the forward's columns (the GPU's without features).
        let gc = grads_gf(&c, false);
        let ek = rel_err(&gc.kernel, wk);
        eprintln!("{name}: CPU rel err kernel from the forward's columns {ek:.3e}");
        assert!(
            ek <= 1e-4 && gc.bias == g.bias && gc.inp_features.is_empty(),
            "{name}: {ek}"
        );
    }
}

/// Central differences of `loss_f64`. The loss is exactly linear in the kernel, the bias
/// and the features (the geometry does not depend on them), so the difference quotient has
/// no truncation error for any step; a large step (h = 0.5) keeps the f64 cancellation error
/// (~1e-16·|L|/h) far below the f32 rounding of the analytic gradient (~1e-7 relative), and
/// 1e-5 relative leaves room for that rounding only.
#[test]
fn finite_differences() {
    let mut rng = Rng(11);
    let h = 0.5f32;
    let base = |cin, cout, ks| CConvOptions {
        kernel_size: ks,
        ..CConvOptions::dlf(cin, cout)
    };
    let variants = [
        base(3, 4, [3, 2, 4]),
        CConvOptions {
            coordinate_mapping: CoordinateMapping::BallToCubeRadial,
            normalize: true,
            ..base(2, 3, [4, 4, 4])
        },
        CConvOptions {
            coordinate_mapping: CoordinateMapping::Identity,
            interpolation: Interpolation::NearestNeighbor,
            normalize: true,
            window: None,
            ..base(3, 2, [3, 3, 3])
        },
        CConvOptions {
            interpolation: Interpolation::LinearBorder,
            align_corners: false,
            offset: [0.1, -0.2, 0.05],
            window: Some(Window::Poly6),
            ..base(2, 3, [2, 3, 4])
        },
    ];
    for opts in variants {
        let c = random_case(&mut rng, opts, 24, 16);
        let g = grads(&c);
        // The f64 evaluation is the forward's sum.
        let out = cconv_forward_cpu(
            &c.opts,
            &c.inp_pos,
            &c.inp_feat,
            &c.out_pos,
            &c.csr,
            &c.kernel,
            &c.bias,
        );
        let l32: f64 = out
            .iter()
            .zip(&c.upstream)
            .map(|(a, b)| *a as f64 * *b as f64)
            .sum();
        let l64 = loss_f64(&c, &c.kernel, &c.bias, &c.inp_feat);
        assert!(
            (l32 - l64).abs() <= 1e-5 * l64.abs().max(1.0),
            "{l32} vs {l64}"
        );
        let fd = |which: usize, n: usize| -> Vec<f32> {
            (0..n)
                .map(|e| {
                    let (mut k, mut b, mut f) =
                        (c.kernel.clone(), c.bias.clone(), c.inp_feat.clone());
                    let v = [&mut k, &mut b, &mut f][which].get_mut(e).unwrap();
                    let v0 = *v;
                    *v = v0 + h;
                    let lp = loss_f64(&c, &k, &b, &f);
                    let (mut k, mut b, mut f) =
                        (c.kernel.clone(), c.bias.clone(), c.inp_feat.clone());
                    *[&mut k, &mut b, &mut f][which].get_mut(e).unwrap() = v0 - h;
                    let lm = loss_f64(&c, &k, &b, &f);
                    ((lp - lm) / (2.0 * h as f64)) as f32
                })
                .collect()
        };
        let ek = rel_err(&g.kernel, &fd(0, c.kernel.len()));
        let eb = rel_err(&g.bias, &fd(1, c.bias.len()));
        let ef = rel_err(&g.inp_features, &fd(2, c.inp_feat.len()));
        eprintln!(
            "{:?}/{:?}: FD rel err kernel {ek:.2e}, bias {eb:.2e}, features {ef:.2e}",
            c.opts.coordinate_mapping, c.opts.interpolation
        );
        assert!(ek <= 1e-5 && eb <= 1e-5 && ef <= 1e-5, "{ek} {eb} {ef}");
        let ekc = rel_err(&grads_gf(&c, false).kernel, &fd(0, c.kernel.len()));
        assert!(ekc <= 1e-5, "kernel from the forward's columns: {ekc}");
        assert!(g.inp_features.iter().any(|v| *v != 0.0) && c.csr.index.len() > 16);
    }
}

#[test]
fn transpose_cpu_inverts() {
    let mut rng = Rng(5);
    let c = random_case(&mut rng, CConvOptions::dlf(1, 1), 50, 40);
    let t = lf_grid::transpose_csr_cpu(&c.csr, c.inp_pos.len());
    let mut seen = 0;
    for j in 0..t.rows() {
        let mut last = None;
        for (i, nb) in t.entries(j) {
            assert_eq!(c.csr.index[nb as usize] as usize, j);
            assert!((c.csr.row_splits[i as usize]..c.csr.row_splits[i as usize + 1]).contains(&nb));
            assert!(last < Some(i));
            last = Some(i);
            seen += 1;
        }
    }
    assert_eq!(seen, c.csr.index.len());
}
