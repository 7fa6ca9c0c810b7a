//! The map from every WGSL stage to its CPU twin (docs/shaders.md, "Every stage and its CPU
//! twin") against the tree: a row for every `shaders/*.wgsl` and a file for every row,
//! entry points defined in their shader, twins defined in their crate's `src/`, comparing
//! tests defined in their file. Text only: no device, no build of the other crates.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

const SECTION: &str = "\n## Every stage and its CPU twin\n";

/// The workspace root.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The backticked spans of a table cell.
fn ticks(cell: &str) -> impl Iterator<Item = &str> {
    cell.split('`').skip(1).step_by(2)
}

/// Whether `source` has `fn name(` or `fn name<`.
fn defines(source: &str, name: &str) -> bool {
    let pat = format!("fn {name}");
    source.match_indices(&pat).any(|(i, _)| {
        let before = source[..i].chars().next_back();
        let after = source[i + pat.len()..].chars().next();
        !before.is_some_and(|c| c.is_alphanumeric() || c == '_') && matches!(after, Some('(' | '<'))
    })
}

/// Every `.rs` file under `dir`, appended to `out`.
fn rust_sources(dir: &Path, out: &mut String) {
    for path in fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()) {
        if path.is_dir() {
            rust_sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            *out += &fs::read_to_string(&path).unwrap();
        }
    }
}

/// The workspace's crates by their Rust name (`lf_nn`), each with its `src/`.
fn crates(root: &Path) -> BTreeMap<String, PathBuf> {
    let mut crates = BTreeMap::new();
    for dir in fs::read_dir(root.join("crates")).unwrap() {
        let dir = dir.unwrap().path();
        let Ok(manifest) = fs::read_to_string(dir.join("Cargo.toml")) else {
            continue;
        };
        let name = manifest
            .lines()
            .find_map(|l| l.strip_prefix("name = \""))
            .and_then(|n| n.strip_suffix('"'));
        if let Some(name) = name {
            crates.insert(name.replace('-', "_"), dir.join("src"));
        }
    }
    crates
}

#[test]
fn stage_twins_are_listed() {
    let root = root();
    let doc = fs::read_to_string(root.join("docs/shaders.md")).unwrap();
    let section = doc
        .split(SECTION)
        .nth(1)
        .expect("docs/shaders.md: no twin section");
    let section = section.split("\n## ").next().unwrap();
    let crates = crates(&root);
    let mut sources: BTreeMap<String, String> = BTreeMap::new();
    let mut rows: BTreeMap<String, usize> = BTreeMap::new();
    let mut errors = Vec::new();
    for line in section.lines().filter(|l| l.starts_with("| `shaders/")) {
        let cells: Vec<&str> = line.trim().trim_matches('|').split('|').collect();
        let [file, entries, twins, tests] = cells[..] else {
            errors.push(format!("not 4 cells: {line}"));
            continue;
        };
        let file = ticks(file).next().unwrap_or_default();
        *rows.entry(file.to_string()).or_default() += 1;
        let Ok(wgsl) = fs::read_to_string(root.join(file)) else {
            errors.push(format!("{file}: no such file"));
            continue;
        };
        for entry in ticks(entries).filter(|e| !defines(&wgsl, e)) {
            errors.push(format!("{file}: no entry point `fn {entry}`"));
        }
        for path in ticks(twins).filter(|t| t.starts_with("lf_") && t.contains("::")) {
            let (krate, name) = (path.split("::").next(), path.rsplit("::").next());
            let (krate, name) = (krate.unwrap(), name.unwrap());
            let Some(src) = crates.get(krate) else {
                errors.push(format!("{file}: `{path}`: no crate {krate}"));
                continue;
            };
            let text = sources.entry(krate.to_string()).or_insert_with(|| {
                let mut text = String::new();
                rust_sources(src, &mut text);
                text
            });
            if !defines(text, name) {
                errors.push(format!(
                    "{file}: `{path}`: no `fn {name}` in {krate}'s src/"
                ));
            }
        }
        for (path, name) in ticks(tests).filter_map(|t| t.split_once(".rs::")) {
            let path = format!("{path}.rs");
            match fs::read_to_string(root.join(&path)) {
                Ok(text) if defines(&text, name) => {}
                Ok(_) => errors.push(format!("{file}: no test `fn {name}` in {path}")),
                Err(_) => errors.push(format!("{file}: no test file {path}")),
            }
        }
    }
    for path in fs::read_dir(root.join("shaders")).unwrap() {
        let path = path.unwrap().path();
        if path.extension().is_some_and(|e| e == "wgsl") {
            let file = format!("shaders/{}", path.file_name().unwrap().to_string_lossy());
            match rows.get(&file) {
                None => errors.push(format!("{file}: no row")),
                Some(&n) if n > 1 => errors.push(format!("{file}: {n} rows")),
                Some(_) => {}
            }
        }
    }
    assert!(
        errors.is_empty(),
        "docs/shaders.md, \"Every stage and its CPU twin\":\n{}",
        errors.join("\n")
    );
    println!("{} stages, each with its row", rows.len());
}
