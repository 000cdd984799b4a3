//! The local ground estimate: how high the floor is under each point, so that a height
//! band follows a floor that is not flat and a sensor that tilts.
//!
//! The estimate is the lowest surface under every point of the cloud whose slope nowhere
//! exceeds [`GroundModel::max_slope`]. On a coarse grid of [`GroundModel::cell`] metres
//! each cell first takes the lowest point that falls in it; then every cell is lowered to
//! `min over cells n (lowest(n) + max_slope · d(c, n))`, with `d` the 8-neighbour chamfer
//! distance between cell centres (two raster passes). Where the floor is seen, a cell
//! holds the floor's height; where only a wall or a box is seen (the floor behind it is
//! occluded, or the cell is covered), the floor seen nearby, raised by at most the slope,
//! takes over, so the obstacle stays an obstacle. A ramp or a sloping hall floor gentler
//! than the slope is followed. A point's ground is the value of the cell it falls in.
//!
//! Measured on the shared 64-ring hall sequence (whose floor drops from z ≈ −1.7 m to
//! −2.3 m): see `docs/clouds.md`.

use crate::error::{Error, Result};

/// Parameters of the ground estimate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GroundModel {
    /// Side of a ground cell, metres.
    pub cell: f64,
    /// The steepest ground the estimate follows (rise over run): an obstacle rises faster.
    pub max_slope: f64,
    /// How far from the sensor (2-D, metres) the estimate is kept; points beyond take the
    /// ground of the nearest cell inside.
    pub radius: f64,
}

impl Default for GroundModel {
    /// 1 m cells, slopes up to 0.15 (8.5°, steeper than accessible ramps), 60 m around
    /// the sensor.
    fn default() -> Self {
        GroundModel {
            cell: 1.0,
            max_slope: 0.15,
            radius: 60.0,
        }
    }
}

impl GroundModel {
    /// Checks that the values are finite and positive (the slope may be zero: a flat
    /// floor at the lowest point seen).
    pub fn validate(&self) -> Result<()> {
        let ok = self.cell.is_finite()
            && self.cell >= 0.05
            && self.max_slope.is_finite()
            && self.max_slope >= 0.0
            && self.radius.is_finite()
            && self.radius > 0.0
            && self.radius / self.cell <= 4096.0;
        if ok {
            Ok(())
        } else {
            Err(Error::Config(format!(
                "ground model cell {} m, slope {}, radius {} m: needs a cell of at least 0.05 m, a finite slope >= 0 and a radius of at most 4096 cells",
                self.cell, self.max_slope, self.radius
            )))
        }
    }
}

/// The ground heights of one cloud on a square grid centred on the sensor.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundGrid {
    /// Cell index of the grid's first column and row.
    x0: i64,
    y0: i64,
    side: usize,
    cell: f64,
    /// Row-major heights; `f64::INFINITY` where no point constrains the ground at all
    /// (only when the cloud has no point in reach).
    heights: Vec<f64>,
}

impl GroundGrid {
    /// The ground under `points` (band-frame x, y, z), kept within `model.radius` of the
    /// sensor at `(sx, sy)`.
    pub fn build(model: &GroundModel, sx: f64, sy: f64, points: &[[f64; 3]]) -> GroundGrid {
        let cell = model.cell;
        let half = (model.radius / cell).ceil() as i64;
        let (cx, cy) = ((sx / cell).floor() as i64, (sy / cell).floor() as i64);
        let side = (2 * half + 1) as usize;
        let mut grid = GroundGrid {
            x0: cx - half,
            y0: cy - half,
            side,
            cell,
            heights: vec![f64::INFINITY; side * side],
        };
        for p in points {
            let i = grid.index(p[0], p[1]);
            if p[2] < grid.heights[i] {
                grid.heights[i] = p[2];
            }
        }
        let straight = model.max_slope * cell;
        let diagonal = straight * std::f64::consts::SQRT_2;
        let h = &mut grid.heights;
        let n = side;
        // Forward pass: neighbours above and to the left; backward: below and right.
        for y in 0..n {
            for x in 0..n {
                let mut v = h[y * n + x];
                if x > 0 {
                    v = v.min(h[y * n + x - 1] + straight);
                }
                if y > 0 {
                    v = v.min(h[(y - 1) * n + x] + straight);
                    if x > 0 {
                        v = v.min(h[(y - 1) * n + x - 1] + diagonal);
                    }
                    if x + 1 < n {
                        v = v.min(h[(y - 1) * n + x + 1] + diagonal);
                    }
                }
                h[y * n + x] = v;
            }
        }
        for y in (0..n).rev() {
            for x in (0..n).rev() {
                let mut v = h[y * n + x];
                if x + 1 < n {
                    v = v.min(h[y * n + x + 1] + straight);
                }
                if y + 1 < n {
                    v = v.min(h[(y + 1) * n + x] + straight);
                    if x + 1 < n {
                        v = v.min(h[(y + 1) * n + x + 1] + diagonal);
                    }
                    if x > 0 {
                        v = v.min(h[(y + 1) * n + x - 1] + diagonal);
                    }
                }
                h[y * n + x] = v;
            }
        }
        grid
    }

    /// The grid cell of `(x, y)`, clamped to the grid.
    fn index(&self, x: f64, y: f64) -> usize {
        let last = self.side as i64 - 1;
        let ix = ((x / self.cell).floor() as i64 - self.x0).clamp(0, last) as usize;
        let iy = ((y / self.cell).floor() as i64 - self.y0).clamp(0, last) as usize;
        iy * self.side + ix
    }

    /// The ground height under `(x, y)`; `None` when no point of the cloud constrains it.
    pub fn height_at(&self, x: f64, y: f64) -> Option<f64> {
        let h = self.heights[self.index(x, y)];
        h.is_finite().then_some(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> GroundModel {
        GroundModel {
            cell: 1.0,
            max_slope: 0.2,
            radius: 10.0,
        }
    }

    #[test]
    fn a_seen_floor_is_the_ground_and_an_occluded_one_is_inferred_within_the_slope() {
        // Floor at -1.7 everywhere in x < 3, a wall at x = 3.5 seen from 0.5 m up.
        let mut pts = vec![];
        for x in -5..3 {
            for y in -2..=2 {
                pts.push([x as f64 + 0.5, y as f64 + 0.5, -1.7]);
            }
        }
        for y in -2..=2 {
            pts.push([3.5, y as f64 + 0.5, 0.5]);
            pts.push([3.5, y as f64 + 0.5, 1.5]);
        }
        let g = GroundGrid::build(&model(), 0.0, 0.0, &pts);
        assert_eq!(g.height_at(0.5, 0.5), Some(-1.7));
        let wall = g.height_at(3.5, 0.5).unwrap();
        assert!((wall - (-1.7 + 0.2)).abs() < 1e-12, "{wall}");
        // Far from any point the inferred ground keeps rising by the slope.
        let far = g.height_at(9.5, 0.5).unwrap();
        assert!((far - (-1.7 + 0.2 * 7.0)).abs() < 1e-9, "{far}");
    }

    #[test]
    fn a_ramp_gentler_than_the_slope_is_followed() {
        let pts: Vec<[f64; 3]> = (-8..8)
            .flat_map(|x| (-8..8).map(move |y| [x as f64 + 0.5, y as f64 + 0.5, 0.1 * x as f64]))
            .collect();
        let g = GroundGrid::build(&model(), 0.0, 0.0, &pts);
        for x in -8..8 {
            let h = g.height_at(x as f64 + 0.5, 0.5).unwrap();
            assert!((h - 0.1 * x as f64).abs() < 1e-12, "x {x}: {h}");
        }
    }

    #[test]
    fn no_points_no_ground() {
        let g = GroundGrid::build(&model(), 0.0, 0.0, &[]);
        assert_eq!(g.height_at(1.0, 1.0), None);
    }
}
