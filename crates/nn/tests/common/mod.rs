//! Shared test helpers: the adapter, a tiny RNG, CPU data → GPU run of one layer.
#![allow(dead_code)]

use lf_gpu::{AdapterChoice, Gpu};
use lf_grid::Csr;
use lf_nn::{CConvInputs, CConvLayer, CConvOptions, ConvPath, GemmEpilogue, MatView};

pub fn gpu() -> Gpu {
    let gpu = Gpu::new(&AdapterChoice::resolve(None)).expect("adapter");
    eprintln!("adapter: {}", gpu.describe());
    gpu
}

/// xorshift64*: reproducible random data without a dependency.
pub struct Rng(pub u64);
impl Rng {
    pub fn next_u32(&mut self) -> u32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545F4914F6CDD1D) >> 32) as u32
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * (self.next_u32() as f32 / 4294967296.0)
    }
    pub fn vec(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| self.uniform(lo, hi)).collect()
    }
    pub fn points(&mut self, n: usize, lo: f32, hi: f32) -> Vec<[f32; 3]> {
        (0..n)
            .map(|_| {
                [
                    self.uniform(lo, hi),
                    self.uniform(lo, hi),
                    self.uniform(lo, hi),
                ]
            })
            .collect()
    }
}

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
