//! The ROS 2 messages `conegrid ros` exchanges, as serde structs laid out field by field
//! like their `.msg` definitions, so RustDDS's CDR (de)serializer writes and reads the
//! bytes rmw implementations do (plain XCDR1, fields in order, `T[]` as a `u32` count and
//! the elements, `T[N]` with no count, strings with their NUL).
//!
//! Subscribed messages are turned into the decoded forms of [`crate::rosmsg::msgs`], the
//! ones the bag reader produces from CDR bytes, so a scan arriving live and the same scan
//! read from a bag go through the same assembly and give the same bits.
//! `sensor_msgs/msg/PointCloud2` has no struct here: the node receives its CDR bytes
//! (`super::raw`) and the bag reader's [`crate::rosmsg::cloud_msg`] decodes them, so
//! [`RosType`] names it by that module's type.
//!
//! Layouts (common_interfaces, Humble to Jazzy): see [`crate::rosmsg::msgs`] for the
//! inputs; the outputs are `nav_msgs/msg/OccupancyGrid` (header, `MapMetaData info`,
//! `int8[] data`), `nav_msgs/msg/MapMetaData` (`Time map_load_time`, `float32 resolution`,
//! `uint32 width`, `uint32 height`, `geometry_msgs/Pose origin`) and
//! `map_msgs/msg/OccupancyGridUpdate` (header, `int32 x`, `int32 y`, `uint32 width`,
//! `uint32 height`, `int8[] data`).

use crate::rosmsg::msgs as decoded;
use crate::rosmsg::tf::Transform3;
use serde::de::{self, SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt;

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds since the epoch.
    pub sec: i32,
    /// Nanoseconds past `sec`.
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
    /// When the data was taken.
    pub stamp: Time,
    /// The frame the data is given in.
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
    /// Stamp of the first beam and the scanner's frame.
    pub header: Header,
    /// Angle of the first beam, radians.
    pub angle_min: f32,
    /// Angle of the last beam, radians.
    pub angle_max: f32,
    /// Angle between beams, radians.
    pub angle_increment: f32,
    /// Seconds between beams.
    pub time_increment: f32,
    /// Seconds between scans.
    pub scan_time: f32,
    /// Shortest valid range, metres.
    pub range_min: f32,
    /// Longest valid range, metres.
    pub range_max: f32,
    /// One range per beam, metres.
    pub ranges: Vec<f32>,
    /// One intensity per beam, or none.
    pub intensities: Vec<f32>,
}

impl LaserScan {
    /// The form the bag reader decodes, for the scan assembler.
    pub fn decoded(&self) -> decoded::LaserScan {
        decoded::LaserScan {
            header: self.header.decoded(),
            angle_min: self.angle_min,
            angle_max: self.angle_max,
            angle_increment: self.angle_increment,
            time_increment: self.time_increment,
            scan_time: self.scan_time,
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
    /// Stamp and the sensor's frame (its axis is x).
    pub header: Header,
    /// 0 ultrasound, 1 infrared.
    pub radiation_type: u8,
    /// Full opening angle of the cone, radians.
    pub field_of_view: f32,
    /// Shortest valid range, metres.
    pub min_range: f32,
    /// Longest valid range, metres.
    pub max_range: f32,
    /// The reading, metres (`+inf`: nothing in range, `-inf`: too close).
    pub range: f32,
}

impl Range {
    /// The form the bag reader decodes, for the scan assembler.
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
    /// x component.
    pub x: f64,
    /// y component.
    pub y: f64,
    /// z component.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x of the vector part.
    pub x: f64,
    /// y of the vector part.
    pub y: f64,
    /// z of the vector part.
    pub z: f64,
    /// The scalar part.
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
    /// Where the child frame's origin is, metres.
    pub translation: Vector3,
    /// The child frame's orientation.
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

    /// The wire form of `t`, the inverse of the decoding the bag reader uses.
    pub fn encoded(t: &Transform3) -> Transform {
        let ([x, y, z], [qx, qy, qz, qw]) = (t.translation, t.rotation);
        Transform {
            translation: Vector3 { x, y, z },
            rotation: Quaternion {
                x: qx,
                y: qy,
                z: qz,
                w: qw,
            },
        }
    }
}

/// `geometry_msgs/msg/Pose`: the same bytes as a [`Transform`].
pub type Pose = Transform;

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Stamp and the parent frame.
    pub header: Header,
    /// The frame this transform places.
    pub child_frame_id: String,
    /// The child frame in the parent frame.
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    /// The transforms, each with its own stamp.
    pub transforms: Vec<TransformStamped>,
}

impl TfMessage {
    /// The form the bag reader decodes, for the scan assembler.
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
    /// The pose.
    pub pose: Pose,
    /// Row-major 6×6 covariance of (x, y, z, roll, pitch, yaw).
    pub covariance: Covariance,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Linear velocity, m/s.
    pub linear: Vector3,
    /// Angular velocity, rad/s.
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// The velocity.
    pub twist: Twist,
    /// Row-major 6×6 covariance of the velocity.
    pub covariance: Covariance,
}

/// `nav_msgs/msg/Odometry`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the frame of the pose (e.g. `odom`).
    pub header: Header,
    /// The frame the pose places (e.g. `base_link`).
    pub child_frame_id: String,
    /// The child frame in the header's frame.
    pub pose: PoseWithCovariance,
    /// The velocity, in the child frame.
    pub twist: TwistWithCovariance,
}

impl Odometry {
    /// The form the bag reader decodes, for the scan assembler.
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
    /// When the map was made.
    pub map_load_time: Time,
    /// Metres per cell.
    pub resolution: f32,
    /// Cells along x.
    pub width: u32,
    /// Cells along y.
    pub height: u32,
    /// The lower-left corner of cell (0, 0) in the map frame.
    pub origin: Pose,
}

/// `nav_msgs/msg/OccupancyGrid`: `data` row-major from the cell at `info.origin`, row 0 at
/// the lowest y; `-1` unknown, else the occupancy probability in percent.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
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
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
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

ros_type!(LaserScan, "sensor_msgs", "LaserScan");
ros_type!(Range, "sensor_msgs", "Range");
ros_type!(TfMessage, "tf2_msgs", "TFMessage");
ros_type!(Odometry, "nav_msgs", "Odometry");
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
