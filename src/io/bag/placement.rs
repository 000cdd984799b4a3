//! Sensor placement: the robot a bag's sensor messages make, and each message's sensor
//! pose in the fixed frame, from the bag's tf tree (or odometry and a mount).

use super::cdr;
use super::msgs::{self, LaserScan, MsgKind, Odometry, Range, TransformStamped};
use super::storage::{BagFiles, RawMessage};
use super::tf::{frame_name, Added, LookupError, TfTree, Transform3};
use super::topics::{plan, Plan};
use super::{input, list, stamp_or, BagData, BagOptions, BagOrigin, BagSkips};
use crate::error::{Error, Result};
use crate::scan::{FanLayout, Pose2, Reading, Scan};
use crate::sensor::{AngularWeighting, BeamLayout, BeamShape, Robot, Sensor};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// A decoded message with where it came from.
struct Stamped<T> {
    topic: String,
    /// 0-based.
    index: u64,
    /// Header stamp (or bag time when unstamped), ns.
    stamp: i64,
    msg: T,
}

#[derive(Default)]
struct Collected {
    lasers: Vec<Stamped<LaserScan>>,
    ranges: Vec<Stamped<Range>>,
    odom: Vec<Stamped<Odometry>>,
    /// `(is_static, bag time, transforms)` in reading order.
    tf: Vec<(bool, i64, Vec<TransformStamped>)>,
}

/// A decoding error naming the file, the topic and the message.
fn decode_error(m: &RawMessage<'_>, e: cdr::CdrError) -> Error {
    Error::Parse {
        path: m.file.to_path_buf(),
        line: (m.index + 1) as usize,
        message: format!(
            "{} message {} ({}): {e}",
            m.topic.name,
            m.index + 1,
            m.topic.msg_type
        ),
    }
}

fn collect(files: &BagFiles, plan: &Plan) -> Result<Collected> {
    let mut c = Collected::default();
    files.read(&|t| plan.kind_of(&t.name).is_some(), &mut |m| {
        let static_tf = plan.tf_static.contains(&m.topic.name);
        let topic = || m.topic.name.clone();
        match plan.kind_of(&m.topic.name) {
            Some(MsgKind::LaserScan) => {
                let msg = msgs::laser_scan(m.data).map_err(|e| decode_error(&m, e))?;
                c.lasers.push(Stamped {
                    topic: topic(),
                    index: m.index,
                    stamp: stamp_or(msg.header.stamp, m.log_time),
                    msg,
                });
            }
            Some(MsgKind::Range) => {
                let msg = msgs::range(m.data).map_err(|e| decode_error(&m, e))?;
                c.ranges.push(Stamped {
                    topic: topic(),
                    index: m.index,
                    stamp: stamp_or(msg.header.stamp, m.log_time),
                    msg,
                });
            }
            Some(MsgKind::Odometry) => {
                let msg = msgs::odometry(m.data).map_err(|e| decode_error(&m, e))?;
                c.odom.push(Stamped {
                    topic: topic(),
                    index: m.index,
                    stamp: stamp_or(msg.header.stamp, m.log_time),
                    msg,
                });
            }
            Some(MsgKind::TfMessage) => {
                let msg = msgs::tf_message(m.data).map_err(|e| decode_error(&m, e))?;
                c.tf.push((static_tf, m.log_time, msg));
            }
            None => {}
        }
        Ok(())
    })?;
    Ok(c)
}

/// Adds transforms to the tree, counting the ignored ones.
pub(super) fn add_tf(
    tree: &mut TfTree,
    skips: &mut BagSkips,
    tf: &[(bool, i64, Vec<TransformStamped>)],
) {
    for (is_static, log_time, transforms) in tf {
        for t in transforms {
            let stamp = stamp_or(t.header.stamp, *log_time);
            match tree.add(
                &t.header.frame_id,
                &t.child_frame_id,
                stamp,
                &t.transform,
                *is_static,
            ) {
                Added::Yes => {}
                Added::Invalid => skips.invalid_transforms += 1,
                Added::Conflict => skips.conflicting_transforms += 1,
            }
        }
    }
}

/// The default fixed frame: `map`, else `odom`, when connected to every sensor frame; else
/// the root of the first sensor frame's tree.
pub(super) fn default_fixed_frame(tree: &TfTree, sensor_frames: &[String]) -> Option<String> {
    for candidate in ["map", "odom"] {
        if tree.has_frame(candidate) && sensor_frames.iter().all(|f| tree.connected(candidate, f)) {
            return Some(candidate.to_string());
        }
    }
    let first = sensor_frames.first()?;
    tree.has_frame(first)
        .then(|| tree.root_of(first).to_string())
}

/// Explains why `frame` cannot be reached from `fixed`.
pub(super) fn no_path_message(tree: &TfTree, fixed: &str, frame: &str, topic: &str) -> String {
    let links: Vec<String> = tree
        .links()
        .iter()
        .take(24)
        .map(|l| format!("{} -> {}", l.parent, l.child))
        .collect();
    let more = tree.links().len().saturating_sub(links.len());
    let links = if links.is_empty() {
        "the bag has no tf links".to_string()
    } else if more > 0 {
        format!("tf links: {} (and {more} more)", links.join(", "))
    } else {
        format!("tf links: {}", links.join(", "))
    };
    let why = if frame.is_empty() {
        format!("the messages on {topic} have an empty frame_id")
    } else if !tree.has_frame(frame) {
        format!("frame {frame:?} (of {topic}) never appears in the tf tree")
    } else {
        format!(
            "frame {frame:?} (of {topic}) is in the tree rooted at {:?}, the fixed frame {fixed:?} in the tree rooted at {:?}",
            tree.root_of(frame),
            tree.root_of(fixed)
        )
    };
    format!(
        "no tf path from the fixed frame {fixed:?} to the sensor frame {frame:?}: {why}; {links}. \
         Choose another --fixed-frame, or give poses with --odom-topic and --mount"
    )
}

/// Reads the scans of a bag (see the module documentation and [`BagOptions`]).
pub(super) fn read_bag(path: &Path, opts: &BagOptions) -> Result<BagData> {
    let files = BagFiles::open(path)?;
    let topics = files.topics()?;
    let plan = plan(path, &topics, opts)?;
    let c = collect(&files, &plan)?;
    let mut skips = BagSkips::default();

    // The tree the poses come from. With odometry, its links go in first, so that a
    // /tf_static link claiming the odometry's child frame is the one ignored.
    let mut tree = TfTree::new();
    let mut odom_frames = None;
    for o in &c.odom {
        let parent = Some(frame_name(&o.msg.header.frame_id))
            .filter(|f| !f.is_empty())
            .unwrap_or("odom");
        let child = Some(frame_name(&o.msg.child_frame_id))
            .filter(|f| !f.is_empty())
            .unwrap_or("base_link");
        odom_frames.get_or_insert_with(|| (parent.to_string(), child.to_string()));
        match tree.add(parent, child, o.stamp, &o.msg.pose, false) {
            Added::Yes => {}
            Added::Invalid => skips.invalid_transforms += 1,
            Added::Conflict => skips.conflicting_transforms += 1,
        }
    }
    add_tf(&mut tree, &mut skips, &c.tf);
    tree.finish();

    let laser_frames: BTreeSet<String> = c
        .lasers
        .iter()
        .map(|s| frame_name(&s.msg.header.frame_id).to_string())
        .collect();
    if let Some(odom) = &plan.odom {
        let Some((_, child)) = &odom_frames else {
            return Err(input(
                path,
                format!("the odometry topic {odom} has no messages"),
            ));
        };
        if let Some(mount) = &opts.mount {
            let t = Transform3::from_pose2(mount);
            for f in laser_frames.iter().filter(|f| *f != child) {
                tree.set_static(child, f, &t);
            }
        }
    }
    let poses_from = match (&plan.odom, &opts.mount) {
        (Some(o), Some(_)) => format!("odometry {o} and --mount"),
        (Some(o), None) => format!("odometry {o} and /tf_static"),
        (None, _) => {
            let mut used = plan.tf_dynamic.clone();
            used.extend(plan.tf_static.iter().cloned());
            if used.is_empty() {
                return Err(input(
                    path,
                    "the bag has no /tf or /tf_static topic, so the sensor poses are unknown; \
                     take them from an Odometry topic with --odom-topic (and --mount X,Y,YAW_DEG)",
                ));
            }
            format!("tf ({})", used.join(", "))
        }
    };

    // The sensors: the lidar first, then one cone per Range frame, sorted by name so that
    // both storages (and any message order) give the same robot.
    let mut sensors: Vec<Sensor> = Vec::new();
    let mut sensor_frames: Vec<String> = Vec::new();
    let laser_ok = |s: &LaserScan| {
        s.angle_min.is_finite()
            && s.angle_increment.is_finite()
            && s.range_max.is_finite()
            && s.range_max > 0.0
            && !s.ranges.is_empty()
    };
    let laser_index = match &plan.laser {
        Some(topic) => {
            let valid: Vec<&LaserScan> = c
                .lasers
                .iter()
                .map(|s| &s.msg)
                .filter(|s| laser_ok(s))
                .collect();
            let Some(first) = valid.first() else {
                return Err(input(
                    path,
                    format!(
                        "{topic} has {} messages and none with usable geometry (ranges, finite angles, range_max > 0)",
                        c.lasers.len()
                    ),
                ));
            };
            let max_range = valid.iter().map(|s| s.range_max as f64).fold(0.0, f64::max);
            let min_range = valid
                .iter()
                .map(|s| s.range_min as f64)
                .filter(|m| m.is_finite())
                .fold(f64::INFINITY, f64::min)
                .max(0.0);
            sensors.push(Sensor {
                name: topic.clone(),
                shape: BeamShape::Ray,
                mount: Pose2::default(),
                layout: BeamLayout::Fan {
                    start: first.angle_min as f64,
                    increment: first.angle_increment as f64,
                    count: None,
                },
                min_range: if min_range < max_range {
                    min_range
                } else {
                    0.0
                },
                max_range,
                no_return: opts.no_return,
                select: None,
            });
            sensor_frames.extend(laser_frames.iter().cloned());
            Some(0)
        }
        None => None,
    };
    let range_ok = |r: &Range| {
        r.field_of_view.is_finite()
            && r.field_of_view > 0.0
            && (r.field_of_view as f64) < std::f64::consts::PI
            && r.max_range.is_finite()
            && r.max_range > 0.0
    };
    // Frame -> (first valid message, min of min_range, max of max_range).
    let mut range_frames: BTreeMap<String, (&Range, f64, f64)> = BTreeMap::new();
    for r in c.ranges.iter().filter(|r| range_ok(&r.msg)) {
        let frame = frame_name(&r.msg.header.frame_id).to_string();
        let min = if r.msg.min_range.is_finite() {
            (r.msg.min_range as f64).max(0.0)
        } else {
            0.0
        };
        let e = range_frames
            .entry(frame)
            .or_insert((&r.msg, f64::INFINITY, 0.0));
        e.1 = e.1.min(min);
        e.2 = e.2.max(r.msg.max_range as f64);
    }
    let mut range_index: BTreeMap<String, usize> = BTreeMap::new();
    for (frame, (first, min, max)) in &range_frames {
        let mut name = if frame.is_empty() {
            "range".to_string()
        } else {
            frame.clone()
        };
        while sensors.iter().any(|s| s.name == name) {
            name.push('\'');
        }
        range_index.insert(frame.clone(), sensors.len());
        sensors.push(Sensor {
            name,
            shape: BeamShape::Cone {
                width: first.field_of_view as f64,
                band: None,
                weighting: AngularWeighting::None,
            },
            mount: Pose2::default(),
            layout: BeamLayout::Mounts(vec![Pose2::default()]),
            min_range: if min < max { *min } else { 0.0 },
            max_range: *max,
            no_return: opts.no_return,
            select: None,
        });
        sensor_frames.push(frame.clone());
    }
    if sensors.is_empty() {
        return Err(input(
            path,
            format!(
                "none of the {} Range messages on {} has usable geometry (0 < field_of_view < 180°, max_range > 0)",
                c.ranges.len(),
                plan.ranges.join(", ")
            ),
        ));
    }
    let robot = Robot { sensors };
    robot.validate()?;

    // The topic a sensor frame was seen on, for messages.
    let topic_of_frame = |frame: &str| -> String {
        c.lasers
            .iter()
            .map(|s| (&s.topic, &s.msg.header.frame_id))
            .chain(c.ranges.iter().map(|r| (&r.topic, &r.msg.header.frame_id)))
            .find(|(_, f)| frame_name(f) == frame)
            .map(|(t, _)| t.clone())
            .unwrap_or_default()
    };
    let fixed = match (&opts.fixed_frame, &odom_frames) {
        (Some(f), _) => {
            let f = frame_name(f).to_string();
            if !tree.has_frame(&f) {
                let frames: Vec<&str> = tree.frames().into_iter().collect();
                return Err(input(
                    path,
                    format!(
                        "the fixed frame {f:?} is not in the tf tree; its frames are: {}",
                        list(&frames)
                    ),
                ));
            }
            f
        }
        (None, Some((parent, _))) if plan.odom.is_some() => parent.clone(),
        _ => default_fixed_frame(&tree, &sensor_frames).ok_or_else(|| {
            input(path, {
                let frame = sensor_frames.first().map(String::as_str).unwrap_or("");
                no_path_message(&tree, "map", frame, &topic_of_frame(frame))
            })
        })?,
    };
    // A frame the tree never connects is an error, not a skip: every scan would go.
    for frame in &sensor_frames {
        if !tree.connected(&fixed, frame) {
            return Err(input(
                path,
                no_path_message(&tree, &fixed, frame, &topic_of_frame(frame)),
            ));
        }
    }

    let mut placed: Vec<(i64, usize, u64, Scan, BagOrigin)> = Vec::new();
    let pose_at =
        |frame: &str, stamp: i64, skips: &mut BagSkips| match tree.lookup(&fixed, frame, stamp) {
            Ok(t) => Some(t.planar()),
            Err(LookupError::BeforeFirst { .. }) => {
                skips.before_first_pose += 1;
                None
            }
            Err(LookupError::AfterLast { .. }) => {
                skips.after_last_pose += 1;
                None
            }
            Err(LookupError::NoPath) => {
                skips.no_tf_path += 1;
                None
            }
        };
    // cos 45°: the limit of tilt for a sensor's plane or axis.
    let level = std::f64::consts::FRAC_1_SQRT_2;
    if let Some(sensor) = laser_index {
        for s in &c.lasers {
            if !laser_ok(&s.msg) {
                skips.bad_geometry += 1;
                continue;
            }
            let Some(p) = pose_at(frame_name(&s.msg.header.frame_id), s.stamp, &mut skips) else {
                continue;
            };
            if p.up.abs() < level {
                skips.tilted += 1;
                continue;
            }
            // Upside down, the scan turns the other way round in the fixed frame.
            let flip = if p.up < 0.0 { -1.0 } else { 1.0 };
            let scan = Scan {
                pose: p.pose,
                sensor,
                layout: Some(FanLayout {
                    start: flip * s.msg.angle_min as f64,
                    increment: flip * s.msg.angle_increment as f64,
                }),
                line_max_range: Some(s.msg.range_max as f64),
                ranges: s.msg.ranges.iter().map(|&r| Some(r)).collect(),
            };
            placed.push((s.stamp, sensor, s.index, scan, origin(s)));
        }
    }
    for r in &c.ranges {
        let frame = frame_name(&r.msg.header.frame_id);
        let (true, Some(&sensor)) = (range_ok(&r.msg), range_index.get(frame)) else {
            skips.bad_geometry += 1;
            continue;
        };
        let Some(p) = pose_at(frame, r.stamp, &mut skips) else {
            continue;
        };
        if p.x_elevation.abs() > level {
            skips.tilted += 1;
            continue;
        }
        let reading: Reading = if r.msg.range == f32::NEG_INFINITY {
            skips.too_close_readings += 1;
            None
        } else {
            Some(r.msg.range)
        };
        let scan = Scan {
            pose: p.pose,
            sensor,
            layout: None,
            line_max_range: Some(r.msg.max_range as f64),
            ranges: vec![reading],
        };
        placed.push((r.stamp, sensor, r.index, scan, origin(r)));
    }
    // Stamp order; ties by sensor and message order, so the result does not depend on
    // the storage's order.
    placed.sort_by_key(|p| (p.0, p.1, p.2));
    if placed.is_empty() {
        let read = c.lasers.len() + c.ranges.len();
        return Err(input(
            path,
            format!(
                "none of the {read} scans could be placed in frame {fixed:?}: {skips}; poses come from {poses_from}"
            ),
        ));
    }
    let (scans, origins) = placed.into_iter().map(|p| (p.3, p.4)).unzip();
    Ok(BagData {
        path: path.to_path_buf(),
        storage: files.storage,
        robot,
        scans,
        origins,
        skipped: skips,
        fixed_frame: fixed,
        poses_from,
    })
}

fn origin<T>(s: &Stamped<T>) -> BagOrigin {
    BagOrigin {
        topic: s.topic.clone(),
        index: s.index + 1,
        stamp: s.stamp,
    }
}
