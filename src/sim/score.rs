//! Map accuracy against ground truth.
//!
//! Both maps are map_server maps on the same cell lattice (same resolution, origins a
//! whole number of cells apart); they are overlaid by cell index. Classes follow nav2's
//! `map_io`, as `shared/tools/mapcmp.py` does. Distances are Chebyshev, in cells: a map
//! cell "matches" a truth cell within `tolerance` when both indices differ by at most
//! `tolerance`.
//!
//! The **evaluation area** is what the sensors could see: the known cells of the *seen*
//! truth that `simulate --truth-out PREFIX` writes as `PREFIX.seen.yaml` (the truth with
//! every cell no ideal sensor of that geometry could have observed from the path set
//! unknown; see [`crate::sim::truth`]). Without a seen map, the truth's own known cells
//! are the area. Then:
//!
//! - **precision**: of the map's occupied cells where the full truth is known, the share
//!   within `tolerance` of a truth-occupied cell. Judged against the full truth, not
//!   only the seen area, so phantom obstacles behind walls (multipath) count against the
//!   map, and a correct wall cell is never a false positive.
//! - **recall**: of the truth-occupied cells of the evaluation area, the share within
//!   `tolerance` of a map-occupied cell.
//! - **F1**: their harmonic mean.
//! - **free accuracy**: of the truth-free cells of the evaluation area farther than
//!   `tolerance` from any truth-occupied cell (the band next to walls is ambiguous by
//!   the tolerance's own definition) that the map knows, the share it calls free.
//! - **coverage**: of those same free cells, the share the map knows at all.

use crate::cell::CellClass;
use crate::io::map_server::{read_map, ClassGrid};
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Scores of one map against the truth.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Score {
    /// Share of judged map-occupied cells within tolerance of a truth wall.
    pub precision: f64,
    /// Share of truth-occupied cells within tolerance of a map-occupied cell.
    pub recall: f64,
    /// Harmonic mean of precision and recall.
    pub f1: f64,
    /// Share of the known truth-free cells (away from walls) that the map calls free.
    pub free_accuracy: f64,
    /// Share of the truth-free cells (away from walls) that the map knows at all.
    pub coverage: f64,
    /// Map-occupied cells judged (truth known there).
    pub map_occupied: u64,
    /// Of those, within tolerance of a truth wall.
    pub map_occupied_correct: u64,
    /// Map-occupied cells outside the truth's known area (not judged).
    pub map_occupied_unjudged: u64,
    /// Truth-occupied cells in the evaluation area.
    pub truth_occupied: u64,
    /// Of those, within tolerance of a map-occupied cell.
    pub truth_occupied_found: u64,
    /// Truth-free cells (away from walls) in the evaluation area.
    pub truth_free: u64,
    /// Of those, cells the map knows.
    pub truth_free_known: u64,
    /// Of those known, cells the map calls free.
    pub truth_free_correct: u64,
    /// How many cells apart (in each index) still count as a match.
    pub tolerance: u32,
    /// Where the evaluation area came from.
    pub area: String,
}

/// A class grid placed on the common lattice: cell `(i, j)` absolute.
struct Placed<'g> {
    g: &'g ClassGrid,
    i0: i64,
    j0: i64,
}

impl Placed<'_> {
    fn get(&self, i: i64, j: i64) -> CellClass {
        let (x, y) = (i - self.i0, j - self.j0);
        if x < 0 || y < 0 || x >= self.g.width as i64 || y >= self.g.height as i64 {
            CellClass::Unknown
        } else {
            self.g.get(x as usize, y as usize)
        }
    }
}

fn place<'g>(g: &'g ClassGrid, path: &Path, res: f64) -> Result<Placed<'g>> {
    if ((g.resolution - res) / res).abs() > 1e-6 {
        return Err(Error::Input {
            path: path.to_path_buf(),
            message: format!("resolution {} differs from the other map's {res}; score maps of the same resolution (simulate at the resolution of the map)", g.resolution),
        });
    }
    let (i0, j0) = g.origin_cell().ok_or_else(|| Error::Input {
        path: path.to_path_buf(),
        message: format!(
            "origin ({}, {}) is not a whole number of {res} m cells from (0, 0); the maps do not share a lattice",
            g.origin.0, g.origin.1
        ),
    })?;
    Ok(Placed { g, i0, j0 })
}

/// `mask` dilated by a (2t+1)² square, separably.
fn dilate(mask: &[bool], w: usize, h: usize, t: usize) -> Vec<bool> {
    if t == 0 {
        return mask.to_vec();
    }
    let mut rows = vec![false; w * h];
    for y in 0..h {
        // Running count of set cells in the window, so each pass is O(w).
        let row = &mask[y * w..(y + 1) * w];
        let mut count = row[..t.min(w)].iter().filter(|&&b| b).count();
        for x in 0..w {
            if x + t < w {
                count += row[x + t] as usize;
            }
            if x > t {
                count -= row[x - t - 1] as usize;
            }
            rows[y * w + x] = count > 0;
        }
    }
    let mut out = vec![false; w * h];
    for x in 0..w {
        let mut count = 0usize;
        for y in 0..(t.min(h)) {
            count += rows[y * w + x] as usize;
        }
        for y in 0..h {
            if y + t < h {
                count += rows[(y + t) * w + x] as usize;
            }
            if y > t {
                count -= rows[(y - t - 1) * w + x] as usize;
            }
            out[y * w + x] = count > 0;
        }
    }
    out
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

/// `PREFIX.seen.yaml` for a truth `PREFIX.yaml`, if that file exists.
pub fn seen_sidecar(truth_yaml: &Path) -> Option<PathBuf> {
    let s = truth_yaml.to_str()?;
    let prefix = s.strip_suffix(".yaml")?;
    let p = PathBuf::from(format!("{prefix}.seen.yaml"));
    p.is_file().then_some(p)
}

/// Scores `map_yaml` against `truth_yaml`, using the seen map next to the truth if there
/// is one (see the module docs).
pub fn score(map_yaml: &Path, truth_yaml: &Path, tolerance_cells: u32) -> Result<Score> {
    let seen = seen_sidecar(truth_yaml);
    score_with(map_yaml, truth_yaml, seen.as_deref(), tolerance_cells)
}

/// Like [`score`], with the evaluation area from `seen_yaml` (or the truth's known cells).
pub fn score_with(
    map_yaml: &Path,
    truth_yaml: &Path,
    seen_yaml: Option<&Path>,
    tolerance_cells: u32,
) -> Result<Score> {
    let map = read_map(map_yaml)?;
    let truth = read_map(truth_yaml)?;
    let seen = seen_yaml.map(read_map).transpose()?;
    let area = match seen_yaml {
        Some(p) => format!("seen cells of {}", p.display()),
        None => format!("known cells of {}", truth_yaml.display()),
    };
    score_placed(
        (&map, map_yaml),
        (&truth, truth_yaml),
        seen.as_ref().zip(seen_yaml),
        tolerance_cells,
        area,
    )
}

/// Like [`score_with`] for grids in memory (a map classified with
/// [`classes_of_raster`], a truth from [`crate::sim::truth3d::rasterize_band`]).
pub fn score_grids(
    map: &ClassGrid,
    truth: &ClassGrid,
    seen: Option<&ClassGrid>,
    tolerance_cells: u32,
) -> Result<Score> {
    let area = match seen {
        Some(_) => "seen cells of the seen grid".to_string(),
        None => "known cells of the truth".to_string(),
    };
    score_placed(
        (map, Path::new("<map>")),
        (truth, Path::new("<truth>")),
        seen.map(|g| (g, Path::new("<seen>"))),
        tolerance_cells,
        area,
    )
}

/// A map's raster as classes on the same lattice (row 0 at the lowest y), as the map's
/// PGM would be read back: what [`score_grids`] takes.
pub fn classes_of_raster(
    raster: &crate::map::Raster,
    resolution: f64,
    classify: &crate::cell::Classify,
) -> ClassGrid {
    let (w, h) = (raster.width, raster.height);
    let mut g = ClassGrid::new(
        resolution,
        (
            f64::from(raster.origin_cell.0) * resolution,
            f64::from(raster.origin_cell.1) * resolution,
        ),
        w,
        h,
        CellClass::Unknown,
    );
    for row in 0..h {
        for x in 0..w {
            // Raster row 0 is the top (largest y).
            g.cells[(h - 1 - row) * w + x] = classify.class(raster.cells[row * w + x]);
        }
    }
    g
}

/// The scores of `map` against `truth` over `seen`'s known cells (or the truth's), each
/// grid with the path its errors name.
fn score_placed(
    (map, map_yaml): (&ClassGrid, &Path),
    (truth, truth_yaml): (&ClassGrid, &Path),
    seen: Option<(&ClassGrid, &Path)>,
    tolerance_cells: u32,
    area: String,
) -> Result<Score> {
    let res = truth.resolution;
    let m = place(map, map_yaml, res)?;
    let t = place(truth, truth_yaml, res)?;
    let s = match seen {
        Some((g, p)) => Some(place(g, p, res)?),
        None => None,
    };
    // The common window: the truth's extent grown by the tolerance and the map's extent.
    let tol = tolerance_cells as i64;
    let i0 = t.i0.min(m.i0) - tol;
    let j0 = t.j0.min(m.j0) - tol;
    let i1 = (t.i0 + truth.width as i64).max(m.i0 + map.width as i64) + tol;
    let j1 = (t.j0 + truth.height as i64).max(m.j0 + map.height as i64) + tol;
    let (w, h) = ((i1 - i0) as usize, (j1 - j0) as usize);
    let mut t_occ = vec![false; w * h];
    let mut m_occ = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let (i, j) = (i0 + x as i64, j0 + y as i64);
            t_occ[y * w + x] = t.get(i, j) == CellClass::Occupied;
            m_occ[y * w + x] = m.get(i, j) == CellClass::Occupied;
        }
    }
    let t_near = dilate(&t_occ, w, h, tolerance_cells as usize);
    let m_near = dilate(&m_occ, w, h, tolerance_cells as usize);
    let mut sc = Score {
        precision: 0.0,
        recall: 0.0,
        f1: 0.0,
        free_accuracy: 0.0,
        coverage: 0.0,
        map_occupied: 0,
        map_occupied_correct: 0,
        map_occupied_unjudged: 0,
        truth_occupied: 0,
        truth_occupied_found: 0,
        truth_free: 0,
        truth_free_known: 0,
        truth_free_correct: 0,
        tolerance: tolerance_cells,
        area,
    };
    for y in 0..h {
        for x in 0..w {
            let k = y * w + x;
            let (i, j) = (i0 + x as i64, j0 + y as i64);
            let tc = t.get(i, j);
            let mc = m.get(i, j);
            if m_occ[k] {
                if tc == CellClass::Unknown {
                    sc.map_occupied_unjudged += 1;
                } else {
                    sc.map_occupied += 1;
                    sc.map_occupied_correct += t_near[k] as u64;
                }
            }
            let area = match &s {
                Some(s) => s.get(i, j),
                None => tc,
            };
            match area {
                CellClass::Occupied if tc == CellClass::Occupied => {
                    sc.truth_occupied += 1;
                    sc.truth_occupied_found += m_near[k] as u64;
                }
                CellClass::Free if tc == CellClass::Free && !t_near[k] => {
                    sc.truth_free += 1;
                    if mc != CellClass::Unknown {
                        sc.truth_free_known += 1;
                        sc.truth_free_correct += (mc == CellClass::Free) as u64;
                    }
                }
                _ => {}
            }
        }
    }
    sc.precision = ratio(sc.map_occupied_correct, sc.map_occupied);
    sc.recall = ratio(sc.truth_occupied_found, sc.truth_occupied);
    sc.f1 = if sc.precision + sc.recall > 0.0 {
        2.0 * sc.precision * sc.recall / (sc.precision + sc.recall)
    } else {
        0.0
    };
    sc.free_accuracy = ratio(sc.truth_free_correct, sc.truth_free_known);
    sc.coverage = ratio(sc.truth_free_known, sc.truth_free);
    Ok(sc)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dilation_is_a_chebyshev_square() {
        let (w, h) = (7, 5);
        let mut m = vec![false; w * h];
        m[2 * w + 3] = true;
        let d = dilate(&m, w, h, 1);
        for y in 0..h {
            for x in 0..w {
                let want = (x as i64 - 3).abs() <= 1 && (y as i64 - 2).abs() <= 1;
                assert_eq!(d[y * w + x], want, "{x},{y}");
            }
        }
        assert_eq!(dilate(&m, w, h, 0), m);
        // A set cell at the edge.
        let mut e = vec![false; w * h];
        e[0] = true;
        let d = dilate(&e, w, h, 2);
        assert!(d[2 * w + 2] && !d[3 * w] && !d[3]);
    }
}
