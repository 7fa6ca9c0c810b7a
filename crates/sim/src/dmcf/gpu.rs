//! One DMCF step on the GPU (docs/design/dmcf.md, "Where it runs"): the advection, the
//! boundary window, the two lattices and the correction ([`super::points`]), the
//! neighbour lists, every CConv, dense and the ASCC. The fluid's state stays resident; a
//! step reads back only the point sets' sizes and the neighbour totals (two waits).

use lf_gpu::{Gpu, GpuBuf};
use lf_grid::{Grid, NeighborSearch, read_totals};
use lf_nn::{
    AsccInputs, AsccLayer, CConvGeometry, CConvInputs, CConvLayer, CConvOptions, Dense,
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
}

/// A conv recorded on one list, writing (or adding to) a channel slice.
pub(super) struct Conv {
    layer: CConvLayer,
    pub(super) list: usize,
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
                });
                lists.len() - 1
            };
        let mut conv = |name: String, inp: usize, out: usize, c_in, c_out, extent| {
            let opts = conv_options(c_in, c_out, extent);
            let l = list(inp, out, Some(&opts), opts.radius(), false);
            let layer = CConvLayer::new(
                gpu,
                opts,
                w.get(&format!("{name}.kernel")),
                w.get(&format!("{name}.bias")),
            );
            Conv { layer, list: l }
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
        for l in &self.lists {
            let bytes = 16 * l.search.total() as u64;
            if bytes > limit {
                let what = "a DMCF neighbour list's geometry";
                return Err(SimError::TooLarge { what, bytes, limit });
            }
        }
        let mut enc = gpu.encoder();
        for l in &mut self.lists {
            let grid = &self.grids[l.grid].2;
            l.search.record_fill(gpu, &mut enc, grid, sets[l.key.1])?;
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
            let inputs = |c: &Conv, feat| conv_inputs(lists, &sets, &rows, c.list, feat);
            let plain = GemmEpilogue {
                relu_a: false,
                accumulate: false,
                residual: None,
            };
            // The input layer: fluid conv, obstacle conv, dense, 8 channels each.
            let c = INPUT_BRANCH;
            let w0 = 3 * c;
            let i = inputs(&self.fluid_conv, MatView::full(f_fluid, 4));
            self.fluid_conv
                .layer
                .record(gpu, &mut pass, &i, MatView::slice(h0, w0, 0), &plain);
            let fb = MatView::full(f_bound, 4);
            let i = inputs(&self.obs_conv, fb);
            self.obs_conv
                .layer
                .record(gpu, &mut pass, &i, MatView::slice(h0, w0, c), &plain);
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
                    let i = inputs(conv, MatView::full(buf, w));
                    let s = lists[conv.list].key.1;
                    let c_out = conv.layer.opts.out_channels;
                    let o = MatView::full(&out[s], c_out);
                    let epi = GemmEpilogue {
                        relu_a: true,
                        accumulate: started[s],
                        residual: None,
                    };
                    conv.layer.record(gpu, &mut pass, &i, o, &epi);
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
