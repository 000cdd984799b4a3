//! Turning regions of the map into the messages a ROS 2 map consumer expects: a whole
//! `nav_msgs/OccupancyGrid`, and `map_msgs/OccupancyGridUpdate`s for the tiles that
//! changed since (what slam_toolbox publishes and what RViz and nav2's static layer
//! consume).
//!
//! The node publishes the observed tiles (as [`crate::map::TileMap::to_raster`] covers
//! them, so a grid and the `.pgm` written at exit share extent and origin), or the rolling
//! window. The row orders differ: an OccupancyGrid's row 0 is the LOWEST y, a [`Raster`]'s
//! (map_server's image order) the largest, so rows are flipped here.

use super::msgs::{Header, MapMetaData, OccupancyGrid, OccupancyGridUpdate, Transform3};
use crate::cell::ros_occupancy;
use crate::map::{CellRect, Raster};

/// Where a raster lies, as a rectangle of cells.
pub fn extent_of(raster: &Raster) -> CellRect {
    CellRect {
        x: raster.origin_cell.0,
        y: raster.origin_cell.1,
        width: raster.width as u32,
        height: raster.height as u32,
    }
}

/// The frame, stamp and cell size every message of one publication shares.
#[derive(Clone, Debug)]
pub struct GridFrame {
    /// The fixed frame the map is in.
    pub frame_id: String,
    /// The stamp of the last scan mapped, ns since the epoch.
    pub stamp: i64,
    /// Metres per cell.
    pub resolution: f64,
}

impl GridFrame {
    fn header(&self) -> Header {
        Header {
            stamp: self.stamp,
            frame_id: self.frame_id.clone(),
        }
    }

    /// The metadata of a grid covering `extent`: origin at its lower-left corner, no
    /// rotation.
    pub fn metadata(&self, extent: &CellRect) -> MapMetaData {
        MapMetaData {
            map_load_time: self.stamp,
            resolution: self.resolution as f32,
            width: extent.width,
            height: extent.height,
            origin: Transform3 {
                translation: [
                    f64::from(extent.x) * self.resolution,
                    f64::from(extent.y) * self.resolution,
                    0.0,
                ],
                ..Transform3::IDENTITY
            },
        }
    }
}

/// A raster's cells in ROS order: row 0 at the lowest y (a raster's row 0 is the largest).
fn bottom_up(raster: &Raster) -> Vec<i8> {
    let mut data = Vec::with_capacity(raster.cells.len());
    for row in raster.cells.chunks_exact(raster.width.max(1)).rev() {
        data.extend(row.iter().map(|&v| ros_occupancy(v)));
    }
    data
}

/// A raster as one whole grid.
pub fn occupancy_grid(raster: &Raster, frame: &GridFrame) -> OccupancyGrid {
    OccupancyGrid {
        header: frame.header(),
        info: frame.metadata(&extent_of(raster)),
        data: bottom_up(raster),
    }
}

/// An update carrying `region` (a raster read from the map) into a published grid
/// covering `published`; `None` when the region does not lie wholly inside it (a change
/// outside the grid changes the extent, which a whole grid answers).
pub fn region_update(
    region: &Raster,
    published: &CellRect,
    frame: &GridFrame,
) -> Option<OccupancyGridUpdate> {
    let rect = extent_of(region);
    if published.intersect(&rect) != Some(rect) {
        return None;
    }
    Some(OccupancyGridUpdate {
        header: frame.header(),
        x: rect.x - published.x,
        y: rect.y - published.y,
        width: rect.width,
        height: rect.height,
        data: bottom_up(region),
    })
}

/// Applies an update to a received grid, as a map consumer does; `false` when it does not
/// fit inside the grid.
pub fn apply_update(grid: &mut OccupancyGrid, update: &OccupancyGridUpdate) -> bool {
    let (gw, gh) = (grid.info.width as i64, grid.info.height as i64);
    let (x, y, w, h) = (
        update.x as i64,
        update.y as i64,
        update.width as i64,
        update.height as i64,
    );
    if x < 0
        || y < 0
        || x + w > gw
        || y + h > gh
        || update.data.len() as i64 != w * h
        || grid.data.len() as i64 != gw * gh
    {
        return false;
    }
    for r in 0..h {
        let dst = ((y + r) * gw + x) as usize;
        let src = (r * w) as usize;
        grid.data[dst..dst + w as usize].copy_from_slice(&update.data[src..src + w as usize]);
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{cell_in_tile, TileMap};

    fn frame() -> GridFrame {
        GridFrame {
            frame_id: "map".into(),
            stamp: 5_000_000_007,
            resolution: 0.05,
        }
    }

    /// Row 0 of the grid is the lowest y, the origin its lower-left corner, and an update
    /// lands where its cells are.
    #[test]
    fn grid_rows_start_at_the_lowest_y_and_updates_land_where_the_cells_are() {
        let mut map = TileMap::new();
        // One occupied cell at (-64, 70) (tile (-1, 1)) and one free cell at (3, 5).
        let occupied = 1 << 20;
        let free = -(1 << 20);
        let s = map.slot_or_insert((-1, 1));
        map.tiles_mut()[s].cells[cell_in_tile(-64, 70)] = occupied;
        let s = map.slot_or_insert((0, 0));
        map.tiles_mut()[s].cells[cell_in_tile(3, 5)] = free;
        let raster = map.to_raster();
        let grid = occupancy_grid(&raster, &frame());
        assert_eq!((grid.info.width, grid.info.height), (128, 128));
        assert_eq!(grid.info.origin.translation[0], -64.0 * 0.05);
        assert_eq!(grid.info.origin.translation[1], 0.0);
        let at = |g: &OccupancyGrid, cx: i32, cy: i32| {
            let (gx, gy) = (cx + 64, cy);
            g.data[(gy * g.info.width as i32 + gx) as usize]
        };
        assert_eq!(at(&grid, -64, 70), ros_occupancy(occupied));
        assert_eq!(at(&grid, 3, 5), ros_occupancy(free));
        assert_eq!(grid.data.iter().filter(|&&v| v != -1).count(), 2);

        let s = map.slot((0, 0)).unwrap();
        map.tiles_mut()[s].cells[cell_in_tile(10, 20)] = occupied;
        let tile = map.region(CellRect::of_tiles((0, 0), (0, 0)));
        let update = region_update(&tile, &extent_of(&raster), &frame()).unwrap();
        assert_eq!((update.x, update.y), (64, 0));
        let mut received = grid.clone();
        assert!(apply_update(&mut received, &update));
        assert_eq!(received, occupancy_grid(&map.to_raster(), &frame()));
        // A region outside the published grid is left to the next whole grid.
        let outside = map.region(CellRect::of_tiles((5, 5), (5, 5)));
        assert!(region_update(&outside, &extent_of(&raster), &frame()).is_none());
    }
}
