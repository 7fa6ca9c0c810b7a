//! The position gradients of one [`GpuSimulator`] step's convs (docs/design/dmcf.md,
//! "Differentiable rollouts"), after its [`GpuBackward`] (with the geometry of the forward
//! frozen, the backward's upstream gradients of every layer): a `CConvPositionGrad` per
//! ordinary conv and two for the ASCC (its conv with upstream `∂/∂o`, its sums' with
//! `f_i ⊗ g_i`, the backward's `g_sums`), each reading the step's point sets, lists and
//! features as the forward did. Read back and summed per point set on the host in the
//! CPU twin's order (`lf_train::diff::DmcfStepCpu`): the ASCC's two, then the HRNet's
//! terms last layer first, then the input layer's fluid and obstacle convs.

use lf_gpu::{Gpu, GpuBuf};
use lf_nn::{CConvPositionGrad, MatView, PositionGradInputs, ascc_assemble_cpu};

use super::cpu::{BOUNDARY, FLUID};
use super::gpu::{GpuSimulator, List};
use super::gpu_backward::GpuBackward;
use super::{Dmcf, EXTENTS, HRNET, INPUT_BRANCH, LATENT, ascc_options, conv_options, hrnet_convs};
use crate::SimError;

/// `∂L/∂` the positions of P0, P1, P2, x* and b' (in `lf_sim::dmcf::cpu`'s set order).
pub type SetGrads = [Vec<[f32; 3]>; 5];

/// The position-gradient stages of every conv, kernels resident.
pub struct GpuPositionGrads {
    fluid_conv: CConvPositionGrad,
    obs_conv: CConvPositionGrad,
    /// Per HRNet layer, per term (in `hrnet_convs` order).
    hrnet: Vec<Vec<CConvPositionGrad>>,
    ascc_conv: CConvPositionGrad,
    ascc_sums: CConvPositionGrad,
}

impl GpuPositionGrads {
    pub fn new(gpu: &Gpu, w: &Dmcf) -> Result<Self, SimError> {
        let conv = |name: &str, c_in, c_out, extent| {
            let k = w.get(&format!("{name}.kernel"));
            CConvPositionGrad::new(gpu, conv_options(c_in, c_out, extent), k)
        };
        let c = INPUT_BRANCH;
        let hrnet = hrnet_convs()
            .into_iter()
            .map(|layer| {
                layer
                    .into_iter()
                    .map(|sc| conv(&sc.name(), sc.c_in, sc.c_out, sc.extent()))
                    .collect()
            })
            .collect();
        let opts = ascc_options();
        let full = ascc_assemble_cpu(&opts, w.get("sym_conv0.kernel")).map_err(SimError::Ascc)?;
        Ok(Self {
            fluid_conv: conv("fluid_conv", 4, c, EXTENTS[0]),
            obs_conv: conv("obs_conv", 4, c, EXTENTS[0]),
            hrnet,
            ascc_conv: CConvPositionGrad::new(gpu, opts.conv_options(), &full),
            ascc_sums: CConvPositionGrad::new(gpu, opts.sums_options(), &full),
        })
    }

    /// Replaces the kernels (after an update).
    pub fn set_weights(&mut self, gpu: &Gpu, w: &Dmcf) -> Result<(), SimError> {
        let kernel = |name: &str| w.get(&format!("{name}.kernel"));
        self.fluid_conv.set_kernel(gpu, kernel("fluid_conv"));
        self.obs_conv.set_kernel(gpu, kernel("obs_conv"));
        for (stage, sc) in self
            .hrnet
            .iter_mut()
            .flatten()
            .zip(hrnet_convs().iter().flatten())
        {
            stage.set_kernel(gpu, kernel(&sc.name()));
        }
        let full =
            ascc_assemble_cpu(&ascc_options(), kernel("sym_conv0")).map_err(SimError::Ascc)?;
        self.ascc_conv.set_kernel(gpu, &full);
        self.ascc_sums.set_kernel(gpu, &full);
        Ok(())
    }

    /// Records, submits and reads back the position gradients of `sim`'s last step for
    /// the upstream gradients `bwd` left (run `bwd.run` on that step first, with no step
    /// in between); `without_sums` leaves the ASCC's sums' term out (a test's dropped
    /// term).
    pub fn run(
        &mut self,
        gpu: &Gpu,
        sim: &GpuSimulator<'_>,
        bwd: &GpuBackward,
        without_sums: bool,
    ) -> SetGrads {
        let rows = sim.rows;
        let pt = &sim.points;
        let sets = [&pt.p0, &pt.lattices[0], &pt.lattices[1], &pt.x_star, &pt.b];
        let lists: &[List] = &sim.lists;
        let inputs = |l: usize, inp, out, feat, relu, up| {
            position_inputs(&sets, &rows, &lists[l], (inp, out), feat, relu, up)
        };
        let mut enc = gpu.encoder();
        // Every stage owns its result buffers, so one submission holds them all; they are
        // read back below in the same order.
        let u = MatView::full(&sim.hrnet_out[2][0], LATENT);
        let i = inputs(sim.ascc_list, 0, 0, u, true, &bwd.g_o);
        self.ascc_conv.record(gpu, &mut enc, &i);
        if !without_sums {
            let ones = MatView::full(&bwd.ascc.ones, 1);
            let i = inputs(sim.ascc_list, 0, 0, ones, false, &bwd.ascc.g_sums);
            self.ascc_sums.record(gpu, &mut enc, &i);
        }
        let terms = hrnet_convs();
        for (li, layer) in self.hrnet.iter_mut().enumerate().rev() {
            let feats: Vec<(&GpuBuf<f32>, usize)> = if li == 0 {
                vec![(&sim.h0, 3 * INPUT_BRANCH)]
            } else {
                let widths = HRNET[li - 1].iter();
                sim.hrnet_out[li - 1]
                    .iter()
                    .zip(widths)
                    .map(|(b, &w)| (b, w))
                    .collect()
            };
            for ((stage, (conv, _)), sc) in layer.iter_mut().zip(&sim.hrnet[li]).zip(&terms[li]) {
                let (l, s) = (sc.inp, sc.out);
                let feat = MatView::full(feats[l].0, feats[l].1);
                let i = inputs(conv.list, l, s, feat, true, &bwd.g_layers[li][s]);
                stage.record(gpu, &mut enc, &i);
            }
        }
        let first = [
            (
                &mut self.fluid_conv,
                FLUID,
                &pt.f_fluid,
                sim.fluid_conv.list,
                &bwd.slices[0],
            ),
            (
                &mut self.obs_conv,
                BOUNDARY,
                &pt.f_bound,
                sim.obs_conv.list,
                &bwd.slices[1],
            ),
        ];
        for (stage, set, feat, list, slice) in first {
            let i = inputs(list, set, 0, MatView::full(feat, 4), false, slice);
            stage.record(gpu, &mut enc, &i);
        }
        gpu.submit(enc);

        let mut grads: SetGrads = rows.map(|r| vec![[0.0f32; 3]; r]);
        let mut add = |stage: &CConvPositionGrad, inp: usize, out: usize| {
            let g = stage.read(gpu, rows[inp], rows[out]);
            add3(&mut grads[inp], &g.inp_positions);
            add3(&mut grads[out], &g.out_positions);
        };
        add(&self.ascc_conv, 0, 0);
        if !without_sums {
            add(&self.ascc_sums, 0, 0);
        }
        for (layer, sc) in self.hrnet.iter().zip(&terms).rev() {
            for (stage, sc) in layer.iter().zip(sc) {
                add(stage, sc.inp, sc.out);
            }
        }
        add(&self.fluid_conv, FLUID, 0);
        add(&self.obs_conv, BOUNDARY, 0);
        grads
    }
}

/// What conv `l` from set `inp` to set `out` read in the forward, with upstream `up`.
fn position_inputs<'a>(
    sets: &[&'a GpuBuf<[f32; 4]>; 5],
    rows: &[usize; 5],
    l: &'a List,
    (inp, out): (usize, usize),
    feat: MatView<'a>,
    relu: bool,
    up: &'a GpuBuf<f32>,
) -> PositionGradInputs<'a> {
    PositionGradInputs {
        inp_positions: sets[inp],
        inp_features: feat,
        n_in: rows[inp],
        relu,
        out_positions: sets[out],
        n_out: rows[out],
        row_splits: l.search.row_splits(),
        index: l.search.index(),
        n_pairs: l.search.total() as usize,
        upstream: up,
        transposed: None,
    }
}

fn add3(acc: &mut [[f32; 3]], g: &[[f32; 3]]) {
    for (a, g) in acc.iter_mut().zip(g) {
        for k in 0..3 {
            a[k] += g[k];
        }
    }
}
