//! CConv position gradients (docs/design/cconv.md, "Position gradients"): the f64 twin
//! against central differences of the f64 forward for every mapping × interpolation ×
//! window × normalize × alignment, the f32 twin against the f64 one, the GPU against the
//! f32 twin, and (`peer_fixtures`) GPU and twin against PyTorch autograd of the dense
//! reference in peers/cconv_torch/.

mod common;

use common::{Rng, rel_err, vec4};
use lf_grid::Csr;
use lf_nn::cpu::{PositionGrads, cconv_forward_generic_cpu, cconv_grad_positions_cpu};
use lf_nn::{
    CConvOptions, CConvPositionGrad, CoordinateMapping, Interpolation, MatView, PositionGradInputs,
    Window, cconv_forward_cpu,
};
use safetensors::SafeTensors;

const MAPPINGS: [CoordinateMapping; 3] = [
    CoordinateMapping::BallToCubeVolumePreserving,
    CoordinateMapping::BallToCubeRadial,
    CoordinateMapping::Identity,
];
const INTERPS: [Interpolation; 3] = [
    Interpolation::Linear,
    Interpolation::LinearBorder,
    Interpolation::NearestNeighbor,
];
const WINDOWS: [Option<Window>; 3] = [None, Some(Window::Poly6), Some(Window::Peak)];

/// Every option combination the forward supports (kernel sizes mixed, one odd axis).
fn all_options(cin: usize, cout: usize) -> Vec<CConvOptions> {
    let mut v = Vec::new();
    for m in MAPPINGS {
        for it in INTERPS {
            for w in WINDOWS {
                for normalize in [false, true] {
                    for align in [true, false] {
                        v.push(CConvOptions {
                            coordinate_mapping: m,
                            interpolation: it,
                            window: w,
                            normalize,
                            align_corners: align,
                            offset: [0.1, -0.2, 0.05],
                            ignore_query_points: true,
                            extent: 0.225,
                            kernel_size: [4, 3, 4],
                            in_channels: cin,
                            out_channels: cout,
                        });
                    }
                }
            }
        }
    }
    v
}

struct Case {
    opts: CConvOptions,
    inp_pos: Vec<[f32; 3]>,
    inp_feat: Vec<f32>,
    out_pos: Vec<[f32; 3]>,
    kernel: Vec<f32>,
    csr: Csr,
    upstream: Vec<f32>,
}

/// Random points in a box about two search radii wide, no output point on an input point.
fn case(opts: &CConvOptions, seed: u64, n_in: usize, n_out: usize, side: f32) -> Case {
    let mut r = Rng::new(seed);
    let (cin, cout) = (opts.in_channels, opts.out_channels);
    let inp_pos = r.points(n_in, 0.0, side);
    let out_pos = r.points(n_out, 0.0, side);
    let inp_feat = r.vec(n_in * cin, -1.0, 1.0);
    let kernel = r.vec(opts.column_len() * cout, -1.0, 1.0);
    let upstream = r.vec(n_out * cout, -1.0, 1.0);
    let csr = lf_grid::neighbors_cpu(&inp_pos, &out_pos, opts.radius(), true);
    Case {
        opts: opts.clone(),
        inp_pos,
        inp_feat,
        out_pos,
        kernel,
        csr,
        upstream,
    }
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}
fn p64(v: &[[f32; 3]]) -> Vec<[f64; 3]> {
    v.iter().map(|p| p.map(|x| x as f64)).collect()
}
fn flat<T: Copy>(v: &[[T; 3]]) -> Vec<T> {
    v.iter().flatten().copied().collect()
}

/// `L = Σ out·G` of the f64 forward (bias 0: it has no position gradient).
fn loss64(c: &Case, inp: &[[f64; 3]], out: &[[f64; 3]]) -> f64 {
    let bias = vec![0.0; c.opts.out_channels];
    let y = cconv_forward_generic_cpu(
        &c.opts,
        inp,
        &f64s(&c.inp_feat),
        out,
        &c.csr,
        &f64s(&c.kernel),
        &bias,
    );
    y.iter().zip(&c.upstream).map(|(a, &g)| a * g as f64).sum()
}

fn grads64(c: &Case) -> PositionGrads<f64> {
    cconv_grad_positions_cpu(
        &c.opts,
        &p64(&c.inp_pos),
        &f64s(&c.inp_feat),
        &p64(&c.out_pos),
        &c.csr,
        &f64s(&c.kernel),
        &f64s(&c.upstream),
    )
}

fn grads32(c: &Case) -> PositionGrads<f32> {
    cconv_grad_positions_cpu(
        &c.opts,
        &c.inp_pos,
        &c.inp_feat,
        &c.out_pos,
        &c.csr,
        &c.kernel,
        &c.upstream,
    )
}

/// Central differences of [`loss64`] w.r.t. every coordinate of both point sets.
fn central_differences(c: &Case, h: f64) -> PositionGrads<f64> {
    let (inp, out) = (p64(&c.inp_pos), p64(&c.out_pos));
    let mut g = PositionGrads {
        inp_positions: vec![[0.0; 3]; inp.len()],
        out_positions: vec![[0.0; 3]; out.len()],
    };
    for j in 0..inp.len() {
        for a in 0..3 {
            let (mut p, mut m) = (inp.clone(), inp.clone());
            p[j][a] += h;
            m[j][a] -= h;
            g.inp_positions[j][a] = (loss64(c, &p, &out) - loss64(c, &m, &out)) / (2.0 * h);
        }
    }
    for i in 0..out.len() {
        for a in 0..3 {
            let (mut p, mut m) = (out.clone(), out.clone());
            p[i][a] += h;
            m[i][a] -= h;
            g.out_positions[i][a] = (loss64(c, &inp, &p) - loss64(c, &inp, &m)) / (2.0 * h);
        }
    }
    g
}

/// max |a − b| / max |b| in f64.
fn rel64(a: &[f64], b: &[f64]) -> f64 {
    let num = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    let den = b.iter().map(|y| y.abs()).fold(0.0, f64::max);
    num / den.max(f64::MIN_POSITIVE)
}

fn max_abs64(a: &[f64]) -> f64 {
    a.iter().map(|x| x.abs()).fold(0.0, f64::max)
}

/// The differentiated function is the forward: the f64 forward agrees with the f32 twin.
#[test]
fn generic_forward_is_the_forward() {
    for (n, opts) in all_options(3, 2).iter().enumerate() {
        let c = case(opts, 100 + n as u64, 60, 40, 0.25);
        let bias = vec![0.0f32; 2];
        let want = cconv_forward_cpu(
            opts,
            &c.inp_pos,
            &c.inp_feat,
            &c.out_pos,
            &c.csr,
            &c.kernel,
            &bias,
        );
        let got64 = cconv_forward_generic_cpu(
            opts,
            &p64(&c.inp_pos),
            &f64s(&c.inp_feat),
            &p64(&c.out_pos),
            &c.csr,
            &f64s(&c.kernel),
            &[0.0; 2],
        );
        let got: Vec<f32> = got64.iter().map(|&v| v as f32).collect();
        let e = rel_err(&got, &want);
        assert!(e <= 1e-5, "{opts:?}: {e}");
    }
}

/// The f64 twin against central differences (h = 1e-7) of the f64 forward, every option.
/// Points are random (no coincident pairs, where the maps are not differentiable); the
/// lists are fixed, as the gradient assumes.
#[test]
fn f64_twin_matches_central_differences() {
    let mut worst = 0.0f64;
    let mut nonzero = 0;
    for (n, opts) in all_options(3, 2).iter().enumerate() {
        let c = case(opts, 7 + n as u64, 24, 16, 0.2);
        assert!(c.csr.index.len() > 100, "{}", c.csr.index.len());
        let an = grads64(&c);
        let fd = central_differences(&c, 1e-7);
        let (ai, fi) = (flat(&an.inp_positions), flat(&fd.inp_positions));
        let (ao, fo) = (flat(&an.out_positions), flat(&fd.out_positions));
        let all_zero =
            opts.interpolation == Interpolation::NearestNeighbor && opts.window.is_none();
        if all_zero {
            // Piecewise-constant weights, no window: the gradient is zero, and so are
            // the differences away from the cells' borders.
            assert!(max_abs64(&ai) == 0.0 && max_abs64(&ao) == 0.0, "{opts:?}");
            assert!(max_abs64(&fi) <= 1e-6 && max_abs64(&fo) <= 1e-6, "{opts:?}");
            continue;
        }
        nonzero += 1;
        assert!(max_abs64(&ai) > 1e-3, "{opts:?}: degenerate case");
        let e = rel64(&ai, &fi).max(rel64(&ao, &fo));
        worst = worst.max(e);
        assert!(e <= 1e-6, "{opts:?}: analytic vs central differences {e:e}");
        // Pairs are translation invariant: Σ ∂L/∂x + Σ ∂L/∂y = 0.
        for a in 0..3 {
            let s: f64 = an.inp_positions.iter().map(|g| g[a]).sum::<f64>()
                + an.out_positions.iter().map(|g| g[a]).sum::<f64>();
            assert!(
                s.abs() <= 1e-9 * max_abs64(&ai) * ai.len() as f64,
                "{opts:?}: {s}"
            );
        }
    }
    assert_eq!(nonzero, 108 - 12);
    println!("worst relative error vs central differences: {worst:e}");
}

/// Each term of the gradient matters: dropping the window's or ψ's part (by changing
/// the options under the same forward) moves the gradient far past the tolerance.
#[test]
fn window_and_psi_terms_are_needed() {
    let mut opts = all_options(3, 2)[0].clone();
    opts.window = Some(Window::Poly6);
    opts.normalize = true;
    let c = case(&opts, 3, 24, 16, 0.2);
    let fd = central_differences(&c, 1e-7);
    let fi = flat(&fd.inp_positions);
    assert!(rel64(&flat(&grads64(&c).inp_positions), &fi) <= 1e-6);
    // The pair vectors without the β term, i.e. ψ treated as a constant.
    let lists = &c.csr;
    let v = lf_nn::cpu::cconv_position_pairs_cpu(
        &CConvOptions {
            normalize: false,
            ..opts.clone()
        },
        &p64(&c.inp_pos),
        &f64s(&c.inp_feat),
        &p64(&c.out_pos),
        lists,
        &f64s(&c.kernel),
        &scaled_upstream64(&c),
    );
    let t = lf_grid::transpose_csr_cpu(lists, c.inp_pos.len());
    let no_beta = lf_nn::cpu::cconv_position_gather_cpu(lists, &t, &v);
    let e = rel64(&flat(&no_beta.inp_positions), &fi);
    assert!(e > 1e-2, "ψ's term made no difference: {e}");
}

/// `G/ψ` in f64, ψ the window sum (what the normalised forward divides by).
fn scaled_upstream64(c: &Case) -> Vec<f64> {
    let ex = lf_nn::cpu::Extent::<f64>::new(c.opts.extent);
    let (inp, out) = (p64(&c.inp_pos), p64(&c.out_pos));
    let cout = c.opts.out_channels;
    let mut g = f64s(&c.upstream);
    for i in 0..out.len() {
        let psi: f64 = c
            .csr
            .neighbors(i)
            .iter()
            .map(|&j| {
                lf_nn::cpu::pair_jet(&c.opts, &ex, inp[j as usize], out[i])
                    .a
                    .v
            })
            .sum();
        if psi != 0.0 {
            g[i * cout..][..cout].iter_mut().for_each(|v| *v /= psi);
        }
    }
    g
}

/// The f32 twin is the f64 twin rounded: relative to the largest entry, within 1e-4
/// (f32 ε ≈ 1.2e-7 amplified by the cancellation between a pair's corner values).
#[test]
fn f32_twin_matches_f64_twin() {
    let mut worst = 0.0f64;
    for (n, opts) in all_options(5, 4).iter().enumerate() {
        let c = case(opts, 500 + n as u64, 80, 60, 0.3);
        let (a, b) = (grads32(&c), grads64(&c));
        for (x, y) in [
            (&a.inp_positions, &b.inp_positions),
            (&a.out_positions, &b.out_positions),
        ] {
            let (x, y) = (flat(x), flat(y));
            let x: Vec<f64> = x.iter().map(|&v| v as f64).collect();
            let e = rel64(&x, &y);
            worst = worst.max(e);
            assert!(e <= 1e-4, "{opts:?}: {e:e}");
        }
    }
    println!("worst f32 twin vs f64 twin (relative to the largest entry): {worst:e}");
}

/// Runs the GPU stages once; `transposed` from a [`lf_grid::CsrTranspose`] of the caller
/// when asked.
fn run_gpu(
    gpu: &lf_gpu::Gpu,
    stage: &mut CConvPositionGrad,
    c: &Case,
    feat: &[f32],
    relu: bool,
    own_transpose: bool,
) -> PositionGrads<f32> {
    let inp_pos = gpu.upload("inp_pos", &vec4(&c.inp_pos));
    let out_pos = gpu.upload("out_pos", &vec4(&c.out_pos));
    let feat = gpu.upload("feat", feat);
    let rs = gpu.upload("row_splits", &c.csr.row_splits);
    let idx = gpu.upload("index", &c.csr.index);
    let up = gpu.upload("upstream", &c.upstream);
    let mut enc = gpu.encoder();
    let mut t = lf_grid::CsrTranspose::new(gpu);
    let n_pairs = c.csr.index.len();
    if !own_transpose {
        t.record(
            gpu,
            &mut enc,
            &rs,
            &idx,
            c.out_pos.len(),
            c.inp_pos.len(),
            n_pairs,
        );
    }
    let inputs = PositionGradInputs {
        inp_positions: &inp_pos,
        inp_features: MatView::full(&feat, c.opts.in_channels),
        n_in: c.inp_pos.len(),
        relu,
        out_positions: &out_pos,
        n_out: c.out_pos.len(),
        row_splits: &rs,
        index: &idx,
        n_pairs,
        upstream: &up,
        transposed: (!own_transpose).then_some(&t),
    };
    stage.record(gpu, &mut enc, &inputs);
    gpu.submit(enc);
    stage.read(gpu, c.inp_pos.len(), c.out_pos.len())
}

fn bits(g: &PositionGrads<f32>) -> Vec<u32> {
    flat(&g.inp_positions)
        .iter()
        .chain(&flat(&g.out_positions))
        .map(|v| v.to_bits())
        .collect()
}

/// GPU tolerance: 2e-5 of the largest entry. The stages compute what the twin computes in
/// the same order; they differ only where WGSL's sqrt, atan and division are not correctly
/// rounded (and where the compiler contracts a multiply-add), each a few f32 ulps, which
/// the cancellation between the corner values of a pair (their weights' gradients sum to
/// zero) amplifies by about the ratio of a cell value to its differences.
const GPU_TOL: f32 = 2e-5;

fn gpu_vs_twin(got: &PositionGrads<f32>, want: &PositionGrads<f32>) -> f32 {
    rel_err(&flat(&got.inp_positions), &flat(&want.inp_positions)).max(rel_err(
        &flat(&got.out_positions),
        &flat(&want.out_positions),
    ))
}

#[test]
fn gpu_matches_twin_every_option() {
    let gpu = lf_test_support::shared_gpu();
    let mut worst = 0.0f32;
    for (n, opts) in all_options(5, 4).iter().enumerate() {
        let c = case(opts, 900 + n as u64, 300, 200, 0.4);
        let want = grads32(&c);
        let mut stage = CConvPositionGrad::new(gpu, opts.clone(), &c.kernel);
        let got = run_gpu(gpu, &mut stage, &c, &c.inp_feat, false, true);
        let e = gpu_vs_twin(&got, &want);
        worst = worst.max(e);
        assert!(e <= GPU_TOL, "{opts:?}: {e:e}");
        // The caller's inverted lists give the same bits; so does a second run.
        let again = run_gpu(gpu, &mut stage, &c, &c.inp_feat, false, false);
        assert_eq!(bits(&got), bits(&again), "{opts:?}: not deterministic");
    }
    println!("worst GPU vs twin (relative to the largest entry): {worst:e}");
}

/// ReLU applied by the stage equals ReLU applied by the caller, bit for bit.
#[test]
fn gpu_relu_features() {
    let gpu = lf_test_support::shared_gpu();
    let opts = CConvOptions::dlf(5, 4);
    let c = case(&opts, 11, 300, 200, 0.4);
    let relu: Vec<f32> = c.inp_feat.iter().map(|&f| f.max(0.0)).collect();
    let mut stage = CConvPositionGrad::new(gpu, opts, &c.kernel);
    let fused = run_gpu(gpu, &mut stage, &c, &c.inp_feat, true, true);
    let applied = run_gpu(gpu, &mut stage, &c, &relu, false, true);
    assert_eq!(bits(&fused), bits(&applied));
    let plain = run_gpu(gpu, &mut stage, &c, &c.inp_feat, false, true);
    assert_ne!(bits(&fused), bits(&plain));
}

/// The GPU on wider channels (C_in 16, C_out 8) and more points against the twin (the
/// paper's C_in 96 is timed by `timing_conv1`).
#[test]
fn gpu_matches_twin_wide_layer() {
    let gpu = lf_test_support::shared_gpu();
    let opts = CConvOptions::dlf(16, 8);
    let c = case(&opts, 21, 500, 400, 0.5);
    let want = grads32(&c);
    let mut stage = CConvPositionGrad::new(gpu, opts, &c.kernel);
    let got = run_gpu(gpu, &mut stage, &c, &c.inp_feat, false, true);
    let e = gpu_vs_twin(&got, &want);
    assert!(e <= GPU_TOL, "{e:e}");
}

// ---- peers/fixtures/cconv_positions: PyTorch autograd of peers/cconv_torch ----

fn peer_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../peers/fixtures/cconv_positions")
}

fn parse_options(m: &serde_json::Value, ks: &[usize]) -> CConvOptions {
    let s = |k: &str| {
        m[k].as_str()
            .unwrap_or_else(|| panic!("field {k}"))
            .to_string()
    };
    let off: Vec<f32> = m["offset"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    CConvOptions {
        coordinate_mapping: match s("mapping").as_str() {
            "ball_to_cube_volume_preserving" => CoordinateMapping::BallToCubeVolumePreserving,
            "ball_to_cube_radial" => CoordinateMapping::BallToCubeRadial,
            "identity" => CoordinateMapping::Identity,
            x => panic!("mapping {x}"),
        },
        interpolation: match s("interpolation").as_str() {
            "linear" => Interpolation::Linear,
            "linear_border" => Interpolation::LinearBorder,
            "nearest_neighbor" => Interpolation::NearestNeighbor,
            x => panic!("interpolation {x}"),
        },
        window: match s("window").as_str() {
            "none" => None,
            "poly6" => Some(Window::Poly6),
            "peak" => Some(Window::Peak),
            x => panic!("window {x}"),
        },
        normalize: m["normalize"].as_bool().unwrap(),
        align_corners: m["align_corners"].as_bool().unwrap(),
        offset: [off[0], off[1], off[2]],
        ignore_query_points: m["ignore_query_points"].as_bool().unwrap(),
        extent: m["extent"].as_f64().unwrap() as f32,
        kernel_size: [ks[0], ks[1], ks[2]],
        in_channels: ks[3],
        out_channels: ks[4],
    }
}

/// GPU and f32 twin against PyTorch autograd of the independent dense reference
/// (`peers/cconv_torch/cconv_torch.py`, run in float64 on these f32 inputs), within 1e-4
/// of the largest entry; the lists are the fixture's own (`row_splits`, `index`).
#[test]
fn peer_fixtures() {
    let path = peer_dir().join("cconv_positions.safetensors");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let meta: serde_json::Value =
        serde_json::from_str(&header.metadata().as_ref().unwrap()["cases"]).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let gpu = lf_test_support::shared_gpu();
    let cases = meta.as_object().unwrap();
    assert!(cases.len() >= 6);
    for (name, m) in cases {
        let f = |k: &str| -> (Vec<f32>, Vec<usize>) {
            let t = st
                .tensor(&format!("{name}.{k}"))
                .unwrap_or_else(|_| panic!("{name}.{k}"));
            (bytemuck::pod_collect_to_vec(t.data()), t.shape().to_vec())
        };
        let u = |k: &str| -> Vec<u32> {
            let t = st.tensor(&format!("{name}.{k}")).unwrap();
            bytemuck::pod_collect_to_vec::<u8, i64>(t.data())
                .iter()
                .map(|&v| v as u32)
                .collect()
        };
        let pts = |v: Vec<f32>| -> Vec<[f32; 3]> {
            v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
        };
        let (kernel, ks) = f("kernel");
        let opts = parse_options(m, &ks);
        let c = Case {
            inp_pos: pts(f("inp_positions").0),
            out_pos: pts(f("out_positions").0),
            inp_feat: f("inp_features").0,
            kernel,
            csr: Csr {
                row_splits: u("row_splits"),
                index: u("index"),
            },
            upstream: f("upstream").0,
            opts,
        };
        // Our lists are the peer's (it searches densely with the same inclusive rule).
        let ours = lf_grid::neighbors_cpu(
            &c.inp_pos,
            &c.out_pos,
            c.opts.radius(),
            c.opts.ignore_query_points,
        );
        assert_eq!(ours, c.csr, "{name}: neighbour lists");
        let want = PositionGrads {
            inp_positions: pts(f("grad_inp_positions").0),
            out_positions: pts(f("grad_out_positions").0),
        };
        let wi = flat(&want.inp_positions);
        assert!(wi.iter().any(|&v| v != 0.0), "{name}: empty reference");
        let twin = grads32(&c);
        let mut stage = CConvPositionGrad::new(gpu, c.opts.clone(), &c.kernel);
        let dev = run_gpu(gpu, &mut stage, &c, &c.inp_feat, false, true);
        let et = gpu_vs_twin(&twin, &want);
        let eg = gpu_vs_twin(&dev, &want);
        println!("{name}: twin vs torch {et:e}, GPU vs torch {eg:e}");
        assert!(et <= 1e-4 && eg <= 1e-4, "{name}: twin {et:e}, GPU {eg:e}");
    }
}

/// Stage by stage: the pairs stage against [`cconv_position_pairs_cpu`] (float
/// tolerance), and the gather stage, run by the twin on the GPU's own pair vectors, bit
/// for bit (sums in the same order, no other arithmetic).
#[test]
fn gpu_stages_match_their_twins() {
    let gpu = lf_test_support::shared_gpu();
    for (n, opts) in all_options(5, 4).iter().enumerate().step_by(7) {
        let c = case(opts, 1300 + n as u64, 300, 200, 0.4);
        let mut stage = CConvPositionGrad::new(gpu, opts.clone(), &c.kernel);
        let got = run_gpu(gpu, &mut stage, &c, &c.inp_feat, false, true);
        let n_pairs = c.csr.index.len();
        let pairs: Vec<[f32; 3]> = gpu
            .read_range(&stage.pair_grad, 0, n_pairs)
            .into_iter()
            .map(|v| [v[0], v[1], v[2]])
            .collect();
        let want = lf_nn::cpu::cconv_position_pairs_cpu(
            opts,
            &c.inp_pos,
            &c.inp_feat,
            &c.out_pos,
            &c.csr,
            &c.kernel,
            &c.upstream,
        );
        let e = rel_err(&flat(&pairs), &flat(&want));
        assert!(e <= GPU_TOL, "{opts:?}: pairs {e:e}");
        let t = lf_grid::transpose_csr_cpu(&c.csr, c.inp_pos.len());
        let gathered = lf_nn::cpu::cconv_position_gather_cpu(&c.csr, &t, &pairs);
        assert_eq!(bits(&got), bits(&gathered), "{opts:?}: gather order");
    }
}

/// Timing (not a test): the position gradients of the paper's conv1 shape (C_in 96,
/// C_out 64) on a jittered lattice of `LF_POS_N`³ points (default 10³), without and with
/// the transform stage, against the layer's forward, on the current adapter:
/// `cargo test -p lf-nn --test position_grads -- --ignored --nocapture`.
#[test]
#[ignore]
fn timing_conv1() {
    use std::time::Instant;
    let gpu = lf_test_support::shared_gpu();
    let side: usize = std::env::var("LF_POS_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let mut rng = Rng::new(7);
    let mut pos = Vec::new();
    for z in 0..side {
        for y in 0..side {
            for x in 0..side {
                pos.push([x, y, z].map(|v| v as f32 * 0.05 + rng.uniform(-0.01, 0.01)));
            }
        }
    }
    let n = pos.len();
    let opts = CConvOptions::dlf(96, 64);
    let csr = lf_grid::neighbors_cpu(&pos, &pos, opts.radius(), true);
    let kernel = rng.vec(opts.column_len() * 64, -0.05, 0.05);
    let feat = rng.vec(n * 96, -1.0, 1.0);
    let upstream = rng.vec(n * 64, -1.0, 1.0);
    let p4 = gpu.upload("pos", &vec4(&pos));
    let fb = gpu.upload("feat", &feat);
    let rs = gpu.upload("rs", &csr.row_splits);
    let ix = gpu.upload("ix", &csr.index);
    let up = gpu.upload("up", &upstream);
    let out = gpu.zeros::<f32>("out", n * 64);
    let mut layer = lf_nn::CConvLayer::new(gpu, opts.clone(), &kernel, &vec![0.0; 64]);
    let mut stage = CConvPositionGrad::new(gpu, opts, &kernel);
    let time = |f: &mut dyn FnMut(&mut lf_gpu::wgpu::CommandEncoder)| {
        let mut ms = Vec::new();
        for _ in 0..3 {
            let t = Instant::now();
            let mut enc = gpu.encoder();
            f(&mut enc);
            gpu.submit(enc);
            gpu.wait();
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        ms
    };
    let fwd = time(&mut |enc| {
        let inputs = lf_nn::CConvInputs {
            geometry: None,
            inp_positions: &p4,
            inp_features: MatView::full(&fb, 96),
            out_positions: &p4,
            n_out: n,
            row_splits: &rs,
            index: &ix,
        };
        let mut pass = enc.begin_compute_pass(&Default::default());
        layer.record(
            gpu,
            &mut pass,
            &inputs,
            MatView::full(&out, 64),
            &Default::default(),
        );
    });
    let mut bwd_of = |transform: bool| {
        stage.set_transform(Some(transform));
        time(&mut |enc| {
            let inputs = PositionGradInputs {
                inp_positions: &p4,
                inp_features: MatView::full(&fb, 96),
                n_in: n,
                relu: false,
                out_positions: &p4,
                n_out: n,
                row_splits: &rs,
                index: &ix,
                n_pairs: csr.index.len(),
                upstream: &up,
                transposed: None,
            };
            stage.record(gpu, enc, &inputs);
        })
    };
    let (direct, cached) = (bwd_of(false), bwd_of(true));
    let best = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "{n} points, {:.1} neighbours each: forward {fwd:.1?} ms; position gradients direct \
         {direct:.1?} ms, with the transform {cached:.1?} ms ({:.2}× faster, best of 3)",
        csr.index.len() as f64 / n as f64,
        best(&direct) / best(&cached)
    );
}

/// Points with no neighbours (either side) get exactly zero, on the GPU and in the twin.
#[test]
fn empty_neighbourhoods_are_zero() {
    let gpu = lf_test_support::shared_gpu();
    let opts = CConvOptions {
        normalize: true,
        ..CConvOptions::dlf(3, 2)
    };
    // Sparse points: many lists empty, some not.
    let c = case(&opts, 31, 200, 150, 1.5);
    let empty_out = (0..c.csr.rows())
        .filter(|&i| c.csr.neighbors(i).is_empty())
        .count();
    assert!(empty_out > 10 && !c.csr.index.is_empty(), "{empty_out}");
    let want = grads32(&c);
    let mut stage = CConvPositionGrad::new(gpu, opts, &c.kernel);
    let got = run_gpu(gpu, &mut stage, &c, &c.inp_feat, false, true);
    assert!(gpu_vs_twin(&got, &want) <= GPU_TOL);
    let t = lf_grid::transpose_csr_cpu(&c.csr, c.inp_pos.len());
    for (i, g) in got.out_positions.iter().enumerate() {
        if c.csr.neighbors(i).is_empty() {
            assert_eq!(*g, [0.0; 3]);
            assert_eq!(want.out_positions[i], [0.0; 3]);
        }
    }
    for (j, g) in got.inp_positions.iter().enumerate() {
        if t.entries(j).next().is_none() {
            assert_eq!(*g, [0.0; 3]);
        }
    }
}

/// A stage reused on lists of other sizes gives the bits of a fresh one: nothing of an
/// earlier call's buffers leaks into the next (the training graph reuses one per conv).
#[test]
fn gpu_reuse_across_sizes() {
    let gpu = lf_test_support::shared_gpu();
    let opts = CConvOptions::dlf(5, 4);
    let (large, small) = (
        case(&opts, 31, 400, 300, 0.4),
        case(&opts, 32, 200, 150, 0.4),
    );
    for own in [true, false] {
        let mut fresh = CConvPositionGrad::new(gpu, opts.clone(), &small.kernel);
        let want = run_gpu(gpu, &mut fresh, &small, &small.inp_feat, false, own);
        let mut reused = CConvPositionGrad::new(gpu, opts.clone(), &large.kernel);
        run_gpu(gpu, &mut reused, &large, &large.inp_feat, false, own);
        reused.set_kernel(gpu, &small.kernel);
        let got = run_gpu(gpu, &mut reused, &small, &small.inp_feat, false, own);
        assert_eq!(bits(&got), bits(&want), "own transpose {own}");
    }
}

/// Wide layers on dense points (about 50 pairs a row), up to the paper's conv1 (96 → 64),
/// against the twin. One invocation per row failed these on lavapipe (0.3–0.7 of the
/// largest entry off for C_in·C_out from about 190 up: long rows came back part-written),
/// where the narrow cases above passed.
#[test]
fn gpu_matches_twin_network_layers() {
    let gpu = lf_test_support::shared_gpu();
    for (cin, cout) in [(24, 16), (16, 16), (16, 3), (64, 2), (2, 64), (96, 64)] {
        let opts = CConvOptions::dlf(cin, cout);
        let c = case(&opts, 41, 300, 300, 0.4);
        let want = grads32(&c);
        let mut stage = CConvPositionGrad::new(gpu, opts, &c.kernel);
        let got = run_gpu(gpu, &mut stage, &c, &c.inp_feat, false, true);
        let e = gpu_vs_twin(&got, &want);
        eprintln!("{cin} → {cout}: {e:e}");
        assert!(e <= GPU_TOL, "{cin} → {cout}: {e:e}");
    }
}

/// The transform path (`cconv_grad_pos_transform.wgsl`, then the pairs stage's CACHED
/// variant) against the direct one: the same bits of both position gradients for every
/// option without normalisation and for the network's layer widths; U against its twin
/// (`cconv_position_transform_cpu`).
#[test]
fn transform_path_gives_the_same_bits() {
    let gpu = lf_test_support::shared_gpu();
    let mut cases: Vec<CConvOptions> = all_options(5, 4)
        .into_iter()
        .filter(|o| !o.normalize)
        .collect();
    cases.extend([(24, 16), (96, 64), (2, 64)].map(|(i, o)| CConvOptions::dlf(i, o)));
    for (n, opts) in cases.iter().enumerate() {
        let c = case(opts, 1700 + n as u64, 300, 200, 0.4);
        let mut stage = CConvPositionGrad::new(gpu, opts.clone(), &c.kernel);
        stage.set_transform(Some(false));
        let direct = run_gpu(gpu, &mut stage, &c, &c.inp_feat, true, true);
        assert!(!stage.took_transform());
        stage.set_transform(Some(true));
        let cached = run_gpu(gpu, &mut stage, &c, &c.inp_feat, true, true);
        assert!(stage.took_transform());
        assert_eq!(bits(&direct), bits(&cached), "{opts:?}");
        let u_len = c.out_pos.len() * opts.cells() * opts.in_channels;
        let u = gpu.read_range(&stage.transformed, 0, u_len);
        let want = lf_nn::cpu::cconv_position_transform_cpu(opts, &c.kernel, &c.upstream);
        let e = rel_err(&u, &want);
        assert!(e <= GPU_TOL, "{opts:?}: U {e:e}");
    }
    // The default takes it where rows are long (here ~40 pairs a row against 64 cells / 8).
    let opts = CConvOptions::dlf(5, 4);
    let c = case(&opts, 1799, 300, 200, 0.4);
    let mut stage = CConvPositionGrad::new(gpu, opts, &c.kernel);
    run_gpu(gpu, &mut stage, &c, &c.inp_feat, false, true);
    let rows = c.csr.index.len() as f64 / c.out_pos.len() as f64;
    assert_eq!(
        stage.took_transform(),
        rows * 8.0 >= 64.0,
        "{rows} pairs a row"
    );
}
