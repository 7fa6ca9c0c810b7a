//! One error type for the crate: every failure names the file it concerns.

use std::fmt;
use std::io;
use std::path::{Path, PathBuf};

/// Result alias used throughout `lf-data`.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// An error while writing or reading an MCAP file, with the file's path.
#[derive(Debug)]
pub struct Error {
    path: PathBuf,
    kind: ErrorKind,
}

/// What went wrong.
#[derive(Debug)]
#[non_exhaustive]
pub enum ErrorKind {
    /// An operating-system I/O call failed while doing `action`.
    Io { action: String, source: io::Error },
    /// The MCAP library rejected the file (or a write) while doing `action`.
    Mcap {
        action: String,
        source: mcap::McapError,
    },
    /// The file is MCAP but its contents are not what this crate writes:
    /// names the topic/field and what was expected.
    Format(String),
    /// The caller passed arguments that cannot be written.
    InvalidInput(String),
    /// Another process holds the directory (see [`crate::lock::DirLock`]).
    Busy(String),
}

impl Error {
    pub(crate) fn new(path: &Path, kind: ErrorKind) -> Self {
        Self {
            path: path.to_path_buf(),
            kind,
        }
    }

    pub(crate) fn io(path: &Path, action: impl Into<String>, source: io::Error) -> Self {
        Self::new(
            path,
            ErrorKind::Io {
                action: action.into(),
                source,
            },
        )
    }

    pub(crate) fn mcap(path: &Path, action: impl Into<String>, source: mcap::McapError) -> Self {
        Self::new(
            path,
            ErrorKind::Mcap {
                action: action.into(),
                source,
            },
        )
    }

    pub(crate) fn format(path: &Path, what: impl Into<String>) -> Self {
        Self::new(path, ErrorKind::Format(what.into()))
    }

    pub(crate) fn busy(path: &Path, what: impl Into<String>) -> Self {
        Self::new(path, ErrorKind::Busy(what.into()))
    }

    pub(crate) fn invalid_input(path: &Path, what: impl Into<String>) -> Self {
        Self::new(path, ErrorKind::InvalidInput(what.into()))
    }

    /// The file the error concerns.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What went wrong.
    pub fn kind(&self) -> &ErrorKind {
        &self.kind
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let path = self.path.display();
        match &self.kind {
            ErrorKind::Io { action, source } => write!(f, "{path}: {action}: {source}"),
            ErrorKind::Mcap { action, source } => {
                // The mcap crate's messages for the two commonest failures do not say
                // what they mean for a user holding a file; spell that out.
                let hint = match source {
                    mcap::McapError::BadMagic => "not an MCAP file (bad magic bytes): ",
                    mcap::McapError::UnexpectedEof | mcap::McapError::BadFooter => {
                        "the file is truncated or incomplete: "
                    }
                    // Readers cap record lengths at the file size, so this is a record
                    // that claims to run past the end of the file.
                    mcap::McapError::RecordTooLarge { .. } => {
                        "the file is truncated or corrupt (a record runs past its end): "
                    }
                    _ => "",
                };
                match source {
                    // "I/O error from writing, or reading a compression stream" hides
                    // the cause (a full disk, a permission): say the OS's words instead.
                    mcap::McapError::Io(e) => write!(f, "{path}: {action}: {e}"),
                    _ => write!(f, "{path}: {action}: {hint}{source}"),
                }
            }
            ErrorKind::Format(what) => write!(f, "{path}: unexpected contents: {what}"),
            ErrorKind::InvalidInput(what) => write!(f, "{path}: invalid input: {what}"),
            ErrorKind::Busy(what) => write!(f, "{path}: {what}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_disk_inside_mcap_names_the_cause_and_file() {
        let e = Error::mcap(
            Path::new("out/r.mcap"),
            "writing a frame",
            mcap::McapError::Io(io::Error::from_raw_os_error(28)),
        );
        let text = e.to_string();
        assert!(text.starts_with("out/r.mcap: writing a frame: "), "{text}");
        assert!(text.contains("No space left on device"), "{text}");
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.kind {
            ErrorKind::Io { source, .. } => Some(source),
            ErrorKind::Mcap { source, .. } => Some(source),
            ErrorKind::Format(_) | ErrorKind::InvalidInput(_) | ErrorKind::Busy(_) => None,
        }
    }
}
