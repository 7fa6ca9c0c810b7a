//! Dense (+ ReLU) backward: GPU against the CPU twins over the paper's layer shapes and
//! ragged ones (strided views, accumulate, exact zeros in x), the CPU twins against
//! central finite differences of the loss `Σ y·gy`, and determinism.
mod common;

use common::{Rng, gpu, rel_err};
use lf_gpu::Gpu;
use lf_nn::{
    CpuView, DenseBackward, DenseBackwardInputs, DenseGrads, MatView, dense_grad_input_cpu,
    dense_grad_params_cpu,
};

/// One layer's data; x, gy and grad_x live as column slices `(stride, offset)` of wider rows.
struct Case {
    rows: usize,
    in_f: usize,
    out_f: usize,
    relu: bool,
    accumulate: bool,
    x: (Vec<f32>, usize, usize),
    gy: (Vec<f32>, usize, usize),
    weight: Vec<f32>,
    /// grad_x's initial contents (what `accumulate` adds to).
    gx: (Vec<f32>, usize, usize),
}

#[allow(clippy::too_many_arguments)]
fn case(
    rng: &mut Rng,
    rows: usize,
    in_f: usize,
    out_f: usize,
    relu: bool,
    accumulate: bool,
    x_view: (usize, usize),
    g_view: (usize, usize),
    gx_view: (usize, usize),
) -> Case {
    let mut x = rng.vec(rows * x_view.0, -1.0, 1.0);
    // Exact zeros where ReLU'(0) = 0 matters.
    for v in x.iter_mut().step_by(7) {
        *v = 0.0;
    }
    Case {
        rows,
        in_f,
        out_f,
        relu,
        accumulate,
        x: (x, x_view.0, x_view.1),
        gy: (rng.vec(rows * g_view.0, -1.0, 1.0), g_view.0, g_view.1),
        weight: rng.vec(out_f * in_f, -0.3, 0.3),
        gx: (rng.vec(rows * gx_view.0, -1.0, 1.0), gx_view.0, gx_view.1),
    }
}

fn view(v: &(Vec<f32>, usize, usize)) -> CpuView<'_> {
    CpuView {
        data: &v.0,
        stride: v.1,
        offset: v.2,
    }
}

fn cpu(c: &Case) -> (DenseGrads, Vec<f32>) {
    let mut gx = c.gx.0.clone();
    dense_grad_input_cpu(
        view(&c.x),
        view(&c.gy),
        c.rows,
        &c.weight,
        c.in_f,
        c.out_f,
        c.relu,
        &mut gx,
        c.gx.1,
        c.gx.2,
        c.accumulate,
    );
    let p = dense_grad_params_cpu(view(&c.x), view(&c.gy), c.rows, c.in_f, c.out_f, c.relu);
    (p, gx)
}

fn run(gpu: &Gpu, bwd: &mut DenseBackward, c: &Case) -> (DenseGrads, Vec<f32>) {
    let x = gpu.upload("x", &c.x.0);
    let gy = gpu.upload("gy", &c.gy.0);
    let gx = gpu.upload("gx", &c.gx.0);
    let mut enc = gpu.encoder();
    let inp = DenseBackwardInputs {
        x: MatView::slice(&x, c.x.1, c.x.2),
        upstream: MatView::slice(&gy, c.gy.1, c.gy.2),
        rows: c.rows,
        relu: c.relu,
        grad_x: Some(MatView::slice(&gx, c.gx.1, c.gx.2)),
        accumulate: c.accumulate,
    };
    bwd.record(gpu, &mut enc, &inp);
    gpu.submit(enc);
    (bwd.read(gpu), gpu.read(&gx))
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn bit_equal(a: &[f32], b: &[f32]) -> usize {
    a.iter()
        .zip(b)
        .filter(|(x, y)| x.to_bits() == y.to_bits())
        .count()
}

/// The paper's dense shapes (dense0 4→32 on the raw input, dense1 96→64 on relu(h0),
/// dense2 64→64 accumulating next to conv2 and the residual, dense3 64→3) and ragged ones.
fn cases(rng: &mut Rng) -> Vec<Case> {
    vec![
        case(rng, 8000, 4, 32, false, false, (4, 0), (32, 0), (4, 0)),
        // relu(h0): x is the 96-wide concat; gy is dense1's part of ∂L/∂h1.
        case(rng, 8000, 96, 64, true, true, (96, 0), (64, 0), (96, 0)),
        case(rng, 8000, 64, 64, true, true, (64, 0), (64, 0), (64, 0)),
        case(rng, 8000, 64, 3, true, false, (64, 0), (3, 0), (64, 0)),
        // Ragged: unaligned strides and offsets, partial last chunk, a 1-row layer.
        case(rng, 257, 13, 7, true, true, (20, 5), (11, 3), (17, 2)),
        case(rng, 513, 32, 5, false, true, (96, 64), (9, 1), (96, 64)),
        case(rng, 1, 1, 1, true, false, (1, 0), (1, 0), (1, 0)),
        case(rng, 300, 3, 64, true, false, (3, 0), (64, 0), (5, 1)),
    ]
}

#[test]
fn gpu_matches_cpu_twins() {
    let gpu = gpu();
    let mut rng = Rng(41);
    for c in cases(&mut rng) {
        let (want, want_gx) = cpu(&c);
        let mut bwd = DenseBackward::new(&gpu, &c.weight, c.in_f, c.out_f);
        let (got, got_gx) = run(&gpu, &mut bwd, &c);
        let e = [
            rel_err(&got.weight, &want.weight),
            rel_err(&got.bias, &want.bias),
            rel_err(&got_gx, &want_gx),
        ];
        let same = [
            bit_equal(&got.weight, &want.weight) as f32 / want.weight.len() as f32,
            bit_equal(&got.bias, &want.bias) as f32 / want.bias.len() as f32,
            bit_equal(&got_gx, &want_gx) as f32 / want_gx.len() as f32,
        ];
        eprintln!(
            "N {} {}→{} relu {} acc {}: rel err W {:.2e} b {:.2e} x {:.2e}; bit-equal {:.3} {:.3} {:.3}",
            c.rows,
            c.in_f,
            c.out_f,
            c.relu,
            c.accumulate,
            e[0],
            e[1],
            e[2],
            same[0],
            same[1],
            same[2]
        );
        assert!(e.iter().all(|&e| e < 1e-5), "{e:?}");
        // Masked entries are exact zeros (or the untouched initial value when accumulating).
        if c.relu {
            for r in 0..c.rows {
                for ch in 0..c.in_f {
                    if c.x.0[r * c.x.1 + c.x.2 + ch] <= 0.0 {
                        let i = r * c.gx.1 + c.gx.2 + ch;
                        let init = if c.accumulate { c.gx.0[i] } else { 0.0 };
                        assert_eq!(got_gx[i], init);
                    }
                }
            }
        }
        // Outside the grad_x view nothing changes.
        for (i, (&g, &w)) in got_gx.iter().zip(&c.gx.0).enumerate() {
            let col = i % c.gx.1;
            if col < c.gx.2 || col >= c.gx.2 + c.in_f {
                assert_eq!(g.to_bits(), w.to_bits());
            }
        }
    }
}

#[test]
fn chunking_and_reruns_are_bitwise_deterministic() {
    let gpu = gpu();
    let mut rng = Rng(42);
    let c = case(
        &mut rng,
        3001,
        96,
        64,
        true,
        true,
        (96, 0),
        (64, 0),
        (96, 0),
    );
    let mut bwd = DenseBackward::new(&gpu, &c.weight, c.in_f, c.out_f);
    let a = run(&gpu, &mut bwd, &c);
    let b = run(&gpu, &mut bwd, &c);
    let mut small = DenseBackward::new(&gpu, &c.weight, c.in_f, c.out_f);
    small.set_chunk_rows(37);
    let s = run(&gpu, &mut small, &c);
    for other in [&b, &s] {
        assert_eq!(bits(&a.0.weight), bits(&other.0.weight));
        assert_eq!(bits(&a.0.bias), bits(&other.0.bias));
        assert_eq!(bits(&a.1), bits(&other.1));
    }
}

#[test]
fn zero_rows_give_zero_parameter_gradients() {
    let gpu = gpu();
    let mut rng = Rng(43);
    let c = case(&mut rng, 50, 8, 4, true, false, (8, 0), (4, 0), (8, 0));
    let mut bwd = DenseBackward::new(&gpu, &c.weight, c.in_f, c.out_f);
    run(&gpu, &mut bwd, &c);
    let empty = Case {
        rows: 0,
        ..case(&mut rng, 1, 8, 4, true, false, (8, 0), (4, 0), (8, 0))
    };
    let (g, gx) = run(&gpu, &mut bwd, &empty);
    assert!(g.weight.iter().chain(&g.bias).all(|&v| v == 0.0));
    assert_eq!(bits(&gx), bits(&empty.gx.0));
}

/// `L = Σ_{n,o} gy[n,o]·(Σ_c relu?(x[n,c])·W[o,c] + b[o])` in f64.
fn loss(c: &Case, x: &[f64], w: &[f64], b: &[f64]) -> f64 {
    let mut l = 0.0;
    for n in 0..c.rows {
        for o in 0..c.out_f {
            let mut y = b[o];
            for ch in 0..c.in_f {
                let v = x[n * c.in_f + ch];
                let v = if c.relu && v <= 0.0 { 0.0 } else { v };
                y += v * w[o * c.in_f + ch];
            }
            l += c.gy.0[n * c.out_f + o] as f64 * y;
        }
    }
    l
}

/// Central differences of the f64 loss; exact up to rounding: the loss is linear in W,
/// b and (away from ReLU kinks, |x| ≥ 0.1 ≫ h) in x.
#[test]
fn cpu_twins_match_finite_differences() {
    let mut rng = Rng(44);
    for relu in [false, true] {
        let (rows, in_f, out_f) = (5, 3, 4);
        let mut c = case(
            &mut rng,
            rows,
            in_f,
            out_f,
            relu,
            false,
            (in_f, 0),
            (out_f, 0),
            (in_f, 0),
        );
        for v in c.x.0.iter_mut() {
            *v = if *v < 0.0 { *v - 0.1 } else { *v + 0.1 };
        }
        let bias: Vec<f32> = rng.vec(out_f, -0.1, 0.1);
        let (p, gx) = cpu(&c);
        let f = |v: &[f32]| v.iter().map(|&v| v as f64).collect::<Vec<f64>>();
        let (x, w, b) = (f(&c.x.0), f(&c.weight), f(&bias));
        let h = 1e-3;
        let fd = |which: usize, i: usize| {
            let mut vs = [x.clone(), w.clone(), b.clone()];
            vs[which][i] += h;
            let lp = loss(&c, &vs[0], &vs[1], &vs[2]);
            vs[which][i] -= 2.0 * h;
            let lm = loss(&c, &vs[0], &vs[1], &vs[2]);
            (lp - lm) / (2.0 * h)
        };
        let mut worst = 0.0f64;
        for (which, got) in [(0, &gx), (1, &p.weight), (2, &p.bias)] {
            for (i, &g) in got.iter().enumerate() {
                let want = fd(which, i);
                let e = (g as f64 - want).abs() / want.abs().max(1.0);
                worst = worst.max(e);
                assert!(e < 1e-5, "relu {relu} grad {which}[{i}]: {g} vs fd {want}");
            }
        }
        eprintln!("relu {relu}: worst FD error {worst:.2e}");
    }
}
