//! The scene file, as read by DLF's `scripts/run_network.py` (format described in
//! `scripts/scene_json_format.txt`, example in `scripts/example_scene.json`):
//!
//! ```json
//! { "walls":  [{"path": "Box.obj", "translation": [0,0,0], "invert_normals": false}],
//!   "fluids": [{"path": "Fluid.obj", "translation": [0,1,0], "velocity": [0.3,0,0.2],
//!               "start": 0, "stop": 1, "step": 1}] }
//! ```
//!
//! Fields DLF reads with `x['key']` are required here too (`walls`, `fluids`, `path`,
//! `translation`, and for fluids `velocity`, `start`, `stop`, `step`); DLF's only optional
//! key, `invert_normals`, defaults to false. So every file we accept also runs in
//! `run_network.py`, which ignores our own optional keys: `name`, `particle_radius`
//! (default 0.025, DLF's `PARTICLE_RADIUS`) and `seed` (boundary sampling, default 0).
//!
//! Unknown keys are REJECTED (serde `deny_unknown_fields`): DLF would ignore a misspelt
//! `invert_normal` and silently flip every wall normal; we would rather say so.

use std::path::Path;

use serde::Deserialize;

use crate::error::{ErrorKind, SceneError};

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneJson {
    pub walls: Vec<WallJson>,
    pub fluids: Vec<FluidJson>,
    /// Ours: a display name.
    #[serde(default)]
    pub name: Option<String>,
    /// Ours: particle radius in m (DLF hard-codes 0.025).
    #[serde(default)]
    pub particle_radius: Option<f64>,
    /// Ours: seed for the boundary surface sampling (DLF uses Open3D's global RNG).
    #[serde(default)]
    pub seed: Option<u64>,
}

/// A static wall: surface-sampled into boundary particles.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallJson {
    /// OBJ path, relative to the scene file's directory (or absolute).
    pub path: String,
    /// Added to the sampled points (no rotation or scale in this format).
    pub translation: [f64; 3],
    /// Flip the normals once more after DLF's negation of the triangle normals.
    #[serde(default)]
    pub invert_normals: bool,
}

/// A fluid body: volume-sampled; added at the frames in `range(start, stop, step)`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidJson {
    /// Closed OBJ, relative to the scene file's directory (or absolute).
    pub path: String,
    pub translation: [f64; 3],
    /// Initial velocity of every particle of this body, m/s.
    pub velocity: [f64; 3],
    pub start: u32,
    pub stop: u32,
    pub step: u32,
}

/// Parses scene JSON. `file` is used in messages only. Errors carry serde's line and
/// column and, where the problem is inside a wall or fluid entry, that entry's index.
pub fn parse_scene_json(text: &str, file: &Path) -> Result<SceneJson, SceneError> {
    let value: serde_json::Value = serde_json::from_str(text).map_err(|e| {
        // serde_json rejects e.g. 1e999 while parsing, before there is a value to locate;
        // name the field from the text up to the error instead.
        let field = (e.to_string().starts_with("number out of range"))
            .then(|| path_at(text, e.line(), e.column()))
            .flatten();
        json_error(file, field, &e)
    })?;
    serde_json::from_str::<SceneJson>(text).map_err(|e| json_error(file, locate(&value), &e))
}

/// Finds the first wall/fluid entry that does not deserialize on its own.
fn locate(value: &serde_json::Value) -> Option<String> {
    fn first_bad<T: for<'de> Deserialize<'de>>(v: &serde_json::Value, key: &str) -> Option<String> {
        let arr = v.get(key)?.as_array()?;
        arr.iter()
            .position(|el| serde_json::from_value::<T>(el.clone()).is_err())
            .map(|i| format!("{key}[{i}]"))
    }
    first_bad::<WallJson>(value, "walls").or_else(|| first_bad::<FluidJson>(value, "fluids"))
}

/// The JSON path (`fluids[0].velocity[0]`) of the value being read at 1-based
/// `line`/`column`, from a scan of the (well-formed so far) text before it.
fn path_at(text: &str, line: usize, column: usize) -> Option<String> {
    enum Frame {
        Object(Option<String>),
        Array(usize),
    }
    let start: usize = (text.split_inclusive('\n'))
        .take(line.saturating_sub(1))
        .map(str::len)
        .sum();
    let prefix = text.get(..(start + column).min(text.len()))?;
    let mut stack = Vec::new();
    let mut key_next = false;
    let mut chars = prefix.chars();
    while let Some(c) = chars.next() {
        match c {
            '"' => {
                let mut s = String::new();
                while let Some(c) = chars.next() {
                    match c {
                        '\\' => {
                            chars.next();
                        }
                        '"' => break,
                        c => s.push(c),
                    }
                }
                if let (true, Some(Frame::Object(key))) = (key_next, stack.last_mut()) {
                    *key = Some(s);
                    key_next = false;
                }
            }
            '{' => {
                stack.push(Frame::Object(None));
                key_next = true;
            }
            '[' => stack.push(Frame::Array(0)),
            '}' | ']' => {
                stack.pop();
            }
            ',' => match stack.last_mut() {
                Some(Frame::Array(i)) => *i += 1,
                Some(Frame::Object(_)) => key_next = true,
                None => {}
            },
            _ => {}
        }
    }
    let mut path = String::new();
    for frame in &stack {
        match frame {
            Frame::Object(Some(key)) if path.is_empty() => path.push_str(key),
            Frame::Object(Some(key)) => path.push_str(&format!(".{key}")),
            Frame::Object(None) => break,
            Frame::Array(i) => path.push_str(&format!("[{i}]")),
        }
    }
    (!path.is_empty()).then_some(path)
}

fn json_error(file: &Path, field: Option<String>, e: &serde_json::Error) -> SceneError {
    let mut message = e.to_string();
    // serde_json appends " at line L column C"; we print the position as file:L:C instead.
    if let Some(i) = message.rfind(" at line ") {
        message.truncate(i);
    }
    SceneError::new(
        file,
        field,
        ErrorKind::Json {
            line: e.line(),
            column: e.column(),
            message,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const DLF_EXAMPLE: &str = r#"{
        "walls":[{"path":"../datasets/models/Box.obj","translation":[0,0,0]}],
        "fluids":[{"path":"../datasets/models/Fluid.obj","velocity":[0.3,0,0.2],
                   "translation":[0,1,0],"start":0,"stop":1,"step":1}]
    }"#;

    #[test]
    fn parses_the_release_example_as_is() {
        let s = parse_scene_json(DLF_EXAMPLE, Path::new("example_scene.json")).unwrap();
        assert_eq!(s.walls[0].path, "../datasets/models/Box.obj");
        assert!(!s.walls[0].invert_normals);
        assert_eq!(s.fluids[0].velocity, [0.3, 0.0, 0.2]);
        assert_eq!(
            (s.fluids[0].start, s.fluids[0].stop, s.fluids[0].step),
            (0, 1, 1)
        );
        assert_eq!(s.particle_radius, None);
    }

    #[test]
    fn canyon_style_invert_normals() {
        let t = r#"{"walls": [{"path":"canyon_boundary.obj", "translation":[0,0,0], "invert_normals": true} ],
"fluids":[{"path":"canyon_emitter.obj","velocity":[0,0,0], "translation":[0,0,0], "start":0, "stop":800, "step":4}]}"#;
        let s = parse_scene_json(t, Path::new("canyon_scene.json")).unwrap();
        assert!(s.walls[0].invert_normals);
        assert_eq!(s.fluids[0].stop, 800);
    }

    #[test]
    fn syntax_error_has_line_and_column() {
        let e = parse_scene_json("{\n  \"walls\": [,]\n}", Path::new("bad.json")).unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("bad.json:2:"), "{msg}");
        assert!(matches!(e.kind, ErrorKind::Json { line: 2, .. }));
    }

    #[test]
    fn shape_errors_name_the_entry() {
        let t = r#"{"walls":[{"path":"a.obj","translation":[0,0,0]},{"translation":[0,0,0]}],"fluids":[]}"#;
        let msg = parse_scene_json(t, Path::new("s.json"))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("s.json:1:")
                && msg.contains("walls[1]")
                && msg.contains("missing field `path`"),
            "{msg}"
        );

        let t = r#"{"walls":[],"fluids":[{"path":"f.obj","translation":[0,0],"velocity":[0,0,0],"start":0,"stop":1,"step":1}]}"#;
        let msg = parse_scene_json(t, Path::new("s.json"))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("fluids[0]") && msg.contains("length 3"),
            "{msg}"
        );

        let t = r#"{"walls":[{"path":"a.obj","translation":[0,0,0],"invert_normal":true}],"fluids":[]}"#;
        let msg = parse_scene_json(t, Path::new("s.json"))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("walls[0]") && msg.contains("unknown field `invert_normal`"),
            "{msg}"
        );

        let msg = parse_scene_json(r#"{"walls":[]}"#, Path::new("s.json"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("missing field `fluids`"), "{msg}");

        let t = r#"{"walls":[],"fluids":[{"path":"f.obj","translation":[0,0,1e999],"velocity":[0,0,0],"start":0,"stop":1,"step":1}]}"#;
        let msg = parse_scene_json(t, Path::new("s.json"))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("out of range") && msg.contains(": fluids[0].translation[2]: "),
            "{msg}"
        );
    }
}
