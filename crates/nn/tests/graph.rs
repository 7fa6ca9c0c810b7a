//! Message-passing stages (`lf_nn::graph`): each GPU kernel against its CPU twin on
//! neighbour lists from the grid's search (self included, strided views, accumulate),
//! the LayerNorm backward twins against central differences in f64, the gather and the
//! segment sum as each other's adjoint, and the parameter sums' chunking.

use lf_gpu::{Gpu, GpuBuf};
use lf_grid::{Csr, neighbors_cpu, transpose_csr_cpu};
use lf_nn::graph::{
    LAYER_NORM_EPS, csr_row_ids_cpu, gather_add_cpu, layer_norm_cpu, layer_norm_grad_input_cpu,
    layer_norm_grad_params_cpu, segment_sum_cpu,
};
use lf_nn::{
    CpuView, CpuViewMut, GatherAdd, GatherAddInputs, LayerNorm, LayerNormBackward,
    LayerNormBackwardInputs, MatView, SegmentSum, SegmentSumInputs,
};
use lf_test_support::{Rng, shared_gpu};

/// max |a − b| / max |b|.
fn rel(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b
        .iter()
        .fold(0f32, |m, x| m.max(x.abs()))
        .max(f32::MIN_POSITIVE);
    a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

/// A radius graph over random points, each point its own neighbour (as GNS's lists).
fn graph(rng: &mut Rng, n: usize) -> Csr {
    let p = rng.points(n, 0.0, 1.0);
    neighbors_cpu(&p, &p, 0.3, false)
}

fn view(data: &[f32], stride: usize, offset: usize) -> CpuView<'_> {
    CpuView {
        data,
        stride,
        offset,
    }
}

fn view_mut(data: &mut [f32], stride: usize, offset: usize) -> CpuViewMut<'_> {
    CpuViewMut {
        data,
        stride,
        offset,
    }
}

fn run(gpu: &Gpu, f: impl FnOnce(&mut lf_gpu::wgpu::ComputePass<'_>)) {
    let mut enc = gpu.encoder();
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        f(&mut pass);
    }
    gpu.submit(enc);
}

#[test]
fn segment_sums_match_cpu_bitwise() {
    let gpu = shared_gpu();
    let mut rng = Rng::new(1);
    let n = 300;
    let csr = graph(&mut rng, n);
    let e = csr.index.len();
    assert!(e > 10 * n, "{e} pairs");
    let t = transpose_csr_cpu(&csr, n);
    let (cols, xs, xo, os, oo) = (37, 41, 3, 45, 5);
    let x = rng.vec(e * xs, -1.0, 1.0);
    let out0 = rng.vec(n * os, -1.0, 1.0);
    let rs = gpu.upload("rs", &csr.row_splits);
    let trs = gpu.upload("trs", &t.row_splits);
    let pair = gpu.upload("pair", &t.pair);
    let xb = gpu.upload("x", &x);
    for (perm, accumulate) in [(false, false), (false, true), (true, false), (true, true)] {
        let (splits, p) = if perm {
            (&t.row_splits, Some(t.pair.as_slice()))
        } else {
            (&csr.row_splits, None)
        };
        let mut want = out0.clone();
        segment_sum_cpu(
            splits,
            p,
            view(&x, xs, xo),
            cols,
            view_mut(&mut want, os, oo),
            accumulate,
        );
        let out = gpu.upload("out", &out0);
        let mut seg = SegmentSum::new(gpu);
        run(gpu, |pass| {
            seg.record(
                gpu,
                pass,
                &SegmentSumInputs {
                    row_splits: if perm { &trs } else { &rs },
                    rows: n,
                    perm: perm.then_some(&pair),
                    x: MatView::slice(&xb, xs, xo),
                    cols,
                    out: MatView::slice(&out, os, oo),
                    accumulate,
                },
            )
        });
        let got = gpu.read(&out);
        assert_eq!(
            got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "perm {perm} accumulate {accumulate}"
        );
    }
}

#[test]
fn gather_add_matches_cpu_bitwise() {
    let gpu = shared_gpu();
    let mut rng = Rng::new(2);
    let n = 250;
    let csr = graph(&mut rng, n);
    let e = csr.index.len();
    let ids = csr_row_ids_cpu(&csr.row_splits);
    assert_eq!(ids.len(), e);
    let cols = 128;
    // The node projections side by side, `[n, 2·cols]`: sender part then receiver part.
    let p = rng.vec(n * 2 * cols, -1.0, 1.0);
    let out0 = rng.vec(e * cols, -1.0, 1.0);
    let (rs, index, pb) = (
        gpu.upload("rs", &csr.row_splits),
        gpu.upload("index", &csr.index),
        gpu.upload("p", &p),
    );
    for (a, b, accumulate) in [
        (true, true, true),
        (true, true, false),
        (false, true, true),
        (true, false, false),
    ] {
        let mut want = out0.clone();
        let av = view(&p, 2 * cols, 0);
        let bv = view(&p, 2 * cols, cols);
        let out = view_mut(&mut want, cols, 0);
        match (a, b) {
            (true, true) => gather_add_cpu(cols, av, &csr.index, Some((bv, &ids)), out, accumulate),
            (true, false) => gather_add_cpu(cols, av, &csr.index, None, out, accumulate),
            (false, true) => gather_add_cpu(cols, bv, &ids, None, out, accumulate),
            _ => unreachable!(),
        }
        let ob: GpuBuf<f32> = gpu.upload("out", &out0);
        let mut g = GatherAdd::new(gpu);
        run(gpu, |pass| {
            g.record(
                gpu,
                pass,
                &GatherAddInputs {
                    row_splits: &rs,
                    index: &index,
                    rows: n,
                    cols,
                    a: a.then(|| MatView::slice(&pb, 2 * cols, 0)),
                    b: b.then(|| MatView::slice(&pb, 2 * cols, cols)),
                    out: MatView::full(&ob, cols),
                    accumulate,
                },
            )
        });
        let got = gpu.read(&ob);
        assert!(
            got.iter()
                .zip(&want)
                .all(|(x, y)| x.to_bits() == y.to_bits()),
            "a {a} b {b} accumulate {accumulate}"
        );
    }
}

/// `⟨gather(b), y⟩ = ⟨b, segment_sum(y)⟩` and `⟨gather(a by sender), y⟩ = ⟨a,
/// segment_sum over the transposed lists(y)⟩`: the pairs the backward relies on.
#[test]
fn gather_and_segment_sum_are_adjoint() {
    let mut rng = Rng::new(3);
    let n = 120;
    let csr = graph(&mut rng, n);
    let e = csr.index.len();
    let ids = csr_row_ids_cpu(&csr.row_splits);
    let t = transpose_csr_cpu(&csr, n);
    let cols = 5;
    let a = rng.vec(n * cols, -1.0, 1.0);
    let y = rng.vec(e * cols, -1.0, 1.0);
    let dot = |u: &[f32], v: &[f32]| {
        u.iter()
            .zip(v)
            .map(|(p, q)| f64::from(*p) * f64::from(*q))
            .sum::<f64>()
    };
    for (gather_idx, splits, perm) in [
        (&ids, &csr.row_splits, None),
        (&csr.index, &t.row_splits, Some(t.pair.as_slice())),
    ] {
        let mut g = vec![0.0; e * cols];
        gather_add_cpu(
            cols,
            view(&a, cols, 0),
            gather_idx,
            None,
            view_mut(&mut g, cols, 0),
            false,
        );
        let mut s = vec![0.0; n * cols];
        segment_sum_cpu(
            splits,
            perm,
            view(&y, cols, 0),
            cols,
            view_mut(&mut s, cols, 0),
            false,
        );
        let (l, r) = (dot(&g, &y), dot(&a, &s));
        assert!((l - r).abs() <= 1e-5 * l.abs().max(1.0), "{l} vs {r}");
    }
}

struct LnCase {
    rows: usize,
    cols: usize,
    x: Vec<f32>,
    xs: usize,
    xo: usize,
    scale: Vec<f32>,
    offset: Vec<f32>,
    gy: Vec<f32>,
}

fn ln_case(rng: &mut Rng, rows: usize, cols: usize) -> LnCase {
    let (xs, xo) = (cols + 7, 3);
    let mut x = rng.vec(rows * xs, -2.0, 3.0);
    // A constant row: variance 0, only eps keeps it finite.
    for c in 0..cols {
        x[xo + c] = 0.5;
    }
    LnCase {
        rows,
        cols,
        x,
        xs,
        xo,
        scale: rng.vec(cols, 0.5, 1.5),
        offset: rng.vec(cols, -0.2, 0.2),
        gy: rng.vec(rows * cols, -1.0, 1.0),
    }
}

#[test]
fn layer_norm_matches_cpu() {
    let gpu = shared_gpu();
    let mut rng = Rng::new(4);
    let c = ln_case(&mut rng, 777, 128);
    let (rows, cols) = (c.rows, c.cols);
    let add0 = rng.vec(rows * cols, -1.0, 1.0);
    let mut want_out = vec![0.0; rows * cols];
    let mut want_add = add0.clone();
    let stats = layer_norm_cpu(
        view(&c.x, c.xs, c.xo),
        rows,
        cols,
        &c.scale,
        &c.offset,
        LAYER_NORM_EPS,
        Some(view_mut(&mut want_out, cols, 0)),
        Some(view_mut(&mut want_add, cols, 0)),
    );
    let xb = gpu.upload("x", &c.x);
    let out = gpu.zeros::<f32>("out", rows * cols);
    let add = gpu.upload("add", &add0);
    let mut ln = LayerNorm::new(gpu, &c.scale, &c.offset, LAYER_NORM_EPS);
    ln.reserve(gpu, rows);
    run(gpu, |pass| {
        ln.record(
            gpu,
            pass,
            MatView::slice(&xb, c.xs, c.xo),
            rows,
            Some(MatView::full(&out, cols)),
            Some(MatView::full(&add, cols)),
        )
    });
    let e_out = rel(&gpu.read(&out), &want_out);
    let e_add = rel(&gpu.read(&add), &want_add);
    let gs = gpu.read(&ln.stats);
    let ws: Vec<f32> = stats.iter().flat_map(|s| [s.mean, s.rstd]).collect();
    let e_stats = rel(&gs[..2 * rows], &ws);
    eprintln!("layer norm GPU vs CPU: out {e_out:.2e}, add {e_add:.2e}, stats {e_stats:.2e}");
    assert!(e_out <= 1e-6 && e_add <= 1e-6 && e_stats <= 1e-6);
}

#[test]
fn layer_norm_backward_matches_cpu_and_chunks_do_not_change_bits() {
    let gpu = shared_gpu();
    let mut rng = Rng::new(5);
    let c = ln_case(&mut rng, 1500, 128);
    let (rows, cols) = (c.rows, c.cols);
    let x = view(&c.x, c.xs, c.xo);
    let stats = layer_norm_cpu(
        x,
        rows,
        cols,
        &c.scale,
        &c.offset,
        LAYER_NORM_EPS,
        None,
        None,
    );
    let gx0 = rng.vec(rows * cols, -1.0, 1.0);
    let mut want_gx = gx0.clone();
    layer_norm_grad_input_cpu(
        x,
        &stats,
        view(&c.gy, cols, 0),
        rows,
        cols,
        &c.scale,
        view_mut(&mut want_gx, cols, 0),
        true,
    );
    let (want_gs, want_go) =
        layer_norm_grad_params_cpu(x, &stats, view(&c.gy, cols, 0), rows, cols);

    let xb = gpu.upload("x", &c.x);
    let gyb = gpu.upload("gy", &c.gy);
    let scale = gpu.upload("scale", &c.scale);
    // The CPU's statistics, so the comparison sees the backward kernels alone.
    let st: Vec<f32> = stats.iter().flat_map(|s| [s.mean, s.rstd]).collect();
    let stb = gpu.upload("stats", &st);
    let mut results = Vec::new();
    for chunk in [None, Some(100), Some(7)] {
        let gx = gpu.upload("gx", &gx0);
        let mut bwd = LayerNormBackward::new(gpu, cols);
        if let Some(r) = chunk {
            bwd.set_chunk_rows(r);
        }
        run(gpu, |pass| {
            bwd.record(
                gpu,
                pass,
                &scale,
                &LayerNormBackwardInputs {
                    x: MatView::slice(&xb, c.xs, c.xo),
                    stats: &stb,
                    upstream: MatView::full(&gyb, cols),
                    rows,
                    grad_x: Some(MatView::full(&gx, cols)),
                    accumulate: true,
                },
            )
        });
        let (gs, go) = bwd.read(gpu);
        results.push((gpu.read(&gx), gs, go));
    }
    let (gx, gs, go) = &results[0];
    let (e_gx, e_gs, e_go) = (rel(gx, &want_gx), rel(gs, &want_gs), rel(go, &want_go));
    eprintln!(
        "layer norm backward GPU vs CPU: gx {e_gx:.2e}, g_scale {e_gs:.2e}, g_offset {e_go:.2e}"
    );
    assert!(e_gx <= 1e-5 && e_gs <= 1e-5 && e_go <= 1e-6);
    for r in &results[1..] {
        assert_eq!(r, &results[0], "chunking changed the bits");
    }
}

/// The twins' gradients against central differences of `L = Σ LN(x)·gy` in f64 (the
/// forward evaluated in f64 from the same formula).
#[test]
fn layer_norm_backward_twins_match_finite_differences() {
    let mut rng = Rng::new(6);
    let (rows, cols) = (6, 16);
    let c = ln_case(&mut rng, rows, cols);
    let eps = f64::from(LAYER_NORM_EPS);
    let loss = |x: &[f64], scale: &[f64], offset: &[f64]| -> f64 {
        let mut l = 0.0;
        for r in 0..rows {
            let row = &x[r * c.xs + c.xo..][..cols];
            let mean = row.iter().sum::<f64>() / cols as f64;
            let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / cols as f64;
            let rstd = 1.0 / (var + eps).sqrt();
            for k in 0..cols {
                l +=
                    (scale[k] * rstd * (row[k] - mean) + offset[k]) * f64::from(c.gy[r * cols + k]);
            }
        }
        l
    };
    let x64: Vec<f64> = c.x.iter().map(|&v| v.into()).collect();
    let s64: Vec<f64> = c.scale.iter().map(|&v| v.into()).collect();
    let o64: Vec<f64> = c.offset.iter().map(|&v| v.into()).collect();
    let x = view(&c.x, c.xs, c.xo);
    let stats = layer_norm_cpu(
        x,
        rows,
        cols,
        &c.scale,
        &c.offset,
        LAYER_NORM_EPS,
        None,
        None,
    );
    let mut gx = vec![0.0; rows * cols];
    layer_norm_grad_input_cpu(
        x,
        &stats,
        view(&c.gy, cols, 0),
        rows,
        cols,
        &c.scale,
        view_mut(&mut gx, cols, 0),
        false,
    );
    let (gs, go) = layer_norm_grad_params_cpu(x, &stats, view(&c.gy, cols, 0), rows, cols);
    let h = 1e-4;
    let mut worst = 0.0f64;
    // Row 0 is constant: its x gradient is ~1/sqrt(eps) times larger, and finite
    // differences there are ill-conditioned; the other rows are checked.
    for r in 1..rows {
        for k in 0..cols {
            let i = r * c.xs + c.xo + k;
            let (mut p, mut m) = (x64.clone(), x64.clone());
            p[i] += h;
            m[i] -= h;
            let fd = (loss(&p, &s64, &o64) - loss(&m, &s64, &o64)) / (2.0 * h);
            worst = worst.max((fd - f64::from(gx[r * cols + k])).abs() / fd.abs().max(1.0));
        }
    }
    for k in 0..cols {
        let (mut p, mut m) = (s64.clone(), s64.clone());
        p[k] += h;
        m[k] -= h;
        let fd = (loss(&x64, &p, &o64) - loss(&x64, &m, &o64)) / (2.0 * h);
        worst = worst.max((fd - f64::from(gs[k])).abs() / fd.abs().max(1.0));
        let (mut p, mut m) = (o64.clone(), o64.clone());
        p[k] += h;
        m[k] -= h;
        let fd = (loss(&x64, &s64, &p) - loss(&x64, &s64, &m)) / (2.0 * h);
        worst = worst.max((fd - f64::from(go[k])).abs() / fd.abs().max(1.0));
    }
    eprintln!("layer norm twins vs central differences: {worst:.2e}");
    assert!(worst < 1e-4, "{worst}");
}
