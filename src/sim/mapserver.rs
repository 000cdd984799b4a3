//! ROS map_server / nav2 maps: reading a map's YAML and image into three classes
//! (free, occupied, unknown) and writing a class grid back as a trinary PGM + YAML.
//!
//! The YAML reader understands the flat subset map_server files use: one `key: value` per
//! line, `#` comments, plain or quoted strings, numbers and one-line `[a, b, c]` lists.
//! Unknown keys are ignored, as map_server ignores them. Pixels are classified the way
//! nav2's `map_io` does: `p = (255 − v) / 255` (or `v / 255` with `negate: 1`), occupied
//! when `p > occupied_thresh`, free when `p < free_thresh`, unknown in between. Colour
//! images are averaged to grey; in `mode: scale` a pixel that is not fully opaque is
//! unknown; in `mode: raw` the pixel value is the occupancy in percent (0–100, anything
//! above is unknown) and is compared with the thresholds as `v / 100`.

use crate::mapfile::CellClass;
use crate::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// How map_server turns pixel values into occupancy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapMode {
    Trinary,
    Scale,
    Raw,
}

/// The fields of a map_server YAML file that matter here.
#[derive(Clone, Debug, PartialEq)]
pub struct MapYaml {
    /// The image, resolved against the YAML file's directory.
    pub image: PathBuf,
    /// Metres per pixel.
    pub resolution: f64,
    /// Pose of the lower-left pixel's lower-left corner: x, y, yaw.
    pub origin: [f64; 3],
    pub negate: bool,
    pub occupied_thresh: f64,
    pub free_thresh: f64,
    pub mode: MapMode,
}

/// A map as a grid of classes. Row 0 is the **lowest** y (unlike the image, whose first
/// row is the top); cell `(i, j)` covers `[origin.x + i·res, origin.x + (i+1)·res)` ×
/// `[origin.y + j·res, ...)`.
#[derive(Clone, Debug, PartialEq)]
pub struct ClassGrid {
    pub resolution: f64,
    /// Lower-left corner of cell (0, 0), metres.
    pub origin: (f64, f64),
    pub width: usize,
    pub height: usize,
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

    pub fn get(&self, i: usize, j: usize) -> CellClass {
        self.cells[j * self.width + i]
    }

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

    /// Number of cells of each class: (free, occupied, unknown).
    pub fn counts(&self) -> (usize, usize, usize) {
        let mut n = (0, 0, 0);
        for c in &self.cells {
            match c {
                CellClass::Free => n.0 += 1,
                CellClass::Occupied => n.1 += 1,
                CellClass::Unknown => n.2 += 1,
            }
        }
        n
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
pub fn read_map_yaml(path: &Path) -> Result<MapYaml> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_map_yaml(path, &text)
}

/// Parses the text of a map_server YAML file; `path` names it in errors and anchors the
/// image path.
pub fn parse_map_yaml(path: &Path, text: &str) -> Result<MapYaml> {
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
            if body.len() < n {
                return Err(input(
                    path,
                    format!("PGM pixel data is short: {} of {n} bytes", body.len()),
                ));
            }
            body[..n].iter().map(|&v| scale(v as usize)).collect()
        }
        "P2" => {
            let text = String::from_utf8_lossy(&data[i..]);
            let values: Vec<&str> = text.split_ascii_whitespace().take(n).collect();
            if values.len() < n {
                return Err(input(
                    path,
                    format!("PGM pixel data is short: {} of {n} values", values.len()),
                ));
            }
            values
                .iter()
                .map(|v| parse(v, "pixel").map(scale))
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
pub fn read_map(yaml_path: &Path) -> Result<ClassGrid> {
    let meta = read_map_yaml(yaml_path)?;
    read_map_with(yaml_path, &meta)
}

/// Reads the image of an already parsed map_server YAML.
pub fn read_map_with(yaml_path: &Path, meta: &MapYaml) -> Result<ClassGrid> {
    if meta.origin[2] != 0.0 {
        return Err(input(
            yaml_path,
            format!(
                "field `origin`: a rotated map (yaw {}) is not supported",
                meta.origin[2]
            ),
        ));
    }
    let data = std::fs::read(&meta.image).map_err(|e| Error::io(&meta.image, e))?;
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

/// PGM values of a trinary map, as conegrid's own maps use them.
fn pgm_value(c: CellClass) -> u8 {
    match c {
        CellClass::Occupied => crate::mapfile::PGM_OCCUPIED,
        CellClass::Free => crate::mapfile::PGM_FREE,
        CellClass::Unknown => crate::mapfile::PGM_UNKNOWN,
    }
}

/// An f64 that YAML reads back as the same float (with `.0` for integers).
fn yaml_float(v: f64) -> String {
    let s = v.to_string();
    if s.contains('.') || s.contains('e') || s.contains("inf") || s.contains("NaN") {
        s
    } else {
        s + ".0"
    }
}

/// Appends `ext` to the whole prefix (`out/truth.5cm` → `out/truth.5cm.pgm`).
pub fn with_ext(prefix: &Path, ext: &str) -> PathBuf {
    let mut s = prefix.as_os_str().to_os_string();
    s.push(ext);
    PathBuf::from(s)
}

/// Writes `bytes` to `target` through a temporary file in the same directory, renamed into
/// place when complete, so a failure never leaves a partial file.
pub fn write_atomic(target: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".conegrid-sim.")
        .suffix(".tmp")
        .tempfile_in(&dir)
        .map_err(|e| Error::io(&dir, e))?;
    tmp.write_all(bytes).map_err(|e| Error::io(target, e))?;
    tmp.as_file().sync_all().map_err(|e| Error::io(target, e))?;
    tmp.persist(target)
        .map_err(|e| Error::io(target, e.error))?;
    Ok(())
}

/// Writes `PREFIX.pgm` + `PREFIX.yaml` (trinary, conegrid's thresholds). Both are staged
/// in memory and each renamed into place whole.
pub fn write_trinary(prefix: &Path, grid: &ClassGrid) -> Result<(PathBuf, PathBuf)> {
    let pgm = with_ext(prefix, ".pgm");
    let yaml = with_ext(prefix, ".yaml");
    if grid.width == 0 || grid.height == 0 {
        return Err(input(prefix, "the map is empty"));
    }
    let mut bytes = format!("P5\n{} {}\n255\n", grid.width, grid.height).into_bytes();
    for j in (0..grid.height).rev() {
        bytes.extend(
            grid.cells[j * grid.width..(j + 1) * grid.width]
                .iter()
                .map(|&c| pgm_value(c)),
        );
    }
    let name = pgm
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| input(prefix, "the file name must be valid UTF-8"))?;
    let quoted = if name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || "._-+".contains(c))
    {
        name.to_string()
    } else {
        format!("{name:?}")
    };
    let text = format!(
        "image: {quoted}\nmode: trinary\nresolution: {}\norigin: [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        yaml_float(grid.resolution),
        yaml_float(grid.origin.0),
        yaml_float(grid.origin.1),
    );
    write_atomic(&pgm, &bytes)?;
    write_atomic(&yaml, text.as_bytes())?;
    Ok((pgm, yaml))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaml_subset_and_errors() {
        let p = Path::new("/maps/m.yaml");
        let m = parse_map_yaml(
            p,
            "image: \"a b.pgm\" # comment\nresolution: 0.05\norigin: [-1.5, 2, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nextra: whatever\n",
        )
        .unwrap();
        assert_eq!(m.image, PathBuf::from("/maps/a b.pgm"));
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
    }
}
