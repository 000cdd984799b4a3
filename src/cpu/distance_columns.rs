//! Stage 1 of the distance transform, the CPU twin of `shaders/distance_columns.wgsl`:
//! per column, the distance in cells to the nearest site in that column (a downward
//! sweep, then an upward one), clamped at the cap.
//!
//! The shader runs one invocation per column; here a strip of adjacent columns is swept
//! row by row, so the inner loop runs along a row and vectorises. Each column sees the
//! same steps in the same order either way.

/// Fills `g` (`strip_width × height`, row-major) with the column distances of columns
/// `x0 .. x0 + strip_width` of a `width`-wide grid. A site is a cell whose obstacle byte
/// is non-zero, or with `invert` one whose byte is zero. Nothing lies beyond the grid.
#[allow(clippy::too_many_arguments)]
pub(crate) fn columns(
    obstacles: &[u8],
    width: usize,
    height: usize,
    x0: usize,
    strip_width: usize,
    cap: i32,
    invert: bool,
    g: &mut [i32],
) {
    let invert = invert as u8;
    // Down: the distance to the nearest site at or above, in the image's row order.
    for y in 0..height {
        let sites = &obstacles[y * width + x0..y * width + x0 + strip_width];
        let (done, rest) = g.split_at_mut(y * strip_width);
        let here = &mut rest[..strip_width];
        if y == 0 {
            for (g, &o) in here.iter_mut().zip(sites) {
                *g = if (o != 0) as u8 != invert { 0 } else { cap };
            }
        } else {
            let above = &done[(y - 1) * strip_width..];
            for ((g, &o), &up) in here.iter_mut().zip(sites).zip(above) {
                *g = if (o != 0) as u8 != invert {
                    0
                } else {
                    (up + 1).min(cap)
                };
            }
        }
    }
    // Up: the nearer of that and the nearest site below.
    for y in (0..height.saturating_sub(1)).rev() {
        let (head, tail) = g.split_at_mut((y + 1) * strip_width);
        let here = &mut head[y * strip_width..];
        for (g, &below) in here.iter_mut().zip(&tail[..strip_width]) {
            *g = (*g).min(below + 1);
        }
    }
}
