//! `lf import-model` end to end: the published checkpoints (`../shared/fixtures/*/original/`)
//! become model files whose tensors equal the reference safetensors bit for bit, which
//! `lf rollout --model` runs (as it runs the `.pt` itself); damaged copies (made in a
//! temporary folder) give one `error:` line naming the file and the entry, and no output.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use lf_data::model_import::TfBundle;
use lf_data::{FLUID_TOPIC, read_point_clouds};

const PT: &str = "fixtures/dlf/original/pretrained_model_weights.pt";
const DLF: &str = "fixtures/dlf/dlf_pretrained.safetensors";
const CKPT: &str = "fixtures/dmcf/original/ckpt.index";
const DMCF: &str = "fixtures/dmcf/dmcf_liquid3d.safetensors";

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lf-import-model-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn lf(args: &[&Path]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lf"))
        .args(args)
        .output()
        .expect("running lf")
}

fn import(from: &Path, out: &Path) -> Output {
    lf(&[
        "import-model".as_ref(),
        "--from".as_ref(),
        from,
        "--out".as_ref(),
        out,
    ])
}

fn ok(run: &Output) -> String {
    let err = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(run.status.success(), "lf failed:\n{err}");
    err
}

/// The one `error:` line of a failed run.
fn one_error(run: &Output) -> String {
    let err = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    lines[0].to_string()
}

fn names_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// `file` holds exactly `reference`'s tensors (names, shapes, bytes); returns its config.
fn assert_same_tensors(file: &Path, reference: &Path) -> serde_json::Value {
    let (a, b) = (
        std::fs::read(file).unwrap(),
        std::fs::read(reference).unwrap(),
    );
    let (got, want) = (
        safetensors::SafeTensors::deserialize(&a).unwrap(),
        safetensors::SafeTensors::deserialize(&b).unwrap(),
    );
    let mut names: Vec<&str> = got.names();
    names.sort();
    let mut want_names: Vec<&str> = want.names();
    want_names.sort();
    assert_eq!(names, want_names);
    for n in names {
        let (g, w) = (got.tensor(n).unwrap(), want.tensor(n).unwrap());
        assert_eq!((g.dtype(), g.shape()), (w.dtype(), w.shape()), "{n}");
        assert!(g.data() == w.data(), "{n}: the bytes differ");
    }
    let (_, meta) = safetensors::SafeTensors::read_metadata(&a).unwrap();
    let meta = meta.metadata().clone().unwrap();
    assert_eq!(meta.len(), 1, "one metadata entry: {meta:?}");
    serde_json::from_str(&meta["lfluids.config"]).unwrap()
}

/// Every frame's fluid positions and fields, as bits.
fn rollout(model: &Path, out: &Path) -> Vec<Vec<u32>> {
    let scene =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/scenes/example_small.json");
    ok(&lf(&[
        "rollout".as_ref(),
        "--scene".as_ref(),
        &scene,
        "--model".as_ref(),
        model,
        "--frames".as_ref(),
        "2".as_ref(),
        "--out".as_ref(),
        out,
    ]));
    read_point_clouds(out, FLUID_TOPIC)
        .unwrap()
        .iter()
        .map(|f| {
            let xyz = f.positions.iter().flatten().map(|x| x.to_bits());
            let fields = f
                .fields
                .iter()
                .flat_map(|(_, v)| v.iter().map(|x| x.to_bits()));
            xyz.chain(fields).collect()
        })
        .collect()
}

#[test]
fn the_pt_imports_bit_for_bit_and_rolls_out_as_the_reference() {
    let pt = lf_test_support::require_shared!(PT);
    let reference = lf_test_support::require_shared!(DLF);
    let dir = scratch("pt");
    let out = dir.join("cconv.safetensors");
    let err = ok(&import(&pt, &out));
    assert!(err.contains("24 tensors, 692920 floats"), "{err}");
    assert_eq!(names_in(&dir), ["cconv.safetensors"], "no temporaries");
    let config = assert_same_tensors(&out, &reference);
    assert_eq!(config["architecture"], "cconv");
    assert_eq!(config["layer_channels"], serde_json::json!([32, 64, 64, 3]));

    // The converted file, the .pt itself and the reference run the same steps.
    let want = rollout(&reference, &dir.join("reference.mcap"));
    assert_eq!(want.len(), 3);
    assert_eq!(rollout(&out, &dir.join("converted.mcap")), want);
    assert_eq!(rollout(&pt, &dir.join("pt.mcap")), want);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_tensorflow_checkpoint_imports_bit_for_bit_as_dmcf() {
    let index = lf_test_support::require_shared!(CKPT);
    let reference = lf_test_support::require_shared!(DMCF);
    let dir = scratch("ckpt");
    let out = dir.join("dmcf.safetensors");
    let err = ok(&import(&index.with_extension(""), &out));
    assert!(err.contains("49 tensors, 275084 floats"), "{err}");
    let config = assert_same_tensors(&out, &reference);
    assert_eq!(config["architecture"], "dmcf");
    assert_eq!(config["network"], "Liquid3d");
    assert_eq!(config["dt"], 0.02);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn damaged_checkpoints_give_one_error_naming_file_and_entry_and_write_nothing() {
    let pt = lf_test_support::require_shared!(PT);
    let index = lf_test_support::require_shared!(CKPT);
    let data = index.with_extension("data-00000-of-00001");
    let dir = scratch("damaged");
    let copy = |src: &Path, sub: &str, edit: &dyn Fn(&mut Vec<u8>)| -> PathBuf {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
        let mut b = std::fs::read(src).unwrap();
        edit(&mut b);
        let p = dir.join(sub).join(src.file_name().unwrap());
        std::fs::write(&p, b).unwrap();
        p
    };
    let cut_pt = copy(&pt, "cut_pt", &|b| b.truncate(b.len() - 1000));
    let flipped_pt = copy(&pt, "flipped_pt", &|b| b[1_000_000] ^= 0x10);
    copy(&index, "flipped_data", &|_| {});
    let key = "model/fluid_convs/kernel/.ATTRIBUTES/VARIABLE_VALUE";
    let at = TfBundle::open(&index).unwrap().entries()[key].offset as usize + 10;
    let flipped_data = copy(&data, "flipped_data", &|b| b[at] ^= 0x01);
    let cut_index = copy(&index, "cut_index", &|b| b.truncate(b.len() / 2));
    copy(&data, "cut_index", &|_| {});
    let cases: [(&Path, &Path, &[&str]); 4] = [
        (&cut_pt, &cut_pt, &["zip directory: truncated"]),
        (
            &flipped_pt,
            &flipped_pt,
            &[
                "tensor `conv1.kernel` (zip entry `pretrained_model_weights/data/",
                "CRC-32",
            ],
        ),
        (
            &dir.join("flipped_data/ckpt"),
            &flipped_data,
            &[
                "entry `model/fluid_convs/kernel/.ATTRIBUTES/VARIABLE_VALUE`",
                "CRC-32C",
            ],
        ),
        (&cut_index, &cut_index, &["footer: truncated"]),
    ];
    for (from, named, needles) in cases {
        let out = from.parent().unwrap().join("model.safetensors");
        let before = names_in(from.parent().unwrap());
        let line = one_error(&import(from, &out));
        assert!(
            line.starts_with(&format!("error: {}: ", named.display())),
            "{line}"
        );
        for n in needles {
            assert!(line.contains(n), "{n:?} not in {line}");
        }
        assert_eq!(
            names_in(from.parent().unwrap()),
            before,
            "nothing written: {line}"
        );
    }
    // A directory as --out is refused before anything is read.
    let line = one_error(&import(&pt, &dir));
    assert!(line.contains("is a directory"), "{line}");
    std::fs::remove_dir_all(&dir).unwrap();
}
