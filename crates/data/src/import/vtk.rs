//! SPlisHSPlasH's legacy VTK particle files (`enableVTKExport`): an ASCII header, then
//! `BINARY` sections of big-endian arrays (`POINTS`, `CELLS`, `CELL_TYPES`,
//! `POINT_DATA` with `SCALARS`/`VECTORS`/`FIELD` attributes). Reads positions, `id` and
//! `velocity`; other attributes (e.g. `density`) are parsed and ignored.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::Frames;
use crate::error::{Error, Result};

/// One attribute array, widened to f64 (exact for the f32 and 32-bit integer types).
struct Array {
    components: usize,
    values: Vec<f64>,
}

struct Cursor<'a> {
    path: &'a Path,
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    /// The next non-empty ASCII line (binary blocks end with a newline, so blank lines
    /// between sections are skipped), or `None` at the end of the file.
    fn line(&mut self) -> Option<String> {
        while self.pos < self.bytes.len() {
            let rest = &self.bytes[self.pos..];
            let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
            self.pos += (end + 1).min(rest.len());
            let line = String::from_utf8_lossy(&rest[..end]).trim().to_string();
            if !line.is_empty() {
                return Some(line);
            }
        }
        None
    }

    fn expect_line(&mut self, what: &str) -> Result<String> {
        self.line().ok_or_else(|| {
            Error::format(
                self.path,
                format!("truncated VTK file: ended where {what} was expected"),
            )
        })
    }

    fn take(&mut self, len: usize, what: &str) -> Result<&'a [u8]> {
        let left = self.bytes.len() - self.pos;
        if len > left {
            return Err(Error::format(
                self.path,
                format!(
                    "truncated VTK file: {what} needs {len} bytes at offset {}, only {left} remain",
                    self.pos
                ),
            ));
        }
        let out = &self.bytes[self.pos..self.pos + len];
        self.pos += len;
        Ok(out)
    }

    /// `count` big-endian values of VTK type `ty`.
    fn array(&mut self, ty: &str, count: usize, what: &str) -> Result<Vec<f64>> {
        let size = match ty {
            "float" | "int" | "unsigned_int" => 4,
            "double" | "long" | "unsigned_long" | "vtktypeint64" | "vtktypeuint64" => 8,
            "short" | "unsigned_short" => 2,
            "char" | "unsigned_char" | "bit" => 1,
            _ => {
                return Err(Error::format(
                    self.path,
                    format!("{what}: unsupported VTK data type `{ty}`"),
                ));
            }
        };
        let raw = self.take(count.saturating_mul(size), what)?;
        let values = raw
            .chunks_exact(size)
            .map(|c| match (ty, size) {
                ("float", _) => f32::from_be_bytes(c.try_into().unwrap()) as f64,
                ("int", _) => i32::from_be_bytes(c.try_into().unwrap()) as f64,
                ("unsigned_int", _) => u32::from_be_bytes(c.try_into().unwrap()) as f64,
                ("double", _) => f64::from_be_bytes(c.try_into().unwrap()),
                ("unsigned_long" | "vtktypeuint64", _) => {
                    u64::from_be_bytes(c.try_into().unwrap()) as f64
                }
                (_, 8) => i64::from_be_bytes(c.try_into().unwrap()) as f64,
                ("short", _) => i16::from_be_bytes(c.try_into().unwrap()) as f64,
                (_, 2) => u16::from_be_bytes(c.try_into().unwrap()) as f64,
                ("char", _) => c[0] as i8 as f64,
                _ => c[0] as f64,
            })
            .collect();
        Ok(values)
    }
}

fn parse_count(path: &Path, line: &str, token: Option<&str>) -> Result<usize> {
    token.and_then(|t| t.parse().ok()).ok_or_else(|| {
        Error::format(
            path,
            format!("VTK line `{line}`: expected a non-negative count"),
        )
    })
}

/// One frame's positions and velocities, in the same particle order.
pub type Particles = (Vec<[f32; 3]>, Vec<[f32; 3]>);

/// One frame: positions and velocities, sorted by the `id` attribute.
pub fn read_vtk_frame(path: impl AsRef<Path>) -> Result<Particles> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, "reading the file", e))?;
    let mut c = Cursor {
        path,
        bytes: &bytes,
        pos: 0,
    };
    let magic = c.expect_line("the `# vtk DataFile Version` header")?;
    if !magic.starts_with("# vtk DataFile Version") {
        return Err(Error::format(
            path,
            format!(
                "not a legacy VTK file: first line is `{}`, expected `# vtk DataFile Version ...`",
                magic.chars().take(40).collect::<String>()
            ),
        ));
    }
    c.expect_line("the title line")?;
    let encoding = c.expect_line("`BINARY`")?;
    if encoding != "BINARY" {
        return Err(Error::format(
            path,
            format!("VTK encoding is `{encoding}`, expected `BINARY` (SPlisHSPlasH's export)"),
        ));
    }
    let mut points: Option<Vec<f64>> = None;
    let mut n_point_data = None;
    let mut attributes: BTreeMap<String, Array> = BTreeMap::new();
    while let Some(line) = c.line() {
        let mut t = line.split_whitespace();
        match t.next().unwrap_or("") {
            "DATASET" => {}
            "POINTS" => {
                let n = parse_count(path, &line, t.next())?;
                let ty = t.next().unwrap_or("float");
                points = Some(c.array(ty, n * 3, "POINTS")?);
            }
            "CELLS" => {
                let _ = parse_count(path, &line, t.next())?;
                let size = parse_count(path, &line, t.next())?;
                c.take(size * 4, "CELLS")?;
            }
            "CELL_TYPES" => {
                let n = parse_count(path, &line, t.next())?;
                c.take(n * 4, "CELL_TYPES")?;
            }
            "POINT_DATA" => n_point_data = Some(parse_count(path, &line, t.next())?),
            "SCALARS" | "VECTORS" => {
                let n = n_point_data.ok_or_else(|| {
                    Error::format(path, format!("VTK `{line}` before POINT_DATA"))
                })?;
                let vectors = line.starts_with("VECTORS");
                let name = t.next().unwrap_or("").to_string();
                let ty = t.next().unwrap_or("float").to_string();
                let components = if vectors {
                    3
                } else {
                    t.next()
                        .map_or(Ok(1), |s| parse_count(path, &line, Some(s)))?
                };
                if !vectors {
                    let lut = c.expect_line(&format!("LOOKUP_TABLE after `{line}`"))?;
                    if !lut.starts_with("LOOKUP_TABLE") {
                        return Err(Error::format(
                            path,
                            format!("VTK attribute `{name}`: expected LOOKUP_TABLE, found `{lut}`"),
                        ));
                    }
                }
                let values = c.array(&ty, n * components, &format!("attribute `{name}`"))?;
                attributes.insert(name, Array { components, values });
            }
            "FIELD" => {
                let count = parse_count(path, &line, t.nth(1))?;
                for _ in 0..count {
                    let head = c.expect_line(&format!("an array of `{line}`"))?;
                    let f: Vec<&str> = head.split_whitespace().collect();
                    if f.len() != 4 {
                        return Err(Error::format(
                            path,
                            format!(
                                "VTK FIELD array header `{head}`: expected `<name> <components> <tuples> <type>`"
                            ),
                        ));
                    }
                    let components = parse_count(path, &head, Some(f[1]))?;
                    let tuples = parse_count(path, &head, Some(f[2]))?;
                    let values =
                        c.array(f[3], components * tuples, &format!("attribute `{}`", f[0]))?;
                    attributes.insert(f[0].to_string(), Array { components, values });
                }
            }
            // Unknown sections cannot be skipped without knowing their size.
            other => {
                return Err(Error::format(
                    path,
                    format!("unsupported VTK section `{other}` at offset {}", c.pos),
                ));
            }
        }
    }
    let points =
        points.ok_or_else(|| Error::format(path, "VTK file has no POINTS section".to_string()))?;
    let n = points.len() / 3;
    let names: Vec<&str> = attributes.keys().map(String::as_str).collect();
    let get = |name: &str, components: usize, what: &str| -> Result<&Array> {
        match attributes.get(name) {
            Some(a) if a.components == components && a.values.len() == n * components => Ok(a),
            Some(a) => Err(Error::format(
                path,
                format!(
                    "attribute `{name}` has {} values of {} components, expected {n} {what}",
                    a.values.len() / a.components.max(1),
                    a.components
                ),
            )),
            None => Err(Error::format(
                path,
                format!("attribute `{name}` missing (expected {what}; the file has {names:?})"),
            )),
        }
    };
    let ids = &get("id", 1, "particle ids (unsigned_int)")?.values;
    let velocity = &get("velocity", 3, "3-component float velocities")?.values;
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| ids[a].total_cmp(&ids[b]));
    if let Some(w) = order.windows(2).find(|w| ids[w[0]] == ids[w[1]]) {
        return Err(Error::format(
            path,
            format!("attribute `id`: particle id {} appears twice", ids[w[0]]),
        ));
    }
    let pick = |v: &[f64], i: usize| [v[3 * i] as f32, v[3 * i + 1] as f32, v[3 * i + 2] as f32];
    let positions = order.iter().map(|&i| pick(&points, i)).collect();
    let velocities = order.iter().map(|&i| pick(velocity, i)).collect();
    Ok((positions, velocities))
}

/// The files `<dir>/<prefix><k>.vtk`, in order of `k` (a repeated `k` is refused).
pub fn find_vtk_series(dir: impl AsRef<Path>, prefix: &str) -> Result<Vec<PathBuf>> {
    super::find_series(dir.as_ref(), prefix, &[".vtk"])
}

/// The frames of `paths` in the given order, ids the trailing numbers of the file names.
pub fn read_vtk_series(paths: &[impl AsRef<Path>]) -> Result<Frames> {
    super::read_series(paths, &[".vtk"], |p| read_vtk_frame(p))
}
