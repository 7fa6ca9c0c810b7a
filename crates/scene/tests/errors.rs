//! Error messages name the file, the field and what was expected.

use std::path::{Path, PathBuf};

use lf_scene::{ErrorKind, Scene, SceneError};

/// A scratch directory with a scene.json and some meshes.
struct Dir(PathBuf);

impl Dir {
    fn new(name: &str) -> Dir {
        let d = std::env::temp_dir().join(format!("lf-scene-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("meshes")).unwrap();
        Dir(d)
    }

    fn file(&self, rel: &str, text: &str) -> &Self {
        std::fs::write(self.0.join(rel), text).unwrap();
        self
    }

    fn load(&self, scene: &str) -> SceneError {
        self.file("scene.json", scene);
        Scene::load(self.0.join("scene.json")).expect_err("expected an error")
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

const CUBE: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 0 0 1\nv 1 0 1\nv 0 1 1\nv 1 1 1\n\
f 1 5 7 3\nf 2 4 8 6\nf 1 2 6 5\nf 3 7 8 4\nf 1 3 4 2\nf 5 6 8 7\n";

fn fluid_scene(fluid_fields: &str) -> String {
    format!(
        r#"{{"walls": [{{"path": "meshes/cube.obj", "translation": [0, 0, 0]}}],
  "fluids": [{{"path": "meshes/cube.obj", "translation": [0, 0, 0], {fluid_fields}}}]}}"#
    )
}

fn assert_msg(e: &SceneError, parts: &[&str]) {
    let msg = e.to_string();
    for p in parts {
        assert!(msg.contains(p), "message {msg:?} lacks {p:?}");
    }
}

#[test]
fn missing_mesh_names_scene_field_and_path() {
    let d = Dir::new("missing");
    let e =
        d.load(r#"{"walls": [{"path": "meshes/box.obj", "translation": [0,0,0]}], "fluids": []}"#);
    assert_msg(
        &e,
        &[
            "scene.json: walls[0].path: cannot open meshes/box.obj: ",
            "No such file",
        ],
    );
    assert!(matches!(e.kind, ErrorKind::Io { .. }));
    assert!(std::error::Error::source(&e).is_some());
}

#[test]
fn missing_scene_file() {
    let e = Scene::load("/nonexistent/scene.json").unwrap_err();
    assert_msg(
        &e,
        &["/nonexistent/scene.json: cannot open /nonexistent/scene.json"],
    );
}

#[test]
fn malformed_json_has_line_and_column() {
    let d = Dir::new("malformed");
    let e = d.load("{\n  \"walls\": [\n    {\"path\": \"a.obj\" \"translation\": [0,0,0]}\n  ]\n}");
    assert!(matches!(e.kind, ErrorKind::Json { line: 3, .. }), "{e}");
    assert_msg(&e, &["scene.json:3:"]);
}

#[test]
fn wrong_shape_and_unknown_fields() {
    let d = Dir::new("shape");
    d.file("meshes/cube.obj", CUBE);
    let e = d.load(&fluid_scene(
        r#""velocity": [0,0,0], "start": 0, "stop": 1"#,
    ));
    assert_msg(&e, &["scene.json:", "fluids[0]", "missing field `step`"]);
    let e = d.load(&fluid_scene(
        r#""velocity": [0,0,0], "start": 0, "stop": 1, "step": 1, "scale": 2"#,
    ));
    assert_msg(&e, &["fluids[0]", "unknown field `scale`"]);
    let e = d.load(&fluid_scene(
        r#""velocity": [0,0,0], "start": -1, "stop": 1, "step": 1"#,
    ));
    assert_msg(&e, &["fluids[0]", "-1"]);
}

#[test]
fn non_finite_numbers() {
    let d = Dir::new("nonfinite");
    d.file("meshes/cube.obj", CUBE);
    let e = d.load(&fluid_scene(
        r#""velocity": [0, 1e39, 0], "start": 0, "stop": 1, "step": 1"#,
    ));
    assert_msg(
        &e,
        &["scene.json: fluids[0].velocity[1]: expected a finite number"],
    );
    let e = d.load(
        r#"{"walls": [{"path": "meshes/cube.obj", "translation": [0, 0, 1e400]}], "fluids": []}"#,
    );
    assert_msg(&e, &["scene.json:1:", "number out of range"]);
    let e = d.load(r#"{"walls": [], "fluids": [], "particle_radius": -1}"#);
    assert_msg(
        &e,
        &["scene.json: particle_radius: expected a positive radius"],
    );
}

#[test]
fn emitter_ranges() {
    let d = Dir::new("ranges");
    d.file("meshes/cube.obj", CUBE);
    let e = d.load(&fluid_scene(
        r#""velocity": [0,0,0], "start": 0, "stop": 10, "step": 0"#,
    ));
    assert_msg(&e, &["scene.json: fluids[0].step: expected a step >= 1"]);
    let e = d.load(&fluid_scene(
        r#""velocity": [0,0,0], "start": 10, "stop": 5, "step": 1"#,
    ));
    assert_msg(
        &e,
        &[
            "scene.json: fluids[0].stop: expected stop > start",
            "start 10 stop 5",
        ],
    );
    let e = d.load(&fluid_scene(
        r#""velocity": [0,0,0], "start": 3, "stop": 3, "step": 1"#,
    ));
    assert_msg(&e, &["fluids[0].stop"]);
}

#[test]
fn open_fluid_mesh() {
    let d = Dir::new("open");
    d.file("meshes/cube.obj", CUBE);
    // The cube without its last face.
    let open: String = CUBE.lines().take(13).map(|l| format!("{l}\n")).collect();
    d.file("meshes/open.obj", &open);
    let e = d.load(
        r#"{"walls": [{"path": "meshes/cube.obj", "translation": [0,0,0]}],
            "fluids": [{"path": "meshes/open.obj", "translation": [0,0,0], "velocity": [0,0,0],
                        "start": 0, "stop": 1, "step": 1}]}"#,
    );
    assert_msg(
        &e,
        &["scene.json: fluids[0].path: fluid mesh meshes/open.obj is not closed (4 boundary edges"],
    );
    // An open mesh is fine as a wall.
    d.file(
        "scene.json",
        r#"{"walls": [{"path": "meshes/open.obj", "translation": [0,0,0]}], "fluids": []}"#,
    );
    let s = Scene::load(d.0.join("scene.json")).unwrap();
    assert!(s.boundary().len() > 1000);
}

#[test]
fn empty_and_zero_area_meshes() {
    let d = Dir::new("empty");
    d.file("meshes/empty.obj", "# nothing here\n");
    d.file("meshes/flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n");
    let e = d
        .load(r#"{"walls": [{"path": "meshes/empty.obj", "translation": [0,0,0]}], "fluids": []}"#);
    assert_msg(
        &e,
        &["scene.json: walls[0].path: mesh meshes/empty.obj has no triangles"],
    );
    let e =
        d.load(r#"{"walls": [{"path": "meshes/flat.obj", "translation": [0,0,0]}], "fluids": []}"#);
    assert_msg(
        &e,
        &["scene.json: walls[0].path: mesh meshes/flat.obj has surface area 0"],
    );
    assert!(matches!(e.kind, ErrorKind::ZeroArea { .. }));
}

#[test]
fn paths_are_relative_to_the_scene_file() {
    let d = Dir::new("relative");
    d.file("meshes/cube.obj", CUBE);
    d.file(
        "scene.json",
        &fluid_scene(r#""velocity": [1,2,3], "start": 0, "stop": 1, "step": 1"#),
    );
    // Load from a different working directory's point of view: only the scene path matters.
    let s = Scene::load(d.0.join("scene.json")).unwrap();
    assert_eq!(s.initial_fluid().len(), 8000);
    assert_eq!(s.fluids[0].resolved_path, d.0.join("meshes/cube.obj"));
    assert_eq!(Path::new(&s.fluids[0].path), Path::new("meshes/cube.obj"));
}
