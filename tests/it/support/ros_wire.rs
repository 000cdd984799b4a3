//! The sensor messages the DDS tests publish to the node, as serde structs laid out field
//! by field like their `.msg` definitions, so RustDDS's CDR serializer writes the bytes an
//! rmw implementation does. The node itself decodes what it receives with
//! `conegrid::rosmsg` (the bag reader's decoders): these are the test peer's own,
//! independent encoding of the same layouts.
#![allow(dead_code)]

use conegrid::ros::msgs::{Header, Pose, RosType, Vector3};
use serde::de::{self, SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt;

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

impl RosType for LaserScan {
    const PACKAGE: &'static str = "sensor_msgs";
    const NAME: &'static str = "LaserScan";
}

impl RosType for Range {
    const PACKAGE: &'static str = "sensor_msgs";
    const NAME: &'static str = "Range";
}

impl RosType for Odometry {
    const PACKAGE: &'static str = "nav_msgs";
    const NAME: &'static str = "Odometry";
}
