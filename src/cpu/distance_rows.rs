//! Stage 2 of the distance transform, the CPU twin of `shaders/distance_rows.wgsl`: per
//! row, `d²(x) = min over i of (x − i)² + g(i)²`, the lower envelope of one parabola per
//! column, found in linear time by Meijster's two scans.
//!
//! Where two parabolas cross is Meijster's separator `Sep(i, u) = ⌊(u² − i² + g(u)² −
//! g(i)²) / (2(u − i))⌋`, integer floor division, so the envelope is exact. With widths up
//! to 16384 and `g` up to the cap (2¹⁵) every term fits an `i32`, which is what the shader
//! uses; here `i64` keeps wider CPU-only grids exact too.

/// One row's buffers, reused from row to row by a rayon worker.
pub(crate) struct RowScratch {
    /// The row's column distances (stage 1's output), filled by the caller.
    pub(crate) g: Vec<i32>,
    /// The envelope's parabolas, by their column.
    s: Vec<i32>,
    /// Where each parabola of the envelope starts to be the lowest.
    t: Vec<i32>,
}

impl RowScratch {
    /// Buffers for rows of `width` cells.
    pub(crate) fn new(width: usize) -> RowScratch {
        RowScratch {
            g: vec![0; width],
            s: vec![0; width],
            t: vec![0; width],
        }
    }
}

/// The parabola of column `i` at `x`.
#[inline]
fn f(x: i64, i: i64, g: &[i32]) -> i64 {
    let gi = i64::from(g[i as usize]);
    (x - i) * (x - i) + gi * gi
}

/// Where the parabola of column `u` becomes lower than that of column `i < u`.
#[inline]
fn sep(i: i64, u: i64, g: &[i32]) -> i64 {
    let (gi, gu) = (i64::from(g[i as usize]), i64::from(g[u as usize]));
    (u * u - i * i + gu * gu - gi * gi).div_euclid(2 * (u - i))
}

/// Writes the row's squared distances into `out` (as wide as `scratch.g`).
pub(crate) fn row(scratch: &mut RowScratch, out: &mut [i32]) {
    let RowScratch { g, s, t } = scratch;
    let m = g.len() as i64;
    let mut q: i64 = 0;
    s[0] = 0;
    t[0] = 0;
    for u in 1..m {
        while q >= 0
            && f(i64::from(t[q as usize]), i64::from(s[q as usize]), g)
                > f(i64::from(t[q as usize]), u, g)
        {
            q -= 1;
        }
        if q < 0 {
            q = 0;
            s[0] = u as i32;
        } else {
            let w = 1 + sep(i64::from(s[q as usize]), u, g);
            if w < m {
                q += 1;
                s[q as usize] = u as i32;
                t[q as usize] = w as i32;
            }
        }
    }
    for u in (0..m).rev() {
        out[u as usize] = f(u, i64::from(s[q as usize]), g) as i32;
        if u == i64::from(t[q as usize]) {
            q -= 1;
        }
    }
}
