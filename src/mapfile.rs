//! Writing a finished map to disk, and reading it back to resume mapping.
//!
//! One map is five files sharing a prefix:
//!
//! * `PREFIX.pgm` + `PREFIX.yaml`: a ROS `map_server` / nav2 map (trinary PGM), the form
//!   navigation stacks and comparison tools read, written by [`crate::io::map_server`];
//! * `PREFIX.png`: a shaded preview for people (unknown, free and occupied at a glance);
//! * `PREFIX.npy`: the exact fixed-point log-odds as a NumPy `int32` array, lossless;
//! * `PREFIX.state.json`: everything besides the cells that is needed to resume
//!   ([`MapState`]).
//!
//! `Mapper::resume` needs only the last two ([`read_map`]); the other three are views of the same
//! cells. They live together here so that the five files are always written as one set:
//! every file is staged in a temporary file next to its final name, and only when all five
//! are complete and synced are they renamed into place ([`crate::io::output`]), so an error
//! (full disk, bad raster) never leaves a half-written map or a PGM that does not match its
//! `.npy`, and a process killed between the renames leaves a journal from which the next
//! write or read of that prefix finishes the set ([`finish_interrupted_write`]), so no
//! torn set is ever read or built on. Cells are classified for the PGM and the preview by [`Classify`]
//! ([`crate::cell`]).

pub use crate::cell::{CellClass, Classify};

use crate::error::{Error, Result};
use crate::fixed::{LOGODDS_FRAC_BITS, UNKNOWN};
use crate::io::map_server;
use crate::io::output::{self, with_suffix};
use crate::map::{Raster, TILE_BITS};
use crate::model::{self, Fusion, QuantModel};
use crate::quantize::BeamStats;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use npyz::WriterBuilder;
use serde::{Deserialize, Serialize};
use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// The `format` value of every map state file.
pub const FORMAT: &str = "conegrid-map";
/// The map state version this build writes and reads.
pub const VERSION: u32 = 1;

/// Preview colour of unknown cells: a slate that neither shading below can produce.
pub const PNG_UNKNOWN: [u8; 3] = [90, 100, 120];

/// The numpy dtype of the cell array: little-endian `int32`, whatever the host.
const NPY_DTYPE: &str = "<i4";

/// Everything needed besides the cells to write a map and to resume mapping later.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapState {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// Metres per cell.
    pub resolution: f64,
    /// [`crate::fixed::LOGODDS_FRAC_BITS`] of the build that wrote the cells.
    pub logodds_frac_bits: u32,
    /// [`crate::map::TILE_BITS`] of the build that wrote the cells.
    pub tile_bits: u32,
    /// Cell coordinates of the raster's lower-left cell.
    pub origin_cell: (i32, i32),
    /// Cells per row of the raster.
    pub width: usize,
    /// Rows of the raster.
    pub height: usize,
    /// The integers actually applied to the cells.
    pub model: QuantModel,
    /// The fusion rule the cells were built with.
    pub fusion: Fusion,
    /// Opaque string the caller uses to check that a resumed run uses the same
    /// configuration.
    pub config_fingerprint: String,
    /// Scans inserted, cumulative across resumed runs.
    pub scans_inserted: u64,
    /// Cell updates applied, cumulative across resumed runs.
    pub cell_updates: u64,
    /// What happened to the beams, cumulative across resumed runs.
    pub beams: BeamStats,
    /// What happened to the points of the clouds, cumulative across resumed runs (absent
    /// in states written before clouds were read: none).
    #[serde(default)]
    pub points: crate::cloud::PointStats,
    /// The header stamp (ns since the epoch) of the last scan or cloud in the map, in the
    /// checkpoints of `conegrid ros --checkpoint`: `ros --resume` skips what is stamped at
    /// or before it. Absent (`None`) in every other map.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_scan_stamp: Option<i64>,
}

/// The five files of a map.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WrittenFiles {
    /// `PREFIX.pgm`: the map_server image.
    pub pgm: PathBuf,
    /// `PREFIX.yaml`: the map_server metadata.
    pub yaml: PathBuf,
    /// `PREFIX.png`: a preview with the unknown area shaded.
    pub png: PathBuf,
    /// `PREFIX.npy`: the raw log-odds cells, for resuming and analysis.
    pub npy: PathBuf,
    /// `PREFIX.state.json`: what is needed to resume ([`MapState`]).
    pub state: PathBuf,
}

impl WrittenFiles {
    /// The five paths, in the order they are renamed into place.
    fn all(&self) -> [&Path; 5] {
        [&self.pgm, &self.yaml, &self.png, &self.npy, &self.state]
    }
}

/// The five paths for a prefix. The extension is appended to the whole prefix, never
/// replacing one: `out/intel.5cm` gives `out/intel.5cm.pgm`, because map names often carry
/// dots (resolutions, dates).
pub fn paths(prefix: &Path) -> WrittenFiles {
    let with = |suffix| with_suffix(prefix, suffix);
    WrittenFiles {
        pgm: with(".pgm"),
        yaml: with(".yaml"),
        png: with(".png"),
        npy: with(".npy"),
        state: with(".state.json"),
    }
}

/// Writes `PREFIX.pgm`, `PREFIX.yaml`, `PREFIX.png`, `PREFIX.npy` and `PREFIX.state.json`.
///
/// The raster and the state are checked first (an empty map is [`Error::Input`], a raster
/// inconsistent with itself or with `state` is [`Error::Config`]). Each file is then written
/// to a temporary file in the target directory, flushed and synced; only when all five are
/// complete are they renamed over the final names, each rename atomic. On any error before
/// that point no final file is created or changed and the temporaries are removed. The
/// directory must exist: it is not created (a typo in an output prefix should not scatter maps).
///
/// The same raster, state and classification always give byte-identical files.
pub fn write_map(
    prefix: &Path,
    raster: &Raster,
    state: &MapState,
    classify: &Classify,
) -> Result<WrittenFiles> {
    let files = paths(prefix);
    output::check_prefix(prefix)?;
    check_raster(prefix, raster, state)?;
    finish_interrupted_write(prefix)?;
    output::check_targets(&files.all())?;
    for target in files.all() {
        output::remove_stale_temporaries(target);
    }
    let image_name = map_server::image_name(&files.pgm)?;
    let origin = (
        f64::from(state.origin_cell.0) * state.resolution,
        f64::from(state.origin_cell.1) * state.resolution,
    );

    // The fuzzy filter's derived maps, each a map_server pair beside the crisp map.
    let mut derived = Vec::new();
    if classify.fuzzy {
        for (name, degree) in FUZZY_DERIVED_MAPS {
            let (pgm, yaml) = map_server::paths(&with_suffix(prefix, &format!(".{name}")));
            output::check_targets(&[pgm.as_path(), yaml.as_path()])?;
            let image = map_server::image_name(&pgm)?;
            derived.push(output::stage(&pgm, |w| {
                map_server::write_pgm(w, raster.width, raster.height, |column, row| {
                    fuzzy_derived_class(raster.cells[row * raster.width + column], degree)
                })
            })?);
            derived.push(output::stage(&yaml, |w| {
                map_server::write_yaml(w, &image, state.resolution, origin)
            })?);
        }
    }
    // Staged in the order they are renamed; an error drops the temporaries already in this
    // array, which deletes them.
    let staged = vec![
        output::stage(&files.pgm, |w| {
            map_server::write_pgm(w, raster.width, raster.height, |column, row| {
                classify.class(raster.cells[row * raster.width + column])
            })
        })?,
        output::stage(&files.yaml, |w| {
            map_server::write_yaml(w, &image_name, state.resolution, origin)
        })?,
        output::stage(&files.png, |w| write_png(w, raster, classify))?,
        output::stage(&files.npy, |w| write_npy(w, raster))?,
        output::stage(&files.state, |w| write_state(w, state))?,
    ];
    // The state goes last: it is what `--resume` opens first, so it is the last file to
    // change.
    // The derived maps go in before the state, so the state stays the last to change.
    let mut staged = staged;
    let state_file = staged.pop();
    staged.extend(derived);
    staged.extend(state_file);
    output::commit_set(staged)?;
    Ok(files)
}

/// Finishes writing the map under `prefix` when a process was killed while it renamed
/// the five files into place (its journal, `.NAME.pgm.commit`, is there): the remaining
/// renames are done, so the files are the complete new set. Returns whether there was
/// anything to finish. [`write_map`] and [`read_map`] call it first.
pub fn finish_interrupted_write(prefix: &Path) -> Result<bool> {
    output::finish_interrupted(&paths(prefix).pgm)
}

/// Reads `PREFIX.state.json` and `PREFIX.npy` back, to resume mapping ([`crate::Mapper::resume`]).
///
/// Checks the state's format and version, that it was written with this build's
/// fixed-point and tile constants, and that the `.npy` is a little-endian `int32`, 2-D,
/// C-order array of shape `(height, width)` holding exactly that many cells. The PGM, YAML
/// and PNG are not read: they are views of the `.npy`.
///
/// Errors are [`Error::Io`] (a file cannot be read) or [`Error::Resume`] (a file is not
/// what this build wrote), naming the file.
pub fn read_map(prefix: &Path) -> Result<(Raster, MapState)> {
    let files = paths(prefix);
    finish_interrupted_write(prefix)?;
    let state = read_state(&files.state)?;
    let cells = read_npy(&files.npy, state.width, state.height)?;
    check_cells(&files.npy, &cells, state.width, &state.model, state.fusion)?;
    let raster = Raster {
        origin_cell: state.origin_cell,
        width: state.width,
        height: state.height,
        cells,
    };
    Ok((raster, state))
}

fn check_raster(prefix: &Path, raster: &Raster, state: &MapState) -> Result<()> {
    if raster.width == 0 || raster.height == 0 {
        return Err(Error::Input {
            path: prefix.to_path_buf(),
            message: "the map is empty: no cell was observed".to_string(),
        });
    }
    let expected = raster.width.checked_mul(raster.height);
    if expected != Some(raster.cells.len()) {
        return Err(Error::Config(format!(
            "the raster has {} cells, expected {} x {}",
            raster.cells.len(),
            raster.width,
            raster.height
        )));
    }
    // The PNG encoder takes u32 sides.
    if u32::try_from(raster.width).is_err() || u32::try_from(raster.height).is_err() {
        return Err(Error::Config(format!(
            "the raster is {} x {} cells, more than an image can hold",
            raster.width, raster.height
        )));
    }
    if state.format != FORMAT || state.version != VERSION {
        return Err(Error::Config(format!(
            "map state is {:?} version {}, this build writes {FORMAT:?} version {VERSION}",
            state.format, state.version
        )));
    }
    if state.logodds_frac_bits != LOGODDS_FRAC_BITS || state.tile_bits != TILE_BITS {
        return Err(Error::Config(format!(
            "map state has logodds_frac_bits {} and tile_bits {}, this build uses {LOGODDS_FRAC_BITS} and {TILE_BITS}",
            state.logodds_frac_bits, state.tile_bits
        )));
    }
    if (state.origin_cell, state.width, state.height)
        != (raster.origin_cell, raster.width, raster.height)
    {
        return Err(Error::Config(format!(
            "map state describes {} x {} cells at {:?}, the raster is {} x {} at {:?}",
            state.width,
            state.height,
            state.origin_cell,
            raster.width,
            raster.height,
            raster.origin_cell
        )));
    }
    if !(state.resolution.is_finite() && state.resolution > 0.0) {
        return Err(Error::Config(format!(
            "map resolution must be a positive number of metres, got {}",
            state.resolution
        )));
    }
    Ok(())
}

/// Preview shades: free cells from white (p = 0) to a light grey at the threshold, occupied
/// cells from a dark red-brown at the threshold to black (p = 1), so the evidence's strength
/// shows while the classes stay apart.
const FREE_AT_THRESHOLD: f64 = 200.0;
const OCCUPIED_AT_THRESHOLD: [f64; 3] = [110.0, 45.0, 25.0];

fn preview_colour(value: i32, classify: &Classify, threshold_p: f64) -> [u8; 3] {
    if classify.fuzzy {
        return fuzzy_preview_colour(value);
    }
    let p = || model::probability(value);
    // A ratio in 0..=1; a zero span (threshold at an extreme) counts as full strength.
    let ratio = |num: f64, den: f64| {
        if den > 0.0 {
            (num / den).clamp(0.0, 1.0)
        } else {
            1.0
        }
    };
    match classify.class(value) {
        CellClass::Unknown => PNG_UNKNOWN,
        CellClass::Free => {
            let s = ratio(p(), threshold_p);
            let g = (255.0 - s * (255.0 - FREE_AT_THRESHOLD)).round() as u8;
            [g, g, g]
        }
        CellClass::Occupied => {
            let s = ratio(p() - threshold_p, 1.0 - threshold_p);
            OCCUPIED_AT_THRESHOLD.map(|c| (c * (1.0 - s)).round() as u8)
        }
    }
}

/// Which degree of a cell's [`crate::fuzzy::Derived`] maps one derived map draws.
pub type DerivedDegree = fn(&crate::fuzzy::Derived) -> f64;

/// The fuzzy filter's derived maps written beside the crisp map (`PREFIX.NAME.pgm` and
/// `.yaml`), with the degree each one draws.
pub const FUZZY_DERIVED_MAPS: [(&str, DerivedDegree); 4] = [
    ("occupied", |d| d.occupied),
    ("empty", |d| d.empty),
    ("ambiguous", |d| d.ambiguous),
    ("indeterminate", |d| d.indeterminate),
];

/// A derived fuzzy map as a map_server class: in the set (drawn occupied, black) when the
/// degree is at least ½, out of it (free, white) below, unknown where never observed.
fn fuzzy_derived_class(value: i32, degree: DerivedDegree) -> CellClass {
    if value == crate::fixed::UNKNOWN {
        CellClass::Unknown
    } else if degree(&crate::fuzzy::derived(value)) >= 0.5 {
        CellClass::Occupied
    } else {
        CellClass::Free
    }
}

/// The fuzzy crisp map's classes in the same palette, shaded by the winning membership;
/// indeterminate cells that were observed show a blue-grey, apart from never-observed ones.
fn fuzzy_preview_colour(value: i32) -> [u8; 3] {
    if value == crate::fixed::UNKNOWN {
        return PNG_UNKNOWN;
    }
    let d = crate::fuzzy::derived(value);
    match crate::cell::crisp_class(value) {
        CellClass::Free => {
            let g = (FREE_AT_THRESHOLD + (255.0 - FREE_AT_THRESHOLD) * (2.0 * d.empty - 1.0))
                .round() as u8;
            [g, g, g]
        }
        CellClass::Occupied => {
            let s = (2.0 * d.occupied - 1.0).clamp(0.0, 1.0);
            OCCUPIED_AT_THRESHOLD.map(|c| (c * (1.0 - s)).round() as u8)
        }
        CellClass::Unknown => [150, 160, 190],
    }
}

fn write_png(w: &mut dyn Write, raster: &Raster, classify: &Classify) -> io::Result<()> {
    let threshold_p = model::probability(classify.occupied_at_or_above);
    let mut rgb = Vec::with_capacity(raster.cells.len() * 3);
    for &v in &raster.cells {
        rgb.extend_from_slice(&preview_colour(v, classify, threshold_p));
    }
    // The encoder writes no time or text chunks, so the bytes depend only on the pixels.
    PngEncoder::new_with_quality(w, CompressionType::Default, FilterType::Adaptive)
        .write_image(
            &rgb,
            raster.width as u32,
            raster.height as u32,
            ExtendedColorType::Rgb8,
        )
        .map_err(|e| match e {
            image::ImageError::IoError(e) => e,
            other => io::Error::other(other),
        })
}

fn npy_dtype() -> npyz::DType {
    npyz::DType::Plain(NPY_DTYPE.parse().expect("a valid numpy type string"))
}

fn write_npy(w: &mut dyn Write, raster: &Raster) -> io::Result<()> {
    let mut npy = npyz::WriteOptions::<i32>::new()
        .dtype(npy_dtype())
        .shape(&[raster.height as u64, raster.width as u64])
        .writer(w)
        .begin_nd()?;
    npy.extend(raster.cells.iter().copied())?;
    npy.finish()
}

fn write_state(w: &mut dyn Write, state: &MapState) -> io::Result<()> {
    serde_json::to_writer_pretty(&mut *w, state).map_err(io::Error::other)?;
    w.write_all(b"\n")
}

fn resume_error(path: &Path, message: impl Into<String>) -> Error {
    Error::Resume {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn read_state(path: &Path) -> Result<MapState> {
    let text = fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    // Format and version first, from an untyped parse, so that another kind of file or a
    // newer map says so rather than "missing field ...".
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| resume_error(path, format!("not a valid JSON map state: {e}")))?;
    let format = value.get("format").and_then(|f| f.as_str());
    if format != Some(FORMAT) {
        return Err(resume_error(
            path,
            format!("not a conegrid map state (format {format:?}, expected {FORMAT:?})"),
        ));
    }
    let version = value.get("version").and_then(|v| v.as_u64());
    if version != Some(u64::from(VERSION)) {
        return Err(resume_error(
            path,
            format!("map state version {version:?} is not supported (this build reads version {VERSION})"),
        ));
    }
    let state: MapState = serde_json::from_value(value)
        .map_err(|e| resume_error(path, format!("invalid map state: {e}")))?;
    if state.logodds_frac_bits != LOGODDS_FRAC_BITS {
        return Err(resume_error(
            path,
            format!(
                "the map holds log-odds with {} fraction bits, this build uses {LOGODDS_FRAC_BITS}",
                state.logodds_frac_bits
            ),
        ));
    }
    if state.tile_bits != TILE_BITS {
        return Err(resume_error(
            path,
            format!(
                "the map uses {}-bit tiles, this build uses {TILE_BITS}",
                state.tile_bits
            ),
        ));
    }
    if !(state.resolution.is_finite() && state.resolution > 0.0) {
        return Err(resume_error(
            path,
            format!("resolution must be positive, got {}", state.resolution),
        ));
    }
    check_model(path, &state.model, state.fusion)?;
    // Four bytes a cell must fit in memory, and the far corner must be a cell coordinate.
    let corner = |origin: i32, side: usize| {
        i64::try_from(side)
            .ok()
            .and_then(|side| i64::from(origin).checked_add(side))
            .is_some_and(|end| end <= i64::from(i32::MAX))
    };
    if state.width == 0
        || state.height == 0
        || state
            .width
            .checked_mul(state.height)
            .and_then(|n| n.checked_mul(4))
            .is_none()
        || !corner(state.origin_cell.0, state.width)
        || !corner(state.origin_cell.1, state.height)
    {
        return Err(resume_error(
            path,
            format!(
                "the map is {} x {} cells, which no written map has",
                state.width, state.height
            ),
        ));
    }
    Ok(state)
}

/// The integer model of a state file must be one [`crate::model::OccupancyModel::quantize`]
/// can produce: hits raise a cell, misses lower it, and the prior lies between the clamps.
/// Anything else could not have written the cells, and the resumed run would apply it.
///
/// A fuzzy map's model is its degrees instead: each in (0, 1] (Q14), as
/// [`crate::fuzzy::FuzzyModel::quantize`] makes them.
fn check_model(path: &Path, m: &QuantModel, fusion: Fusion) -> Result<()> {
    if let Fusion::Fuzzy(q) = fusion {
        let one = crate::fuzzy::MEMBERSHIP_ONE;
        for (name, degree) in [("empty", q.empty), ("occupied", q.occupied)] {
            if !(1..=one).contains(&degree) {
                return Err(resume_error(
                    path,
                    format!("field `fusion.{name}`: {degree} is not a degree in (0, {one}]"),
                ));
            }
        }
        return Ok(());
    }
    let field =
        |name: &str, why: String| Err(resume_error(path, format!("field `model.{name}`: {why}")));
    if m.hit <= 0 {
        return field("hit", format!("{} is not positive", m.hit));
    }
    if m.miss >= 0 {
        return field("miss", format!("{} is not negative", m.miss));
    }
    if !(m.clamp_min < m.prior && m.prior < m.clamp_max) {
        return field(
            "prior",
            format!(
                "need clamp_min < prior < clamp_max, got {} < {} < {}",
                m.clamp_min, m.prior, m.clamp_max
            ),
        );
    }
    if m.clamp_min == UNKNOWN {
        return field(
            "clamp_min",
            format!("{UNKNOWN} is the value of an unknown cell"),
        );
    }
    Ok(())
}

/// Every cell is unknown or within the model's clamps: no update can leave a cell outside
/// them, so any other value was not written by conegrid and would be copied into the map.
///
/// A fuzzy map's known cells hold two memberships, each in [0, 1] (Q14), and nothing else.
fn check_cells(
    path: &Path,
    cells: &[i32],
    width: usize,
    m: &QuantModel,
    fusion: Fusion,
) -> Result<()> {
    if fusion.is_fuzzy() {
        let one = crate::fuzzy::MEMBERSHIP_ONE;
        let valid = |c: i32| {
            let (e, o) = crate::fuzzy::memberships(c);
            c == UNKNOWN || (c == crate::fuzzy::pack(e, o) && e <= one && o <= one)
        };
        return match cells.iter().position(|&c| !valid(c)) {
            None => Ok(()),
            Some(at) => Err(resume_error(
                path,
                format!(
                    "cell [{}, {}] (row, column) is {}, not two fuzzy memberships in [0, {one}] and not {UNKNOWN} (unknown)",
                    at / width.max(1),
                    at % width.max(1),
                    cells[at]
                ),
            )),
        };
    }
    let bad = cells
        .iter()
        .position(|&c| c != UNKNOWN && !(m.clamp_min..=m.clamp_max).contains(&c));
    match bad {
        None => Ok(()),
        Some(at) => Err(resume_error(
            path,
            format!(
                "cell [{}, {}] (row, column) is {}, outside the model's clamps [{}, {}] and not {UNKNOWN} (unknown)",
                at / width,
                at % width,
                cells[at],
                m.clamp_min,
                m.clamp_max
            ),
        )),
    }
}

/// Checks the two sizes in a `.npy` header that `npyz` would trust: the header length
/// (it allocates that much before reading) and the shape (it multiplies the dimensions
/// without checking for overflow). Anything else about the header is left to `npyz`.
fn check_npy_sizes(path: &Path, bytes: &[u8]) -> Result<()> {
    const MAGIC: &[u8] = b"\x93NUMPY";
    if !bytes.starts_with(MAGIC) || bytes.len() < MAGIC.len() + 2 {
        return Ok(()); // not a .npy at all: npyz says so
    }
    let (len_at, len_size) = match bytes[MAGIC.len()] {
        1 => (MAGIC.len() + 2, 2),
        _ => (MAGIC.len() + 2, 4),
    };
    let Some(len_bytes) = bytes.get(len_at..len_at + len_size) else {
        return Err(resume_error(path, "the .npy header is cut short"));
    };
    let header_len = len_bytes
        .iter()
        .rev()
        .fold(0usize, |n, &b| (n << 8) | b as usize);
    let start = len_at + len_size;
    let Some(header) = bytes.get(start..start.saturating_add(header_len)) else {
        return Err(resume_error(
            path,
            format!(
                "the .npy header says it is {header_len} bytes long, but the file has {} bytes after it starts",
                bytes.len() - start
            ),
        ));
    };
    let header = String::from_utf8_lossy(header);
    let shape = header
        .split_once("'shape'")
        .and_then(|(_, rest)| rest.split_once('('))
        .and_then(|(_, rest)| rest.split_once(')'))
        .map(|(dims, _)| dims);
    if let Some(dims) = shape {
        let mut product: Option<u64> = Some(1);
        for d in dims.split(',').map(str::trim).filter(|d| !d.is_empty()) {
            product = d.parse::<u64>().ok().and_then(|d| product?.checked_mul(d));
        }
        if product.is_none() {
            return Err(resume_error(
                path,
                format!("the .npy shape ({dims}) is not a number of cells this build can hold"),
            ));
        }
    }
    Ok(())
}

fn read_npy(path: &Path, width: usize, height: usize) -> Result<Vec<i32>> {
    let bytes = fs::read(path).map_err(|e| Error::io(path, e))?;
    check_npy_sizes(path, &bytes)?;
    let mut data = &bytes[..];
    let header = npyz::NpyHeader::from_reader(&mut data)
        .map_err(|e| resume_error(path, format!("not a NumPy .npy file: {e}")))?;
    let dtype = header.dtype();
    if dtype != npy_dtype() {
        return Err(resume_error(
            path,
            format!(
                "holds {} values, expected int32 little-endian ('{NPY_DTYPE}')",
                dtype.descr()
            ),
        ));
    }
    let expected = [height as u64, width as u64];
    if header.shape() != expected {
        let shape: Vec<String> = header.shape().iter().map(|d| d.to_string()).collect();
        // Python's tuple notation, as numpy prints shapes.
        let shape = match shape.len() {
            1 => format!("({},)", shape[0]),
            _ => format!("({})", shape.join(", ")),
        };
        return Err(resume_error(
            path,
            format!("has shape {shape}, the map state says ({height}, {width})"),
        ));
    }
    if header.order() != npyz::Order::C {
        return Err(resume_error(path, "is in Fortran order, expected C order"));
    }
    // Exactly the cells, no more: a longer file is not one we wrote.
    let expected_bytes = width * height * 4;
    if data.len() != expected_bytes {
        return Err(resume_error(
            path,
            format!(
                "holds {} bytes of cells, expected {expected_bytes}",
                data.len()
            ),
        ));
    }
    Ok(data
        .chunks_exact(4)
        .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed::{LOGODDS_ONE, UNKNOWN};
    use crate::io::output::tests::entries as dir_entries;
    use crate::model::OccupancyModel;
    use std::process::Command;

    /// 5 x 3 cells (not square, so a transposition shows), negative origin, every class
    /// and the extremes of i32.
    fn sample() -> (Raster, MapState) {
        let u = UNKNOWN;
        #[rustfmt::skip]
        let cells = vec![
            u,     -8192, 0,    4096,  i32::MAX,
            -1,    1,     u,    u,     14381,
            -8193, 2048,  u,    -4096, i32::MIN + 1,
        ];
        let raster = Raster {
            origin_cell: (-128, 64),
            width: 5,
            height: 3,
            cells,
        };
        let mut state = state_for(&raster, 0.05, Fusion::Sum, "cfg:abc");
        // Clamps as wide as a cell can hold, so the extremes above are valid cells.
        state.model.clamp_min = i32::MIN + 1;
        state.model.clamp_max = i32::MAX;
        (raster, state)
    }

    fn state_for(raster: &Raster, resolution: f64, fusion: Fusion, fingerprint: &str) -> MapState {
        MapState {
            format: FORMAT.to_string(),
            version: VERSION,
            resolution,
            logodds_frac_bits: LOGODDS_FRAC_BITS,
            tile_bits: TILE_BITS,
            origin_cell: raster.origin_cell,
            width: raster.width,
            height: raster.height,
            model: OccupancyModel::default().quantize().unwrap(),
            fusion,
            config_fingerprint: fingerprint.to_string(),
            scans_inserted: 7,
            cell_updates: u64::MAX,
            beams: BeamStats {
                beams: 1 << 40,
                hits: 3,
                no_returns: 4,
                unreported: 5,
                deselected: 6,
                skipped_no_returns: 7,
                footprint_rows: 8,
            },
            points: crate::cloud::PointStats {
                points: 9,
                marked: 10,
                ..Default::default()
            },
            last_scan_stamp: None,
        }
    }

    fn python_has(modules: &str) -> Result<(), String> {
        match Command::new("python3")
            .args(["-c", &format!("import {modules}")])
            .output()
        {
            Ok(o) if o.status.success() => Ok(()),
            Ok(o) => Err(format!(
                "python3 lacks {modules}: {}",
                String::from_utf8_lossy(&o.stderr).trim()
            )),
            Err(e) => Err(format!("no python3: {e}")),
        }
    }

    #[test]
    fn paths_append_to_the_whole_prefix() {
        let p = paths(Path::new("out/intel.5cm"));
        assert_eq!(p.pgm, PathBuf::from("out/intel.5cm.pgm"));
        assert_eq!(p.yaml, PathBuf::from("out/intel.5cm.yaml"));
        assert_eq!(p.png, PathBuf::from("out/intel.5cm.png"));
        assert_eq!(p.npy, PathBuf::from("out/intel.5cm.npy"));
        assert_eq!(p.state, PathBuf::from("out/intel.5cm.state.json"));
    }

    #[test]
    fn round_trip_gives_the_same_raster_and_state() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("intel.5cm");
        let (raster, state) = sample();
        let files = write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
        assert_eq!(files, paths(&prefix));
        assert_eq!(
            dir_entries(dir.path()),
            [
                "intel.5cm.npy",
                "intel.5cm.pgm",
                "intel.5cm.png",
                "intel.5cm.state.json",
                "intel.5cm.yaml"
            ]
        );
        let (r2, s2) = read_map(&prefix).unwrap();
        assert_eq!(r2, raster);
        assert_eq!(s2, state);
    }

    #[test]
    fn pgm_is_trinary_top_row_first() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let (raster, state) = sample();
        write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
        let pgm = fs::read(dir.path().join("m.pgm")).unwrap();
        let mut expected = b"P5\n5 3\n255\n".to_vec();
        #[rustfmt::skip]
        expected.extend_from_slice(&[
            205, 254, 0,   0,   0,
            254, 0,   205, 205, 0,
            254, 0,   205, 254, 254,
        ]);
        assert_eq!(pgm, expected);

        // A stricter threshold (log-odds 1.0) moves the cells between 0 and 1.0 to free.
        let strict = Classify {
            occupied_at_or_above: LOGODDS_ONE,
            fuzzy: false,
        };
        write_map(&prefix, &raster, &state, &strict).unwrap();
        let pgm = fs::read(dir.path().join("m.pgm")).unwrap();
        assert_eq!(&pgm[11..16], &[205, 254, 254, 0, 0]);
        assert_eq!(&pgm[16..21], &[254, 254, 205, 205, 0]);
    }

    #[test]
    fn yaml_is_a_map_server_file() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("intel.5cm");
        let (raster, state) = sample();
        write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
        let yaml = fs::read_to_string(dir.path().join("intel.5cm.yaml")).unwrap();
        assert_eq!(
            yaml,
            "image: intel.5cm.pgm\nmode: trinary\nresolution: 0.05\norigin: [-6.4, 3.2, 0.0]\n\
             negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
        );
    }

    #[test]
    fn npy_header_and_data_are_int32_little_endian_c_order() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let (raster, state) = sample();
        write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
        let npy_path = dir.path().join("m.npy");
        let bytes = fs::read(&npy_path).unwrap();

        // Checked by hand against the NPY format spec, not with npyz, so this holds even
        // where numpy is missing.
        assert_eq!(&bytes[..6], b"\x93NUMPY");
        let (major, minor) = (bytes[6], bytes[7]);
        assert_eq!(
            (major, minor),
            (1, 0),
            "version 1.0 is what every numpy reads"
        );
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        let data_start = 10 + header_len;
        assert_eq!(data_start % 16, 0, "numpy needs the data aligned");
        let header = std::str::from_utf8(&bytes[10..data_start]).unwrap();
        assert!(header.contains("'descr': '<i4'"), "{header}");
        assert!(header.contains("'fortran_order': False"), "{header}");
        // npyz writes a trailing comma, `(3, 5, )`: valid Python, and what numpy reads.
        let shape = header
            .split("'shape': (")
            .nth(1)
            .and_then(|s| s.split(')').next());
        let dims: Vec<&str> = shape
            .unwrap_or_default()
            .split(',')
            .map(str::trim)
            .collect();
        assert!(dims == ["3", "5"] || dims == ["3", "5", ""], "{header}");
        assert!(header.ends_with('\n'), "{header:?}");
        let data = &bytes[data_start..];
        assert_eq!(data.len(), 15 * 4);
        let values: Vec<i32> = data
            .chunks_exact(4)
            .map(|b| i32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        assert_eq!(values, raster.cells);

        if let Err(why) = python_has("numpy") {
            println!("skipped: numpy check: {why}");
            return;
        }
        let expected: Vec<String> = raster.cells.iter().map(|v| v.to_string()).collect();
        let script = format!(
            "import numpy as np, sys\n\
             a = np.load(sys.argv[1])\n\
             assert a.dtype == np.int32, a.dtype\n\
             assert a.dtype.byteorder in '<=', a.dtype.byteorder\n\
             assert a.shape == (3, 5), a.shape\n\
             assert a.flags.c_contiguous\n\
             assert a.ravel().tolist() == [{}], a.tolist()\n\
             assert a[0, 0] == np.iinfo(np.int32).min\n\
             print(a.dtype, a.shape)\n",
            expected.join(", ")
        );
        let out = Command::new("python3")
            .arg("-c")
            .arg(&script)
            .arg(&npy_path)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "numpy rejected the npy: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "int32 (3, 5)");
    }

    #[test]
    fn png_preview_has_one_pixel_per_cell() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let (raster, state) = sample();
        write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
        let img = image::load_from_memory(&fs::read(dir.path().join("m.png")).unwrap())
            .unwrap()
            .into_rgb8();
        assert_eq!(img.dimensions(), (5, 3));
        let px = |x, y| img.get_pixel(x, y).0;
        assert_eq!(px(0, 0), PNG_UNKNOWN);
        assert_eq!(px(4, 0), [0, 0, 0], "p -> 1 is black");
        assert_eq!(px(2, 0), [110, 45, 25], "at the threshold: red-brown");
        let free = px(1, 0); // log-odds -2
        assert!(
            free[0] == free[1] && free[1] == free[2] && free[0] > 230,
            "{free:?}"
        );
        let less_free = px(0, 1); // log-odds -1/4096
        assert!(
            less_free[0] < free[0] && less_free[0] >= 200,
            "{less_free:?}"
        );
    }

    #[test]
    fn output_is_deterministic() {
        let (raster, state) = sample();
        let a = tempfile::tempdir().unwrap();
        let b = tempfile::tempdir().unwrap();
        let fa = write_map(&a.path().join("m"), &raster, &state, &Classify::default()).unwrap();
        let fb = write_map(&b.path().join("m"), &raster, &state, &Classify::default()).unwrap();
        for (pa, pb) in fa.all().into_iter().zip(fb.all()) {
            assert_eq!(
                fs::read(pa).unwrap(),
                fs::read(pb).unwrap(),
                "{}",
                pa.display()
            );
        }
    }

    #[test]
    fn mapcmp_agrees_with_itself_and_sees_a_changed_cell() {
        let script = std::env::var_os("CONEGRID_MAPCMP")
            .map(PathBuf::from)
            .into_iter()
            .chain(
                ["shared/tools/mapcmp.py", "../shared/tools/mapcmp.py"]
                    .iter()
                    .map(|p| Path::new(env!("CARGO_MANIFEST_DIR")).join(p)),
            )
            .find(|p| p.is_file());
        let Some(script) = script else {
            println!("skipped: mapcmp.py not found (set CONEGRID_MAPCMP)");
            return;
        };
        if let Err(why) = python_has("numpy, yaml") {
            println!("skipped: mapcmp check: {why}");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let (raster, state) = sample();
        write_map(&dir.path().join("a"), &raster, &state, &Classify::default()).unwrap();
        let mut changed = raster.clone();
        changed.cells[5] = 4096; // free -> occupied
        write_map(
            &dir.path().join("b"),
            &changed,
            &state,
            &Classify::default(),
        )
        .unwrap();
        let run = |x: &str, y: &str| -> serde_json::Value {
            let out = Command::new("python3")
                .arg(&script)
                .arg(dir.path().join(x))
                .arg(dir.path().join(y))
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "mapcmp failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            serde_json::from_slice(&out.stdout).unwrap()
        };
        let occupied = raster
            .cells
            .iter()
            .filter(|&&v| Classify::default().class(v) == CellClass::Occupied)
            .count();
        let same = run("a.yaml", "a.yaml");
        assert_eq!(same["agreement_known"], 1.0, "{same}");
        assert_eq!(same["coverage"], 1.0, "{same}");
        assert_eq!(same["ours_occupied"], occupied as u64, "{same}");
        let known = raster.cells.iter().filter(|&&v| v != UNKNOWN).count() as f64;
        let diff = run("a.yaml", "b.yaml");
        let expected = ((known - 1.0) / known * 1e4).round() / 1e4;
        assert_eq!(diff["agreement_known"], expected, "{diff}");
        assert_eq!(diff["ref_occupied"], occupied as u64 + 1, "{diff}");
    }

    #[test]
    fn empty_map_is_an_input_error_and_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let (_, mut state) = sample();
        let empty = Raster {
            origin_cell: (0, 0),
            width: 0,
            height: 0,
            cells: Vec::new(),
        };
        (state.width, state.height, state.origin_cell) = (0, 0, (0, 0));
        let err =
            write_map(&dir.path().join("m"), &empty, &state, &Classify::default()).unwrap_err();
        match &err {
            Error::Input { message, .. } => {
                assert_eq!(message, "the map is empty: no cell was observed")
            }
            other => panic!("expected Input, got {other:?}"),
        }
        assert!(dir_entries(dir.path()).is_empty());
    }

    #[test]
    fn inconsistent_raster_or_state_is_a_config_error_and_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let (raster, state) = sample();

        let mut short = raster.clone();
        short.cells.pop();
        let err = write_map(&prefix, &short, &state, &Classify::default()).unwrap_err();
        assert!(matches!(err, Error::Config(_)), "{err:?}");

        let mut moved = state.clone();
        moved.origin_cell.0 += 64;
        let err = write_map(&prefix, &raster, &moved, &Classify::default()).unwrap_err();
        assert!(matches!(err, Error::Config(_)), "{err:?}");

        let mut bad_res = state.clone();
        bad_res.resolution = f64::NAN;
        let err = write_map(&prefix, &raster, &bad_res, &Classify::default()).unwrap_err();
        assert!(matches!(err, Error::Config(_)), "{err:?}");

        let err = write_map(
            &dir.path().join("sub/"),
            &raster,
            &state,
            &Classify::default(),
        )
        .unwrap_err();
        assert!(matches!(err, Error::Config(_)), "{err:?}");

        assert!(dir_entries(dir.path()).is_empty());
    }

    #[test]
    fn missing_directory_is_an_io_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nope");
        let (raster, state) = sample();
        let err = write_map(&missing.join("m"), &raster, &state, &Classify::default()).unwrap_err();
        match &err {
            Error::Io { path, source } => {
                assert_eq!(path, &missing);
                assert_eq!(source.kind(), io::ErrorKind::NotFound);
            }
            other => panic!("expected Io, got {other:?}"),
        }
        assert!(!missing.exists());
        assert!(dir_entries(dir.path()).is_empty());
    }

    #[test]
    fn failure_before_the_renames_changes_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let (raster, state) = sample();
        let old = write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
        let before: Vec<Vec<u8>> = old.all().iter().map(|p| fs::read(p).unwrap()).collect();

        // A directory where the PNG goes: the write must fail and touch nothing else.
        fs::remove_file(&old.png).unwrap();
        fs::create_dir(&old.png).unwrap();
        let mut changed = raster.clone();
        changed.cells[0] = 1;
        let err = write_map(&prefix, &changed, &state, &Classify::default()).unwrap_err();
        assert!(
            matches!(&err, Error::Io { path, .. } if path == &old.png),
            "{err:?}"
        );
        for (i, p) in old.all().iter().enumerate() {
            if i != 2 {
                assert_eq!(fs::read(p).unwrap(), before[i], "{} changed", p.display());
            }
        }
        assert_eq!(dir_entries(dir.path()).len(), 5, "no temporary left behind");
    }

    #[test]
    fn writing_over_a_map_replaces_every_file_by_rename() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let (raster, state) = sample();
        let files = write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
        // A reader holding the old file keeps seeing the old content: the new file is a
        // new inode renamed over the name, never the old one truncated and rewritten.
        let held = fs::File::open(&files.npy).unwrap();
        let old_npy = fs::read(&files.npy).unwrap();

        let mut bigger = raster.clone();
        bigger.width = 6;
        bigger.cells = vec![-100; 18];
        let mut s2 = state_for(&bigger, 0.1, Fusion::Max, "cfg:2");
        s2.scans_inserted = 10;
        s2.beams.hits = 11;
        write_map(&prefix, &bigger, &s2, &Classify::default()).unwrap();

        let (r, s) = read_map(&prefix).unwrap();
        assert_eq!((r, s), (bigger, s2));
        let mut still = Vec::new();
        io::Read::read_to_end(&mut &held, &mut still).unwrap();
        assert_eq!(still, old_npy);
        assert_eq!(dir_entries(dir.path()).len(), 5, "no temporary left behind");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = fs::metadata(&files.pgm).unwrap().permissions().mode();
            assert_ne!(mode & 0o044, 0, "readable beyond the owner (mode {mode:o})");
        }
    }

    #[test]
    fn resolution_survives_json_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let (raster, mut state) = sample();
        // Typed values, and computed ones of 17 significant digits. Without its
        // `float_roundtrip` feature (enabled in Cargo.toml) serde_json reads the last two
        // one ulp off.
        for res in [
            0.05,
            0.025,
            1.0 / 3.0,
            0.1 + 0.2,
            0.404_301_338_356_336_75,
            0.217_961_810_867_327_58,
        ] {
            let by_serde: f64 =
                serde_json::from_str(&serde_json::to_string(&res).unwrap()).unwrap();
            if by_serde != res {
                println!("serde_json alone reads {res} as {by_serde}");
            }
            state.resolution = res;
            write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
            let (_, s) = read_map(&prefix).unwrap();
            assert_eq!(s.resolution.to_bits(), res.to_bits(), "{res}");
        }
    }

    fn resume_message(prefix: &Path) -> (PathBuf, String) {
        match read_map(prefix).unwrap_err() {
            Error::Resume { path, message } => (path, message),
            other => panic!("expected Resume, got {other:?}"),
        }
    }

    #[test]
    fn read_map_rejects_missing_and_corrupt_state() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let files = paths(&prefix);
        match read_map(&prefix).unwrap_err() {
            Error::Io { path, source } => {
                assert_eq!(path, files.state);
                assert_eq!(source.kind(), io::ErrorKind::NotFound);
            }
            other => panic!("expected Io, got {other:?}"),
        }

        let (raster, state) = sample();
        write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
        let good = fs::read_to_string(&files.state).unwrap();

        fs::write(&files.state, &good[..good.len() / 2]).unwrap();
        let (path, msg) = resume_message(&prefix);
        assert_eq!(path, files.state);
        assert!(msg.contains("not a valid JSON"), "{msg}");

        fs::write(&files.state, good.replace("conegrid-map", "other-map")).unwrap();
        assert!(resume_message(&prefix).1.contains("not a conegrid map"));

        fs::write(
            &files.state,
            good.replace("\"version\": 1", "\"version\": 2"),
        )
        .unwrap();
        assert!(resume_message(&prefix).1.contains("version Some(2)"));

        let bits = format!("\"tile_bits\": {}", TILE_BITS + 1);
        fs::write(
            &files.state,
            good.replace(&format!("\"tile_bits\": {TILE_BITS}"), &bits),
        )
        .unwrap();
        assert!(resume_message(&prefix).1.contains("-bit tiles"));

        let bits = format!("\"logodds_frac_bits\": {}", LOGODDS_FRAC_BITS + 4);
        let good_bits = format!("\"logodds_frac_bits\": {LOGODDS_FRAC_BITS}");
        fs::write(&files.state, good.replace(&good_bits, &bits)).unwrap();
        assert!(resume_message(&prefix).1.contains("fraction bits"));

        fs::write(&files.state, good.replace("\"fusion\"", "\"fuzion\"")).unwrap();
        assert!(resume_message(&prefix).1.contains("invalid map state"));

        fs::write(&files.state, &good).unwrap();
        assert!(read_map(&prefix).is_ok());
    }

    #[test]
    fn read_map_rejects_a_wrong_npy() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let files = paths(&prefix);
        let (raster, state) = sample();
        write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
        let good = fs::read(&files.npy).unwrap();

        let write_other = |dtype: &str, shape: &[u64], order: npyz::Order, n: usize| {
            let mut buf = Vec::new();
            let mut w = npyz::WriteOptions::<f32>::new()
                .dtype(npyz::DType::Plain(dtype.parse().unwrap()))
                .shape(shape)
                .order(order)
                .writer(&mut buf)
                .begin_nd()
                .unwrap();
            w.extend((0..n).map(|i| i as f32)).unwrap();
            w.finish().unwrap();
            fs::write(&files.npy, buf).unwrap();
        };

        write_other("<f4", &[3, 5], npyz::Order::C, 15);
        let (path, msg) = resume_message(&prefix);
        assert_eq!(path, files.npy);
        assert!(msg.contains("'<f4'") && msg.contains("int32"), "{msg}");

        write_other(">f4", &[3, 5], npyz::Order::C, 15);
        assert!(resume_message(&prefix).1.contains("'>f4'"));

        // The right dtype but transposed, flat or Fortran-ordered.
        let int32 = |shape: &[u64], order: npyz::Order| {
            let mut buf = Vec::new();
            let mut w = npyz::WriteOptions::<i32>::new()
                .dtype(npy_dtype())
                .shape(shape)
                .order(order)
                .writer(&mut buf)
                .begin_nd()
                .unwrap();
            w.extend(raster.cells.iter().copied()).unwrap();
            w.finish().unwrap();
            fs::write(&files.npy, buf).unwrap();
        };
        int32(&[5, 3], npyz::Order::C);
        let msg = resume_message(&prefix).1;
        assert!(
            msg.contains("shape (5, 3)") && msg.contains("(3, 5)"),
            "{msg}"
        );
        int32(&[15], npyz::Order::C);
        assert!(resume_message(&prefix).1.contains("shape (15,)"));
        int32(&[3, 5], npyz::Order::Fortran);
        assert!(resume_message(&prefix).1.contains("Fortran"));

        fs::write(&files.npy, &good[..good.len() - 4]).unwrap();
        assert!(resume_message(&prefix).1.contains("bytes of cells"));
        let mut long = good.clone();
        long.extend_from_slice(&[0; 4]);
        fs::write(&files.npy, long).unwrap();
        assert!(resume_message(&prefix).1.contains("bytes of cells"));

        fs::write(&files.npy, b"P5\n5 3\n255\n").unwrap();
        assert!(resume_message(&prefix).1.contains("not a NumPy"));

        fs::remove_file(&files.npy).unwrap();
        match read_map(&prefix).unwrap_err() {
            Error::Io { path, .. } => assert_eq!(path, files.npy),
            other => panic!("expected Io, got {other:?}"),
        }

        fs::write(&files.npy, &good).unwrap();
        assert_eq!(read_map(&prefix).unwrap().0, raster);
    }

    #[test]
    fn npy_header_sizes_are_checked_before_npyz_trusts_them() {
        // Both found by tests/it/fuzz.rs: a shape whose product overflows made npyz panic, and
        // a version-3 header length of 662 MB made it allocate that much for a 174-byte file.
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let files = paths(&prefix);
        let (raster, state) = sample();
        write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
        let good = fs::read(&files.npy).unwrap();
        let text = String::from_utf8_lossy(&good).into_owned();
        let shape = "(3, 5, )";
        assert!(text.contains(shape), "{text}");
        let big = "(128, 9223372036854775807)";
        let mut overflow = good.clone();
        let at = text.find(shape).unwrap();
        overflow.splice(at..at + shape.len(), big.bytes());
        fs::write(&files.npy, &overflow).unwrap();
        let (path, msg) = resume_message(&prefix);
        assert_eq!(path, files.npy);
        assert!(msg.contains("is not a number of cells"), "{msg}");

        let mut long_header = good[..8].to_vec();
        long_header[6] = 3;
        long_header.extend_from_slice(&[0x76, 0x00, 0x7b, 0x27]);
        long_header.extend_from_slice(&good[10..170]);
        fs::write(&files.npy, &long_header).unwrap();
        let (_, msg) = resume_message(&prefix);
        assert!(
            msg.contains("the .npy header says it is 662372470 bytes long"),
            "{msg}"
        );
    }

    #[test]
    fn fuzzy_cells_must_be_two_memberships() {
        let m = OccupancyModel::default().quantize().unwrap();
        let fuzzy = Fusion::Fuzzy(crate::fuzzy::FuzzyQuant {
            empty: 4915,
            occupied: 4915,
        });
        let one = crate::fuzzy::MEMBERSHIP_ONE;
        let good = [
            UNKNOWN,
            0,
            crate::fuzzy::pack(one, one),
            crate::fuzzy::pack(3, 7),
        ];
        assert!(check_cells(Path::new("m.npy"), &good, 2, &m, fuzzy).is_ok());
        for bad in [
            -1,
            1 << 30,
            crate::fuzzy::pack(one + 1, 0),
            crate::fuzzy::pack(0, one + 1),
        ] {
            let e = check_cells(Path::new("m.npy"), &[0, bad], 2, &m, fuzzy).unwrap_err();
            assert!(e.to_string().contains("not two fuzzy memberships"), "{e}");
        }
        assert!(check_model(Path::new("s.json"), &m, fuzzy).is_ok());
        let zero = Fusion::Fuzzy(crate::fuzzy::FuzzyQuant {
            empty: 0,
            occupied: 1,
        });
        assert!(check_model(Path::new("s.json"), &m, zero).is_err());
    }

    #[test]
    fn read_map_rejects_cells_outside_the_clamps() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let files = paths(&prefix);
        let mut raster = Raster {
            origin_cell: (0, 0),
            width: 3,
            height: 2,
            cells: vec![UNKNOWN, 0, 100, -100, UNKNOWN, 0],
        };
        let state = state_for(&raster, 0.05, Fusion::Max, "cfg");
        let m = state.model;
        for (bad, ok) in [
            (i32::MAX, true),
            (m.clamp_max + 1, true),
            (m.clamp_min - 1, true),
            (i32::MIN + 1, true),
            (m.clamp_max, false),
            (m.clamp_min, false),
        ] {
            raster.cells[4] = bad;
            write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
            if ok {
                let (path, msg) = resume_message(&prefix);
                assert_eq!(path, files.npy);
                assert!(
                    msg.contains(&format!("cell [1, 1] (row, column) is {bad}")),
                    "{msg}"
                );
                assert!(msg.contains("outside the model's clamps"), "{msg}");
            } else {
                assert_eq!(read_map(&prefix).unwrap().0, raster);
            }
        }
    }

    #[test]
    fn read_map_rejects_an_impossible_model_or_extent() {
        let dir = tempfile::tempdir().unwrap();
        let prefix = dir.path().join("m");
        let files = paths(&prefix);
        let raster = Raster {
            origin_cell: (0, 0),
            width: 2,
            height: 1,
            cells: vec![0, UNKNOWN],
        };
        let state = state_for(&raster, 0.05, Fusion::Max, "cfg");
        write_map(&prefix, &raster, &state, &Classify::default()).unwrap();
        let good: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(&files.state).unwrap()).unwrap();
        let with = |pointer: &str, value: serde_json::Value| {
            let mut v = good.clone();
            *v.pointer_mut(pointer).unwrap() = value;
            fs::write(&files.state, serde_json::to_string(&v).unwrap()).unwrap();
            resume_message(&prefix)
        };
        for (pointer, value, expect) in [
            ("/model/hit", serde_json::json!(0), "field `model.hit`"),
            ("/model/miss", serde_json::json!(5), "field `model.miss`"),
            (
                "/model/prior",
                serde_json::json!(i32::MAX),
                "field `model.prior`",
            ),
            (
                "/model/clamp_max",
                serde_json::json!(-99999),
                "field `model.prior`",
            ),
            (
                "/model/clamp_min",
                serde_json::json!(i32::MIN),
                "field `model.clamp_min`",
            ),
            ("/origin_cell/0", serde_json::json!(i32::MAX), "2 x 1 cells"),
        ] {
            let (path, msg) = with(pointer, value);
            assert_eq!(path, files.state, "{pointer}");
            assert!(msg.contains(expect), "{pointer}: {msg}");
        }
        // Sizes whose byte count overflows are an error, not an overflow.
        let (_, msg) = with("/width", serde_json::json!(usize::MAX / 2));
        assert!(msg.contains("which no written map has"), "{msg}");
    }
}
