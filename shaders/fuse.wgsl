// Stage "conegrid.fuse", the binned pipeline's one dispatch per batch: one workgroup per
// touched region (64 columns x 32 rows of one work tile) walks the region's groups, one per
// scan that reaches it, in scan order. For each group the invocations mark the group's
// work items (ray runs, hits, cone rows: src/gpu/binned.rs) into the region's fused marks
// and touched bits in workgroup memory with integer atomics (a cell's first mark also
// appends it to a workgroup list); after a barrier the invocations share the listed cells,
// apply the clamped update to each and reset its mark and bit; a second barrier and the
// next scan follows. Twin of
// src/cpu/fuse.rs, in the same shape and with the same names; the cell rules are those of
// shaders/mark.wgsl and shaders/apply.wgsl (src/cpu/mark.rs). No list, no global counter
// per cell: the only global atomics are the error word and one add per invocation of the
// cells it updated.

struct Region {
    work_tile: u32,
    row0: u32,
    origin_x: i32,
    origin_y: i32,
    group_start: u32,
    group_count: u32,
    _pad: array<u32, 2>,
}

struct FuseParams {
    region_count: u32,
    fusion: u32,
    spread_radius: i32,
    spread_offset: u32,
    prior: i32,
    clamp_min: i32,
    clamp_max: i32,
    loop_probe: u32,
}

const REGION_COLS: i32 = 64;
const REGION_ROWS: i32 = 32;
const REGION_CELLS: u32 = 2048u;
const REGION_WORDS: u32 = 64u;
const LIST_WORDS: u32 = 1024u;
const ITEM_RUN: u32 = 0u;
const ITEM_HIT: u32 = 1u;
const ITEM_CONE: u32 = 2u;

@group(0) @binding(0) var<uniform> fuse: FuseParams;
@group(0) @binding(1) var<storage, read> beams: array<Beam>;
// Cone weights from 0, the spread table from fuse.spread_offset.
@group(0) @binding(2) var<storage, read> tables: array<i32>;
@group(0) @binding(3) var<storage, read> regions: array<Region>;
// [first item, item count] of every group.
@group(0) @binding(4) var<storage, read> groups: array<vec2<u32>>;
// [beam, kind | count << 8, x, y].
@group(0) @binding(5) var<storage, read> items: array<vec4<u32>>;
@group(0) @binding(6) var<storage, read_write> work: array<i32>;
// counters[0]: error bits; counters[1 + region]: the region's cell updates.
@group(0) @binding(7) var<storage, read_write> counters: array<atomic<u32>>;

var<workgroup> marks: array<atomic<i32>, REGION_CELLS>;
var<workgroup> touched: array<atomic<u32>, REGION_WORDS>;
// The cells first marked, in order, two 16-bit cell indices per word: a ring of
// REGION_CELLS entries, entry `list_len` the next; a group marks at most REGION_CELLS
// distinct cells and the apply phase consumes them before the next group marks.
var<workgroup> list: array<atomic<u32>, LIST_WORDS>;
var<workgroup> list_len: atomic<u32>;
var<workgroup> shared_group_count: u32;

// The region this invocation's workgroup owns (the same for every invocation).
var<private> region: Region;

// Fuses one piece of evidence into cell (cx, cy) if it lies in the region; returns
// whether it did.
fn emit(cx: i32, cy: i32, occupied: bool, evidence: i32) -> bool {
    let lx = cx - region.origin_x;
    let ly = cy - region.origin_y;
    if lx < 0 || ly < 0 || lx >= REGION_COLS || ly >= REGION_ROWS {
        return false;
    }
    let c = u32(ly * REGION_COLS + lx);
    if fuse.fusion == FUSION_MAX {
        atomicMax(&marks[c], max_key(occupied, evidence));
    } else if fuse.fusion == FUSION_CARVE {
        atomicMax(&marks[c], carve_key(occupied, evidence));
    } else {
        atomicAdd(&marks[c], evidence);
    }
    let bit = 1u << (c & 31u);
    if (atomicOr(&touched[c >> 5u], bit) & bit) == 0u {
        let slot = atomicAdd(&list_len, 1u) & (REGION_CELLS - 1u);
        atomicOr(&list[slot >> 1u], c << (16u * (slot & 1u)));
    }
    return true;
}

// A ray's run: `steps` cells of its walk from (cx, cy). The walk's decision variable
// there is d0 + nx * d_step_x - ny * d_step_y (nx, ny: steps taken in x and y), in
// wrapping i32, which is exactly the value the whole walk carries into that cell. Returns
// false if a cell fell outside the region (a planning error).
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

// Neighbour spread of hit evidence, where it lies in the region.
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

fn mark_item(item: vec4<u32>) -> bool {
    let beam = beams[item.x];
    let kind = item.y & 0xffu;
    let count = item.y >> 8u;
    let x = bitcast<i32>(item.z);
    let y = bitcast<i32>(item.w);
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

const FUSE_WORKGROUP: u32 = 64u;

@compute @workgroup_size(FUSE_WORKGROUP)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) grid: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    let r = wg.y * grid.x + wg.x;
    if r >= fuse.region_count {
        return;
    }
    region = regions[r];
    if local == 0u {
        shared_group_count = region.group_count;
    }
    let group_count = workgroupUniformLoad(&shared_group_count);
    let cell_base = region.work_tile * TILE_CELLS + region.row0 * u32(REGION_COLS);
    var updated = 0u;
    var inside = true;
    // This group's list entries are [start, end).
    var start = 0u;
    for (var g = 0u; g < group_count; g++) {
        let group = groups[region.group_start + g];
        for (var k = local; k < group.y; k += FUSE_WORKGROUP) {
            inside = mark_item(items[group.x + k]) && inside;
        }
        workgroupBarrier();
        // Every touched cell once: take it off the list, clear its bit and mark, apply.
        let end = atomicLoad(&list_len);
        for (var k = local; k < end - start; k += FUSE_WORKGROUP) {
            let slot = (start + k) & (REGION_CELLS - 1u);
            let shift = 16u * (slot & 1u);
            let c = (atomicAnd(&list[slot >> 1u], ~(0xffffu << shift)) >> shift) & 0xffffu;
            atomicAnd(&touched[c >> 5u], ~(1u << (c & 31u)));
            var delta = atomicExchange(&marks[c], 0);
            if fuse.fusion == FUSION_MAX {
                delta = max_key_evidence(delta);
            } else if fuse.fusion == FUSION_CARVE {
                delta = carve_key_evidence(delta);
            }
            let idx = cell_base + c;
            work[idx] = model_apply(work[idx], delta);
            updated += 1u;
        }
        start = end;
        workgroupBarrier();
    }
    if updated > 0u {
        atomicAdd(&counters[1u + r], updated);
    }
    if !inside {
        atomicOr(&counters[0], ERROR_OUTSIDE_WORK);
    }
    if !loop_budget_left(fuse.loop_probe) {
        atomicOr(&counters[0], ERROR_LOOP_LIMIT);
    }
}
