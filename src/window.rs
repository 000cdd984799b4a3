//! The rolling local map: only a window of whole tiles around the robot is kept, as in
//! nav2's rolling-window costmap, so the map stays small while the robot roams.
//!
//! The window is centred on the tile holding the robot's position (the scan's pose,
//! rounded as the quantizer rounds it) and reaches at least half the requested width and
//! height beyond that tile on each side. It moves in whole tiles, so no cell is ever
//! resampled: a tile that leaves is forgotten (its cells read unknown again, also when
//! it comes back), and the cells inside are exactly those of a map without a window.

use crate::error::{Error, Result};
use crate::map::{tile_of, CellRect, TileCoord, TILE_SIDE};
use crate::quantize::GridGeometry;
use crate::scan::Pose2;

/// The size of the rolling window.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub struct RollingWindow {
    /// Metres along x the window covers at least, centred on the robot.
    pub width_m: f64,
    /// Metres along y the window covers at least, centred on the robot.
    pub height_m: f64,
}

impl RollingWindow {
    /// A window of at least `width_m × height_m` metres.
    pub fn new(width_m: f64, height_m: f64) -> RollingWindow {
        RollingWindow { width_m, height_m }
    }

    /// Checks both sides are positive and finite.
    pub fn validate(&self) -> Result<()> {
        for (what, v) in [("width", self.width_m), ("height", self.height_m)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::Config(format!(
                    "the rolling window's {what} must be a positive number of metres, got {v}"
                )));
            }
        }
        Ok(())
    }

    /// The tiles the window keeps with the robot at `pose`.
    pub(crate) fn tiles_around(&self, grid: &GridGeometry, pose: &Pose2) -> Result<WindowTiles> {
        let (cx, cy) = grid.cell_of(pose.x, pose.y).ok_or_else(|| {
            Error::OutOfRange(format!(
                "robot position ({}, {}) m is outside the map's extent",
                pose.x, pose.y
            ))
        })?;
        let tile_m = grid.resolution() * TILE_SIDE as f64;
        let half = |m: f64| ((m / 2.0 / tile_m).ceil() as i32).max(1);
        let (hx, hy) = (half(self.width_m), half(self.height_m));
        let (tx, ty) = tile_of(cx, cy);
        Ok(WindowTiles {
            lo: (tx - hx, ty - hy),
            hi: (tx + hx, ty + hy),
        })
    }
}

/// The tiles a rolling window keeps: `lo..=hi`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct WindowTiles {
    lo: TileCoord,
    hi: TileCoord,
}

impl WindowTiles {
    pub(crate) fn contains(&self, t: TileCoord) -> bool {
        (self.lo.0..=self.hi.0).contains(&t.0) && (self.lo.1..=self.hi.1).contains(&t.1)
    }

    pub(crate) fn rect(&self) -> CellRect {
        CellRect::of_tiles(self.lo, self.hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_is_whole_tiles_around_the_robots_tile() {
        let grid = GridGeometry::new(0.05).unwrap();
        // 3.2 m tiles; 10 m wide: 2 tiles each side (6.4 m >= 5 m).
        let w = RollingWindow::new(10.0, 3.0);
        let t = w.tiles_around(&grid, &Pose2::new(0.1, -0.1, 0.0)).unwrap();
        assert_eq!(
            t,
            WindowTiles {
                lo: (-2, -2),
                hi: (2, 0)
            }
        );
        assert_eq!(
            t.rect(),
            CellRect {
                x: -128,
                y: -128,
                width: 320,
                height: 192
            }
        );
        assert!(t.contains((2, -2)) && !t.contains((3, 0)) && !t.contains((0, 1)));
        assert!(w
            .tiles_around(&grid, &Pose2::new(f64::NAN, 0.0, 0.0))
            .is_err());
        assert!(RollingWindow::new(0.0, 1.0).validate().is_err());
    }
}
