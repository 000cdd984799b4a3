//! When a LaserScan's beams were measured, and the sweep deskewed.
//!
//! A LaserScan is a sweep, not a snapshot: a 360° lidar at 7.4 Hz takes 0.13 s for one,
//! and a robot turning at 55°/s turns 7° meanwhile. ROS says (`sensor_msgs/LaserScan`)
//! that the header stamp is the time of the first beam and that beam `i` comes
//! `i * time_increment` later; laser_geometry's `transformLaserScanToPointCloud` uses
//! that to re-project every beam with the tf at its own time. Drivers differ: the RPLIDAR
//! driver stamps the *end* of the sweep (its scans arrive 2.5 ms after their stamps), and
//! publishes its beams counter-clockwise with a positive `time_increment` although the
//! lidar turns clockwise, so the beam index runs against time.
//!
//! What lives here, so the bag reader and a live node share it through the assembler:
//!
//! - [`ScanStamp`]: which end of the sweep the stamp marks. The scan's pose is the
//!   sensor's at the sweep's *start* (its reference time): the stamp with `Start`,
//!   `scan_time` before it with `End`.
//! - [`Sweep`]: the beams' times. The sign of the time increment says which beam was
//!   measured first: beam 0 for a positive one, the last beam for a negative one; the
//!   first one measured is at the sweep's start, the next `|time_increment|` later.
//!   (laser_geometry instead puts beam 0 at the stamp whatever the sign, so for a
//!   negative increment its stamp is the sweep's end: `End` here.)
//! - [`deskew`]: every reading's end point re-projected from the sensor's pose at its
//!   own time into the frame of the reference pose, and put on the beam of the same fan
//!   nearest its direction there (the nearer reading wins where two meet). This is float
//!   work on the host before the one quantization of the mapper; it moves each end point
//!   to within half a beam increment of where it was measured. The free-space ray of a
//!   deskewed beam starts at the reference pose, not where the sensor was at the beam's
//!   time (a few centimetres apart at walking speed).

use crate::scan::{between, wrap_angle, FanLayout, Pose2, Reading};

/// The longest sweep accepted, seconds (`scan_time`, or `|time_increment|` times the
/// beams but one): a scan claiming more has timing the reader does not trust.
pub const MAX_SWEEP: f64 = 1.0;

/// Which end of a LaserScan's sweep its header stamp marks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ScanStamp {
    /// The first beam measured (the ROS convention).
    #[default]
    Start,
    /// The last beam measured: the sweep started `scan_time` before the stamp (the
    /// RPLIDAR driver).
    End,
}

/// The timing of one sweep.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sweep {
    /// When the sweep started, ns: the scan's reference time, where its pose is taken.
    pub start: i64,
    /// Seconds between beams, signed as [`Sweep::of`] was given it; 0 when not deskewing.
    pub step: f64,
    /// Beams in the scan.
    pub beams: usize,
}

impl Sweep {
    /// The sweep of a scan of `beams` beams stamped `stamp` (ns), with the message's
    /// `scan_time` (read for [`ScanStamp::End`] only) and `time_increment` (read when
    /// `deskew` only). `None` when what is read is not finite, is negative (`scan_time`),
    /// or makes the sweep longer than [`MAX_SWEEP`].
    pub fn of(
        stamp: i64,
        scan_time: f64,
        time_increment: f64,
        beams: usize,
        kind: ScanStamp,
        deskew: bool,
    ) -> Option<Sweep> {
        let start = match kind {
            ScanStamp::Start => stamp,
            ScanStamp::End => {
                if !(scan_time.is_finite() && (0.0..=MAX_SWEEP).contains(&scan_time)) {
                    return None;
                }
                stamp.checked_sub((scan_time * 1e9).round() as i64)?
            }
        };
        let step = if deskew {
            let span = time_increment.abs() * beams.saturating_sub(1) as f64;
            if !(time_increment.is_finite() && span <= MAX_SWEEP) {
                return None;
            }
            time_increment
        } else {
            0.0
        };
        Some(Sweep { start, step, beams })
    }

    /// ns after [`start`](Self::start) that beam `i` was measured.
    pub fn beam_offset(&self, i: usize) -> i64 {
        let k = if self.step >= 0.0 {
            i
        } else {
            self.beams.saturating_sub(1 + i)
        };
        (k as f64 * self.step.abs() * 1e9).round() as i64
    }

    /// When the beam measured last was measured, ns.
    pub fn end(&self) -> i64 {
        self.start.saturating_add(
            self.beam_offset(0)
                .max(self.beam_offset(self.beams.saturating_sub(1))),
        )
    }
}

/// The readings of a fan `layout` measured from `poses[i]` (the sensor's pose when beam
/// `i` was measured), as seen from `reference`: each measurement (finite, positive,
/// below `max_range`) re-projected and put on the beam of the same fan nearest its
/// direction from `reference`, the nearer where two meet; other readings stay on their
/// own beam unless a measurement takes it. Returns the readings and how many were left
/// out (met a nearer one, or fell outside a fan short of a full turn).
pub fn deskew(
    ranges: &[Reading],
    layout: &FanLayout,
    max_range: f64,
    reference: &Pose2,
    poses: &[Pose2],
) -> (Vec<Reading>, u64) {
    let n = ranges.len();
    let inc = layout.increment;
    if n != poses.len() || inc.is_nan() || inc.abs() <= 1e-9 {
        return (ranges.to_vec(), 0);
    }
    // Beams a full turn apart are the same direction.
    let turn = ((std::f64::consts::TAU / inc.abs()).round() as i64).max(1);
    let measured = |r: f32| r.is_finite() && r > 0.0 && (r as f64) < max_range;
    // A beam holds `Some` exactly when a measurement has been re-binned to it (no-returns
    // are only filled in afterwards).
    let mut out: Vec<Reading> = vec![None; n];
    let mut dropped = 0u64;
    for (i, (r, pose)) in ranges.iter().zip(poses).enumerate() {
        let Some(r) = *r else { continue };
        if !measured(r) {
            continue;
        }
        let a = layout.start + i as f64 * inc;
        let (s, c) = a.sin_cos();
        let end = pose.compose(&Pose2::new(r as f64 * c, r as f64 * s, 0.0));
        let local = between(reference, &end);
        let (dir, range) = (local.y.atan2(local.x), local.x.hypot(local.y));
        let k = (wrap_angle(dir - layout.start) / inc).round() as i64;
        let j = k.rem_euclid(turn) as usize;
        if j >= n {
            dropped += 1;
            continue;
        }
        let range = range as f32;
        match out[j] {
            Some(o) => {
                dropped += 1;
                if range < o {
                    out[j] = Some(range);
                }
            }
            None => out[j] = Some(range),
        }
    }
    // No-returns keep their beam where no measurement came.
    for (i, r) in ranges.iter().enumerate() {
        if let Some(r) = *r {
            if !measured(r) && out[i].is_none() {
                out[i] = Some(r);
            }
        }
    }
    (out, dropped)
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: i64 = 1_000_000_000;

    #[test]
    fn the_stamp_starts_or_ends_the_sweep() {
        let start = Sweep::of(10 * S, 0.2, 1e-3, 101, ScanStamp::Start, true).unwrap();
        assert_eq!((start.start, start.end()), (10 * S, 10 * S + S / 10));
        let end = Sweep::of(10 * S, 0.2, 1e-3, 101, ScanStamp::End, false).unwrap();
        assert_eq!((end.start, end.end()), (10 * S - S / 5, 10 * S - S / 5));
        // A negative increment: the last beam first.
        let back = Sweep::of(0, 0.0, -1e-3, 101, ScanStamp::Start, true).unwrap();
        assert_eq!((back.beam_offset(100), back.beam_offset(0)), (0, S / 10));
        // What the options need must be usable; what they do not need is not read.
        for bad in [f64::NAN, -0.1, f64::INFINITY, 1.5] {
            assert_eq!(Sweep::of(0, bad, 0.0, 10, ScanStamp::End, false), None);
            assert!(Sweep::of(0, bad, 0.0, 10, ScanStamp::Start, false).is_some());
        }
        for bad in [f64::NAN, f64::NEG_INFINITY, 0.02] {
            assert_eq!(Sweep::of(0, 0.1, bad, 101, ScanStamp::Start, true), None);
            assert!(Sweep::of(0, 0.1, bad, 101, ScanStamp::End, false).is_some());
        }
        assert_eq!(
            Sweep::of(i64::MIN, 0.1, 0.0, 1, ScanStamp::End, false),
            None
        );
    }

    /// A robot turning on the spot at one beam increment per beam, in front of a wall
    /// 2 m ahead: beam `i` was measured facing `i` increments further round, so seen
    /// from the sweep's start it points `2 i` increments from the first beam, and its
    /// end point lies on the wall there.
    #[test]
    fn a_turning_robots_beams_land_on_the_wall() {
        let inc = 1f64.to_radians();
        let layout = FanLayout {
            start: (-40f64).to_radians(),
            increment: inc,
        };
        let n = 81;
        let poses: Vec<Pose2> = (0..n)
            .map(|i| Pose2::new(0.3, -0.2, 0.5 + i as f64 * inc))
            .collect();
        let reference = poses[0];
        // What each beam measured: the distance to the wall 2 m ahead of the reference pose.
        let ranges: Vec<Reading> = (0..n)
            .map(|i| {
                let world = poses[i].theta + layout.start + i as f64 * inc - reference.theta;
                (world.cos() > 0.2).then(|| (2.0 / world.cos()) as f32)
            })
            .collect();
        let (out, dropped) = deskew(&ranges, &layout, 12.0, &reference, &poses);
        let measured = ranges.iter().flatten().count();
        let mut landed = 0;
        for (j, r) in out.iter().enumerate() {
            let Some(r) = r else { continue };
            landed += 1;
            let a = layout.start + j as f64 * inc;
            // On the wall, in the frame of the reference pose, on an even beam.
            assert!((*r as f64 * a.cos() - 2.0).abs() < 1e-5, "beam {j}: {r}");
            assert_eq!(j % 2, 0, "beam {j}");
        }
        // Beams 0..=40 land on 0, 2, .., 80; those turned further fall outside the fan.
        assert_eq!(landed + dropped as usize, measured);
        assert_eq!(landed, (0..=40).filter(|&i| ranges[i].is_some()).count());
        // Without deskewing, the same readings would miss the wall by metres.
        let a = layout.start + 40.0 * inc;
        assert!((ranges[40].unwrap() as f64 * a.cos() - 2.0).abs() > 0.5);
    }

    #[test]
    fn no_returns_keep_their_beam_and_the_nearer_reading_wins() {
        let layout = FanLayout {
            start: 0.0,
            increment: 0.1,
        };
        let still = [Pose2::default(); 3];
        let ranges = [Some(f32::INFINITY), Some(1.0), Some(12.0)];
        let (out, dropped) = deskew(&ranges, &layout, 12.0, &Pose2::default(), &still);
        assert_eq!((out, dropped), (ranges.to_vec(), 0));
        // Beams 0 and 1, measured facing two and one increments further round, both
        // land on beam 2, over its no-return; the nearer stays.
        let poses = [
            Pose2::new(0.0, 0.0, 0.2),
            Pose2::new(0.0, 0.0, 0.1),
            Pose2::default(),
        ];
        let ranges = [Some(0.5), Some(1.0), Some(f32::INFINITY)];
        let (out, dropped) = deskew(&ranges, &layout, 12.0, &Pose2::default(), &poses);
        assert_eq!(dropped, 1);
        assert_eq!(out[..2], [None, None]);
        assert!((out[2].unwrap() - 0.5).abs() < 1e-6);
    }
}
