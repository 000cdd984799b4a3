//! `conegrid perturb`: a raw-odometry variant of a log with corrected poses, its truth as a
//! TUM trajectory and its ground-truth relations. The work is [`conegrid::sim::odometry`];
//! this parses the flags, writes the files atomically and reports.

use anyhow::{bail, Context, Result};
use clap::Args;
use conegrid::io::trajectory::{self, TimedPose};
use conegrid::io::{self, carmen, output, ReadOptions};
use conegrid::scan::Pose2;
use conegrid::sim::odometry::{self, OdometryDrift, OdometryNoise, RelationSpec};
use std::path::PathBuf;

/// `conegrid perturb`.
#[derive(Args, Debug, Clone)]
pub struct PerturbArgs {
    /// A log with corrected poses whose scans are FLASER lines (the *-gfs CARMEN logs);
    /// its poses are the truth.
    #[arg(value_name = "LOG")]
    pub log: PathBuf,
    /// Seed of the odometry noise.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub seed: u64,
    /// Zero-mean noise, standard deviations proportional to each step's motion: `none`,
    /// `default` or key=value items over the defaults: trans (per-axis error per metre),
    /// rot (heading error per radian turned), rot_per_m (heading error per metre; `deg`
    /// for degrees).
    #[arg(
        long,
        value_name = "SPEC",
        default_value = "trans=0.05,rot=0.05,rot_per_m=0.5deg"
    )]
    pub noise: String,
    /// Systematic drift: `none`, `default` or key=value items over the defaults: scale
    /// (factor on distance), rot_scale (factor on turns), bias (heading per metre, `deg`
    /// for degrees).
    #[arg(
        long,
        value_name = "SPEC",
        default_value = "scale=1.02,rot_scale=1.01,bias=0.3deg"
    )]
    pub drift: String,
    /// The corrupted log to write (CARMEN FLASER lines).
    #[arg(long, short = 'o', value_name = "OUT.log")]
    pub out: PathBuf,
    /// Also write the true poses as a TUM trajectory (`t x y z qx qy qz qw`).
    #[arg(long, value_name = "TRUTH.tum")]
    pub truth_out: Option<PathBuf>,
    /// Also write ground-truth relations in the Freiburg format
    /// (`t1 t2 x y z roll pitch yaw`, the second pose in the first's frame).
    #[arg(long, value_name = "RELATIONS")]
    pub relations_out: Option<PathBuf>,
    /// Relations: a key scan after this many metres of true travel ...
    #[arg(long, value_name = "M", default_value_t = RelationSpec::default().step_distance)]
    pub relation_step: f64,
    /// ... or this many degrees of turning.
    #[arg(long, value_name = "DEG", default_value_t = RelationSpec::default().step_rotation.to_degrees().round())]
    pub relation_step_deg: f64,
    /// Revisit relations join key scans at most this many metres apart ...
    #[arg(long, value_name = "M", default_value_t = RelationSpec::default().revisit_radius)]
    pub revisit_radius: f64,
    /// ... and this many degrees apart in heading ...
    #[arg(long, value_name = "DEG", default_value_t = RelationSpec::default().revisit_heading.to_degrees().round())]
    pub revisit_heading_deg: f64,
    /// ... with at least this many metres of travel between them.
    #[arg(long, value_name = "M", default_value_t = RelationSpec::default().revisit_gap)]
    pub revisit_gap: f64,
    /// Print the summary as one JSON line.
    #[arg(long)]
    pub json: bool,
}

impl PerturbArgs {
    fn relation_spec(&self) -> Result<RelationSpec> {
        let spec = RelationSpec {
            step_distance: self.relation_step,
            step_rotation: self.relation_step_deg.to_radians(),
            revisit_radius: self.revisit_radius,
            revisit_heading: self.revisit_heading_deg.to_radians(),
            revisit_gap: self.revisit_gap,
        };
        for (flag, value) in [
            ("--relation-step", spec.step_distance),
            ("--relation-step-deg", self.relation_step_deg),
            ("--revisit-radius", spec.revisit_radius),
            ("--revisit-heading-deg", self.revisit_heading_deg),
            ("--revisit-gap", spec.revisit_gap),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                bail!("{flag} must be a non-negative number, got {value}");
            }
        }
        Ok(spec)
    }
}

/// Runs `conegrid perturb`.
pub fn run(args: &PerturbArgs) -> Result<()> {
    let noise = OdometryNoise::parse(&args.noise).context("--noise")?;
    let drift = OdometryDrift::parse(&args.drift).context("--drift")?;
    let spec = args.relation_spec()?;
    let log = io::read_log(&args.log, &[], &ReadOptions::default())?;
    let truth: Vec<Pose2> = log.scans.iter().map(|s| s.pose).collect();
    let stamps: Vec<Option<f64>> = log.scans.iter().map(|s| s.time).collect();
    let (times, times_note) = match odometry::usable_times(&stamps) {
        Some(times) => (times, "the log's own".to_string()),
        None => (
            odometry::synthetic_times(truth.len()),
            "synthetic (scan i at i/10 s): the log's timestamps are missing or do not strictly increase".to_string(),
        ),
    };
    let raw = odometry::perturb(&truth, &noise, &drift, args.seed);

    let header = vec![
        format!(
            "conegrid perturb {}: raw-odometry variant, seed {}, noise {}, drift {}",
            args.log.display(),
            args.seed,
            args.noise,
            args.drift
        ),
        format!("times: {times_note}"),
    ];
    let mut text = String::new();
    for line in &header {
        text.push_str("# ");
        text.push_str(line);
        text.push('\n');
    }
    for (k, scan) in log.scans.iter().enumerate() {
        carmen::write_scan_flaser(&mut text, scan, raw[k], times[k])
            .with_context(|| format!("{}:{}", args.log.display(), log.origins[k]))?;
    }
    output::write_file(&args.out, |w| w.write_all(text.as_bytes()))?;

    let timed_truth: Vec<TimedPose> = times
        .iter()
        .zip(&truth)
        .map(|(&time, &pose)| TimedPose { time, pose })
        .collect();
    if let Some(path) = &args.truth_out {
        trajectory::write_tum_file(path, &header, &timed_truth)?;
    }
    let found = odometry::relations(&times, &truth, &spec);
    if let Some(path) = &args.relations_out {
        let mut rel_header = header.clone();
        rel_header.push(format!(
            "{} local relations (key scans every {} m or {}°), then {} revisits (within {} m and {}° after {} m of travel)",
            found.local,
            args.relation_step,
            args.relation_step_deg,
            found.revisits,
            args.revisit_radius,
            args.revisit_heading_deg,
            args.revisit_gap
        ));
        trajectory::write_relations_file(path, &rel_header, &found.relations)?;
    }

    let (last_truth, last_raw) = (truth.last(), raw.last());
    let (end_m, end_deg) = match (last_truth, last_raw) {
        (Some(t), Some(r)) => (
            (t.x - r.x).hypot(t.y - r.y),
            conegrid::scan::wrap_angle(r.theta - t.theta)
                .to_degrees()
                .abs(),
        ),
        _ => (0.0, 0.0),
    };
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "log": args.log.display().to_string(),
                "scans": truth.len(),
                "seed": args.seed,
                "synthetic_times": times_note != "the log's own",
                "end_error_m": end_m,
                "end_error_deg": end_deg,
                "local_relations": found.local,
                "revisit_relations": found.revisits,
                "out": args.out.display().to_string(),
            })
        );
    } else {
        let mut wrote = vec![args.out.display().to_string()];
        wrote.extend(args.truth_out.iter().map(|p| p.display().to_string()));
        wrote.extend(args.relations_out.iter().map(|p| p.display().to_string()));
        println!(
            "Perturbed the odometry of {} scans of {} (seed {}): the last pose is {end_m:.2} m and {end_deg:.1}° off the truth. \
             Times: {times_note}. {} local and {} revisit relations. Wrote {}.",
            truth.len(),
            args.log.display(),
            args.seed,
            found.local,
            found.revisits,
            wrote.join(", ")
        );
    }
    Ok(())
}
