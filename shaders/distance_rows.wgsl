// Stage 2 of the exact distance transform (CPU twin: src/cpu/distance_rows.rs): one
// invocation per row, the lower envelope of the parabolas (x - i)^2 + g(i)^2 by
// Meijster's two scans, with the integer separator (floor division). Rows of up to
// 16384 cells and g up to 2^15 keep every term inside an i32.

// `DistanceParams` is in common.wgsl (shared with distance_columns.wgsl).

@group(0) @binding(0) var<storage, read> params: DistanceParams;
@group(0) @binding(1) var<storage, read> obstacles: array<u32>;
@group(0) @binding(2) var<storage, read> g: array<i32>;
// The envelope's parabolas and where each starts, column-major by envelope slot so that
// neighbouring rows touch neighbouring words.
@group(0) @binding(3) var<storage, read_write> s: array<i32>;
@group(0) @binding(4) var<storage, read_write> t: array<i32>;
@group(0) @binding(5) var<storage, read_write> squared: array<i32>;
// Invocations that finished within the driver's loop limit: [columns, rows].
@group(0) @binding(6) var<storage, read_write> done: array<atomic<u32>, 2>;

fn column(y: u32, i: i32) -> i32 {
    return g[y * params.width + u32(i)];
}

fn f(y: u32, x: i32, i: i32) -> i32 {
    let gi = column(y, i);
    return (x - i) * (x - i) + gi * gi;
}

// Floor division by a positive divisor.
fn floor_div(a: i32, b: i32) -> i32 {
    let q = a / b;
    return select(q, q - 1, (a % b) != 0 && a < 0);
}

fn sep(y: u32, i: i32, u: i32) -> i32 {
    let gi = column(y, i);
    let gu = column(y, u);
    return floor_div(u * u - i * i + gu * gu - gi * gi, 2 * (u - i));
}

fn slot(q: i32, y: u32) -> u32 {
    return u32(q) * params.height + y;
}

fn is_obstacle(i: u32) -> bool {
    return ((obstacles[i >> 2u] >> ((i & 3u) * 8u)) & 0xffu) != 0u;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let y = id.x;
    if y >= params.height {
        return;
    }
    let m = i32(params.width);
    var q = 0;
    s[slot(0, y)] = 0;
    t[slot(0, y)] = 0;
    for (var u = 1; u < m; u++) {
        loop {
            if q < 0 {
                break;
            }
            let tq = t[slot(q, y)];
            if f(y, tq, s[slot(q, y)]) > f(y, tq, u) {
                q -= 1;
            } else {
                break;
            }
        }
        if q < 0 {
            q = 0;
            s[slot(0, y)] = u;
        } else {
            let w = 1 + sep(y, s[slot(q, y)], u);
            if w < m {
                q += 1;
                s[slot(q, y)] = u;
                t[slot(q, y)] = w;
            }
        }
    }
    for (var u = m - 1; u >= 0; u--) {
        let d = f(y, u, s[slot(q, y)]);
        let i = y * params.width + u32(u);
        if params.signed_pass == 0u {
            squared[i] = d;
        } else if is_obstacle(i) {
            squared[i] = -d;
        }
        if u == t[slot(q, y)] {
            q -= 1;
        }
    }
    if loop_budget_left(params.probe) {
        atomicAdd(&done[1u], 1u);
    }
}
