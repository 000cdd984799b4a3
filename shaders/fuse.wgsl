// Stage "conegrid.fuse", the binned pipeline's one dispatch per batch: one invocation per
// touched block (8 x 8 cells of one work tile) walks the block's work items (ray runs,
// hits, cone rows: src/gpu/binned.rs) in scan order. It fuses one scan's evidence into the
// block's marks and touched bits in private memory, and where the next item belongs to a
// later scan (and after the last) applies the clamped update to every touched cell. No
// invocation shares a cell with another, so there is no barrier and no atomic per cell:
// the only atomics are the error word and one add per invocation of the cells it updated.
// Twin of src/cpu/fuse.rs, in the same shape and with the same names; the cell rules are
// those of shaders/mark.wgsl and shaders/apply.wgsl (src/cpu/mark.rs).

struct Block {
    work_tile: u32,
    in_tile: u32,
    origin_x: i32,
    origin_y: i32,
    item_start: u32,
    item_count: u32,
}

struct FuseParams {
    block_count: u32,
    fusion: u32,
    spread_radius: i32,
    spread_offset: u32,
    prior: i32,
    clamp_min: i32,
    clamp_max: i32,
    loop_probe: u32,
}

const BLOCK_BITS: u32 = 3u;
const BLOCK_SIDE: i32 = 8;
const BLOCK_CELLS: u32 = 64u;
const OFFSET_BIAS: i32 = 16;
const SCAN_SHIFT: u32 = 16u;
const ITEM_RUN: u32 = 0u;
const ITEM_HIT: u32 = 1u;
const ITEM_CONE: u32 = 2u;

@group(0) @binding(0) var<uniform> fuse: FuseParams;
@group(0) @binding(1) var<storage, read> beams: array<Beam>;
// Cone weights from 0, the spread table from fuse.spread_offset.
@group(0) @binding(2) var<storage, read> tables: array<i32>;
@group(0) @binding(3) var<storage, read> blocks: array<Block>;
// [beam, kind | count << 2 | (x + bias) << 6 | (y + bias) << 11 | scan << 16].
@group(0) @binding(4) var<storage, read> items: array<vec2<u32>>;
@group(0) @binding(5) var<storage, read_write> work: array<i32>;
// counters[0]: error bits; counters[1]: the batch's cell updates.
@group(0) @binding(6) var<storage, read_write> counters: array<atomic<u32>>;

// The block this invocation owns, its fused marks (valid where touched) and touched bits.
var<private> block: Block;
var<private> marks: array<i32, BLOCK_CELLS>;
var<private> touched: array<u32, 2>;

// Fuses one piece of evidence into cell (cx, cy) if it lies in the block; returns
// whether it did. A cell's first evidence of a scan replaces whatever the mark held.
fn emit(cx: i32, cy: i32, occupied: bool, evidence: i32) -> bool {
    let lx = cx - block.origin_x;
    let ly = cy - block.origin_y;
    if lx < 0 || ly < 0 || lx >= BLOCK_SIDE || ly >= BLOCK_SIDE {
        return false;
    }
    let c = u32(ly * BLOCK_SIDE + lx);
    let bit = 1u << (c & 31u);
    let first = (touched[c >> 5u] & bit) == 0u;
    touched[c >> 5u] |= bit;
    let old = marks[c];
    if fuse.fusion == FUSION_MAX {
        let key = max_key(occupied, evidence);
        marks[c] = select(max(old, key), key, first);
    } else if fuse.fusion == FUSION_CARVE {
        let key = carve_key(occupied, evidence);
        marks[c] = select(max(old, key), key, first);
    } else {
        marks[c] = select(old + evidence, evidence, first);
    }
    return true;
}

// A ray's run: `steps` cells of its walk from (cx, cy). The walk's decision variable
// there is d0 + nx * d_step_x - ny * d_step_y (nx, ny: steps taken in x and y), in
// wrapping i32, which is exactly the value the whole walk carries into that cell. Returns
// false if a cell fell outside the block (a planning error).
fn mark_run(beam: Beam, cx0: i32, cy0: i32, steps: u32) -> bool {
    let dx = beam.end_x - beam.origin_x;
    let dy = beam.end_y - beam.origin_y;
    let adx = abs(dx);
    let ady = abs(dy);
    let step_x = select(-1, 1, dx > 0);
    let step_y = select(-1, 1, dy > 0);
    let frac_x = beam.origin_x & (SUBCELL_ONE - 1);
    let frac_y = beam.origin_y & (SUBCELL_ONE - 1);
    let to_x = select(frac_x, SUBCELL_ONE - frac_x, dx > 0);
    var to_y = frac_y;
    if dy > 0 {
        to_y = SUBCELL_ONE - frac_y;
    } else if dy == 0 {
        to_y = SUBCELL_ONE;
    }
    let d_step_x = SUBCELL_ONE * ady;
    let d_step_y = SUBCELL_ONE * adx;
    let nx = (cx0 - (beam.origin_x >> SUBCELL_BITS)) * step_x;
    let ny = (cy0 - (beam.origin_y >> SUBCELL_BITS)) * step_y;
    var d = to_x * ady - to_y * adx + nx * d_step_x - ny * d_step_y;
    var cx = cx0;
    var cy = cy0;
    var inside = true;
    for (var i = 0u; i < steps; i++) {
        inside = emit(cx, cy, false, beam.miss) && inside;
        let go_x = d < 0;
        cx += select(0, step_x, go_x);
        cy += select(step_y, 0, go_x);
        d += select(-d_step_y, d_step_x, go_x);
    }
    return inside;
}

// Neighbour spread of hit evidence, where it lies in the block.
fn mark_spread(cx: i32, cy: i32, evidence: i32) {
    let r = fuse.spread_radius;
    if r == 0 {
        return;
    }
    let side = 2 * r + 1;
    for (var oy = -r; oy <= r; oy++) {
        for (var ox = -r; ox <= r; ox++) {
            let weight = tables[fuse.spread_offset + u32((oy + r) * side + (ox + r))];
            if weight > 0 {
                emit(cx + ox, cy + oy, true, weigh(evidence, weight));
            }
        }
    }
}

// A ray's hit: the end cell and its spread.
fn mark_hit(beam: Beam) {
    let ex = beam.end_x >> SUBCELL_BITS;
    let ey = beam.end_y >> SUBCELL_BITS;
    emit(ex, ey, true, beam.hit);
    mark_spread(ex, ey, beam.hit);
}

// `count` cells of one row of a cone's box from (first_x, cy).
fn mark_cone_row(beam: Beam, first_x: i32, cy: i32, count: u32) {
    for (var cx = first_x; cx < first_x + i32(count); cx++) {
        let cell = cone_cell(beam, cx, cy);
        if cell.x < 0 {
            continue;
        }
        let range = cell.y;
        let weight = tables[beam.weights + u32(cell.x)];
        if range <= beam.free_limit {
            emit(cx, cy, false, weigh(beam.miss, weight));
        } else if range < beam.occ_limit {
            let evidence = weigh(beam.hit, weight);
            emit(cx, cy, true, evidence);
            mark_spread(cx, cy, evidence);
        }
    }
}

fn mark_item(item: vec2<u32>) -> bool {
    let beam = beams[item.x];
    let kind = item.y & 3u;
    let count = (item.y >> 2u) & 15u;
    let x = block.origin_x + i32((item.y >> 6u) & 31u) - OFFSET_BIAS;
    let y = block.origin_y + i32((item.y >> 11u) & 31u) - OFFSET_BIAS;
    if kind == ITEM_HIT {
        mark_hit(beam);
    } else if kind == ITEM_CONE {
        mark_cone_row(beam, x, y, count);
    } else {
        return mark_run(beam, x, y, count);
    }
    return true;
}

// One step of the filter. Twin of `QuantModel::apply`.
fn model_apply(old: i32, delta: i32) -> i32 {
    var base = old;
    if old == UNKNOWN {
        base = fuse.prior;
    }
    return clamp(base + delta, fuse.clamp_min, fuse.clamp_max);
}

// The scan's clamped update of every touched cell of the block, touched bits cleared;
// returns the cells updated.
fn apply_scan() -> u32 {
    var updated = 0u;
    let base = block.work_tile * TILE_CELLS + block.in_tile;
    for (var w = 0u; w < 2u; w++) {
        var bits = touched[w];
        touched[w] = 0u;
        loop {
            if bits == 0u {
                break;
            }
            let c = w * 32u + countTrailingZeros(bits);
            bits &= bits - 1u;
            var delta = marks[c];
            if fuse.fusion == FUSION_MAX {
                delta = max_key_evidence(delta);
            } else if fuse.fusion == FUSION_CARVE {
                delta = carve_key_evidence(delta);
            }
            let idx = base + (c >> BLOCK_BITS) * u32(TILE_SIDE) + (c & u32(BLOCK_SIDE - 1));
            work[idx] = model_apply(work[idx], delta);
            updated += 1u;
        }
    }
    return updated;
}

// One SIMD chunk of llvmpipe (8 lanes of 256 bits), whose loop limiter counts the loop
// iterations of the whole workgroup: src/gpu/binned.rs bounds them per workgroup.
const FUSE_WORKGROUP: u32 = 8u;

@compute @workgroup_size(FUSE_WORKGROUP)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) grid: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    let b = linear_index(wg, grid, local, FUSE_WORKGROUP);
    if b >= fuse.block_count {
        return;
    }
    block = blocks[b];
    touched[0] = 0u;
    touched[1] = 0u;
    var updated = 0u;
    var inside = true;
    var scan = items[block.item_start].y >> SCAN_SHIFT;
    for (var k = 0u; k < block.item_count; k++) {
        let item = items[block.item_start + k];
        let s = item.y >> SCAN_SHIFT;
        if s != scan {
            updated += apply_scan();
            scan = s;
        }
        inside = mark_item(item) && inside;
    }
    updated += apply_scan();
    if updated > 0u {
        atomicAdd(&counters[1], updated);
    }
    if !inside {
        atomicOr(&counters[0], ERROR_OUTSIDE_WORK);
    }
    if !loop_budget_left(fuse.loop_probe) {
        atomicOr(&counters[0], ERROR_LOOP_LIMIT);
    }
}
