//! The training graph on the GPU (docs/design/cconv.md, "Backward", "One network step",
//! "Gradient through the unroll", "Training loss and optimiser"): the paper's network
//! unrolled over two steps (or N, beyond the paper) with every activation kept, the loss
//! of every step, and the backward through the layers ([`CConvBackward`],
//! [`DenseBackward`]) and the explicit position arithmetic ([`GradOps`]), summing each
//! sample's parameter gradient into one flat buffer in `parameter_shapes` order for
//! [`crate::Adam`]. CPU twin: [`crate::graph_cpu`].
//!
//! Order of the sums, fixed so that the same inputs give the same bits: per sample the last
//! step's gradient, then each earlier step's down to step 1's, added to the running total
//! sample after sample.
//!
//! The paper holds each step's neighbour geometry fixed in the backward: step k's
//! positions reach the loss through the correction and the integrator, not through the
//! relative positions its successor's convolutions saw. With
//! [`TrainGraph::set_through_positions`] (issue 32, item 5) every later step's convs also
//! give `∂L/∂x*` through their geometry ([`CConvPositionGrad`], both ends of every fluid
//! conv, the query end of the obstacle conv), added to that step's input state gradient
//! before the unroll's arithmetic carries it back: the exact gradient of the unrolled
//! loss, neighbour lists and counts held fixed (`tests/graph.rs` checks it against the f64
//! differentiable rollout, `lf_train::diff`).

use crate::loss::{StepLoss, StepLossInputs, combine_steps_loss, step_upstream, step_weights};
use lf_gpu::{Gpu, GpuBuf, wgpu};
use lf_grid::{Grid, NeighborSearch, read_totals};
use lf_nn::{
    CConvBackward, CConvBackwardInputs, CConvGeometry, CConvPositionGrad, DenseBackward,
    DenseBackwardInputs, GeometryInputs, MatView, PositionGradInputs,
};
use lf_sim::integrate::{Integrator, IntegratorBuffers};
use lf_sim::{LayerInputs, NetworkConfig, NetworkLayers, SimError, Weights, conv_options};

use crate::Sample;
use crate::chain::{Block, GradOps};

/// Wall times of a sample's phases when profiling ([`TrainGraph::set_profiling`]).
struct Laps {
    times: Vec<(String, f64)>,
    since: std::time::Instant,
}

/// When profiling, submits `enc` (replacing it with a fresh encoder), waits for the GPU
/// and records the time since the last lap under `name()`.
fn lap(
    laps: &mut Option<Laps>,
    gpu: &Gpu,
    enc: &mut wgpu::CommandEncoder,
    name: impl FnOnce() -> String,
) {
    if let Some(l) = laps {
        gpu.submit(std::mem::replace(enc, gpu.encoder()));
        gpu.wait();
        l.times
            .push((name(), l.since.elapsed().as_secs_f64() * 1e3));
        l.since = std::time::Instant::now();
    }
}

fn vec4s(p: &[[f32; 3]]) -> Vec<[f32; 4]> {
    p.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect()
}

/// A scene's static boundary, gridded once for all its samples (the simulator's own).
pub use lf_sim::SceneBoundary;

/// The backward of a conv and a dense layer fed the same input.
struct Pair {
    conv_bwd: CConvBackward,
    dense_bwd: DenseBackward,
    cin: usize,
    cout: usize,
    /// `(offset, len)` of conv kernel, conv bias, dense weight, dense bias in the flat
    /// gradient.
    slots: [(usize, usize); 4],
}

impl Pair {
    fn new(gpu: &Gpu, w: &Weights, i: usize, offsets: &Offsets) -> Self {
        let cfg = &w.config;
        let (cin, cout) = (NetworkLayers::inputs(cfg, i), cfg.layer_channels[i]);
        let (conv, dense) = (format!("conv{i}"), format!("dense{i}"));
        Self {
            conv_bwd: CConvBackward::new(
                gpu,
                conv_options(cfg, cin, cout),
                w.get(&format!("{conv}.kernel")),
            ),
            dense_bwd: DenseBackward::new(gpu, w.get(&format!("{dense}.weight")), cin, cout),
            cin,
            cout,
            slots: [
                offsets.of(&format!("{conv}.kernel")),
                offsets.of(&format!("{conv}.bias")),
                offsets.of(&format!("{dense}.weight")),
                offsets.of(&format!("{dense}.bias")),
            ],
        }
    }
}

/// Where each parameter tensor lives in the flat vector.
struct Offsets(Vec<(String, usize, usize)>);

impl Offsets {
    fn new(config: &NetworkConfig) -> Self {
        let mut off = 0;
        Self(
            config
                .parameter_shapes()
                .into_iter()
                .map(|(name, shape)| {
                    let len: usize = shape.iter().product();
                    off += len;
                    (name, off - len, len)
                })
                .collect(),
        )
    }

    fn of(&self, name: &str) -> (usize, usize) {
        let e = self
            .0
            .iter()
            .find(|e| e.0 == name)
            .expect("a parameter of the config");
        (e.1, e.2)
    }

    fn total(&self) -> usize {
        self.0.last().map_or(0, |e| e.1 + e.2)
    }
}

/// One unrolled step's state and activations, sized for `n` particles.
struct Step {
    /// The step's input state; `correct` overwrites it with the step's output.
    x: GpuBuf<[f32; 4]>,
    v: GpuBuf<[f32; 4]>,
    x_star: GpuBuf<[f32; 4]>,
    feat0: GpuBuf<f32>,
    /// `h0`, then every later layer's output (the last is `h3`).
    h: Vec<GpuBuf<f32>>,
    integrator: Integrator,
    grid: Grid,
    ff: NeighborSearch,
    bf: NeighborSearch,
    geometry: CConvGeometry,
}

impl Step {
    /// A step for `n` particles; `reuse` hands over a previous step's grid, searches and
    /// geometry, whose buffers are capacities (and whose search remembers its row
    /// capacity), so a batch of scenes of different sizes does not rebuild them.
    fn new(gpu: &Gpu, config: &NetworkConfig, n: usize, reuse: Option<Step>) -> Self {
        let ch = &config.layer_channels;
        let x = gpu.zeros("train x", n);
        let v = gpu.zeros("train v", n);
        let x_star = gpu.zeros("train x*", n);
        let feat0 = gpu.zeros("train F0", 4 * n);
        let mut h = vec![gpu.zeros("train h0", 3 * ch[0] * n)];
        h.extend(ch[1..].iter().map(|&c| gpu.zeros("train h", c * n)));
        let buffers = IntegratorBuffers {
            x: &x,
            v: &v,
            x_star: &x_star,
            feat0: &feat0,
            h: h.last().expect("layers"),
        };
        let integrator = Integrator::new(gpu, &buffers, n, config.dt, config.gravity);
        let (grid, ff, bf, geometry) = match reuse {
            Some(s) => (s.grid, s.ff, s.bf, s.geometry),
            None => (
                Grid::new(gpu),
                NeighborSearch::new(gpu),
                NeighborSearch::new(gpu),
                CConvGeometry::new(gpu),
            ),
        };
        Self {
            x,
            v,
            x_star,
            feat0,
            h,
            integrator,
            grid,
            ff,
            bf,
            geometry,
        }
    }
}

/// Gradient buffers of the chain, sized for `n` particles and the unroll's steps.
struct GradBufs {
    /// `∂ℓ_k/∂x_k`·upstream of each step, `[n, 3]`.
    g: Vec<GpuBuf<f32>>,
    /// `∂L/∂x_k` of the state being stepped back through, holding v_k and as step k's
    /// output (`grad_unroll.wgsl`), `[n, 3]`.
    dx_state: GpuBuf<f32>,
    dx_out: GpuBuf<f32>,
    /// `∂L/∂h_i`, shaped as [`Step::h`].
    dh: Vec<GpuBuf<f32>>,
    /// The first layer's conv branches' upstream, `[n, C0]` each, contiguous.
    d_obstacle: GpuBuf<f32>,
    d_fluid: GpuBuf<f32>,
    /// `∂L/∂F0` of the step just stepped back through, `[n, 4]`.
    df0: GpuBuf<f32>,
    gt: Vec<GpuBuf<[f32; 4]>>,
    loss: Vec<StepLoss>,
}

/// What a sample's forward produced.
#[derive(Clone, Debug, PartialEq)]
pub struct SampleLoss {
    /// `L = 128·Σ_k ℓ_k/N` (the paper's `128·(0.5·ℓ1 + 0.5·ℓ2)`).
    pub loss: f32,
    /// Each step's ℓ_k.
    pub per_step: Vec<f32>,
}

/// The paper's network in training: weights resident, a flat gradient accumulated over
/// the samples of a batch.
pub struct TrainGraph<'g> {
    gpu: &'g Gpu,
    pub config: NetworkConfig,
    /// The forward layers, as the simulator's.
    forward: NetworkLayers,
    /// The backward of the first layer's three branches and of every later pair, with
    /// the flat-gradient slots of their parameters.
    conv0_fluid: (CConvBackward, [(usize, usize); 2]),
    conv0_obstacle: (CConvBackward, [(usize, usize); 2]),
    dense0_fluid: (DenseBackward, [(usize, usize); 2]),
    layers: Vec<Pair>,
    ops: GradOps,
    /// `∂(Σ weight·L)/∂θ` over the samples since the last `first`.
    grads: GpuBuf<f32>,
    n_params: usize,
    n: usize,
    steps: Vec<Step>,
    bufs: Option<GradBufs>,
    laps: Option<Laps>,
    profile: Vec<(String, f64)>,
    /// The loss's wall weight A (`crate::loss`; 0, the paper's loss, by default).
    pub wall_weight: f32,
    /// The unroll's step decay γ (`crate::loss::step_weights`; 1, every step 1/N, by
    /// default).
    pub step_decay: f32,
    /// Gradients through the later steps' neighbour geometry (off, the paper's, by
    /// default): [`TrainGraph::set_through_positions`].
    positions: Option<PositionTerms>,
}

/// The position-gradient stages of every conv (the obstacle conv, the first fluid conv,
/// then layers 1…), kernels resident, and their sum `∂L/∂x*` of one step, `[n, 3]`.
struct PositionTerms {
    obstacle: CConvPositionGrad,
    fluid: CConvPositionGrad,
    layers: Vec<CConvPositionGrad>,
    sum: GpuBuf<f32>,
}

impl PositionTerms {
    fn new(gpu: &Gpu, weights: &Weights) -> Self {
        let cfg = &weights.config;
        let ch = &cfg.layer_channels;
        let stage = |name: &str, cin, cout| {
            let k = weights.get(&format!("{name}.kernel"));
            CConvPositionGrad::new(gpu, conv_options(cfg, cin, cout), k)
        };
        Self {
            obstacle: stage("conv0_obstacle", 3, ch[0]),
            fluid: stage("conv0_fluid", 4, ch[0]),
            layers: (1..ch.len())
                .map(|i| stage(&format!("conv{i}"), NetworkLayers::inputs(cfg, i), ch[i]))
                .collect(),
            sum: gpu.zeros("train dx* geometry", 3),
        }
    }

    fn set_weights(&mut self, gpu: &Gpu, weights: &Weights) {
        self.obstacle
            .set_kernel(gpu, weights.get("conv0_obstacle.kernel"));
        self.fluid
            .set_kernel(gpu, weights.get("conv0_fluid.kernel"));
        for (i, l) in self.layers.iter_mut().enumerate() {
            l.set_kernel(gpu, weights.get(&format!("conv{}.kernel", i + 1)));
        }
    }
}

impl<'g> TrainGraph<'g> {
    pub fn new(gpu: &'g Gpu, weights: &Weights) -> Self {
        let config = weights.config.clone();
        let ch = config.layer_channels.clone();
        let offsets = Offsets::new(&config);
        let conv0 = |name: &str, cin| {
            let k = weights.get(&format!("{name}.kernel"));
            (
                CConvBackward::new(gpu, conv_options(&config, cin, ch[0]), k),
                [
                    offsets.of(&format!("{name}.kernel")),
                    offsets.of(&format!("{name}.bias")),
                ],
            )
        };
        let w0 = weights.get("dense0_fluid.weight");
        Self {
            gpu,
            forward: NetworkLayers::new(gpu, weights),
            conv0_fluid: conv0("conv0_fluid", 4),
            conv0_obstacle: conv0("conv0_obstacle", 3),
            dense0_fluid: (
                DenseBackward::new(gpu, w0, 4, ch[0]),
                [
                    offsets.of("dense0_fluid.weight"),
                    offsets.of("dense0_fluid.bias"),
                ],
            ),
            layers: (1..ch.len())
                .map(|i| Pair::new(gpu, weights, i, &offsets))
                .collect(),
            ops: GradOps::new(gpu),
            grads: gpu.zeros("train grads", offsets.total()),
            n_params: offsets.total(),
            n: 0,
            steps: Vec::new(),
            bufs: None,
            laps: None,
            profile: Vec::new(),
            wall_weight: 0.0,
            step_decay: 1.0,
            positions: None,
            config,
        }
    }

    /// With `on`, the backward also takes every step after the first through its
    /// convolutions' relative positions (module comment); `weights` are the graph's
    /// current ones (the new stages' kernels). Off, the paper's frozen geometry: the
    /// same bits as before.
    pub fn set_through_positions(&mut self, on: bool, weights: &Weights) {
        assert_eq!(weights.config, self.config, "weights of another network");
        self.positions = on.then(|| PositionTerms::new(self.gpu, weights));
    }

    pub fn through_positions(&self) -> bool {
        self.positions.is_some()
    }

    /// Uploads new weights (after an optimiser step) into every layer, forward and backward.
    pub fn set_weights(&mut self, weights: &Weights) {
        assert_eq!(weights.config, self.config, "weights of another network");
        let gpu = self.gpu;
        self.forward.set_weights(gpu, weights);
        self.conv0_fluid
            .0
            .set_kernel(gpu, weights.get("conv0_fluid.kernel"));
        self.conv0_obstacle
            .0
            .set_kernel(gpu, weights.get("conv0_obstacle.kernel"));
        self.dense0_fluid
            .0
            .set_weight(gpu, weights.get("dense0_fluid.weight"));
        for (i, l) in self.layers.iter_mut().enumerate() {
            l.conv_bwd
                .set_kernel(gpu, weights.get(&format!("conv{}.kernel", i + 1)));
            l.dense_bwd
                .set_weight(gpu, weights.get(&format!("dense{}.weight", i + 1)));
        }
        if let Some(p) = &mut self.positions {
            p.set_weights(gpu, weights);
        }
    }

    /// With `on`, every phase of a sample (each step's search and layers, the loss, each
    /// layer's backward) is submitted and waited for on its own (slower), and
    /// [`TrainGraph::profile`] returns their wall times in ms. The results are the same.
    pub fn set_profiling(&mut self, on: bool) {
        self.laps = on.then(|| Laps {
            times: Vec::new(),
            since: std::time::Instant::now(),
        });
    }

    /// Phase names and wall times (ms) of the last sample, when profiling.
    pub fn profile(&self) -> &[(String, f64)] {
        &self.profile
    }

    /// Number of parameters (the flat gradient's length).
    pub fn n_params(&self) -> usize {
        self.n_params
    }

    /// The flat gradient `[n_params]`, tensors in `parameter_shapes` order.
    pub fn grads(&self) -> &GpuBuf<f32> {
        &self.grads
    }

    /// The flat gradient split into tensors (blocking).
    pub fn read_grads(&self) -> Vec<Vec<f32>> {
        let flat = self.gpu.read(&self.grads);
        let mut off = 0;
        self.config
            .parameter_shapes()
            .into_iter()
            .map(|(_, shape)| {
                let len: usize = shape.iter().product();
                off += len;
                flat[off - len..off].to_vec()
            })
            .collect()
    }

    /// Each forward conv's summation order in the last sample (the adapter's choice per
    /// layer, [`lf_nn::ConvPath::Auto`]); the CPU twin takes it to sum in the same order.
    pub fn conv_order(&self) -> lf_sim::cpu::ConvOrder {
        self.forward.transform_convs()
    }

    /// Step `k`'s forward in the last sample as the CPU twin keeps it: x*, F0, both
    /// neighbour lists, `h0` to `h3` and the new state (blocking; for twin tests).
    pub fn trace(&self, k: usize) -> lf_sim::cpu::StepTrace {
        let (gpu, st) = (self.gpu, &self.steps[k]);
        let xyz = |b| self.read_xyz(b);
        lf_sim::cpu::StepTrace {
            x_star: xyz(&st.x_star),
            feat0: gpu.read(&st.feat0),
            ff: st.ff.read_csr(gpu),
            bf: st.bf.read_csr(gpu),
            h: st.h.iter().map(|b| gpu.read(b)).collect(),
            x_new: xyz(&st.x),
            v_new: xyz(&st.v),
        }
    }

    /// The predictions of the last sample, `x1 … xN` (blocking).
    pub fn predictions(&self) -> Vec<Vec<[f32; 3]>> {
        self.steps.iter().map(|st| self.read_xyz(&st.x)).collect()
    }

    fn read_xyz(&self, b: &GpuBuf<[f32; 4]>) -> Vec<[f32; 3]> {
        self.gpu
            .read(b)
            .iter()
            .map(|p| [p[0], p[1], p[2]])
            .collect()
    }

    fn resize(&mut self, n: usize, steps: usize) {
        if self.n == n && self.steps.len() == steps && self.bufs.is_some() {
            return;
        }
        let gpu = self.gpu;
        let cfg = &self.config;
        let mut old = std::mem::take(&mut self.steps).into_iter();
        self.steps = (0..steps)
            .map(|_| Step::new(gpu, cfg, n, old.next()))
            .collect();
        let c0 = cfg.layer_channels[0];
        self.bufs = Some(GradBufs {
            g: (0..steps).map(|_| gpu.zeros("train g", 3 * n)).collect(),
            dx_state: gpu.zeros("train dx state", 3 * n),
            dx_out: gpu.zeros("train dx out", 3 * n),
            dh: self.steps[0]
                .h
                .iter()
                .map(|h| gpu.zeros("train dh", h.len))
                .collect(),
            d_obstacle: gpu.zeros("train d obstacle", c0 * n),
            d_fluid: gpu.zeros("train d fluid", c0 * n),
            df0: gpu.zeros("train dF0", 4 * n),
            gt: (0..steps).map(|_| gpu.zeros("train x gt", n)).collect(),
            loss: (0..steps).map(|_| StepLoss::new(gpu, n)).collect(),
        });
        self.n = n;
    }

    /// Forward and backward of one sample: adds `weight·∂L/∂θ` into [`TrainGraph::grads`]
    /// (overwrites it when `first`) and returns the sample's loss. The unroll has as many
    /// steps as the sample has targets (at least one).
    pub fn accumulate(
        &mut self,
        boundary: &SceneBoundary,
        s: &Sample,
        weight: f32,
        first: bool,
    ) -> Result<SampleLoss, SimError> {
        let n = s.n_fluid();
        let steps = s.steps();
        assert!(n > 0, "a sample without fluid");
        assert!(steps > 0, "a sample without targets");
        assert_eq!(
            s.v0.len(),
            n,
            "sample v0 has {} rows, x0 has {n}",
            s.v0.len()
        );
        for (k, t) in s.targets.iter().enumerate() {
            assert_eq!(
                t.len(),
                n,
                "sample target {k} has {} rows, x0 has {n}",
                t.len()
            );
        }
        self.resize(n, steps);
        let gpu = self.gpu;
        if let Some(l) = &mut self.laps {
            l.times.clear();
            l.since = std::time::Instant::now();
        }
        {
            let st = &self.steps[0];
            gpu.write(&st.x, &vec4s(&s.x0));
            gpu.write(&st.v, &vec4s(&s.v0));
            let b = self.bufs.as_ref().expect("sized");
            for (buf, t) in b.gt.iter().zip(&s.targets) {
                gpu.write(buf, &vec4s(t));
            }
        }
        self.forward(boundary, 0)?;
        for k in 1..steps {
            let mut enc = gpu.encoder();
            let (a, b) = (&self.steps[k - 1], &self.steps[k]);
            enc.copy_buffer_to_buffer(&a.x.buffer, 0, &b.x.buffer, 0, None);
            enc.copy_buffer_to_buffer(&a.v.buffer, 0, &b.v.buffer, 0, None);
            gpu.submit(enc);
            self.forward(boundary, k)?;
        }

        // Every step's loss and its gradient w.r.t. the predicted positions.
        let mut enc = gpu.encoder();
        let step_w = step_weights(steps, self.step_decay);
        let bufs = self.bufs.as_mut().expect("sized");
        for (k, &w_k) in step_w.iter().enumerate() {
            let upstream = step_upstream(w_k) * weight;
            let inp = StepLossInputs {
                pred: &self.steps[k].x,
                gt: &bufs.gt[k],
                row_splits: self.steps[k].ff.row_splits(),
                boundary_row_splits: self.steps[k].bf.row_splits(),
                wall_weight: self.wall_weight,
            };
            bufs.loss[k].record_forward(gpu, &mut enc, &inp);
            bufs.loss[k].record_backward(gpu, &mut enc, &inp, upstream, &bufs.g[k], false);
        }
        // The last step's upstream: ∂L/∂h3 = ∂L/∂x_N / 128 (exact); the unroll's state
        // gradients start at g_N (v_N is unused).
        let last = steps - 1;
        let flat = Block::flat(3 * n, 0);
        let dh_last = bufs.dh.last().expect("layers");
        self.ops.axpy(
            gpu,
            &mut enc,
            &flat,
            1.0 / 128.0,
            &bufs.g[last],
            dh_last,
            false,
        );
        for dst in [&bufs.dx_state, &bufs.dx_out] {
            self.ops
                .axpy(gpu, &mut enc, &flat, 1.0, &bufs.g[last], dst, false);
        }
        gpu.submit(enc);
        self.ops.submitted();
        let per_step: Vec<f32> = bufs.loss.iter().map(|l| l.read_loss(gpu)).collect();
        lap(&mut self.laps, gpu, &mut gpu.encoder(), || "loss".into());

        self.backward(boundary, last, first)?;
        for k in (0..last).rev() {
            self.position_terms(boundary, k + 1);
            let bufs = self.bufs.as_ref().expect("sized");
            let mut enc = gpu.encoder();
            self.ops.unroll(
                gpu,
                &mut enc,
                n,
                self.config.dt,
                &bufs.g[k],
                &bufs.dx_state,
                &bufs.dx_out,
                &bufs.df0,
                bufs.dh.last().expect("layers"),
            );
            gpu.submit(enc);
            self.ops.submitted();
            lap(&mut self.laps, gpu, &mut gpu.encoder(), || {
                format!("unroll to step {}", k + 1)
            });
            self.backward(boundary, k, false)?;
        }
        if let Some(l) = &self.laps {
            self.profile = l.times.clone();
        }
        Ok(SampleLoss {
            loss: combine_steps_loss(&per_step, &step_w),
            per_step,
        })
    }

    /// Records and submits step `k`'s forward (its state buffers hold its input).
    fn forward(&mut self, boundary: &SceneBoundary, k: usize) -> Result<(), SimError> {
        let gpu = self.gpu;
        let n = self.n;
        let radius = self.config.radius();
        let st = &mut self.steps[k];
        let mut enc = gpu.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            st.integrator.record_integrate(&mut pass);
        }
        st.grid.record_build(gpu, &mut enc, &st.x_star, n, radius)?;
        st.ff
            .record_count(gpu, &mut enc, &st.grid, &st.x_star, n, true)?;
        st.bf
            .record_count(gpu, &mut enc, &boundary.grid, &st.x_star, n, true)?;
        gpu.submit(enc);
        read_totals(gpu, &mut [&mut st.ff, &mut st.bf])?;
        let limit = gpu.max_binding_bytes();
        for (what, bytes) in [
            ("the fluid neighbour geometry", 16 * st.ff.total() as u64),
            ("the boundary neighbour geometry", 16 * st.bf.total() as u64),
        ] {
            if bytes > limit {
                return Err(SimError::TooLarge { what, bytes, limit });
            }
        }
        let mut enc = gpu.encoder();
        st.ff.record_fill(gpu, &mut enc, &st.grid, &st.x_star)?;
        st.bf
            .record_fill(gpu, &mut enc, &boundary.grid, &st.x_star)?;
        let gi = GeometryInputs {
            inp_positions: &st.x_star,
            out_positions: &st.x_star,
            n_out: n,
            row_splits: st.ff.row_splits(),
            index: st.ff.index(),
        };
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            st.geometry
                .record(gpu, &mut pass, self.forward.fluid_options(), &gi);
        }
        lap(&mut self.laps, gpu, &mut enc, || {
            format!("step {}: integrate + neighbour search", k + 1)
        });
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
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                self.forward.record(gpu, &mut pass, i, &inputs);
                if i + 1 == count {
                    st.integrator.record_correct(&mut pass);
                }
            }
            lap(&mut self.laps, gpu, &mut enc, || {
                format!("step {}: layer {i}", k + 1)
            });
        }
        gpu.submit(enc);
        Ok(())
    }

    /// Records and submits step `k`'s backward from `dh.last()` (its last-layer upstream);
    /// adds the parameter gradients into the flat gradient (writes them when `first`) and,
    /// for every step after the first (`k > 0`), leaves `∂L/∂F0` in `df0`.
    fn backward(
        &mut self,
        boundary: &SceneBoundary,
        k: usize,
        first: bool,
    ) -> Result<(), SimError> {
        let gpu = self.gpu;
        let n = self.n;
        let st = &self.steps[k];
        let bufs = self.bufs.as_ref().expect("sized");
        let ops = &mut self.ops;
        let grads = &self.grads;
        let mut enc = gpu.encoder();
        let add = |ops: &mut GradOps,
                   enc: &mut wgpu::CommandEncoder,
                   (off, len): (usize, usize),
                   src: &GpuBuf<f32>| {
            ops.axpy(gpu, enc, &Block::flat(len, off), 1.0, src, grads, !first);
        };
        let fluid_lists =
            |features, relu, upstream| fluid_backward(st, n, features, relu, upstream);
        // Layers after the first, last to first: dh_i → dh_{i−1}.
        for (i, l) in self.layers.iter_mut().enumerate().rev() {
            let (cin, cout) = (l.cin, l.cout);
            let (prev, dh, dprev) = (&st.h[i], &bufs.dh[i + 1], &bufs.dh[i]);
            l.conv_bwd.record(
                gpu,
                &mut enc,
                &fluid_lists(MatView::full(prev, cin), true, dh),
            );
            let residual = (cin == cout).then_some(dh);
            ops.relu_mask(
                gpu,
                &mut enc,
                n * cin,
                prev,
                &l.conv_bwd.grad_inp_features,
                residual,
                dprev,
            );
            l.dense_bwd.record(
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
            let [kernel, b, w, wb] = l.slots;
            add(ops, &mut enc, kernel, &l.conv_bwd.grad_kernel);
            add(ops, &mut enc, b, &l.conv_bwd.grad_bias);
            add(ops, &mut enc, w, &l.dense_bwd.grad_weight);
            add(ops, &mut enc, wb, &l.dense_bwd.grad_bias);
            lap(&mut self.laps, gpu, &mut enc, || {
                format!("step {} backward: layer {}", k + 1, i + 1)
            });
        }
        // First layer: h0 = concat(obstacle conv, fluid conv, dense).
        let c0 = self.config.layer_channels[0];
        let w0 = 3 * c0;
        let dh0 = &bufs.dh[0];
        ops.axpy(
            gpu,
            &mut enc,
            &Block::columns(n, w0, 0, c0),
            1.0,
            dh0,
            &bufs.d_obstacle,
            false,
        );
        ops.axpy(
            gpu,
            &mut enc,
            &Block::columns(n, w0, c0, c0),
            1.0,
            dh0,
            &bufs.d_fluid,
            false,
        );
        let (ob, oslots) = &mut self.conv0_obstacle;
        ob.record(
            gpu,
            &mut enc,
            &CConvBackwardInputs {
                inp_positions: &boundary.positions,
                inp_features: MatView::full(&boundary.normals, 3),
                n_in: boundary.n,
                relu: false,
                out_positions: &st.x_star,
                n_out: n,
                row_splits: st.bf.row_splits(),
                index: st.bf.index(),
                n_pairs: st.bf.total() as usize,
                upstream: &bufs.d_obstacle,
                // The normals are constants: no feature gradient.
                grad_features: false,
                geometry: None,
            },
        );
        add(ops, &mut enc, oslots[0], &ob.grad_kernel);
        add(ops, &mut enc, oslots[1], &ob.grad_bias);
        // ∂L/∂F0 = fluid conv's feature gradient + the dense branch's (not for step 1:
        // its F0 depends on the sample's v0 alone, so it skips the conv's transposed fill
        // and takes its kernel gradient from the forward's 4-channel columns).
        let want_df0 = k > 0;
        let (fb, fslots) = &mut self.conv0_fluid;
        fb.record(
            gpu,
            &mut enc,
            &CConvBackwardInputs {
                grad_features: want_df0,
                ..fluid_lists(MatView::full(&st.feat0, 4), false, &bufs.d_fluid)
            },
        );
        add(ops, &mut enc, fslots[0], &fb.grad_kernel);
        add(ops, &mut enc, fslots[1], &fb.grad_bias);
        if want_df0 {
            ops.axpy(
                gpu,
                &mut enc,
                &Block::flat(4 * n, 0),
                1.0,
                &fb.grad_inp_features,
                &bufs.df0,
                false,
            );
        }
        let (db, dslots) = &mut self.dense0_fluid;
        db.record(
            gpu,
            &mut enc,
            &DenseBackwardInputs {
                x: MatView::full(&st.feat0, 4),
                upstream: MatView::slice(dh0, w0, 2 * c0),
                rows: n,
                relu: false,
                grad_x: want_df0.then(|| MatView::full(&bufs.df0, 4)),
                accumulate: true,
            },
        );
        add(ops, &mut enc, dslots[0], &db.grad_weight);
        add(ops, &mut enc, dslots[1], &db.grad_bias);
        lap(&mut self.laps, gpu, &mut enc, || {
            format!("step {} backward: layer 0", k + 1)
        });
        gpu.submit(enc);
        ops.submitted();
        Ok(())
    }

    /// When training through positions, adds step `k`'s (k > 0) `∂L/∂x*_k` through its
    /// convs' geometry into its input state's gradients, right after its backward left
    /// every conv's upstream in `bufs` and its feature backwards the inverted lists:
    /// `x*_k = x_{k−1} + dt·(v*_k + v_{k−1})/2` carries it into `∂L/∂x_{k−1}` whole
    /// (`dx_state`) and into `∂L/∂v_{k−1}` through `dx_out` (`grad_unroll.wgsl`).
    fn position_terms(&mut self, boundary: &SceneBoundary, k: usize) {
        let Some(p) = &mut self.positions else {
            return;
        };
        debug_assert!(k > 0, "step 1's x* depends on the sample alone");
        let gpu = self.gpu;
        let n = self.n;
        let st = &self.steps[k];
        let bufs = self.bufs.as_ref().expect("sized");
        if p.sum.len < 3 * n {
            p.sum = gpu.zeros("train dx* geometry", 3 * n);
        }
        let mut enc = gpu.encoder();
        let fluid = |features, relu, upstream, transposed| PositionGradInputs {
            inp_positions: &st.x_star,
            inp_features: features,
            n_in: n,
            relu,
            out_positions: &st.x_star,
            n_out: n,
            row_splits: st.ff.row_splits(),
            index: st.ff.index(),
            n_pairs: st.ff.total() as usize,
            upstream,
            transposed: Some(transposed),
        };
        // The obstacle conv's feature backward is skipped (constant normals), so this
        // stage inverts its lists itself.
        p.obstacle.record(
            gpu,
            &mut enc,
            &PositionGradInputs {
                inp_positions: &boundary.positions,
                inp_features: MatView::full(&boundary.normals, 3),
                n_in: boundary.n,
                relu: false,
                out_positions: &st.x_star,
                n_out: n,
                row_splits: st.bf.row_splits(),
                index: st.bf.index(),
                n_pairs: st.bf.total() as usize,
                upstream: &bufs.d_obstacle,
                transposed: None,
            },
        );
        p.fluid.record(
            gpu,
            &mut enc,
            &fluid(
                MatView::full(&st.feat0, 4),
                false,
                &bufs.d_fluid,
                &self.conv0_fluid.0.transpose,
            ),
        );
        for (i, (pos, l)) in p.layers.iter_mut().zip(&self.layers).enumerate() {
            pos.record(
                gpu,
                &mut enc,
                &fluid(
                    MatView::full(&st.h[i], l.cin),
                    true,
                    &bufs.dh[i + 1],
                    &l.conv_bwd.transpose,
                ),
            );
        }
        // Σ over the convs (the obstacle's query end, both ends of every fluid conv) of
        // their `[n, 4]` rows' xyz, in that order, then into both state gradients.
        let rows = Block {
            rows: n,
            width: 3,
            src_stride: 4,
            src_off: 0,
            dst_stride: 3,
            dst_off: 0,
        };
        let mut terms = vec![p.obstacle.grad_out_positions.cast::<f32>()];
        for s in std::iter::once(&p.fluid).chain(&p.layers) {
            terms.push(s.grad_inp_positions.cast());
            terms.push(s.grad_out_positions.cast());
        }
        for (j, t) in terms.iter().enumerate() {
            self.ops.axpy(gpu, &mut enc, &rows, 1.0, t, &p.sum, j > 0);
        }
        let flat = Block::flat(3 * n, 0);
        for dst in [&bufs.dx_state, &bufs.dx_out] {
            self.ops.axpy(gpu, &mut enc, &flat, 1.0, &p.sum, dst, true);
        }
        gpu.submit(enc);
        self.ops.submitted();
        lap(&mut self.laps, gpu, &mut gpu.encoder(), || {
            format!("step {} backward: positions", k + 1)
        });
    }

    /// Whether the flat gradient holds only finite values (blocking).
    pub fn grads_finite(&self) -> bool {
        self.gpu.read(&self.grads).iter().all(|g| g.is_finite())
    }
}

/// The backward inputs of a conv over step `st`'s fluid lists.
fn fluid_backward<'a>(
    st: &'a Step,
    n: usize,
    features: MatView<'a>,
    relu: bool,
    upstream: &'a GpuBuf<f32>,
) -> CConvBackwardInputs<'a> {
    CConvBackwardInputs {
        inp_positions: &st.x_star,
        inp_features: features,
        n_in: n,
        relu,
        out_positions: &st.x_star,
        n_out: n,
        row_splits: st.ff.row_splits(),
        index: st.ff.index(),
        n_pairs: st.ff.total() as usize,
        upstream,
        grad_features: true,
        geometry: Some(&st.geometry),
    }
}
