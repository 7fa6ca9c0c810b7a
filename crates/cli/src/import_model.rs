//! `lf import-model`: a published checkpoint → an engine model file (safetensors whose
//! `lfluids.config` metadata names the architecture), read natively (`lf_data::model_import`):
//!
//! ```text
//! lf import-model --from pretrained_model_weights.pt --out cconv.safetensors  CConv (PyTorch zip)
//! lf import-model --from checkpoints/Liquid3d/ckpt   --out dmcf.safetensors   DMCF (TF checkpoint)
//! ```
//!
//! [`load_network`] is what every `--model` goes through, so a `.pt` or a checkpoint works
//! there too, converted in memory.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

use lf_data::{Architecture, ImportedModel, SourceFormat, import_model};
use lf_sim::{Architectures, Network, NetworkConfig, Weights};

use crate::CliResult;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Arch {
    /// Ummenhofer et al. 2020, the CConv release's state_dict names.
    Cconv,
    /// Prantl et al. 2022, DMCF's `Liquid3d` checkpoint.
    Dmcf,
}

impl From<Arch> for Architecture {
    fn from(a: Arch) -> Self {
        match a {
            Arch::Cconv => Architecture::Cconv,
            Arch::Dmcf => Architecture::Dmcf,
        }
    }
}

#[derive(clap::Args)]
pub struct Args {
    /// The checkpoint: a PyTorch `.pt` (a `torch.save` zip of a state_dict) or a
    /// TensorFlow checkpoint (`ckpt.index`, or its prefix `ckpt`, beside its data file).
    #[arg(long)]
    from: PathBuf,
    /// The model file to write (safetensors, atomically: nothing appears unless complete).
    #[arg(long)]
    out: PathBuf,
    /// The network it holds; by default cconv for a `.pt` and dmcf for a TensorFlow
    /// checkpoint.
    #[arg(long, value_enum)]
    arch: Option<Arch>,
}

pub fn run(a: Args) -> CliResult {
    // A bad --out is refused before the checkpoint is read.
    lf_data::atomic::check_target(&a.out)?;
    let t = Instant::now();
    let (model, bytes) = convert(&a.from, a.arch.map(Architecture::from))?;
    let seconds = t.elapsed().as_secs_f64();
    crate::atomic_write(&a.out, &bytes)?;
    eprintln!(
        "{}: {} of {}, {} tensors, {} floats, read and converted in {:.1} ms; wrote {} ({} bytes)",
        model.source.display(),
        model.format.name(),
        model.architecture.name(),
        model.tensors.len(),
        model.float_count(),
        seconds * 1e3,
        a.out.display(),
        bytes.len()
    );
    Ok(())
}

/// The network of a `--model` file: a model file (safetensors), or a checkpoint that
/// `lf import-model` reads, converted in memory.
pub fn load_network(path: &Path) -> CliResult<Box<dyn Network>> {
    if SourceFormat::detect(path).is_none() {
        return Ok(lf_sim::load_network(path)?);
    }
    let (_, bytes) = convert(path, None)?;
    Ok(Architectures::builtin().from_bytes(&bytes, path)?)
}

/// Reads the checkpoint at `from` and writes its model file's bytes. A CConv model is
/// checked by loading it as `--model` would.
pub fn convert(from: &Path, arch: Option<Architecture>) -> CliResult<(ImportedModel, Vec<u8>)> {
    let model = import_model(from, arch)?;
    let metadata = match model.architecture {
        Architecture::Cconv => {
            let config = cconv_config(&model)?;
            Weights {
                config,
                tensors: BTreeMap::new(),
            }
            .metadata()
        }
        Architecture::Dmcf => lf_sim::dmcf::metadata(),
    };
    let bytes = safetensors_bytes(&model, metadata)?;
    Architectures::builtin().from_bytes(&bytes, &model.source)?;
    Ok((model, bytes))
}

/// Every tensor of `model` under its engine name, with `metadata` (one entry: the config).
fn safetensors_bytes(
    model: &ImportedModel,
    metadata: HashMap<String, String>,
) -> CliResult<Vec<u8>> {
    let mut views = Vec::with_capacity(model.tensors.len());
    for t in &model.tensors {
        let data: &[u8] = bytemuck::cast_slice(&t.tensor.data);
        let view = safetensors::tensor::TensorView::new(
            safetensors::Dtype::F32,
            t.tensor.shape.clone(),
            data,
        )?;
        views.push((t.name.clone(), view));
    }
    Ok(safetensors::serialize(views, Some(metadata))?)
}

/// The CConv network a state_dict holds: widths and kernel size from its conv kernels, the
/// rest the paper's (the release carries no config), gravity from its `gravity` tensor.
/// Every tensor must be a parameter of that network, a conv's `.offset` `[3]` (unused:
/// every layer aligns corners) or `gravity` `[3]`; every parameter must be there.
fn cconv_config(model: &ImportedModel) -> CliResult<NetworkConfig> {
    let src = model.source.display();
    let get = |name: &str| {
        model
            .tensors
            .iter()
            .find(|t| t.name == name)
            .map(|t| &t.tensor)
    };
    let first = get("conv0_fluid.kernel").ok_or_else(|| {
        format!(
            "{src}: tensor `conv0_fluid.kernel`: missing (is it the CConv network's state_dict?)"
        )
    })?;
    let [kz, ky, kx, _, c0] = first.shape[..] else {
        return Err(format!(
            "{src}: tensor `conv0_fluid.kernel`: shape {:?}, expected [kz, ky, kx, 4, c_out]",
            first.shape
        )
        .into());
    };
    let mut layer_channels = vec![c0];
    while let Some(k) = get(&format!("conv{}.kernel", layer_channels.len())) {
        layer_channels.push(*k.shape.last().unwrap_or(&0));
    }
    let mut config = NetworkConfig {
        layer_channels,
        kernel_size: [kz, ky, kx],
        ..NetworkConfig::default()
    };
    if let Some(g) = get("gravity") {
        let [x, y, z] = g.data[..] else {
            return Err(
                format!("{src}: tensor `gravity`: shape {:?}, expected [3]", g.shape).into(),
            );
        };
        config.gravity = [x, y, z];
    }
    let params: BTreeMap<String, Vec<usize>> = config.parameter_shapes().into_iter().collect();
    for t in &model.tensors {
        let ok = match params.get(&t.name) {
            Some(shape) => {
                if *shape != t.tensor.shape {
                    return Err(format!(
                        "{src}: tensor `{}`: shape {:?}, the network of layer widths {:?} needs {shape:?}",
                        t.name, t.tensor.shape, config.layer_channels
                    )
                    .into());
                }
                true
            }
            None if t.name == "gravity" => true,
            None => t.name.strip_suffix(".offset").is_some_and(|conv| {
                params.contains_key(&format!("{conv}.kernel")) && t.tensor.shape == [3]
            }),
        };
        if !ok {
            return Err(format!(
                "{src}: tensor `{}` {:?}: not a parameter of the CConv network (layer widths {:?}); a state_dict of another network has no mapping",
                t.name, t.tensor.shape, config.layer_channels
            )
            .into());
        }
    }
    if let Some(missing) = params.keys().find(|p| get(p).is_none()) {
        return Err(format!("{src}: tensor `{missing}`: missing").into());
    }
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;
    use lf_data::model_import::{ImportedTensor, Tensor};

    /// A CConv state_dict of the paper's network, zeros, with `edit` applied.
    fn state_dict(edit: impl FnOnce(&mut Vec<ImportedTensor>)) -> ImportedModel {
        let mut tensors: Vec<ImportedTensor> = NetworkConfig::default()
            .parameter_shapes()
            .into_iter()
            .chain([
                ("gravity".to_string(), vec![3]),
                ("conv1.offset".into(), vec![3]),
            ])
            .map(|(name, shape)| ImportedTensor {
                source_key: name.clone(),
                name,
                tensor: Tensor {
                    data: vec![0.0; shape.iter().product()],
                    shape,
                },
            })
            .collect();
        edit(&mut tensors);
        ImportedModel {
            architecture: Architecture::Cconv,
            format: SourceFormat::TorchZip,
            source: PathBuf::from("m.pt"),
            tensors,
        }
    }

    #[test]
    fn the_cconv_config_comes_from_the_tensors_and_strays_are_named() {
        let c = cconv_config(&state_dict(|t| t[18].tensor.data[1] = -3.0)).unwrap();
        assert_eq!(c.layer_channels, [32, 64, 64, 3]);
        assert_eq!(c.gravity, [0.0, -3.0, 0.0]);
        let e = cconv_config(&state_dict(|t| t.retain(|x| x.name != "dense2.bias")));
        assert_eq!(
            e.unwrap_err().to_string(),
            "m.pt: tensor `dense2.bias`: missing"
        );
        let e = cconv_config(&state_dict(|t| t[0].name = "encoder.kernel".into()));
        let e = e.unwrap_err().to_string();
        assert!(e.contains("tensor `conv0_fluid.kernel`: missing"), "{e}");
        let e = cconv_config(&state_dict(|t| t[3].tensor.shape = vec![5]));
        let e = e.unwrap_err().to_string();
        assert!(e.contains("tensor `conv0_obstacle.bias`: shape [5]"), "{e}");
        let e = cconv_config(&state_dict(|t| t[19].name = "extra".into()));
        let e = e.unwrap_err().to_string();
        assert!(e.contains("tensor `extra` [3]: not a parameter"), "{e}");
    }
}
