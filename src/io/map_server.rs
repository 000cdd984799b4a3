//! ROS map_server / nav2 maps (a YAML file naming a PGM or PNG image): the one place that
//! reads and writes them.
//!
//! **Writing.** conegrid writes trinary maps: a binary PGM whose pixels are
//! [`PGM_OCCUPIED`], [`PGM_FREE`] or [`PGM_UNKNOWN`], top row first, and a YAML file with
//! map_saver's thresholds, which put those three values in the occupied, free and unknown
//! bands. Floats are written so that they read back as the same `f64`, the image name is
//! quoted only when a plain YAML scalar would change its meaning, and the same cells always
//! give the same bytes. [`crate::mapfile`] writes these two files as part of a map's five;
//! [`write_trinary`] writes them for a [`ClassGrid`] (the simulator's truth maps). Both go
//! through [`crate::io::output`]: staged, then renamed into place.
//!
//! **Reading** ([`read_map`]) turns any map_server map into a [`ClassGrid`]. The YAML reader
//! understands the flat subset map_server files use: one `key: value` per line, `#`
//! comments, plain or quoted strings, numbers and one-line `[a, b, c]` lists. Unknown keys
//! are ignored, as map_server ignores them. Pixels are classified the way nav2's `map_io`
//! does: `p = (255 − v) / 255` (or `v / 255` with `negate: 1`), occupied when
//! `p > occupied_thresh`, free when `p < free_thresh`, unknown in between. Colour images
//! are averaged to grey; in `mode: scale` a pixel that is not fully opaque is unknown; in
//! `mode: raw` the pixel value is the occupancy in percent (0–100, anything above is
//! unknown) and is compared with the thresholds as `v / 100`.

use super::output::{self, with_suffix};
use crate::cell::CellClass;
use crate::{Error, Result};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// PGM value of an occupied cell (map_server: p = (255 - v) / 255 = 1.0).
pub const PGM_OCCUPIED: u8 = 0;
/// PGM value of a free cell (p = 0.004, below `free_thresh`).
pub const PGM_FREE: u8 = 254;
/// PGM value of an unknown cell (p = 0.196, between the two thresholds), as `map_saver`
/// writes it.
pub const PGM_UNKNOWN: u8 = 205;

/// How map_server turns pixel values into occupancy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum MapMode {
    /// Pixels are occupied, free or unknown by the thresholds (map_server's default).
    Trinary,
    /// Like trinary, but a pixel that is not fully opaque is unknown.
    Scale,
    /// The pixel value is the occupancy in percent; above 100 is unknown.
    Raw,
}

/// The fields of a map_server YAML file that matter here.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct MapYaml {
    /// The image, resolved against the YAML file's directory.
    pub image: PathBuf,
    /// Metres per pixel.
    pub resolution: f64,
    /// Pose of the lower-left pixel's lower-left corner: x, y, yaw.
    pub origin: [f64; 3],
    /// Whether dark pixels are free rather than occupied.
    pub negate: bool,
    /// A pixel is occupied when its occupancy is above this.
    pub occupied_thresh: f64,
    /// A pixel is free when its occupancy is below this.
    pub free_thresh: f64,
    /// How pixel values become occupancy.
    pub mode: MapMode,
}

/// A map as a grid of classes. Row 0 is the **lowest** y (unlike the image, whose first
/// row is the top); cell `(i, j)` covers `[origin.x + i·res, origin.x + (i+1)·res)` ×
/// `[origin.y + j·res, ...)`.
#[derive(Clone, Debug, PartialEq)]
pub struct ClassGrid {
    /// Metres per cell.
    pub resolution: f64,
    /// Lower-left corner of cell (0, 0), metres.
    pub origin: (f64, f64),
    /// Cells per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Row-major, row 0 at the lowest y; `width × height` classes.
    pub cells: Vec<CellClass>,
}

impl ClassGrid {
    /// A grid of `width × height` cells, all `fill`.
    pub fn new(
        resolution: f64,
        origin: (f64, f64),
        width: usize,
        height: usize,
        fill: CellClass,
    ) -> Self {
        ClassGrid {
            resolution,
            origin,
            width,
            height,
            cells: vec![fill; width * height],
        }
    }

    /// The class of cell `(i, j)` (column, row from the bottom).
    pub fn get(&self, i: usize, j: usize) -> CellClass {
        self.cells[j * self.width + i]
    }

    /// Sets the class of cell `(i, j)` (column, row from the bottom).
    pub fn set(&mut self, i: usize, j: usize, c: CellClass) {
        self.cells[j * self.width + i] = c;
    }

    /// The cell of the lower-left corner in whole cells of this resolution, if the origin
    /// lies on the cell lattice (to a thousandth of a cell).
    pub fn origin_cell(&self) -> Option<(i64, i64)> {
        let fx = self.origin.0 / self.resolution;
        let fy = self.origin.1 / self.resolution;
        let (rx, ry) = (fx.round(), fy.round());
        ((fx - rx).abs() < 1e-3 && (fy - ry).abs() < 1e-3).then_some((rx as i64, ry as i64))
    }
}

fn input(path: &Path, message: impl Into<String>) -> Error {
    Error::Input {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Strips a `#` comment that is not inside quotes.
fn strip_comment(line: &str) -> &str {
    let mut quote = None;
    for (i, ch) in line.char_indices() {
        match (quote, ch) {
            (None, '"' | '\'') => quote = Some(ch),
            (Some(q), c) if c == q => quote = None,
            (None, '#') => return &line[..i],
            _ => {}
        }
    }
    line
}

fn unquote(v: &str) -> &str {
    let v = v.trim();
    if v.len() >= 2
        && ((v.starts_with('"') && v.ends_with('"')) || (v.starts_with('\'') && v.ends_with('\'')))
    {
        &v[1..v.len() - 1]
    } else {
        v
    }
}

/// Reads a map_server YAML file. Errors name the file and the field.
pub(crate) fn read_map_yaml(path: &Path) -> Result<MapYaml> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_map_yaml(path, &text)
}

/// Parses the text of a map_server YAML file; `path` names it in errors and anchors the
/// image path.
pub(crate) fn parse_map_yaml(path: &Path, text: &str) -> Result<MapYaml> {
    let mut fields: Vec<(String, String, usize)> = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = strip_comment(raw).trim_end();
        if line.trim().is_empty() || line.trim() == "---" {
            continue;
        }
        let Some((k, v)) = line.split_once(':') else {
            return Err(input(
                path,
                format!(
                    "line {}: expected `key: value`, got {:?}",
                    n + 1,
                    line.trim()
                ),
            ));
        };
        fields.push((k.trim().to_string(), v.trim().to_string(), n + 1));
    }
    let get = |key: &str| fields.iter().find(|f| f.0 == key);
    let need = |key: &str| {
        get(key).ok_or_else(|| input(path, format!("missing field `{key}` (a map_server map needs image, resolution, origin, occupied_thresh and free_thresh)")))
    };
    let number = |key: &str, f: &(String, String, usize)| -> Result<f64> {
        let v = unquote(&f.1);
        v.parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| {
                input(
                    path,
                    format!("line {}: field `{key}`: {v:?} is not a finite number", f.2),
                )
            })
    };
    let image_field = need("image")?;
    let image_name = unquote(&image_field.1);
    if image_name.is_empty() {
        return Err(input(
            path,
            format!("line {}: field `image` is empty", image_field.2),
        ));
    }
    let dir = path.parent().unwrap_or(Path::new(""));
    let image = dir.join(image_name);

    let resolution = number("resolution", need("resolution")?)?;
    if resolution <= 0.0 {
        return Err(input(
            path,
            format!("field `resolution`: {resolution} is not > 0"),
        ));
    }
    let origin_field = need("origin")?;
    let o = origin_field.1.trim();
    let inner = o
        .strip_prefix('[')
        .and_then(|s| s.strip_suffix(']'))
        .ok_or_else(|| {
            input(
                path,
                format!(
                    "line {}: field `origin`: expected [x, y, yaw], got {o:?}",
                    origin_field.2
                ),
            )
        })?;
    let parts: Vec<&str> = inner.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(input(
            path,
            format!(
                "line {}: field `origin`: expected 3 numbers [x, y, yaw], got {}",
                origin_field.2,
                parts.len()
            ),
        ));
    }
    let mut origin = [0.0; 3];
    for (slot, p) in origin.iter_mut().zip(&parts) {
        *slot = p
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| {
                input(
                    path,
                    format!(
                        "line {}: field `origin`: {p:?} is not a finite number",
                        origin_field.2
                    ),
                )
            })?;
    }
    let occupied_thresh = number("occupied_thresh", need("occupied_thresh")?)?;
    let free_thresh = number("free_thresh", need("free_thresh")?)?;
    if !(0.0..=1.0).contains(&occupied_thresh)
        || !(0.0..=1.0).contains(&free_thresh)
        || free_thresh > occupied_thresh
    {
        return Err(input(
            path,
            format!(
                "need 0 <= free_thresh ({free_thresh}) <= occupied_thresh ({occupied_thresh}) <= 1"
            ),
        ));
    }
    let negate = match get("negate") {
        None => false,
        Some(f) => match unquote(&f.1) {
            "0" | "false" => false,
            "1" | "true" => true,
            other => {
                return Err(input(
                    path,
                    format!("line {}: field `negate`: {other:?} is not 0 or 1", f.2),
                ))
            }
        },
    };
    let mode = match get("mode") {
        None => MapMode::Trinary,
        Some(f) => match unquote(&f.1) {
            "trinary" => MapMode::Trinary,
            "scale" => MapMode::Scale,
            "raw" => MapMode::Raw,
            other => {
                return Err(input(
                    path,
                    format!(
                        "line {}: field `mode`: {other:?} is not trinary, scale or raw",
                        f.2
                    ),
                ))
            }
        },
    };
    Ok(MapYaml {
        image,
        resolution,
        origin,
        negate,
        occupied_thresh,
        free_thresh,
        mode,
    })
}

/// Grey values (top row first) and, for images that have one, the alpha channel.
#[derive(Debug)]
struct Pixels {
    width: usize,
    height: usize,
    grey: Vec<u8>,
    alpha: Option<Vec<u8>>,
}

/// Reads a binary (P5) or ASCII (P2) PGM with a maximum value up to 255.
fn read_pgm(path: &Path, data: &[u8]) -> Result<Pixels> {
    let mut fields = Vec::new();
    let mut i = 0;
    while fields.len() < 4 {
        while i < data.len() && data[i].is_ascii_whitespace() {
            i += 1;
        }
        if i < data.len() && data[i] == b'#' {
            while i < data.len() && data[i] != b'\n' {
                i += 1;
            }
            continue;
        }
        let start = i;
        while i < data.len() && !data[i].is_ascii_whitespace() {
            i += 1;
        }
        if start == i {
            return Err(input(path, "truncated PGM header"));
        }
        fields.push(String::from_utf8_lossy(&data[start..i]).into_owned());
    }
    let magic = fields[0].as_str();
    let parse = |s: &str, what: &str| -> Result<usize> {
        s.parse::<usize>()
            .map_err(|_| input(path, format!("PGM header: {what} {s:?} is not a number")))
    };
    let width = parse(&fields[1], "width")?;
    let height = parse(&fields[2], "height")?;
    let maxval = parse(&fields[3], "maximum value")?;
    if maxval == 0 || maxval > 255 {
        return Err(input(
            path,
            format!("only 8-bit PGM is supported, the maximum value is {maxval}"),
        ));
    }
    let n = width
        .checked_mul(height)
        .filter(|&n| n > 0)
        .ok_or_else(|| {
            input(
                path,
                format!("PGM size {width} x {height} is empty or too large"),
            )
        })?;
    let scale = |v: usize| ((v * 255 + maxval / 2) / maxval).min(255) as u8;
    let grey = match magic {
        "P5" => {
            let body = data.get(i + 1..).unwrap_or_default();
            // Too much data is as wrong as too little: a header whose width or height was
            // cut would otherwise read as a smaller, sheared map.
            if body.len() != n {
                return Err(pixel_count_error(path, width, height, body.len(), "bytes"));
            }
            for (at, &v) in body.iter().enumerate() {
                check_pixel(path, at, v as usize, maxval)?;
            }
            body.iter().map(|&v| scale(v as usize)).collect()
        }
        "P2" => {
            let text = String::from_utf8_lossy(&data[i..]);
            // One more than needed, so that extra values are seen without collecting them all.
            let values: Vec<&str> = text.split_ascii_whitespace().take(n + 1).collect();
            if values.len() != n {
                let found = if values.len() > n {
                    text.split_ascii_whitespace().count()
                } else {
                    values.len()
                };
                return Err(pixel_count_error(path, width, height, found, "values"));
            }
            values
                .iter()
                .enumerate()
                .map(|(at, v)| {
                    let v = parse(v, "pixel")?;
                    check_pixel(path, at, v, maxval)?;
                    Ok(scale(v))
                })
                .collect::<Result<Vec<u8>>>()?
        }
        other => {
            return Err(input(
                path,
                format!("not a PGM (P5 or P2) file: magic {other:?}"),
            ))
        }
    };
    Ok(Pixels {
        width,
        height,
        grey,
        alpha: None,
    })
}

/// The error for pixel data that does not hold exactly `width` × `height` pixels.
fn pixel_count_error(path: &Path, width: usize, height: usize, found: usize, unit: &str) -> Error {
    let n = width * height;
    let how = if found < n { "short" } else { "too long" };
    input(
        path,
        format!(
            "PGM pixel data is {how}: {found} {unit} for a {width} x {height} image ({n} pixels)"
        ),
    )
}

/// A pixel above the header's maximum value is not one the header describes.
fn check_pixel(path: &Path, at: usize, value: usize, maxval: usize) -> Result<()> {
    if value > maxval {
        return Err(input(
            path,
            format!("PGM pixel {at} is {value}, above the maximum value {maxval}"),
        ));
    }
    Ok(())
}

fn read_png(path: &Path, data: &[u8]) -> Result<Pixels> {
    let img = image::load_from_memory_with_format(data, image::ImageFormat::Png)
        .map_err(|e| input(path, format!("not a readable PNG: {e}")))?;
    let rgba = img.to_rgba8();
    let (w, h) = (rgba.width() as usize, rgba.height() as usize);
    let has_alpha = img.color().has_alpha();
    let mut grey = Vec::with_capacity(w * h);
    let mut alpha = Vec::with_capacity(w * h);
    for p in rgba.pixels() {
        // nav2 averages the colour channels.
        grey.push(((p[0] as u32 + p[1] as u32 + p[2] as u32 + 1) / 3) as u8);
        alpha.push(p[3]);
    }
    Ok(Pixels {
        width: w,
        height: h,
        grey,
        alpha: has_alpha.then_some(alpha),
    })
}

/// Reads a map_server map (YAML + PGM or PNG image) into classes.
///
/// Errors: [`Error::Io`] when the YAML cannot be read; [`Error::Input`] naming the YAML and
/// its `image` field when the image cannot be read, and naming the file (and the line and
/// field, for the YAML) when either is malformed or the map is rotated.
pub fn read_map(yaml_path: &Path) -> Result<ClassGrid> {
    let meta = read_map_yaml(yaml_path)?;
    read_map_with(yaml_path, &meta)
}

/// Reads the image of an already parsed map_server YAML.
fn read_map_with(yaml_path: &Path, meta: &MapYaml) -> Result<ClassGrid> {
    if meta.origin[2] != 0.0 {
        return Err(input(
            yaml_path,
            format!(
                "field `origin`: a rotated map (yaw {}) is not supported",
                meta.origin[2]
            ),
        ));
    }
    // Named from the YAML: the image name came from there, and may be what is wrong.
    let data = std::fs::read(&meta.image).map_err(|e| {
        input(
            yaml_path,
            format!("field `image`: cannot read {}: {e}", meta.image.display()),
        )
    })?;
    let pixels = if data.starts_with(b"\x89PNG") {
        read_png(&meta.image, &data)?
    } else {
        read_pgm(&meta.image, &data)?
    };
    let mut grid = ClassGrid::new(
        meta.resolution,
        (meta.origin[0], meta.origin[1]),
        pixels.width,
        pixels.height,
        CellClass::Unknown,
    );
    for row in 0..pixels.height {
        let j = pixels.height - 1 - row;
        for i in 0..pixels.width {
            let k = row * pixels.width + i;
            let v = pixels.grey[k];
            let transparent = pixels.alpha.as_ref().is_some_and(|a| a[k] < 255);
            let p = match meta.mode {
                MapMode::Raw if v > 100 => continue,
                MapMode::Raw => v as f64 / 100.0,
                MapMode::Scale if transparent => continue,
                _ if meta.negate => v as f64 / 255.0,
                _ => (255.0 - v as f64) / 255.0,
            };
            let class = if p > meta.occupied_thresh {
                CellClass::Occupied
            } else if p < meta.free_thresh {
                CellClass::Free
            } else {
                CellClass::Unknown
            };
            grid.set(i, j, class);
        }
    }
    Ok(grid)
}

/// The trinary PGM value of a class.
pub fn pgm_value(class: CellClass) -> u8 {
    match class {
        CellClass::Occupied => PGM_OCCUPIED,
        CellClass::Free => PGM_FREE,
        CellClass::Unknown => PGM_UNKNOWN,
    }
}

/// The two files of a map_server map with this prefix: `PREFIX.pgm` and `PREFIX.yaml`.
pub fn paths(prefix: &Path) -> (PathBuf, PathBuf) {
    (with_suffix(prefix, ".pgm"), with_suffix(prefix, ".yaml"))
}

/// The name the YAML file uses for its image (the image sits next to it).
pub(crate) fn image_name(pgm: &Path) -> Result<String> {
    pgm.file_name()
        .and_then(|n| n.to_str())
        .map(str::to_string)
        .ok_or_else(|| {
            Error::Config(format!(
                "map {}: the file name must be valid UTF-8 to be named in the YAML file",
                pgm.display()
            ))
        })
}

/// Writes a binary trinary PGM of `width` × `height` pixels. `class_at(column, row)` is
/// the class of each pixel, row 0 being the image's top row (the largest y).
pub(crate) fn write_pgm(
    w: &mut dyn Write,
    width: usize,
    height: usize,
    mut class_at: impl FnMut(usize, usize) -> CellClass,
) -> io::Result<()> {
    write!(w, "P5\n{width} {height}\n255\n")?;
    let mut pixels = vec![0u8; width];
    for row in 0..height {
        for (column, px) in pixels.iter_mut().enumerate() {
            *px = pgm_value(class_at(column, row));
        }
        w.write_all(&pixels)?;
    }
    Ok(())
}

/// An f64 as YAML text that reads back as the same float: Rust's shortest round-trip
/// `Display` (never an exponent), with `.0` added to integers so every YAML reader sees a
/// float, not an int. Only finite values are written; callers check.
pub(crate) fn yaml_float(v: f64) -> String {
    let s = v.to_string();
    if s.contains('.') {
        s
    } else {
        s + ".0"
    }
}

/// A YAML scalar for a file name: plain when it can only read back as that string, double
/// quoted otherwise (spaces, `#`, `:` and the like change a plain scalar's meaning).
pub(crate) fn yaml_string(s: &str) -> String {
    let plain = s
        .chars()
        .next()
        .is_some_and(|c| c.is_ascii_alphanumeric() || c == '_')
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if plain {
        return s.to_string();
    }
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// Writes the map_server YAML of a trinary map. `origin` is the world position (metres) of
/// the lower-left corner of the lower-left pixel; the thresholds are map_saver's, which
/// put [`PGM_OCCUPIED`] / [`PGM_FREE`] / [`PGM_UNKNOWN`] in the occupied / free / unknown
/// bands.
pub(crate) fn write_yaml(
    w: &mut dyn Write,
    image_name: &str,
    resolution: f64,
    origin: (f64, f64),
) -> io::Result<()> {
    write!(
        w,
        "image: {}\nmode: trinary\nresolution: {}\norigin: [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        yaml_string(image_name),
        yaml_float(resolution),
        yaml_float(origin.0),
        yaml_float(origin.1)
    )
}

/// Writes `PREFIX.pgm` + `PREFIX.yaml` for a class grid, both staged before either is
/// renamed into place, and returns their paths.
///
/// Errors: [`Error::Config`] for a prefix that names a directory (`maps/`), a grid whose
/// resolution or origin is not a finite number (a positive one for the resolution), or a
/// file name that is not UTF-8; [`Error::Input`] for an empty grid; [`Error::Io`] naming
/// the file. On error no file is changed.
pub fn write_trinary(prefix: &Path, grid: &ClassGrid) -> Result<(PathBuf, PathBuf)> {
    let mut set = output::FileSet::new();
    let written = stage_trinary(&mut set, prefix, grid)?;
    set.commit()?;
    Ok(written)
}

/// [`write_trinary`]'s two files staged into `set`, to be renamed with the set's other
/// files (`simulate` writes its log and both truth maps as one set). Same checks and
/// errors; nothing is renamed yet.
pub fn stage_trinary(
    set: &mut output::FileSet,
    prefix: &Path,
    grid: &ClassGrid,
) -> Result<(PathBuf, PathBuf)> {
    output::check_prefix(prefix)?;
    if grid.width == 0 || grid.height == 0 {
        return Err(input(prefix, "the map is empty"));
    }
    if grid.cells.len() != grid.width * grid.height {
        return Err(Error::Config(format!(
            "the grid has {} cells, expected {} x {}",
            grid.cells.len(),
            grid.width,
            grid.height
        )));
    }
    let (ox, oy) = grid.origin;
    if !(grid.resolution.is_finite() && grid.resolution > 0.0 && ox.is_finite() && oy.is_finite()) {
        return Err(Error::Config(format!(
            "a map needs a positive resolution and a finite origin, got {} m at ({ox}, {oy})",
            grid.resolution
        )));
    }
    let (pgm, yaml) = paths(prefix);
    output::check_targets(&[&pgm, &yaml])?;
    let name = image_name(&pgm)?;
    // Image row 0 is the top, grid row 0 the bottom.
    let top = grid.height - 1;
    set.stage(&pgm, |w| {
        write_pgm(w, grid.width, grid.height, |i, row| grid.get(i, top - row))
    })?;
    set.stage(&yaml, |w| {
        write_yaml(w, &name, grid.resolution, grid.origin)
    })?;
    Ok((pgm, yaml))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaml_subset_and_errors() {
        let p = Path::new("maps/m.yaml");
        let m = parse_map_yaml(
            p,
            "image: \"a b.pgm\" # comment\nresolution: 0.05\norigin: [-1.5, 2, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nextra: whatever\n",
        )
        .unwrap();
        assert_eq!(m.image, PathBuf::from("maps/a b.pgm"));
        assert_eq!(m.origin, [-1.5, 2.0, 0.0]);
        assert_eq!(m.mode, MapMode::Trinary);
        let err = parse_map_yaml(
            p,
            "image: a.pgm\norigin: [0, 0, 0]\noccupied_thresh: 0.6\nfree_thresh: 0.2\n",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("missing field `resolution`"), "{err}");
        let err = parse_map_yaml(p, "image: a.pgm\nresolution: x\norigin: [0, 0, 0]\noccupied_thresh: 0.6\nfree_thresh: 0.2\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("line 2: field `resolution`"), "{err}");
    }

    #[test]
    fn trinary_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let mut g = ClassGrid::new(0.05, (-1.0, 0.5), 3, 2, CellClass::Free);
        g.set(0, 0, CellClass::Occupied);
        g.set(2, 1, CellClass::Unknown);
        let (_, yaml) = write_trinary(&dir.path().join("t"), &g).unwrap();
        let back = read_map(&yaml).unwrap();
        assert_eq!(back, g);
        assert_eq!(back.origin_cell(), Some((-20, 10)));
        assert_eq!(
            std::fs::read(dir.path().join("t.pgm")).unwrap(),
            b"P5\n3 2\n255\n\xfe\xfe\xcd\x00\xfe\xfe"
        );
        assert_eq!(
            std::fs::read_to_string(&yaml).unwrap(),
            "image: t.pgm\nmode: trinary\nresolution: 0.05\norigin: [-1.0, 0.5, 0.0]\n\
             negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
        );
    }

    #[test]
    fn pgm_pixel_data_must_match_the_header_exactly() {
        let p = Path::new("maps/m.pgm");
        let ok = read_pgm(p, b"P5\n3 2\n255\n\xfe\xfe\xcd\x00\xfe\xfe").unwrap();
        assert_eq!((ok.width, ok.height), (3, 2));
        // The same pixels under a header whose width was cut: too long, not a 2 x 2 map.
        let err = read_pgm(p, b"P5\n2 2\n255\n\xfe\xfe\xcd\x00\xfe\xfe")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("maps/m.pgm") && err.contains("too long"),
            "{err}"
        );
        assert!(err.contains("6 bytes for a 2 x 2 image"), "{err}");
        let err = read_pgm(p, b"P5\n3 2\n255\n\xfe\xfe")
            .unwrap_err()
            .to_string();
        assert!(err.contains("short: 2 bytes"), "{err}");
        let err = read_pgm(p, b"P2\n2 1\n255\n1 2 3\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("too long: 3 values"), "{err}");
        assert!(read_pgm(p, b"P2\n2 1\n255\n1 2\n").is_ok());
        let err = read_pgm(p, b"P2\n2 1\n100\n1 101\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("pixel 1 is 101, above the maximum value 100"),
            "{err}"
        );
        // A value that overflows when scaled is an error, not a panic.
        let err = read_pgm(p, b"P2\n1 1\n255\n18446744073709551615\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("above the maximum"), "{err}");
    }

    #[test]
    fn a_missing_image_is_named_with_the_yaml_that_names_it() {
        let dir = tempfile::tempdir().unwrap();
        let yaml = dir.path().join("m.yaml");
        std::fs::write(
            &yaml,
            "image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\noccupied_thresh: 0.65\nfree_thresh: 0.2\n",
        )
        .unwrap();
        let err = read_map(&yaml).unwrap_err().to_string();
        assert!(
            err.contains("m.yaml") && err.contains("field `image`") && err.contains("gone.pgm"),
            "{err}"
        );
    }

    #[test]
    fn yaml_scalars_read_back_as_written() {
        assert_eq!(yaml_float(1.0), "1.0");
        assert_eq!(yaml_float(-0.0), "-0.0");
        assert_eq!(yaml_float(1e-7), "0.0000001");
        assert_eq!(yaml_string("truth.seen.pgm"), "truth.seen.pgm");
        assert_eq!(yaml_string("my map #2.pgm"), "\"my map #2.pgm\"");
        assert_eq!(yaml_string("a\"b\\.pgm"), "\"a\\\"b\\\\.pgm\"");
        assert_eq!(yaml_string(".hidden.pgm"), "\".hidden.pgm\"");
        // Quoted names come back through the reader.
        let dir = tempfile::tempdir().unwrap();
        let g = ClassGrid::new(1.0, (0.0, 0.0), 1, 1, CellClass::Occupied);
        let (_, yaml) = write_trinary(&dir.path().join("my map #2"), &g).unwrap();
        assert_eq!(read_map(&yaml).unwrap(), g);
    }

    #[test]
    fn bad_grids_and_prefixes_write_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let empty = ClassGrid::new(0.05, (0.0, 0.0), 0, 3, CellClass::Free);
        assert!(write_trinary(&dir.path().join("e"), &empty).is_err());
        let mut nan = ClassGrid::new(0.05, (0.0, 0.0), 2, 2, CellClass::Free);
        nan.origin.0 = f64::NAN;
        assert!(write_trinary(&dir.path().join("n"), &nan).is_err());
        let ok = ClassGrid::new(0.05, (0.0, 0.0), 2, 2, CellClass::Free);
        let prefix = format!("{}/", dir.path().display());
        assert!(write_trinary(Path::new(&prefix), &ok).is_err());
        std::fs::create_dir(dir.path().join("d.yaml")).unwrap();
        assert!(write_trinary(&dir.path().join("d"), &ok).is_err());
        assert!(
            !dir.path().join("d.pgm").exists(),
            "nothing renamed before the check"
        );
    }
}
