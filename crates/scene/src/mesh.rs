//! Triangle meshes: OBJ loading (tobj, triangulated), area, triangle normals, closedness,
//! signed volume, winding number, and a generator for the axis-aligned boxes we ship.
//!
//! Geometry is kept in f64 like Open3D's `TriangleMesh` (which DLF samples from), so that
//! areas and particle counts are computed the same way; OBJ coordinates are read as f32 by
//! tobj (its `use_f64` feature would change the type for every crate in the workspace).

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

use glam::DVec3;

use crate::error::{ErrorKind, SceneError};

/// An indexed triangle mesh. Triangle winding defines the normal by the right-hand rule
/// (`(v1−v0)×(v2−v0)`), as in Open3D's `compute_triangle_normals`.
#[derive(Clone, Debug, PartialEq)]
pub struct Mesh {
    pub vertices: Vec<DVec3>,
    pub triangles: Vec<[u32; 3]>,
}

/// Edge statistics of a mesh; closed means all three counts are zero.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Closedness {
    /// Edges used by exactly one triangle (holes).
    pub boundary_edges: usize,
    /// Edges used by more than two triangles.
    pub nonmanifold_edges: usize,
    /// Edges used by two triangles that traverse it in the same direction (flipped faces).
    pub misoriented_edges: usize,
}

impl Closedness {
    pub fn is_closed(&self) -> bool {
        self.boundary_edges == 0 && self.nonmanifold_edges == 0 && self.misoriented_edges == 0
    }
}

/// Which faces of a generated box to emit (an obstacle standing on a floor has no bottom).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BoxFaces {
    pub bottom: bool,
    pub top: bool,
}

impl BoxFaces {
    pub const ALL: BoxFaces = BoxFaces {
        bottom: true,
        top: true,
    };
    pub const NO_BOTTOM: BoxFaces = BoxFaces {
        bottom: false,
        top: true,
    };
}

impl Mesh {
    /// Loads an OBJ file: all objects/groups merged, polygons triangulated, vertices with
    /// bit-identical positions welded (tobj gives each object its own vertex list, and a
    /// closedness check needs shared vertices). Normals/texture coordinates are ignored:
    /// like Open3D's triangle normals, ours come from the winding order.
    pub fn load_obj(path: impl AsRef<Path>) -> Result<Mesh, SceneError> {
        let path = path.as_ref();
        let text = crate::error::read_text(path)?;
        Mesh::from_obj_str(&text, path)
    }

    /// Parses OBJ text; `path` is only used in error messages.
    pub fn from_obj_str(text: &str, path: &Path) -> Result<Mesh, SceneError> {
        // `..Default::default()` covers fields that tobj's optional features add when another
        // crate in the workspace enables them.
        #[allow(clippy::needless_update)]
        let options = tobj::LoadOptions {
            triangulate: true,
            single_index: false,
            ignore_points: true,
            ignore_lines: true,
            ..Default::default()
        };
        // Materials are irrelevant here; a missing .mtl must not fail the load.
        let (models, _materials) = tobj::load_obj_buf(&mut text.as_bytes(), &options, |_| {
            Err(tobj::LoadError::OpenFileFailed)
        })
        .map_err(|e| {
            SceneError::new(
                path,
                None,
                ErrorKind::Obj {
                    path: path.to_path_buf(),
                    message: e.to_string(),
                },
            )
        })?;

        let mut vertices = Vec::new();
        let mut triangles = Vec::new();
        let mut weld: HashMap<[u64; 3], u32> = HashMap::new();
        for model in &models {
            let m = &model.mesh;
            let mut local = Vec::with_capacity(m.positions.len() / 3);
            for p in m.positions.chunks_exact(3) {
                let v = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                if !v.is_finite() {
                    return Err(SceneError::new(
                        path,
                        None,
                        ErrorKind::Obj {
                            path: path.to_path_buf(),
                            message: format!("vertex {v} is not finite"),
                        },
                    ));
                }
                // +0.0 keeps -0.0 and 0.0 the same key.
                let key = [
                    (v.x + 0.0).to_bits(),
                    (v.y + 0.0).to_bits(),
                    (v.z + 0.0).to_bits(),
                ];
                let id = *weld.entry(key).or_insert_with(|| {
                    vertices.push(v);
                    (vertices.len() - 1) as u32
                });
                local.push(id);
            }
            for t in m.indices.chunks_exact(3) {
                let idx = |i: u32| {
                    local.get(i as usize).copied().ok_or_else(|| {
                        SceneError::new(
                            path,
                            None,
                            ErrorKind::Obj {
                                path: path.to_path_buf(),
                                message: format!("face index {i} out of range"),
                            },
                        )
                    })
                };
                triangles.push([idx(t[0])?, idx(t[1])?, idx(t[2])?]);
            }
        }
        if triangles.is_empty() {
            return Err(SceneError::new(
                path,
                None,
                ErrorKind::EmptyMesh {
                    path: path.to_path_buf(),
                },
            ));
        }
        Ok(Mesh {
            vertices,
            triangles,
        })
    }

    /// An axis-aligned box with faces oriented outward (counter-clockwise seen from outside).
    pub fn cuboid(min: DVec3, max: DVec3, faces: BoxFaces) -> Mesh {
        // Corner i has x from bit 0, y from bit 1, z from bit 2.
        let vertices = (0..8)
            .map(|i| {
                DVec3::new(
                    if i & 1 != 0 { max.x } else { min.x },
                    if i & 2 != 0 { max.y } else { min.y },
                    if i & 4 != 0 { max.z } else { min.z },
                )
            })
            .collect();
        let mut quads: Vec<[u32; 4]> = vec![[0, 4, 6, 2], [1, 3, 7, 5]]; // -x, +x
        if faces.bottom {
            quads.push([0, 1, 5, 4]); // -y
        }
        if faces.top {
            quads.push([2, 6, 7, 3]); // +y
        }
        quads.extend([[0, 2, 3, 1], [4, 5, 7, 6]]); // -z, +z
        let triangles = quads
            .iter()
            .flat_map(|&[a, b, c, d]| [[a, b, c], [a, c, d]])
            .collect();
        Mesh {
            vertices,
            triangles,
        }
    }

    /// Writes the mesh as a minimal OBJ (`v` and `f` lines, 1-based indices).
    pub fn to_obj(&self, comment: &str) -> String {
        let mut s = String::new();
        for line in comment.lines() {
            let _ = writeln!(s, "# {line}");
        }
        for v in &self.vertices {
            let _ = writeln!(s, "v {} {} {}", v.x, v.y, v.z);
        }
        for t in &self.triangles {
            let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
        }
        s
    }

    fn corners(&self, i: usize) -> [DVec3; 3] {
        let t = self.triangles[i];
        [
            self.vertices[t[0] as usize],
            self.vertices[t[1] as usize],
            self.vertices[t[2] as usize],
        ]
    }

    /// `(v1−v0)×(v2−v0)`: twice the area times the unit normal.
    fn cross(&self, i: usize) -> DVec3 {
        let [a, b, c] = self.corners(i);
        (b - a).cross(c - a)
    }

    pub fn triangle_area(&self, i: usize) -> f64 {
        0.5 * self.cross(i).length()
    }

    /// Per-triangle areas, in triangle order.
    pub fn triangle_areas(&self) -> Vec<f64> {
        (0..self.triangles.len())
            .map(|i| self.triangle_area(i))
            .collect()
    }

    /// Total surface area, summed in triangle order like Open3D's `GetSurfaceArea`.
    pub fn area(&self) -> f64 {
        (0..self.triangles.len())
            .map(|i| self.triangle_area(i))
            .sum()
    }

    /// Unit normal of triangle `i` by the right-hand rule; zero for a degenerate triangle.
    pub fn triangle_normal(&self, i: usize) -> DVec3 {
        self.cross(i).normalize_or_zero()
    }

    pub fn triangle_normals(&self) -> Vec<DVec3> {
        (0..self.triangles.len())
            .map(|i| self.triangle_normal(i))
            .collect()
    }

    /// Counts the edges that keep the mesh from being a closed, consistently oriented
    /// surface: each undirected edge must be used once in each direction.
    pub fn closedness(&self) -> Closedness {
        let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                if a != b {
                    *directed.entry((a, b)).or_default() += 1;
                }
            }
        }
        let mut c = Closedness {
            boundary_edges: 0,
            nonmanifold_edges: 0,
            misoriented_edges: 0,
        };
        for (&(a, b), &fwd) in &directed {
            let back = directed.get(&(b, a)).copied().unwrap_or(0);
            // Visit each undirected edge once: from its smaller end, or when it has no reverse.
            if back > 0 && a > b {
                continue;
            }
            match fwd + back {
                1 => c.boundary_edges += 1,
                2 if fwd == 1 => {}
                2 => c.misoriented_edges += 1,
                _ => c.nonmanifold_edges += 1,
            }
        }
        c
    }

    pub fn is_closed(&self) -> bool {
        self.closedness().is_closed()
    }

    /// Signed enclosed volume (divergence theorem); positive when faces point outward.
    /// Meaningful only for a closed mesh.
    pub fn signed_volume(&self) -> f64 {
        (0..self.triangles.len())
            .map(|i| {
                let [a, b, c] = self.corners(i);
                a.dot(b.cross(c))
            })
            .sum::<f64>()
            / 6.0
    }

    /// Axis-aligned bounds `(min, max)` of the vertices.
    pub fn bounds(&self) -> (DVec3, DVec3) {
        self.vertices.iter().fold(
            (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
            |(lo, hi), &v| (lo.min(v), hi.max(v)),
        )
    }

    /// Generalized winding number at `p` (van Oosterom–Strackee solid angles / 4π):
    /// ±1 inside a closed mesh (sign = orientation), 0 outside. Robust for points off the
    /// surface, with no ray/edge degeneracies.
    pub fn winding_number(&self, p: DVec3) -> f64 {
        let mut omega = 0.0;
        for i in 0..self.triangles.len() {
            let [a, b, c] = self.corners(i);
            let (a, b, c) = (a - p, b - p, c - p);
            let (la, lb, lc) = (a.length(), b.length(), c.length());
            let num = a.dot(b.cross(c));
            let den = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
            omega += 2.0 * num.atan2(den);
        }
        omega / (4.0 * std::f64::consts::PI)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box() -> Mesh {
        Mesh::cuboid(DVec3::splat(-0.5), DVec3::splat(0.5), BoxFaces::ALL)
    }

    #[test]
    fn cuboid_is_closed_outward_and_measured() {
        let m = Mesh::cuboid(
            DVec3::new(-1.0, 0.0, -1.0),
            DVec3::new(1.0, 4.0, 1.0),
            BoxFaces::ALL,
        );
        assert!(m.is_closed());
        assert_eq!(m.triangles.len(), 12);
        assert!((m.area() - 40.0).abs() < 1e-12);
        assert!((m.signed_volume() - 16.0).abs() < 1e-12);
        let centre = DVec3::new(0.0, 2.0, 0.0);
        for i in 0..m.triangles.len() {
            let [a, b, c] = m.corners(i);
            let mid = (a + b + c) / 3.0;
            assert!(
                m.triangle_normal(i).dot(mid - centre) > 0.0,
                "triangle {i} points inward"
            );
        }
        assert!((m.winding_number(centre) - 1.0).abs() < 1e-9);
        assert!(m.winding_number(DVec3::new(0.0, 5.0, 0.0)).abs() < 1e-9);
    }

    #[test]
    fn open_and_flipped_meshes_are_detected() {
        let open = Mesh::cuboid(DVec3::ZERO, DVec3::ONE, BoxFaces::NO_BOTTOM);
        let c = open.closedness();
        assert_eq!(c.boundary_edges, 4);
        assert!(!c.is_closed());

        let mut flipped = unit_box();
        flipped.triangles[0].swap(1, 2);
        let c = flipped.closedness();
        assert!(c.misoriented_edges > 0, "{c:?}");

        let mut inverted = unit_box();
        for t in &mut inverted.triangles {
            t.swap(1, 2);
        }
        assert!(inverted.is_closed(), "consistently inward is still closed");
        assert!((inverted.signed_volume() + 1.0).abs() < 1e-12);
    }

    #[test]
    fn obj_round_trip_welds_and_triangulates() {
        let m = unit_box();
        let text = m.to_obj("unit box");
        let back = Mesh::from_obj_str(&text, Path::new("mem.obj")).unwrap();
        // tobj renumbers vertices by first use; the triangles' corners must be the same.
        assert_eq!(back.triangles.len(), m.triangles.len());
        for i in 0..m.triangles.len() {
            assert_eq!(back.corners(i), m.corners(i));
        }
        assert!(back.is_closed());

        // Quads, per-face normals (`f a//n`), two objects sharing vertex positions.
        let quads = "o a\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1 4//1\n\
                     o b\nv 0 0 0\nv 0 1 0\nv 1 1 0\nv 1 0 0\nf 8 5 6 7\n";
        let m = Mesh::from_obj_str(quads, Path::new("q.obj")).unwrap();
        assert_eq!(
            m.vertices.len(),
            4,
            "identical positions welded across objects"
        );
        assert_eq!(m.triangles.len(), 4);
        assert!(
            m.is_closed(),
            "two opposite quads form a closed (flat) surface"
        );
        assert!((m.area() - 2.0).abs() < 1e-12);

        // The same two quads with the second one starting at the same corner: both fans
        // use the diagonal 1–3, which then has four triangles.
        let shared = quads.replace("f 8 5 6 7", "f 5 6 7 8");
        let c = Mesh::from_obj_str(&shared, Path::new("q.obj"))
            .unwrap()
            .closedness();
        assert_eq!(c.nonmanifold_edges, 1, "{c:?}");
    }

    #[test]
    fn empty_obj_is_an_error() {
        let e = Mesh::from_obj_str("# nothing\nv 0 0 0\n", Path::new("e.obj")).unwrap_err();
        assert!(matches!(e.kind, ErrorKind::EmptyMesh { .. }), "{e}");
        assert!(e.to_string().contains("e.obj"), "{e}");
    }
}
