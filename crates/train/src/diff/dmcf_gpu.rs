//! DMCF as a [`DifferentiableStep`] on the GPU (docs/design/dmcf.md, "Differentiable
//! rollouts"), f32: the engine's GPU step (`lf_sim::dmcf::gpu::GpuSimulator`) for the
//! forward; its GPU backward (`GpuBackward`, with the boundary's feature gradient) for the
//! weights, `∂L/∂v*` and `∂L/∂n'`; `GpuPositionGrads` for every conv's position
//! gradients on the step's point sets; and the rest of the chain (the centroid's spread,
//! P0's rows, the window, the advection) on the host, the CPU twin's own function
//! ([`super::DmcfStepCpu`], `input_grads`, `O(|P0| + |P1| + |P2|)`).

use lf_gpu::Gpu;
use lf_sim::ParticleSet;
use lf_sim::dmcf::gpu::GpuSimulator;
use lf_sim::dmcf::gpu_backward::GpuBackward;
use lf_sim::dmcf::gpu_positions::GpuPositionGrads;
use lf_sim::dmcf::{Dmcf, parameter_shapes};
use lf_sim::learned::Simulate;

use super::cconv_cpu::{check_grad_out, check_shapes};
use super::dmcf_cpu::{DmcfDroppedTerm, NetworkGrads, input_grads, new_position_grads};
use super::{Boundary, DiffError, DifferentiableStep, State, StepGrads};

/// The GPU step of DMCF's network. The simulator is built at the first call and again
/// whenever the boundary changes (it holds the boundary on the GPU).
pub struct DmcfStepGpu<'g> {
    gpu: &'g Gpu,
    w: Dmcf,
    sim: Option<(GpuSimulator<'g>, Boundary<f32>)>,
    bwd: GpuBackward,
    pos: GpuPositionGrads,
    /// A backward term to leave out (`None`: the whole gradient).
    pub dropped: Option<DmcfDroppedTerm>,
}

impl<'g> DmcfStepGpu<'g> {
    pub fn new(gpu: &'g Gpu, w: &Dmcf) -> Result<Self, DiffError> {
        let mut bwd = GpuBackward::new(gpu, w)?;
        bwd.boundary_features = true;
        Ok(Self {
            gpu,
            w: w.clone(),
            sim: None,
            bwd,
            pos: GpuPositionGrads::new(gpu, w)?,
            dropped: None,
        })
    }

    /// The simulator loaded with `s` on `b`.
    fn load(
        &mut self,
        b: &Boundary<f32>,
        s: &State<f32>,
    ) -> Result<&mut GpuSimulator<'g>, DiffError> {
        check_shapes(b, s)?;
        if s.n() == 0 {
            return Err(DiffError::Shape(
                "DMCF's step needs at least one fluid particle".into(),
            ));
        }
        match &mut self.sim {
            Some((sim, at)) if at == b => sim.set_fluid(&s.x, &s.v),
            _ => {
                let set = ParticleSet {
                    positions: &s.x,
                    velocities: &s.v,
                    boundary_positions: &b.points,
                    boundary_normals: &b.normals,
                };
                self.sim = Some((GpuSimulator::new(self.gpu, &self.w, set)?, b.clone()));
            }
        }
        Ok(&mut self.sim.as_mut().expect("built").0)
    }
}

impl DifferentiableStep for DmcfStepGpu<'_> {
    type T = f32;
    type State = State<f32>;

    fn parameters(&self) -> Vec<(String, usize)> {
        parameter_shapes()
            .into_iter()
            .map(|(n, s)| (n, s.iter().product()))
            .collect()
    }

    fn forward(&mut self, b: &Boundary<f32>, s: &State<f32>) -> Result<State<f32>, DiffError> {
        let sim = self.load(b, s)?;
        sim.step()?;
        Ok(State {
            x: sim.positions(),
            v: sim.velocities(),
        })
    }

    fn backward(
        &mut self,
        b: &Boundary<f32>,
        s: &State<f32>,
        grad_out: &State<f32>,
    ) -> Result<StepGrads<f32>, DiffError> {
        let n = s.n();
        check_grad_out(grad_out, n)?;
        let gpu = self.gpu;
        let without = |t| self.dropped == Some(t);
        let (positions_on, sums_on, centroid) = (
            !without(DmcfDroppedTerm::Positions),
            !without(DmcfDroppedTerm::AsccSums),
            !without(DmcfDroppedTerm::Centroid),
        );
        let sim = self.load(b, s)?;
        sim.step()?;
        let sim = &self.sim.as_ref().expect("loaded").0;
        self.bwd.run(gpu, sim, &new_position_grads(grad_out))?;
        let g = self.bwd.read(gpu);
        let kept: Vec<usize> = sim.kept_boundary().iter().map(|&i| i as usize).collect();
        let normals = self.bwd.read_boundary_features(gpu, kept.len());
        let positions = if positions_on {
            Vec::from(self.pos.run(gpu, sim, &self.bwd, !sums_on))
        } else {
            sim.set_rows().iter().map(|&r| vec![[0.0; 3]; r]).collect()
        };
        let weights = parameter_shapes()
            .into_iter()
            .map(|(name, _)| g.params[&name].clone())
            .collect();
        let net = NetworkGrads {
            positions,
            v_star: g.v_star,
            normals,
            weights,
        };
        Ok(input_grads(grad_out, &kept, b.points.len(), net, centroid))
    }
}
