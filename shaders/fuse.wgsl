// Stage "conegrid.fuse", the binned pipeline's one dispatch per submission: one
// invocation per touched block (8 x 8 cells of one work tile) walks the block's work
// items (ray runs, hits, cone rows: src/gpu/binned.rs) in scan order, one cell step per
// iteration of one flat loop, so that the lanes of a SIMD chunk (llvmpipe) or warp stay
// busy until each has run its own steps (the host orders blocks by their steps, so
// neighbours in a workgroup have about as many). A cell's evidence of one scan is fused
// into its mark in private memory; its clamped update is applied, to the block's private
// copy of its cells, when a later scan first reaches it, or after the last item: each
// cell sees its scans in order, which is all the filter needs.
// No invocation shares a cell with another, so there is no barrier and no atomic per
// cell: the only atomics are the error word and one add per invocation of the cells it
// updated. The fusion rule (max, sum, carve or the fuzzy filter's) and whether cones,
// spread and carried parts occur are pipeline constants (one compiled variant each):
// llvmpipe runs both sides of every branch, so code a batch cannot need is compiled out. Twin of src/cpu/fuse.rs, in the same shape and with the
// same names; the cell rules are those of src/cpu/mark.rs (which cells a beam marks, with
// what evidence) and of the filters (`QuantModel::apply`, `FuzzyQuant::apply`).
//
// A block whose items would loop longer than the adapter allows (llvmpipe's loop limit)
// has its items cut into parts that consecutive dispatches of the submission run (one
// dispatch per part, its blocks from fuse.block_base): a part that does not end the block
// leaves its fused marks, unapplied, in a carry slot (CARRY_OUT) and its cells in the
// work set as they are so far, and the next part starts from them (CARRY_IN), so each
// cell still gets one update per scan, made from all of that scan's evidence.

// FUSION_MAX, FUSION_SUM, FUSION_CARVE or FUSION_FUZZY (the fuzzy filter).
override FUSE_FUSION: u32 = 0u;
// Whether the batch has cones (ITEM_CONE items) / a neighbour spread radius above 0 /
// blocks cut into parts (Block.carry).
override FUSE_CONES: bool = true;
override FUSE_SPREAD: bool = true;
override FUSE_CARRY: bool = false;

struct Block {
    work_tile: u32,
    in_tile: u32,
    origin_x: i32,
    origin_y: i32,
    item_start: u32,
    item_count: u32,
    // 0, or the block's carry slot << CARRY_SLOT_SHIFT | CARRY_IN | CARRY_OUT.
    carry: u32,
}

// One per dispatch (part), PARAMS_STRIDE bytes apart, bound with a dynamic offset.
struct FuseParams {
    // This dispatch's blocks: blocks[block_base .. block_base + block_count].
    block_count: u32,
    spread_radius: i32,
    spread_offset: u32,
    prior: i32,
    clamp_min: i32,
    clamp_max: i32,
    loop_probe: u32,
    // FuzzyQuant (the fuzzy filter's largest degrees, Q14); 0 under the Bayes filter.
    fuzzy_empty: i32,
    fuzzy_occupied: i32,
    block_base: u32,
    _pad1: u32,
    _pad2: u32,
}

const BLOCK_BITS: u32 = 3u;
const BLOCK_SIDE: i32 = 8;
const BLOCK_CELLS: u32 = 64u;
const OFFSET_BIAS: i32 = 16;
const ITEM_RUN: u32 = 0u;
const ITEM_HIT: u32 = 1u;
const ITEM_CONE: u32 = 2u;
const NEW_SCAN: u32 = 4u;
const X_SHIFT: u32 = 3u;
const Y_SHIFT: u32 = 8u;
const RUN_PLUS_X: u32 = 8192u;
const RUN_PLUS_Y: u32 = 16384u;
const WALK_SHIFT: u32 = 15u;
const CARRY_IN: u32 = 1u;
const CARRY_OUT: u32 = 2u;
const CARRY_SLOT_SHIFT: u32 = 2u;
// A carry slot: the block's 64 marks, then touched_low, touched_high, current_low,
// current_high.
const CARRY_WORDS: u32 = 68u;

@group(0) @binding(0) var<uniform> fuse: FuseParams;
@group(0) @binding(1) var<storage, read> beams: array<Beam>;
// Cone weights from 0, the spread table from fuse.spread_offset.
@group(0) @binding(2) var<storage, read> tables: array<i32>;
@group(0) @binding(3) var<storage, read> blocks: array<Block>;
// [evidence or beam, kind | NEW_SCAN | (x + bias) << 3 | (y + bias) << 8 | RUN_PLUS_X |
// RUN_PLUS_Y | walk << 15] (`FuseItem`); (x, y): a run's or a cone row's first cell, a
// hit's end cell; walk: a run's moves under a leading 1, a cone row's cells.
@group(0) @binding(4) var<storage, read> items: array<vec2<u32>>;
@group(0) @binding(5) var<storage, read_write> work: array<i32>;
// counters[0]: error bits; counters[1]: the batch's cell updates.
@group(0) @binding(6) var<storage, read_write> counters: array<atomic<u32>>;
// The carry slots of the blocks cut into parts, CARRY_WORDS each.
@group(0) @binding(7) var<storage, read_write> carry: array<i32>;

// The block this invocation owns; per cell the fused mark of the last scan that reached
// it, not yet applied, valid where the cell's touched bit is set (`_low`: cells 0-31,
// `_high`: 32-63), and its value so far (read from the work set at the start, written
// back at the end: a read and a write of a storage buffer per update cost llvmpipe more
// than the whole block's loads); which cells the scan being marked has reached
// (`current_*`); the cells updated so far.
var<private> block: Block;
var<private> marks: array<i32, BLOCK_CELLS>;
var<private> values: array<i32, BLOCK_CELLS>;
var<private> touched_low: u32;
var<private> touched_high: u32;
var<private> current_low: u32;
var<private> current_high: u32;
var<private> updated: u32;

// One step of the filter. Twin of `QuantModel::apply`.
fn model_apply(old: i32, delta: i32) -> i32 {
    var base = old;
    if old == UNKNOWN {
        base = fuse.prior;
    }
    return clamp(base + delta, fuse.clamp_min, fuse.clamp_max);
}

// Cell `c`'s value after the update by its fused mark `mark`: the clamped log-odds
// update, or the fuzzy union.
fn marked_value(c: u32, mark: i32) -> i32 {
    if FUSE_FUSION == FUSION_FUZZY {
        return fuzzy_apply(values[c], mark, fuse.fuzzy_empty, fuse.fuzzy_occupied);
    }
    var delta = mark;
    if FUSE_FUSION == FUSION_MAX {
        delta = max_key_evidence(mark);
    } else if FUSE_FUSION == FUSION_CARVE {
        delta = carve_key_evidence(mark);
    }
    return model_apply(values[c], delta);
}

// Where cell `c` of the block lies in the work grid.
fn work_index(c: u32) -> u32 {
    let base = block.work_tile * TILE_CELLS + block.in_tile;
    return base + (c >> BLOCK_BITS) * u32(TILE_SIDE) + (c & u32(BLOCK_SIDE - 1));
}

// Fuses one piece of evidence of the current scan into cell (cx, cy) if it lies in the
// block; returns whether it did. The cell's first evidence of a scan applies the mark
// of the scan before, if any, and replaces it.
// Written without branches: llvmpipe runs both sides of a branch anyway and blends
// every variable they assign (measured on Intel: the kernel 0.25 s with branches,
// 0.22 s without).
fn emit(cx: i32, cy: i32, occupied: bool, evidence: i32) -> bool {
    let lx = cx - block.origin_x;
    let ly = cy - block.origin_y;
    let inside = u32(lx) < u32(BLOCK_SIDE) && u32(ly) < u32(BLOCK_SIDE);
    // Outside the block, `c` is some cell of it that is left as it was.
    let c = u32(ly * BLOCK_SIDE + lx) & (BLOCK_CELLS - 1u);
    let bit = select(0u, 1u << (c & 31u), inside);
    let low_bit = select(bit, 0u, c >= 32u);
    let high_bit = bit ^ low_bit;
    let fresh = ((current_low & low_bit) | (current_high & high_bit)) == 0u;
    let seen = ((touched_low & low_bit) | (touched_high & high_bit)) != 0u;
    let old = marks[c];
    let apply = seen && fresh;
    values[c] = select(values[c], marked_value(c, old), apply);
    updated += u32(apply);
    touched_low |= low_bit;
    touched_high |= high_bit;
    current_low |= low_bit;
    current_high |= high_bit;
    var mark = select(old + evidence, evidence, fresh);
    if FUSE_FUSION == FUSION_MAX {
        let key = max_key(occupied, evidence);
        mark = select(max(old, key), key, fresh);
    } else if FUSE_FUSION == FUSION_CARVE {
        let key = carve_key(occupied, evidence);
        mark = select(max(old, key), key, fresh);
    } else if FUSE_FUSION == FUSION_FUZZY {
        // OR of thermometer codes: the larger level per set.
        let key = fuzzy_key(occupied, evidence);
        mark = select(old | key, key, fresh);
    }
    marks[c] = select(old, mark, inside);
    return inside;
}

// A ray's walk from one cell of its run: the cell, the moves left (bit 0: the next step
// goes in x, else in y), the steps in x and y, and the evidence. A hit is a walk that
// stands still at the end cell, with the hit's evidence.
struct Walk {
    cx: i32,
    cy: i32,
    moves: u32,
    step_x: i32,
    step_y: i32,
    occupied: bool,
    evidence: i32,
}

// The walk of run or hit `item` (of `kind`) from its cell (cx, cy).
fn walk_of(item: vec2<u32>, kind: u32, cx: i32, cy: i32) -> Walk {
    let run = kind == ITEM_RUN;
    let step_x = select(0, select(-1, 1, (item.y & RUN_PLUS_X) != 0u), run);
    let step_y = select(0, select(-1, 1, (item.y & RUN_PLUS_Y) != 0u), run);
    let moves = item.y >> WALK_SHIFT;
    return Walk(cx, cy, moves, step_x, step_y, kind == ITEM_HIT, bitcast<i32>(item.x));
}

// The walk one step on.
fn walk_step(w: Walk) -> Walk {
    var next = w;
    let go_x = (w.moves & 1u) != 0u;
    next.cx += select(0, w.step_x, go_x);
    next.cy += select(w.step_y, 0, go_x);
    next.moves = w.moves >> 1u;
    return next;
}

// Neighbour spread of a cone cell's hit evidence, where it lies in the block (a ray's hit
// spreads in steps of the flat loop instead).
fn mark_spread(cx: i32, cy: i32, evidence: i32) {
    if !FUSE_SPREAD {
        return;
    }
    let r = fuse.spread_radius;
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

// Cell (cx, cy) of a cone's row.
fn mark_cone_cell(beam: Beam, cx: i32, cy: i32) {
    let cell = cone_cell(beam, cx, cy);
    if cell.x < 0 {
        return;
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

// The update of every cell still holding a mark, written with the block's other changed
// cells to the work set; with `keep` (a part that carries its marks to the next) the
// marks are not applied, and the cells go back as they are so far.
fn apply_marks(keep: bool) {
    for (var half = 0u; half < 2u; half++) {
        var bits = select(touched_low, touched_high, half == 1u);
        loop {
            if bits == 0u {
                break;
            }
            let c = half * 32u + countTrailingZeros(bits);
            bits &= bits - 1u;
            work[work_index(c)] = select(marked_value(c, marks[c]), values[c], keep);
            updated += u32(!keep);
        }
    }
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
    let i = linear_index(wg, grid, local, FUSE_WORKGROUP);
    if i >= fuse.block_count {
        return;
    }
    block = blocks[fuse.block_base + i];
    for (var c = 0u; c < BLOCK_CELLS; c++) {
        values[c] = work[work_index(c)];
    }
    touched_low = 0u;
    touched_high = 0u;
    current_low = 0u;
    current_high = 0u;
    updated = 0u;
    // A later part of a block: the marks the part before left.
    let slot = (block.carry >> CARRY_SLOT_SHIFT) * CARRY_WORDS;
    if FUSE_CARRY && (block.carry & CARRY_IN) != 0u {
        for (var c = 0u; c < BLOCK_CELLS; c++) {
            marks[c] = carry[slot + c];
        }
        touched_low = bitcast<u32>(carry[slot + BLOCK_CELLS]);
        touched_high = bitcast<u32>(carry[slot + BLOCK_CELLS + 1u]);
        current_low = bitcast<u32>(carry[slot + BLOCK_CELLS + 2u]);
        current_high = bitcast<u32>(carry[slot + BLOCK_CELLS + 3u]);
    }
    var inside = true;
    // The item being marked (from `next`), its kind, beam and cell steps left (a run's
    // cells, a cone row's cells, a hit's end cell and spread square), and its walk (a
    // cone row's walk only holds its next cell).
    var next = block.item_start;
    let end = block.item_start + block.item_count;
    var kind = ITEM_RUN;
    var beam_index = 0u;
    var left = 0u;
    var walk: Walk;
    // A hit's spread, after its end cell: the offset of the next neighbour, row by row.
    let r = fuse.spread_radius;
    var spread_x = 0;
    var spread_y = 0;
    loop {
        if left == 0u && next == end {
            break;
        }
        if left == 0u {
            let item = items[next];
            next += 1u;
            let same_scan = (item.y & NEW_SCAN) == 0u;
            current_low = select(0u, current_low, same_scan);
            current_high = select(0u, current_high, same_scan);
            kind = item.y & 3u;
            beam_index = item.x;
            // A run's cells: the bits of its walk; a cone row's: the walk; a hit's: 1.
            let walk_bits = item.y >> WALK_SHIFT;
            left = max(select(walk_bits, 32u - countLeadingZeros(walk_bits), kind == ITEM_RUN), 1u);
            let x = block.origin_x + i32((item.y >> X_SHIFT) & 31u) - OFFSET_BIAS;
            let y = block.origin_y + i32((item.y >> Y_SHIFT) & 31u) - OFFSET_BIAS;
            walk = walk_of(item, kind, x, y);
            if FUSE_SPREAD && kind == ITEM_HIT {
                left = 1u + u32((2 * r + 1) * (2 * r + 1));
                spread_x = -r - 1;
                spread_y = -r;
            }
        }
        if FUSE_CONES && kind == ITEM_CONE {
            mark_cone_cell(beams[beam_index], walk.cx, walk.cy);
            walk.cx += 1;
        } else {
            // A run's cell lies in the block (else the plan is wrong); a hit's end cell
            // and spread may not (its item is here for the part that does).
            var cx = walk.cx;
            var cy = walk.cy;
            var evidence = walk.evidence;
            var live = true;
            if FUSE_SPREAD && kind == ITEM_HIT && spread_x >= -r {
                let side = 2 * r + 1;
                let at = u32((spread_y + r) * side + (spread_x + r));
                let weight = tables[fuse.spread_offset + at];
                cx += spread_x;
                cy += spread_y;
                evidence = weigh(walk.evidence, weight);
                live = weight > 0;
            }
            if live {
                let marked = emit(cx, cy, walk.occupied, evidence);
                inside = inside && (marked || kind == ITEM_HIT);
            }
            if FUSE_SPREAD && kind == ITEM_HIT {
                spread_x += 1;
                if spread_x > r {
                    spread_x = -r;
                    spread_y += 1;
                }
            }
            walk = walk_step(walk);
        }
        left -= 1u;
    }
    let keep = FUSE_CARRY && (block.carry & CARRY_OUT) != 0u;
    apply_marks(keep);
    if keep {
        for (var c = 0u; c < BLOCK_CELLS; c++) {
            carry[slot + c] = marks[c];
        }
        carry[slot + BLOCK_CELLS] = bitcast<i32>(touched_low);
        carry[slot + BLOCK_CELLS + 1u] = bitcast<i32>(touched_high);
        carry[slot + BLOCK_CELLS + 2u] = bitcast<i32>(current_low);
        carry[slot + BLOCK_CELLS + 3u] = bitcast<i32>(current_high);
    }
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
