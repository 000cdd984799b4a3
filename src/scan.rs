//! What a log delivers to the mapper: timestamped robot poses with the ranges one sensor
//! measured there. Readers in [`crate::io`] produce these; `crate::quantize` turns them
//! into integer beams.

/// A planar pose: position in metres, heading in radians (counter-clockwise from +x).
#[derive(Clone, Copy, Debug, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Pose2 {
    /// Metres along the frame's x axis.
    pub x: f64,
    /// Metres along the frame's y axis.
    pub y: f64,
    /// Heading in radians, counter-clockwise from +x.
    pub theta: f64,
}

impl Pose2 {
    /// The pose at `(x, y)` facing `theta`.
    pub const fn new(x: f64, y: f64, theta: f64) -> Self {
        Pose2 { x, y, theta }
    }

    /// `self ⊕ local`: the pose `local`, given in this pose's frame, in the outer frame.
    pub fn compose(&self, local: &Pose2) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2 {
            x: self.x + c * local.x - s * local.y,
            y: self.y + s * local.x + c * local.y,
            theta: self.theta + local.theta,
        }
    }
}

/// `b` in the frame of `a`: the motion `a⁻¹ ⊕ b` (so `a.compose(&between(a, b))` is `b`),
/// heading wrapped into (−π, π].
pub fn between(a: &Pose2, b: &Pose2) -> Pose2 {
    let (s, c) = a.theta.sin_cos();
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    Pose2::new(
        c * dx + s * dy,
        -s * dx + c * dy,
        wrap_angle(b.theta - a.theta),
    )
}

/// `a` wrapped into (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let w = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if w == -std::f64::consts::PI {
        std::f64::consts::PI
    } else {
        w
    }
}

/// Beam angles given by the log line itself (CARMEN FLASER / ROBOTLASER1, ROS LaserScan):
/// beam `i` points at `start + i * increment` radians relative to the sensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FanLayout {
    /// Angle of the first beam, radians from the sensor's heading.
    pub start: f64,
    /// Angle between neighbouring beams, radians (negative for clockwise scans).
    pub increment: f64,
}

/// One range reading of a sensor, as read from a log. `None` marks a beam the log did
/// not report at all (it is skipped, unlike a no-return, which clears free space).
pub type Reading = Option<f32>;

/// One scan: every beam one sensor measured from one pose.
#[derive(Clone, Debug, PartialEq)]
pub struct Scan {
    /// The pose of the robot base (or, for logs that give the laser pose directly, the
    /// sensor itself with a zero mount) in the map frame.
    pub pose: Pose2,
    /// Index of the sensor in the [`crate::sensor::Robot`] that took the scan.
    pub sensor: usize,
    /// Angles from the log line, overriding the sensor's own fan layout.
    pub layout: Option<FanLayout>,
    /// A maximum range from the log line (ROBOTLASER1, LaserScan): readings at or beyond it
    /// are no-returns, and clearing stops at the smaller of it and the sensor's max range.
    pub line_max_range: Option<f64>,
    /// One entry per beam.
    pub ranges: Vec<Reading>,
    /// When the scan was taken, in seconds (the log's timestamp, a message's header
    /// stamp); `None` where the log gives none. Used by evidence decay only.
    pub time: Option<f64>,
}
