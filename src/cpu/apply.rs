//! The CPU path's clamped log-odds update of the cells a scan marked, one fused update
//! per cell ([`QuantModel::apply`]; the GPU's is `marked_value` in `shaders/fuse.wgsl`).

use crate::model::QuantModel;

/// Applies one scan's updates to one tile's cells; returns whether any cell's value
/// changed.
#[inline]
pub fn apply_tile(
    cells: &mut [i32],
    indices: &[u16],
    evidence: &[i32],
    model: &QuantModel,
) -> bool {
    let mut changed = false;
    for (&i, &e) in indices.iter().zip(evidence) {
        let c = &mut cells[i as usize];
        let new = model.apply(*c, e);
        changed |= new != *c;
        *c = new;
    }
    changed
}
