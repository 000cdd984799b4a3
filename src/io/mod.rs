//! Reading range logs into [`Scan`]s, and writing them.
//!
//! Five text formats are understood ([`LogFormat`]), all one record per line; each
//! format's module holds its reader (and, for the first two, its writer):
//!
//! - **CARMEN** logs ([`carmen`]): `FLASER` and `ROBOTLASER1` lines become scans; every
//!   other record type is counted in [`LogData::ignored_lines`].
//! - conegrid's own **line format** ([`lines`]): `S` lines, one per scan of any range sensor.
//! - **BreezySLAM / Mines** `.dat` logs ([`mines`]): a Hokuyo URG-04LX scan and the
//!   cumulative wheel-encoder ticks per line; the reader turns the ticks into poses.
//! - **CMU Wean Hall** logs ([`wean`]): `L` laser lines and `O` odometry lines, in cm.
//! - **Big Wheel Bot** CSV logs ([`bigwheel`]): encoder increments, yaw, two sonars and two
//!   IR rangers per line; the reader dead-reckons the poses.
//!
//! Unless [`ReadOptions::format`] names the format, it is told by the first line that is
//! neither blank nor a `#` comment ([`detect_format`]): first field `S` is the line format,
//! `L` or `O` is Wean Hall, a line of comma-separated numbers is Big Wheel Bot, a first
//! field of decimal digits (a microsecond timestamp) is Mines, anything else is CARMEN.
//! Input that starts with the gzip magic bytes is decompressed first, whatever the file is
//! called.
//!
//! This module holds what the formats share: file access, decompression, splitting into
//! lines, the choice of format, the `skip_bad_lines` policy and the field parsers that make
//! every error name its line and field. Parse errors are [`Error::Parse`] with a 1-based
//! line number; field numbers in messages are 1-based positions on the line, counted the
//! way `awk` counts them (`$1` is the record name), so `awk '{print $183}'` shows the
//! offending value. Nothing here trusts a count read from the file before checking it
//! against the fields actually present, and no input makes the reader panic.
//!
//! [`write_log`] writes [`LogRecord`]s (the simulator's scans) in either format, so that
//! [`read_log`] reads them back. Beside the logs, [`map_server`] reads and writes ROS
//! map_server maps and [`output`] writes every output file atomically.
//!
//! 3-D point-cloud sequences are read by [`cloud_seq`]: scans in PCD files ([`pcd`]) or
//! KITTI velodyne `.bin` files ([`kitti`]), placed by a TUM, KITTI or CSV pose file
//! ([`poses`]).

#[cfg(feature = "bag")]
#[cfg_attr(docsrs, doc(cfg(feature = "bag")))]
pub mod bag;
pub mod bigwheel;
pub mod carmen;
pub mod cloud_seq;
pub mod kitti;
pub mod lines;
pub mod map_server;
pub mod mines;
pub mod output;
pub mod pcd;
pub mod poses;
pub mod trajectory;
pub mod wean;

use std::borrow::Cow;
use std::fmt;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::error::{Error, Result};
use crate::scan::{Pose2, Scan};
use crate::sensor::Robot;

/// How strictly a log is read.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct ReadOptions {
    /// Count malformed scan lines in [`LogData::skipped_bad_lines`] and go on, instead of
    /// failing on the first one. Off by default: a log that does not parse is usually a
    /// log of the wrong kind, and silently mapping part of it hides that.
    pub skip_bad_lines: bool,
    /// Read the log as this format instead of telling it from the first line.
    pub format: Option<LogFormat>,
}

/// The text formats [`read_log`] reads; [`write_log`] writes the first two.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogFormat {
    /// CARMEN logs (`FLASER`, `ROBOTLASER1`, ...), see [`carmen`].
    Carmen,
    /// conegrid's line format (`S t x y theta sensor r_1 .. r_n`), see [`lines`].
    Lines,
    /// BreezySLAM / Mines ParisTech `.dat` logs (URG-04LX in mm, encoder ticks), see [`mines`].
    Mines,
    /// CMU Wean Hall `O` / `L` logs (cm), see [`wean`].
    Wean,
    /// Big Wheel Bot CSV logs (encoders, yaw, 2 sonars, 2 IR), see [`bigwheel`].
    BigWheel,
}

impl LogFormat {
    /// Every format, in a fixed order (the one `conegrid map --format` lists).
    pub const ALL: [LogFormat; 5] = [
        LogFormat::Carmen,
        LogFormat::Lines,
        LogFormat::Mines,
        LogFormat::Wean,
        LogFormat::BigWheel,
    ];

    /// The name [`FromStr`] reads.
    pub fn name(self) -> &'static str {
        match self {
            LogFormat::Carmen => "carmen",
            LogFormat::Lines => "lines",
            LogFormat::Mines => "mines",
            LogFormat::Wean => "wean",
            LogFormat::BigWheel => "bigwheel",
        }
    }

    /// The sensor preset ([`Robot::preset`]) describing the robot that recorded logs of
    /// this format, where the format implies one: the scans of a Mines or Big Wheel Bot
    /// log only make sense with their robot's geometry. CARMEN and Wean Hall logs give the
    /// laser pose and need only a planar lidar; the line format names its own sensors.
    pub fn robot_preset(self) -> Option<&'static str> {
        match self {
            LogFormat::Mines => Some("urg04lx"),
            LogFormat::BigWheel => Some("bigwheelbot"),
            LogFormat::Carmen | LogFormat::Lines | LogFormat::Wean => None,
        }
    }
}

impl FromStr for LogFormat {
    type Err = Error;

    /// `carmen`, `lines`, `mines`, `wean` or `bigwheel`.
    fn from_str(s: &str) -> Result<LogFormat> {
        LogFormat::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = LogFormat::ALL.iter().map(|f| f.name()).collect();
                Error::Config(format!(
                    "log format {s:?}: expected one of {}",
                    names.join(", ")
                ))
            })
    }
}

impl fmt::Display for LogFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            LogFormat::Carmen => "CARMEN",
            LogFormat::Lines => "line format",
            LogFormat::Mines => "Mines .dat",
            LogFormat::Wean => "Wean Hall",
            LogFormat::BigWheel => "Big Wheel Bot CSV",
        })
    }
}

/// The format of a log whose first line that is neither blank nor a comment is `line`
/// (see the module documentation for the rules).
pub fn detect_format(line: &str) -> LogFormat {
    let first = line.split_ascii_whitespace().next().unwrap_or_default();
    let numeric_start = first
        .chars()
        .next()
        .is_some_and(|c| c.is_ascii_digit() || c == '-' || c == '+');
    match first {
        "S" => LogFormat::Lines,
        "L" | "O" => LogFormat::Wean,
        _ if numeric_start && line.contains(',') => LogFormat::BigWheel,
        _ if first.bytes().all(|b| b.is_ascii_digit()) && !first.is_empty() => LogFormat::Mines,
        _ => LogFormat::Carmen,
    }
}

/// The first line of `bytes` (a log, gzip-compressed or not) that is neither blank nor a
/// comment, and the format it implies; `None` for a log of comments only. `path` names the
/// log in errors. Used to pick a robot for a log before reading it.
pub fn sniff_format(path: &Path, bytes: &[u8]) -> Result<Option<LogFormat>> {
    let text = decompress(path, bytes)?;
    let format = split_lines(&text).find_map(|raw| {
        let line = std::str::from_utf8(raw).ok()?;
        let line = line.strip_prefix('\u{feff}').unwrap_or(line).trim();
        (!line.is_empty() && !line.starts_with('#')).then(|| detect_format(line))
    });
    Ok(format)
}

/// The reader of one format, with what it carries from line to line (the odometry the
/// Mines and Big Wheel Bot readers integrate).
enum LineReader<'n> {
    Carmen,
    Lines(&'n [String]),
    Mines(mines::Reader),
    Wean,
    BigWheel(bigwheel::Reader),
}

impl<'n> LineReader<'n> {
    fn new(format: LogFormat, sensor_names: &'n [String]) -> Self {
        match format {
            LogFormat::Carmen => LineReader::Carmen,
            LogFormat::Lines => LineReader::Lines(sensor_names),
            LogFormat::Mines => LineReader::Mines(mines::Reader::default()),
            LogFormat::Wean => LineReader::Wean,
            LogFormat::BigWheel => LineReader::BigWheel(bigwheel::Reader::default()),
        }
    }

    /// Parses one line that is not blank and not a comment, split at whitespace into
    /// `tokens`, and appends its scans (none, one or two) to `out`; on error nothing is
    /// appended and no state changes.
    fn parse(&mut self, line: &str, tokens: &[&str], out: &mut Vec<Scan>) -> Result<(), String> {
        let one = match self {
            LineReader::Carmen => carmen::parse_line(tokens)?,
            LineReader::Lines(names) => lines::parse_line(tokens, names)?,
            LineReader::Mines(reader) => Some(reader.parse_line(tokens)?),
            LineReader::Wean => wean::parse_line(tokens)?,
            LineReader::BigWheel(reader) => {
                out.extend(reader.parse_line(line)?);
                return Ok(());
            }
        };
        out.extend(one);
        Ok(())
    }
}

/// Everything read from one log.
#[derive(Clone, Debug, PartialEq)]
pub struct LogData {
    /// The file the scans came from (as given to [`read_log`] / [`parse_log`]).
    pub path: PathBuf,
    /// The format the log was read as.
    pub format: LogFormat,
    /// The scans, in file order.
    pub scans: Vec<Scan>,
    /// The 1-based line number of each scan; same length as `scans`.
    pub origins: Vec<usize>,
    /// Malformed lines skipped because [`ReadOptions::skip_bad_lines`] was set.
    pub skipped_bad_lines: usize,
    /// Well-formed lines that hold no scan: other record types, comments, blank lines.
    pub ignored_lines: usize,
}

/// Reads the log at `path`.
///
/// `sensor_names` names the robot's sensors in index order; the line format names the
/// sensor on every line. CARMEN logs hold one laser, and every scan gets sensor index 0.
///
/// Errors: [`Error::Io`] when the file cannot be read, [`Error::Input`] for a directory,
/// corrupt gzip data or a log without scans, [`Error::Parse`] for a malformed line (unless
/// `opts.skip_bad_lines`).
pub fn read_log(path: &Path, sensor_names: &[String], opts: &ReadOptions) -> Result<LogData> {
    let bytes = read_log_bytes(path)?;
    parse_log(path, &bytes, sensor_names, opts)
}

/// The bytes of the log file at `path` (still compressed, where it is), for
/// [`sniff_format`] and [`parse_log`]; the errors of [`read_log`] for a file that cannot
/// be read or is a directory.
pub fn read_log_bytes(path: &Path) -> Result<Vec<u8>> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(input(path, "is a directory, not a log file"));
    }
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// Like [`read_log`], from the bytes of a log already in memory (gzip-compressed or not).
/// `path` is only used to name the log in [`LogData::path`] and in errors.
pub fn parse_log(
    path: &Path,
    bytes: &[u8],
    sensor_names: &[String],
    opts: &ReadOptions,
) -> Result<LogData> {
    let text = decompress(path, bytes)?;
    let text: &[u8] = &text;

    let mut reader: Option<(LogFormat, LineReader)> = None;
    let mut scans = Vec::new();
    let mut origins = Vec::new();
    let mut skipped_bad_lines = 0;
    let mut ignored_lines = 0;
    let mut line_count = 0;
    // One token buffer for the whole log: lines are parsed one at a time, and FLASER lines
    // have hundreds of fields.
    let mut tokens: Vec<&str> = Vec::new();

    for (index, raw) in split_lines(text).enumerate() {
        let line_no = index + 1;
        line_count = line_no;
        let before = scans.len();
        let parsed = match std::str::from_utf8(raw) {
            Ok(line) => {
                // A byte-order mark some editors put before the first line is not data.
                let line = if index == 0 {
                    line.strip_prefix('\u{feff}').unwrap_or(line)
                } else {
                    line
                };
                tokens.clear();
                // ASCII whitespace covers tabs and the '\r' of CRLF line endings.
                tokens.extend(line.split_ascii_whitespace());
                match tokens.first() {
                    None => Ok(()),
                    Some(first) if first.starts_with('#') => Ok(()),
                    Some(_) => {
                        let (_, line_reader) = reader.get_or_insert_with(|| {
                            let format = opts.format.unwrap_or_else(|| detect_format(line));
                            (format, LineReader::new(format, sensor_names))
                        });
                        line_reader.parse(line, &tokens, &mut scans)
                    }
                }
            }
            Err(e) => Err(format!(
                "the line is not valid UTF-8 text (bad byte at column {}); is this a text log?",
                e.valid_up_to() + 1
            )),
        };
        match parsed {
            Ok(()) if scans.len() > before => {
                origins.resize(scans.len(), line_no);
            }
            Ok(()) => ignored_lines += 1,
            Err(_) if opts.skip_bad_lines => skipped_bad_lines += 1,
            Err(message) => {
                return Err(Error::Parse {
                    path: path.to_path_buf(),
                    line: line_no,
                    message,
                })
            }
        }
    }

    let detected = reader.map(|(format, _)| format);
    let Some(format) = detected.filter(|_| !scans.is_empty()) else {
        return Err(input(
            path,
            &no_scans_message(detected, line_count, ignored_lines, skipped_bad_lines),
        ));
    };
    Ok(LogData {
        path: path.to_path_buf(),
        format,
        scans,
        origins,
        skipped_bad_lines,
        ignored_lines,
    })
}

/// One scan to write to a log.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LogRecord<'a> {
    /// Timestamp, seconds.
    pub t: f64,
    /// The robot base pose in the map frame.
    pub pose: Pose2,
    /// The name of the robot's sensor that measured the scan.
    pub sensor: &'a str,
    /// Ranges in metres, one per beam in the sensor's beam order; a non-finite value is
    /// a no-return.
    pub ranges: &'a [f64],
}

/// The log text of `records` in `format`: `header` as `#` comment lines, then one line per
/// record. Ranges are written to 10 µm, poses to a micrometre and a microradian, times to
/// a millisecond; what [`read_log`] reads back is what a real log of that precision gives.
///
/// CARMEN `FLASER` lines name no sensor and carry no beam angles, so a CARMEN log needs a
/// robot with one planar lidar whose beams are where CARMEN's reader guesses them (see
/// [`carmen::guess_angle_increment`]); anything else is [`Error::Config`].
pub fn write_log<'a>(
    format: LogFormat,
    robot: &Robot,
    header: &[String],
    records: impl IntoIterator<Item = LogRecord<'a>>,
) -> Result<String> {
    let mut out = String::new();
    for line in header {
        out.push_str("# ");
        out.push_str(line);
        out.push('\n');
    }
    match format {
        LogFormat::Lines => {
            lines::write_header(&mut out);
            for record in records {
                lines::write_scan(&mut out, &record);
            }
        }
        LogFormat::Carmen => {
            let laser = carmen::flaser_laser(robot)?;
            for record in records {
                carmen::write_flaser(&mut out, &record, laser)?;
            }
        }
        other => {
            return Err(Error::Config(format!(
                "conegrid writes CARMEN and line-format logs, not {other} logs"
            )))
        }
    }
    Ok(out)
}

/// A range as log text, after a space: five decimals (10 µm), `inf` for a no-return.
fn write_range(out: &mut String, r: f64) {
    use std::fmt::Write as _;
    if r.is_finite() {
        let _ = write!(out, " {r:.5}");
    } else {
        out.push_str(" inf");
    }
}

/// Says why a log gave no scans, so that a user who passed the wrong file sees what was in it.
fn no_scans_message(
    format: Option<LogFormat>,
    lines: usize,
    ignored: usize,
    skipped: usize,
) -> String {
    if lines == 0 {
        return "no scans found: the log is empty".to_string();
    }
    let mut message = format!("no scans found in {lines} lines ({ignored} without a scan");
    if skipped > 0 {
        message.push_str(&format!(", {skipped} malformed lines skipped"));
    }
    message.push(')');
    match format {
        Some(LogFormat::Carmen) => {
            message.push_str("; CARMEN scans are FLASER and ROBOTLASER1 lines")
        }
        Some(LogFormat::Lines) => message.push_str("; line-format scans are S lines"),
        Some(LogFormat::Wean) => message.push_str("; Wean Hall scans are L lines"),
        Some(LogFormat::Mines | LogFormat::BigWheel) => {}
        None => message.push_str("; the log holds only comments and blank lines"),
    }
    message
}

/// The gzip magic bytes (RFC 1952).
const GZIP_MAGIC: [u8; 2] = [0x1f, 0x8b];

/// Returns the log's text: `bytes` itself, or its decompression when it is gzip data.
/// The most bytes a gzipped log may inflate to (2 GiB; the raw Intel log is 16 MB).
pub const MAX_DECOMPRESSED_LOG_BYTES: u64 = 2 << 30;

fn decompress<'b>(path: &Path, bytes: &'b [u8]) -> Result<Cow<'b, [u8]>> {
    decompress_within(path, bytes, MAX_DECOMPRESSED_LOG_BYTES)
}

/// [`decompress`] with the limit given (the tests' way to meet it without 2 GiB).
fn decompress_within<'b>(path: &Path, bytes: &'b [u8], limit: u64) -> Result<Cow<'b, [u8]>> {
    if !bytes.starts_with(&GZIP_MAGIC) {
        return Ok(Cow::Borrowed(bytes));
    }
    // MultiGzDecoder, because `cat a.gz b.gz` is a valid gzip file holding both logs.
    // Reading one byte past the limit tells a log that fits from one that does not, so a
    // small file that inflates without end (gzip allows ~1000:1) stops at the limit.
    let mut text = Vec::new();
    flate2::read::MultiGzDecoder::new(bytes)
        .take(limit + 1)
        .read_to_end(&mut text)
        .map_err(|e| input(path, &format!("corrupt gzip data: {e}")))?;
    if text.len() as u64 > limit {
        return Err(input(
            path,
            &format!(
                "the gzip data inflates to more than {limit} bytes, the most a log may hold; unpack it and split it"
            ),
        ));
    }
    Ok(Cow::Owned(text))
}

/// The lines of `text`, without their '\n'. A final '\n' ends the last line rather than
/// starting an empty one, so line numbers and counts agree with `wc -l` and editors.
fn split_lines(text: &[u8]) -> impl Iterator<Item = &[u8]> {
    let text = text.strip_suffix(b"\n").unwrap_or(text);
    // An empty text has no lines, not one empty line.
    let mut lines = text.split(|&b| b == b'\n');
    if text.is_empty() {
        lines.next();
    }
    lines
}

fn input(path: &Path, message: &str) -> Error {
    Error::Input {
        path: path.to_path_buf(),
        message: message.to_string(),
    }
}

/// The fields of one log line, with parsers whose errors name the record, the field's
/// position and its meaning. Positions are 0-based here and 1-based in messages.
struct Fields<'l, 't> {
    record: &'static str,
    tokens: &'l [&'t str],
}

impl<'l, 't> Fields<'l, 't> {
    fn new(record: &'static str, tokens: &'l [&'t str]) -> Self {
        Fields { record, tokens }
    }

    /// Number of fields on the line, the record name included.
    fn len(&self) -> usize {
        self.tokens.len()
    }

    /// An error about field `i`, called `name`.
    fn error(&self, i: usize, name: &dyn fmt::Display, detail: &dyn fmt::Display) -> String {
        format!("{}: field {} ({name}): {detail}", self.record, i + 1)
    }

    fn missing(&self, i: usize, name: &dyn fmt::Display) -> String {
        format!(
            "{}: field {} ({name}) is missing; the line ends after {} fields",
            self.record,
            i + 1,
            self.len()
        )
    }

    fn token(&self, i: usize, name: &dyn fmt::Display) -> Result<&'t str, String> {
        self.tokens
            .get(i)
            .copied()
            .ok_or_else(|| self.missing(i, name))
    }

    /// Any number, NaN and infinities included.
    fn number(&self, i: usize, name: &str) -> Result<f64, String> {
        let token = self.token(i, &name)?;
        token
            .parse()
            .map_err(|_| self.error(i, &name, &format_args!("{} is not a number", quote(token))))
    }

    /// A finite number; `why` says why it must be finite ("the pose must be finite").
    fn finite(&self, i: usize, name: &str, why: &str) -> Result<f64, String> {
        let value = self.number(i, name)?;
        if value.is_finite() {
            return Ok(value);
        }
        let what = if value.is_nan() { "NaN" } else { "infinite" };
        Err(self.error(i, &name, &format_args!("{name} is {what}; {why}")))
    }

    /// A signed integer (an encoder count, a timestamp in microseconds).
    fn integer(&self, i: usize, name: &str) -> Result<i64, String> {
        let token = self.token(i, &name)?;
        token.parse().map_err(|_| {
            self.error(
                i,
                &name,
                &format_args!("{} is not an integer", quote(token)),
            )
        })
    }

    /// Range reading `beam` (0-based) written as a non-negative whole number of `unit`
    /// ("mm", "cm"): the raw value, for the format's reader to interpret.
    fn integer_range(&self, i: usize, beam: usize, unit: &str) -> Result<u32, String> {
        let Some(token) = self.tokens.get(i) else {
            return Err(self.missing(i, &format_args!("range {}", beam + 1)));
        };
        token.parse().map_err(|_| {
            self.error(
                i,
                &format_args!("range {}", beam + 1),
                &format_args!(
                    "{} is not a non-negative whole number of {unit}",
                    quote(token)
                ),
            )
        })
    }

    /// A count of following fields: a non-negative integer.
    fn count(&self, i: usize, name: &str) -> Result<usize, String> {
        let token = self.token(i, &name)?;
        token.parse().map_err(|_| {
            self.error(
                i,
                &name,
                &format_args!("{} is not a non-negative integer", quote(token)),
            )
        })
    }

    /// Range reading `beam` (0-based): any f32, because NaN, infinite, zero and negative
    /// readings are no-returns that the quantizer handles. A decimal too large for f32
    /// becomes infinite, which is a no-return too.
    fn range(&self, i: usize, beam: usize) -> Result<f32, String> {
        // The name is only formatted on error: this runs for every beam of every scan.
        let name = || format!("range {}", beam + 1);
        let Some(token) = self.tokens.get(i) else {
            return Err(self.missing(i, &name()));
        };
        token.parse().map_err(|_| {
            self.error(
                i,
                &name(),
                &format_args!("{} is not a number", quote(token)),
            )
        })
    }
}

/// A field's text for a message: quoted and escaped, and cut short, because a corrupt line
/// can hold a "field" of megabytes.
fn quote(token: &str) -> String {
    const MAX_CHARS: usize = 40;
    match token.char_indices().nth(MAX_CHARS) {
        None => format!("{token:?}"),
        Some((cut, _)) => format!("{:?}...", &token[..cut]),
    }
}

/// What the readers' tests share.
#[cfg(test)]
pub(crate) mod test_support {

    use super::{parse_log, LogData, ReadOptions};
    use crate::error::Error;
    use std::path::{Path, PathBuf};

    /// Asserts that a log of `good` followed by each bad line fails on line 2 with a
    /// message containing the expected text.
    pub fn assert_second_line_errors<S: AsRef<str>>(good: &str, cases: &[(S, &str)]) {
        for (bad, want) in cases {
            let text = format!("{good}\n{}\n", bad.as_ref());
            let result: crate::error::Result<LogData> = parse_log(
                Path::new("t.log"),
                text.as_bytes(),
                &[],
                &ReadOptions::default(),
            );
            match result {
                Err(Error::Parse { line, message, .. }) => {
                    assert_eq!(line, 2, "{message}");
                    assert!(message.contains(want), "gave {message}\nwant {want}");
                }
                other => panic!("{want}: expected a parse error, got {other:?}"),
            }
        }
    }

    /// `relative` under `../shared/datasets`, or `None` after printing "skipped" when a
    /// clone has no such file.
    pub fn shared_dataset(relative: &str) -> Option<PathBuf> {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/datasets")
            .join(relative);
        if path.exists() {
            Some(path)
        } else {
            println!("skipped: {} absent", path.display());
            None
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn gzip_logs_inflate_only_up_to_the_limit() {
        use std::io::Write as _;
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
        gz.write_all(&vec![b'#'; 10_000]).unwrap();
        let bytes = gz.finish().unwrap();
        let p = Path::new("bomb.log.gz");
        assert_eq!(decompress_within(p, &bytes, 10_000).unwrap().len(), 10_000);
        let e = decompress_within(p, &bytes, 9_999).unwrap_err().to_string();
        assert!(
            e.contains("bomb.log.gz") && e.contains("more than 9999 bytes"),
            "{e}"
        );
    }

    use super::*;
    use std::io::Write;

    fn names(list: &[&str]) -> Vec<String> {
        list.iter().map(|s| s.to_string()).collect()
    }

    fn parse(text: &str, opts: &ReadOptions) -> Result<LogData> {
        parse_log(
            Path::new("test.log"),
            text.as_bytes(),
            &names(&["front"]),
            opts,
        )
    }

    fn flaser_line(n: usize, pose: &str) -> String {
        let ranges: Vec<String> = (0..n)
            .map(|i| format!("{}", 1.0 + i as f64 * 0.01))
            .collect();
        format!(
            "FLASER {n} {} {pose} 0 0 0 12.5 pippo 12.5",
            ranges.join(" ")
        )
    }

    #[test]
    fn written_logs_read_back_in_both_formats() {
        let lidar = Robot::preset("lidar").unwrap();
        let mut ranges = vec![2.5; 181];
        ranges[3] = f64::INFINITY;
        let record = LogRecord {
            t: 1.25,
            pose: Pose2::new(1.0, -2.0, 7.0),
            sensor: "laser",
            ranges: &ranges,
        };
        let header = ["made by a test".to_string()];
        for format in [LogFormat::Lines, LogFormat::Carmen] {
            let text = write_log(format, &lidar, &header, [record]).unwrap();
            assert!(text.starts_with("# made by a test\n"), "{text}");
            let data = parse_log(
                Path::new("w.log"),
                text.as_bytes(),
                &names(&["laser"]),
                &ReadOptions::default(),
            )
            .unwrap();
            assert_eq!(data.format, format);
            let scan = &data.scans[0];
            // The heading is wrapped into (−π, π].
            let theta = 7.0 - std::f64::consts::TAU;
            assert!((scan.pose.theta - theta).abs() < 1e-6, "{:?}", scan.pose);
            assert_eq!((scan.pose.x, scan.pose.y), (1.0, -2.0));
            assert_eq!(scan.ranges[0], Some(2.5));
            // A no-return: inf in the line format, the max range in CARMEN.
            let no_return = if format == LogFormat::Lines {
                f32::INFINITY
            } else {
                30.0
            };
            assert_eq!(scan.ranges[3], Some(no_return));
        }
        assert_eq!("carmen".parse::<LogFormat>().unwrap(), LogFormat::Carmen);
        assert!("flaser".parse::<LogFormat>().is_err());
    }

    #[test]
    fn carmen_refuses_what_flaser_cannot_describe() {
        let ranges = [1.0; 16];
        let record = LogRecord {
            t: 0.0,
            pose: Pose2::default(),
            sensor: "sonar",
            ranges: &ranges,
        };
        let sonar = Robot::preset("sonar16").unwrap();
        let err = write_log(LogFormat::Carmen, &sonar, &[], [record]).unwrap_err();
        assert!(err.to_string().contains("not a planar lidar"), "{err}");
        // Sixteen beams of a 1° lidar are not where CARMEN guesses sixteen beams.
        let lidar = Robot::preset("lidar").unwrap();
        assert!(write_log(LogFormat::Carmen, &lidar, &[], [record]).is_err());
        let mut two = lidar.clone();
        two.sensors.push(two.sensors[0].clone());
        let err = write_log(LogFormat::Carmen, &two, &[], []).unwrap_err();
        assert!(err.to_string().contains("2 sensors"), "{err}");
        assert!(write_log(LogFormat::Lines, &sonar, &[], [record]).is_ok());
    }

    fn parse_error(result: Result<LogData>) -> (usize, String) {
        match result {
            Err(Error::Parse { line, message, .. }) => (line, message),
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    fn input_error(result: Result<LogData>) -> String {
        match result {
            Err(Error::Input { message, .. }) => message,
            other => panic!("expected an input error, got {other:?}"),
        }
    }

    #[test]
    fn detects_formats() {
        let carmen = format!("# comment\n\nPARAM a b c 0\n{}\n", flaser_line(3, "1 2 0"));
        let data = parse(&carmen, &ReadOptions::default()).unwrap();
        assert_eq!(data.format, LogFormat::Carmen);
        assert_eq!(data.origins, vec![4]);
        assert_eq!(data.ignored_lines, 3);

        let lines = "  # comment\n\t\nS 0 1 2 0 front 1.5 2.5\n";
        let data = parse(lines, &ReadOptions::default()).unwrap();
        assert_eq!(data.format, LogFormat::Lines);
        assert_eq!(data.origins, vec![3]);
        assert_eq!(data.ignored_lines, 2);
    }

    #[test]
    fn detects_the_raw_odometry_formats_and_obeys_a_forced_one() {
        for (line, format) in [
            ("L -94.2 -139.9 -1.3", LogFormat::Wean),
            ("O -94.2 -139.9 -1.3 0.02", LogFormat::Wean),
            ("0,0,128,54,105,60,60,469,496", LogFormat::BigWheel),
            ("-3, 4, 12", LogFormat::BigWheel),
            ("212387282 14710 29221", LogFormat::Mines),
            ("S 0 0 0 0 a 1", LogFormat::Lines),
            ("FLASER 1 2", LogFormat::Carmen),
            ("12.5 3 4", LogFormat::Carmen),
        ] {
            assert_eq!(detect_format(line), format, "{line}");
        }
        let bytes = b"# c\n\n\xef\xbb\xbfO 1 2 3 4\n";
        assert_eq!(
            sniff_format(Path::new("x"), bytes).unwrap(),
            Some(LogFormat::Wean)
        );
        assert_eq!(sniff_format(Path::new("x"), b"# only\n").unwrap(), None);
        for format in LogFormat::ALL {
            assert_eq!(format.name().parse::<LogFormat>().unwrap(), format);
            if let Some(preset) = format.robot_preset() {
                Robot::preset(preset).unwrap().validate().unwrap();
            }
        }
        // A forced format reads what detection would call CARMEN.
        let opts = ReadOptions {
            format: Some(LogFormat::Lines),
            ..ReadOptions::default()
        };
        let (line, message) = parse_error(parse("FLASER 1 1 0 0 0\n", &opts));
        assert_eq!(line, 1);
        assert!(
            message.contains("not a record of the line format"),
            "{message}"
        );
    }

    #[test]
    fn crlf_tabs_and_byte_order_mark() {
        let text = format!(
            "\u{feff}PARAM a b c 0\r\n{}\r\n",
            flaser_line(2, "1\t2\t0.5").replace(' ', "\t")
        );
        let data = parse(&text, &ReadOptions::default()).unwrap();
        assert_eq!(data.scans.len(), 1);
        assert_eq!(data.scans[0].pose.theta, 0.5);
        assert_eq!(data.ignored_lines, 1);
    }

    #[test]
    fn last_line_without_newline_counts() {
        let text = format!("ODOM 0 0 0 0 0 0 0 h 0\n{}", flaser_line(2, "1 2 0"));
        let data = parse(&text, &ReadOptions::default()).unwrap();
        assert_eq!(data.origins, vec![2]);
        assert_eq!(data.ignored_lines, 1);
    }

    #[test]
    fn empty_or_scanless_logs_are_input_errors() {
        let opts = ReadOptions::default();
        assert!(input_error(parse("", &opts)).contains("no scans found: the log is empty"));
        let message = input_error(parse("# a\n\n# b\n", &opts));
        assert!(message.contains("no scans found in 3 lines"), "{message}");
        let message = input_error(parse("ODOM 0 0 0 0 0 0 0 h 0\n", &opts));
        assert!(message.contains("FLASER and ROBOTLASER1"), "{message}");
    }

    #[test]
    fn non_utf8_is_a_parse_error_naming_the_line() {
        let mut bytes = b"# fine\nFLASER 1 1.0 0 0 0\n".to_vec();
        bytes.extend_from_slice(b"ODOM \xff\xfe 0\n");
        let result = parse_log(Path::new("x.log"), &bytes, &[], &ReadOptions::default());
        let (line, message) = parse_error(result);
        assert_eq!(line, 3);
        assert!(message.contains("not valid UTF-8"), "{message}");
        assert!(message.contains("column 6"), "{message}");
    }

    #[test]
    fn skip_bad_lines_counts_instead_of_failing() {
        let text = format!(
            "{}\nFLASER 3 1 2\n{}\nFLASER x\n\u{0}\u{1}\nODOM 0 0 0\n",
            flaser_line(3, "0 0 0"),
            flaser_line(3, "1 1 1")
        );
        let (line, _) = parse_error(parse(&text, &ReadOptions::default()));
        assert_eq!(line, 2);

        let opts = ReadOptions {
            skip_bad_lines: true,
            ..ReadOptions::default()
        };
        let data = parse(&text, &opts).unwrap();
        assert_eq!(data.scans.len(), 2);
        assert_eq!(data.origins, vec![1, 3]);
        assert_eq!(data.skipped_bad_lines, 3);
        assert_eq!(data.ignored_lines, 1);

        // Skipping everything still leaves a log without scans, and the message says why.
        let message = input_error(parse("FLASER 3 1\nFLASER\n", &opts));
        assert!(message.contains("2 malformed lines skipped"), "{message}");
    }

    #[test]
    fn read_log_reports_missing_files_and_directories() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.log");
        match read_log(&missing, &[], &ReadOptions::default()) {
            Err(Error::Io { path, source }) => {
                assert_eq!(path, missing);
                assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
            }
            other => panic!("expected an I/O error, got {other:?}"),
        }
        match read_log(dir.path(), &[], &ReadOptions::default()) {
            Err(Error::Input { path, message }) => {
                assert_eq!(path, dir.path());
                assert_eq!(message, "is a directory, not a log file");
            }
            other => panic!("expected an input error, got {other:?}"),
        }
        let empty = dir.path().join("empty.log");
        std::fs::write(&empty, "").unwrap();
        let message = input_error(read_log(&empty, &[], &ReadOptions::default()));
        assert!(message.contains("no scans found"), "{message}");
    }

    #[test]
    fn read_log_reads_plain_and_gzip_files() {
        let dir = tempfile::tempdir().unwrap();
        let text = format!(
            "PARAM a b c 0\n{}\n{}\n",
            flaser_line(180, "1 2 3"),
            flaser_line(361, "4 5 6")
        );

        let plain = dir.path().join("plain.log");
        std::fs::write(&plain, &text).unwrap();
        let expected = read_log(&plain, &[], &ReadOptions::default()).unwrap();
        assert_eq!(expected.scans.len(), 2);

        // A gzip file is recognised by its content, not its name.
        let gz = dir.path().join("compressed.log");
        let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        encoder.write_all(text.as_bytes()).unwrap();
        let compressed = encoder.finish().unwrap();
        std::fs::write(&gz, &compressed).unwrap();
        let data = read_log(&gz, &[], &ReadOptions::default()).unwrap();
        assert_eq!(data.path, gz);
        assert_eq!(data.scans, expected.scans);
        assert_eq!(data.origins, expected.origins);
        assert_eq!(data.ignored_lines, 1);

        // Truncated and corrupted gzip data are input errors naming the file.
        for (name, bytes) in [
            (
                "truncated.log.gz",
                compressed[..compressed.len() / 2].to_vec(),
            ),
            ("corrupt.log.gz", {
                let mut bytes = compressed.clone();
                let middle = bytes.len() / 2;
                bytes[middle] ^= 0xff;
                bytes
            }),
            ("magic-only.gz", GZIP_MAGIC.to_vec()),
        ] {
            let file = dir.path().join(name);
            std::fs::write(&file, bytes).unwrap();
            match read_log(&file, &[], &ReadOptions::default()) {
                Err(Error::Input { path, message }) => {
                    assert_eq!(path, file);
                    assert!(message.contains("corrupt gzip data"), "{message}");
                }
                other => panic!("{name}: expected an input error, got {other:?}"),
            }
        }
    }

    #[test]
    fn long_fields_are_cut_short_in_messages() {
        let text = format!("FLASER 1 {} 0 0 0\n", "x".repeat(10_000));
        let (_, message) = parse_error(parse(&text, &ReadOptions::default()));
        assert!(message.len() < 200, "{message}");
        assert!(message.contains("field 3 (range 1)"), "{message}");
    }

    #[test]
    fn arbitrary_bytes_never_panic() {
        // A small deterministic fuzz: mutate valid logs of both formats byte by byte and
        // by truncation; every outcome must be a value or an error, never a panic.
        let seeds = [
            format!("PARAM a b c 0\n{}\n", flaser_line(5, "1 2 3")),
            "ROBOTLASER1 0 -1.57 3.14 0.785 80 0.01 0 5 1 2 3 4 5 2 0.5 0.5 1 2 3 1 2 3 0 0 0 0 0 9 h 9\n"
                .to_string(),
            "S 0 1 2 3 front 1 - nan 2\nS 1 1 2 3 0 1 2 3 4\n".to_string(),
            "O 1 2 3 4\nL 1 2 3 4 5 6 7 8\n".to_string(),
            "0,0,128,54,105,60,60,469,496\n-3,4,-179,500,9,60,1,0,0\n".to_string(),
            "212387282 14710 29221 25178 0 170.1 9941\n".to_string(),
        ];
        let replacements: &[u8] = b" \t\r\n#-.e0x9S\xff\x1f\x8b";
        let opts = [
            ReadOptions::default(),
            ReadOptions {
                skip_bad_lines: true,
                ..ReadOptions::default()
            },
        ];
        for seed in &seeds {
            let seed = seed.as_bytes();
            for cut in 0..=seed.len() {
                for opt in &opts {
                    let _ = parse_log(Path::new("f"), &seed[..cut], &names(&["front"]), opt);
                }
            }
            for pos in 0..seed.len() {
                for &b in replacements {
                    let mut bytes = seed.to_vec();
                    bytes[pos] = b;
                    for opt in &opts {
                        let _ = parse_log(Path::new("f"), &bytes, &names(&["front"]), opt);
                    }
                }
            }
        }
    }
}
