//! partio's BGEO particle files (SPlisHSPlasH's `enablePartioExport`): Houdini's classic
//! binary geometry format, version 5, as partio's `src/lib/io/BGEO.cpp` reads and writes
//! it. SPlisHSPlasH calls `Partio::write(name, data, true)`, so its `.bgeo` files are
//! gzip-compressed despite the name; compression is detected from the gzip magic bytes
//! (`1f 8b`), not from the extension, and plain files are read as they are.
//!
//! Layout, all big-endian:
//!
//! ```text
//! "Bgeo" 'V' i32 version (= 5)
//! i32 nPoints nPrims nPointGroups nPrimGroups nPointAttrib nVertexAttrib nPrimAttrib nAttrib
//! nPointAttrib × attribute definition:
//!     u16 name length, name bytes, u16 size (values per point), i32 type
//!     type 0 float, 1 int, 5 vector: `size` 4-byte default values
//!     type 4 indexed string: i32 count, then count × (u16 length, bytes)
//! nPoints × point: 4 f32 position x y z w (partio writes w = 1), then each attribute's
//!     `size` 32-bit values in definition order
//! nPrimAttrib definitions, nPrims primitives (partio writes none; a particle primitive
//!     0x8000 is skipped), nAttrib detail definitions and one row of their values,
//! 0x00 0xff (partio's end marker; optional here)
//! ```
//!
//! Groups, vertex attributes and Houdini's `string` type (2) are not used by partio and
//! are refused by name. [`read_bgeo_frame`] takes `velocity` (or Houdini's `v`) and sorts
//! by `id` when the file has it (SPlisHSPlasH writes `id`; without it the file order is kept).

use std::io::Read;
use std::path::{Path, PathBuf};

use super::Frames;
use super::vtk::Particles;
use crate::error::{Error, Result};

/// The attribute types partio knows (Houdini's type codes in [`BgeoType::houdini`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BgeoType {
    Float,
    Int,
    Vector,
    IndexedString,
}

impl BgeoType {
    /// Houdini's code for the type: 0 float, 1 int, 4 index (indexed string), 5 vector.
    pub fn houdini(self) -> i32 {
        match self {
            BgeoType::Float => 0,
            BgeoType::Int => 1,
            BgeoType::IndexedString => 4,
            BgeoType::Vector => 5,
        }
    }

    fn from_houdini(code: i32) -> Option<Self> {
        Some(match code {
            0 => BgeoType::Float,
            1 => BgeoType::Int,
            4 => BgeoType::IndexedString,
            5 => BgeoType::Vector,
            _ => return None,
        })
    }
}

/// One point (or detail) attribute with its values.
#[derive(Clone, Debug, PartialEq)]
pub struct BgeoAttribute {
    pub name: String,
    pub kind: BgeoType,
    /// Values per point.
    pub size: usize,
    /// `size` raw 32-bit words per point: f32 bits (float, vector), i32 (int) or an index
    /// into `strings` (indexed string).
    pub words: Vec<u32>,
    /// The string table of an indexed-string attribute (empty otherwise).
    pub strings: Vec<String>,
}

impl BgeoAttribute {
    /// The words as f32 (meaningful for float and vector attributes).
    pub fn floats(&self) -> Vec<f32> {
        self.words.iter().map(|&w| f32::from_bits(w)).collect()
    }

    /// The words as i32 (meaningful for int and indexed-string attributes).
    pub fn ints(&self) -> Vec<i32> {
        self.words.iter().map(|&w| w as i32).collect()
    }
}

/// The points of a BGEO file.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct BgeoPoints {
    /// x, y, z, w per point.
    pub positions: Vec<[f32; 4]>,
    /// Point attributes other than the position, in file order.
    pub attributes: Vec<BgeoAttribute>,
    /// Detail (per-file) attributes, one value row each.
    pub detail: Vec<BgeoAttribute>,
}

impl BgeoPoints {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// The point attribute called `name`.
    pub fn attribute(&self, name: &str) -> Option<&BgeoAttribute> {
        self.attributes.iter().find(|a| a.name == name)
    }
}

struct Cursor<'a> {
    path: &'a Path,
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, len: usize, what: &str) -> Result<&'a [u8]> {
        let left = self.bytes.len() - self.pos;
        if len > left {
            return Err(Error::format(
                self.path,
                format!(
                    "truncated BGEO file: {what} needs {len} bytes at offset {}, only {left} remain",
                    self.pos
                ),
            ));
        }
        let out = &self.bytes[self.pos..self.pos + len];
        self.pos += len;
        Ok(out)
    }

    fn u16(&mut self, what: &str) -> Result<u16> {
        Ok(u16::from_be_bytes(self.take(2, what)?.try_into().unwrap()))
    }

    fn i32(&mut self, what: &str) -> Result<i32> {
        Ok(i32::from_be_bytes(self.take(4, what)?.try_into().unwrap()))
    }

    /// A non-negative i32 count.
    fn count(&mut self, what: &str) -> Result<usize> {
        let at = self.pos;
        let n = self.i32(what)?;
        usize::try_from(n).map_err(|_| {
            Error::format(
                self.path,
                format!("{what} at offset {at} is {n}, expected a count >= 0"),
            )
        })
    }

    /// Houdini's string: u16 length and the bytes.
    fn string(&mut self, what: &str) -> Result<String> {
        let n = self.u16(&format!("{what} (length)"))? as usize;
        let raw = self.take(n, what)?;
        Ok(String::from_utf8_lossy(raw).into_owned())
    }

    fn left(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn err(&self, what: impl Into<String>) -> Error {
        Error::format(self.path, what.into())
    }
}

/// Attribute definitions of one section (`section` names it in messages: "point").
fn definitions(c: &mut Cursor<'_>, n: usize, section: &str) -> Result<Vec<BgeoAttribute>> {
    let mut out = Vec::with_capacity(n.min(1024));
    for i in 0..n {
        let name = c.string(&format!("{section} attribute {i} name"))?;
        let what = format!("{section} attribute `{name}`");
        let size = c.u16(&format!("{what} size"))? as usize;
        let at = c.pos;
        let code = c.i32(&format!("{what} type"))?;
        let kind = BgeoType::from_houdini(code).ok_or_else(|| {
            c.err(match code {
                2 => format!(
                    "{what} at offset {at} has Houdini type 2 (string), which partio cannot \
                     store; expected 0 float, 1 int, 4 indexed string or 5 vector"
                ),
                _ => format!(
                    "{what} at offset {at} has unknown type {code}; expected 0 float, 1 int, \
                     4 indexed string or 5 vector"
                ),
            })
        })?;
        let mut strings = Vec::new();
        if kind == BgeoType::IndexedString {
            let k = c.count(&format!("{what} string count"))?;
            for j in 0..k {
                strings.push(c.string(&format!("{what} string {j}"))?);
            }
        } else {
            c.take(4 * size, &format!("{what} default values"))?;
        }
        out.push(BgeoAttribute {
            name,
            kind,
            size,
            words: Vec::new(),
            strings,
        });
    }
    Ok(out)
}

/// The file's bytes, gunzipped when they start with the gzip magic.
fn load(path: &Path) -> Result<Vec<u8>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, "reading the file", e))?;
    if bytes.starts_with(&[0x1f, 0x8b]) {
        let mut out = Vec::new();
        flate2::read::MultiGzDecoder::new(&bytes[..])
            .read_to_end(&mut out)
            .map_err(|e| Error::format(path, format!("gzip stream: corrupt or truncated ({e})")))?;
        Ok(out)
    } else {
        Ok(bytes)
    }
}

/// Reads a BGEO file (plain or gzip-compressed).
pub fn read_bgeo(path: impl AsRef<Path>) -> Result<BgeoPoints> {
    let path = path.as_ref();
    parse_bgeo(&load(path)?, path)
}

/// Parses uncompressed BGEO bytes; `path` names the file in messages.
pub fn parse_bgeo(bytes: &[u8], path: &Path) -> Result<BgeoPoints> {
    let mut c = Cursor {
        path,
        bytes,
        pos: 0,
    };
    let magic = c.take(4, "the magic `Bgeo`")?;
    if magic != b"Bgeo" {
        let hint = if magic == [0x7f, b'N', b'S', b'J'] {
            " (this is Houdini's newer JSON-based bgeo; partio and this reader need the \
             classic format, `.bhclassic`)"
        } else {
            ""
        };
        return Err(c.err(format!(
            "not a BGEO file: magic is {magic:02x?}, expected `Bgeo`{hint}"
        )));
    }
    let v = c.take(1, "the version character `V`")?[0];
    let version = c.i32("header field `version`")?;
    if v != b'V' || version != 5 {
        return Err(c.err(format!(
            "header field `version`: {:?}{version}, expected V5 (partio's only version)",
            v as char
        )));
    }
    let mut header = [0usize; 8];
    let names = [
        "nPoints",
        "nPrims",
        "nPointGroups",
        "nPrimGroups",
        "nPointAttrib",
        "nVertexAttrib",
        "nPrimAttrib",
        "nAttrib",
    ];
    for (h, name) in header.iter_mut().zip(names) {
        *h = c.count(&format!("header field `{name}`"))?;
    }
    let [
        n_points,
        n_prims,
        n_point_groups,
        n_prim_groups,
        n_point_attr,
        n_vertex_attr,
        n_prim_attr,
        n_attr,
    ] = header;
    for (n, name) in [
        (n_point_groups, "nPointGroups"),
        (n_prim_groups, "nPrimGroups"),
    ] {
        if n != 0 {
            return Err(c.err(format!(
                "header field `{name}` is {n}: groups are not supported (partio writes 0)"
            )));
        }
    }
    if n_vertex_attr != 0 && n_prims != 0 {
        return Err(c.err(format!(
            "header field `nVertexAttrib` is {n_vertex_attr}: vertex attributes are not \
             supported (partio writes 0)"
        )));
    }

    let mut attributes = definitions(&mut c, n_point_attr, "point")?;
    let row: usize = 4 + attributes.iter().map(|a| a.size).sum::<usize>();
    // Checked before allocating: a corrupt count must not ask for terabytes.
    let need = n_points.saturating_mul(row).saturating_mul(4);
    if need > c.left() {
        return Err(c.err(format!(
            "truncated BGEO file: point data ({n_points} points × {row} values) needs {need} \
             bytes at offset {}, only {} remain",
            c.pos,
            c.left()
        )));
    }
    let mut positions = Vec::with_capacity(n_points);
    for a in &mut attributes {
        a.words.reserve(n_points * a.size);
    }
    let word = |b: &[u8], k: usize| u32::from_be_bytes(b[4 * k..4 * k + 4].try_into().unwrap());
    for i in 0..n_points {
        let b = c.take(4 * row, &format!("point {i}"))?;
        positions.push([0, 1, 2, 3].map(|k| f32::from_bits(word(b, k))));
        let mut k = 4;
        for a in &mut attributes {
            a.words.extend((k..k + a.size).map(|j| word(b, j)));
            k += a.size;
        }
    }
    for a in &attributes {
        if a.kind == BgeoType::IndexedString
            && let Some(&w) = a.words.iter().find(|&&w| w as usize >= a.strings.len())
        {
            return Err(c.err(format!(
                "point attribute `{}`: string index {} but the table has {} strings",
                a.name,
                w as i32,
                a.strings.len()
            )));
        }
    }

    // Primitives: partio writes none; a particle system primitive is skipped as partio does.
    let prim_attrs = definitions(&mut c, n_prim_attr, "primitive")?;
    let prim_row: usize = prim_attrs.iter().map(|a| a.size).sum();
    for i in 0..n_prims {
        let at = c.pos;
        let ty = c.i32(&format!("primitive {i} type"))?;
        if ty != 0x8000 {
            return Err(c.err(format!(
                "primitive {i} at offset {at} has type {ty:#x}; only particle systems \
                 (0x8000) are supported"
            )));
        }
        let size = c.count(&format!("primitive {i} vertex count"))?;
        let index = if n_points >= 1 << 16 { 4 } else { 2 };
        c.take(
            size.saturating_mul(index),
            &format!("primitive {i} vertices"),
        )?;
        c.take(4 * prim_row, &format!("primitive {i} attributes"))?;
    }

    let mut detail = definitions(&mut c, n_attr, "detail")?;
    for a in &mut detail {
        let b = c.take(4 * a.size, &format!("detail attribute `{}` values", a.name))?;
        a.words = (0..a.size).map(|k| word(b, k)).collect();
    }
    Ok(BgeoPoints {
        positions,
        attributes,
        detail,
    })
}

/// One frame: positions and velocities (`velocity`, else `v`), sorted by the `id`
/// attribute when there is one.
pub fn read_bgeo_frame(path: impl AsRef<Path>) -> Result<Particles> {
    let path = path.as_ref();
    let points = read_bgeo(path)?;
    bgeo_particles(&points, path)
}

/// [`read_bgeo_frame`] on already read points; `path` names the file in messages.
pub fn bgeo_particles(points: &BgeoPoints, path: &Path) -> Result<Particles> {
    let n = points.len();
    let names: Vec<&str> = points.attributes.iter().map(|a| a.name.as_str()).collect();
    let velocity = ["velocity", "v"]
        .iter()
        .find_map(|name| points.attribute(name))
        .ok_or_else(|| {
            Error::format(
                path,
                format!(
                    "attribute `velocity` missing (expected a 3-component vector or float \
                     attribute `velocity` or `v`; the file has {names:?})"
                ),
            )
        })?;
    if velocity.size != 3 || !matches!(velocity.kind, BgeoType::Vector | BgeoType::Float) {
        return Err(Error::format(
            path,
            format!(
                "attribute `{}` is {:?} with {} components, expected a 3-component vector",
                velocity.name, velocity.kind, velocity.size
            ),
        ));
    }
    let v = velocity.floats();
    let mut order: Vec<usize> = (0..n).collect();
    if let Some(id) = points.attribute("id") {
        if id.size != 1 || id.kind != BgeoType::Int {
            return Err(Error::format(
                path,
                format!(
                    "attribute `id` is {:?} with {} components, expected one int",
                    id.kind, id.size
                ),
            ));
        }
        let ids = id.ints();
        // Seen in SPlisHSPlasH 2.19's partio export (shared/fixtures/formats): the x word of every point holds the bits of
        // its id (x = 0, 1e-45, 3e-45, ...). Real coordinates are never all such denormals.
        if n >= 2 && (points.positions.iter().zip(&ids)).all(|(p, &id)| p[0].to_bits() == id as u32)
        {
            return Err(Error::format(
                path,
                "attribute `position`: the x coordinate of every point equals the bits of its \
                 `id` (as in SPlisHSPlasH 2.19's partio export of the shared fixtures): the x coordinates are lost; \
                 re-export, or use SPlisHSPlasH's VTK export",
            ));
        }
        order.sort_by_key(|&i| ids[i]);
        if let Some(w) = order.windows(2).find(|w| ids[w[0]] == ids[w[1]]) {
            return Err(Error::format(
                path,
                format!("attribute `id`: particle id {} appears twice", ids[w[0]]),
            ));
        }
    }
    let positions = order
        .iter()
        .map(|&i| {
            let p = points.positions[i];
            [p[0], p[1], p[2]]
        })
        .collect();
    let velocities = order
        .iter()
        .map(|&i| [v[3 * i], v[3 * i + 1], v[3 * i + 2]])
        .collect();
    Ok((positions, velocities))
}

/// partio's names; gzip is detected from the bytes, not the name.
const BGEO: &[&str] = &[".bgeo", ".bgeo.gz"];

/// The files `<dir>/<prefix><k>.bgeo` (or `.bgeo.gz`), in order of `k` (a repeated `k`
/// is refused).
pub fn find_bgeo_series(dir: impl AsRef<Path>, prefix: &str) -> Result<Vec<PathBuf>> {
    super::find_series(dir.as_ref(), prefix, BGEO)
}

/// The frames of `paths` in the given order, ids the trailing numbers of the file names.
pub fn read_bgeo_series(paths: &[impl AsRef<Path>]) -> Result<Frames> {
    super::read_series(paths, BGEO, |p| read_bgeo_frame(p))
}
