//! `lf average`: one model from the mean of a run's checkpoints (or models).

use std::path::PathBuf;

use lf_train::average_weights;

use crate::{CliResult, atomic_write};

#[derive(clap::Args)]
pub struct Args {
    /// Checkpoints or models of one network (safetensors; the network config is read
    /// from each file's metadata), e.g. one run's checkpoints some iterations apart.
    #[arg(required = true, num_args = 2..)]
    inputs: Vec<PathBuf>,
    /// The model file to write (atomic): the element-wise mean of the inputs' weights.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: Args) -> CliResult {
    lf_data::atomic::check_target(&a.out).map_err(|e| format!("--out: {e}"))?;
    let models = a
        .inputs
        .iter()
        .map(|p| -> CliResult<_> {
            let net = crate::import_model::load_network(p)?;
            net.cconv().cloned().ok_or_else(|| {
                format!(
                    "{}: architecture `{}`: averaging reads the CConv network's tensors",
                    p.display(),
                    net.architecture()
                )
                .into()
            })
        })
        .collect::<CliResult<Vec<_>>>()?;
    for (p, m) in a.inputs.iter().zip(&models).skip(1) {
        if m.config != models[0].config {
            return Err(format!(
                "{}: weights of another network ({}) than {}'s ({})",
                p.display(),
                m.config.to_json(),
                a.inputs[0].display(),
                models[0].config.to_json()
            )
            .into());
        }
    }
    let mean = average_weights(&models).expect("one network, at least two models");
    atomic_write(&a.out, &mean.to_bytes())?;
    eprintln!(
        "wrote {}: the mean of {} models' weights",
        a.out.display(),
        models.len()
    );
    Ok(())
}
