//! What the generator draws from: body and container shapes, the ranges, their checks.

use glam::DVec3;

use super::GenerateError;
use crate::mesh::Mesh;
use crate::scene::DEFAULT_PARTICLE_RADIUS;
use crate::shapes;

/// A closed interval `[lo, hi]` to draw uniformly from.
pub type Range = (f64, f64);

/// The base shape of a fluid body or obstacle, before the random scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BodyShape {
    Cube {
        edge: f64,
    },
    Sphere {
        radius: f64,
    },
    Cylinder {
        radius: f64,
        height: f64,
    },
    /// A sphere with seeded low-frequency radial noise, radius within
    /// `radius·[1 − amplitude, 1 + amplitude]` ([`shapes::blob`]); each body draws its own
    /// noise seed.
    Blob {
        radius: f64,
        amplitude: f64,
    },
}

/// The blob `lf generate --shapes blob` uses: as large as the default sphere, ±30 %.
pub const DEFAULT_BLOB: BodyShape = BodyShape::Blob {
    radius: 0.25,
    amplitude: 0.3,
};

impl BodyShape {
    /// The mesh; a blob's noise is that of seed 0 (see [`BodyShape::mesh_seeded`]).
    pub fn mesh(&self) -> Mesh {
        self.mesh_seeded(0)
    }

    /// The mesh, a blob's noise drawn from `seed` (other shapes ignore it).
    pub fn mesh_seeded(&self, seed: u64) -> Mesh {
        match *self {
            BodyShape::Cube { edge } => shapes::box_mesh(DVec3::splat(edge)),
            BodyShape::Sphere { radius } => shapes::uv_sphere(radius, 24, 12),
            BodyShape::Cylinder { radius, height } => shapes::cylinder(radius, height, 24),
            BodyShape::Blob { radius, amplitude } => shapes::blob(radius, amplitude, seed, 32, 16),
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            BodyShape::Cube { .. } => "cube",
            BodyShape::Sphere { .. } => "sphere",
            BodyShape::Cylinder { .. } => "cylinder",
            BodyShape::Blob { .. } => "blob",
        }
    }

    /// An upper bound of the enclosed volume (m³) before scaling.
    pub fn volume_bound(&self) -> f64 {
        use std::f64::consts::PI;
        match *self {
            BodyShape::Cube { edge } => edge.powi(3),
            BodyShape::Sphere { radius } => 4.0 / 3.0 * PI * radius.powi(3),
            BodyShape::Cylinder { radius, height } => PI * radius * radius * height,
            BodyShape::Blob { radius, amplitude } => {
                4.0 / 3.0 * PI * (radius * (1.0 + amplitude)).powi(3)
            }
        }
    }

    /// An upper bound of the surface area (m²) before scaling (a blob's noise adds some
    /// area over its bounding sphere's; twice that bounds it for amplitudes up to 0.9).
    pub fn area_bound(&self) -> f64 {
        use std::f64::consts::PI;
        match *self {
            BodyShape::Cube { edge } => 6.0 * edge * edge,
            BodyShape::Sphere { radius } => 4.0 * PI * radius * radius,
            BodyShape::Cylinder { radius, height } => 2.0 * PI * radius * (radius + height),
            BodyShape::Blob { radius, amplitude } => {
                8.0 * PI * (radius * (1.0 + amplitude)).powi(2)
            }
        }
    }
}

/// The kinds of container to draw from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ContainerKind {
    /// An axis-aligned box.
    Box,
    /// A box whose vertical edges are rounded ([`shapes::rounded_box`]).
    Rounded,
    /// A box whose floor is a tilted plane ([`shapes::sloped_box`]).
    Sloped,
}

/// A drawn container: its kind and the parameters drawn for it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ContainerShape {
    Box,
    /// Vertical edges rounded with radius `corner_radius` (m); at half the smaller
    /// horizontal side the short sides are half circles (a square box: a cylinder tank).
    Rounded {
        corner_radius: f64,
    },
    /// The floor rises by `angle` (rad) along the horizontal direction `azimuth` (rad from
    /// +x towards +z); its lowest corner is at y = 0.
    Sloped {
        angle: f64,
        azimuth: f64,
    },
}

impl ContainerShape {
    pub fn name(&self) -> &'static str {
        match self {
            ContainerShape::Box => "box",
            ContainerShape::Rounded { .. } => "rounded",
            ContainerShape::Sloped { .. } => "sloped",
        }
    }
}

/// Facets per rounded corner of a rounded container.
pub const ROUNDED_SEGMENTS: u32 = 8;

#[derive(Clone, Debug, PartialEq)]
pub struct GeneratorConfig {
    /// Container inner extents along x, y, z (m); the floor is at y = 0, x and z centred.
    pub container_size: [Range; 3],
    /// Number of fluid bodies, inclusive (the paper: 1–3).
    pub bodies: (usize, usize),
    /// Base shapes, one drawn per body.
    pub shapes: Vec<BodyShape>,
    /// Uniform scale factor applied to the base shape (the paper: 0.5–1.5).
    pub scale: Range,
    pub velocity_xz: Range,
    pub velocity_y: Range,
    /// Container kinds, one drawn per scene (default: boxes only).
    pub containers: Vec<ContainerKind>,
    /// Corner radius of a rounded container as a share of half its smaller horizontal
    /// side (1 = half circles), drawn per scene.
    pub corner_radius: Range,
    /// Floor tilt of a sloped container in degrees, drawn per scene; the rise across the
    /// floor is kept to at most 40 % of the height (the tilt shrinks to fit).
    pub slope_deg: Range,
    /// Number of static obstacles, inclusive (default none).
    pub obstacles: (usize, usize),
    /// Base shapes of the obstacles, one drawn per obstacle.
    pub obstacle_shapes: Vec<BodyShape>,
    /// Uniform scale of an obstacle's base shape.
    pub obstacle_scale: Range,
    /// Kinematic viscosity range of the standard viscosity (`lf_sph::DfsphConfig::
    /// viscosity`), one value per scene; `None` keeps the simulator default (none).
    pub viscosity: Option<Range>,
    /// Rest density range (the paper: 500–2000 when varied), one value per scene;
    /// `None` = the simulator's 1000.
    pub density: Option<Range>,
    pub particle_radius: f64,
    /// Least distance from a fluid particle to any boundary particle or to a particle of
    /// another body (m); at least 2r, see the module comment.
    pub gap: f64,
    /// Placement tries per body before giving up.
    pub max_attempts: usize,
}

impl Default for GeneratorConfig {
    fn default() -> Self {
        let r = DEFAULT_PARTICLE_RADIUS;
        GeneratorConfig {
            container_size: [(1.5, 2.5), (1.5, 2.5), (1.5, 2.5)],
            bodies: (1, 3),
            shapes: vec![
                BodyShape::Cube { edge: 0.4 },
                BodyShape::Sphere { radius: 0.25 },
                BodyShape::Cylinder {
                    radius: 0.2,
                    height: 0.4,
                },
            ],
            scale: (0.5, 1.5),
            velocity_xz: (-2.0, 2.0),
            velocity_y: (-0.5, 0.5),
            containers: vec![ContainerKind::Box],
            corner_radius: (0.25, 1.0),
            slope_deg: (5.0, 20.0),
            obstacles: (0, 0),
            obstacle_shapes: vec![
                BodyShape::Cube { edge: 0.4 },
                BodyShape::Sphere { radius: 0.25 },
                BodyShape::Cylinder {
                    radius: 0.2,
                    height: 0.4,
                },
            ],
            obstacle_scale: (0.5, 1.0),
            viscosity: None,
            density: None,
            particle_radius: r,
            gap: 3.0 * r,
            max_attempts: 200,
        }
    }
}

fn config_err(field: &'static str, expected: impl Into<String>) -> GenerateError {
    GenerateError::Config {
        field,
        expected: expected.into(),
    }
}

fn check_range(field: &'static str, (lo, hi): Range, min: f64) -> Result<(), GenerateError> {
    if lo.is_finite() && hi.is_finite() && min <= lo && lo <= hi {
        Ok(())
    } else {
        Err(config_err(
            field,
            format!("finite lo <= hi with lo >= {min}, got ({lo}, {hi})"),
        ))
    }
}

impl GeneratorConfig {
    pub fn validate(&self) -> Result<(), GenerateError> {
        let r = self.particle_radius;
        if !(r.is_finite() && r > 0.0) {
            return Err(config_err("particle_radius", format!("> 0, got {r}")));
        }
        for (k, &range) in self.container_size.iter().enumerate() {
            let field = [
                "container_size[x]",
                "container_size[y]",
                "container_size[z]",
            ][k];
            check_range(field, range, 4.0 * r)?;
        }
        let (lo, hi) = self.bodies;
        if lo == 0 || hi < lo {
            return Err(config_err(
                "bodies",
                format!("1 <= lo <= hi, got ({lo}, {hi})"),
            ));
        }
        if self.shapes.is_empty() {
            return Err(config_err("shapes", "at least one shape"));
        }
        check_range("scale", self.scale, f64::MIN_POSITIVE)?;
        check_range("velocity_xz", self.velocity_xz, f64::MIN)?;
        check_range("velocity_y", self.velocity_y, f64::MIN)?;
        if self.containers.is_empty() {
            return Err(config_err("containers", "at least one container kind"));
        }
        let (lo, hi) = self.corner_radius;
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= 1.0) {
            return Err(config_err(
                "corner_radius",
                format!("0 <= lo <= hi <= 1 (shares of half the smaller side), got ({lo}, {hi})"),
            ));
        }
        let (lo, hi) = self.slope_deg;
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi < 60.0) {
            return Err(config_err(
                "slope_deg",
                format!("0 <= lo <= hi < 60 degrees, got ({lo}, {hi})"),
            ));
        }
        let (lo, hi) = self.obstacles;
        if hi < lo {
            return Err(config_err(
                "obstacles",
                format!("lo <= hi, got ({lo}, {hi})"),
            ));
        }
        if hi > 0 {
            if self.obstacle_shapes.is_empty() {
                return Err(config_err("obstacle_shapes", "at least one shape"));
            }
            check_range("obstacle_scale", self.obstacle_scale, f64::MIN_POSITIVE)?;
        }
        for (field, list) in [
            ("shapes", &self.shapes),
            ("obstacle_shapes", &self.obstacle_shapes),
        ] {
            for sh in list {
                if let BodyShape::Blob { radius, amplitude } = *sh
                    && !(radius.is_finite() && radius > 0.0 && (0.0..0.9).contains(&amplitude))
                {
                    return Err(config_err(
                        field,
                        format!(
                            "a blob with radius > 0 and amplitude in [0, 0.9), got radius \
                             {radius}, amplitude {amplitude}"
                        ),
                    ));
                }
            }
        }
        if let Some(v) = self.viscosity {
            check_range("viscosity", v, 0.0)?;
        }
        if let Some(d) = self.density {
            check_range("density", d, f64::MIN_POSITIVE)?;
        }
        // Below 2r DFSPH blows up at the first step (Akinci wall contact).
        if !(self.gap.is_finite() && self.gap >= 2.0 * r) {
            return Err(config_err(
                "gap",
                format!(
                    "at least 2 * particle_radius = {}, got {}",
                    2.0 * r,
                    self.gap
                ),
            ));
        }
        if self.max_attempts == 0 {
            return Err(config_err("max_attempts", "at least 1"));
        }
        Ok(())
    }
}
