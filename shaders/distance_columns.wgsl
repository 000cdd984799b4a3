// Stage 1 of the exact distance transform (CPU twin: src/cpu/distance_columns.rs): one
// invocation per column, the distance in cells to the nearest site in that column,
// clamped at the cap; a downward sweep, then an upward one. Integers only.

// `DistanceParams` is in common.wgsl (shared with distance_rows.wgsl).

@group(0) @binding(0) var<storage, read> params: DistanceParams;
// One byte per cell, four to a word: non-zero is an obstacle.
@group(0) @binding(1) var<storage, read> obstacles: array<u32>;
@group(0) @binding(2) var<storage, read_write> g: array<i32>;
// Invocations that finished within the driver's loop limit: [columns, rows].
@group(0) @binding(3) var<storage, read_write> done: array<atomic<u32>, 2>;

fn is_site(i: u32) -> bool {
    let byte = (obstacles[i >> 2u] >> ((i & 3u) * 8u)) & 0xffu;
    return (byte != 0u) != (params.invert != 0u);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let x = id.x;
    let w = params.width;
    if x >= w {
        return;
    }
    // Down: nothing lies above the grid, so the first row starts from the cap.
    var prev = params.cap;
    for (var y = 0u; y < params.height; y++) {
        let i = y * w + x;
        if is_site(i) {
            prev = 0;
        } else {
            prev = min(prev + 1, params.cap);
        }
        g[i] = prev;
    }
    // Up: the nearer of that and the nearest site below.
    var below = prev;
    for (var y = params.height - 1u; y > 0u; y--) {
        let i = (y - 1u) * w + x;
        let v = min(g[i], below + 1);
        g[i] = v;
        below = v;
    }
    if loop_budget_left(params.probe) {
        atomicAdd(&done[0u], 1u);
    }
}
