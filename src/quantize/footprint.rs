//! The robot's own body as free space: rule 5 of "An occupancy grid based SLAM method"
//! (the cells the robot drives over are free).
//!
//! A [`Footprint`] is a disc or a polygon in the robot frame. At each scan pose it is
//! placed once, in `f64`, and rounded to sub-cell integers with the quantizer's rounding
//! (the one host-side quantization); from there the cells whose centres it covers are
//! found in integer arithmetic alone and handed to the backends as ordinary integer work:
//! one no-return ray per row span of covered cells, which marks exactly the span's cells
//! free (an axis-parallel walk from the first cell's centre to the centre of the cell
//! after the last, whose end cell a no-return leaves alone). So no shader knows about
//! footprints, both backends mark the same cells, and every fusion rule sees them as
//! free evidence of full weight.

use super::{GridGeometry, QuantBeam};
use crate::error::{Error, Result};
use crate::fixed::{MAX_BEAM_CELLS, MAX_CELL_COORD, SUBCELL_BITS, SUBCELL_ONE};
use crate::scan::Pose2;
pub use crate::sensor::Footprint;
use bytemuck::Zeroable;

/// One row of covered cells: row `y`, columns `x0..=x1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) struct Span {
    pub y: i32,
    pub x0: i32,
    pub x1: i32,
}

/// The centre of cell `c` along one axis, in sub-cell units.
fn centre(c: i32) -> i64 {
    ((c as i64) << SUBCELL_BITS) + (SUBCELL_ONE / 2) as i64
}

fn floor_div(a: i128, b: i128) -> i128 {
    a.div_euclid(b)
}

fn ceil_div(a: i128, b: i128) -> i128 {
    -((-a).div_euclid(b))
}

impl Footprint {
    /// Checks the geometry: a positive finite radius, or at least three finite vertices.
    pub fn validate(&self) -> Result<()> {
        match self {
            Footprint::Radius(r) => {
                if !(r.is_finite() && *r > 0.0) {
                    return Err(Error::Config(format!(
                        "footprint radius must be a positive number of metres, got {r}"
                    )));
                }
            }
            Footprint::Polygon(v) => {
                if v.len() < 3 || !v.iter().all(|(x, y)| x.is_finite() && y.is_finite()) {
                    return Err(Error::Config(
                        "a footprint polygon needs at least three finite [x, y] vertices".into(),
                    ));
                }
            }
        }
        Ok(())
    }

    /// How far from the robot's origin the footprint reaches, in metres.
    pub fn reach(&self) -> f64 {
        match self {
            Footprint::Radius(r) => *r,
            Footprint::Polygon(v) => v.iter().map(|(x, y)| x.hypot(*y)).fold(0.0, f64::max),
        }
    }

    /// A short description for fingerprints and summaries.
    pub fn describe(&self) -> String {
        match self {
            Footprint::Radius(r) => format!("radius {r}"),
            Footprint::Polygon(v) => format!("polygon {v:?}"),
        }
    }

    /// The footprint at `pose`, as integer free-only work: one no-return ray per row span
    /// of the cells whose centres it covers, carrying the model's `hit` and `miss`.
    pub(crate) fn quantize(
        &self,
        pose: &Pose2,
        grid: &GridGeometry,
        hit: i32,
        miss: i32,
        out: &mut Vec<QuantBeam>,
    ) -> Result<usize> {
        let sub = |v: f64| {
            grid.subcell(v).ok_or_else(|| {
                Error::OutOfRange(format!(
                    "footprint point {v} m is outside the supported map extent of ±{:.0} m",
                    grid.extent_m()
                ))
            })
        };
        let spans = match self {
            Footprint::Radius(r) => {
                let radius = (r * SUBCELL_ONE as f64 / grid.resolution()).round() as i64;
                disc_spans(sub(pose.x)?, sub(pose.y)?, radius)
            }
            Footprint::Polygon(v) => {
                let (s, c) = pose.theta.sin_cos();
                let vertices = v
                    .iter()
                    .map(|&(x, y)| Ok((sub(pose.x + c * x - s * y)?, sub(pose.y + s * x + c * y)?)))
                    .collect::<Result<Vec<_>>>()?;
                polygon_spans(&vertices)
            }
        };
        for s in &spans {
            if s.x1 + 1 >= MAX_CELL_COORD || s.x0 <= -MAX_CELL_COORD {
                return Err(Error::OutOfRange(
                    "the robot's footprint reaches outside the supported map extent".into(),
                ));
            }
            let y = centre(s.y) as i32;
            out.push(QuantBeam {
                origin_x: centre(s.x0) as i32,
                origin_y: y,
                end_x: centre(s.x1 + 1) as i32,
                end_y: y,
                flags: 0,
                hit,
                miss,
                min_x: s.x0,
                min_y: s.y,
                max_x: s.x1 + 1,
                max_y: s.y,
                ..QuantBeam::zeroed()
            });
        }
        Ok(spans.len())
    }

    /// Checks that the footprint fits one integer beam at `resolution`.
    pub(crate) fn check_size(&self, resolution: f64) -> Result<()> {
        let cells = 2.0 * self.reach() / resolution + 2.0;
        if cells > MAX_BEAM_CELLS as f64 {
            return Err(Error::Config(format!(
                "the footprint is {cells:.0} cells across at {resolution} m; at most {MAX_BEAM_CELLS} are supported"
            )));
        }
        Ok(())
    }
}

/// The cells whose centres lie within `radius` (sub-cells, inclusive) of `(ox, oy)`.
pub(crate) fn disc_spans(ox: i32, oy: i32, radius: i64) -> Vec<Span> {
    let (ox, oy) = (ox as i64, oy as i64);
    let one = SUBCELL_ONE as i128;
    let half = one / 2;
    // Rows whose centre lies within the radius of oy.
    let y_lo = ceil_div((oy - radius) as i128 - half, one) as i32;
    let y_hi = floor_div((oy + radius) as i128 - half, one) as i32;
    let mut spans = Vec::new();
    for y in y_lo..=y_hi {
        let dy = centre(y) - oy;
        let room = radius * radius - dy * dy;
        if room < 0 {
            continue;
        }
        // Integer centres X with (X - ox)² <= room are those with |X - ox| <= isqrt(room).
        let s = room.isqrt();
        let x0 = ceil_div((ox - s) as i128 - half, one) as i32;
        let x1 = floor_div((ox + s) as i128 - half, one) as i32;
        if x0 <= x1 {
            spans.push(Span { y, x0, x1 });
        }
    }
    spans
}

/// The cells whose centres lie inside the polygon (even-odd rule; a centre exactly on a
/// left edge is inside, on a right edge outside; edges count half-open in y).
pub(crate) fn polygon_spans(vertices: &[(i32, i32)]) -> Vec<Span> {
    let Some(y_min) = vertices.iter().map(|v| v.1).min() else {
        return Vec::new();
    };
    let y_max = vertices.iter().map(|v| v.1).max().unwrap_or(y_min);
    let one = SUBCELL_ONE as i128;
    let half = one / 2;
    let mut spans = Vec::new();
    // Crossings of the row's centre line, as fractions p / q with q > 0.
    let mut crossings: Vec<(i128, i128)> = Vec::new();
    for y in (y_min >> SUBCELL_BITS)..=(y_max >> SUBCELL_BITS) {
        let row = centre(y) as i128;
        crossings.clear();
        for (i, &(x0, y0)) in vertices.iter().enumerate() {
            let (x1, y1) = vertices[(i + 1) % vertices.len()];
            let (x0, y0, x1, y1) = (x0 as i128, y0 as i128, x1 as i128, y1 as i128);
            if (y0 <= row) == (y1 <= row) {
                continue;
            }
            let (mut p, mut q) = (x0 * (y1 - y0) + (row - y0) * (x1 - x0), y1 - y0);
            if q < 0 {
                (p, q) = (-p, -q);
            }
            crossings.push((p, q));
        }
        crossings.sort_by(|a, b| (a.0 * b.1).cmp(&(b.0 * a.1)));
        for pair in crossings.chunks_exact(2) {
            let ((p0, q0), (p1, q1)) = (pair[0], pair[1]);
            // Centres X with p0/q0 <= X < p1/q1, X = 256·cx + 128.
            let x0 = ceil_div(p0 - half * q0, one * q0) as i32;
            let x1 = ceil_div(p1 - half * q1, one * q1) as i32 - 1;
            if x0 <= x1 {
                spans.push(Span { y, x0, x1 });
            }
        }
    }
    spans
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::mark::mark_beam;
    use crate::quantize::RasterTables;
    use std::collections::BTreeSet;

    fn rng(seed: &mut u64, m: i32) -> i32 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 33) as i32).rem_euclid(2 * m) - m
    }

    /// Every cell the spans' rays mark, checked to be free and marked once.
    fn marked(spans: &[Span]) -> BTreeSet<(i32, i32)> {
        let tables = RasterTables {
            weights: vec![256; crate::sensor::WEIGHT_BINS],
            spread_radius: 0,
            spread: vec![0],
        };
        let mut cells = BTreeSet::new();
        for s in spans {
            let y = centre(s.y) as i32;
            let beam = QuantBeam {
                origin_x: centre(s.x0) as i32,
                origin_y: y,
                end_x: centre(s.x1 + 1) as i32,
                end_y: y,
                miss: -7,
                hit: 9,
                ..QuantBeam::zeroed()
            };
            mark_beam(
                &beam,
                &tables,
                &mut |x: i32, y: i32, occupied: bool, e: i32| {
                    assert!(!occupied && e == -7);
                    assert!(cells.insert((x, y)), "cell ({x}, {y}) marked twice");
                },
            );
        }
        cells
    }

    /// The even-odd rule cell by cell: an independent statement of what is inside.
    fn direct_polygon(v: &[(i32, i32)]) -> BTreeSet<(i32, i32)> {
        let lo_x = v.iter().map(|p| p.0).min().unwrap() >> 8;
        let hi_x = v.iter().map(|p| p.0).max().unwrap() >> 8;
        let lo_y = v.iter().map(|p| p.1).min().unwrap() >> 8;
        let hi_y = v.iter().map(|p| p.1).max().unwrap() >> 8;
        let mut inside = BTreeSet::new();
        for cy in lo_y - 1..=hi_y + 1 {
            for cx in lo_x - 1..=hi_x + 1 {
                let (px, py) = (centre(cx), centre(cy));
                let mut odd = false;
                for i in 0..v.len() {
                    let (x0, y0) = (v[i].0 as i64, v[i].1 as i64);
                    let (x1, y1) = (v[(i + 1) % v.len()].0 as i64, v[(i + 1) % v.len()].1 as i64);
                    if (y0 <= py) == (y1 <= py) {
                        continue;
                    }
                    // Is the centre left of the crossing? (px - x0)(y1 - y0) vs (py - y0)(x1 - x0),
                    // the inequality flipping with the sign of y1 - y0.
                    let lhs = (px - x0) as i128 * (y1 - y0) as i128;
                    let rhs = (py - y0) as i128 * (x1 - x0) as i128;
                    if (y1 > y0 && lhs < rhs) || (y1 < y0 && lhs > rhs) {
                        odd = !odd;
                    }
                }
                if odd {
                    inside.insert((cx, cy));
                }
            }
        }
        inside
    }

    #[test]
    fn polygon_rays_cover_exactly_the_direct_raster() {
        let mut seed = 5u64;
        for i in 0..400 {
            let n = 3 + (i % 6) as usize;
            let base = (rng(&mut seed, 100_000), rng(&mut seed, 100_000));
            let size = 64 + (i % 40) * 100;
            let mut v: Vec<(i32, i32)> = (0..n)
                .map(|_| (base.0 + rng(&mut seed, size), base.1 + rng(&mut seed, size)))
                .collect();
            // Snap some vertices to cell centres and boundaries, where ties are decided.
            for (k, p) in v.iter_mut().enumerate() {
                if (i as usize + k).is_multiple_of(3) {
                    p.0 = (p.0 & !255) + if k.is_multiple_of(2) { 128 } else { 0 };
                    p.1 = (p.1 & !255) + 128;
                }
            }
            let spans = polygon_spans(&v);
            assert_eq!(marked(&spans), direct_polygon(&v), "polygon {v:?}");
        }
    }

    #[test]
    fn disc_rays_cover_exactly_the_cells_within_the_radius() {
        let mut seed = 11u64;
        for i in 0..300 {
            let (ox, oy) = (rng(&mut seed, 50_000), rng(&mut seed, 50_000));
            let r = (i * 37 % 3000) as i64;
            let got = marked(&disc_spans(ox, oy, r));
            let mut want = BTreeSet::new();
            let cells_near = |o: i32| ((o as i64 - r) >> 8) - 1..=((o as i64 + r) >> 8) + 1;
            for cy in cells_near(oy) {
                for cx in cells_near(ox) {
                    let (dx, dy) = (centre(cx as i32) - ox as i64, centre(cy as i32) - oy as i64);
                    if dx * dx + dy * dy <= r * r {
                        want.insert((cx as i32, cy as i32));
                    }
                }
            }
            assert_eq!(got, want, "disc at ({ox}, {oy}) radius {r}");
        }
    }

    #[test]
    fn footprint_beams_are_free_only_rays_at_the_pose() {
        let grid = GridGeometry::new(0.05).unwrap();
        let square = Footprint::Polygon(vec![(-0.1, -0.1), (0.1, -0.1), (0.1, 0.1), (-0.1, 0.1)]);
        let mut out = Vec::new();
        let rows = square
            .quantize(&Pose2::new(1.0, 2.0, 0.0), &grid, 5, -3, &mut out)
            .unwrap();
        // 0.2 m at 5 cm: the centres of 4 x 4 cells lie inside.
        assert_eq!(rows, 4);
        assert!(out
            .iter()
            .all(|b| !b.is_hit() && !b.is_cone() && b.miss == -3));
        let spans: Vec<_> = out
            .iter()
            .map(|b| Span {
                y: b.origin_y >> 8,
                x0: b.origin_x >> 8,
                x1: (b.end_x >> 8) - 1,
            })
            .collect();
        let cells = marked(&spans);
        assert_eq!(cells.len(), 16);
        assert!(cells.contains(&(18, 38)) && cells.contains(&(21, 41)));
        assert!(Footprint::Radius(-1.0).validate().is_err());
        assert!(Footprint::Polygon(vec![(0.0, 0.0), (1.0, 0.0)])
            .validate()
            .is_err());
    }

    #[test]
    fn robot_files_give_a_radius_or_a_polygon() {
        let sensor = "[[sensor]]\nname = \"ir\"\nkind = \"cone\"\nbeams = [{ x = 0.1 }]\nbeam_width_deg = 6\nmax_range = 0.8\n";
        let parse = |footprint: &str| {
            crate::sensor::Robot::from_toml_str(&format!("footprint = {footprint}\n{sensor}"))
        };
        assert_eq!(
            parse("0.2").unwrap().footprint,
            Some(Footprint::Radius(0.2))
        );
        assert_eq!(
            parse("[[0.2, 0.1], [-0.2, 0.1], [-0.2, -0.1]]")
                .unwrap()
                .footprint,
            Some(Footprint::Polygon(vec![
                (0.2, 0.1),
                (-0.2, 0.1),
                (-0.2, -0.1)
            ]))
        );
        assert!(parse("-0.2").is_err());
        assert!(parse("[[0.2, 0.1]]").is_err());
        assert!(parse("\"big\"").is_err());
    }
}
