//! PyTorch's `torch.save` zip format (PyTorch ≥ 1.6): `<archive>/data.pkl`, a pickle of
//! the saved object whose tensors refer by persistent id to raw storages
//! `<archive>/data/<key>`. Read here: a state_dict (an `OrderedDict` or dict of name →
//! tensor) of contiguous float32 tensors. Legacy (pre-zip) files, other dtypes, views with
//! strides and objects other than tensors are refused by name.

use std::collections::HashMap;
use std::path::Path;

use super::pickle::{self, Value};
use super::zip::{ZipArchive, ZipError, ZipErrorKind};
use super::{ImportError, ImportErrorKind as K, Tensor};

fn zip_error(path: &Path, e: ZipError, tensor: Option<&str>) -> ImportError {
    let entry = match (tensor, e.entry) {
        (Some(t), Some(z)) => Some(format!("tensor `{t}` (zip entry `{z}`)")),
        (None, Some(z)) => Some(format!("zip entry `{z}`")),
        (_, None) => Some("zip directory".to_string()),
    };
    let kind = match e.kind {
        ZipErrorKind::Truncated(m) => K::Truncated(m),
        ZipErrorKind::Checksum(m) => K::Checksum(m),
        ZipErrorKind::Unsupported(m) => K::Unsupported(m),
        ZipErrorKind::Format(m) => K::Format(m),
    };
    ImportError::new(path, entry, kind)
}

/// A tensor of the pickle before its storage is read.
struct TensorRef {
    storage_type: String,
    key: String,
    storage_numel: u64,
    offset: u64,
    shape: Vec<usize>,
    stride: Vec<i64>,
}

fn ints(v: &Value) -> Option<Vec<i64>> {
    match v {
        Value::Tuple(t) => t.iter().map(Value::as_int).collect(),
        _ => None,
    }
}

/// `torch._utils._rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks[,
/// metadata])` (or `_rebuild_parameter(tensor, requires_grad, hooks)` around it).
fn tensor_ref(v: &Value) -> Result<TensorRef, String> {
    let Value::Call { module, name, args } = v else {
        return Err(format!("is {}, not a tensor", v.kind()));
    };
    match (module.as_str(), name.as_str()) {
        ("torch._utils", "_rebuild_parameter")
        | ("torch._utils", "_rebuild_parameter_with_state") => {
            return args
                .first()
                .ok_or_else(|| "a parameter without its tensor".to_string())
                .and_then(tensor_ref);
        }
        ("torch._utils", "_rebuild_tensor_v2") => {}
        _ => {
            return Err(format!(
                "is built by {module}.{name}, which this reader does not know (it reads float32 tensors saved by torch.save)"
            ));
        }
    }
    if !(6..=7).contains(&args.len()) {
        return Err(format!(
            "_rebuild_tensor_v2 with {} arguments, expected 6 or 7",
            args.len()
        ));
    }
    let Value::Persistent(pid) = &args[0] else {
        return Err(format!(
            "its storage is {}, not a persistent id",
            args[0].kind()
        ));
    };
    let storage = match &**pid {
        Value::Tuple(t) if t.len() == 5 && t[0].as_str() == Some("storage") => t,
        other => {
            return Err(format!(
                "its storage id is {}, expected ('storage', type, key, location, size)",
                other.kind()
            ));
        }
    };
    let storage_type = match &storage[1] {
        Value::Global { module, name } if module == "torch" => name.clone(),
        other => return Err(format!("its storage type is {}", other.kind())),
    };
    let key = storage[2]
        .as_str()
        .ok_or("its storage key is not a string")?
        .to_string();
    let storage_numel = storage[4]
        .as_int()
        .and_then(|n| u64::try_from(n).ok())
        .ok_or("its storage size is not a count")?;
    let offset = args[1]
        .as_int()
        .and_then(|n| u64::try_from(n).ok())
        .ok_or("its storage offset is not a count")?;
    let shape = ints(&args[2])
        .and_then(|s| {
            s.into_iter()
                .map(|d| usize::try_from(d).ok())
                .collect::<Option<Vec<_>>>()
        })
        .ok_or("its size is not a tuple of counts")?;
    let stride = ints(&args[3]).ok_or("its stride is not a tuple of integers")?;
    if stride.len() != shape.len() {
        return Err(format!("size {shape:?} with stride {stride:?}"));
    }
    Ok(TensorRef {
        storage_type,
        key,
        storage_numel,
        offset,
        shape,
        stride,
    })
}

/// Row-major strides: what a tensor without a view's layout has (size-1 axes may carry any
/// stride).
fn contiguous(shape: &[usize], stride: &[i64]) -> bool {
    let mut expect: i64 = 1;
    for (&n, &s) in shape.iter().zip(stride).rev() {
        if n != 1 && s != expect {
            return false;
        }
        expect = expect.saturating_mul(n as i64);
    }
    true
}

/// Reads the state_dict saved in the `torch.save` zip at `path`: every tensor by name, in
/// the file's order.
pub fn read_state_dict(path: &Path) -> Result<Vec<(String, Tensor)>, ImportError> {
    let bytes = super::read_file(path)?;
    if !bytes.starts_with(b"PK\x03\x04") {
        let hint = if bytes.starts_with(&[0x80]) {
            "a pickle stream: the legacy torch.save format (PyTorch < 1.6); load it in \
             PyTorch and save it again to get a zip"
        } else {
            "expected a torch.save zip archive (it starts with PK)"
        };
        return Err(ImportError::new(
            path,
            None,
            K::Format(format!("not a zip archive: {hint}")),
        ));
    }
    let zip = ZipArchive::new(&bytes).map_err(|e| zip_error(path, e, None))?;
    // Every entry sits under one folder, the archive's name (the file's stem when saved).
    let pkls: Vec<&str> = zip
        .entries()
        .iter()
        .map(|e| e.name.as_str())
        .filter(|n| n.ends_with("/data.pkl") && n.matches('/').count() == 1)
        .collect();
    let [pkl_name] = pkls[..] else {
        return Err(ImportError::new(
            path,
            Some("zip directory".into()),
            K::Format(format!(
                "expected one `<archive>/data.pkl`, found {}",
                if pkls.is_empty() {
                    "none".to_string()
                } else {
                    pkls.join(", ")
                }
            )),
        ));
    };
    let archive = &pkl_name[..pkl_name.len() - "data.pkl".len()];
    let read = |name: &str, tensor: Option<&str>| -> Result<Option<Vec<u8>>, ImportError> {
        zip.find(name)
            .map(|e| zip.read(e).map_err(|err| zip_error(path, err, tensor)))
            .transpose()
    };
    if let Some(order) = read(&format!("{archive}byteorder"), None)?
        && order.trim_ascii() != b"little"
    {
        return Err(ImportError::new(
            path,
            Some(format!("zip entry `{archive}byteorder`")),
            K::Unsupported(format!(
                "byte order `{}`; only little-endian files are read",
                String::from_utf8_lossy(&order)
            )),
        ));
    }
    let pkl = read(pkl_name, None)?.expect("found above");
    let pkl_entry = || Some(format!("zip entry `{pkl_name}`"));
    let value = pickle::load(&pkl).map_err(|e| {
        let kind = if e.message.contains("without STOP") || e.message.contains("past the end") {
            K::Truncated(e.to_string())
        } else {
            K::Format(e.to_string())
        };
        ImportError::new(path, pkl_entry(), kind)
    })?;
    let Value::Dict(dict) = value else {
        return Err(ImportError::new(
            path,
            pkl_entry(),
            K::Unsupported(format!(
                "the saved object is {}, not a state_dict (save model.state_dict())",
                value.kind()
            )),
        ));
    };
    let dict = dict.borrow();
    let mut refs = Vec::with_capacity(dict.len());
    for (k, v) in dict.iter() {
        let Some(name) = k.as_str() else {
            return Err(ImportError::new(
                path,
                pkl_entry(),
                K::Format(format!(
                    "a state_dict key that is {}, not a string",
                    k.kind()
                )),
            ));
        };
        let t = tensor_ref(v).map_err(|m| {
            ImportError::new(path, Some(format!("tensor `{name}`")), K::Unsupported(m))
        })?;
        refs.push((name.to_string(), t));
    }
    // Storages may be shared between tensors: read each once.
    let mut storages: HashMap<String, Vec<u8>> = HashMap::new();
    let mut out = Vec::with_capacity(refs.len());
    for (name, t) in refs {
        let entry = |what: &str| Some(format!("tensor `{name}`{what}"));
        if t.storage_type != "FloatStorage" {
            return Err(ImportError::new(
                path,
                entry(""),
                K::Unsupported(format!(
                    "storage type torch.{}; only float32 (torch.FloatStorage) is read",
                    t.storage_type
                )),
            ));
        }
        if !contiguous(&t.shape, &t.stride) {
            return Err(ImportError::new(
                path,
                entry(""),
                K::Unsupported(format!(
                    "size {:?} with stride {:?} is not contiguous (save a .contiguous() copy)",
                    t.shape, t.stride
                )),
            ));
        }
        let data_name = format!("{archive}data/{}", t.key);
        if !storages.contains_key(&t.key) {
            let Some(raw) = read(&data_name, Some(&name))? else {
                return Err(ImportError::new(
                    path,
                    entry(&format!(" (zip entry `{data_name}`)")),
                    K::Missing("its storage is not in the archive".into()),
                ));
            };
            if raw.len() as u64 != t.storage_numel * 4 {
                return Err(ImportError::new(
                    path,
                    entry(&format!(" (zip entry `{data_name}`)")),
                    K::Format(format!(
                        "the storage holds {} bytes, the pickle says {} floats",
                        raw.len(),
                        t.storage_numel
                    )),
                ));
            }
            storages.insert(t.key.clone(), raw);
        }
        let raw = &storages[&t.key];
        let n: usize = t.shape.iter().product();
        let start = t.offset as usize;
        if start as u64 + n as u64 > t.storage_numel {
            return Err(ImportError::new(
                path,
                entry(""),
                K::Format(format!(
                    "{n} floats from offset {start} run past its storage of {} floats",
                    t.storage_numel
                )),
            ));
        }
        let data = raw[start * 4..(start + n) * 4]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        out.push((
            name,
            Tensor {
                shape: t.shape,
                data,
            },
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model_import::zip::tests::build_zip;

    fn pkl(tensors: &[(&str, &str, &[u8], &[u8])]) -> Vec<u8> {
        // OrderedDict of name → _rebuild_tensor_v2(('storage', FloatStorage, key, 'cpu', n),
        // 0, size, stride, False, OrderedDict()); size/stride given as pickled tuples.
        let mut p = b"\x80\x02ccollections\nOrderedDict\nq\x00)R(".to_vec();
        for (name, key, size, stride) in tensors {
            p.push(b'X');
            p.extend((name.len() as u32).to_le_bytes());
            p.extend(name.as_bytes());
            p.extend(b"ctorch._utils\n_rebuild_tensor_v2\n((X\x07\x00\x00\x00storagectorch\nFloatStorage\nX");
            p.extend((key.len() as u32).to_le_bytes());
            p.extend(key.as_bytes());
            p.extend(b"X\x03\x00\x00\x00cpuK\x06tQK\x00");
            p.extend(*size);
            p.extend(*stride);
            p.extend(b"\x89h\x00)RtR");
        }
        p.extend(b"u.");
        p
    }

    fn floats(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn write(name: &str, zip: &[u8]) -> std::path::PathBuf {
        let p = std::env::temp_dir().join(format!("lf-torch-zip-{name}-{}.pt", std::process::id()));
        std::fs::write(&p, zip).unwrap();
        p
    }

    #[test]
    fn a_hand_built_state_dict_reads_back() {
        let six = floats(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let p = pkl(&[
            ("w", "0", b"K\x02K\x03\x86", b"K\x03K\x01\x86"),
            ("b", "1", b"K\x06\x85", b"K\x01\x85"),
        ]);
        let zip = build_zip(&[
            ("m/data.pkl", &p),
            ("m/byteorder", b"little"),
            ("m/data/0", &six),
            ("m/data/1", &six),
        ]);
        let path = write("ok", &zip);
        let sd = read_state_dict(&path).unwrap();
        assert_eq!(sd.len(), 2);
        assert_eq!((sd[0].0.as_str(), &sd[0].1.shape[..]), ("w", &[2, 3][..]));
        assert_eq!(sd[0].1.data, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(sd[1].1.shape, [6]);
        std::fs::remove_file(&path).unwrap();

        // A transposed view (stride (1, 2)) is refused by name.
        let p = pkl(&[("w", "0", b"K\x02K\x03\x86", b"K\x01K\x02\x86")]);
        let zip = build_zip(&[("m/data.pkl", &p), ("m/data/0", &six)]);
        let path = write("strided", &zip);
        let e = read_state_dict(&path).unwrap_err().to_string();
        assert!(
            e.contains("tensor `w`") && e.contains("not contiguous"),
            "{e}"
        );
        std::fs::remove_file(&path).unwrap();

        // Big-endian files are refused.
        let zip = build_zip(&[
            ("m/data.pkl", &p),
            ("m/byteorder", b"big"),
            ("m/data/0", &six),
        ]);
        let path = write("big", &zip);
        let e = read_state_dict(&path).unwrap_err().to_string();
        assert!(
            e.contains("m/byteorder") && e.contains("byte order `big`"),
            "{e}"
        );
        std::fs::remove_file(&path).unwrap();
    }
}
