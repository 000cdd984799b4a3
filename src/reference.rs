//! The plain serial reference: one scan at a time, an ordered map of fused evidence per
//! scan, an ordered map of cells. It shares only the beam rasterization
//! (`cpu::mark`) and the filter step ([`QuantModel::apply`]) with the fast paths,
//! so tests can hold the rayon and GPU backends to it bit for bit.

use crate::cloud::{Cloud, CloudModel, PointStats};
use crate::cpu::mark::mark_beam;
use crate::fixed::UNKNOWN;
use crate::model::{Fusion, QuantModel};
use crate::quantize::{BeamStats, QuantBeam, Quantizer, RasterTables};
use crate::scan::Scan;
use crate::{Mapper, MapperConfig};
use std::collections::BTreeMap;

/// The evidence one cell collected in a scan: strongest occupied, strongest free (Bayes),
/// total, and the largest free level (fuzzy).
type Fused = (Option<i32>, Option<i32>, i64, i32);

/// Cells of a map built by the reference, keyed by cell coordinates.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ReferenceMap {
    /// Log-odds of every observed cell.
    pub cells: BTreeMap<(i32, i32), i32>,
    /// Fused updates applied (each cell once per scan that marked it).
    pub cell_updates: u64,
}

impl ReferenceMap {
    /// Inserts one scan.
    pub(crate) fn insert_scan(
        &mut self,
        beams: &[QuantBeam],
        tables: &RasterTables,
        model: &QuantModel,
        fusion: Fusion,
    ) {
        // Per cell: (strongest occupied, strongest free) for max and carve, the total for sum.
        let mut fused: BTreeMap<(i32, i32), Fused> = BTreeMap::new();
        for b in beams {
            mark_beam(b, tables, &mut |x, y, occupied, evidence| {
                let e = fused.entry((x, y)).or_insert((None, None, 0, 0));
                if occupied {
                    e.0 = Some(e.0.map_or(evidence, |v: i32| v.max(evidence)));
                } else {
                    e.1 = Some(e.1.map_or(evidence, |v: i32| v.min(evidence)));
                    e.3 = e.3.max(evidence);
                }
                e.2 += evidence as i64;
            });
        }
        for (cell, (occ, free, sum, free_level)) in fused {
            let delta = match fusion {
                Fusion::Max => occ.or(free).expect("a fused cell has evidence"),
                Fusion::Carve => free.or(occ).expect("a fused cell has evidence"),
                Fusion::Sum => sum as i32,
                // The largest level per set (fuzzy evidence is a non-negative level).
                Fusion::Fuzzy(_) => {
                    crate::fuzzy::fuzzy_key(false, free_level)
                        | crate::fuzzy::fuzzy_key(true, occ.unwrap_or(0))
                }
            };
            let old = self.cells.get(&cell).copied().unwrap_or(UNKNOWN);
            self.cells.insert(cell, fusion.update(model, old, delta));
            self.cell_updates += 1;
        }
    }

    /// The map `config`'s mapper would make of `scans`, made by the reference: each scan
    /// quantized by the host step every backend shares, then inserted, one at a time,
    /// with the reference's own fusion and apply. `Mapper::insert` must give the same
    /// cells on every backend.
    pub fn build(config: &MapperConfig, scans: &[Scan]) -> crate::Result<ReferenceMap> {
        let quantizer = Mapper::new_quantizer(config)?;
        ReferenceMap::build_quantized(&quantizer, scans, config.engine_fusion()?)
    }

    /// [`ReferenceMap::build`] for 3-D clouds: every point projected by `config.cloud`
    /// into its own 2-D ray, quantized, and the cloud inserted as one scan.
    pub fn build_clouds(config: &MapperConfig, clouds: &[Cloud]) -> crate::Result<ReferenceMap> {
        let quantizer = Mapper::new_quantizer(config)?;
        ReferenceMap::build_clouds_quantized(
            &quantizer,
            &config.cloud,
            clouds,
            config.engine_fusion()?,
        )
    }

    /// Maps `scans` one by one: quantized by `quantizer` (the same host step as every
    /// backend), then inserted with the reference's own fusion and apply.
    pub(crate) fn build_quantized(
        quantizer: &Quantizer,
        scans: &[Scan],
        fusion: Fusion,
    ) -> crate::Result<ReferenceMap> {
        let mut r = ReferenceMap::default();
        let mut beams = Vec::new();
        for s in scans {
            beams.clear();
            quantizer.quantize_scan(s, &mut beams, &mut BeamStats::default())?;
            r.insert_scan(&beams, quantizer.tables(), quantizer.model(), fusion);
        }
        Ok(r)
    }

    /// Maps `clouds` one by one: every point projected by `model` into its own 2-D ray and
    /// quantized by `quantizer` (the host step every backend shares), then inserted as
    /// one scan with the reference's own fusion and apply.
    pub(crate) fn build_clouds_quantized(
        quantizer: &Quantizer,
        model: &CloudModel,
        clouds: &[Cloud],
        fusion: Fusion,
    ) -> crate::Result<ReferenceMap> {
        let mut r = ReferenceMap::default();
        let (mut beams, mut segments) = (Vec::new(), Vec::new());
        for c in clouds {
            beams.clear();
            quantizer.quantize_cloud(
                c,
                model,
                &mut segments,
                &mut beams,
                &mut BeamStats::default(),
                &mut PointStats::default(),
            )?;
            r.insert_scan(&beams, quantizer.tables(), quantizer.model(), fusion);
        }
        Ok(r)
    }

    /// The observed cells in the canonical sorted form of
    /// [`crate::map::TileMap::observed_cells`].
    pub fn observed_cells(&self) -> Vec<((i32, i32), i32)> {
        self.cells.iter().map(|(&k, &v)| (k, v)).collect()
    }
}
