//! The TurtleBot 4 bag of the shared datasets against its reference map: reading the
//! map_server reference, dilating it, the rigid fit of a map's occupied cells onto it.
//! Shared by the bag tests (`turtlebot_bag`) and `examples/turtlebot_diagnose.rs`.
#![allow(dead_code)]

use conegrid::fixed::UNKNOWN;
use conegrid::io::bag::{self, BagOptions, ScanStamp};
use conegrid::mapfile::{self, Classify};
use conegrid::{BackendChoice, Mapper, MapperConfig};
use std::path::{Path, PathBuf};

pub fn dataset() -> PathBuf {
    // ../shared beside the repository, as CI lays it out.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/datasets/turtlebot4-olin-mac-ros2bag");
    assert!(
        dir.join("macfirst_floor_take_2/metadata.yaml").is_file(),
        "shared/datasets/turtlebot4-olin-mac-ros2bag absent"
    );
    dir
}

/// A map_server map: occupied pixels, and the geometry from its YAML.
pub struct Reference {
    pub width: usize,
    pub height: usize,
    pub occupied: Vec<bool>,
    pub resolution: f64,
    pub origin: (f64, f64),
}

#[derive(serde::Deserialize)]
pub struct MapYaml {
    pub image: String,
    pub resolution: f64,
    pub origin: Vec<f64>,
}

/// Reads a binary PGM (P5, 8 bit); header comments are allowed.
pub fn read_pgm(path: &Path) -> (usize, usize, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    let mut fields = Vec::new();
    let mut i = 0;
    while fields.len() < 4 {
        while bytes[i].is_ascii_whitespace() {
            i += 1;
        }
        if bytes[i] == b'#' {
            while bytes[i] != b'\n' {
                i += 1;
            }
            continue;
        }
        let start = i;
        while !bytes[i].is_ascii_whitespace() {
            i += 1;
        }
        fields.push(String::from_utf8(bytes[start..i].to_vec()).unwrap());
    }
    assert_eq!(fields[0], "P5");
    assert_eq!(fields[3], "255");
    let (w, h): (usize, usize) = (fields[1].parse().unwrap(), fields[2].parse().unwrap());
    let data = bytes[i + 1..].to_vec();
    assert_eq!(data.len(), w * h);
    (w, h, data)
}

pub fn read_reference(yaml: &Path) -> Reference {
    let m: MapYaml = serde_norway::from_str(&std::fs::read_to_string(yaml).unwrap()).unwrap();
    let (width, height, pixels) = read_pgm(&yaml.parent().unwrap().join(&m.image));
    Reference {
        width,
        height,
        occupied: pixels.iter().map(|&p| p == 0).collect(),
        resolution: m.resolution,
        origin: (m.origin[0], m.origin[1]),
    }
}

impl Reference {
    /// Whether an occupied reference pixel lies within `radius` pixels of the point.
    pub fn occupied_near(&self, x: f64, y: f64, radius: i64) -> bool {
        let col = ((x - self.origin.0) / self.resolution).floor() as i64;
        // Row 0 of the image is the top: the largest y.
        let row = self.height as i64 - 1 - ((y - self.origin.1) / self.resolution).floor() as i64;
        for dr in -radius..=radius {
            for dc in -radius..=radius {
                if dr * dr + dc * dc > radius * radius {
                    continue;
                }
                let (r, c) = (row + dr, col + dc);
                if r >= 0
                    && c >= 0
                    && (r as usize) < self.height
                    && (c as usize) < self.width
                    && self.occupied[r as usize * self.width + c as usize]
                {
                    return true;
                }
            }
        }
        false
    }
}

/// The occupied cells of a map of the bag at its odometry poses, and where its files
/// went.
pub fn map_bag(data: &bag::BagData, name: &str) -> (Vec<(f64, f64)>, mapfile::WrittenFiles) {
    let mut mapper = mapper_for(data);
    mapper.insert(&data.scans).unwrap();
    occupied_cells(&mut mapper, name)
}

/// The options that say how this bag's lidar is timed: the RPLIDAR driver stamps the
/// *end* of a sweep (the scans arrive 2.5 ms after their stamps, a sweep takes
/// `scan_time` 0.1345 s), and the lidar turns clockwise while the driver publishes the
/// beams counter-clockwise with a positive `time_increment` (1.87e-4 s): the beam index
/// runs against time. `map --scan-stamp end --deskew --time-increment -1.87e-4`.
pub fn rplidar_timing(o: &mut BagOptions) {
    o.scan_stamp = ScanStamp::End;
    o.deskew = true;
    o.time_increment = Some(-1.87e-4);
}

/// The reference's occupied pixels grown by 2 pixels, for the metric and the fit.
pub struct Dilated<'a> {
    pub reference: &'a Reference,
    pub near: Vec<bool>,
}

impl<'a> Dilated<'a> {
    pub fn new(reference: &'a Reference) -> Dilated<'a> {
        let near = (0..reference.width * reference.height)
            .map(|k| {
                let (c, r) = ((k % reference.width) as f64, (k / reference.width) as f64);
                let x = reference.origin.0 + (c + 0.5) * reference.resolution;
                let y = reference.origin.1
                    + (reference.height as f64 - 1.0 - r + 0.5) * reference.resolution;
                reference.occupied_near(x, y, 2)
            })
            .collect();
        Dilated { reference, near }
    }

    /// The reference pixel of a point, as (column, row); row 0 is the top.
    pub fn pixel(&self, x: f64, y: f64) -> (i64, i64) {
        let r = self.reference;
        let col = ((x - r.origin.0) / r.resolution).floor() as i64;
        let row = r.height as i64 - 1 - ((y - r.origin.1) / r.resolution).floor() as i64;
        (col, row)
    }

    pub fn at(&self, (col, row): (i64, i64)) -> bool {
        let r = self.reference;
        col >= 0
            && row >= 0
            && (col as usize) < r.width
            && (row as usize) < r.height
            && self.near[row as usize * r.width + col as usize]
    }
}

/// How a map's occupied cells line up with the reference.
#[derive(Debug)]
pub struct Alignment {
    /// Occupied cells.
    pub cells: usize,
    /// The fraction within 2 cells of an occupied reference cell, as the map is.
    pub as_is: f64,
    /// The same after the best rigid fit of the map to the reference: the fraction, and
    /// the fit's turn (degrees) about `pivot` and shift (m).
    pub fit: f64,
    pub turn_deg: f64,
    pub shift: (f64, f64),
}

/// The metric, as is and after a rigid fit: the map turned about `pivot` by -3°..3° in
/// 0.25° steps and shifted by -0.3..0.3 m in x and y in steps of one reference pixel
/// (3 cm), every combination tried; the best is the one with the most cells within 2
/// cells, ties to the smallest turn, then the smallest shift, then the first in turn,
/// y, x order. (The reference is not in the bag's `odom` frame: the first scan, the
/// robot standing, lies 12 cm off it.)
pub fn alignment(occupied: &[(f64, f64)], dilated: &Dilated, pivot: (f64, f64)) -> Alignment {
    let as_is = occupied
        .iter()
        .filter(|&&(x, y)| dilated.at(dilated.pixel(x, y)))
        .count();
    let mut best = (0usize, 0i64, 0i64, 0i64);
    let key = |&(n, t, ix, iy): &(usize, i64, i64, i64)| {
        (std::cmp::Reverse(n), t.abs(), ix * ix + iy * iy)
    };
    for t in -12..=12i64 {
        let (s, c) = (t as f64 * 0.25).to_radians().sin_cos();
        let pixels: Vec<(i64, i64)> = occupied
            .iter()
            .map(|&(x, y)| {
                let (dx, dy) = (x - pivot.0, y - pivot.1);
                dilated.pixel(pivot.0 + c * dx - s * dy, pivot.1 + s * dx + c * dy)
            })
            .collect();
        for iy in -10..=10i64 {
            for ix in -10..=10i64 {
                // Rows grow downwards: a shift of +iy pixels in y is -iy rows.
                let n = pixels
                    .iter()
                    .filter(|&&(col, row)| dilated.at((col + ix, row - iy)))
                    .count();
                let candidate = (n, t, ix, iy);
                if key(&candidate) < key(&best) {
                    best = candidate;
                }
            }
        }
    }
    let res = dilated.reference.resolution;
    let all = occupied.len().max(1) as f64;
    Alignment {
        cells: occupied.len(),
        as_is: as_is as f64 / all,
        fit: best.0 as f64 / all,
        turn_deg: best.1 as f64 * 0.25,
        shift: (best.2 as f64 * res, best.3 as f64 * res),
    }
}

/// The occupied cells' centres of a mapper's map, and its files, written where a person
/// can look at them: conegrid-PID-NAME.{png,pgm,yaml,npy} in the temporary folder.
pub fn occupied_cells(mapper: &mut Mapper, name: &str) -> (Vec<(f64, f64)>, mapfile::WrittenFiles) {
    let res = mapper.config().resolution;
    let map = mapper.map().unwrap();
    let occupied = map
        .observed_cells()
        .iter()
        .filter(|(_, v)| *v != UNKNOWN && *v >= 0)
        .map(|((cx, cy), _)| ((*cx as f64 + 0.5) * res, (*cy as f64 + 0.5) * res))
        .collect();
    let raster = map.to_raster();
    let state = mapper.state(&raster);
    let out = std::env::temp_dir().join(format!("conegrid-{}-{name}", std::process::id()));
    let files = mapfile::write_map(&out, &raster, &state, &Classify::default()).unwrap();
    (occupied, files)
}

/// A mapper at the reference's 3 cm for the bag's robot.
pub fn mapper_for(data: &bag::BagData) -> Mapper {
    let mut config = MapperConfig::new(data.robot.clone());
    config.backend = BackendChoice::Cpu;
    config.resolution = 0.03;
    Mapper::new(config).unwrap()
}
