//! Look-at perspective camera and the default framing of a bounding box.

use glam::Vec3;

use crate::{RenderError, invalid};

/// Vertical field of view of the default camera, degrees.
pub const DEFAULT_FOV_DEG: f32 = 40.0;

/// From the target towards the eye of the default camera: a 3/4 view from the front right
/// (+x, +z), about 24° above the horizon (y is up, as in the scenes).
pub const VIEW_DIRECTION: [f32; 3] = [0.6, 0.5, 1.0];

/// A perspective camera looking from `eye` at `target`, `up` the world's up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub eye: Vec3,
    pub target: Vec3,
    pub up: Vec3,
    /// Vertical field of view, degrees.
    pub fov_y_deg: f32,
    /// Nearest and farthest distance along the view axis that is drawn, m.
    pub near: f32,
    pub far: f32,
}

/// The bounding box of `points` (`None` when empty; non-finite points are skipped).
pub fn bounds(points: &[[f32; 3]]) -> Option<(Vec3, Vec3)> {
    let finite = points.iter().filter(|p| p.iter().all(|c| c.is_finite()));
    finite.fold(None, |acc, p| {
        let p = Vec3::from(*p);
        Some(acc.map_or((p, p), |(lo, hi): (Vec3, Vec3)| (lo.min(p), hi.max(p))))
    })
}

impl Camera {
    /// Looking from `eye` at `target` with y up; draws from 1/10,000 to 100 times the
    /// distance between them.
    pub fn look_at(eye: Vec3, target: Vec3, fov_y_deg: f32) -> Self {
        let far = 100.0 * eye.distance(target);
        Self {
            eye,
            target,
            up: Vec3::Y,
            fov_y_deg,
            near: 1e-4 * far,
            far,
        }
    }

    /// The default camera: looking at the centre of the box `lo..hi` along
    /// [`VIEW_DIRECTION`], as near as keeps all eight corners inside 92 % of an image of
    /// `aspect` (width / height).
    pub fn framing(lo: Vec3, hi: Vec3, aspect: f32, fov_y_deg: f32) -> Self {
        let centre = 0.5 * (lo + hi);
        let back = Vec3::from(VIEW_DIRECTION).normalize();
        let right = Vec3::Y.cross(back).normalize();
        let up = back.cross(right);
        let tan_y = 0.92 * (0.5 * fov_y_deg.to_radians()).tan();
        let tan_x = tan_y * aspect;
        // A corner at (x, y, z) in the camera's basis about the centre is inside the view
        // at distance d when |x| <= tan_x (d - z) and |y| <= tan_y (d - z).
        let mut dist = 0.0f32;
        for i in 0..8 {
            let c = Vec3::new(
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            ) - centre;
            let need = (c.dot(right).abs() / tan_x).max(c.dot(up).abs() / tan_y) + c.dot(back);
            dist = dist.max(need);
        }
        let radius = 0.5 * (hi - lo).length();
        let dist = dist.max(radius).max(1e-3);
        let far = 10.0 * (dist + radius);
        Self {
            eye: centre + dist * back,
            target: centre,
            up: Vec3::Y,
            fov_y_deg,
            near: 1e-5 * far,
            far,
        }
    }

    /// Refuses an eye on the target, an up along the view, a field of view outside
    /// (0°, 180°) or a depth range that is empty.
    pub fn validate(&self) -> Result<(), RenderError> {
        let finite = |v: Vec3| v.is_finite();
        if !finite(self.eye) || !finite(self.target) {
            return Err(invalid("camera", "eye and target must be finite"));
        }
        if self.eye.distance(self.target) <= 0.0 {
            return Err(invalid(
                "camera eye",
                format!(
                    "{} is the target; the eye must be apart from it",
                    fmt3(self.eye)
                ),
            ));
        }
        if self.up.cross(self.eye - self.target).length() <= 1e-6 * self.eye.distance(self.target) {
            return Err(invalid(
                "camera eye",
                format!(
                    "{} looks straight along up from {}; move the eye off that line",
                    fmt3(self.eye),
                    fmt3(self.target)
                ),
            ));
        }
        if !(self.fov_y_deg > 0.0 && self.fov_y_deg < 180.0) {
            return Err(invalid(
                "fov",
                format!("expected degrees in (0, 180), got {}", self.fov_y_deg),
            ));
        }
        if !(self.near > 0.0 && self.far > self.near && self.far.is_finite()) {
            return Err(invalid(
                "camera",
                format!(
                    "near {} and far {} must satisfy 0 < near < far",
                    self.near, self.far
                ),
            ));
        }
        Ok(())
    }

    /// Right, up and back (from the target to the eye), orthonormal.
    pub fn basis(&self) -> (Vec3, Vec3, Vec3) {
        let back = (self.eye - self.target).normalize();
        let right = self.up.cross(back).normalize();
        (right, back.cross(right), back)
    }
}

fn fmt3(v: Vec3) -> String {
    format!("{},{},{}", v.x, v.y, v.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Where a world point lands in an image of `w`×`h`, by the shader's projection.
    fn project(cam: &Camera, p: Vec3, w: f32, h: f32) -> (f32, f32) {
        let (right, up, back) = cam.basis();
        let d = p - cam.eye;
        let depth = -d.dot(back);
        let focal = 0.5 * h / (0.5 * cam.fov_y_deg.to_radians()).tan();
        (
            0.5 * w + focal * d.dot(right) / depth,
            0.5 * h - focal * d.dot(up) / depth,
        )
    }

    /// The default camera keeps every corner of the example box in view, and at least one
    /// near the image's edge (it frames the box, not a point in it).
    #[test]
    fn framing_keeps_the_box_in_view() {
        let (lo, hi) = (Vec3::new(-1.0, 0.0, -1.0), Vec3::new(1.0, 4.0, 1.0));
        for (w, h) in [(640.0, 400.0), (300.0, 600.0)] {
            let cam = Camera::framing(lo, hi, w / h, DEFAULT_FOV_DEG);
            cam.validate().unwrap();
            let mut edge = 0.0f32;
            for i in 0..8 {
                let c = Vec3::new(
                    if i & 1 == 0 { lo.x } else { hi.x },
                    if i & 2 == 0 { lo.y } else { hi.y },
                    if i & 4 == 0 { lo.z } else { hi.z },
                );
                let (x, y) = project(&cam, c, w, h);
                assert!(
                    (0.0..=w).contains(&x) && (0.0..=h).contains(&y),
                    "{c} at {x},{y}"
                );
                edge = edge.max((x / w - 0.5).abs().max((y / h - 0.5).abs()));
            }
            assert!(edge > 0.44, "the box fills the view: {edge}");
            assert!(cam.eye.y > cam.target.y && cam.eye.x > 0.0 && cam.eye.z > 0.0);
        }
    }

    #[test]
    fn bad_cameras_are_refused_by_name() {
        let on = Camera::look_at(Vec3::ONE, Vec3::ONE, 40.0);
        assert!(
            on.validate()
                .unwrap_err()
                .to_string()
                .starts_with("camera eye")
        );
        let above = Camera::look_at(Vec3::new(0.0, 5.0, 0.0), Vec3::ZERO, 40.0);
        assert!(
            above
                .validate()
                .unwrap_err()
                .to_string()
                .contains("along up")
        );
        let fov = Camera::look_at(Vec3::ONE, Vec3::ZERO, 0.0);
        assert!(fov.validate().unwrap_err().to_string().starts_with("fov"));
        assert_eq!(bounds(&[]), None);
        let b = bounds(&[[1.0, 2.0, 3.0], [f32::NAN, 0.0, 0.0], [-1.0, 5.0, 0.0]]);
        assert_eq!(
            b,
            Some((Vec3::new(-1.0, 2.0, 0.0), Vec3::new(1.0, 5.0, 3.0)))
        );
    }
}
