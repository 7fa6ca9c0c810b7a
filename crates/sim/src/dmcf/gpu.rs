//! One DMCF step on the GPU (docs/design/dmcf.md, "Where it runs"): the advection, the
//! boundary window, the two lattices and the correction ([`super::points`]), the
//! neighbour lists, every CConv, dense and the ASCC. The fluid's state stays resident; a
//! step reads back only the point sets' sizes and the neighbour totals (two waits), and
//! the row splits of a list whose geometry must be chunked to fit a storage binding.

use lf_gpu::{Gpu, GpuBuf, TexelRows};
use lf_grid::{Grid, NeighborSearch, read_totals};
use lf_nn::{
    AsccInputs, AsccLayer, CConvGeometry, CConvInputs, CConvLayer, CConvOptions, ConvPath, Dense,
    GemmEpilogue, GeometryInputs, MatView,
};

use super::cpu::{BOUNDARY, FLUID};
use super::points::{PointStages, vec3s, vec4s};
use super::{Dmcf, EXTENTS, INPUT_BRANCH, LATENT, ascc_options, conv_options, hrnet_convs};
use crate::SimError;
use crate::learned::{ParticleSet, Simulate};

/// A neighbour list: (input set, output set, radius, ignore query points).
type ListKey = (usize, usize, u32, bool);

pub(super) struct List {
    pub(super) key: ListKey,
    /// Index into `grids`.
    grid: usize,
    pub(super) search: NeighborSearch,
    /// The ordinary convs' geometry (every conv on a list has the same options but the
    /// channels); the ASCC's list has none here, its layer keeps its own.
    pub(super) geometry: Option<(CConvGeometry, CConvOptions)>,
    /// The receivers' chunks of the last step when the geometry of the whole list would
    /// not fit one storage binding (docs/design/dmcf.md, "Where it runs"), else none:
    /// the first `n_chunks` of the pool are live.
    chunks: Vec<Chunk>,
    pub(super) n_chunks: usize,
}

/// The output rows `row0..row0 + rows` of a list whose geometry is chunked: their CSR
/// rebased to start at 0, their slice of the index, their output positions and their
/// geometry, each within one storage binding.
struct Chunk {
    row0: usize,
    rows: usize,
    /// The first pair of the chunk in the whole list, and the chunk's pairs.
    base: usize,
    pairs: usize,
    row_splits: GpuBuf<u32>,
    index: GpuBuf<u32>,
    out_positions: GpuBuf<[f32; 4]>,
    geometry: CConvGeometry,
}

/// A conv recorded on one list, writing (or adding to) a channel slice.
pub(super) struct Conv {
    layer: CConvLayer,
    pub(super) list: usize,
    /// One more layer per chunk after the first (a layer writes its uniforms at record
    /// time, so each chunk of a submission needs its own), made from these weights.
    extra: Vec<CConvLayer>,
    kernel: Vec<f32>,
    bias: Vec<f32>,
}

/// The formulation `ConvPath::Auto` takes for the whole list (`lf_nn`'s `transform_pays`
/// on the unchunked sizes and texels), which each chunk of a chunked list is given so its
/// sums are in the unchunked order whatever its own sizes.
fn whole_list_path(
    gpu: &Gpu,
    o: &CConvOptions,
    n_in: usize,
    n_out: usize,
    pairs: usize,
) -> ConvPath {
    let texels = TexelRows::fits(gpu, pairs);
    let (cin, cout) = (o.in_channels, o.out_channels);
    let pays = n_in <= n_out
        && if gpu.is_software() && texels {
            cout <= 2 * cin
        } else {
            4 * cout.div_ceil(4) <= cin.div_ceil(4)
        };
    match pays {
        true => ConvPath::TransformGather,
        false => ConvPath::Columns,
    }
}

/// Splits list `l`'s `n_out` receivers into runs whose geometry fits `cap` bytes (a run
/// of one receiver past it must still fit `limit`): reads the list's row splits back (one
/// wait, only for such a list), writes each chunk's rebased splits and sizes its buffers.
/// The fill's encoder copies the index slices and output positions.
fn chunk_list(gpu: &Gpu, l: &mut List, n_out: usize, cap: u64, limit: u64) -> Result<(), SimError> {
    let rs = gpu.read_range(l.search.row_splits(), 0, n_out + 1);
    let max_pairs = (cap / 16).max(1) as usize;
    let mut r0 = 0;
    while r0 < n_out {
        let mut r1 = r0 + 1;
        while r1 < n_out && (rs[r1 + 1] - rs[r0]) as usize <= max_pairs {
            r1 += 1;
        }
        let (base, pairs) = (rs[r0] as usize, (rs[r1] - rs[r0]) as usize);
        let bytes = 16 * pairs as u64;
        if bytes > limit {
            let what = "one receiver's neighbours' geometry in a DMCF list";
            return Err(SimError::TooLarge { what, bytes, limit });
        }
        if l.chunks.len() == l.n_chunks {
            l.chunks.push(Chunk {
                row0: 0,
                rows: 0,
                base: 0,
                pairs: 0,
                row_splits: gpu.zeros("dmcf chunk row_splits", 0),
                index: gpu.zeros("dmcf chunk index", 0),
                out_positions: gpu.zeros("dmcf chunk positions", 0),
                geometry: CConvGeometry::new(gpu),
            });
        }
        let ch = &mut l.chunks[l.n_chunks];
        (ch.row0, ch.rows, ch.base, ch.pairs) = (r0, r1 - r0, base, pairs);
        let splits: Vec<u32> = rs[r0..=r1].iter().map(|&s| s - rs[r0]).collect();
        live(
            gpu,
            &mut ch.row_splits,
            splits.len(),
            "dmcf chunk row_splits",
        );
        gpu.write(&ch.row_splits, &splits);
        live(gpu, &mut ch.index, pairs.max(1), "dmcf chunk index");
        live(gpu, &mut ch.out_positions, r1 - r0, "dmcf chunk positions");
        l.n_chunks += 1;
        r0 = r1;
    }
    Ok(())
}

/// Records `conv` on its list from `feat` into `out`: one call, or one per chunk of the
/// receivers, each into its rows of `out`, in the whole list's formulation.
#[allow(clippy::too_many_arguments)]
fn record_conv(
    gpu: &Gpu,
    pass: &mut lf_gpu::wgpu::ComputePass<'_>,
    conv: &mut Conv,
    lists: &[List],
    sets: &[&GpuBuf<[f32; 4]>; 5],
    rows: &[usize; 5],
    feat: MatView<'_>,
    out: MatView<'_>,
    epi: &GemmEpilogue<'_>,
) {
    let l = &lists[conv.list];
    if l.n_chunks == 0 {
        conv.layer.set_path(ConvPath::Auto);
        let i = conv_inputs(lists, sets, rows, conv.list, feat);
        conv.layer.record(gpu, pass, &i, out, epi);
        return;
    }
    let (inp, o, _, _) = l.key;
    let path = whole_list_path(
        gpu,
        &conv.layer.opts,
        rows[inp],
        rows[o],
        l.search.index().len,
    );
    while conv.extra.len() + 1 < l.n_chunks {
        let opts = conv.layer.opts.clone();
        conv.extra
            .push(CConvLayer::new(gpu, opts, &conv.kernel, &conv.bias));
    }
    for (k, ch) in l.chunks[..l.n_chunks].iter().enumerate() {
        let layer = match k {
            0 => &mut conv.layer,
            _ => &mut conv.extra[k - 1],
        };
        layer.set_path(path);
        let i = CConvInputs {
            inp_positions: sets[inp],
            inp_features: feat,
            out_positions: &ch.out_positions,
            n_out: ch.rows,
            row_splits: &ch.row_splits,
            index: &ch.index,
            geometry: Some(&ch.geometry),
        };
        let o = MatView {
            buf: out.buf,
            stride: out.stride,
            offset: out.offset + (ch.row0 * out.stride as usize) as u32,
        };
        layer.record(gpu, pass, &i, o, epi);
    }
}

/// The network's layers and lists, resident on the GPU between steps.
pub struct GpuSimulator<'g> {
    gpu: &'g Gpu,
    /// The fluid's state, resident: x is `positions_buffer()`.
    x: GpuBuf<[f32; 4]>,
    v: GpuBuf<[f32; 4]>,
    pub(super) points: PointStages,
    /// (set, radius) of each grid.
    grids: Vec<(usize, u32, Grid)>,
    pub(super) lists: Vec<List>,
    pub(super) fluid_conv: Conv,
    pub(super) obs_conv: Conv,
    fluid_dense: Dense,
    obs_dense: Dense,
    /// Per HRNet layer, per conv (in `hrnet_convs` order) the conv and its dense.
    pub(super) hrnet: Vec<Vec<(Conv, Option<Dense>)>>,
    pub(super) ascc: AsccLayer,
    pub(super) ascc_list: usize,
    /// The layers' outputs, reused from step to step (`len` = the live rows).
    pub(super) h0: GpuBuf<f32>,
    pub(super) hrnet_out: Vec<Vec<GpuBuf<f32>>>,
    ascc_out: GpuBuf<f32>,
    /// The rows of P0, P1, P2, x*, b' of the last step (what its buffers hold, for
    /// [`super::gpu_backward`]).
    pub(super) rows: [usize; 5],
    /// The most bytes one list's geometry may take before it is chunked over receivers:
    /// the adapter's largest storage binding unless a test sets less.
    geometry_chunk_bytes: u64,
}

/// One GPU step's intermediate values, read back (for tests against the twin).
pub struct GpuTrace {
    pub x_star: Vec<[f32; 3]>,
    pub v_star: Vec<[f32; 3]>,
    pub boundary_kept: Vec<u32>,
    /// P0, P1, P2.
    pub sets: [Vec<[f32; 3]>; 3],
    /// The ASCC's 3 channels on P0.
    pub ascc: Vec<f32>,
}

/// Makes `buf` hold `len` live elements, reallocating (×1.5) only when it is too short.
pub(super) fn live<T: bytemuck::Pod>(gpu: &Gpu, buf: &mut GpuBuf<T>, len: usize, label: &str) {
    let cap = (buf.buffer.size() / std::mem::size_of::<T>() as u64) as usize;
    if cap < len {
        *buf = gpu.zeros(label, len.max(cap + cap / 2));
    }
    buf.len = len;
}

/// Keras' `[in, out]` dense kernel as the engine's `[out, in]`.
fn dense(gpu: &Gpu, w: &Dmcf, name: &str, c_in: usize, c_out: usize) -> Dense {
    let t = super::from_keras(w.get(&format!("{name}.kernel")), c_in, c_out);
    Dense::new(gpu, &t, w.get(&format!("{name}.bias")), c_in, c_out)
}

/// A conv's inputs on list `list`, reading `feat`.
fn conv_inputs<'a>(
    lists: &'a [List],
    sets: &[&'a GpuBuf<[f32; 4]>; 5],
    rows: &[usize; 5],
    list: usize,
    feat: MatView<'a>,
) -> CConvInputs<'a> {
    let l = &lists[list];
    let (inp, out, _, _) = l.key;
    CConvInputs {
        inp_positions: sets[inp],
        inp_features: feat,
        out_positions: sets[out],
        n_out: rows[out],
        row_splits: l.search.row_splits(),
        index: l.search.index(),
        geometry: l.geometry.as_ref().map(|g| &g.0),
    }
}

impl<'g> GpuSimulator<'g> {
    pub fn new(gpu: &'g Gpu, w: &Dmcf, set: ParticleSet<'_>) -> Result<Self, SimError> {
        let mut grids: Vec<(usize, u32, Grid)> = Vec::new();
        let mut lists: Vec<List> = Vec::new();
        let mut list =
            |inp: usize, out: usize, opts: Option<&CConvOptions>, radius: f32, ignore| {
                let key = (inp, out, radius.to_bits(), ignore);
                if let Some(i) = lists.iter().position(|l| l.key == key) {
                    return i;
                }
                let grid = match grids
                    .iter()
                    .position(|g| (g.0, g.1) == (inp, radius.to_bits()))
                {
                    Some(g) => g,
                    None => {
                        grids.push((inp, radius.to_bits(), Grid::new(gpu)));
                        grids.len() - 1
                    }
                };
                lists.push(List {
                    key,
                    grid,
                    search: NeighborSearch::new(gpu),
                    geometry: opts.map(|o| (CConvGeometry::new(gpu), o.clone())),
                    chunks: Vec::new(),
                    n_chunks: 0,
                });
                lists.len() - 1
            };
        let mut conv = |name: String, inp: usize, out: usize, c_in, c_out, extent| {
            let opts = conv_options(c_in, c_out, extent);
            let l = list(inp, out, Some(&opts), opts.radius(), false);
            let (kernel, bias) = (
                w.get(&format!("{name}.kernel")).to_vec(),
                w.get(&format!("{name}.bias")).to_vec(),
            );
            let layer = CConvLayer::new(gpu, opts, &kernel, &bias);
            Conv {
                layer,
                list: l,
                extra: Vec::new(),
                kernel,
                bias,
            }
        };
        let c = INPUT_BRANCH;
        let fluid_conv = conv("fluid_conv".into(), FLUID, 0, 4, c, EXTENTS[0]);
        let obs_conv = conv("obs_conv".into(), BOUNDARY, 0, 4, c, EXTENTS[0]);
        let hrnet = hrnet_convs()
            .into_iter()
            .map(|layer| {
                layer
                    .into_iter()
                    .map(|sc| {
                        let d = sc
                            .dense_name()
                            .map(|n| dense(gpu, w, &n, sc.c_in, sc.c_out));
                        (
                            conv(sc.name(), sc.inp, sc.out, sc.c_in, sc.c_out, sc.extent()),
                            d,
                        )
                    })
                    .collect()
            })
            .collect();
        let opts = ascc_options();
        let ascc_list = list(0, 0, None, opts.radius(), true);
        let ascc = AsccLayer::new(gpu, opts, w.get("sym_conv0.kernel")).map_err(SimError::Ascc)?;
        let points = PointStages::new(
            gpu,
            set.boundary_positions,
            set.boundary_normals,
            set.positions,
        )?;
        let hrnet_out = super::HRNET
            .iter()
            .map(|w| w.iter().map(|_| gpu.zeros("dmcf hrnet", 0)).collect())
            .collect();
        let mut s = Self {
            gpu,
            x: gpu.zeros("dmcf positions", 0),
            v: gpu.zeros("dmcf velocities", 0),
            points,
            grids,
            lists,
            fluid_conv,
            obs_conv,
            fluid_dense: dense(gpu, w, "fluid_dense", 4, c),
            obs_dense: dense(gpu, w, "obs_dense", 4, c),
            hrnet,
            ascc,
            ascc_list,
            h0: gpu.zeros("dmcf h0", 0),
            hrnet_out,
            ascc_out: gpu.zeros("dmcf ascc", 0),
            rows: [0; 5],
            geometry_chunk_bytes: gpu.max_binding_bytes(),
        };
        s.set_state(set.positions, set.velocities);
        s.points.check(gpu)?;
        Ok(s)
    }

    /// Uploads the fluid's state and sizes the point stages for it.
    fn set_state(&mut self, x: &[[f32; 3]], v: &[[f32; 3]]) {
        self.x = self.gpu.upload("dmcf positions", &vec4s(x));
        self.v = self.gpu.upload("dmcf velocities", &vec4s(v));
        self.points.resize(self.gpu, x);
    }

    /// Chunks a list's geometry over its receivers once it would take more than `bytes`
    /// (tests force small chunks; the sums do not change). At most the adapter's largest
    /// storage binding whatever is set.
    pub fn set_geometry_chunk_bytes(&mut self, bytes: u64) {
        self.geometry_chunk_bytes = bytes.max(16);
    }

    /// Experiments only: the boundary window's margin and a shift of the lattices' anchor
    /// along y, in metres ([`PointStages::set_window_margin`],
    /// [`PointStages::set_lattice_shift_y`]); the network's are 0.8 and 0.
    pub fn set_experiment(&mut self, window_margin: f32, lattice_shift_y: f32) {
        self.points.set_window_margin(self.gpu, window_margin);
        self.points.set_lattice_shift_y(self.gpu, lattice_shift_y);
    }

    /// The chunks of each list's geometry in the last step (0: one binding), in list order.
    pub fn geometry_chunks(&self) -> Vec<usize> {
        self.lists.iter().map(|l| l.n_chunks).collect()
    }

    /// The rows of P0, P1, P2, x* and b' in the last step.
    pub fn set_rows(&self) -> [usize; 5] {
        self.rows
    }

    /// The indices of the boundary points the last step's window kept, in order (one
    /// readback of `m'` indices, for a backward that needs no other value of the step).
    pub fn kept_boundary(&self) -> Vec<u32> {
        let m = self.rows[BOUNDARY];
        if m == 0 {
            return Vec::new();
        }
        self.gpu.read_range(&self.points.kept, 0, m)
    }

    /// One step, reading back its intermediate values (for tests against the twin).
    pub fn step_traced(&mut self) -> Result<GpuTrace, SimError> {
        self.step_inner(true)
            .map(|t| t.expect("a traced step returns its trace"))
    }

    /// One step: the point stages and the sizes' readback, the lists and the totals'
    /// readback, then the network and the correction, with no wait.
    fn step_inner(&mut self, trace: bool) -> Result<Option<GpuTrace>, SimError> {
        let gpu = self.gpu;
        self.points.check(gpu)?;
        let n = self.points.n();
        let mut enc = gpu.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.points.record_advect(gpu, &mut pass, &self.x, &self.v);
        }
        self.points.record_window(gpu, &mut enc);
        self.points.record_lattices(gpu, &mut enc);
        let sizes = self.points.read_sizes(gpu, enc, true)?;
        let rows = [
            sizes.p0,
            sizes.lattices[0],
            sizes.lattices[1],
            n,
            sizes.kept,
        ];
        self.rows = rows;
        let pt = &self.points;
        let sets = [&pt.p0, &pt.lattices[0], &pt.lattices[1], &pt.x_star, &pt.b];
        let (f_fluid, f_bound) = (&pt.f_fluid, &pt.f_bound);

        // The lists: every grid, every count, one readback of the totals, every fill.
        let mut enc = gpu.encoder();
        for (set, radius, grid) in &mut self.grids {
            grid.record_build(
                gpu,
                &mut enc,
                sets[*set],
                rows[*set],
                f32::from_bits(*radius),
            )?;
        }
        for l in &mut self.lists {
            let (_, out, _, ignore) = l.key;
            let grid = &self.grids[l.grid].2;
            l.search
                .record_count(gpu, &mut enc, grid, sets[out], rows[out], ignore)?;
        }
        gpu.submit(enc);
        read_totals(
            gpu,
            &mut self
                .lists
                .iter_mut()
                .map(|l| &mut l.search)
                .collect::<Vec<_>>(),
        )?;
        let limit = gpu.max_binding_bytes();
        let cap = self.geometry_chunk_bytes.min(limit);
        for l in &mut self.lists {
            l.n_chunks = 0;
            let what = "a DMCF neighbour list's geometry";
            if l.geometry.is_none() {
                // The ASCC's list (its layer keeps the geometry): one binding.
                let bytes = 16 * l.search.total() as u64;
                if bytes > limit {
                    return Err(SimError::TooLarge { what, bytes, limit });
                }
                continue;
            }
            // The whole list's geometry is as long as the index buffer (its capacity).
            if 16 * l.search.index().len as u64 <= cap {
                continue;
            }
            chunk_list(gpu, l, rows[l.key.1], cap, limit)?;
        }
        let mut enc = gpu.encoder();
        for l in &mut self.lists {
            let grid = &self.grids[l.grid].2;
            l.search.record_fill(gpu, &mut enc, grid, sets[l.key.1])?;
            for ch in &l.chunks[..l.n_chunks] {
                if ch.pairs > 0 {
                    let idx = &l.search.index().buffer;
                    let (at, bytes) = (4 * ch.base as u64, 4 * ch.pairs as u64);
                    enc.copy_buffer_to_buffer(idx, at, &ch.index.buffer, 0, bytes);
                }
                let (at, bytes) = (16 * ch.row0 as u64, 16 * ch.rows as u64);
                let from = &sets[l.key.1].buffer;
                enc.copy_buffer_to_buffer(from, at, &ch.out_positions.buffer, 0, bytes);
            }
        }

        live(gpu, &mut self.h0, rows[0] * 3 * INPUT_BRANCH, "dmcf h0");
        let widths: Vec<&[usize]> = super::HRNET.to_vec();
        for (out, w) in self.hrnet_out.iter_mut().zip(&widths) {
            for (s, (buf, &c)) in out.iter_mut().zip(w.iter()).enumerate() {
                live(gpu, buf, rows[s] * c, "dmcf hrnet");
            }
        }
        live(gpu, &mut self.ascc_out, rows[0] * 3, "dmcf ascc");
        let (h0, outs, ascc_out) = (&self.h0, &self.hrnet_out, &self.ascc_out);
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            for l in &mut self.lists {
                let Some((geometry, opts)) = &mut l.geometry else {
                    continue;
                };
                let (inp, out, _, _) = l.key;
                if l.n_chunks > 0 {
                    for ch in &mut l.chunks[..l.n_chunks] {
                        let g = GeometryInputs {
                            inp_positions: sets[inp],
                            out_positions: &ch.out_positions,
                            n_out: ch.rows,
                            row_splits: &ch.row_splits,
                            index: &ch.index,
                        };
                        ch.geometry.record(gpu, &mut pass, opts, &g);
                    }
                    continue;
                }
                let g = GeometryInputs {
                    inp_positions: sets[inp],
                    out_positions: sets[out],
                    n_out: rows[out],
                    row_splits: l.search.row_splits(),
                    index: l.search.index(),
                };
                geometry.record(gpu, &mut pass, opts, &g);
            }
            let lists = &self.lists;
            let plain = GemmEpilogue {
                relu_a: false,
                accumulate: false,
                residual: None,
            };
            // The input layer: fluid conv, obstacle conv, dense, 8 channels each.
            let c = INPUT_BRANCH;
            let w0 = 3 * c;
            let (ff, fb) = (MatView::full(f_fluid, 4), MatView::full(f_bound, 4));
            let (conv, out) = (&mut self.fluid_conv, MatView::slice(h0, w0, 0));
            record_conv(gpu, &mut pass, conv, lists, &sets, &rows, ff, out, &plain);
            let (conv, out) = (&mut self.obs_conv, MatView::slice(h0, w0, c));
            record_conv(gpu, &mut pass, conv, lists, &sets, &rows, fb, out, &plain);
            let d_out = MatView::slice(h0, w0, 2 * c);
            self.fluid_dense
                .record(gpu, &mut pass, MatView::full(f_fluid, 4), n, d_out, &plain);
            let d_out = MatView::slice(h0, w0, w0 * n + 2 * c);
            self.obs_dense
                .record(gpu, &mut pass, fb, rows[BOUNDARY], d_out, &plain);

            // The HRNet: each output scale's terms added in input-scale order.
            let mut prev: Vec<(&GpuBuf<f32>, usize)> = vec![(h0, w0)];
            for (li, (layer, out)) in self.hrnet.iter_mut().zip(outs).enumerate() {
                let mut started = [false; 3];
                for (conv, dense) in layer.iter_mut() {
                    let inp = lists[conv.list].key.0;
                    let (buf, w) = prev[inp];
                    let feat = MatView::full(buf, w);
                    let s = lists[conv.list].key.1;
                    let c_out = conv.layer.opts.out_channels;
                    let o = MatView::full(&out[s], c_out);
                    let epi = GemmEpilogue {
                        relu_a: true,
                        accumulate: started[s],
                        residual: None,
                    };
                    record_conv(gpu, &mut pass, conv, lists, &sets, &rows, feat, o, &epi);
                    started[s] = true;
                    if let Some(d) = dense {
                        let (buf, w) = prev[inp];
                        let residual = (w == c_out).then(|| MatView::full(buf, w));
                        let epi = GemmEpilogue {
                            relu_a: true,
                            accumulate: true,
                            residual,
                        };
                        d.record(gpu, &mut pass, MatView::full(buf, w), rows[s], o, &epi);
                    }
                }
                prev = out.iter().zip(widths[li]).map(|(b, &w)| (b, w)).collect();
            }
            let u = &outs[2][0];
            let l = &lists[self.ascc_list];
            let a = AsccInputs {
                positions: sets[0],
                n: rows[0],
                features: MatView::full(u, LATENT),
                relu: true,
                row_splits: l.search.row_splits(),
                index: l.search.index(),
                geometry: None,
            };
            self.ascc
                .record(gpu, &mut pass, &a, MatView::full(ascc_out, 3))
                .map_err(SimError::Ascc)?;
            self.points
                .record_correct(gpu, &mut pass, &self.x, &self.v, ascc_out);
        }
        gpu.submit(enc);
        if !trace {
            return Ok(None);
        }
        let pt = &self.points;
        let f = gpu.read(&pt.f_fluid);
        Ok(Some(GpuTrace {
            x_star: vec3s(&gpu.read(&pt.x_star)),
            v_star: f.chunks(4).map(|f| [f[1], f[2], f[3]]).collect(),
            boundary_kept: gpu.read(&pt.kept),
            sets: [&pt.p0, &pt.lattices[0], &pt.lattices[1]].map(|b| vec3s(&gpu.read(b))),
            ascc: gpu.read(&self.ascc_out),
        }))
    }
}

impl Simulate for GpuSimulator<'_> {
    fn step(&mut self) -> Result<(), SimError> {
        if self.points.n() > 0 {
            self.step_inner(false)?;
        }
        Ok(())
    }

    /// Replaces the fluid; one past the largest storage binding makes the next steps
    /// return `SimError::TooLarge`.
    fn set_fluid(&mut self, positions: &[[f32; 3]], velocities: &[[f32; 3]]) {
        self.set_state(positions, velocities);
    }

    fn n_fluid(&self) -> usize {
        self.points.n()
    }

    fn positions_buffer(&self) -> &GpuBuf<[f32; 4]> {
        &self.x
    }

    fn positions(&self) -> Vec<[f32; 3]> {
        vec3s(&self.gpu.read(&self.x))
    }

    fn velocities(&self) -> Vec<[f32; 3]> {
        vec3s(&self.gpu.read(&self.v))
    }
}
