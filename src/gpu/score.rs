//! Scan matching on the GPU: the host side of `shaders/score.wgsl` (twin of
//! [`crate::cpu::score`]), which scores candidate poses of a scan against a lookup grid.
//!
//! What lives here: [`ScoreParams`] (shared with WGSL), the packing of the `u16` lookup
//! values two to a `u32` word ([`pack_rows`]), which rows of a resident grid a call must
//! upload ([`grid_upload`]), how candidates are cut into rounds (one submission each,
//! bounded by the binding limits) and dispatches (bounded by the workgroups per
//! dimension) ([`plan`]), all pure and unit-tested; and [`GpuScorer`], which keeps the
//! buffers and the resident grids between calls, records, submits and reads back.
//!
//! A matcher scores against the same lookup grid (or a few, one per resolution level)
//! scan after scan while the map changes only where the last scan landed, so each grid
//! slot keeps a host copy of what the GPU holds and a call uploads only the rows that
//! differ from it. The comparison is a row-by-row `memcmp` on the host, far cheaper than
//! the scoring, and always right: a caller cannot get stale scores by forgetting to say
//! what changed. The discretized scans are kept the same way (coarse-to-fine search
//! scores one scan's points several times).

use super::buffers::GrowableBuffer;
use super::context::{params_entry, storage, GpuContext, GpuResult, Kind};
use super::layout::{LOOP_PROBE, PARAMS_STRIDE};
use crate::cpu::score::clipped_extent;
use crate::scoring::{Candidate, DiscretizedScans, LookupGrid, LOOKUP_GRID_SLOTS};
use bytemuck::{Pod, Zeroable};
use std::ops::Range;

/// Per-dispatch parameters, the WGSL `ScoreParams` of `shaders/score.wgsl`: one copy per
/// dispatch of a round, [`PARAMS_STRIDE`] apart, bound with a dynamic offset.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub(crate) struct ScoreParams {
    /// Map cell coordinates of the grid's first cell.
    pub origin_x: i32,
    pub origin_y: i32,
    /// Columns and rows within `i32` cell coordinates ([`clipped_extent`]).
    pub width: u32,
    pub height: u32,
    /// `u32` words per grid row ([`pitch_words`]).
    pub pitch: u32,
    /// The dispatch scores the round's candidates `candidate_base ..
    /// candidate_base + candidate_count`.
    pub candidate_base: u32,
    pub candidate_count: u32,
    /// Points per chunk (the dispatch's y dimension counts chunks).
    pub chunk_points: u32,
    /// Always [`LOOP_PROBE`].
    pub loop_probe: u32,
}

/// A candidate as the shader reads it, the WGSL `GpuCandidate`: `[rotation, dx, dy]`
/// (the shifts' bits as `u32`).
pub(crate) type GpuCandidate = [u32; 3];

/// Error bit in `scores[0]`: an invocation ran out of the driver's loop budget.
pub(crate) const SCORE_ERROR_LOOP_LIMIT: u32 = 1;

/// Most points one invocation sums: far inside llvmpipe's budget of 65535 loop
/// iterations per invocation.
const MAX_CHUNK_POINTS: u32 = 4096;
/// Fewest points one invocation sums, unless a rotation has fewer: below this the
/// per-invocation overhead and the atomic add dominate.
const MIN_CHUNK_POINTS: u32 = 128;
/// Workgroups a call should spread over (a large GPU holds thousands at once): points
/// are split into more chunks until there are about this many.
const TARGET_WORKGROUPS: u64 = 4096;
/// Most candidates one round takes (48 MiB of candidates), also where the binding limit
/// would allow more: bounds the host's copy.
const MAX_ROUND_CANDIDATES: u64 = 1 << 22;

/// `u32` words per packed grid row of `width` cells.
pub(crate) fn pitch_words(width: u32) -> u32 {
    width.div_ceil(2)
}

/// Rows `rows` of `grid`, cut to `width` columns (see [`clipped_extent`]), packed two
/// values per word, the even column in the low half; each row starts a word.
pub(crate) fn pack_rows(grid: &LookupGrid, width: u32, rows: Range<u32>) -> Vec<u32> {
    let stride = grid.width as usize;
    let mut out = Vec::with_capacity(rows.len() * pitch_words(width) as usize);
    for r in rows {
        let row = &grid.values[r as usize * stride..][..width as usize];
        let mut pairs = row.chunks_exact(2);
        out.extend(
            pairs
                .by_ref()
                .map(|p| u32::from(p[0]) | (u32::from(p[1]) << 16)),
        );
        if let [last] = pairs.remainder() {
            out.push(u32::from(*last));
        }
    }
    out
}

/// What a grid slot must upload to hold `grid`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum GridUpload {
    /// It already holds it.
    Nothing,
    /// These rows differ (the first to the last that differs; the rest are equal).
    Rows(Range<u32>),
    /// Everything: nothing resident, or another origin or size.
    All,
}

/// What a slot holding `resident` must upload to hold `grid`.
pub(crate) fn grid_upload(resident: Option<&LookupGrid>, grid: &LookupGrid) -> GridUpload {
    let Some(old) = resident else {
        return GridUpload::All;
    };
    let shape = |g: &LookupGrid| (g.origin_x, g.origin_y, g.width, g.height);
    if shape(old) != shape(grid) {
        return GridUpload::All;
    }
    let width = (grid.width as usize).max(1);
    let differs = |(a, b): (&[u16], &[u16])| a != b;
    let pairs = || old.values.chunks(width).zip(grid.values.chunks(width));
    match pairs().position(differs) {
        None => GridUpload::Nothing,
        Some(first) => {
            let last = grid.height as usize - 1 - pairs().rev().position(differs).unwrap_or(0);
            GridUpload::Rows(first as u32..last as u32 + 1)
        }
    }
}

/// The adapter's limits as they bound scoring.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ScoreLimits {
    /// Invocations per workgroup: candidates per block (read from the shader).
    pub block: u32,
    /// Workgroups per dispatch dimension.
    pub max_groups: u32,
    /// Candidates per round (one submission and readback).
    pub max_round: u64,
}

impl ScoreLimits {
    fn of(ctx: &GpuContext) -> ScoreLimits {
        let binding = ctx
            .limits
            .max_storage_buffer_binding_size
            .min(ctx.limits.max_buffer_size);
        let by_candidates = binding / std::mem::size_of::<GpuCandidate>() as u64;
        // The scores buffer holds the error word first.
        let by_scores = binding / 4 - 1;
        ScoreLimits {
            block: ctx.score.workgroup,
            max_groups: ctx.limits.max_compute_workgroups_per_dimension,
            max_round: by_candidates.min(by_scores).min(MAX_ROUND_CANDIDATES),
        }
    }
}

/// One submission: candidates `candidates` (uploaded as the round's own buffer), scored
/// by one dispatch per `(first, count)` in `dispatches` (relative to the round).
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Round {
    pub candidates: Range<usize>,
    pub dispatches: Vec<(u32, u32)>,
}

/// How one call's candidates are scored.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct ScorePlan {
    /// Points one invocation sums.
    pub chunk_points: u32,
    /// Chunks of the longest rotation: the dispatches' y dimension.
    pub chunks: u32,
    pub rounds: Vec<Round>,
}

/// The plan for `candidates` candidates whose longest rotation has `max_points` points
/// (at most [`DiscretizedScans::MAX_POINTS_PER_ROTATION`]).
pub(crate) fn plan(candidates: usize, max_points: u32, limits: ScoreLimits) -> ScorePlan {
    let block = u64::from(limits.block.max(1));
    let blocks = (candidates as u64).div_ceil(block).max(1);
    // Split the points until the workgroups fill a large GPU, within the chunk bounds.
    let want_chunks = TARGET_WORKGROUPS.div_ceil(blocks);
    let chunk_points = (u64::from(max_points).div_ceil(want_chunks) as u32)
        .clamp(MIN_CHUNK_POINTS, MAX_CHUNK_POINTS);
    let chunks = max_points.div_ceil(chunk_points).max(1);
    let per_dispatch = block * u64::from(limits.max_groups.max(1));
    let per_round = limits.max_round.max(1) as usize;
    let rounds = (0..candidates)
        .step_by(per_round)
        .map(|start| {
            let end = (start + per_round).min(candidates);
            let n = (end - start) as u64;
            let dispatches = (0..n)
                .step_by(per_dispatch as usize)
                .map(|first| (first as u32, (n - first).min(per_dispatch) as u32))
                .collect();
            Round {
                candidates: start..end,
                dispatches,
            }
        })
        .collect();
    ScorePlan {
        chunk_points,
        chunks,
        rounds,
    }
}

/// The bind group layout of `shaders/score.wgsl`: params, grid, offsets, points,
/// candidates, scores.
pub(crate) fn entries() -> Vec<wgpu::BindGroupLayoutEntry> {
    vec![
        params_entry(std::mem::size_of::<ScoreParams>() as u64),
        storage(1, true),
        storage(2, true),
        storage(3, true),
        storage(4, true),
        storage(5, false),
    ]
}

/// A lookup grid kept on the GPU, with the host copy of what it holds.
struct GridSlot {
    buffer: GrowableBuffer,
    resident: Option<LookupGrid>,
}

/// The scoring stage's buffers and resident data, kept between calls by the engine.
pub(crate) struct GpuScorer {
    slots: Vec<GridSlot>,
    offsets: GrowableBuffer,
    points: GrowableBuffer,
    /// What `offsets` and `points` hold.
    resident_scans: Option<DiscretizedScans>,
    candidates: GrowableBuffer,
    scores: GrowableBuffer,
    params: GrowableBuffer,
    readback: GrowableBuffer,
    limits: ScoreLimits,
}

impl GpuScorer {
    /// A scorer for `ctx`'s adapter; nothing is allocated until the first call.
    pub fn new(ctx: &GpuContext) -> GpuScorer {
        Self::with_limits(ScoreLimits::of(ctx))
    }

    fn with_limits(limits: ScoreLimits) -> GpuScorer {
        use wgpu::BufferUsages as U;
        let input = U::STORAGE | U::COPY_DST;
        GpuScorer {
            slots: Vec::new(),
            offsets: GrowableBuffer::new("conegrid.score.offsets", input, true),
            points: GrowableBuffer::new("conegrid.score.points", input, true),
            resident_scans: None,
            candidates: GrowableBuffer::new("conegrid.score.candidates", input, true),
            scores: GrowableBuffer::new("conegrid.score.scores", input | U::COPY_SRC, true),
            params: GrowableBuffer::new("conegrid.score.params", U::UNIFORM | U::COPY_DST, false),
            readback: GrowableBuffer::new(
                "conegrid.score.readback",
                U::MAP_READ | U::COPY_DST,
                false,
            ),
            limits,
        }
    }

    /// Forgets every resident grid and scan (the next call uploads them in full).
    pub fn forget(&mut self) {
        for s in &mut self.slots {
            s.resident = None;
        }
        self.resident_scans = None;
    }

    /// The score of every candidate, as [`crate::cpu::score::score_candidates`] gives
    /// it, with `grid` kept resident in slot `slot` (< [`LOOKUP_GRID_SLOTS`]). The inputs must
    /// pass [`crate::scoring::check_scoring_inputs`]. After an error nothing is
    /// resident.
    pub fn score(
        &mut self,
        ctx: &GpuContext,
        slot: usize,
        grid: &LookupGrid,
        scans: &DiscretizedScans,
        candidates: &[Candidate],
    ) -> GpuResult<Vec<u32>> {
        if slot >= LOOKUP_GRID_SLOTS {
            return Err(ctx.fail(
                Kind::Planning,
                format_args!("lookup grid slot {slot}: there are {LOOKUP_GRID_SLOTS}"),
            ));
        }
        if candidates.is_empty() {
            return Ok(Vec::new());
        }
        let mut run = || -> GpuResult<Vec<u32>> {
            let (width, height) = clipped_extent(grid);
            self.upload_grid(ctx, slot, grid, width)?;
            self.upload_scans(ctx, scans)?;
            let max_points = scans
                .offsets
                .windows(2)
                .map(|w| w[1] - w[0])
                .max()
                .unwrap_or(0);
            let plan = plan(candidates.len(), max_points, self.limits);
            let base = ScoreParams {
                origin_x: grid.origin_x,
                origin_y: grid.origin_y,
                width,
                height,
                pitch: pitch_words(width),
                chunk_points: plan.chunk_points,
                loop_probe: LOOP_PROBE,
                ..ScoreParams::default()
            };
            let mut scores = Vec::with_capacity(candidates.len());
            for round in &plan.rounds {
                let part = &candidates[round.candidates.clone()];
                scores.extend(self.run_round(ctx, slot, &base, &plan, round, part)?);
            }
            Ok(scores)
        };
        let out = run();
        if out.is_err() {
            self.forget();
        }
        out
    }

    /// Brings grid slot `slot` to `grid` (cut to `width` columns), uploading only the
    /// rows that differ from what it holds.
    fn upload_grid(
        &mut self,
        ctx: &GpuContext,
        slot: usize,
        grid: &LookupGrid,
        width: u32,
    ) -> GpuResult<()> {
        while self.slots.len() <= slot {
            let buffer = GrowableBuffer::new(
                "conegrid.score.grid",
                wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                true,
            );
            self.slots.push(GridSlot {
                buffer,
                resident: None,
            });
        }
        let s = &mut self.slots[slot];
        let (_, height) = clipped_extent(grid);
        let pitch = u64::from(pitch_words(width));
        let reallocated = s.buffer.ensure(ctx, pitch * u64::from(height) * 4)?;
        let upload = if reallocated {
            GridUpload::All
        } else {
            grid_upload(s.resident.as_ref(), grid)
        };
        let (rows, all) = match upload {
            GridUpload::Nothing => return Ok(()),
            GridUpload::Rows(rows) => (rows, false),
            GridUpload::All => (0..grid.height, true),
        };
        // What the slot holds is unknown until the upload is submitted.
        let old = s.resident.take();
        // Rows past the clipped height are never read on the GPU.
        let gpu_rows = rows.start.min(height)..rows.end.min(height);
        if !gpu_rows.is_empty() && width > 0 {
            let words = pack_rows(grid, width, gpu_rows.clone());
            let at = u64::from(gpu_rows.start) * pitch * 4;
            ctx.queue
                .write_buffer(s.buffer.get(), at, bytemuck::cast_slice(&words));
        }
        s.resident = Some(match old {
            Some(mut old) if !all => {
                let stride = grid.width as usize;
                let span = rows.start as usize * stride..rows.end as usize * stride;
                old.values[span.clone()].copy_from_slice(&grid.values[span]);
                old
            }
            _ => grid.clone(),
        });
        Ok(())
    }

    /// Uploads `scans` unless its offsets and points are already there.
    fn upload_scans(&mut self, ctx: &GpuContext, scans: &DiscretizedScans) -> GpuResult<()> {
        if self.resident_scans.as_ref() == Some(scans) {
            return Ok(());
        }
        self.resident_scans = None;
        let offsets: &[u8] = bytemuck::cast_slice(&scans.offsets);
        let points: &[u8] = bytemuck::cast_slice(&scans.points);
        self.offsets.ensure(ctx, offsets.len() as u64)?;
        self.points.ensure(ctx, points.len() as u64)?;
        for (buf, data) in [(&self.offsets, offsets), (&self.points, points)] {
            if !data.is_empty() {
                ctx.queue.write_buffer(buf.get(), 0, data);
            }
        }
        self.resident_scans = Some(scans.clone());
        Ok(())
    }

    /// Uploads one round's candidates, records its dispatches, submits and reads the
    /// scores back.
    fn run_round(
        &mut self,
        ctx: &GpuContext,
        slot: usize,
        base: &ScoreParams,
        plan: &ScorePlan,
        round: &Round,
        candidates: &[Candidate],
    ) -> GpuResult<Vec<u32>> {
        let gpu_candidates: Vec<GpuCandidate> = candidates
            .iter()
            .map(|c| [c.rotation, c.dx as u32, c.dy as u32])
            .collect();
        let score_bytes = (1 + candidates.len() as u64) * 4;
        let mut params = vec![0u8; round.dispatches.len() * PARAMS_STRIDE as usize];
        for (k, &(first, count)) in round.dispatches.iter().enumerate() {
            let p = ScoreParams {
                candidate_base: first,
                candidate_count: count,
                ..*base
            };
            let at = k * PARAMS_STRIDE as usize;
            params[at..at + std::mem::size_of::<ScoreParams>()]
                .copy_from_slice(bytemuck::bytes_of(&p));
        }
        self.candidates
            .ensure(ctx, (gpu_candidates.len() * 12) as u64)?;
        self.scores.ensure(ctx, score_bytes)?;
        self.readback.ensure(ctx, score_bytes)?;
        self.params.ensure(ctx, params.len() as u64)?;
        let q = &ctx.queue;
        q.write_buffer(self.params.get(), 0, &params);
        q.write_buffer(
            self.candidates.get(),
            0,
            bytemuck::cast_slice(&gpu_candidates),
        );
        let grid = self.slots[slot].buffer.get();
        ctx.scoped("scoring candidates", || {
            self.submit_round(ctx, grid, plan, round, score_bytes)
        })?;
        let (errors, scores) =
            super::engine::read_mapped(ctx, self.readback.get(), score_bytes, |data| {
                let words: &[u32] = bytemuck::cast_slice(data);
                (words[0], words[1..].to_vec())
            })?;
        if errors & SCORE_ERROR_LOOP_LIMIT != 0 {
            return Err(ctx.fail(
                Kind::Planning,
                "scoring: the driver cut an invocation off (loop budget), scores not used",
            ));
        }
        Ok(scores)
    }

    fn submit_round(
        &self,
        ctx: &GpuContext,
        grid: &wgpu::Buffer,
        plan: &ScorePlan,
        round: &Round,
        score_bytes: u64,
    ) {
        let stage = &ctx.score;
        let params = wgpu::BindingResource::Buffer(wgpu::BufferBinding {
            buffer: self.params.get(),
            offset: 0,
            size: wgpu::BufferSize::new(std::mem::size_of::<ScoreParams>() as u64),
        });
        let buffers = [
            grid,
            self.offsets.get(),
            self.points.get(),
            self.candidates.get(),
            self.scores.get(),
        ];
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: params,
        }];
        entries.extend(
            buffers
                .iter()
                .zip(1..)
                .map(|(b, binding)| wgpu::BindGroupEntry {
                    binding,
                    resource: b.as_entire_binding(),
                }),
        );
        let bind_group = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(stage.stage.label),
            layout: &stage.bind_group_layout,
            entries: &entries,
        });
        let mut enc = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("conegrid.score"),
            });
        enc.clear_buffer(self.scores.get(), 0, Some(score_bytes));
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("conegrid.score"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&stage.pipeline);
            for (k, &(_, count)) in round.dispatches.iter().enumerate() {
                let offset = [(k as u64 * PARAMS_STRIDE) as u32];
                pass.set_bind_group(0, &bind_group, &offset);
                pass.dispatch_workgroups(count.div_ceil(stage.workgroup), plan.chunks, 1);
            }
        }
        enc.copy_buffer_to_buffer(self.scores.get(), 0, self.readback.get(), 0, score_bytes);
        ctx.queue.submit([enc.finish()]);
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::gpu_support::gpu_or_skip;
    use super::*;

    fn grid(origin: (i32, i32), width: u32, height: u32, values: Vec<u16>) -> LookupGrid {
        LookupGrid {
            origin_x: origin.0,
            origin_y: origin.1,
            width,
            height,
            values,
        }
    }

    #[test]
    fn values_pack_two_per_word_low_half_first_and_rows_start_a_word() {
        let g = grid((0, 0), 3, 2, vec![1, 2, 0xffff, 4, 5, 6]);
        assert_eq!(pitch_words(3), 2);
        assert_eq!(
            pack_rows(&g, 3, 0..2),
            vec![0x0002_0001, 0xffff, 0x0005_0004, 6]
        );
        assert_eq!(pack_rows(&g, 3, 1..2), vec![0x0005_0004, 6]);
        // A clipped width drops the columns past it.
        assert_eq!(pack_rows(&g, 2, 0..2), vec![0x0002_0001, 0x0005_0004]);
        assert_eq!(pack_rows(&g, 3, 1..1), Vec::<u32>::new());
        assert_eq!(pitch_words(0), 0);
        let even = grid((0, 0), 2, 1, vec![0xffff, 0xfffe]);
        assert_eq!(pack_rows(&even, 2, 0..1), vec![0xfffe_ffff]);
    }

    /// The value a packed word holds for column `col` of a row, as the shader reads it.
    fn unpack(words: &[u32], pitch: u32, row: u32, col: u32) -> u16 {
        let w = words[(row * pitch + (col >> 1)) as usize];
        ((w >> ((col & 1) * 16)) & 0xffff) as u16
    }

    #[test]
    fn unpacking_as_the_shader_does_gives_every_value_back() {
        for width in [1u32, 2, 5, 8] {
            let values: Vec<u16> = (0..width * 3).map(|i| (i * 7919 % 65536) as u16).collect();
            let g = grid((-4, 9), width, 3, values.clone());
            let words = pack_rows(&g, width, 0..3);
            for row in 0..3 {
                for col in 0..width {
                    assert_eq!(
                        unpack(&words, pitch_words(width), row, col),
                        values[(row * width + col) as usize]
                    );
                }
            }
        }
    }

    #[test]
    fn only_the_rows_that_differ_are_uploaded() {
        let a = grid((0, 0), 2, 4, vec![0; 8]);
        assert_eq!(grid_upload(None, &a), GridUpload::All);
        assert_eq!(grid_upload(Some(&a), &a), GridUpload::Nothing);
        let mut b = a.clone();
        b.values[3] = 1; // row 1
        assert_eq!(grid_upload(Some(&a), &b), GridUpload::Rows(1..2));
        b.values[6] = 1; // row 3
        assert_eq!(grid_upload(Some(&a), &b), GridUpload::Rows(1..4));
        let moved = LookupGrid {
            origin_x: 1,
            ..a.clone()
        };
        assert_eq!(grid_upload(Some(&a), &moved), GridUpload::All);
        let empty = grid((0, 0), 0, 3, vec![]);
        assert_eq!(grid_upload(Some(&empty), &empty), GridUpload::Nothing);
    }

    const LIMITS: ScoreLimits = ScoreLimits {
        block: 64,
        max_groups: 65535,
        max_round: 1 << 22,
    };

    #[test]
    fn points_are_chunked_to_fill_a_gpu_within_the_loop_budget() {
        // Few candidates: the points are split down to the smallest chunk.
        let p = plan(64, 2000, LIMITS);
        assert_eq!((p.chunk_points, p.chunks), (MIN_CHUNK_POINTS, 16));
        // Many: one chunk per rotation.
        let p = plan(64 * 4096, 2000, LIMITS);
        assert_eq!((p.chunk_points, p.chunks), (2000, 1));
        // The longest rotation allowed never exceeds the chunk bound.
        let p = plan(
            1 << 20,
            DiscretizedScans::MAX_POINTS_PER_ROTATION as u32,
            LIMITS,
        );
        assert_eq!(p.chunk_points, MAX_CHUNK_POINTS);
        assert_eq!(p.chunks, 17);
        // No points: one (empty) chunk.
        let p = plan(10, 0, LIMITS);
        assert_eq!(p.chunks, 1);
        assert_eq!(p.rounds.len(), 1);
    }

    #[test]
    fn candidates_split_into_rounds_and_dispatches_covering_each_once() {
        let limits = ScoreLimits {
            block: 4,
            max_groups: 3,
            max_round: 30,
        };
        let p = plan(65, 10, limits);
        let ranges: Vec<_> = p.rounds.iter().map(|r| r.candidates.clone()).collect();
        assert_eq!(ranges, vec![0..30, 30..60, 60..65]);
        assert_eq!(p.rounds[0].dispatches, vec![(0, 12), (12, 12), (24, 6)]);
        assert_eq!(p.rounds[2].dispatches, vec![(0, 5)]);
        for r in &p.rounds {
            let covered: u32 = r.dispatches.iter().map(|d| d.1).sum();
            assert_eq!(covered as usize, r.candidates.len());
            assert!(r.dispatches.iter().all(|d| d.1.div_ceil(4) <= 3));
        }
        assert!(plan(0, 10, limits).rounds.is_empty());
    }

    #[test]
    fn params_and_candidates_have_the_wgsl_layout() {
        use std::mem::size_of;
        let module = crate::gpu::shaders::SCORE.parse().unwrap();
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).unwrap();
        let members = |name: &str| {
            let (h, ty) = module
                .types
                .iter()
                .find(|(_, t)| t.name.as_deref() == Some(name))
                .unwrap();
            let naga::TypeInner::Struct { members, .. } = &ty.inner else {
                panic!("{name} is not a struct")
            };
            let fields: Vec<(String, u32)> = members
                .iter()
                .map(|m| (m.name.clone().unwrap(), m.offset))
                .collect();
            (layouter[h].size as usize, fields)
        };
        let (size, fields) = members("ScoreParams");
        assert_eq!(size, size_of::<ScoreParams>());
        assert!(size as u64 <= PARAMS_STRIDE);
        macro_rules! offsets {
            ($($f:ident),*) => {
                vec![$((stringify!($f).to_string(), std::mem::offset_of!(ScoreParams, $f) as u32)),*]
            };
        }
        assert_eq!(
            fields,
            offsets!(
                origin_x,
                origin_y,
                width,
                height,
                pitch,
                candidate_base,
                candidate_count,
                chunk_points,
                loop_probe
            )
        );
        let (size, fields) = members("GpuCandidate");
        assert_eq!(size, size_of::<GpuCandidate>());
        let names: Vec<&str> = fields.iter().map(|f| f.0.as_str()).collect();
        assert_eq!(names, ["rotation", "dx", "dy"]);
        assert_eq!(fields.iter().map(|f| f.1).collect::<Vec<_>>(), [0, 4, 8]);
        // The error bit.
        let bit = module
            .constants
            .iter()
            .find(|(_, c)| c.name.as_deref() == Some("SCORE_ERROR_LOOP_LIMIT"))
            .map(|(_, c)| &module.global_expressions[c.init]);
        assert!(matches!(
            bit,
            Some(naga::Expression::Literal(naga::Literal::U32(
                SCORE_ERROR_LOOP_LIMIT
            )))
        ));
    }

    /// A small random-looking workload: a grid with negative origin, rotations of
    /// different lengths (one empty), candidates in runs and alone.
    fn workload() -> (LookupGrid, DiscretizedScans, Vec<Candidate>) {
        let mut seed = 0x2545_f491u32;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed
        };
        let g = grid(
            (-20, -7),
            37,
            23,
            (0..37 * 23).map(|_| next() as u16).collect(),
        );
        let lengths = [5u32, 0, 300, 17];
        let mut offsets = vec![0];
        let mut points = Vec::new();
        for n in lengths {
            for _ in 0..n {
                points.push([(next() % 60) as i32 - 30, (next() % 40) as i32 - 15]);
            }
            offsets.push(points.len() as u32);
        }
        let candidates = (0..1300u32)
            .map(|i| Candidate {
                rotation: (i / 7) % 4,
                dx: (i % 7) as i32 - 3 + if i % 11 == 0 { 9 } else { 0 },
                dy: (i / 28) as i32 % 9 - 4,
            })
            .collect();
        (g, DiscretizedScans { offsets, points }, candidates)
    }

    #[test]
    fn rounds_and_dispatch_splits_give_the_cpu_scores() {
        if !gpu_or_skip("rounds_and_dispatch_splits_give_the_cpu_scores") {
            return;
        }
        let policy = super::super::context::AdapterPolicy {
            probe: super::super::context::Probe::All,
            hardware_only: false,
        };
        let ctx = GpuContext::new(None, policy, false).unwrap();
        let (g, scans, candidates) = workload();
        let expect = crate::cpu::score::score_candidates(&g, &scans, &candidates);
        assert!(expect.iter().any(|&s| s > 0));
        // Rounds of 500 candidates in dispatches of at most 3 workgroups.
        let limits = ScoreLimits {
            max_groups: 3,
            max_round: 500,
            ..ScoreLimits::of(&ctx)
        };
        let p = plan(candidates.len(), 300, limits);
        assert_eq!(p.rounds.len(), 3);
        assert!(p.rounds[0].dispatches.len() > 1 && p.chunks > 1);
        let mut scorer = GpuScorer::with_limits(limits);
        assert_eq!(
            scorer.score(&ctx, 0, &g, &scans, &candidates).unwrap(),
            expect
        );
        // A second slot, then the first again with one row changed: only it is sent.
        let mut changed = g.clone();
        changed.values[5 * 37 + 3] ^= 0x8001;
        let slot1 = crate::cpu::score::score_candidates(&changed, &scans, &candidates);
        assert_eq!(
            scorer
                .score(&ctx, 1, &changed, &scans, &candidates)
                .unwrap(),
            slot1
        );
        assert_eq!(
            grid_upload(scorer.slots[0].resident.as_ref(), &changed),
            GridUpload::Rows(5..6)
        );
        assert_eq!(
            scorer
                .score(&ctx, 0, &changed, &scans, &candidates)
                .unwrap(),
            slot1
        );
        assert_eq!(scorer.slots[0].resident.as_ref(), Some(&changed));
        assert_eq!(
            scorer.score(&ctx, 1, &g, &scans, &candidates).unwrap(),
            expect
        );
        let err = scorer
            .score(&ctx, LOOKUP_GRID_SLOTS, &g, &scans, &candidates)
            .unwrap_err();
        assert!(err.to_string().contains("slot 16"), "{err}");
    }
}
