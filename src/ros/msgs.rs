//! The ROS 2 messages `conegrid ros` exchanges, as serde structs laid out field by field
//! like their `.msg` definitions, so RustDDS's CDR (de)serializer writes and reads the
//! bytes rmw implementations do (plain XCDR1, fields in order, `T[]` as a `u32` count and
//! the elements, `T[N]` with no count, strings with their NUL).
//!
//! Subscribed messages are turned into the decoded forms of [`crate::io::bag::msgs`], the
//! ones the bag reader produces from CDR bytes, so a scan arriving live and the same scan
//! read from a bag go through the same assembly and give the same bits.
//!
//! Layouts (common_interfaces, Humble to Jazzy): see [`crate::io::bag::msgs`] for the
//! inputs; the outputs are `nav_msgs/msg/OccupancyGrid` (header, `MapMetaData info`,
//! `int8[] data`), `nav_msgs/msg/MapMetaData` (`Time map_load_time`, `float32 resolution`,
//! `uint32 width`, `uint32 height`, `geometry_msgs/Pose origin`) and
//! `map_msgs/msg/OccupancyGridUpdate` (header, `int32 x`, `int32 y`, `uint32 width`,
//! `uint32 height`, `int8[] data`).

use crate::io::bag::msgs as decoded;
use crate::io::bag::tf::Transform3;
use serde::de::{self, SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt;

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch, as the bag reader counts them.
    pub fn nanos(&self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }

    /// The stamp of `nanos` ns since the epoch (floor seconds, so `nanosec` < 1e9 also for
    /// stamps before the epoch).
    pub fn from_nanos(nanos: i64) -> Time {
        Time {
            sec: nanos.div_euclid(1_000_000_000) as i32,
            nanosec: nanos.rem_euclid(1_000_000_000) as u32,
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    fn decoded(&self) -> decoded::Header {
        decoded::Header {
            stamp: self.stamp.nanos(),
            frame_id: self.frame_id.clone(),
        }
    }
}

/// `sensor_msgs/msg/LaserScan`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    pub header: Header,
    pub angle_min: f32,
    pub angle_max: f32,
    pub angle_increment: f32,
    pub time_increment: f32,
    pub scan_time: f32,
    pub range_min: f32,
    pub range_max: f32,
    pub ranges: Vec<f32>,
    pub intensities: Vec<f32>,
}

impl LaserScan {
    pub fn decoded(&self) -> decoded::LaserScan {
        decoded::LaserScan {
            header: self.header.decoded(),
            angle_min: self.angle_min,
            angle_max: self.angle_max,
            angle_increment: self.angle_increment,
            range_min: self.range_min,
            range_max: self.range_max,
            ranges: self.ranges.clone(),
            intensity_count: self.intensities.len(),
        }
    }
}

/// `sensor_msgs/msg/Range` as far as Jazzy defines it; a newer distro's trailing
/// `variance` is left unread (the CDR deserializer stops at the last field it is asked
/// for).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Range {
    pub header: Header,
    pub radiation_type: u8,
    pub field_of_view: f32,
    pub min_range: f32,
    pub max_range: f32,
    pub range: f32,
}

impl Range {
    pub fn decoded(&self) -> decoded::Range {
        decoded::Range {
            header: self.header.decoded(),
            radiation_type: self.radiation_type,
            field_of_view: self.field_of_view,
            min_range: self.min_range,
            max_range: self.max_range,
            range: self.range,
            variance: None,
        }
    }
}

/// `geometry_msgs/msg/Vector3` (and `Point`, which has the same layout).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/msg/Transform` (and `Pose`: a point and a quaternion).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

impl Transform {
    fn decoded(&self) -> Transform3 {
        let (t, r) = (self.translation, self.rotation);
        Transform3 {
            translation: [t.x, t.y, t.z],
            rotation: [r.x, r.y, r.z, r.w],
        }
    }
}

/// `geometry_msgs/msg/Pose`: the same bytes as a [`Transform`].
pub type Pose = Transform;

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

impl TfMessage {
    pub fn decoded(&self) -> Vec<decoded::TransformStamped> {
        self.transforms
            .iter()
            .map(|t| decoded::TransformStamped {
                header: t.header.decoded(),
                child_frame_id: t.child_frame_id.clone(),
                transform: t.transform.decoded(),
            })
            .collect()
    }
}

/// A `float64[36]` covariance: a fixed array, so no count on the wire. serde's own array
/// impls stop at 32 elements, hence this type.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Covariance(pub [f64; 36]);

impl Default for Covariance {
    fn default() -> Self {
        Covariance([0.0; 36])
    }
}

impl Serialize for Covariance {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(36)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Covariance {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Elements;
        impl<'de> Visitor<'de> for Elements {
            type Value = Covariance;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("36 float64")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Covariance, A::Error> {
                let mut out = [0.0; 36];
                for (i, v) in out.iter_mut().enumerate() {
                    *v = seq
                        .next_element()?
                        .ok_or_else(|| de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance(out))
            }
        }
        d.deserialize_tuple(36, Elements)
    }
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: Covariance,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    pub covariance: Covariance,
}

/// `nav_msgs/msg/Odometry`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

impl Odometry {
    pub fn decoded(&self) -> decoded::Odometry {
        decoded::Odometry {
            header: self.header.decoded(),
            child_frame_id: self.child_frame_id.clone(),
            pose: self.pose.pose.decoded(),
            pose_covariance: self.pose.covariance.0,
            twist: {
                let (l, a) = (self.twist.twist.linear, self.twist.twist.angular);
                [l.x, l.y, l.z, a.x, a.y, a.z]
            },
        }
    }
}

/// `nav_msgs/msg/MapMetaData`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MapMetaData {
    pub map_load_time: Time,
    pub resolution: f32,
    pub width: u32,
    pub height: u32,
    pub origin: Pose,
}

/// `nav_msgs/msg/OccupancyGrid`: `data` row-major from the cell at `info.origin`, row 0 at
/// the lowest y; `-1` unknown, else the occupancy probability in percent.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OccupancyGrid {
    pub header: Header,
    pub info: MapMetaData,
    pub data: Vec<i8>,
}

/// `map_msgs/msg/OccupancyGridUpdate`: a rectangle of a published grid, `x`, `y` in cells
/// from the grid's origin, `data` in the grid's order.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OccupancyGridUpdate {
    pub header: Header,
    pub x: i32,
    pub y: i32,
    pub width: u32,
    pub height: u32,
    pub data: Vec<i8>,
}

/// A message type's ROS 2 name, as `(package, type)`; its DDS name is
/// `package::msg::dds_::Type_`.
pub trait RosType {
    const PACKAGE: &'static str;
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

ros_type!(LaserScan, "sensor_msgs", "LaserScan");
ros_type!(Range, "sensor_msgs", "Range");
ros_type!(TfMessage, "tf2_msgs", "TFMessage");
ros_type!(Odometry, "nav_msgs", "Odometry");
ros_type!(OccupancyGrid, "nav_msgs", "OccupancyGrid");
ros_type!(MapMetaData, "nav_msgs", "MapMetaData");
ros_type!(OccupancyGridUpdate, "map_msgs", "OccupancyGridUpdate");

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
