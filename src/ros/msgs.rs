//! The ROS 2 messages `conegrid ros` publishes, as serde structs laid out field by field
//! like their `.msg` definitions, so RustDDS's CDR serializer writes the bytes rmw
//! implementations do (plain XCDR1, fields in order, `T[]` as a `u32` count and the
//! elements, `T[N]` with no count, strings with their NUL).
//!
//! What the node receives has no struct here: every input arrives as CDR bytes
//! (`super::raw`) and is decoded by [`crate::rosmsg`], the bag reader's decoders, so a
//! scan arriving live and the same scan read from a bag go through one decoder and one
//! assembly and give the same bits. [`RosType`] names PointCloud2 by that module's type.
//!
//! Layouts (common_interfaces, Humble to Jazzy): see [`crate::rosmsg::msgs`] for the
//! inputs; the outputs are `nav_msgs/msg/OccupancyGrid` (header, `MapMetaData info`,
//! `int8[] data`), `nav_msgs/msg/MapMetaData` (`Time map_load_time`, `float32 resolution`,
//! `uint32 width`, `uint32 height`, `geometry_msgs/Pose origin`),
//! `map_msgs/msg/OccupancyGridUpdate` (header, `int32 x`, `int32 y`, `uint32 width`,
//! `uint32 height`, `int8[] data`) and `tf2_msgs/msg/TFMessage` (the map → odom
//! correction).

use crate::rosmsg::msgs::stamp_wire;
use serde::{Deserialize, Serialize};

pub use crate::rosmsg::msgs::{Header, TransformStamped};
pub use crate::transform::Transform3;

/// `tf2_msgs/msg/TFMessage`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    /// The transforms, each with its own stamp.
    pub transforms: Vec<TransformStamped>,
}

/// `nav_msgs/msg/MapMetaData`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapMetaData {
    /// When the map was made, ns since the epoch.
    #[serde(with = "stamp_wire")]
    pub map_load_time: i64,
    /// Metres per cell.
    pub resolution: f32,
    /// Cells along x.
    pub width: u32,
    /// Cells along y.
    pub height: u32,
    /// The lower-left corner of cell (0, 0) in the map frame (`geometry_msgs/msg/Pose`).
    pub origin: Transform3,
}

/// `nav_msgs/msg/OccupancyGrid`: `data` row-major from the cell at `info.origin`, row 0 at
/// the lowest y; `-1` unknown, else the occupancy probability in percent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OccupancyGrid {
    /// Stamp (the last scan mapped) and the map's frame.
    pub header: Header,
    /// Size, resolution and origin.
    pub info: MapMetaData,
    /// Row-major from the origin (row 0 is the lowest y): `-1` unknown, else 0–100.
    pub data: Vec<i8>,
}

/// `map_msgs/msg/OccupancyGridUpdate`: a rectangle of a published grid, `x`, `y` in cells
/// from the grid's origin, `data` in the grid's order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OccupancyGridUpdate {
    /// Stamp and the map's frame.
    pub header: Header,
    /// Column of the patch's first cell in the grid.
    pub x: i32,
    /// Row of the patch's first cell in the grid.
    pub y: i32,
    /// Cells across the patch.
    pub width: u32,
    /// Rows of the patch.
    pub height: u32,
    /// The patch's cells, row-major, as in the grid.
    pub data: Vec<i8>,
}

/// A message type's ROS 2 name, as `(package, type)`; its DDS name is
/// `package::msg::dds_::Type_`.
pub trait RosType {
    /// The package, e.g. `sensor_msgs`.
    const PACKAGE: &'static str;
    /// The type, e.g. `LaserScan`.
    const NAME: &'static str;
}

macro_rules! ros_type {
    ($t:ty, $pkg:literal, $name:literal) => {
        impl RosType for $t {
            const PACKAGE: &'static str = $pkg;
            const NAME: &'static str = $name;
        }
    };
}

ros_type!(TfMessage, "tf2_msgs", "TFMessage");
ros_type!(OccupancyGrid, "nav_msgs", "OccupancyGrid");
ros_type!(MapMetaData, "nav_msgs", "MapMetaData");
ros_type!(OccupancyGridUpdate, "map_msgs", "OccupancyGridUpdate");
// Received as CDR bytes and decoded by the bag reader ([`super::raw`]), so the type that
// names it is the bag reader's.
ros_type!(
    crate::rosmsg::cloud_msg::PointCloud2,
    "sensor_msgs",
    "PointCloud2"
);

/// The DDS type name rmw implementations register for `T`.
pub fn dds_type_name<T: RosType>() -> String {
    format!("{}::msg::dds_::{}_", T::PACKAGE, T::NAME)
}

/// `msg` as a DDS sample's or a bag's bytes: the 4-byte encapsulation header (plain CDR,
/// little-endian) and the body, written by RustDDS's serializer, the one the publishers use.
pub fn to_cdr<T: Serialize>(msg: &T) -> Result<Vec<u8>, String> {
    use ros2_client::dds::rustdds::serialization::to_writer_with_rep_id;
    use ros2_client::dds::rustdds::RepresentationIdentifier;
    let mut out = vec![0, 1, 0, 0];
    to_writer_with_rep_id(&mut out, msg, RepresentationIdentifier::CDR_LE)
        .map_err(|e| e.to_string())?;
    Ok(out)
}

/// The inverse of [`to_cdr`], for either byte order, with RustDDS's deserializer: what
/// the subscriptions decode.
pub fn from_cdr<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    use ros2_client::dds::rustdds::serialization::deserialize_from_cdr_with_rep_id;
    use ros2_client::dds::rustdds::RepresentationIdentifier;
    let encoding = match bytes {
        [0, 1, _, _, ..] => RepresentationIdentifier::CDR_LE,
        [0, 0, _, _, ..] => RepresentationIdentifier::CDR_BE,
        _ => return Err("not a plain CDR message (encapsulation 0x0000 or 0x0001)".into()),
    };
    deserialize_from_cdr_with_rep_id::<T>(&bytes[4..], encoding)
        .map(|(msg, _)| msg)
        .map_err(|e| e.to_string())
}
