//! The standard ROS 2 messages conegrid reads, decoded from CDR without their definitions.
//!
//! Bags usually carry no message definitions (rosbag2 before Iron stores none), so the
//! layouts of the few types a mapper needs are written out here, field by field, as in
//! `common_interfaces` (identical from Foxy to Jazzy):
//!
//! - `builtin_interfaces/msg/Time`: `int32 sec`, `uint32 nanosec`
//! - `std_msgs/msg/Header`: `Time stamp`, `string frame_id`
//! - `sensor_msgs/msg/LaserScan`: header, seven `float32` (angle_min, angle_max,
//!   angle_increment, time_increment, scan_time, range_min, range_max), `float32[] ranges`,
//!   `float32[] intensities`
//! - `sensor_msgs/msg/Range`: header, `uint8 radiation_type` (ULTRASOUND 0, INFRARED 1),
//!   `float32` field_of_view, min_range, max_range, range, and from Iron on `float32
//!   variance` (read when present, so both layouts decode)
//! - `nav_msgs/msg/Odometry`: header, `string child_frame_id`, `PoseWithCovariance`
//!   (Pose + `float64[36]`), `TwistWithCovariance` (Twist + `float64[36]`); fixed arrays
//!   carry no count, unlike the sequences above
//! - `tf2_msgs/msg/TFMessage`: `geometry_msgs/msg/TransformStamped[] transforms`, each a
//!   header, `string child_frame_id` and a Transform (`Vector3` + `Quaternion`)
//! - `sensor_msgs/msg/PointCloud2`: in [`super::cloud_msg`], with the reading of its
//!   points, whose layout each message describes
//!
//! Trailing fields a decoder does not need are left unread, so a newer message version
//! that appends fields still decodes. tests/fixtures/cdr holds messages serialized by an
//! independent implementation (rosbags) that tests/it/bag.rs decodes field by field.

use super::cdr::{CdrError, CdrReader};
use super::tf::Transform3;

/// The message types conegrid understands, by their ROS 2 names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum MsgKind {
    /// `sensor_msgs/msg/LaserScan`.
    LaserScan,
    /// `sensor_msgs/msg/Range`.
    Range,
    /// `nav_msgs/msg/Odometry`.
    Odometry,
    /// `tf2_msgs/msg/TFMessage`.
    TfMessage,
    /// `sensor_msgs/msg/PointCloud2`.
    PointCloud2,
}

impl MsgKind {
    /// Every kind, in a fixed order.
    pub const ALL: [MsgKind; 5] = [
        MsgKind::LaserScan,
        MsgKind::Range,
        MsgKind::Odometry,
        MsgKind::TfMessage,
        MsgKind::PointCloud2,
    ];

    /// The canonical ROS 2 type name.
    pub fn type_name(self) -> &'static str {
        match self {
            MsgKind::LaserScan => "sensor_msgs/msg/LaserScan",
            MsgKind::Range => "sensor_msgs/msg/Range",
            MsgKind::Odometry => "nav_msgs/msg/Odometry",
            MsgKind::TfMessage => "tf2_msgs/msg/TFMessage",
            MsgKind::PointCloud2 => "sensor_msgs/msg/PointCloud2",
        }
    }

    /// The kind of a type name as a bag stores it: `pkg/msg/Name`, or `pkg/Name` as in
    /// bags converted from ROS 1 and early ROS 2 tools.
    pub fn from_type_name(name: &str) -> Option<MsgKind> {
        let name = name.trim();
        MsgKind::ALL.into_iter().find(|k| {
            let full = k.type_name();
            name == full || name == full.replace("/msg/", "/")
        })
    }
}

/// `builtin_interfaces/msg/Time` as nanoseconds since the epoch.
fn time(r: &mut CdrReader<'_>) -> Result<i64, CdrError> {
    let sec = r.i32("header.stamp.sec")? as i64;
    let nanosec = r.u32("header.stamp.nanosec")? as i64;
    Ok(sec * 1_000_000_000 + nanosec)
}

/// `builtin_interfaces/msg/Time` on the wire (`int32 sec`, `uint32 nanosec`) for a stamp
/// kept as nanoseconds since the epoch: `#[serde(with = "stamp_wire")]`.
pub mod stamp_wire {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    struct Time {
        sec: i32,
        nanosec: u32,
    }

    /// Writes `nanos` as seconds (floored, so `nanosec` < 1e9 also before the epoch) and
    /// nanoseconds.
    pub fn serialize<S: Serializer>(nanos: &i64, s: S) -> Result<S::Ok, S::Error> {
        Time {
            sec: nanos.div_euclid(1_000_000_000) as i32,
            nanosec: nanos.rem_euclid(1_000_000_000) as u32,
        }
        .serialize(s)
    }

    /// Reads a `Time` as nanoseconds since the epoch.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<i64, D::Error> {
        let t = Time::deserialize(d)?;
        Ok(i64::from(t.sec) * 1_000_000_000 + i64::from(t.nanosec))
    }
}

/// `std_msgs/msg/Header`. Its serde form is the message's CDR layout, so the live node
/// publishes it as it is.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Header {
    /// Nanoseconds since the epoch (0 when the publisher did not stamp the message).
    #[serde(with = "stamp_wire")]
    pub stamp: i64,
    /// The frame the data is in (tf2 ignores a leading slash).
    pub frame_id: String,
}

pub(super) fn header(r: &mut CdrReader<'_>) -> Result<Header, CdrError> {
    Ok(Header {
        stamp: time(r)?,
        frame_id: r.string("header.frame_id")?,
    })
}

/// `sensor_msgs/msg/LaserScan`, without the fields mapping does not use.
#[derive(Clone, Debug, PartialEq)]
pub struct LaserScan {
    /// Stamp and frame of the scan.
    pub header: Header,
    /// Angle of the first beam, radians (counter-clockwise from x).
    pub angle_min: f32,
    /// Angle of the last beam.
    pub angle_max: f32,
    /// Angle between beams.
    pub angle_increment: f32,
    /// Seconds between beams (ROS: beam `i` at `stamp + i * time_increment`; negative
    /// where the index runs against the turn).
    pub time_increment: f32,
    /// Seconds between scans (a 360° lidar's sweep).
    pub scan_time: f32,
    /// Readings below this are not measurements (metres).
    pub range_min: f32,
    /// Readings at or beyond this are not measurements (metres).
    pub range_max: f32,
    /// One reading per beam, metres.
    pub ranges: Vec<f32>,
    /// The length of `intensities` (not read otherwise): 0, or that of `ranges`.
    pub intensity_count: usize,
}

/// Decodes a CDR-encoded `sensor_msgs/msg/LaserScan`.
pub fn laser_scan(bytes: &[u8]) -> Result<LaserScan, CdrError> {
    let mut r = CdrReader::new(bytes)?;
    let header = header(&mut r)?;
    let angle_min = r.f32("angle_min")?;
    let angle_max = r.f32("angle_max")?;
    let angle_increment = r.f32("angle_increment")?;
    let time_increment = r.f32("time_increment")?;
    let scan_time = r.f32("scan_time")?;
    let range_min = r.f32("range_min")?;
    let range_max = r.f32("range_max")?;
    let ranges = r.f32_sequence("ranges")?;
    // `intensities` follows; it is not needed, but its count is checked so a message cut
    // short after `ranges` is still noticed as truncated.
    let intensity_count = r.sequence_len("intensities", 4)?;
    Ok(LaserScan {
        header,
        angle_min,
        angle_max,
        angle_increment,
        time_increment,
        scan_time,
        range_min,
        range_max,
        ranges,
        intensity_count,
    })
}

/// `sensor_msgs/msg/Range`.
#[derive(Clone, Debug, PartialEq)]
pub struct Range {
    /// Stamp and frame of the sensor.
    pub header: Header,
    /// `ULTRASOUND` (0) or `INFRARED` (1); other values are passed through.
    pub radiation_type: u8,
    /// Full opening angle of the cone, radians.
    pub field_of_view: f32,
    /// Readings below this are not measurements (metres).
    pub min_range: f32,
    /// Readings beyond this are not measurements (metres).
    pub max_range: f32,
    /// The reading, metres; `+inf` nothing in range, `-inf` too close (REP 117).
    pub range: f32,
    /// The variance of `range`, in distributions from Iron on; `None` before.
    pub variance: Option<f32>,
}

/// `radiation_type` of a sonar.
pub const ULTRASOUND: u8 = 0;
/// `radiation_type` of an infrared sensor.
pub const INFRARED: u8 = 1;

/// Decodes a CDR-encoded `sensor_msgs/msg/Range` of either layout.
pub fn range(bytes: &[u8]) -> Result<Range, CdrError> {
    let mut r = CdrReader::new(bytes)?;
    let mut range = Range {
        header: header(&mut r)?,
        radiation_type: r.u8("radiation_type")?,
        field_of_view: r.f32("field_of_view")?,
        min_range: r.f32("min_range")?,
        max_range: r.f32("max_range")?,
        range: r.f32("range")?,
        variance: None,
    };
    // `range` ends 4-aligned, so anything left is the newer layout's `variance`.
    if r.remaining() >= 4 {
        range.variance = Some(r.f32("variance")?);
    }
    Ok(range)
}

/// `geometry_msgs/msg/Vector3` (or `Point`) followed by a `Quaternion`: the layout of both
/// `Transform` and `Pose`.
fn transform(r: &mut CdrReader<'_>) -> Result<Transform3, CdrError> {
    Ok(Transform3 {
        translation: [
            r.f64("translation.x")?,
            r.f64("translation.y")?,
            r.f64("translation.z")?,
        ],
        rotation: [
            r.f64("rotation.x")?,
            r.f64("rotation.y")?,
            r.f64("rotation.z")?,
            r.f64("rotation.w")?,
        ],
    })
}

/// `nav_msgs/msg/Odometry`: the pose of `child_frame_id` in `header.frame_id`.
#[derive(Clone, Debug, PartialEq)]
pub struct Odometry {
    /// Stamp and the frame the pose is in.
    pub header: Header,
    /// The frame whose pose this is.
    pub child_frame_id: String,
    /// The pose of `child_frame_id` in `header.frame_id`.
    pub pose: Transform3,
    /// Row-major 6x6 covariance of the pose (x, y, z, rotation about x, y, z).
    pub pose_covariance: [f64; 36],
    /// The twist in the child frame: linear x, y, z then angular x, y, z.
    pub twist: [f64; 6],
}

/// Decodes a CDR-encoded `nav_msgs/msg/Odometry`.
pub fn odometry(bytes: &[u8]) -> Result<Odometry, CdrError> {
    let mut r = CdrReader::new(bytes)?;
    let header = header(&mut r)?;
    let child_frame_id = r.string("child_frame_id")?;
    let pose = transform(&mut r)?;
    let mut pose_covariance = [0.0; 36];
    for v in &mut pose_covariance {
        *v = r.f64("pose.covariance")?;
    }
    let mut twist = [0.0; 6];
    for v in &mut twist {
        *v = r.f64("twist.twist")?;
    }
    // The twist's covariance is checked for presence only.
    r.skip_f64s(36, "twist.covariance")?;
    Ok(Odometry {
        header,
        child_frame_id,
        pose,
        pose_covariance,
        twist,
    })
}

/// One `geometry_msgs/msg/TransformStamped`: the pose of `child_frame_id` in
/// `header.frame_id`. Its serde form is the message's CDR layout.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// The frame whose pose this is.
    pub child_frame_id: String,
    /// The pose of `child_frame_id` in `header.frame_id`.
    pub transform: Transform3,
}

/// `tf2_msgs/msg/TFMessage`.
pub fn tf_message(bytes: &[u8]) -> Result<Vec<TransformStamped>, CdrError> {
    let mut r = CdrReader::new(bytes)?;
    // A TransformStamped is at least 8 (stamp) + 4 + 4 (two empty strings) + 56 bytes.
    let count = r.sequence_len("transforms", 72)?;
    let mut out = Vec::with_capacity(count);
    for _ in 0..count {
        let header = header(&mut r)?;
        let child_frame_id = r.string("child_frame_id")?;
        let transform = transform(&mut r)?;
        out.push(TransformStamped {
            header,
            child_frame_id,
            transform,
        });
    }
    Ok(out)
}

/// CDR writers for the tests: the inverse of the decoders above, little-endian.
#[cfg(test)]
pub(crate) mod encode {
    pub struct CdrWriter {
        pub buf: Vec<u8>,
    }

    impl Default for CdrWriter {
        /// An empty little-endian message: just the encapsulation header.
        fn default() -> Self {
            CdrWriter {
                buf: vec![0, 1, 0, 0],
            }
        }
    }

    impl CdrWriter {
        pub fn new() -> Self {
            Self::default()
        }
        fn align(&mut self, n: usize) {
            let body = (self.buf.len() - 4).next_multiple_of(n);
            self.buf.resize(4 + body, 0);
        }
        pub fn u8(&mut self, v: u8) -> &mut Self {
            self.buf.push(v);
            self
        }
        pub fn u32(&mut self, v: u32) -> &mut Self {
            self.align(4);
            self.buf.extend_from_slice(&v.to_le_bytes());
            self
        }
        pub fn i32(&mut self, v: i32) -> &mut Self {
            self.align(4);
            self.buf.extend_from_slice(&v.to_le_bytes());
            self
        }
        pub fn f32(&mut self, v: f32) -> &mut Self {
            self.align(4);
            self.buf.extend_from_slice(&v.to_le_bytes());
            self
        }
        pub fn f64(&mut self, v: f64) -> &mut Self {
            self.align(8);
            self.buf.extend_from_slice(&v.to_le_bytes());
            self
        }
        pub fn string(&mut self, s: &str) -> &mut Self {
            self.u32(s.len() as u32 + 1);
            self.buf.extend_from_slice(s.as_bytes());
            self.buf.push(0);
            self
        }
        pub fn header(&mut self, stamp_ns: i64, frame: &str) -> &mut Self {
            self.i32((stamp_ns / 1_000_000_000) as i32)
                .u32((stamp_ns % 1_000_000_000) as u32)
                .string(frame)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::encode::CdrWriter;
    use super::*;

    #[test]
    fn type_names_in_both_spellings() {
        assert_eq!(
            MsgKind::from_type_name("sensor_msgs/msg/LaserScan"),
            Some(MsgKind::LaserScan)
        );
        assert_eq!(
            MsgKind::from_type_name("tf2_msgs/TFMessage"),
            Some(MsgKind::TfMessage)
        );
        assert_eq!(MsgKind::from_type_name("sensor_msgs/msg/Image"), None);
    }

    #[test]
    fn laser_scan_round_trip_and_truncation() {
        let mut w = CdrWriter::new();
        w.header(1_500_000_001, "laser");
        for v in [-1.0f32, 1.0, 0.5, 0.0, 0.1, 0.2, 10.0] {
            w.f32(v);
        }
        w.u32(3).f32(1.0).f32(f32::INFINITY).f32(2.0).u32(0);
        let s = laser_scan(&w.buf).unwrap();
        assert_eq!(s.header.stamp, 1_500_000_001);
        assert_eq!(s.header.frame_id, "laser");
        assert_eq!(s.angle_increment, 0.5);
        assert_eq!(s.range_max, 10.0);
        assert_eq!(s.ranges, vec![1.0, f32::INFINITY, 2.0]);
        for cut in 0..w.buf.len() {
            assert!(laser_scan(&w.buf[..cut]).is_err(), "cut at {cut}");
        }
    }

    #[test]
    fn range_odometry_and_tf() {
        let mut w = CdrWriter::new();
        w.header(7, "sonar_0")
            .u8(ULTRASOUND)
            .f32(0.5)
            .f32(0.02)
            .f32(4.0)
            .f32(1.25);
        let r = range(&w.buf).unwrap();
        assert_eq!((r.radiation_type, r.range, r.max_range), (0, 1.25, 4.0));

        let mut w = CdrWriter::new();
        w.header(9, "odom").string("base_link");
        for v in [1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0] {
            w.f64(v);
        }
        for _ in 0..36 + 6 + 36 {
            w.f64(0.0);
        }
        let o = odometry(&w.buf).unwrap();
        assert_eq!(o.child_frame_id, "base_link");
        assert_eq!(o.pose.translation, [1.0, 2.0, 0.0]);

        let mut w = CdrWriter::new();
        w.u32(2);
        for child in ["a", "b"] {
            w.header(3, "root").string(child);
            for v in [0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0] {
                w.f64(v);
            }
        }
        let t = tf_message(&w.buf).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t[1].child_frame_id, "b");
        assert_eq!(t[1].transform.translation[0], 0.5);
        // A count larger than the message could hold is refused before allocating.
        let mut w = CdrWriter::new();
        w.u32(1 << 30);
        assert!(tf_message(&w.buf).is_err());
    }
}
