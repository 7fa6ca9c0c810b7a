//! The shared GEMM (strides, offsets, accumulate, ReLU, residual, every tile variant)
//! and the Dense layer against their CPU twins.
mod common;

use common::{Rng, gpu, rel_err};
use lf_gpu::TexelRows;
use lf_nn::{
    AOperand, CpuView, Dense, Gemm, GemmEpilogue, GemmVariant, MatView, dense_cpu, gemm_cpu,
};

#[test]
fn gemm_views_and_epilogue() {
    let gpu = gpu();
    let mut rng = Rng(11);
    let variants = [
        GemmVariant::for_gpu(&gpu),
        GemmVariant::TILED,
        GemmVariant::registers(4, 2),
        GemmVariant::registers(2, 2),
        GemmVariant::registers(1, 1),
        GemmVariant::registers(1, 4),
    ];
    // (rows, k, n, a_stride, a_offset, out_stride, out_offset): aligned and unaligned A.
    for (rows, k, n, a_stride, a_off, o_stride, o_off) in [
        (300, 96, 64, 96, 0, 96, 32),
        (77, 13, 7, 20, 5, 11, 3),
        (129, 64, 3, 70, 4, 3, 0),
        (5, 1, 1, 1, 0, 2, 1),
    ] {
        let a = rng.vec(rows * a_stride, -1.0, 1.0);
        let b = rng.vec(k * n, -0.5, 0.5);
        let bias = rng.vec(n, -0.1, 0.1);
        let init = rng.vec(rows * o_stride, -1.0, 1.0);
        let res_stride = n + 2;
        let res = rng.vec(rows * res_stride, -1.0, 1.0);
        for variant in variants {
            for (relu_a, accumulate, residual) in [
                (false, false, false),
                (true, false, false),
                (false, true, false),
                (true, true, true),
                (false, false, true),
            ] {
                let mut want = init.clone();
                gemm_cpu(
                    CpuView {
                        data: &a,
                        stride: a_stride,
                        offset: a_off,
                    },
                    rows,
                    &b,
                    &bias,
                    k,
                    n,
                    &mut want,
                    o_stride,
                    o_off,
                    relu_a,
                    accumulate,
                    residual.then_some(CpuView {
                        data: &res,
                        stride: res_stride,
                        offset: 1,
                    }),
                );
                let ab = gpu.upload("a", &a);
                let ob = gpu.upload("out", &init);
                let rb = gpu.upload("res", &res);
                let mut gemm = Gemm::with_variant(&gpu, &b, &bias, k, n, variant);
                let mut enc = gpu.encoder();
                {
                    let mut pass = enc.begin_compute_pass(&Default::default());
                    let epi = GemmEpilogue {
                        relu_a,
                        accumulate,
                        residual: residual.then_some(MatView::slice(&rb, res_stride, 1)),
                    };
                    gemm.record(
                        &gpu,
                        &mut pass,
                        MatView::slice(&ab, a_stride, a_off),
                        rows,
                        MatView::slice(&ob, o_stride, o_off),
                        &epi,
                    );
                }
                gpu.submit(enc);
                let got = gpu.read(&ob);
                let e = rel_err(&got, &want);
                assert!(
                    e <= 1e-6,
                    "{variant:?} rows {rows} k {k} n {n} relu {relu_a} acc {accumulate} res {residual}: {e}"
                );
                // Columns outside the written slice are untouched.
                for r in 0..rows {
                    for c in (0..o_stride).filter(|c| *c < o_off || *c >= o_off + n) {
                        assert_eq!(got[r * o_stride + c], init[r * o_stride + c]);
                    }
                }
            }
        }
    }
}

#[test]
fn dense_matches_torch_linear() {
    let gpu = gpu();
    let mut rng = Rng(12);
    for (rows, in_f, out_f, relu) in [
        (1000, 4, 32, false),
        (257, 96, 64, true),
        (33, 64, 3, true),
        (10, 5, 7, false),
    ] {
        let x = rng.vec(rows * in_f, -1.0, 1.0);
        let w = rng.vec(out_f * in_f, -0.3, 0.3);
        let bias = rng.vec(out_f, -0.1, 0.1);
        // Direct y = x·Wᵀ + b, independent of the GEMM twin.
        let mut direct = vec![0.0f32; rows * out_f];
        for r in 0..rows {
            for o in 0..out_f {
                let mut acc = 0.0f32;
                for i in 0..in_f {
                    let v = x[r * in_f + i];
                    acc += if relu { v.max(0.0) } else { v } * w[o * in_f + i];
                }
                direct[r * out_f + o] = acc + bias[o];
            }
        }
        let want = dense_cpu(&x, rows, &w, &bias, in_f, out_f, relu);
        assert_eq!(want, direct);
        let xb = gpu.upload("x", &x);
        let yb = gpu.zeros::<f32>("y", rows * out_f);
        let mut dense = Dense::new(&gpu, &w, &bias, in_f, out_f);
        let mut enc = gpu.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            let epi = GemmEpilogue {
                relu_a: relu,
                ..Default::default()
            };
            dense.record(
                &gpu,
                &mut pass,
                MatView::full(&xb, in_f),
                rows,
                MatView::full(&yb, out_f),
                &epi,
            );
        }
        gpu.submit(enc);
        let e = rel_err(&gpu.read(&yb), &want);
        assert!(e <= 1e-6, "dense {in_f}→{out_f}: {e}");
    }
}

/// A read from texels or from a storage buffer: the same sums, so the same bits, over
/// register tiles, an odd reduction length (the scalar tail) and ReLU on A.
#[test]
fn texel_and_buffer_a_give_the_same_bits() {
    let gpu = gpu();
    let mut rng = Rng(13);
    for (variant, rows, k, n) in [
        (GemmVariant::registers(8, 8), 300usize, 96usize, 64usize),
        (GemmVariant::registers(4, 2), 129, 37, 11),
        (GemmVariant::registers(2, 3), 65, 8, 20),
    ] {
        let stride = k.next_multiple_of(4);
        let a = rng.vec(rows * stride, -1.0, 1.0);
        let b = rng.vec(k * n, -1.0, 1.0);
        let bias = rng.vec(n, -0.5, 0.5);
        let ab = gpu.upload("a", &a);
        let texels = TexelRows::new(&gpu, "a texels", a.len() / 4);
        texels.write(&gpu, &a);
        let epi = GemmEpilogue {
            relu_a: true,
            ..Default::default()
        };
        let mut gemm = Gemm::with_variant(&gpu, &b, &bias, k, n, variant);
        let run = |gemm: &mut Gemm, texel: bool| {
            let ob = gpu.zeros::<f32>("out", rows * n);
            let mut enc = gpu.encoder();
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                let out = MatView::full(&ob, n);
                if texel {
                    let a = AOperand::Texels {
                        texels: &texels,
                        stride: stride as u32,
                        offset: 0,
                    };
                    gemm.record_operand(&gpu, &mut pass, a, rows, out, &epi);
                } else {
                    gemm.record(&gpu, &mut pass, MatView::full(&ab, stride), rows, out, &epi);
                }
            }
            gpu.submit(enc);
            gpu.read(&ob)
        };
        let (t, s) = (run(&mut gemm, true), run(&mut gemm, false));
        assert!(s.iter().any(|v| *v != 0.0));
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&t), bits(&s), "{variant:?} k {k} n {n}");
    }
}

/// B's loads shared across a subgroup (`subgroupBroadcast`) or made by every lane: the
/// same values in the same sums, so the same bits, for blocks of B vec4s smaller than,
/// not a multiple of, and several times the subgroup, with an odd reduction length and
/// row counts that leave a workgroup partly past the end.
#[test]
fn shared_and_own_b_loads_give_the_same_bits() {
    let gpu = gpu();
    let Some(sg) = gpu.subgroup_size() else {
        assert!(
            !gpu.is_software(),
            "the software adapter should offer subgroups of a fixed size"
        );
        eprintln!("skipped: {} has no fixed subgroup size", gpu.describe());
        return;
    };
    let mut rng = Rng(17);
    for (tm, tnv, rows, k, n) in [
        (4u32, 8u32, 300usize, 97usize, 64usize),
        (4, 1, 70, 13, 3),
        (2, 3, 129, 40, 11),
        (1, 16, 65, 8, 64),
    ] {
        let a = rng.vec(rows * k, -1.0, 1.0);
        let b = rng.vec(k * n, -1.0, 1.0);
        let bias = rng.vec(n, -0.5, 0.5);
        let ab = gpu.upload("a", &a);
        let epi = GemmEpilogue {
            relu_a: true,
            ..Default::default()
        };
        let run = |variant: GemmVariant| {
            let mut gemm = Gemm::with_variant(&gpu, &b, &bias, k, n, variant);
            let ob = gpu.zeros::<f32>("out", rows * n);
            let mut enc = gpu.encoder();
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                let out = MatView::full(&ob, n);
                gemm.record(&gpu, &mut pass, MatView::full(&ab, k), rows, out, &epi);
            }
            gpu.submit(enc);
            gpu.read(&ob)
        };
        let own = GemmVariant::registers(tm, tnv);
        let (shared, alone) = (run(own.sharing_b(sg)), run(own));
        assert!(alone.iter().all(|v| *v != 0.0));
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&shared), bits(&alone), "{tm}×{} k {k} n {n}", 4 * tnv);
    }
}
