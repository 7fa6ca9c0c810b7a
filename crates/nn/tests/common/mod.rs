//! Shared test helpers: the adapter, a tiny RNG, CPU data → GPU run of one layer, and the
//! Open3D fixture cases with their gradients, random cases, and an f64 evaluation of the
//! loss `Σ out·G` for finite differences.
#![allow(dead_code)]

use lf_gpu::Gpu;
use lf_grid::Csr;
use lf_nn::cconv::mapping::{ExtentScalars, filter_coordinates, interpolate, map_to_cube, poly6};
use lf_nn::{CConvInputs, CConvLayer, CConvOptions, ConvPath, GemmEpilogue, MatView};
use lf_nn::{CoordinateMapping, Interpolation, Window};
use safetensors::SafeTensors;

#[allow(unused_imports)] // the CPU-only binaries take the RNG alone
pub use lf_test_support::{Rng, gpu};

pub fn vec4(p: &[[f32; 3]]) -> Vec<[f32; 4]> {
    p.iter().map(|q| [q[0], q[1], q[2], 0.0]).collect()
}

/// max |a − b| / max |b|.
pub fn rel_err(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let num = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    let den = b.iter().map(|y| y.abs()).fold(0.0f32, f32::max);
    num / den.max(f32::MIN_POSITIVE)
}

/// Everything one CConv call needs, on the host.
#[derive(Clone)]
pub struct ConvCase {
    pub opts: CConvOptions,
    pub inp_pos: Vec<[f32; 3]>,
    pub inp_feat: Vec<f32>,
    pub out_pos: Vec<[f32; 3]>,
    pub kernel: Vec<f32>,
    pub bias: Vec<f32>,
    pub csr: Csr,
}

/// Runs the GPU layer once (optionally with a forced chunk size); returns `[n_out, C_out]`.
pub fn run_gpu(gpu: &Gpu, c: &ConvCase, chunk_rows: Option<usize>) -> Vec<f32> {
    run_gpu_path(gpu, c, chunk_rows, ConvPath::Auto)
}

/// As [`run_gpu`] with a forced formulation.
pub fn run_gpu_path(
    gpu: &Gpu,
    c: &ConvCase,
    chunk_rows: Option<usize>,
    path: ConvPath,
) -> Vec<f32> {
    let mut layer = CConvLayer::new(gpu, c.opts.clone(), &c.kernel, &c.bias);
    layer.set_path(path);
    if let Some(r) = chunk_rows {
        layer.set_chunk_rows(r);
    }
    run_layer(gpu, &mut layer, c)
}

pub fn run_layer(gpu: &Gpu, layer: &mut CConvLayer, c: &ConvCase) -> Vec<f32> {
    let inp_pos = gpu.upload("inp_pos", &vec4(&c.inp_pos));
    let out_pos = gpu.upload("out_pos", &vec4(&c.out_pos));
    let feat = gpu.upload("feat", &c.inp_feat);
    let rs = gpu.upload("row_splits", &c.csr.row_splits);
    let idx = gpu.upload("index", &c.csr.index);
    let cout = c.opts.out_channels;
    let out = gpu.zeros::<f32>("out", c.out_pos.len() * cout);
    let inputs = CConvInputs {
        geometry: None,
        inp_positions: &inp_pos,
        inp_features: MatView::full(&feat, c.opts.in_channels),
        out_positions: &out_pos,
        n_out: c.out_pos.len(),
        row_splits: &rs,
        index: &idx,
    };
    let mut enc = gpu.encoder();
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        layer.record(
            gpu,
            &mut pass,
            &inputs,
            MatView::full(&out, cout),
            &GemmEpilogue::default(),
        );
    }
    gpu.submit(enc);
    gpu.read(&out)
}

/// The Open3D layer cases under `../shared` (a test using them starts with
/// `require_shared!(FIXTURE)`).
pub const FIXTURE: &str = "fixtures/dlf/cconv_layer_cases.safetensors";

pub const CASES: [&str; 4] = [
    "dlf",
    "radial_normalized",
    "identity_nearest",
    "border_unaligned",
];

/// One layer's data, upstream gradient and (for fixtures) the reference gradients.
#[derive(Clone)]
pub struct Case {
    pub opts: CConvOptions,
    pub inp_pos: Vec<[f32; 3]>,
    pub inp_feat: Vec<f32>,
    pub out_pos: Vec<[f32; 3]>,
    pub kernel: Vec<f32>,
    pub bias: Vec<f32>,
    pub csr: Csr,
    pub upstream: Vec<f32>,
    /// Open3D's `output` (empty for random cases).
    pub output: Vec<f32>,
    /// Open3D's `grad_kernel`, `grad_bias`, `grad_inp_features` (empty for random cases).
    pub want: Option<[Vec<f32>; 3]>,
}

fn points(v: &[f32]) -> Vec<[f32; 3]> {
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn options(meta: &serde_json::Value, offset: [f32; 3], ks: &[usize]) -> CConvOptions {
    let s = |k: &str| {
        meta[k]
            .as_str()
            .unwrap_or_else(|| panic!("case field {k}"))
            .to_string()
    };
    let b = |k: &str| s(k) == "True";
    CConvOptions {
        coordinate_mapping: match s("mapping").as_str() {
            "ball_to_cube_volume_preserving" => CoordinateMapping::BallToCubeVolumePreserving,
            "ball_to_cube_radial" => CoordinateMapping::BallToCubeRadial,
            "identity" => CoordinateMapping::Identity,
            m => panic!("mapping {m}"),
        },
        interpolation: match s("interp").as_str() {
            "linear" => Interpolation::Linear,
            "linear_border" => Interpolation::LinearBorder,
            "nearest_neighbor" => Interpolation::NearestNeighbor,
            m => panic!("interp {m}"),
        },
        window: b("window").then_some(Window::Poly6),
        normalize: b("normalize"),
        align_corners: b("align"),
        offset,
        ignore_query_points: b("ignore"),
        extent: s("extent").parse().unwrap(),
        kernel_size: [ks[0], ks[1], ks[2]],
        in_channels: ks[3],
        out_channels: ks[4],
    }
}

/// A case of `cconv_layer_cases.safetensors`, lists by the CPU search (counts checked).
pub fn fixture(name: &str) -> Case {
    let bytes = std::fs::read(lf_test_support::shared_path(FIXTURE)).expect("fixture");
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let cases: serde_json::Value =
        serde_json::from_str(&header.metadata().as_ref().unwrap()["cases"]).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let t = |k: &str| {
        let t = st.tensor(&format!("{name}.{k}")).unwrap();
        (
            bytemuck::pod_collect_to_vec::<u8, f32>(t.data()),
            t.shape().to_vec(),
        )
    };
    let (kernel, ks) = t("kernel");
    let (off, _) = t("offset");
    let opts = options(&cases[name], [off[0], off[1], off[2]], &ks);
    let inp_pos = points(&t("inp_positions").0);
    let out_pos = points(&t("out_positions").0);
    let csr = lf_grid::neighbors_cpu(&inp_pos, &out_pos, opts.radius(), opts.ignore_query_points);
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
        inp_pos,
        inp_feat: t("inp_features").0,
        out_pos,
        kernel,
        bias: t("bias").0,
        csr,
        upstream: t("upstream_grad").0,
        output: t("output").0,
        want: Some([
            t("grad_kernel").0,
            t("grad_bias").0,
            t("grad_inp_features").0,
        ]),
    }
}

/// Random points a few radii wide, half of the outputs on input points.
pub fn random_case(rng: &mut Rng, opts: CConvOptions, n_in: usize, n_out: usize) -> Case {
    let inp_pos = rng.points(n_in, 0.0, 0.4);
    let mut out_pos = rng.points(n_out, 0.0, 0.4);
    for (i, p) in out_pos.iter_mut().enumerate().take(n_out / 2) {
        *p = inp_pos[i % n_in];
    }
    let csr = lf_grid::neighbors_cpu(&inp_pos, &out_pos, opts.radius(), opts.ignore_query_points);
    Case {
        inp_feat: rng.vec(n_in * opts.in_channels, -1.0, 1.0),
        kernel: rng.vec(opts.column_len() * opts.out_channels, -0.05, 0.05),
        bias: rng.vec(opts.out_channels, -0.1, 0.1),
        upstream: rng.vec(n_out * opts.out_channels, -1.0, 1.0),
        opts,
        inp_pos,
        out_pos,
        csr,
        output: Vec::new(),
        want: None,
    }
}

/// `L = Σ_{i,o} G[i,o]·out[i,o]` in f64, the direct formulation
/// `out_i = (1/ψ_i) Σ_j a_ij Σ_k w_k Σ_c W[s_k,c,:]·f_j[c] + b` with the geometry
/// (a, s_k, w_k, ψ) in f32 exactly as the forward computes it.
pub fn loss_f64(c: &Case, kernel: &[f32], bias: &[f32], feat: &[f32]) -> f64 {
    let o = &c.opts;
    let (cin, cout) = (o.in_channels, o.out_channels);
    let ex = ExtentScalars::new(o.extent);
    let mut loss = 0.0f64;
    for (i, y) in c.out_pos.iter().enumerate() {
        let mut out = vec![0.0f64; cout];
        let mut psi = 0.0f32;
        for &j in c.csr.neighbors(i) {
            let x = c.inp_pos[j as usize];
            let d = [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
            let a = match o.window {
                Some(_) => poly6((d[0] * d[0] + d[1] * d[1]) + d[2] * d[2], ex.rr),
                None => 1.0,
            };
            psi += a;
            let p = interpolate(
                filter_coordinates(map_to_cube(o.coordinate_mapping, d, &ex), o),
                o,
            );
            for k in 0..p.n {
                for ch in 0..cin {
                    let f = feat[j as usize * cin + ch] as f64 * a as f64 * p.w[k] as f64;
                    for (oo, r) in out.iter_mut().enumerate() {
                        *r += f * kernel[(p.s[k] as usize * cin + ch) * cout + oo] as f64;
                    }
                }
            }
        }
        let psi = if o.window.is_some() {
            psi
        } else {
            c.csr.neighbors(i).len() as f32
        };
        for (oo, r) in out.iter().enumerate() {
            let v = if o.normalize && psi != 0.0 {
                r / psi as f64
            } else {
                *r
            };
            loss += c.upstream[i * cout + oo] as f64 * (v + bias[oo] as f64);
        }
    }
    loss
}
