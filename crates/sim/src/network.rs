//! The paper's network on the GPU (docs/design/cconv.md, "One network step"), one step per call:
//! integrate → grid at x* → neighbour lists → layers → correction.

use std::time::Instant;

use lf_gpu::{Gpu, GpuBuf};
use lf_grid::{Grid, NeighborSearch, read_totals};
use lf_nn::{CConvGeometry, GeometryInputs};

use crate::integrate::{Integrator, IntegratorBuffers};
use crate::layers::{LayerInputs, NetworkLayers};
use crate::{NetworkConfig, ParticleSet, SimError, Simulate, Weights};

/// A scene's static boundary on the GPU: points, their normals (the obstacle conv's
/// features) and their grid, built once for every step (and every training sample).
pub struct SceneBoundary {
    pub positions: GpuBuf<[f32; 4]>,
    pub normals: GpuBuf<f32>,
    pub grid: Grid,
    pub n: usize,
}

impl SceneBoundary {
    pub fn new(
        gpu: &Gpu,
        config: &NetworkConfig,
        positions: &[[f32; 3]],
        normals: &[[f32; 3]],
    ) -> Result<Self, SimError> {
        let flat: Vec<f32> = normals.iter().flatten().copied().collect();
        let mut b = Self {
            positions: gpu.upload("boundary positions", &vec4s(positions)),
            normals: gpu.upload("boundary normals", &flat),
            grid: Grid::new(gpu),
            n: positions.len(),
        };
        b.grid.build(gpu, &b.positions, b.n, config.radius())?;
        Ok(b)
    }
}

/// Per-particle buffers sized for `n` fluid particles.
struct Fluid {
    n: usize,
    x: GpuBuf<[f32; 4]>,
    v: GpuBuf<[f32; 4]>,
    x_star: GpuBuf<[f32; 4]>,
    /// `F0 = [1, v*]`, `[n, 4]`.
    feat0: GpuBuf<f32>,
    /// `h0 = concat(conv0_obstacle, conv0_fluid, dense0_fluid)`, `[n, 3·C0]`.
    h0: GpuBuf<f32>,
    /// Outputs of the layers after the first, `[n, channels]` each; the last is the
    /// position correction before the 1/128 scale.
    h: Vec<GpuBuf<f32>>,
    integrator: Integrator,
}

/// The learned simulator: the paper's network with its state on the GPU.
pub struct Simulator<'g> {
    gpu: &'g Gpu,
    pub config: NetworkConfig,
    layers: NetworkLayers,
    boundary: SceneBoundary,
    fluid: Fluid,
    fluid_grid: Grid,
    ff: NeighborSearch,
    bf: NeighborSearch,
    /// Geometry of the fluid→fluid lists, shared by every fluid conv of a step.
    ff_geometry: CConvGeometry,
    steps: u64,
    /// Per-stage wall times of the last step, when profiling (see [`Simulator::set_profiling`]).
    profile: Option<Vec<(&'static str, f64)>>,
}

const LAYER_NAMES: [&str; 4] = ["layer 0", "layer 1", "layer 2", "layer 3"];

fn vec4s(p: &[[f32; 3]]) -> Vec<[f32; 4]> {
    p.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect()
}

fn xyz(p: &[[f32; 4]]) -> Vec<[f32; 3]> {
    p.iter().map(|p| [p[0], p[1], p[2]]).collect()
}

impl<'g> Simulator<'g> {
    /// Uploads the weights and the boundary (gridded once) and the initial fluid state.
    pub fn new(gpu: &'g Gpu, weights: &Weights, set: ParticleSet<'_>) -> Result<Self, SimError> {
        let config = weights.config.clone();
        let boundary =
            SceneBoundary::new(gpu, &config, set.boundary_positions, set.boundary_normals)?;
        let (x, v) = (set.positions, set.velocities);
        let fluid = Self::fluid_buffers(gpu, &config, x, v);
        Ok(Self {
            gpu,
            layers: NetworkLayers::new(gpu, weights),
            boundary,
            fluid,
            fluid_grid: Grid::new(gpu),
            ff: NeighborSearch::new(gpu),
            bf: NeighborSearch::new(gpu),
            ff_geometry: CConvGeometry::new(gpu),
            steps: 0,
            profile: None,
            config,
        })
    }

    fn fluid_buffers(gpu: &Gpu, config: &NetworkConfig, x: &[[f32; 3]], v: &[[f32; 3]]) -> Fluid {
        let n = x.len();
        let c0 = config.layer_channels[0];
        let x = gpu.upload("x", &vec4s(x));
        let v = gpu.upload("v", &vec4s(v));
        let x_star = gpu.zeros("x*", n);
        let feat0 = gpu.zeros("F0", 4 * n);
        let h0 = gpu.zeros("h0", 3 * c0 * n);
        let h: Vec<GpuBuf<f32>> = config.layer_channels[1..]
            .iter()
            .map(|&c| gpu.zeros("h", c * n))
            .collect();
        let buffers = IntegratorBuffers {
            x: &x,
            v: &v,
            x_star: &x_star,
            feat0: &feat0,
            h: h.last().expect("at least two layers"),
        };
        let integrator = Integrator::new(gpu, &buffers, n, config.dt, config.gravity);
        Fluid {
            n,
            x,
            v,
            x_star,
            feat0,
            h0,
            h,
            integrator,
        }
    }

    /// Replaces the fluid state (particles added by an emitter or removed).
    pub fn set_fluid(&mut self, x: &[[f32; 3]], v: &[[f32; 3]]) {
        self.fluid = Self::fluid_buffers(self.gpu, &self.config, x, v);
    }

    /// With `on`, every stage of a step is submitted and waited for on its own (slower),
    /// and [`Simulator::profile`] returns their wall times in ms.
    pub fn set_profiling(&mut self, on: bool) {
        self.profile = on.then(Vec::new);
    }

    /// Stage names and wall times (ms) of the last step, when profiling.
    pub fn profile(&self) -> &[(&'static str, f64)] {
        self.profile.as_deref().unwrap_or(&[])
    }

    pub fn n_fluid(&self) -> usize {
        self.fluid.n
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// One network step: x, v ← the network's prediction for the next frame.
    pub fn step(&mut self) -> Result<(), SimError> {
        let gpu = self.gpu;
        let n = self.fluid.n;
        if n == 0 {
            self.steps += 1;
            return Ok(());
        }
        let f = &self.fluid;
        let radius = self.config.radius();
        let mut profile = self.profile.as_ref().map(|_| (Vec::new(), Instant::now()));
        let mut enc = gpu.encoder();
        // Records `body` into its own compute pass of `enc`; when profiling, submits and
        // waits after it so each stage's wall time can be told apart.
        macro_rules! stage {
            ($name:expr, |$pass:ident| $body:block) => {{
                {
                    let mut $pass = enc.begin_compute_pass(&Default::default());
                    $body
                }
                if let Some((times, t)) = profile.as_mut() {
                    gpu.submit(std::mem::replace(&mut enc, gpu.encoder()));
                    gpu.wait();
                    times.push(($name, t.elapsed().as_secs_f64() * 1e3));
                    *t = Instant::now();
                }
            }};
        }

        // Pass 1: integrate, grid the fluid at x*, count neighbours.
        stage!("integrate", |pass| {
            f.integrator.record_integrate(&mut pass);
        });
        self.fluid_grid
            .record_build(gpu, &mut enc, &f.x_star, n, radius)?;
        self.ff
            .record_count(gpu, &mut enc, &self.fluid_grid, &f.x_star, n, true)?;
        self.bf
            .record_count(gpu, &mut enc, &self.boundary.grid, &f.x_star, n, true)?;
        gpu.submit(std::mem::replace(&mut enc, gpu.encoder()));
        // The one readback of the step: list lengths, to size the index buffers.
        read_totals(gpu, &mut [&mut self.ff, &mut self.bf])?;
        let limit = gpu.max_binding_bytes();
        for (what, bytes) in [
            ("the fluid neighbour geometry", 16 * self.ff.total() as u64),
            (
                "the boundary neighbour geometry",
                16 * self.bf.total() as u64,
            ),
            (
                "the first layer's features",
                (4 * 3 * self.config.layer_channels[0] * n) as u64,
            ),
        ] {
            if bytes > limit {
                return Err(SimError::TooLarge { what, bytes, limit });
            }
        }
        if let Some((times, t)) = profile.as_mut() {
            times.push((
                "grid build + neighbour count",
                t.elapsed().as_secs_f64() * 1e3,
            ));
            *t = Instant::now();
        }

        // Pass 2: fill the lists, run the layers, correct the positions.
        self.ff
            .record_fill(gpu, &mut enc, &self.fluid_grid, &f.x_star)?;
        self.bf
            .record_fill(gpu, &mut enc, &self.boundary.grid, &f.x_star)?;
        let ff_geometry = GeometryInputs {
            inp_positions: &f.x_star,
            out_positions: &f.x_star,
            n_out: n,
            row_splits: self.ff.row_splits(),
            index: self.ff.index(),
        };
        // Every fluid conv has the same geometric options as conv0_fluid.
        stage!("neighbour fill + geometry", |pass| {
            self.ff_geometry
                .record(gpu, &mut pass, self.layers.fluid_options(), &ff_geometry);
        });
        let h: Vec<&GpuBuf<f32>> = std::iter::once(&f.h0).chain(&f.h).collect();
        let inputs = LayerInputs {
            n,
            x_star: &f.x_star,
            feat0: &f.feat0,
            ff_row_splits: self.ff.row_splits(),
            ff_index: self.ff.index(),
            ff_geometry: &self.ff_geometry,
            boundary_positions: &self.boundary.positions,
            boundary_normals: &self.boundary.normals,
            bf_row_splits: self.bf.row_splits(),
            bf_index: self.bf.index(),
            h: &h,
        };
        for i in 0..self.layers.count() {
            stage!(LAYER_NAMES.get(i).copied().unwrap_or("layer"), |pass| {
                self.layers.record(gpu, &mut pass, i, &inputs);
            });
        }
        stage!("correct", |pass| {
            f.integrator.record_correct(&mut pass);
        });
        if let (Some(out), Some((times, _))) = (self.profile.as_mut(), profile) {
            *out = times;
        }
        gpu.submit(enc);
        self.steps += 1;
        Ok(())
    }

    pub fn positions(&self) -> Vec<[f32; 3]> {
        xyz(&self.gpu.read(&self.fluid.x))
    }

    pub fn velocities(&self) -> Vec<[f32; 3]> {
        xyz(&self.gpu.read(&self.fluid.v))
    }

    /// The fluid positions on the GPU (`vec4<f32>` rows, w unused).
    pub fn positions_buffer(&self) -> &GpuBuf<[f32; 4]> {
        &self.fluid.x
    }

    /// Fluid neighbours of each particle at x* of the last step (self excluded): the `n`
    /// of the paper's importance weight.
    pub fn fluid_neighbor_counts(&self) -> Vec<u32> {
        let rs = self
            .gpu
            .read_range(self.ff.row_splits(), 0, self.fluid.n + 1);
        rs.windows(2).map(|w| w[1] - w[0]).collect()
    }

    pub fn gpu(&self) -> &'g Gpu {
        self.gpu
    }
}

impl Simulate for Simulator<'_> {
    fn step(&mut self) -> Result<(), SimError> {
        Simulator::step(self)
    }

    fn set_fluid(&mut self, positions: &[[f32; 3]], velocities: &[[f32; 3]]) {
        Simulator::set_fluid(self, positions, velocities)
    }

    fn n_fluid(&self) -> usize {
        Simulator::n_fluid(self)
    }

    fn positions_buffer(&self) -> &GpuBuf<[f32; 4]> {
        Simulator::positions_buffer(self)
    }

    fn positions(&self) -> Vec<[f32; 3]> {
        Simulator::positions(self)
    }

    fn velocities(&self) -> Vec<[f32; 3]> {
        Simulator::velocities(self)
    }
}
