// Stage "conegrid.score": the score of every candidate pose of one scan, a gather-sum of
// lookup-grid values. Twin of src/cpu/score.rs (the contract is src/matching/mod.rs).
//
// One workgroup per block of SCORE_BLOCK candidates and one chunk of at most
// params.chunk_points points: invocation `local` of workgroup (block, chunk) sums the
// lookup values of points [chunk * chunk_points, (chunk + 1) * chunk_points) of its
// candidate's rotation, each shifted by the candidate's (dx, dy), and adds that partial
// sum to the candidate's score with an integer atomic. Integer addition commutes and a
// score cannot overflow (DiscretizedScans::MAX_POINTS_PER_ROTATION), so neither the chunk
// split nor thread order can change a score. A matcher lists candidates rotation by
// rotation with consecutive dx, so the invocations of a block read the same point (one
// broadcast load) and neighbouring cells of one grid row.
//
// The lookup grid holds u16 values two to a u32 word (the even column in the low half),
// `pitch` words per row. The host has clipped its rectangle to i32 cell coordinates
// (cells beyond i32::MAX cannot be reached by a wrapping i32 shift), so the bounds test
// in `lookup`, on the wrapping difference to the grid's origin compared as u32, is
// exact: a cell left of or above the grid wraps to at least 2^31, which no clipped width
// or height reaches.
//
// `scores[0]` is the error word; candidate k's score is `scores[1 + k]`.

struct ScoreParams {
    // Map cell coordinates of the grid's first cell.
    origin_x: i32,
    origin_y: i32,
    // Cells per row and rows, clipped to i32 coordinates.
    width: u32,
    height: u32,
    // u32 words per grid row: (width + 1) / 2.
    pitch: u32,
    // This dispatch scores candidates[candidate_base .. candidate_base + candidate_count].
    candidate_base: u32,
    candidate_count: u32,
    // Points per chunk; the dispatch's y dimension counts chunks.
    chunk_points: u32,
    // Always 2: the trip count of the loop-budget probe (see `loop_budget_left`).
    loop_probe: u32,
}

// One candidate: a rotation and a shift in cells (`Candidate` field for field).
struct GpuCandidate {
    rotation: u32,
    dx: i32,
    dy: i32,
}

const SCORE_BLOCK: u32 = 64u;

// Error bit in scores[0]: an invocation ran out of the driver's loop budget.
const SCORE_ERROR_LOOP_LIMIT: u32 = 1u;

@group(0) @binding(0) var<uniform> params: ScoreParams;
@group(0) @binding(1) var<storage, read> grid: array<u32>;
// Start of each rotation's points, plus one end.
@group(0) @binding(2) var<storage, read> offsets: array<u32>;
// Map cell coordinates of every rotation's points.
@group(0) @binding(3) var<storage, read> points: array<vec2<i32>>;
@group(0) @binding(4) var<storage, read> candidates: array<GpuCandidate>;
@group(0) @binding(5) var<storage, read_write> scores: array<atomic<u32>>;

// The lookup value of the cell `col` columns and `row` rows from the grid's first cell
// (wrapped to u32); 0 outside the grid. Twin of `GridView::lookup`.
fn lookup(col: u32, row: u32) -> u32 {
    if col >= params.width || row >= params.height {
        return 0u;
    }
    let word = grid[row * params.pitch + (col >> 1u)];
    return (word >> ((col & 1u) << 4u)) & 0xffffu;
}

@compute @workgroup_size(SCORE_BLOCK)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    let k = wg.x * SCORE_BLOCK + local;
    if k >= params.candidate_count {
        return;
    }
    let index = params.candidate_base + k;
    let c = candidates[index];
    let first = offsets[c.rotation];
    let end = offsets[c.rotation + 1u];
    // The chunk's points; the subtraction first, so a large chunk index cannot wrap.
    let skip = wg.y * params.chunk_points;
    if skip >= end - first {
        return;
    }
    let start = first + skip;
    let stop = start + min(params.chunk_points, end - start);
    // (x + dx) - origin, wrapping, is x + (dx - origin): the shift relative to the grid
    // once per candidate, one add per coordinate per point.
    let shift_x = c.dx - params.origin_x;
    let shift_y = c.dy - params.origin_y;
    var sum = 0u;
    for (var i = start; i < stop; i++) {
        let p = points[i];
        sum += lookup(bitcast<u32>(p.x + shift_x), bitcast<u32>(p.y + shift_y));
    }
    if !loop_budget_left(params.loop_probe) {
        atomicOr(&scores[0], SCORE_ERROR_LOOP_LIMIT);
    }
    if sum != 0u {
        atomicAdd(&scores[1u + index], sum);
    }
}
