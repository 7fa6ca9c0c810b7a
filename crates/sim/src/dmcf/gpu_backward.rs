//! The GPU twin of [`super::backward::backward_step_cpu`] (docs/design/dmcf.md, "Backward",
//! "Backward on the GPU"): one step's backward with the geometry of the forward frozen,
//! recorded with the layers' GPU backward stages on what a [`GpuSimulator`] step leaves
//! in its buffers (the point sets, the lists and their geometry, every layer's
//! pre-activation outputs, the input features, the ASCC's sums). Run it after the step
//! and before the next one, which overwrites them.
//!
//! Stages, one submission, in the twin's order so that every accumulation adds the same
//! terms in the same order (only the layers' inner sums differ): `∂/∂o = g/128` on the
//! fluid rows; the ASCC's backward ([`AsccBackward`]) and ReLU's mask; each HRNet layer,
//! last first, each conv's [`CConvBackward`] (kernel, bias, features, then ReLU's mask
//! added into its input scale's gradient), the same-scale dense's [`DenseBackward`] (its
//! ReLU mask applied and accumulated in place) and the residual; the input layer's
//! branches (channel slices of h0's gradient), the fluid conv with its feature gradient,
//! which the fluid dense adds to (→ ∂/∂v*), the obstacle conv without (with
//! [`GpuBackward::boundary_features`], a differentiable rollout's, with, and the obstacle
//! dense adding to it: ∂/∂n'), the obstacle dense.
//! The element-wise joins run `shaders/grad_axpy.wgsl` and `shaders/grad_relu_mask.wgsl`,
//! the backward's element-wise stages (`lf_nn::chain::GradOps`), shared with CConv's trainer.

use std::collections::BTreeMap;

use lf_gpu::{Gpu, GpuBuf};
use lf_nn::chain::{Block, GradOps};
use lf_nn::{
    AsccBackward, AsccBackwardInputs, CConvBackward, CConvBackwardInputs, DenseBackward,
    DenseBackwardInputs, MatView,
};

use super::backward::StepGrads;
use super::cpu::{BOUNDARY, FLUID};
use super::gpu::{GpuSimulator, List, live};
use super::{
    Dmcf, EXTENTS, HRNET, INPUT_BRANCH, LATENT, OUT_SCALE, ascc_options, conv_options, hrnet_convs,
};
use crate::SimError;

/// One HRNet term's backward: the conv's and, on the same scale, the dense's.
struct Term {
    name: String,
    dense_name: Option<String>,
    inp: usize,
    out: usize,
    c_in: usize,
    c_out: usize,
    conv: CConvBackward,
    dense: Option<DenseBackward>,
}

/// The backward of one [`GpuSimulator`] step, its layers' kernels resident, scratch and
/// results reused from call to call.
pub struct GpuBackward {
    fluid_conv: CConvBackward,
    obs_conv: CConvBackward,
    fluid_dense: DenseBackward,
    obs_dense: DenseBackward,
    hrnet: Vec<Vec<Term>>,
    pub(super) ascc: AsccBackward,
    ops: GradOps,
    /// `∂/∂o`, `[P0, 3]`.
    pub(super) g_o: GpuBuf<f32>,
    /// h0's gradient `[P0, 24]` and each HRNet layer's outputs' (per scale).
    g_h0: GpuBuf<f32>,
    pub(super) g_layers: Vec<Vec<GpuBuf<f32>>>,
    /// A masked feature gradient before it is added in.
    scratch: GpuBuf<f32>,
    /// The fluid and obstacle convs' upstream: h0's gradient's channel slices.
    pub(super) slices: [GpuBuf<f32>; 2],
    /// The fluid rows of the last call.
    n: usize,
    /// Also the gradient of the boundary's features `[1, n']` (the normals'; a
    /// differentiable rollout's, not the trainer's): the obstacle conv's and dense's.
    pub boundary_features: bool,
}

impl GpuBackward {
    pub fn new(gpu: &Gpu, w: &Dmcf) -> Result<Self, SimError> {
        let c = INPUT_BRANCH;
        let conv = |name: &str, c_in, c_out, extent| {
            let k = w.get(&format!("{name}.kernel"));
            CConvBackward::new(gpu, conv_options(c_in, c_out, extent), k)
        };
        let dense = |name: &str, c_in, c_out| {
            let k = super::from_keras(w.get(&format!("{name}.kernel")), c_in, c_out);
            DenseBackward::new(gpu, &k, c_in, c_out)
        };
        let hrnet = hrnet_convs()
            .into_iter()
            .map(|layer| {
                layer
                    .into_iter()
                    .map(|sc| Term {
                        conv: conv(&sc.name(), sc.c_in, sc.c_out, sc.extent()),
                        dense: sc.dense_name().map(|d| dense(&d, sc.c_in, sc.c_out)),
                        name: sc.name(),
                        dense_name: sc.dense_name(),
                        inp: sc.inp,
                        out: sc.out,
                        c_in: sc.c_in,
                        c_out: sc.c_out,
                    })
                    .collect()
            })
            .collect();
        let ascc = AsccBackward::new(gpu, ascc_options(), w.get("sym_conv0.kernel"))
            .map_err(SimError::Ascc)?;
        Ok(Self {
            fluid_conv: conv("fluid_conv", 4, c, EXTENTS[0]),
            obs_conv: conv("obs_conv", 4, c, EXTENTS[0]),
            fluid_dense: dense("fluid_dense", 4, c),
            obs_dense: dense("obs_dense", 4, c),
            hrnet,
            ascc,
            ops: GradOps::new(gpu),
            g_o: gpu.zeros("dmcf.bwd.g_o", 0),
            g_h0: gpu.zeros("dmcf.bwd.g_h0", 0),
            g_layers: HRNET
                .iter()
                .map(|w| w.iter().map(|_| gpu.zeros("dmcf.bwd.g", 0)).collect())
                .collect(),
            scratch: gpu.zeros("dmcf.bwd.scratch", 0),
            slices: [0, 1].map(|_| gpu.zeros("dmcf.bwd.slice", 0)),
            n: 0,
            boundary_features: false,
        })
    }

    /// Replaces the kernels the feature gradients multiply with (after an update).
    pub fn set_weights(&mut self, gpu: &Gpu, w: &Dmcf) -> Result<(), SimError> {
        let kernel = |name: &str| w.get(&format!("{name}.kernel"));
        let c = INPUT_BRANCH;
        self.fluid_conv.set_kernel(gpu, kernel("fluid_conv"));
        self.obs_conv.set_kernel(gpu, kernel("obs_conv"));
        self.fluid_dense
            .set_weight(gpu, &super::from_keras(kernel("fluid_dense"), 4, c));
        self.obs_dense
            .set_weight(gpu, &super::from_keras(kernel("obs_dense"), 4, c));
        for t in self.hrnet.iter_mut().flatten() {
            t.conv.set_kernel(gpu, kernel(&t.name));
            if let (Some(d), Some(n)) = (&mut t.dense, &t.dense_name) {
                d.set_weight(gpu, &super::from_keras(kernel(n), t.c_in, t.c_out));
            }
        }
        self.ascc
            .set_half_kernel(gpu, kernel("sym_conv0"))
            .map_err(SimError::Ascc)
    }

    /// Records and submits the backward of `sim`'s last step for the upstream gradient
    /// `g_x_new` on the fluid's new positions; [`Self::read`] reads the result.
    pub fn run(
        &mut self,
        gpu: &Gpu,
        sim: &GpuSimulator<'_>,
        g_x_new: &[[f32; 3]],
    ) -> Result<(), SimError> {
        let rows = sim.rows;
        let n = rows[FLUID];
        assert_eq!(g_x_new.len(), n, "one upstream gradient per fluid particle");
        assert_eq!(n, sim.points.n(), "a step ran on the current fluid");
        // The backward reads each list's geometry whole; a step that chunked one (it
        // would not fit a storage binding) has none to give.
        if let Some(l) = sim.lists.iter().find(|l| l.n_chunks > 0) {
            let (what, limit) = (
                "a chunked DMCF list's geometry in the backward",
                gpu.max_binding_bytes(),
            );
            let bytes = 16 * l.search.total() as u64;
            return Err(SimError::TooLarge { what, bytes, limit });
        }
        self.n = n;
        let c = INPUT_BRANCH;
        let w0 = 3 * c;
        // x' = x* + o/128 on the fluid rows; the boundary rows of o are dropped.
        let mut g_o = vec![0.0f32; rows[0] * 3];
        for (i, g) in g_x_new.iter().enumerate() {
            for k in 0..3 {
                g_o[3 * i + k] = OUT_SCALE * g[k];
            }
        }
        live(gpu, &mut self.g_o, g_o.len(), "dmcf.bwd.g_o");
        if !g_o.is_empty() {
            gpu.write(&self.g_o, &g_o);
        }
        live(gpu, &mut self.g_h0, rows[0] * w0, "dmcf.bwd.g_h0");
        for (g, w) in self.g_layers.iter_mut().zip(HRNET) {
            for (s, (buf, &c)) in g.iter_mut().zip(w.iter()).enumerate() {
                live(gpu, buf, rows[s] * c, "dmcf.bwd.g");
            }
        }
        // The widest layer input of each scale: 32, 16, 8 channels.
        let widest = (0..3).map(|s| rows[s] * (32 >> s)).max().unwrap_or(0);
        live(gpu, &mut self.scratch, widest, "dmcf.bwd.scratch");
        for s in &mut self.slices {
            live(gpu, s, rows[0] * c, "dmcf.bwd.slice");
        }

        let pt = &sim.points;
        let sets = [&pt.p0, &pt.lattices[0], &pt.lattices[1], &pt.x_star, &pt.b];
        let lists: &[List] = &sim.lists;
        let list_of = |l: usize| {
            let l = &lists[l];
            (
                l.search.row_splits(),
                l.search.index(),
                l.search.total() as usize,
                l.geometry.as_ref().map(|g| &g.0),
            )
        };
        let ops = &mut self.ops;
        ops.submitted();
        let mut enc = gpu.encoder();

        // The ASCC on relu(u), then ReLU's mask: u's gradient.
        let u = &sim.hrnet_out[2][0];
        let (row_splits, index, n_pairs, _) = list_of(sim.ascc_list);
        let a = AsccBackwardInputs {
            positions: sets[0],
            n: rows[0],
            features: MatView::full(u, LATENT),
            relu: true,
            row_splits,
            index,
            n_pairs,
            upstream: &self.g_o,
            sums: sim.ascc.sums(),
            geometry: None,
        };
        self.ascc
            .record(gpu, &mut enc, &a)
            .map_err(SimError::Ascc)?;
        let g_u = &self.g_layers[2][0];
        ops.relu_mask(
            gpu,
            &mut enc,
            rows[0] * LATENT,
            u,
            &self.ascc.grad_features,
            None,
            g_u,
        );

        // The HRNet, last layer first: every term sends its output's gradient to its input.
        let (g_h0, g_layers) = (&self.g_h0, &self.g_layers);
        for (i, layer) in self.hrnet.iter_mut().enumerate().rev() {
            let inputs: Vec<(&GpuBuf<f32>, usize)> = if i == 0 {
                vec![(&sim.h0, w0)]
            } else {
                sim.hrnet_out[i - 1]
                    .iter()
                    .zip(HRNET[i - 1])
                    .map(|(b, &w)| (b, w))
                    .collect()
            };
            let g_in: Vec<&GpuBuf<f32>> = if i == 0 {
                vec![g_h0]
            } else {
                g_layers[i - 1].iter().collect()
            };
            let g_out = &g_layers[i];
            let mut started = vec![false; g_in.len()];
            let sim_layer = &sim.hrnet[i];
            for (t, (conv, _)) in layer.iter_mut().zip(sim_layer) {
                let (l, s) = (t.inp, t.out);
                let (row_splits, index, n_pairs, geometry) = list_of(conv.list);
                let ci = CConvBackwardInputs {
                    inp_positions: sets[l],
                    inp_features: MatView::full(inputs[l].0, t.c_in),
                    n_in: rows[l],
                    relu: true,
                    out_positions: sets[s],
                    n_out: rows[s],
                    row_splits,
                    index,
                    n_pairs,
                    upstream: &g_out[s],
                    grad_features: true,
                    geometry,
                };
                t.conv.record(gpu, &mut enc, &ci);
                let len = rows[l] * t.c_in;
                ops.relu_mask(
                    gpu,
                    &mut enc,
                    len,
                    inputs[l].0,
                    &t.conv.grad_inp_features,
                    None,
                    &self.scratch,
                );
                ops.axpy(
                    gpu,
                    &mut enc,
                    &Block::flat(len, 0),
                    1.0,
                    &self.scratch,
                    g_in[l],
                    started[l],
                );
                started[l] = true;
                if let Some(d) = &mut t.dense {
                    let di = DenseBackwardInputs {
                        x: MatView::full(inputs[s].0, t.c_in),
                        upstream: MatView::full(&g_out[s], t.c_out),
                        rows: rows[s],
                        relu: true,
                        grad_x: Some(MatView::full(g_in[s], t.c_in)),
                        accumulate: started[s],
                    };
                    d.record(gpu, &mut enc, &di);
                    started[s] = true;
                    if inputs[s].1 == t.c_out {
                        let len = rows[s] * t.c_out;
                        ops.axpy(
                            gpu,
                            &mut enc,
                            &Block::flat(len, 0),
                            1.0,
                            &g_out[s],
                            g_in[s],
                            true,
                        );
                    }
                }
            }
            assert!(started.iter().all(|&s| s), "every input scale feeds a term");
        }

        // The input layer: its three branches' channel slices of h0's gradient.
        for (k, slice) in self.slices.iter().enumerate() {
            let b = Block {
                rows: rows[0],
                width: c,
                src_stride: w0,
                src_off: k * c,
                dst_stride: c,
                dst_off: 0,
            };
            ops.axpy(gpu, &mut enc, &b, 1.0, g_h0, slice, false);
        }
        let fluid_list = sim.fluid_conv.list;
        let obs_list = sim.obs_conv.list;
        for (bwd, set, feat, list, slice, fluid) in [
            (
                &mut self.fluid_conv,
                FLUID,
                &pt.f_fluid,
                fluid_list,
                &self.slices[0],
                true,
            ),
            (
                &mut self.obs_conv,
                BOUNDARY,
                &pt.f_bound,
                obs_list,
                &self.slices[1],
                false,
            ),
        ] {
            let (row_splits, index, n_pairs, geometry) = list_of(list);
            let ci = CConvBackwardInputs {
                inp_positions: sets[set],
                inp_features: MatView::full(feat, 4),
                n_in: rows[set],
                relu: false,
                out_positions: sets[0],
                n_out: rows[0],
                row_splits,
                index,
                n_pairs,
                upstream: slice,
                grad_features: fluid || self.boundary_features,
                geometry,
            };
            bwd.record(gpu, &mut enc, &ci);
        }
        let di = DenseBackwardInputs {
            x: MatView::full(&pt.f_fluid, 4),
            upstream: MatView::slice(g_h0, w0, 2 * c),
            rows: n,
            relu: false,
            grad_x: Some(MatView::full(&self.fluid_conv.grad_inp_features, 4)),
            accumulate: true,
        };
        self.fluid_dense.record(gpu, &mut enc, &di);
        let di = DenseBackwardInputs {
            x: MatView::full(&pt.f_bound, 4),
            upstream: MatView::slice(g_h0, w0, w0 * n + 2 * c),
            rows: rows[BOUNDARY],
            relu: false,
            grad_x: self
                .boundary_features
                .then(|| MatView::full(&self.obs_conv.grad_inp_features, 4)),
            accumulate: self.boundary_features,
        };
        self.obs_dense.record(gpu, &mut enc, &di);
        gpu.submit(enc);
        Ok(())
    }

    /// Reads the last call's gradients back (blocking), in the twin's layouts: conv
    /// kernels `[kz, ky, kx, c_in, c_out]`, dense kernels Keras' `[in, out]`.
    pub fn read(&self, gpu: &Gpu) -> StepGrads {
        let mut params = BTreeMap::new();
        let mut conv = |name: &str, b: &CConvBackward| {
            params.insert(format!("{name}.kernel"), gpu.read(&b.grad_kernel));
            params.insert(format!("{name}.bias"), gpu.read(&b.grad_bias));
        };
        conv("fluid_conv", &self.fluid_conv);
        conv("obs_conv", &self.obs_conv);
        for t in self.hrnet.iter().flatten() {
            conv(&t.name, &t.conv);
        }
        let mut dense = |name: &str, d: &DenseBackward| {
            let g = d.read(gpu);
            let (ci, co) = (d.in_features, d.out_features);
            params.insert(format!("{name}.kernel"), super::to_keras(&g.weight, ci, co));
            params.insert(format!("{name}.bias"), g.bias);
        };
        dense("fluid_dense", &self.fluid_dense);
        dense("obs_dense", &self.obs_dense);
        for t in self.hrnet.iter().flatten() {
            if let (Some(d), Some(n)) = (&t.dense, &t.dense_name) {
                dense(n, d);
            }
        }
        let h = self.ascc.opts.half_len();
        let half = gpu.read_range(&self.ascc.grad_half_kernel, 0, h);
        params.insert("sym_conv0.kernel".into(), half);
        let f = if self.n > 0 {
            gpu.read_range(&self.fluid_conv.grad_inp_features, 0, 4 * self.n)
        } else {
            Vec::new()
        };
        StepGrads {
            params,
            v_star: f.chunks(4).map(|f| [f[1], f[2], f[3]]).collect(),
        }
    }

    /// `∂/∂n'` of the last call's kept boundary points (`m'` rows), with
    /// [`Self::boundary_features`] set.
    pub fn read_boundary_features(&self, gpu: &Gpu, m: usize) -> Vec<[f32; 3]> {
        assert!(
            self.boundary_features,
            "the boundary's feature gradient was not asked for"
        );
        if m == 0 {
            return Vec::new();
        }
        let f = gpu.read_range(&self.obs_conv.grad_inp_features, 0, 4 * m);
        f.chunks(4).map(|f| [f[1], f[2], f[3]]).collect()
    }

    /// [`Self::run`], then [`Self::read`].
    pub fn backward_step(
        &mut self,
        gpu: &Gpu,
        sim: &GpuSimulator<'_>,
        g_x_new: &[[f32; 3]],
    ) -> Result<StepGrads, SimError> {
        self.run(gpu, sim, g_x_new)?;
        Ok(self.read(gpu))
    }
}
