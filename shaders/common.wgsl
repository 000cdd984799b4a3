// Shared by every conegrid compute stage: prepended to each stage's source when it is
// loaded (WGSL has no #include), so the stages see one definition of the beam layout, the
// fixed-point constants and the integer helpers.
//
// Twin of src/fixed.rs, src/fusion.rs, src/fuzzy.rs and the `QuantBeam` of
// src/quantize.rs. Integer arithmetic only: i32 wraps and `>>` on i32 is arithmetic,
// exactly as in the Rust code; there is no float anywhere in the shaders. A possibly
// negative i32 is never shifted left: where the Rust code writes `v << k` the shaders
// multiply by `1 << k`, the same bits, because naga emits `<<` to Metal unchanged and C++
// leaves a negative left shift undefined, while `+ - *` on i32 are made to wrap on every
// backend.

// --- src/fixed.rs --------------------------------------------------------------------

const SUBCELL_BITS: u32 = 8u;
const SUBCELL_ONE: i32 = 256;
const WEIGHT_ONE: i32 = 256;
const CORDIC_ITERATIONS: u32 = 20u;
const CORDIC_PRESHIFT: u32 = 5u;

// atan(2^-i) in binary-angle units (the full circle is 2^32); the same literals as
// CORDIC_ATAN in src/fixed.rs (tests/gpu_shaders.rs checks that they agree).
const CORDIC_ATAN = array<u32, 20>(
    536870912u, 316933406u, 167458907u, 85004756u, 42667331u, 21354465u, 10679838u,
    5340245u, 2670163u, 1335087u, 667544u, 333772u, 166886u, 83443u, 41722u, 20861u,
    10430u, 5215u, 2608u, 1304u,
);

// --- src/map.rs ----------------------------------------------------------------------

const TILE_BITS: u32 = 6u;
const TILE_SIDE: i32 = 64;
const TILE_CELLS: u32 = 4096u;

// --- src/quantize.rs, src/sensor.rs --------------------------------------------------

const BEAM_HIT: u32 = 1u;
const BEAM_CONE: u32 = 2u;
const WEIGHT_BINS: u32 = 32u;

// --- src/fusion.rs, src/model.rs -----------------------------------------------------

const OCCUPIED_BASE: i32 = 1073741824; // 1 << 30
const UNKNOWN: i32 = -2147483647 - 1; // i32::MIN
const FUSION_MAX: u32 = 0u;
const FUSION_SUM: u32 = 1u;
const FUSION_CARVE: u32 = 2u;
const FUSION_FUZZY: u32 = 3u;

// --- src/fuzzy.rs ----------------------------------------------------------------------

const FUZZY_LEVELS: i32 = 15;
const FUZZY_OCCUPIED_SHIFT: u32 = 15u;
const FUZZY_SET_MASK: i32 = 32767; // (1 << 15) - 1
const FUZZY_MARKED: i32 = 1073741824; // 1 << 30
const MEMBERSHIP_BITS: u32 = 14u;

// --- src/gpu/layout.rs ---------------------------------------------------------------

// `counters[0]` collects these error bits; `counters[1]` counts the batch's cell updates.
const ERROR_OUTSIDE_WORK: u32 = 1u;
const ERROR_LOOP_LIMIT: u32 = 4u;

// One beam in integers: `QuantBeam` field for field (80 bytes).
struct Beam {
    origin_x: i32,
    origin_y: i32,
    end_x: i32,
    end_y: i32,
    flags: u32,
    axis: u32,
    half_width: u32,
    bin_width: u32,
    weights: u32,
    free_limit: i32,
    occ_limit: i32,
    hit: i32,
    miss: i32,
    min_x: i32,
    min_y: i32,
    max_x: i32,
    max_y: i32,
    _pad: array<u32, 3>,
}

// Integer CORDIC in vectoring mode: the bearing of (x, y) as a binary angle and its length
// times the CORDIC gain, pre-shifted by CORDIC_PRESHIFT. Twin of `fixed::cordic`.
fn cordic(x_in: i32, y_in: i32) -> vec2<u32> {
    var x = x_in * (1i << CORDIC_PRESHIFT);
    var y = y_in * (1i << CORDIC_PRESHIFT);
    var angle: u32 = 0u;
    // Rotate into the right half plane first; CORDIC converges only within ±99.7°.
    if x < 0 {
        x = -x;
        y = -y;
        angle = 1u << 31u;
    }
    for (var i: u32 = 0u; i < CORDIC_ITERATIONS; i++) {
        let step = CORDIC_ATAN[i];
        let xs = x >> i;
        let ys = y >> i;
        if y > 0 {
            x += ys;
            y -= xs;
            angle += step;
        } else {
            x -= ys;
            y += xs;
            angle -= step;
        }
    }
    // (bearing, magnitude); the magnitude is non-negative, so the bit cast is exact.
    return vec2<u32>(angle, bitcast<u32>(x));
}

// Where cell (cx, cy) of a cone's box lies: x = its angular weight bin, or -1 outside the
// cone's half width; y = its range in subcells. Twin of the first half of
// `cpu::mark::mark_cone_cell`.
fn cone_cell(beam: Beam, cx: i32, cy: i32) -> vec2<i32> {
    let vx = cx * SUBCELL_ONE + SUBCELL_ONE / 2 - beam.origin_x;
    let vy = cy * SUBCELL_ONE + SUBCELL_ONE / 2 - beam.origin_y;
    var off: u32 = 0u;
    var range: i32 = 0;
    if vx != 0 || vy != 0 {
        let bm = cordic(vx, vy);
        // |bearing - axis| as a signed binary angle, in u32 so that -2^31 maps to
        // 2^31 exactly like Rust's `(a.wrapping_sub(b) as i32).unsigned_abs()`.
        let diff = bm.x - beam.axis;
        off = select(diff, 0u - diff, diff >= 0x80000000u);
        range = bitcast<i32>(bm.y);
    }
    if off > beam.half_width {
        return vec2<i32>(-1, range);
    }
    return vec2<i32>(i32(min(off / beam.bin_width, WEIGHT_BINS - 1u)), range);
}

// Rounded value * weight / WEIGHT_ONE, half up. Twin of `fixed::weigh`.
fn weigh(value: i32, weight: i32) -> i32 {
    return (value * weight + (WEIGHT_ONE / 2)) >> 8u;
}

// The max-fusion key of one piece of evidence. Twin of `fusion::max_key`.
fn max_key(occupied: bool, value: i32) -> i32 {
    if occupied {
        return OCCUPIED_BASE + value;
    }
    return 1 - value;
}

// The fuzzy mark of one degree level: a thermometer code in the set's bits, with
// FUZZY_MARKED. Twin of `fuzzy::fuzzy_key`.
fn fuzzy_key(occupied: bool, level: i32) -> i32 {
    let code = (1i << u32(clamp(level, 0, FUZZY_LEVELS))) - 1;
    if occupied {
        return FUZZY_MARKED | (code << FUZZY_OCCUPIED_SHIFT);
    }
    return FUZZY_MARKED | code;
}

// The fuzzy union of a membership and a degree (Q14). Twin of `fuzzy::union`.
fn fuzzy_union(a: i32, d: i32) -> i32 {
    return a + d - ((a * d) >> MEMBERSHIP_BITS);
}

// One scan's fuzzy update of a cell that held `old` (maybe UNKNOWN) with its fused mark,
// the largest degree per set (`k_empty`, `k_occupied`: the model's, Q14). Twin of
// `FuzzyQuant::apply`.
fn fuzzy_apply(old: i32, mark: i32, k_empty: i32, k_occupied: i32) -> i32 {
    var e = 0;
    var o = 0;
    if old != UNKNOWN {
        e = old & FUZZY_SET_MASK;
        o = (old >> FUZZY_OCCUPIED_SHIFT) & FUZZY_SET_MASK;
    }
    let de = i32(countOneBits(mark & FUZZY_SET_MASK)) * k_empty / FUZZY_LEVELS;
    let d_o = i32(countOneBits((mark >> FUZZY_OCCUPIED_SHIFT) & FUZZY_SET_MASK)) * k_occupied
        / FUZZY_LEVELS;
    return fuzzy_union(e, de) | (fuzzy_union(o, d_o) << FUZZY_OCCUPIED_SHIFT);
}

// The evidence a max-fusion key stands for. Twin of `fusion::max_key_evidence`.
fn max_key_evidence(key: i32) -> i32 {
    if key >= OCCUPIED_BASE {
        return key - OCCUPIED_BASE;
    }
    return 1 - key;
}

// The carve-fusion key of one piece of evidence (free above occupied). Twin of
// `fusion::carve_key`.
fn carve_key(occupied: bool, value: i32) -> i32 {
    if occupied {
        return 1 + value;
    }
    return OCCUPIED_BASE - value;
}

// The evidence a carve-fusion key stands for. Twin of `fusion::carve_key_evidence`.
fn carve_key_evidence(key: i32) -> i32 {
    if key >= OCCUPIED_BASE {
        return OCCUPIED_BASE - key;
    }
    return key - 1;
}

// The index of cell (cx, cy) inside its tile. Twin of `map::cell_in_tile`.
fn cell_in_tile(cx: i32, cy: i32) -> u32 {
    return u32(((cy & (TILE_SIDE - 1)) << TILE_BITS) | (cx & (TILE_SIDE - 1)));
}

// Whether the invocation may still loop: a driver that cuts long invocations off (the
// llvmpipe loop limiter) also cuts this loop of `probe` (always 2, passed at run time so
// the compiler cannot fold the loop away) trips short, and then everything the
// invocation did before is suspect too.
fn loop_budget_left(probe: u32) -> bool {
    var trips = 0u;
    loop {
        trips += 1u;
        if trips >= probe {
            break;
        }
    }
    return trips == probe;
}

// The linear invocation index of a 2-D dispatch (grids wider than 65535 workgroups wrap
// into y).
fn linear_index(wg: vec3<u32>, groups: vec3<u32>, local: u32, size: u32) -> u32 {
    return (wg.y * groups.x + wg.x) * size + local;
}

// The parameters of both distance-transform stages (distance_columns.wgsl,
// distance_rows.wgsl); `DistanceParams` in src/distance/gpu.rs.
struct DistanceParams {
    width: u32,
    height: u32,
    // The maximum distance of interest, in cells.
    cap: i32,
    // 1: the sites are the non-obstacle cells (the inside of a signed field).
    invert: u32,
    // 1: stage 2 writes minus the distance, on obstacle cells only.
    signed_pass: u32,
    // Always 2, for `loop_budget_left`.
    probe: u32,
    pad1: u32,
    pad2: u32,
}
