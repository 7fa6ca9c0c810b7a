//! CPU twin of one network step ([`crate::Simulator::step`]), built from the layers'
//! CPU twins and written for clarity, not speed. The traced forward keeps every
//! activation for the training graph's twin (`lf_train::graph_cpu`).

use lf_grid::{Csr, neighbors_cpu};
use lf_nn::{cconv_forward_cpu, cconv_forward_transform_cpu, dense_cpu};

use crate::Weights;
use crate::conv_options;
use crate::integrate::{correct_cpu, integrate_cpu};

/// The result of one step: new positions and velocities, and the fluid neighbour count
/// of each particle at x* (self excluded).
pub struct StepCpu {
    pub x: Vec<[f32; 3]>,
    pub v: Vec<[f32; 3]>,
    pub n_fluid_neighbors: Vec<u32>,
}

fn relu(h: &[f32]) -> Vec<f32> {
    h.iter().map(|&x| x.max(0.0)).collect()
}

pub fn step_cpu(
    w: &Weights,
    box_pos: &[[f32; 3]],
    box_normals: &[[f32; 3]],
    x: &[[f32; 3]],
    v: &[[f32; 3]],
) -> StepCpu {
    let t = forward_step_cpu(w, box_pos, box_normals, x, v);
    let counts = t.ff.row_splits.windows(2).map(|s| s[1] - s[0]).collect();
    StepCpu {
        x: t.x_new,
        v: t.v_new,
        n_fluid_neighbors: counts,
    }
}

/// One step's forward with what its backward needs.
pub struct StepTrace {
    /// The positions the convolutions and neighbour lists saw (x*, or a frozen x*).
    pub x_star: Vec<[f32; 3]>,
    /// `F0 = [1, v*]`, `[n, 4]`.
    pub feat0: Vec<f32>,
    pub ff: Csr,
    pub bf: Csr,
    /// `h0 [n, 3·C0]`, then every later layer's output; the last is `h3 [n, 3]`.
    pub h: Vec<Vec<f32>>,
    pub x_new: Vec<[f32; 3]>,
    pub v_new: Vec<[f32; 3]>,
}

/// The network's forward for one step, keeping every activation.
pub fn forward_step_cpu(
    w: &Weights,
    box_pos: &[[f32; 3]],
    box_normals: &[[f32; 3]],
    x: &[[f32; 3]],
    v: &[[f32; 3]],
) -> StepTrace {
    forward_step_frozen_cpu(w, box_pos, box_normals, x, v, None)
}

/// The summation order of each conv: the named ones in the transform-then-gather order
/// (as the GPU layer took it, [`crate::NetworkLayers::transform_convs`]), the rest in the
/// columns order (Open3D's, docs/design/cconv.md, "Columns, then GEMM"). The default is
/// columns everywhere.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ConvOrder {
    pub transform: Vec<String>,
}

/// As [`forward_step_cpu`], but with `frozen`, the convolutions see `frozen`'s positions
/// and neighbour lists instead of this step's own x*: the function whose exact derivative
/// the paper's gradient is (none through the geometry), for finite-difference checks.
pub fn forward_step_frozen_cpu(
    w: &Weights,
    box_pos: &[[f32; 3]],
    box_normals: &[[f32; 3]],
    x: &[[f32; 3]],
    v: &[[f32; 3]],
    frozen: Option<&StepTrace>,
) -> StepTrace {
    forward_step_ordered_cpu(w, box_pos, box_normals, x, v, frozen, &ConvOrder::default())
}

/// As [`forward_step_frozen_cpu`], each conv summed in `order`'s order.
pub fn forward_step_ordered_cpu(
    w: &Weights,
    box_pos: &[[f32; 3]],
    box_normals: &[[f32; 3]],
    x: &[[f32; 3]],
    v: &[[f32; 3]],
    frozen: Option<&StepTrace>,
    order: &ConvOrder,
) -> StepTrace {
    let cfg = &w.config;
    let ch = &cfg.layer_channels;
    let n = x.len();
    let (x_moved, v_star) = integrate_cpu(x, v, cfg.dt, cfg.gravity);
    let radius = cfg.radius();
    let (x_star, ff, bf) = match frozen {
        Some(f) => (f.x_star.clone(), f.ff.clone(), f.bf.clone()),
        None => {
            let ff = neighbors_cpu(&x_moved, &x_moved, radius, true);
            let bf = neighbors_cpu(box_pos, &x_moved, radius, true);
            (x_moved.clone(), ff, bf)
        }
    };
    let feat0: Vec<f32> = v_star
        .iter()
        .flat_map(|v| [1.0, v[0], v[1], v[2]])
        .collect();
    let normals: Vec<f32> = box_normals.iter().flatten().copied().collect();
    let conv = |name: &str, cin, cout, inp_pos: &[[f32; 3]], feat: &[f32], csr| {
        let f = if order.transform.iter().any(|t| t == name) {
            cconv_forward_transform_cpu
        } else {
            cconv_forward_cpu
        };
        f(
            &conv_options(cfg, cin, cout),
            inp_pos,
            feat,
            &x_star,
            csr,
            w.get(&format!("{name}.kernel")),
            w.get(&format!("{name}.bias")),
        )
    };
    let dense = |name: &str, cin, cout, feat: &[f32]| {
        dense_cpu(
            feat,
            n,
            w.get(&format!("{name}.weight")),
            w.get(&format!("{name}.bias")),
            cin,
            cout,
            false,
        )
    };
    let c0 = ch[0];
    let obstacle = conv("conv0_obstacle", 3, c0, box_pos, &normals, &bf);
    let fluid = conv("conv0_fluid", 4, c0, &x_star, &feat0, &ff);
    let d0 = dense("dense0_fluid", 4, c0, &feat0);
    let h0: Vec<f32> = (0..n)
        .flat_map(|i| {
            [&obstacle, &fluid, &d0]
                .into_iter()
                .flat_map(move |b| b[i * c0..(i + 1) * c0].iter().copied())
        })
        .collect();
    let mut h = vec![h0];
    let mut cin = 3 * c0;
    for (i, &cout) in ch.iter().enumerate().skip(1) {
        let prev = h.last().expect("h0");
        let r = relu(prev);
        let c = conv(&format!("conv{i}"), cin, cout, &x_star, &r, &ff);
        let d = dense(&format!("dense{i}"), cin, cout, &r);
        let mut next: Vec<f32> = c.iter().zip(&d).map(|(a, b)| a + b).collect();
        if cin == cout {
            next.iter_mut().zip(prev).for_each(|(y, x)| *y += x);
        }
        h.push(next);
        cin = cout;
    }
    let (x_new, v_new) = correct_cpu(x, &x_moved, h.last().expect("h3"), cfg.dt);
    StepTrace {
        x_star,
        feat0,
        ff,
        bf,
        h,
        x_new,
        v_new,
    }
}
