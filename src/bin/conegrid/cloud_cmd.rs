//! `conegrid map` (and `bench`) for 3-D point clouds: a folder of PCD or KITTI `.bin`
//! files with a pose file (`--poses`), or a ROS 2 bag's PointCloud2 topics. Everything is
//! read and checked before anything is mapped, so a bad file late in a sequence costs
//! only the error; the map files are written as for logs.

use crate::flags::{MapArgs, MapRun};
use anyhow::{anyhow, bail, Result};
use conegrid::io::cloud_seq::read_cloud_sequence;
use conegrid::Cloud;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The clouds of one `map` run, read and placed.
pub(crate) struct CloudInput {
    pub(crate) path: PathBuf,
    pub(crate) clouds: Vec<Cloud>,
    /// Where each cloud came from, for error messages (its file, or bag topic and message).
    pub(crate) origins: Vec<String>,
    /// What was skipped (bags) or noted (sequences), in words; empty if nothing.
    pub(crate) note: String,
}

/// Whether `map`'s inputs are clouds: `--poses` was given, the one input is a folder that
/// is not a bag, or it is a bag with PointCloud2 topics to map (see
/// [`crate::bag_cmd::BagArgs::wants_clouds`]).
pub(crate) fn wants_clouds(
    paths: &[PathBuf],
    poses: Option<&Path>,
    bag: &crate::bag_cmd::BagArgs,
) -> Result<bool> {
    if poses.is_some() {
        return Ok(true);
    }
    match paths {
        [one] if crate::bag_cmd::is_bag(one) => bag.wants_clouds(one),
        // A folder that is not a bag can only be a cloud sequence (which then asks for
        // its poses).
        [one] if one.is_dir() => Ok(true),
        _ => Ok(false),
    }
}

/// Reads the clouds: a sequence (folder or file of clouds with `poses`) or a bag.
pub(crate) fn load_clouds(
    paths: &[PathBuf],
    poses: Option<&Path>,
    calib: Option<&Path>,
    bag: &crate::bag_cmd::BagArgs,
) -> Result<CloudInput> {
    let [path] = paths else {
        bail!(
            "point clouds are mapped from one folder of .pcd/.bin files (with --poses) or one bag, got {} inputs",
            paths.len()
        );
    };
    if crate::bag_cmd::is_bag(path) {
        if poses.is_some() {
            bail!("--poses is for folders of cloud files; a bag brings its poses in /tf");
        }
        let (clouds, origins, note) = crate::bag_cmd::load_bag_clouds(path, bag)?;
        return Ok(CloudInput {
            path: path.clone(),
            clouds,
            origins,
            note,
        });
    }
    let Some(poses) = poses else {
        bail!(
            "{}: is a directory, and not a bag: a folder of point clouds needs --poses FILE with each file's pose (a text log is a file)",
            path.display()
        );
    };
    let seq = read_cloud_sequence(path, poses, calib)?;
    let origins = seq
        .frames
        .iter()
        .map(|f| f.path.display().to_string())
        .collect();
    let clouds = seq.frames.into_iter().map(Cloud::from).collect();
    Ok(CloudInput {
        path: path.clone(),
        clouds,
        origins,
        note: seq.notes.join("; "),
    })
}

/// Maps the clouds and writes the map files, then reports as `map` does for logs.
pub(crate) fn map_clouds(args: &MapArgs, run: MapRun, input: CloudInput) -> Result<()> {
    if args.matching.enabled {
        bail!("--match corrects planar scans; clouds are mapped at their given poses");
    }
    if args.poses_out.is_some() {
        bail!("--poses-out writes the poses of planar scans; a cloud sequence has its pose file already");
    }
    let started = Instant::now();
    let mut mapper = crate::start_mapper(args.resume.as_deref(), run.config)?;
    let total = input.clouds.len();
    let bar = crate::progress_bar(args.quiet, total, "clouds")?;
    bar.set_message(input.path.display().to_string());
    let mapping_started = Instant::now();
    // Batches of a few clouds: progress moves, and the mapper's own batching decides.
    let step = 8;
    let mut view = args.view.start(mapper.config().resolution)?;
    let mut done = 0;
    for (k, chunk) in input.clouds.chunks(step).enumerate() {
        mapper.insert_clouds(chunk).map_err(|e| {
            let origin = input
                .origins
                .get(k * step + e.index)
                .cloned()
                .unwrap_or_else(|| input.path.display().to_string());
            anyhow!("{origin}: {}", e.error)
        })?;
        for note in mapper.take_notes() {
            bar.suspend(|| eprintln!("warning: {note}"));
        }
        bar.inc(chunk.len() as u64);
        done += chunk.len();
        if let Some(view) = &mut view {
            view.after_clouds(&mut mapper, chunk, done, total)?;
        }
    }
    mapper.map()?;
    let mapping_seconds = mapping_started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let bounds = args.raster.to_bounds(mapper.config().resolution)?;
    let (raster, written) =
        crate::write_map_files(&mut mapper, &args.out, run.occupied_threshold, &bounds)?;
    crate::write_costmap_files(
        args,
        &mapper,
        &raster,
        run.occupied_threshold,
        view.as_mut(),
    )?;
    args.view.finish(view, &mut mapper, total)?;
    let stats = *mapper.stats();
    let p = &stats.points;
    let res = mapper.config().resolution;
    let seconds = started.elapsed().as_secs_f64();
    if args.json {
        let line = serde_json::json!({
            "backend": mapper.backend_note(),
            "input": input.path.display().to_string(),
            "clouds": total,
            "points": p,
            "beams": stats.beams,
            "cell_updates": stats.cell_updates,
            "mapping_seconds": mapping_seconds,
            "seconds": seconds,
            "width": raster.width,
            "height": raster.height,
            "resolution": res,
            "note": input.note,
            "out": written.yaml.display().to_string(),
        });
        println!("{line}");
    } else {
        let note = if input.note.is_empty() {
            String::new()
        } else {
            format!(" ({})", input.note)
        };
        println!(
            "Mapped {total} clouds from {} on {}{note}: {} points, {} marked, {} beyond the mark range (clear only), \
             {} below and {} above the band, {} nearer than the min range, {} not finite. \
             {} rays, {} cell updates in {:.3} s of mapping ({:.2} M points/s; {:.3} s in all). \
             Map: {} x {} cells at {res} m. Wrote {}, .yaml, .png, .npy and .state.json.",
            input.path.display(),
            mapper.backend_note(),
            p.points,
            p.marked,
            p.beyond_mark_range,
            p.below_band,
            p.above_band,
            p.too_near,
            p.non_finite,
            stats.beams.beams,
            stats.cell_updates,
            mapping_seconds,
            p.points as f64 / mapping_seconds.max(1e-9) / 1e6,
            seconds,
            raster.width,
            raster.height,
            written.pgm.display(),
        );
    }
    Ok(())
}
