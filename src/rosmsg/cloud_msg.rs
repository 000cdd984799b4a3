//! `sensor_msgs/msg/PointCloud2`: the message decoded from CDR, and its points' x, y, z
//! read out of whatever layout the driver chose.
//!
//! The two steps are apart because they fail differently. Decoding ([`point_cloud2`]) only
//! needs the CDR layout, which is fixed (`common_interfaces`, identical from Foxy to
//! Jazzy):
//!
//! - `std_msgs/msg/Header header`, `uint32 height`, `uint32 width`
//! - `sensor_msgs/msg/PointField[] fields`, each `string name`, `uint32 offset`, `uint8
//!   datatype`, `uint32 count`
//! - `bool is_bigendian`, `uint32 point_step`, `uint32 row_step`, `uint8[] data`, `bool
//!   is_dense`
//!
//! and a message that does not decode is corrupt. The point layout inside `data`, though,
//! is the driver's choice, described by `fields`: [`PointCloud2::points`] finds `x`, `y`
//! and `z` there (FLOAT32 or FLOAT64, at any offset, in either byte order), steps over
//! every other field (intensity, ring, time, reflectivity, ...) and over the padding at the
//! end of each point and each row, and reads organized clouds (`height > 1`, one row per
//! ring or image line) and unorganized ones (`height == 1`) alike. A layout it cannot read
//! is a [`CloudError`] naming the field, which the caller reports with the topic; the
//! cloud is skipped, not the bag.
//!
//! Nothing here trusts a count before it has been checked against the bytes that are
//! there: the CDR reader bounds every sequence by what is left of the message, and
//! `points` allocates only after the layout has been checked against `data`.
//!
//! Points that are not returns (NaN x/y/z in a cloud with `is_dense` false, as organized
//! clouds mark them) are kept: the cloud's shape stays what the driver sent, and the
//! mapper drops non-finite points.

use super::cdr::{CdrError, CdrReader};
use super::msgs::{header, Header};
use std::fmt;

/// `PointField` datatype: signed 8-bit integer.
pub const INT8: u8 = 1;
/// `PointField` datatype: unsigned 8-bit integer.
pub const UINT8: u8 = 2;
/// `PointField` datatype: signed 16-bit integer.
pub const INT16: u8 = 3;
/// `PointField` datatype: unsigned 16-bit integer.
pub const UINT16: u8 = 4;
/// `PointField` datatype: signed 32-bit integer.
pub const INT32: u8 = 5;
/// `PointField` datatype: unsigned 32-bit integer.
pub const UINT32: u8 = 6;
/// `PointField` datatype: IEEE 754 single precision.
pub const FLOAT32: u8 = 7;
/// `PointField` datatype: IEEE 754 double precision.
pub const FLOAT64: u8 = 8;

/// The size in bytes of one element of a `PointField` datatype, `None` for a value the
/// message definition does not have.
pub fn datatype_size(datatype: u8) -> Option<usize> {
    match datatype {
        INT8 | UINT8 => Some(1),
        INT16 | UINT16 => Some(2),
        INT32 | UINT32 | FLOAT32 => Some(4),
        FLOAT64 => Some(8),
        _ => None,
    }
}

/// The name `sensor_msgs/msg/PointField` gives a datatype, for messages.
fn datatype_name(datatype: u8) -> &'static str {
    match datatype {
        INT8 => "INT8",
        UINT8 => "UINT8",
        INT16 => "INT16",
        UINT16 => "UINT16",
        INT32 => "INT32",
        UINT32 => "UINT32",
        FLOAT32 => "FLOAT32",
        FLOAT64 => "FLOAT64",
        _ => "not a PointField datatype",
    }
}

/// `sensor_msgs/msg/PointField`: where one field lies in each point.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PointField {
    /// The field's name (`x`, `y`, `z`, `intensity`, `ring`, ...).
    pub name: String,
    /// Its byte offset from the start of a point.
    pub offset: u32,
    /// One of [`INT8`] ... [`FLOAT64`].
    pub datatype: u8,
    /// Elements in the field (1 for a scalar).
    pub count: u32,
}

/// `sensor_msgs/msg/PointCloud2`, every field.
#[derive(Clone, Debug, PartialEq)]
pub struct PointCloud2 {
    /// Stamp and the frame the points are in.
    pub header: Header,
    /// Rows: 1 for an unorganized cloud, the rings or image lines for an organized one.
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The layout of a point.
    pub fields: Vec<PointField>,
    /// Whether the values in `data` are big-endian (whatever the CDR encapsulation is).
    pub is_bigendian: bool,
    /// Bytes from one point to the next in a row.
    pub point_step: u32,
    /// Bytes from one row to the next.
    pub row_step: u32,
    /// `height` rows of `row_step` bytes.
    pub data: Vec<u8>,
    /// True when no point is invalid (NaN); organized clouds usually are not dense.
    pub is_dense: bool,
}

/// Why the points of a [`PointCloud2`] cannot be read: a layout that does not hold
/// together. The message names the field where one is at fault.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CloudError {
    /// The field at fault (`x`, `y` or `z`), or `None` for the row and data layout.
    pub field: Option<String>,
    /// What is wrong, naming the field and the numbers, e.g. "field z: offset 12 + 4
    /// bytes exceeds point_step 12".
    pub message: String,
}

impl fmt::Display for CloudError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for CloudError {}

fn field_error(field: &str, message: String) -> CloudError {
    CloudError {
        field: Some(field.to_string()),
        message,
    }
}

fn layout_error(message: String) -> CloudError {
    CloudError {
        field: None,
        message,
    }
}

/// Where one coordinate lies in a point.
#[derive(Clone, Copy, Debug)]
struct Coordinate {
    offset: usize,
    double: bool,
}

impl PointCloud2 {
    /// Points in the cloud, `width * height`, as the header counts them (not checked
    /// against `data`).
    pub fn len(&self) -> u64 {
        u64::from(self.width) * u64::from(self.height)
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The field named `name`: the first, as PCL and sensor_msgs' iterators take it.
    pub fn field(&self, name: &str) -> Option<&PointField> {
        self.fields.iter().find(|f| f.name == name)
    }

    /// Where the coordinate `name` lies, checked against `point_step`.
    fn coordinate(&self, name: &str) -> Result<Coordinate, CloudError> {
        let Some(f) = self.field(name) else {
            let names: Vec<&str> = self.fields.iter().map(|f| f.name.as_str()).collect();
            let have = if names.is_empty() {
                "the cloud has no fields".to_string()
            } else {
                format!("the cloud's fields are {}", names.join(", "))
            };
            return Err(field_error(name, format!("field {name} missing; {have}")));
        };
        let double = match f.datatype {
            FLOAT32 => false,
            FLOAT64 => true,
            other => {
                return Err(field_error(
                    name,
                    format!(
                        "field {name}: datatype {other} ({}) is not a float (FLOAT32 = 7 or FLOAT64 = 8)",
                        datatype_name(other)
                    ),
                ))
            }
        };
        // Only the first element is read, but the whole field as declared must lie inside
        // the point: anything else means the offsets are not what the writer meant.
        let size = if double { 8u64 } else { 4 } * u64::from(f.count.max(1));
        if u64::from(f.offset) + size > u64::from(self.point_step) {
            return Err(field_error(
                name,
                format!(
                    "field {name}: offset {} + {size} bytes exceeds point_step {}",
                    f.offset, self.point_step
                ),
            ));
        }
        Ok(Coordinate {
            offset: f.offset as usize,
            double,
        })
    }

    /// The points' x, y, z in the cloud's frame, row by row (an organized cloud's rows one
    /// after the other), NaN points included. A cloud with no points gives none whatever
    /// its fields; otherwise a layout that cannot be read is an error naming the field:
    /// `x`, `y` or `z` missing or not FLOAT32/FLOAT64, a field reaching past `point_step`,
    /// a row of `width * point_step` bytes longer than `row_step`, or `data` shorter than
    /// `height * row_step`. Fields other than x, y and z are not looked at, so an odd one
    /// does not cost a cloud.
    pub fn points(&self) -> Result<Vec<[f32; 3]>, CloudError> {
        if self.is_empty() {
            return Ok(Vec::new());
        }
        let xyz = [
            self.coordinate("x")?,
            self.coordinate("y")?,
            self.coordinate("z")?,
        ];
        let (width, height) = (u64::from(self.width), u64::from(self.height));
        let (point_step, row_step) = (u64::from(self.point_step), u64::from(self.row_step));
        // u32 × u32 fits in u64: none of these products can overflow.
        let row = width * point_step;
        if row > row_step {
            return Err(layout_error(format!(
                "width {width} × point_step {point_step} = {row} bytes exceeds row_step {row_step}"
            )));
        }
        let needed = height * row_step;
        if (self.data.len() as u64) < needed {
            return Err(layout_error(format!(
                "data has {} bytes, fewer than height {height} × row_step {row_step} = {needed}",
                self.data.len()
            )));
        }
        // Every point holds x, so point_step >= 4 and the points number at most a quarter
        // of the bytes checked to be there: this allocation is bounded by the message.
        let mut out = Vec::with_capacity(self.len() as usize);
        let (point_step, row_step) = (point_step as usize, row_step as usize);
        let big = self.is_bigendian;
        for r in 0..self.height as usize {
            let row = &self.data[r * row_step..][..row_step];
            for point in row.chunks_exact(point_step).take(self.width as usize) {
                out.push(xyz.map(|c| read(point, c, big)));
            }
        }
        Ok(out)
    }
}

/// One coordinate of one point (`point` holds the whole point: the offsets were checked).
fn read(point: &[u8], c: Coordinate, big_endian: bool) -> f32 {
    let at = &point[c.offset..];
    if c.double {
        let b: [u8; 8] = at[..8].try_into().expect("checked against point_step");
        let v = if big_endian {
            f64::from_be_bytes(b)
        } else {
            f64::from_le_bytes(b)
        };
        v as f32
    } else {
        let b: [u8; 4] = at[..4].try_into().expect("checked against point_step");
        if big_endian {
            f32::from_be_bytes(b)
        } else {
            f32::from_le_bytes(b)
        }
    }
}

/// Decodes a CDR-encoded `sensor_msgs/msg/PointCloud2`. Only the CDR is checked here; the
/// point layout is [`PointCloud2::points`]'s concern.
pub fn point_cloud2(bytes: &[u8]) -> Result<PointCloud2, CdrError> {
    let mut r = CdrReader::new(bytes)?;
    let header = header(&mut r)?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    // A PointField is at least a string length, an offset, a datatype and a count.
    let n = r.sequence_len("fields", 13)?;
    let mut fields = Vec::with_capacity(n);
    for _ in 0..n {
        fields.push(PointField {
            name: r.string("fields.name")?,
            offset: r.u32("fields.offset")?,
            datatype: r.u8("fields.datatype")?,
            count: r.u32("fields.count")?,
        });
    }
    let is_bigendian = r.u8("is_bigendian")? != 0;
    let point_step = r.u32("point_step")?;
    let row_step = r.u32("row_step")?;
    let data = r.u8_sequence("data")?.to_vec();
    let is_dense = r.u8("is_dense")? != 0;
    Ok(PointCloud2 {
        header,
        height,
        width,
        fields,
        is_bigendian,
        point_step,
        row_step,
        data,
        is_dense,
    })
}

/// Builders for the tests: clouds of any layout, and their CDR.
#[cfg(test)]
pub(crate) mod build {
    use super::*;
    use crate::rosmsg::msgs::encode::CdrWriter;

    /// A cloud of `points` in `height` rows, x/y/z of `datatype` at `offsets`, with an
    /// `intensity` and a `ring` field besides, `point_step` and `row_step` as given
    /// (padding beyond the fields is filled with 0xee, so a misread shows).
    #[allow(clippy::too_many_arguments)]
    pub fn cloud(
        points: &[[f64; 3]],
        height: u32,
        datatype: u8,
        offsets: [u32; 3],
        point_step: u32,
        row_step: u32,
        big_endian: bool,
    ) -> PointCloud2 {
        let width = points.len() as u32 / height.max(1);
        let size = datatype_size(datatype).unwrap();
        let mut data = vec![0xee; (row_step * height) as usize];
        for (i, p) in points.iter().enumerate() {
            let (r, c) = (i / width as usize, i % width as usize);
            let at = r * row_step as usize + c * point_step as usize;
            for (v, off) in p.iter().zip(offsets) {
                let bytes = match (datatype, big_endian) {
                    (FLOAT64, false) => v.to_le_bytes().to_vec(),
                    (FLOAT64, true) => v.to_be_bytes().to_vec(),
                    (_, false) => (*v as f32).to_le_bytes().to_vec(),
                    (_, true) => (*v as f32).to_be_bytes().to_vec(),
                };
                let at = at + off as usize;
                data[at..at + size].copy_from_slice(&bytes[..size]);
            }
        }
        let field = |name: &str, offset, datatype| PointField {
            name: name.into(),
            offset,
            datatype,
            count: 1,
        };
        PointCloud2 {
            header: Header {
                stamp: 5,
                frame_id: "lidar".into(),
            },
            height,
            width,
            fields: vec![
                field("intensity", point_step.saturating_sub(4), FLOAT32),
                field("x", offsets[0], datatype),
                field("y", offsets[1], datatype),
                field("z", offsets[2], datatype),
                field("ring", 0, UINT16),
            ],
            is_bigendian: big_endian,
            point_step,
            row_step,
            data,
            is_dense: false,
        }
    }

    /// The CDR of `c`, little-endian.
    pub fn encode(c: &PointCloud2) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.header(c.header.stamp, &c.header.frame_id)
            .u32(c.height)
            .u32(c.width)
            .u32(c.fields.len() as u32);
        for f in &c.fields {
            w.string(&f.name).u32(f.offset).u8(f.datatype).u32(f.count);
        }
        w.u8(c.is_bigendian as u8)
            .u32(c.point_step)
            .u32(c.row_step)
            .u32(c.data.len() as u32);
        w.buf.extend_from_slice(&c.data);
        w.u8(c.is_dense as u8);
        w.buf
    }
}

#[cfg(test)]
mod tests {
    use super::build::{cloud, encode};
    use super::*;

    /// Six points, the third a no-return, in 2 rows of 3.
    fn six() -> Vec<[f64; 3]> {
        vec![
            [1.0, 2.0, 3.0],
            [-1.5, 0.25, 0.0],
            [f64::NAN; 3],
            [4.0, -4.0, 0.5],
            [0.125, 8.0, -2.0],
            [1e-3, 1e3, 7.0],
        ]
    }

    fn same(got: &[[f32; 3]], want: &[[f64; 3]]) {
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            for (a, b) in g.iter().zip(w) {
                assert!(
                    (a.is_nan() && b.is_nan()) || *a == *b as f32,
                    "{got:?} vs {want:?}"
                );
            }
        }
    }

    #[test]
    fn every_layout_gives_the_same_points() {
        let pts = six();
        // (rows, datatype, offsets, point_step, row_step, big-endian)
        let layouts = [
            (1, FLOAT32, [0, 4, 8], 12, 72, false),
            // Organized, fields out of order, point and row padding.
            (2, FLOAT32, [8, 0, 20], 32, 3 * 32 + 16, false),
            // Doubles, big-endian, unaligned offsets.
            (3, FLOAT64, [1, 9, 17], 29, 2 * 29 + 3, true),
            (1, FLOAT32, [0, 4, 8], 16, 96, true),
        ];
        for (h, dt, off, ps, rs, be) in layouts {
            let c = cloud(&pts, h, dt, off, ps, rs, be);
            same(&c.points().unwrap(), &pts);
            // Through CDR and back.
            let d = point_cloud2(&encode(&c)).unwrap();
            // `data` compares as bytes, so the NaN point compares equal.
            assert_eq!(d, c);
            same(&d.points().unwrap(), &pts);
        }
    }

    #[test]
    fn data_longer_than_the_rows_is_fine_and_an_empty_cloud_has_no_points() {
        let mut c = cloud(&six(), 2, FLOAT32, [0, 4, 8], 12, 36, false);
        c.data.extend_from_slice(&[1, 2, 3]);
        assert_eq!(c.points().unwrap().len(), 6);
        let empty = PointCloud2 {
            width: 0,
            fields: Vec::new(),
            data: Vec::new(),
            ..c
        };
        assert_eq!(empty.points().unwrap(), Vec::<[f32; 3]>::new());
    }

    fn error(c: &PointCloud2) -> CloudError {
        c.points().expect_err("a bad layout")
    }

    #[test]
    fn bad_layouts_are_errors_naming_the_field() {
        let good = cloud(&six(), 2, FLOAT32, [0, 4, 8], 12, 36, false);
        let mut no_z = good.clone();
        no_z.fields.retain(|f| f.name != "z");
        let e = error(&no_z);
        assert_eq!(e.field.as_deref(), Some("z"));
        assert_eq!(
            e.to_string(),
            "field z missing; the cloud's fields are intensity, x, y, ring"
        );

        let mut ints = good.clone();
        ints.fields[1].datatype = INT16;
        let e = error(&ints);
        assert_eq!(e.field.as_deref(), Some("x"));
        assert!(e.message.contains("datatype 3 (INT16)"), "{e}");
        ints.fields[1].datatype = 42;
        assert!(error(&ints).message.contains("datatype 42"));

        let mut past = good.clone();
        past.fields[3].offset = 12;
        let e = error(&past);
        assert_eq!(
            e.to_string(),
            "field z: offset 12 + 4 bytes exceeds point_step 12"
        );
        let mut wide = good.clone();
        wide.fields[2].count = 3;
        assert_eq!(
            error(&wide).to_string(),
            "field y: offset 4 + 12 bytes exceeds point_step 12"
        );
        let mut huge = good.clone();
        huge.fields[2].offset = u32::MAX;
        assert_eq!(error(&huge).field.as_deref(), Some("y"));

        let mut rows = good.clone();
        rows.row_step = 35;
        let e = error(&rows);
        assert_eq!(e.field, None);
        assert_eq!(
            e.to_string(),
            "width 3 × point_step 12 = 36 bytes exceeds row_step 35"
        );

        let mut short = good.clone();
        short.data.pop();
        assert_eq!(
            error(&short).to_string(),
            "data has 71 bytes, fewer than height 2 × row_step 36 = 72"
        );

        // Counts far beyond the data: an error, not an allocation.
        let mut vast = good.clone();
        vast.width = u32::MAX;
        vast.height = u32::MAX;
        vast.row_step = u32::MAX;
        assert!(error(&vast)
            .message
            .starts_with("width 4294967295 × point_step 12"));
        vast.point_step = 12;
        vast.width = 1;
        assert!(error(&vast).message.starts_with("data has 72 bytes"));
    }

    #[test]
    fn truncated_and_corrupt_messages_do_not_decode() {
        let bytes = encode(&cloud(&six(), 1, FLOAT32, [0, 4, 8], 12, 72, false));
        assert!(point_cloud2(&bytes).is_ok());
        for cut in 0..bytes.len() {
            assert!(point_cloud2(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        // The fields count (after the 12-byte header stamp + "lidar", height, width).
        let at = 4 + 8 + 4 + 6 + 2 + 8;
        assert_eq!(&bytes[at..at + 4], &5u32.to_le_bytes());
        let mut vast = bytes.clone();
        vast[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = point_cloud2(&vast).unwrap_err();
        assert!(e.message.contains("`fields` claims 4294967295"), "{e}");
        // The data count, 5 bytes from the end (count, 72 bytes, is_dense).
        let at = bytes.len() - 1 - 72 - 4;
        assert_eq!(&bytes[at..at + 4], &72u32.to_le_bytes());
        let mut long = bytes.clone();
        long[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = point_cloud2(&long).unwrap_err();
        assert!(e.message.contains("`data` claims"), "{e}");
    }
}
