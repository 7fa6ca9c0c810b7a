//! Fluid volume sampling: a regular grid of spacing 2r inside a closed mesh, like
//! SPlisHSPlasH's `VolumeSampling` in its default mode 0, which DLF calls through
//! `obj_volume_to_particles`.
//!
//! Grid alignment (inferred; SPlisHSPlasH's own offset was not checked): per axis the
//! lattice has `n = floor(extent/2r)` points centred in the mesh's bounding box, i.e.
//! `x_k = c + (k+0.5)·2r − n·2r/2`. For a cube of edge s centred at c this is exactly the
//! DLF fixture's `c + (k+0.5)·2r − s/2` (1 m → 20³ = 8000, 0.5 m → 10³ = 1000 particles),
//! in the fixture's order (x slowest, z fastest, numpy `meshgrid(indexing='ij')`).
//! Inside means |winding number| > 0.5, which is independent of face orientation.

use glam::DVec3;

use crate::mesh::{Closedness, Mesh};

/// Grid points inside `mesh` at spacing `2·radius`, as f32 (untranslated). Fails with the
/// edge statistics if the mesh is not closed: an open surface has no inside.
pub fn sample_volume(mesh: &Mesh, radius: f64) -> Result<Vec<[f32; 3]>, Closedness> {
    sample_volume_observed(mesh, radius, &mut |_| {})
}

/// [`sample_volume`], telling `on_slice` the fraction of the lattice done after each
/// slice of it (for a progress bar on large volumes).
pub fn sample_volume_observed(
    mesh: &Mesh,
    radius: f64,
    on_slice: &mut dyn FnMut(f64),
) -> Result<Vec<[f32; 3]>, Closedness> {
    let closedness = mesh.closedness();
    if !closedness.is_closed() {
        return Err(closedness);
    }
    let (lo, hi) = mesh.bounds();
    let d = 2.0 * radius;
    let centre = (lo + hi) * 0.5;
    let ext = hi - lo;
    // The tolerance absorbs f32 OBJ coordinates (0.9 reads as 0.89999998).
    let count = |e: f64| ((e / d + 1e-4).floor() as usize).max(1);
    let n = [count(ext.x), count(ext.y), count(ext.z)];
    // Same operation order as the fixture: ((k+0.5)·2)·r − s/2, then the centre.
    let coord =
        |k: usize, n: usize, c: f64| ((k as f64 + 0.5) * 2.0 * radius - (n as f64 * d) / 2.0) + c;

    let mut out = Vec::new();
    for i in 0..n[0] {
        for j in 0..n[1] {
            for k in 0..n[2] {
                let p = DVec3::new(
                    coord(i, n[0], centre.x),
                    coord(j, n[1], centre.y),
                    coord(k, n[2], centre.z),
                );
                if mesh.winding_number(p).abs() > 0.5 {
                    out.push(p.as_vec3().to_array());
                }
            }
        }
        on_slice((i + 1) as f64 / n[0] as f64);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::BoxFaces;

    fn cube(edge: f64) -> Mesh {
        Mesh::cuboid(
            DVec3::splat(-edge / 2.0),
            DVec3::splat(edge / 2.0),
            BoxFaces::ALL,
        )
    }

    #[test]
    fn cube_counts_and_alignment() {
        let p = sample_volume(&cube(1.0), 0.025).unwrap();
        assert_eq!(p.len(), 8000);
        assert_eq!(p[0], [-0.475, -0.475, -0.475]);
        assert_eq!(p[1], [-0.475, -0.475, -0.425], "z runs fastest");
        assert_eq!(sample_volume(&cube(0.5), 0.025).unwrap().len(), 1000);
    }

    #[test]
    fn non_box_shape_uses_inside_test() {
        // A tetrahedron-like wedge: half of a cube cut along a diagonal plane.
        let m = Mesh {
            vertices: vec![
                DVec3::new(0.0, 0.0, 0.0),
                DVec3::new(1.0, 0.0, 0.0),
                DVec3::new(0.0, 1.0, 0.0),
                DVec3::new(0.0, 0.0, 1.0),
            ],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        };
        assert!(m.is_closed());
        let p = sample_volume(&m, 0.025).unwrap();
        // Volume 1/6 m³ at 0.05³ per particle ≈ 1333; the staircase loses a bit.
        assert!((1000..1400).contains(&p.len()), "{}", p.len());
        assert!(
            p.iter()
                .all(|q| q[0] + q[1] + q[2] < 1.0 && q.iter().all(|&c| c > 0.0))
        );
    }

    #[test]
    fn open_mesh_is_rejected() {
        let open = Mesh::cuboid(DVec3::ZERO, DVec3::ONE, BoxFaces::NO_BOTTOM);
        let err = sample_volume(&open, 0.025).unwrap_err();
        assert_eq!(err.boundary_edges, 4);
    }
}
