//! Transposed (inverted) neighbour lists: for each data point j, the queries i with
//! j ∈ N(i), in ascending i, and for each the position `nb` of the pair in the forward
//! CSR index (so per-pair data computed along the forward lists, e.g. the CConv
//! geometry, can be read back). The CConv backward gathers input-feature gradients over
//! these lists (docs/design/cconv.md, "Backward"; Open3D's `invert_neighbors_list`).
//!
//! GPU (`shaders/grid_transpose.wgsl`), four barrier-free stages:
//! 1. `count`: per query i, an integer atomic increment of `row_splits[j]` for each pair;
//! 2. [`Scan`]: the counts become row splits;
//! 3. `fill`: per query i, each pair claims a slot of its j's scratch list with an atomic
//!    cursor (order within a list depends on scheduling here);
//! 4. `order`: per entry, its place is its rank by pair index `nb` within its list. A data
//!    point occurs at most once per query list and forward rows are contiguous in
//!    ascending i, so ascending `nb` is ascending i: the final lists are a unique order,
//!    the same bits every run whatever the atomics did.
//!
//! The CPU twin is [`crate::transpose_csr_cpu`].

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, Shader, dispatch, wgpu};

use crate::bind::{BindCache, bind_at, ensure_len, write_uniform};
use crate::{Scan, TransposedCsr};

const SHADER: Shader = lf_gpu::shader!("grid_transpose");

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n_queries: u32,
    n_data: u32,
    n_pairs: u32,
    _pad: u32,
}

/// GPU inversion of CSR lists; owns the result buffers (capacities, grown ×1.5) and
/// reuses them across calls.
pub struct CsrTranspose {
    /// `[n_data + 1]` row splits of the inverted lists.
    pub row_splits: GpuBuf<u32>,
    /// Query i of each entry.
    pub query: GpuBuf<u32>,
    /// Forward pair index nb of each entry.
    pub pair: GpuBuf<u32>,
    cursor: GpuBuf<u32>,
    /// Lists in the atomics' order, before `order`.
    scratch_query: GpuBuf<u32>,
    scratch_pair: GpuBuf<u32>,
    params: wgpu::Buffer,
    scan: Scan,
    binds: BindCache,
    n_data: usize,
}

impl CsrTranspose {
    pub fn new(gpu: &Gpu) -> Self {
        Self {
            row_splits: gpu.zeros("transpose row_splits", 1),
            query: gpu.zeros("transpose query", 1),
            pair: gpu.zeros("transpose pair", 1),
            cursor: gpu.zeros("transpose cursor", 1),
            scratch_query: gpu.zeros("transpose scratch query", 1),
            scratch_pair: gpu.zeros("transpose scratch pair", 1),
            params: gpu.uniform("transpose params", &Params::zeroed()),
            scan: Scan::new(gpu),
            binds: BindCache::default(),
            n_data: 0,
        }
    }

    /// Records the inversion of the lists `row_splits [n_queries + 1]` / `index [n_pairs]`
    /// over `n_data` data points. `n_pairs` is the forward total (the last row split, which
    /// a [`crate::NeighborSearch`] reads back anyway). Uniforms are written at record
    /// time: record once per submission.
    #[allow(clippy::too_many_arguments)]
    pub fn record(
        &mut self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        row_splits: &GpuBuf<u32>,
        index: &GpuBuf<u32>,
        n_queries: usize,
        n_data: usize,
        n_pairs: usize,
    ) {
        assert!(row_splits.len > n_queries && index.len >= n_pairs);
        self.n_data = n_data;
        ensure_len(
            gpu,
            &mut self.row_splits,
            n_data + 1,
            "transpose row_splits",
        );
        ensure_len(gpu, &mut self.cursor, n_data + 1, "transpose cursor");
        ensure_len(gpu, &mut self.query, n_pairs.max(1), "transpose query");
        ensure_len(gpu, &mut self.pair, n_pairs.max(1), "transpose pair");
        ensure_len(
            gpu,
            &mut self.scratch_query,
            n_pairs.max(1),
            "transpose scratch query",
        );
        ensure_len(
            gpu,
            &mut self.scratch_pair,
            n_pairs.max(1),
            "transpose scratch pair",
        );
        write_uniform(
            gpu,
            &self.params,
            &Params {
                n_queries: n_queries as u32,
                n_data: n_data as u32,
                n_pairs: n_pairs as u32,
                _pad: 0,
            },
        );
        let count = gpu.pipeline(&SHADER, "count");
        let fill = gpu.pipeline(&SHADER, "fill");
        let order = gpu.pipeline(&SHADER, "order");
        let key = [
            &row_splits.buffer,
            &index.buffer,
            &self.row_splits.buffer,
            &self.cursor.buffer,
            &self.query.buffer,
            &self.pair.buffer,
            &self.scratch_query.buffer,
            &self.scratch_pair.buffer,
        ];
        let (p, rs, ix) = (&self.params, row_splits, index);
        let (trs, cur, q, pr) = (&self.row_splits, &self.cursor, &self.query, &self.pair);
        let (sq, sp) = (&self.scratch_query, &self.scratch_pair);
        let groups = self.binds.get(&key, || {
            let all = [
                p.as_entire_binding(),
                rs.binding(),
                ix.binding(),
                trs.binding(),
                cur.binding(),
                q.binding(),
                pr.binding(),
                sq.binding(),
                sp.binding(),
            ];
            // Each entry point binds only what it uses.
            let at = |pl: &wgpu::ComputePipeline, which: &[u32]| {
                let e: Vec<_> = which
                    .iter()
                    .map(|&b| (b, all[b as usize].clone()))
                    .collect();
                bind_at(gpu, pl, &e)
            };
            vec![
                at(&count, &[0, 1, 2, 3]),
                at(&fill, &[0, 1, 2, 3, 4, 7, 8]),
                at(&order, &[0, 2, 3, 5, 6, 7, 8]),
            ]
        });
        let (g_count, g_fill, g_order) = (groups[0].clone(), groups[1].clone(), groups[2].clone());
        encoder.clear_buffer(&self.row_splits.buffer, 0, None);
        encoder.clear_buffer(&self.cursor.buffer, 0, None);
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            dispatch(&mut pass, &count, &g_count, n_queries as u32);
        }
        self.scan.record(gpu, encoder, &self.row_splits, n_data);
        let mut pass = encoder.begin_compute_pass(&Default::default());
        dispatch(&mut pass, &fill, &g_fill, n_queries as u32);
        dispatch(&mut pass, &order, &g_order, n_pairs as u32);
    }

    /// Reads the last recorded inversion back (blocking; tests).
    pub fn read(&self, gpu: &Gpu) -> TransposedCsr {
        let row_splits = gpu.read_range(&self.row_splits, 0, self.n_data + 1);
        let total = *row_splits.last().unwrap() as usize;
        TransposedCsr {
            query: gpu.read_range(&self.query, 0, total),
            pair: gpu.read_range(&self.pair, 0, total),
            row_splits,
        }
    }
}
