//! Topic selection: which topics of a bag [`read_bag`](super::read_bag) and
//! [`read_bag_clouds`](super::read_bag_clouds) read, checking every topic the caller asked
//! for (it exists, has a type conegrid decodes, is CDR) so that a wrong flag fails with the
//! bag's actual choices in the message.

use super::msgs::MsgKind;
use super::storage::{Topic, TopicCount};
use super::tf::frame_name;
use super::{input, list, BagOptions};
use crate::error::Result;
use std::path::Path;

/// The topics to read.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Plan {
    pub laser: Option<String>,
    pub ranges: Vec<String>,
    pub clouds: Vec<String>,
    pub odom: Option<String>,
    pub tf_dynamic: Vec<String>,
    pub tf_static: Vec<String>,
}

impl Plan {
    pub fn kind_of(&self, topic: &str) -> Option<MsgKind> {
        if self.laser.as_deref() == Some(topic) {
            Some(MsgKind::LaserScan)
        } else if self.ranges.iter().any(|t| t == topic) {
            Some(MsgKind::Range)
        } else if self.clouds.iter().any(|t| t == topic) {
            Some(MsgKind::PointCloud2)
        } else if self.odom.as_deref() == Some(topic) {
            Some(MsgKind::Odometry)
        } else if self
            .tf_dynamic
            .iter()
            .chain(&self.tf_static)
            .any(|t| t == topic)
        {
            Some(MsgKind::TfMessage)
        } else {
            None
        }
    }
}

pub(crate) fn is_cdr(topic: &Topic) -> bool {
    topic.serialization_format.eq_ignore_ascii_case("cdr")
        || topic.serialization_format.eq_ignore_ascii_case("ros2msg")
}

/// The topics of kind `k`, in the bag's order.
fn of_kind(topics: &[(Topic, TopicCount)], k: MsgKind) -> Vec<&str> {
    topics
        .iter()
        .filter(|(t, _)| MsgKind::from_type_name(&t.msg_type) == Some(k))
        .map(|(t, _)| t.name.as_str())
        .collect()
}

/// Checks that the topic `name` is in the bag, of kind `want`, in CDR; `option` says
/// where the name came from, for the error.
fn check(
    path: &Path,
    topics: &[(Topic, TopicCount)],
    name: &str,
    want: MsgKind,
    option: &str,
) -> Result<String> {
    let of_kind = |k: MsgKind| of_kind(topics, k);
    let Some((topic, _)) = topics.iter().find(|(t, _)| t.name == name) else {
        let same = of_kind(want);
        let all: Vec<&str> = topics.iter().map(|(t, _)| t.name.as_str()).collect();
        return Err(input(
            path,
            format!(
                "there is no topic {name:?} in the bag ({option}); its {} topics are: {}; all topics: {}",
                want.type_name(),
                list(&same),
                list(&all)
            ),
        ));
    };
    match MsgKind::from_type_name(&topic.msg_type) {
        Some(k) if k == want => {}
        Some(_) => {
            return Err(input(
                path,
                format!(
                    "topic {name} has type {}, but {option} needs {}",
                    topic.msg_type,
                    want.type_name()
                ),
            ))
        }
        None => {
            return Err(input(
                path,
                format!(
                    "topic {name} has message type {:?}, which conegrid cannot decode ({option} needs {}); \
                     conegrid reads {}",
                    topic.msg_type,
                    want.type_name(),
                    MsgKind::ALL.map(MsgKind::type_name).join(", ")
                ),
            ))
        }
    }
    if !is_cdr(topic) {
        return Err(input(
            path,
            format!(
                "topic {name} is serialized as {:?}; conegrid reads CDR",
                topic.serialization_format
            ),
        ));
    }
    Ok(name.to_string())
}

/// Chooses the topics of [`read_bag`](super::read_bag), checking every one that was asked
/// for.
pub(crate) fn plan(path: &Path, topics: &[(Topic, TopicCount)], opts: &BagOptions) -> Result<Plan> {
    let of_kind = |k: MsgKind| of_kind(topics, k);
    let check = |name: &str, want: MsgKind, option: &str| check(path, topics, name, want, option);
    let lasers = of_kind(MsgKind::LaserScan);
    let laser = match (&opts.scan_topic, opts.range_topics.is_empty()) {
        (Some(t), _) => Some(check(t, MsgKind::LaserScan, "the scan topic option")?),
        (None, false) => None,
        (None, true) => match lasers.as_slice() {
            [] => None,
            [one] => Some(check(one, MsgKind::LaserScan, "the only LaserScan topic")?),
            several => {
                return Err(input(
                    path,
                    format!(
                        "the bag has several LaserScan topics ({}); choose one (scan topic option)",
                        several.join(", ")
                    ),
                ))
            }
        },
    };
    let ranges = if !opts.range_topics.is_empty() {
        opts.range_topics
            .iter()
            .map(|t| check(t, MsgKind::Range, "the range topic option"))
            .collect::<Result<Vec<_>>>()?
    } else if opts.scan_topic.is_none() && laser.is_none() {
        of_kind(MsgKind::Range)
            .into_iter()
            .map(|t| check(t, MsgKind::Range, "a Range topic"))
            .collect::<Result<Vec<_>>>()?
    } else {
        Vec::new()
    };
    if laser.is_none() && ranges.is_empty() {
        let all: Vec<&str> = topics.iter().map(|(t, _)| t.name.as_str()).collect();
        let clouds = of_kind(MsgKind::PointCloud2);
        let clouds = if clouds.is_empty() {
            String::new()
        } else {
            format!(
                " (its PointCloud2 topics, {}, are read as 3-D point clouds, not as scans)",
                clouds.join(", ")
            )
        };
        return Err(input(
            path,
            format!(
                "the bag has no sensor_msgs/msg/LaserScan or sensor_msgs/msg/Range topic to map{clouds}; its topics are: {}",
                list(&all)
            ),
        ));
    }
    poses(
        path,
        topics,
        opts,
        Plan {
            laser,
            ranges,
            ..Plan::default()
        },
    )
}

/// Chooses the topics of [`read_bag_clouds`](super::read_bag_clouds): the cloud topics
/// asked for, or every PointCloud2 topic; a scan or range topic only when one is asked
/// for.
pub(crate) fn plan_clouds(
    path: &Path,
    topics: &[(Topic, TopicCount)],
    opts: &BagOptions,
) -> Result<Plan> {
    let check = |name: &str, want: MsgKind, option: &str| check(path, topics, name, want, option);
    let clouds = if opts.cloud_topics.is_empty() {
        let all = of_kind(topics, MsgKind::PointCloud2);
        if all.is_empty() {
            let names: Vec<&str> = topics.iter().map(|(t, _)| t.name.as_str()).collect();
            return Err(input(
                path,
                format!(
                    "the bag has no sensor_msgs/msg/PointCloud2 topic; its topics are: {}",
                    list(&names)
                ),
            ));
        }
        all.into_iter()
            .map(|t| check(t, MsgKind::PointCloud2, "a PointCloud2 topic"))
            .collect::<Result<Vec<_>>>()?
    } else {
        opts.cloud_topics
            .iter()
            .map(|t| check(t, MsgKind::PointCloud2, "the cloud topic option"))
            .collect::<Result<Vec<_>>>()?
    };
    let laser = match &opts.scan_topic {
        Some(t) => Some(check(t, MsgKind::LaserScan, "the scan topic option")?),
        None => None,
    };
    let ranges = opts
        .range_topics
        .iter()
        .map(|t| check(t, MsgKind::Range, "the range topic option"))
        .collect::<Result<Vec<_>>>()?;
    poses(
        path,
        topics,
        opts,
        Plan {
            laser,
            ranges,
            clouds,
            ..Plan::default()
        },
    )
}

/// Adds the pose topics to `plan` (the odometry asked for, or tf), checking the mount.
fn poses(
    path: &Path,
    topics: &[(Topic, TopicCount)],
    opts: &BagOptions,
    mut plan: Plan,
) -> Result<Plan> {
    let check = |name: &str, want: MsgKind, option: &str| check(path, topics, name, want, option);
    let odom = match &opts.odom_topic {
        Some(t) => Some(check(t, MsgKind::Odometry, "the odometry topic option")?),
        None => None,
    };
    if opts.mount.is_some() && odom.is_none() {
        return Err(input(
            path,
            "a mount gives the lidar's pose on the odometry frame: it needs an odometry topic",
        ));
    }
    if opts.mount.is_some() && plan.laser.is_none() {
        return Err(input(
            path,
            "a mount gives the LaserScan frame's pose; no LaserScan topic is read",
        ));
    }
    plan.odom = odom;
    for (t, _) in topics {
        if MsgKind::from_type_name(&t.msg_type) != Some(MsgKind::TfMessage) || !is_cdr(t) {
            continue;
        }
        match frame_name(&t.name) {
            "tf" if plan.odom.is_none() => plan.tf_dynamic.push(t.name.clone()),
            "tf_static" => plan.tf_static.push(t.name.clone()),
            _ => {}
        }
    }
    Ok(plan)
}
