//! The native checkpoint readers on the published files (`../shared/fixtures/*/original/`):
//! every tensor equals the reference safetensors bit for bit, under the same names and
//! shapes; corrupted copies (made in a temporary folder) give one error naming the file and
//! the entry.

use std::path::{Path, PathBuf};

use lf_data::model_import::{ImportedModel, TfBundle, dmcf};
use lf_data::{Architecture, ImportErrorKind, SourceFormat, import_model};

const PT: &str = "fixtures/dlf/original/pretrained_model_weights.pt";
const DLF: &str = "fixtures/dlf/dlf_pretrained.safetensors";
const CKPT: &str = "fixtures/dmcf/original/ckpt.index";
const DMCF: &str = "fixtures/dmcf/dmcf_liquid3d.safetensors";

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lf-model-import-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Every tensor of `model` equals the one of the same name in the safetensors `reference`,
/// shape and bits, and `model` has exactly the reference's names.
fn assert_bitwise(model: &ImportedModel, reference: &Path) {
    let bytes = std::fs::read(reference).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut want: Vec<String> = st.names().into_iter().map(str::to_string).collect();
    want.sort();
    let mut got: Vec<String> = model.tensors.iter().map(|t| t.name.clone()).collect();
    got.sort();
    assert_eq!(got, want);
    for t in &model.tensors {
        let view = st.tensor(&t.name).unwrap();
        assert_eq!(view.dtype(), safetensors::Dtype::F32, "{}", t.name);
        assert_eq!(view.shape(), t.tensor.shape.as_slice(), "{}", t.name);
        let bits: Vec<u8> = t.tensor.data.iter().flat_map(|x| x.to_le_bytes()).collect();
        assert!(bits == view.data(), "{}: the bytes differ", t.name);
    }
}

#[test]
fn the_cconv_pt_equals_the_reference_bit_for_bit() {
    let pt = lf_test_support::require_shared!(PT);
    let reference = lf_test_support::require_shared!(DLF);
    assert_eq!(SourceFormat::detect(&pt), Some(SourceFormat::TorchZip));
    let t = std::time::Instant::now();
    let model = import_model(&pt, None).unwrap();
    eprintln!(
        "read {} in {:.1} ms",
        pt.display(),
        t.elapsed().as_secs_f64() * 1e3
    );
    assert_eq!(model.architecture, Architecture::Cconv);
    assert_eq!((model.tensors.len(), model.float_count()), (24, 692_920));
    assert_eq!(model.tensors[0].name, "gravity", "the file's order");
    assert_bitwise(&model, &reference);
}

#[test]
fn the_dmcf_checkpoint_equals_the_reference_bit_for_bit() {
    let index = lf_test_support::require_shared!(CKPT);
    let reference = lf_test_support::require_shared!(DMCF);
    let prefix = index.with_extension("");
    let data = index.with_extension("data-00000-of-00001");
    for p in [&index, &prefix, &data] {
        assert_eq!(
            SourceFormat::detect(p),
            Some(SourceFormat::TfBundle),
            "{}",
            p.display()
        );
    }
    let t = std::time::Instant::now();
    let model = import_model(&prefix, None).unwrap();
    eprintln!(
        "read {} in {:.1} ms",
        index.display(),
        t.elapsed().as_secs_f64() * 1e3
    );
    assert_eq!(model.architecture, Architecture::Dmcf);
    assert_eq!(model.source, index);
    assert_eq!((model.tensors.len(), model.float_count()), (49, 275_084));
    assert_bitwise(&model, &reference);

    // The mapping, written from the spec, against the fixture's own record of it.
    let bytes = std::fs::read(&reference).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let names: serde_json::Value =
        serde_json::from_str(&meta.metadata().as_ref().unwrap()["checkpoint_names"]).unwrap();
    let names = names.as_object().unwrap();
    assert_eq!(names.len(), 49);
    for t in &model.tensors {
        assert_eq!(names[&t.name], t.source_key.as_str(), "{}", t.name);
    }

    // Everything else in the checkpoint is the optimiser's, a counter or the object graph.
    let bundle = TfBundle::open(&index).unwrap();
    let vars = dmcf::variables();
    let model_keys = bundle.entries().keys().filter(|k| k.starts_with("model/"));
    let (mut slots, mut values) = (0, 0);
    for k in model_keys {
        if k.contains("/.OPTIMIZER_SLOT/") {
            slots += 1;
        } else {
            values += 1;
            assert!(
                vars.iter()
                    .any(|v| v.paths.iter().any(|p| k.starts_with(p.as_str()))),
                "{k}"
            );
        }
    }
    assert_eq!((values, slots), (49, 98));
    let others: Vec<&String> = bundle
        .entries()
        .keys()
        .filter(|k| !k.starts_with("model/"))
        .collect();
    assert_eq!(
        others,
        [
            "_CHECKPOINTABLE_OBJECT_GRAPH",
            "optimizer/beta_1/.ATTRIBUTES/VARIABLE_VALUE",
            "optimizer/beta_2/.ATTRIBUTES/VARIABLE_VALUE",
            "optimizer/decay/.ATTRIBUTES/VARIABLE_VALUE",
            "optimizer/iter/.ATTRIBUTES/VARIABLE_VALUE",
            "save_counter/.ATTRIBUTES/VARIABLE_VALUE",
            "step/.ATTRIBUTES/VARIABLE_VALUE",
        ]
    );
}

/// A copy of `src` in `dir` with `edit` applied.
fn corrupt(src: &Path, dir: &Path, edit: impl FnOnce(&mut Vec<u8>)) -> PathBuf {
    let mut bytes = std::fs::read(src).unwrap();
    edit(&mut bytes);
    let out = dir.join(src.file_name().unwrap());
    std::fs::write(&out, bytes).unwrap();
    out
}

#[test]
fn a_damaged_pt_is_refused_naming_the_file_and_the_entry() {
    let pt = lf_test_support::require_shared!(PT);
    let dir = scratch("pt");
    // Cut in the middle of conv1.kernel: no central directory at the end.
    let cut = corrupt(&pt, &dir, |b| b.truncate(b.len() / 2));
    let e = import_model(&cut, None).unwrap_err();
    assert!(matches!(e.kind(), ImportErrorKind::Truncated(_)), "{e}");
    assert_eq!(
        (e.path(), e.entry()),
        (cut.as_path(), Some("zip directory"))
    );

    // One byte of conv1.kernel's 1.5 MB storage (bytes 61,392.. of the file) altered.
    let flipped = corrupt(&pt, &dir, |b| b[1_000_000] ^= 0x10);
    let e = import_model(&flipped, None).unwrap_err();
    let text = e.to_string();
    assert!(matches!(e.kind(), ImportErrorKind::Checksum(_)), "{text}");
    assert!(
        text.starts_with(&format!(
            "{}: tensor `conv1.kernel` (zip entry `pretrained_model_weights/data/94350711723200`): checksum mismatch: CRC-32",
            flipped.display()
        )),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_damaged_checkpoint_is_refused_naming_the_file_and_the_entry() {
    let index = lf_test_support::require_shared!(CKPT);
    let dir = scratch("ckpt");
    let data = index.with_extension("data-00000-of-00001");
    let key = "model/_all_convs/9/1/kernel/.ATTRIBUTES/VARIABLE_VALUE";
    let entry = TfBundle::open(&index).unwrap().entries()[key].clone();

    // One byte of conv210_1.kernel in the data file altered.
    std::fs::copy(&index, dir.join("ckpt.index")).unwrap();
    let bad_data = corrupt(&data, &dir, |b| b[entry.offset as usize + 100] ^= 0x01);
    let e = import_model(&dir.join("ckpt"), None).unwrap_err();
    assert!(matches!(e.kind(), ImportErrorKind::Checksum(_)), "{e}");
    assert_eq!(e.path(), bad_data);
    let want = format!("entry `{key}` (model variable `conv210_1.kernel`)");
    assert_eq!(e.entry(), Some(want.as_str()));
    assert!(e.to_string().contains("CRC-32C"), "{e}");

    // The index cut short: its footer (and magic) is gone.
    std::fs::copy(&data, dir.join("ckpt.data-00000-of-00001")).unwrap();
    let cut = corrupt(&index, &dir, |b| b.truncate(b.len() - 30));
    let e = import_model(&cut, None).unwrap_err();
    assert!(matches!(e.kind(), ImportErrorKind::Truncated(_)), "{e}");
    assert_eq!((e.path(), e.entry()), (cut.as_path(), Some("footer")));

    // A byte of the index's first block altered: its block CRC-32C.
    let flipped = corrupt(&index, &dir, |b| b[40] ^= 0x01);
    let e = import_model(&flipped, None).unwrap_err();
    assert!(matches!(e.kind(), ImportErrorKind::Checksum(_)), "{e}");
    assert_eq!(e.entry(), Some("data block at byte 0"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_format_with_no_mapping_for_the_architecture_is_refused() {
    let pt = lf_test_support::require_shared!(PT);
    let e = import_model(&pt, Some(Architecture::Dmcf)).unwrap_err();
    assert!(matches!(e.kind(), ImportErrorKind::Unsupported(_)), "{e}");
    let dir = scratch("none");
    let other = dir.join("model.safetensors");
    std::fs::write(&other, b"\x08\0\0\0\0\0\0\0{}      ").unwrap();
    let e = import_model(&other, None).unwrap_err();
    assert!(
        e.to_string().contains("not a checkpoint this reader knows"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
