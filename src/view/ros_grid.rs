//! The map as a ROS 2 `nav_msgs/msg/OccupancyGrid` in CDR, with the message definition
//! Foxglove decodes it by (a `ros2msg` schema, as `ros2 bag` records it in MCAP). The
//! values are the live node's ([`crate::cell::ros_occupancy`]), rows from the lowest y.

use crate::map::Raster;
use byteorder::LittleEndian;
use foxglove::messages::Timestamp;
use serde::Serialize;

/// The schema name.
pub(super) const SCHEMA_NAME: &str = "nav_msgs/msg/OccupancyGrid";

/// The message definition with its dependencies, in `ros2msg` form.
pub(super) const SCHEMA_TEXT: &str = "\
std_msgs/Header header
MapMetaData info
int8[] data
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: nav_msgs/MapMetaData
builtin_interfaces/Time map_load_time
float32 resolution
uint32 width
uint32 height
geometry_msgs/Pose origin
================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
";

#[derive(Serialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

#[derive(Serialize)]
struct OccupancyGrid<'a> {
    stamp: Time,
    frame_id: &'a str,
    map_load_time: Time,
    resolution: f32,
    width: u32,
    height: u32,
    origin: [f64; 7],
    data: Vec<i8>,
}

/// The CDR bytes (little-endian, with the encapsulation header) of `raster` as an
/// OccupancyGrid in `frame_id`.
pub(super) fn encode(
    raster: &Raster,
    frame_id: &str,
    resolution: f64,
    stamp: Timestamp,
) -> Vec<u8> {
    let time = || Time {
        sec: stamp.sec() as i32,
        nanosec: stamp.nsec(),
    };
    let mut data = Vec::with_capacity(raster.cells.len());
    for row in raster.cells.chunks(raster.width.max(1)).rev() {
        data.extend(row.iter().map(|&v| crate::cell::ros_occupancy(v)));
    }
    let message = OccupancyGrid {
        stamp: time(),
        frame_id,
        map_load_time: time(),
        resolution: resolution as f32,
        width: raster.width as u32,
        height: raster.height as u32,
        origin: [
            f64::from(raster.origin_cell.0) * resolution,
            f64::from(raster.origin_cell.1) * resolution,
            0.0,
            0.0,
            0.0,
            0.0,
            1.0,
        ],
        data,
    };
    // CDR_LE encapsulation: the representation identifier 0x0001 and two option bytes.
    let mut bytes = vec![0x00, 0x01, 0x00, 0x00];
    bytes.extend(
        cdr_encoding::to_vec::<_, LittleEndian>(&message)
            .expect("plain fields always serialize to CDR"),
    );
    bytes
}
