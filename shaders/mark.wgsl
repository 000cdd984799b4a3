// Stage "conegrid.mark": one invocation per work item of the current scan: a ray beam,
// or one row segment of a cone's bounding box. Twin of src/cpu/mark.rs, in the same
// shape and with the same names: `mark_beam` picks `mark_ray` (integer supercover walk)
// or `mark_cone` (bounding-box loop with the integer CORDIC); hit evidence spreads to
// neighbours in `mark_spread`. The only difference in shape: the CPU's `mark_cone` loops
// over every row of the box, the shader's over the CONE_SEGMENT columns of one row its
// work item names, so that a wide cone is spread over many invocations (real GPUs want
// the parallelism; llvmpipe stops any invocation after 65535 loop iterations, which the
// shader detects and reports instead of losing cells). Where the CPU calls its `emit`
// callback, the shader fuses the evidence into the scan's per-cell mark with an integer
// atomic (max of fusion keys, or sum) and appends the cell to the scan's touched list the
// first time it is marked, so thread order cannot change the result.
//
// Cells are addressed in the batch's work set: a dense lookup table maps a tile to its
// index in the work buffer (or -1); the host made it cover every tile the batch's beams
// can reach. A cell outside it, a full touched list or a cut-off loop sets an error bit
// the host checks, so nothing can be dropped silently.

@group(0) @binding(0) var<uniform> params: ScanParams;
@group(0) @binding(1) var<storage, read> beams: array<Beam>;
// Cone weights (Q8, WEIGHT_BINS per cone sensor) from 0, the spread table from
// params.spread_offset, the batch's tile lookup table from params.lut_offset.
@group(0) @binding(2) var<storage, read> tables: array<i32>;
// Work items: (index into beams, 0 for a ray or row << 16 | segment for a cone).
@group(0) @binding(3) var<storage, read> items: array<vec2<u32>>;
// The scan's fused evidence per work cell: a max- or carve-fusion key (0: not marked yet)
// or a sum.
@group(0) @binding(4) var<storage, read_write> marks: array<atomic<i32>>;
// Sum fusion only: 1 once the cell has been marked in this scan.
@group(0) @binding(5) var<storage, read_write> touched: array<atomic<u32>>;
// Work-cell indices of the cells this scan marked, counters[1 + scan] of them.
@group(0) @binding(6) var<storage, read_write> list: array<u32>;
@group(0) @binding(7) var<storage, read_write> counters: array<atomic<u32>>;

// Fuses one piece of evidence into cell (cx, cy): the shader's `emit`.
fn emit(cx: i32, cy: i32, occupied: bool, evidence: i32) {
    let tx = (cx >> TILE_BITS) - params.lut_x0;
    let ty = (cy >> TILE_BITS) - params.lut_y0;
    if tx < 0 || ty < 0 || tx >= params.lut_w || ty >= params.lut_h {
        atomicOr(&counters[0], ERROR_OUTSIDE_WORK);
        return;
    }
    let tile = tables[params.lut_offset + u32(ty * params.lut_w + tx)];
    if tile < 0 {
        atomicOr(&counters[0], ERROR_OUTSIDE_WORK);
        return;
    }
    let idx = u32(tile) * TILE_CELLS + cell_in_tile(cx, cy);
    var first = false;
    if params.fusion == FUSION_MAX {
        // Keys are never 0, so 0 means the cell had no mark in this scan yet.
        first = atomicMax(&marks[idx], max_key(occupied, evidence)) == 0;
    } else if params.fusion == FUSION_CARVE {
        first = atomicMax(&marks[idx], carve_key(occupied, evidence)) == 0;
    } else if params.fusion == FUSION_FUZZY {
        // OR of thermometer codes: the larger level per set; marks are never 0 either.
        first = atomicOr(&marks[idx], fuzzy_key(occupied, evidence)) == 0;
    } else {
        atomicAdd(&marks[idx], evidence);
        first = atomicExchange(&touched[idx], 1u) == 0u;
    }
    if first {
        let slot = atomicAdd(&counters[1u + params.scan], 1u);
        if slot < params.list_capacity {
            list[slot] = idx;
        } else {
            atomicOr(&counters[0], ERROR_LIST_FULL);
        }
    }
}

// Supercover walk (Amanatides–Woo) from the origin's cell to the end cell in exact integer
// arithmetic. `d` is t_x − t_y scaled by |dx|·|dy| (sub-cells): its sign says which cell
// boundary the segment crosses next; on a tie the walk steps in y. Cells before the end
// cell are free; the end cell is occupied for a hit and untouched for a no-return. The walk
// takes exactly |Δcx| + |Δcy| steps decided by `d` alone; only the last one can meet a
// boundary the segment does not cross, and it lands on the end cell, which is known.
fn mark_ray(beam: Beam) {
    var cx = beam.origin_x >> SUBCELL_BITS;
    var cy = beam.origin_y >> SUBCELL_BITS;
    let ex = beam.end_x >> SUBCELL_BITS;
    let ey = beam.end_y >> SUBCELL_BITS;
    let dx = beam.end_x - beam.origin_x;
    let dy = beam.end_y - beam.origin_y;
    let adx = abs(dx);
    let ady = abs(dy);
    let step_x = select(-1, 1, dx > 0);
    let step_y = select(-1, 1, dy > 0);
    let frac_x = beam.origin_x & (SUBCELL_ONE - 1);
    let frac_y = beam.origin_y & (SUBCELL_ONE - 1);
    let to_x = select(frac_x, SUBCELL_ONE - frac_x, dx > 0);
    // A ray with no y extent never crosses a row; to_y = SUBCELL_ONE keeps d < 0 for the
    // whole walk even when the origin lies on a row boundary.
    var to_y = frac_y;
    if dy > 0 {
        to_y = SUBCELL_ONE - frac_y;
    } else if dy == 0 {
        to_y = SUBCELL_ONE;
    }
    var d = to_x * ady - to_y * adx;
    let d_step_x = SUBCELL_ONE * ady;
    let d_step_y = SUBCELL_ONE * adx;
    let steps = abs(ex - cx) + abs(ey - cy);
    for (var i = 0; i < steps; i++) {
        emit(cx, cy, false, beam.miss);
        let go_x = d < 0;
        cx += select(0, step_x, go_x);
        cy += select(step_y, 0, go_x);
        d += select(-d_step_y, d_step_x, go_x);
    }
    if (beam.flags & BEAM_HIT) != 0u {
        emit(ex, ey, true, beam.hit);
        mark_spread(ex, ey, beam.hit);
    }
}

// Every cell of the bounding box whose centre lies within ±half_width of the axis is free
// when its range is at most free_limit and occupied when it lies in the band below
// occ_limit; evidence is scaled by the angular weight. This invocation takes row
// `part >> 16` of the box, columns from CONE_SEGMENT * (part & 0xffff) on.
fn mark_cone(beam: Beam, part: u32) {
    let cy = beam.min_y + i32(part >> 16u);
    let first_x = beam.min_x + CONE_SEGMENT * i32(part & 0xffffu);
    let last_x = min(first_x + CONE_SEGMENT - 1, beam.max_x);
    for (var cx = first_x; cx <= last_x; cx++) {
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

// Neighbour spread of hit evidence: the cells around an occupied cell get occupied
// evidence scaled by the spread table.
fn mark_spread(cx: i32, cy: i32, evidence: i32) {
    let r = params.spread_radius;
    if r == 0 {
        return;
    }
    let side = 2 * r + 1;
    for (var oy = -r; oy <= r; oy++) {
        for (var ox = -r; ox <= r; ox++) {
            let weight = tables[params.spread_offset + u32((oy + r) * side + (ox + r))];
            if weight > 0 {
                emit(cx + ox, cy + oy, true, weigh(evidence, weight));
            }
        }
    }
}

fn mark_beam(beam: Beam, part: u32) {
    if (beam.flags & BEAM_CONE) != 0u {
        mark_cone(beam, part);
    } else {
        mark_ray(beam);
    }
}

const MARK_WORKGROUP: u32 = 64u;

@compute @workgroup_size(MARK_WORKGROUP)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    let i = linear_index(wg, groups, local, MARK_WORKGROUP);
    if i >= params.item_count {
        return;
    }
    let item = items[params.item_offset + i];
    mark_beam(beams[item.x], item.y);
    if !loop_budget_left(params.loop_probe) {
        atomicOr(&counters[0], ERROR_LOOP_LIMIT);
    }
}
