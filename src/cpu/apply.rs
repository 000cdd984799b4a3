//! CPU twin of `shaders/apply.wgsl`: the clamped log-odds update of the cells a scan
//! marked, one fused update per cell.

use crate::model::QuantModel;

/// Applies one scan's updates to one tile's cells.
#[inline]
pub fn apply_tile(cells: &mut [i32], indices: &[u16], evidence: &[i32], model: &QuantModel) {
    for (&i, &e) in indices.iter().zip(evidence) {
        let c = &mut cells[i as usize];
        *c = model.apply(*c, e);
    }
}
