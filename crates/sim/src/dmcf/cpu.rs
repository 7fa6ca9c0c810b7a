//! CPU twin of one DMCF step (docs/design/dmcf.md, "One step"), built from the layers'
//! CPU twins (the CConv, the dense, the ASCC) and written for clarity, not speed. The
//! geometry (point sets and neighbour lists) is found first and the network then runs on
//! it, so the backward and its checks can hold it fixed.

use lf_grid::{Csr, neighbors_by_cells_cpu};
use lf_nn::{ascc_forward_cpu, cconv_forward_cpu, dense_cpu};

use super::{
    DT, Dmcf, EXTENTS, INPUT_BRANCH, LATTICE_SPACINGS, OUT_SCALE, advect_cpu, ascc_options,
    conv_options, hrnet_convs, lattice::lattice_cpu,
};
use crate::learned::ParticleSet;

/// Indices of [`Geometry::sets`] past the three scales: the fluid, the kept boundary.
pub const FLUID: usize = 3;
pub const BOUNDARY: usize = 4;

/// A neighbour list's key: (input set, output set, radius bits, self excluded).
pub type ListKey = (usize, usize, u32, bool);

/// Every list the network reads, in the order its layers first read them: the input
/// layer's two, the HRNet's, then the ASCC's (self excluded).
pub fn list_keys() -> Vec<ListKey> {
    let mut keys: Vec<ListKey> = Vec::new();
    let mut add = |inp, out, extent: f32, ignore| {
        let k = (inp, out, (0.5 * extent).to_bits(), ignore);
        if !keys.contains(&k) {
            keys.push(k);
        }
    };
    add(FLUID, 0, EXTENTS[0], false);
    add(BOUNDARY, 0, EXTENTS[0], false);
    for c in hrnet_convs().iter().flatten() {
        add(c.inp, c.out, c.extent(), false);
    }
    add(0, 0, ascc_options().extent, true);
    keys
}

/// One step's geometry: the point sets P0 = [x*; b'], P1, P2, the fluid x* and the kept
/// boundary b', and every neighbour list among them.
#[derive(Clone, Debug)]
pub struct Geometry {
    pub sets: [Vec<[f32; 3]>; 5],
    pub lists: Vec<(ListKey, Csr)>,
}

impl Geometry {
    pub fn new(x_star: &[[f32; 3]], b: &[[f32; 3]]) -> Self {
        let p0: Vec<[f32; 3]> = x_star.iter().chain(b).copied().collect();
        let p1 = lattice_cpu(&p0, LATTICE_SPACINGS[0]);
        let p2 = lattice_cpu(&p0, LATTICE_SPACINGS[1]);
        let sets = [p0, p1, p2, x_star.to_vec(), b.to_vec()];
        let lists = list_keys()
            .into_iter()
            .map(|k @ (inp, out, r, ignore)| {
                let csr = neighbors_by_cells_cpu(&sets[inp], &sets[out], f32::from_bits(r), ignore);
                (k, csr)
            })
            .collect();
        Self { sets, lists }
    }

    /// The list from set `inp` to set `out` at `radius`.
    pub fn list(&self, inp: usize, out: usize, radius: f32, ignore: bool) -> &Csr {
        let key = (inp, out, radius.to_bits(), ignore);
        let found = self.lists.iter().find(|(k, _)| *k == key);
        &found
            .expect("every list the network reads is in list_keys")
            .1
    }

    pub fn rows(&self, set: usize) -> usize {
        self.sets[set].len()
    }
}

/// The network's values on one geometry.
#[derive(Clone, Debug)]
pub struct NetworkTrace {
    /// Every layer's outputs by scale: `[h0]` (the input layer's 24 channels on P0), then
    /// each HRNet layer's; the last is `[u]`, 32 channels on P0.
    pub layers: Vec<Vec<Vec<f32>>>,
    /// The ASCC's 3 channels on P0.
    pub ascc: Vec<f32>,
}

impl NetworkTrace {
    pub fn h0(&self) -> &[f32] {
        &self.layers[0][0]
    }

    pub fn hrnet(&self) -> &[f32] {
        &self.layers.last().expect("layers")[0]
    }
}

/// One step's forward with its intermediate values (the fixture's `step1.*`).
pub struct StepTrace {
    /// x* and v* after the advection.
    pub x_star: Vec<[f32; 3]>,
    pub v_star: Vec<[f32; 3]>,
    /// Indices of the boundary points inside the fluid's window, in order.
    pub boundary_kept: Vec<u32>,
    pub geometry: Geometry,
    /// The input features `[1, v*]` of the fluid and `[1, n']` of the kept boundary.
    pub f_fluid: Vec<f32>,
    pub f_bound: Vec<f32>,
    pub network: NetworkTrace,
    /// `Δx` of the fluid.
    pub correction: Vec<[f32; 3]>,
    pub x_new: Vec<[f32; 3]>,
    pub v_new: Vec<[f32; 3]>,
}

/// The boundary points in the fluid's bounding box grown by the largest extent (inclusive
/// on every axis), in order.
pub fn boundary_window(x_star: &[[f32; 3]], boundary: &[[f32; 3]]) -> Vec<u32> {
    let grow = EXTENTS[2];
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in x_star {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let (lo, hi) = (lo.map(|l| l - grow), hi.map(|h| h + grow));
    (0..boundary.len() as u32)
        .filter(|&i| (0..3).all(|k| (lo[k]..=hi[k]).contains(&boundary[i as usize][k])))
        .collect()
}

pub(crate) fn relu(h: &[f32]) -> Vec<f32> {
    h.iter().map(|&x| x.max(0.0)).collect()
}

/// `[a | b | c]` row by row, each `w` wide.
fn concat_rows(parts: &[&[f32]], w: usize) -> Vec<f32> {
    let rows = parts[0].len() / w;
    (0..rows)
        .flat_map(|i| {
            parts
                .iter()
                .flat_map(move |p| p[i * w..(i + 1) * w].iter().copied())
        })
        .collect()
}

/// Keras' dense `y = x·K + b` with `K [in, out]`, through the engine's dense twin.
fn dense(w: &Dmcf, name: &str, x: &[f32], rows: usize, c_in: usize, c_out: usize) -> Vec<f32> {
    let kt = super::from_keras(w.get(&format!("{name}.kernel")), c_in, c_out);
    dense_cpu(
        x,
        rows,
        &kt,
        w.get(&format!("{name}.bias")),
        c_in,
        c_out,
        false,
    )
}

/// The network on `geo` with input features `f_fluid [n, 4]` and `f_bound [m', 4]`.
pub fn network_cpu(w: &Dmcf, geo: &Geometry, f_fluid: &[f32], f_bound: &[f32]) -> NetworkTrace {
    network_masked_cpu(w, geo, f_fluid, f_bound, None)
}

/// As [`network_cpu`], with every ReLU's on/off pattern taken from `masks`' values (where
/// given) instead of its own input: the network is then linear in each tensor and in the
/// features, so a difference quotient at any step is its exact derivative there, which is
/// how the backward is checked.
pub fn network_masked_cpu(
    w: &Dmcf,
    geo: &Geometry,
    f_fluid: &[f32],
    f_bound: &[f32],
    masks: Option<&NetworkTrace>,
) -> NetworkTrace {
    let act = |layer: usize, scale: usize, x: &[f32]| -> Vec<f32> {
        match masks {
            None => relu(x),
            Some(m) => {
                let pre = &m.layers[layer][scale];
                x.iter()
                    .zip(pre)
                    .map(|(&x, &p)| if p > 0.0 { x } else { 0.0 })
                    .collect()
            }
        }
    };
    let sets = &geo.sets;
    let conv = |name: &str, inp: usize, out: usize, feat: &[f32], c_in, c_out, extent| {
        let opts = conv_options(c_in, c_out, extent);
        cconv_forward_cpu(
            &opts,
            &sets[inp],
            feat,
            &sets[out],
            geo.list(inp, out, opts.radius(), false),
            w.get(&format!("{name}.kernel")),
            w.get(&format!("{name}.bias")),
        )
    };

    // The input layer on all of P0: fluid conv, obstacle conv, dense (fluid rows above
    // boundary rows).
    let c = INPUT_BRANCH;
    let fluid = conv("fluid_conv", FLUID, 0, f_fluid, 4, c, EXTENTS[0]);
    let obstacle = conv("obs_conv", BOUNDARY, 0, f_bound, 4, c, EXTENTS[0]);
    let mut d = dense(w, "fluid_dense", f_fluid, geo.rows(FLUID), 4, c);
    d.extend(dense(w, "obs_dense", f_bound, geo.rows(BOUNDARY), 4, c));
    let mut layers = vec![vec![concat_rows(&[&fluid, &obstacle, &d], c)]];

    // The HRNet: each output scale sums its input scales' convs in order, the same-scale
    // term with its dense and, where the widths match, the residual.
    for layer in hrnet_convs() {
        let i = layers.len() - 1;
        let h = layers.last().expect("h0");
        let inputs: Vec<Vec<f32>> = h.iter().enumerate().map(|(s, x)| act(i, s, x)).collect();
        let scales = layer.iter().map(|c| c.out + 1).max().unwrap_or(0);
        let mut outputs: Vec<Vec<f32>> = Vec::new();
        for s in 0..scales {
            let mut acc: Option<Vec<f32>> = None;
            for sc in layer.iter().filter(|c| c.out == s) {
                let (l, c_in, c_out) = (sc.inp, sc.c_in, sc.c_out);
                let mut term = conv(&sc.name(), l, s, &inputs[l], c_in, c_out, sc.extent());
                if let Some(dn) = sc.dense_name() {
                    let y = dense(w, &dn, &inputs[l], geo.rows(s), c_in, c_out);
                    term.iter_mut().zip(&y).for_each(|(t, y)| *t += y);
                    if h[s].len() / geo.rows(s) == c_out {
                        term.iter_mut().zip(&h[s]).for_each(|(t, r)| *t += r);
                    }
                }
                acc = Some(match acc {
                    None => term,
                    Some(mut a) => {
                        a.iter_mut().zip(&term).for_each(|(a, t)| *a += t);
                        a
                    }
                });
            }
            outputs.push(acc.expect("every scale has a conv"));
        }
        layers.push(outputs);
    }

    // The antisymmetric conv on P0.
    let opts = ascc_options();
    let u = act(layers.len() - 1, 0, &layers.last().expect("u")[0]);
    let csr = geo.list(0, 0, opts.radius(), true);
    let ascc = ascc_forward_cpu(&opts, &sets[0], &u, csr, w.get("sym_conv0.kernel"))
        .expect("shapes validated at load")
        .output;
    NetworkTrace { layers, ascc }
}

/// The input features: `[1, v*]` per fluid particle, `[1, n']` per kept boundary point.
pub fn input_features(v_star: &[[f32; 3]], normals: &[[f32; 3]]) -> (Vec<f32>, Vec<f32>) {
    let rows = |v: &[[f32; 3]]| v.iter().flat_map(|v| [1.0, v[0], v[1], v[2]]).collect();
    (rows(v_star), rows(normals))
}

/// One step of the published network on `set`, keeping the intermediate values.
pub fn forward_step_cpu(w: &Dmcf, set: ParticleSet<'_>) -> StepTrace {
    let n = set.positions.len();
    let (x_star, v_star) = advect_cpu(set.positions, set.velocities);
    let boundary_kept = boundary_window(&x_star, set.boundary_positions);
    let pick = |v: &[[f32; 3]]| -> Vec<[f32; 3]> {
        boundary_kept.iter().map(|&i| v[i as usize]).collect()
    };
    let geometry = Geometry::new(&x_star, &pick(set.boundary_positions));
    let (f_fluid, f_bound) = input_features(&v_star, &pick(set.boundary_normals));
    let network = network_cpu(w, &geometry, &f_fluid, &f_bound);

    // The fluid rows of the ASCC's output scaled to a position correction.
    let correction: Vec<[f32; 3]> = (0..n)
        .map(|i| std::array::from_fn(|k| OUT_SCALE * network.ascc[3 * i + k]))
        .collect();
    let x_new: Vec<[f32; 3]> = x_star
        .iter()
        .zip(&correction)
        .map(|(x, d)| std::array::from_fn(|k| x[k] + d[k]))
        .collect();
    let v_new = x_new
        .iter()
        .zip(set.positions)
        .map(|(x1, x0)| std::array::from_fn(|k| (x1[k] - x0[k]) / DT))
        .collect();
    StepTrace {
        x_star,
        v_star,
        boundary_kept,
        geometry,
        f_fluid,
        f_bound,
        network,
        correction,
        x_new,
        v_new,
    }
}
