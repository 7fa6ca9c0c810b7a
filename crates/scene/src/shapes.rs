//! Procedural closed meshes for the scene generator: boxes, UV spheres and cylinders,
//! centred at the origin, faces counter-clockwise seen from outside (positive signed
//! volume), so `sample_volume` fills them and `sample_surface` puts normals inside.

use std::f64::consts::TAU;

use glam::DVec3;

use crate::mesh::{BoxFaces, Mesh};

/// An axis-aligned box of edge lengths `size`, centred at the origin.
pub fn box_mesh(size: DVec3) -> Mesh {
    let h = size * 0.5;
    Mesh::cuboid(-h, h, BoxFaces::ALL)
}

/// A UV sphere of `radius` with `segments` meridians and `rings` latitude bands; the
/// poles are single vertices so the surface stays closed (no slivers to weld).
pub fn uv_sphere(radius: f64, segments: u32, rings: u32) -> Mesh {
    let (segments, rings) = (segments.max(3), rings.max(2));
    let mut vertices = vec![DVec3::new(0.0, radius, 0.0)];
    for j in 1..rings {
        let theta = std::f64::consts::PI * j as f64 / rings as f64;
        vertices.extend(ring(radius * theta.sin(), radius * theta.cos(), segments));
    }
    vertices.push(DVec3::new(0.0, -radius, 0.0));
    let south = vertices.len() as u32 - 1;
    let first = |j: u32| 1 + (j - 1) * segments; // index of ring j's first vertex

    let mut triangles = Vec::new();
    cap(&mut triangles, 0, first(1), segments, true);
    for j in 1..rings - 1 {
        band(&mut triangles, first(j), first(j + 1), segments);
    }
    cap(&mut triangles, south, first(rings - 1), segments, false);
    Mesh {
        vertices,
        triangles,
    }
}

/// A cylinder along y of `radius` and `height`, centred at the origin, `segments` sides.
pub fn cylinder(radius: f64, height: f64, segments: u32) -> Mesh {
    let segments = segments.max(3);
    let h = height * 0.5;
    let mut vertices = vec![DVec3::new(0.0, h, 0.0), DVec3::new(0.0, -h, 0.0)];
    vertices.extend(ring(radius, h, segments));
    vertices.extend(ring(radius, -h, segments));
    let (top, bottom) = (2, 2 + segments);
    let mut triangles = Vec::new();
    cap(&mut triangles, 0, top, segments, true);
    band(&mut triangles, top, bottom, segments);
    cap(&mut triangles, 1, bottom, segments, false);
    Mesh {
        vertices,
        triangles,
    }
}

/// `n` points on a circle of radius `rho` at height `y`, angle increasing from +x to +z.
fn ring(rho: f64, y: f64, n: u32) -> impl Iterator<Item = DVec3> {
    (0..n).map(move |i| {
        let phi = TAU * i as f64 / n as f64;
        DVec3::new(rho * phi.cos(), y, rho * phi.sin())
    })
}

/// A fan from `apex` to the ring starting at `start`; `above` says whether the apex is on
/// the +y side of the ring, which decides the winding that faces outward.
fn cap(tris: &mut Vec<[u32; 3]>, apex: u32, start: u32, n: u32, above: bool) {
    for i in 0..n {
        let (a, b) = (start + i, start + (i + 1) % n);
        tris.push(if above { [apex, b, a] } else { [apex, a, b] });
    }
}

/// Quads between an upper ring and the ring below it, as two outward triangles each.
fn band(tris: &mut Vec<[u32; 3]>, upper: u32, lower: u32, n: u32) {
    for i in 0..n {
        let k = (i + 1) % n;
        let (u0, u1, l0, l1) = (upper + i, upper + k, lower + i, lower + k);
        tris.push([u0, l1, l0]);
        tris.push([u0, u1, l1]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_are_closed_and_outward() {
        let cases = [
            (box_mesh(DVec3::new(1.0, 2.0, 3.0)), 6.0),
            (uv_sphere(1.0, 32, 16), 4.0 / 3.0 * std::f64::consts::PI),
            (cylinder(1.0, 2.0, 32), 2.0 * std::f64::consts::PI),
        ];
        for (m, exact) in cases {
            assert!(m.is_closed(), "{:?}", m.closedness());
            let v = m.signed_volume();
            // Polygonal approximations are a few per cent smaller than the smooth shape.
            assert!(v > 0.95 * exact && v <= exact + 1e-12, "{v} vs {exact}");
        }
    }
}
