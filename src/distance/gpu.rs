//! The distance transform on the GPU: `shaders/distance_columns.wgsl` (one invocation per
//! column) then `shaders/distance_rows.wgsl` (one per row), the same integer steps as
//! their CPU twins, so the field is the CPU's bit for bit (`tests/costmap.rs` compares
//! them with `assert_eq!`).
//!
//! A signed field is two passes of both stages: the outside distances, then the inside
//! ones written negated over the obstacle cells only. Every stage also counts its
//! finished invocations, so a driver that cuts long invocations off (llvmpipe stops a
//! workgroup after 65,535 loop iterations) gives an error, never a wrong field.
//! Buffers are kept between calls of the same size.

use super::{check_grid, DistanceField, DistanceOptions};
use crate::error::{Error, GpuError, Result};
use crate::gpu::context::{build_stage, storage, AdapterPolicy, GpuContext, Probe, StagePipeline};
use crate::gpu::shaders::{DISTANCE_COLUMNS, DISTANCE_ROWS};
use std::time::Instant;

/// The widest and tallest grid the GPU stages take: every term of the row stage then
/// fits an `i32`.
pub const MAX_GPU_SIDE: usize = 16384;

/// The parameters both stages read (`DistanceParams` in `shaders/common.wgsl`; its
/// layout is checked against naga's in `gpu::layout`).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct DistanceParams {
    pub width: u32,
    pub height: u32,
    pub cap: i32,
    pub invert: u32,
    pub signed_pass: u32,
    /// Always 2: `loop_budget_left`'s probe.
    pub probe: u32,
    pub pad1: u32,
    pub pad2: u32,
}

/// The buffers of one grid size.
struct Buffers {
    width: usize,
    height: usize,
    params: [wgpu::Buffer; 2],
    obstacles: wgpu::Buffer,
    g: wgpu::Buffer,
    s: wgpu::Buffer,
    t: wgpu::Buffer,
    squared: wgpu::Buffer,
    done: wgpu::Buffer,
    readback: wgpu::Buffer,
}

/// A GPU that computes distance fields.
pub struct GpuDistance {
    ctx: GpuContext,
    columns: StagePipeline,
    rows: StagePipeline,
    buffers: Option<Buffers>,
    last_kernel_seconds: Option<f64>,
}

impl GpuDistance {
    /// A context on the adapter `WGPU_ADAPTER_NAME` / `WGPU_BACKEND` pick (software ones
    /// included), with the two stages built.
    pub fn new() -> Result<GpuDistance> {
        let policy = AdapterPolicy {
            probe: Probe::All,
            hardware_only: false,
        };
        let ctx = GpuContext::new(None, policy, false)?;
        let entries = || {
            vec![
                storage(0, true),
                storage(1, true),
                storage(2, false),
                storage(3, false),
            ]
        };
        let invalid = |message: String| GpuError::InvalidShader {
            adapter: ctx.adapter_summary(),
            message,
        };
        let columns = build_stage(&ctx.device, DISTANCE_COLUMNS, entries()).map_err(invalid)?;
        let mut row_entries = vec![storage(0, true), storage(1, true), storage(2, true)];
        row_entries.extend((3..=6).map(|b| storage(b, false)));
        let rows = build_stage(&ctx.device, DISTANCE_ROWS, row_entries).map_err(invalid)?;
        ctx.check()?;
        Ok(GpuDistance {
            ctx,
            columns,
            rows,
            buffers: None,
            last_kernel_seconds: None,
        })
    }

    /// The adapter, `name (backend, type)`.
    pub fn adapter(&self) -> String {
        self.ctx.adapter_summary()
    }

    /// Seconds from the submission of the last transform's dispatches to their end
    /// (uploads and readback excluded).
    pub fn last_kernel_seconds(&self) -> Option<f64> {
        self.last_kernel_seconds
    }

    fn buffers(&mut self, width: usize, height: usize) -> Result<()> {
        if self
            .buffers
            .as_ref()
            .is_some_and(|b| b.width == width && b.height == height)
        {
            return Ok(());
        }
        self.buffers = None;
        use wgpu::BufferUsages as U;
        let cells = (width * height) as u64;
        let ctx = &self.ctx;
        let params = [
            ctx.buffer("conegrid.distance.params", 32, U::STORAGE | U::COPY_DST)?,
            ctx.buffer(
                "conegrid.distance.params_signed",
                32,
                U::STORAGE | U::COPY_DST,
            )?,
        ];
        self.buffers = Some(Buffers {
            width,
            height,
            params,
            obstacles: ctx.buffer(
                "conegrid.distance.obstacles",
                cells.div_ceil(4) * 4,
                U::STORAGE | U::COPY_DST,
            )?,
            g: ctx.buffer("conegrid.distance.g", cells * 4, U::STORAGE)?,
            s: ctx.buffer("conegrid.distance.s", cells * 4, U::STORAGE)?,
            t: ctx.buffer("conegrid.distance.t", cells * 4, U::STORAGE)?,
            squared: ctx.buffer(
                "conegrid.distance.squared",
                cells * 4,
                U::STORAGE | U::COPY_SRC,
            )?,
            done: ctx.buffer(
                "conegrid.distance.done",
                8,
                U::STORAGE | U::COPY_DST | U::COPY_SRC,
            )?,
            readback: ctx.buffer(
                "conegrid.distance.readback",
                cells * 4 + 8,
                U::MAP_READ | U::COPY_DST,
            )?,
        });
        Ok(())
    }

    /// The distance field of a `width × height` grid (obstacles non-zero), as
    /// [`super::transform`] computes it.
    ///
    /// Errors: [`Error::Config`] for a grid wider or taller than [`MAX_GPU_SIDE`] or a bad
    /// mask or cap; [`Error::Gpu`] when the device fails or cut a stage short.
    pub fn transform(
        &mut self,
        width: usize,
        height: usize,
        obstacles: &[u8],
        options: &DistanceOptions,
    ) -> Result<DistanceField> {
        check_grid(width, height, obstacles, options)?;
        if width > MAX_GPU_SIDE || height > MAX_GPU_SIDE {
            return Err(Error::Config(format!(
                "the GPU distance transform takes grids up to {MAX_GPU_SIDE} cells a side, got {width} x {height}"
            )));
        }
        if width == 0 || height == 0 {
            return super::transform(width, height, obstacles, options);
        }
        self.buffers(width, height)?;
        let b = self.buffers.as_ref().expect("just made");
        let ctx = &self.ctx;
        let params = |invert: bool| DistanceParams {
            width: width as u32,
            height: height as u32,
            cap: options.max_distance as i32,
            invert: invert as u32,
            signed_pass: invert as u32,
            probe: 2,
            pad1: 0,
            pad2: 0,
        };
        ctx.queue
            .write_buffer(&b.params[0], 0, bytemuck::bytes_of(&params(false)));
        ctx.queue
            .write_buffer(&b.params[1], 0, bytemuck::bytes_of(&params(true)));
        let mut padded = obstacles.to_vec();
        padded.resize(obstacles.len().div_ceil(4) * 4, 0);
        ctx.queue.write_buffer(&b.obstacles, 0, &padded);
        ctx.queue.write_buffer(&b.done, 0, &[0u8; 8]);
        let bind = |stage: &StagePipeline, buffers: &[&wgpu::Buffer]| {
            let entries: Vec<wgpu::BindGroupEntry> = buffers
                .iter()
                .enumerate()
                .map(|(k, buf)| wgpu::BindGroupEntry {
                    binding: k as u32,
                    resource: buf.as_entire_binding(),
                })
                .collect();
            ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(stage.stage.label),
                layout: &stage.bind_group_layout,
                entries: &entries,
            })
        };
        let passes: &[bool] = if options.signed {
            &[false, true]
        } else {
            &[false]
        };
        let groups: Vec<_> = passes
            .iter()
            .map(|&invert| {
                let p = &b.params[invert as usize];
                (
                    bind(&self.columns, &[p, &b.obstacles, &b.g, &b.done]),
                    bind(
                        &self.rows,
                        &[p, &b.obstacles, &b.g, &b.s, &b.t, &b.squared, &b.done],
                    ),
                )
            })
            .collect();
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("conegrid.distance"),
            });
        for (columns, rows) in &groups {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("conegrid.distance"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.columns.pipeline);
            pass.set_bind_group(0, columns, &[]);
            pass.dispatch_workgroups((width as u32).div_ceil(self.columns.workgroup), 1, 1);
            pass.set_pipeline(&self.rows.pipeline);
            pass.set_bind_group(0, rows, &[]);
            pass.dispatch_workgroups((height as u32).div_ceil(self.rows.workgroup), 1, 1);
        }
        ctx.wait("uploading the distance grid")?;
        let started = Instant::now();
        ctx.queue.submit([encoder.finish()]);
        ctx.wait("the distance transform")?;
        self.last_kernel_seconds = Some(started.elapsed().as_secs_f64());
        let bytes = (width * height * 4) as u64;
        let mut encoder = ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("conegrid.distance.readback"),
            });
        encoder.copy_buffer_to_buffer(&b.squared, 0, &b.readback, 0, bytes);
        encoder.copy_buffer_to_buffer(&b.done, 0, &b.readback, bytes, 8);
        ctx.queue.submit([encoder.finish()]);
        let slice = b.readback.slice(..bytes + 8);
        slice.map_async(wgpu::MapMode::Read, |_| {});
        ctx.wait("reading the distance field back")?;
        let (squared, done) = {
            let mapped = slice.get_mapped_range().map_err(|e| {
                ctx.fail(
                    crate::gpu::context::Kind::Wgpu,
                    format_args!("mapping the distance field: {e}"),
                )
            })?;
            let words: &[u32] = bytemuck::cast_slice(&mapped);
            let n = width * height;
            let squared: Vec<i32> = bytemuck::cast_slice(&words[..n]).to_vec();
            (squared, [words[n], words[n + 1]])
        };
        b.readback.unmap();
        let runs = passes.len() as u32;
        if done != [runs * width as u32, runs * height as u32] {
            return Err(ctx
                .fail(
                    crate::gpu::context::Kind::Planning,
                    format_args!(
                        "a {width} x {height} distance transform was cut short: {} of {} columns and {} of {} rows finished (llvmpipe stops a workgroup after 65,535 loop iterations)",
                        done[0], runs * width as u32, done[1], runs * height as u32
                    ),
                )
                .into());
        }
        Ok(DistanceField {
            width,
            height,
            max_distance: options.max_distance,
            squared,
        })
    }
}
