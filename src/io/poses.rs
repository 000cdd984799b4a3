//! Pose files for point-cloud sequences: one 6-DoF pose per scan, read into
//! [`PoseRecord`]s by [`read_poses`].
//!
//! Three formats are understood, told apart by the first line that is neither blank nor a
//! `#` comment ([`PoseFormat::detect`]):
//!
//! - **TUM** (8 numbers a line): `stamp x y z qx qy qz qw`, seconds, metres and a unit
//!   quaternion; the pose of the sensor in the world.
//! - **KITTI odometry** (12 numbers a line): the 3×4 matrix `[R | t]`, row-major, of scan
//!   *i*'s camera-0 pose in the world; no time stamps (KITTI keeps them in `times.txt`).
//!   The world ← velodyne pose is `pose_i · Tr`, with `Tr` from the sequence's `calib.txt`
//!   (see [`super::kitti`]); pass that file as `calib` to get velodyne poses.
//! - **CSV with a header** starting `file,`: columns `file,stamp,r00,r01,r02,tx,r10,r11,
//!   r12,ty,r20,r21,r22,tz` (the shared BALM/Hilti data set's `poses.csv`); columns are
//!   found by name, so their order does not matter, and `stamp` may be absent. Each row
//!   names the cloud file it belongs to.
//!
//! Quaternions (TUM) must be unit within [`QUATERNION_NORM_TOLERANCE`] and are normalized;
//! a matrix's rotation must be orthonormal within [`super::kitti::ROTATION_TOLERANCE`].
//! Files written with six decimals are well inside both; a quaternion or matrix further
//! off than that is a different kind of number (Euler angles, a scaled matrix) and is an
//! error, not something to repair silently.
//!
//! Errors are [`Error::Parse`] with the 1-based line, and name the field by its 1-based
//! position on the line (for the CSV: its column) and its meaning, through the field
//! parsers that the range-log readers of [`super`] use.

use std::path::Path;

use super::kitti::{self, Matrix3x4};
use super::Fields;
use crate::error::{Error, Result};
use crate::transform::Transform3;

/// How far from 1 a quaternion's norm may be before it is an error rather than rounding.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// One pose of a pose file.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseRecord {
    /// The time stamp, seconds, where the format has one (TUM, the CSV's `stamp`).
    pub time: Option<f64>,
    /// The cloud file the pose belongs to, where the format names it (the CSV).
    pub file: Option<String>,
    /// The world ← sensor transform (with the calibration applied, where one was given).
    pub pose: Transform3,
    /// The 1-based line of the pose file it was read from.
    pub line: usize,
}

/// The pose-file formats [`read_poses`] reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseFormat {
    /// `stamp x y z qx qy qz qw` lines.
    Tum,
    /// KITTI odometry: 12 numbers, a row-major 3×4 matrix, per line.
    Kitti,
    /// A CSV whose header starts `file,`, with 3×4 matrix columns `r00 .. tz`.
    Csv,
}

impl PoseFormat {
    /// The format of a pose file whose first line that is neither blank nor a comment is
    /// `line`, or why it is none of them.
    pub fn detect(line: &str) -> std::result::Result<PoseFormat, String> {
        let line = line.trim();
        if line.starts_with("file,") {
            return Ok(PoseFormat::Csv);
        }
        match line.split_ascii_whitespace().count() {
            8 => Ok(PoseFormat::Tum),
            12 => Ok(PoseFormat::Kitti),
            n => Err(format!(
                "the first pose line has {n} fields: a TUM pose has 8 (stamp x y z qx qy qz qw), \
                 a KITTI pose 12 (a 3×4 matrix), and a CSV pose file starts with a header `file,...`"
            )),
        }
    }
}

/// The names of a TUM line's fields, in order.
const TUM_FIELDS: [&str; 8] = ["stamp", "x", "y", "z", "qx", "qy", "qz", "qw"];

/// The CSV columns of the 3×4 matrix, in the order [`Matrix3x4`] holds them.
const CSV_MATRIX_COLUMNS: [&str; 12] = kitti::MATRIX_ENTRY_NAMES;

const POSE_MUST_BE_FINITE: &str = "a pose must be finite";

/// Reads the pose file at `path` (format detected, see the module documentation).
///
/// With `calib`, a KITTI `calib.txt` whose `Tr` (velodyne → camera 0) is composed on the
/// right of every pose: `pose_i · Tr`, which turns KITTI's camera-0 poses into the
/// velodyne's. It is applied to a file of any format, as "the poses are of the frame that
/// `Tr` maps the sensor into".
///
/// Errors: [`Error::Io`] when a file cannot be read, [`Error::Input`] for a directory or a
/// file without poses, [`Error::Parse`] for a malformed line or calibration.
pub fn read_poses(path: &Path, calib: Option<&Path>) -> Result<Vec<PoseRecord>> {
    let text = read_text(path, "pose file")?;
    let mut poses = parse_poses(path, &text)?;
    if let Some(calib) = calib {
        let tr = kitti::read_calib(calib)?;
        for record in &mut poses {
            record.pose = record.pose.compose(&tr);
        }
    }
    Ok(poses)
}

/// Parses the text of a pose file (`path` only names it in errors), without calibration.
pub fn parse_poses(path: &Path, text: &str) -> Result<Vec<PoseRecord>> {
    let parse_error = |line: usize, message: String| Error::Parse {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut lines = data_lines(text);
    let Some((first_no, first)) = lines.next() else {
        return Err(Error::Input {
            path: path.to_path_buf(),
            message: "no poses: the file holds only blank and comment lines".into(),
        });
    };
    let format = PoseFormat::detect(first).map_err(|m| parse_error(first_no, m))?;
    let mut poses = Vec::new();
    match format {
        PoseFormat::Tum | PoseFormat::Kitti => {
            let mut tokens = Vec::new();
            for (line_no, line) in std::iter::once((first_no, first)).chain(lines) {
                tokens.clear();
                tokens.extend(line.split_ascii_whitespace());
                let record = if format == PoseFormat::Tum {
                    parse_tum_line(&tokens)
                } else {
                    parse_kitti_line(&tokens)
                };
                let (time, pose) = record.map_err(|m| parse_error(line_no, m))?;
                poses.push(PoseRecord {
                    time,
                    file: None,
                    pose,
                    line: line_no,
                });
            }
        }
        PoseFormat::Csv => {
            let columns = CsvColumns::from_header(first).map_err(|m| parse_error(first_no, m))?;
            let mut tokens = Vec::new();
            for (line_no, line) in lines {
                tokens.clear();
                tokens.extend(line.split(',').map(str::trim));
                let record = columns
                    .parse_row(&tokens, line_no)
                    .map_err(|m| parse_error(line_no, m))?;
                poses.push(record);
            }
        }
    }
    if poses.is_empty() {
        return Err(Error::Input {
            path: path.to_path_buf(),
            message: "no poses: the CSV has a header and no rows".into(),
        });
    }
    Ok(poses)
}

/// The text of the file at `path`, which a message calls `what`; a directory or bytes
/// that are not UTF-8 are input errors.
pub(super) fn read_text(path: &Path, what: &str) -> Result<String> {
    let bytes = kitti::read_bytes(path, what)?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count() + 1;
        Error::Parse {
            path: path.to_path_buf(),
            line,
            message: format!("not UTF-8 text (bad byte at file offset {at}); is this a {what}?"),
        }
    })
}

/// The lines of `text` that are neither blank nor `#` comments, trimmed, with their 1-based
/// numbers. A byte-order mark before the first line is not data.
pub(super) fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    text.lines()
        .enumerate()
        .map(|(i, line)| (i + 1, line.trim()))
        .filter(|(_, line)| !line.is_empty() && !line.starts_with('#'))
}

/// `stamp x y z qx qy qz qw`.
fn parse_tum_line(tokens: &[&str]) -> std::result::Result<(Option<f64>, Transform3), String> {
    let fields = Fields::new("TUM pose", tokens);
    if tokens.len() != TUM_FIELDS.len() {
        return Err(format!(
            "TUM pose: expected 8 fields (stamp x y z qx qy qz qw), found {}",
            tokens.len()
        ));
    }
    let mut v = [0.0; 8];
    for (i, name) in TUM_FIELDS.iter().enumerate() {
        v[i] = fields.finite(i, name, POSE_MUST_BE_FINITE)?;
    }
    let rotation = unit_quaternion([v[4], v[5], v[6], v[7]])
        .map_err(|m| format!("TUM pose: fields 5-8 (qx qy qz qw): {m}"))?;
    Ok((
        Some(v[0]),
        Transform3 {
            translation: [v[1], v[2], v[3]],
            rotation,
        },
    ))
}

/// Twelve numbers, a row-major 3×4 matrix.
fn parse_kitti_line(tokens: &[&str]) -> std::result::Result<(Option<f64>, Transform3), String> {
    if tokens.len() != 12 {
        return Err(format!(
            "KITTI pose: expected 12 fields (a row-major 3×4 matrix), found {}",
            tokens.len()
        ));
    }
    let fields = Fields::new("KITTI pose", tokens);
    let mut m: Matrix3x4 = [0.0; 12];
    for (i, value) in m.iter_mut().enumerate() {
        *value = fields.finite(i, kitti::MATRIX_ENTRY_NAMES[i], POSE_MUST_BE_FINITE)?;
    }
    let pose = kitti::matrix_to_transform(&m).map_err(|e| format!("KITTI pose: {e}"))?;
    Ok((None, pose))
}

/// The positions of the CSV's columns, found by name in its header.
struct CsvColumns {
    names: Vec<String>,
    file: usize,
    stamp: Option<usize>,
    matrix: [usize; 12],
}

impl CsvColumns {
    fn from_header(header: &str) -> std::result::Result<CsvColumns, String> {
        let names: Vec<String> = header.split(',').map(|s| s.trim().to_string()).collect();
        let find = |name: &str| -> std::result::Result<Option<usize>, String> {
            let mut at = names.iter().enumerate().filter(|(_, n)| *n == name);
            match (at.next(), at.next()) {
                (Some((i, _)), None) => Ok(Some(i)),
                (None, _) => Ok(None),
                (Some((i, _)), Some((j, _))) => Err(format!(
                    "CSV header: column {name:?} appears twice (columns {} and {})",
                    i + 1,
                    j + 1
                )),
            }
        };
        let file = find("file")?.ok_or("CSV header: no \"file\" column")?;
        let stamp = find("stamp")?;
        let mut matrix = [0; 12];
        for (slot, name) in matrix.iter_mut().zip(CSV_MATRIX_COLUMNS) {
            *slot = find(name)?.ok_or_else(|| {
                format!(
                    "CSV header: no {name:?} column; a pose row needs the 3×4 matrix columns {}",
                    CSV_MATRIX_COLUMNS.join(",")
                )
            })?;
        }
        Ok(CsvColumns {
            names,
            file,
            stamp,
            matrix,
        })
    }

    fn parse_row(&self, tokens: &[&str], line: usize) -> std::result::Result<PoseRecord, String> {
        if tokens.len() != self.names.len() {
            return Err(format!(
                "CSV pose: the header has {} columns, this row {}",
                self.names.len(),
                tokens.len()
            ));
        }
        let fields = Fields::new("CSV pose", tokens);
        let file = tokens[self.file];
        if file.is_empty() {
            return Err(fields.error(self.file, &"file", &"the file name is empty"));
        }
        let time = match self.stamp {
            Some(i) => Some(fields.finite(i, "stamp", POSE_MUST_BE_FINITE)?),
            None => None,
        };
        let mut m: Matrix3x4 = [0.0; 12];
        for (value, (&column, name)) in m.iter_mut().zip(self.matrix.iter().zip(CSV_MATRIX_COLUMNS))
        {
            *value = fields.finite(column, name, POSE_MUST_BE_FINITE)?;
        }
        let pose = kitti::matrix_to_transform(&m).map_err(|e| format!("CSV pose: {e}"))?;
        Ok(PoseRecord {
            time,
            file: Some(file.to_string()),
            pose,
            line,
        })
    }
}

/// `q` (`[x, y, z, w]`) normalized, or why it is not a rotation: a norm further than
/// [`QUATERNION_NORM_TOLERANCE`] from 1 (or a value that is not finite).
pub(crate) fn unit_quaternion(q: [f64; 4]) -> std::result::Result<[f64; 4], String> {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !norm.is_finite() {
        return Err("the quaternion is not finite".into());
    }
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(format!(
            "the quaternion's norm is {norm}, not 1 (within {QUATERNION_NORM_TOLERANCE}); \
             is it a unit quaternion in the order x y z w?"
        ));
    }
    Ok(q.map(|v| v / norm))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::test_support::shared_dataset;
    use std::path::PathBuf;

    fn parse(text: &str) -> Result<Vec<PoseRecord>> {
        parse_poses(Path::new("p.txt"), text)
    }

    fn parse_error(text: &str) -> (usize, String) {
        match parse(text) {
            Err(Error::Parse { line, message, .. }) => (line, message),
            other => panic!("expected a parse error for {text:?}, got {other:?}"),
        }
    }

    fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
    }

    /// Whether two transforms move the unit axes to within `tol` of each other.
    fn same_pose(a: &Transform3, b: &Transform3, tol: f64) -> bool {
        close(a.translation, b.translation, tol)
            && [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
                .iter()
                .all(|&v| close(a.rotate(v), b.rotate(v), tol))
    }

    pub(crate) fn balm_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("data/balm-hilti-os0-3scans")
    }

    #[test]
    fn tum_lines_read_with_comments_blank_lines_and_normalization() {
        let text =
            "# stamp x y z qx qy qz qw\n\n1.5 1 2 3 0 0 0 1\n  \n2.5 -1 0 0.5 0 0 0.7072 0.7072\n";
        let poses = parse(text).unwrap();
        assert_eq!(poses.len(), 2);
        assert_eq!(poses[0].time, Some(1.5));
        assert_eq!(poses[0].line, 3);
        assert_eq!(
            poses[0].pose,
            Transform3 {
                translation: [1.0, 2.0, 3.0],
                rotation: [0.0, 0.0, 0.0, 1.0]
            }
        );
        assert_eq!(poses[1].line, 5);
        assert_eq!(poses[1].file, None);
        let q = poses[1].pose.rotation;
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-12, "{q:?}");
        // A quarter turn about z: x goes to y.
        assert!(close(
            poses[1].pose.rotate([1.0, 0.0, 0.0]),
            [0.0, 1.0, 0.0],
            1e-9
        ));
    }

    #[test]
    fn bad_tum_lines_name_their_line_and_field() {
        let good = "0 0 0 0 0 0 0 1\n";
        for (bad, want) in [
            (
                "1 2 3 x 0 0 0 1",
                "TUM pose: field 4 (z): \"x\" is not a number",
            ),
            ("1 2 3 4 0 0 0 nan", "field 8 (qw): qw is NaN"),
            ("inf 2 3 4 0 0 0 1", "field 1 (stamp): stamp is infinite"),
            ("1 2 3 4 0 0 0", "expected 8 fields"),
            ("1 2 3 4 0 0 0 1 5", "expected 8 fields"),
            (
                "1 2 3 4 0 0 0 2",
                "fields 5-8 (qx qy qz qw): the quaternion's norm is 2",
            ),
            ("1 2 3 4 0 0 0 0", "norm is 0"),
        ] {
            let (line, message) = parse_error(&format!("{good}{bad}\n"));
            assert_eq!(line, 2, "{message}");
            assert!(message.contains(want), "gave {message}\nwant {want}");
        }
        // Within the tolerance a quaternion is rounding and is normalized.
        assert!(parse("0 0 0 0 0 0 0 1.0009\n").is_ok());
        assert!(parse("0 0 0 0 0 0 0 1.0011\n").is_err());
    }

    #[test]
    fn kitti_lines_read_as_matrices() {
        // The identity, then a quarter turn about z with a translation.
        let text = "1 0 0 0 0 1 0 0 0 0 1 0\n0 -1 0 1 1 0 0 2 0 0 1 3\n";
        let poses = parse(text).unwrap();
        assert_eq!(poses.len(), 2);
        assert_eq!(poses[0].pose, Transform3::IDENTITY);
        assert_eq!(poses[1].time, None);
        assert_eq!(poses[1].pose.translation, [1.0, 2.0, 3.0]);
        assert!(close(
            poses[1].pose.rotate([1.0, 0.0, 0.0]),
            [0.0, 1.0, 0.0],
            1e-12
        ));

        let good = "1 0 0 0 0 1 0 0 0 0 1 0\n";
        for (bad, want) in [
            ("1 0 0 0 0 1 0 0 0 0 1", "expected 12 fields"),
            (
                "1 0 0 0 0 1 0 y 0 0 1 0",
                "KITTI pose: field 8 (ty): \"y\" is not a number",
            ),
            ("2 0 0 0 0 2 0 0 0 0 2 0", "not a rotation"),
            ("1 0 0 0 0 1 0 0 0 0 -1 0", "determinant"),
        ] {
            let (line, message) = parse_error(&format!("{good}{bad}\n"));
            assert_eq!(line, 2, "{message}");
            assert!(message.contains(want), "gave {message}\nwant {want}");
        }
    }

    #[test]
    fn csv_rows_name_their_files_and_columns_are_found_by_name() {
        let text = "file,stamp,r00,r01,r02,tx,r10,r11,r12,ty,r20,r21,r22,tz\n\
                    a.pcd,1.0,1,0,0,5,0,1,0,6,0,0,1,7\n\
                    b.pcd, 2.0 ,0,-1,0,0,1,0,0,0,0,0,1,0\n";
        let poses = parse(text).unwrap();
        assert_eq!(poses.len(), 2);
        assert_eq!(poses[0].file.as_deref(), Some("a.pcd"));
        assert_eq!(poses[0].time, Some(1.0));
        assert_eq!(poses[0].pose.translation, [5.0, 6.0, 7.0]);
        assert_eq!(poses[1].line, 3);
        assert!(close(
            poses[1].pose.rotate([1.0, 0.0, 0.0]),
            [0.0, 1.0, 0.0],
            1e-12
        ));

        // Another column order, no stamp, an extra column.
        let text = "file,tx,ty,tz,note,r00,r01,r02,r10,r11,r12,r20,r21,r22\nc.bin,1,2,3,hi,1,0,0,0,1,0,0,0,1\n";
        let poses = parse(text).unwrap();
        assert_eq!(poses[0].time, None);
        assert_eq!(poses[0].pose.translation, [1.0, 2.0, 3.0]);
        assert_eq!(poses[0].pose.rotation, [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn bad_csv_lines_name_their_line_and_column() {
        let header = "file,stamp,r00,r01,r02,tx,r10,r11,r12,ty,r20,r21,r22,tz";
        for (bad, want) in [
            (
                "a.pcd,1,1,0,0,0,0,1,0,0,0,0,1",
                "the header has 14 columns, this row 13",
            ),
            (
                "a.pcd,1,1,0,0,0,0,1,0,zz,0,0,1,0",
                "CSV pose: field 10 (ty): \"zz\" is not a number",
            ),
            (
                ",1,1,0,0,0,0,1,0,0,0,0,1,0",
                "field 1 (file): the file name is empty",
            ),
            ("a.pcd,1,1,1,0,0,0,1,0,0,0,0,1,0", "not a rotation"),
        ] {
            let (line, message) = parse_error(&format!("{header}\n{bad}\n"));
            assert_eq!(line, 2, "{message}");
            assert!(message.contains(want), "gave {message}\nwant {want}");
        }
        let (line, message) = parse_error("file,stamp,r00\n");
        assert_eq!(line, 1);
        assert!(message.contains("no \"r01\" column"), "{message}");
        let (_, message) = parse_error(&format!("{header},tx\n"));
        assert!(
            message.contains("\"tx\" appears twice (columns 6 and 15)"),
            "{message}"
        );
        match parse(&format!("# poses\n{header}\n")) {
            Err(Error::Input { message, .. }) => assert!(message.contains("no rows"), "{message}"),
            other => panic!("expected an input error, got {other:?}"),
        }
    }

    #[test]
    fn unknown_formats_and_empty_files_are_errors() {
        let (line, message) = parse_error("# x\n1 2 3\n");
        assert_eq!(line, 2);
        assert!(message.contains("has 3 fields"), "{message}");
        match parse("# only\n\n") {
            Err(Error::Input { message, .. }) => assert!(message.contains("no poses"), "{message}"),
            other => panic!("expected an input error, got {other:?}"),
        }
    }

    #[test]
    fn calibration_is_composed_on_the_right() {
        let dir = tempfile::tempdir().unwrap();
        let poses = dir.path().join("00.txt");
        // Camera 0 at (1, 0, 0), turned a quarter about z.
        std::fs::write(&poses, "0 -1 0 1 1 0 0 0 0 0 1 0\n").unwrap();
        let calib = dir.path().join("calib.txt");
        // The velodyne 2 m along camera 0's x axis, no rotation.
        std::fs::write(
            &calib,
            "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: 1 0 0 2 0 1 0 0 0 0 1 0\n",
        )
        .unwrap();
        let read = read_poses(&poses, Some(&calib)).unwrap();
        // The camera's x axis is the world's y, so the velodyne sits at (1, 2, 0).
        assert!(
            close(read[0].pose.translation, [1.0, 2.0, 0.0], 1e-12),
            "{read:?}"
        );
        let plain = read_poses(&poses, None).unwrap();
        assert_eq!(plain[0].pose.translation, [1.0, 0.0, 0.0]);
    }

    #[test]
    fn missing_files_and_directories_are_reported() {
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(
            read_poses(&dir.path().join("none.txt"), None),
            Err(Error::Io { .. })
        ));
        match read_poses(dir.path(), None) {
            Err(Error::Input { message, .. }) => {
                assert_eq!(message, "is a directory, not a pose file")
            }
            other => panic!("expected an input error, got {other:?}"),
        }
        let binary = dir.path().join("b.txt");
        std::fs::write(&binary, b"0 0 0 0 0 0 0 1\n\xff\xfe\n").unwrap();
        match read_poses(&binary, None) {
            Err(Error::Parse { line, message, .. }) => {
                assert_eq!(line, 2);
                assert!(message.contains("not UTF-8"), "{message}");
            }
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    /// The shipped CSV (matrices to six decimals) and TUM file (quaternions to nine) of
    /// the BALM/Hilti scans describe the same poses.
    fn assert_csv_and_tum_agree(dir: &Path, rows: usize) {
        let csv = read_poses(&dir.join("poses.csv"), None).unwrap();
        let tum = read_poses(&dir.join("poses.tum"), None).unwrap();
        assert_eq!(csv.len(), rows);
        assert_eq!(tum.len(), rows);
        assert_eq!(csv[0].file.as_deref(), Some("full000.pcd"));
        assert_eq!(csv[0].line, 2);
        assert_eq!(tum[0].line, 1);
        for (c, t) in csv.iter().zip(&tum) {
            assert_eq!(c.time, t.time, "line {}", c.line);
            assert!(
                same_pose(&c.pose, &t.pose, 1e-6),
                "line {}: {:?} vs {:?}",
                c.line,
                c.pose,
                t.pose
            );
        }
    }

    #[test]
    fn shipped_csv_and_tum_poses_agree() {
        assert_csv_and_tum_agree(&balm_dir(), 60);
    }

    #[test]
    fn shared_csv_and_tum_poses_agree() {
        if let Some(dir) = shared_dataset("balm-hilti-os0-lidar3d") {
            assert_csv_and_tum_agree(&dir, 60);
        }
    }
}
