//! DMCF's `Liquid3d` checkpoint (`checkpoints/Liquid3d/ckpt`, a TF object-based
//! checkpoint) → the engine's names, as `shared/spec/dmcf.md` §6 gives them: 49 tensors,
//! 275,084 floats. Each variable is reachable in the object graph by two paths (e.g.
//! `model/fluid_convs` and `model/_all_convs/0/1`); TensorFlow stores it under the first
//! found, listed first here, and either is accepted.

use super::{ImportError, ImportErrorKind, ImportedTensor, TfBundle};

/// The suffix of a variable's value in an object-based checkpoint.
pub const VALUE_SUFFIX: &str = "/.ATTRIBUTES/VARIABLE_VALUE";

/// Output channels of the HRNet layers per scale (`layer_channels[:-1]` of Liquid3d.yml):
/// layer 1 → scales 0, 1, 2; layer 2 → 0, 1, 2; layer 3 → scale 0.
pub const LAYER_CHANNELS: [&[usize]; 4] = [&[8], &[16, 8, 4], &[32, 16, 8], &[32]];

/// One model variable: the engine's name, the checkpoint paths that hold it (without
/// [`VALUE_SUFFIX`]), its shape.
#[derive(Clone, Debug, PartialEq)]
pub struct Variable {
    pub name: String,
    pub paths: Vec<String>,
    pub shape: Vec<usize>,
}

/// The 49 model variables in the spec's table order.
pub fn variables() -> Vec<Variable> {
    let mut v = Vec::new();
    let mut layer = |name: &str, paths: [String; 2], kernel: Vec<usize>, bias: bool| {
        let out = *kernel.last().unwrap();
        let leaf = |p: &String, l: &str| format!("{p}/{l}");
        v.push(Variable {
            name: format!("{name}.kernel"),
            paths: paths.iter().map(|p| leaf(p, "kernel")).collect(),
            shape: kernel,
        });
        if bias {
            v.push(Variable {
                name: format!("{name}.bias"),
                paths: paths.iter().map(|p| leaf(p, "bias")).collect(),
                shape: vec![out],
            });
        }
    };
    let conv = |cin: usize, cout: usize| vec![4, 4, 4, cin, cout];
    let c0 = LAYER_CHANNELS[0][0];
    // The input layer: 4 input features ([1, v] or [1, n]) to 8 channels each.
    layer(
        "fluid_conv",
        ["model/fluid_convs".into(), "model/_all_convs/0/1".into()],
        conv(4, c0),
        true,
    );
    layer(
        "obs_conv",
        ["model/obs_convs".into(), "model/_all_convs/1/1".into()],
        conv(4, c0),
        true,
    );
    layer(
        "fluid_dense",
        ["model/fluid_dense".into(), "model/fluid_dense".into()],
        vec![4, c0],
        true,
    );
    layer(
        "obs_dense",
        ["model/obs_dense".into(), "model/obs_dense".into()],
        vec![4, c0],
        true,
    );
    // HRNet: conv{i}{s}0_{l} from scale l to scale s; _all_convs counts on from 2.
    let mut all = 2;
    let mut cin: Vec<usize> = vec![3 * c0];
    for (i, outs) in LAYER_CHANNELS.iter().enumerate().skip(1) {
        for (s, &cout) in outs.iter().enumerate() {
            for (l, &ci) in cin.iter().enumerate() {
                let paths = [
                    format!("model/_all_convs/{all}/1"),
                    format!("model/convs/{}/{s}/0/{l}", i - 1),
                ];
                layer(&format!("conv{i}{s}0_{l}"), paths, conv(ci, cout), true);
                all += 1;
            }
        }
        cin = outs.to_vec();
    }
    // The dense layers exist only where input and output scale agree.
    let mut cin: Vec<usize> = vec![3 * c0];
    for (i, outs) in LAYER_CHANNELS.iter().enumerate().skip(1) {
        for (s, &cout) in outs.iter().enumerate() {
            if let Some(&ci) = cin.get(s) {
                let p = format!("model/denses/{}/{s}/0/{s}", i - 1);
                layer(
                    &format!("dense{i}{s}0_{s}"),
                    [p.clone(), p],
                    vec![ci, cout],
                    true,
                );
            }
        }
        cin = outs.to_vec();
    }
    // The antisymmetric conv: the learned half of a 6×6×6 kernel, halved on axis 1.
    let sym = [
        "model/sym_convs/0".to_string(),
        format!("model/_all_convs/{all}/1"),
    ];
    layer(
        "sym_conv0",
        sym,
        vec![6, 3, 6, *LAYER_CHANNELS[3].last().unwrap(), 3],
        false,
    );
    v
}

/// Checkpoint entries that are not model variables and are not read (spec §6): optimiser
/// slots and counters, the save counter, the pipeline's step, the object graph.
fn unused(key: &str) -> bool {
    key.contains("/.OPTIMIZER_SLOT/")
        || key.starts_with("optimizer/")
        || key.starts_with("save_counter/")
        || key.starts_with("step/")
        || key == "_CHECKPOINTABLE_OBJECT_GRAPH"
}

/// The model variables of `bundle` under the engine's names, each checked for shape and
/// CRC-32C. A missing variable, one of another shape, or a model variable that is not one
/// of the 49 is an error naming it.
pub fn read(bundle: &TfBundle) -> Result<Vec<ImportedTensor>, ImportError> {
    let vars = variables();
    let index = bundle.index_path();
    let mut known = std::collections::BTreeSet::new();
    let mut out = Vec::with_capacity(vars.len());
    for var in &vars {
        let keys: Vec<String> = var
            .paths
            .iter()
            .map(|p| format!("{p}{VALUE_SUFFIX}"))
            .collect();
        known.extend(keys.iter().cloned());
        let Some(key) = keys.iter().find(|k| bundle.entries().contains_key(*k)) else {
            return Err(ImportError::new(
                index,
                Some(format!("model variable `{}`", var.name)),
                ImportErrorKind::Missing(format!(
                    "the checkpoint has no `{}` (is it DMCF's Liquid3d?)",
                    keys[0]
                )),
            ));
        };
        let entry = &bundle.entries()[key];
        if entry.shape != var.shape {
            return Err(ImportError::new(
                index,
                Some(format!("entry `{key}` (model variable `{}`)", var.name)),
                ImportErrorKind::Format(format!(
                    "shape {:?}, Liquid3d's is {:?}",
                    entry.shape, var.shape
                )),
            ));
        }
        out.push(ImportedTensor {
            name: var.name.clone(),
            source_key: key.clone(),
            tensor: bundle.read_f32(key).map_err(|mut e| {
                e.entry = Some(format!("entry `{key}` (model variable `{}`)", var.name));
                e
            })?,
        });
    }
    if let Some(extra) = bundle
        .entries()
        .keys()
        .find(|k| !unused(k) && !known.contains(*k))
    {
        return Err(ImportError::new(
            index,
            Some(format!("entry `{extra}`")),
            ImportErrorKind::Unsupported(
                "a variable that is not one of DMCF Liquid3d's 49: a checkpoint of another \
                 configuration, which has no mapping"
                    .into(),
            ),
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spec_table_has_49_tensors_of_275084_floats() {
        let v = variables();
        assert_eq!(v.len(), 49);
        let floats: usize = v.iter().map(|x| x.shape.iter().product::<usize>()).sum();
        assert_eq!(floats, 275_084);
        let find = |n: &str| v.iter().find(|x| x.name == n).unwrap();
        // Spot checks against spec §6.
        assert_eq!(
            find("conv210_2.kernel").paths[0],
            "model/_all_convs/10/1/kernel"
        );
        assert_eq!(
            find("conv210_2.kernel").paths[1],
            "model/convs/1/1/0/2/kernel"
        );
        assert_eq!(find("conv210_2.kernel").shape, [4, 4, 4, 4, 16]);
        assert_eq!(
            find("conv300_1.kernel").paths[0],
            "model/_all_convs/15/1/kernel"
        );
        assert_eq!(
            find("dense220_2.kernel").paths[0],
            "model/denses/1/2/0/2/kernel"
        );
        assert_eq!(find("dense220_2.kernel").shape, [4, 8]);
        assert_eq!(
            find("sym_conv0.kernel").paths[1],
            "model/_all_convs/17/1/kernel"
        );
        assert!(v.iter().all(|x| x.name != "sym_conv0.bias"));
    }

    /// A bundle of zeros for `keys` (shapes from the table; `[1]` for others) in `dir`.
    fn zero_bundle(dir: &std::path::Path, keys: &[(String, Vec<usize>)]) {
        use crate::model_import::crc32c;
        use crate::protobuf::Encoder;
        let mut sorted = keys.to_vec();
        sorted.sort();
        let mut data = Vec::new();
        let mut values = Vec::new();
        for (_, shape) in &sorted {
            let n: usize = shape.iter().product();
            let bytes = vec![0u8; 4 * n];
            let mut e = Encoder::new();
            e.varint(1, 1);
            e.message(2, |s| {
                for &d in shape {
                    s.message(2, |m| m.varint(1, d as u64));
                }
            });
            e.varint(4, data.len() as u64);
            e.varint(5, bytes.len() as u64);
            e.fixed32(6, crc32c::mask(crc32c::crc32c(&bytes)));
            data.extend(bytes);
            values.push(e.into_bytes());
        }
        let mut header = Encoder::new();
        header.varint(1, 1);
        let header = header.into_bytes();
        let mut kvs: Vec<(&[u8], &[u8])> = vec![(b"", &header)];
        kvs.extend(
            sorted
                .iter()
                .zip(&values)
                .map(|((k, _), v)| (k.as_bytes(), v.as_slice())),
        );
        let table = crate::model_import::sstable::tests::build_table(&kvs, 16);
        std::fs::write(dir.join("ckpt.index"), table).unwrap();
        std::fs::write(dir.join("ckpt.data-00000-of-00001"), data).unwrap();
    }

    #[test]
    fn a_missing_or_an_extra_model_variable_is_named() {
        let dir = std::env::temp_dir().join(format!("lf-dmcf-map-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let all: Vec<(String, Vec<usize>)> = variables()
            .into_iter()
            .map(|v| (format!("{}{VALUE_SUFFIX}", v.paths[0]), v.shape))
            .collect();
        let slot = (
            "model/obs_dense/bias/.OPTIMIZER_SLOT/optimizer/m/.ATTRIBUTES/VARIABLE_VALUE"
                .to_string(),
            vec![8],
        );
        let mut keys = all.clone();
        keys.push(slot.clone());
        zero_bundle(&dir, &keys);
        let got = read(&TfBundle::open(&dir.join("ckpt")).unwrap()).unwrap();
        assert_eq!(got.len(), 49);

        let without: Vec<_> = all
            .iter()
            .filter(|(k, _)| !k.contains("_all_convs/9/1/bias"))
            .cloned()
            .collect();
        zero_bundle(&dir, &without);
        let e = read(&TfBundle::open(&dir.join("ckpt")).unwrap())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("model variable `conv210_1.bias`: missing"),
            "{e}"
        );

        let mut extra = all.clone();
        extra.push((
            "model/_all_convs/18/1/kernel/.ATTRIBUTES/VARIABLE_VALUE".into(),
            vec![1],
        ));
        zero_bundle(&dir, &extra);
        let e = read(&TfBundle::open(&dir.join("ckpt")).unwrap())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("entry `model/_all_convs/18/1/kernel") && e.contains("not one of"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
