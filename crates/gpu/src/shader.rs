//! WGSL sources live in the top-level `shaders/` folder, one file per kernel stage, shared
//! snippets in `shaders/common/`. A [`Variant`] composes one into the WGSL a pipeline
//! compiles by three directives, each failing loudly where a string edit would silently do
//! nothing once the source and the host drift apart (`docs/shaders.md`):
//! `//!include name` (a snippet, once; unknown: error), `//!if NAME` / `//!elif NAME` /
//! `//!else` / `//!endif` (boolean defines, `!NAME` negates; a define not given, or given
//! and read by no `//!if`: error) and `{{NAME}}` in a kept line (replaced by a value; a
//! marker without a value, or a value without a kept marker: error).

use std::collections::{BTreeMap, HashSet};
use std::fmt;

/// A WGSL source embedded at compile time.
#[derive(Clone, Copy, Debug)]
pub struct Shader {
    pub name: &'static str,
    pub source: &'static str,
}

// A pipeline lookup hashes its key at every dispatch: hashing the name and length, not
// kilobytes of source, keeps that under a microsecond. Equal sources are usually the
// same static string, which the pointer test settles without reading it.
impl PartialEq for Shader {
    fn eq(&self, other: &Self) -> bool {
        self.name == other.name
            && (std::ptr::eq(self.source, other.source) || self.source == other.source)
    }
}

impl Eq for Shader {}

impl std::hash::Hash for Shader {
    fn hash<H: std::hash::Hasher>(&self, state: &mut H) {
        self.name.hash(state);
        self.source.len().hash(state);
    }
}

/// Embeds `shaders/<name>.wgsl` (path relative to the workspace root).
#[macro_export]
macro_rules! shader {
    ($name:literal) => {
        $crate::Shader {
            name: $name,
            source: include_str!(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../shaders/",
                $name,
                ".wgsl"
            )),
        }
    };
}

macro_rules! snippets {
    ($($name:literal),*) => {
        &[$(($name, include_str!(concat!("../../../shaders/common/", $name, ".wgsl")))),*]
    };
}

/// `shaders/common/`, by name.
const SNIPPETS: &[(&str, &str)] = snippets!(
    "index",
    "cconv_interp",
    "grid_cell",
    "sph_common",
    "sph_neighbors"
);

/// A shader with the defines and values of one variant: the pipeline cache's key (it owns
/// everything it is composed from) and the input of [`Variant::compose`].
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Variant {
    pub shader: Shader,
    defines: BTreeMap<&'static str, bool>,
    values: BTreeMap<&'static str, String>,
}

/// Why a variant could not be composed: its label, then what does not match the source.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ComposeError(pub String);

impl fmt::Display for ComposeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "composing WGSL {}", self.0)
    }
}

impl std::error::Error for ComposeError {}

impl From<Shader> for Variant {
    fn from(shader: Shader) -> Self {
        let (defines, values) = Default::default();
        Variant {
            shader,
            defines,
            values,
        }
    }
}

impl Shader {
    /// This source with no defines or values yet.
    pub fn variant(self) -> Variant {
        self.into()
    }
}

impl Variant {
    /// Sets boolean define `name` for `//!if` blocks.
    pub fn define(mut self, name: &'static str, on: bool) -> Self {
        assert!(
            self.defines.insert(name, on).is_none(),
            "define `{name}` twice"
        );
        self
    }

    /// Sets the text that replaces `{{name}}`.
    pub fn set(mut self, name: &'static str, value: impl fmt::Display) -> Self {
        let old = self.values.insert(name, value.to_string());
        assert!(old.is_none(), "value `{name}` twice");
        self
    }

    /// The shader's name, the defines that are on and the short values.
    pub fn label(&self) -> String {
        let on = self
            .defines
            .iter()
            .filter(|d| *d.1)
            .map(|d| format!(" {}", d.0));
        let short = self.values.iter().filter(|v| v.1.len() <= 8);
        let values = short.map(|(n, v)| format!(" {n}={v}"));
        self.shader.name.to_string() + &on.chain(values).collect::<String>()
    }

    fn error(&self, message: impl fmt::Display) -> ComposeError {
        ComposeError(format!("`{}`: {message}", self.label()))
    }

    /// The WGSL of this variant, or what in it does not match the source.
    pub fn compose(&self) -> Result<String, ComposeError> {
        self.compose_source(self.shader.source)
    }

    fn compose_source(&self, source: &str) -> Result<String, ComposeError> {
        let mut lines = Vec::new();
        include(source, &mut lines, &mut HashSet::new()).map_err(|m| self.error(m))?;
        self.substitute(&self.conditions(&lines)?)
    }

    /// The lines the defines keep.
    fn conditions<'s>(&self, lines: &[&'s str]) -> Result<Vec<&'s str>, ComposeError> {
        let mut read = HashSet::new();
        // Per open `//!if`: (the lines around it are kept, a branch was taken, this one is kept).
        let mut open: Vec<(bool, bool, bool)> = Vec::new();
        let mut kept = Vec::new();
        for &line in lines {
            let kept_here = open.last().is_none_or(|b| b.2);
            let Some(directive) = line.trim().strip_prefix("//!") else {
                if kept_here {
                    kept.push(line);
                }
                continue;
            };
            let (word, name) = directive.split_once(' ').unwrap_or((directive, ""));
            let (negate, name) = match name.trim().strip_prefix('!') {
                Some(n) => (true, n.trim()),
                None => (false, name.trim()),
            };
            let mut on = || {
                read.insert(name);
                let on = self.defines.get(name).map(|&on| on != negate);
                on.ok_or_else(|| self.error(format!("`//!{word} {name}` but no define `{name}`")))
            };
            let unopened = || self.error(format!("`//!{word}` outside `//!if`"));
            match word {
                "if" => {
                    let on = on()?;
                    open.push((kept_here, on, kept_here && on));
                }
                "elif" | "else" => {
                    let on = if word == "else" { true } else { on()? };
                    let b = open.last_mut().ok_or_else(unopened)?;
                    *b = (b.0, b.1 || on, b.0 && !b.1 && on);
                }
                "endif" => drop(open.pop().ok_or_else(unopened)?),
                _ => return Err(self.error(format!("unknown directive `{line}`"))),
            }
        }
        if !open.is_empty() {
            return Err(self.error("`//!if` without `//!endif`"));
        }
        match self.defines.keys().find(|n| !read.contains(*n)) {
            Some(n) => Err(self.error(format!("define `{n}` is read by no `//!if`"))),
            None => Ok(kept),
        }
    }

    /// `kept` joined with every `{{NAME}}` replaced by its value.
    fn substitute(&self, kept: &[&str]) -> Result<String, ComposeError> {
        let mut used = HashSet::new();
        let mut out = String::new();
        for line in kept {
            let mut rest = *line;
            while let Some((before, after)) = rest.split_once("{{") {
                let (name, after) = after
                    .split_once("}}")
                    .ok_or_else(|| self.error(format!("unclosed `{{{{` in `{line}`")))?;
                let value = self.values.get(name);
                let value = value.ok_or_else(|| self.error(format!("no value for `{name}`")))?;
                used.insert(name);
                out += before;
                out += value;
                rest = after;
            }
            out += rest;
            out.push('\n');
        }
        match self.values.keys().find(|n| !used.contains(*n)) {
            Some(n) => Err(self.error(format!("value `{n}` has no `{{{{{n}}}}}` marker"))),
            None => Ok(out),
        }
    }
}

/// `source`'s lines with its `//!include`s expanded, each snippet once.
fn include<'s>(
    src: &'s str,
    out: &mut Vec<&'s str>,
    seen: &mut HashSet<&'s str>,
) -> Result<(), String> {
    for line in src.lines() {
        let Some(name) = line.trim().strip_prefix("//!include ") else {
            out.push(line);
            continue;
        };
        let name = name.trim();
        let snippet = SNIPPETS.iter().find(|(n, _)| *n == name);
        let (name, body) = snippet.ok_or(format!("unknown snippet `{name}` (shaders/common/)"))?;
        if seen.insert(name) {
            include(body, out, seen)?;
        }
    }
    Ok(())
}

/// Composed WGSL that naga refuses: its rendered diagnostic, with the source's line.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{0}")]
pub struct InvalidShader(pub String);

/// Checks composed WGSL as wgpu would (naga's parser and validator), subgroup operations
/// allowed: the variant tests run it over every variant without a device.
pub fn validate(wgsl: &str) -> Result<(), InvalidShader> {
    use naga::valid::{Capabilities, ShaderStages, SubgroupOperationSet, ValidationFlags};
    let module =
        naga::front::wgsl::parse_str(wgsl).map_err(|e| InvalidShader(e.emit_to_string(wgsl)))?;
    naga::valid::Validator::new(ValidationFlags::all(), Capabilities::SUBGROUP)
        .subgroup_stages(ShaderStages::COMPUTE)
        .subgroup_operations(SubgroupOperationSet::all())
        .validate(&module)
        .map(drop)
        .map_err(|e| InvalidShader(e.emit_to_string(wgsl)))
}

/// Every variant that failed [`check_variants`], by label, sorted.
#[derive(Debug, thiserror::Error)]
#[error("{}", .0.iter().map(|(label, e)| format!("{label}: {e}")).collect::<Vec<_>>().join("\n"))]
pub struct VariantFailures(pub Vec<(String, String)>);

/// Composes and validates every distinct variant (tiles can compose alike, e.g. with a
/// subgroup wider than their block) and returns how many, or every failure: the body of
/// each crate's `shader_variants_validate` test.
pub fn check_variants(variants: &[Variant]) -> Result<usize, VariantFailures> {
    let distinct: HashSet<&Variant> = variants.iter().collect();
    let mut failures: Vec<(String, String)> = distinct
        .iter()
        .filter_map(|v| {
            let wgsl = v.compose().map_err(|e| e.to_string());
            wgsl.and_then(|w| validate(&w).map_err(|e| e.0))
                .err()
                .map(|e| (v.label(), e))
        })
        .collect();
    failures.sort();
    match failures.is_empty() {
        true => Ok(distinct.len()),
        false => Err(VariantFailures(failures)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SRC: Shader = Shader {
        name: "t",
        source: "//!include index\nconst N: u32 = {{N}}u;\n//!if A\nfn a() {}\n//!elif !B\nfn b() {}\n//!else\nfn c() {}\n//!endif\n",
    };

    #[test]
    fn composes_and_checks() {
        let v = |a, b| SRC.variant().define("A", a).define("B", b).set("N", 3);
        let src = v(false, false).compose().unwrap();
        assert!(src.contains("fn flat_index") && src.contains("= 3u;") && src.contains("fn b()"));
        assert!(v(true, false).compose().unwrap().contains("fn a()"));
        assert!(v(false, true).compose().unwrap().contains("fn c()"));
        let err = |v: Variant| v.compose().unwrap_err().0;
        assert!(err(SRC.variant().define("A", true).set("N", 1)).contains("no define `B`"));
        assert!(err(v(true, true).define("C", true)).contains("`C` is read by no"));
        assert!(err(SRC.variant().define("A", true).define("B", true)).contains("no value"));
        assert!(err(v(true, true).set("M", 1)).contains("no `{{M}}`"));
        let bad = Shader {
            name: "bad",
            source: "//!include nothing\n",
        };
        assert!(err(bad.variant()).contains("unknown snippet"));
    }

    /// Every source in `shaders/` without defines or values (the templates are checked
    /// by their crates' `shader_variants_validate`), and every snippet is known.
    #[test]
    fn shader_variants_validate() {
        let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shaders");
        let mut plain = 0;
        for path in std::fs::read_dir(root).unwrap().map(|e| e.unwrap().path()) {
            let source = match path.extension() {
                Some(e) if e == "wgsl" => std::fs::read_to_string(&path).unwrap(),
                _ => continue,
            };
            let mut lines = Vec::new();
            include(&source, &mut lines, &mut HashSet::new()).unwrap();
            if !lines
                .iter()
                .any(|l| l.contains("//!if") || l.contains("{{"))
            {
                let v = Shader {
                    name: "plain",
                    source: "",
                }
                .variant();
                let wgsl = v.compose_source(&source).map_err(|e| e.to_string());
                let checked = wgsl.and_then(|w| validate(&w).map_err(|e| e.0));
                checked.unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                plain += 1;
            }
        }
        for path in std::fs::read_dir(format!("{root}/common")).unwrap() {
            let name = path.unwrap().path().file_stem().unwrap().to_owned();
            let known = SNIPPETS.iter().any(|(n, _)| name == *n);
            assert!(known, "{name:?} not in SNIPPETS");
        }
        println!("{plain} plain shaders");
    }
}
