//! Command-line glue for ROS 2 bags: the bag flags of `conegrid map` and `conegrid info`.
//!
//! The library does the work ([`bag::read_bag`], [`bag::info`]); this file turns flags into
//! [`bag::BagOptions`] and results into what the commands print, so that `main` only has to
//! ask [`is_bag`] which reader a path needs.

use conegrid::io::bag;
use conegrid::io::bag::ScanStamp;

use anyhow::Result;
use conegrid::scan::Pose2;
use conegrid::sensor::{NoReturn, Robot};
use std::path::Path;
use std::time::Duration;

/// Flags that say what to read from a ROS 2 bag.
#[derive(clap::Args, Clone, Debug, PartialEq)]
pub struct BagArgs {
    /// ROS 2 bags: the sensor_msgs/LaserScan topic to map [default: the bag's only
    /// LaserScan topic, unless --range-topic is given]
    #[arg(long, value_name = "TOPIC")]
    pub scan_topic: Option<String>,
    /// ROS 2 bags: a sensor_msgs/Range topic to map with the cone model, one sensor per
    /// frame_id; repeat for several [default: all Range topics when the bag has no
    /// LaserScan topic]
    #[arg(long = "range-topic", value_name = "TOPIC")]
    pub range_topics: Vec<String>,
    /// ROS 2 bags and topics: a sensor_msgs/PointCloud2 topic to map through the height band;
    /// repeat for several [default: all PointCloud2 topics when the bag has no LaserScan
    /// or Range topic]
    #[arg(long = "cloud-topic", value_name = "TOPIC")]
    pub cloud_topics: Vec<String>,
    /// ROS 2 bags and topics, clouds: the tf frame whose z the height band is measured in [default:
    /// base_link, else base_footprint, else the fixed frame]
    #[arg(long, value_name = "FRAME")]
    pub band_frame: Option<String>,
    /// ROS 2 bags: take the robot pose from this nav_msgs/Odometry topic instead of /tf
    /// (the sensor mounts still come from /tf_static, or from --mount)
    #[arg(long, value_name = "TOPIC")]
    pub odom_topic: Option<String>,
    /// ROS 2 bags: the tf frame to map in [default: map, else odom, else the root of the
    /// sensor's tf tree; with --odom-topic, the odometry's frame]
    #[arg(long, value_name = "FRAME")]
    pub fixed_frame: Option<String>,
    /// ROS 2 bags, with --odom-topic: the lidar's pose on the odometry's child frame, in
    /// metres and degrees (e.g. 0.1,0,90), instead of /tf_static
    #[arg(long, value_name = "X,Y,YAW_DEG", value_parser = parse_mount, allow_hyphen_values = true)]
    pub mount: Option<Pose2>,
    /// ROS 2 bags: what a reading that is not a return does. Default: a LaserScan reading
    /// that is +inf or outside the message's [range_min, range_max) is dropped (nav2's
    /// obstacle layer, slam_toolbox, Cartographer), one beyond --max-range clears up to
    /// it, a Range of +inf clears (REP 117: nothing in range). `clear`: every LaserScan
    /// no-return clears free space out to the max range (REP 117's +inf); `skip`: no
    /// no-return clears
    #[arg(long, value_name = "clear|skip", value_parser = parse_no_return)]
    pub no_return: Option<NoReturn>,
    /// ROS 2 bags: how long (in seconds of message stamps) a scan waits for the tf after
    /// its stamp before it is dropped; 0 waits for the end of the bag
    #[arg(long, value_name = "SECONDS", default_value = "1", value_parser = parse_timeout)]
    pub tf_timeout: Duration,
    /// ROS 2 bags: which end of a LaserScan's sweep its header stamp marks: `start` (the
    /// ROS convention) or `end` (the RPLIDAR driver: the sweep began scan_time earlier).
    /// The scan's pose is the sensor's at the sweep's start, and so is its --poses-out time
    #[arg(long, value_name = "start|end", default_value = "start", value_parser = parse_scan_stamp)]
    pub scan_stamp: ScanStamp,
    /// ROS 2 bags: re-project every LaserScan beam from the sensor's pose at its own time
    /// (the sweep's start plus its index times |time_increment|, counted from beam 0 for a
    /// positive increment, from the last beam for a negative one) into the frame of the
    /// sweep's start, as laser_geometry does with tf
    #[arg(long)]
    pub deskew: bool,
    /// ROS 2 bags, with --deskew: seconds between beams, replacing the messages'
    /// time_increment; negative when the beam index runs against time (the RPLIDAR turns
    /// clockwise, and its driver publishes counter-clockwise beams with a positive one)
    #[arg(long, value_name = "SECONDS", requires = "deskew", allow_hyphen_values = true,
          value_parser = parse_time_increment)]
    pub time_increment: Option<f64>,
}

impl Default for BagArgs {
    /// What no flags give.
    fn default() -> Self {
        crate::flags::flag_defaults()
    }
}

/// Parses a non-negative number of seconds.
fn parse_timeout(text: &str) -> std::result::Result<Duration, String> {
    text.parse::<f64>()
        .ok()
        .and_then(|s| Duration::try_from_secs_f64(s).ok())
        .ok_or_else(|| format!("expected a number of seconds >= 0, got {text:?}"))
}

fn parse_scan_stamp(text: &str) -> std::result::Result<ScanStamp, String> {
    match text {
        "start" => Ok(ScanStamp::Start),
        "end" => Ok(ScanStamp::End),
        other => Err(format!("expected start or end, got {other:?}")),
    }
}

/// Parses a time between beams: finite, and under a tenth of bag::timing::MAX_SWEEP.
fn parse_time_increment(text: &str) -> std::result::Result<f64, String> {
    text.parse::<f64>()
        .ok()
        .filter(|s| s.is_finite() && s.abs() < 0.1 * bag::timing::MAX_SWEEP)
        .ok_or_else(|| {
            format!(
                "expected seconds between beams, finite and under {} in size, got {text:?}",
                0.1 * bag::timing::MAX_SWEEP
            )
        })
}

fn parse_no_return(text: &str) -> std::result::Result<NoReturn, String> {
    match text {
        "clear" => Ok(NoReturn::Clear),
        "skip" => Ok(NoReturn::Skip),
        other => Err(format!("expected clear or skip, got {other:?}")),
    }
}

/// Parses `x,y,yaw_deg`.
fn parse_mount(text: &str) -> std::result::Result<Pose2, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [x, y, yaw] = parts.as_slice() else {
        return Err(format!(
            "expected X,Y,YAW_DEG (metres, metres, degrees), got {text:?}"
        ));
    };
    let num = |s: &str, what: &str| -> std::result::Result<f64, String> {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{what} {s:?} is not a finite number"))
    };
    Ok(Pose2::new(
        num(x, "x")?,
        num(y, "y")?,
        num(yaw, "yaw")?.to_radians(),
    ))
}

impl BagArgs {
    pub fn options(&self) -> bag::BagOptions {
        let mut options = bag::BagOptions::default();
        options.scan_topic = self.scan_topic.clone();
        options.range_topics = self.range_topics.clone();
        options.odom_topic = self.odom_topic.clone();
        options.fixed_frame = self.fixed_frame.clone();
        options.mount = self.mount;
        options.no_return = self.no_return;
        options.tf_timeout = Some(self.tf_timeout).filter(|t| !t.is_zero());
        options.scan_stamp = self.scan_stamp;
        options.deskew = self.deskew;
        options.time_increment = self.time_increment;
        options.cloud_topics = self.cloud_topics.clone();
        options.band_frame = self.band_frame.clone();
        options
    }

    /// Whether a bag is mapped as clouds: PointCloud2 topics were named, or the bag has
    /// some and no LaserScan or Range topic.
    pub fn wants_clouds(&self, path: &Path) -> Result<bool> {
        if !self.cloud_topics.is_empty() {
            if self.scan_topic.is_some() || !self.range_topics.is_empty() {
                anyhow::bail!(
                    "--cloud-topic cannot be mapped together with --scan-topic or --range-topic: map the clouds and the scans in separate runs"
                );
            }
            return Ok(true);
        }
        if self.scan_topic.is_some() || !self.range_topics.is_empty() {
            return Ok(false);
        }
        use conegrid::io::bag::msgs::MsgKind;
        let kinds = bag::topic_kinds(path).map_err(|e| bag_error(path, e))?;
        let has = |k: MsgKind| kinds.iter().any(|(_, kind)| *kind == k);
        Ok(has(MsgKind::PointCloud2) && !has(MsgKind::LaserScan) && !has(MsgKind::Range))
    }
}

/// Whether `path` is a ROS 2 bag (a directory with `metadata.yaml` or `.db3`/`.mcap`
/// files, or such a file) rather than a text log.
pub fn is_bag(path: &Path) -> bool {
    bag::is_bag(path)
}

/// Reads a bag for `conegrid map`: the robot (sensors with zero mounts) and the scans
/// (sensor poses) as one input, errors naming the flags that set what they are about.
pub fn load_bag(path: &Path, args: &BagArgs) -> Result<(Robot, conegrid::job::Input)> {
    conegrid::job::read_bag(path, &args.options()).map_err(|e| bag_error(path, e))
}

/// Reads a bag's PointCloud2 topics for `conegrid map`: the clouds placed in the fixed
/// frame, one origin label per cloud, and what was skipped in words.
pub fn load_bag_clouds(
    path: &Path,
    args: &BagArgs,
) -> Result<(Vec<conegrid::Cloud>, Vec<String>, String)> {
    let data = bag::read_bag_clouds(path, &args.options()).map_err(|e| bag_error(path, e))?;
    let labels = data
        .clouds
        .iter()
        .map(|c| format!("{} {} message {}", path.display(), c.topic, c.index))
        .collect();
    let skipped = data.skipped.to_string();
    let mut note = skipped
        .strip_prefix("skipped ")
        .map(str::to_string)
        .unwrap_or_default();
    if let Some(e) = &data.first_cloud_error {
        note += &format!(" (first unreadable cloud: {e})");
    }
    let clouds = data.clouds.into_iter().map(conegrid::Cloud::from).collect();
    Ok((clouds, labels, note))
}

/// `conegrid info BAG`: prints topics, types, counts, rates and the tf tree.
pub fn run_info(path: &Path) -> Result<()> {
    let info = bag::info(path).map_err(|e| bag_error(path, e))?;
    println!("{info}");
    println!(
        "options: --scan-topic TOPIC, --range-topic TOPIC (repeatable), --odom-topic TOPIC \
         [--mount X,Y,YAW_DEG], --fixed-frame FRAME, --no-return clear|skip, \
         --tf-timeout SECONDS, --cloud-topic TOPIC (repeatable), --band-frame FRAME"
    );
    Ok(())
}

/// The bag options that the library's errors name in words, and their flags.
const OPTION_FLAGS: [(&str, &str); 7] = [
    ("scan topic", "--scan-topic"),
    ("cloud topic", "--cloud-topic"),
    ("band frame", "--band-frame"),
    ("range topic", "--range-topic"),
    ("odometry topic", "--odom-topic"),
    ("mount", "--mount"),
    ("fixed frame", "--fixed-frame"),
];

/// A bag error for the command line: says which bag it is and, where the message names
/// bag options, the flags that set them.
fn bag_error(path: &Path, e: conegrid::Error) -> anyhow::Error {
    let text = e.to_string();
    let flags: Vec<&str> = OPTION_FLAGS
        .iter()
        .filter(|(words, _)| text.contains(words))
        .map(|&(_, flag)| flag)
        .collect();
    let e = if flags.is_empty() {
        anyhow::Error::new(e)
    } else {
        anyhow::anyhow!("{text} (flags: {})", flags.join(", "))
    };
    // Most library errors name the bag file already; say which bag only where not.
    if text.contains(&path.display().to_string()) {
        e
    } else {
        e.context(format!("reading the ROS 2 bag {}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        bag: BagArgs,
    }

    #[test]
    fn flags_parse() {
        let cli = Cli::try_parse_from([
            "x",
            "--scan-topic",
            "/scan",
            "--range-topic",
            "/sonar",
            "--range-topic",
            "/ir",
            "--odom-topic",
            "/odom",
            "--mount",
            "-0.1,0.2,90",
            "--fixed-frame",
            "odom",
            "--no-return",
            "skip",
        ])
        .unwrap();
        assert_eq!(cli.bag.no_return, Some(NoReturn::Skip));
        assert_eq!(cli.bag.range_topics, vec!["/sonar", "/ir"]);
        let m = cli.bag.mount.unwrap();
        assert_eq!((m.x, m.y), (-0.1, 0.2));
        assert!((m.theta - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!(Cli::try_parse_from(["x", "--mount", "1,2"]).is_err());
        assert!(Cli::try_parse_from(["x", "--mount", "1,2,nan"]).is_err());
        assert!(Cli::try_parse_from(["x", "--no-return", "drop"]).is_err());
        let timing = Cli::try_parse_from([
            "x",
            "--scan-stamp",
            "end",
            "--deskew",
            "--time-increment",
            "-1.87e-4",
        ])
        .unwrap()
        .bag
        .options();
        assert_eq!(
            (timing.scan_stamp, timing.deskew, timing.time_increment),
            (ScanStamp::End, true, Some(-1.87e-4))
        );
        for bad in [
            &["--scan-stamp", "middle"][..],
            &["--deskew", "--time-increment", "nan"],
            &["--deskew", "--time-increment", "0.5"],
            &["--time-increment", "1e-4"],
        ] {
            let args = std::iter::once("x").chain(bad.iter().copied());
            assert!(Cli::try_parse_from(args).is_err(), "{bad:?}");
        }
        let defaults = Cli::try_parse_from(["x"]).unwrap().bag.options();
        assert_eq!(defaults, bag::BagOptions::default());
        assert!(Cli::try_parse_from(["x", "--tf-timeout", "-1"]).is_err());
        let wait = Cli::try_parse_from(["x", "--tf-timeout", "0"]).unwrap();
        assert_eq!(wait.bag.options().tf_timeout, None);
    }
}
