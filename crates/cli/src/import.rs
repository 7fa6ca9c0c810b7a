//! `lf import`: another tool's particle files → one dataset file in the `lf_data` layout
//! (`/fluid` x,y,z,vx,vy,vz per frame at `frame_id / fps` s, `/boundary` when the source
//! has one, metadata `lfluids.dataset`), the same layout `lf generate` writes per scene.
//!
//! ```text
//! lf import --format vtk  --from DIR  --out scene.mcap   SPlisHSPlasH VTK, <prefix><k>.vtk
//! lf import --format bgeo --from DIR  --out scene.mcap   partio BGEO, <prefix><k>.bgeo[.gz]
//! lf import --format dlf  --from FILE --out scene.mcap   a CConv .msgpack.zst record
//! ```
//!
//! Without `--prefix` a directory must hold one series (one file-name prefix before the
//! frame number); with several, the error lists them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use lf_data::{
    DatasetSource, find_bgeo_series, find_vtk_series, read_bgeo_series, read_dlf_record,
    read_vtk_series, write_dataset,
};

use crate::CliResult;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// SPlisHSPlasH's legacy binary VTK export, one file per frame.
    Vtk,
    /// partio BGEO (SPlisHSPlasH's partio export), one file per frame, gzip or plain.
    Bgeo,
    /// The CConv release's zstd-compressed msgpack training record (one file).
    Dlf,
}

impl Format {
    /// `source_format` in the dataset metadata.
    fn source_name(self) -> &'static str {
        match self {
            Format::Vtk => "splishsplash-vtk",
            Format::Bgeo => "splishsplash-partio-bgeo",
            Format::Dlf => "dlf-msgpack-zst",
        }
    }

    /// The file-name endings of one frame file.
    fn extensions(self) -> &'static [&'static str] {
        match self {
            Format::Vtk => &[".vtk"],
            Format::Bgeo => &[".bgeo.gz", ".bgeo"],
            Format::Dlf => &[".msgpack.zst"],
        }
    }
}

#[derive(clap::Args)]
pub struct Args {
    /// A directory of frame files (vtk, bgeo) or one record file (dlf).
    #[arg(long)]
    from: PathBuf,
    /// The source format.
    #[arg(long, value_enum)]
    format: Format,
    /// The dataset file to write (atomically: nothing appears unless it is complete).
    #[arg(long)]
    out: PathBuf,
    /// File-name prefix before the frame number (e.g. `ParticleData_Fluid_`); needed only
    /// when the directory holds several series.
    #[arg(long)]
    prefix: Option<String>,
    /// Frames per second: frame k is written at k / fps s (SPlisHSPlasH's default 50).
    #[arg(long, default_value_t = lf_data::import::dataset::DEFAULT_FPS)]
    fps: f64,
}

/// The prefixes of the numbered series in `dir` (file name minus extension and trailing
/// frame number), with their file counts.
fn series_prefixes(dir: &Path, format: Format) -> CliResult<BTreeMap<String, usize>> {
    let entries = std::fs::read_dir(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut out = BTreeMap::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(stem) = format
            .extensions()
            .iter()
            .find_map(|ext| name.strip_suffix(ext))
        else {
            continue;
        };
        let prefix = stem.trim_end_matches(|c: char| c.is_ascii_digit());
        if prefix.len() < stem.len() {
            *out.entry(prefix.to_string()).or_default() += 1;
        }
    }
    Ok(out)
}

fn choose_prefix(a: &Args) -> CliResult<String> {
    if let Some(p) = &a.prefix {
        return Ok(p.clone());
    }
    let found = series_prefixes(&a.from, a.format)?;
    let ext = a.format.extensions()[a.format.extensions().len() - 1];
    match found.len() {
        0 => Err(format!(
            "{}: no `<name><k>{ext}` frame files for --format {:?}",
            a.from.display(),
            a.format
        )
        .into()),
        1 => Ok(found.into_keys().next().expect("one entry")),
        _ => Err(format!(
            "{}: several series ({}); choose one with --prefix",
            a.from.display(),
            found
                .iter()
                .map(|(p, n)| format!("`{p}` {n} files"))
                .collect::<Vec<_>>()
                .join(", ")
        )
        .into()),
    }
}

pub fn run(a: Args) -> CliResult {
    eprintln!("adapter: none (import runs on the CPU)");
    lf_data::atomic::check_target(&a.out).map_err(|e| format!("--out: {e}"))?;
    if !(a.fps.is_finite() && a.fps > 0.0) {
        return Err(format!("--fps: expected a positive rate, got {}", a.fps).into());
    }
    if !a.from.exists() {
        return Err(format!("--from {}: no such file or directory", a.from.display()).into());
    }
    let (frames, files) = match a.format {
        Format::Vtk | Format::Bgeo => {
            if !a.from.is_dir() {
                return Err(format!(
                    "--from {}: expected a directory of {:?} frame files",
                    a.from.display(),
                    a.format
                )
                .into());
            }
            let prefix = choose_prefix(&a)?;
            let (files, frames) = if a.format == Format::Vtk {
                let files = find_vtk_series(&a.from, &prefix)?;
                let frames = read_vtk_series(&files)?;
                (files, frames)
            } else {
                let files = find_bgeo_series(&a.from, &prefix)?;
                let frames = read_bgeo_series(&files)?;
                (files, frames)
            };
            (frames, files)
        }
        Format::Dlf => {
            if a.from.is_dir() {
                return Err(format!(
                    "--from {}: expected one .msgpack.zst record file, not a directory",
                    a.from.display()
                )
                .into());
            }
            let frames = read_dlf_record(&a.from)?;
            (frames, vec![a.from.clone()])
        }
    };
    if let Some(parent) = a.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| format!("{}: {e}", parent.display()))?;
    }
    let source = DatasetSource {
        format: a.format.source_name().into(),
        files: files.clone(),
        fps: a.fps,
    };
    write_dataset(&a.out, &frames, &source)?;
    eprintln!(
        "wrote {}: {} frames of {} particles{} from {} file(s) ({})",
        a.out.display(),
        frames.len(),
        frames.positions.first().map_or(0, Vec::len),
        frames
            .box_positions
            .as_ref()
            .map_or(String::new(), |b| format!(", {} boundary points", b.len())),
        files.len(),
        a.format.source_name()
    );
    Ok(())
}
