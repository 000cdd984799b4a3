//! Stage 2 of the distance transform, the CPU twin of `shaders/distance_rows.wgsl`: per
//! row, `d²(x) = min over i of (x − i)² + g(i)²`, the lower envelope of one parabola per
//! column, found in linear time by Meijster's two scans.
//!
//! Where two parabolas cross is Meijster's separator `Sep(i, u) = ⌊(u² − i² + g(u)² −
//! g(i)²) / (2(u − i))⌋`, integer floor division, so the envelope is exact. The arithmetic
//! is generic ([`Term`]): rows up to [`I32_ROW_WIDTH`] cells run in `i32`, as the shader
//! does (and a 32-bit division is the row stage's dearest step), wider CPU-only rows in
//! `i64`.

use std::ops::{Add, Mul, Sub};

/// The widest row whose every term fits an `i32`: with `x, i < 2¹⁴` and `g ≤ 2¹⁵` (the
/// largest cap), `(x − i)² + g² < 2²⁸ + 2³⁰` and the separator's numerator
/// `|u² − i² + g(u)² − g(i)²| < 2²⁸ + 2³⁰`, both below `2³¹`.
pub(crate) const I32_ROW_WIDTH: usize = 1 << 14;

/// The integer type the row stage computes in.
pub(crate) trait Term:
    Copy + Ord + From<i32> + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self>
{
    /// `⌊self / divisor⌋` for a positive divisor.
    fn floor_div(self, divisor: Self) -> Self;
    /// The value as an `i32`, which it fits: a squared distance written out (at most
    /// `cap²`, a cell's own column being at most the cap away), or a position in the row.
    fn narrow(self) -> i32;
}

impl Term for i32 {
    #[inline]
    fn floor_div(self, divisor: i32) -> i32 {
        self.div_euclid(divisor)
    }
    #[inline]
    fn narrow(self) -> i32 {
        self
    }
}

impl Term for i64 {
    #[inline]
    fn floor_div(self, divisor: i64) -> i64 {
        self.div_euclid(divisor)
    }
    #[inline]
    fn narrow(self) -> i32 {
        self as i32
    }
}

/// One row's buffers, reused from row to row by a rayon worker.
pub(crate) struct RowScratch<T> {
    /// The squares of the row's column distances (stage 1's output), filled by the
    /// caller ([`RowScratch::fill`]): every parabola and separator reads `g(i)²`, so it is
    /// squared once per column instead of at every read.
    g2: Vec<T>,
    /// The envelope's parabolas, by their column.
    s: Vec<i32>,
    /// Where each parabola of the envelope starts to be the lowest.
    t: Vec<i32>,
}

impl<T: Term> RowScratch<T> {
    /// Buffers for rows of `width` cells.
    pub(crate) fn new(width: usize) -> RowScratch<T> {
        RowScratch {
            g2: vec![T::from(0); width],
            s: vec![0; width],
            t: vec![0; width],
        }
    }

    /// Takes a row's column distances.
    #[inline]
    pub(crate) fn fill(&mut self, g: &[i32]) {
        for (g2, &g) in self.g2.iter_mut().zip(g) {
            let g = T::from(g);
            *g2 = g * g;
        }
    }
}

/// Writes the row's squared distances into `out` (as wide as the scratch), computing in
/// `T`, which must hold every term for this width ([`I32_ROW_WIDTH`]).
pub(crate) fn row<T: Term>(scratch: &mut RowScratch<T>, out: &mut [i32]) {
    let m = scratch.g2.len();
    let (g2, s, t, out) = (
        &scratch.g2[..m],
        &mut scratch.s[..m],
        &mut scratch.t[..m],
        &mut out[..m],
    );
    // The parabola of column `i` at `x`.
    let f = |x: i32, i: i32| {
        let d = T::from(x - i);
        d * d + g2[i as usize]
    };
    // Where the parabola of column `u` becomes lower than that of column `i < u`.
    let sep = |i: i32, u: i32| {
        let (gi2, gu2) = (g2[i as usize], g2[u as usize]);
        let (i, u) = (T::from(i), T::from(u));
        (u * u - i * i + gu2 - gi2).floor_div(T::from(2) * (u - i))
    };
    let m = m as i32;
    let mut q: i32 = 0;
    s[0] = 0;
    t[0] = 0;
    for u in 1..m {
        while q >= 0 && f(t[q as usize], s[q as usize]) > f(t[q as usize], u) {
            q -= 1;
        }
        if q < 0 {
            q = 0;
            s[0] = u;
        } else {
            // Compared before narrowing: a wide row's separator may pass `i32::MAX`.
            let w = T::from(1) + sep(s[q as usize], u);
            if w < T::from(m) {
                q += 1;
                s[q as usize] = u;
                t[q as usize] = w.narrow();
            }
        }
    }
    for u in (0..m).rev() {
        out[u as usize] = f(u, s[q as usize]).narrow();
        if u == t[q as usize] {
            q -= 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// At the widest `i32` row and the largest cap, the `i32` arithmetic gives what the
    /// `i64` does.
    #[test]
    fn i32_rows_equal_i64_rows_at_the_bound() {
        let cap = crate::distance::MAX_DISTANCE_CELLS as i32;
        let mut s = 0x9E37_79B9_u64;
        let g: Vec<i32> = (0..I32_ROW_WIDTH)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                // Far columns, some at the cap: the terms near their bound.
                match s % 8 {
                    0 => cap,
                    _ => cap - (s >> 8) as i32 % 4096,
                }
            })
            .collect();
        let (mut narrow, mut wide) = (vec![0; g.len()], vec![0; g.len()]);
        let mut scratch = RowScratch::<i32>::new(g.len());
        scratch.fill(&g);
        row(&mut scratch, &mut narrow);
        let mut scratch = RowScratch::<i64>::new(g.len());
        scratch.fill(&g);
        row(&mut scratch, &mut wide);
        assert_eq!(narrow, wide);
        assert!(
            narrow.iter().any(|&d| d > 1 << 29),
            "the large terms are exercised"
        );
    }
}
