//! DMCF's per-step point stages on the GPU (`shaders/dmcf_points.wgsl`; docs/design/dmcf.md,
//! "Where it runs"): the advection, the boundary window, the centroid, the two lattices and
//! the correction, each bitwise its CPU twin ([`super::advect_cpu`],
//! [`super::cpu::boundary_window`], [`super::lattice::centroid`],
//! [`super::lattice::lattice_cpu`]). What only the GPU knows (|b'|, |P0|, the lattices'
//! boxes) stays there: every dispatch covers the upper bound and reads the count from a
//! sizes buffer, which is the one readback ([`PointStages::read_sizes`]).
//!
//! The lattices are unique-first, as `tf.unique`: each of the 16·|P0| candidates (spec §3's
//! order) claims its corner in a sparse key table (open addressing on the corner's integer
//! coordinates, [`super::lattice::unique_first_hashed`] its twin): a compare-and-swap takes
//! an empty slot, and a slot of the same corner keeps the `atomicMax` of the complemented
//! candidate index, so a key holds its first candidate whatever the order the atomics ran
//! in; a candidate is kept iff it holds its key; the flags are scanned and the kept nodes
//! compacted in candidate order. The table has twice the slots of the candidates (128
//! bytes a point of P0's upper bound), however far apart the points lie, and is cleared
//! before each lattice. The lattices' buffers are sized from the fluid's box; when a
//! step's lattice outgrows its buffer the lattices run again once, into a larger one.

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, Shader, dispatch, wgpu};
use lf_grid::Scan;

use super::lattice::{FAN, table_slots};
use super::{DT, EXTENTS, GRAVITY, HYSTERESIS, LATTICE_SPACINGS, OUT_SCALE};
use crate::SimError;

pub(crate) const SHADER: Shader = lf_gpu::shader!("dmcf_points");

/// Slots of the sizes buffer (the shader's `S_*`).
const S_N: usize = 0;
const S_KEPT: usize = 1;
const S_P0: usize = 2;
const S_LAT: usize = 3;
const SIZES: usize = 5;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, PartialEq)]
struct Params {
    dv: [f32; 4],
    n: u32,
    m: u32,
    upper: u32,
    zero: u32,
    dt: f32,
    grow: f32,
    hyst: f32,
    out_scale: f32,
    spacing: [f32; 4],
    caps: [u32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct LevelParams {
    in_offset: u32,
    out_offset: u32,
    level: u32,
    count_slot: u32,
}

/// A tree reduction (sum, min, max per axis) of a point buffer whose count is a sizes slot:
/// its levels sized for the upper bound, the last writing `parts[0]`.
struct Reduction {
    levels: Vec<wgpu::Buffer>,
    /// `[sum, min, max]` as three vec4 per block.
    parts: GpuBuf<[f32; 12]>,
}

impl Reduction {
    fn new(gpu: &Gpu, upper: usize, count_slot: usize) -> Self {
        // Outputs of each level for the upper bound, at least one level.
        let mut outs = vec![upper.div_ceil(FAN).max(1)];
        while *outs.last().expect("one level") > 1 {
            outs.push(outs.last().expect("one level").div_ceil(FAN));
        }
        // The last level writes at 0, each earlier one after the levels above it.
        let mut offsets = vec![0; outs.len()];
        for l in (0..outs.len().saturating_sub(1)).rev() {
            offsets[l] = offsets[l + 1] + outs[l + 1];
        }
        let levels = (0..outs.len())
            .map(|l| {
                let p = LevelParams {
                    in_offset: if l == 0 { 0 } else { offsets[l - 1] as u32 },
                    out_offset: offsets[l] as u32,
                    level: l as u32,
                    count_slot: count_slot as u32,
                };
                gpu.uniform("dmcf reduce level", &p)
            })
            .collect();
        let total = offsets[0] + outs[0];
        Self {
            levels,
            parts: gpu.zeros("dmcf reduce parts", total),
        }
    }

    fn record(
        &self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        sizes: &GpuBuf<u32>,
        points: &GpuBuf<[f32; 4]>,
        upper: usize,
    ) {
        let mut inputs = upper;
        for (l, uniform) in self.levels.iter().enumerate() {
            let (entry, src) = match l {
                0 => ("reduce_points", (15, points.binding())),
                _ => ("reduce_parts", (13, self.parts.binding())),
            };
            let pipeline = gpu.pipeline(&SHADER, entry);
            let mut entries = vec![(5, sizes.binding()), (14, uniform.as_entire_binding()), src];
            if l == 0 {
                entries.push((13, self.parts.binding()));
            }
            let bind = bind_at(gpu, &pipeline, &entries);
            let blocks = inputs.div_ceil(FAN).max(1);
            dispatch(pass, &pipeline, &bind, blocks as u32);
            inputs = blocks;
        }
    }
}

/// Binds `entries` (binding number, resource) to group 0 of `pipeline`: each entry point of
/// the shader uses a subset of its bindings.
fn bind_at(
    gpu: &Gpu,
    pipeline: &wgpu::ComputePipeline,
    entries: &[(u32, wgpu::BindingResource<'_>)],
) -> wgpu::BindGroup {
    let entries: Vec<wgpu::BindGroupEntry<'_>> = entries
        .iter()
        .map(|(binding, resource)| wgpu::BindGroupEntry {
            binding: *binding,
            resource: resource.clone(),
        })
        .collect();
    gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: None,
        layout: &pipeline.get_bind_group_layout(0),
        entries: &entries,
    })
}

/// The sizes a step's later stages need on the host.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sizes {
    /// |b'|, the kept boundary points.
    pub kept: usize,
    /// |P0| = N + |b'|.
    pub p0: usize,
    /// |P1|, |P2|.
    pub lattices: [usize; 2],
}

/// Checks that a buffer of `bytes` fits one storage binding.
fn fits(gpu: &Gpu, what: &'static str, bytes: u64) -> Result<(), SimError> {
    let limit = gpu.max_binding_bytes();
    match bytes > limit {
        true => Err(SimError::TooLarge { what, bytes, limit }),
        false => Ok(()),
    }
}

/// The buffers and pipelines of the point stages for N fluid and M boundary points. The
/// outputs are resident and their `len` is set to the live rows by [`Self::read_sizes`].
pub struct PointStages {
    n: usize,
    /// The fluid's buffers exist (for `n`).
    sized: bool,
    /// The bytes of the candidates' flags of a fluid that does not fit one binding.
    refused: Option<u64>,
    m: usize,
    params: Params,
    uniform: wgpu::Buffer,
    boundary: GpuBuf<[f32; 4]>,
    normals: GpuBuf<[f32; 4]>,
    /// x* (N rows) and the fluid's features `[1, v*]` (4N floats).
    pub x_star: GpuBuf<[f32; 4]>,
    pub f_fluid: GpuBuf<f32>,
    /// P0 = [x*; b'], b', the features `[1, n']` and the kept boundary indices.
    pub p0: GpuBuf<[f32; 4]>,
    pub b: GpuBuf<[f32; 4]>,
    pub f_bound: GpuBuf<f32>,
    pub kept: GpuBuf<u32>,
    /// P1 and P2.
    pub lattices: [GpuBuf<[f32; 4]>; 2],
    sizes: GpuBuf<u32>,
    staging: wgpu::Buffer,
    wflags: GpuBuf<u32>,
    wscan: Scan,
    x_reduce: Reduction,
    p0_reduce: Reduction,
    info: GpuBuf<u32>,
    lattice_uniforms: [wgpu::Buffer; 2],
    cells: [GpuBuf<[i32; 4]>; 2],
    tables: [GpuBuf<u32>; 2],
    flags: [GpuBuf<u32>; 2],
    scans: [Scan; 2],
}

impl PointStages {
    /// The stages for the boundary `(positions, normals)` and `fluid` (its positions size
    /// the first lattice buffers; a step that outgrows them grows them).
    pub fn new(
        gpu: &Gpu,
        boundary: &[[f32; 3]],
        normals: &[[f32; 3]],
        fluid: &[[f32; 3]],
    ) -> Result<Self, SimError> {
        let m = boundary.len();
        let dv = GRAVITY.map(|g| DT * g);
        let params = Params {
            dv: [dv[0], dv[1], dv[2], 0.0],
            n: 0,
            m: m as u32,
            upper: m as u32,
            zero: 0,
            dt: DT,
            grow: EXTENTS[2],
            hyst: HYSTERESIS,
            out_scale: OUT_SCALE,
            spacing: [LATTICE_SPACINGS[0], LATTICE_SPACINGS[1], 0.0, 0.0],
            caps: [0; 4],
        };
        let empty = || gpu.zeros::<[f32; 4]>("dmcf points", 0);
        let mut s = Self {
            n: 0,
            sized: false,
            refused: None,
            m,
            params,
            uniform: gpu.uniform("dmcf points params", &params),
            boundary: gpu.upload("dmcf boundary", &vec4s(boundary)),
            normals: gpu.upload("dmcf normals", &vec4s(normals)),
            x_star: empty(),
            f_fluid: gpu.zeros("dmcf fluid features", 0),
            p0: empty(),
            b: gpu.zeros("dmcf kept boundary", m),
            f_bound: gpu.zeros("dmcf boundary features", 4 * m),
            kept: gpu.zeros("dmcf kept index", m),
            lattices: [empty(), empty()],
            sizes: gpu.zeros("dmcf sizes", SIZES),
            staging: gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("dmcf sizes staging"),
                size: (SIZES * 4) as u64,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }),
            wflags: gpu.zeros("dmcf window flags", m + 1),
            wscan: Scan::new(gpu),
            x_reduce: Reduction::new(gpu, 0, S_N),
            p0_reduce: Reduction::new(gpu, m, S_P0),
            info: gpu.zeros("dmcf lattice info", 4),
            lattice_uniforms: [0u32, 1].map(|s| gpu.uniform("dmcf lattice", &[s, 0, 0, 0])),
            cells: [empty_cells(gpu), empty_cells(gpu)],
            tables: [gpu.zeros("dmcf keys", 1), gpu.zeros("dmcf keys", 1)],
            flags: [gpu.zeros("dmcf flags", 1), gpu.zeros("dmcf flags", 1)],
            scans: [Scan::new(gpu), Scan::new(gpu)],
        };
        s.resize(gpu, fluid);
        s.check(gpu)?;
        Ok(s)
    }

    /// Fluid points N.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Sizes the fluid's buffers and the key tables for `fluid` (N rows), and the first
    /// lattice buffers for its box.
    /// A fluid whose buffers would pass the largest storage binding is kept out: its steps
    /// are refused ([`Self::check`]) until a fluid that fits is set.
    pub fn resize(&mut self, gpu: &Gpu, fluid: &[[f32; 3]]) {
        let n = fluid.len();
        let upper = n + self.m;
        let bytes = 4 * (16 * upper as u64 + 1);
        self.refused = (bytes > gpu.max_binding_bytes()).then_some(bytes);
        if self.refused.is_some() {
            (self.n, self.sized) = (n, false);
            return;
        }
        if n != self.n || !self.sized {
            self.sized = true;
            self.n = n;
            self.params.n = n as u32;
            self.params.upper = upper as u32;
            self.x_star = gpu.zeros("dmcf x*", n);
            self.f_fluid = gpu.zeros("dmcf fluid features", 4 * n);
            self.p0 = gpu.zeros("dmcf P0", upper);
            self.x_reduce = Reduction::new(gpu, n, S_N);
            self.p0_reduce = Reduction::new(gpu, upper, S_P0);
            let slots = table_slots(upper, (gpu.max_binding_bytes() / 4) as usize);
            for s in 0..2 {
                self.cells[s] = gpu.zeros("dmcf cells", 2 * upper);
                self.flags[s] = gpu.zeros("dmcf flags", 16 * upper + 1);
                self.tables[s] = gpu.zeros("dmcf keys", slots);
                self.params.caps[s] = slots as u32;
            }
        }
        let mut sizes = [0u32; SIZES];
        sizes[S_N] = n as u32;
        gpu.write(&self.sizes, &sizes);
        // The first lattice buffers: the cells of the fluid's box grown by the window and a
        // margin for the step (later fluids rely on the steps growing them).
        if n > 0 && self.params.caps[2] == 0 {
            let mut lo = [f32::INFINITY; 3];
            let mut hi = [f32::NEG_INFINITY; 3];
            for p in fluid {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            for (s, &spacing) in LATTICE_SPACINGS.iter().enumerate() {
                let cells: f64 = (0..3)
                    .map(|k| {
                        let e = (hi[k] - lo[k]) as f64 + 2.0 * (EXTENTS[2] as f64 + 0.25);
                        (e / spacing as f64).ceil() + 3.0
                    })
                    .product();
                // A guess: a step that needs more grows the buffer, or refuses past the limit.
                let limit = (gpu.max_binding_bytes() / 16) as usize;
                let rows = (cells as usize).min(16 * upper).min(limit);
                self.grow(gpu, s, rows)
                    .expect("first lattices within the binding limit");
            }
        }
        self.write_params(gpu);
    }

    /// Whether the fluid's buffers exist: a step of a fluid past the largest storage
    /// binding is refused.
    pub fn check(&self, gpu: &Gpu) -> Result<(), SimError> {
        match self.refused {
            Some(bytes) => Err(SimError::TooLarge {
                what: "DMCF's lattice candidates (16 per point of fluid and boundary)",
                bytes,
                limit: gpu.max_binding_bytes(),
            }),
            None => Ok(()),
        }
    }

    /// Makes lattice `s`'s buffer hold `rows` (×1.5 when grown).
    fn grow(&mut self, gpu: &Gpu, s: usize, rows: usize) -> Result<(), SimError> {
        let cap = self.params.caps[2 + s] as usize;
        if rows > cap {
            fits(gpu, "a DMCF lattice", 16 * rows as u64)?;
            let limit = (gpu.max_binding_bytes() / 16) as usize;
            let len = rows.max(cap + cap / 2).min(limit);
            self.lattices[s] = gpu.zeros("dmcf lattice", len);
            self.params.caps[2 + s] = len as u32;
        }
        Ok(())
    }

    /// Experiments only (docs/design/dmcf.md, "Particles through the floor"): the boundary
    /// window's margin in metres (the network's is e_2 = 0.8 m).
    pub fn set_window_margin(&mut self, gpu: &Gpu, margin: f32) {
        self.params.grow = margin;
        self.write_params(gpu);
    }

    /// Experiments only: moves both lattices' anchor (the centroid) by `dy` metres along
    /// y (0, the network's lattices, leaves the centroid's bits alone).
    pub fn set_lattice_shift_y(&mut self, gpu: &Gpu, dy: f32) {
        self.params.spacing[2] = dy;
        self.write_params(gpu);
    }

    fn write_params(&self, gpu: &Gpu) {
        gpu.queue
            .write_buffer(&self.uniform, 0, bytemuck::bytes_of(&self.params));
    }

    fn upper(&self) -> usize {
        self.n + self.m
    }

    /// Records the advection of the resident state (x, v) into x*, P0's first rows and
    /// the fluid's features.
    pub fn record_advect(
        &self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        x: &GpuBuf<[f32; 4]>,
        v: &GpuBuf<[f32; 4]>,
    ) {
        let pipeline = gpu.pipeline(&SHADER, "advect");
        let bind = bind_at(
            gpu,
            &pipeline,
            &[
                (0, self.uniform.as_entire_binding()),
                (1, x.binding()),
                (2, v.binding()),
                (3, self.x_star.binding()),
                (4, self.f_fluid.binding()),
                (9, self.p0.binding()),
            ],
        );
        dispatch(pass, &pipeline, &bind, self.n as u32);
    }

    /// Records the window over x*: its box (a reduction), the flags, their scan and the
    /// scatter of b' (P0's rows after the fluid), n' and the kept indices.
    pub fn record_window(&mut self, gpu: &Gpu, enc: &mut wgpu::CommandEncoder) {
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.x_reduce
                .record(gpu, &mut pass, &self.sizes, &self.x_star, self.n);
            let pipeline = gpu.pipeline(&SHADER, "window_flags");
            let bind = bind_at(
                gpu,
                &pipeline,
                &[
                    (0, self.uniform.as_entire_binding()),
                    (6, self.boundary.binding()),
                    (8, self.wflags.binding()),
                    (13, self.x_reduce.parts.binding()),
                ],
            );
            dispatch(&mut pass, &pipeline, &bind, self.m as u32);
        }
        self.wscan.record(gpu, enc, &self.wflags, self.m);
        let mut pass = enc.begin_compute_pass(&Default::default());
        let pipeline = gpu.pipeline(&SHADER, "window_scatter");
        let bind = bind_at(
            gpu,
            &pipeline,
            &[
                (0, self.uniform.as_entire_binding()),
                (5, self.sizes.binding()),
                (6, self.boundary.binding()),
                (7, self.normals.binding()),
                (8, self.wflags.binding()),
                (9, self.p0.binding()),
                (10, self.b.binding()),
                (11, self.f_bound.binding()),
                (12, self.kept.binding()),
            ],
        );
        dispatch(&mut pass, &pipeline, &bind, self.m as u32);
    }

    /// Records the centroid of P0 (`sizes` holds |P0|) and both lattices.
    pub fn record_lattices(&mut self, gpu: &Gpu, enc: &mut wgpu::CommandEncoder) {
        let upper = self.upper();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.p0_reduce
                .record(gpu, &mut pass, &self.sizes, &self.p0, upper);
            let pipeline = gpu.pipeline(&SHADER, "lattice_setup");
            let bind = bind_at(
                gpu,
                &pipeline,
                &[
                    (0, self.uniform.as_entire_binding()),
                    (5, self.sizes.binding()),
                    (13, self.p0_reduce.parts.binding()),
                    (16, self.info.binding()),
                ],
            );
            dispatch(&mut pass, &pipeline, &bind, 1);
        }
        for s in 0..2 {
            let lattice = self.lattice_uniforms[s].as_entire_binding();
            // The key table empty (its slots are O(points), so a clear costs what a step's
            // claims do).
            enc.clear_buffer(&self.tables[s].buffer, 0, None);
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                let common = || {
                    vec![
                        (0, self.uniform.as_entire_binding()),
                        (5, self.sizes.binding()),
                        (17, lattice.clone()),
                        (18, self.cells[s].binding()),
                    ]
                };
                let cells = gpu.pipeline(&SHADER, "lattice_cells");
                let mut entries = common();
                entries.push((9, self.p0.binding()));
                entries.push((16, self.info.binding()));
                let bind = bind_at(gpu, &cells, &entries);
                dispatch(&mut pass, &cells, &bind, upper as u32);
                for entry in ["lattice_claim", "lattice_flag"] {
                    let pipeline = gpu.pipeline(&SHADER, entry);
                    let mut entries = common();
                    entries.push((19, self.tables[s].binding()));
                    if entry == "lattice_flag" {
                        entries.push((20, self.flags[s].binding()));
                    }
                    let bind = bind_at(gpu, &pipeline, &entries);
                    dispatch(&mut pass, &pipeline, &bind, 2 * upper as u32);
                }
            }
            self.scans[s].record(gpu, enc, &self.flags[s], 16 * upper);
            let mut pass = enc.begin_compute_pass(&Default::default());
            let pipeline = gpu.pipeline(&SHADER, "lattice_compact");
            let bind = bind_at(
                gpu,
                &pipeline,
                &[
                    (0, self.uniform.as_entire_binding()),
                    (5, self.sizes.binding()),
                    (16, self.info.binding()),
                    (17, lattice),
                    (18, self.cells[s].binding()),
                    (20, self.flags[s].binding()),
                    (21, self.lattices[s].binding()),
                ],
            );
            dispatch(&mut pass, &pipeline, &bind, 2 * upper as u32);
        }
    }

    /// Submits `enc` with the copy of the sizes and reads them (the one wait). When a
    /// lattice outgrew its buffer, grows it and runs the lattices again (a second wait,
    /// once). Sets the outputs' `len` to their live rows.
    pub fn read_sizes(
        &mut self,
        gpu: &Gpu,
        mut enc: wgpu::CommandEncoder,
        lattices: bool,
    ) -> Result<Sizes, SimError> {
        let mut sizes = self.submit_read(gpu, enc)?;
        if lattices {
            let mut grew = false;
            for s in 0..2 {
                // The count is exact (the table holds every corner); only the compaction
                // past the buffer's rows was dropped.
                let rows = sizes[S_LAT + s] as usize;
                if rows > self.params.caps[2 + s] as usize {
                    self.grow(gpu, s, rows)?;
                    grew = true;
                }
            }
            if grew {
                self.write_params(gpu);
                enc = gpu.encoder();
                self.record_lattices(gpu, &mut enc);
                sizes = self.submit_read(gpu, enc)?;
                for s in 0..2 {
                    assert!(
                        sizes[S_LAT + s] <= self.params.caps[2 + s],
                        "a lattice outgrew the buffer sized for its count"
                    );
                }
            }
        }
        let out = Sizes {
            kept: sizes[S_KEPT] as usize,
            p0: sizes[S_P0] as usize,
            lattices: [sizes[S_LAT] as usize, sizes[S_LAT + 1] as usize],
        };
        self.b.len = out.kept;
        self.kept.len = out.kept;
        self.f_bound.len = 4 * out.kept;
        self.p0.len = out.p0;
        if lattices {
            for s in 0..2 {
                self.lattices[s].len = out.lattices[s];
            }
        }
        Ok(out)
    }

    fn submit_read(
        &self,
        gpu: &Gpu,
        mut enc: wgpu::CommandEncoder,
    ) -> Result<[u32; SIZES], SimError> {
        enc.copy_buffer_to_buffer(&self.sizes.buffer, 0, &self.staging, 0, (SIZES * 4) as u64);
        gpu.submit(enc);
        gpu.map_read(&[&self.staging]).map_err(SimError::Readback)?;
        let view = self
            .staging
            .slice(..)
            .get_mapped_range()
            .map_err(|e| SimError::Readback(e.into()))?;
        let sizes: [u32; SIZES] = bytemuck::pod_read_unaligned(&view[..SIZES * 4]);
        drop(view);
        self.staging.unmap();
        Ok(sizes)
    }

    /// Records the correction: x = x* + fl(OUT_SCALE·o), v = (x − x_old)/dt, in place.
    pub fn record_correct(
        &self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        x: &GpuBuf<[f32; 4]>,
        v: &GpuBuf<[f32; 4]>,
        ascc: &GpuBuf<f32>,
    ) {
        let pipeline = gpu.pipeline(&SHADER, "correct");
        let bind = bind_at(
            gpu,
            &pipeline,
            &[
                (0, self.uniform.as_entire_binding()),
                (1, x.binding()),
                (2, v.binding()),
                (3, self.x_star.binding()),
                (22, ascc.binding()),
            ],
        );
        dispatch(pass, &pipeline, &bind, self.n as u32);
    }
}

fn empty_cells(gpu: &Gpu) -> GpuBuf<[i32; 4]> {
    gpu.zeros("dmcf cells", 0)
}

pub(crate) fn vec4s(p: &[[f32; 3]]) -> Vec<[f32; 4]> {
    p.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect()
}

pub(crate) fn vec3s(p: &[[f32; 4]]) -> Vec<[f32; 3]> {
    p.iter().map(|p| [p[0], p[1], p[2]]).collect()
}

type Points = Vec<[f32; 3]>;

/// The GPU's advection of `(x, v)` alone (for the tests): `(x*, v*)`.
pub fn advect_gpu(gpu: &Gpu, x: &[[f32; 3]], v: &[[f32; 3]]) -> Result<(Points, Points), SimError> {
    let st = PointStages::new(gpu, &[], &[], x)?;
    let (xb, vb) = (gpu.upload("x", &vec4s(x)), gpu.upload("v", &vec4s(v)));
    let mut enc = gpu.encoder();
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        st.record_advect(gpu, &mut pass, &xb, &vb);
    }
    gpu.submit(enc);
    let f = gpu.read(&st.f_fluid);
    let v_star = f.chunks(4).map(|f| [f[1], f[2], f[3]]).collect();
    Ok((vec3s(&gpu.read(&st.x_star)), v_star))
}

/// The GPU's boundary window over `x_star` alone (for the tests): the kept indices.
pub fn window_gpu(
    gpu: &Gpu,
    x_star: &[[f32; 3]],
    boundary: &[[f32; 3]],
) -> Result<Vec<u32>, SimError> {
    let mut st = PointStages::new(gpu, boundary, boundary, x_star)?;
    gpu.write(&st.x_star, &vec4s(x_star));
    let mut enc = gpu.encoder();
    st.record_window(gpu, &mut enc);
    let sizes = st.read_sizes(gpu, enc, false)?;
    Ok(gpu.read_range(&st.kept, 0, sizes.kept))
}

/// The GPU's lattices P1, P2 of `p0` alone (for the tests), the lattice buffers first
/// sized for the box of `sized_for` (`p0` itself, or less to make the step grow them).
pub fn lattices_gpu(
    gpu: &Gpu,
    p0: &[[f32; 3]],
    sized_for: &[[f32; 3]],
) -> Result<[Vec<[f32; 3]>; 2], SimError> {
    let mut st = PointStages::new(gpu, &[], &[], sized_for)?;
    st.resize(gpu, p0);
    st.check(gpu)?;
    gpu.write(&st.p0, &vec4s(p0));
    let mut sizes = [0u32; SIZES];
    sizes[S_N] = p0.len() as u32;
    sizes[S_P0] = p0.len() as u32;
    gpu.write(&st.sizes, &sizes);
    let mut enc = gpu.encoder();
    st.record_lattices(gpu, &mut enc);
    let n = st.read_sizes(gpu, enc, true)?.lattices;
    Ok([0, 1].map(|s| vec3s(&gpu.read_range(&st.lattices[s], 0, n[s]))))
}

/// The GPU's `div_rn` element by element (for the tests).
pub fn divide_gpu(gpu: &Gpu, a: &[f32], b: &[f32]) -> Vec<f32> {
    let (da, db) = (gpu.upload("a", a), gpu.upload("b", b));
    let dq = gpu.zeros::<f32>("q", a.len());
    let pipeline = gpu.pipeline(&SHADER, "divide");
    let bind = bind_at(
        gpu,
        &pipeline,
        &[(23, da.binding()), (24, db.binding()), (25, dq.binding())],
    );
    let mut enc = gpu.encoder();
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        dispatch(&mut pass, &pipeline, &bind, a.len() as u32);
    }
    gpu.submit(enc);
    gpu.read(&dq)
}

#[cfg(test)]
mod tests {
    /// Every shader lf-sim composes, validated by naga (no device needed).
    #[test]
    fn shader_variants_validate() {
        let all = [
            super::SHADER.variant(),
            crate::integrate::INTEGRATE.variant(),
            crate::integrate::CORRECT.variant(),
        ];
        let n = lf_gpu::check_variants(&all).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(n, 3);
    }
}
