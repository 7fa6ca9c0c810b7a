//! The query side (`shaders/grid_query.wgsl`): CSR neighbour lists of query points over a
//! built [`Grid`], in two passes. `count` + scan give `row_splits`; the total (the last
//! row split) is read back to size `index`, which is the one readback a search needs;
//! then `fill` writes the lists. The count pass also keeps each row's first
//! [`NeighborSearch::row_capacity`] neighbours in a scratch buffer, so `fill` copies those
//! rows and searches again only the longer ones: one search per query instead of two,
//! with the same lists. The CPU twin of the whole search is [`crate::neighbors_cpu`].
//!
//! Buffer layouts (u32): `row_splits[0..=n_queries]`, an exclusive prefix sum with the
//! total last; `index[row_splits[i]..row_splits[i + 1]]` are the data-point indices of
//! query i's neighbours, in cell visit order (z, y, x ascending), ascending index within a
//! cell. Both buffers are capacities and may be longer than the live range.

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, Shader, Variant, dispatch, wgpu};

use crate::bind::{BindCache, bind_at, ensure_len, write_uniform};
use crate::cell::{inv_cell_for, reach_for};
use crate::{Csr, Grid, Scan, SearchError};

const SHADER: Shader = lf_gpu::shader!("grid_query");

/// The query, with `texels` reading the sorted positions as texels of
/// [`Grid::sorted_texels`] (binding 1 a read-only storage texture): the same candidates in
/// the same order, so the same lists. On lavapipe, where a storage-buffer load loops over
/// the SIMD lanes, the example scene's fluid lists took 14 ms against 39 (`lf-sph`'s
/// `gpu_timing`, 8,000 particles, 2-core AMD EPYC, 2026-12-18).
fn shader(texels: bool) -> Variant {
    SHADER.variant().define("TEXELS", texels)
}

/// Every variant the search can request, composed and checked by naga.
#[test]
fn shader_variants_validate() {
    let n = lf_gpu::check_variants(&[shader(false), shader(true)]).unwrap();
    println!("{n} grid query variants");
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct QueryParams {
    n_queries: u32,
    table_mask: u32,
    inv_cell: f32,
    r2: f32,
    reach: f32,
    ignore_query_points: u32,
    zero: u32,
    row_cap: u32,
}

/// Where a search stands between its two passes.
enum Stage {
    Idle,
    /// `count` recorded; the total is in `staging` once the encoder is submitted.
    Counted {
        queries: wgpu::Buffer,
    },
    /// Total read back and `index` sized; `fill` may be recorded.
    Sized {
        queries: wgpu::Buffer,
    },
    Filled,
}

/// Row capacity of the first search, before any total is known: above the mean rows of
/// the network's radius (about 48 at rest) and of DFSPH's (about 27).
const FIRST_ROW_CAPACITY: u32 = 64;
/// Bounds of the adaptive row capacity (twice the last mean row, rounded up to 8).
const ROW_CAPACITY_RANGE: (u32, u32) = (16, 256);

/// The neighbour lists of one (query set, data grid) pair, e.g. fluid→fluid or
/// boundary→fluid, and the buffers that make them. Reuse it every step: `row_splits` and
/// `index` grow (×1.5) only when exceeded, so steady-state steps allocate nothing.
pub struct NeighborSearch {
    n_queries: usize,
    total: u32,
    row_splits: GpuBuf<u32>,
    index: GpuBuf<u32>,
    /// The count pass's first `row_cap` neighbours of each row (stride `row_cap`).
    scratch: GpuBuf<u32>,
    /// Row capacity of the search in flight (after the memory limit).
    row_cap: u32,
    /// Row capacity for the next search: fixed by `set_row_capacity`, else adaptive.
    next_row_cap: u32,
    fixed_row_cap: bool,
    params: wgpu::Buffer,
    staging: wgpu::Buffer,
    scan: Scan,
    binds: BindCache,
    stage: Stage,
}

impl NeighborSearch {
    pub fn new(gpu: &Gpu) -> Self {
        Self {
            n_queries: 0,
            total: 0,
            row_splits: gpu.zeros("neighbors row_splits", 1),
            index: gpu.zeros("neighbors index", 1),
            scratch: gpu.zeros("neighbors scratch", 1),
            row_cap: 0,
            next_row_cap: FIRST_ROW_CAPACITY,
            fixed_row_cap: false,
            params: gpu.uniform("neighbors params", &QueryParams::zeroed()),
            staging: gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("neighbors total"),
                size: 4,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }),
            scan: Scan::new(gpu),
            binds: BindCache::default(),
            stage: Stage::Idle,
        }
    }

    /// Pass 1: records the per-query counts, their scan into `row_splits` and the copy of
    /// the total into a staging buffer. Submit the encoder, then call [`Self::read_total`]
    /// (or [`read_totals`] for several searches with one wait).
    pub fn record_count(
        &mut self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        grid: &Grid,
        queries: &GpuBuf<[f32; 4]>,
        n_queries: usize,
        ignore_query_points: bool,
    ) -> Result<(), SearchError> {
        if n_queries > queries.len {
            return Err(SearchError::TooFewQueries {
                n: n_queries,
                len: queries.len,
            });
        }
        if n_queries >= u32::MAX as usize / 2 {
            return Err(SearchError::TooManyQueries(n_queries));
        }
        let radius = grid.radius();
        self.n_queries = n_queries;
        ensure_len(
            gpu,
            &mut self.row_splits,
            n_queries + 1,
            "neighbors row_splits",
        );
        // Scratch rows within one storage binding; a row capacity of 0 keeps none.
        let limit = (gpu.max_binding_bytes() / 4) as usize;
        self.row_cap = (self.next_row_cap as usize).min(limit / n_queries.max(1)) as u32;
        let needed = (n_queries * self.row_cap as usize).max(1);
        if self.scratch.len < needed {
            let len = needed
                .max(self.scratch.len + self.scratch.len / 2)
                .min(limit);
            self.scratch = gpu.zeros("neighbors scratch", len);
        }
        let params = QueryParams {
            n_queries: n_queries as u32,
            table_mask: (grid.table_size() - 1) as u32,
            inv_cell: inv_cell_for(radius),
            r2: radius * radius,
            reach: reach_for(radius),
            ignore_query_points: ignore_query_points as u32,
            zero: 0,
            row_cap: self.row_cap,
        };
        write_uniform(gpu, &self.params, &params);
        let count = gpu.pipeline(&shader(grid.sorted_texels().is_some()), "count");
        let groups = self.bind_groups(gpu, grid, queries);
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("neighbors count"),
                timestamp_writes: None,
            });
            dispatch(&mut pass, &count, &groups[0], n_queries as u32);
        }
        self.scan.record(gpu, encoder, &self.row_splits, n_queries);
        encoder.copy_buffer_to_buffer(
            &self.row_splits.buffer,
            (n_queries * 4) as u64,
            &self.staging,
            0,
            4,
        );
        self.stage = Stage::Counted {
            queries: queries.buffer.clone(),
        };
        Ok(())
    }

    /// Reads the total neighbour count (blocks until the submitted count pass is done) and
    /// grows `index` if the total exceeds its capacity.
    pub fn read_total(&mut self, gpu: &Gpu) -> Result<u32, SearchError> {
        read_totals(gpu, &mut [self])?;
        Ok(self.total)
    }

    /// Pass 2: records the fill of `index`. Needs the total (`read_total`) and the same
    /// grid and query buffer as the count pass.
    pub fn record_fill(
        &mut self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        grid: &Grid,
        queries: &GpuBuf<[f32; 4]>,
    ) -> Result<(), SearchError> {
        match &self.stage {
            Stage::Sized { queries: q } if *q == queries.buffer => {}
            Stage::Sized { .. } => return Err(SearchError::QueriesChanged),
            _ => return Err(SearchError::TotalNotRead),
        }
        let fill = gpu.pipeline(&shader(grid.sorted_texels().is_some()), "fill");
        let n_queries = self.n_queries as u32;
        let groups = self.bind_groups(gpu, grid, queries);
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("neighbors fill"),
            timestamp_writes: None,
        });
        dispatch(&mut pass, &fill, &groups[1], n_queries);
        self.stage = Stage::Filled;
        Ok(())
    }

    /// The whole search with two submits and the one readback. Returns the total.
    pub fn search(
        &mut self,
        gpu: &Gpu,
        grid: &Grid,
        queries: &GpuBuf<[f32; 4]>,
        n_queries: usize,
        ignore_query_points: bool,
    ) -> Result<u32, SearchError> {
        let mut encoder = gpu.encoder();
        self.record_count(
            gpu,
            &mut encoder,
            grid,
            queries,
            n_queries,
            ignore_query_points,
        )?;
        gpu.submit(encoder);
        self.read_total(gpu)?;
        let mut encoder = gpu.encoder();
        self.record_fill(gpu, &mut encoder, grid, queries)?;
        gpu.submit(encoder);
        Ok(self.total)
    }

    fn bind_groups(
        &mut self,
        gpu: &Gpu,
        grid: &Grid,
        queries: &GpuBuf<[f32; 4]>,
    ) -> &[wgpu::BindGroup] {
        let texels = grid.sorted_texels();
        let count = gpu.pipeline(&shader(texels.is_some()), "count");
        let fill = gpu.pipeline(&shader(texels.is_some()), "fill");
        let key = [
            &queries.buffer,
            &grid.sorted_positions().buffer,
            &grid.sorted_index().buffer,
            &grid.cell_start().buffer,
            &self.row_splits.buffer,
            &self.index.buffer,
            &self.scratch.buffer,
        ];
        let (row_splits, index, scratch, params) =
            (&self.row_splits, &self.index, &self.scratch, &self.params);
        self.binds.get(&key, || {
            let entries = || {
                [
                    (0, queries.binding()),
                    (
                        1,
                        match texels {
                            Some(t) => wgpu::BindingResource::TextureView(t.view()),
                            None => grid.sorted_positions().binding(),
                        },
                    ),
                    (2, grid.sorted_index().binding()),
                    (3, grid.cell_start().binding()),
                    (4, row_splits.binding()),
                    (5, index.binding()),
                    (6, params.as_entire_binding()),
                    (7, scratch.binding()),
                ]
            };
            vec![
                bind_at(gpu, &count, &entries()),
                bind_at(gpu, &fill, &entries()),
            ]
        })
    }

    pub fn n_queries(&self) -> usize {
        self.n_queries
    }
    /// Neighbours per row the next count pass keeps for the fill to copy; longer rows are
    /// searched a second time. Adapts to twice the last search's mean row (16–256) unless
    /// set. The lists do not depend on it.
    pub fn row_capacity(&self) -> u32 {
        self.next_row_cap
    }
    /// Fixes the row capacity (0: every non-empty row is searched twice, the plain
    /// count-then-fill search).
    pub fn set_row_capacity(&mut self, cap: u32) {
        self.next_row_cap = cap;
        self.fixed_row_cap = true;
    }
    /// Total neighbours of the last search (valid after `read_total`).
    pub fn total(&self) -> u32 {
        self.total
    }
    /// Row splits (u32, `n_queries + 1` live entries).
    pub fn row_splits(&self) -> &GpuBuf<u32> {
        &self.row_splits
    }
    /// Neighbour indices (u32, `total` live entries; the buffer is a capacity).
    pub fn index(&self) -> &GpuBuf<u32> {
        &self.index
    }
    /// Elements `index` can hold before it must grow.
    pub fn index_capacity(&self) -> usize {
        self.index.len
    }
    /// `row_splits` bound to exactly its live range.
    pub fn row_splits_binding(&self) -> wgpu::BindingResource<'_> {
        live_binding(&self.row_splits, self.n_queries + 1)
    }
    /// `index` bound to exactly its live range (one element when the total is 0).
    pub fn index_binding(&self) -> wgpu::BindingResource<'_> {
        live_binding(&self.index, self.total as usize)
    }

    /// Reads the lists back as a [`Csr`] (blocks): for tests and debugging.
    pub fn read_csr(&self, gpu: &Gpu) -> Csr {
        Csr {
            row_splits: gpu.read_range(&self.row_splits, 0, self.n_queries + 1),
            index: gpu.read_range(&self.index, 0, self.total as usize),
        }
    }
}

fn live_binding(buf: &GpuBuf<u32>, len: usize) -> wgpu::BindingResource<'_> {
    wgpu::BindingResource::Buffer(wgpu::BufferBinding {
        buffer: &buf.buffer,
        offset: 0,
        size: wgpu::BufferSize::new((len.max(1) * 4) as u64),
    })
}

/// Reads the totals of several counted searches with one wait (e.g. fluid→fluid and
/// boundary→fluid counted in one encoder), growing each `index` as needed.
pub fn read_totals(gpu: &Gpu, searches: &mut [&mut NeighborSearch]) -> Result<(), SearchError> {
    if searches
        .iter()
        .any(|s| !matches!(s.stage, Stage::Counted { .. }))
    {
        return Err(SearchError::NotCounted);
    }
    let staging: Vec<&wgpu::Buffer> = searches.iter().map(|s| &s.staging).collect();
    gpu.map_read(&staging).map_err(SearchError::Readback)?;
    for s in searches.iter_mut() {
        let Stage::Counted { queries } = &s.stage else {
            unreachable!("checked above")
        };
        let queries = queries.clone();
        let total = {
            let view = s
                .staging
                .slice(..)
                .get_mapped_range()
                .map_err(|e| SearchError::Readback(e.into()))?;
            u32::from_le_bytes([view[0], view[1], view[2], view[3]])
        };
        s.staging.unmap();
        s.total = total;
        if !s.fixed_row_cap {
            let mean = total as f64 / s.n_queries.max(1) as f64;
            let cap = ((2.0 * mean / 8.0).ceil() as u32 * 8)
                .clamp(ROW_CAPACITY_RANGE.0, ROW_CAPACITY_RANGE.1);
            s.next_row_cap = cap;
        }
        ensure_len(gpu, &mut s.index, total as usize, "neighbors index");
        s.stage = Stage::Sized { queries };
    }
    Ok(())
}
