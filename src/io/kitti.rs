//! KITTI odometry files: Velodyne scans (`velodyne/NNNNNN.bin`), the calibration
//! (`calib.txt`) and the 3×4 pose matrices that the pose files of [`super::poses`] hold.
//!
//! - A scan `.bin` is little-endian float32 quadruples `x y z reflectance`, metres, in the
//!   velodyne frame; [`read_velodyne_bin`] keeps `x y z`.
//! - `calib.txt` holds `KEY: numbers` lines: the camera projections `P0:` .. `P3:` and
//!   `Tr:`, the 3×4 transform that takes velodyne points into camera 0 (`Tr_velo_to_cam:`
//!   in KITTI's other benchmarks, accepted too). [`read_calib`] returns it as a
//!   [`Transform3`]: the velodyne's pose in the camera-0 frame.
//! - A pose file line is the 3×4 camera-0 pose in the world (the first camera-0 frame).
//!   KITTI's convention for the world ← velodyne pose of scan *i* is therefore
//!   `pose_i · Tr`: a velodyne point goes into camera 0 first, then into the world.
//!
//! A 3×4 matrix `[R | t]` becomes a [`Transform3`] through [`matrix_to_transform`]: `R`
//! must be a rotation (orthonormal within [`ROTATION_TOLERANCE`], determinant +1). The
//! rounding it carries is taken out by replacing it with the nearest rotation (its polar
//! factor), whose quaternion is then found with Shepperd's method, which divides by the
//! largest of the four candidates and so stays accurate for every rotation, half turns
//! included.

use std::path::Path;

use super::Fields;
use crate::error::{Error, Result};
use crate::transform::Transform3;

/// A row-major 3×4 matrix `[R | t]`: `r00 r01 r02 tx r10 r11 r12 ty r20 r21 r22 tz`.
pub type Matrix3x4 = [f64; 12];

/// The names of a [`Matrix3x4`]'s entries, in order, for messages (and the CSV columns of
/// [`super::poses`]).
pub const MATRIX_ENTRY_NAMES: [&str; 12] = [
    "r00", "r01", "r02", "tx", "r10", "r11", "r12", "ty", "r20", "r21", "r22", "tz",
];

/// How far `RᵀR` may be from the identity (largest entry) for `R` to count as a rotation.
/// Matrices printed with six decimals are off by about 1e-6; one off by more than this is
/// scaled or sheared, not rounded.
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// Bytes of one point in a velodyne `.bin`: four little-endian float32.
const VELODYNE_POINT_BYTES: usize = 16;

/// Reads the KITTI velodyne scan at `path`: its points' `x y z`, reflectance dropped.
///
/// Errors: [`Error::Io`] when the file cannot be read, [`Error::Input`] for a directory or
/// a size that is not a whole number of 16-byte points.
pub fn read_velodyne_bin(path: &Path) -> Result<Vec<[f32; 3]>> {
    let bytes = read_bytes(path, "KITTI velodyne scan")?;
    parse_velodyne_bin(path, &bytes)
}

/// Like [`read_velodyne_bin`], from the file's bytes (`path` names it in errors).
pub fn parse_velodyne_bin(path: &Path, bytes: &[u8]) -> Result<Vec<[f32; 3]>> {
    if !bytes.len().is_multiple_of(VELODYNE_POINT_BYTES) {
        return Err(Error::Input {
            path: path.to_path_buf(),
            message: format!(
                "{} bytes is not a whole number of points (16 bytes each: float32 x y z \
                 reflectance): not a KITTI velodyne scan, or one cut short",
                bytes.len()
            ),
        });
    }
    let f32_at = |p: &[u8], i: usize| f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
    Ok(bytes
        .chunks_exact(VELODYNE_POINT_BYTES)
        .map(|p| [f32_at(p, 0), f32_at(p, 4), f32_at(p, 8)])
        .collect())
}

/// Reads `Tr` (velodyne → camera 0) from the KITTI calibration file at `path`.
///
/// Errors: [`Error::Io`] when the file cannot be read, [`Error::Input`] for a directory or
/// a file without `Tr`, [`Error::Parse`] for a malformed `Tr` line or two of them.
pub fn read_calib(path: &Path) -> Result<Transform3> {
    let text = super::poses::read_text(path, "KITTI calibration file")?;
    parse_calib(path, &text)
}

/// Like [`read_calib`], from the file's text (`path` names it in errors).
pub fn parse_calib(path: &Path, text: &str) -> Result<Transform3> {
    let mut found: Option<(usize, Transform3)> = None;
    for (line_no, line) in super::poses::data_lines(text) {
        let Some((key, _)) = line.split_once(':') else {
            continue;
        };
        if !matches!(key.trim(), "Tr" | "Tr_velo_to_cam") {
            // P0..P3, and R0_rect, Tr_imu_to_velo of the other benchmarks: not needed.
            continue;
        }
        let parse_error = |message: String| Error::Parse {
            path: path.to_path_buf(),
            line: line_no,
            message,
        };
        if let Some((first, _)) = found {
            return Err(parse_error(format!(
                "a second velodyne → camera transform; line {first} gave one already"
            )));
        }
        // Splitting after the colon keeps the key as field 1 even when written `Tr :`.
        let (key, values) = line.split_at(key.len() + 1);
        let tokens: Vec<&str> = std::iter::once(key.trim())
            .chain(values.split_ascii_whitespace())
            .collect();
        found = Some((line_no, parse_tr(&tokens).map_err(parse_error)?));
    }
    found.map(|(_, tr)| tr).ok_or_else(|| Error::Input {
        path: path.to_path_buf(),
        message: "no `Tr:` (or `Tr_velo_to_cam:`) line, the velodyne → camera-0 transform; \
                  is this a KITTI odometry calib.txt?"
            .into(),
    })
}

/// `Tr: r00 r01 r02 tx r10 .. tz`, the key included in `tokens`.
fn parse_tr(tokens: &[&str]) -> std::result::Result<Transform3, String> {
    if tokens.len() != 13 {
        return Err(format!(
            "{}: expected 12 numbers (a row-major 3×4 matrix), found {}",
            tokens[0],
            tokens.len() - 1
        ));
    }
    let fields = Fields::new("Tr", tokens);
    let mut m: Matrix3x4 = [0.0; 12];
    for (i, value) in m.iter_mut().enumerate() {
        *value = fields.finite(i + 1, MATRIX_ENTRY_NAMES[i], "a calibration must be finite")?;
    }
    matrix_to_transform(&m).map_err(|e| format!("Tr: {e}"))
}

/// The transform of the 3×4 matrix `m` (`p' = R p + t`), or why `R` is not a rotation.
pub fn matrix_to_transform(m: &Matrix3x4) -> std::result::Result<Transform3, String> {
    if let Some(i) = m.iter().position(|v| !v.is_finite()) {
        return Err(format!("{} is {}", MATRIX_ENTRY_NAMES[i], m[i]));
    }
    let r = [[m[0], m[1], m[2]], [m[4], m[5], m[6]], [m[8], m[9], m[10]]];
    let mut deviation: f64 = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| r[k][i] * r[k][j]).sum();
            let identity = if i == j { 1.0 } else { 0.0 };
            deviation = deviation.max((dot - identity).abs());
        }
    }
    if deviation > ROTATION_TOLERANCE {
        return Err(format!(
            "the 3×3 part is not a rotation: its columns are off orthonormal by {deviation:.3e} \
             (more than {ROTATION_TOLERANCE})"
        ));
    }
    let det = determinant(&r);
    if det < 0.0 {
        return Err(format!(
            "the 3×3 part has determinant {det:.6}: a reflection, not a rotation"
        ));
    }
    let rotation = shepperd_quaternion(&nearest_rotation(r));
    Ok(Transform3 {
        translation: [m[3], m[7], m[11]],
        rotation,
    })
}

fn determinant(r: &[[f64; 3]; 3]) -> f64 {
    r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
        - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0])
}

/// The rotation nearest to `r` (an almost orthonormal matrix with positive determinant):
/// the orthogonal factor of its polar decomposition, by Newton's iteration
/// `R ← (R + R⁻ᵀ) / 2`, which converges quadratically from this close. Reading the
/// quaternion off `r` itself would use some of its rounded entries and not others; the
/// nearest rotation weighs them all, and comes closest to the rotation a matrix printed
/// with a few decimals was rounded from.
fn nearest_rotation(mut r: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    for _ in 0..8 {
        let det = determinant(&r);
        // R⁻ᵀ is the cofactor matrix over the determinant.
        let cofactor = |i: usize, j: usize| {
            let (i1, i2) = ((i + 1) % 3, (i + 2) % 3);
            let (j1, j2) = ((j + 1) % 3, (j + 2) % 3);
            r[i1][j1] * r[i2][j2] - r[i1][j2] * r[i2][j1]
        };
        let mut next = r;
        let mut change: f64 = 0.0;
        for (i, row) in next.iter_mut().enumerate() {
            for (j, value) in row.iter_mut().enumerate() {
                *value = 0.5 * (r[i][j] + cofactor(i, j) / det);
                change = change.max((*value - r[i][j]).abs());
            }
        }
        r = next;
        if change < 1e-15 {
            break;
        }
    }
    r
}

/// The unit quaternion `[x, y, z, w]` of the rotation matrix `r` (Shepperd 1978): of the
/// four ways to read it off, the one whose square root is of the largest value, so that
/// nothing is divided by a number near zero. `w` comes out non-negative.
fn shepperd_quaternion(r: &[[f64; 3]; 3]) -> [f64; 4] {
    let trace = r[0][0] + r[1][1] + r[2][2];
    let q = if trace >= r[0][0] && trace >= r[1][1] && trace >= r[2][2] {
        let w = 0.5 * (1.0 + trace).sqrt();
        let s = 0.25 / w;
        [
            (r[2][1] - r[1][2]) * s,
            (r[0][2] - r[2][0]) * s,
            (r[1][0] - r[0][1]) * s,
            w,
        ]
    } else if r[0][0] >= r[1][1] && r[0][0] >= r[2][2] {
        let x = 0.5 * (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt();
        let s = 0.25 / x;
        [
            x,
            (r[0][1] + r[1][0]) * s,
            (r[0][2] + r[2][0]) * s,
            (r[2][1] - r[1][2]) * s,
        ]
    } else if r[1][1] >= r[2][2] {
        let y = 0.5 * (1.0 - r[0][0] + r[1][1] - r[2][2]).sqrt();
        let s = 0.25 / y;
        [
            (r[0][1] + r[1][0]) * s,
            y,
            (r[1][2] + r[2][1]) * s,
            (r[0][2] - r[2][0]) * s,
        ]
    } else {
        let z = 0.5 * (1.0 - r[0][0] - r[1][1] + r[2][2]).sqrt();
        let s = 0.25 / z;
        [
            (r[0][2] + r[2][0]) * s,
            (r[1][2] + r[2][1]) * s,
            z,
            (r[1][0] - r[0][1]) * s,
        ]
    };
    // A matrix rounded to a few decimals gives a quaternion a little off unit length.
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
    q.map(|v| sign * v / norm)
}

/// The bytes of the file at `path`, which a message calls `what`; a directory is an input
/// error.
pub(super) fn read_bytes(path: &Path, what: &str) -> Result<Vec<u8>> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(Error::Input {
            path: path.to_path_buf(),
            message: format!("is a directory, not a {what}"),
        });
    }
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The row-major 3×4 matrix of `t`, for round trips.
    fn to_matrix(t: &Transform3) -> Matrix3x4 {
        let c = [
            t.rotate([1.0, 0.0, 0.0]),
            t.rotate([0.0, 1.0, 0.0]),
            t.rotate([0.0, 0.0, 1.0]),
        ];
        let mut m = [0.0; 12];
        for row in 0..3 {
            for col in 0..3 {
                m[row * 4 + col] = c[col][row];
            }
            m[row * 4 + 3] = t.translation[row];
        }
        m
    }

    fn quaternion(axis: [f64; 3], angle: f64) -> [f64; 4] {
        let n = axis.iter().map(|v| v * v).sum::<f64>().sqrt();
        let (s, c) = (angle / 2.0).sin_cos();
        [axis[0] / n * s, axis[1] / n * s, axis[2] / n * s, c]
    }

    #[test]
    fn matrices_round_trip_through_shepperd_for_every_branch() {
        // Rotations whose largest diagonal candidate is each of trace, r00, r11 and r22,
        // half turns (w = 0) included, where the naive w-first formula divides by zero.
        let cases = [
            ([0.3, -0.2, 0.9], 0.4),
            ([1.0, 0.1, 0.0], 3.0),
            ([0.1, 1.0, 0.2], 2.9),
            ([0.0, 0.2, 1.0], std::f64::consts::PI),
            ([1.0, 0.0, 0.0], std::f64::consts::PI),
            ([1.0, 1.0, 1.0], 2.0 * std::f64::consts::PI / 3.0),
            ([0.0, 0.0, 1.0], 0.0),
        ];
        for (axis, angle) in cases {
            let t = Transform3 {
                translation: [1.0, -2.0, 3.5],
                rotation: quaternion(axis, angle),
            };
            let back = matrix_to_transform(&to_matrix(&t)).unwrap();
            assert_eq!(back.translation, t.translation);
            let same = back
                .rotation
                .iter()
                .zip(t.rotation)
                .all(|(a, b)| (a - b).abs() < 1e-12);
            let opposite = back
                .rotation
                .iter()
                .zip(t.rotation)
                .all(|(a, b)| (a + b).abs() < 1e-12);
            assert!(
                same || opposite,
                "{axis:?} {angle}: {:?} vs {:?}",
                back.rotation,
                t.rotation
            );
            assert!(back.rotation[3] >= 0.0);
        }
    }

    #[test]
    fn non_rotations_are_refused() {
        let scaled = [
            1.01, 0.0, 0.0, 0.0, 0.0, 1.01, 0.0, 0.0, 0.0, 0.0, 1.01, 0.0,
        ];
        assert!(matrix_to_transform(&scaled)
            .unwrap_err()
            .contains("not a rotation"));
        let mirror = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0];
        assert!(matrix_to_transform(&mirror)
            .unwrap_err()
            .contains("determinant -1"));
        let mut nan = mirror;
        nan[7] = f64::NAN;
        assert_eq!(matrix_to_transform(&nan).unwrap_err(), "ty is NaN");
        // Six decimals of rounding are not an error.
        let rounded = [
            0.999997, 0.0014, 0.001959, 0.0, -0.001398, 0.999999, -0.000921, 0.0, -0.00196,
            0.000919, 0.999998, 0.0,
        ];
        assert!(matrix_to_transform(&rounded).is_ok());
    }

    #[test]
    fn velodyne_bins_round_trip_and_bad_sizes_name_the_file() {
        let points = [
            [1.0f32, -2.5, 3.25],
            [f32::NAN, 0.0, -0.0],
            [1e30, -1e-30, 7.0],
        ];
        let mut bytes = Vec::new();
        for (i, p) in points.iter().enumerate() {
            for v in p.iter().chain(&[i as f32 * 0.1]) {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("000000.bin");
        std::fs::write(&path, &bytes).unwrap();
        let read = read_velodyne_bin(&path).unwrap();
        assert_eq!(read.len(), 3);
        for (a, b) in read.iter().zip(&points) {
            for (x, y) in a.iter().zip(b) {
                assert_eq!(x.to_bits(), y.to_bits());
            }
        }

        let short = dir.path().join("000001.bin");
        std::fs::write(&short, &bytes[..bytes.len() - 3]).unwrap();
        match read_velodyne_bin(&short) {
            Err(e @ Error::Input { .. }) => {
                let message = e.to_string();
                assert!(message.contains("000001.bin"), "{message}");
                assert!(
                    message.contains("45 bytes is not a whole number"),
                    "{message}"
                );
            }
            other => panic!("expected an input error, got {other:?}"),
        }
        assert!(parse_velodyne_bin(&path, &[]).unwrap().is_empty());
        assert!(matches!(
            read_velodyne_bin(dir.path()),
            Err(Error::Input { .. })
        ));
    }

    /// `calib.txt` of KITTI odometry sequence 00 (its first lines, values as published).
    const CALIB_00: &str = "\
P0: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 0.000000000000e+00 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P1: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 -3.861448000000e+02 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
Tr: 4.276802385584e-04 -9.999672484946e-01 -8.084491683471e-03 -1.198459927713e-02 -7.210626507497e-03 8.081198471645e-03 -9.999413164504e-01 -5.403984729748e-02 9.999738645903e-01 4.859485810390e-04 -7.206933692422e-03 -2.921968648686e-01
";

    #[test]
    fn calib_gives_tr_as_the_velodyne_pose_in_camera_0() {
        let tr = parse_calib(Path::new("calib.txt"), CALIB_00).unwrap();
        assert_eq!(
            tr.translation,
            [
                -1.198459927713e-02,
                -5.403984729748e-02,
                -2.921968648686e-01
            ]
        );
        // The velodyne looks forward along x, the camera along z, with y down: a point
        // 10 m ahead of the velodyne is about 10 m along the camera's z.
        let ahead = tr.apply([10.0, 0.0, 0.0]);
        assert!((ahead[2] - 9.708).abs() < 1e-3, "{ahead:?}");
        assert!(
            ahead[0].abs() < 0.02 && (ahead[1] + 0.126).abs() < 1e-2,
            "{ahead:?}"
        );

        // The other benchmarks' key reads the same.
        let other = CALIB_00.replace("Tr:", "Tr_velo_to_cam:");
        assert_eq!(parse_calib(Path::new("c"), &other).unwrap(), tr);
    }

    #[test]
    fn bad_calibs_name_their_line_and_field() {
        let path = Path::new("calib.txt");
        let parse_error = |text: &str| match parse_calib(path, text) {
            Err(Error::Parse { line, message, .. }) => (line, message),
            other => panic!("expected a parse error, got {other:?}"),
        };
        let (line, message) = parse_error("P0: 1 2 3\nTr: 1 0 0 0 0 1 0 0 0 0 1\n");
        assert_eq!(line, 2);
        assert!(message.contains("expected 12 numbers"), "{message}");
        let (_, message) = parse_error("Tr: 1 0 0 0 0 1 0 q 0 0 1 0\n");
        assert!(
            message.contains("Tr: field 9 (ty): \"q\" is not a number"),
            "{message}"
        );
        let (line, message) =
            parse_error("Tr: 1 0 0 0 0 1 0 0 0 0 1 0\nTr_velo_to_cam: 1 0 0 0 0 1 0 0 0 0 1 0\n");
        assert_eq!(line, 2);
        assert!(message.contains("line 1 gave one already"), "{message}");
        let (_, message) = parse_error("Tr: 0 0 0 0 0 0 0 0 0 0 0 0\n");
        assert!(message.contains("not a rotation"), "{message}");
        match parse_calib(path, "P0: 1 2 3\n") {
            Err(Error::Input { message, .. }) => assert!(message.contains("no `Tr:`"), "{message}"),
            other => panic!("expected an input error, got {other:?}"),
        }
    }
}
