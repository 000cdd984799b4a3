//! The TOML form of a 3-D world (documented in `worlds/README.md`, "3-D worlds"). It is the
//! 2-D vector format ([`crate::sim::world::vector`]) with heights: every 2-D shape takes an
//! optional `z = [bottom, top]`, and there are tables, ramps, platforms, a base floor
//! height and a ceiling. A 2-D world's file therefore reads as a 3-D world whose shapes
//! stand from the floor to the top.
//!
//! Errors are messages naming the table (1-based, as `box 3`) and the field; the caller adds
//! the file.

use super::{Floor, FloorPiece, Footprint, Solid, World3d};
use crate::sim::geom::{Circle, Segment, Vec2};
use crate::sim::world::{Aabb, BoxShape};
use serde::Deserialize;

/// How far above the highest floor the shapes of a world without a ceiling reach by
/// default, metres.
pub const DEFAULT_TOP_ABOVE_FLOOR: f64 = 3.0;

type Res<T> = std::result::Result<T, String>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldFile {
    name: Option<String>,
    start: Option<[f64; 2]>,
    floor: Option<f64>,
    ceiling: Option<f64>,
    bounds: Option<BoundsFile>,
    #[serde(default)]
    segment: Vec<SegmentFile>,
    #[serde(default)]
    polyline: Vec<PolylineFile>,
    #[serde(default, rename = "box")]
    boxes: Vec<BoxFile>,
    #[serde(default)]
    circle: Vec<CircleFile>,
    #[serde(default)]
    table: Vec<TableFile>,
    #[serde(default)]
    ramp: Vec<RampFile>,
    #[serde(default)]
    platform: Vec<PlatformFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BoundsFile {
    min: [f64; 2],
    max: [f64; 2],
    walls: Option<bool>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SegmentFile {
    from: [f64; 2],
    to: [f64; 2],
    z: Option<[f64; 2]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PolylineFile {
    points: Vec<[f64; 2]>,
    #[serde(default)]
    closed: bool,
    z: Option<[f64; 2]>,
}

/// A rectangle as `min`/`max` or `center`/`size`, with a rotation.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BoxFile {
    min: Option<[f64; 2]>,
    max: Option<[f64; 2]>,
    center: Option<[f64; 2]>,
    size: Option<[f64; 2]>,
    #[serde(default)]
    yaw_deg: f64,
    z: Option<[f64; 2]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CircleFile {
    center: [f64; 2],
    radius: f64,
    z: Option<[f64; 2]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TableFile {
    min: Option<[f64; 2]>,
    max: Option<[f64; 2]>,
    center: Option<[f64; 2]>,
    size: Option<[f64; 2]>,
    #[serde(default)]
    yaw_deg: f64,
    /// The top surface's height above the floor under the table's centre.
    height: Option<f64>,
    /// The top slab's thickness.
    top: Option<f64>,
    /// The side of the square legs.
    leg: Option<f64>,
    /// How far the legs stand in from the top's edges.
    inset: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RampFile {
    min: [f64; 2],
    max: [f64; 2],
    rise: String,
    from: f64,
    to: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PlatformFile {
    min: [f64; 2],
    max: [f64; 2],
    z: f64,
}

fn finite(p: [f64; 2], what: &str) -> Res<Vec2> {
    if p.iter().all(|v| v.is_finite()) {
        Ok(Vec2::new(p[0], p[1]))
    } else {
        Err(format!("{what}: coordinates must be finite, got {p:?}"))
    }
}

fn rect(min: [f64; 2], max: [f64; 2], what: &str) -> Res<(Vec2, Vec2)> {
    let (lo, hi) = (
        finite(min, &format!("{what}.min"))?,
        finite(max, &format!("{what}.max"))?,
    );
    if !(lo.x < hi.x && lo.y < hi.y) {
        return Err(format!("{what}: needs min < max, got {min:?} and {max:?}"));
    }
    Ok((lo, hi))
}

fn heights(z: Option<[f64; 2]>, default: [f64; 2], what: &str) -> Res<[f64; 2]> {
    let z = z.unwrap_or(default);
    if !(z[0].is_finite() && z[1].is_finite() && z[0] < z[1]) {
        return Err(format!(
            "{what}: z = {z:?} needs a finite bottom below a finite top (metres)"
        ));
    }
    Ok(z)
}

fn box_shape(
    min: Option<[f64; 2]>,
    max: Option<[f64; 2]>,
    center: Option<[f64; 2]>,
    size: Option<[f64; 2]>,
    yaw_deg: f64,
    what: &str,
) -> Res<BoxShape> {
    let shape = match (min, max, center, size) {
        (Some(lo), Some(hi), None, None) => {
            let (lo, hi) = (finite(lo, what)?, finite(hi, what)?);
            BoxShape {
                center: (lo + hi) * 0.5,
                half: (hi - lo) * 0.5,
                yaw: yaw_deg.to_radians(),
            }
        }
        (None, None, Some(c), Some(s)) => BoxShape {
            center: finite(c, what)?,
            half: finite(s, what)? * 0.5,
            yaw: yaw_deg.to_radians(),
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
    Ok(shape)
}

/// The table's five solids: the top slab, then the legs counter-clockwise from the corner
/// at the table's own `(-x, -y)`.
fn table_solids(top: BoxShape, t: &TableFile, floor: f64, what: &str) -> Res<Vec<Solid>> {
    let height = t.height.unwrap_or(0.75);
    let slab = t.top.unwrap_or(0.04);
    let leg = t.leg.unwrap_or(0.05);
    let inset = t.inset.unwrap_or(0.0);
    let all_finite = [height, slab, leg, inset].iter().all(|v| v.is_finite());
    if !(all_finite && slab > 0.0 && height > slab && leg > 0.0 && inset >= 0.0) {
        return Err(format!(
            "{what}: needs height > top > 0, leg > 0 and inset >= 0 (metres), got height {height}, top {slab}, leg {leg}, inset {inset}"
        ));
    }
    let reach = inset + leg / 2.0;
    if 2.0 * (inset + leg) > 2.0 * top.half.x.min(top.half.y) {
        return Err(format!(
            "{what}: legs of {leg} m set {inset} m in do not fit under a top of {} x {} m",
            2.0 * top.half.x,
            2.0 * top.half.y
        ));
    }
    let z_top = floor + height;
    let mut out = vec![Solid::new(
        Footprint::Box(top),
        [z_top - slab, z_top],
        format!("{what} top"),
    )];
    let (s, c) = top.yaw.sin_cos();
    let (ax, ay) = (top.half.x - reach, top.half.y - reach);
    for (k, (sx, sy)) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        .into_iter()
        .enumerate()
    {
        let (lx, ly) = (sx * ax, sy * ay);
        let center = top.center + Vec2::new(c * lx - s * ly, s * lx + c * ly);
        out.push(Solid::new(
            Footprint::Box(BoxShape {
                center,
                half: Vec2::new(leg / 2.0, leg / 2.0),
                yaw: top.yaw,
            }),
            [floor, z_top - slab],
            format!("{what} leg {}", k + 1),
        ));
    }
    Ok(out)
}

/// Parses a 3-D world description.
pub fn parse(text: &str, default_name: &str) -> Res<World3d> {
    let f: WorldFile = toml::from_str(text).map_err(|e| e.to_string())?;
    let base = f.floor.unwrap_or(0.0);
    if !base.is_finite() {
        return Err(format!("floor: {base} is not a finite height"));
    }
    let mut floor = Floor::flat(base);
    for (i, r) in f.ramp.iter().enumerate() {
        let what = format!("ramp {}", i + 1);
        let (lo, hi) = rect(r.min, r.max, &what)?;
        if !(r.from.is_finite() && r.to.is_finite()) {
            return Err(format!("{what}: from and to must be finite heights"));
        }
        let (w, h) = (hi.x - lo.x, hi.y - lo.y);
        let rise = r.to - r.from;
        // The plane's height at `min` and its slope: `from` on the side the ramp starts.
        let (z, slope) = match r.rise.as_str() {
            "+x" => (r.from, Vec2::new(rise / w, 0.0)),
            "-x" => (r.to, Vec2::new(-rise / w, 0.0)),
            "+y" => (r.from, Vec2::new(0.0, rise / h)),
            "-y" => (r.to, Vec2::new(0.0, -rise / h)),
            other => {
                return Err(format!(
                    "{what}: rise = {other:?}: give the direction the floor rises from `from` to `to` as \"+x\", \"-x\", \"+y\" or \"-y\""
                ))
            }
        };
        floor.pieces.push(FloorPiece {
            min: lo,
            max: hi,
            z,
            slope,
        });
    }
    for (i, p) in f.platform.iter().enumerate() {
        let what = format!("platform {}", i + 1);
        let (lo, hi) = rect(p.min, p.max, &what)?;
        if !p.z.is_finite() {
            return Err(format!("{what}: z must be a finite height"));
        }
        floor.pieces.push(FloorPiece {
            min: lo,
            max: hi,
            z: p.z,
            slope: Vec2::default(),
        });
    }
    let (floor_lo, floor_hi) = floor.height_span();
    if let Some(c) = f.ceiling {
        if !(c.is_finite() && c > floor_hi) {
            return Err(format!(
                "ceiling: {c} must be a finite height above the highest floor ({floor_hi} m)"
            ));
        }
    }
    let full = [
        floor_lo,
        f.ceiling.unwrap_or(floor_hi + DEFAULT_TOP_ABOVE_FLOOR),
    ];
    let mut solids = Vec::new();
    let mut bounds = None;
    if let Some(b) = &f.bounds {
        let (lo, hi) = rect(b.min, b.max, "bounds")?;
        if b.walls.unwrap_or(true) {
            let c = [lo, Vec2::new(hi.x, lo.y), hi, Vec2::new(lo.x, hi.y)];
            for k in 0..4 {
                solids.push(Solid::new(
                    Footprint::Wall(Segment::new(c[k], c[(k + 1) % 4])),
                    full,
                    format!("bounds wall {}", k + 1),
                ));
            }
        }
        bounds = Some(Aabb { min: lo, max: hi });
    }
    for (i, s) in f.segment.iter().enumerate() {
        let what = format!("segment {}", i + 1);
        let z = heights(s.z, full, &what)?;
        let seg = Segment::new(finite(s.from, &what)?, finite(s.to, &what)?);
        solids.push(Solid::new(Footprint::Wall(seg), z, what));
    }
    for (i, p) in f.polyline.iter().enumerate() {
        let what = format!("polyline {}", i + 1);
        if p.points.len() < 2 {
            return Err(format!("{what}: needs at least 2 points"));
        }
        let z = heights(p.z, full, &what)?;
        let pts = p
            .points
            .iter()
            .map(|&q| finite(q, &what))
            .collect::<Res<Vec<_>>>()?;
        let mut add = |a: Vec2, b: Vec2| {
            solids.push(Solid::new(
                Footprint::Wall(Segment::new(a, b)),
                z,
                what.clone(),
            ))
        };
        for k in 0..pts.len() - 1 {
            add(pts[k], pts[k + 1]);
        }
        if p.closed && pts.len() > 2 {
            add(pts[pts.len() - 1], pts[0]);
        }
    }
    for (i, b) in f.boxes.iter().enumerate() {
        let what = format!("box {}", i + 1);
        let shape = box_shape(b.min, b.max, b.center, b.size, b.yaw_deg, &what)?;
        let z = heights(b.z, full, &what)?;
        solids.push(Solid::new(Footprint::Box(shape), z, what));
    }
    for (i, c) in f.circle.iter().enumerate() {
        let what = format!("circle {}", i + 1);
        let center = finite(c.center, &what)?;
        if !(c.radius.is_finite() && c.radius > 0.0) {
            return Err(format!("{what}: radius must be positive, got {}", c.radius));
        }
        let z = heights(c.z, full, &what)?;
        solids.push(Solid::new(
            Footprint::Circle(Circle {
                center,
                radius: c.radius,
            }),
            z,
            what,
        ));
    }
    for (i, t) in f.table.iter().enumerate() {
        let what = format!("table {}", i + 1);
        let top = box_shape(t.min, t.max, t.center, t.size, t.yaw_deg, &what)?;
        let under = floor.height_at(top.center);
        solids.extend(table_solids(top, t, under, &what)?);
    }
    let start = f.start.map(|s| finite(s, "start")).transpose()?;
    if solids.is_empty() {
        return Err(
            "the world has no solids: add segment, polyline, box, circle or table tables, or bounds"
                .into(),
        );
    }
    Ok(World3d {
        name: f.name.unwrap_or_else(|| default_name.to_string()),
        floor,
        ceiling: f.ceiling,
        solids,
        bounds,
        start,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_is_a_top_on_four_legs() {
        let w = parse(
            "[[table]]\ncenter = [0.0, 0.0]\nsize = [1.0, 0.5]\nheight = 0.75\ntop = 0.05\nleg = 0.1\n",
            "t",
        )
        .unwrap();
        assert_eq!(w.solids.len(), 5);
        assert_eq!(w.solids[0].z, [0.7, 0.75]);
        assert_eq!(w.solids[1].label, "table 1 leg 1");
        assert_eq!(w.solids[1].z, [0.0, 0.7]);
        match w.solids[1].footprint {
            Footprint::Box(b) => {
                assert_eq!(b.center, Vec2::new(-0.45, -0.2));
                assert_eq!(b.half, Vec2::new(0.05, 0.05));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn heights_default_to_the_whole_room_and_errors_name_the_table() {
        let w = parse(
            "ceiling = 2.5\n[[platform]]\nmin = [0, 0]\nmax = [1, 1]\nz = -0.5\n[[box]]\nmin = [2, 2]\nmax = [3, 3]\n",
            "t",
        )
        .unwrap();
        assert_eq!(w.solids[0].z, [-0.5, 2.5]);
        for (text, want) in [
            ("[[box]]\nmin = [0, 0]\nmax = [1, 1]\nz = [1.0, 0.5]\n", "box 1: z"),
            ("[[ramp]]\nmin = [0, 0]\nmax = [1, 1]\nrise = \"up\"\nfrom = 0\nto = 1\n", "ramp 1: rise"),
            ("ceiling = 0.5\n[[platform]]\nmin = [0, 0]\nmax = [1, 1]\nz = 1.0\n[[box]]\nmin = [0, 0]\nmax = [1, 1]\n", "ceiling"),
            ("[[table]]\ncenter = [0, 0]\nsize = [0.1, 0.1]\nleg = 0.2\n", "table 1: legs"),
            ("[[box]]\nmin = [0, 0]\nmax = [1, 1]\nheight = 2\n", "unknown field `height`"),
        ] {
            let e = parse(text, "t").unwrap_err();
            assert!(e.contains(want), "{text}: {e}");
        }
    }

    #[test]
    fn every_two_d_world_reads_as_a_three_d_one() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("worlds");
        for name in [
            "office",
            "corridor_loop",
            "outdoor",
            "home",
            "warehouse",
            "lab",
        ] {
            let text = std::fs::read_to_string(dir.join(format!("{name}.toml"))).unwrap();
            let w = parse(&text, name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(!w.solids.is_empty());
        }
    }
}
