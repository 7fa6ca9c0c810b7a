//! Writing a generated scene: its meshes as OBJ, `scene.json` in the CConv format and
//! `generator.json` with what that format cannot carry.

use std::path::{Path, PathBuf};

use super::{ContainerShape, GenerateError, GeneratedObstacle, GeneratedScene};
use crate::mesh::Mesh;
use crate::particles::Fluid;

impl GeneratedScene {
    /// All fluid particles, bodies in order (what `Scene::initial_fluid` gives back).
    pub fn fluid(&self) -> Fluid {
        let mut out = Fluid::default();
        for b in &self.bodies {
            out.append(&b.particles);
        }
        out
    }

    /// The container's kind, drawn parameters and bounds, as JSON.
    pub fn container_json(&self) -> serde_json::Value {
        let (lo, hi) = self.container.bounds();
        let mut v = serde_json::json!({
            "shape": self.container_shape.name(),
            "min": lo.to_array(),
            "max": hi.to_array(),
        });
        match self.container_shape {
            ContainerShape::Box => {}
            ContainerShape::Rounded { corner_radius } => {
                v["corner_radius"] = corner_radius.into();
            }
            ContainerShape::Sloped { angle, azimuth } => {
                v["slope_angle"] = angle.into();
                v["slope_azimuth"] = azimuth.into();
            }
        }
        v
    }

    /// The wall meshes in scene coordinates, in wall order: the container, then each
    /// obstacle (whose sampled normals are to be inverted).
    pub fn wall_meshes(&self) -> Vec<Mesh> {
        std::iter::once(self.container.clone())
            .chain(self.obstacles.iter().map(GeneratedObstacle::world_mesh))
            .collect()
    }

    /// Writes `scene.json` (CConv format, runnable by `lf rollout` and DLF's
    /// `run_network.py`), `container.obj`, `obstacle<i>.obj` (walls with `invert_normals`),
    /// `fluid<i>.obj`, and `generator.json` with what the scene format cannot carry
    /// (container kind, shapes, scales, rotations, blob seeds, viscosity, density). Returns
    /// the path of `scene.json`.
    pub fn write(&self, dir: impl AsRef<Path>) -> Result<PathBuf, GenerateError> {
        self.write_with(dir, |path, bytes| std::fs::write(path, bytes))
    }

    /// [`GeneratedScene::write`] with each file written by `write_file` (e.g. an atomic
    /// writer), `scene.json` last, so a scene whose `scene.json` exists is complete.
    pub fn write_with(
        &self,
        dir: impl AsRef<Path>,
        mut write_file: impl FnMut(&Path, &[u8]) -> std::io::Result<()>,
    ) -> Result<PathBuf, GenerateError> {
        let dir = dir.as_ref();
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| GenerateError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let mut write = |name: &str, text: String| {
            let path = dir.join(name);
            write_file(&path, text.as_bytes()).map_err(io(&path))
        };
        write(
            "container.obj",
            self.container.to_obj(&format!(
                "generated {} container (faces outward)",
                self.container_shape.name()
            )),
        )?;
        let mut walls = vec![serde_json::json!({
            "path": "container.obj", "translation": [0.0, 0.0, 0.0],
        })];
        let mut obstacles = Vec::new();
        for (i, o) in self.obstacles.iter().enumerate() {
            let name = format!("obstacle{i}.obj");
            let about = format!(
                "generated {} obstacle, scale {}, rotated {} rad about {:?} (faces outward; \
                 the scene inverts its normals so they point into the fluid)",
                o.shape.name(),
                o.scale,
                o.angle,
                o.axis.to_array()
            );
            write(&name, o.mesh.to_obj(&about))?;
            walls.push(serde_json::json!({
                "path": name,
                "translation": o.translation.map(f64::from),
                "invert_normals": true,
            }));
            obstacles.push(serde_json::json!({
                "path": name,
                "shape": format!("{:?}", o.shape),
                "shape_seed": o.shape_seed,
                "scale": o.scale,
                "axis": o.axis.to_array(),
                "angle": o.angle,
            }));
        }
        let mut fluids = Vec::new();
        let mut params = Vec::new();
        for (i, b) in self.bodies.iter().enumerate() {
            let name = format!("fluid{i}.obj");
            let about = format!(
                "generated {} body, scale {}, rotated {} rad about {:?}",
                b.shape.name(),
                b.scale,
                b.angle,
                b.axis.to_array()
            );
            write(&name, b.mesh.to_obj(&about))?;
            fluids.push(serde_json::json!({
                "path": name,
                "translation": b.translation.map(f64::from),
                "velocity": b.velocity.map(f64::from),
                "start": 0, "stop": 1, "step": 1,
            }));
            params.push(serde_json::json!({
                "path": name,
                "shape": format!("{:?}", b.shape),
                "shape_seed": b.shape_seed,
                "scale": b.scale,
                "axis": b.axis.to_array(),
                "angle": b.angle,
                "viscosity": b.viscosity,
                "density": b.density,
            }));
        }
        let scene = serde_json::json!({
            "name": format!("generated scene, seed {}", self.seed),
            "particle_radius": self.particle_radius,
            "seed": self.seed,
            "walls": walls,
            "fluids": fluids,
        });
        let meta = serde_json::json!({
            "seed": self.seed,
            "container": self.container_json(),
            "obstacles": obstacles,
            "viscosity": self.viscosity,
            "density": self.density,
            "fluids": params,
        });
        let pretty = |v: &serde_json::Value| serde_json::to_string_pretty(v).expect("plain JSON");
        write("generator.json", pretty(&meta))?;
        write("scene.json", pretty(&scene))?;
        Ok(dir.join("scene.json"))
    }
}
