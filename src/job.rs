//! A mapping job, as `conegrid map` runs it and as an embedder can: inputs read and
//! checked in full first (text logs, or a ROS 2 bag with feature `bag`), then mapped in
//! order into a [`Mapper`], optionally through the [`Localizer`] with loop closure, with
//! the pose each scan went in at.
//!
//! Reading everything before mapping anything means a bad line late in the last log costs
//! nothing but the error; every error names where its scan came from (`file:line`, or the
//! bag's topic and message). The command line adds flags, a progress bar and the summary;
//! the work is here, so both give the same map.

use crate::error::{Error, Result};
use crate::io::trajectory::TimedPose;
use crate::io::{self, LogData, LogFormat, ReadOptions};
use crate::matching::{
    self, Fallback, Localizer, LoopClosureConfig, LoopStats, MatchStats, MatcherConfig,
};
use crate::scan::{Pose2, Scan};
use crate::sensor::Robot;
use crate::Mapper;
use std::path::{Path, PathBuf};

/// One input of a job, read and checked: a text log or a ROS 2 bag's scans.
#[derive(Clone, Debug)]
pub struct Input {
    /// The file or bag, as given.
    pub path: PathBuf,
    /// The scans, in the order they are mapped.
    pub scans: Vec<Scan>,
    /// Where each scan came from, for error messages (`file:line`, `/scan message 12`).
    pub origins: Vec<String>,
    /// Malformed lines skipped ([`ReadOptions::skip_bad_lines`]).
    pub skipped_bad_lines: usize,
    /// What a bag reader skipped, in words; empty for text logs.
    pub skip_note: String,
}

impl Input {
    /// A text log's scans, each labelled `file:line`.
    pub fn from_log(log: LogData) -> Input {
        let origins = log
            .origins
            .iter()
            .map(|line| format!("{}:{line}", log.path.display()))
            .collect();
        Input {
            path: log.path,
            scans: log.scans,
            origins,
            skipped_bad_lines: log.skipped_bad_lines,
            skip_note: String::new(),
        }
    }

    /// Where scan `i` came from (the input's path when it has no label).
    pub fn origin(&self, i: usize) -> String {
        self.origins
            .get(i)
            .cloned()
            .unwrap_or_else(|| self.path.display().to_string())
    }
}

/// Whether `paths` name one ROS 2 bag (which brings its own robot) or text logs only.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Sources {
    /// One bag: its sensors, mounts and poses come from the bag.
    Bag(PathBuf),
    /// Text logs, mapped in the order given, for one robot.
    Logs(Vec<PathBuf>),
}

impl Sources {
    /// Sorts `paths` into one bag or text logs; a bag among other inputs is an error (its
    /// robot cannot be shared with logs a sensor description covers).
    pub fn of(paths: &[PathBuf]) -> Result<Sources> {
        if paths.is_empty() {
            return Err(Error::Config("no input: give a log or a bag".into()));
        }
        let is_bag = |p: &PathBuf| {
            #[cfg(feature = "bag")]
            return crate::io::bag::is_bag(p);
            #[cfg(not(feature = "bag"))]
            {
                let _ = p;
                false
            }
        };
        if !paths.iter().any(is_bag) {
            return Ok(Sources::Logs(paths.to_vec()));
        }
        if paths.len() > 1 {
            return Err(Error::Config(
                "a ROS 2 bag is mapped on its own: give one bag, or text logs only".into(),
            ));
        }
        Ok(Sources::Bag(paths[0].clone()))
    }
}

/// Reads every text log in `paths` for one robot. `robot_for` is given the format of the
/// first log (`opts.format`, or sniffed) and returns the robot to map with; its sensor
/// names are what the line format refers to. With `opts.skip_bad_lines`, a scan whose
/// beam count its sensor does not have is skipped as a malformed line.
pub fn read_logs<E: From<Error>>(
    paths: &[PathBuf],
    opts: &ReadOptions,
    robot_for: impl FnOnce(Option<LogFormat>) -> std::result::Result<Robot, E>,
) -> std::result::Result<(Robot, Vec<Input>), E> {
    let files = paths
        .iter()
        .map(|p| io::read_log_bytes(p).map(|bytes| (p, bytes)))
        .collect::<Result<Vec<_>>>()?;
    let first_format = match (opts.format, files.first()) {
        (Some(format), _) => Some(format),
        (None, Some((path, bytes))) => io::sniff_format(path, bytes)?,
        (None, None) => None,
    };
    let robot = robot_for(first_format)?;
    let names: Vec<String> = robot.sensors.iter().map(|s| s.name.clone()).collect();
    let inputs = files
        .iter()
        .map(|(path, bytes)| {
            let mut log = io::parse_log(path, bytes, &names, opts)?;
            if opts.skip_bad_lines {
                skip_wrong_beam_counts(&mut log, &robot);
            }
            Ok(Input::from_log(log))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((robot, inputs))
}

/// A bag's scans as one input, and the robot it brings (sensors with zero mounts: every
/// scan carries its sensor's pose, see [`crate::io::bag`]).
#[cfg(feature = "bag")]
#[cfg_attr(docsrs, doc(cfg(feature = "bag")))]
pub fn read_bag(path: &Path, opts: &crate::io::bag::BagOptions) -> Result<(Robot, Input)> {
    let data = crate::io::bag::read_bag(path, opts)?;
    let origins = data.origins.iter().map(|o| o.to_string()).collect();
    // Only what was skipped: the scans read are the scans mapped, which a job reports.
    let skipped = data.skipped.to_string();
    let skip_note = skipped
        .strip_prefix("skipped ")
        .map(str::to_string)
        .unwrap_or_default();
    let input = Input {
        path: path.to_path_buf(),
        scans: data.scans,
        origins,
        skipped_bad_lines: 0,
        skip_note,
    };
    Ok((data.robot, input))
}

/// The reader knows sensor names only; the beam count is the robot's.
fn skip_wrong_beam_counts(log: &mut LogData, robot: &Robot) {
    let fits = |scan: &Scan| {
        let expected = robot.sensors.get(scan.sensor).and_then(|s| s.beam_count());
        expected.is_none_or(|n| n == scan.ranges.len())
    };
    let keep: Vec<bool> = log.scans.iter().map(fits).collect();
    let dropped = keep.iter().filter(|k| !**k).count();
    if dropped == 0 {
        return;
    }
    let mut it = keep.iter();
    log.scans.retain(|_| *it.next().unwrap_or(&true));
    let mut it = keep.iter();
    log.origins.retain(|_| *it.next().unwrap_or(&true));
    log.skipped_bad_lines += dropped;
}

/// Localization while mapping: each scan matched against the map so far, then (unless
/// `loop_closure` is `None`) the pose graph over loop constraints, and the map made again
/// from the corrected poses.
#[derive(Clone, Debug)]
pub struct Localization {
    /// The scan-to-map matcher.
    pub matcher: MatcherConfig,
    /// Loop closure after matching; `None` keeps the matched poses.
    pub loop_closure: Option<LoopClosureConfig>,
}

impl Default for Localization {
    fn default() -> Self {
        Localization {
            matcher: MatcherConfig::default(),
            loop_closure: Some(LoopClosureConfig::default()),
        }
    }
}

/// What a job is at, for a progress display.
#[derive(Clone, Copy, Debug)]
pub enum Progress<'a> {
    /// Starting this input.
    Input(&'a Path),
    /// This many more scans are in the map.
    Scans(usize),
    /// Matching is done; loop closure runs.
    LoopClosure,
}

/// A scan that could not be mapped, with where it came from.
#[derive(Debug, thiserror::Error)]
#[error("{origin}: {error}")]
pub struct JobError {
    /// The scan's origin (`file:line`, a bag message), or the stage.
    pub origin: String,
    /// What went wrong.
    #[source]
    pub error: Error,
}

/// What a job did.
#[derive(Clone, Debug, Default)]
pub struct JobReport {
    /// Scans mapped, over every input.
    pub scans: usize,
    /// The pose every scan went into the map at, in input order: the inputs' own poses
    /// without localization, else the matched (and loop-closed) ones.
    pub poses: Vec<Pose2>,
    /// The matcher's counts, with localization.
    pub matching: Option<MatchStats>,
    /// Every scan that fell back to odometry, with why (score, window, reason).
    pub fallbacks: Vec<Fallback>,
    /// What loop closure did, when it ran.
    pub loop_closure: Option<LoopStats>,
    /// Warnings the mapper gave (e.g. that `auto` moved to the CPU).
    pub notes: Vec<String>,
}

/// Maps `inputs` in order into `mapper`: in batches of the mapper's size, or one scan at
/// a time through a [`Localizer`] with `localization`. `progress` hears of each input and
/// each batch; notes the mapper gives are returned in the report.
pub fn run(
    mapper: &mut Mapper,
    inputs: &[Input],
    localization: Option<&Localization>,
    progress: impl FnMut(Progress<'_>),
) -> std::result::Result<JobReport, JobError> {
    run_watched(mapper, inputs, localization, progress, None)
}

/// What watches a job while it maps (a live view, `crate::view` with the `foxglove`
/// feature): called with the mapper after every batch, or every localized scan, with
/// the scans that just went in.
pub struct Watch<'w> {
    /// The most scans inserted between two calls, so the watcher sees the map grow.
    pub chunk: usize,
    /// The call; an error stops the job.
    pub after: &'w mut dyn FnMut(&mut Mapper, &[Scan]) -> Result<()>,
}

/// [`run`], with `watch` called as it maps.
pub fn run_watched(
    mapper: &mut Mapper,
    inputs: &[Input],
    localization: Option<&Localization>,
    mut progress: impl FnMut(Progress<'_>),
    mut watch: Option<Watch<'_>>,
) -> std::result::Result<JobReport, JobError> {
    let mut report = JobReport::default();
    let mut localizer = match localization {
        Some(l) => Some(Localizer::new(l.matcher.clone()).map_err(|error| JobError {
            origin: "matcher".into(),
            error,
        })?),
        None => None,
    };
    let batch = match &watch {
        Some(w) => mapper.config().batch_scans.min(w.chunk),
        None => mapper.config().batch_scans,
    }
    .max(1);
    for input in inputs {
        progress(Progress::Input(&input.path));
        let failed = |i: usize, error: Error| JobError {
            origin: input.origin(i),
            error,
        };
        if let Some(localizer) = &mut localizer {
            for (i, scan) in input.scans.iter().enumerate() {
                let pose = localizer.insert(mapper, scan).map_err(|e| failed(i, e))?;
                report.poses.push(pose);
                progress(Progress::Scans(1));
                if let Some(w) = &mut watch {
                    (w.after)(mapper, std::slice::from_ref(scan)).map_err(|e| failed(i, e))?;
                }
            }
        } else {
            for (k, chunk) in input.scans.chunks(batch).enumerate() {
                mapper
                    .insert(chunk)
                    .map_err(|e| failed(k * batch + e.index, e.error))?;
                report.notes.extend(mapper.take_notes());
                progress(Progress::Scans(chunk.len()));
                if let Some(w) = &mut watch {
                    (w.after)(mapper, chunk).map_err(|e| failed(k * batch, e))?;
                }
            }
            report.poses.extend(input.scans.iter().map(|s| s.pose));
        }
        report.scans += input.scans.len();
    }
    report.notes.extend(mapper.take_notes());
    if let (Some(localizer), Some(l)) = (&localizer, localization) {
        report.matching = Some(*localizer.stats());
        report.fallbacks = localizer.fallbacks().to_vec();
        if let Some(loops) = &l.loop_closure {
            progress(Progress::LoopClosure);
            let scans: Vec<Scan> = inputs
                .iter()
                .flat_map(|i| i.scans.iter().cloned())
                .collect();
            let stats = close_loops_and_remap(mapper, &l.matcher, loops, &scans, &mut report.poses)
                .map_err(|error| JobError {
                    origin: "loop closure".into(),
                    error,
                })?;
            report.loop_closure = Some(stats);
        }
    }
    Ok(report)
}

/// Loop closure over the matched `poses` of `scans`: the corrected poses replace `poses`
/// and the map is made again from them (cleared, then every scan at its corrected pose).
pub fn close_loops_and_remap(
    mapper: &mut Mapper,
    matcher: &MatcherConfig,
    loops: &LoopClosureConfig,
    scans: &[Scan],
    poses: &mut Vec<Pose2>,
) -> Result<LoopStats> {
    let config = mapper.config().clone();
    let (corrected, stats) = matching::close_loops(&config, matcher, loops, scans, poses)?;
    mapper.clear()?;
    let placed: Vec<Scan> = scans
        .iter()
        .zip(&corrected)
        .map(|(s, p)| Scan {
            pose: *p,
            ..s.clone()
        })
        .collect();
    mapper.insert(&placed).map_err(|e| e.error)?;
    *poses = corrected;
    Ok(stats)
}

/// The trajectory of a job: each scan's time with the pose it went in at. Every scan needs
/// a timestamp; the error names the first without one.
pub fn timed_poses(inputs: &[Input], poses: &[Pose2]) -> Result<Vec<TimedPose>> {
    let scans = inputs
        .iter()
        .flat_map(|input| (0..input.scans.len()).map(move |i| (input, i)));
    scans
        .zip(poses)
        .map(|((input, i), pose)| {
            let time = input.scans[i].time.ok_or_else(|| {
                Error::BadScan(format!(
                    "{}: a trajectory needs a timestamp for every scan; this one has none",
                    input.origin(i)
                ))
            })?;
            Ok(TimedPose { time, pose: *pose })
        })
        .collect()
}

/// Which scan lies farthest from the others (from the median position of all poses), in
/// words: the one that stretched the map, usually a bad pose.
pub fn farthest_scan(inputs: &[Input]) -> String {
    let all: Vec<(&Input, usize)> = inputs
        .iter()
        .flat_map(|l| (0..l.scans.len()).map(move |i| (l, i)))
        .collect();
    let median = |f: &dyn Fn(&Scan) -> f64| {
        let mut v: Vec<f64> = all.iter().map(|(l, i)| f(&l.scans[*i])).collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(0.0)
    };
    let (mx, my) = (median(&|s| s.pose.x), median(&|s| s.pose.y));
    let distance = |(l, i): &(&Input, usize)| {
        let p = &l.scans[*i].pose;
        (p.x - mx).hypot(p.y - my)
    };
    let Some((input, i)) = all
        .iter()
        .max_by(|a, b| distance(a).total_cmp(&distance(b)))
    else {
        return "no scan was mapped".into();
    };
    let scan = &input.scans[*i];
    let time = scan
        .time
        .map(|t| format!(", time {t} s"))
        .unwrap_or_default();
    format!(
        "the scan farthest from the others is {} (scan {} of {}{time}) at pose x {:.3} m, y {:.3} m, heading {:.1}°, {:.1} m from the median position ({mx:.1}, {my:.1})",
        input.origin(*i),
        i + 1,
        input.scans.len(),
        scan.pose.x,
        scan.pose.y,
        scan.pose.theta.to_degrees(),
        (scan.pose.x - mx).hypot(scan.pose.y - my),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{BackendChoice, MapperConfig};

    fn intel() -> (Robot, Vec<Input>) {
        let paths = [PathBuf::from("data/intel-corrected.log.gz")];
        read_logs(&paths, &ReadOptions::default(), |format| {
            assert_eq!(format, Some(LogFormat::Carmen));
            Robot::preset("lidar")
        })
        .unwrap()
    }

    #[test]
    fn a_job_maps_what_inserting_the_scans_maps() {
        let (robot, inputs) = intel();
        let mut config = MapperConfig::new(robot);
        config.backend = BackendChoice::Cpu;
        let mut by_job = Mapper::new(config.clone()).unwrap();
        let mut seen = 0;
        let report = run(&mut by_job, &inputs, None, |p| {
            if let Progress::Scans(n) = p {
                seen += n
            }
        })
        .unwrap();
        let mut by_hand = Mapper::new(config).unwrap();
        by_hand.insert(&inputs[0].scans).unwrap();
        assert_eq!(report.scans, 910);
        assert_eq!(seen, 910);
        assert_eq!(report.poses.len(), 910);
        assert_eq!(
            by_job.map().unwrap().observed_cells(),
            by_hand.map().unwrap().observed_cells()
        );
    }

    #[test]
    fn a_bad_scan_is_named_by_its_line() {
        let (robot, mut inputs) = intel();
        inputs[0].scans[3].pose.x = f64::NAN;
        let mut config = MapperConfig::new(robot);
        config.backend = BackendChoice::Cpu;
        let mut mapper = Mapper::new(config).unwrap();
        let e = run(&mut mapper, &inputs, None, |_| {}).unwrap_err();
        assert_eq!(e.origin, inputs[0].origins[3]);
        assert!(e.origin.starts_with("data/intel-corrected.log.gz:"), "{e}");
    }

    #[test]
    fn a_bag_goes_alone() {
        let logs = Sources::of(&["a.log".into(), "b.log".into()]).unwrap();
        assert_eq!(logs, Sources::Logs(vec!["a.log".into(), "b.log".into()]));
        assert!(Sources::of(&[]).is_err());
        #[cfg(feature = "bag")]
        {
            let bag = PathBuf::from("tests/fixtures/rosbag2/turtlebot60_sqlite3");
            assert_eq!(
                Sources::of(std::slice::from_ref(&bag)).unwrap(),
                Sources::Bag(bag.clone())
            );
            assert!(Sources::of(&[bag, "a.log".into()]).is_err());
        }
    }
}
