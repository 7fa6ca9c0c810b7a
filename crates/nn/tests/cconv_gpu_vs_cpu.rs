//! GPU CConv layer against its CPU twin on random data: every option combination,
//! non-cubic kernels, C_in not a multiple of 4, chunking, determinism.
mod common;

use common::{ConvCase, Rng, gpu, rel_err, run_gpu, run_gpu_path, run_layer, vec4};
use lf_nn::{
    CConvGeometry, CConvInputs, CConvLayer, CConvOptions, ConvPath, CoordinateMapping,
    GemmEpilogue, GemmVariant, GeometryInputs, Interpolation, MatView, Window, cconv_forward_cpu,
};

/// Random points in a box a few radii wide, half of the outputs on input points.
fn case(rng: &mut Rng, opts: CConvOptions, n_in: usize, n_out: usize) -> ConvCase {
    let inp_pos = rng.points(n_in, 0.0, 0.4);
    let mut out_pos = rng.points(n_out, 0.0, 0.4);
    for (i, p) in out_pos.iter_mut().enumerate().take(n_out / 2) {
        *p = inp_pos[i % n_in];
    }
    let csr = lf_grid::neighbors_cpu(&inp_pos, &out_pos, opts.radius(), opts.ignore_query_points);
    let inp_feat = rng.vec(n_in * opts.in_channels, -1.0, 1.0);
    let kernel = rng.vec(opts.column_len() * opts.out_channels, -0.05, 0.05);
    let bias = rng.vec(opts.out_channels, -0.1, 0.1);
    ConvCase {
        opts,
        inp_pos,
        inp_feat,
        out_pos,
        kernel,
        bias,
        csr,
    }
}

fn cpu(c: &ConvCase) -> Vec<f32> {
    cconv_forward_cpu(
        &c.opts,
        &c.inp_pos,
        &c.inp_feat,
        &c.out_pos,
        &c.csr,
        &c.kernel,
        &c.bias,
    )
}

fn base(cin: usize, cout: usize, kernel_size: [usize; 3]) -> CConvOptions {
    CConvOptions {
        kernel_size,
        ..CConvOptions::dlf(cin, cout)
    }
}

#[test]
fn every_option_combination() {
    let gpu = gpu();
    let mut rng = Rng(1);
    let mut worst = 0.0f32;
    for mapping in [
        CoordinateMapping::BallToCubeVolumePreserving,
        CoordinateMapping::BallToCubeRadial,
        CoordinateMapping::Identity,
    ] {
        for interpolation in [
            Interpolation::Linear,
            Interpolation::LinearBorder,
            Interpolation::NearestNeighbor,
        ] {
            for window in [None, Some(Window::Poly6)] {
                for normalize in [false, true] {
                    for align_corners in [true, false] {
                        let opts = CConvOptions {
                            coordinate_mapping: mapping,
                            interpolation,
                            window,
                            normalize,
                            align_corners,
                            offset: [0.1, -0.2, 0.05],
                            ignore_query_points: normalize,
                            ..base(5, 7, [4, 4, 4])
                        };
                        let c = case(&mut rng, opts, 60, 40);
                        let want = cpu(&c);
                        for path in [ConvPath::Columns, ConvPath::TransformGather] {
                            let e = rel_err(&run_gpu_path(&gpu, &c, None, path), &want);
                            worst = worst.max(e);
                            assert!(e <= 1e-5, "{path:?} {:?}: rel err {e}", c.opts);
                        }
                    }
                }
            }
        }
    }
    eprintln!("72 combinations × 2 paths: worst GPU vs CPU rel err {worst:.3e}");
}

#[test]
fn non_cubic_kernels_and_odd_channels() {
    let gpu = gpu();
    let mut rng = Rng(2);
    for (ks, cin, cout) in [
        ([3, 2, 5], 3, 5),
        ([2, 5, 3], 6, 9),
        ([5, 3, 4], 1, 3),
        ([1, 4, 2], 7, 4),
        ([3, 4, 2], 8, 17),
        // The private-column fills: 4 channels per invocation (C_in 12), and 8 (C_in 16).
        ([4, 4, 4], 12, 5),
        ([4, 4, 4], 16, 6),
    ] {
        for interpolation in [
            Interpolation::Linear,
            Interpolation::LinearBorder,
            Interpolation::NearestNeighbor,
        ] {
            for align_corners in [true, false] {
                let opts = CConvOptions {
                    interpolation,
                    align_corners,
                    offset: [0.3, 0.1, -0.4],
                    ..base(cin, cout, ks)
                };
                let c = case(&mut rng, opts, 50, 33);
                for path in [ConvPath::Columns, ConvPath::TransformGather] {
                    let e = rel_err(&run_gpu_path(&gpu, &c, None, path), &cpu(&c));
                    assert!(
                        e <= 1e-5,
                        "{path:?} {ks:?} C_in {cin} C_out {cout} {interpolation:?} align {align_corners}: {e}"
                    );
                }
            }
        }
    }
}

#[test]
fn chunked_equals_unchunked_and_runs_are_deterministic() {
    let gpu = gpu();
    let mut rng = Rng(3);
    // C_in 12 takes the vec4 column path, C_out 70 several GEMM column tiles.
    let c = case(&mut rng, base(12, 70, [4, 4, 4]), 300, 257);
    let whole = run_gpu(&gpu, &c, None);
    let again = run_gpu(&gpu, &c, None);
    assert!(
        whole
            .iter()
            .zip(&again)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "two runs differ"
    );
    for rows in [1, 7, 64, 100] {
        let chunked = run_gpu(&gpu, &c, Some(rows));
        assert!(
            whole
                .iter()
                .zip(&chunked)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "chunk {rows} differs"
        );
    }
    // The same layer object reused across calls (cached uniforms and bind groups).
    let mut layer = CConvLayer::new(&gpu, c.opts.clone(), &c.kernel, &c.bias);
    layer.set_chunk_rows(50);
    let r1 = run_layer(&gpu, &mut layer, &c);
    let r2 = run_layer(&gpu, &mut layer, &c);
    assert_eq!(r1, whole);
    assert_eq!(r2, whole);
    assert!(rel_err(&whole, &cpu(&c)) <= 1e-5);
}

#[test]
fn empty_neighbourhoods() {
    let gpu = gpu();
    let mut rng = Rng(4);
    let mut opts = base(4, 6, [4, 4, 4]);
    opts.normalize = true;
    let mut c = case(&mut rng, opts, 20, 30);
    // Outputs far away: no neighbours, output = bias (ψ = 0 is not divided by).
    for p in c.out_pos.iter_mut().skip(20) {
        *p = [5.0, 5.0, 5.0];
    }
    c.csr = lf_grid::neighbors_cpu(&c.inp_pos, &c.out_pos, c.opts.radius(), true);
    let (want, got) = (cpu(&c), run_gpu(&gpu, &c, None));
    assert!(rel_err(&got, &want) <= 1e-5);
    assert_eq!(&got[20 * 6..21 * 6], &c.bias[..]);
}

#[test]
fn tiled_gemm_layer_matches_cpu() {
    // The real-GPU GEMM, run here on the software adapter for correctness.
    let gpu = gpu();
    let mut rng = Rng(9);
    for (cin, cout) in [(5, 7), (96, 64), (64, 3)] {
        let c = case(&mut rng, base(cin, cout, [4, 4, 4]), 120, 90);
        for path in [ConvPath::Columns, ConvPath::TransformGather] {
            let mut layer = CConvLayer::with_gemm_variant(
                &gpu,
                c.opts.clone(),
                &c.kernel,
                &c.bias,
                GemmVariant::TILED,
            );
            layer.set_path(path);
            let e = rel_err(&run_layer(&gpu, &mut layer, &c), &cpu(&c));
            assert!(e <= 1e-5, "C_in {cin} C_out {cout} {path:?}: rel err {e}");
        }
    }
}

/// The private-column fill reads 4-aligned features as texels (`lf_gpu::TexelRows`) and
/// others from the storage buffer: both give the same bits. One float of padding makes
/// the buffer's length odd, which forces the storage-buffer fill on the same rows.
#[test]
fn texel_and_storage_features_give_the_same_bits() {
    let gpu = gpu();
    let mut rng = Rng(11);
    for cin in [12, 16] {
        let c = case(&mut rng, base(cin, 8, [4, 4, 4]), 300, 257);
        let run = |pad: usize| {
            let mut feat = c.inp_feat.clone();
            feat.extend(std::iter::repeat_n(0.0, pad));
            let inp_pos = gpu.upload("inp_pos", &vec4(&c.inp_pos));
            let out_pos = gpu.upload("out_pos", &vec4(&c.out_pos));
            let feat = gpu.upload("feat", &feat);
            let rs = gpu.upload("row_splits", &c.csr.row_splits);
            let idx = gpu.upload("index", &c.csr.index);
            let out = gpu.zeros::<f32>("out", c.out_pos.len() * 8);
            let inputs = CConvInputs {
                geometry: None,
                inp_positions: &inp_pos,
                inp_features: MatView::full(&feat, cin),
                out_positions: &out_pos,
                n_out: c.out_pos.len(),
                row_splits: &rs,
                index: &idx,
            };
            let mut layer = CConvLayer::new(&gpu, c.opts.clone(), &c.kernel, &c.bias);
            layer.set_path(ConvPath::Columns);
            let mut enc = gpu.encoder();
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                let epi = GemmEpilogue {
                    relu_a: true,
                    ..Default::default()
                };
                layer.record(&gpu, &mut pass, &inputs, MatView::full(&out, 8), &epi);
            }
            gpu.submit(enc);
            gpu.read(&out)
        };
        let (texels, storage) = (run(0), run(1));
        assert!(storage.iter().any(|v| *v != 0.0), "a vacuous output");
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&texels), bits(&storage), "C_in {cin}");
    }
}

/// The columns written as texels and read by the GEMM as texels and the geometry read as
/// texels (and the transform path's `G`), or all through storage buffers: the same sums,
/// so the same bits, over several chunks.
#[test]
fn texel_and_storage_operands_give_the_same_bits() {
    let gpu = gpu();
    let mut rng = Rng(12);
    for cin in [12, 16] {
        let c = case(&mut rng, base(cin, 8, [4, 4, 4]), 300, 257);
        let inp_pos = gpu.upload("inp_pos", &vec4(&c.inp_pos));
        let out_pos = gpu.upload("out_pos", &vec4(&c.out_pos));
        let feat = gpu.upload("feat", &c.inp_feat);
        let rs = gpu.upload("row_splits", &c.csr.row_splits);
        let idx = gpu.upload("index", &c.csr.index);
        let inputs = CConvInputs {
            geometry: None,
            inp_positions: &inp_pos,
            inp_features: MatView::full(&feat, cin),
            out_positions: &out_pos,
            n_out: c.out_pos.len(),
            row_splits: &rs,
            index: &idx,
        };
        let run = |texels: bool, path: ConvPath| {
            let mut geometry = CConvGeometry::new(&gpu);
            geometry.set_texels(texels);
            let gi = GeometryInputs {
                inp_positions: &inp_pos,
                out_positions: &out_pos,
                n_out: c.out_pos.len(),
                row_splits: &rs,
                index: &idx,
            };
            let mut enc = gpu.encoder();
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                geometry.record(&gpu, &mut pass, &c.opts, &gi);
            }
            gpu.submit(enc);
            let inputs = CConvInputs {
                geometry: Some(&geometry),
                ..inputs
            };
            let out = gpu.zeros::<f32>("out", c.out_pos.len() * 8);
            let variant = lf_nn::GemmVariant::registers(4, 2);
            let mut layer =
                CConvLayer::with_gemm_variant(&gpu, c.opts.clone(), &c.kernel, &c.bias, variant);
            layer.set_path(path);
            if path == ConvPath::Columns {
                layer.set_columns_as_texels(&gpu, texels);
            }
            layer.set_chunk_rows(120);
            let mut enc = gpu.encoder();
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                let epi = GemmEpilogue {
                    relu_a: true,
                    ..Default::default()
                };
                layer.record(&gpu, &mut pass, &inputs, MatView::full(&out, 8), &epi);
            }
            gpu.submit(enc);
            gpu.read(&out)
        };
        for path in [ConvPath::Columns, ConvPath::TransformGather] {
            let (texels, storage) = (run(true, path), run(false, path));
            assert!(storage.iter().any(|v| *v != 0.0), "a vacuous output");
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&texels), bits(&storage), "C_in {cin}, {path:?}");
        }
    }
}

/// The transform path's gather with 4 vec4 groups of output channels per invocation
/// (16 outputs) and with one (the same kernel's outputs 4 at a time): each output channel
/// gets the same products in the same order, so the same bits.
#[test]
fn gather_groups_give_the_same_bits() {
    let gpu = gpu();
    let mut rng = Rng(19);
    let wide = case(&mut rng, base(12, 16, [4, 4, 4]), 300, 257);
    let l = wide.opts.column_len();
    let w = run_gpu_path(&gpu, &wide, Some(100), ConvPath::TransformGather);
    for g in 0..4 {
        let cols = 4 * g..4 * g + 4;
        let narrow = ConvCase {
            opts: base(12, 4, [4, 4, 4]),
            kernel: (0..l)
                .flat_map(|t| wide.kernel[t * 16 + cols.start..t * 16 + cols.end].to_vec())
                .collect(),
            bias: wide.bias[cols.clone()].to_vec(),
            inp_pos: wide.inp_pos.clone(),
            inp_feat: wide.inp_feat.clone(),
            out_pos: wide.out_pos.clone(),
            csr: wide.csr.clone(),
        };
        let n = run_gpu_path(&gpu, &narrow, Some(100), ConvPath::TransformGather);
        assert!(n.iter().any(|v| *v != 0.0), "a vacuous output");
        let part: Vec<u32> = w
            .chunks(16)
            .flat_map(|r| r[cols.clone()].iter().map(|x| x.to_bits()))
            .collect();
        let bits: Vec<u32> = n.iter().map(|x| x.to_bits()).collect();
        assert_eq!(part, bits, "outputs {cols:?}");
    }
}

/// New weights set in place after a run (an optimiser step) give the bits of a layer
/// built with them, on both paths (the transform path rewrites its chunks' B in place).
#[test]
fn set_weights_equals_a_new_layer() {
    let gpu = gpu();
    let mut rng = Rng(23);
    let c = case(&mut rng, base(16, 16, [4, 4, 4]), 200, 150);
    let kernel2 = rng.vec(c.kernel.len(), -0.05, 0.05);
    let bias2 = rng.vec(c.bias.len(), -0.1, 0.1);
    let c2 = ConvCase {
        kernel: kernel2.clone(),
        bias: bias2.clone(),
        ..c.clone()
    };
    for path in [ConvPath::Columns, ConvPath::TransformGather] {
        let mut layer = CConvLayer::new(&gpu, c.opts.clone(), &c.kernel, &c.bias);
        layer.set_path(path);
        let before = run_layer(&gpu, &mut layer, &c);
        // The path it took, as its CPU twin is told (`lf_sim::cpu::ConvOrder`).
        assert_eq!(layer.took_transform(), path == ConvPath::TransformGather);
        layer.set_weights(&gpu, &kernel2, &bias2);
        let after = run_layer(&gpu, &mut layer, &c2);
        let fresh = run_gpu_path(&gpu, &c2, None, path);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_ne!(
            bits(&before),
            bits(&after),
            "{path:?}: the weights changed nothing"
        );
        assert_eq!(bits(&after), bits(&fresh), "{path:?}");
    }
}
