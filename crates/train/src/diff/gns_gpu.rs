//! GNS as a [`DifferentiableStep`] on the GPU (docs/design/gns.md, "Differentiable
//! rollouts"): the engine's GPU step (`lf_sim::gns::gpu::GpuSimulator`) for the forward,
//! its GPU backward (`GpuSimulator::gradients`, with the encoders' input gradients,
//! `GpuSimulator::feature_gradients`) for the weights and the features, and the chain
//! rule's explicit arithmetic on the host, shared with the CPU twin
//! ([`super::GnsStepCpu`]): the history shift and the integrator before the network's
//! backward (`O(n)`), the features' position terms after it (`O(E + N·node_inputs)`, from
//! a readback of `[N, node_inputs]` and `[E, 4]`).

use lf_gpu::Gpu;
use lf_sim::gns::gpu::GpuSimulator;
use lf_sim::gns::{Gns, GnsState};
use lf_sim::learned::Simulate;

use super::gns_cpu::{Nodes, feature_adjoint, output_adjoint, walls_of};
use super::{Boundary, DiffError, DifferentiableStep, Frames, StepGrads};

/// The GPU step of a GNS, f32. The simulator is built at the first call (and again when
/// the container changes, with `GnsConfig::bounds_from_boundary`).
pub struct GnsStepGpu<'g> {
    gpu: &'g Gpu,
    gns: Gns,
    sim: Option<(GpuSimulator<'g>, [[f32; 2]; 3])>,
}

impl<'g> GnsStepGpu<'g> {
    pub fn new(gpu: &'g Gpu, gns: &Gns) -> Self {
        Self {
            gpu,
            gns: gns.clone(),
            sim: None,
        }
    }

    /// The simulator loaded with `s` and `b`'s wall nodes.
    fn load(
        &mut self,
        b: &Boundary<f32>,
        s: &Frames<f32>,
    ) -> Result<&mut GpuSimulator<'g>, DiffError> {
        let c = &self.gns.config;
        if s.frames.len() != c.history + 1 || s.frames.iter().any(|f| f.len() != s.n()) {
            return Err(DiffError::Shape(format!(
                "{} frames of {} particles; this GNS reads history + 1 = {} frames of one size",
                s.frames.len(),
                s.n(),
                c.history + 1
            )));
        }
        let gns = self.gns.in_container(&b.points)?;
        let bounds = gns.config.bounds;
        let state = GnsState {
            frames: s.frames.clone(),
            boundary: c.nodes_of(&b.points),
        };
        match &mut self.sim {
            Some((sim, at)) if *at == bounds => sim.set_state(&state),
            _ => self.sim = Some((GpuSimulator::from_state(self.gpu, &gns, &state), bounds)),
        }
        Ok(&mut self.sim.as_mut().expect("built").0)
    }
}

impl DifferentiableStep for GnsStepGpu<'_> {
    type T = f32;
    type State = Frames<f32>;

    fn parameters(&self) -> Vec<(String, usize)> {
        self.gns
            .config
            .parameter_shapes()
            .into_iter()
            .map(|(n, s)| (n, s.iter().product()))
            .collect()
    }

    fn forward(&mut self, b: &Boundary<f32>, s: &Frames<f32>) -> Result<Frames<f32>, DiffError> {
        let sim = self.load(b, s)?;
        sim.step()?;
        Ok(Frames {
            frames: sim.state().frames,
        })
    }

    fn backward(
        &mut self,
        b: &Boundary<f32>,
        s: &Frames<f32>,
        grad_out: &Frames<f32>,
    ) -> Result<StepGrads<f32, Frames<f32>>, DiffError> {
        let n = s.n();
        let h = self.gns.config.history;
        if grad_out.frames.len() != h + 1 || grad_out.frames.iter().any(|f| f.len() != n) {
            return Err(DiffError::Shape(format!(
                "output gradient of {} frames of {} particles for a state of {} of {n}",
                grad_out.frames.len(),
                grad_out.n(),
                h + 1
            )));
        }
        let config = self.gns.in_container(&b.points)?.config.clone();
        let walls_pts: &[[f32; 3]] = if config.wall_particles {
            &b.points
        } else {
            &[]
        };
        let x: Vec<[f32; 3]> = s.frames[h].iter().chain(walls_pts).copied().collect();
        let (gx, g_acc) = output_adjoint(&config, grad_out, x.len());
        let sim = self.load(b, s)?;
        let (_, mut grads) = sim.gradients(&g_acc)?;
        let (g_node, g_edge) = sim.feature_gradients().expect("a backward ran");
        let csr = sim.neighbour_lists();
        let mut receivers = Vec::with_capacity(csr.index.len());
        for i in 0..x.len() {
            receivers.extend(std::iter::repeat_n(
                i,
                (csr.row_splits[i + 1] - csr.row_splits[i]) as usize,
            ));
        }
        let walls = walls_of(&config, b);
        let (state, g_points) = feature_adjoint(
            &config,
            None,
            &Nodes {
                x: &x,
                n,
                receivers: &receivers,
                senders: &csr.index,
                walls: &walls,
                points: b.points.len(),
            },
            &g_node,
            &g_edge,
            gx,
        );
        let weights = self
            .parameters()
            .into_iter()
            .map(|(name, _)| {
                grads
                    .remove(&name)
                    .unwrap_or_else(|| panic!("the GPU backward gave no `{name}`"))
            })
            .collect();
        Ok(StepGrads {
            state,
            boundary_points: g_points,
            boundary_normals: vec![[0.0; 3]; b.points.len()],
            weights,
        })
    }
}
