//! DMCF (Prantl et al. 2022), the published `Liquid3d` network: an input layer of two
//! CConvs and a dense branch on every point (fluid and boundary), a three-layer HRNet over
//! the points and two coarse lattices built from them, and an antisymmetric CConv (ASCC)
//! whose pairwise corrections cancel, so the network itself cannot create momentum
//! (docs/design/dmcf.md). The ordinary convs are the engine's CConv with DMCF's settings.

pub mod backward;
pub mod cpu;
pub mod gpu;
pub mod gpu_backward;
pub mod gpu_positions;
pub mod lattice;
pub mod points;

use std::collections::BTreeMap;
use std::path::Path;

use lf_nn::{AsccOptions, CConvOptions};

use crate::learned::{ARCHITECTURE_FIELD, Network, ParticleSet, Simulate};
use crate::{CONFIG_KEY, SimError, WeightsError};

/// The architecture name model files give DMCF's network.
pub const DMCF: &str = "dmcf";

/// Seconds per step (`timestep`).
pub const DT: f32 = 0.02;
/// Gravity, m/s²: the engine's one value.
pub const GRAVITY: [f32; 3] = crate::reference::GRAVITY;
/// Filter extents (diameters) of scales 0, 1, 2: `2·particle_radii`.
pub const EXTENTS: [f32; 3] = [0.2, 0.4, 0.8];
/// Lattice spacings of the coarse point sets P1 and P2: `voxel_size · stride`.
pub const LATTICE_SPACINGS: [f32; 2] = [0.05, 0.1];
/// Hysteresis of the lattice, in lattice units.
pub const HYSTERESIS: f32 = 0.1;
/// The ASCC's output is a position correction in units of 1/128 m.
pub const OUT_SCALE: f32 = 0.0078125;
/// The particle radius of the data the network was trained on (the CConv paper's), m.
pub const PARTICLE_RADIUS: f32 = 0.025;

/// Channels of the input layer's three branches (fluid conv, obstacle conv, dense).
pub const INPUT_BRANCH: usize = 8;
/// Output channels per scale of each HRNet layer; the input layer's 24 channels feed the first.
pub const HRNET: [&[usize]; 3] = [&[16, 8, 4], &[32, 16, 8], &[32]];
/// Channels of the HRNet's output, the ASCC's input.
pub const LATENT: usize = 32;

/// One ordinary conv of an HRNet layer: `conv{layer}{out}0_{inp}` from scale `inp` to `out`.
#[derive(Clone, Debug, PartialEq)]
pub struct ScaleConv {
    pub layer: usize,
    pub inp: usize,
    pub out: usize,
    pub c_in: usize,
    pub c_out: usize,
}

impl ScaleConv {
    pub fn name(&self) -> String {
        format!("conv{}{}0_{}", self.layer, self.out, self.inp)
    }

    /// The dense of the same scale, present only when `inp == out`.
    pub fn dense_name(&self) -> Option<String> {
        (self.inp == self.out).then(|| format!("dense{}{}0_{}", self.layer, self.out, self.out))
    }

    /// The coarser scale's filter: features move between scales only through convs.
    pub fn extent(&self) -> f32 {
        EXTENTS[self.inp.max(self.out)]
    }
}

/// The HRNet's convs, layer by layer, each layer's by output scale then input scale (the
/// order the spec sums them in).
pub fn hrnet_convs() -> Vec<Vec<ScaleConv>> {
    let mut inputs: &[usize] = &[3 * INPUT_BRANCH];
    let mut layers = Vec::new();
    for (i, outputs) in HRNET.iter().enumerate() {
        let mut convs = Vec::new();
        for (s, &c_out) in outputs.iter().enumerate() {
            for (l, &c_in) in inputs.iter().enumerate() {
                convs.push(ScaleConv {
                    layer: i + 1,
                    inp: l,
                    out: s,
                    c_in,
                    c_out,
                });
            }
        }
        layers.push(convs);
        inputs = outputs;
    }
    layers
}

/// DMCF's ordinary CConv: kernel 4³, volume-preserving map, linear, aligned corners,
/// poly6 window, no normalisation, bias, and the query point itself a neighbour.
pub fn conv_options(c_in: usize, c_out: usize, extent: f32) -> CConvOptions {
    CConvOptions {
        ignore_query_points: false,
        extent,
        ..CConvOptions::dlf(c_in, c_out)
    }
}

/// The ASCC of `Liquid3d`: kernel 6³ halved on the gravity axis, extent 0.2, 32 → 3.
pub fn ascc_options() -> AsccOptions {
    AsccOptions::dmcf(LATENT, 3)
}

/// Every tensor of the published checkpoint, with its shape (docs/design/dmcf.md,
/// "Weights"): conv kernels `[kz, ky, kx, c_in, c_out]`, dense kernels `[in, out]`.
pub fn parameter_shapes() -> Vec<(String, Vec<usize>)> {
    let mut v = Vec::new();
    let mut conv = |name: String, c_in: usize, c_out: usize| {
        v.push((format!("{name}.kernel"), vec![4, 4, 4, c_in, c_out]));
        v.push((format!("{name}.bias"), vec![c_out]));
    };
    conv("fluid_conv".into(), 4, INPUT_BRANCH);
    conv("obs_conv".into(), 4, INPUT_BRANCH);
    for c in hrnet_convs().iter().flatten() {
        conv(c.name(), c.c_in, c.c_out);
    }
    let mut dense = |name: String, c_in: usize, c_out: usize| {
        v.push((format!("{name}.kernel"), vec![c_in, c_out]));
        v.push((format!("{name}.bias"), vec![c_out]));
    };
    dense("fluid_dense".into(), 4, INPUT_BRANCH);
    dense("obs_dense".into(), 4, INPUT_BRANCH);
    for c in hrnet_convs().iter().flatten() {
        if let Some(name) = c.dense_name() {
            dense(name, c.c_in, c.c_out);
        }
    }
    let half = ascc_options().half_shape();
    v.push(("sym_conv0.kernel".into(), half.to_vec()));
    v
}

/// The published network's weights, validated against [`parameter_shapes`].
#[derive(Clone, Debug, PartialEq)]
pub struct Dmcf {
    pub tensors: BTreeMap<String, Vec<f32>>,
}

impl Dmcf {
    /// Reads and validates a DMCF model file (`path` names it in errors).
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, WeightsError> {
        let tensors = crate::weights::read_tensors(bytes, path, parameter_shapes())?;
        Ok(Self { tensors })
    }

    /// The model file: every tensor of [`parameter_shapes`] and DMCF's [`metadata`].
    pub fn to_bytes(&self) -> Vec<u8> {
        crate::weights::write_tensors(&parameter_shapes(), |n| self.get(n), metadata())
    }

    pub fn get(&self, name: &str) -> &[f32] {
        self.tensors
            .get(name)
            .unwrap_or_else(|| panic!("DMCF weights have no tensor `{name}`"))
    }
}

/// The settings a DMCF model file's metadata holds (the spec's constants; the network's
/// shape is fixed).
pub fn config_json() -> serde_json::Value {
    // Each f32 as its shortest decimal (0.02, not 0.0199999995…), which reads back to it.
    let d = |x: f32| -> f64 { x.to_string().parse().expect("a float's display parses") };
    serde_json::json!({
        ARCHITECTURE_FIELD: DMCF,
        "network": "Liquid3d",
        "dt": d(DT),
        "gravity": GRAVITY.map(d),
        "particle_radius": d(PARTICLE_RADIUS),
        "extents": EXTENTS.map(d),
        "lattice_spacings": LATTICE_SPACINGS.map(d),
        "hysteresis": d(HYSTERESIS),
        "out_scale": d(OUT_SCALE),
    })
}

/// The metadata a DMCF model file carries (one entry, as every model file).
pub fn metadata() -> std::collections::HashMap<String, String> {
    std::collections::HashMap::from([(CONFIG_KEY.to_string(), config_json().to_string())])
}

/// The loader [`crate::Architectures::builtin`] registers for [`DMCF`].
pub(crate) fn load(bytes: &[u8], path: &Path) -> Result<Box<dyn Network>, WeightsError> {
    Ok(Box::new(Dmcf::from_bytes(bytes, path)?))
}

/// Keras' dense kernel `[in, out]` as the engine's `[out, in]` (the dense layers' and their
/// twins' layout).
pub(crate) fn from_keras(k: &[f32], c_in: usize, c_out: usize) -> Vec<f32> {
    (0..c_out)
        .flat_map(|o| (0..c_in).map(move |i| k[i * c_out + o]))
        .collect()
}

/// The engine's `[out, in]` (a dense gradient) in Keras' `[in, out]`.
pub(crate) fn to_keras(w: &[f32], c_in: usize, c_out: usize) -> Vec<f32> {
    (0..c_in)
        .flat_map(|i| (0..c_out).map(move |o| w[o * c_in + i]))
        .collect()
}

/// Symplectic Euler, DMCF's advection: `v* = v + fl(dt·g)`, `x* = x + fl(dt·v*)`.
pub fn advect_cpu(x: &[[f32; 3]], v: &[[f32; 3]]) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let dv = GRAVITY.map(|g| DT * g);
    let v_star: Vec<[f32; 3]> = v
        .iter()
        .map(|v| std::array::from_fn(|k| v[k] + dv[k]))
        .collect();
    let x_star = x
        .iter()
        .zip(&v_star)
        .map(|(x, v)| std::array::from_fn(|k| x[k] + DT * v[k]))
        .collect();
    (x_star, v_star)
}

impl Network for Dmcf {
    fn architecture(&self) -> &'static str {
        DMCF
    }

    fn config_json(&self) -> serde_json::Value {
        config_json()
    }

    fn dt(&self) -> f32 {
        DT
    }

    fn particle_radius(&self) -> f32 {
        PARTICLE_RADIUS
    }

    fn simulator<'g>(
        &self,
        gpu: &'g lf_gpu::Gpu,
        set: ParticleSet<'_>,
    ) -> Result<Box<dyn Simulate + 'g>, SimError> {
        Ok(Box::new(gpu::GpuSimulator::new(gpu, self, set)?))
    }

    fn step_cpu(&self, set: ParticleSet<'_>) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let t = cpu::forward_step_cpu(self, set);
        (t.x_new, t.v_new)
    }

    fn integrate_cpu(&self, set: ParticleSet<'_>) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        advect_cpu(set.positions, set.velocities)
    }
}
