//! Importers of other tools' particle data into one in-memory form, [`Frames`], and the
//! dataset layout they are written to (see the crate docs and [`dataset`]).
//!
//! - [`vtk`]: SPlisHSPlasH's legacy binary VTK export, one file per frame.
//! - [`bgeo`]: SPlisHSPlasH's partio export (Houdini BGEO V5, gzip or plain), one file per
//!   frame.
//! - [`dlf_msgpack`]: the CConv release's zstd-compressed msgpack training records.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

pub mod bgeo;
pub mod dataset;
pub mod dlf_msgpack;
pub mod vtk;

/// A fluid sequence as decoded from another tool's files.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frames {
    /// Per frame, particle positions, sorted by particle id where the source has ids.
    pub positions: Vec<Vec<[f32; 3]>>,
    /// Per frame, particle velocities in the same order as `positions`.
    pub velocities: Vec<Vec<[f32; 3]>>,
    /// The source's frame number of each frame (VTK: the `<k>` in the file name).
    pub frame_ids: Vec<i64>,
    /// Static boundary points, when the source has them.
    pub box_positions: Option<Vec<[f32; 3]>>,
    /// Inward normals of `box_positions`, one per point.
    pub box_normals: Option<Vec<[f32; 3]>>,
}

impl Frames {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True when there are no frames.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// The trailing number of a file name ending in one of `exts` (`name_12.vtk` → 12): `None`
/// without one, an error when the digits do not fit an `i64` (the frame is unknown).
fn frame_number(path: &Path, exts: &[&str]) -> Result<Option<i64>> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    let Some(stem) = exts.iter().find_map(|e| name.strip_suffix(e)) else {
        return Ok(None);
    };
    let digits = &stem[stem.trim_end_matches(|c: char| c.is_ascii_digit()).len()..];
    if digits.is_empty() {
        return Ok(None);
    }
    let k = digits
        .parse()
        .map_err(|_| Error::invalid_input(path, "frame number too large"))?;
    Ok(Some(k))
}

/// The files `<dir>/<prefix><k><ext>` (`ext` one of `exts`), in order of `k`
/// (numerically, so 10 follows 9). A frame number two files share (`_7` and `_07`, or
/// `.bgeo` and `.bgeo.gz`) is refused, naming both: either could be the frame.
fn find_series(dir: &Path, prefix: &str, exts: &[&str]) -> Result<Vec<PathBuf>> {
    let listing = |e| Error::io(dir, "listing the directory", e);
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(listing)? {
        let p = entry.map_err(listing)?.path();
        let ours = p
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with(prefix));
        if ours && let Some(k) = frame_number(&p, exts)? {
            files.push((k, p));
        }
    }
    if files.is_empty() {
        let names = exts
            .iter()
            .map(|e| format!("`{prefix}<k>{e}`"))
            .collect::<Vec<_>>();
        let what = format!("no {} files in the directory", names.join(" or "));
        return Err(Error::format(dir, what));
    }
    files.sort();
    if let Some(w) = files.windows(2).find(|w| w[0].0 == w[1].0) {
        let (a, b) = (w[0].1.display(), w[1].1.display());
        return Err(Error::format(
            dir,
            format!("frame {} appears twice: {a} and {b}", w[0].0),
        ));
    }
    Ok(files.into_iter().map(|(_, p)| p).collect())
}

/// A sequence of frames, one file each, in the given order; frame ids are the trailing
/// numbers of the file names (SPlisHSPlasH counts exported frames from 1).
fn read_series(
    paths: &[impl AsRef<Path>],
    exts: &[&str],
    read_frame: impl Fn(&Path) -> Result<vtk::Particles>,
) -> Result<Frames> {
    let mut frames = Frames::default();
    for p in paths {
        let p = p.as_ref();
        let id = frame_number(p, exts)?.ok_or_else(|| {
            let want = format!(
                "file name has no trailing frame number (expected `..._<k>{}`)",
                exts[0]
            );
            Error::invalid_input(p, want)
        })?;
        let (x, v) = read_frame(p)?;
        frames.positions.push(x);
        frames.velocities.push(v);
        frames.frame_ids.push(id);
    }
    Ok(frames)
}
