//! One DMCF step on the GPU: the neighbour lists, every CConv, dense and the ASCC run
//! there; the host advects (symplectic Euler), keeps the boundary points in the fluid's
//! window and builds the two lattices (each O(N), exactly the CPU twin's), then applies
//! the correction read back from the ASCC. Moving those three O(N) stages to the GPU is
//! what is left (docs/design/dmcf.md, "Where it runs").

use lf_gpu::{Gpu, GpuBuf};
use lf_grid::{Grid, NeighborSearch, read_totals};
use lf_nn::{
    AsccInputs, AsccLayer, CConvGeometry, CConvInputs, CConvLayer, CConvOptions, Dense,
    GemmEpilogue, GeometryInputs, MatView,
};

use super::cpu::boundary_window;
use super::lattice::lattice_cpu;
use super::{
    DT, Dmcf, EXTENTS, INPUT_BRANCH, LATENT, LATTICE_SPACINGS, OUT_SCALE, advect_cpu, ascc_options,
    conv_options, hrnet_convs,
};
use crate::SimError;
use crate::learned::{ParticleSet, Simulate};

/// Point sets: the three scales, then the fluid and the kept boundary (the input convs'
/// inputs).
const FLUID: usize = 3;
const BOUNDARY: usize = 4;

/// A neighbour list: (input set, output set, radius, ignore query points).
type ListKey = (usize, usize, u32, bool);

struct List {
    key: ListKey,
    /// Index into `grids`.
    grid: usize,
    search: NeighborSearch,
    /// The ordinary convs' geometry (every conv on a list has the same options but the
    /// channels); the ASCC's list has none here, its layer keeps its own.
    geometry: Option<(CConvGeometry, CConvOptions)>,
}

/// A conv recorded on one list, writing (or adding to) a channel slice.
struct Conv {
    layer: CConvLayer,
    list: usize,
}

/// The network's layers and lists, resident on the GPU between steps.
pub struct GpuSimulator<'g> {
    gpu: &'g Gpu,
    boundary_positions: Vec<[f32; 3]>,
    boundary_normals: Vec<[f32; 3]>,
    x: Vec<[f32; 3]>,
    v: Vec<[f32; 3]>,
    positions: GpuBuf<[f32; 4]>,
    /// (set, radius) of each grid.
    grids: Vec<(usize, u32, Grid)>,
    lists: Vec<List>,
    fluid_conv: Conv,
    obs_conv: Conv,
    fluid_dense: Dense,
    obs_dense: Dense,
    /// Per HRNet layer, per conv (in `hrnet_convs` order) the conv and its dense.
    hrnet: Vec<Vec<(Conv, Option<Dense>)>>,
    ascc: AsccLayer,
    ascc_list: usize,
}

/// Keras' `[in, out]` dense kernel as the engine's `[out, in]`.
fn dense(gpu: &Gpu, w: &Dmcf, name: &str, c_in: usize, c_out: usize) -> Dense {
    let k = w.get(&format!("{name}.kernel"));
    let t: Vec<f32> = (0..c_out)
        .flat_map(|o| (0..c_in).map(move |i| k[i * c_out + o]))
        .collect();
    Dense::new(gpu, &t, w.get(&format!("{name}.bias")), c_in, c_out)
}

fn vec4s(p: &[[f32; 3]]) -> Vec<[f32; 4]> {
    p.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect()
}

/// A conv's inputs on list `list`, reading `feat`.
fn conv_inputs<'a>(
    lists: &'a [List],
    sets: &'a [GpuBuf<[f32; 4]>],
    rows: &[usize; 5],
    list: usize,
    feat: MatView<'a>,
) -> CConvInputs<'a> {
    let l = &lists[list];
    let (inp, out, _, _) = l.key;
    CConvInputs {
        inp_positions: &sets[inp],
        inp_features: feat,
        out_positions: &sets[out],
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
        let mut s = Self {
            gpu,
            boundary_positions: set.boundary_positions.to_vec(),
            boundary_normals: set.boundary_normals.to_vec(),
            x: Vec::new(),
            v: Vec::new(),
            positions: gpu.zeros("dmcf positions", 0),
            grids,
            lists,
            fluid_conv,
            obs_conv,
            fluid_dense: dense(gpu, w, "fluid_dense", 4, c),
            obs_dense: dense(gpu, w, "obs_dense", 4, c),
            hrnet,
            ascc,
            ascc_list,
        };
        s.set_fluid(set.positions, set.velocities);
        Ok(s)
    }

    /// One step; returns the ASCC's output on P0 (for tests against the twin).
    pub fn step_traced(&mut self) -> Result<Vec<f32>, SimError> {
        let gpu = self.gpu;
        let n = self.x.len();
        let (x_star, v_star) = advect_cpu(&self.x, &self.v);
        let kept = boundary_window(&x_star, &self.boundary_positions);
        let b: Vec<[f32; 3]> = kept
            .iter()
            .map(|&i| self.boundary_positions[i as usize])
            .collect();
        let p0: Vec<[f32; 3]> = x_star.iter().chain(&b).copied().collect();
        let p1 = lattice_cpu(&p0, LATTICE_SPACINGS[0]);
        let p2 = lattice_cpu(&p0, LATTICE_SPACINGS[1]);
        let rows = [p0.len(), p1.len(), p2.len(), n, b.len()];
        let sets: Vec<GpuBuf<[f32; 4]>> = [&p0, &p1, &p2, &x_star, &b]
            .iter()
            .map(|p| gpu.upload("dmcf points", &vec4s(p)))
            .collect();
        // The input features: F = [1, v*] on the fluid, [1, n'] on the kept boundary.
        let f_fluid: Vec<f32> = v_star
            .iter()
            .flat_map(|v| [1.0, v[0], v[1], v[2]])
            .collect();
        let f_bound: Vec<f32> = kept
            .iter()
            .flat_map(|&i| {
                let n = self.boundary_normals[i as usize];
                [1.0, n[0], n[1], n[2]]
            })
            .collect();
        let f_fluid = gpu.upload("dmcf fluid features", &f_fluid);
        let f_bound = gpu.upload("dmcf boundary features", &f_bound);

        // The lists: every grid, every count, one readback of the totals, every fill.
        let mut enc = gpu.encoder();
        for (set, radius, grid) in &mut self.grids {
            grid.record_build(
                gpu,
                &mut enc,
                &sets[*set],
                rows[*set],
                f32::from_bits(*radius),
            )?;
        }
        for l in &mut self.lists {
            let (_, out, _, ignore) = l.key;
            let grid = &self.grids[l.grid].2;
            l.search
                .record_count(gpu, &mut enc, grid, &sets[out], rows[out], ignore)?;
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
            l.search.record_fill(gpu, &mut enc, grid, &sets[l.key.1])?;
        }

        let h0 = gpu.zeros::<f32>("dmcf h0", rows[0] * 3 * INPUT_BRANCH);
        let widths: Vec<&[usize]> = super::HRNET.to_vec();
        let outs: Vec<Vec<GpuBuf<f32>>> = widths
            .iter()
            .map(|w| {
                w.iter()
                    .enumerate()
                    .map(|(s, &c)| gpu.zeros::<f32>("dmcf hrnet", rows[s] * c))
                    .collect()
            })
            .collect();
        let ascc_out = gpu.zeros::<f32>("dmcf ascc", rows[0] * 3);
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            for l in &mut self.lists {
                let Some((geometry, opts)) = &mut l.geometry else {
                    continue;
                };
                let (inp, out, _, _) = l.key;
                let g = GeometryInputs {
                    inp_positions: &sets[inp],
                    out_positions: &sets[out],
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
            let i = inputs(&self.fluid_conv, MatView::full(&f_fluid, 4));
            self.fluid_conv
                .layer
                .record(gpu, &mut pass, &i, MatView::slice(&h0, w0, 0), &plain);
            let fb = MatView::full(&f_bound, 4);
            let i = inputs(&self.obs_conv, fb);
            self.obs_conv
                .layer
                .record(gpu, &mut pass, &i, MatView::slice(&h0, w0, c), &plain);
            let d_out = MatView::slice(&h0, w0, 2 * c);
            self.fluid_dense
                .record(gpu, &mut pass, MatView::full(&f_fluid, 4), n, d_out, &plain);
            let d_out = MatView::slice(&h0, w0, w0 * n + 2 * c);
            self.obs_dense
                .record(gpu, &mut pass, fb, rows[BOUNDARY], d_out, &plain);

            // The HRNet: each output scale's terms added in input-scale order.
            let mut prev: Vec<(&GpuBuf<f32>, usize)> = vec![(&h0, w0)];
            for (li, (layer, out)) in self.hrnet.iter_mut().zip(&outs).enumerate() {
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
                positions: &sets[0],
                n: rows[0],
                features: MatView::full(u, LATENT),
                relu: true,
                row_splits: l.search.row_splits(),
                index: l.search.index(),
                geometry: None,
            };
            self.ascc
                .record(gpu, &mut pass, &a, MatView::full(&ascc_out, 3))
                .map_err(SimError::Ascc)?;
        }
        gpu.submit(enc);
        let o = gpu.read(&ascc_out);
        let x_new: Vec<[f32; 3]> = (0..n)
            .map(|i| std::array::from_fn(|k| x_star[i][k] + OUT_SCALE * o[3 * i + k]))
            .collect();
        self.v = x_new
            .iter()
            .zip(&self.x)
            .map(|(x1, x0)| std::array::from_fn(|k| (x1[k] - x0[k]) / DT))
            .collect();
        self.x = x_new;
        self.positions = gpu.upload("dmcf positions", &vec4s(&self.x));
        Ok(o)
    }
}

impl Simulate for GpuSimulator<'_> {
    fn step(&mut self) -> Result<(), SimError> {
        if !self.x.is_empty() {
            self.step_traced()?;
        }
        Ok(())
    }

    fn set_fluid(&mut self, positions: &[[f32; 3]], velocities: &[[f32; 3]]) {
        self.x = positions.to_vec();
        self.v = velocities.to_vec();
        self.positions = self.gpu.upload("dmcf positions", &vec4s(&self.x));
    }

    fn n_fluid(&self) -> usize {
        self.x.len()
    }

    fn positions_buffer(&self) -> &GpuBuf<[f32; 4]> {
        &self.positions
    }

    fn positions(&self) -> Vec<[f32; 3]> {
        self.x.clone()
    }

    fn velocities(&self) -> Vec<[f32; 3]> {
        self.v.clone()
    }
}
