//! Vector worlds: zero-thickness walls, solid (possibly rotated) boxes and solid circles,
//! read from a TOML description (see `worlds/README.md`). Every query is analytic, over
//! every segment and circle ([`crate::sim::geom`]).

use super::Aabb;
use crate::sim::geom::{Circle, Cone, Hit, Segment, Vec2};
use serde::Deserialize;

/// A solid rectangle, possibly rotated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxShape {
    /// The centre, metres.
    pub center: Vec2,
    /// Half the side lengths along the box's own axes.
    pub half: Vec2,
    /// Rotation of the box's axes from the world's, radians counter-clockwise.
    pub yaw: f64,
}

impl BoxShape {
    /// Corners counter-clockwise.
    pub fn corners(&self) -> [Vec2; 4] {
        let (s, c) = self.yaw.sin_cos();
        let r = |x: f64, y: f64| self.center + Vec2::new(c * x - s * y, s * x + c * y);
        let (hx, hy) = (self.half.x, self.half.y);
        [r(-hx, -hy), r(hx, -hy), r(hx, hy), r(-hx, hy)]
    }
    /// Whether `p` lies inside or on the box.
    pub fn contains(&self, p: Vec2) -> bool {
        let (s, c) = self.yaw.sin_cos();
        let d = p - self.center;
        let (lx, ly) = (c * d.x + s * d.y, -s * d.x + c * d.y);
        lx.abs() <= self.half.x && ly.abs() <= self.half.y
    }
}

/// A world of zero-thickness walls, solid boxes and solid circles.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct VectorWorld {
    /// The description's `name`, or its file's stem.
    pub name: String,
    /// Every straight surface: walls, box sides and (with `walls`) the bounds' sides.
    pub segments: Vec<Segment>,
    pub circles: Vec<Circle>,
    pub boxes: Vec<BoxShape>,
    /// The world's extent; the robot stays inside it.
    pub bounds: Option<Aabb>,
    /// Where a wander starts, if given.
    pub start: Option<Vec2>,
}

/// Extra slack, in metres, added to the extent of a vector world without bounds.
const MARGIN: f64 = 1.0;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldFile {
    name: Option<String>,
    bounds: Option<BoundsFile>,
    start: Option<[f64; 2]>,
    #[serde(default)]
    segment: Vec<SegmentFile>,
    #[serde(default)]
    polyline: Vec<PolylineFile>,
    #[serde(default, rename = "box")]
    boxes: Vec<BoxFile>,
    #[serde(default)]
    circle: Vec<CircleFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BoundsFile {
    min: [f64; 2],
    max: [f64; 2],
    /// Whether the bounds are also walls (default true).
    walls: Option<bool>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SegmentFile {
    from: [f64; 2],
    to: [f64; 2],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PolylineFile {
    points: Vec<[f64; 2]>,
    #[serde(default)]
    closed: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BoxFile {
    min: Option<[f64; 2]>,
    max: Option<[f64; 2]>,
    center: Option<[f64; 2]>,
    size: Option<[f64; 2]>,
    #[serde(default)]
    yaw_deg: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CircleFile {
    center: [f64; 2],
    radius: f64,
}

fn v2(p: [f64; 2]) -> Vec2 {
    Vec2::new(p[0], p[1])
}

fn finite(p: [f64; 2], what: &str) -> std::result::Result<Vec2, String> {
    if p.iter().all(|v| v.is_finite()) {
        Ok(v2(p))
    } else {
        Err(format!("{what}: coordinates must be finite, got {p:?}"))
    }
}

impl VectorWorld {
    /// Parses a TOML world description (see `worlds/README.md`). Errors are messages
    /// naming the table and field; the caller adds the file.
    pub fn from_toml_str(
        text: &str,
        default_name: &str,
    ) -> std::result::Result<VectorWorld, String> {
        let file: WorldFile = toml::from_str(text).map_err(|e| e.to_string())?;
        let mut w = VectorWorld {
            name: file.name.unwrap_or_else(|| default_name.to_string()),
            ..Default::default()
        };
        if let Some(b) = file.bounds {
            let (min, max) = (finite(b.min, "bounds.min")?, finite(b.max, "bounds.max")?);
            if !(min.x < max.x && min.y < max.y) {
                return Err(format!(
                    "bounds: need min < max, got {:?} and {:?}",
                    b.min, b.max
                ));
            }
            let aabb = Aabb { min, max };
            if b.walls.unwrap_or(true) {
                let c = [min, Vec2::new(max.x, min.y), max, Vec2::new(min.x, max.y)];
                for k in 0..4 {
                    w.segments.push(Segment::new(c[k], c[(k + 1) % 4]));
                }
            }
            w.bounds = Some(aabb);
        }
        for (i, s) in file.segment.iter().enumerate() {
            let what = format!("segment {}", i + 1);
            w.segments
                .push(Segment::new(finite(s.from, &what)?, finite(s.to, &what)?));
        }
        for (i, p) in file.polyline.iter().enumerate() {
            let what = format!("polyline {}", i + 1);
            if p.points.len() < 2 {
                return Err(format!("{what}: needs at least 2 points"));
            }
            let pts = p
                .points
                .iter()
                .map(|&q| finite(q, &what))
                .collect::<std::result::Result<Vec<_>, _>>()?;
            for k in 0..pts.len() - 1 {
                w.segments.push(Segment::new(pts[k], pts[k + 1]));
            }
            if p.closed && pts.len() > 2 {
                w.segments.push(Segment::new(pts[pts.len() - 1], pts[0]));
            }
        }
        for (i, b) in file.boxes.iter().enumerate() {
            let what = format!("box {}", i + 1);
            let shape = match (b.min, b.max, b.center, b.size) {
                (Some(lo), Some(hi), None, None) => {
                    let (lo, hi) = (finite(lo, &what)?, finite(hi, &what)?);
                    BoxShape {
                        center: (lo + hi) * 0.5,
                        half: (hi - lo) * 0.5,
                        yaw: b.yaw_deg.to_radians(),
                    }
                }
                (None, None, Some(c), Some(s)) => BoxShape {
                    center: finite(c, &what)?,
                    half: finite(s, &what)? * 0.5,
                    yaw: b.yaw_deg.to_radians(),
                },
                _ => {
                    return Err(format!(
                        "{what}: give either min and max, or center and size"
                    ))
                }
            };
            if !(shape.half.x > 0.0 && shape.half.y > 0.0 && shape.yaw.is_finite()) {
                return Err(format!(
                    "{what}: needs a positive size and a finite yaw_deg"
                ));
            }
            let c = shape.corners();
            for k in 0..4 {
                w.segments.push(Segment::new(c[k], c[(k + 1) % 4]));
            }
            w.boxes.push(shape);
        }
        for (i, c) in file.circle.iter().enumerate() {
            let what = format!("circle {}", i + 1);
            let center = finite(c.center, &what)?;
            if !(c.radius.is_finite() && c.radius > 0.0) {
                return Err(format!("{what}: radius must be positive, got {}", c.radius));
            }
            w.circles.push(Circle {
                center,
                radius: c.radius,
            });
        }
        if let Some(s) = file.start {
            w.start = Some(finite(s, "start")?);
        }
        if w.segments.is_empty() && w.circles.is_empty() {
            return Err(
                "the world has no surfaces: add segment, polyline, box or circle tables, or bounds"
                    .into(),
            );
        }
        Ok(w)
    }

    /// The nearest surface the ray meets, at any distance; see [`super::World::cast_ray`].
    pub fn cast_ray(&self, origin: Vec2, dir: Vec2) -> Option<Hit> {
        let mut best = None;
        for s in &self.segments {
            best = Hit::closer(best, s.ray(origin, dir));
        }
        for c in &self.circles {
            best = Hit::closer(best, c.ray(origin, dir));
        }
        best
    }

    /// The surface point nearest to the apex inside the cone, at any distance; see
    /// [`super::World::nearest_in_cone`].
    pub fn nearest_in_cone(&self, cone: &Cone) -> Option<Hit> {
        let mut best = None;
        for s in &self.segments {
            best = Hit::closer(best, s.nearest_in_cone(cone));
        }
        for c in &self.circles {
            best = Hit::closer(best, c.nearest_in_cone(cone));
        }
        best
    }

    /// See [`super::World::clearance`]: −1 outside the bounds or inside a box.
    pub fn clearance(&self, p: Vec2) -> f64 {
        let mut d = f64::INFINITY;
        if let Some(b) = &self.bounds {
            if !b.contains(p) {
                return -1.0;
            }
            d = b.inner_distance(p);
        }
        if self.boxes.iter().any(|b| b.contains(p)) {
            return -1.0;
        }
        for s in &self.segments {
            d = d.min(s.distance(p));
        }
        for c in &self.circles {
            d = d.min(c.distance(p));
        }
        d
    }

    /// The bounds, or the surfaces' bounding box grown by `MARGIN` (1 m) on every side.
    pub fn extent(&self) -> Aabb {
        if let Some(b) = self.bounds {
            return b;
        }
        let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        let mut add = |p: Vec2| {
            lo = Vec2::new(lo.x.min(p.x), lo.y.min(p.y));
            hi = Vec2::new(hi.x.max(p.x), hi.y.max(p.y));
        };
        for s in &self.segments {
            add(s.a);
            add(s.b);
        }
        for c in &self.circles {
            add(c.center - Vec2::new(c.radius, c.radius));
            add(c.center + Vec2::new(c.radius, c.radius));
        }
        Aabb {
            min: lo - Vec2::new(MARGIN, MARGIN),
            max: hi + Vec2::new(MARGIN, MARGIN),
        }
    }
}
