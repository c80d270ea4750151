//! Pinhole camera on the ego's head: intrinsics, pose, projection.
//!
//! Camera frame (OpenCV convention): x right, y down, z forward. Pixel (i, j) covers
//! [i, i + 1) x [j, j + 1); its centre is (i + 0.5, j + 0.5). Depth is the z coordinate in the
//! camera frame (distance along the optical axis), in metres.

use crate::math::{Vec3, cos, sin};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Square pixels, principal point at the image centre, `hfov` radians across the width.
    pub fn from_fov(width: usize, height: usize, hfov: f64) -> Self {
        let fx = (width as f64 / 2.0) / (sin(hfov / 2.0) / cos(hfov / 2.0));
        Self {
            width,
            height,
            fx,
            fy: fx,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
        }
    }
}

/// Where the camera is and where it looks.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraPose {
    pub position: Vec3,
    /// Heading of the optical axis, radians counter-clockwise from +x (east).
    pub yaw: f64,
    /// Elevation of the optical axis, radians; negative looks down.
    pub pitch: f64,
}

/// A camera ready to project: pose, intrinsics and the world directions of its axes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub pose: CameraPose,
    pub intrinsics: Intrinsics,
    pub right: Vec3,
    pub down: Vec3,
    pub forward: Vec3,
}

impl Camera {
    pub fn new(pose: CameraPose, intrinsics: Intrinsics) -> Self {
        let (cy, sy, cp, sp) = (
            cos(pose.yaw),
            sin(pose.yaw),
            cos(pose.pitch),
            sin(pose.pitch),
        );
        let forward = Vec3::new(cy * cp, sy * cp, sp);
        let right = Vec3::new(sy, -cy, 0.0);
        let up = right.cross(forward);
        Self {
            pose,
            intrinsics,
            right,
            down: -up,
            forward,
        }
    }

    /// A world point in camera coordinates.
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        let q = p - self.pose.position;
        Vec3::new(q.dot(self.right), q.dot(self.down), q.dot(self.forward))
    }

    /// Pixel coordinates and depth of a world point, if it is in front of the camera.
    pub fn project(&self, p: Vec3) -> Option<(f64, f64, f64)> {
        let c = self.to_camera(p);
        (c.z > 0.0).then(|| {
            let k = &self.intrinsics;
            (k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy, c.z)
        })
    }

    /// World direction of the ray through pixel coordinates (u, v), scaled so that its
    /// forward component is 1 (a point at depth z is `position + ray * z`).
    pub fn ray(&self, u: f64, v: f64) -> Vec3 {
        let k = &self.intrinsics;
        let x = (u - k.cx) / k.fx;
        let y = (v - k.cy) / k.fy;
        self.right * x + self.down * y + self.forward
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::PI;

    fn cam() -> Camera {
        let pose = CameraPose {
            position: Vec3::new(0.0, 0.0, 1.6),
            yaw: 0.0,
            pitch: 0.0,
        };
        Camera::new(pose, Intrinsics::from_fov(512, 260, PI / 2.0))
    }

    #[test]
    fn ninety_degree_fov_maps_the_image_edge_to_45_degrees() {
        let c = cam();
        assert!((c.intrinsics.fx - 256.0).abs() < 1e-9);
        // A point 10 m ahead and 10 m to the right is at the right image edge.
        let (u, v, z) = c.project(Vec3::new(10.0, -10.0, 1.6)).unwrap();
        assert!((u - 512.0).abs() < 1e-9 && (v - 130.0).abs() < 1e-9 && (z - 10.0).abs() < 1e-9);
        // Below the camera projects below the centre.
        let (_, v, _) = c.project(Vec3::new(10.0, 0.0, 0.0)).unwrap();
        assert!((v - (130.0 + 256.0 * 0.16)).abs() < 1e-9);
        assert!(c.project(Vec3::new(-1.0, 0.0, 1.6)).is_none());
    }

    #[test]
    fn rays_invert_projection() {
        let pose = CameraPose {
            position: Vec3::new(3.0, -2.0, 1.6),
            yaw: 0.7,
            pitch: -0.1,
        };
        let c = Camera::new(pose, Intrinsics::from_fov(256, 130, PI / 2.0));
        let p = Vec3::new(12.0, 5.0, 0.3);
        let (u, v, z) = c.project(p).unwrap();
        let back = pose.position + c.ray(u, v) * z;
        assert!((back - p).norm() < 1e-9);
    }
}
