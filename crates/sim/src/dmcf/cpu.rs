//! CPU twin of one DMCF step (docs/design/dmcf.md, "One step"), built from the layers'
//! CPU twins (the CConv, the dense, the ASCC) and written for clarity, not speed.

use lf_gpu::{Gpu, GpuBuf};
use lf_grid::{Csr, neighbors_by_cells_cpu};
use lf_nn::{ascc_forward_cpu, cconv_forward_cpu, dense_cpu};

use super::{
    Dmcf, EXTENTS, INPUT_BRANCH, LATTICE_SPACINGS, OUT_SCALE, ScaleConv, advect_cpu, ascc_options,
    conv_options, hrnet_convs, lattice::lattice_cpu,
};
use crate::SimError;
use crate::learned::{ParticleSet, Simulate};

/// One step's forward with its intermediate values (the fixture's `step1.*`).
pub struct StepTrace {
    /// x* and v* after the advection.
    pub x_star: Vec<[f32; 3]>,
    pub v_star: Vec<[f32; 3]>,
    /// Indices of the boundary points inside the fluid's window, in order.
    pub boundary_kept: Vec<u32>,
    /// The point sets P0 = [x*; b'], P1, P2.
    pub sets: [Vec<[f32; 3]>; 3],
    /// The input layer's 24 channels on P0.
    pub h0: Vec<f32>,
    /// The HRNet's 32 channels on P0.
    pub hrnet: Vec<f32>,
    /// The ASCC's 3 channels on P0.
    pub ascc: Vec<f32>,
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

fn relu(h: &[f32]) -> Vec<f32> {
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
    let k = w.get(&format!("{name}.kernel"));
    let kt: Vec<f32> = (0..c_out)
        .flat_map(|o| (0..c_in).map(move |i| k[i * c_out + o]))
        .collect();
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

/// The neighbour lists a step's convs read, one per (inputs, outputs, radius), found once.
struct Lists {
    cache: Vec<((usize, usize, u32, bool), Csr)>,
}

impl Lists {
    fn get(
        &mut self,
        sets: &[&[[f32; 3]]],
        inp: usize,
        out: usize,
        radius: f32,
        ignore: bool,
    ) -> &Csr {
        let key = (inp, out, radius.to_bits(), ignore);
        if let Some(i) = self.cache.iter().position(|(k, _)| *k == key) {
            return &self.cache[i].1;
        }
        let csr = neighbors_by_cells_cpu(sets[inp], sets[out], radius, ignore);
        self.cache.push((key, csr));
        &self.cache.last().expect("pushed").1
    }
}

/// One step of the published network on `set`, keeping the intermediate values.
pub fn forward_step_cpu(w: &Dmcf, set: ParticleSet<'_>) -> StepTrace {
    let n = set.positions.len();
    let (x_star, v_star) = advect_cpu(set.positions, set.velocities);
    let boundary_kept = boundary_window(&x_star, set.boundary_positions);
    let b: Vec<[f32; 3]> = boundary_kept
        .iter()
        .map(|&i| set.boundary_positions[i as usize])
        .collect();
    let normals: Vec<[f32; 3]> = boundary_kept
        .iter()
        .map(|&i| set.boundary_normals[i as usize])
        .collect();
    let p0: Vec<[f32; 3]> = x_star.iter().chain(&b).copied().collect();
    let p1 = lattice_cpu(&p0, LATTICE_SPACINGS[0]);
    let p2 = lattice_cpu(&p0, LATTICE_SPACINGS[1]);
    let rows = [p0.len(), p1.len(), p2.len()];

    // Set indices of `Lists`: 0..3 the scales, 3 the fluid, 4 the kept boundary.
    const FLUID: usize = 3;
    const BOUNDARY: usize = 4;
    let sets: [&[[f32; 3]]; 5] = [&p0, &p1, &p2, &x_star, &b];
    let mut lists = Lists { cache: Vec::new() };
    let mut conv = |name: &str, inp: usize, out: usize, feat: &[f32], c_in, c_out, extent| {
        let opts = conv_options(c_in, c_out, extent);
        let csr = lists.get(&sets, inp, out, opts.radius(), false);
        cconv_forward_cpu(
            &opts,
            sets[inp],
            feat,
            sets[out],
            csr,
            w.get(&format!("{name}.kernel")),
            w.get(&format!("{name}.bias")),
        )
    };

    // The input layer on all of P0: fluid conv, obstacle conv, dense (fluid rows above
    // boundary rows).
    let f_fluid: Vec<f32> = v_star
        .iter()
        .flat_map(|v| [1.0, v[0], v[1], v[2]])
        .collect();
    let f_bound: Vec<f32> = normals
        .iter()
        .flat_map(|n| [1.0, n[0], n[1], n[2]])
        .collect();
    let c = INPUT_BRANCH;
    let fluid = conv("fluid_conv", FLUID, 0, &f_fluid, 4, c, EXTENTS[0]);
    let obstacle = conv("obs_conv", BOUNDARY, 0, &f_bound, 4, c, EXTENTS[0]);
    let mut d = dense(w, "fluid_dense", &f_fluid, n, 4, c);
    d.extend(dense(w, "obs_dense", &f_bound, b.len(), 4, c));
    let h0 = concat_rows(&[&fluid, &obstacle, &d], c);

    // The HRNet: each output scale sums its input scales' convs in order, the same-scale
    // term with its dense and, where the widths match, the residual.
    let mut h: Vec<Vec<f32>> = vec![h0.clone()];
    for layer in hrnet_convs() {
        let inputs: Vec<Vec<f32>> = h.iter().map(|x| relu(x)).collect();
        let widths: Vec<usize> = (0..h.len()).map(|l| h[l].len() / rows[l]).collect();
        let mut outputs: Vec<Vec<f32>> = Vec::new();
        for s in 0..layer.iter().map(|c| c.out + 1).max().unwrap_or(0) {
            let mut acc: Option<Vec<f32>> = None;
            for sc in layer.iter().filter(|c| c.out == s) {
                let ScaleConv {
                    inp, c_in, c_out, ..
                } = *sc;
                let mut term = conv(&sc.name(), inp, s, &inputs[inp], c_in, c_out, sc.extent());
                if let Some(dn) = sc.dense_name() {
                    let y = dense(w, &dn, &inputs[inp], rows[s], c_in, c_out);
                    term.iter_mut().zip(&y).for_each(|(t, y)| *t += y);
                    if widths[s] == c_out {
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
        h = outputs;
    }
    let hrnet = h.swap_remove(0);

    // The antisymmetric conv on P0, then the fluid rows scaled to a position correction.
    let opts = ascc_options();
    let csr = lists.get(&sets, 0, 0, opts.radius(), true).clone();
    let ascc = ascc_forward_cpu(&opts, &p0, &relu(&hrnet), &csr, w.get("sym_conv0.kernel"))
        .expect("shapes validated at load")
        .output;
    let correction: Vec<[f32; 3]> = (0..n)
        .map(|i| std::array::from_fn(|k| OUT_SCALE * ascc[3 * i + k]))
        .collect();
    let x_new: Vec<[f32; 3]> = x_star
        .iter()
        .zip(&correction)
        .map(|(x, d)| std::array::from_fn(|k| x[k] + d[k]))
        .collect();
    let v_new = x_new
        .iter()
        .zip(set.positions)
        .map(|(x1, x0)| std::array::from_fn(|k| (x1[k] - x0[k]) / super::DT))
        .collect();
    StepTrace {
        x_star,
        v_star,
        boundary_kept,
        sets: [p0, p1, p2],
        h0,
        hrnet,
        ascc,
        correction,
        x_new,
        v_new,
    }
}

/// DMCF stepped by its CPU twin, its fluid mirrored into a GPU buffer for callers that
/// read positions there: the network runs until its GPU stages exist.
pub struct CpuSimulator<'g> {
    gpu: &'g Gpu,
    weights: Dmcf,
    boundary_positions: Vec<[f32; 3]>,
    boundary_normals: Vec<[f32; 3]>,
    x: Vec<[f32; 3]>,
    v: Vec<[f32; 3]>,
    positions: GpuBuf<[f32; 4]>,
}

impl<'g> CpuSimulator<'g> {
    pub fn new(gpu: &'g Gpu, weights: Dmcf, set: ParticleSet<'_>) -> Self {
        let mut s = Self {
            gpu,
            weights,
            boundary_positions: set.boundary_positions.to_vec(),
            boundary_normals: set.boundary_normals.to_vec(),
            x: Vec::new(),
            v: Vec::new(),
            positions: gpu.zeros("dmcf positions", 0),
        };
        s.set_fluid(set.positions, set.velocities);
        s
    }

    fn upload(&mut self) {
        let rows: Vec<[f32; 4]> = self.x.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect();
        self.positions = self.gpu.upload("dmcf positions", &rows);
    }
}

impl Simulate for CpuSimulator<'_> {
    fn step(&mut self) -> Result<(), SimError> {
        if !self.x.is_empty() {
            let t = forward_step_cpu(
                &self.weights,
                ParticleSet {
                    boundary_positions: &self.boundary_positions,
                    boundary_normals: &self.boundary_normals,
                    positions: &self.x,
                    velocities: &self.v,
                },
            );
            (self.x, self.v) = (t.x_new, t.v_new);
            self.upload();
        }
        Ok(())
    }

    fn set_fluid(&mut self, positions: &[[f32; 3]], velocities: &[[f32; 3]]) {
        self.x = positions.to_vec();
        self.v = velocities.to_vec();
        self.upload();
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
