//! The data side of the search: points counting-sorted into a hashed uniform grid
//! (`shaders/grid_build.wgsl`). Cells have edge = radius; bucket h of the hash table holds
//! the points of every cell hashing to h, ascending by point index.
//!
//! Build = clear counts → histogram (atomic counts, each point keeps its rank) → scan
//! (bucket starts) → scatter → order (each point's place by index: deterministic order)
//! and gather of the sorted positions. The CPU twin is [`crate::counting_sort_cpu`].

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, Shader, TexelRows, dispatch, wgpu};

use crate::bind::{BindCache, bind_at, ensure_len, write_uniform};
use crate::cell::{inv_cell_for, table_size_for};
use crate::{GridError, Scan};

const SHADER: Shader = lf_gpu::shader!("grid_build");

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct BuildParams {
    n_points: u32,
    table_mask: u32,
    inv_cell: f32,
    table_size: u32,
}

/// A built grid over one set of data points. Static sets (boundary points) are built once
/// and queried many times; fluid points are rebuilt every step into the same `Grid`,
/// which reuses its buffers (they grow ×1.5 when a build needs more, never shrink).
pub struct Grid {
    radius: f32,
    n_points: usize,
    table_size: usize,
    /// Bucket starts, `table_size + 1` live entries (capacity may be larger).
    cell_start: GpuBuf<u32>,
    rank: GpuBuf<u32>,
    /// Bucket members in the atomics' order, before `order`.
    scattered: GpuBuf<u32>,
    /// Original point index of each sorted slot.
    sorted_index: GpuBuf<u32>,
    /// `positions[sorted_index[k]]` (xyz, w copied): queries read candidates contiguously.
    sorted_pos: GpuBuf<[f32; 4]>,
    /// The same as texels where the device's textures hold them, reallocated with
    /// `sorted_pos` (so a search's bind groups, keyed on the buffers, follow it): the
    /// search reads its candidates with image loads, which on lavapipe gather where a
    /// storage-buffer load loops over the SIMD lanes.
    sorted_texels: Option<TexelRows>,
    /// False: searches read the sorted positions from their buffer (tests compare both).
    texels_allowed: bool,
    params: wgpu::Buffer,
    scan: Scan,
    binds: BindCache,
}

impl Grid {
    /// An empty grid (no points); buffers are allocated by the first build.
    pub fn new(gpu: &Gpu) -> Self {
        Self {
            radius: 1.0,
            n_points: 0,
            table_size: 1,
            cell_start: gpu.zeros("grid cell_start", 2),
            rank: gpu.zeros("grid rank", 1),
            scattered: gpu.zeros("grid scattered", 1),
            sorted_index: gpu.zeros("grid sorted_index", 1),
            sorted_pos: gpu.zeros("grid sorted_pos", 1),
            sorted_texels: None,
            texels_allowed: true,
            params: gpu.uniform("grid params", &BuildParams::zeroed()),
            scan: Scan::new(gpu),
            binds: BindCache::default(),
        }
    }

    /// Records the build over `positions[0..n]` (xyz used, w ignored) with cells of edge
    /// `radius` into `encoder`. The grid is valid once the encoder is submitted. Do not
    /// record a second build of the same grid before submitting the first (the parameter
    /// uniform is rewritten at record time).
    pub fn record_build(
        &mut self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        positions: &GpuBuf<[f32; 4]>,
        n: usize,
        radius: f32,
    ) -> Result<(), GridError> {
        if !(radius.is_finite() && radius > 0.0) {
            return Err(GridError::InvalidRadius(radius));
        }
        if n > positions.len {
            return Err(GridError::TooFewPositions {
                n,
                len: positions.len,
            });
        }
        if n > u32::MAX as usize / 2 {
            return Err(GridError::TooManyPoints(n));
        }
        let table_size = table_size_for(n);
        self.radius = radius;
        self.n_points = n;
        self.table_size = table_size;
        ensure_len(gpu, &mut self.cell_start, table_size + 1, "grid cell_start");
        ensure_len(gpu, &mut self.rank, n, "grid rank");
        ensure_len(gpu, &mut self.scattered, n, "grid scattered");
        ensure_len(gpu, &mut self.sorted_index, n, "grid sorted_index");
        if ensure_len(gpu, &mut self.sorted_pos, n, "grid sorted_pos")
            || self.sorted_texels.is_none()
        {
            let rows = self.sorted_pos.len;
            self.sorted_texels = (self.texels_allowed && TexelRows::fits(gpu, rows))
                .then(|| TexelRows::new(gpu, "grid sorted_pos texels", rows));
        }
        let params = BuildParams {
            n_points: n as u32,
            table_mask: (table_size - 1) as u32,
            inv_cell: inv_cell_for(radius),
            table_size: table_size as u32,
        };
        write_uniform(gpu, &self.params, &params);

        let histogram = gpu.pipeline(&SHADER, "histogram");
        let scatter = gpu.pipeline(&SHADER, "scatter");
        let order = gpu.pipeline(&SHADER, "order");
        let key = [
            &positions.buffer,
            &self.cell_start.buffer,
            &self.rank.buffer,
            &self.scattered.buffer,
            &self.sorted_index.buffer,
            &self.sorted_pos.buffer,
        ];
        let (cell_start, rank, scattered, sorted_index, sorted_pos, uniform) = (
            &self.cell_start,
            &self.rank,
            &self.scattered,
            &self.sorted_index,
            &self.sorted_pos,
            &self.params,
        );
        let groups = self.binds.get(&key, || {
            let u = || uniform.as_entire_binding();
            vec![
                bind_at(
                    gpu,
                    &histogram,
                    &[
                        (0, positions.binding()),
                        (1, cell_start.binding()),
                        (2, rank.binding()),
                        (5, u()),
                    ],
                ),
                bind_at(
                    gpu,
                    &scatter,
                    &[
                        (0, positions.binding()),
                        (1, cell_start.binding()),
                        (2, rank.binding()),
                        (5, u()),
                        (6, scattered.binding()),
                    ],
                ),
                bind_at(
                    gpu,
                    &order,
                    &[
                        (0, positions.binding()),
                        (1, cell_start.binding()),
                        (3, sorted_index.binding()),
                        (4, sorted_pos.binding()),
                        (5, u()),
                        (6, scattered.binding()),
                    ],
                ),
            ]
        });

        encoder.clear_buffer(&self.cell_start.buffer, 0, Some((table_size * 4) as u64));
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("grid histogram"),
                timestamp_writes: None,
            });
            dispatch(&mut pass, &histogram, &groups[0], n as u32);
        }
        self.scan.record(gpu, encoder, &self.cell_start, table_size);
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("grid scatter"),
                timestamp_writes: None,
            });
            dispatch(&mut pass, &scatter, &groups[1], n as u32);
        }
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("grid order"),
            timestamp_writes: None,
        });
        dispatch(&mut pass, &order, &groups[2], n as u32);
        if let Some(t) = &mut self.sorted_texels {
            t.record_pack(gpu, &mut pass, 0, &self.sorted_pos, 0, n);
        }
        Ok(())
    }

    /// Builds and submits (no readback, no wait).
    pub fn build(
        &mut self,
        gpu: &Gpu,
        positions: &GpuBuf<[f32; 4]>,
        n: usize,
        radius: f32,
    ) -> Result<(), GridError> {
        let mut encoder = gpu.encoder();
        self.record_build(gpu, &mut encoder, positions, n, radius)?;
        gpu.submit(encoder);
        Ok(())
    }

    /// The cell edge and search radius of the last build.
    pub fn radius(&self) -> f32 {
        self.radius
    }
    pub fn n_points(&self) -> usize {
        self.n_points
    }
    /// Buckets T (a power of two); `cell_start` has T + 1 live entries.
    pub fn table_size(&self) -> usize {
        self.table_size
    }
    /// Bucket starts: bucket h is `sorted_*[cell_start[h]..cell_start[h + 1]]`.
    pub fn cell_start(&self) -> &GpuBuf<u32> {
        &self.cell_start
    }
    /// Original index of each sorted slot (n_points live entries).
    pub fn sorted_index(&self) -> &GpuBuf<u32> {
        &self.sorted_index
    }
    /// Positions in sorted order (n_points live entries).
    pub fn sorted_positions(&self) -> &GpuBuf<[f32; 4]> {
        &self.sorted_pos
    }

    /// Lets searches read the sorted positions as texels (the default where they fit) or
    /// only from their buffer; takes effect at the next build.
    pub fn set_texels(&mut self, on: bool) {
        self.texels_allowed = on;
        if !on {
            self.sorted_texels = None;
        }
    }

    /// The sorted positions as texels (row `k` at texel `(k % 1024, k / 1024)`), when the
    /// device's textures hold them.
    pub fn sorted_texels(&self) -> Option<&TexelRows> {
        self.sorted_texels.as_ref()
    }

    /// Reads the sort back for comparison with [`crate::counting_sort_cpu`] (blocks).
    pub fn read_sorted(&self, gpu: &Gpu) -> crate::SortedCells {
        crate::SortedCells {
            cell_start: gpu.read_range(&self.cell_start, 0, self.table_size + 1),
            sorted_index: gpu.read_range(&self.sorted_index, 0, self.n_points),
        }
    }
}
