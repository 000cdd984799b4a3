//! The files that carry simulated clouds to `conegrid map DIR --poses POSES.tum`:
//!
//! - `DIR/clouds/000000.pcd`, `000001.pcd`, ...: one PCD file (v0.7) per cloud, named by
//!   its index, zero-padded so that name order is cloud order. `DATA binary`, fields
//!   `x y z` as little-endian float32, the points in the sensor frame, unorganized
//!   (`HEIGHT 1`), the identity `VIEWPOINT`.
//! - `DIR/poses.tum`: one line per cloud, in cloud order, `stamp x y z qx qy qz qw` (seconds,
//!   metres, a unit quaternion): the world ← sensor pose, which put the cloud's points in
//!   the world. `#` lines before them say how the run was made.
//!
//! Only what a reader needs is written, so the writer is small; the reader is
//! [`crate::io`]'s. All files are written as one set ([`FileSet`]): a failure leaves none of
//! them changed.

use super::CloudLog;
use crate::io::output::FileSet;
use crate::transform::Transform3;
use crate::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The PCD header of a cloud of `points` x y z float32 points, up to and including the
/// `DATA binary` line.
pub fn pcd_header(points: usize) -> String {
    format!(
        "# .PCD v0.7 - Point Cloud Data file format\n\
         VERSION 0.7\n\
         FIELDS x y z\n\
         SIZE 4 4 4\n\
         TYPE F F F\n\
         COUNT 1 1 1\n\
         WIDTH {points}\n\
         HEIGHT 1\n\
         VIEWPOINT 0 0 0 1 0 0 0\n\
         POINTS {points}\n\
         DATA binary\n"
    )
}

/// Writes `points` as a binary PCD file.
pub fn write_pcd(out: &mut dyn Write, points: &[[f32; 3]]) -> std::io::Result<()> {
    out.write_all(pcd_header(points.len()).as_bytes())?;
    let mut body = Vec::with_capacity(points.len() * 12);
    for p in points {
        for v in p {
            body.extend_from_slice(&v.to_le_bytes());
        }
    }
    out.write_all(&body)
}

/// Writes TUM pose lines (`stamp x y z qx qy qz qw`) after `header` as `#` comment lines.
pub fn write_tum(
    out: &mut dyn Write,
    header: &[String],
    poses: &[(f64, Transform3)],
) -> std::io::Result<()> {
    for line in header {
        writeln!(out, "# {line}")?;
    }
    writeln!(out, "# stamp x y z qx qy qz qw")?;
    for (t, p) in poses {
        let [x, y, z] = p.translation;
        let [qx, qy, qz, qw] = p.rotation;
        writeln!(
            out,
            "{t:.6} {x:.9} {y:.9} {z:.9} {qx:.9} {qy:.9} {qz:.9} {qw:.9}"
        )?;
    }
    Ok(())
}

/// The name of cloud `index`'s file.
pub fn cloud_file_name(index: usize) -> String {
    format!("{index:06}.pcd")
}

/// Where a simulation's clouds and poses go under `DIR`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CloudFiles {
    /// `DIR/clouds`.
    pub clouds_dir: PathBuf,
    /// `DIR/clouds/000000.pcd`, ... in cloud order.
    pub pcd: Vec<PathBuf>,
    /// `DIR/poses.tum`.
    pub poses: PathBuf,
}

impl CloudFiles {
    /// The paths of `count` clouds under `dir`.
    pub fn under(dir: &Path, count: usize) -> CloudFiles {
        let clouds_dir = dir.join("clouds");
        CloudFiles {
            pcd: (0..count)
                .map(|i| clouds_dir.join(cloud_file_name(i)))
                .collect(),
            clouds_dir,
            poses: dir.join("poses.tum"),
        }
    }

    /// Creates `DIR` and `DIR/clouds` (`DIR`'s parent must exist, so a typo does not
    /// scatter files), and refuses a `clouds` folder that holds `.pcd` files this run
    /// would not overwrite: a reader of the folder would take them for part of the run.
    pub fn prepare(&self) -> Result<()> {
        let dir = self.clouds_dir.parent().unwrap_or(Path::new("."));
        let parent = dir
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        if !parent.is_dir() {
            return Err(Error::Input {
                path: dir.to_path_buf(),
                message: format!(
                    "the folder it goes in, {}, does not exist",
                    parent.display()
                ),
            });
        }
        std::fs::create_dir_all(&self.clouds_dir).map_err(|e| Error::io(&self.clouds_dir, e))?;
        let entries =
            std::fs::read_dir(&self.clouds_dir).map_err(|e| Error::io(&self.clouds_dir, e))?;
        let mut stale = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| Error::io(&self.clouds_dir, e))?;
            let path = entry.path();
            if path.extension().is_some_and(|e| e == "pcd") && !self.pcd.contains(&path) {
                stale.push(entry.file_name().to_string_lossy().into_owned());
            }
        }
        if !stale.is_empty() {
            stale.sort();
            return Err(Error::Input {
                path: self.clouds_dir.clone(),
                message: format!(
                    "holds {} .pcd file(s) this run would not overwrite (first: {}); a folder of clouds must be one run's: give an empty --out or remove them",
                    stale.len(),
                    stale[0]
                ),
            });
        }
        let mut targets: Vec<&Path> = vec![&self.poses];
        targets.extend(self.pcd.iter().map(PathBuf::as_path));
        FileSet::prepare(&targets)
    }

    /// Stages every cloud and the pose file into `set` (call [`CloudFiles::prepare`]
    /// first).
    pub fn stage(&self, set: &mut FileSet, log: &CloudLog) -> Result<()> {
        if log.clouds.len() != self.pcd.len() {
            return Err(Error::Config(format!(
                "{} clouds for {} file names",
                log.clouds.len(),
                self.pcd.len()
            )));
        }
        let poses: Vec<(f64, Transform3)> = log
            .clouds
            .iter()
            .map(|c| (c.time.unwrap_or(0.0), c.pose))
            .collect();
        set.stage(&self.poses, |w| write_tum(w, &log.header, &poses))?;
        for (cloud, path) in log.clouds.iter().zip(&self.pcd) {
            set.stage(path, |w| write_pcd(w, &cloud.points))?;
        }
        Ok(())
    }
}

/// Writes `log` under `dir` as one set: `dir/clouds/*.pcd` and `dir/poses.tum`.
pub fn write_clouds(dir: &Path, log: &CloudLog) -> Result<CloudFiles> {
    let files = CloudFiles::under(dir, log.clouds.len());
    files.prepare()?;
    let mut set = FileSet::new();
    files.stage(&mut set, log)?;
    set.commit()?;
    Ok(files)
}
