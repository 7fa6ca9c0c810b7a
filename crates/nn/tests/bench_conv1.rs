//! Timing of the paper's conv1 shape (8,000 points, L = 64·96 = 6,144, C_out = 64) on
//! the current adapter. Ignored by default:
//! `cargo test -p lf-nn --test bench_conv1 -- --ignored --nocapture`
//! (`LF_GEMM_TILE=tm,tnv[,subgroup]` picks a GEMM tile, `LF_KGRAD_TILE=tm,tnv,unroll,
//! subgroup;...` kernel gradient's; `LF_GEMM_COMPARE=tm,tnv,subgroup;...` times GEMM
//! tiles in turn and stops; `LF_GEMM_ONLY` stops after the GEMM; `LF_CONV_PATH=transform`
//! runs the layer by transform-then-gather). The backward is timed after the forward:
//! without the feature gradient (kernel + bias gradients, the kernel gradient being the
//! `Colᵀ·G'` product) and whole.
mod common;

use std::time::Instant;

use lf_gpu::{ParamSlot, Shader, TexelRows};

use common::{Rng, gpu, vec4};
use lf_nn::{
    AOperand, CConvBackward, CConvBackwardInputs, CConvInputs, CConvLayer, CConvOptions,
    ColumnsRef, Gemm, GemmEpilogue, GemmVariant, KernelGrad, KernelGradChunk, KernelGradTile,
    MatView,
};

/// The kernel gradient as it was before the register tiling (one invocation per
/// `(t, o)`, the same ascending-i chain), kept here to time against.
const NAIVE_KERNEL_GRAD: Shader = Shader {
    name: "bench_cconv_backward_kernel_naive",
    source: "//!include index
struct Params { row0: u32, rows: u32, col_len: u32, cout: u32, first: u32, _p0: u32, _p1: u32, _p2: u32 }
@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> columns: array<f32>;
@group(0) @binding(2) var<storage, read> g_scaled: array<f32>;
@group(0) @binding(3) var<storage, read_write> grad_kernel: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = flat_index(gid, nwg);
    if (id >= P.col_len * P.cout) { return; }
    let t = id / P.cout;
    let o = id % P.cout;
    var acc = 0.0;
    if (P.first == 0u) { acc = grad_kernel[id]; }
    for (var i = 0u; i < P.rows; i++) {
        acc = acc + columns[i * P.col_len + t] * g_scaled[(P.row0 + i) * P.cout + o];
    }
    grad_kernel[id] = acc;
}
",
};

/// A register tile `tm,tnv[,subgroup]`.
fn gemm_tile(s: &str) -> GemmVariant {
    let v: Vec<u32> = s.split(',').map(|x| x.trim().parse().unwrap()).collect();
    GemmVariant::registers(v[0], v[1]).sharing_b(v.get(2).copied().unwrap_or(0))
}

#[test]
#[ignore]
fn conv1_timing() {
    let gpu = gpu();
    let mut rng = Rng(7);
    // A 20³ lattice with spacing 0.05 (the paper's fluid cube), jittered: ~48 neighbours.
    let mut pos = Vec::new();
    for z in 0..20 {
        for y in 0..20 {
            for x in 0..20 {
                pos.push([x, y, z].map(|v| v as f32 * 0.05 + rng.uniform(-0.01, 0.01)));
            }
        }
    }
    let n = pos.len();
    let opts = CConvOptions::dlf(96, 64);
    let t0 = Instant::now();
    let csr = lf_grid::neighbors_cpu(&pos, &pos, opts.radius(), true);
    eprintln!(
        "neighbours: {} total, {:.1} per point (CPU search {:?})",
        csr.index.len(),
        csr.index.len() as f64 / n as f64,
        t0.elapsed()
    );
    let kernel = rng.vec(opts.column_len() * 64, -0.05, 0.05);
    let bias = rng.vec(64, -0.1, 0.1);
    let feat = rng.vec(n * 96, -1.0, 1.0);
    let variant = std::env::var("LF_GEMM_TILE")
        .ok()
        .map(|s| gemm_tile(&s))
        .unwrap_or(GemmVariant::for_gpu(&gpu));
    eprintln!("gemm tile {variant:?}");
    let mut layer = CConvLayer::with_gemm_variant(&gpu, opts.clone(), &kernel, &bias, variant);
    if std::env::var("LF_CONV_PATH").is_ok_and(|p| p == "transform") {
        layer.set_path(lf_nn::ConvPath::TransformGather);
    }
    let p4 = gpu.upload("pos", &vec4(&pos));
    let fb = gpu.upload("feat", &feat);
    let rs = gpu.upload("rs", &csr.row_splits);
    let ix = gpu.upload("ix", &csr.index);
    let out = gpu.zeros::<f32>("out", n * 64);
    let inputs = CConvInputs {
        geometry: None,
        inp_positions: &p4,
        inp_features: MatView::full(&fb, 96),
        out_positions: &p4,
        n_out: n,
        row_splits: &rs,
        index: &ix,
    };
    let run = |layer: &mut CConvLayer| {
        let t = Instant::now();
        let mut enc = gpu.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            layer.record(
                &gpu,
                &mut pass,
                &inputs,
                MatView::full(&out, 64),
                &GemmEpilogue {
                    relu_a: true,
                    ..Default::default()
                },
            );
        }
        gpu.submit(enc);
        gpu.wait();
        t.elapsed().as_secs_f64() * 1e3
    };
    run(&mut layer);
    let times: Vec<f64> = (0..3).map(|_| run(&mut layer)).collect();
    eprintln!(
        "conv1 layer (fill + GEMM, {} chunks of {}): {times:.1?} ms",
        n.div_ceil(layer.chunk_rows()),
        layer.chunk_rows()
    );

    // The GEMM alone on one chunk-sized A, to split the time; A as texels, as the layer
    // hands it its columns.
    let rows = layer.chunk_rows().min(n);
    let a_host = rng.vec(rows * opts.column_len(), -1.0, 1.0);
    let a = gpu.upload("a", &a_host);
    let a_texels = TexelRows::new(&gpu, "a texels", a_host.len() / 4);
    a_texels.write(&gpu, &a_host);
    let mut gemm = Gemm::with_variant(&gpu, &kernel, &bias, opts.column_len(), 64, variant);
    let o2 = gpu.zeros::<f32>("o2", rows * 64);
    let time_gemm = |gemm: &mut Gemm| {
        let t = Instant::now();
        let mut enc = gpu.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            let a = AOperand::Texels {
                texels: &a_texels,
                stride: opts.column_len() as u32,
                offset: 0,
            };
            gemm.record_operand(
                &gpu,
                &mut pass,
                a,
                rows,
                MatView::full(&o2, 64),
                &GemmEpilogue::default(),
            );
        }
        gpu.submit(enc);
        gpu.wait();
        t.elapsed().as_secs_f64() * 1e3
    };
    time_gemm(&mut gemm);
    let g: Vec<f64> = (0..3).map(|_| time_gemm(&mut gemm)).collect();
    // `LF_GEMM_COMPARE=tm,tnv,sg;...`: those tiles' GEMMs on the same A, timed in turn
    // for five rounds, so the host's drift hits them alike.
    if let Ok(list) = std::env::var("LF_GEMM_COMPARE") {
        let mut gemms: Vec<Gemm> = list
            .split(';')
            .map(gemm_tile)
            .map(|v| Gemm::with_variant(&gpu, &kernel, &bias, opts.column_len(), 64, v))
            .collect();
        let mut times = vec![Vec::new(); gemms.len()];
        for round in 0..6 {
            for (gm, ts) in gemms.iter_mut().zip(&mut times) {
                let ms = time_gemm(gm);
                if round > 0 {
                    ts.push(ms);
                }
            }
        }
        for (gm, ts) in gemms.iter().zip(&times) {
            let best = ts.iter().cloned().fold(f64::MAX, f64::min);
            eprintln!(
                "{:?}: {ts:.1?} ms, best {:.2} GFLOP/s",
                gm.variant(),
                2.0 * rows as f64 * opts.column_len() as f64 * 64.0 / (best * 1e6)
            );
        }
        return;
    }
    let gflops = 2.0 * rows as f64 * opts.column_len() as f64 * 64.0
        / (g.iter().cloned().fold(f64::MAX, f64::min) * 1e6);
    eprintln!(
        "GEMM {rows}×{}×64: {g:.1?} ms ({gflops:.2} GFLOP/s); scaled to {n} rows ≈ {:.0} ms",
        opts.column_len(),
        g[0] * n as f64 / rows as f64
    );

    // The kernel gradient alone on the same chunk (A as the columns), each tile timed
    // between two GEMM runs of the same FLOPs, so the load of a shared machine shows.
    let upstream = gpu.upload("g", &rng.vec(n * 64, -1.0, 1.0));
    let grad_kernel = gpu.zeros::<f32>("grad_kernel", opts.column_len() * 64);
    // G' as texels, as `CConvBackward` hands it to the kernel gradient.
    let mut g_texels = TexelRows::new(&gpu, "g texels", n * 64 / 4);
    let mut time_kgrad = |kg: &mut KernelGrad| {
        let t = Instant::now();
        let mut enc = gpu.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            g_texels.record_pack(&gpu, &mut pass, 0, &upstream, 0, rows * 64 / 4);
            let chunk = KernelGradChunk {
                columns: ColumnsRef::Texels(&a_texels),
                g_scaled: &upstream,
                g_texels: Some(&g_texels),
                grad_kernel: &grad_kernel,
                row0: 0,
                rows,
                first: true,
            };
            kg.record(&gpu, &mut pass, 0, &chunk);
        }
        gpu.submit(enc);
        gpu.wait();
        t.elapsed().as_secs_f64() * 1e3
    };
    let tiles: Vec<KernelGradTile> = std::env::var("LF_KGRAD_TILE")
        .ok()
        .map(|s| {
            s.split(';')
                .map(|t| {
                    let v: Vec<u32> = t.split(',').map(|x| x.trim().parse().unwrap()).collect();
                    KernelGradTile {
                        tm: v[0],
                        tnv: v[1],
                        unroll: v.get(2).copied().unwrap_or(1),
                        subgroup: v.get(3).copied().unwrap_or(0),
                    }
                })
                .collect()
        })
        .unwrap_or_default();
    let chunk_flop = 2.0 * rows as f64 * opts.column_len() as f64 * 64.0;
    let best = |v: &[f64]| v.iter().cloned().fold(f64::MAX, f64::min);
    {
        // Before/after in one process: the naive kernel between two runs of the new one.
        let l = opts.column_len() as u32;
        let naive = gpu.pipeline(&NAIVE_KERNEL_GRAD, "main");
        let mut slot = ParamSlot::new(&gpu, "naive", [0, rows as u32, l, 64, 1, 0, 0, 0u32]);
        let naive_grad = gpu.zeros::<f32>("naive grad", opts.column_len() * 64);
        let mut run_naive = || {
            let t = Instant::now();
            let mut enc = gpu.encoder();
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                let b = slot.bind(
                    &gpu,
                    &naive,
                    &[a.binding(), upstream.binding(), naive_grad.binding()],
                );
                lf_gpu::dispatch(&mut pass, &naive, b, l * 64);
            }
            gpu.submit(enc);
            gpu.wait();
            t.elapsed().as_secs_f64() * 1e3
        };
        let mut kg = KernelGrad::new(
            &gpu,
            opts.column_len(),
            64,
            KernelGradTile::for_gpu(&gpu, 64),
        );
        time_kgrad(&mut kg);
        let (mut nt, mut kt) = (Vec::new(), vec![time_kgrad(&mut kg)]);
        for _ in 0..2 {
            nt.push(run_naive());
            kt.push(time_kgrad(&mut kg));
        }
        assert_eq!(
            gpu.read(&naive_grad),
            gpu.read(&grad_kernel),
            "the tiled kernel gradient's bits"
        );
        eprintln!(
            "kernel gradient on one chunk: naive (before) {nt:.1?} ms ({:.2} GFLOP/s), \
             tiled {:?} (after) {kt:.1?} ms ({:.2} GFLOP/s)",
            chunk_flop / (best(&nt) * 1e6),
            kg.tile(),
            chunk_flop / (best(&kt) * 1e6)
        );
    }
    // Round-robin over the tiles (and the GEMM), so a shared machine's load changes
    // touch every candidate alike; the best of the rounds is compared.
    let mut kgs: Vec<KernelGrad> = tiles
        .iter()
        .map(|&t| KernelGrad::new(&gpu, opts.column_len(), 64, t))
        .collect();
    kgs.iter_mut().for_each(|kg| {
        time_kgrad(kg);
    });
    let (mut gt, mut kt) = (Vec::new(), vec![Vec::new(); kgs.len()]);
    for _ in 0..if kgs.is_empty() { 0 } else { 3 } {
        gt.push(time_gemm(&mut gemm));
        for (kg, t) in kgs.iter_mut().zip(&mut kt) {
            t.push(time_kgrad(kg));
        }
    }
    for (kg, t) in kgs.iter().zip(&kt) {
        eprintln!(
            "kernel gradient {:?} on one chunk ({rows}×{}ᵀ·G'): {t:.1?} ms ({:.2} GFLOP/s); \
             GEMM in the same rounds {gt:.1?} ms ({:.2} GFLOP/s)",
            kg.tile(),
            opts.column_len(),
            chunk_flop / (best(t) * 1e6),
            chunk_flop / (best(&gt) * 1e6)
        );
    }

    // The inverted lists alone (every backward call builds them).
    let mut tr = lf_grid::CsrTranspose::new(&gpu);
    let tt: Vec<f64> = (0..3)
        .map(|_| {
            let t = Instant::now();
            let mut enc = gpu.encoder();
            tr.record(&gpu, &mut enc, &rs, &ix, n, n, csr.index.len());
            gpu.submit(enc);
            gpu.wait();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    eprintln!("neighbour-list transpose: {tt:.1?} ms");

    // The backward: upstream G, relu on the features as in the network's hidden layers.
    let mut bwd = CConvBackward::new(&gpu, opts.clone(), &kernel);
    let run_bwd = |bwd: &mut CConvBackward, grad_features: bool| {
        let binp = CConvBackwardInputs {
            inp_positions: &p4,
            inp_features: MatView::full(&fb, 96),
            n_in: n,
            relu: true,
            out_positions: &p4,
            n_out: n,
            row_splits: &rs,
            index: &ix,
            n_pairs: csr.index.len(),
            upstream: &upstream,
            grad_features,
            geometry: None,
        };
        let t = Instant::now();
        let mut enc = gpu.encoder();
        bwd.record(&gpu, &mut enc, &binp);
        gpu.submit(enc);
        gpu.wait();
        t.elapsed().as_secs_f64() * 1e3
    };
    let kflop = 2.0 * n as f64 * opts.column_len() as f64 * 64.0;
    for grad_features in [false, true] {
        run_bwd(&mut bwd, grad_features);
        let times: Vec<f64> = (0..3).map(|_| run_bwd(&mut bwd, grad_features)).collect();
        let best = times.iter().cloned().fold(f64::MAX, f64::min);
        eprintln!(
            "conv1 backward ({}, kernel-gradient tile {:?}): {times:.1?} ms; the kernel \
             gradient's {:.2} GFLOP at {:.2} GFLOP/s if it took all of the best time",
            if grad_features {
                "kernel + bias + features"
            } else {
                "kernel + bias"
            },
            bwd.kernel_grad_tile(),
            kflop * 1e-9,
            kflop / (best * 1e6)
        );
    }
}
