//! `conegrid ros --costmap`: the live map's nav2 costmap and distance field, kept up to
//! date tile by tile ([`crate::distance::incremental`]) and published as nav2's
//! `Costmap2DPublisher` does:
//!
//! | topic | type | |
//! |---|---|---|
//! | `/costmap` | `nav_msgs/OccupancyGrid` | costs in nav2's 0–100 translation ([`occupancy_value`]) |
//! | `/costmap_raw` | `nav2_msgs/Costmap` | the raw costs, 0–255 |
//! | `/costmap_updates` | `map_msgs/OccupancyGridUpdate` | the tiles whose costs changed |
//! | `/distance_field` | `nav_msgs/OccupancyGrid` | distance as 0 (on an obstacle) to 100 (the cap or farther), −1 unknown: what RViz and Foxglove show as a map |
//!
//! All four with nav2's costmap QoS: reliable, transient local, keep last 1. The grids
//! cover what the node's `/map` covers (the rolling window with `--window`, which makes
//! this a rolling local costmap), with the same origin and row order.

use super::grid::{extent_of, GridFrame};
use super::msgs::{Header, OccupancyGrid, OccupancyGridUpdate, RosType, Transform3};
use crate::cell::{CellClass, Classify};
use crate::costmap::{cell_cost, occupancy_value, CostTable, InflationParams};
use crate::distance::incremental::TileDistance;
use crate::error::Result;
use crate::map::{CellRect, Raster, TileCoord, TileMap};
use crate::rosmsg::msgs::stamp_wire;
use serde::{Deserialize, Serialize};

/// `nav2_msgs/msg/CostmapMetaData`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CostmapMetaData {
    /// When the map was first made, ns since the epoch.
    #[serde(with = "stamp_wire")]
    pub map_load_time: i64,
    /// When the costs were last updated, ns since the epoch.
    #[serde(with = "stamp_wire")]
    pub update_time: i64,
    /// The layer the costs come from.
    pub layer: String,
    /// Metres per cell.
    pub resolution: f32,
    /// Cells along x.
    pub size_x: u32,
    /// Cells along y.
    pub size_y: u32,
    /// The lower-left corner of cell (0, 0) (`geometry_msgs/msg/Pose`).
    pub origin: Transform3,
}

/// `nav2_msgs/msg/Costmap`: costs 0–255, row 0 at the lowest y.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Costmap {
    /// Stamp and frame.
    pub header: Header,
    /// Extent and cell size.
    pub metadata: CostmapMetaData,
    /// The costs.
    pub data: Vec<u8>,
}

impl RosType for Costmap {
    const PACKAGE: &'static str = "nav2_msgs";
    const NAME: &'static str = "Costmap";
}

/// The live costmap: the distance field of the map's tiles and the costs made from it.
pub struct LiveCostmap {
    params: InflationParams,
    table: CostTable,
    classify: Classify,
    field: TileDistance,
}

/// What one publication sends.
#[derive(Clone, Debug, PartialEq)]
pub struct CostmapMessages {
    /// `/costmap`.
    pub grid: OccupancyGrid,
    /// `/costmap_raw`.
    pub raw: Costmap,
    /// `/distance_field`.
    pub distance: OccupancyGrid,
}

impl LiveCostmap {
    /// A costmap of cells `resolution` metres wide, classified by `classify`.
    pub fn new(
        params: InflationParams,
        resolution: f64,
        classify: Classify,
    ) -> Result<LiveCostmap> {
        let options = params.distance_options(resolution, None)?;
        Ok(LiveCostmap {
            table: CostTable::new(&params, resolution),
            params,
            classify,
            field: TileDistance::new(options, classify)?,
        })
    }

    /// Brings the distance field up to date after the map's `changed` tiles changed;
    /// returns the tiles whose distances (so possibly costs) changed.
    pub fn update(&mut self, map: &TileMap, changed: &[TileCoord]) -> Result<Vec<TileCoord>> {
        Ok(self.field.update(map, changed)?.changed)
    }

    /// The costs of `region` (a raster the map gave for that rectangle), raster order.
    fn costs(&self, region: &Raster) -> Vec<u8> {
        let field = self.field.to_field(extent_of(region));
        field
            .squared
            .iter()
            .zip(&region.cells)
            .map(|(&d2, &v)| {
                let unknown = self.classify.class(v) == CellClass::Unknown;
                cell_cost(&self.table, &self.params, d2, unknown)
            })
            .collect()
    }

    /// The whole grids of `raster` (what `/map` publishes).
    pub fn messages(&self, raster: &Raster, frame: &GridFrame) -> CostmapMessages {
        let costs = self.costs(raster);
        let extent = extent_of(raster);
        let info = frame.metadata(&extent);
        let header = Header {
            stamp: frame.stamp,
            frame_id: frame.frame_id.clone(),
        };
        let up = bottom_up(&costs, raster.width);
        let cap2 = i64::from(self.field.options().max_distance).pow(2);
        let field = self.field.to_field(extent);
        let distance: Vec<i8> = field
            .squared
            .iter()
            .zip(&raster.cells)
            .map(|(&d2, &v)| {
                if self.classify.class(v) == CellClass::Unknown {
                    -1
                } else {
                    // 0–100 by distance over the cap: a display scale, nothing decides on it.
                    ((f64::from(d2.max(0)) / cap2 as f64).sqrt() * 100.0).round() as i8
                }
            })
            .collect();
        CostmapMessages {
            grid: OccupancyGrid {
                header: header.clone(),
                info: info.clone(),
                data: up.iter().map(|&c| occupancy_value(c)).collect(),
            },
            raw: Costmap {
                header: header.clone(),
                metadata: CostmapMetaData {
                    map_load_time: info.map_load_time,
                    update_time: frame.stamp,
                    layer: "inflation_layer".into(),
                    resolution: info.resolution,
                    size_x: info.width,
                    size_y: info.height,
                    origin: info.origin,
                },
                data: up,
            },
            distance: OccupancyGrid {
                header,
                info,
                data: bottom_up(&distance, raster.width),
            },
        }
    }

    /// An update of `/costmap` for `region` (a tile read from the map) inside a grid that
    /// covers `published`; `None` outside it.
    pub fn region_update(
        &self,
        region: &Raster,
        published: &CellRect,
        frame: &GridFrame,
    ) -> Option<OccupancyGridUpdate> {
        let rect = extent_of(region);
        if published.intersect(&rect) != Some(rect) {
            return None;
        }
        let costs: Vec<i8> = self
            .costs(region)
            .iter()
            .map(|&c| occupancy_value(c))
            .collect();
        Some(OccupancyGridUpdate {
            header: Header {
                stamp: frame.stamp,
                frame_id: frame.frame_id.clone(),
            },
            x: rect.x - published.x,
            y: rect.y - published.y,
            width: rect.width,
            height: rect.height,
            data: bottom_up(&costs, region.width),
        })
    }
}

/// Raster rows (row 0 the largest y) in ROS order (row 0 the lowest).
fn bottom_up<T: Copy>(cells: &[T], width: usize) -> Vec<T> {
    cells
        .chunks_exact(width.max(1))
        .rev()
        .flatten()
        .copied()
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{cell_in_tile, TILE_SIDE};

    /// The published costs are the offline costmap's, in ROS row order, and an update of
    /// a changed tile turns the old grid into the new one.
    #[test]
    fn live_costs_are_the_offline_costmaps() {
        let mut map = TileMap::new();
        map.take_changed_tiles();
        let free = vec![-(1 << 20); crate::map::TILE_CELLS];
        for t in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            map.write_tile(t, &free);
        }
        let mut cells = free.clone();
        cells[cell_in_tile(20, 30)] = 1 << 20;
        map.write_tile((0, 0), &cells);
        let frame = GridFrame {
            frame_id: "map".into(),
            stamp: 1_000_000_000,
            resolution: 0.05,
        };
        let params = InflationParams::default();
        let mut live = LiveCostmap::new(params, 0.05, Classify::default()).unwrap();
        let changed = map.take_changed_tiles();
        live.update(&map, &changed).unwrap();
        let raster = map.to_raster();
        let sent = live.messages(&raster, &frame);
        let classes: Vec<CellClass> = raster
            .cells
            .iter()
            .map(|&v| Classify::default().class(v))
            .collect();
        let offline = crate::costmap::costmap_of_classes(
            &classes,
            raster.width,
            raster.height,
            0.05,
            (0.0, 0.0),
            &params,
            None,
        )
        .unwrap();
        assert_eq!(sent.raw.data, bottom_up(&offline.costs, raster.width));
        let side = TILE_SIDE as usize * 2;
        assert_eq!(sent.raw.data[30 * side + 20], crate::costmap::LETHAL);
        assert_eq!(sent.grid.data[30 * side + 20], 100);
        assert_eq!(sent.distance.data[30 * side + 20], 0);

        // An obstacle in the next tile: the update for that tile and its neighbours.
        let mut cells = free.clone();
        cells[cell_in_tile(70, 10)] = 1 << 20;
        map.write_tile((1, 0), &cells);
        let tiles = map.take_changed_tiles();
        let changed = live.update(&map, &tiles).unwrap();
        assert!(
            changed.contains(&(1, 0)) && changed.contains(&(0, 0)),
            "{changed:?}"
        );
        let mut grid = sent.grid.clone();
        let published = extent_of(&raster);
        for t in changed {
            let region = map.region(CellRect::of_tiles(t, t));
            let update = live.region_update(&region, &published, &frame).unwrap();
            assert!(super::super::grid::apply_update(&mut grid, &update));
        }
        assert_eq!(grid, live.messages(&map.to_raster(), &frame).grid);
    }
}
