//! Ground truth for the 3-D lidar: the height band of a [`World3d`] on conegrid's cell
//! lattice ([`rasterize_band`]), the part of it the lidar's in-band rays could see from the
//! path ([`observe_band`]), and the 2-D world the robot plans its wander in
//! ([`drive_world`]). The grids are the same [`ClassGrid`]s as the 2-D truth's
//! ([`crate::sim::truth`]), written the same way, so `conegrid score` reads them unchanged.
//!
//! **Cells** are conegrid's (see [`crate::sim::truth`]): cell `i` holds the coordinates
//! whose value rounded to 1/256 of a cell falls in it, the square from boundary `i` to
//! `i + 1` at `(k·256 − ½)·res/256`.
//!
//! **Truth.** Over each cell stands a prism: the band `[min, max]` measured from the
//! **lowest floor under the cell**. The cell is occupied when any solid part of the world
//! meets its prism, free otherwise:
//!
//! - a solid whose footprint meets the (closed) cell square and whose heights overlap the
//!   prism's;
//! - the floor itself, where it rises within the cell to the band's bottom or above (a
//!   step, a platform's edge, a ramp's side; the ramp's own surface rises a few millimetres
//!   over a cell and is not an obstacle);
//! - the ceiling, where it comes down to the band's top.
//!
//! Heights relative to the floor under the cell are what a ground-following band measures,
//! so a ramp is free and a box on the platform is judged from the platform.
//!
//! **What the lidar could see** (the evaluation area of [`crate::sim::score`](mod@crate::sim::score)):
//! from every sensor pose an ideal, noise-free lidar of the same rings casts rays at every
//! ring's elevation round a continuum of azimuths (a step whose arc at the farthest in-band
//! distance, the lesser of the max range and the world's diagonal, is at most one cell, and
//! never coarser than the lidar's own columns): the rings are the sensor's geometry, the
//! column spacing its sampling, which the robot's motion fills in. A ray whose return lies
//! in the band (its height above the lowest floor under the cell it falls in) sees the cell
//! it ends in, and the cells under its 2-D projection from the sensor are seen as free, as
//! the mapper clears them. Rays that end on the floor, the ceiling, or above or below the
//! band see nothing: the mapper ignores them.

use super::geom::Vec2;
use super::lidar3d::Lidar3d;
use super::truth::{cell_of, lattice_over, Lattice, Seen};
use super::world::{GridWorld, World};
use super::world3d::World3d;
use crate::cell::CellClass;
use crate::cloud::HeightBand;
use crate::io::map_server::ClassGrid;
use crate::transform::Transform3;
use crate::Result;
use rayon::prelude::*;

/// The closed square of conegrid's cell `(i, j)` at `resolution`.
pub fn cell_square(i: i64, j: i64, resolution: f64) -> (Vec2, Vec2) {
    let b = |k: i64| (k as f64 * 256.0 - 0.5) * resolution / 256.0;
    (Vec2::new(b(i), b(j)), Vec2::new(b(i + 1), b(j + 1)))
}

/// The lowest floor height under every cell of `grid` (row-major, as its cells).
pub fn floor_under(world: &World3d, grid: &ClassGrid) -> Vec<f64> {
    let lat = Lattice::of(grid);
    let res = grid.resolution;
    let mut out = vec![0.0; grid.cells.len()];
    out.par_chunks_mut(lat.w as usize)
        .enumerate()
        .for_each(|(y, row)| {
            for (x, v) in row.iter_mut().enumerate() {
                let (lo, hi) = cell_square(lat.i0 + x as i64, lat.j0 + y as i64, res);
                *v = world.floor.range_over(lo, hi).0;
            }
        });
    out
}

/// The band's truth over the world's extent at `resolution` (see the module docs).
pub fn rasterize_band(world: &World3d, band: HeightBand, resolution: f64) -> Result<ClassGrid> {
    let mut g = lattice_over(&world.name, world.extent(), resolution, CellClass::Free)?;
    let lat = Lattice::of(&g);
    let res = resolution;
    // The floor and the ceiling, cell by cell; each cell's prism bottom for the solids.
    let w = lat.w as usize;
    let mut bottom = vec![0.0; g.cells.len()];
    g.cells
        .par_chunks_mut(w)
        .zip(bottom.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (cells, bottoms))| {
            for x in 0..w {
                let (lo, hi) = cell_square(lat.i0 + x as i64, lat.j0 + y as i64, res);
                let (f_lo, f_hi) = world.floor.range_over(lo, hi);
                bottoms[x] = f_lo;
                let floor_in_band = f_hi >= f_lo + band.min;
                let ceiling_in_band = world.ceiling.is_some_and(|c| c <= f_lo + band.max);
                if floor_in_band || ceiling_in_band {
                    cells[x] = CellClass::Occupied;
                }
            }
        });
    for s in &world.solids {
        let b = s.bounds();
        for j in lat.clip(1, cell_of(b.min.y, res), cell_of(b.max.y, res)) {
            for i in lat.clip(0, cell_of(b.min.x, res), cell_of(b.max.x, res)) {
                let Some(k) = lat.index(i, j) else { continue };
                if g.cells[k] == CellClass::Occupied {
                    continue;
                }
                let (lo, hi) = cell_square(i, j, res);
                let (z0, z1) = (bottom[k] + band.min, bottom[k] + band.max);
                if s.z[0] <= z1 && s.z[1] >= z0 && s.footprint_meets(lo, hi) {
                    g.cells[k] = CellClass::Occupied;
                }
            }
        }
    }
    Ok(g)
}

/// The most azimuths per ring and pose [`observe_band`] casts.
pub const MAX_AZIMUTHS: usize = 100_000;

/// The truth restricted to what an ideal copy of `lidar` could see in the band from the
/// sensor poses `poses` (world ← sensor; see the module docs): seen cells keep their
/// truth class, the rest are unknown.
pub fn observe_band(
    world: &World3d,
    lidar: &Lidar3d,
    poses: &[Transform3],
    band: HeightBand,
    truth: &ClassGrid,
) -> ClassGrid {
    let res = truth.resolution;
    let floor = floor_under(world, truth);
    let ext = world.extent();
    let reach = lidar.max_range.min((ext.max - ext.min).norm());
    let azimuths = ((std::f64::consts::TAU * reach / res).ceil() as usize)
        .max(lidar.columns)
        .min(MAX_AZIMUTHS);
    // Trigonometric tables, not one direction per ray: azimuths × rings can be 10^8.
    let turn: Vec<(f64, f64)> = (0..azimuths)
        .map(|a| {
            let (s, c) = (a as f64 / azimuths as f64 * std::f64::consts::TAU).sin_cos();
            (c, s)
        })
        .collect();
    let rings: Vec<(f64, f64)> = lidar
        .elevations
        .iter()
        .map(|e| {
            let (s, c) = e.sin_cos();
            (c, s)
        })
        .collect();
    let seen = poses
        .par_iter()
        .fold(
            || Seen::over(truth),
            |mut seen, pose| {
                let o = pose.translation;
                let o2 = Vec2::new(o[0], o[1]);
                let caster = world.caster(o);
                for (&(ca, sa), &(ce, se)) in
                    turn.iter().flat_map(|a| rings.iter().map(move |r| (a, r)))
                {
                    let local = [ce * ca, ce * sa, se];
                    let d = pose.rotate(local);
                    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    let d = [d[0] / n, d[1] / n, d[2] / n];
                    let Some(h) = caster.cast(d, lidar.max_range) else {
                        continue;
                    };
                    if h.dist < lidar.min_range {
                        continue;
                    }
                    let (i, j) = (cell_of(h.point[0], res), cell_of(h.point[1], res));
                    let under = match seen.lat.index(i, j) {
                        Some(k) => floor[k],
                        None => {
                            let (lo, hi) = cell_square(i, j, res);
                            world.floor.range_over(lo, hi).0
                        }
                    };
                    let height = h.point[2] - under;
                    if height >= band.min && height <= band.max {
                        seen.walk(o2, Vec2::new(h.point[0], h.point[1]), res);
                        seen.end(i, j);
                    }
                }
                seen
            },
        )
        .reduce(
            || Seen::over(truth),
            |mut a, b| {
                for (x, y) in a.swept.iter_mut().zip(&b.swept) {
                    *x |= *y;
                }
                for (x, y) in a.ended.iter_mut().zip(&b.ended) {
                    *x |= *y;
                }
                a
            },
        );
    seen.restrict(truth)
}

/// Heights above the local floor that the robot keeps its wander's clearance from:
/// anything from a kerb up to its own top.
pub const DRIVE_BAND: HeightBand = HeightBand {
    min: 0.05,
    max: 2.0,
};

/// The 2-D world the robot plans in: the truth of [`DRIVE_BAND`] at `resolution` as an
/// image world ([`GridWorld`]), so that a wander's clearance is kept from walls, tables,
/// shelves, low boxes and the edges of steps, and not from a ramp's surface.
pub fn drive_world(world: &World3d, resolution: f64) -> Result<World> {
    let g = rasterize_band(world, DRIVE_BAND, resolution)?;
    Ok(World::Grid(GridWorld::from_grid(g, &world.name)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_squares_hold_the_cells_of_their_points() {
        let res = 0.1;
        for &(i, j) in &[(0i64, 0i64), (7, -3), (-12, 40)] {
            let (lo, hi) = cell_square(i, j, res);
            let inside = Vec2::new(lo.x + 1e-9, hi.y - 1e-9);
            assert_eq!((cell_of(inside.x, res), cell_of(inside.y, res)), (i, j));
            assert_eq!(cell_of(hi.x + 1e-9, res), i + 1);
        }
    }
}
