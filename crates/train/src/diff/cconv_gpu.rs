//! The paper's CConv network step on the GPU as a [`DifferentiableStep`] (f32), built from
//! the simulator's forward layers (`lf_sim::NetworkLayers`, the integrator, the grid and
//! neighbour search) and the existing backward stages: [`CConvBackward`] (features,
//! kernel, bias), [`DenseBackward`], [`CConvPositionGrad`] (positions, both ends of every
//! conv) and the chain's element-wise stages ([`GradOps`]: ReLU masks, residuals, the
//! first layer's column split). Same chain rule as the CPU twin
//! ([`super::CConvStepCpu`], whose module comment states it).
//!
//! The layers' backward runs as one submission on the GPU, every conv's position gradients
//! as a second (from the upstreams the first left); the step's explicit arithmetic
//! (the correction's and the integrator's adjoints, `O(n)` per step) and the sum of the
//! convs' position gradients are assembled on the host from a readback of `[n, 3]`- and
//! `[n, 4]`-sized results. The trait's interface is host vectors, so a state crosses the
//! bus once per step each way; keeping the rollout's states on the GPU is left to do.

use lf_gpu::{Gpu, GpuBuf};
use lf_grid::{Grid, NeighborSearch, read_totals};
use lf_nn::chain::{Block, GradOps};
use lf_nn::{
    CConvBackward, CConvBackwardInputs, CConvGeometry, CConvPositionGrad, DenseBackward,
    DenseBackwardInputs, GeometryInputs, MatView, PositionGradInputs,
};
use lf_sim::integrate::{Integrator, IntegratorBuffers};
use lf_sim::{LayerInputs, NetworkLayers, SceneBoundary, SimError, Weights, conv_options};

use super::cconv_cpu::{check_grad_out, check_options, check_shapes};
use super::state::add3;
use super::{Boundary, DiffError, DifferentiableStep, State, StepGrads};

/// When profiling, waits for the GPU and records the time since `since` under `name`.
fn lap(
    gpu: &Gpu,
    profile: &mut Option<Vec<(&'static str, f64)>>,
    name: &'static str,
    since: &mut std::time::Instant,
) {
    if let Some(p) = profile {
        gpu.wait();
        p.push((name, since.elapsed().as_secs_f64() * 1e3));
        *since = std::time::Instant::now();
    }
}

fn vec4s(p: &[[f32; 3]]) -> Vec<[f32; 4]> {
    p.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect()
}

/// A conv's backward stages: features/kernel/bias and positions.
struct ConvBwd {
    name: String,
    bwd: CConvBackward,
    pos: CConvPositionGrad,
}

impl ConvBwd {
    fn new(gpu: &Gpu, w: &Weights, name: &str, cin: usize, cout: usize) -> Self {
        let opts = conv_options(&w.config, cin, cout);
        let k = w.get(&format!("{name}.kernel"));
        Self {
            name: name.to_string(),
            bwd: CConvBackward::new(gpu, opts.clone(), k),
            pos: CConvPositionGrad::new(gpu, opts, k),
        }
    }
}

/// One step's buffers, sized for `n` particles.
struct Bufs {
    n: usize,
    x: GpuBuf<[f32; 4]>,
    v: GpuBuf<[f32; 4]>,
    x_star: GpuBuf<[f32; 4]>,
    feat0: GpuBuf<f32>,
    h: Vec<GpuBuf<f32>>,
    integrator: Integrator,
    grid: Grid,
    ff: NeighborSearch,
    bf: NeighborSearch,
    geometry: CConvGeometry,
    /// `∂L/∂h_i`, shaped as `h`.
    dh: Vec<GpuBuf<f32>>,
    d_obstacle: GpuBuf<f32>,
    d_fluid: GpuBuf<f32>,
    df0: GpuBuf<f32>,
}

/// The paper's network step on the GPU, its weights resident.
pub struct CConvStepGpu<'g> {
    gpu: &'g Gpu,
    weights: Weights,
    forward: NetworkLayers,
    /// `conv0_obstacle`, `conv0_fluid`, then `conv1 …`.
    convs: Vec<ConvBwd>,
    /// `dense0_fluid`, then `dense1 …`.
    denses: Vec<DenseBackward>,
    ops: GradOps,
    boundary: Option<(Boundary<f32>, SceneBoundary)>,
    bufs: Option<Bufs>,
    /// Wall times (ms) of the last backward's phases, when profiling.
    profile: Option<Vec<(&'static str, f64)>>,
}

impl<'g> CConvStepGpu<'g> {
    /// The step of `w`'s network on `gpu`; refuses conv options other than the paper's
    /// ([`super::check_conv_options`]).
    pub fn new(gpu: &'g Gpu, w: &Weights) -> Result<Self, DiffError> {
        let cfg = &w.config;
        check_options(cfg)?;
        let ch = &cfg.layer_channels;
        let mut convs = vec![
            ConvBwd::new(gpu, w, "conv0_obstacle", 3, ch[0]),
            ConvBwd::new(gpu, w, "conv0_fluid", 4, ch[0]),
        ];
        let mut denses = vec![DenseBackward::new(
            gpu,
            w.get("dense0_fluid.weight"),
            4,
            ch[0],
        )];
        for (i, &cout) in ch.iter().enumerate().skip(1) {
            let cin = NetworkLayers::inputs(cfg, i);
            convs.push(ConvBwd::new(gpu, w, &format!("conv{i}"), cin, cout));
            denses.push(DenseBackward::new(
                gpu,
                w.get(&format!("dense{i}.weight")),
                cin,
                cout,
            ));
        }
        Ok(Self {
            gpu,
            weights: w.clone(),
            forward: NetworkLayers::new(gpu, w),
            convs,
            denses,
            ops: GradOps::new(gpu),
            boundary: None,
            bufs: None,
            profile: None,
        })
    }

    /// With `on`, each backward waits for the GPU after each phase (the recomputed
    /// forward, the layers' backward, the readback and the host's chain) and
    /// [`CConvStepGpu::profile`] returns their wall times in ms. The results are the same.
    pub fn set_profiling(&mut self, on: bool) {
        self.profile = on.then(Vec::new);
    }

    /// The phases of the last backward and their wall times (ms), when profiling.
    pub fn profile(&self) -> &[(&'static str, f64)] {
        self.profile.as_deref().unwrap_or(&[])
    }

    /// Uploads new weights (of the same network) into every stage.
    pub fn set_weights(&mut self, w: &Weights) {
        assert_eq!(w.config, self.weights.config, "weights of another network");
        let gpu = self.gpu;
        self.forward.set_weights(gpu, w);
        for c in &mut self.convs {
            let k = w.get(&format!("{}.kernel", c.name));
            c.bwd.set_kernel(gpu, k);
            c.pos.set_kernel(gpu, k);
        }
        for (i, d) in self.denses.iter_mut().enumerate() {
            let name = if i == 0 {
                "dense0_fluid".to_string()
            } else {
                format!("dense{i}")
            };
            d.set_weight(gpu, w.get(&format!("{name}.weight")));
        }
        self.weights = w.clone();
    }

    /// The boundary on the GPU, rebuilt (and regridded) only when it changed.
    fn boundary(&mut self, b: &Boundary<f32>) -> Result<(), DiffError> {
        if self.boundary.as_ref().is_some_and(|(c, _)| c == b) {
            return Ok(());
        }
        let sb = SceneBoundary::new(self.gpu, &self.weights.config, &b.points, &b.normals)?;
        self.boundary = Some((b.clone(), sb));
        Ok(())
    }

    fn resize(&mut self, n: usize) {
        if self.bufs.as_ref().is_some_and(|b| b.n == n) {
            return;
        }
        let gpu = self.gpu;
        let cfg = &self.weights.config;
        let ch = &cfg.layer_channels;
        let x = gpu.zeros("diff x", n);
        let v = gpu.zeros("diff v", n);
        let x_star = gpu.zeros("diff x*", n);
        let feat0 = gpu.zeros("diff F0", 4 * n);
        let mut h = vec![gpu.zeros("diff h0", 3 * ch[0] * n)];
        h.extend(ch[1..].iter().map(|&c| gpu.zeros("diff h", c * n)));
        let integrator = Integrator::new(
            gpu,
            &IntegratorBuffers {
                x: &x,
                v: &v,
                x_star: &x_star,
                feat0: &feat0,
                h: h.last().expect("layers"),
            },
            n,
            cfg.dt,
            cfg.gravity,
        );
        let dh = h.iter().map(|b| gpu.zeros("diff dh", b.len)).collect();
        self.bufs = Some(Bufs {
            n,
            x,
            v,
            x_star,
            feat0,
            h,
            integrator,
            grid: Grid::new(gpu),
            ff: NeighborSearch::new(gpu),
            bf: NeighborSearch::new(gpu),
            geometry: CConvGeometry::new(gpu),
            dh,
            d_obstacle: gpu.zeros("diff d obstacle", ch[0] * n),
            d_fluid: gpu.zeros("diff d fluid", ch[0] * n),
            df0: gpu.zeros("diff dF0", 4 * n),
        });
    }

    /// Records and submits the forward from `s`; the state buffers then hold its output.
    fn run_forward(&mut self, b: &Boundary<f32>, s: &State<f32>) -> Result<(), DiffError> {
        check_shapes(b, s)?;
        if s.n() == 0 {
            return Err(DiffError::Shape("a state without fluid".into()));
        }
        self.boundary(b)?;
        self.resize(s.n());
        let gpu = self.gpu;
        let radius = self.weights.config.radius();
        let boundary = &self.boundary.as_ref().expect("set").1;
        let st = self.bufs.as_mut().expect("sized");
        let n = st.n;
        gpu.write(&st.x, &vec4s(&s.x));
        gpu.write(&st.v, &vec4s(&s.v));
        let mut enc = gpu.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            st.integrator.record_integrate(&mut pass);
        }
        st.grid
            .record_build(gpu, &mut enc, &st.x_star, n, radius)
            .map_err(SimError::from)?;
        st.ff
            .record_count(gpu, &mut enc, &st.grid, &st.x_star, n, true)
            .map_err(SimError::from)?;
        st.bf
            .record_count(gpu, &mut enc, &boundary.grid, &st.x_star, n, true)
            .map_err(SimError::from)?;
        gpu.submit(enc);
        read_totals(gpu, &mut [&mut st.ff, &mut st.bf]).map_err(SimError::from)?;
        let mut enc = gpu.encoder();
        st.ff
            .record_fill(gpu, &mut enc, &st.grid, &st.x_star)
            .map_err(SimError::from)?;
        st.bf
            .record_fill(gpu, &mut enc, &boundary.grid, &st.x_star)
            .map_err(SimError::from)?;
        {
            let gi = GeometryInputs {
                inp_positions: &st.x_star,
                out_positions: &st.x_star,
                n_out: n,
                row_splits: st.ff.row_splits(),
                index: st.ff.index(),
            };
            let mut pass = enc.begin_compute_pass(&Default::default());
            st.geometry
                .record(gpu, &mut pass, self.forward.fluid_options(), &gi);
        }
        let h: Vec<&GpuBuf<f32>> = st.h.iter().collect();
        let inputs = LayerInputs {
            n,
            x_star: &st.x_star,
            feat0: &st.feat0,
            ff_row_splits: st.ff.row_splits(),
            ff_index: st.ff.index(),
            ff_geometry: &st.geometry,
            boundary_positions: &boundary.positions,
            boundary_normals: &boundary.normals,
            bf_row_splits: st.bf.row_splits(),
            bf_index: st.bf.index(),
            h: &h,
        };
        let count = self.forward.count();
        for i in 0..count {
            let mut pass = enc.begin_compute_pass(&Default::default());
            self.forward.record(gpu, &mut pass, i, &inputs);
            if i + 1 == count {
                st.integrator.record_correct(&mut pass);
            }
        }
        gpu.submit(enc);
        Ok(())
    }

    fn read_xyz(&self, b: &GpuBuf<[f32; 4]>, n: usize) -> Vec<[f32; 3]> {
        self.gpu
            .read_range(b, 0, n)
            .iter()
            .map(|p| [p[0], p[1], p[2]])
            .collect()
    }
}

impl DifferentiableStep for CConvStepGpu<'_> {
    type T = f32;
    type State = State<f32>;

    fn parameters(&self) -> Vec<(String, usize)> {
        self.weights
            .config
            .parameter_shapes()
            .into_iter()
            .map(|(n, s)| (n, s.iter().product()))
            .collect()
    }

    fn forward(&mut self, b: &Boundary<f32>, s: &State<f32>) -> Result<State<f32>, DiffError> {
        self.run_forward(b, s)?;
        let st = self.bufs.as_ref().expect("sized");
        Ok(State {
            x: self.read_xyz(&st.x, st.n),
            v: self.read_xyz(&st.v, st.n),
        })
    }

    fn backward(
        &mut self,
        b: &Boundary<f32>,
        s: &State<f32>,
        grad_out: &State<f32>,
    ) -> Result<StepGrads<f32>, DiffError> {
        let n = s.n();
        check_grad_out(grad_out, n)?;
        // Recompute the step's forward from its input state (the checkpoint).
        let mut since = std::time::Instant::now();
        if let Some(p) = &mut self.profile {
            p.clear();
        }
        self.run_forward(b, s)?;
        lap(
            self.gpu,
            &mut self.profile,
            "recomputed forward",
            &mut since,
        );
        let gpu = self.gpu;
        let cfg = self.weights.config.clone();
        let ch = &cfg.layer_channels;
        let dt = cfg.dt;
        // Correction: x' = x* + h_L/128, v' = (x' − x)/dt.
        let mut gx = vec![[0.0f32; 3]; n];
        let mut gx_star = vec![[0.0f32; 3]; n];
        let mut dh_last = vec![0.0f32; 3 * n];
        for i in 0..n {
            for a in 0..3 {
                let gv = grad_out.v[i][a] / dt;
                let gxn = grad_out.x[i][a] + gv;
                gx[i][a] = -gv;
                gx_star[i][a] = gxn;
                dh_last[3 * i + a] = gxn * (1.0 / 128.0);
            }
        }
        let boundary = &self.boundary.as_ref().expect("set").1;
        let st = self.bufs.as_ref().expect("sized");
        gpu.write(st.dh.last().expect("layers"), &dh_last);
        let ops = &mut self.ops;
        let mut enc = gpu.encoder();
        let (ff_pairs, bf_pairs) = (st.ff.total() as usize, st.bf.total() as usize);
        // Layers after the first, last to first: dh_i → dh_{i−1}.
        for i in (1..ch.len()).rev() {
            let (cin, cout) = (NetworkLayers::inputs(&cfg, i), ch[i]);
            let (prev, dh, dprev) = (&st.h[i - 1], &st.dh[i], &st.dh[i - 1]);
            let ConvBwd { bwd, .. } = &mut self.convs[i + 1];
            bwd.record(
                gpu,
                &mut enc,
                &CConvBackwardInputs {
                    inp_positions: &st.x_star,
                    inp_features: MatView::full(prev, cin),
                    n_in: n,
                    relu: true,
                    out_positions: &st.x_star,
                    n_out: n,
                    row_splits: st.ff.row_splits(),
                    index: st.ff.index(),
                    n_pairs: ff_pairs,
                    upstream: dh,
                    grad_features: true,
                    geometry: Some(&st.geometry),
                },
            );
            let residual = (cin == cout).then_some(dh);
            ops.relu_mask(
                gpu,
                &mut enc,
                n * cin,
                prev,
                &bwd.grad_inp_features,
                residual,
                dprev,
            );
            self.denses[i].record(
                gpu,
                &mut enc,
                &DenseBackwardInputs {
                    x: MatView::full(prev, cin),
                    upstream: MatView::full(dh, cout),
                    rows: n,
                    relu: true,
                    grad_x: Some(MatView::full(dprev, cin)),
                    accumulate: true,
                },
            );
        }
        // First layer: h0 = [obstacle conv, fluid conv, dense], C0 channels each.
        let c0 = ch[0];
        let w0 = 3 * c0;
        let dh0 = &st.dh[0];
        let cols = |off| Block::columns(n, w0, off, c0);
        ops.axpy(gpu, &mut enc, &cols(0), 1.0, dh0, &st.d_obstacle, false);
        ops.axpy(gpu, &mut enc, &cols(c0), 1.0, dh0, &st.d_fluid, false);
        let normals = MatView::full(&boundary.normals, 3);
        let ConvBwd { bwd, .. } = &mut self.convs[0];
        bwd.record(
            gpu,
            &mut enc,
            &CConvBackwardInputs {
                inp_positions: &boundary.positions,
                inp_features: normals,
                n_in: boundary.n,
                relu: false,
                out_positions: &st.x_star,
                n_out: n,
                row_splits: st.bf.row_splits(),
                index: st.bf.index(),
                n_pairs: bf_pairs,
                upstream: &st.d_obstacle,
                grad_features: true,
                geometry: None,
            },
        );
        let f0 = MatView::full(&st.feat0, 4);
        let ConvBwd { bwd, .. } = &mut self.convs[1];
        bwd.record(
            gpu,
            &mut enc,
            &CConvBackwardInputs {
                inp_positions: &st.x_star,
                inp_features: f0,
                n_in: n,
                relu: false,
                out_positions: &st.x_star,
                n_out: n,
                row_splits: st.ff.row_splits(),
                index: st.ff.index(),
                n_pairs: ff_pairs,
                upstream: &st.d_fluid,
                grad_features: true,
                geometry: Some(&st.geometry),
            },
        );
        ops.axpy(
            gpu,
            &mut enc,
            &Block::flat(4 * n, 0),
            1.0,
            &bwd.grad_inp_features,
            &st.df0,
            false,
        );
        self.denses[0].record(
            gpu,
            &mut enc,
            &DenseBackwardInputs {
                x: f0,
                upstream: MatView::slice(dh0, w0, 2 * c0),
                rows: n,
                relu: false,
                grad_x: Some(MatView::full(&st.df0, 4)),
                accumulate: true,
            },
        );
        gpu.submit(enc);
        ops.submitted();
        lap(gpu, &mut self.profile, "layers' backward", &mut since);

        // Every conv's position gradients, from the upstreams the pass above left, over
        // the inverted lists its feature backward built.
        let mut enc = gpu.encoder();
        for (k, c) in self.convs.iter_mut().enumerate() {
            let ConvBwd { bwd, pos, .. } = c;
            let (bf, ff) = (&st.bf, &st.ff);
            let (inp_positions, inp_features, n_in, relu, lists, n_pairs, upstream) = match k {
                0 => (
                    &boundary.positions,
                    MatView::full(&boundary.normals, 3),
                    boundary.n,
                    false,
                    bf,
                    bf_pairs,
                    &st.d_obstacle,
                ),
                1 => (
                    &st.x_star,
                    MatView::full(&st.feat0, 4),
                    n,
                    false,
                    ff,
                    ff_pairs,
                    &st.d_fluid,
                ),
                _ => (
                    &st.x_star,
                    MatView::full(&st.h[k - 2], NetworkLayers::inputs(&cfg, k - 1)),
                    n,
                    true,
                    ff,
                    ff_pairs,
                    &st.dh[k - 1],
                ),
            };
            pos.record(
                gpu,
                &mut enc,
                &PositionGradInputs {
                    inp_positions,
                    inp_features,
                    n_in,
                    relu,
                    out_positions: &st.x_star,
                    n_out: n,
                    row_splits: lists.row_splits(),
                    index: lists.index(),
                    n_pairs,
                    upstream,
                    transposed: Some(&bwd.transpose),
                },
            );
        }
        gpu.submit(enc);
        lap(gpu, &mut self.profile, "position gradients", &mut since);

        // Read back: parameter gradients, position gradients, ∂L/∂F0, ∂L/∂n_b.
        let m = boundary.n;
        let mut named: Vec<(String, Vec<f32>)> = Vec::new();
        let mut g_points = vec![[0.0f32; 3]; m];
        let mut g_normals = vec![[0.0f32; 3]; m];
        for (k, c) in self.convs.iter().enumerate() {
            let n_in = if k == 0 { m } else { n };
            let g = c.bwd.read(gpu, n_in);
            let p = c.pos.read(gpu, n_in, n);
            if k == 0 {
                add3(&mut g_points, &p.inp_positions);
                let f: Vec<[f32; 3]> = g
                    .inp_features
                    .chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]])
                    .collect();
                add3(&mut g_normals, &f);
            } else {
                add3(&mut gx_star, &p.inp_positions);
            }
            add3(&mut gx_star, &p.out_positions);
            named.push((format!("{}.kernel", c.name), g.kernel));
            named.push((format!("{}.bias", c.name), g.bias));
        }
        for (i, d) in self.denses.iter().enumerate() {
            let name = if i == 0 {
                "dense0_fluid".to_string()
            } else {
                format!("dense{i}")
            };
            let g = d.read(gpu);
            named.push((format!("{name}.weight"), g.weight));
            named.push((format!("{name}.bias"), g.bias));
        }
        let df0 = gpu.read_range(&st.df0, 0, 4 * n);
        lap(gpu, &mut self.profile, "readback", &mut since);
        // F0 = [1, v*]; x* = x + (dt·(v* + v))/2; v* = v + dt·g.
        let half_dt = dt / 2.0;
        let mut gv = vec![[0.0f32; 3]; n];
        for i in 0..n {
            for a in 0..3 {
                let gvs = df0[4 * i + 1 + a] + half_dt * gx_star[i][a];
                gx[i][a] += gx_star[i][a];
                gv[i][a] = gvs + half_dt * gx_star[i][a];
            }
        }
        let weights = self
            .parameters()
            .into_iter()
            .map(|(name, len)| {
                let t = named
                    .iter_mut()
                    .find(|(k, _)| *k == name)
                    .map(|(_, t)| std::mem::take(t))
                    .expect("every parameter has a gradient");
                t[..len].to_vec()
            })
            .collect();
        lap(gpu, &mut self.profile, "host chain", &mut since);
        Ok(StepGrads {
            state: State { x: gx, v: gv },
            boundary_points: g_points,
            boundary_normals: g_normals,
            weights,
        })
    }
}
