//! The floor of a 3-D world: a height field made of planar pieces, so that every query on
//! it (the height under a point, its slope, its lowest and highest value over a cell, where
//! a ray first meets it) is exact.
//!
//! The floor is solid below its surface. Its surface is the base height everywhere except
//! over the rectangles of [`FloorPiece`]s (a ramp is a sloped piece, a platform or a step a
//! flat one), where the **last** piece (in file order) that contains the point gives the
//! height, so a later piece cuts into an earlier one. Where the height jumps (the edge of a
//! platform, the side of a ramp) the floor has a vertical face: a ray that crosses the edge
//! below the higher side's surface meets that face.
//!
//! Every query walks the pieces; a world has a handful of them.

use crate::sim::geom::Vec2;

/// One planar piece of the floor over an axis-aligned rectangle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FloorPiece {
    /// The rectangle's lower-left corner, metres.
    pub min: Vec2,
    /// The rectangle's upper-right corner, metres.
    pub max: Vec2,
    /// The surface's height at `min`, metres.
    pub z: f64,
    /// The surface's rise per metre along x and along y (0 for a flat piece).
    pub slope: Vec2,
}

impl FloorPiece {
    /// Whether `p` lies inside or on the rectangle.
    pub fn contains(&self, p: Vec2) -> bool {
        p.x >= self.min.x && p.x <= self.max.x && p.y >= self.min.y && p.y <= self.max.y
    }

    /// The plane's height at `p` (also outside the rectangle: the plane extended).
    pub fn height(&self, p: Vec2) -> f64 {
        self.z + self.slope.x * (p.x - self.min.x) + self.slope.y * (p.y - self.min.y)
    }
}

/// The floor: a base height and planar pieces over rectangles.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Floor {
    /// The height where no piece lies, metres.
    pub base: f64,
    /// The pieces; where several contain a point, the last one gives its height.
    pub pieces: Vec<FloorPiece>,
}

/// The plane that holds over one point: a piece's, or the base's.
#[derive(Clone, Copy, Debug)]
struct Plane {
    at: Vec2,
    z: f64,
    slope: Vec2,
}

impl Plane {
    fn height(&self, p: Vec2) -> f64 {
        self.z + self.slope.x * (p.x - self.at.x) + self.slope.y * (p.y - self.at.y)
    }
}

impl Floor {
    /// A flat floor at `base`.
    pub fn flat(base: f64) -> Floor {
        Floor {
            base,
            pieces: Vec::new(),
        }
    }

    fn plane_at(&self, p: Vec2) -> Plane {
        match self.pieces.iter().rev().find(|q| q.contains(p)) {
            Some(q) => Plane {
                at: q.min,
                z: q.z,
                slope: q.slope,
            },
            None => Plane {
                at: Vec2::default(),
                z: self.base,
                slope: Vec2::default(),
            },
        }
    }

    /// The floor's height under `p`.
    pub fn height_at(&self, p: Vec2) -> f64 {
        self.plane_at(p).height(p)
    }

    /// The floor's rise per metre along x and y under `p` (zero on flat floor).
    pub fn slope_at(&self, p: Vec2) -> Vec2 {
        self.plane_at(p).slope
    }

    /// The lowest and the highest heights anywhere on the floor (the base and every
    /// piece's corners).
    pub fn height_span(&self) -> (f64, f64) {
        let (mut lo, mut hi) = (self.base, self.base);
        for q in &self.pieces {
            for p in corners(q.min, q.max) {
                let h = q.height(p);
                lo = lo.min(h);
                hi = hi.max(h);
            }
        }
        (lo, hi)
    }

    /// The lowest and the highest floor height over the closed rectangle `lo..hi`.
    ///
    /// Exact: the rectangle is cut at every piece edge that crosses it, so that over each
    /// part one plane holds (the one at the part's centre); a plane's extremes over a
    /// rectangle are at its corners. At an edge where the height jumps both sides count,
    /// so a cell that holds a step spans the step.
    pub fn range_over(&self, lo: Vec2, hi: Vec2) -> (f64, f64) {
        let cuts = |a: f64, b: f64, pick: fn(&FloorPiece) -> [f64; 2]| {
            let mut v = vec![a, b];
            for q in &self.pieces {
                v.extend(pick(q).into_iter().filter(|&c| c > a && c < b));
            }
            v.sort_by(f64::total_cmp);
            v.dedup();
            v
        };
        let xs = cuts(lo.x, hi.x, |q| [q.min.x, q.max.x]);
        let ys = cuts(lo.y, hi.y, |q| [q.min.y, q.max.y]);
        let (mut min, mut max) = (f64::INFINITY, f64::NEG_INFINITY);
        for wy in ys.windows(2) {
            for wx in xs.windows(2) {
                let (a, b) = (Vec2::new(wx[0], wy[0]), Vec2::new(wx[1], wy[1]));
                let plane = self.plane_at((a + b) * 0.5);
                for p in corners(a, b) {
                    let h = plane.height(p);
                    min = min.min(h);
                    max = max.max(h);
                }
            }
        }
        if xs.len() < 2 || ys.len() < 2 {
            // A degenerate rectangle (a point or a line): its corners' planes.
            for p in corners(lo, hi) {
                let h = self.height_at(p);
                min = min.min(h);
                max = max.max(h);
            }
        }
        (min, max)
    }

    /// Where the ray `o + t·d` (t in `[0, max]`) first meets the solid floor: the first `t`
    /// at which it is on or below the surface. A ray that starts below the floor meets it
    /// at 0.
    ///
    /// Exact: the ray's ground track is cut where it crosses a piece edge; over each part
    /// one plane holds, and the ray's height above a plane is linear in `t`, so it is
    /// checked at the part's start (a vertical face at an edge) and solved in closed form
    /// inside the part.
    pub fn ray(&self, o: [f64; 3], d: [f64; 3], max: f64) -> Option<f64> {
        if max.is_nan() || max < 0.0 {
            return None;
        }
        let o2 = Vec2::new(o[0], o[1]);
        let d2 = Vec2::new(d[0], d[1]);
        // Below the lowest floor height a ray is in the floor wherever it is, so a falling
        // ray need not be followed past it (with slack for rounding).
        let max = if d[2] < 0.0 {
            let t = ((self.height_span().0 - o[2]) / d[2]).max(0.0);
            max.min(t * (1.0 + 1e-9) + 1e-9)
        } else {
            max
        };
        // Where the ground track enters and leaves each piece's rectangle: between two of
        // these times the same pieces contain it, so one plane holds.
        let mut inline = [0.0f64; 2 + 2 * INLINE_PIECES];
        let mut heap = Vec::new();
        let ts: &mut [f64] = if self.pieces.len() <= INLINE_PIECES {
            &mut inline
        } else {
            heap.resize(2 + 2 * self.pieces.len(), 0.0);
            &mut heap
        };
        ts[0] = 0.0;
        ts[1] = max;
        let mut n = 2;
        for q in &self.pieces {
            let (mut t0, mut t1) = (0.0, max);
            if super::slab(o[0], d[0], q.min.x, q.max.x, &mut t0, &mut t1)
                && super::slab(o[1], d[1], q.min.y, q.max.y, &mut t0, &mut t1)
            {
                for t in [t0, t1] {
                    if t > 0.0 && t < max {
                        ts[n] = t;
                        n += 1;
                    }
                }
            }
        }
        let ts = &mut ts[..n];
        ts.sort_unstable_by(f64::total_cmp);
        let mut last = f64::NAN;
        let mut ta = 0.0;
        for &tb in ts.iter() {
            if tb == last {
                continue;
            }
            let first = last.is_nan();
            last = tb;
            if first {
                ta = tb;
                if max > 0.0 {
                    continue;
                }
            }
            // The part [ta, tb] (a single point when max is 0).
            let plane = self.plane_at(o2 + d2 * (0.5 * (ta + tb)));
            // Height of the ray above the plane: g0 + t·gd.
            let g0 = o[2] - plane.height(o2);
            let gd = d[2] - (plane.slope.x * d[0] + plane.slope.y * d[1]);
            if g0 + ta * gd <= 0.0 {
                return Some(ta);
            }
            if gd < 0.0 {
                let t = -g0 / gd;
                if t <= tb {
                    return Some(t.max(ta));
                }
            }
            ta = tb;
        }
        None
    }
}

/// Pieces whose ray breakpoints fit on the stack.
const INLINE_PIECES: usize = 16;

fn corners(a: Vec2, b: Vec2) -> [Vec2; 4] {
    [a, Vec2::new(b.x, a.y), b, Vec2::new(a.x, b.y)]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp_world() -> Floor {
        // A ramp rising 0.25 per metre along +x from x = 2 to x = 4, then a platform at 0.5.
        Floor {
            base: 0.0,
            pieces: vec![
                FloorPiece {
                    min: Vec2::new(2.0, -1.0),
                    max: Vec2::new(4.0, 1.0),
                    z: 0.0,
                    slope: Vec2::new(0.25, 0.0),
                },
                FloorPiece {
                    min: Vec2::new(4.0, -1.0),
                    max: Vec2::new(6.0, 1.0),
                    z: 0.5,
                    slope: Vec2::default(),
                },
            ],
        }
    }

    #[test]
    fn heights_and_slopes() {
        let f = ramp_world();
        assert_eq!(f.height_at(Vec2::new(1.0, 0.0)), 0.0);
        assert_eq!(f.height_at(Vec2::new(3.0, 0.0)), 0.25);
        assert_eq!(f.height_at(Vec2::new(5.0, 0.0)), 0.5);
        assert_eq!(f.slope_at(Vec2::new(3.0, 0.5)), Vec2::new(0.25, 0.0));
        assert_eq!(f.height_span(), (0.0, 0.5));
    }

    #[test]
    fn the_range_over_a_cell_spans_an_edge() {
        let f = ramp_world();
        // Across the platform's side edge at y = 1: the platform and the base floor.
        assert_eq!(
            f.range_over(Vec2::new(4.5, 0.9), Vec2::new(4.6, 1.1)),
            (0.0, 0.5)
        );
        // On the ramp: the plane's extremes at the cell's corners.
        assert_eq!(
            f.range_over(Vec2::new(3.0, 0.0), Vec2::new(3.5, 0.5)),
            (0.25, 0.375)
        );
    }

    #[test]
    fn rays_meet_the_ramp_the_flat_floor_and_a_riser() {
        let f = ramp_world();
        // Straight down onto the base floor.
        assert_eq!(f.ray([1.0, 0.0, 2.0], [0.0, 0.0, -1.0], 10.0), Some(2.0));
        // Down a line z = 1 - 0.25 x: meets the ramp z = 0.25 (x - 2) at x = 3.
        let n = (1.0f64 + 0.0625).sqrt();
        let t = f
            .ray([0.0, 0.0, 1.0], [1.0 / n, 0.0, -0.25 / n], 10.0)
            .unwrap();
        assert!((t - 3.0 * n).abs() < 1e-12, "{t}");
        // Level at z = 0.25 from y = 3 towards the platform's side face at y = 1.
        assert_eq!(f.ray([5.0, 3.0, 0.25], [0.0, -1.0, 0.0], 10.0), Some(2.0));
        // Level above the platform: nothing.
        assert_eq!(f.ray([0.0, 0.0, 0.75], [1.0, 0.0, 0.0], 10.0), None);
        // Beyond the max range: nothing.
        assert_eq!(f.ray([1.0, 0.0, 2.0], [0.0, 0.0, -1.0], 1.5), None);
    }
}
