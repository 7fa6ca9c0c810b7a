//! TensorFlow's tensor bundle (the V2 checkpoint format, `tensorflow/core/util/
//! tensor_bundle`): `<prefix>.index`, a sorted string table ([`super::sstable`]) whose empty
//! key holds a `BundleHeaderProto` and every other key a `BundleEntryProto` (dtype, shape,
//! shard, offset, size, masked CRC-32C), and the shards `<prefix>.data-NNNNN-of-MMMMM` of
//! raw little-endian tensors. Float tensors are read and each one's CRC-32C checked;
//! sliced (partitioned) variables, big-endian bundles and other dtypes are refused.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use super::sstable::{TableErrorKind, read_table};
use super::{ImportError, ImportErrorKind as K, Tensor, crc32c};
use crate::protobuf::{Decoder, Value};

/// `DT_FLOAT` of TensorFlow's `DataType` enum.
pub const DT_FLOAT: i32 = 1;

/// TensorFlow's name of a `DataType` value, for messages.
pub fn dtype_name(dtype: i32) -> String {
    let name = match dtype {
        1 => "DT_FLOAT",
        2 => "DT_DOUBLE",
        3 => "DT_INT32",
        4 => "DT_UINT8",
        5 => "DT_INT16",
        6 => "DT_INT8",
        7 => "DT_STRING",
        9 => "DT_INT64",
        10 => "DT_BOOL",
        14 => "DT_BFLOAT16",
        19 => "DT_HALF",
        20 => "DT_RESOURCE",
        21 => "DT_VARIANT",
        _ => return format!("dtype {dtype}"),
    };
    name.to_string()
}

/// One tensor's record in the index.
#[derive(Clone, Debug, PartialEq)]
pub struct BundleEntry {
    pub dtype: i32,
    pub shape: Vec<usize>,
    pub shard_id: u32,
    pub offset: u64,
    pub size: u64,
    /// Masked CRC-32C of the tensor's bytes.
    pub crc32c: u32,
    /// Whether the entry is a slice of a partitioned variable (not read).
    pub sliced: bool,
}

/// An opened bundle: its index, parsed and checked; the data is read per tensor.
#[derive(Debug)]
pub struct TfBundle {
    prefix: PathBuf,
    index_path: PathBuf,
    num_shards: u32,
    entries: BTreeMap<String, BundleEntry>,
}

fn proto<'a>(bytes: &'a [u8]) -> Result<Vec<(u32, Value<'a>)>, String> {
    Decoder::new(bytes).collect()
}

fn varint(v: &Value<'_>, what: &str) -> Result<u64, String> {
    match v {
        Value::Varint(x) => Ok(*x),
        other => Err(format!(
            "{what} is {}, expected a varint",
            other.wire_name()
        )),
    }
}

fn parse_shape(bytes: &[u8]) -> Result<Vec<usize>, String> {
    let mut dims = Vec::new();
    for (field, v) in proto(bytes)? {
        match (field, v) {
            (2, Value::Len(dim)) => {
                let mut size = 0i64;
                for (f, v) in proto(dim)? {
                    if f == 1 {
                        size = varint(&v, "a dimension's size")? as i64;
                    }
                }
                dims.push(
                    usize::try_from(size).map_err(|_| format!("a dimension of size {size}"))?,
                );
            }
            (3, Value::Varint(1)) => return Err("the shape has unknown rank".into()),
            _ => {}
        }
    }
    Ok(dims)
}

fn parse_entry(bytes: &[u8]) -> Result<BundleEntry, String> {
    let mut e = BundleEntry {
        dtype: 0,
        shape: Vec::new(),
        shard_id: 0,
        offset: 0,
        size: 0,
        crc32c: 0,
        sliced: false,
    };
    for (field, v) in proto(bytes)? {
        match field {
            1 => e.dtype = varint(&v, "dtype")? as i32,
            2 => match v {
                Value::Len(s) => e.shape = parse_shape(s)?,
                other => return Err(format!("shape is {}", other.wire_name())),
            },
            3 => e.shard_id = varint(&v, "shard_id")? as u32,
            4 => e.offset = varint(&v, "offset")?,
            5 => e.size = varint(&v, "size")?,
            6 => match v {
                Value::Fixed32(b) => e.crc32c = u32::from_le_bytes(b),
                other => return Err(format!("crc32c is {}, expected fixed32", other.wire_name())),
            },
            7 => e.sliced = true,
            _ => {}
        }
    }
    Ok(e)
}

impl TfBundle {
    /// The bundle named by `path`: its prefix (`ckpt`), its index (`ckpt.index`) or one of
    /// its data shards (`ckpt.data-00000-of-00001`).
    pub fn prefix_of(path: &Path) -> PathBuf {
        let s = path.as_os_str().to_string_lossy();
        if let Some(p) = s.strip_suffix(".index") {
            return PathBuf::from(p);
        }
        if let Some((p, tail)) = s.rsplit_once(".data-")
            && tail.len() == 14
            && tail[..5].bytes().all(|b| b.is_ascii_digit())
            && &tail[5..9] == "-of-"
            && tail[9..].bytes().all(|b| b.is_ascii_digit())
        {
            return PathBuf::from(p);
        }
        path.to_path_buf()
    }

    /// Opens the bundle of `path` (see [`TfBundle::prefix_of`]), reading and checking its
    /// whole index.
    pub fn open(path: &Path) -> Result<Self, ImportError> {
        let prefix = Self::prefix_of(path);
        let mut index_path = prefix.clone().into_os_string();
        index_path.push(".index");
        let index_path = PathBuf::from(index_path);
        let bytes = super::read_file(&index_path)?;
        let table = read_table(&bytes).map_err(|e| {
            let kind = match e.kind {
                TableErrorKind::Truncated(m) => K::Truncated(m),
                TableErrorKind::Checksum(m) => K::Checksum(m),
                TableErrorKind::Unsupported(m) => K::Unsupported(m),
                TableErrorKind::Format(m) => K::Format(m),
            };
            ImportError::new(&index_path, Some(e.place), kind)
        })?;
        let mut num_shards = None;
        let mut entries = BTreeMap::new();
        for (key, value) in table {
            let Ok(key) = String::from_utf8(key) else {
                return Err(ImportError::new(
                    &index_path,
                    None,
                    K::Format("a key that is not UTF-8".into()),
                ));
            };
            if key.is_empty() {
                let header = (|| -> Result<u32, String> {
                    let mut shards = 1;
                    for (field, v) in proto(&value)? {
                        match field {
                            1 => shards = varint(&v, "num_shards")? as u32,
                            2 if varint(&v, "endianness")? != 0 => {
                                return Err(
                                    "the bundle is big-endian; only little-endian bundles are read"
                                        .into(),
                                );
                            }
                            _ => {}
                        }
                    }
                    Ok(shards)
                })();
                let header = header.map_err(|m| {
                    ImportError::new(&index_path, Some("bundle header".into()), K::Unsupported(m))
                })?;
                num_shards = Some(header);
                continue;
            }
            let entry = parse_entry(&value).map_err(|m| {
                ImportError::new(&index_path, Some(format!("entry `{key}`")), K::Format(m))
            })?;
            entries.insert(key, entry);
        }
        let Some(num_shards) = num_shards else {
            return Err(ImportError::new(
                &index_path,
                Some("bundle header".into()),
                K::Missing("the index has no header (empty key): not a tensor bundle".into()),
            ));
        };
        if let Some((key, e)) = entries.iter().find(|(_, e)| e.shard_id >= num_shards) {
            return Err(ImportError::new(
                &index_path,
                Some(format!("entry `{key}`")),
                K::Format(format!(
                    "shard {} of a {num_shards}-shard bundle",
                    e.shard_id
                )),
            ));
        }
        Ok(Self {
            prefix,
            index_path,
            num_shards,
            entries,
        })
    }

    /// The index file read.
    pub fn index_path(&self) -> &Path {
        &self.index_path
    }

    /// Every entry by key (the header excluded).
    pub fn entries(&self) -> &BTreeMap<String, BundleEntry> {
        &self.entries
    }

    /// The data file of shard `id`.
    pub fn shard_path(&self, id: u32) -> PathBuf {
        let mut p = self.prefix.clone().into_os_string();
        p.push(format!(".data-{id:05}-of-{:05}", self.num_shards));
        PathBuf::from(p)
    }

    /// Reads the float tensor `key` from its shard and checks its CRC-32C.
    pub fn read_f32(&self, key: &str) -> Result<Tensor, ImportError> {
        let name = || Some(format!("entry `{key}`"));
        let Some(e) = self.entries.get(key) else {
            return Err(ImportError::new(
                &self.index_path,
                name(),
                K::Missing("not in the index".into()),
            ));
        };
        if e.dtype != DT_FLOAT {
            return Err(ImportError::new(
                &self.index_path,
                name(),
                K::Unsupported(format!(
                    "{}; only DT_FLOAT tensors are read",
                    dtype_name(e.dtype)
                )),
            ));
        }
        if e.sliced {
            return Err(ImportError::new(
                &self.index_path,
                name(),
                K::Unsupported("a partitioned (sliced) variable".into()),
            ));
        }
        let n: u64 = e.shape.iter().map(|&d| d as u64).product();
        if e.size != n * 4 {
            return Err(ImportError::new(
                &self.index_path,
                name(),
                K::Format(format!(
                    "{} bytes for shape {:?} of float32",
                    e.size, e.shape
                )),
            ));
        }
        let data_path = self.shard_path(e.shard_id);
        let mut f =
            File::open(&data_path).map_err(|err| ImportError::io(&data_path, "opening", err))?;
        let len = f
            .metadata()
            .map_err(|err| ImportError::io(&data_path, "reading its size", err))?
            .len();
        if e.offset.checked_add(e.size).is_none_or(|end| end > len) {
            return Err(ImportError::new(
                &data_path,
                name(),
                K::Truncated(format!(
                    "its {} bytes at byte {} run past the end of the file ({len} bytes)",
                    e.size, e.offset
                )),
            ));
        }
        let mut bytes = vec![0u8; e.size as usize];
        f.seek(SeekFrom::Start(e.offset))
            .and_then(|_| f.read_exact(&mut bytes))
            .map_err(|err| ImportError::io(&data_path, format!("reading entry `{key}`"), err))?;
        let crc = crc32c::mask(crc32c::crc32c(&bytes));
        if crc != e.crc32c {
            return Err(ImportError::new(
                &data_path,
                name(),
                K::Checksum(format!(
                    "masked CRC-32C of its {} bytes at byte {} is {crc:#010x}, the index says {:#010x} (the file is corrupt)",
                    e.size, e.offset, e.crc32c
                )),
            ));
        }
        let data = bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        Ok(Tensor {
            shape: e.shape.clone(),
            data,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model_import::sstable::tests::build_table;
    use crate::protobuf::Encoder;

    #[test]
    fn a_hand_built_bundle_reads_back_and_checks_its_crc() {
        let dir = std::env::temp_dir().join(format!("lf-tf-bundle-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let prefix = dir.join("ckpt");
        let data: Vec<u8> = [0.5f32, -1.0, 2.0, 8.0]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let mut header = Encoder::new();
        header.varint(1, 1);
        let mut entry = Encoder::new();
        entry.varint(1, DT_FLOAT as u64);
        entry.message(2, |s| {
            s.message(2, |d| d.varint(1, 2));
            s.message(2, |d| d.varint(1, 1));
        });
        entry.varint(4, 4);
        entry.varint(5, 8);
        entry.fixed32(6, crc32c::mask(crc32c::crc32c(&data[4..12])));
        let (header, entry) = (header.into_bytes(), entry.into_bytes());
        let index = build_table(
            &[(b"", &header), (b"w/.ATTRIBUTES/VARIABLE_VALUE", &entry)],
            8,
        );
        std::fs::write(dir.join("ckpt.index"), &index).unwrap();
        std::fs::write(dir.join("ckpt.data-00000-of-00001"), &data).unwrap();

        for name in ["ckpt", "ckpt.index", "ckpt.data-00000-of-00001"] {
            let b = TfBundle::open(&dir.join(name)).unwrap();
            assert_eq!(b.shard_path(0), dir.join("ckpt.data-00000-of-00001"));
            let t = b.read_f32("w/.ATTRIBUTES/VARIABLE_VALUE").unwrap();
            assert_eq!((t.shape, t.data), (vec![2, 1], vec![-1.0, 2.0]));
        }
        let mut bad = data.clone();
        bad[9] ^= 0x40;
        std::fs::write(dir.join("ckpt.data-00000-of-00001"), &bad).unwrap();
        let e = TfBundle::open(&prefix)
            .unwrap()
            .read_f32("w/.ATTRIBUTES/VARIABLE_VALUE");
        let e = e.unwrap_err().to_string();
        assert!(
            e.contains("ckpt.data-00000-of-00001: entry `w/") && e.contains("CRC-32C"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
