//! Plane geometry in `f64` for the simulator: points, rays against segments and circles,
//! and the nearest point of a segment or circle inside a cone (a wedge).
//!
//! "Exact" here means analytic: every result is the closed-form intersection, computed
//! once in `f64`, with no sampling and no tolerance other than the rounding of the last
//! bit. Boundaries are inclusive: a ray through a segment's end point or tangent to a
//! circle hits it, so grazing contacts are returns, as they are for a real beam of any
//! width.

use std::ops::{Add, Mul, Neg, Sub};

/// A point or vector in the plane (metres).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Vec2 {
    pub x: f64,
    pub y: f64,
}

impl Vec2 {
    pub const fn new(x: f64, y: f64) -> Self {
        Vec2 { x, y }
    }
    /// The unit vector at `angle` radians from +x.
    pub fn from_angle(angle: f64) -> Self {
        let (s, c) = angle.sin_cos();
        Vec2 { x: c, y: s }
    }
    pub fn dot(self, o: Vec2) -> f64 {
        self.x * o.x + self.y * o.y
    }
    /// The z component of the 3D cross product: positive when `o` is counter-clockwise
    /// of `self`.
    pub fn cross(self, o: Vec2) -> f64 {
        self.x * o.y - self.y * o.x
    }
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }
    pub fn norm2(self) -> f64 {
        self.dot(self)
    }
    /// Rotated by +90°.
    pub fn perp(self) -> Vec2 {
        Vec2::new(-self.y, self.x)
    }
    /// `self / |self|`, or `None` for the zero vector.
    pub fn unit(self) -> Option<Vec2> {
        let n = self.norm();
        (n > 0.0 && n.is_finite()).then(|| self * (1.0 / n))
    }
    pub fn angle(self) -> f64 {
        self.y.atan2(self.x)
    }
}

impl Add for Vec2 {
    type Output = Vec2;
    fn add(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x + o.x, self.y + o.y)
    }
}
impl Sub for Vec2 {
    type Output = Vec2;
    fn sub(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x - o.x, self.y - o.y)
    }
}
impl Mul<f64> for Vec2 {
    type Output = Vec2;
    fn mul(self, k: f64) -> Vec2 {
        Vec2::new(self.x * k, self.y * k)
    }
}
impl Neg for Vec2 {
    type Output = Vec2;
    fn neg(self) -> Vec2 {
        Vec2::new(-self.x, -self.y)
    }
}

/// Where a beam met a surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance from the beam's origin (metres).
    pub dist: f64,
    /// The point of contact.
    pub point: Vec2,
    /// Unit surface normal at the point, facing the beam's origin.
    pub normal: Vec2,
}

impl Hit {
    /// The angle between the surface normal and the line back to `origin`, in [0, π/2]:
    /// 0 when the beam meets the surface head-on.
    pub fn incidence(&self, origin: Vec2) -> f64 {
        match (origin - self.point).unit() {
            Some(back) => self.normal.dot(back).clamp(-1.0, 1.0).abs().acos(),
            None => 0.0,
        }
    }

    /// Keeps the closer of two hits.
    pub fn closer(a: Option<Hit>, b: Option<Hit>) -> Option<Hit> {
        match (a, b) {
            (Some(a), Some(b)) => Some(if b.dist < a.dist { b } else { a }),
            (a, None) => a,
            (None, b) => b,
        }
    }
}

/// A straight wall of zero thickness.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    pub a: Vec2,
    pub b: Vec2,
}

/// A circle (a pillar, a tree trunk). Solid: its inside is an obstacle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Circle {
    pub center: Vec2,
    pub radius: f64,
}

/// The normal of a line along `e`, turned to face `toward` (a vector from the line).
fn facing(e: Vec2, toward: Vec2) -> Vec2 {
    let n = e.perp().unit().unwrap_or(Vec2::new(1.0, 0.0));
    if n.dot(toward) < 0.0 {
        -n
    } else {
        n
    }
}

impl Segment {
    pub fn new(a: Vec2, b: Vec2) -> Self {
        Segment { a, b }
    }

    /// The first point where the ray `origin + t·dir` (`dir` a unit vector, `t >= 0`)
    /// meets the segment, end points included. A ray running along the segment's own
    /// line meets its nearer end first, and is reported there with the normal pointing
    /// back along the ray.
    pub fn ray(&self, origin: Vec2, dir: Vec2) -> Option<Hit> {
        let e = self.b - self.a;
        let w = self.a - origin;
        let denom = dir.cross(e);
        if denom == 0.0 {
            // Parallel. Only a collinear segment can be met, at its nearer end ahead.
            if w.cross(dir) != 0.0 {
                return None;
            }
            let ta = w.dot(dir);
            let tb = (self.b - origin).dot(dir);
            let t = match (ta >= 0.0, tb >= 0.0) {
                (true, true) => ta.min(tb),
                (false, false) => return None,
                // The origin lies on the segment.
                _ => 0.0,
            };
            return Some(Hit {
                dist: t,
                point: origin + dir * t,
                normal: -dir,
            });
        }
        let t = w.cross(e) / denom;
        let u = w.cross(dir) / denom;
        if t < 0.0 || !(0.0..=1.0).contains(&u) {
            return None;
        }
        let point = origin + dir * t;
        Some(Hit {
            dist: t,
            point,
            normal: facing(e, origin - point),
        })
    }

    /// The point of the segment nearest to `p`.
    pub fn closest_point(&self, p: Vec2) -> Vec2 {
        let e = self.b - self.a;
        let l2 = e.norm2();
        if l2 == 0.0 {
            return self.a;
        }
        let u = ((p - self.a).dot(e) / l2).clamp(0.0, 1.0);
        self.a + e * u
    }

    /// Distance from `p` to the segment.
    pub fn distance(&self, p: Vec2) -> f64 {
        (p - self.closest_point(p)).norm()
    }

    /// The point of the segment inside `cone` that is nearest to the cone's apex, if any
    /// part of the segment lies inside. Exact: the segment is clipped by the cone's two
    /// half-planes, then the apex is projected onto what is left.
    pub fn nearest_in_cone(&self, cone: &Cone) -> Option<Hit> {
        let (mut u0, mut u1) = (0.0f64, 1.0f64);
        let pa = self.a - cone.apex;
        let pb = self.b - cone.apex;
        // Inside: cross(right, p) >= 0 and cross(p, left) >= 0; both linear in u.
        for (fa, fb) in [
            (cone.right.cross(pa), cone.right.cross(pb)),
            (pa.cross(cone.left), pb.cross(cone.left)),
        ] {
            if fa < 0.0 && fb < 0.0 {
                return None;
            }
            if fa < 0.0 {
                u0 = u0.max(fa / (fa - fb));
            } else if fb < 0.0 {
                u1 = u1.min(fa / (fa - fb));
            }
        }
        if u0 > u1 {
            return None;
        }
        let e = self.b - self.a;
        let clipped = Segment::new(self.a + e * u0, self.a + e * u1);
        let point = clipped.closest_point(cone.apex);
        let v = point - cone.apex;
        // With an opening below 180° the two half-planes also admit the mirrored wedge
        // behind the apex; only points in front of it count.
        if v.dot(cone.axis) < 0.0 {
            return None;
        }
        Some(Hit {
            dist: v.norm(),
            point,
            normal: facing(e, -v),
        })
    }
}

impl Circle {
    /// The first point where the ray meets the circle (from outside: the near side; from
    /// inside: the far side). Tangent rays hit.
    pub fn ray(&self, origin: Vec2, dir: Vec2) -> Option<Hit> {
        let f = origin - self.center;
        let b = f.dot(dir);
        let c = f.norm2() - self.radius * self.radius;
        let disc = b * b - c;
        if disc < 0.0 {
            return None;
        }
        let sq = disc.sqrt();
        let t = if -b - sq >= 0.0 {
            -b - sq
        } else if -b + sq >= 0.0 {
            -b + sq
        } else {
            return None;
        };
        let point = origin + dir * t;
        let out = (point - self.center).unit().unwrap_or(-dir);
        // Facing the origin: outwards seen from outside, inwards from inside.
        let normal = if out.dot(origin - point) < 0.0 {
            -out
        } else {
            out
        };
        Some(Hit {
            dist: t,
            point,
            normal,
        })
    }

    /// Signed distance from `p` to the circle's boundary: negative inside.
    pub fn distance(&self, p: Vec2) -> f64 {
        (p - self.center).norm() - self.radius
    }

    /// The point of the disc inside `cone` nearest to the apex. If the direction to the
    /// centre is inside the cone it is the point facing the apex; otherwise the nearest
    /// point lies on one of the cone's edges, where the edge ray meets the circle.
    pub fn nearest_in_cone(&self, cone: &Cone) -> Option<Hit> {
        let to_c = self.center - cone.apex;
        let d = to_c.norm();
        if d <= self.radius {
            // The apex is inside the disc: the obstacle touches the sensor.
            return Some(Hit {
                dist: 0.0,
                point: cone.apex,
                normal: -cone.axis,
            });
        }
        let dir = to_c * (1.0 / d);
        if cone.contains_dir(dir) {
            let point = cone.apex + dir * (d - self.radius);
            return Some(Hit {
                dist: d - self.radius,
                point,
                normal: -dir,
            });
        }
        Hit::closer(
            self.ray(cone.apex, cone.left),
            self.ray(cone.apex, cone.right),
        )
    }
}

/// A sensor cone: apex, axis and half-opening (below 90°), as unit edge vectors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cone {
    pub apex: Vec2,
    pub axis: Vec2,
    /// Counter-clockwise edge (axis + half-width).
    pub left: Vec2,
    /// Clockwise edge (axis − half-width).
    pub right: Vec2,
    pub half_width: f64,
}

impl Cone {
    pub fn new(apex: Vec2, axis_angle: f64, half_width: f64) -> Self {
        Cone {
            apex,
            axis: Vec2::from_angle(axis_angle),
            left: Vec2::from_angle(axis_angle + half_width),
            right: Vec2::from_angle(axis_angle - half_width),
            half_width,
        }
    }

    /// Whether direction `v` (any length) lies within the cone's window, edges included.
    pub fn contains_dir(&self, v: Vec2) -> bool {
        self.right.cross(v) >= 0.0 && v.cross(self.left) >= 0.0 && v.dot(self.axis) >= 0.0
    }
}

/// The direction of a ray `dir` after a mirror reflection on a surface with unit normal `n`.
pub fn reflect(dir: Vec2, n: Vec2) -> Vec2 {
    dir - n * (2.0 * dir.dot(n))
}
