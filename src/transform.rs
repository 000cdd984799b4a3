//! Rigid transforms in 3-D: where a frame is relative to its parent. A point cloud's
//! sensor pose, a tf link and a pose file's line are all a [`Transform3`]; it lives in the
//! core so clouds can be mapped without the bag reader.

use crate::scan::Pose2;
use glam::{DQuat, DVec3, DVec4};

/// A rigid transform: the pose of a child frame in its parent frame. `rotation` is a unit
/// quaternion `[x, y, z, w]`, as in `geometry_msgs/msg/Quaternion`.
///
/// Its serde form is seven numbers, translation then rotation: in CDR exactly a
/// `geometry_msgs/msg/Transform` or `Pose` (a `Vector3` or `Point`, then a `Quaternion`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Transform3 {
    /// Position of the child frame's origin in the parent frame, metres.
    pub translation: [f64; 3],
    /// Orientation as a unit quaternion `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

/// The planar view of a sensor pose, with what is needed to judge whether it is planar.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Planar {
    /// Position and heading of the frame's x axis, projected onto the fixed frame's plane.
    pub pose: Pose2,
    /// z component of the frame's z axis: 1 for a level frame, -1 for one upside down.
    pub up: f64,
    /// z component of the frame's x axis: 0 when the x axis is horizontal.
    pub x_elevation: f64,
}

// The arithmetic below is glam's where glam computes what this file always computed, in
// the same order (quaternion product, cross and dot products, element-wise sums and
// scalings), so the poses keep their bits; rotation, normalization and interpolation are
// written out because glam's versions round differently (`mul_vec3` expands the
// rotation another way, `normalize` multiplies by a reciprocal, `slerp` switches to a
// lerp at another threshold and uses an approximate acos).
impl Transform3 {
    /// No motion at all.
    pub const IDENTITY: Transform3 = Transform3 {
        translation: [0.0; 3],
        rotation: [0.0, 0.0, 0.0, 1.0],
    };

    fn t(&self) -> DVec3 {
        DVec3::from_array(self.translation)
    }

    fn q(&self) -> DQuat {
        DQuat::from_array(self.rotation)
    }

    fn new(translation: DVec3, rotation: DQuat) -> Transform3 {
        Transform3 {
            translation: translation.to_array(),
            rotation: rotation.to_array(),
        }
    }

    /// The unit quaternion `[x, y, z, w]` of roll, pitch and yaw (radians; about the fixed
    /// x, y and z axes, in that order, as tf2's `setRPY`).
    pub fn quaternion_rpy(roll: f64, pitch: f64, yaw: f64) -> [f64; 4] {
        let (sr, cr) = (roll / 2.0).sin_cos();
        let (sp, cp) = (pitch / 2.0).sin_cos();
        let (sy, cy) = (yaw / 2.0).sin_cos();
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    }

    /// A planar pose as a transform (rotation about z).
    pub fn from_pose2(p: &Pose2) -> Transform3 {
        let (s, c) = (p.theta / 2.0).sin_cos();
        Transform3 {
            translation: [p.x, p.y, 0.0],
            rotation: [0.0, 0.0, s, c],
        }
    }

    /// The transform with its quaternion normalized, or `None` if any value is not finite
    /// or the quaternion is (nearly) zero, which no rotation is.
    pub fn normalized(&self) -> Option<Transform3> {
        let q = DVec4::from_array(self.rotation);
        let n = q.dot(q).sqrt();
        if !(self.t().is_finite() && q.is_finite()) || n < 1e-6 {
            return None;
        }
        Some(Transform3 {
            translation: self.translation,
            rotation: (q / n).to_array(),
        })
    }

    /// `v` rotated by this transform's rotation.
    pub fn rotate(&self, v: [f64; 3]) -> [f64; 3] {
        let [x, y, z, w] = self.rotation;
        // v' = v + 2w (u × v) + 2 u × (u × v), u = (x, y, z)
        let (u, v) = (DVec3::new(x, y, z), DVec3::from_array(v));
        let t = u.cross(v) * 2.0;
        (v + t * w + u.cross(t)).to_array()
    }

    /// The point `p`, given in the child frame, in the parent frame.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        (DVec3::from_array(self.rotate(p)) + self.t()).to_array()
    }

    /// `self ∘ other`: `other` is given in this transform's child frame.
    pub fn compose(&self, other: &Transform3) -> Transform3 {
        let r = DVec3::from_array(self.rotate(other.translation));
        Transform3::new(self.t() + r, self.q() * other.q())
    }

    /// The transform back: the pose of the parent in the child frame.
    pub fn inverse(&self) -> Transform3 {
        let conj = Transform3::new(DVec3::ZERO, self.q().conjugate());
        let t = DVec3::from_array(conj.rotate(self.translation));
        Transform3::new(-t, conj.q())
    }

    /// The transform a fraction `f` of the way from `a` to `b`.
    pub fn interpolate(a: &Transform3, b: &Transform3, f: f64) -> Transform3 {
        let translation = a.t() + (b.t() - a.t()) * f;
        let qa = DVec4::from_array(a.rotation);
        let mut qb = DVec4::from_array(b.rotation);
        let mut dot = qa.dot(qb);
        // q and -q are the same rotation; go the short way round.
        if dot < 0.0 {
            qb = -qb;
            dot = -dot;
        }
        let rotation = if dot > 0.9995 {
            // Nearly equal: normalized lerp is exact enough and avoids dividing by ~0.
            let q = qa + (qb - qa) * f;
            q / q.dot(q).sqrt()
        } else {
            let theta = dot.clamp(-1.0, 1.0).acos();
            let s = theta.sin();
            let wa = ((1.0 - f) * theta).sin() / s;
            let wb = (f * theta).sin() / s;
            qa * wa + qb * wb
        };
        Transform3 {
            translation: translation.to_array(),
            rotation: rotation.to_array(),
        }
    }

    /// Projects the transform onto the x-y plane of its parent frame.
    pub fn planar(&self) -> Planar {
        let x_axis = self.rotate([1.0, 0.0, 0.0]);
        let z_axis = self.rotate([0.0, 0.0, 1.0]);
        Planar {
            pose: Pose2::new(
                self.translation[0],
                self.translation[1],
                x_axis[1].atan2(x_axis[0]),
            ),
            up: z_axis[2],
            x_elevation: x_axis[2],
        }
    }
}
