//! Drawing a scene from the two seeded streams and placing its obstacles and bodies by
//! rejection sampling.

use std::path::Path;

use glam::{DQuat, DVec3};

use super::{
    BodyShape, ContainerKind, ContainerShape, GenerateError, GeneratedBody, GeneratedObstacle,
    GeneratedScene, GeneratorConfig, ROUNDED_SEGMENTS, Range,
};
use crate::grid::PointGrid;
use crate::mesh::Mesh;
use crate::particles::{Boundary, Fluid};
use crate::rng::{SplitMix64, derive_seed};
use crate::shapes;
use crate::surface::sample_surface;
use crate::volume::sample_volume;

fn uniform(rng: &mut SplitMix64, (lo, hi): Range) -> f64 {
    lo + (hi - lo) * rng.next_f64()
}

/// The mesh as `Scene::load` will read it back from `to_obj` (f32 coordinates, welded).
fn through_obj(mesh: &Mesh) -> Mesh {
    Mesh::from_obj_str(&mesh.to_obj(""), Path::new("<generated>"))
        .expect("a generated mesh is valid OBJ")
}

/// Index of the second random stream (`derive_seed(seed, EXTRA_STREAM)`): far from the
/// wall indices that seed the surface sampling.
const EXTRA_STREAM: u64 = 0x6C66_5F67_656E_5F32;

/// The container mesh of `shape` over the box `[lo, hi]`, faces outward.
fn container_mesh(shape: ContainerShape, lo: DVec3, hi: DVec3) -> Mesh {
    match shape {
        ContainerShape::Box => Mesh::cuboid(lo, hi, crate::mesh::BoxFaces::ALL),
        ContainerShape::Rounded { corner_radius } => {
            shapes::rounded_box(lo, hi, corner_radius, ROUNDED_SEGMENTS)
        }
        ContainerShape::Sloped { angle, azimuth } => shapes::sloped_box(lo, hi, angle, azimuth),
    }
}

/// Draws the container's shape from the extra stream.
fn draw_container(cfg: &GeneratorConfig, size: DVec3, extra: &mut SplitMix64) -> ContainerShape {
    let kind = cfg.containers[(extra.next_u64() % cfg.containers.len() as u64) as usize];
    match kind {
        ContainerKind::Box => ContainerShape::Box,
        ContainerKind::Rounded => {
            let share = uniform(extra, cfg.corner_radius);
            ContainerShape::Rounded {
                corner_radius: share * 0.5 * size.x.min(size.z),
            }
        }
        ContainerKind::Sloped => {
            let azimuth = uniform(extra, (0.0, std::f64::consts::TAU));
            let mut angle = uniform(extra, cfg.slope_deg).to_radians();
            // Keep the rise across the floor to 40 % of the height.
            let run = azimuth.cos().abs() * size.x + azimuth.sin().abs() * size.z;
            let max = (0.4 * size.y / run).atan();
            if angle > max {
                angle = max;
            }
            ContainerShape::Sloped { angle, azimuth }
        }
    }
}

/// A body or obstacle mesh: base shape (a blob with its seed) scaled, rotated, rounded
/// through OBJ text.
fn shaped_mesh(shape: BodyShape, shape_seed: u64, scale: f64, rot: DQuat) -> Mesh {
    let base = shape.mesh_seeded(shape_seed);
    through_obj(&Mesh {
        vertices: base.vertices.iter().map(|&v| rot * (v * scale)).collect(),
        triangles: base.triangles,
    })
}

/// A random scene: see the module comment. Fails if the config is invalid or the bodies
/// cannot be placed.
pub fn generate_scene(cfg: &GeneratorConfig, seed: u64) -> Result<GeneratedScene, GenerateError> {
    cfg.validate()?;
    let r = cfg.particle_radius;
    let mut rng = SplitMix64::new(seed);
    let mut extra = SplitMix64::new(derive_seed(seed, EXTRA_STREAM));

    let size = DVec3::from_array(cfg.container_size.map(|range| uniform(&mut rng, range)));
    let lo = DVec3::new(-0.5 * size.x, 0.0, -0.5 * size.z);
    let container_shape = draw_container(cfg, size, &mut extra);
    let container = through_obj(&container_mesh(container_shape, lo, lo + size));
    // Wall 0's seed, as Scene::from_json derives it from the file's `seed`.
    let mut boundary = sample_surface(&container, r, derive_seed(seed, 0));

    let viscosity = cfg.viscosity.map(|range| uniform(&mut extra, range));
    let density = cfg.density.map(|range| uniform(&mut extra, range));

    let obstacles = place_obstacles(cfg, seed, &container, &boundary, &mut extra)?;
    for o in &obstacles {
        boundary.append(&o.boundary);
    }

    let mut scene = GeneratedScene {
        seed,
        particle_radius: r,
        container_shape,
        container,
        obstacles,
        boundary,
        bodies: Vec::new(),
        viscosity,
        density,
    };
    scene.bodies = place_bodies(cfg, &scene, &mut rng, &mut extra)?;
    Ok(scene)
}

/// Draws and places the fluid bodies (main stream; a blob's noise seed from the extra
/// one) in `scene`'s free space, each `gap` clear of the walls and the bodies before it.
fn place_bodies(
    cfg: &GeneratorConfig,
    scene: &GeneratedScene,
    rng: &mut SplitMix64,
    extra: &mut SplitMix64,
) -> Result<Vec<GeneratedBody>, GenerateError> {
    let r = cfg.particle_radius;
    let (cmin, cmax) = scene.container.bounds();
    let obstacle_meshes: Vec<(Mesh, DVec3, DVec3)> = scene
        .obstacles
        .iter()
        .map(|o| {
            let m = o.world_mesh();
            let (lo, hi) = m.bounds();
            (m, lo, hi)
        })
        .collect();
    let (nlo, nhi) = cfg.bodies;
    let count = nlo + (rng.next_u64() % (nhi - nlo + 1) as u64) as usize;
    let mut occupied = PointGrid::of(scene.boundary.positions.iter().map(|&p| dvec(p)), cfg.gap);

    let mut bodies = Vec::with_capacity(count);
    for body in 0..count {
        let shape = cfg.shapes[(rng.next_u64() % cfg.shapes.len() as u64) as usize];
        let scale = uniform(rng, cfg.scale);
        let axis = random_unit(rng);
        let angle = uniform(rng, (0.0, std::f64::consts::TAU));
        let shape_seed = match shape {
            BodyShape::Blob { .. } => extra.next_u64(),
            _ => 0,
        };
        let mesh = shaped_mesh(
            shape,
            shape_seed,
            scale,
            DQuat::from_axis_angle(axis, angle),
        );
        let local = sample_volume(&mesh, r).expect("generated meshes are closed");
        if local.is_empty() {
            return Err(GenerateError::NoParticles { body, radius: r });
        }
        let velocity = [
            uniform(rng, cfg.velocity_xz),
            uniform(rng, cfg.velocity_y),
            uniform(rng, cfg.velocity_xz),
        ]
        .map(|v| v as f32);

        let free = Free {
            container: &scene.container,
            bounds: (cmin, cmax),
            occupied: &occupied,
            obstacles: &obstacle_meshes,
        };
        let translation = place(&local, &free, cfg, body, rng)?;
        let positions: Vec<[f32; 3]> = local.iter().map(|&p| add(p, translation)).collect();
        for &p in &positions {
            occupied.insert(dvec(p));
        }
        bodies.push(GeneratedBody {
            shape,
            shape_seed,
            scale,
            axis,
            angle,
            mesh,
            translation,
            velocity,
            viscosity: scene.viscosity,
            density: scene.density,
            particles: Fluid {
                velocities: vec![velocity; positions.len()],
                positions,
            },
        });
    }
    Ok(bodies)
}

/// Draws and places the obstacles (extra stream): each one's surface particles inside the
/// container and at least 2·gap from the container's and the other obstacles' particles,
/// so fluid can pass between them. Sampled as `Scene::load` samples wall `1 + i`.
fn place_obstacles(
    cfg: &GeneratorConfig,
    seed: u64,
    container: &Mesh,
    container_points: &Boundary,
    extra: &mut SplitMix64,
) -> Result<Vec<GeneratedObstacle>, GenerateError> {
    let (lo, hi) = cfg.obstacles;
    if hi == 0 {
        return Ok(Vec::new());
    }
    let count = lo + (extra.next_u64() % (hi - lo + 1) as u64) as usize;
    let clearance = 2.0 * cfg.gap;
    let mut taken = PointGrid::of(
        container_points.positions.iter().map(|&p| dvec(p)),
        clearance,
    );
    let (cmin, cmax) = container.bounds();
    let mut out = Vec::with_capacity(count);
    for i in 0..count {
        let shape =
            cfg.obstacle_shapes[(extra.next_u64() % cfg.obstacle_shapes.len() as u64) as usize];
        let scale = uniform(extra, cfg.obstacle_scale);
        let axis = random_unit(extra);
        let angle = uniform(extra, (0.0, std::f64::consts::TAU));
        let shape_seed = match shape {
            BodyShape::Blob { .. } => extra.next_u64(),
            _ => 0,
        };
        let mesh = shaped_mesh(
            shape,
            shape_seed,
            scale,
            DQuat::from_axis_angle(axis, angle),
        );
        let mut local = sample_surface(&mesh, cfg.particle_radius, derive_seed(seed, 1 + i as u64));
        // Out of the obstacle, into the fluid (`invert_normals`).
        for n in &mut local.normals {
            *n = n.map(|c| -c);
        }
        let (plo, phi) = point_bounds(&local.positions);
        let (tlo, thi) = (cmin + clearance - plo, cmax - clearance - phi);
        if (0..3).any(|k| tlo[k] > thi[k]) || local.positions.is_empty() {
            return Err(GenerateError::NoRoomForObstacle {
                obstacle: i,
                attempts: 0,
            });
        }
        let mut placed = None;
        for _ in 0..cfg.max_attempts {
            let t = [0, 1, 2].map(|k| uniform(extra, (tlo[k], thi[k])) as f32);
            let free = local.positions.iter().all(|&p| {
                let q = dvec(add(p, t));
                !taken.any_within(q, clearance) && container.winding_number(q) > 0.5
            });
            if free {
                placed = Some(t);
                break;
            }
        }
        let Some(t) = placed else {
            return Err(GenerateError::NoRoomForObstacle {
                obstacle: i,
                attempts: cfg.max_attempts,
            });
        };
        for p in &mut local.positions {
            *p = add(*p, t);
            taken.insert(dvec(*p));
        }
        out.push(GeneratedObstacle {
            shape,
            shape_seed,
            scale,
            axis,
            angle,
            mesh,
            translation: t,
            boundary: local,
        });
    }
    Ok(out)
}

fn point_bounds(points: &[[f32; 3]]) -> (DVec3, DVec3) {
    points.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(lo, hi), &p| (lo.min(dvec(p)), hi.max(dvec(p))),
    )
}

/// What a fluid body must avoid: the outside of the container, the occupied points, the
/// inside of each obstacle (world mesh and its bounds).
struct Free<'a> {
    container: &'a Mesh,
    bounds: (DVec3, DVec3),
    occupied: &'a PointGrid,
    obstacles: &'a [(Mesh, DVec3, DVec3)],
}

impl Free<'_> {
    fn admits(&self, q: [f32; 3], gap: f64) -> bool {
        let v = dvec(q);
        !self.occupied.any_within(v, gap)
            && self.container.winding_number(v) > 0.5
            && self.obstacles.iter().all(|(m, lo, hi)| {
                v.cmplt(*lo).any() || v.cmpgt(*hi).any() || m.winding_number(v) < 0.5
            })
    }
}

/// Rejection sampling of a translation for `local` (particles relative to the body's
/// centre): every particle inside the container, outside the obstacles and at least
/// `gap` from all occupied points.
fn place(
    local: &[[f32; 3]],
    free: &Free<'_>,
    cfg: &GeneratorConfig,
    body: usize,
    rng: &mut SplitMix64,
) -> Result<[f32; 3], GenerateError> {
    let (cmin, cmax) = free.bounds;
    let (plo, phi) = point_bounds(local);
    // Translations that keep the particle bounds `gap` inside the container's bounds.
    let (tlo, thi) = (cmin + cfg.gap - plo, cmax - cfg.gap - phi);
    for (k, axis) in ['x', 'y', 'z'].into_iter().enumerate() {
        if tlo[k] > thi[k] {
            return Err(GenerateError::ContainerTooSmall {
                body,
                axis,
                body_extent: phi[k] - plo[k],
                room: cmax[k] - cmin[k] - 2.0 * cfg.gap,
            });
        }
    }
    for _ in 0..cfg.max_attempts {
        let t = [0, 1, 2].map(|k| uniform(rng, (tlo[k], thi[k])) as f32);
        if local.iter().all(|&p| free.admits(add(p, t), cfg.gap)) {
            return Ok(t);
        }
    }
    Err(GenerateError::NoRoom {
        body,
        attempts: cfg.max_attempts,
        particles: local.len(),
    })
}

/// Uniform on the unit sphere (Archimedes: z uniform, longitude uniform).
fn random_unit(rng: &mut SplitMix64) -> DVec3 {
    let z = uniform(rng, (-1.0, 1.0));
    let phi = uniform(rng, (0.0, std::f64::consts::TAU));
    let rho = (1.0 - z * z).max(0.0).sqrt();
    DVec3::new(rho * phi.cos(), rho * phi.sin(), z)
}

fn dvec(p: [f32; 3]) -> DVec3 {
    DVec3::from_array(p.map(f64::from))
}

/// Same f32 addition as `Scene` uses to translate sampled particles.
fn add(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
