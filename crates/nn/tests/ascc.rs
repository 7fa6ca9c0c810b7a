//! DMCF's antisymmetric CConv (docs/design/dmcf.md, "ASCC layer"): GPU layer and CPU twin
//! against the reference port's `ascc_layer_cases` (outputs ≤ 1e-5, gradients ≤ 1e-4,
//! max abs error over max abs value), the GPU kernel assembly against the fixture's, the
//! conservation guarantee `Σ_i out_i = 0` for random inputs (and its failure for a kernel
//! that is not antisymmetric), the twin's gradients against finite differences of an f64
//! evaluation, and the errors for bad shapes.
mod common;

use common::{rel_err, vec4};
use lf_gpu::Gpu;
use lf_grid::Csr;
use lf_nn::cconv::mapping::{ExtentScalars, filter_coordinates, interpolate, map_to_cube};
use lf_nn::{
    AsccBackward, AsccBackwardInputs, AsccError, AsccGrads, AsccInputs, AsccKernel, AsccLayer,
    AsccOptions, CConvGeometry, ConvPath, GeometryInputs, MatView, ascc_assemble_cpu,
    ascc_backward_cpu, ascc_forward_cpu, ascc_forward_full_cpu,
};
use lf_test_support::{Rng, require_shared, shared_gpu};
use safetensors::SafeTensors;

const FIXTURE: &str = "fixtures/dmcf/ascc_layer_cases.safetensors";

/// One layer's data.
struct Case {
    opts: AsccOptions,
    pos: Vec<[f32; 3]>,
    feat: Vec<f32>,
    half: Vec<f32>,
    csr: Csr,
    upstream: Vec<f32>,
    /// The fixture's `full_kernel`, `output`, `grad_half_kernel`, `grad_features`.
    want: Option<[Vec<f32>; 4]>,
}

fn lists(opts: &AsccOptions, pos: &[[f32; 3]]) -> Csr {
    lf_grid::neighbors_cpu(pos, pos, opts.radius(), true)
}

fn fixture(name: &str) -> Case {
    let bytes = std::fs::read(lf_test_support::shared_path(FIXTURE)).expect("fixture");
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let cases: serde_json::Value =
        serde_json::from_str(&header.metadata().as_ref().unwrap()["cases"]).unwrap();
    let meta = &cases[name];
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let t = |k: &str| {
        let t = st.tensor(&format!("{name}.{k}")).unwrap();
        (
            bytemuck::pod_collect_to_vec::<u8, f32>(t.data()),
            t.shape().to_vec(),
        )
    };
    let (half, hs) = t("half_kernel");
    let extent = meta["extent"].as_f64().unwrap() as f32;
    let axis = meta["sym_axis"].as_u64().unwrap() as usize;
    let opts = AsccOptions::from_half_shape(&hs, axis, extent).unwrap();
    let ks: Vec<usize> = meta["kernel_size"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(opts.kernel_size.to_vec(), ks, "{name}: kernel size");
    assert_eq!(meta["window"].as_str(), Some("peak"));
    let pos: Vec<[f32; 3]> = t("positions")
        .0
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    let csr = lists(&opts, &pos);
    let counts: Vec<i32> = bytemuck::pod_collect_to_vec(
        st.tensor(&format!("{name}.neighbor_counts"))
            .unwrap()
            .data(),
    );
    let ours: Vec<i32> = (0..csr.rows())
        .map(|i| csr.neighbors(i).len() as i32)
        .collect();
    assert_eq!(ours, counts, "{name}: neighbour counts");
    Case {
        opts,
        pos,
        feat: t("features").0,
        half,
        csr,
        upstream: t("upstream_grad").0,
        want: Some([
            t("full_kernel").0,
            t("output").0,
            t("grad_half_kernel").0,
            t("grad_features").0,
        ]),
    }
}

/// `n` random points in a cube of edge `edge`, features in [−1, 1), a half kernel in
/// [−0.05, 0.05) (Open3D's initialisation), an upstream gradient in [−1, 1).
fn random_case(rng: &mut Rng, opts: AsccOptions, n: usize, edge: f32) -> Case {
    let pos = rng.points(n, 0.0, edge);
    let csr = lists(&opts, &pos);
    Case {
        feat: rng.vec(n * opts.in_channels, -1.0, 1.0),
        half: rng.vec(opts.half_len(), -0.05, 0.05),
        upstream: rng.vec(n * opts.out_channels, -1.0, 1.0),
        opts,
        pos,
        csr,
        want: None,
    }
}

/// What one GPU run gives.
struct GpuRun {
    output: Vec<f32>,
    grads: AsccGrads,
}

/// Forward and backward on the GPU in one submission. `full`: run the layer's formula
/// with this full kernel instead of the assembled one (forward only). `shared`: one
/// geometry recorded up front for both; `slice`: the features as channels `offset..` of
/// rows `stride` wide.
fn run_gpu(
    gpu: &Gpu,
    c: &Case,
    full: Option<&[f32]>,
    shared: bool,
    relu: bool,
    slice: Option<(usize, usize)>,
) -> GpuRun {
    let o = &c.opts;
    let (n, cin, cout) = (c.pos.len(), o.in_channels, o.out_channels);
    let mut layer = match full {
        Some(w) => AsccLayer::with_full_kernel(gpu, o.clone(), w).unwrap(),
        None => AsccLayer::new(gpu, o.clone(), &c.half).unwrap(),
    };
    let mut bwd = AsccBackward::new(gpu, o.clone(), &c.half).unwrap();
    let pos = gpu.upload("pos", &vec4(&c.pos));
    let (stride, offset) = slice.unwrap_or((cin, 0));
    let mut wide = vec![f32::NAN; n * stride];
    for (j, f) in c.feat.chunks_exact(cin).enumerate() {
        wide[j * stride + offset..][..cin].copy_from_slice(f);
    }
    let feat = gpu.upload("feat", &wide);
    let rs = gpu.upload("row_splits", &c.csr.row_splits);
    let idx = gpu.upload("index", &c.csr.index);
    let g = gpu.upload("upstream", &c.upstream);
    let out = gpu.zeros::<f32>("out", n * cout);
    let mut geo = CConvGeometry::new(gpu);
    let mut enc = gpu.encoder();
    let features = MatView::slice(&feat, stride, offset);
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        if shared {
            let gi = GeometryInputs {
                inp_positions: &pos,
                out_positions: &pos,
                n_out: n,
                row_splits: &rs,
                index: &idx,
            };
            geo.record(gpu, &mut pass, &o.conv_options(), &gi);
        }
        let inp = AsccInputs {
            positions: &pos,
            n,
            features,
            relu,
            row_splits: &rs,
            index: &idx,
            geometry: shared.then_some(&geo),
        };
        layer
            .record(gpu, &mut pass, &inp, MatView::full(&out, cout))
            .unwrap();
    }
    let bi = AsccBackwardInputs {
        positions: &pos,
        n,
        features,
        relu,
        row_splits: &rs,
        index: &idx,
        n_pairs: c.csr.index.len(),
        upstream: &g,
        sums: layer.sums(),
        geometry: shared.then_some(&geo),
    };
    bwd.record(gpu, &mut enc, &bi).unwrap();
    gpu.submit(enc);
    GpuRun {
        output: gpu.read(&out),
        grads: bwd.read(gpu, n),
    }
}

fn twin(c: &Case) -> (Vec<f32>, AsccGrads) {
    let f = ascc_forward_cpu(&c.opts, &c.pos, &c.feat, &c.csr, &c.half).unwrap();
    let g = ascc_backward_cpu(&c.opts, &c.pos, &c.feat, &c.csr, &c.half, &c.upstream).unwrap();
    (f.output, g)
}

fn check_fixture(name: &str) {
    require_shared!(FIXTURE);
    let c = fixture(name);
    let [full, out, gh, gf] = c.want.as_ref().unwrap();
    // The assembly is exact (copies and negations).
    assert_eq!(
        &ascc_assemble_cpu(&c.opts, &c.half).unwrap(),
        full,
        "{name}: W"
    );
    let (t_out, t_g) = twin(&c);
    let e = [
        rel_err(&t_out, out),
        rel_err(&t_g.half_kernel, gh),
        rel_err(&t_g.features, gf),
    ];
    eprintln!(
        "{name}: twin rel err output {:.3e}, grad_half_kernel {:.3e}, grad_features {:.3e}",
        e[0], e[1], e[2]
    );
    assert!(
        e[0] <= 1e-5 && e[1] <= 1e-4 && e[2] <= 1e-4,
        "{name}: twin {e:?}"
    );
    let gpu = shared_gpu();
    let r = run_gpu(gpu, &c, None, true, false, None);
    let e = [
        rel_err(&r.output, out),
        rel_err(&r.grads.half_kernel, gh),
        rel_err(&r.grads.features, gf),
    ];
    eprintln!(
        "{name}: GPU rel err output {:.3e}, grad_half_kernel {:.3e}, grad_features {:.3e}; \
         GPU vs twin {:.3e}, {:.3e}, {:.3e}",
        e[0],
        e[1],
        e[2],
        rel_err(&r.output, &t_out),
        rel_err(&r.grads.half_kernel, &t_g.half_kernel),
        rel_err(&r.grads.features, &t_g.features),
    );
    assert!(
        e[0] <= 1e-5 && e[1] <= 1e-4 && e[2] <= 1e-4,
        "{name}: GPU {e:?}"
    );
}

#[test]
fn fixture_k6_axis1() {
    check_fixture("k6_axis1");
}

#[test]
fn fixture_k4_axis2() {
    check_fixture("k4_axis2");
}

/// The GPU assembly and fold against their twins (exact: copies, negations and the same
/// two additions and one subtraction per entry), on every axis.
#[test]
fn gpu_kernel_stages_match_twins() {
    let gpu = shared_gpu();
    let mut rng = Rng::new(7);
    for (ks, axis) in [
        ([6, 6, 6], 1),
        ([4, 4, 4], 2),
        ([2, 3, 5], 0),
        ([3, 4, 1], 1),
    ] {
        let opts = AsccOptions {
            kernel_size: ks,
            sym_axis: axis,
            in_channels: 3,
            out_channels: 2,
            extent: 0.2,
        };
        let half = rng.vec(opts.half_len(), -1.0, 1.0);
        let (ga, gb) = (
            rng.vec(opts.full_len(), -1.0, 1.0),
            rng.vec(opts.full_len(), -1.0, 1.0),
        );
        let bufs = [&half, &ga, &gb].map(|v| gpu.upload("in", v));
        let full = gpu.zeros::<f32>("full", opts.full_len());
        let gh = gpu.zeros::<f32>("grad_half", opts.half_len());
        let mut k = AsccKernel::new(gpu, opts.clone()).unwrap();
        let mut enc = gpu.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            k.record_assemble(gpu, &mut pass, &bufs[0], &full).unwrap();
            k.record_fold(gpu, &mut pass, &bufs[1], &bufs[2], &gh)
                .unwrap();
        }
        gpu.submit(enc);
        let w = ascc_assemble_cpu(&opts, &half).unwrap();
        assert_eq!(gpu.read(&full), w, "{ks:?} axis {axis}: assembly");
        assert_eq!(
            gpu.read(&gh),
            lf_nn::ascc_fold_cpu(&opts, &ga, &gb),
            "{ks:?} axis {axis}: fold"
        );
        // The assembled kernel is point-antisymmetric: W[K−1−i] = −W[i].
        let m = 6;
        let cells = ks.iter().product::<usize>();
        for s in 0..cells {
            for r in 0..m {
                assert_eq!(w[(cells - 1 - s) * m + r], -w[s * m + r]);
            }
        }
        // The fold is the assembly's adjoint: <W(H), G> = <H, fold(G, 0)>.
        let zero = vec![0.0; opts.full_len()];
        let fold = lf_nn::ascc_fold_cpu(&opts, &ga, &zero);
        let lhs: f64 = w.iter().zip(&ga).map(|(a, b)| *a as f64 * *b as f64).sum();
        let rhs: f64 = half
            .iter()
            .zip(&fold)
            .map(|(a, b)| *a as f64 * *b as f64)
            .sum();
        // (The fold rounds each entry once to f32.)
        assert!(
            (lhs - rhs).abs() <= 1e-6 * lhs.abs().max(1.0),
            "{lhs} vs {rhs}"
        );
    }
}

/// Random cases on the GPU against the twin: features as a channel slice read through
/// ReLU, the layer's own geometry, and the transform-then-gather and columns paths.
#[test]
fn gpu_matches_twin_random() {
    let gpu = shared_gpu();
    let mut rng = Rng::new(11);
    for (opts, relu, slice, shared) in [
        (AsccOptions::dmcf(8, 3), true, Some((13, 2)), false),
        (
            AsccOptions {
                kernel_size: [4, 2, 6],
                sym_axis: 2,
                ..AsccOptions::dmcf(3, 5)
            },
            false,
            None,
            true,
        ),
    ] {
        let mut c = random_case(&mut rng, opts, 300, 0.4);
        let r = run_gpu(gpu, &c, None, shared, relu, slice);
        if relu {
            c.feat.iter_mut().for_each(|f| *f = f.max(0.0));
        }
        let (out, g) = twin(&c);
        let e = [
            rel_err(&r.output, &out),
            rel_err(&r.grads.half_kernel, &g.half_kernel),
            rel_err(&r.grads.features, &g.features),
        ];
        eprintln!("{:?} relu {relu}: GPU vs twin {e:?}", c.opts.kernel_size);
        assert!(e[0] <= 1e-5 && e[1] <= 1e-5 && e[2] <= 1e-5, "{e:?}");
    }
}

/// Both formulations of the conv of f agree with the twin.
#[test]
fn gpu_paths_agree() {
    let gpu = shared_gpu();
    let mut rng = Rng::new(12);
    let c = random_case(&mut rng, AsccOptions::dmcf(32, 3), 250, 0.35);
    let want = ascc_forward_cpu(&c.opts, &c.pos, &c.feat, &c.csr, &c.half)
        .unwrap()
        .output;
    for path in [ConvPath::Columns, ConvPath::TransformGather] {
        let mut layer = AsccLayer::new(gpu, c.opts.clone(), &c.half).unwrap();
        layer.set_path(path);
        let out = forward_gpu(gpu, &mut layer, &c);
        let e = rel_err(&out, &want);
        assert!(e <= 1e-5, "{path:?}: {e}");
        assert_eq!(layer.took_transform(), path == ConvPath::TransformGather);
    }
}

fn forward_gpu(gpu: &Gpu, layer: &mut AsccLayer, c: &Case) -> Vec<f32> {
    let (n, cin, cout) = (c.pos.len(), c.opts.in_channels, c.opts.out_channels);
    let pos = gpu.upload("pos", &vec4(&c.pos));
    let feat = gpu.upload("feat", &c.feat);
    let rs = gpu.upload("row_splits", &c.csr.row_splits);
    let idx = gpu.upload("index", &c.csr.index);
    let out = gpu.zeros::<f32>("out", n * cout);
    let mut enc = gpu.encoder();
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        let inp = AsccInputs {
            positions: &pos,
            n,
            features: MatView::full(&feat, cin),
            relu: false,
            row_splits: &rs,
            index: &idx,
            geometry: None,
        };
        layer
            .record(gpu, &mut pass, &inp, MatView::full(&out, cout))
            .unwrap();
    }
    gpu.submit(enc);
    gpu.read(&out)
}

/// Per output channel: `|Σ_i out_i| / Σ_i |out_i|`, both sums in f64.
fn column_ratios(out: &[f32], cout: usize) -> Vec<f64> {
    (0..cout)
        .map(|o| {
            let col = out.iter().skip(o).step_by(cout).map(|&v| v as f64);
            let (s, a) = col.fold((0.0, 0.0), |(s, a), v| (s + v, a + v.abs()));
            s.abs() / a
        })
        .collect()
}

/// The conservation bound, relative to `Σ_i |out_i|`: 64 ε. The pair terms of (i, j)
/// and (j, i) cancel in real arithmetic; in f32 the filter coordinate of −d is
/// `fl((−p + 0.5)·(K − 1))` rather than `K − 1 − u(d)` (a few ulps of u, so a few ε of
/// each interpolation weight), and each out_i is rounded after summing some 30 neighbour
/// terms of 8 corners; both are O(ε) relative per term, and the terms' errors are not
/// aligned, so the column sums stay well inside 64 ε of Σ|out| (the port measures
/// 2.6e−8 ≈ 0.2 ε, spec dmcf.md §5). A kernel that is not antisymmetric leaves whole
/// terms uncancelled: ratios of order 1/√N.
const CONSERVATION: f64 = 64.0 * f32::EPSILON as f64;

/// A "mirror" kernel, assembled without the sign flip: `W = concat([rev(H), H])`, so
/// W(−d) = +W(d).
fn without_sign_flip(opts: &AsccOptions, half: &[f32]) -> Vec<f32> {
    let mut w = ascc_assemble_cpu(opts, half).unwrap();
    let k = opts.kernel_size;
    let m = opts.in_channels * opts.out_channels;
    for i0 in 0..k[0] {
        for i1 in 0..k[1] {
            for i2 in 0..k[2] {
                if [i0, i1, i2][opts.sym_axis] < k[opts.sym_axis] / 2 {
                    let s = (i0 * k[1] + i1) * k[2] + i2;
                    w[s * m..][..m].iter_mut().for_each(|v| *v = -*v);
                }
            }
        }
    }
    w
}

#[test]
fn conservation() {
    let gpu = shared_gpu();
    let mut rng = Rng::new(5);
    let k4 = AsccOptions {
        kernel_size: [4, 4, 4],
        sym_axis: 2,
        ..AsccOptions::dmcf(6, 4)
    };
    for opts in [AsccOptions::dmcf(5, 3), k4, AsccOptions::dmcf(32, 3)] {
        let c = random_case(&mut rng, opts, 400, 0.5);
        let cout = c.opts.out_channels;
        let twin = ascc_forward_cpu(&c.opts, &c.pos, &c.feat, &c.csr, &c.half)
            .unwrap()
            .output;
        let mut layer = AsccLayer::new(gpu, c.opts.clone(), &c.half).unwrap();
        let dev = forward_gpu(gpu, &mut layer, &c);
        let bad = without_sign_flip(&c.opts, &c.half);
        let twin_bad = ascc_forward_full_cpu(&c.opts, &c.pos, &c.feat, &c.csr, &bad)
            .unwrap()
            .output;
        let mut bad_layer = AsccLayer::with_full_kernel(gpu, c.opts.clone(), &bad).unwrap();
        let dev_bad = forward_gpu(gpu, &mut bad_layer, &c);
        let worst = |v: &[f32]| column_ratios(v, cout).into_iter().fold(0.0, f64::max);
        let least = |v: &[f32]| column_ratios(v, cout).into_iter().fold(f64::MAX, f64::min);
        let sums = |v: &[f32]| -> (f64, f64) {
            let s = (0..cout)
                .map(|o| {
                    v.iter()
                        .skip(o)
                        .step_by(cout)
                        .map(|&x| x as f64)
                        .sum::<f64>()
                        .abs()
                })
                .fold(0.0, f64::max);
            let a = (0..cout)
                .map(|o| {
                    v.iter()
                        .skip(o)
                        .step_by(cout)
                        .map(|&x| x.abs() as f64)
                        .sum::<f64>()
                })
                .fold(f64::MAX, f64::min);
            (s, a)
        };
        let (ts, ta) = sums(&twin);
        let (gs, ga) = sums(&dev);
        eprintln!(
            "{:?} C_in {}: max |Σ out| twin {ts:.3e} (Σ|out| ≥ {ta:.3}), GPU {gs:.3e} (≥ {ga:.3}); \
             worst ratio twin {:.3e}, GPU {:.3e} (bound {CONSERVATION:.3e}); \
             without the sign flip least ratio twin {:.3e}, GPU {:.3e}",
            c.opts.kernel_size,
            c.opts.in_channels,
            worst(&twin),
            worst(&dev),
            least(&twin_bad),
            least(&dev_bad),
        );
        assert!(worst(&twin) <= CONSERVATION, "twin does not conserve");
        assert!(worst(&dev) <= CONSERVATION, "GPU does not conserve");
        assert!(
            least(&twin_bad) > CONSERVATION,
            "the test cannot tell (twin)"
        );
        assert!(least(&dev_bad) > CONSERVATION, "the test cannot tell (GPU)");
    }
}

/// `L = Σ_{i,o} G[i,o]·out[i,o]` in f64 by the layer's definition,
/// `out_i = Σ_j a_ij Σ_k w_k Σ_c (f_i[c] + f_j[c])·W[s_k, c, :]`, with W assembled from
/// the half in f64 and the geometry (a, s_k, w_k) in f32 as the layer computes it.
fn loss_f64(c: &Case, half: &[f64], feat: &[f64]) -> f64 {
    let o = &c.opts;
    let (cin, cout) = (o.in_channels, o.out_channels);
    let h32: Vec<f32> = (0..half.len()).map(|i| i as f32 + 1.0).collect();
    // The assembly's index map, read off the twin on distinct values.
    let map = ascc_assemble_cpu(o, &h32).unwrap();
    let w: Vec<f64> = map
        .iter()
        .map(|&v| {
            let i = v.abs() as usize - 1;
            if v < 0.0 { -half[i] } else { half[i] }
        })
        .collect();
    let co = o.conv_options();
    let ex = ExtentScalars::new(o.extent);
    let mut loss = 0.0;
    for (i, y) in c.pos.iter().enumerate() {
        for &j in c.csr.neighbors(i) {
            let x = c.pos[j as usize];
            let d = [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
            let a = co
                .window
                .unwrap()
                .importance((d[0] * d[0] + d[1] * d[1]) + d[2] * d[2], ex.rr)
                as f64;
            let p = interpolate(
                filter_coordinates(map_to_cube(co.coordinate_mapping, d, &ex), &co),
                &co,
            );
            for k in 0..p.n {
                for ch in 0..cin {
                    let f = feat[i * cin + ch] + feat[j as usize * cin + ch];
                    let fw = f * a * p.w[k] as f64;
                    for oo in 0..cout {
                        loss += c.upstream[i * cout + oo] as f64
                            * fw
                            * w[(p.s[k] as usize * cin + ch) * cout + oo];
                    }
                }
            }
        }
    }
    loss
}

/// The twin's gradients against central differences of [`loss_f64`] (the loss is linear
/// in the half kernel and in the features, so the differences are exact up to f64
/// rounding), every entry, on a tiny case; and its forward against the direct formula.
#[test]
fn twin_gradients_finite_differences() {
    let mut rng = Rng::new(3);
    let opts = AsccOptions {
        kernel_size: [4, 4, 4],
        sym_axis: 2,
        ..AsccOptions::dmcf(2, 2)
    };
    let c = random_case(&mut rng, opts, 30, 0.12);
    assert!(c.csr.index.len() > 400, "a dense case");
    let g = ascc_backward_cpu(&c.opts, &c.pos, &c.feat, &c.csr, &c.half, &c.upstream).unwrap();
    let h: Vec<f64> = c.half.iter().map(|&v| v as f64).collect();
    let f: Vec<f64> = c.feat.iter().map(|&v| v as f64).collect();
    let delta = 0.01;
    let fd = |v: &[f64], at: usize, eval: &dyn Fn(&[f64]) -> f64| {
        let (mut p, mut m) = (v.to_vec(), v.to_vec());
        p[at] += delta;
        m[at] -= delta;
        (eval(&p) - eval(&m)) / (2.0 * delta)
    };
    let gh: Vec<f32> = (0..h.len())
        .map(|t| fd(&h, t, &|hh| loss_f64(&c, hh, &f)) as f32)
        .collect();
    let gf: Vec<f32> = (0..f.len())
        .map(|t| fd(&f, t, &|ff| loss_f64(&c, &h, ff)) as f32)
        .collect();
    let (eh, ef) = (rel_err(&g.half_kernel, &gh), rel_err(&g.features, &gf));
    // The forward: Σ out·G of the twin against the direct f64 loss.
    let out = ascc_forward_cpu(&c.opts, &c.pos, &c.feat, &c.csr, &c.half)
        .unwrap()
        .output;
    let l32: f64 = out
        .iter()
        .zip(&c.upstream)
        .map(|(a, b)| *a as f64 * *b as f64)
        .sum();
    let l64 = loss_f64(&c, &h, &f);
    eprintln!(
        "finite differences: grad_half_kernel rel err {eh:.3e}, grad_features {ef:.3e}; \
         loss twin {l32:.6e} vs f64 {l64:.6e}"
    );
    assert!(eh <= 1e-5 && ef <= 1e-5, "{eh} {ef}");
    assert!((l32 - l64).abs() <= 1e-5 * l64.abs());
}

#[test]
fn bad_shapes_are_errors() {
    let odd = AsccOptions {
        kernel_size: [6, 5, 6],
        ..AsccOptions::dmcf(2, 2)
    };
    let e = ascc_assemble_cpu::<f32>(&odd, &[]).unwrap_err();
    assert_eq!(e, AsccError::OddSymmetryAxis { axis: 1, size: 5 });
    eprintln!("{e}");
    let axis = AsccOptions {
        sym_axis: 3,
        ..AsccOptions::dmcf(2, 2)
    };
    assert_eq!(axis.validate().unwrap_err(), AsccError::SymAxis(3));
    assert_eq!(
        AsccOptions::from_half_shape(&[6, 3, 6, 32], 1, 0.2).unwrap_err(),
        AsccError::Shape {
            what: "the half kernel's shape (dimensions)",
            expected: 5,
            got: 4
        }
    );
    let o = AsccOptions::from_half_shape(&[6, 3, 6, 32, 3], 1, 0.2).unwrap();
    assert_eq!(o, AsccOptions::dmcf(32, 3));
    let e = ascc_assemble_cpu(&o, &vec![0.0; 6 * 6 * 6 * 32 * 3]).unwrap_err();
    assert!(matches!(
        e,
        AsccError::Shape {
            what: "half kernel",
            expected: 10368,
            got: 20736
        }
    ));
    eprintln!("{e}");
    let pos = vec![[0.0f32; 3]; 4];
    let csr = lists(&o, &pos);
    let half = vec![0.0; o.half_len()];
    let e = ascc_forward_cpu(&o, &pos, &vec![0.0; 4 * 31], &csr, &half).unwrap_err();
    assert!(
        matches!(
            e,
            AsccError::Shape {
                what: "features",
                ..
            }
        ),
        "{e}"
    );
    let e = ascc_backward_cpu(&o, &pos, &vec![0.0; 4 * 32], &csr, &half, &[0.0; 11]).unwrap_err();
    assert!(
        matches!(
            e,
            AsccError::Shape {
                what: "upstream gradient",
                ..
            }
        ),
        "{e}"
    );
    let gpu = shared_gpu();
    assert!(AsccLayer::new(gpu, odd.clone(), &[]).is_err());
    assert!(AsccLayer::new(gpu, o.clone(), &half[1..]).is_err());
    // A features view narrower than C_in.
    let mut layer = AsccLayer::new(gpu, o.clone(), &half).unwrap();
    let p = gpu.upload("pos", &vec4(&pos));
    let feat = gpu.zeros::<f32>("feat", 4 * 16);
    let rs = gpu.upload("rs", &csr.row_splits);
    let idx = gpu.upload("idx", &[0u32; 4]);
    let out = gpu.zeros::<f32>("out", 12);
    let mut enc = gpu.encoder();
    let mut pass = enc.begin_compute_pass(&Default::default());
    let inp = AsccInputs {
        positions: &p,
        n: 4,
        features: MatView::full(&feat, 16),
        relu: false,
        row_splits: &rs,
        index: &idx,
        geometry: None,
    };
    let e = layer
        .record(gpu, &mut pass, &inp, MatView::full(&out, 3))
        .unwrap_err();
    assert!(
        matches!(
            e,
            AsccError::Shape {
                what: "features view",
                ..
            }
        ),
        "{e}"
    );
}

/// Median wall time of `f` in ms over `reps` runs after one warm-up.
fn median_ms(reps: usize, f: &mut dyn FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = std::time::Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[reps / 2]
}

/// GPU forward, and forward + backward, of one case with the layers and inputs resident:
/// record, submit and read the result back (ms, median).
fn gpu_times(gpu: &Gpu, c: &Case, reps: usize) -> (f64, f64) {
    let o = &c.opts;
    let (n, cin, cout) = (c.pos.len(), o.in_channels, o.out_channels);
    let mut layer = AsccLayer::new(gpu, o.clone(), &c.half).unwrap();
    let mut bwd = AsccBackward::new(gpu, o.clone(), &c.half).unwrap();
    let pos = gpu.upload("pos", &vec4(&c.pos));
    let feat = gpu.upload("feat", &c.feat);
    let rs = gpu.upload("row_splits", &c.csr.row_splits);
    let idx = gpu.upload("index", &c.csr.index);
    let g = gpu.upload("upstream", &c.upstream);
    let out = gpu.zeros::<f32>("out", n * cout);
    let mut geo = CConvGeometry::new(gpu);
    let features = MatView::full(&feat, cin);
    let mut run = |backward: bool| {
        let mut enc = gpu.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            let gi = GeometryInputs {
                inp_positions: &pos,
                out_positions: &pos,
                n_out: n,
                row_splits: &rs,
                index: &idx,
            };
            geo.record(gpu, &mut pass, &o.conv_options(), &gi);
            let inp = AsccInputs {
                positions: &pos,
                n,
                features,
                relu: false,
                row_splits: &rs,
                index: &idx,
                geometry: Some(&geo),
            };
            let view = MatView::full(&out, cout);
            layer.record(gpu, &mut pass, &inp, view).unwrap();
        }
        if backward {
            let bi = AsccBackwardInputs {
                positions: &pos,
                n,
                features,
                relu: false,
                row_splits: &rs,
                index: &idx,
                n_pairs: c.csr.index.len(),
                upstream: &g,
                sums: layer.sums(),
                geometry: Some(&geo),
            };
            bwd.record(gpu, &mut enc, &bi).unwrap();
        }
        gpu.submit(enc);
        match backward {
            true => drop(gpu.read_range(&bwd.grad_half_kernel, 0, 1)),
            false => drop(gpu.read_range(&out, 0, 1)),
        }
    };
    let fwd = median_ms(reps, &mut || run(false));
    let both = median_ms(reps, &mut || run(true));
    (fwd, both)
}

/// One layer forward and forward + backward, GPU (layers and inputs resident) against
/// the CPU twin: the k6 fixture case, and a DMCF-sized one (C_in 32 → 3, 8,000 points
/// at DMCF's particle spacing 0.05, about 30 neighbours each).
/// `cargo test -p lf-nn --test ascc -- --ignored --nocapture timing`.
#[test]
#[ignore]
fn timing() {
    require_shared!(FIXTURE);
    let gpu = shared_gpu();
    let mut rng = Rng::new(13);
    for (name, c, reps) in [
        ("k6_axis1", fixture("k6_axis1"), 9),
        (
            "dmcf-sized",
            random_case(&mut rng, AsccOptions::dmcf(32, 3), 8000, 1.0),
            3,
        ),
    ] {
        let (g_fwd, g_both) = gpu_times(gpu, &c, reps);
        let t_fwd = median_ms(reps, &mut || {
            ascc_forward_cpu(&c.opts, &c.pos, &c.feat, &c.csr, &c.half).unwrap();
        });
        let t_both = median_ms(reps, &mut || {
            twin(&c);
        });
        eprintln!(
            "{name} ({} points, {} pairs, C_in {} → {}) on {}: GPU forward {g_fwd:.1} ms, \
             forward + backward {g_both:.1} ms; CPU twin forward {t_fwd:.1} ms, forward + \
             backward {t_both:.1} ms",
            c.pos.len(),
            c.csr.index.len(),
            c.opts.in_channels,
            c.opts.out_channels,
            gpu.describe()
        );
    }
}
