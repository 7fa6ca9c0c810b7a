//! CPU twin of one DMCF step's backward with the geometry frozen (the neighbour lists,
//! lattices and window of the forward; positions enter the network only through them):
//! the gradient of `Σ_i g_i · x'_i` with respect to every parameter and to v*, the
//! velocity in the fluid's input features, which an unrolled loss needs
//! (docs/design/dmcf.md, "Backward"). Built from the layers' backward twins.

use std::collections::BTreeMap;

use lf_nn::{
    CpuView, ascc_backward_cpu, cconv_backward_cpu, dense_grad_input_cpu, dense_grad_params_cpu,
};

use super::cpu::{BOUNDARY, FLUID, Geometry, NetworkTrace, relu};
use super::{
    Dmcf, EXTENTS, INPUT_BRANCH, LATENT, OUT_SCALE, ascc_options, conv_options, hrnet_convs,
};

/// The gradients of one step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepGrads {
    /// Every parameter's gradient, in its tensor's layout.
    pub params: BTreeMap<String, Vec<f32>>,
    /// `∂/∂v*` of each fluid particle.
    pub v_star: Vec<[f32; 3]>,
}

/// `acc += mask(pre) ⊙ g`: a gradient through `relu(pre)` (0 where pre ≤ 0).
fn add_through_relu(acc: &mut [f32], pre: &[f32], g: &[f32]) {
    for ((a, &p), &g) in acc.iter_mut().zip(pre).zip(g) {
        if p > 0.0 {
            *a += g;
        }
    }
}

/// The dense `y = relu?(x)·K + b` backward: its parameters' gradients (stored under
/// `name`) and, where `grad_x` is given, `grad_x += ∂/∂x` (through the ReLU when `relu`).
#[allow(clippy::too_many_arguments)]
fn dense_backward(
    w: &Dmcf,
    params: &mut BTreeMap<String, Vec<f32>>,
    name: &str,
    x: &[f32],
    g: &[f32],
    rows: usize,
    (c_in, c_out): (usize, usize),
    relu: bool,
    grad_x: Option<&mut [f32]>,
) {
    let view = |data| CpuView {
        data,
        stride: 0,
        offset: 0,
    };
    let (xv, gv) = (
        CpuView {
            stride: c_in,
            ..view(x)
        },
        CpuView {
            stride: c_out,
            ..view(g)
        },
    );
    let d = dense_grad_params_cpu(xv, gv, rows, c_in, c_out, relu);
    add(
        params,
        &format!("{name}.kernel"),
        &super::to_keras(&d.weight, c_in, c_out),
    );
    add(params, &format!("{name}.bias"), &d.bias);
    if let Some(gx) = grad_x {
        let k = super::from_keras(w.get(&format!("{name}.kernel")), c_in, c_out);
        dense_grad_input_cpu(xv, gv, rows, &k, c_in, c_out, relu, gx, c_in, 0, true);
    }
}

fn add(params: &mut BTreeMap<String, Vec<f32>>, name: &str, g: &[f32]) {
    match params.get_mut(name) {
        Some(acc) => acc.iter_mut().zip(g).for_each(|(a, g)| *a += g),
        None => {
            params.insert(name.to_string(), g.to_vec());
        }
    }
}

/// The backward of [`super::cpu::network_cpu`] on `geo` (inputs `f_fluid`, `f_bound`,
/// values `t`) for the upstream gradient `g_x_new` on the fluid's new positions
/// (`x' = x* + o/128`).
pub fn backward_step_cpu(
    w: &Dmcf,
    geo: &Geometry,
    (f_fluid, f_bound): (&[f32], &[f32]),
    t: &NetworkTrace,
    g_x_new: &[[f32; 3]],
) -> StepGrads {
    let n = geo.rows(FLUID);
    assert_eq!(g_x_new.len(), n, "one upstream gradient per fluid particle");
    let rows: Vec<usize> = (0..5).map(|s| geo.rows(s)).collect();
    let mut params = BTreeMap::new();
    let sets: Vec<&[[f32; 3]]> = geo.sets.iter().map(Vec::as_slice).collect();

    // x' = x* + o/128 on the fluid rows; the boundary rows of o are dropped.
    let mut g_o = vec![0.0f32; rows[0] * 3];
    for (i, g) in g_x_new.iter().enumerate() {
        for k in 0..3 {
            g_o[3 * i + k] = OUT_SCALE * g[k];
        }
    }
    let u = &t.layers.last().expect("the HRNet's output")[0];
    let opts = ascc_options();
    let csr = geo.list(0, 0, opts.radius(), true);
    let a = ascc_backward_cpu(
        &opts,
        sets[0],
        &relu(u),
        csr,
        w.get("sym_conv0.kernel"),
        &g_o,
    )
    .expect("shapes validated at load");
    add(&mut params, "sym_conv0.kernel", &a.half_kernel);
    let mut g_u = vec![0.0f32; rows[0] * LATENT];
    add_through_relu(&mut g_u, u, &a.features);

    // The HRNet, last layer first: every term sends its output's gradient to its input.
    let mut g_out: Vec<Vec<f32>> = vec![g_u];
    for (i, layer) in hrnet_convs().iter().enumerate().rev() {
        let inputs = &t.layers[i];
        let mut g_in: Vec<Vec<f32>> = inputs.iter().map(|x| vec![0.0; x.len()]).collect();
        for sc in layer {
            let (l, s) = (sc.inp, sc.out);
            let opts = conv_options(sc.c_in, sc.c_out, sc.extent());
            let csr = geo.list(l, s, opts.radius(), false);
            let r = relu(&inputs[l]);
            let name = sc.name();
            let kernel = w.get(&format!("{name}.kernel"));
            let c = cconv_backward_cpu(&opts, sets[l], &r, sets[s], csr, kernel, &g_out[s], true);
            add(&mut params, &format!("{name}.kernel"), &c.kernel);
            add(&mut params, &format!("{name}.bias"), &c.bias);
            add_through_relu(&mut g_in[l], &inputs[l], &c.inp_features);
            if let Some(dn) = sc.dense_name() {
                let dims = (sc.c_in, sc.c_out);
                let gx = Some(g_in[s].as_mut_slice());
                dense_backward(
                    w,
                    &mut params,
                    &dn,
                    &inputs[s],
                    &g_out[s],
                    rows[s],
                    dims,
                    true,
                    gx,
                );
                if inputs[s].len() / rows[s] == sc.c_out {
                    g_in[s].iter_mut().zip(&g_out[s]).for_each(|(a, g)| *a += g);
                }
            }
        }
        g_out = g_in;
    }

    // The input layer: its three branches' channel slices of h0's gradient.
    let c = INPUT_BRANCH;
    let g_h0 = &g_out[0];
    let slice = |k: usize, r: std::ops::Range<usize>| -> Vec<f32> {
        r.flat_map(|i| g_h0[i * 3 * c + k * c..][..c].iter().copied())
            .collect()
    };
    let mut g_ff = vec![0.0f32; n * 4];
    for (name, set, feat, k) in [
        ("fluid_conv", FLUID, f_fluid, 0),
        ("obs_conv", BOUNDARY, f_bound, 1),
    ] {
        let opts = conv_options(4, c, EXTENTS[0]);
        let csr = geo.list(set, 0, opts.radius(), false);
        let kernel = w.get(&format!("{name}.kernel"));
        let g = slice(k, 0..rows[0]);
        let fluid = set == FLUID;
        let cg = cconv_backward_cpu(&opts, sets[set], feat, sets[0], csr, kernel, &g, fluid);
        add(&mut params, &format!("{name}.kernel"), &cg.kernel);
        add(&mut params, &format!("{name}.bias"), &cg.bias);
        if fluid {
            g_ff.iter_mut()
                .zip(&cg.inp_features)
                .for_each(|(a, g)| *a += g);
        }
    }
    let g = slice(2, 0..n);
    dense_backward(
        w,
        &mut params,
        "fluid_dense",
        f_fluid,
        &g,
        n,
        (4, c),
        false,
        Some(&mut g_ff),
    );
    let g = slice(2, n..rows[0]);
    let nb = rows[BOUNDARY];
    dense_backward(
        w,
        &mut params,
        "obs_dense",
        f_bound,
        &g,
        nb,
        (4, c),
        false,
        None,
    );
    StepGrads {
        params,
        v_star: (0..n)
            .map(|i| [g_ff[4 * i + 1], g_ff[4 * i + 2], g_ff[4 * i + 3]])
            .collect(),
    }
}
