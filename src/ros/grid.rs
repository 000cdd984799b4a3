//! Turning the tile map into the messages a ROS 2 map consumer expects: a whole
//! `nav_msgs/OccupancyGrid` when the extent changes or a period elapses, and
//! `map_msgs/OccupancyGridUpdate`s for the tiles that changed in between (what
//! slam_toolbox publishes and what RViz and nav2's static layer consume).
//!
//! The grid covers the observed tiles exactly as [`TileMap::to_raster`] does, so a
//! published grid and the `.pgm` written at exit have the same extent and origin. The
//! orders differ: an OccupancyGrid's row 0 is the LOWEST y, a [`Raster`]'s (map_server's
//! image order) the largest, so rows are flipped here.

use super::msgs::{Header, MapMetaData, OccupancyGrid, OccupancyGridUpdate, Pose, Time, Vector3};
use crate::fixed::UNKNOWN;
use crate::map::{Raster, TileCoord, TileMap, TILE_SIDE};
use crate::model::probability;

/// A cell as ROS writes occupancy: `-1` unknown, else `round(100·p)` in 0..=100.
pub fn ros_occupancy(value: i32) -> i8 {
    if value == UNKNOWN {
        -1
    } else {
        (100.0 * probability(value)).round() as i8
    }
}

/// Where a published grid lies: its lower-left cell and its size in cells.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Extent {
    pub origin_cell: (i32, i32),
    pub width: usize,
    pub height: usize,
}

impl Extent {
    pub fn of(raster: &Raster) -> Extent {
        Extent {
            origin_cell: raster.origin_cell,
            width: raster.width,
            height: raster.height,
        }
    }

    /// Whether tile `t` lies inside the extent.
    fn holds_tile(&self, t: TileCoord) -> bool {
        let (x, y) = (t.0 * TILE_SIDE, t.1 * TILE_SIDE);
        x >= self.origin_cell.0
            && y >= self.origin_cell.1
            && x + TILE_SIDE <= self.origin_cell.0 + self.width as i32
            && y + TILE_SIDE <= self.origin_cell.1 + self.height as i32
    }
}

/// The frame, stamp and cell size every message of one publication shares.
#[derive(Clone, Debug)]
pub struct GridFrame {
    pub frame_id: String,
    pub stamp: Time,
    pub resolution: f64,
}

impl GridFrame {
    fn header(&self) -> Header {
        Header {
            stamp: self.stamp,
            frame_id: self.frame_id.clone(),
        }
    }

    /// The metadata of a grid of `extent`: origin at its lower-left corner, no rotation.
    pub fn metadata(&self, extent: &Extent) -> MapMetaData {
        MapMetaData {
            map_load_time: self.stamp,
            resolution: self.resolution as f32,
            width: extent.width as u32,
            height: extent.height as u32,
            origin: Pose {
                translation: Vector3 {
                    x: f64::from(extent.origin_cell.0) * self.resolution,
                    y: f64::from(extent.origin_cell.1) * self.resolution,
                    z: 0.0,
                },
                ..Pose::default()
            },
        }
    }
}

/// The whole map as one grid.
pub fn occupancy_grid(raster: &Raster, frame: &GridFrame) -> OccupancyGrid {
    let extent = Extent::of(raster);
    let mut data = Vec::with_capacity(raster.cells.len());
    // Raster rows run from the top (largest y) down; the grid's from the bottom up.
    for row in raster.cells.chunks_exact(raster.width.max(1)).rev() {
        data.extend(row.iter().map(|&v| ros_occupancy(v)));
    }
    OccupancyGrid {
        header: frame.header(),
        info: frame.metadata(&extent),
        data,
    }
}

/// One update per changed tile that lies inside the last published grid (a tile outside it
/// changes the extent, which a whole grid answers). Tiles come sorted, so the messages are
/// the same whatever order the changes were found in.
pub fn tile_updates(
    map: &TileMap,
    changed: &[TileCoord],
    published: &Extent,
    frame: &GridFrame,
) -> Vec<OccupancyGridUpdate> {
    let mut tiles: Vec<TileCoord> = changed
        .iter()
        .copied()
        .filter(|t| published.holds_tile(*t))
        .collect();
    tiles.sort_unstable();
    tiles.dedup();
    let side = TILE_SIDE as usize;
    tiles
        .into_iter()
        .map(|t| {
            let (x0, y0) = (t.0 * TILE_SIDE, t.1 * TILE_SIDE);
            // Tile cells are row-major from the tile's lowest y: the grid's order already.
            let data = match map.slot(t) {
                Some(slot) => map.tiles()[slot]
                    .cells
                    .iter()
                    .map(|&v| ros_occupancy(v))
                    .collect(),
                None => vec![-1; side * side],
            };
            OccupancyGridUpdate {
                header: frame.header(),
                x: x0 - published.origin_cell.0,
                y: y0 - published.origin_cell.1,
                width: side as u32,
                height: side as u32,
                data,
            }
        })
        .collect()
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
    if x < 0 || y < 0 || x + w > gw || y + h > gh || update.data.len() as i64 != w * h {
        return false;
    }
    for r in 0..h {
        let dst = ((y + r) * gw + x) as usize;
        let src = (r * w) as usize;
        grid.data[dst..dst + w as usize].copy_from_slice(&update.data[src..src + w as usize]);
    }
    true
}

/// Tiles whose published occupancy differs between two maps (for callers that have no
/// change list from the mapper): every tile of `now` that is new or differs from `before`.
pub fn changed_tiles(before: &TileMap, now: &TileMap) -> Vec<TileCoord> {
    now.tiles()
        .iter()
        .filter(|t| match before.slot(t.coord) {
            Some(s) => before.tiles()[s].cells != t.cells,
            None => t.is_observed(),
        })
        .map(|t| t.coord)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::cell_in_tile;

    fn frame() -> GridFrame {
        GridFrame {
            frame_id: "map".into(),
            stamp: Time { sec: 5, nanosec: 7 },
            resolution: 0.05,
        }
    }

    #[test]
    fn occupancy_encoding() {
        assert_eq!(ros_occupancy(UNKNOWN), -1);
        assert_eq!(ros_occupancy(0), 50);
        assert_eq!(ros_occupancy(i32::MAX), 100);
        assert_eq!(ros_occupancy(i32::MIN + 1), 0);
    }

    /// Row 0 of the grid is the lowest y, and the origin is the lower-left corner.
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
        assert_eq!(grid.info.origin.translation.x, -64.0 * 0.05);
        assert_eq!(grid.info.origin.translation.y, 0.0);
        let at = |g: &OccupancyGrid, cx: i32, cy: i32| {
            let (gx, gy) = (cx + 64, cy);
            g.data[(gy * g.info.width as i32 + gx) as usize]
        };
        assert_eq!(at(&grid, -64, 70), ros_occupancy(occupied));
        assert_eq!(at(&grid, 3, 5), ros_occupancy(free));
        assert_eq!(grid.data.iter().filter(|&&v| v != -1).count(), 2);

        // A change in tile (0, 0) becomes an update that a consumer applies in place.
        let before = map.clone();
        let s = map.slot((0, 0)).unwrap();
        map.tiles_mut()[s].cells[cell_in_tile(10, 20)] = occupied;
        let changed = changed_tiles(&before, &map);
        assert_eq!(changed, vec![(0, 0)]);
        let updates = tile_updates(&map, &changed, &Extent::of(&raster), &frame());
        assert_eq!(updates.len(), 1);
        assert_eq!((updates[0].x, updates[0].y), (64, 0));
        let mut received = grid.clone();
        assert!(apply_update(&mut received, &updates[0]));
        assert_eq!(received, occupancy_grid(&map.to_raster(), &frame()));
        // A tile outside the published extent is left to the next whole grid.
        assert!(tile_updates(&map, &[(5, 5)], &Extent::of(&raster), &frame()).is_empty());
    }
}
