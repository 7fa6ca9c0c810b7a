//! CPU twin of the training graph ([`crate::TrainGraph`]): the unroll (the paper's two
//! steps, or N) of the paper's network with its activations kept, the loss, and the
//! backward through every layer and the position arithmetic, built from the layers' CPU
//! twins. Written for clarity, not speed.

use std::collections::BTreeMap;

use crate::loss::{
    LossOptions, combine_steps_loss, counts_from_row_splits, loss_weights_cpu, step_loss_cpu,
    step_loss_grad_cpu, step_upstream, step_weights,
};
use lf_nn::{CpuView, cconv_backward_cpu, dense_grad_input_cpu, dense_grad_params_cpu};
pub use lf_sim::cpu::{
    ConvOrder, StepTrace, forward_step_cpu, forward_step_frozen_cpu, forward_step_ordered_cpu,
};
use lf_sim::{NetworkConfig, Weights, conv_options};

use crate::chain::{relu_mask_cpu, unroll_cpu};
use crate::{Sample, SampleGrads};

fn view(data: &[f32], stride: usize, offset: usize) -> CpuView<'_> {
    CpuView {
        data,
        stride,
        offset,
    }
}

fn relu(h: &[f32]) -> Vec<f32> {
    h.iter().map(|&x| x.max(0.0)).collect()
}

/// `[n, w]` columns `off..off + c` of a row-major `[n, w]` matrix.
fn columns(m: &[f32], w: usize, off: usize, c: usize) -> Vec<f32> {
    m.chunks_exact(w)
        .flat_map(|r| r[off..off + c].iter().copied())
        .collect()
}

/// Backward of one step from `dh3 = ∂L/∂h3 [n, 3]`: adds every parameter's gradient into
/// `grads` (by name) and, with `want_df0` (every step but the first, whose F0 is the
/// sample's own), returns `∂L/∂F0 [n, 4]` (else nothing, and the fluid conv's kernel
/// gradient comes from its forward's columns, as on the GPU).
pub fn backward_step_cpu(
    w: &Weights,
    box_pos: &[[f32; 3]],
    box_normals: &[[f32; 3]],
    t: &StepTrace,
    dh3: &[f32],
    grads: &mut BTreeMap<String, Vec<f32>>,
    want_df0: bool,
) -> Vec<f32> {
    let cfg: &NetworkConfig = &w.config;
    let ch = &cfg.layer_channels;
    let n = t.x_star.len();
    let mut add = |name: String, g: &[f32]| {
        let e = grads.entry(name).or_insert_with(|| vec![0.0; g.len()]);
        e.iter_mut().zip(g).for_each(|(a, b)| *a += b);
    };
    // Layers after the first, last to first: dh_i → dh_{i−1}.
    let mut dh = dh3.to_vec();
    for i in (1..ch.len()).rev() {
        let (cin, cout) = (if i == 1 { 3 * ch[0] } else { ch[i - 1] }, ch[i]);
        let prev = &t.h[i - 1];
        let r = relu(prev);
        let opts = conv_options(cfg, cin, cout);
        let kernel = w.get(&format!("conv{i}.kernel"));
        let g = cconv_backward_cpu(&opts, &t.x_star, &r, &t.x_star, &t.ff, kernel, &dh, true);
        add(format!("conv{i}.kernel"), &g.kernel);
        add(format!("conv{i}.bias"), &g.bias);
        let dense = format!("dense{i}");
        let dp = dense_grad_params_cpu(view(prev, cin, 0), view(&dh, cout, 0), n, cin, cout, true);
        add(format!("{dense}.weight"), &dp.weight);
        add(format!("{dense}.bias"), &dp.bias);
        let residual = (cin == cout).then_some(dh.as_slice());
        let mut d_prev = relu_mask_cpu(prev, &g.inp_features, residual);
        dense_grad_input_cpu(
            view(prev, cin, 0),
            view(&dh, cout, 0),
            n,
            w.get(&format!("{dense}.weight")),
            cin,
            cout,
            true,
            &mut d_prev,
            cin,
            0,
            true,
        );
        dh = d_prev;
    }
    // First layer: h0 = concat(obstacle conv, fluid conv, dense).
    let c0 = ch[0];
    let w0 = 3 * c0;
    let normals: Vec<f32> = box_normals.iter().flatten().copied().collect();
    let g_obstacle = columns(&dh, w0, 0, c0);
    let g_fluid = columns(&dh, w0, c0, c0);
    let go = cconv_backward_cpu(
        &conv_options(cfg, 3, c0),
        box_pos,
        &normals,
        &t.x_star,
        &t.bf,
        w.get("conv0_obstacle.kernel"),
        &g_obstacle,
        false,
    );
    add("conv0_obstacle.kernel".into(), &go.kernel);
    add("conv0_obstacle.bias".into(), &go.bias);
    let gf = cconv_backward_cpu(
        &conv_options(cfg, 4, c0),
        &t.x_star,
        &t.feat0,
        &t.x_star,
        &t.ff,
        w.get("conv0_fluid.kernel"),
        &g_fluid,
        want_df0,
    );
    add("conv0_fluid.kernel".into(), &gf.kernel);
    add("conv0_fluid.bias".into(), &gf.bias);
    let up = view(&dh, w0, 2 * c0);
    let dp = dense_grad_params_cpu(view(&t.feat0, 4, 0), up, n, 4, c0, false);
    add("dense0_fluid.weight".into(), &dp.weight);
    add("dense0_fluid.bias".into(), &dp.bias);
    if !want_df0 {
        return Vec::new();
    }
    let mut df0 = gf.inp_features;
    dense_grad_input_cpu(
        view(&t.feat0, 4, 0),
        up,
        n,
        w.get("dense0_fluid.weight"),
        4,
        c0,
        false,
        &mut df0,
        4,
        0,
        true,
    );
    df0
}

/// Every step's forward trace; with `frozen`, their geometry is frozen's (see
/// [`forward_step_frozen_cpu`]).
pub fn sample_traces_cpu(w: &Weights, s: &Sample, frozen: Option<&[StepTrace]>) -> Vec<StepTrace> {
    sample_traces_ordered_cpu(w, s, frozen, &ConvOrder::default())
}

/// As [`sample_traces_cpu`], each conv summed in `order`'s order.
pub fn sample_traces_ordered_cpu(
    w: &Weights,
    s: &Sample,
    frozen: Option<&[StepTrace]>,
    order: &ConvOrder,
) -> Vec<StepTrace> {
    let (bp, bn) = (&s.box_positions, &s.box_normals);
    let mut traces: Vec<StepTrace> = Vec::new();
    for k in 0..s.steps() {
        let (x, v) = traces
            .last()
            .map_or((&s.x0, &s.v0), |t| (&t.x_new, &t.v_new));
        let t = forward_step_ordered_cpu(w, bp, bn, x, v, frozen.map(|f| &f[k]), order);
        traces.push(t);
    }
    traces
}

/// A step's particle weights from its trace's fluid and boundary lists at x*.
fn particle_weights(t: &StepTrace, wall_weight: f32) -> Vec<f32> {
    loss_weights_cpu(
        &counts_from_row_splits(&t.ff.row_splits),
        &counts_from_row_splits(&t.bf.row_splits),
        wall_weight,
    )
}

/// `L = 128·Σ_k w_k·ℓ_k` of the traces (the paper's `128·(0.5·ℓ1 + 0.5·ℓ2)`), the
/// particles' weights from each step's lists, the steps' from `opts.step_decay`.
pub fn traces_loss_cpu(s: &Sample, traces: &[StepTrace], opts: LossOptions) -> f32 {
    let l: Vec<f32> = traces
        .iter()
        .zip(&s.targets)
        .map(|(t, gt)| step_loss_cpu(&t.x_new, gt, &particle_weights(t, opts.wall_weight)))
        .collect();
    combine_steps_loss(&l, &step_weights(traces.len(), opts.step_decay))
}

/// The sample's loss and gradients on the CPU: the whole graph's twin, its forward in
/// the columns order.
pub fn sample_grads_cpu(w: &Weights, s: &Sample, opts: LossOptions) -> SampleGrads {
    grads_from_traces_cpu(w, s, &sample_traces_cpu(w, s, None), opts)
}

/// The loss and gradients of the sample whose forward steps are `traces` (the backward
/// half of [`sample_grads_cpu`]): the last step's backward, then back through the
/// unroll ([`unroll_cpu`]) and each earlier step's, as the GPU graph.
pub fn grads_from_traces_cpu(
    w: &Weights,
    s: &Sample,
    traces: &[StepTrace],
    opts: LossOptions,
) -> SampleGrads {
    let cfg = &w.config;
    let (bp, bn) = (&s.box_positions, &s.box_normals);
    assert_eq!(traces.len(), s.steps(), "a trace per step");
    let weights: Vec<Vec<f32>> = traces
        .iter()
        .map(|t| particle_weights(t, opts.wall_weight))
        .collect();
    let losses: Vec<f32> = (0..traces.len())
        .map(|k| step_loss_cpu(&traces[k].x_new, &s.targets[k], &weights[k]))
        .collect();
    let flat = |v: Vec<[f32; 3]>| -> Vec<f32> { v.into_iter().flatten().collect() };
    let step_w = step_weights(traces.len(), opts.step_decay);
    let g: Vec<Vec<f32>> = (0..traces.len())
        .map(|k| {
            flat(step_loss_grad_cpu(
                &traces[k].x_new,
                &s.targets[k],
                &weights[k],
                step_upstream(step_w[k]),
            ))
        })
        .collect();
    let mut grads = BTreeMap::new();
    let last = traces.len() - 1;
    let mut dh3: Vec<f32> = g[last].iter().map(|g| g * (1.0 / 128.0)).collect();
    let (mut dx_state, mut dx_out) = (g[last].clone(), g[last].clone());
    let mut df0 = backward_step_cpu(w, bp, bn, &traces[last], &dh3, &mut grads, last > 0);
    for k in (0..last).rev() {
        dh3 = unroll_cpu(&g[k], &mut dx_state, &mut dx_out, &df0, cfg.dt);
        df0 = backward_step_cpu(w, bp, bn, &traces[k], &dh3, &mut grads, k > 0);
    }
    SampleGrads {
        loss: combine_steps_loss(&losses, &step_w),
        preds: traces.iter().map(|t| t.x_new.clone()).collect(),
        grads: cfg
            .parameter_shapes()
            .into_iter()
            .map(|(name, _)| grads.remove(&name).expect("every parameter has a gradient"))
            .collect(),
    }
}
