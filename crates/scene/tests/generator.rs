//! The random scene generator: reproducible, bodies inside the container with the wall
//! gap DFSPH needs, no overlaps, ranges as configured, and a round trip through the files.

use std::path::PathBuf;

use glam::DVec3;
use lf_scene::{GenerateError, GeneratedScene, GeneratorConfig, Scene, generate_scene};

const R: f64 = 0.025;

fn cfg() -> GeneratorConfig {
    GeneratorConfig::default()
}

fn dist2(a: [f32; 3], b: [f32; 3]) -> f64 {
    (0..3).map(|k| (a[k] as f64 - b[k] as f64).powi(2)).sum()
}

fn min_dist(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    a.iter()
        .flat_map(|p| b.iter().map(move |q| dist2(*p, *q)))
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

fn scenes() -> Vec<GeneratedScene> {
    (0..4).map(|s| generate_scene(&cfg(), s).unwrap()).collect()
}

#[test]
fn same_seed_same_bits_different_seed_differs() {
    let a = generate_scene(&cfg(), 7).unwrap();
    let b = generate_scene(&cfg(), 7).unwrap();
    let bits = |s: &GeneratedScene| {
        let f = s.fluid();
        (f.positions
            .iter()
            .chain(&f.velocities)
            .chain(&s.boundary.positions))
        .flat_map(|p| p.map(f32::to_bits))
        .collect::<Vec<_>>()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a, b);
    let c = generate_scene(&cfg(), 8).unwrap();
    assert_ne!(bits(&a), bits(&c));
}

#[test]
fn bodies_are_inside_apart_and_in_range() {
    let c = cfg();
    for s in scenes() {
        assert!(s.container.is_closed() && s.container.signed_volume() > 0.0);
        assert!(
            (1..=3).contains(&s.bodies.len()),
            "{} bodies",
            s.bodies.len()
        );
        let (lo, hi) = s.container.bounds();
        for (i, b) in s.bodies.iter().enumerate() {
            assert!(b.mesh.is_closed(), "{:?}", b.mesh.closedness());
            assert!(b.mesh.signed_volume() > 0.0);
            assert!((c.scale.0..=c.scale.1).contains(&b.scale));
            let v = b.velocity.map(f64::from);
            assert!(
                v[0].abs() <= 2.0 && v[2].abs() <= 2.0 && v[1].abs() <= 0.5,
                "{v:?}"
            );
            assert!(b.particles.velocities.iter().all(|&u| u == b.velocity));
            assert!(!b.particles.is_empty());
            for p in &b.particles.positions {
                let q = DVec3::from_array(p.map(f64::from));
                assert!(q.cmpgt(lo).all() && q.cmplt(hi).all(), "{q} outside");
                assert!(s.container.winding_number(q) > 0.5);
            }
            let wall = min_dist(&b.particles.positions, &s.boundary.positions);
            assert!(wall >= 2.0 * R, "body {i}: {wall} m from the wall");
            for other in &s.bodies[i + 1..] {
                let d = min_dist(&b.particles.positions, &other.particles.positions);
                assert!(d >= 2.0 * R, "bodies {d} m apart");
            }
        }
        // Boundary normals point into the box: towards its centre for each face point.
        let centre = ((lo + hi) * 0.5).as_vec3().to_array();
        for (p, n) in s.boundary.positions.iter().zip(&s.boundary.normals) {
            let to_c: f32 = (0..3).map(|k| (centre[k] - p[k]) * n[k]).sum();
            assert!(to_c > 0.0);
        }
    }
}

#[test]
fn optional_viscosity_and_density_within_ranges() {
    let c = GeneratorConfig {
        viscosity: Some((0.01, 0.1)),
        density: Some((500.0, 2000.0)),
        ..cfg()
    };
    let s = generate_scene(&c, 3).unwrap();
    for b in &s.bodies {
        assert!((0.01..=0.1).contains(&b.viscosity.unwrap()));
        assert!((500.0..=2000.0).contains(&b.density.unwrap()));
    }
    assert!(
        generate_scene(&cfg(), 3).unwrap().bodies[0]
            .viscosity
            .is_none()
    );
}

#[test]
fn written_scene_loads_back_with_the_same_particles() {
    let s = generate_scene(&cfg(), 11).unwrap();
    let dir = std::env::temp_dir().join(format!("lf-scene-gen-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let path: PathBuf = s.write(&dir).unwrap();
    let loaded = Scene::load(&path).unwrap();
    let f = s.fluid();
    let g = loaded.initial_fluid();
    assert_eq!(g.positions, f.positions);
    assert_eq!(g.velocities, f.velocities);
    assert_eq!(loaded.boundary(), &s.boundary);
    assert!(dir.join("generator.json").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn too_small_or_crowded_container_is_a_clear_error() {
    let tiny = GeneratorConfig {
        container_size: [(0.4, 0.4); 3],
        scale: (1.5, 1.5),
        ..cfg()
    };
    let e = generate_scene(&tiny, 0).unwrap_err();
    assert!(matches!(e, GenerateError::ContainerTooSmall { .. }), "{e}");
    assert!(e.to_string().contains("container too small"), "{e}");

    // One sphere fits (0.78 m in 0.85 m of room) but two cannot share the box.
    let crowded = GeneratorConfig {
        container_size: [(1.0, 1.0); 3],
        bodies: (2, 2),
        shapes: vec![lf_scene::BodyShape::Sphere { radius: 0.3 }],
        scale: (1.3, 1.3),
        max_attempts: 20,
        ..cfg()
    };
    let e = generate_scene(&crowded, 0).unwrap_err();
    assert!(matches!(e, GenerateError::NoRoom { .. }), "{e}");
    assert!(e.to_string().contains("no free place"), "{e}");
}

#[test]
fn invalid_config_names_the_field() {
    let c = GeneratorConfig { gap: 0.03, ..cfg() };
    let e = generate_scene(&c, 0).unwrap_err().to_string();
    assert!(e.contains("gap") && e.contains("0.05"), "{e}");
    let c = GeneratorConfig {
        bodies: (0, 3),
        ..cfg()
    };
    assert!(
        generate_scene(&c, 0)
            .unwrap_err()
            .to_string()
            .contains("bodies")
    );
}

#[test]
fn default_config_places_bodies_for_many_seeds() {
    for seed in 100..116 {
        if let Err(e) = generate_scene(&cfg(), seed) {
            panic!("seed {seed}: {e}");
        }
    }
}
