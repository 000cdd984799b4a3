//! Point-cloud sequences: a folder of scans (PCD or KITTI `.bin`) and a pose file that
//! places each scan in the world.
//!
//! [`CloudSequence::open`] lists the scans and pairs each with its pose without reading
//! any cloud ([`SequenceIndex`]), so that a sequence longer than memory can be mapped one
//! scan at a time with [`SequenceIndex::load`]; [`read_cloud_sequence`] loads them all.
//!
//! Pairing rules:
//!
//! - The clouds are the `.pcd` or the `.bin` files of the folder (other files are
//!   ignored), in name order, where runs of digits compare as numbers: `full2.pcd` comes
//!   before `full10.pcd`, as the scans were taken, and zero-padded names (`000010.bin`)
//!   sort as they would anyway. A folder of both kinds, or of neither, is an error, since
//!   which of them the poses describe cannot be told. A single file is a sequence of one.
//! - Pose *i* of the pose file ([`super::poses::read_poses`]) belongs to cloud *i*. Fewer
//!   poses than clouds is an error naming the first cloud without one; more poses than
//!   clouds is fine (a sequence cut short) and says so in the notes.
//! - When the pose file names files (the CSV), clouds and poses are matched by file name
//!   instead; a cloud whose name has no pose is an error, and poses of files that are
//!   not there are counted in the notes.
//!
//! A pose is the world ← sensor transform of its scan: applied to the scan's points, it
//! puts them in the world frame. With a KITTI `calib.txt`, poses are composed with its
//! `Tr` first (see [`super::kitti`]).

use std::cmp::Ordering;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use super::poses::{read_poses, PoseRecord};
use super::{kitti, pcd};
use crate::error::{Error, Result};
use crate::transform::Transform3;

/// One scan of a sequence, with its points.
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceFrame {
    /// The cloud file.
    pub path: PathBuf,
    /// The pose's time stamp, seconds, where the pose file has one.
    pub time: Option<f64>,
    /// The world ← sensor transform of the scan.
    pub pose: Transform3,
    /// The points in the sensor frame, NaN points included.
    pub points: Vec<[f32; 3]>,
}

impl From<SequenceFrame> for crate::cloud::Cloud {
    /// The frame as the mapper takes it: heights in the world frame (no band frame).
    fn from(f: SequenceFrame) -> Self {
        crate::cloud::Cloud {
            pose: f.pose,
            band_frame: None,
            points: f.points,
            time: f.time,
        }
    }
}

/// A whole sequence in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct CloudSequence {
    /// The scans, in sequence order.
    pub frames: Vec<SequenceFrame>,
    /// What a user should know about the pairing (poses left over), for display.
    pub notes: Vec<String>,
}

/// One scan of a sequence, not yet read.
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceEntry {
    /// The cloud file.
    pub path: PathBuf,
    /// The pose's time stamp, seconds, where the pose file has one.
    pub time: Option<f64>,
    /// The world ← sensor transform of the scan.
    pub pose: Transform3,
    /// The 1-based line of the pose file the pose came from.
    pub pose_line: usize,
}

/// The scans of a sequence with their poses, read one at a time with [`Self::load`].
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceIndex {
    /// The folder (or single file) the clouds were listed from.
    pub clouds: PathBuf,
    /// The scans, in sequence order.
    pub entries: Vec<SequenceEntry>,
    /// What a user should know about the pairing (poses left over), for display.
    pub notes: Vec<String>,
    kind: CloudKind,
}

/// The file formats a sequence's clouds can be in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum CloudKind {
    Pcd,
    KittiBin,
}

impl CloudKind {
    fn of(path: &Path) -> Option<CloudKind> {
        let ext = path.extension()?.to_str()?;
        if ext.eq_ignore_ascii_case("pcd") {
            Some(CloudKind::Pcd)
        } else if ext.eq_ignore_ascii_case("bin") {
            Some(CloudKind::KittiBin)
        } else {
            None
        }
    }

    fn read(self, path: &Path) -> Result<Vec<[f32; 3]>> {
        match self {
            CloudKind::Pcd => pcd::read_pcd(path).map(|cloud| cloud.points),
            CloudKind::KittiBin => kitti::read_velodyne_bin(path),
        }
    }
}

/// Reads the whole sequence of `clouds` (a folder or one file) placed by `poses`, with
/// KITTI's `calib` where given: [`CloudSequence::open`], then every scan loaded, several
/// at once.
///
/// Errors: those of [`CloudSequence::open`] and of the cloud readers; when several clouds
/// fail, the first in sequence order is reported.
pub fn read_cloud_sequence(
    clouds: &Path,
    poses: &Path,
    calib: Option<&Path>,
) -> Result<CloudSequence> {
    CloudSequence::open(clouds, poses, calib)?.load_all()
}

impl CloudSequence {
    /// Lists the clouds of `clouds` (a folder or one file) and pairs each with its pose
    /// from `poses` (and `calib`, KITTI's `calib.txt`), reading no cloud yet; see the
    /// module documentation for the rules.
    ///
    /// Errors: [`Error::Io`] for a path that cannot be read, [`Error::Input`] for a folder
    /// without clouds or with both kinds, a file that is not `.pcd` or `.bin`, a cloud
    /// without a pose; the errors of [`read_poses`] for the pose file.
    pub fn open(clouds: &Path, poses: &Path, calib: Option<&Path>) -> Result<SequenceIndex> {
        let (kind, files) = list_clouds(clouds)?;
        let records = read_poses(poses, calib)?;
        let (entries, notes) = pair(files, records, poses)?;
        Ok(SequenceIndex {
            clouds: clouds.to_path_buf(),
            entries,
            notes,
            kind,
        })
    }
}

impl SequenceIndex {
    /// The number of scans.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether there are no scans (never, for an index that [`CloudSequence::open`] made).
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Reads scan `i`. Errors: [`Error::Input`] for an `i` past the end, and those of the
    /// cloud's reader.
    pub fn load(&self, i: usize) -> Result<SequenceFrame> {
        let Some(entry) = self.entries.get(i) else {
            return Err(Error::Input {
                path: self.clouds.clone(),
                message: format!("no scan {i}: the sequence has {}", self.entries.len()),
            });
        };
        Ok(SequenceFrame {
            path: entry.path.clone(),
            time: entry.time,
            pose: entry.pose,
            points: self.kind.read(&entry.path)?,
        })
    }

    /// Reads every scan, several at once; on errors, the first scan's in sequence order.
    pub fn load_all(&self) -> Result<CloudSequence> {
        let loaded: Vec<Result<SequenceFrame>> = (0..self.entries.len())
            .into_par_iter()
            .map(|i| self.load(i))
            .collect();
        let frames = loaded.into_iter().collect::<Result<Vec<_>>>()?;
        Ok(CloudSequence {
            frames,
            notes: self.notes.clone(),
        })
    }
}

/// The clouds of `clouds`, in sequence order, and their kind.
fn list_clouds(clouds: &Path) -> Result<(CloudKind, Vec<PathBuf>)> {
    let input = |message: String| Error::Input {
        path: clouds.to_path_buf(),
        message,
    };
    let meta = std::fs::metadata(clouds).map_err(|e| Error::io(clouds, e))?;
    if !meta.is_dir() {
        let kind = CloudKind::of(clouds).ok_or_else(|| {
            input("is neither a folder nor a .pcd or .bin cloud file".to_string())
        })?;
        return Ok((kind, vec![clouds.to_path_buf()]));
    }
    let mut pcd = Vec::new();
    let mut bin = Vec::new();
    for entry in std::fs::read_dir(clouds).map_err(|e| Error::io(clouds, e))? {
        let path = entry.map_err(|e| Error::io(clouds, e))?.path();
        // Following links: a folder of links to the scans is a folder of scans.
        if !path.is_file() {
            continue;
        }
        match CloudKind::of(&path) {
            Some(CloudKind::Pcd) => pcd.push(path),
            Some(CloudKind::KittiBin) => bin.push(path),
            None => {}
        }
    }
    let (kind, mut files) = match (pcd.is_empty(), bin.is_empty()) {
        (false, true) => (CloudKind::Pcd, pcd),
        (true, false) => (CloudKind::KittiBin, bin),
        (true, true) => return Err(input("holds no .pcd or .bin cloud files".to_string())),
        (false, false) => {
            return Err(input(format!(
                "holds both .pcd ({}) and .bin ({}) clouds; which of them the poses are for \
                 cannot be told: put them in separate folders",
                pcd.len(),
                bin.len()
            )))
        }
    };
    files.sort_by(|a, b| natural_order(&file_name(a), &file_name(b)));
    Ok((kind, files))
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Name order with runs of ASCII digits compared by value (`a2` < `a10`); names equal by
/// that (`a01`, `a1`) fall back to plain byte order, so the order is total.
fn natural_order(a: &str, b: &str) -> Ordering {
    let (mut x, mut y) = (a.as_bytes(), b.as_bytes());
    while let (Some(&cx), Some(&cy)) = (x.first(), y.first()) {
        if cx.is_ascii_digit() && cy.is_ascii_digit() {
            let digits = |s: &[u8]| s.iter().take_while(|c| c.is_ascii_digit()).count();
            let (nx, ny) = (digits(x), digits(y));
            let strip = |s: &[u8]| {
                let zeros = s.iter().take_while(|&&c| c == b'0').count();
                s[zeros..].to_vec()
            };
            let (vx, vy) = (strip(&x[..nx]), strip(&y[..ny]));
            // Without leading zeros, a longer run is a larger number.
            let by_value = vx.len().cmp(&vy.len()).then_with(|| vx.cmp(&vy));
            if by_value != Ordering::Equal {
                return by_value;
            }
            x = &x[nx..];
            y = &y[ny..];
        } else {
            if cx != cy {
                return cx.cmp(&cy);
            }
            x = &x[1..];
            y = &y[1..];
        }
    }
    x.len().cmp(&y.len()).then_with(|| a.cmp(b))
}

/// Pairs `files` with `records` read from `poses_path`: the entries, and the notes.
fn pair(
    files: Vec<PathBuf>,
    records: Vec<PoseRecord>,
    poses_path: &Path,
) -> Result<(Vec<SequenceEntry>, Vec<String>)> {
    let input = |message: String| Error::Input {
        path: poses_path.to_path_buf(),
        message,
    };
    let entry = |path: PathBuf, r: &PoseRecord| SequenceEntry {
        path,
        time: r.time,
        pose: r.pose,
        pose_line: r.line,
    };
    let mut notes = Vec::new();
    let named = records.iter().all(|r| r.file.is_some());
    let entries = if named {
        let mut by_name: HashMap<&str, &PoseRecord> = HashMap::with_capacity(records.len());
        for r in &records {
            let name = r.file.as_deref().unwrap_or_default();
            if let Some(first) = by_name.insert(name, r) {
                return Err(Error::Parse {
                    path: poses_path.to_path_buf(),
                    line: r.line,
                    message: format!(
                        "a second pose for {name:?} (line {} gave one already)",
                        first.line
                    ),
                });
            }
        }
        let mut entries = Vec::with_capacity(files.len());
        for path in files {
            let name = file_name(&path);
            let Some(r) = by_name.get(name.as_str()) else {
                return Err(input(format!(
                    "no pose for {} (the pose file names the files its poses belong to, \
                     and not this one)",
                    path.display()
                )));
            };
            entries.push(entry(path, r));
        }
        if records.len() > entries.len() {
            notes.push(format!(
                "{}: {} poses name files that are not among the {} clouds",
                poses_path.display(),
                records.len() - entries.len(),
                entries.len()
            ));
        }
        entries
    } else {
        if records.len() < files.len() {
            let first = &files[records.len()];
            return Err(input(format!(
                "{} poses for {} clouds: {} (cloud {}) and those after it have none",
                records.len(),
                files.len(),
                first.display(),
                records.len() + 1
            )));
        }
        if records.len() > files.len() {
            notes.push(format!(
                "{}: {} poses for {} clouds; the last {} are not used",
                poses_path.display(),
                records.len(),
                files.len(),
                records.len() - files.len()
            ));
        }
        files
            .into_iter()
            .zip(&records)
            .map(|(path, r)| entry(path, r))
            .collect()
    };
    Ok((entries, notes))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_bin(path: &Path, points: &[[f32; 3]]) {
        let mut bytes = Vec::new();
        for p in points {
            for v in p.iter().chain(&[0.5]) {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        std::fs::write(path, bytes).unwrap();
    }

    fn write_ascii_pcd(path: &Path, points: &[[f32; 3]]) {
        let mut text = format!("FIELDS x y z\nPOINTS {}\nDATA ascii\n", points.len());
        for p in points {
            text.push_str(&format!("{} {} {}\n", p[0], p[1], p[2]));
        }
        std::fs::write(path, text).unwrap();
    }

    fn tum(n: usize) -> String {
        (0..n)
            .map(|i| format!("{}.5 {i} 0 0 0 0 0 1\n", i))
            .collect()
    }

    fn input_message(result: Result<impl std::fmt::Debug>) -> String {
        match result {
            Err(e @ Error::Input { .. }) => e.to_string(),
            other => panic!("expected an input error, got {other:?}"),
        }
    }

    #[test]
    fn names_sort_with_numbers_by_value() {
        let mut names = vec![
            "full10.pcd",
            "full2.pcd",
            "full0.pcd",
            "full1.pcd",
            "full002.pcd",
            "a.pcd",
            "full100.pcd",
            "full9x.pcd",
            "full9.pcd",
        ];
        names.sort_by(|a, b| natural_order(a, b));
        assert_eq!(
            names,
            [
                "a.pcd",
                "full0.pcd",
                "full1.pcd",
                "full002.pcd",
                "full2.pcd",
                "full9.pcd",
                "full9x.pcd",
                "full10.pcd",
                "full100.pcd"
            ]
        );
        assert_eq!(natural_order("000010.bin", "000009.bin"), Ordering::Greater);
        assert_eq!(natural_order("x", "x"), Ordering::Equal);
    }

    #[test]
    fn a_folder_of_bins_pairs_in_name_order() {
        let dir = tempfile::tempdir().unwrap();
        let scans = dir.path().join("velodyne");
        std::fs::create_dir(&scans).unwrap();
        // Written out of order, with files that are not clouds beside them.
        for i in [2usize, 0, 10, 1] {
            write_bin(&scans.join(format!("{i}.bin")), &[[i as f32, 0.0, 0.0]]);
        }
        std::fs::write(scans.join("README.txt"), "not a cloud").unwrap();
        std::fs::create_dir(scans.join("sub.bin")).unwrap();
        let poses = dir.path().join("poses.tum");
        std::fs::write(&poses, tum(6)).unwrap();

        let index = CloudSequence::open(&scans, &poses, None).unwrap();
        assert_eq!(index.len(), 4);
        let names: Vec<String> = index.entries.iter().map(|e| file_name(&e.path)).collect();
        assert_eq!(names, ["0.bin", "1.bin", "2.bin", "10.bin"]);
        assert_eq!(index.entries[3].pose.translation, [3.0, 0.0, 0.0]);
        assert_eq!(index.entries[3].pose_line, 4);
        assert_eq!(index.notes.len(), 1);
        assert!(
            index.notes[0].contains("6 poses for 4 clouds; the last 2 are not used"),
            "{:?}",
            index.notes
        );

        let frame = index.load(3).unwrap();
        assert_eq!(frame.points, vec![[10.0, 0.0, 0.0]]);
        assert_eq!(frame.time, Some(3.5));
        let past_end = input_message(index.load(4));
        assert_eq!(
            past_end,
            format!("{}: no scan 4: the sequence has 4", scans.display())
        );

        let all = read_cloud_sequence(&scans, &poses, None).unwrap();
        assert_eq!(all.frames.len(), 4);
        for (i, frame) in all.frames.iter().enumerate() {
            assert_eq!(frame, &index.load(i).unwrap());
        }
        assert_eq!(all.notes, index.notes);
    }

    #[test]
    fn too_few_poses_name_the_first_cloud_without_one() {
        let dir = tempfile::tempdir().unwrap();
        for i in 0..3 {
            write_ascii_pcd(&dir.path().join(format!("s{i}.pcd")), &[[1.0, 2.0, 3.0]]);
        }
        let poses = dir.path().join("poses.txt");
        std::fs::write(&poses, tum(2)).unwrap();
        let message = input_message(CloudSequence::open(dir.path(), &poses, None));
        assert!(message.contains("2 poses for 3 clouds"), "{message}");
        assert!(
            message.contains("s2.pcd (cloud 3) and those after it have none"),
            "{message}"
        );
        assert!(
            message.starts_with(&poses.display().to_string()),
            "{message}"
        );
    }

    #[test]
    fn mixed_and_empty_folders_and_other_files_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let poses = dir.path().join("poses.txt");
        std::fs::write(&poses, tum(2)).unwrap();
        let clouds = dir.path().join("clouds");
        std::fs::create_dir(&clouds).unwrap();
        let message = input_message(CloudSequence::open(&clouds, &poses, None));
        assert!(
            message.contains("clouds: holds no .pcd or .bin cloud files"),
            "{message}"
        );

        write_bin(&clouds.join("a.bin"), &[]);
        write_ascii_pcd(&clouds.join("b.PCD"), &[]);
        let message = input_message(CloudSequence::open(&clouds, &poses, None));
        assert!(
            message.contains("holds both .pcd (1) and .bin (1) clouds"),
            "{message}"
        );

        let message = input_message(CloudSequence::open(&poses, &poses, None));
        assert!(
            message.contains("neither a folder nor a .pcd or .bin"),
            "{message}"
        );
        assert!(matches!(
            CloudSequence::open(&dir.path().join("none"), &poses, None),
            Err(Error::Io { .. })
        ));
    }

    #[test]
    fn a_single_file_is_a_sequence_of_one() {
        let dir = tempfile::tempdir().unwrap();
        let cloud = dir.path().join("one.pcd");
        write_ascii_pcd(&cloud, &[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        let poses = dir.path().join("poses.txt");
        std::fs::write(&poses, tum(1)).unwrap();
        let seq = read_cloud_sequence(&cloud, &poses, None).unwrap();
        assert_eq!(seq.frames.len(), 1);
        assert_eq!(seq.frames[0].points.len(), 2);
        assert!(seq.notes.is_empty());
    }

    #[test]
    fn csv_poses_match_clouds_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let clouds = dir.path().join("clouds");
        std::fs::create_dir(&clouds).unwrap();
        for name in ["b.pcd", "a.pcd"] {
            write_ascii_pcd(&clouds.join(name), &[[0.0, 0.0, 0.0]]);
        }
        let poses = dir.path().join("poses.csv");
        let row = |name: &str, x: u32| format!("{name},{x}.0,1,0,0,{x},0,1,0,0,0,0,1,0\n");
        let header = "file,stamp,r00,r01,r02,tx,r10,r11,r12,ty,r20,r21,r22,tz\n";
        // In another order than the files, with a pose of a file not there.
        std::fs::write(
            &poses,
            format!(
                "{header}{}{}{}",
                row("c.pcd", 3),
                row("b.pcd", 2),
                row("a.pcd", 1)
            ),
        )
        .unwrap();
        let index = CloudSequence::open(&clouds, &poses, None).unwrap();
        let got: Vec<(String, f64, usize)> = index
            .entries
            .iter()
            .map(|e| (file_name(&e.path), e.pose.translation[0], e.pose_line))
            .collect();
        assert_eq!(got, [("a.pcd".into(), 1.0, 4), ("b.pcd".into(), 2.0, 3)]);
        assert!(
            index.notes[0].contains("1 poses name files that are not among the 2 clouds"),
            "{:?}",
            index.notes
        );

        std::fs::write(&poses, format!("{header}{}", row("b.pcd", 2))).unwrap();
        let message = input_message(CloudSequence::open(&clouds, &poses, None));
        assert!(
            message.contains("no pose for") && message.contains("a.pcd"),
            "{message}"
        );

        std::fs::write(
            &poses,
            format!(
                "{header}{}{}{}",
                row("a.pcd", 1),
                row("b.pcd", 2),
                row("a.pcd", 3)
            ),
        )
        .unwrap();
        match CloudSequence::open(&clouds, &poses, None) {
            Err(Error::Parse { line, message, .. }) => {
                assert_eq!(line, 4);
                assert!(
                    message.contains("a second pose for \"a.pcd\" (line 2"),
                    "{message}"
                );
            }
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn the_first_bad_cloud_in_order_is_reported() {
        let dir = tempfile::tempdir().unwrap();
        for i in 0..6 {
            let path = dir.path().join(format!("{i:02}.bin"));
            if i == 2 || i == 4 {
                std::fs::write(&path, [0u8; 5]).unwrap();
            } else {
                write_bin(&path, &[[1.0, 1.0, 1.0]]);
            }
        }
        let poses = dir.path().join("poses.txt");
        std::fs::write(&poses, tum(6)).unwrap();
        let message = input_message(read_cloud_sequence(dir.path(), &poses, None));
        assert!(
            message.contains("02.bin: 5 bytes is not a whole number"),
            "{message}"
        );
    }

    #[test]
    fn the_shipped_balm_scans_form_a_sequence() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/balm-hilti-os0-3scans");
        let by_tum = read_cloud_sequence(&dir, &dir.join("poses.tum"), None).unwrap();
        let by_csv = read_cloud_sequence(&dir, &dir.join("poses.csv"), None).unwrap();
        for seq in [&by_tum, &by_csv] {
            let counts: Vec<usize> = seq.frames.iter().map(|f| f.points.len()).collect();
            assert_eq!(counts, [73452, 73528, 73428]);
            assert_eq!(seq.frames[2].time, Some(1630577759.568717));
            assert_eq!(seq.notes.len(), 1);
        }
        assert!(
            by_tum.notes[0].contains("60 poses for 3 clouds"),
            "{:?}",
            by_tum.notes
        );
        assert!(
            by_csv.notes[0].contains("57 poses name files that are not among the 3"),
            "{:?}",
            by_csv.notes
        );
        // The sensor is 1.7 m above the floor: placed by its pose, the lowest points of
        // the first scan are near z = -1.7 in the world.
        let frame = &by_tum.frames[0];
        let mut z: Vec<f64> = frame
            .points
            .iter()
            .map(|p| frame.pose.apply([p[0] as f64, p[1] as f64, p[2] as f64])[2])
            .collect();
        z.sort_by(f64::total_cmp);
        let low = z[z.len() / 100];
        assert!((-2.0..-1.4).contains(&low), "{low}");
    }
}
