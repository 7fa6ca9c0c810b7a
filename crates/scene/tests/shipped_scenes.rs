//! Every shipped scene loads, has the expected particle counts, boundary normals that
//! point into the fluid side, and fluid that starts inside the container, clear of walls.

use std::collections::HashMap;
use std::path::PathBuf;

use glam::DVec3;
use lf_scene::{Mesh, REMOVAL_INTERVAL, Scene, boundary_particle_count, remove_out_of_scene};

fn scene_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/scenes")
        .join(name)
}

fn load(name: &str) -> Scene {
    Scene::load(scene_path(name)).unwrap_or_else(|e| panic!("{e}"))
}

fn v(p: [f32; 3]) -> DVec3 {
    DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

fn translated(m: &Mesh, t: [f32; 3]) -> Mesh {
    let mut m = m.clone();
    for x in &mut m.vertices {
        *x += v(t);
    }
    m
}

/// Whether `p` is inside wall `w`: winding number for a closed mesh; for an open one (the
/// obstacle block has no bottom) its bounding box, which is exact for our box meshes.
fn inside(w: &lf_scene::Wall, p: DVec3) -> bool {
    let m = translated(&w.mesh, w.translation);
    if m.is_closed() {
        m.winding_number(p).abs() > 0.5
    } else {
        let (lo, hi) = m.bounds();
        p.cmpgt(lo).all() && p.cmplt(hi).all()
    }
}

/// The fluid region: inside the first wall (the container), outside every other wall.
fn in_fluid_region(scene: &Scene, p: DVec3) -> bool {
    scene
        .walls
        .iter()
        .enumerate()
        .all(|(i, w)| if i == 0 { inside(w, p) } else { !inside(w, p) })
}

/// Nearest boundary point distance for each query (grid of 0.1 m cells, 3×3×3 search).
fn nearest_boundary_distance(scene: &Scene, queries: &[[f32; 3]]) -> Vec<f64> {
    let cell = 0.1;
    let key = |p: DVec3| ((p / cell).floor()).as_ivec3().to_array();
    let mut grid: HashMap<[i32; 3], Vec<DVec3>> = HashMap::new();
    for &p in &scene.boundary().positions {
        grid.entry(key(v(p))).or_default().push(v(p));
    }
    queries
        .iter()
        .map(|&q| {
            let q = v(q);
            let k = key(q);
            let mut best = f64::INFINITY;
            for dz in -1..=1 {
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        if let Some(ps) = grid.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                            for p in ps {
                                best = best.min(p.distance(q));
                            }
                        }
                    }
                }
            }
            best
        })
        .collect()
}

fn check_scene(name: &str, boundary: usize, initial_fluid: usize) -> Scene {
    let scene = load(name);
    let r = scene.particle_radius;
    assert_eq!(r, 0.025);
    assert!(scene.name.is_some());

    // Counts: each wall gets DLF's int(1.9·area/(π r²)).
    for w in &scene.walls {
        assert_eq!(
            w.particles.len(),
            boundary_particle_count(w.mesh.area(), r),
            "{name}: {}",
            w.path
        );
    }
    let b = scene.boundary();
    assert_eq!(b.len(), boundary, "{name} boundary");
    assert_eq!(b.normals.len(), b.len());
    let fluid = scene.initial_fluid();
    assert_eq!(fluid.len(), initial_fluid, "{name} fluid");
    assert_eq!(fluid.velocities.len(), fluid.len());

    // Normals are unit and point to the fluid side of their wall: a small step along n
    // lands inside the container / outside an obstacle, a step against n the other way.
    for (i, w) in scene.walls.iter().enumerate() {
        let mut covered = 0;
        for (p, n) in w.particles.positions.iter().zip(&w.particles.normals) {
            let (p, n) = (v(*p), v(*n));
            assert!((n.length() - 1.0).abs() < 1e-6);
            let (front, back) = (p + 0.01 * n, p - 0.01 * n);
            let ok = if i == 0 {
                inside(w, front) && !inside(w, back)
            } else {
                !inside(w, front) && inside(w, back)
            };
            assert!(
                ok,
                "{name}: walls[{i}] normal {n} at {p} points away from the fluid"
            );
            if !in_fluid_region(&scene, front) {
                covered += 1; // container floor under an obstacle: unreachable, harmless
            }
        }
        assert!(
            covered * 50 < w.particles.len(),
            "{name}: walls[{i}]: {covered} points covered by other walls"
        );
    }

    // Every particle that will ever be emitted starts in the fluid region, at least one
    // radius from every wall particle.
    for f in &scene.fluids {
        let ps = &f.particles.positions;
        assert!(
            ps.iter().all(|&p| in_fluid_region(&scene, v(p))),
            "{name}: fluid outside the fluid region"
        );
        let d = nearest_boundary_distance(&scene, ps);
        let min = d.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!(
            min >= r,
            "{name}: fluid particle {min} m from a wall particle"
        );
    }
    scene
}

#[test]
fn example() {
    let s = check_scene("example.json", 38706, 8000);
    let f = s.initial_fluid();
    assert!(f.velocities.iter().all(|&u| u == [0.3, 0.0, 0.2]));
    // The cube is centred at (0,1,0): 1 m edge, grid from 0.025 inside each face.
    let (lo, hi) =
        f.positions
            .iter()
            .fold(([f32::MAX; 3], [f32::MIN; 3]), |(mut lo, mut hi), p| {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
                (lo, hi)
            });
    assert_eq!(lo, [-0.475, 0.525, -0.475]);
    assert_eq!(hi, [0.475, 1.475, 0.475]);
    assert!(!s.has_emitters());
    assert!(s.emit(1).is_none());
}

#[test]
fn example_small() {
    check_scene("example_small.json", 38706, 1000);
}

#[test]
fn dam_break() {
    check_scene("dam_break.json", 18385, 8640);
}

#[test]
fn obstacle() {
    let s = check_scene("obstacle.json", 23223 + 1741, 8640);
    assert!(!s.walls[0].invert_normals && s.walls[1].invert_normals);
    // The obstacle's normals point out of it (its faces are outward, invert_normals set).
    let o = &s.walls[1].particles;
    let centre = DVec3::new(0.3, 0.25, 0.0);
    assert!(
        o.positions
            .iter()
            .zip(&o.normals)
            .all(|(p, n)| v(*n).dot(v(*p) - centre) > 0.0)
    );
}

#[test]
fn emitter() {
    let s = check_scene("emitter.json", 38706, 72);
    assert!(s.has_emitters());
    let f = &s.fluids[0];
    assert!(f.is_emitter());
    assert_eq!(f.emission_frames().count(), 50);
    let total: usize = (0..300).filter_map(|t| s.emit(t)).map(|f| f.len()).sum();
    assert_eq!(total, 3600);
    assert!(
        s.emit(4).is_some()
            && s.emit(5).is_none()
            && s.emit(196).is_some()
            && s.emit(200).is_none()
    );
}

#[test]
fn same_file_same_bits() {
    for name in ["example.json", "obstacle.json"] {
        let (a, b) = (load(name), load(name));
        assert_eq!(a.boundary(), b.boundary(), "{name}");
        assert_eq!(a.initial_fluid(), b.initial_fluid(), "{name}");
    }
}

#[test]
fn rollout_loop_api() {
    // What a rollout loop does with the scene: append emissions, remove fallen particles.
    let s = load("emitter.json");
    let bounds = s.removal_bounds().unwrap();
    // min_y = min(b_y) − 0.05·(max(b_y) − min(b_y)) = 0 − 0.05·4.
    assert!((bounds.min_y + 0.2).abs() < 1e-6, "{}", bounds.min_y);
    let mut fluid = lf_scene::Fluid::default();
    for frame in 0..40 {
        if let Some(new) = s.emit(frame) {
            fluid.append(&new);
        }
        // Stand-in for a network step: drop everything through the floor at frame 20.
        if frame == 20 {
            for p in &mut fluid.positions {
                p[1] = -1.0;
            }
        }
        if frame % REMOVAL_INTERVAL == 0 {
            remove_out_of_scene(&mut fluid.positions, &mut fluid.velocities, &bounds);
        }
    }
    // Emissions at 24, 28, 32, 36 remain.
    assert_eq!(fluid.len(), 4 * 72);
}
