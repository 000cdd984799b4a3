//! 3-D worlds for the 3-D lidar ([`crate::sim::lidar3d`]): solids with heights standing on a
//! floor that need not be flat, under an optional ceiling, read from TOML
//! (`worlds/README.md`, "3-D worlds"). The planar worlds of [`crate::sim::world`] stay as
//! they are; this is a separate type because a 2-D query (a ray in the plane, a cone) has
//! no meaning for a shelf that starts at 1.2 m.
//!
//! - [`World3d`]: the solids, the [`Floor`] and the ceiling, and [`World3d::cast_ray`], the
//!   first surface a 3-D ray meets.
//! - [`Solid`]: a footprint ([`Footprint`]: a zero-thickness wall, a possibly rotated box,
//!   a circle) extruded between two heights. A table is one top slab and four legs, an
//!   overhanging shelf a box whose bottom is above the floor, a low box one whose top is
//!   below the height band.
//! - [`floor`]: the floor as planar pieces (ramps, platforms, steps).
//!
//! **Exact** means what it means in [`crate::sim::geom`]: every hit is the closed-form
//! intersection, computed once in `f64`: a box is the intersection of three slabs (the
//! ray–slab test), a circle's solid the intersection of a quadratic's interval and a slab,
//! a wall the 2-D crossing of its segment checked against its heights, the floor and the
//! ceiling planes solved piece by piece. Boundaries are inclusive, as in 2-D: a ray that
//! grazes an edge or a face hits it. A ray that runs within the plane of a wall (which
//! has no thickness) does not meet it. The same ray always gives the same bits: there is
//! no sampling and no randomness here.

pub mod file;
pub mod floor;

pub use floor::{Floor, FloorPiece};

use super::geom::{Circle, Segment, Vec2};
use super::world::{Aabb, BoxShape};
use crate::{Error, Result};
use std::path::Path;

/// The ground-plan shape of a solid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Footprint {
    /// A wall of zero thickness along the segment.
    Wall(Segment),
    /// A solid, possibly rotated rectangle.
    Box(BoxShape),
    /// A solid circle (a pillar).
    Circle(Circle),
}

/// A footprint extruded between two heights.
#[derive(Clone, Debug, PartialEq)]
pub struct Solid {
    /// Its ground plan.
    pub footprint: Footprint,
    /// Its bottom and top, metres in the world frame (`z[0] < z[1]`).
    pub z: [f64; 2],
    /// Where it came from, for messages and tests: `box 3`, `table 1 leg 2`, `bounds`.
    pub label: String,
    /// The footprint's bounding rectangle, for rejecting rays cheaply.
    lo: Vec2,
    hi: Vec2,
}

impl Solid {
    /// The solid with `footprint` between heights `z`.
    pub fn new(footprint: Footprint, z: [f64; 2], label: impl Into<String>) -> Solid {
        let (lo, hi) = match &footprint {
            Footprint::Wall(s) => (
                Vec2::new(s.a.x.min(s.b.x), s.a.y.min(s.b.y)),
                Vec2::new(s.a.x.max(s.b.x), s.a.y.max(s.b.y)),
            ),
            Footprint::Box(b) => {
                let c = b.corners();
                let lo = c
                    .iter()
                    .fold(c[0], |a, p| Vec2::new(a.x.min(p.x), a.y.min(p.y)));
                let hi = c
                    .iter()
                    .fold(c[0], |a, p| Vec2::new(a.x.max(p.x), a.y.max(p.y)));
                (lo, hi)
            }
            Footprint::Circle(c) => {
                let r = Vec2::new(c.radius, c.radius);
                (c.center - r, c.center + r)
            }
        };
        Solid {
            footprint,
            z,
            label: label.into(),
            lo,
            hi,
        }
    }

    /// The distance from `p` to the footprint's bounding rectangle (0 inside it).
    fn gap(&self, p: Vec2) -> f64 {
        Vec2::new(
            (self.lo.x - p.x).max(p.x - self.hi.x).max(0.0),
            (self.lo.y - p.y).max(p.y - self.hi.y).max(0.0),
        )
        .norm()
    }

    /// The footprint's bounding rectangle.
    pub fn bounds(&self) -> Aabb {
        Aabb {
            min: self.lo,
            max: self.hi,
        }
    }

    /// Where the ray `o + t·d`, `t` in `[0, max]`, first meets the solid (0 when it starts
    /// inside).
    pub fn ray(&self, o: [f64; 3], d: [f64; 3], max: f64) -> Option<f64> {
        let (mut t0, mut t1) = (0.0f64, max);
        match &self.footprint {
            Footprint::Wall(s) => {
                let (o2, d2) = (Vec2::new(o[0], o[1]), Vec2::new(d[0], d[1]));
                let e = s.b - s.a;
                let w = s.a - o2;
                let denom = d2.cross(e);
                if denom == 0.0 {
                    return None;
                }
                let t = w.cross(e) / denom;
                let u = w.cross(d2) / denom;
                let z = o[2] + t * d[2];
                let inside = (0.0..=max).contains(&t)
                    && (0.0..=1.0).contains(&u)
                    && z >= self.z[0]
                    && z <= self.z[1];
                inside.then_some(t)
            }
            Footprint::Box(b) => {
                let (s, c) = b.yaw.sin_cos();
                let local = |v: Vec2| Vec2::new(c * v.x + s * v.y, -s * v.x + c * v.y);
                let ol = local(Vec2::new(o[0], o[1]) - b.center);
                let dl = local(Vec2::new(d[0], d[1]));
                let ok = slab(ol.x, dl.x, -b.half.x, b.half.x, &mut t0, &mut t1)
                    && slab(ol.y, dl.y, -b.half.y, b.half.y, &mut t0, &mut t1)
                    && slab(o[2], d[2], self.z[0], self.z[1], &mut t0, &mut t1);
                ok.then_some(t0)
            }
            Footprint::Circle(k) => {
                let f = Vec2::new(o[0], o[1]) - k.center;
                let d2 = Vec2::new(d[0], d[1]);
                let a = d2.norm2();
                let b = f.dot(d2);
                let cc = f.norm2() - k.radius * k.radius;
                if a == 0.0 {
                    if cc > 0.0 {
                        return None;
                    }
                } else {
                    let disc = b * b - a * cc;
                    if disc < 0.0 {
                        return None;
                    }
                    let sq = disc.sqrt();
                    t0 = t0.max((-b - sq) / a);
                    t1 = t1.min((-b + sq) / a);
                    if t0 > t1 {
                        return None;
                    }
                }
                slab(o[2], d[2], self.z[0], self.z[1], &mut t0, &mut t1).then_some(t0)
            }
        }
    }

    /// Whether the footprint meets the closed rectangle `lo..hi` (a cell), edges included.
    pub fn footprint_meets(&self, lo: Vec2, hi: Vec2) -> bool {
        if self.hi.x < lo.x || self.lo.x > hi.x || self.hi.y < lo.y || self.lo.y > hi.y {
            return false;
        }
        match &self.footprint {
            Footprint::Wall(s) => segment_meets_rect(s, lo, hi),
            Footprint::Box(b) => {
                if b.yaw == 0.0 {
                    // Axis-aligned: the bounding rectangle is the box.
                    return true;
                }
                convex_meets_rect(&b.corners(), lo, hi)
            }
            Footprint::Circle(c) => {
                let q = Vec2::new(c.center.x.clamp(lo.x, hi.x), c.center.y.clamp(lo.y, hi.y));
                (q - c.center).norm2() <= c.radius * c.radius
            }
        }
    }
}

/// Narrows `[t0, t1]` to where `o + t·d` lies in `[lo, hi]`; false when that is empty.
fn slab(o: f64, d: f64, lo: f64, hi: f64, t0: &mut f64, t1: &mut f64) -> bool {
    if d == 0.0 {
        return o >= lo && o <= hi && *t0 <= *t1;
    }
    let (a, b) = ((lo - o) / d, (hi - o) / d);
    let (a, b) = if a <= b { (a, b) } else { (b, a) };
    *t0 = t0.max(a);
    *t1 = t1.min(b);
    *t0 <= *t1
}

/// Whether the segment meets the closed rectangle (Liang–Barsky clipping).
fn segment_meets_rect(s: &Segment, lo: Vec2, hi: Vec2) -> bool {
    let (mut t0, mut t1) = (0.0, 1.0);
    let e = s.b - s.a;
    slab(s.a.x, e.x, lo.x, hi.x, &mut t0, &mut t1) && slab(s.a.y, e.y, lo.y, hi.y, &mut t0, &mut t1)
}

/// Whether a convex polygon (counter-clockwise) meets the closed rectangle: the separating
/// axis test over the rectangle's two axes and the polygon's edge normals.
fn convex_meets_rect(poly: &[Vec2], lo: Vec2, hi: Vec2) -> bool {
    let rect = [lo, Vec2::new(hi.x, lo.y), hi, Vec2::new(lo.x, hi.y)];
    let mut axes = vec![Vec2::new(1.0, 0.0), Vec2::new(0.0, 1.0)];
    for k in 0..poly.len() {
        axes.push((poly[(k + 1) % poly.len()] - poly[k]).perp());
    }
    axes.iter().all(|a| {
        let span = |pts: &[Vec2]| {
            pts.iter()
                .map(|p| p.dot(*a))
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                    (l.min(v), h.max(v))
                })
        };
        let (p0, p1) = span(poly);
        let (r0, r1) = span(&rect);
        p0 <= r1 && r0 <= p1
    })
}

/// What a ray met.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    /// The floor (its surface or a vertical face at a step).
    Floor,
    /// The ceiling.
    Ceiling,
    /// The solid with this index in [`World3d::solids`].
    Solid(usize),
}

/// Where a 3-D ray met a surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit3 {
    /// Distance from the ray's origin, metres (the ray parameter of a unit direction).
    pub dist: f64,
    /// The point of contact, world frame.
    pub point: [f64; 3],
    /// What was met.
    pub surface: Surface,
}

/// A 3-D world: solids on a floor under an optional ceiling.
#[derive(Clone, Debug, PartialEq)]
pub struct World3d {
    /// The description's `name`, or its file's stem.
    pub name: String,
    /// The floor.
    pub floor: Floor,
    /// The ceiling's height, if there is one (a flat, solid plane).
    pub ceiling: Option<f64>,
    /// Every solid, in file order (a table as five).
    pub solids: Vec<Solid>,
    /// The world's extent; the robot stays inside it.
    pub bounds: Option<Aabb>,
    /// Where a wander starts, if given.
    pub start: Option<Vec2>,
}

/// Azimuth sectors of a [`RayCaster`].
const SECTORS: usize = 256;

/// Many rays from one origin (a lidar's revolution): the solids are sorted once into
/// azimuth sectors round the origin by the angle their footprint's bounding rectangle
/// spans from it, widened by a sector each side, so a ray tests only the solids of its
/// sector. A solid whose rectangle comes within a micrometre of the origin is in every
/// sector. The hits are those of [`World3d::cast_ray`], bit for bit: the solids left
/// out cannot be met, and the rest are tested in the same order.
#[derive(Clone, Debug)]
pub struct RayCaster<'w> {
    world: &'w World3d,
    origin: [f64; 3],
    sectors: Vec<Vec<u32>>,
}

impl<'w> RayCaster<'w> {
    /// Sorts `world`'s solids into sectors round `origin`.
    pub fn new(world: &'w World3d, origin: [f64; 3]) -> RayCaster<'w> {
        let o2 = Vec2::new(origin[0], origin[1]);
        let mut sectors = vec![Vec::new(); SECTORS];
        for (k, s) in world.solids.iter().enumerate() {
            let centre = (s.lo + s.hi) * 0.5 - o2;
            let span = if s.gap(o2) < 1e-6 {
                None
            } else {
                let a = centre.angle();
                let corners = [
                    s.lo,
                    Vec2::new(s.hi.x, s.lo.y),
                    s.hi,
                    Vec2::new(s.lo.x, s.hi.y),
                ];
                let (mut lo, mut hi) = (0.0f64, 0.0f64);
                for c in corners {
                    let d = crate::scan::wrap_angle((c - o2).angle() - a);
                    lo = lo.min(d);
                    hi = hi.max(d);
                }
                let (first, last) = (sector_of(a + lo) as i64 - 1, sector_of(a + hi) as i64 + 1);
                let mut count = last - first + 1;
                if count <= 0 {
                    count += SECTORS as i64;
                }
                (count < SECTORS as i64).then_some((first, count))
            };
            match span {
                Some((first, count)) => {
                    for i in 0..count {
                        sectors[(first + i).rem_euclid(SECTORS as i64) as usize].push(k as u32);
                    }
                }
                None => sectors.iter_mut().for_each(|v| v.push(k as u32)),
            }
        }
        RayCaster {
            world,
            origin,
            sectors,
        }
    }

    /// [`World3d::cast_ray`] from the caster's origin.
    pub fn cast(&self, d: [f64; 3], max: f64) -> Option<Hit3> {
        let sector = &self.sectors[sector_of(d[1].atan2(d[0]))];
        self.world
            .cast_among(self.origin, d, max, sector.iter().map(|&k| k as usize))
    }
}

/// The sector of the azimuth `a` (radians).
fn sector_of(a: f64) -> usize {
    (((a / std::f64::consts::TAU).rem_euclid(1.0) * SECTORS as f64) as usize).min(SECTORS - 1)
}

/// Slack in metres added to the extent of a world without bounds, as for 2-D worlds.
const MARGIN: f64 = 1.0;

impl World3d {
    /// Reads a 3-D world description (`.toml`, see `worlds/README.md`); errors name the
    /// file, the table and the field.
    pub fn load(path: &Path) -> Result<World3d> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        World3d::from_toml_str(&text, &name).map_err(|message| Error::Input {
            path: path.to_path_buf(),
            message,
        })
    }

    /// Parses a 3-D world description; errors are messages naming the table and field
    /// (the caller adds the file).
    pub fn from_toml_str(text: &str, default_name: &str) -> std::result::Result<World3d, String> {
        file::parse(text, default_name)
    }

    /// The first surface the ray from `o` along the unit vector `d` meets within `max`
    /// metres. Where two surfaces are met at the same distance the floor wins, then the
    /// ceiling, then the solid listed first. Tests every solid; [`RayCaster`] gives the
    /// same hits faster for many rays from one origin.
    pub fn cast_ray(&self, o: [f64; 3], d: [f64; 3], max: f64) -> Option<Hit3> {
        self.cast_among(o, d, max, 0..self.solids.len())
    }

    /// [`World3d::cast_ray`] over the solids `candidates` (ascending indices), which must
    /// hold every solid the ray can meet.
    fn cast_among(
        &self,
        o: [f64; 3],
        d: [f64; 3],
        max: f64,
        candidates: impl Iterator<Item = usize>,
    ) -> Option<Hit3> {
        let mut best: Option<(f64, Surface)> =
            self.floor.ray(o, d, max).map(|t| (t, Surface::Floor));
        if let Some(c) = self.ceiling {
            // The ceiling is solid above its plane: a ray that starts in it meets it at 0.
            let t = if o[2] >= c {
                Some(0.0)
            } else if d[2] > 0.0 {
                Some((c - o[2]) / d[2])
            } else {
                None
            };
            if let Some(t) = t.filter(|&t| t <= max) {
                if best.is_none_or(|b| t < b.0) {
                    best = Some((t, Surface::Ceiling));
                }
            }
        }
        let (o2, d2) = (Vec2::new(o[0], o[1]), Vec2::new(d[0], d[1]));
        let planar = d2.norm();
        for k in candidates {
            let s = &self.solids[k];
            let reach = best.map_or(max, |b| b.0);
            // Cheap rejections: the ray's heights over [0, reach] miss the solid's, or its
            // ground track cannot reach the footprint's rectangle.
            let (za, zb) = (o[2], o[2] + reach * d[2]);
            if za.max(zb) < s.z[0] || za.min(zb) > s.z[1] {
                continue;
            }
            if s.gap(o2) > reach * planar * (1.0 + 1e-9) + 1e-9 {
                continue;
            }
            if let Some(t) = s.ray(o, d, reach) {
                if best.is_none_or(|b| t < b.0) {
                    best = Some((t, Surface::Solid(k)));
                }
            }
        }
        best.map(|(t, surface)| Hit3 {
            dist: t,
            point: [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]],
            surface,
        })
    }

    /// A [`RayCaster`] for rays from `origin`.
    pub fn caster(&self, origin: [f64; 3]) -> RayCaster<'_> {
        RayCaster::new(self, origin)
    }

    /// The bounds, or the solids' footprints' bounding rectangle grown by 1 m each side.
    pub fn extent(&self) -> Aabb {
        if let Some(b) = self.bounds {
            return b;
        }
        let mut lo = Vec2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        for s in &self.solids {
            lo = Vec2::new(lo.x.min(s.lo.x), lo.y.min(s.lo.y));
            hi = Vec2::new(hi.x.max(s.hi.x), hi.y.max(s.hi.y));
        }
        for q in &self.floor.pieces {
            lo = Vec2::new(lo.x.min(q.min.x), lo.y.min(q.min.y));
            hi = Vec2::new(hi.x.max(q.max.x), hi.y.max(q.max.y));
        }
        let m = Vec2::new(MARGIN, MARGIN);
        Aabb {
            min: lo - m,
            max: hi + m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn up() -> [f64; 2] {
        [0.0, 3.0]
    }

    #[test]
    fn boxes_walls_and_circles_are_met_where_the_algebra_says() {
        let b = Solid::new(
            Footprint::Box(BoxShape {
                center: Vec2::new(3.0, 0.0),
                half: Vec2::new(0.5, 0.5),
                yaw: 0.0,
            }),
            [1.25, 2.0],
            "shelf",
        );
        // Under the shelf: level at 1 m, nothing.
        assert_eq!(b.ray([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 10.0), None);
        // Rising 1 in 4: enters through the underside at z = 1.25 (x = 3, inside).
        let n = (1.0f64 + 1.0 / 16.0).sqrt();
        let t = b
            .ray([2.0, 0.0, 1.0], [1.0 / n, 0.0, 0.25 / n], 10.0)
            .unwrap();
        assert!((t - n).abs() < 1e-12, "{t}");
        // Starting inside: 0.
        assert_eq!(b.ray([3.0, 0.0, 1.5], [1.0, 0.0, 0.0], 10.0), Some(0.0));
        let w = Solid::new(
            Footprint::Wall(Segment::new(Vec2::new(4.0, -1.0), Vec2::new(4.0, 1.0))),
            up(),
            "wall",
        );
        assert_eq!(w.ray([0.0, 0.5, 1.0], [1.0, 0.0, 0.0], 10.0), Some(4.0));
        assert_eq!(w.ray([0.0, 1.5, 1.0], [1.0, 0.0, 0.0], 10.0), None);
        assert_eq!(w.ray([0.0, 0.5, 3.5], [1.0, 0.0, 0.0], 10.0), None);
        let c = Solid::new(
            Footprint::Circle(Circle {
                center: Vec2::new(5.0, 0.0),
                radius: 1.0,
            }),
            up(),
            "pillar",
        );
        assert_eq!(c.ray([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 10.0), Some(4.0));
        // Straight down onto its top.
        assert_eq!(c.ray([5.0, 0.5, 4.0], [0.0, 0.0, -1.0], 10.0), Some(1.0));
    }

    #[test]
    fn the_caster_gives_the_hits_of_the_plain_cast_bit_for_bit() {
        use rand_core::{Rng, SeedableRng};
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("worlds");
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let mut u = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        for name in ["hall3d", "office3d"] {
            let w = World3d::load(&dir.join(format!("{name}.toml"))).unwrap();
            let ext = w.extent();
            let mut hits = 0;
            for _ in 0..20 {
                let o = [
                    ext.min.x + u() * (ext.max.x - ext.min.x),
                    ext.min.y + u() * (ext.max.y - ext.min.y),
                    u() * 2.5,
                ];
                let caster = w.caster(o);
                for _ in 0..500 {
                    let (az, el) = (u() * std::f64::consts::TAU, (u() - 0.5) * 3.0);
                    let d = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
                    let want = w.cast_ray(o, d, 40.0);
                    assert_eq!(caster.cast(d, 40.0), want, "{name} {o:?} {d:?}");
                    hits += want.is_some_and(|h| matches!(h.surface, Surface::Solid(_))) as u32;
                }
            }
            assert!(hits > 1000, "{name}: {hits}");
        }
    }

    #[test]
    fn footprints_meet_cells() {
        let rotated = Solid::new(
            Footprint::Box(BoxShape {
                center: Vec2::new(0.0, 0.0),
                half: Vec2::new(1.0, 1.0),
                yaw: std::f64::consts::FRAC_PI_4,
            }),
            up(),
            "diamond",
        );
        // The diamond's tip reaches x = 1.414; the corner cell of its bounding box is
        // outside it.
        assert!(rotated.footprint_meets(Vec2::new(1.3, -0.05), Vec2::new(1.4, 0.05)));
        assert!(!rotated.footprint_meets(Vec2::new(1.2, 1.2), Vec2::new(1.3, 1.3)));
        let w = Solid::new(
            Footprint::Wall(Segment::new(Vec2::new(0.0, 0.0), Vec2::new(1.0, 1.0))),
            up(),
            "diagonal",
        );
        assert!(w.footprint_meets(Vec2::new(0.5, 0.4), Vec2::new(0.6, 0.5)));
        assert!(!w.footprint_meets(Vec2::new(0.5, 0.0), Vec2::new(0.6, 0.1)));
    }
}
