// Stage "conegrid.apply_fuzzy": the fuzzy filter's apply, used instead of "conegrid.apply"
// when the mapper's filter is fuzzy. One invocation per cell the current scan marked. Twin
// of src/cpu/apply_fuzzy.rs (`FuzzyQuant::apply`): the scan's fused mark holds the largest
// degree level per set as a thermometer code; each set's membership takes the algebraic
// sum with that degree, exactly in integers. Same bindings as "conegrid.apply".

@group(0) @binding(0) var<uniform> params: ScanParams;
@group(0) @binding(1) var<storage, read_write> work: array<i32>;
@group(0) @binding(2) var<storage, read_write> marks: array<i32>;
@group(0) @binding(3) var<storage, read_write> touched: array<u32>;
@group(0) @binding(4) var<storage, read> list: array<u32>;
@group(0) @binding(5) var<storage, read> counters: array<u32>;

// The fuzzy union of a membership and a degree (Q14). Twin of `fuzzy::union`.
fn fuzzy_union(a: i32, d: i32) -> i32 {
    return a + d - ((a * d) >> MEMBERSHIP_BITS);
}

// One scan's update of a cell. Twin of `FuzzyQuant::apply`.
fn fuzzy_apply(old: i32, mark: i32) -> i32 {
    var e = 0;
    var o = 0;
    if old != UNKNOWN {
        e = old & FUZZY_SET_MASK;
        o = (old >> FUZZY_OCCUPIED_SHIFT) & FUZZY_SET_MASK;
    }
    let de = i32(countOneBits(mark & FUZZY_SET_MASK)) * params.fuzzy_empty / FUZZY_LEVELS;
    let d_o = i32(countOneBits((mark >> FUZZY_OCCUPIED_SHIFT) & FUZZY_SET_MASK))
        * params.fuzzy_occupied / FUZZY_LEVELS;
    return fuzzy_union(e, de) | (fuzzy_union(o, d_o) << FUZZY_OCCUPIED_SHIFT);
}

const APPLY_WORKGROUP: u32 = 256u;

@compute @workgroup_size(APPLY_WORKGROUP)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) local: u32,
) {
    let k = linear_index(wg, groups, local, APPLY_WORKGROUP);
    // The host dispatched an upper bound; the mark stage counted the real number.
    if k >= min(counters[1u + params.scan], params.list_capacity) {
        return;
    }
    let idx = list[k];
    work[idx] = fuzzy_apply(work[idx], marks[idx]);
    marks[idx] = 0;
    touched[idx] = 0u;
}
