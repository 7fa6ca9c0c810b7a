//! The CConv release's training records (`datasets/create_physics_records.py`): a
//! zstd-compressed msgpack array with one map per frame (`pos`, `vel`, `m`, `viscosity`,
//! `frame_id`, `scene_id`, and `box`, `box_normals` on the first frame only). Arrays are
//! msgpack-numpy maps with byte-string keys `nd`, `type`, `kind`, `shape`, `data`.
//!
//! The msgpack subset those files use is decoded here by hand (no extension types).

use std::path::Path;

use super::Frames;
use crate::error::{Error, Result};

#[derive(Debug)]
enum Value<'a> {
    Nil,
    Bool(bool),
    Int(i128),
    Float(f64),
    Str(&'a [u8]),
    Bin(&'a [u8]),
    Array(Vec<Value<'a>>),
    Map(Vec<(Value<'a>, Value<'a>)>),
}

struct Decoder<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Decoder<'a> {
    fn take(&mut self, n: usize) -> std::result::Result<&'a [u8], String> {
        if n > self.bytes.len() - self.pos {
            return Err(format!(
                "truncated msgpack: {n} bytes needed at offset {} of {}",
                self.pos,
                self.bytes.len()
            ));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn uint(&mut self, n: usize) -> std::result::Result<u64, String> {
        Ok(self.take(n)?.iter().fold(0u64, |a, &b| (a << 8) | b as u64))
    }

    fn value(&mut self) -> std::result::Result<Value<'a>, String> {
        let tag = self.take(1)?[0];
        Ok(match tag {
            0x00..=0x7f => Value::Int(tag as i128),
            0xe0..=0xff => Value::Int(tag as i8 as i128),
            0x80..=0x8f => self.map((tag & 0x0f) as usize)?,
            0x90..=0x9f => self.array((tag & 0x0f) as usize)?,
            0xa0..=0xbf => Value::Str(self.take((tag & 0x1f) as usize)?),
            0xc0 => Value::Nil,
            0xc2 => Value::Bool(false),
            0xc3 => Value::Bool(true),
            0xc4..=0xc6 => {
                let n = self.uint(1 << (tag - 0xc4))? as usize;
                Value::Bin(self.take(n)?)
            }
            0xca => Value::Float(f32::from_bits(self.uint(4)? as u32) as f64),
            0xcb => Value::Float(f64::from_bits(self.uint(8)?)),
            0xcc..=0xcf => Value::Int(self.uint(1 << (tag - 0xcc))? as i128),
            0xd0..=0xd3 => {
                let n = 1 << (tag - 0xd0);
                let u = self.uint(n)?;
                // Sign-extend from n bytes.
                let shift = 64 - 8 * n as u32;
                Value::Int((((u << shift) as i64) >> shift) as i128)
            }
            0xd9..=0xdb => {
                let n = self.uint(1 << (tag - 0xd9))? as usize;
                Value::Str(self.take(n)?)
            }
            0xdc | 0xdd => {
                let n = self.uint(2 << (tag - 0xdc))? as usize;
                self.array(n)?
            }
            0xde | 0xdf => {
                let n = self.uint(2 << (tag - 0xde))? as usize;
                self.map(n)?
            }
            _ => {
                return Err(format!(
                    "unsupported msgpack type byte 0x{tag:02x} at offset {}",
                    self.pos - 1
                ));
            }
        })
    }

    fn array(&mut self, n: usize) -> std::result::Result<Value<'a>, String> {
        // Cap the preallocation: a corrupt length must not allocate gigabytes.
        let mut v = Vec::with_capacity(n.min(1024));
        for _ in 0..n {
            v.push(self.value()?);
        }
        Ok(Value::Array(v))
    }

    fn map(&mut self, n: usize) -> std::result::Result<Value<'a>, String> {
        let mut v = Vec::with_capacity(n.min(1024));
        for _ in 0..n {
            let k = self.value()?;
            v.push((k, self.value()?));
        }
        Ok(Value::Map(v))
    }
}

/// msgpack-numpy writes keys as byte strings; plain strings are accepted too.
fn get<'v, 'a>(map: &'v [(Value<'a>, Value<'a>)], key: &str) -> Option<&'v Value<'a>> {
    map.iter()
        .find(|(k, _)| matches!(k, Value::Str(s) | Value::Bin(s) if *s == key.as_bytes()))
        .map(|(_, v)| v)
}

fn keys(map: &[(Value, Value)]) -> Vec<String> {
    map.iter()
        .map(|(k, _)| match k {
            Value::Str(s) | Value::Bin(s) => String::from_utf8_lossy(s).into_owned(),
            other => format!("{other:?}"),
        })
        .collect()
}

/// A decoded msgpack-numpy array: its shape and its values widened to f64.
struct NdArray {
    shape: Vec<usize>,
    values: Vec<f64>,
}

fn ndarray(v: &Value) -> std::result::Result<NdArray, String> {
    let Value::Map(m) = v else {
        return Err(format!("expected a msgpack-numpy map, found {v:?}"));
    };
    let field = |k: &str| {
        get(m, k).ok_or_else(|| format!("msgpack-numpy key `{k}` missing (has {:?})", keys(m)))
    };
    let nd = matches!(field("nd")?, Value::Bool(true));
    let (Value::Str(ty) | Value::Bin(ty)) = field("type")? else {
        return Err("msgpack-numpy `type` is not a string".into());
    };
    let ty = String::from_utf8_lossy(ty);
    let (Value::Bin(data) | Value::Str(data)) = field("data")? else {
        return Err("msgpack-numpy `data` is not a byte string".into());
    };
    let shape = if nd {
        let Value::Array(s) = field("shape")? else {
            return Err("msgpack-numpy `shape` is not an array".into());
        };
        s.iter()
            .map(|d| match d {
                Value::Int(i) if *i >= 0 => Ok(*i as usize),
                _ => Err(format!("msgpack-numpy `shape` entry {d:?} is not a size")),
            })
            .collect::<std::result::Result<Vec<_>, _>>()?
    } else {
        Vec::new()
    };
    let size: usize = match ty.as_ref() {
        "<f4" | "<i4" | "<u4" => 4,
        "<f8" | "<i8" | "<u8" => 8,
        _ => {
            return Err(format!(
                "unsupported numpy dtype `{ty}` (expected little-endian <f4, <f8, <i4, <i8)"
            ));
        }
    };
    let count: usize = shape.iter().product();
    if data.len() != count * size {
        return Err(format!(
            "`data` has {} bytes, expected {} for shape {shape:?} of `{ty}`",
            data.len(),
            count * size
        ));
    }
    let values = data
        .chunks_exact(size)
        .map(|c| match ty.as_ref() {
            "<f4" => f32::from_le_bytes(c.try_into().unwrap()) as f64,
            "<i4" => i32::from_le_bytes(c.try_into().unwrap()) as f64,
            "<u4" => u32::from_le_bytes(c.try_into().unwrap()) as f64,
            "<f8" => f64::from_le_bytes(c.try_into().unwrap()),
            "<i8" => i64::from_le_bytes(c.try_into().unwrap()) as f64,
            _ => u64::from_le_bytes(c.try_into().unwrap()) as f64,
        })
        .collect();
    Ok(NdArray { shape, values })
}

fn points(v: &Value) -> std::result::Result<Vec<[f32; 3]>, String> {
    let a = ndarray(v)?;
    if a.shape.len() != 2 || a.shape[1] != 3 {
        return Err(format!("shape {:?}, expected [N, 3]", a.shape));
    }
    Ok(a.values
        .chunks_exact(3)
        .map(|c| [c[0] as f32, c[1] as f32, c[2] as f32])
        .collect())
}

/// Reads one `.msgpack.zst` record file: every frame's `pos`, `vel` and `frame_id`, and
/// the first frame's `box` and `box_normals` (absent there → `None`).
pub fn read_dlf_record(path: impl AsRef<Path>) -> Result<Frames> {
    let path = path.as_ref();
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, "opening the file", e))?;
    let bytes = zstd::decode_all(file).map_err(|e| {
        Error::format(
            path,
            format!("not a complete zstd stream (expected a .msgpack.zst record): {e}"),
        )
    })?;
    let mut d = Decoder {
        bytes: &bytes,
        pos: 0,
    };
    let root = d
        .value()
        .map_err(|e| Error::format(path, format!("decoding the msgpack record: {e}")))?;
    let Value::Array(frames_in) = root else {
        return Err(Error::format(
            path,
            format!(
                "msgpack root is {}, expected an array of frame maps",
                kind(&root)
            ),
        ));
    };
    let mut frames = Frames::default();
    for (i, f) in frames_in.iter().enumerate() {
        let Value::Map(m) = f else {
            return Err(Error::format(
                path,
                format!("frame {i}: expected a map, found {}", kind(f)),
            ));
        };
        let field = |k: &str| {
            get(m, k).ok_or_else(|| {
                Error::format(
                    path,
                    format!("frame {i}: key `{k}` missing (has {:?})", keys(m)),
                )
            })
        };
        let err =
            |k: &'static str| move |e: String| Error::format(path, format!("frame {i} `{k}`: {e}"));
        let x = points(field("pos")?).map_err(err("pos"))?;
        let v = points(field("vel")?).map_err(err("vel"))?;
        if x.len() != v.len() {
            return Err(Error::format(
                path,
                format!(
                    "frame {i}: `vel` has {} rows, expected {} like `pos`",
                    v.len(),
                    x.len()
                ),
            ));
        }
        let id = match field("frame_id")? {
            Value::Int(n) => i64::try_from(*n).ok(),
            Value::Float(f) if f.fract() == 0.0 => Some(*f as i64),
            other => ndarray(other)
                .map_err(err("frame_id"))?
                .values
                .first()
                .map(|&f| f as i64),
        }
        .ok_or_else(|| {
            Error::format(
                path,
                format!("frame {i} `frame_id`: expected an integer scalar"),
            )
        })?;
        if i == 0 {
            if let Some(b) = get(m, "box") {
                frames.box_positions = Some(points(b).map_err(err("box"))?);
            }
            if let Some(b) = get(m, "box_normals") {
                frames.box_normals = Some(points(b).map_err(err("box_normals"))?);
            }
        }
        frames.positions.push(x);
        frames.velocities.push(v);
        frames.frame_ids.push(id);
    }
    if let (Some(b), Some(n)) = (&frames.box_positions, &frames.box_normals)
        && b.len() != n.len()
    {
        return Err(Error::format(
            path,
            format!(
                "frame 0: `box_normals` has {} rows, expected {} like `box`",
                n.len(),
                b.len()
            ),
        ));
    }
    Ok(frames)
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Nil => "nil",
        Value::Bool(_) => "a bool",
        Value::Int(_) => "an integer",
        Value::Float(_) => "a float",
        Value::Str(_) => "a string",
        Value::Bin(_) => "a byte string",
        Value::Array(_) => "an array",
        Value::Map(_) => "a map",
    }
}
