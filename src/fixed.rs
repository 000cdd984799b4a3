//! Fixed-point scales shared by the host, the CPU path and the WGSL shaders.
//!
//! Everything that decides which cell receives which update is integer arithmetic in the
//! units defined here. The one place where floats are turned into these integers is
//! `crate::quantize`; after that, both backends only add, subtract, multiply, shift and
//! compare `i32`/`u32` values, so no compiler or GPU can round differently.

/// Log-odds are stored as `i32` in units of `1 / LOGODDS_ONE` (Q12): log-odds 1.0 is 4096.
///
/// Q12 keeps the per-scan `sum` fusion far from overflow (a beam's evidence is below
/// 2^14, so more than 10^5 beams could hit one cell in one scan) while one quantum,
/// 0.000244 in log-odds, is far below any sensor model's resolution.
pub const LOGODDS_FRAC_BITS: u32 = 12;
/// The fixed-point value of log-odds 1.0.
pub const LOGODDS_ONE: i32 = 1 << LOGODDS_FRAC_BITS;

/// A cell never observed holds this value. It is outside every clamp range, so it cannot
/// be confused with a log-odds value.
pub const UNKNOWN: i32 = i32::MIN;

/// Positions are in sub-cell units: one cell is `SUBCELL_ONE` units (Q8).
pub(crate) const SUBCELL_BITS: u32 = 8;
/// One cell in sub-cell units.
pub(crate) const SUBCELL_ONE: i32 = 1 << SUBCELL_BITS;

/// The longest beam, in cells. The integer ray walk compares products of a sub-cell
/// distance (< 2^8) and a beam extent (< 2^21 sub-cells); this bound keeps every product
/// and the walk's error term inside `i32` (|D| < 2^30).
pub(crate) const MAX_BEAM_CELLS: i32 = 1 << 13;

/// The largest cell coordinate a position may have (|x| in cells). Keeps sub-cell
/// coordinates, and their differences, inside `i32`.
pub(crate) const MAX_CELL_COORD: i32 = 1 << 22;

/// Evidence weights (angular weighting, neighbour spread) are Q8: 256 is weight 1.0.
pub(crate) const WEIGHT_ONE: i32 = 256;

/// Angles are binary angles: the full circle is 2^32, so differences wrap for free.
pub(crate) const ANGLE_FULL: f64 = 4_294_967_296.0;

/// Iterations of the integer CORDIC that gives a cell's bearing and range inside a cone.
pub(crate) const CORDIC_ITERATIONS: usize = 20;

/// `atan(2^-i)` in binary-angle units, rounded to nearest. The same literals are in
/// `shaders/common.wgsl`; a test checks that they agree with each other and with the
/// float formula.
pub(crate) const CORDIC_ATAN: [u32; CORDIC_ITERATIONS] = [
    536870912, 316933406, 167458907, 85004756, 42667331, 21354465, 10679838, 5340245, 2670163,
    1335087, 667544, 333772, 166886, 83443, 41722, 20861, 10430, 5215, 2608, 1304,
];

/// Left shift applied to a cone cell's offset before CORDIC, so the integer shifts of the
/// iterations keep enough precision. Offsets are below 2^21 sub-cells; after the shift and
/// the CORDIC gain (1.65) and the first rotation (sqrt 2) they stay below 2^30.
pub(crate) const CORDIC_PRESHIFT: u32 = 5;

/// The CORDIC gain after [`CORDIC_ITERATIONS`] iterations: the magnitude it returns is the
/// true length times this factor. The host multiplies range thresholds by it once.
pub(crate) fn cordic_gain() -> f64 {
    (0..CORDIC_ITERATIONS)
        .map(|i| (1.0 + 4f64.powi(-(i as i32))).sqrt())
        .product()
}

/// Integer CORDIC in vectoring mode: the bearing of `(x, y)` as a binary angle and its
/// length times [`cordic_gain`] (in the input's units, pre-shifted by
/// [`CORDIC_PRESHIFT`]). Written exactly like `cordic` in `shaders/common.wgsl`.
#[inline]
pub(crate) fn cordic(x_in: i32, y_in: i32) -> (u32, i32) {
    let mut x = x_in << CORDIC_PRESHIFT;
    let mut y = y_in << CORDIC_PRESHIFT;
    let mut angle: u32 = 0;
    // Rotate into the right half plane first; CORDIC converges only within ±99.7°.
    if x < 0 {
        x = -x;
        y = -y;
        angle = 1u32 << 31;
    }
    for (i, step) in CORDIC_ATAN.iter().enumerate() {
        let xs = x >> i;
        let ys = y >> i;
        if y > 0 {
            x += ys;
            y -= xs;
            angle = angle.wrapping_add(*step);
        } else {
            x -= ys;
            y += xs;
            angle = angle.wrapping_sub(*step);
        }
    }
    (angle, x)
}

/// Rounded `value * weight / WEIGHT_ONE` in integers (half rounds up), the one way every
/// weighted piece of evidence is scaled on both backends.
#[inline]
pub(crate) fn weigh(value: i32, weight: i32) -> i32 {
    (value * weight + (WEIGHT_ONE / 2)) >> 8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cordic_table_matches_float_atan() {
        for (i, v) in CORDIC_ATAN.iter().enumerate() {
            let exact = (2f64.powi(-(i as i32))).atan() / std::f64::consts::TAU * ANGLE_FULL;
            assert_eq!(*v, exact.round() as u32, "entry {i}");
        }
    }

    #[test]
    fn cordic_bearing_and_length_are_close_to_float() {
        let gain = cordic_gain();
        for &(x, y) in &[
            (1000, 0),
            (0, 1000),
            (-700, 300),
            (5, -2000),
            (-3000, -3000),
            (123456, 654321),
        ] {
            let (a, m) = cordic(x, y);
            let exact = (y as f64).atan2(x as f64).rem_euclid(std::f64::consts::TAU);
            let got = a as f64 / ANGLE_FULL * std::f64::consts::TAU;
            let diff = (got - exact + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            assert!(diff.abs() < 1e-4, "angle of ({x},{y}): {got} vs {exact}");
            let len = ((x as f64).powi(2) + (y as f64).powi(2)).sqrt()
                * gain
                * (1 << CORDIC_PRESHIFT) as f64;
            assert!(
                (m as f64 - len).abs() / len < 1e-4,
                "length of ({x},{y}): {m} vs {len}"
            );
        }
    }

    #[test]
    fn weigh_rounds_half_up_for_both_signs() {
        assert_eq!(weigh(100, 256), 100);
        assert_eq!(weigh(-100, 256), -100);
        assert_eq!(weigh(3, 128), 2); // 1.5 -> 2
        assert_eq!(weigh(-3, 128), -1); // -1.5 -> -1 (half up)
    }
}
