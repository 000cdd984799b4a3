// Stage "conegrid.apply": one invocation per cell the current scan marked. Twin of
// src/cpu/apply.rs: decode the scan's fused evidence, apply the clamped log-odds update
// (`QuantModel::apply`) to the work copy of the cell, and reset the cell's mark so the
// next scan starts from zero. Each cell is in the touched list once, so every marked cell
// gets exactly one update per scan.

@group(0) @binding(0) var<uniform> params: ScanParams;
@group(0) @binding(1) var<storage, read_write> work: array<i32>;
@group(0) @binding(2) var<storage, read_write> marks: array<i32>;
@group(0) @binding(3) var<storage, read_write> touched: array<u32>;
@group(0) @binding(4) var<storage, read> list: array<u32>;
@group(0) @binding(5) var<storage, read> counters: array<u32>;

// One step of the filter. Twin of `QuantModel::apply`.
fn model_apply(old: i32, delta: i32) -> i32 {
    var base = old;
    if old == UNKNOWN {
        base = params.prior;
    }
    return clamp(base + delta, params.clamp_min, params.clamp_max);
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
    var delta = marks[idx];
    if params.fusion == FUSION_MAX {
        delta = max_key_evidence(delta);
    } else if params.fusion == FUSION_CARVE {
        delta = carve_key_evidence(delta);
    }
    work[idx] = model_apply(work[idx], delta);
    marks[idx] = 0;
    touched[idx] = 0u;
}
