//! Native readers of the checkpoints the published networks come in, and their tensors
//! under the engine's names (`lf import-model`, and `--model` given such a file):
//!
//! - [`torch_zip`]: PyTorch's `torch.save` zip (the CConv release's
//!   `pretrained_model_weights.pt`): [`zip`] central directory with CRC-32 checks, the
//!   `data.pkl` [`pickle`] run by a minimal VM, float32 storages.
//! - [`tf_bundle`]: TensorFlow's tensor bundle (DMCF's `ckpt.index` +
//!   `ckpt.data-00000-of-00001`): the index is a LevelDB [`sstable`] (block CRC-32C checked)
//!   of `BundleEntryProto`s, each tensor's masked [`crc32c`] checked as it is read.
//!
//! The readers are strict: whatever they do not understand (an opcode, a dtype, a
//! compressed block, a strided view) is an [`ImportError`] naming the file and the entry,
//! never a guess. Keras `.h5` (HDF5) is not read: see docs/models.md.
//!
//! [`import_model`] maps a checkpoint to an architecture's tensor names: CConv's state_dict
//! names are the engine's already; DMCF's checkpoint keys map as [`dmcf::variables`] lists.

use std::io;
use std::path::{Path, PathBuf};

pub mod crc32c;
pub mod dmcf;
pub mod pickle;
pub mod sstable;
pub mod tf_bundle;
pub mod torch_zip;
pub mod zip;

pub use tf_bundle::TfBundle;
pub use torch_zip::read_state_dict;

/// A float32 tensor, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// A checkpoint that could not be read: the file, the entry in it (a tensor, a zip entry,
/// an index block) and what is wrong.
#[derive(Debug)]
pub struct ImportError {
    path: PathBuf,
    entry: Option<String>,
    kind: ImportErrorKind,
}

/// What is wrong with a checkpoint.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImportErrorKind {
    /// An operating-system call failed while doing `action`.
    #[error("{action}: {source}")]
    Io { action: String, source: io::Error },
    /// The file ends before what its structure says it holds.
    #[error("truncated: {0}")]
    Truncated(String),
    /// A stored checksum does not match the bytes: the file is corrupt.
    #[error("checksum mismatch: {0}")]
    Checksum(String),
    /// Understood, but not what these readers take (a dtype, a compression, an opcode).
    #[error("not supported: {0}")]
    Unsupported(String),
    /// Not the structure the format has.
    #[error("unexpected contents: {0}")]
    Format(String),
    /// Something the model needs is not there.
    #[error("missing: {0}")]
    Missing(String),
}

impl ImportError {
    pub(crate) fn new(path: &Path, entry: Option<String>, kind: ImportErrorKind) -> Self {
        Self {
            path: path.to_path_buf(),
            entry,
            kind,
        }
    }

    pub(crate) fn io(path: &Path, action: impl Into<String>, source: io::Error) -> Self {
        let action = action.into();
        Self::new(path, None, ImportErrorKind::Io { action, source })
    }

    /// The file the error concerns.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The entry of the file: `tensor `conv1.kernel` (zip entry `…/data/7`)`, `entry
    /// `model/…``, `index block`, ...
    pub fn entry(&self) -> Option<&str> {
        self.entry.as_deref()
    }

    /// What is wrong.
    pub fn kind(&self) -> &ImportErrorKind {
        &self.kind
    }
}

impl std::fmt::Display for ImportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: ", self.path.display())?;
        if let Some(e) = &self.entry {
            write!(f, "{e}: ")?;
        }
        write!(f, "{}", self.kind)
    }
}

impl std::error::Error for ImportError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.kind {
            ImportErrorKind::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>, ImportError> {
    std::fs::read(path).map_err(|e| ImportError::io(path, "reading", e))
}

/// The checkpoint formats read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SourceFormat {
    /// PyTorch `torch.save` zip (`.pt`, `.pth`).
    TorchZip,
    /// TensorFlow tensor bundle (`ckpt.index` + `ckpt.data-*`).
    TfBundle,
}

impl SourceFormat {
    /// The format of `path`, by its contents (a zip's `PK` signature) or its name (a
    /// bundle's `.index` or `.data-NNNNN-of-MMMMM`, or a prefix with an `.index` beside
    /// it); `None` for anything else (a safetensors model file, say).
    pub fn detect(path: &Path) -> Option<Self> {
        let prefix = TfBundle::prefix_of(path);
        let mut index = prefix.clone().into_os_string();
        index.push(".index");
        if (prefix != path || !path.is_file()) && Path::new(&index).is_file() {
            return Some(Self::TfBundle);
        }
        if path.extension().is_some_and(|e| e == "index") {
            return Some(Self::TfBundle);
        }
        let mut head = [0u8; 4];
        let zip = std::fs::File::open(path)
            .and_then(|mut f| io::Read::read_exact(&mut f, &mut head))
            .is_ok()
            && head == *b"PK\x03\x04";
        let torch_name = path.extension().is_some_and(|e| e == "pt" || e == "pth");
        (zip || torch_name).then_some(Self::TorchZip)
    }

    pub fn name(self) -> &'static str {
        match self {
            SourceFormat::TorchZip => "PyTorch zip",
            SourceFormat::TfBundle => "TensorFlow checkpoint",
        }
    }
}

/// The networks whose published checkpoints are mapped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Architecture {
    /// Ummenhofer et al. 2020 (a state_dict of the CConv release's names).
    Cconv,
    /// Prantl et al. 2022, `Liquid3d` (DMCF's TensorFlow checkpoint).
    Dmcf,
}

impl Architecture {
    /// The name model files give it (`lfluids.config`'s `architecture`).
    pub fn name(self) -> &'static str {
        match self {
            Architecture::Cconv => "cconv",
            Architecture::Dmcf => "dmcf",
        }
    }

    /// What each format holds unless told otherwise.
    pub fn default_for(format: SourceFormat) -> Self {
        match format {
            SourceFormat::TorchZip => Architecture::Cconv,
            SourceFormat::TfBundle => Architecture::Dmcf,
        }
    }
}

/// One tensor of an imported model.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportedTensor {
    /// The engine's name.
    pub name: String,
    /// Its name (key) in the checkpoint.
    pub source_key: String,
    pub tensor: Tensor,
}

/// A checkpoint's tensors under an architecture's names.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportedModel {
    pub architecture: Architecture,
    pub format: SourceFormat,
    /// The file read (the index, for a bundle).
    pub source: PathBuf,
    pub tensors: Vec<ImportedTensor>,
}

impl ImportedModel {
    /// Floats in all tensors.
    pub fn float_count(&self) -> usize {
        self.tensors.iter().map(|t| t.tensor.data.len()).sum()
    }
}

/// Reads the checkpoint at `path` (format from [`SourceFormat::detect`]) as `arch` (by
/// default the format's: CConv for PyTorch, DMCF for TensorFlow). CConv keeps the
/// state_dict's names and every tensor, checked by the engine when it loads the model;
/// DMCF reads exactly the 49 model variables of [`dmcf::variables`] (optimiser slots and
/// counters are skipped), refusing a checkpoint that lacks one or has model variables
/// beyond them.
pub fn import_model(path: &Path, arch: Option<Architecture>) -> Result<ImportedModel, ImportError> {
    let Some(format) = SourceFormat::detect(path) else {
        let hdf5 = path
            .extension()
            .is_some_and(|e| e == "h5" || e == "hdf5" || e == "keras");
        let kind = if hdf5 {
            ImportErrorKind::Unsupported(
                "Keras HDF5 weights are not read (HDF5 needs its C library); the CConv \
                 release's pretrained_model_weights.pt holds the same network"
                    .into(),
            )
        } else if path.exists() {
            ImportErrorKind::Unsupported(
                "not a checkpoint this reader knows: expected a PyTorch .pt (torch.save zip) or \
                 a TensorFlow checkpoint (ckpt.index, or its prefix ckpt)"
                    .into(),
            )
        } else {
            ImportErrorKind::Io {
                action: "reading".into(),
                source: io::Error::from(io::ErrorKind::NotFound),
            }
        };
        return Err(ImportError::new(path, None, kind));
    };
    let architecture = arch.unwrap_or(Architecture::default_for(format));
    match (format, architecture) {
        (SourceFormat::TorchZip, Architecture::Cconv) => {
            let tensors = read_state_dict(path)?
                .into_iter()
                .map(|(name, tensor)| ImportedTensor {
                    source_key: name.clone(),
                    name,
                    tensor,
                })
                .collect();
            Ok(ImportedModel {
                architecture,
                format,
                source: path.to_path_buf(),
                tensors,
            })
        }
        (SourceFormat::TfBundle, Architecture::Dmcf) => {
            let bundle = TfBundle::open(path)?;
            let tensors = dmcf::read(&bundle)?;
            Ok(ImportedModel {
                architecture,
                format,
                source: bundle.index_path().to_path_buf(),
                tensors,
            })
        }
        (format, arch) => Err(ImportError::new(
            path,
            None,
            ImportErrorKind::Unsupported(format!(
                "a {} holding the {} network: no mapping of its names is known (the published \
                 {} checkpoint is a {})",
                format.name(),
                arch.name(),
                arch.name(),
                match arch {
                    Architecture::Cconv => "PyTorch .pt",
                    Architecture::Dmcf => "TensorFlow checkpoint",
                }
            )),
        )),
    }
}
