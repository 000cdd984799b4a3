//! PCD files (Point Cloud Library, format v0.7): the points' `x y z`, and the VIEWPOINT.
//!
//! A PCD file is a text header of `KEYWORD values` lines, then the points:
//!
//! ```text
//! # .PCD v0.7 - Point Cloud Data file format
//! VERSION 0.7
//! FIELDS x y z intensity
//! SIZE 4 4 4 4
//! TYPE F F F F
//! COUNT 1 1 1 1
//! WIDTH 73452
//! HEIGHT 1
//! VIEWPOINT 0 0 0 1 0 0 0
//! POINTS 73452
//! DATA binary
//! ```
//!
//! Each field has a byte size (`SIZE` 1, 2, 4 or 8), a type (`TYPE` `F` float, `I`
//! signed, `U` unsigned) and a number of values (`COUNT`, 1 unless the field is an array
//! such as a 33-bin histogram). `_` names padding. `DATA` says how the points follow:
//!
//! - `ascii`: one line a point, its values separated by whitespace, field by field;
//! - `binary`: `POINTS` records of `Σ SIZE·COUNT` bytes each, the fields in header order,
//!   little-endian (PCL writes its host's order, little-endian everywhere it runs);
//! - `binary_compressed`: a little-endian u32 compressed size, a u32 uncompressed size,
//!   then that many bytes of LZF data, which inflate to the fields one after another
//!   (all points' `x`, then all points' `y`, ...: a structure of arrays, which compresses
//!   better than records). `_` fields take no room there, as PCL writes and reads it.
//!
//! The reader returns the points' `x y z` as f32 ([`PcdCloud::points`]), from fields `F`
//! of size 4 or 8 (f64 rounded to f32), wherever they stand among the fields; every
//! other field is skipped by its size. NaN points (the no-returns of an organized cloud)
//! are kept: the caller decides what to do with them. `VIEWPOINT tx ty tz qw qx qy qz`,
//! the sensor's pose in the cloud's frame, is returned as [`PcdCloud::viewpoint`] and not
//! applied (the points stay as written). Missing `SIZE`, `TYPE`, `COUNT` and `VIEWPOINT`
//! lines take PCL's defaults (4, `F`, 1, the identity); `WIDTH`/`HEIGHT` and `POINTS`
//! must agree where both are given. Points after the `POINTS`th are ignored, as PCL does.
//!
//! Errors name the file: [`Error::Parse`] with the 1-based line for the header and for
//! ascii point lines (fields counted from 1 on the line, the keyword being field 1),
//! [`Error::Input`] for binary data that does not fit the header. No count read from the
//! file is trusted before it is checked against the bytes present, so a lying header
//! cannot make the reader allocate more than the file's size allows, and no input makes
//! it panic.

use std::path::Path;

use super::{quote, Fields};
use crate::error::{Error, Result};
use crate::transform::Transform3;

/// How a PCD file stores its points (its `DATA` line).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PcdEncoding {
    /// `DATA ascii`: a text line a point.
    Ascii,
    /// `DATA binary`: little-endian records, one a point.
    Binary,
    /// `DATA binary_compressed`: LZF-compressed columns, one a field.
    BinaryCompressed,
}

/// What a PCD file gives a mapper.
#[derive(Clone, Debug, PartialEq)]
pub struct PcdCloud {
    /// Every point's `x y z`, in file order, NaN points included.
    pub points: Vec<[f32; 3]>,
    /// The `VIEWPOINT`: the pose of the sensor in the cloud's frame (identity when the
    /// header has none). Not applied to `points`.
    pub viewpoint: Transform3,
    /// `WIDTH`: points a row (all of them for an unorganized cloud).
    pub width: usize,
    /// `HEIGHT`: rows (1 for an unorganized cloud).
    pub height: usize,
    /// The `DATA` encoding the points were read from.
    pub encoding: PcdEncoding,
}

/// The most bytes LZF data can inflate to per compressed byte: a 3-byte back reference
/// repeats at most 264 bytes (7 + 255 + 2). A header claiming more than this is lying.
const LZF_MAX_EXPANSION: u128 = 88;

/// The coordinates read, in output order.
const XYZ: [&str; 3] = ["x", "y", "z"];

/// Names of the VIEWPOINT values, in file order.
const VIEWPOINT_VALUES: [&str; 7] = ["tx", "ty", "tz", "qw", "qx", "qy", "qz"];

/// Reads the PCD file at `path`.
///
/// Errors: [`Error::Io`] when the file cannot be read, [`Error::Input`] for a directory or
/// point data that does not match the header, [`Error::Parse`] for a malformed header or
/// ascii point line (see the module documentation).
pub fn read_pcd(path: &Path) -> Result<PcdCloud> {
    let bytes = super::kitti::read_bytes(path, "PCD file")?;
    parse_pcd(path, &bytes)
}

/// Like [`read_pcd`], from the file's bytes (`path` names it in errors).
pub fn parse_pcd(path: &Path, bytes: &[u8]) -> Result<PcdCloud> {
    let header = parse_header(path, bytes)?;
    // parse_header returns a start within the file.
    let body = &bytes[header.data_start..];
    let points = match header.encoding {
        PcdEncoding::Ascii => read_ascii(path, &header, body)?,
        PcdEncoding::Binary => read_binary(path, &header, body)?,
        PcdEncoding::BinaryCompressed => read_compressed(path, &header, body)?,
    };
    Ok(PcdCloud {
        points,
        viewpoint: header.viewpoint,
        width: header.width,
        height: header.height,
        encoding: header.encoding,
    })
}

/// One field of the header.
#[derive(Clone, Debug)]
struct Field {
    name: String,
    size: usize,
    kind: char,
    count: usize,
}

impl Field {
    /// Bytes the field takes in a binary record.
    fn bytes(&self) -> usize {
        // parse_header checked that the whole record's size fits.
        self.size * self.count
    }

    fn is_padding(&self) -> bool {
        self.name == "_"
    }
}

/// The header, checked: every count in it is consistent with the others.
#[derive(Debug)]
struct Header {
    fields: Vec<Field>,
    /// Indices into `fields` of x, y and z.
    xyz: [usize; 3],
    points: usize,
    width: usize,
    height: usize,
    viewpoint: Transform3,
    encoding: PcdEncoding,
    /// The 1-based line of `DATA`; ascii point lines follow it.
    data_line: usize,
    /// The byte offset of the point data.
    data_start: usize,
    /// Bytes of one binary record, padding included.
    record_bytes: usize,
}

/// A header line's values, and the line they were on.
type Line<T> = Option<(usize, T)>;

/// The header lines as read, before they are checked against each other.
#[derive(Default)]
struct HeaderLines {
    fields: Line<Vec<String>>,
    sizes: Line<Vec<usize>>,
    types: Line<Vec<char>>,
    counts: Line<Vec<usize>>,
    width: Line<usize>,
    height: Line<usize>,
    points: Line<usize>,
    viewpoint: Line<Transform3>,
    version: Line<()>,
}

fn parse_header(path: &Path, bytes: &[u8]) -> Result<Header> {
    let parse_error = |line: usize, message: String| Error::Parse {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut lines = HeaderLines::default();
    let mut start = 0;
    let mut line_no = 0;
    let mut tokens: Vec<&str> = Vec::new();
    while start < bytes.len() {
        line_no += 1;
        let end = bytes[start..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |n| start + n);
        let next = (end + 1).min(bytes.len());
        let Ok(line) = std::str::from_utf8(&bytes[start..end]) else {
            return Err(parse_error(
                line_no,
                "the header line is not text; is this a PCD file?".into(),
            ));
        };
        start = next;
        let line = if line_no == 1 {
            line.strip_prefix('\u{feff}').unwrap_or(line)
        } else {
            line
        };
        tokens.clear();
        tokens.extend(line.split_ascii_whitespace());
        let Some(&keyword) = tokens.first() else {
            continue;
        };
        if keyword.starts_with('#') {
            continue;
        }
        if keyword == "DATA" {
            let encoding = match tokens.get(1..) {
                Some(["ascii"]) => PcdEncoding::Ascii,
                Some(["binary"]) => PcdEncoding::Binary,
                Some(["binary_compressed"]) => PcdEncoding::BinaryCompressed,
                _ => {
                    return Err(parse_error(
                        line_no,
                        format!(
                            "DATA {}: expected DATA ascii, DATA binary or DATA binary_compressed",
                            quote(&tokens[1..].join(" "))
                        ),
                    ))
                }
            };
            return check_header(lines, encoding, line_no, next)
                .map_err(|(l, m)| parse_error(l, m));
        }
        read_header_line(&mut lines, &tokens, line_no).map_err(|m| parse_error(line_no, m))?;
    }
    Err(Error::Input {
        path: path.to_path_buf(),
        message: format!(
            "the header ends after {line_no} lines without a DATA line; is this a PCD file?"
        ),
    })
}

/// Records one header line other than DATA (`tokens` not empty, not a comment).
fn read_header_line(
    lines: &mut HeaderLines,
    tokens: &[&str],
    line_no: usize,
) -> std::result::Result<(), String> {
    let keyword = tokens[0];
    let fields = Fields::new(header_keyword(keyword), tokens);
    let once = |slot_line: Option<usize>| match slot_line {
        Some(first) => Err(format!("{keyword} is given twice (first on line {first})")),
        None => Ok(()),
    };
    // The values of SIZE, TYPE and COUNT, one per field: FIELDS must come first.
    let per_field = |names: &Line<Vec<String>>| -> std::result::Result<Vec<String>, String> {
        let Some((_, names)) = names else {
            return Err(format!(
                "{keyword} comes before FIELDS; the header must name the fields first"
            ));
        };
        if names.len() != tokens.len() - 1 {
            return Err(format!(
                "FIELDS has {} names but {keyword} has {} values",
                names.len(),
                tokens.len() - 1
            ));
        }
        Ok(names.clone())
    };
    match keyword {
        "VERSION" => {
            // PCL reads any version the same way; the keywords below say what matters.
            once(lines.version.as_ref().map(|l| l.0))?;
            lines.version = Some((line_no, ()));
        }
        // COLUMNS is FIELDS in files older than v0.6.
        "FIELDS" | "COLUMNS" => {
            once(lines.fields.as_ref().map(|l| l.0))?;
            if tokens.len() < 2 {
                return Err(format!("{keyword} names no fields"));
            }
            let names = tokens[1..].iter().map(|s| s.to_string()).collect();
            lines.fields = Some((line_no, names));
        }
        "SIZE" => {
            once(lines.sizes.as_ref().map(|l| l.0))?;
            let names = per_field(&lines.fields)?;
            let mut sizes = Vec::with_capacity(names.len());
            for (i, name) in names.iter().enumerate() {
                let size = fields.count(i + 1, name)?;
                if !matches!(size, 1 | 2 | 4 | 8) {
                    return Err(fields.error(
                        i + 1,
                        name,
                        &format_args!("{size} is not 1, 2, 4 or 8 bytes"),
                    ));
                }
                sizes.push(size);
            }
            lines.sizes = Some((line_no, sizes));
        }
        "TYPE" => {
            once(lines.types.as_ref().map(|l| l.0))?;
            let names = per_field(&lines.fields)?;
            let mut types = Vec::with_capacity(names.len());
            for (i, name) in names.iter().enumerate() {
                let kind = match tokens[i + 1] {
                    "F" => 'F',
                    "I" => 'I',
                    "U" => 'U',
                    other => {
                        return Err(fields.error(
                            i + 1,
                            name,
                            &format_args!("{} is not F, I or U", quote(other)),
                        ))
                    }
                };
                types.push(kind);
            }
            lines.types = Some((line_no, types));
        }
        "COUNT" => {
            once(lines.counts.as_ref().map(|l| l.0))?;
            let names = per_field(&lines.fields)?;
            let mut counts = Vec::with_capacity(names.len());
            for (i, name) in names.iter().enumerate() {
                // COUNT 0 is allowed: PCL drops such a field, and it takes no room here.
                counts.push(fields.count(i + 1, name)?);
            }
            lines.counts = Some((line_no, counts));
        }
        "WIDTH" | "HEIGHT" | "POINTS" => {
            let slot = match keyword {
                "WIDTH" => &mut lines.width,
                "HEIGHT" => &mut lines.height,
                _ => &mut lines.points,
            };
            once(slot.as_ref().map(|l| l.0))?;
            if tokens.len() != 2 {
                return Err(format!(
                    "{keyword} takes one value, the line has {}",
                    tokens.len() - 1
                ));
            }
            *slot = Some((line_no, fields.count(1, "value")?));
        }
        "VIEWPOINT" => {
            once(lines.viewpoint.as_ref().map(|l| l.0))?;
            if tokens.len() != 8 {
                return Err(format!(
                    "VIEWPOINT takes 7 values (tx ty tz qw qx qy qz), the line has {}",
                    tokens.len() - 1
                ));
            }
            let mut v = [0.0; 7];
            for (i, name) in VIEWPOINT_VALUES.iter().enumerate() {
                v[i] = fields.finite(i + 1, name, "a viewpoint must be finite")?;
            }
            let rotation = super::poses::unit_quaternion([v[4], v[5], v[6], v[3]])
                .map_err(|m| format!("VIEWPOINT: fields 5-8 (qw qx qy qz): {m}"))?;
            let viewpoint = Transform3 {
                translation: [v[0], v[1], v[2]],
                rotation,
            };
            lines.viewpoint = Some((line_no, viewpoint));
        }
        other => {
            return Err(format!(
                "{} is not a PCD header keyword (VERSION, FIELDS, SIZE, TYPE, COUNT, WIDTH, \
                 HEIGHT, VIEWPOINT, POINTS, DATA); is this a PCD file?",
                quote(other)
            ))
        }
    }
    Ok(())
}

/// The keyword as a static string, for [`Fields`] (which names the record it reads).
fn header_keyword(keyword: &str) -> &'static str {
    match keyword {
        "SIZE" => "SIZE",
        "TYPE" => "TYPE",
        "COUNT" => "COUNT",
        "WIDTH" => "WIDTH",
        "HEIGHT" => "HEIGHT",
        "POINTS" => "POINTS",
        "VIEWPOINT" => "VIEWPOINT",
        _ => "header",
    }
}

/// Checks the header lines against each other once DATA (on `data_line`, its points at
/// byte `data_start`) is reached; an error carries the line it is about.
fn check_header(
    lines: HeaderLines,
    encoding: PcdEncoding,
    data_line: usize,
    data_start: usize,
) -> std::result::Result<Header, (usize, String)> {
    let Some((fields_line, names)) = lines.fields else {
        return Err((
            data_line,
            "the header has no FIELDS line before DATA".into(),
        ));
    };
    let n = names.len();
    let size_line = lines.sizes.as_ref().map_or(fields_line, |l| l.0);
    let type_line = lines.types.as_ref().map_or(fields_line, |l| l.0);
    let count_line = lines.counts.as_ref().map_or(fields_line, |l| l.0);
    // PCL's defaults for headers that leave these out: every field one float32.
    let sizes = lines.sizes.map_or(vec![4; n], |(_, s)| s);
    let types = lines.types.map_or(vec!['F'; n], |(_, t)| t);
    let counts = lines.counts.map_or(vec![1; n], |(_, c)| c);
    let fields: Vec<Field> = (0..n)
        .map(|i| Field {
            name: names[i].clone(),
            size: sizes[i],
            kind: types[i],
            count: counts[i],
        })
        .collect();

    let mut xyz = [0; 3];
    for (slot, name) in xyz.iter_mut().zip(XYZ) {
        let mut at = fields.iter().enumerate().filter(|(_, f)| f.name == name);
        *slot = match (at.next(), at.next()) {
            (Some((i, _)), None) => i,
            (None, _) => {
                return Err((
                    fields_line,
                    format!(
                        "FIELDS has no {name} field; a cloud needs x, y and z (FIELDS: {})",
                        names.join(" ")
                    ),
                ))
            }
            (Some((i, _)), Some((j, _))) => {
                return Err((
                    fields_line,
                    format!("FIELDS names {name} twice (fields {} and {})", i + 2, j + 2),
                ))
            }
        };
        let f = &fields[*slot];
        let field_no = *slot + 2;
        if f.count != 1 {
            return Err((
                count_line,
                format!(
                    "COUNT: field {field_no} ({name}) is {}; a coordinate holds one value",
                    f.count
                ),
            ));
        }
        if f.kind != 'F' {
            return Err((
                type_line,
                format!(
                    "TYPE: field {field_no} ({name}) is {}; coordinates are read from floats (F)",
                    f.kind
                ),
            ));
        }
        if !matches!(f.size, 4 | 8) {
            return Err((
                size_line,
                format!(
                    "SIZE: field {field_no} ({name}) is {}; a float coordinate is 4 or 8 bytes",
                    f.size
                ),
            ));
        }
    }

    let record_bytes = fields
        .iter()
        .try_fold(0usize, |sum, f| {
            f.size.checked_mul(f.count)?.checked_add(sum)
        })
        .ok_or((
            count_line,
            "the fields' SIZE × COUNT add up to more bytes a point than any file holds".to_string(),
        ))?;

    let (points, width, height) = match (lines.points, lines.width) {
        (Some((points_line, points)), Some((_, width))) => {
            let height = lines.height.map_or(1, |(_, h)| h);
            if width.checked_mul(height) != Some(points) {
                return Err((
                    points_line,
                    format!("POINTS is {points}, but WIDTH × HEIGHT is {width} × {height}"),
                ));
            }
            (points, width, height)
        }
        (Some((_, points)), None) => match lines.height {
            Some((height_line, h)) if h != 1 => {
                return Err((
                    height_line,
                    format!("HEIGHT is {h} but the header has no WIDTH"),
                ))
            }
            _ => (points, points, 1),
        },
        (None, Some((width_line, width))) => {
            let height = lines.height.map_or(1, |(_, h)| h);
            let points = width.checked_mul(height).ok_or((
                width_line,
                format!("WIDTH × HEIGHT ({width} × {height}) is more points than any file holds"),
            ))?;
            (points, width, height)
        }
        (None, None) => {
            return Err((
                data_line,
                "the header has neither POINTS nor WIDTH: it does not say how many points follow"
                    .into(),
            ))
        }
    };

    Ok(Header {
        fields,
        xyz,
        points,
        width,
        height,
        viewpoint: lines.viewpoint.map_or(Transform3::IDENTITY, |(_, v)| v),
        encoding,
        data_line,
        data_start,
        record_bytes,
    })
}

/// The value of a float coordinate of `size` bytes at the start of `bytes`.
fn coordinate(bytes: &[u8], size: usize) -> f32 {
    match (size, bytes) {
        (4, [a, b, c, d, ..]) => f32::from_le_bytes([*a, *b, *c, *d]),
        (8, [a, b, c, d, e, f, g, h, ..]) => {
            f64::from_le_bytes([*a, *b, *c, *d, *e, *f, *g, *h]) as f32
        }
        // The header check admits only sizes 4 and 8, and callers pass enough bytes.
        _ => f32::NAN,
    }
}

fn read_ascii(path: &Path, header: &Header, body: &[u8]) -> Result<Vec<[f32; 3]>> {
    // Σ COUNT ≤ Σ SIZE·COUNT, which check_header bounded.
    let values_per_point: usize = header.fields.iter().map(|f| f.count).sum();
    let token_of = |field: usize| -> usize { header.fields[..field].iter().map(|f| f.count).sum() };
    let xyz_tokens = header.xyz.map(token_of);
    let xyz_sizes = header.xyz.map(|i| header.fields[i].size);

    // Every point takes at least one character and a separator per value.
    let most_points = body.len() / values_per_point.saturating_mul(2).max(1) + 1;
    let mut points = Vec::with_capacity(header.points.min(most_points));
    let mut tokens: Vec<&str> = Vec::new();
    for (i, raw) in body.split(|&b| b == b'\n').enumerate() {
        if points.len() == header.points {
            break;
        }
        let line_no = header.data_line + 1 + i;
        let parse_error = |message: String| Error::Parse {
            path: path.to_path_buf(),
            line: line_no,
            message,
        };
        let Ok(line) = std::str::from_utf8(raw) else {
            return Err(parse_error(
                "DATA ascii: the point line is not text; is the DATA line right?".into(),
            ));
        };
        tokens.clear();
        tokens.extend(line.split_ascii_whitespace());
        if tokens.is_empty() {
            continue;
        }
        if tokens.len() != values_per_point {
            return Err(parse_error(format!(
                "DATA ascii: point {} has {} values, the header's fields hold {values_per_point}",
                points.len() + 1,
                tokens.len()
            )));
        }
        let fields = Fields::new("DATA ascii", &tokens);
        let mut p = [0.0f32; 3];
        for k in 0..3 {
            let token = tokens[xyz_tokens[k]];
            // f32 fields are parsed as f32: through f64 a decimal can round twice.
            let value = if xyz_sizes[k] == 4 {
                token.parse::<f32>().ok()
            } else {
                token.parse::<f64>().ok().map(|v| v as f32)
            };
            p[k] = value.ok_or_else(|| {
                parse_error(fields.error(
                    xyz_tokens[k],
                    &XYZ[k],
                    &format_args!("{} is not a number", quote(token)),
                ))
            })?;
        }
        points.push(p);
    }
    if points.len() < header.points {
        return Err(Error::Input {
            path: path.to_path_buf(),
            message: format!(
                "DATA ascii: the header says POINTS {}, the file holds {} point lines",
                header.points,
                points.len()
            ),
        });
    }
    Ok(points)
}

fn read_binary(path: &Path, header: &Header, body: &[u8]) -> Result<Vec<[f32; 3]>> {
    let need = header.points as u128 * header.record_bytes as u128;
    if need > body.len() as u128 {
        return Err(Error::Input {
            path: path.to_path_buf(),
            message: format!(
                "DATA binary needs {} points × {} bytes = {need} bytes, the file has {}",
                header.points,
                header.record_bytes,
                body.len()
            ),
        });
    }
    let offset_of =
        |field: usize| -> usize { header.fields[..field].iter().map(Field::bytes).sum() };
    let offsets = header.xyz.map(offset_of);
    let sizes = header.xyz.map(|i| header.fields[i].size);
    // A record holds x, y and z, so it is at least 12 bytes; need ≤ body bounds the rest.
    Ok(body
        .chunks_exact(header.record_bytes)
        .take(header.points)
        .map(|record| [0, 1, 2].map(|k| coordinate(&record[offsets[k]..], sizes[k])))
        .collect())
}

fn read_compressed(path: &Path, header: &Header, body: &[u8]) -> Result<Vec<[f32; 3]>> {
    let input_error = |message: String| Error::Input {
        path: path.to_path_buf(),
        message: format!("DATA binary_compressed: {message}"),
    };
    let (Some(sizes), Some(lzf)) = (body.get(..8), body.get(8..)) else {
        return Err(input_error(format!(
            "{} bytes follow the header, fewer than the 8 of the compressed and uncompressed sizes",
            body.len()
        )));
    };
    let compressed = u32::from_le_bytes([sizes[0], sizes[1], sizes[2], sizes[3]]) as usize;
    let uncompressed = u32::from_le_bytes([sizes[4], sizes[5], sizes[6], sizes[7]]) as u128;
    // Padding fields are not stored in the columns.
    let stored: Vec<usize> = (0..header.fields.len())
        .filter(|&i| !header.fields[i].is_padding())
        .collect();
    let stored_record: usize = stored.iter().map(|&i| header.fields[i].bytes()).sum();
    let expected = header.points as u128 * stored_record as u128;
    if uncompressed != expected {
        return Err(input_error(format!(
            "the data inflate to {uncompressed} bytes, but POINTS {} × {stored_record} bytes \
             (the fields other than _) = {expected}",
            header.points
        )));
    }
    let Some(lzf) = lzf.get(..compressed) else {
        return Err(input_error(format!(
            "the compressed block is {compressed} bytes, the file holds {} after the sizes",
            lzf.len()
        )));
    };
    if expected == 0 {
        return Ok(Vec::new());
    }
    if expected > compressed as u128 * LZF_MAX_EXPANSION {
        return Err(input_error(format!(
            "{compressed} bytes of LZF data inflate to at most {} bytes, not the {expected} the \
             header says",
            compressed as u128 * LZF_MAX_EXPANSION
        )));
    }
    // expected ≤ 88 × the file's size, so this allocation is bounded by the file.
    let columns = lzf_decompress(lzf, expected as usize)
        .map_err(|m| input_error(format!("corrupt LZF data: {m}")))?;

    let mut column_start = vec![0usize; header.fields.len()];
    let mut start = 0;
    for &i in &stored {
        column_start[i] = start;
        start += header.points * header.fields[i].bytes();
    }
    let sizes = header.xyz.map(|i| header.fields[i].size);
    let starts = header.xyz.map(|i| column_start[i]);
    Ok((0..header.points)
        .map(|p| [0, 1, 2].map(|k| coordinate(&columns[starts[k] + p * sizes[k]..], sizes[k])))
        .collect())
}

/// Inflates LZF data (liblzf's format, which PCL uses) to exactly `out_len` bytes, or says
/// where it is corrupt. Each control byte `c` starts either a literal run (`c < 32`: the
/// next `c + 1` bytes) or a back reference (length `c >> 5`, 7 meaning "add the next
/// byte", plus 2; distance `((c & 31) << 8) + next byte + 1` back into the output).
fn lzf_decompress(input: &[u8], out_len: usize) -> std::result::Result<Vec<u8>, String> {
    let mut out: Vec<u8> = Vec::with_capacity(out_len);
    let mut i = 0;
    let past_end = |at: usize| {
        format!(
            "the control byte at offset {at} needs more bytes than the {} there are",
            input.len()
        )
    };
    while i < input.len() {
        let at = i;
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < 32 {
            let run = ctrl + 1;
            let literal = input.get(i..i + run).ok_or_else(|| past_end(at))?;
            if out.len() + run > out_len {
                return Err(format!("the data inflate to more than {out_len} bytes"));
            }
            out.extend_from_slice(literal);
            i += run;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *input.get(i).ok_or_else(|| past_end(at))? as usize;
                i += 1;
            }
            let low = *input.get(i).ok_or_else(|| past_end(at))? as usize;
            i += 1;
            let len = len + 2;
            let distance = ((ctrl & 0x1f) << 8) + low + 1;
            if distance > out.len() {
                return Err(format!(
                    "the back reference at offset {at} reaches {distance} bytes back, before \
                     the start of the data"
                ));
            }
            if out.len() + len > out_len {
                return Err(format!("the data inflate to more than {out_len} bytes"));
            }
            let from = out.len() - distance;
            if distance >= len {
                out.extend_from_within(from..from + len);
            } else {
                // An overlapping reference repeats what it is still writing.
                for k in from..from + len {
                    out.push(out[k]);
                }
            }
        }
    }
    if out.len() != out_len {
        return Err(format!(
            "the data inflate to {} bytes, not the {out_len} the header says",
            out.len()
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::test_support::shared_dataset;

    /// A field of a test file: name, SIZE, TYPE, COUNT.
    #[derive(Clone, Copy)]
    struct F(&'static str, usize, char, usize);

    const XYZ_F32: [F; 3] = [F("x", 4, 'F', 1), F("y", 4, 'F', 1), F("z", 4, 'F', 1)];

    /// One value as the field stores it, little-endian.
    fn encode(field: F, v: f64, out: &mut Vec<u8>) {
        match (field.2, field.1) {
            ('F', 4) => out.extend_from_slice(&(v as f32).to_le_bytes()),
            ('F', 8) => out.extend_from_slice(&v.to_le_bytes()),
            ('U', 1) => out.push(v as u8),
            ('I', 1) => out.extend_from_slice(&(v as i8).to_le_bytes()),
            ('U', 2) => out.extend_from_slice(&(v as u16).to_le_bytes()),
            ('I', 2) => out.extend_from_slice(&(v as i16).to_le_bytes()),
            ('U', 4) => out.extend_from_slice(&(v as u32).to_le_bytes()),
            ('I', 4) => out.extend_from_slice(&(v as i32).to_le_bytes()),
            ('U', 8) => out.extend_from_slice(&(v as u64).to_le_bytes()),
            ('I', 8) => out.extend_from_slice(&(v as i64).to_le_bytes()),
            other => panic!("no such field type {other:?}"),
        }
    }

    fn ascii_value(field: F, v: f64) -> String {
        match (field.2, field.1) {
            ('F', 4) => format!("{}", v as f32),
            ('F', _) => format!("{v}"),
            _ => format!("{}", v as i64),
        }
    }

    /// LZF data of `data` as literal runs only: valid LZF that any decoder reads.
    fn lzf_literal_runs(data: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        for run in data.chunks(32) {
            out.push(run.len() as u8 - 1);
            out.extend_from_slice(run);
        }
        out
    }

    fn header(fields: &[F], points: usize, data: &str) -> String {
        let list = |f: &dyn Fn(&F) -> String| fields.iter().map(f).collect::<Vec<_>>().join(" ");
        format!(
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {}\nSIZE {}\nTYPE {}\n\
             COUNT {}\nWIDTH {points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n",
            list(&|f| f.0.to_string()),
            list(&|f| f.1.to_string()),
            list(&|f| f.2.to_string()),
            list(&|f| f.3.to_string()),
        )
    }

    /// A PCD file of `values` (each point's values, field by field, count by count).
    fn pcd_file(fields: &[F], values: &[Vec<f64>], encoding: PcdEncoding) -> Vec<u8> {
        let name = match encoding {
            PcdEncoding::Ascii => "ascii",
            PcdEncoding::Binary => "binary",
            PcdEncoding::BinaryCompressed => "binary_compressed",
        };
        let mut out = header(fields, values.len(), name).into_bytes();
        // The field each value of a point belongs to.
        let owners: Vec<F> = fields
            .iter()
            .flat_map(|f| std::iter::repeat_n(*f, f.3))
            .collect();
        match encoding {
            PcdEncoding::Ascii => {
                for point in values {
                    let line: Vec<String> = owners
                        .iter()
                        .zip(point)
                        .map(|(f, v)| ascii_value(*f, *v))
                        .collect();
                    out.extend_from_slice(line.join(" ").as_bytes());
                    out.push(b'\n');
                }
            }
            PcdEncoding::Binary => {
                for point in values {
                    for (f, v) in owners.iter().zip(point) {
                        encode(*f, *v, &mut out);
                    }
                }
            }
            PcdEncoding::BinaryCompressed => {
                let mut columns = Vec::new();
                let mut first = 0;
                for f in fields {
                    if f.0 != "_" {
                        for point in values {
                            for v in &point[first..first + f.3] {
                                encode(*f, *v, &mut columns);
                            }
                        }
                    }
                    first += f.3;
                }
                let lzf = lzf_literal_runs(&columns);
                out.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
                out.extend_from_slice(&(columns.len() as u32).to_le_bytes());
                out.extend_from_slice(&lzf);
            }
        }
        out
    }

    const ENCODINGS: [PcdEncoding; 3] = [
        PcdEncoding::Ascii,
        PcdEncoding::Binary,
        PcdEncoding::BinaryCompressed,
    ];

    fn parse(bytes: &[u8]) -> Result<PcdCloud> {
        parse_pcd(Path::new("cloud.pcd"), bytes)
    }

    fn parse_error(bytes: &[u8]) -> (usize, String) {
        match parse(bytes) {
            Err(Error::Parse {
                path,
                line,
                message,
            }) => {
                assert_eq!(path, Path::new("cloud.pcd"));
                (line, message)
            }
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    fn input_error(bytes: &[u8]) -> String {
        match parse(bytes) {
            Err(e @ Error::Input { .. }) => e.to_string(),
            other => panic!("expected an input error, got {other:?}"),
        }
    }

    fn bits(points: &[[f32; 3]]) -> Vec<[u32; 3]> {
        points.iter().map(|p| p.map(f32::to_bits)).collect()
    }

    #[test]
    fn every_encoding_round_trips_xyz() {
        let values = vec![
            vec![1.5, -2.25, 3.0],
            vec![0.1, 1e-7, -123456.78],
            vec![f64::NAN, f64::NAN, f64::NAN],
            vec![f64::INFINITY, -0.0, 6.5],
        ];
        let want: Vec<[f32; 3]> = values
            .iter()
            .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
            .collect();
        for encoding in ENCODINGS {
            let cloud = parse(&pcd_file(&XYZ_F32, &values, encoding)).unwrap();
            assert_eq!(cloud.encoding, encoding);
            assert_eq!(bits(&cloud.points), bits(&want), "{encoding:?}");
            assert_eq!((cloud.width, cloud.height), (4, 1));
            assert_eq!(cloud.viewpoint, Transform3::IDENTITY);
        }
    }

    #[test]
    fn fields_in_any_order_with_arrays_padding_and_f64_coordinates() {
        let fields = [
            F("intensity", 2, 'U', 1),
            F("z", 8, 'F', 1),
            F("_", 1, 'U', 3),
            F("normal", 4, 'F', 3),
            F("y", 4, 'F', 1),
            F("fpfh", 1, 'I', 5),
            F("x", 8, 'F', 1),
            F("rgb", 4, 'U', 1),
        ];
        let values: Vec<Vec<f64>> = (0..40)
            .map(|i| {
                let i = i as f64;
                let mut v = vec![i * 3.0, 0.123456789012 * i - 2.0, 0.0, 0.0, 0.0];
                v.extend([0.5, 0.25, 0.125, -1.0 - i / 7.0]);
                v.extend([-1.0, 2.0, -3.0, 4.0, -5.0]);
                v.extend([1e10 / (i + 1.0), 4278190080.0]);
                v
            })
            .collect();
        let want: Vec<[f32; 3]> = values
            .iter()
            .map(|v| [v[14] as f32, v[8] as f32, v[1] as f32])
            .collect();
        for encoding in ENCODINGS {
            let cloud = parse(&pcd_file(&fields, &values, encoding)).unwrap();
            assert_eq!(bits(&cloud.points), bits(&want), "{encoding:?}");
        }
    }

    #[test]
    fn header_defaults_viewpoint_and_organized_clouds() {
        // No SIZE, TYPE, COUNT or WIDTH: every field is one float32, as PCL assumes.
        let mut bytes = b"FIELDS x y z\nPOINTS 2\nDATA binary\n".to_vec();
        for v in [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let cloud = parse(&bytes).unwrap();
        assert_eq!(cloud.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        assert_eq!((cloud.width, cloud.height), (2, 1));

        // An organized 2 × 2 cloud without POINTS, a rotated viewpoint, CRLF line ends,
        // blank lines and trailing lines past the POINTS-th.
        let text = "VERSION .7\r\nFIELDS x y z\r\n\r\nSIZE 4 4 4\r\nTYPE F F F\r\nWIDTH 2\r\nHEIGHT 2\r\n\
                    VIEWPOINT 1 2 3 0.7071068 0 0 0.7071068\r\nDATA ascii\r\n1 2 3\r\n\r\nnan nan nan\r\n4 5 6\r\n7 8 9\r\nignored\r\n";
        let cloud = parse(text.as_bytes()).unwrap();
        assert_eq!((cloud.width, cloud.height), (2, 2));
        assert_eq!(cloud.points.len(), 4);
        assert!(cloud.points[1].iter().all(|v| v.is_nan()));
        assert_eq!(cloud.points[3], [7.0, 8.0, 9.0]);
        assert_eq!(cloud.viewpoint.translation, [1.0, 2.0, 3.0]);
        // qw qx qy qz = a quarter turn about z: x goes to y.
        let x = cloud.viewpoint.rotate([1.0, 0.0, 0.0]);
        assert!(x[0].abs() < 1e-6 && (x[1] - 1.0).abs() < 1e-6, "{x:?}");

        // No points at all is a valid, empty cloud in every encoding.
        for encoding in ENCODINGS {
            let mut bytes = pcd_file(&XYZ_F32, &[], encoding);
            if encoding == PcdEncoding::BinaryCompressed {
                // PCL writes zero sizes and no data for an empty cloud.
                bytes.truncate(bytes.len() - 8);
                bytes.extend_from_slice(&[0; 8]);
            }
            assert!(parse(&bytes).unwrap().points.is_empty(), "{encoding:?}");
        }
    }

    #[test]
    fn bad_headers_name_their_line() {
        let ok = "VERSION 0.7\nFIELDS x y z _\nSIZE 4 4 4 1\nTYPE F F F U\nCOUNT 1 1 1 4\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3 4 5 6 7\n";
        assert!(parse(ok.as_bytes()).is_ok());
        let cases: &[(&str, &str, usize, &str)] = &[
            (
                "SIZE 4 4 4 1",
                "SIZE 4 4 4",
                3,
                "FIELDS has 4 names but SIZE has 3 values",
            ),
            (
                "SIZE 4 4 4 1",
                "SIZE 4 4 3 1",
                3,
                "SIZE: field 4 (z): 3 is not 1, 2, 4 or 8 bytes",
            ),
            (
                "SIZE 4 4 4 1",
                "SIZE 4 4 x 1",
                3,
                "SIZE: field 4 (z): \"x\" is not a non-negative integer",
            ),
            (
                "TYPE F F F U",
                "TYPE F F D U",
                4,
                "TYPE: field 4 (z): \"D\" is not F, I or U",
            ),
            (
                "TYPE F F F U",
                "TYPE F F F",
                4,
                "FIELDS has 4 names but TYPE has 3 values",
            ),
            (
                "TYPE F F F U",
                "TYPE F I F U",
                4,
                "TYPE: field 3 (y) is I; coordinates are read from floats",
            ),
            (
                "COUNT 1 1 1 4",
                "COUNT 1 2 1 4",
                5,
                "COUNT: field 3 (y) is 2; a coordinate holds one value",
            ),
            (
                "COUNT 1 1 1 4",
                "COUNT 1 1 1 -4",
                5,
                "COUNT: field 5 (_): \"-4\" is not a non-negative integer",
            ),
            (
                "SIZE 4 4 4 1",
                "SIZE 4 2 4 1",
                3,
                "SIZE: field 3 (y) is 2; a float coordinate is 4 or 8 bytes",
            ),
            (
                "FIELDS x y z _",
                "FIELDS x y zz _",
                2,
                "FIELDS has no z field; a cloud needs x, y and z (FIELDS: x y zz _)",
            ),
            (
                "FIELDS x y z _",
                "FIELDS x y x _",
                2,
                "FIELDS names x twice (fields 2 and 4)",
            ),
            (
                "WIDTH 1",
                "WIDTH one",
                6,
                "WIDTH: field 2 (value): \"one\" is not a non-negative integer",
            ),
            (
                "WIDTH 1",
                "WIDTH 1 1",
                6,
                "WIDTH takes one value, the line has 2",
            ),
            (
                "POINTS 1",
                "POINTS 2",
                8,
                "POINTS is 2, but WIDTH × HEIGHT is 1 × 1",
            ),
            (
                "HEIGHT 1",
                "HEIGHT 1\nHEIGHT 1",
                8,
                "HEIGHT is given twice (first on line 7)",
            ),
            (
                "DATA ascii",
                "DATA text",
                9,
                "DATA \"text\": expected DATA ascii, DATA binary or DATA binary_compressed",
            ),
            ("DATA ascii", "DATA", 9, "DATA \"\": expected"),
            (
                "HEIGHT 1",
                "HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0",
                8,
                "VIEWPOINT takes 7 values",
            ),
            (
                "HEIGHT 1",
                "HEIGHT 1\nVIEWPOINT 0 0 0 2 0 0 0",
                8,
                "VIEWPOINT: fields 5-8 (qw qx qy qz): the quaternion's norm is 2",
            ),
            (
                "HEIGHT 1",
                "HEIGHT 1\nVIEWPOINT 0 0 nan 1 0 0 0",
                8,
                "VIEWPOINT: field 4 (tz): tz is NaN",
            ),
            (
                "HEIGHT 1",
                "HEIGHT 1\nRGB 1",
                8,
                "\"RGB\" is not a PCD header keyword",
            ),
            (
                "VERSION 0.7\nFIELDS x y z _",
                "VERSION 0.7\nSIZE 4 4 4 1\nFIELDS x y z _",
                2,
                "SIZE comes before FIELDS",
            ),
        ];
        for (from, to, line, want) in cases {
            assert!(ok.contains(from), "{from}");
            let text = ok.replacen(from, to, 1);
            let (got_line, message) = parse_error(text.as_bytes());
            assert!(message.contains(want), "{to}: gave {message}\nwant {want}");
            assert_eq!(got_line, *line, "{to}: {message}");
        }

        let (line, message) = parse_error(b"FIELDS x y z\nDATA binary\n");
        assert_eq!(line, 2);
        assert!(message.contains("neither POINTS nor WIDTH"), "{message}");
        let (line, message) = parse_error(b"POINTS 1\nDATA binary\n");
        assert_eq!(line, 2);
        assert!(message.contains("no FIELDS line"), "{message}");
        let (line, message) = parse_error(b"# c\n\xff\xd8\xff\xe0 JFIF\n");
        assert_eq!(line, 2);
        assert!(message.contains("not text"), "{message}");
        let message = input_error(b"# only a comment\nVERSION 0.7\n");
        assert!(message.contains("without a DATA line"), "{message}");
        assert!(input_error(b"").contains("after 0 lines"));
    }

    #[test]
    fn truncated_data_is_an_input_error_naming_the_sizes() {
        let values: Vec<Vec<f64>> = (0..10).map(|i| vec![i as f64, 1.0, 2.0, 3.0]).collect();
        let fields = [
            XYZ_F32[0],
            XYZ_F32[1],
            XYZ_F32[2],
            F("intensity", 4, 'F', 1),
        ];

        let binary = pcd_file(&fields, &values, PcdEncoding::Binary);
        let message = input_error(&binary[..binary.len() - 1]);
        assert!(
            message.starts_with(
                "cloud.pcd: DATA binary needs 10 points × 16 bytes = 160 bytes, the file has 159"
            ),
            "{message}"
        );

        // The last line is "9 1 2 3\n".
        let ascii = pcd_file(&fields, &values, PcdEncoding::Ascii);
        let message = input_error(&ascii[..ascii.len() - 8]);
        assert!(
            message.contains("POINTS 10, the file holds 9 point lines"),
            "{message}"
        );
        // A line cut mid-point is short of values.
        let (line, message) = parse_error(&ascii[..ascii.len() - 4]);
        assert_eq!(line, 11 + 10, "{message}");
        assert!(
            message.contains("point 10 has 2 values, the header's fields hold 4"),
            "{message}"
        );

        let compressed = pcd_file(&fields, &values, PcdEncoding::BinaryCompressed);
        let message = input_error(&compressed[..compressed.len() - 1]);
        assert!(
            message.contains("the compressed block is 165 bytes, the file holds 164"),
            "{message}"
        );
        let header_end = compressed.len() - 165 - 8;
        let message = input_error(&compressed[..header_end + 5]);
        assert!(
            message.contains("5 bytes follow the header, fewer than the 8"),
            "{message}"
        );
    }

    #[test]
    fn ascii_values_that_are_not_numbers_name_line_and_field() {
        let text =
            "FIELDS rgb x y z\nCOUNT 2 1 1 1\nPOINTS 2\nDATA ascii\n0 0 1 2 3\n0 0 1 2 zed\n";
        let (line, message) = parse_error(text.as_bytes());
        assert_eq!(line, 6);
        assert_eq!(message, "DATA ascii: field 5 (z): \"zed\" is not a number");
        // Fields that are not read are not parsed: a colour may be written any way.
        let text = "FIELDS rgb x y z\nCOUNT 2 1 1 1\nPOINTS 1\nDATA ascii\n0x00ff00 - 1 2 3\n";
        assert_eq!(
            parse(text.as_bytes()).unwrap().points,
            vec![[1.0, 2.0, 3.0]]
        );
    }

    #[test]
    fn lying_headers_fail_fast_without_allocating() {
        // 10^12 points of 16 bytes: the check against the file's size comes first.
        let lie = "FIELDS x y z i\nWIDTH 1000000000000\nPOINTS 1000000000000\nDATA ";
        let message = input_error(format!("{lie}binary\n0123456789abcdef").as_bytes());
        assert!(
            message.contains(
                "needs 1000000000000 points × 16 bytes = 16000000000000 bytes, the file has 16"
            ),
            "{message}"
        );
        let message = input_error(format!("{lie}ascii\n1 2 3 4\n").as_bytes());
        assert!(
            message.contains("the file holds 1 point lines"),
            "{message}"
        );
        let mut compressed = format!("{lie}binary_compressed\n").into_bytes();
        compressed.extend_from_slice(&4u32.to_le_bytes());
        compressed.extend_from_slice(&u32::MAX.to_le_bytes());
        compressed.extend_from_slice(&[0, 1, 0xe0, 0]);
        let message = input_error(&compressed);
        assert!(
            message.contains("inflate to 4294967295 bytes, but POINTS 1000000000000"),
            "{message}"
        );

        // A size within u32 that 4 bytes of LZF cannot reach.
        let head = "FIELDS x y z i\nPOINTS 1000000\nDATA binary_compressed\n";
        let mut compressed = head.as_bytes().to_vec();
        compressed.extend_from_slice(&4u32.to_le_bytes());
        compressed.extend_from_slice(&16_000_000u32.to_le_bytes());
        compressed.extend_from_slice(&[0, 1, 0xe0, 0]);
        let message = input_error(&compressed);
        assert!(
            message.contains("4 bytes of LZF data inflate to at most 352 bytes"),
            "{message}"
        );

        // Sizes whose product overflows.
        let text = format!(
            "FIELDS x y z big\nSIZE 4 4 4 8\nCOUNT 1 1 1 {}\nPOINTS 1\nDATA binary\n",
            usize::MAX / 4
        );
        let (line, message) = parse_error(text.as_bytes());
        assert_eq!(line, 3);
        assert!(
            message.contains("more bytes a point than any file holds"),
            "{message}"
        );
        let text = format!(
            "FIELDS x y z\nWIDTH {}\nHEIGHT 3\nDATA binary\n",
            usize::MAX / 2
        );
        let (line, message) = parse_error(text.as_bytes());
        assert_eq!(line, 2);
        assert!(
            message.contains("more points than any file holds"),
            "{message}"
        );
    }

    /// The columns of 64 points (x = i/4, y = 1, z = -i as float32, then a u8 ring
    /// number i/8) and their LZF compression by liblzf's own C code (`lzf.compress` of
    /// python-lzf 0.2.6, LZF API 1.5): 548 bytes with 135 back references, one of them
    /// long, which the literal-run writer above never makes.
    fn liblzf_fixture() -> (Vec<u8>, Vec<u8>) {
        let mut columns = Vec::new();
        for i in 0..64 {
            columns.extend_from_slice(&(i as f32 / 4.0).to_le_bytes());
        }
        for _ in 0..64 {
            columns.extend_from_slice(&1.0f32.to_le_bytes());
        }
        for i in 0..64 {
            columns.extend_from_slice(&(-(i as f32)).to_le_bytes());
        }
        for i in 0..64 {
            columns.push(i / 8);
        }
        (columns, LIBLZF_COMPRESSED.to_vec())
    }

    #[rustfmt::skip]
    const LIBLZF_COMPRESSED: &[u8] = &[
        1, 0, 0, 64, 0, 1, 128, 62, 32, 5, 3, 63, 0, 0, 64, 32, 3, 0, 128, 32, 3, 0, 160, 32, 3,
        0, 192, 32, 3, 0, 224, 32, 3, 4, 0, 64, 0, 0, 16, 32, 3, 0, 32, 32, 3, 0, 48, 32, 3, 0,
        64, 32, 3, 0, 80, 32, 3, 0, 96, 32, 3, 0, 112, 32, 3, 0, 128, 32, 3, 0, 136, 32, 3, 0,
        144, 32, 3, 0, 152, 32, 3, 0, 160, 32, 3, 0, 168, 32, 3, 0, 176, 32, 3, 0, 184, 32, 3,
        0, 192, 32, 3, 0, 200, 32, 3, 0, 208, 32, 3, 0, 216, 32, 3, 0, 224, 32, 3, 0, 232, 32,
        3, 0, 240, 32, 3, 0, 248, 32, 3, 4, 0, 65, 0, 0, 4, 32, 3, 0, 8, 32, 3, 0, 12, 32, 3, 0,
        16, 32, 3, 0, 20, 32, 3, 0, 24, 32, 3, 0, 28, 32, 3, 0, 32, 32, 3, 0, 36, 32, 3, 0, 40,
        32, 3, 0, 44, 32, 3, 0, 48, 32, 3, 0, 52, 32, 3, 0, 56, 32, 3, 0, 60, 32, 3, 0, 64, 32,
        3, 0, 68, 32, 3, 0, 72, 32, 3, 0, 76, 32, 3, 0, 80, 32, 3, 0, 84, 32, 3, 0, 88, 32, 3,
        0, 92, 32, 3, 0, 96, 32, 3, 0, 100, 32, 3, 0, 104, 32, 3, 0, 108, 32, 3, 0, 112, 32, 3,
        0, 116, 32, 3, 0, 120, 32, 3, 0, 124, 32, 3, 64, 239, 224, 243, 3, 1, 0, 128, 32, 2, 0,
        191, 32, 7, 0, 192, 33, 75, 32, 3, 0, 128, 32, 3, 0, 160, 32, 3, 0, 192, 32, 3, 0, 224,
        32, 3, 1, 0, 193, 33, 147, 32, 3, 0, 32, 32, 3, 0, 48, 32, 3, 0, 64, 32, 3, 0, 80, 32,
        3, 0, 96, 32, 3, 0, 112, 32, 3, 0, 128, 32, 3, 0, 136, 32, 3, 0, 144, 32, 3, 0, 152, 32,
        3, 0, 160, 32, 3, 0, 168, 32, 3, 0, 176, 32, 3, 0, 184, 32, 3, 0, 192, 32, 3, 0, 200,
        32, 3, 0, 208, 32, 3, 0, 216, 32, 3, 0, 224, 32, 3, 0, 232, 32, 3, 0, 240, 32, 3, 0,
        248, 32, 3, 1, 0, 194, 33, 255, 32, 3, 0, 8, 32, 3, 0, 12, 32, 3, 0, 16, 32, 3, 0, 20,
        32, 3, 0, 24, 32, 3, 0, 28, 32, 3, 0, 32, 32, 3, 0, 36, 32, 3, 0, 40, 32, 3, 0, 44, 32,
        3, 0, 48, 32, 3, 0, 52, 32, 3, 0, 56, 32, 3, 0, 60, 32, 3, 0, 64, 32, 3, 0, 68, 32, 3,
        0, 72, 32, 3, 0, 76, 32, 3, 0, 80, 32, 3, 0, 84, 32, 3, 0, 88, 32, 3, 0, 92, 32, 3, 0,
        96, 32, 3, 0, 100, 32, 3, 0, 104, 32, 3, 0, 108, 32, 3, 0, 112, 32, 3, 0, 116, 32, 3, 0,
        120, 32, 3, 0, 124, 32, 3, 128, 0, 0, 1, 160, 0, 0, 2, 160, 0, 0, 3, 160, 0, 0, 4, 160,
        0, 0, 5, 160, 0, 0, 6, 160, 0, 0, 7, 96, 0, 1, 7, 7,
    ];

    #[test]
    fn liblzf_output_inflates_to_the_columns() {
        let (columns, compressed) = liblzf_fixture();
        assert_eq!((compressed.len(), columns.len()), (548, 832));
        assert_eq!(lzf_decompress(&compressed, columns.len()).unwrap(), columns);

        let mut bytes = header(
            &[XYZ_F32[0], XYZ_F32[1], XYZ_F32[2], F("ring", 1, 'U', 1)],
            64,
            "binary_compressed",
        )
        .into_bytes();
        bytes.extend_from_slice(&(compressed.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&(columns.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&compressed);
        let cloud = parse(&bytes).unwrap();
        let want: Vec<[f32; 3]> = (0..64)
            .map(|i| [i as f32 / 4.0, 1.0, -(i as f32)])
            .collect();
        assert_eq!(cloud.points, want);
    }

    #[test]
    fn lzf_back_references_and_corrupt_data() {
        // "ab", then a 7-byte reference 2 back: overlapping, it repeats "ab".
        assert_eq!(
            lzf_decompress(&[1, b'a', b'b', 0xa0, 1], 9).unwrap(),
            b"abababab".iter().chain(b"a").copied().collect::<Vec<u8>>()
        );
        // Length 7 + 3 + 2 = 12, distance 1: a run of one byte.
        assert_eq!(
            lzf_decompress(&[0, b'z', 0xe0, 3, 0], 13).unwrap(),
            vec![b'z'; 13]
        );
        for (data, out_len, want) in [
            (&[1, b'a'][..], 2, "needs more bytes"),
            (&[0, b'a', 0x20], 4, "needs more bytes"),
            (&[0, b'a', 0xe0], 12, "needs more bytes"),
            (&[0, b'a', 0xe0, 1], 12, "needs more bytes"),
            (&[0x20, 0], 3, "before the start"),
            (&[0, b'a', 0x20, 1], 4, "reaches 2 bytes back"),
            (&[0, b'a', 0x20, 0], 3, "more than 3 bytes"),
            (&[1, b'a', b'b'], 1, "more than 1 bytes"),
            (&[0, b'a'], 2, "inflate to 1 bytes, not the 2"),
        ] {
            let message = lzf_decompress(data, out_len).unwrap_err();
            assert!(message.contains(want), "{data:?}: {message}");
        }
    }

    #[test]
    fn arbitrary_bytes_never_panic() {
        let fields = [
            F("_", 1, 'U', 2),
            XYZ_F32[0],
            F("y", 8, 'F', 1),
            XYZ_F32[2],
            F("c", 2, 'I', 3),
        ];
        let values: Vec<Vec<f64>> = (0..5)
            .map(|i| vec![0.0, 0.0, i as f64, 2.5, -1.0, 1.0, 2.0, 3.0])
            .collect();
        let mut seeds: Vec<Vec<u8>> = ENCODINGS
            .iter()
            .map(|&e| pcd_file(&fields, &values, e))
            .collect();
        let (columns, compressed) = liblzf_fixture();
        let mut real = header(
            &[XYZ_F32[0], XYZ_F32[1], XYZ_F32[2], F("ring", 1, 'U', 1)],
            64,
            "binary_compressed",
        )
        .into_bytes();
        real.extend_from_slice(&(compressed.len() as u32).to_le_bytes());
        real.extend_from_slice(&(columns.len() as u32).to_le_bytes());
        real.extend_from_slice(&compressed);
        seeds.push(real);
        let replacements: &[u8] = b" \n\r0 9-._x#\xff\x00\x7f\xe0\x1f";
        for seed in &seeds {
            for cut in 0..=seed.len() {
                let _ = parse(&seed[..cut]);
            }
            for pos in 0..seed.len() {
                for &b in replacements {
                    let mut bytes = seed.clone();
                    bytes[pos] = b;
                    let _ = parse(&bytes);
                }
            }
        }
    }

    /// What numpy says of a scan of `data/balm-hilti-os0-3scans`, computed independently
    /// of this reader (`np.frombuffer(data, '<f4').reshape(-1, 4)`, POINTS from the header).
    struct KnownScan {
        name: &'static str,
        points: usize,
        /// The first and last points, their float32 values written as float64.
        first: [f64; 3],
        last: [f64; 3],
        /// The float64 sums of x, y and z.
        sums: [f64; 3],
    }

    const BALM_SCANS: [KnownScan; 3] = [
        KnownScan {
            name: "full000.pcd",
            points: 73452,
            first: [-8.208431243896484, 0.8606574535369873, 8.384442329406738],
            last: [-22.212488174438477, -4.079528331756592, -1.8420984745025635],
            sums: [107116.77371375513, 32300.978184436855, 37139.201416417956],
        },
        KnownScan {
            name: "full001.pcd",
            points: 73528,
            first: [-8.18532657623291, 0.8142926096916199, 8.347236633300781],
            last: [-22.207807540893555, -3.9337756633758545, -1.839731216430664],
            sums: [106757.77931064597, 31951.153384639765, 37581.00258407928],
        },
        KnownScan {
            name: "full002.pcd",
            points: 73428,
            first: [-8.224493980407715, 0.7585019469261169, 8.392167091369629],
            last: [-22.225160598754883, -4.010464191436768, -1.842020034790039],
            sums: [106417.72246002703, 32734.813455510477, 36919.36169653572],
        },
    ];

    fn assert_known_scan(dir: &Path, known: &KnownScan) {
        let path = dir.join(known.name);
        let cloud = read_pcd(&path).unwrap();
        assert_eq!(cloud.encoding, PcdEncoding::Binary);
        assert_eq!(cloud.points.len(), known.points, "{}", path.display());
        assert_eq!((cloud.width, cloud.height), (known.points, 1));
        assert_eq!(cloud.viewpoint, Transform3::IDENTITY);
        assert_eq!(cloud.points[0].map(f64::from), known.first);
        assert_eq!(cloud.points[known.points - 1].map(f64::from), known.last);
        for k in 0..3 {
            let sum: f64 = cloud.points.iter().map(|p| p[k] as f64).sum();
            assert!(
                (sum - known.sums[k]).abs() < 1e-6,
                "{}: {sum} vs {}",
                path.display(),
                known.sums[k]
            );
        }
    }

    #[test]
    fn shipped_balm_scans_read_with_their_point_counts() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/balm-hilti-os0-3scans");
        for known in &BALM_SCANS {
            assert_known_scan(&dir, known);
        }
    }

    #[test]
    fn a_real_scan_reads_the_same_in_every_encoding() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/balm-hilti-os0-3scans");
        let scan = read_pcd(&dir.join("full001.pcd")).unwrap().points;
        // As x y z intensity, intensity made up.
        let values: Vec<Vec<f64>> = scan
            .iter()
            .enumerate()
            .map(|(i, p)| vec![p[0] as f64, p[1] as f64, p[2] as f64, (i % 97) as f64])
            .collect();
        let fields = [
            XYZ_F32[0],
            XYZ_F32[1],
            XYZ_F32[2],
            F("intensity", 4, 'F', 1),
        ];
        for encoding in ENCODINGS {
            let cloud = parse(&pcd_file(&fields, &values, encoding)).unwrap();
            assert_eq!(bits(&cloud.points), bits(&scan), "{encoding:?}");
        }
    }

    #[test]
    fn shared_balm_scans_all_read() {
        let Some(dir) = shared_dataset("balm-hilti-os0-lidar3d/scans") else {
            return;
        };
        for known in &BALM_SCANS {
            assert_known_scan(&dir, known);
        }
        // Every scan of the shared sequence reads, with as many points as the bytes after
        // its header hold records of x y z intensity.
        for i in 0..60 {
            let path = dir.join(format!("full{i:03}.pcd"));
            let bytes = std::fs::read(&path).unwrap();
            let marker = b"DATA binary\n";
            let data = bytes
                .windows(marker.len())
                .position(|w| w == marker)
                .unwrap()
                + marker.len();
            let cloud = read_pcd(&path).unwrap();
            assert_eq!(
                cloud.points.len() * 16,
                bytes.len() - data,
                "{}",
                path.display()
            );
            assert!(
                (60_000..=95_000).contains(&cloud.points.len()),
                "{i}: {}",
                cloud.points.len()
            );
        }
    }
}
