//! Stage 1 of the distance transform, the CPU twin of `shaders/distance_columns.wgsl`:
//! per column, the distance in cells to the nearest site in that column (a downward
//! sweep, then an upward one), clamped at the cap.
//!
//! The shader runs one invocation per column; here a strip of adjacent columns is swept
//! row by row, so the inner loop runs along a row and vectorises. Each column sees the
//! same steps in the same order either way.

/// Fills `g` with the column distances of columns `x0 .. x0 + strip_width` of a
/// `width`-wide grid: `g[y]` is row `y`'s segment of the strip, `strip_width` long, so a
/// strip can be written straight into its place in a row-major field. A site is a cell
/// whose obstacle byte is non-zero, or with `invert` one whose byte is zero. Nothing lies
/// beyond the grid.
pub(crate) fn columns(
    obstacles: &[u8],
    width: usize,
    x0: usize,
    cap: i32,
    invert: bool,
    g: &mut [&mut [i32]],
) {
    // `site - 1` is 0 at a site and all ones elsewhere, so the step is a mask instead of
    // a branch and the row loop vectorises.
    let invert = invert as i32;
    let site = |o: u8| (o != 0) as i32 ^ invert;
    let height = g.len();
    // Down: the distance to the nearest site at or above, in the image's row order.
    for y in 0..height {
        let (done, rest) = g.split_at_mut(y);
        let here = &mut *rest[0];
        let sites = &obstacles[y * width + x0..][..here.len()];
        if y == 0 {
            for (g, &o) in here.iter_mut().zip(sites) {
                *g = cap & (site(o) - 1);
            }
        } else {
            let above = &*done[y - 1];
            for ((g, &o), &up) in here.iter_mut().zip(sites).zip(above) {
                *g = (up + 1).min(cap) & (site(o) - 1);
            }
        }
    }
    // Up: the nearer of that and the nearest site below.
    for y in (0..height.saturating_sub(1)).rev() {
        let (head, tail) = g.split_at_mut(y + 1);
        for (g, &below) in head[y].iter_mut().zip(&*tail[0]) {
            *g = (*g).min(below + 1);
        }
    }
}
