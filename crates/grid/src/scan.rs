//! A deterministic GPU exclusive prefix scan of u32 (`shaders/grid_scan.wgsl`), in place:
//! `data[0..n]` becomes `data[0..=n]` with the total last, the row-splits layout.
//!
//! Barrier-free, for CPUs (lavapipe) as well as GPUs: one invocation sums a chunk of
//! [`CHUNK`] elements, the chunk sums are scanned the same way (recursively, until one
//! invocation can scan them alone), and each chunk is rescanned from its offset. For 3 M
//! elements that is 5 dispatches. Integer adds wrap like [`crate::exclusive_scan_cpu`].

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, Shader, dispatch, wgpu};

use crate::bind::{BindCache, ensure_len, write_uniform};

/// Elements per invocation; the same constant as in `grid_scan.wgsl`.
pub const CHUNK: usize = 128;

const SHADER: Shader = lf_gpu::shader!("grid_scan");

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ScanParams {
    n: u32,
    chunks: u32,
    has_offsets: u32,
    _pad: u32,
}

/// One level of the recursion: its parameters and the buffer of its chunk sums.
struct Level {
    params: wgpu::Buffer,
    sums: GpuBuf<u32>,
}

/// Owns the chunk-sum buffers and parameter uniforms; reuse one `Scan` per call site, so
/// repeated scans allocate nothing. Recording a `Scan` twice before one submit is not
/// allowed: the uniforms are rewritten at record time (`queue.write_buffer`), and the last
/// write would win for both.
pub struct Scan {
    levels: Vec<Level>,
    dummy: GpuBuf<u32>,
    binds: BindCache,
}

impl Scan {
    pub fn new(gpu: &Gpu) -> Self {
        Self {
            levels: Vec::new(),
            dummy: gpu.zeros("scan dummy", 1),
            binds: BindCache::default(),
        }
    }

    /// Records the in-place exclusive scan of `data[0..n]` into `encoder`; afterwards
    /// `data[i] = Σ_{k<i} data_in[k]` for `i ≤ n`. `data` must hold at least n + 1 elements.
    pub fn record(
        &mut self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        data: &GpuBuf<u32>,
        n: usize,
    ) {
        assert!(
            data.len > n,
            "scan of {n} elements needs a buffer of n + 1, got {}",
            data.len
        );
        // sizes[l] = elements scanned at level l; the last level fits one invocation.
        let mut sizes = vec![n];
        while *sizes.last().expect("sizes starts non-empty") > CHUNK {
            let m = sizes.last().expect("non-empty").div_ceil(CHUNK);
            sizes.push(m);
        }
        let depth = sizes.len() - 1;
        while self.levels.len() < sizes.len() {
            let zero = ScanParams::zeroed();
            self.levels.push(Level {
                params: gpu.uniform("scan params", &zero),
                sums: gpu.zeros("scan sums", 1),
            });
        }
        for (l, &size) in sizes.iter().enumerate() {
            let last = l == depth;
            let chunks = if last { 1 } else { size.div_ceil(CHUNK) };
            if !last {
                ensure_len(gpu, &mut self.levels[l].sums, chunks + 1, "scan sums");
            }
            let params = ScanParams {
                n: size as u32,
                chunks: chunks as u32,
                has_offsets: (!last) as u32,
                _pad: 0,
            };
            write_uniform(gpu, &self.levels[l].params, &params);
        }

        let reduce = gpu.pipeline(&SHADER, "reduce");
        let downsweep = gpu.pipeline(&SHADER, "downsweep");
        // The data of level l > 0 is the sums buffer of level l − 1.
        let mut key: Vec<&wgpu::Buffer> = vec![&data.buffer];
        key.extend(self.levels[..depth].iter().map(|lv| &lv.sums.buffer));
        let levels = &self.levels;
        let dummy = &self.dummy;
        let groups = self.binds.get(&key, || {
            let mut groups = Vec::with_capacity(2 * (depth + 1));
            for l in 0..=depth {
                let data_l = if l == 0 { data } else { &levels[l - 1].sums };
                let sums_l = if l == depth { dummy } else { &levels[l].sums };
                let res = [
                    data_l.binding(),
                    sums_l.binding(),
                    levels[l].params.as_entire_binding(),
                ];
                groups.push(gpu.bind(&reduce, &res));
                groups.push(gpu.bind(&downsweep, &res));
            }
            groups
        });

        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("scan"),
            timestamp_writes: None,
        });
        for l in 0..depth {
            dispatch(
                &mut pass,
                &reduce,
                &groups[2 * l],
                sizes[l].div_ceil(CHUNK) as u32,
            );
        }
        for l in (0..=depth).rev() {
            let chunks = if l == depth {
                1
            } else {
                sizes[l].div_ceil(CHUNK)
            };
            dispatch(&mut pass, &downsweep, &groups[2 * l + 1], chunks as u32);
        }
    }

    /// Scans `counts` on the GPU and reads the result back (n + 1 values): for tests and
    /// one-off use. Blocks.
    pub fn run(&mut self, gpu: &Gpu, counts: &[u32]) -> Vec<u32> {
        let mut padded = counts.to_vec();
        padded.push(0);
        let data = gpu.upload("scan data", &padded);
        let mut encoder = gpu.encoder();
        self.record(gpu, &mut encoder, &data, counts.len());
        gpu.submit(encoder);
        gpu.read(&data)
    }
}
