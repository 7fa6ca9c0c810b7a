//! GPU CConv backward against its CPU twins and Open3D's gradients; the GPU transpose of
//! the neighbour lists; determinism and chunk independence.
mod common;

use common::{CASES, Case, Rng, fixture, gpu, random_case, rel_err, vec4};
use lf_gpu::Gpu;
use lf_nn::{
    CConvBackward, CConvBackwardInputs, CConvGeometry, CConvGrads, CConvOptions, CoordinateMapping,
    GeometryInputs, Interpolation, KernelGradTile, MatView, Window, cconv_backward_cpu,
};

/// The CPU twin; `grad_features` picks the kernel gradient's formulation as the GPU's.
fn cpu_gf(c: &Case, grad_features: bool) -> CConvGrads {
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

/// Both formulations of the kernel gradient: from the transposed columns (with the
/// feature gradient) and from the refilled forward columns (without).
const BOTH: [bool; 2] = [true, false];

/// One backward on the GPU; features optionally as a channel slice of a wider buffer.
/// With `shared`, the geometry is recorded by the caller (as a forward would) and passed in.
/// Without `grad_features` the result's feature gradient is empty, as the twin's.
#[allow(clippy::too_many_arguments)]
fn run_opts(
    gpu: &Gpu,
    bwd: &mut CConvBackward,
    c: &Case,
    slice: Option<(usize, usize)>,
    shared: bool,
    relu: bool,
    grad_features: bool,
) -> CConvGrads {
    let cin = c.opts.in_channels;
    let inp_pos = gpu.upload("inp_pos", &vec4(&c.inp_pos));
    let out_pos = gpu.upload("out_pos", &vec4(&c.out_pos));
    let (stride, offset) = slice.unwrap_or((cin, 0));
    let mut wide = vec![f32::NAN; c.inp_pos.len() * stride];
    for (j, f) in c.inp_feat.chunks_exact(cin).enumerate() {
        wide[j * stride + offset..][..cin].copy_from_slice(f);
    }
    let feat = gpu.upload("feat", &wide);
    let rs = gpu.upload("row_splits", &c.csr.row_splits);
    let idx = gpu.upload("index", &c.csr.index);
    let g = gpu.upload("upstream", &c.upstream);
    let mut geo = CConvGeometry::new(gpu);
    let mut enc = gpu.encoder();
    if shared {
        let mut pass = enc.begin_compute_pass(&Default::default());
        let gi = GeometryInputs {
            inp_positions: &inp_pos,
            out_positions: &out_pos,
            n_out: c.out_pos.len(),
            row_splits: &rs,
            index: &idx,
        };
        geo.record(gpu, &mut pass, &c.opts, &gi);
    }
    let inputs = CConvBackwardInputs {
        inp_positions: &inp_pos,
        inp_features: MatView::slice(&feat, stride, offset),
        n_in: c.inp_pos.len(),
        relu,
        out_positions: &out_pos,
        n_out: c.out_pos.len(),
        row_splits: &rs,
        index: &idx,
        n_pairs: c.csr.index.len(),
        upstream: &g,
        grad_features,
        geometry: shared.then_some(&geo),
    };
    bwd.record(gpu, &mut enc, &inputs);
    gpu.submit(enc);
    let mut grads = bwd.read(gpu, c.inp_pos.len());
    if !grad_features {
        grads.inp_features.clear();
    }
    grads
}

fn run_gf(
    gpu: &Gpu,
    bwd: &mut CConvBackward,
    c: &Case,
    slice: Option<(usize, usize)>,
    grad_features: bool,
) -> CConvGrads {
    run_opts(gpu, bwd, c, slice, false, false, grad_features)
}

fn run_new_gf(gpu: &Gpu, c: &Case, chunk_rows: Option<usize>, grad_features: bool) -> CConvGrads {
    let mut bwd = CConvBackward::new(gpu, c.opts.clone(), &c.kernel);
    if let Some(r) = chunk_rows {
        bwd.set_chunk_rows(r);
    }
    run_gf(gpu, &mut bwd, c, None, grad_features)
}

fn run_new(gpu: &Gpu, c: &Case, chunk_rows: Option<usize>) -> CConvGrads {
    run_new_gf(gpu, c, chunk_rows, true)
}

fn errs(a: &CConvGrads, b: &CConvGrads) -> [f32; 3] {
    [
        rel_err(&a.kernel, &b.kernel),
        rel_err(&a.bias, &b.bias),
        rel_err(&a.inp_features, &b.inp_features),
    ]
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn same_bits(a: &CConvGrads, b: &CConvGrads) -> bool {
    bits(&a.kernel) == bits(&b.kernel)
        && bits(&a.bias) == bits(&b.bias)
        && bits(&a.inp_features) == bits(&b.inp_features)
}

#[test]
fn transpose_gpu_matches_cpu() {
    let gpu = gpu();
    let mut rng = Rng(21);
    let c = random_case(&mut rng, CConvOptions::dlf(1, 1), 500, 400);
    let want = lf_grid::transpose_csr_cpu(&c.csr, c.inp_pos.len());
    let rs = gpu.upload("row_splits", &c.csr.row_splits);
    let idx = gpu.upload("index", &c.csr.index);
    let mut t = lf_grid::CsrTranspose::new(&gpu);
    for _ in 0..2 {
        let mut enc = gpu.encoder();
        t.record(
            &gpu,
            &mut enc,
            &rs,
            &idx,
            c.out_pos.len(),
            c.inp_pos.len(),
            c.csr.index.len(),
        );
        gpu.submit(enc);
        assert_eq!(t.read(&gpu), want);
    }
    assert!(c.csr.index.len() > 2000);
}

#[test]
fn fixture_gradients() {
    lf_test_support::require_shared!(common::FIXTURE);
    let gpu = gpu();
    for name in CASES {
        let c = fixture(name);
        let [wk, wb, wf] = c.want.clone().unwrap();
        for gf in BOTH {
            let want = CConvGrads {
                kernel: wk.clone(),
                bias: wb.clone(),
                inp_features: if gf { wf.clone() } else { Vec::new() },
            };
            let twin = cpu_gf(&c, gf);
            let dev = run_new_gf(&gpu, &c, None, gf);
            let (e, et) = (errs(&dev, &want), errs(&dev, &twin));
            eprintln!(
                "{name}, grad_features {gf}: GPU rel err vs Open3D kernel {:.3e}, bias {:.3e}, \
                 inp_features {:.3e}; vs CPU twin {:.3e}, {:.3e}, {:.3e}",
                e[0], e[1], e[2], et[0], et[1], et[2]
            );
            assert!(e.iter().all(|&e| e <= 1e-4), "{name} vs Open3D: {e:?}");
            assert!(et.iter().all(|&e| e <= 1e-5), "{name} vs twin: {et:?}");
            assert_eq!(bits(&dev.bias), bits(&twin.bias), "{name}: bias order");
        }
    }
}

#[test]
fn deterministic_and_chunk_independent() {
    let gpu = gpu();
    let mut rng = Rng(22);
    let mut opts = CConvOptions::dlf(6, 5);
    opts.normalize = true;
    let c = random_case(&mut rng, opts, 300, 600);
    for gf in BOTH {
        let whole = run_new_gf(&gpu, &c, None, gf);
        assert!(
            same_bits(&whole, &run_new_gf(&gpu, &c, None, gf)),
            "two runs differ"
        );
        for rows in [1, 37, 256] {
            assert!(
                same_bits(&whole, &run_new_gf(&gpu, &c, Some(rows), gf)),
                "chunk {rows} differs ({gf})"
            );
        }
        // A reused object, features as a channel slice of a wider buffer.
        let mut bwd = CConvBackward::new(&gpu, c.opts.clone(), &c.kernel);
        bwd.set_chunk_rows(100);
        assert!(same_bits(
            &whole,
            &run_gf(&gpu, &mut bwd, &c, Some((11, 3)), gf)
        ));
        assert!(same_bits(&whole, &run_gf(&gpu, &mut bwd, &c, None, gf)));
        // The geometry brought by the caller (shared with the forward).
        assert!(same_bits(
            &whole,
            &run_opts(&gpu, &mut bwd, &c, None, true, false, gf)
        ));
        let e = errs(&whole, &cpu_gf(&c, gf));
        assert!(e.iter().all(|&e| e <= 1e-5), "{gf}: {e:?}");
    }
}

#[test]
fn random_options_match_cpu() {
    let gpu = gpu();
    let mut rng = Rng(23);
    let mut worst = [0.0f32; 3];
    let mut n = 0;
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
            for normalize in [false, true] {
                // Window, alignment and kernel shape drawn at random.
                let r = rng.next_u32();
                let ks = [[4, 4, 4], [3, 2, 5], [2, 5, 3]][(r % 3) as usize];
                let (cin, cout) = [(5, 7), (4, 3), (1, 9)][(r / 3 % 3) as usize];
                let opts = CConvOptions {
                    coordinate_mapping: mapping,
                    interpolation,
                    window: (r & 16 != 0).then_some(Window::Poly6),
                    normalize,
                    align_corners: r & 32 != 0,
                    offset: [0.1, -0.2, 0.05],
                    ignore_query_points: r & 64 != 0,
                    kernel_size: ks,
                    ..CConvOptions::dlf(cin, cout)
                };
                let c = random_case(&mut rng, opts, 80, 60);
                for gf in BOTH {
                    let e = errs(&run_new_gf(&gpu, &c, Some(25), gf), &cpu_gf(&c, gf));
                    for (w, e) in worst.iter_mut().zip(e) {
                        *w = w.max(e);
                    }
                    assert!(e.iter().all(|&e| e <= 1e-5), "{:?}, {gf}: {e:?}", c.opts);
                }
                n += 1;
            }
        }
    }
    eprintln!("{n} option sets: worst GPU vs CPU rel err {worst:?}");
}

#[test]
fn empty_neighbourhoods() {
    let gpu = gpu();
    let mut rng = Rng(24);
    let mut opts = CConvOptions::dlf(4, 6);
    opts.normalize = true;
    let mut c = random_case(&mut rng, opts, 30, 30);
    // Far-away outputs (no neighbours, ψ = 0) and far-away inputs (no one's neighbour).
    for p in c.out_pos.iter_mut().skip(20) {
        *p = [5.0, 5.0, 5.0];
    }
    for p in c.inp_pos.iter_mut().skip(25) {
        *p = [-5.0, -5.0, -5.0];
    }
    c.csr = lf_grid::neighbors_cpu(&c.inp_pos, &c.out_pos, c.opts.radius(), true);
    for gf in BOTH {
        let (want, got) = (cpu_gf(&c, gf), run_new_gf(&gpu, &c, None, gf));
        assert!(errs(&got, &want).iter().all(|&e| e <= 1e-5), "{gf}");
    }
    let got = run_new(&gpu, &c, None);
    assert!(got.inp_features[25 * 4..].iter().all(|&v| v == 0.0));
}

/// With `relu`, the kernel gradient is the one of a forward that filled its columns from
/// relu(F) (the network's hidden layers): the same bits as passing relu(F) itself; the
/// bias and feature gradients do not depend on F.
#[test]
fn relu_features_match_relu_applied_by_caller() {
    let gpu = gpu();
    let mut rng = Rng(24);
    let c = random_case(&mut rng, CConvOptions::dlf(8, 4), 200, 300);
    assert!(c.inp_feat.iter().any(|&f| f < 0.0) && c.inp_feat.iter().any(|&f| f > 0.0));
    let mut relu_case = c.clone();
    relu_case.inp_feat.iter_mut().for_each(|f| *f = f.max(0.0));
    let mut bwd = CConvBackward::new(&gpu, c.opts.clone(), &c.kernel);
    for gf in BOTH {
        let fused = run_opts(&gpu, &mut bwd, &c, None, false, true, gf);
        let applied = run_opts(&gpu, &mut bwd, &relu_case, None, false, false, gf);
        assert!(same_bits(&fused, &applied), "{gf}");
        let plain = run_opts(&gpu, &mut bwd, &c, None, false, false, gf);
        assert_ne!(
            bits(&fused.kernel),
            bits(&plain.kernel),
            "ReLU had no effect ({gf})"
        );
        let e = errs(&fused, &cpu_gf(&relu_case, gf));
        assert!(e.iter().all(|&e| e <= 1e-5), "{gf}: {e:?}");
    }
}

/// The kernel gradient's register tile changes the schedule, never the sums: every tile
/// (row-loop unrolls with remainders, channel tiles wider than C_out, scalar and vec4 G'
/// loads) and every chunking gives the default's bits.
#[test]
fn kernel_grad_tiles_agree() {
    let gpu = gpu();
    let mut rng = Rng(25);
    for (cin, cout) in [(8, 12), (3, 6)] {
        let c = random_case(&mut rng, CConvOptions::dlf(cin, cout), 250, 301);
        for gf in BOTH {
            let whole = run_new_gf(&gpu, &c, None, gf);
            let e = errs(&whole, &cpu_gf(&c, gf));
            assert!(e.iter().all(|&e| e <= 1e-5), "{e:?}");
            // G's loads made by every lane, and shared across the subgroup where there is one.
            let shares = [0].into_iter().chain(gpu.subgroup_size());
            for subgroup in shares {
                for (tm, tnv, unroll) in [(1, 1, 1), (3, 2, 4), (2, 5, 2), (4, 3, 2), (8, 8, 4)] {
                    for rows in [None, Some(37)] {
                        let mut bwd = CConvBackward::new(&gpu, c.opts.clone(), &c.kernel);
                        let tile = KernelGradTile {
                            tm,
                            tnv,
                            unroll,
                            subgroup,
                        };
                        bwd.set_kernel_grad_tile(&gpu, tile);
                        if let Some(r) = rows {
                            bwd.set_chunk_rows(r);
                        }
                        let got = run_gf(&gpu, &mut bwd, &c, None, gf);
                        assert_eq!(
                            bits(&got.kernel),
                            bits(&whole.kernel),
                            "C_out {cout}, {tile:?}, chunk {rows:?}, grad_features {gf}"
                        );
                    }
                }
            }
        }
    }
}

/// Both fills' texel operands (columns, geometry) or buffers only: the same sums, so the
/// same bits, for all three gradients, whole and in chunks.
#[test]
fn texel_and_buffer_operands_give_the_same_bits() {
    let gpu = gpu();
    let mut rng = Rng(26);
    let c = random_case(&mut rng, CConvOptions::dlf(8, 12), 250, 301);
    for (rows, gf) in [None, Some(37)]
        .into_iter()
        .flat_map(|r| BOTH.map(|g| (r, g)))
    {
        let grads = |texels: bool| {
            let mut bwd = CConvBackward::new(&gpu, c.opts.clone(), &c.kernel);
            bwd.set_texels(&gpu, texels);
            if let Some(r) = rows {
                bwd.set_chunk_rows(r);
            }
            run_gf(&gpu, &mut bwd, &c, None, gf)
        };
        let (t, b) = (grads(true), grads(false));
        assert!(
            !gf || b.inp_features.iter().any(|v| *v != 0.0),
            "a vacuous gradient"
        );
        assert_eq!(bits(&t.kernel), bits(&b.kernel), "kernel, chunk {rows:?}");
        assert_eq!(bits(&t.bias), bits(&b.bias), "bias, chunk {rows:?}");
        assert_eq!(
            bits(&t.inp_features),
            bits(&b.inp_features),
            "features, chunk {rows:?}"
        );
    }
}
