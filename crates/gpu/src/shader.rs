//! WGSL sources live in the top-level `shaders/` folder, one file per kernel stage.
//! A line `//!include name` pulls in `shaders/common/name.wgsl`, so shared snippets are
//! written once.

/// A WGSL kernel stage embedded at compile time.
#[derive(Clone, Copy, Debug)]
pub struct Shader {
    pub name: &'static str,
    pub source: &'static str,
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

/// The shared snippets, by name.
const SNIPPETS: &[(&str, &str)] = &[
    ("index", include_str!("../../../shaders/common/index.wgsl")),
    (
        "cconv_interp",
        include_str!("../../../shaders/common/cconv_interp.wgsl"),
    ),
];

/// Resolves `//!include` lines (one level; snippets do not include others).
pub fn preprocess(src: &str) -> String {
    let mut out = String::with_capacity(src.len() + 1024);
    for line in src.lines() {
        if let Some(name) = line.trim().strip_prefix("//!include ") {
            let name = name.trim();
            let body = SNIPPETS
                .iter()
                .find(|(n, _)| *n == name)
                .unwrap_or_else(|| panic!("unknown WGSL snippet `{name}`"))
                .1;
            out.push_str(body);
        } else {
            out.push_str(line);
        }
        out.push('\n');
    }
    out
}
