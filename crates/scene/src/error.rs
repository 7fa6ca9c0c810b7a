//! The crate's one error type. Every message names the file, the field (where there is
//! one) and what was expected, e.g.
//! `assets/scenes/example.json: walls[0].path: cannot open meshes/box.obj: No such file or directory (os error 2)`.

use std::fmt;
use std::path::{Path, PathBuf};

/// An error while reading a scene or a mesh, or while turning either into particles.
#[derive(Debug)]
pub struct SceneError {
    /// The file the error is about: the scene JSON, or the OBJ when a mesh was loaded on its own.
    pub file: PathBuf,
    /// JSON path of the offending field (`walls[0].path`, `fluids[1].step`), if there is one.
    pub field: Option<String>,
    pub kind: ErrorKind,
}

/// What went wrong. Paths inside are the ones as written in the scene (relative to it).
#[derive(Debug)]
pub enum ErrorKind {
    /// A file could not be read.
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The JSON is malformed or does not have the scene's shape (serde's message, 1-based line/column).
    Json {
        line: usize,
        column: usize,
        message: String,
    },
    /// The OBJ could not be parsed.
    Obj { path: PathBuf, message: String },
    /// The mesh has no triangles.
    EmptyMesh { path: PathBuf },
    /// The mesh (a wall) has too little surface area for a single boundary particle.
    ZeroArea {
        path: PathBuf,
        area: f64,
        radius: f64,
    },
    /// A fluid mesh is not closed (some edge is not shared by exactly two consistently
    /// oriented triangles), so it has no inside to fill.
    OpenMesh {
        path: PathBuf,
        boundary_edges: usize,
        nonmanifold_edges: usize,
        misoriented_edges: usize,
    },
    /// A closed fluid mesh that holds no grid point at the particle spacing.
    NoFluidParticles { path: PathBuf, radius: f64 },
    /// A number that is NaN, infinite, or out of the f32 range.
    NonFinite { value: f64 },
    /// A value that parsed but makes no sense (step 0, stop <= start, radius <= 0, ...).
    Invalid { expected: String },
    /// The scene would sample more particles than the caller's limit (estimated from the
    /// meshes' areas and volumes before any sampling).
    TooManyParticles {
        boundary: usize,
        fluid: usize,
        max: usize,
    },
}

impl SceneError {
    pub(crate) fn new(file: &Path, field: Option<String>, kind: ErrorKind) -> Self {
        SceneError {
            file: file.to_path_buf(),
            field,
            kind,
        }
    }

    /// Re-attributes an error about a mesh file to the scene file and field that named it.
    pub(crate) fn in_scene(mut self, scene_file: &Path, field: String) -> Self {
        self.file = scene_file.to_path_buf();
        self.field = Some(field);
        self
    }
}

/// Reads a whole text file; a failure names the file.
pub(crate) fn read_text(path: &Path) -> Result<String, SceneError> {
    std::fs::read_to_string(path).map_err(|source| {
        SceneError::new(
            path,
            None,
            ErrorKind::Io {
                path: path.to_path_buf(),
                source,
            },
        )
    })
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let ErrorKind::Json { line, column, .. } = &self.kind {
            write!(f, ":{line}:{column}")?;
        }
        if let Some(field) = &self.field {
            write!(f, ": {field}")?;
        }
        write!(f, ": {}", self.kind)
    }
}

impl fmt::Display for ErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ErrorKind::Io { path, source } => write!(f, "cannot open {}: {source}", path.display()),
            ErrorKind::Json { message, .. } => write!(f, "{message}"),
            ErrorKind::Obj { path, message } => {
                write!(f, "cannot parse OBJ {}: {message}", path.display())
            }
            ErrorKind::EmptyMesh { path } => {
                write!(
                    f,
                    "mesh {} has no triangles; expected a triangle mesh",
                    path.display()
                )
            }
            ErrorKind::ZeroArea { path, area, radius } => write!(
                f,
                "mesh {} has surface area {area} m², expected at least enough for one boundary \
                 particle of radius {radius} (π·r²/1.9)",
                path.display()
            ),
            ErrorKind::OpenMesh {
                path,
                boundary_edges,
                nonmanifold_edges,
                misoriented_edges,
            } => {
                write!(
                    f,
                    "fluid mesh {} is not closed ({boundary_edges} boundary edges, \
                     {nonmanifold_edges} edges shared by more than two triangles, \
                     {misoriented_edges} edges with inconsistent orientation); expected a closed, \
                     consistently oriented surface",
                    path.display()
                )
            }
            ErrorKind::NoFluidParticles { path, radius } => write!(
                f,
                "fluid mesh {} holds no particle on a grid of spacing {} (2·radius); expected a \
                 larger volume",
                path.display(),
                2.0 * radius
            ),
            ErrorKind::NonFinite { value } => {
                // `:e`: the value is huge or not finite; 1e300 in full is 301 digits.
                write!(
                    f,
                    "expected a finite number in the f32 range, got {value:e}"
                )
            }
            ErrorKind::Invalid { expected } => write!(f, "expected {expected}"),
            ErrorKind::TooManyParticles {
                boundary,
                fluid,
                max,
            } => write!(
                f,
                "the scene would have about {} particles ({boundary} boundary from the walls' \
                 areas, {fluid} fluid from the fluids' volumes), more than the limit of {max}; \
                 use smaller meshes or a larger particle_radius, or raise --particles-max",
                boundary + fluid
            ),
        }
    }
}

impl std::error::Error for SceneError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.kind {
            ErrorKind::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}
