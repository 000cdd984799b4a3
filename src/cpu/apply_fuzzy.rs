//! The CPU path's fuzzy-filter update of the cells a scan marked ([`crate::fuzzy`]), one
//! fused mark per cell ([`FuzzyQuant::apply`]; the GPU's is `fuzzy_apply` in
//! `shaders/common.wgsl`).

use crate::fuzzy::FuzzyQuant;

/// Applies one scan's fuzzy marks to one tile's cells; returns whether any cell's value
/// changed.
#[inline]
pub fn apply_fuzzy_tile(
    cells: &mut [i32],
    indices: &[u16],
    marks: &[i32],
    model: &FuzzyQuant,
) -> bool {
    let mut changed = false;
    for (&i, &m) in indices.iter().zip(marks) {
        let c = &mut cells[i as usize];
        let new = model.apply(*c, m);
        changed |= new != *c;
        *c = new;
    }
    changed
}
