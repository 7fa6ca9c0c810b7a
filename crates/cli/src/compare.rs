//! `lf compare`: roll out a reference fixture's scene and compare with Open3D's rollout
//! at every kept step: particle-wise max error, the paper's mean nearest-particle
//! distance, finiteness and containment.

use std::path::PathBuf;

use lf_sim::ParticleSet;
use lf_sim::reference::{ContainerBox, RolloutFixture, max_position_error, mean_nearest_distance};

use crate::import_model::load_network;
use crate::{CliResult, fixture, open_gpu};

#[derive(clap::Args)]
pub struct Args {
    /// Reference rollout (safetensors as `fixtures/dlf/dlf_rollout_*.safetensors`).
    #[arg(long, default_value_os_t = fixture::rollout_full())]
    fixture: PathBuf,
    #[arg(long, default_value_os_t = fixture::pretrained())]
    model: PathBuf,
    /// Stop after this many steps (default: the fixture's last kept step).
    #[arg(long)]
    steps: Option<i32>,
}

pub fn run(adapter: Option<&str>, a: Args) -> CliResult {
    let fx = RolloutFixture::load(&a.fixture)?;
    let net = load_network(&a.model)?;
    let gpu = open_gpu(adapter)?;
    let last = a.steps.unwrap_or(*fx.trajectory_steps.last().unwrap_or(&0));
    let container = ContainerBox::of(&fx.box_positions);
    let set = ParticleSet {
        boundary_positions: &fx.box_positions,
        boundary_normals: &fx.box_normals,
        positions: &fx.fluid_positions0,
        velocities: &fx.fluid_velocities0,
    };
    let mut sim = net.simulator(&gpu, set)?;
    println!("step  max_error_m  mean_nearest_m  outside_container");
    let mut failed = None;
    for step in 1..=last {
        sim.step()?;
        let Some(k) = fx.trajectory_steps.iter().position(|&s| s == step) else {
            continue;
        };
        let x = sim.positions();
        if x.iter().flatten().any(|c| !c.is_finite()) {
            failed.get_or_insert(format!("non-finite positions at step {step}"));
        }
        let outside = container.count_outside(&x);
        if outside > 0 {
            failed.get_or_insert(format!(
                "{outside} particles outside the container at step {step}"
            ));
        }
        let reference = &fx.trajectory[k];
        println!(
            "{step:>4}  {:>11.3e}  {:>14.3e}  {outside}",
            max_position_error(&x, reference),
            mean_nearest_distance(reference, &x)
        );
    }
    failed.map_or(Ok(()), |e| Err(e.into()))
}
