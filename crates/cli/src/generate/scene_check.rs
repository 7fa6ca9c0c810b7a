//! The bad-input rules every generated scene must pass before it is simulated.

use glam::DVec3;
use lf_scene::{GeneratedScene, PointGrid};

/// Checks a generated scene against the bad-input rules: a closed container,
/// every body inside it and clear of the walls, and the particle limit.
pub(super) fn check_scene(s: &GeneratedScene, particles_max: usize) -> crate::CliResult {
    let closed = s.container.closedness();
    if !closed.is_closed() {
        return Err(format!(
            "the container is not closed ({} open, {} non-manifold, {} misoriented edges)",
            closed.boundary_edges, closed.nonmanifold_edges, closed.misoriented_edges
        )
        .into());
    }
    let r = s.particle_radius;
    let dvec = |p: &[f32; 3]| DVec3::from_array(p.map(f64::from));
    let walls = PointGrid::of(s.boundary.positions.iter().map(dvec), 2.0 * r);
    for (b, body) in s.bodies.iter().enumerate() {
        for (i, p) in body.particles.positions.iter().enumerate() {
            let q = dvec(p);
            if s.container.winding_number(q) < 0.5 {
                return Err(format!(
                    "fluid body {b}: particle {i} at {p:?} lies outside the container"
                )
                .into());
            }
            let mut d = f64::INFINITY;
            walls.visit_near(q, |_, w| d = d.min(w.distance(q)));
            // 2r is what DFSPH survives (see lf_scene::generator); the 0.1% absorbs f32
            // rounding of points the generator placed exactly at the gap.
            if d < 2.0 * r * 0.999 {
                return Err(format!(
                    "fluid body {b}: particle {i} at {p:?} overlaps the container wall \
                     ({d:.4} m from a wall particle, less than 2r = {} m)",
                    2.0 * r
                )
                .into());
            }
        }
    }
    let fluid: usize = s.bodies.iter().map(|b| b.particles.len()).sum();
    let total = fluid + s.boundary.len();
    if total > particles_max {
        return Err(format!(
            "{total} particles ({fluid} fluid, {} boundary) exceed --particles-max {particles_max}",
            s.boundary.len()
        )
        .into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generate::args::DEFAULT_PARTICLES_MAX;
    use lf_scene::{GeneratorConfig, generate_scene};

    fn small() -> GeneratedScene {
        let cfg = GeneratorConfig {
            container_size: [(0.6, 0.8); 3],
            bodies: (1, 1),
            scale: (0.6, 0.8),
            ..GeneratorConfig::default()
        };
        generate_scene(&cfg, 0).unwrap()
    }

    fn shift(s: &mut GeneratedScene, d: [f32; 3]) {
        for p in &mut s.bodies[0].particles.positions {
            *p = [p[0] + d[0], p[1] + d[1], p[2] + d[2]];
        }
    }

    #[test]
    fn a_generated_scene_passes() {
        check_scene(&small(), DEFAULT_PARTICLES_MAX).unwrap();
    }

    #[test]
    fn fluid_on_a_wall_is_refused_naming_the_body() {
        let mut s = small();
        // Lowest particle one radius above the floor (y = 0): inside, but on the wall.
        let r = s.particle_radius as f32;
        let min_y = (s.bodies[0].particles.positions.iter())
            .map(|p| p[1])
            .fold(f32::INFINITY, f32::min);
        shift(&mut s, [0.0, r - min_y, 0.0]);
        let e = check_scene(&s, DEFAULT_PARTICLES_MAX)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("fluid body 0") && e.contains("overlaps the container wall"),
            "{e}"
        );
    }

    #[test]
    fn fluid_outside_the_container_is_refused() {
        let mut s = small();
        shift(&mut s, [5.0, 0.0, 0.0]);
        let e = check_scene(&s, DEFAULT_PARTICLES_MAX)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("fluid body 0") && e.contains("outside the container"),
            "{e}"
        );
    }

    #[test]
    fn an_open_container_is_refused() {
        let mut s = small();
        s.container.triangles.pop();
        let e = check_scene(&s, DEFAULT_PARTICLES_MAX)
            .unwrap_err()
            .to_string();
        assert!(e.contains("container is not closed"), "{e}");
    }

    #[test]
    fn the_particle_limit_counts_fluid_and_boundary() {
        let s = small();
        let n = s.fluid().len() + s.boundary.len();
        check_scene(&s, n).unwrap();
        let e = check_scene(&s, n - 1).unwrap_err().to_string();
        assert!(
            e.contains(&format!("exceed --particles-max {}", n - 1)),
            "{e}"
        );
    }
}
