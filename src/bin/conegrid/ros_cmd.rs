//! `conegrid ros`: the live ROS 2 mapping node. The library ([`conegrid::ros`]) does the
//! DDS work and the mapping; this file turns flags into its options, runs the loop until
//! Ctrl-C or SIGTERM, prints rate-limited progress and, with `--out`, writes the same files
//! as `conegrid map`.

use crate::bag_cmd::BagArgs;
use crate::flags::MappingArgs;
use anyhow::{bail, Context, Result};
use conegrid::io::bag::BagSkips;
use conegrid::ros::{self, RosNode, RosOptions};
use conegrid::sensor::Robot;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What `ros --help` adds after the flags: the topics and their QoS (the library's
/// module documentation has the full table).
const TOPICS_HELP: &str = "\
Topics (QoS as stock drivers, tf2 and map servers use them):
  LaserScan (--scan-topic, default /scan), Range (--range-topic) or PointCloud2
  (--cloud-topic, repeatable; mapped through the height band and --band-frame as
  `map BAG --cloud-topic` does): best effort (--scan-qos reliable for a lossless
  replay), volatile, keep last 1000. A node maps scans or clouds, not both.
  /tf: reliable, volatile; /tf_static: reliable, transient local.
  MAP and MAP_metadata: reliable, transient local, keep last 1; MAP_updates: reliable.
Clouds that do not decode or whose layout cannot be read (no x/y/z, sizes that do not
add up) are skipped and counted; the exit summary names the first, with its topic and
field.";

#[derive(clap::Args, Debug)]
#[command(after_help = TOPICS_HELP)]
pub struct RosArgs {
    #[command(flatten)]
    pub mapping: MappingArgs,
    #[command(flatten)]
    pub topics: BagArgs,
    #[command(flatten)]
    pub raster: crate::flags::RasterArgs,
    #[command(flatten)]
    pub view: crate::view_cmd::ViewArgs,
    /// `--match` and its settings, as for `map` (live there is no loop closure, so
    /// `--no-loop-closure` changes nothing): the map is built in --map-frame and the
    /// correction published on /tf as --map-frame → the fixed (odometry) frame.
    #[command(flatten)]
    pub matching: crate::match_cmd::MatchArgs,
    /// The frame of the map when matching (REP 105).
    #[arg(long, value_name = "FRAME", default_value = "map")]
    pub map_frame: String,
    /// At shutdown, write PREFIX.pgm, .yaml, .png, .npy and .state.json, as `map` does.
    #[arg(long, value_name = "PREFIX")]
    pub out: Option<PathBuf>,
    /// At shutdown, write the pose every scan was mapped at (the matched one with
    /// --match) as TUM text (`t x y z qx qy qz qw`, t = the message's header stamp), as
    /// `map --poses-out` does.
    #[arg(long, value_name = "FILE")]
    pub poses_out: Option<PathBuf>,
    /// Where the map is published; updates go to MAP_updates, metadata to MAP_metadata.
    #[arg(long, value_name = "TOPIC", default_value = "/map")]
    pub map_topic: String,
    /// Seconds between whole maps (also sent whenever the extent grows); the changed tiles
    /// go out as updates after every scan in between.
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub publish_period: f64,
    /// QoS of the scan, range or cloud (and odometry) subscriptions: best-effort matches
    /// every publisher; reliable loses nothing from a reliable publisher (a bag replay).
    #[arg(
        long,
        value_name = "best-effort|reliable",
        default_value = "best-effort"
    )]
    pub scan_qos: String,
    /// Talk on the loopback interface only (also with ROS_LOCALHOST_ONLY=1).
    #[arg(long)]
    pub localhost_only: bool,
    /// Also publish nav2's inflation costmap of the map (/costmap, /costmap_raw,
    /// /costmap_updates) and the distance field (/distance_field), kept up to date tile
    /// by tile; with --window a rolling local costmap.
    #[arg(long)]
    pub costmap: bool,
    #[command(flatten)]
    pub inflation: crate::costmap_cmd::InflationArgs,
    /// Every --checkpoint-period, write the map to PREFIX.pgm, .yaml, .png, .npy and
    /// .state.json (with the stamp of its last scan) off the scan path, staged and
    /// renamed: what `ros --resume` and `map --resume` read. A write that fails keeps the
    /// last good checkpoint and is told once per period; mapping goes on.
    #[arg(long, value_name = "PREFIX")]
    pub checkpoint: Option<PathBuf>,
    /// Seconds between checkpoints (message time with --use-sim-time).
    #[arg(
        long,
        value_name = "S",
        default_value_t = 10.0,
        requires = "checkpoint"
    )]
    pub checkpoint_period: f64,
    /// Start from the map under PREFIX (a checkpoint, or any map `map --out` wrote) and
    /// skip scans and clouds stamped at or before its last_scan_stamp.
    #[arg(long, value_name = "PREFIX")]
    pub resume: Option<PathBuf>,
    /// Placed scans or clouds that may wait for the mapper; beyond it the oldest is
    /// dropped and counted (the newest are kept; the DDS threads never wait).
    #[arg(long, value_name = "N", default_value_t = ros::node::DEFAULT_QUEUE_CAPACITY)]
    pub queue_size: usize,
    /// Run the publication and checkpoint timers on /clock (message time), as ROS nodes
    /// with use_sim_time do: for `ros2 bag play --clock`. A /clock that jumps back (a
    /// restarted replay) is told; the map is kept.
    #[arg(long)]
    pub use_sim_time: bool,
    /// Stop by itself after this many seconds (as if sent SIGTERM).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// No progress lines.
    #[arg(long, short)]
    pub quiet: bool,
    /// Print the exit summary as one JSON line.
    #[arg(long)]
    pub json: bool,
}

fn seconds(flag: &str, s: f64) -> Result<Duration> {
    if !(s.is_finite() && s > 0.0) {
        bail!("{flag} must be a positive number of seconds, got {s}");
    }
    Ok(Duration::from_secs_f64(s))
}

impl RosArgs {
    fn options(&self) -> Result<RosOptions> {
        let env = |k: &str| std::env::var(k).ok();
        let domain_id =
            ros::domain_id_from_env(env("ROS_DOMAIN_ID").as_deref()).context("ROS_DOMAIN_ID")?;
        let localhost_only = self.localhost_only
            || env("ROS_LOCALHOST_ONLY").as_deref() == Some("1")
            || env("ROS_AUTOMATIC_DISCOVERY_RANGE").as_deref() == Some("LOCALHOST");
        let reliable_sensors = match self.scan_qos.as_str() {
            "best-effort" => false,
            "reliable" => true,
            other => bail!("--scan-qos must be best-effort or reliable, got {other:?}"),
        };
        // --max-range and --cone-of-vision as `map` applies them, checked now; the node
        // applies them to each sensor the streams bring.
        let mut probe = Robot::from_spec("lidar")?;
        self.mapping.adjust_robot(&mut probe)?;
        if !self.topics.cloud_topics.is_empty() {
            // As `map` refuses them for a bag's clouds; the node would say so in the
            // library's words, these name the flags.
            if self.topics.scan_topic.is_some() || !self.topics.range_topics.is_empty() {
                bail!("--cloud-topic maps point clouds; a node maps either scans (--scan-topic, --range-topic) or clouds, so run one node for each");
            }
            if self.matching.enabled {
                bail!("--match corrects planar scans; clouds are mapped at their tf poses");
            }
            if self.poses_out.is_some() {
                bail!("--poses-out writes the poses of planar scans; clouds are mapped at their tf poses");
            }
        }
        if self.queue_size == 0 {
            bail!("--queue-size must be at least 1");
        }
        let publish_period = seconds("--publish-period", self.publish_period)?;
        Ok(RosOptions {
            queue_capacity: self.queue_size,
            // Half the period maps, the rest publishes and takes messages.
            map_budget: (publish_period / 2).min(ros::node::DEFAULT_MAP_BUDGET),
            use_sim_time: self.use_sim_time,
            resume: self.resume.clone(),
            domain_id,
            localhost_only,
            topics: self.topics.options(),
            reliable_sensors,
            map_topic: self.map_topic.clone(),
            publish_period,
            max_range: self.mapping.max_range,
            select: probe.sensors[0].select,
            max_grid_cells: self.raster.max_raster_cells,
            matcher: self
                .matching
                .enabled
                .then(|| self.matching.to_config())
                .transpose()?,
            map_frame: self.map_frame.clone(),
            record_poses: self.poses_out.is_some(),
            // The live view shows each mapped scan or cloud and the trajectory.
            keep_mapped: self.view.foxglove.is_some() || self.view.mcap_out.is_some(),
            costmap: self
                .costmap
                .then(|| self.inflation.to_params(None))
                .transpose()?,
            ..RosOptions::default()
        })
    }
}

/// How often a progress or problem line may be printed.
const LOG_EVERY: Duration = Duration::from_secs(5);

pub fn run(args: &RosArgs) -> Result<()> {
    let mut opts = args.options()?;
    for out in args
        .out
        .iter()
        .chain(&args.poses_out)
        .chain(&args.checkpoint)
    {
        crate::check_output_dir(out)?;
    }
    // The robot is what the streams bring; `to_run` checks the other flags now.
    let run = args.mapping.to_run(0.05)?;
    if run.config.filter != conegrid::Filter::Bayes {
        // OccupancyGrid cells are probabilities; the fuzzy memberships have no such view yet.
        bail!("--filter fuzzy is not supported by the live node (it publishes log-odds as probabilities); map the recording with `conegrid map`");
    }
    let bounds = args.raster.to_bounds(run.config.resolution)?;
    opts.checkpoint = match &args.checkpoint {
        Some(prefix) => Some(ros::CheckpointOptions {
            prefix: prefix.clone(),
            period: seconds("--checkpoint-period", args.checkpoint_period)?,
            classify: conegrid::mapfile::Classify {
                occupied_at_or_above: run.occupied_threshold,
                fuzzy: false,
            },
            max_cells: bounds.max_cells,
        }),
        None => None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C / SIGTERM handler")?;
    }
    let mut node =
        RosNode::new(opts.clone(), run.config.clone()).with_context(|| match &opts.resume {
            Some(p) => format!("starting the node (resuming {})", p.display()),
            None => "starting the node".to_string(),
        })?;
    eprintln!(
        "conegrid ros: node /{} on ROS_DOMAIN_ID {}{}: mapping {} ({}) with poses from {}; publishing {}, {}_updates, {}_metadata. Ctrl-C to stop.",
        opts.node_name,
        opts.domain_id,
        if opts.localhost_only { " (localhost only)" } else { "" },
        opts.scan_topic()
            .into_iter()
            .chain(opts.topics.range_topics.iter().cloned())
            .chain(opts.topics.cloud_topics.iter().cloned())
            .collect::<Vec<_>>()
            .join(", "),
        args.scan_qos,
        match &opts.topics.odom_topic {
            Some(o) => format!("odometry {o} and /tf_static"),
            None => "/tf and /tf_static".into(),
        },
        opts.map_topic,
        opts.map_topic,
        opts.map_topic,
    );
    let mut view = args.view.start(run.config.resolution)?;
    let started = Instant::now();
    let deadline = args
        .duration
        .map(|d| seconds("--duration", d))
        .transpose()?;
    let mut last_log = Instant::now();
    let mut logged = (0u64, 0u64, 0u64);
    let clouds = !opts.topics.cloud_topics.is_empty();
    let what = if clouds { "clouds" } else { "scans" };
    let mut warned_bounded = false;
    let mut checkpoint_failing = false;
    while !stop.load(Ordering::SeqCst) && deadline.is_none_or(|d| started.elapsed() < d) {
        node.spin_once(Duration::from_millis(20))?;
        for note in node.take_notes() {
            tell(&note, &mut checkpoint_failing);
        }
        let inserted = (node.wire.scans_inserted + node.wire.clouds_inserted) as usize;
        if let Some(view) = &mut view {
            let frames = node.take_mapped();
            if let Some(mapper) = node.mapper() {
                // Each call publishes progress and the map when due: one per spin.
                if !frames.scans.is_empty() {
                    view.after_scans(mapper, &frames.scans, inserted, 0)?;
                } else if !frames.clouds.is_empty() {
                    view.after_clouds(mapper, &frames.clouds, inserted, 0)?;
                } else {
                    view.after_frames(mapper, inserted)?;
                }
            }
            if let Some(c) = frames.costmap {
                view.costmap(&conegrid::view::CostGrid {
                    origin_cell: c.origin_cell,
                    width: c.width,
                    height: c.height,
                    cells: c.cells,
                })?;
            }
        }
        if node.wire.bounded_grids > 0 && !warned_bounded {
            eprintln!(
                "conegrid ros: warning: the map is larger than --max-raster-cells {}; publishing only the part around the robot",
                opts.max_grid_cells
            );
            warned_bounded = true;
        }
        if !args.quiet && last_log.elapsed() >= LOG_EVERY {
            let now = (
                node.wire.scans_inserted + node.wire.clouds_inserted,
                node.skips().scans(),
                node.wire.undecodable,
            );
            if now != logged {
                let first = node
                    .first_cloud_error()
                    .map(|e| format!(" (first unreadable cloud: {e})"))
                    .unwrap_or_default();
                eprintln!(
                    "conegrid ros: {} {what} mapped; {}{first}; {} undecodable messages",
                    now.0,
                    node.skips(),
                    now.2
                );
                logged = now;
            }
            last_log = Instant::now();
        }
    }
    let frame = node.fixed_frame().map(str::to_string);
    let robot = node.robot_cell();
    let ros::Finished {
        mapper,
        wire,
        skips,
        poses,
        match_stats: matched,
        fallbacks,
        first_cloud_error,
        first_refused_cloud,
        band_frame,
        notes,
    } = node.finish()?;
    for note in &notes {
        tell(note, &mut checkpoint_failing);
    }
    let mut mapper = mapper;
    if let Some(mapper) = &mut mapper {
        let inserted = (wire.scans_inserted + wire.clouds_inserted) as usize;
        args.view.finish(view, mapper, inserted)?;
    }
    if let Some(path) = &args.poses_out {
        conegrid::io::trajectory::write_tum_file(path, &[], &poses)?;
    }
    let written = match (&args.out, mapper) {
        (Some(out), Some(mut mapper)) => {
            let bounds = bounded_around(&mut mapper, bounds, robot)?;
            let (_, written) =
                crate::write_map_files(&mut mapper, out, run.occupied_threshold, &bounds)?;
            Some(written.yaml.display().to_string())
        }
        (Some(_), None) => {
            eprintln!(
                "conegrid ros: no {} was mapped, so no map was written",
                &what[..what.len() - 1]
            );
            None
        }
        _ => None,
    };
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "scans_received": wire.scans_received,
                "scans_mapped": wire.scans_inserted,
                "clouds_received": wire.clouds_received,
                "clouds_mapped": wire.clouds_inserted,
                "clouds_refused": wire.clouds_refused,
                "first_cloud_error": first_cloud_error,
                "first_refused_cloud": first_refused_cloud,
                "band_frame": band_frame,
                "tf_messages": wire.tf_received,
                "odometry_messages": wire.odometry_received,
                "undecodable_messages": wire.undecodable,
                "samples_lost": wire.samples_lost,
                "skipped": skips.to_string(),
                "skipped_scans": skips.scans(),
                "skips": skips_json(&skips),
                "grids_published": wire.grids_published,
                "updates_published": wire.updates_published,
                "corrections_published": wire.corrections_published,
                "map_transforms_ignored": wire.map_transforms_ignored,
                "queue_dropped": wire.queue_dropped,
                "skipped_before_resume": wire.before_resume,
                "checkpoints_written": wire.checkpoints_written,
                "checkpoint_failures": wire.checkpoint_failures,
                "clock_messages": wire.clock_received,
                "clock_jumps_back": wire.clock_jumps_back,
                "matched": matched.map(|m| m.matched),
                "fell_back_to_odometry": matched.map(|m| m.fell_back),
                "fallbacks": matched.map(|_| &fallbacks),
                "fixed_frame": frame,
                "out": written,
            })
        );
    } else {
        let localized = matched
            .map(|m| {
                format!(
                    " (matched {}, {} at odometry; {} corrections on /tf as {} → {})",
                    m.matched,
                    m.fell_back,
                    wire.corrections_published,
                    opts.map_frame,
                    frame.as_deref().unwrap_or("(none)")
                )
            })
            .unwrap_or_default();
        let (mapped, received) = if clouds {
            (wire.clouds_inserted, wire.clouds_received)
        } else {
            (wire.scans_inserted, wire.scans_received)
        };
        let mut cloud_notes = String::new();
        if clouds {
            cloud_notes += &format!(
                " (heights from {})",
                band_frame.as_deref().unwrap_or("the fixed frame")
            );
        }
        if let Some(e) = &first_cloud_error {
            cloud_notes += &format!(" (first unreadable cloud: {e})");
        }
        if let Some(e) = &first_refused_cloud {
            cloud_notes += &format!(
                "; the mapper refused {} clouds (the first: {e})",
                wire.clouds_refused
            );
        }
        let mut more = String::new();
        if wire.queue_dropped > 0 {
            more += &format!(
                "; {} dropped from a full queue (--queue-size {})",
                wire.queue_dropped, args.queue_size
            );
        }
        if args.resume.is_some() {
            more += &format!("; {} already in the resumed map", wire.before_resume);
        }
        if args.checkpoint.is_some() {
            more += &format!(
                "; {} checkpoints written, {} failed",
                wire.checkpoints_written, wire.checkpoint_failures
            );
        }
        if args.use_sim_time {
            more += &format!(
                "; {} /clock messages, {} jumps back",
                wire.clock_received, wire.clock_jumps_back
            );
        }
        println!(
            "conegrid ros: mapped {mapped} of {received} {what}{more}{localized}{cloud_notes} in frame {}; {}; {} undecodable messages; {} samples lost before reaching the node; published {} maps and {} updates{}.",
            if matched.is_some() { opts.map_frame.as_str() } else { frame.as_deref().unwrap_or("(none)") },
            skips,
            wire.undecodable,
            wire.samples_lost,
            wire.grids_published,
            wire.updates_published,
            written.map(|w| format!("; wrote {w}")).unwrap_or_default(),
        );
        if matched.is_some() {
            print!("{}", crate::match_cmd::fallback_summary(&fallbacks));
        }
    }
    Ok(())
}

/// Prints a checkpoint failure (one a period, as they come) and the first good write
/// after failures; a clock that went back.
fn tell(note: &ros::NodeNote, failing: &mut bool) {
    match note {
        ros::NodeNote::Checkpoint(ros::CheckpointOutcome::Failed(why)) => {
            eprintln!("conegrid ros: warning: checkpoint not written, the last good one is kept; still mapping: {why}");
            *failing = true;
        }
        ros::NodeNote::Checkpoint(ros::CheckpointOutcome::Written { .. }) if *failing => {
            eprintln!("conegrid ros: checkpoint written again");
            *failing = false;
        }
        ros::NodeNote::Checkpoint(_) => {}
        ros::NodeNote::ClockJumpedBack { from, to } => eprintln!(
            "conegrid ros: /clock went back from {:.3} s to {:.3} s (a replay restarted?); tf is cleared, the map kept",
            *from as f64 * 1e-9,
            *to as f64 * 1e-9
        ),
    }
}

/// Every skip counter by name, for `--json`.
fn skips_json(s: &BagSkips) -> serde_json::Value {
    serde_json::json!({
        "before_first_pose": s.before_first_pose,
        "after_last_pose": s.after_last_pose,
        "no_tf_path": s.no_tf_path,
        "tf_timeout": s.tf_timeout,
        "late": s.late,
        "tilted": s.tilted,
        "bad_geometry": s.bad_geometry,
        "mismatched_arrays": s.mismatched_arrays,
        "undecodable": s.undecodable,
        "time_jumps": s.time_jumps,
        "dropped_at_time_jump": s.dropped_at_time_jump,
        "dropped_readings": s.dropped_readings,
        "too_close_readings": s.too_close_readings,
        "invalid_transforms": s.invalid_transforms,
        "conflicting_transforms": s.conflicting_transforms,
        "bad_timing": s.bad_timing,
        "deskew_dropped_readings": s.deskew_dropped_readings,
        "bad_cloud_layout": s.bad_cloud_layout,
    })
}

/// The map files of a session are not lost to a map too large to write whole (no
/// `--crop`): they cover the part around the robot that fits, as the published grid did.
fn bounded_around(
    mapper: &mut conegrid::Mapper,
    bounds: crate::flags::RasterBounds,
    robot: (i32, i32),
) -> Result<crate::flags::RasterBounds> {
    if bounds.crop.is_some() {
        return Ok(bounds);
    }
    let Some(all) = mapper.map()?.observed_rect() else {
        return Ok(bounds);
    };
    let (part, bounded) = ros::node::bounded_extent(all, bounds.max_cells, robot);
    if bounded {
        eprintln!(
            "conegrid ros: warning: {}; writing only the part around the robot",
            crate::too_large_text(
                &conegrid::map::RasterTooLarge {
                    rect: all,
                    limit: bounds.max_cells
                },
                mapper.config().resolution
            )
        );
    }
    Ok(crate::flags::RasterBounds {
        crop: bounded.then_some(part),
        ..bounds
    })
}
