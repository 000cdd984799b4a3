//! The engine on a device: the integer helpers of `common.wgsl` agree with `fixed.rs`,
//! the pool keeps to its budget, write-through and write-back keep their promises about
//! the host map, forgotten tiles stay forgotten, and faults leave the state the module
//! docs describe, through [`GpuMapper`] and through [`crate::Mapper`]. Every test first
//! asks [`gpu_support::gpu_or_skip`] (shared with the integration tests), so without an
//! adapter they say "skipped", and fail with `CONEGRID_REQUIRE_GPU=1`.

#[path = "../../tests/it/support/gpu.rs"]
pub(super) mod gpu_support;

use super::context::{AdapterPolicy, GpuContext, Probe};
use super::shaders;
use super::{Adapters, GpuMapper};
use crate::error::{Error, GpuError};
use gpu_support::gpu_or_skip;
use wgpu::util::DeviceExt;

/// A context on any adapter, as `BackendChoice::Gpu` picks it.
fn any_context() -> GpuContext {
    let policy = AdapterPolicy {
        probe: Probe::All,
        hardware_only: false,
    };
    GpuContext::new(None, policy, true).unwrap()
}

/// An engine for `config` on any adapter, with the quantizer's tables and model.
fn engine(config: &crate::MapperConfig, q: &crate::quantize::Quantizer) -> GpuMapper {
    GpuMapper::new(
        &config.gpu,
        &config.adapter,
        Adapters::Any,
        config.fusion,
        q.tables(),
        q.model(),
    )
    .unwrap()
}

/// Runs `cordic`, `weigh` and the cone's angular offset of `common.wgsl` on the GPU for
/// every input and returns `[bearing, magnitude, weigh(x, y & 511), off]` per input.
fn gpu_helpers(ctx: &GpuContext, inputs: &[(i32, i32, u32)]) -> Vec<[u32; 4]> {
    let kernel = r#"
@group(0) @binding(0) var<storage, read> input: array<vec4<i32>>;
@group(0) @binding(1) var<storage, read_write> output: array<vec4<u32>>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let i = id.x;
    if i >= arrayLength(&input) { return; }
    let v = input[i];
    let bm = cordic(v.x, v.y);
    let diff = bm.x - bitcast<u32>(v.z);
    let off = select(diff, 0u - diff, diff >= 0x80000000u);
    output[i] = vec4<u32>(bm.x, bm.y, bitcast<u32>(weigh(v.x, v.y & 511)), off);
}
"#;
    let data: Vec<[i32; 4]> = inputs
        .iter()
        .map(|&(x, y, axis)| [x, y, axis as i32, 0])
        .collect();
    run_kernel(ctx, kernel, &data, 64)
}

/// Runs `kernel` (with common.wgsl prepended) over `data`, one invocation per element in
/// workgroups of `wg`, and returns its output.
fn run_kernel(ctx: &GpuContext, kernel: &str, data: &[[i32; 4]], wg: u32) -> Vec<[u32; 4]> {
    let device = &ctx.device;
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("conegrid.test.kernel"),
        source: wgpu::ShaderSource::Wgsl(shaders::compose(kernel).into()),
    });
    let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("conegrid.test.kernel"),
        layout: None,
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    });
    let input = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("conegrid.test.input"),
        contents: bytemuck::cast_slice(data),
        usage: wgpu::BufferUsages::STORAGE,
    });
    let size = (data.len() * 16) as u64;
    let output = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("conegrid.test.output"),
        size,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    });
    let readback = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("conegrid.test.readback"),
        size,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let bg = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("conegrid.test.kernel"),
        layout: &pipeline.get_bind_group_layout(0),
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: input.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: output.as_entire_binding(),
            },
        ],
    });
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
        label: Some("conegrid.test.kernel"),
    });
    {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("conegrid.test.kernel"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &bg, &[]);
        pass.dispatch_workgroups((data.len() as u32).div_ceil(wg), 1, 1);
    }
    enc.copy_buffer_to_buffer(&output, 0, &readback, 0, size);
    ctx.queue.submit([enc.finish()]);
    readback
        .slice(..)
        .map_async(wgpu::MapMode::Read, |r| r.unwrap());
    ctx.wait("test").unwrap();
    let out: Vec<[u32; 4]> =
        bytemuck::cast_slice(&readback.slice(..).get_mapped_range().unwrap()).to_vec();
    out
}

#[test]
fn common_wgsl_helpers_match_fixed_rs_on_the_gpu() {
    if !gpu_or_skip("common_wgsl_helpers_match_fixed_rs_on_the_gpu") {
        return;
    }
    let ctx = any_context();
    let mut inputs = vec![
        (-13957, 5898, 2084117775u32),
        (-12165, 5642, 2084117775),
        (1, 0, 0),
        (0, 1, 0),
        (-1, 0, 0),
        (0, -1, 0),
        (-1, -1, 1 << 31),
        (1 << 20, -(1 << 20), 12345),
    ];
    let mut s = 0x1234_5678_9abc_def0u64;
    for _ in 0..20000 {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        let m = 1 << 21;
        let x = ((s & 0x3f_ffff) as i32 % m) - m / 2;
        let y = (((s >> 22) & 0x3f_ffff) as i32 % m) - m / 2;
        inputs.push((x, y, (s >> 32) as u32));
    }
    let out = gpu_helpers(&ctx, &inputs);
    for (&(x, y, axis), got) in inputs.iter().zip(&out) {
        let (bearing, magnitude) = crate::fixed::cordic(x, y);
        let off = (bearing.wrapping_sub(axis) as i32).unsigned_abs();
        let w = crate::fixed::weigh(x, y & 511);
        assert_eq!(
            *got,
            [bearing, magnitude as u32, w as u32, off],
            "cordic/weigh of ({x}, {y}), axis {axis}"
        );
    }
}

/// Runs a loop of `n` trips per invocation, then the shaders' loop-budget probe; returns
/// `(trips done, probe says ok)` per `n`.
fn loop_and_probe(ctx: &GpuContext, ns: &[u32]) -> Vec<(u32, bool)> {
    let kernel = r#"
@group(0) @binding(0) var<storage, read> input: array<vec4<i32>>;
@group(0) @binding(1) var<storage, read_write> output: array<vec4<u32>>;
@compute @workgroup_size(1)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let n = bitcast<u32>(input[id.x].x);
    var done = 0u;
    var acc = 0u;
    for (var i = 0u; i < n; i++) {
        acc = acc * 1664525u + 1013904223u;
        done += 1u;
    }
    let ok = loop_budget_left(bitcast<u32>(input[id.x].y));
    output[id.x] = vec4<u32>(done, select(0u, 1u, ok), acc, 0u);
}
"#;
    let out = run_kernel(
        ctx,
        kernel,
        &ns.iter().map(|&n| [n as i32, 2, 0, 0]).collect::<Vec<_>>(),
        1,
    );
    out.iter().map(|o| (o[0], o[1] == 1)).collect()
}

#[test]
fn a_cut_off_invocation_is_detected() {
    if !gpu_or_skip("a_cut_off_invocation_is_detected") {
        return;
    }
    let ctx = any_context();
    let ns = [10, 1000, 60000, 70000, 200000];
    for (&n, (done, ok)) in ns.iter().zip(loop_and_probe(&ctx, &ns)) {
        // Whatever the driver does, the probe never says "fine" for a cut-off loop.
        if ok {
            assert_eq!(
                done,
                n,
                "{}: a loop of {n} was cut off undetected",
                ctx.adapter_summary()
            );
        }
        println!(
            "{}: loop of {n}: {done} trips, budget left: {ok}",
            ctx.adapter_summary()
        );
    }
}

fn lidar_scans(n: usize) -> Vec<crate::scan::Scan> {
    (0..n)
        .map(|i| {
            let t = i as f64;
            crate::scan::Scan {
                pose: crate::scan::Pose2::new(-15.0 + 1.5 * t, 0.5 * t, 0.3 * t),
                sensor: 0,
                layout: None,
                line_max_range: None,
                time: None,
                ranges: (0..180)
                    .map(|b| {
                        Some(if b % 17 == 0 {
                            35.0
                        } else {
                            2.0 + (b % 13) as f32
                        })
                    })
                    .collect(),
            }
        })
        .collect()
}

#[test]
fn pool_stays_within_its_budget_and_sync_brings_everything_back() {
    if !gpu_or_skip("pool_stays_within_its_budget_and_sync_brings_everything_back") {
        return;
    }
    use crate::map::TileMap;
    let mut config = crate::MapperConfig::new(crate::sensor::Robot::preset("lidar").unwrap());
    config.gpu.pool_budget_bytes = 5 * 16384 + 100; // five tiles
    let cpu_config = {
        let mut c = config.clone();
        c.backend = crate::BackendChoice::Cpu;
        c
    };
    let mut cpu = crate::Mapper::new(cpu_config).unwrap();
    let q = cpu.quantizer().clone();
    let mut gpu = engine(&config, &q);
    assert_eq!(gpu.pool_capacity_tiles(), 5);
    let scans = lidar_scans(12);
    let mut map = TileMap::new();
    let mut updates = 0;
    for chunk in scans.chunks(3) {
        let mut beams = Vec::new();
        for s in chunk {
            let mut b = Vec::new();
            q.quantize_scan(s, &mut b, &mut Default::default()).unwrap();
            beams.push(b);
        }
        updates += gpu.insert_batch(&mut map, &beams).unwrap();
        assert!(gpu.resident_tiles() <= 5);
    }
    // Evicted tiles are already on the host; resident ones come back with the sync.
    assert!(gpu.resident_tiles() > 0);
    gpu.sync_to_host(&mut map).unwrap();
    cpu.insert(&scans).unwrap();
    assert_eq!(updates, cpu.stats().cell_updates);
    let cpu_map = cpu.map().unwrap();
    assert_eq!(map.observed_cells(), cpu_map.observed_cells());
    assert_eq!(
        map.tile_count(),
        cpu_map.tile_count(),
        "no empty tiles allocated"
    );
    // A second sync changes nothing, and the pool keeps working after it.
    gpu.sync_to_host(&mut map).unwrap();
    assert_eq!(map.observed_cells(), cpu_map.observed_cells());
}

/// Quantizes `scans` with `q`, one beam list per scan.
/// The lidar test configuration's quantizer and `scans` quantized by it.
fn lidar_quantized(
    scans: &[crate::scan::Scan],
) -> (
    crate::quantize::Quantizer,
    Vec<Vec<crate::quantize::QuantBeam>>,
) {
    let q = crate::Mapper::new(lidar_config())
        .unwrap()
        .quantizer()
        .clone();
    let beams = quantize(&q, scans);
    (q, beams)
}

fn quantize(
    q: &crate::quantize::Quantizer,
    scans: &[crate::scan::Scan],
) -> Vec<Vec<crate::quantize::QuantBeam>> {
    scans
        .iter()
        .map(|s| {
            let mut b = Vec::new();
            q.quantize_scan(s, &mut b, &mut Default::default()).unwrap();
            b
        })
        .collect()
}

fn lidar_config() -> crate::MapperConfig {
    crate::MapperConfig::new(crate::sensor::Robot::preset("lidar").unwrap())
}

/// Raw cells as `TileMap::observed_cells` lists them.
type Cells = Vec<((i32, i32), i32)>;

/// The CPU path's cells and counters after `scans`.
fn cpu_result(
    config: &crate::MapperConfig,
    scans: &[crate::scan::Scan],
) -> (Cells, crate::mapper::MapStats) {
    let mut c = config.clone();
    c.backend = crate::BackendChoice::Cpu;
    c.gpu.testing = Default::default();
    let mut m = crate::Mapper::new(c).unwrap();
    m.insert(scans).unwrap();
    (m.map().unwrap().observed_cells(), *m.stats())
}

#[test]
fn kernel_time_is_measured_where_supported_and_nothing_optional_is_needed() {
    if !gpu_or_skip("kernel_time_is_measured_where_supported_and_nothing_optional_is_needed") {
        return;
    }
    let scans = lidar_scans(6);
    let cpu = crate::Mapper::new(lidar_config()).unwrap();
    let q = cpu.quantizer().clone();
    let beams = quantize(&q, &scans);
    let (want, _) = cpu_result(&lidar_config(), &scans);
    for timestamps in [true, false] {
        let mut config = lidar_config();
        config.gpu.timestamps = timestamps;
        let mut gpu = engine(&config, &q);
        let supported = gpu.context().timestamps;
        println!(
            "{}: timestamps requested: {timestamps}, enabled: {supported}",
            gpu.adapter_summary()
        );
        if !timestamps {
            assert!(!supported);
            // The core path: the device has no optional feature at all.
            assert_eq!(gpu.context().device.features(), wgpu::Features::empty());
        }
        let mut map = crate::map::TileMap::new();
        assert_eq!(
            gpu.take_kernel_seconds().map(|_| ()),
            supported.then_some(())
        );
        gpu.insert_batch(&mut map, &beams[..3]).unwrap();
        gpu.insert_batch(&mut map, &beams[3..]).unwrap();
        match gpu.take_kernel_seconds() {
            Some(s) => {
                assert!(supported);
                println!("kernel seconds for 2 batches: {s}");
                assert!(s.is_finite() && (0.0..10.0).contains(&s), "{s}");
                assert_eq!(
                    gpu.take_kernel_seconds(),
                    Some(0.0),
                    "taking resets the sum"
                );
            }
            None => assert!(!supported),
        }
        gpu.sync_to_host(&mut map).unwrap();
        assert_eq!(map.observed_cells(), want);
    }
}

#[test]
fn clear_forgets_every_resident_tile() {
    if !gpu_or_skip("clear_forgets_every_resident_tile") {
        return;
    }
    let scans = lidar_scans(8);
    for write_through in [true, false] {
        let mut config = lidar_config();
        config.gpu.write_through = write_through;
        config.gpu.pool_budget_bytes = 6 * 16384; // evictions too
        let (q, beams) = lidar_quantized(&scans);
        let mut gpu = engine(&config, &q);
        let mut map = crate::map::TileMap::new();
        gpu.insert_batch(&mut map, &beams[..5]).unwrap();
        assert!(gpu.resident_tiles() > 0);
        gpu.clear().unwrap();
        assert_eq!(gpu.resident_tiles(), 0);
        assert!(gpu.host_is_current());
        // A new map from the last scans only: nothing of the old one comes back.
        let mut fresh = crate::map::TileMap::new();
        for chunk in beams[5..].chunks(1) {
            gpu.insert_batch(&mut fresh, chunk).unwrap();
        }
        gpu.sync_to_host(&mut fresh).unwrap();
        let (want, _) = cpu_result(&config, &scans[5..]);
        assert_eq!(
            fresh.observed_cells(),
            want,
            "write_through {write_through}"
        );
    }
    // Through the mapper, as `conegrid bench` uses it between passes.
    let mut config = lidar_config();
    config.backend = crate::BackendChoice::Gpu;
    let mut m = crate::Mapper::new(config.clone()).unwrap();
    let (want, want_stats) = cpu_result(&config, &scans);
    for _ in 0..2 {
        m.clear().unwrap();
        m.insert(&scans).unwrap();
        assert_eq!(m.map().unwrap().observed_cells(), want);
        assert_eq!(*m.stats(), want_stats);
    }
}

#[test]
fn write_through_keeps_the_host_map_current_after_every_batch() {
    if !gpu_or_skip("write_through_keeps_the_host_map_current_after_every_batch") {
        return;
    }
    let scans = lidar_scans(9);
    for (write_through, budget) in [(true, 1u64 << 30), (true, 5 * 16384), (false, 1 << 30)] {
        let mut config = lidar_config();
        config.gpu.write_through = write_through;
        config.gpu.pool_budget_bytes = budget;
        let mut cpu = crate::Mapper::new(lidar_config()).unwrap();
        let q = cpu.quantizer().clone();
        let beams = quantize(&q, &scans);
        let mut gpu = engine(&config, &q);
        assert_eq!(gpu.write_through(), write_through);
        let mut map = crate::map::TileMap::new();
        for (k, chunk) in beams.chunks(2).enumerate() {
            gpu.insert_batch(&mut map, chunk).unwrap();
            cpu.insert(&scans[2 * k..(2 * k + 2).min(scans.len())])
                .unwrap();
            let want = cpu.map().unwrap().observed_cells();
            if write_through {
                assert!(gpu.host_is_current());
                assert_eq!(map.observed_cells(), want, "host map after batch {k}");
            } else {
                assert!(
                    !gpu.host_is_current(),
                    "write-back keeps changes on the GPU"
                );
                gpu.sync_to_host(&mut map).unwrap();
                assert!(gpu.host_is_current(), "current right after the sync");
                assert_eq!(map.observed_cells(), want, "synced map after batch {k}");
            }
        }
    }
}

/// The injected fault: planned batch `after + 1` fails as a lost device would.
fn faulty(mut config: crate::MapperConfig, after: u64) -> crate::MapperConfig {
    config.gpu.testing.fault_after_batches = Some(after);
    config.batch_scans = 2;
    config
}

#[test]
fn gpu_engine_after_a_fault_holds_the_scans_before_the_failing_batch() {
    if !gpu_or_skip("gpu_engine_after_a_fault_holds_the_scans_before_the_failing_batch") {
        return;
    }
    let scans = lidar_scans(8);
    let (q, beams) = lidar_quantized(&scans);
    for (write_through, budget) in [(true, 1u64 << 30), (false, 1 << 30), (false, 0)] {
        let mut config = faulty(lidar_config(), 2);
        config.gpu.write_through = write_through;
        config.gpu.pool_budget_bytes = budget;
        let mut gpu = engine(&config, &q);
        let mut map = crate::map::TileMap::new();
        for chunk in beams[..4].chunks(2) {
            gpu.insert_batch(&mut map, chunk).unwrap();
        }
        let e = gpu.insert_batch(&mut map, &beams[4..6]).unwrap_err();
        println!("write_through {write_through}, budget {budget}: {e}");
        assert!(e.to_string().contains("injected fault"), "{e}");
        // Further batches fail; the host map is current with write-through (or with
        // nothing resident), and then holds exactly the first four scans.
        assert!(gpu.insert_batch(&mut map, &beams[6..]).is_err());
        let current = write_through || budget == 0;
        assert_eq!(gpu.host_is_current(), current);
        if current {
            gpu.sync_to_host(&mut map).unwrap();
            assert_eq!(map.observed_cells(), cpu_result(&config, &scans[..4]).0);
        } else {
            assert!(gpu.sync_to_host(&mut map).is_err());
        }
    }
}

#[test]
fn backend_gpu_returns_the_error_and_keeps_the_scans_before_it() {
    if !gpu_or_skip("backend_gpu_returns_the_error_and_keeps_the_scans_before_it") {
        return;
    }
    let scans = lidar_scans(8);
    let mut config = faulty(lidar_config(), 2);
    config.backend = crate::BackendChoice::Gpu;
    let mut m = crate::Mapper::new(config.clone()).unwrap();
    let e = m.insert(&scans).unwrap_err();
    println!("{e}");
    assert_eq!(e.index, 4, "batches of two: the third batch failed");
    assert!(
        matches!(e.error, Error::Gpu(GpuError::DeviceLost { .. })),
        "{e}"
    );
    assert!(m.backend_note().starts_with("gpu"), "no silent fallback");
    let (want, want_stats) = cpu_result(&config, &scans[..4]);
    assert_eq!(*m.stats(), {
        let mut s = want_stats;
        s.beams = m.stats().beams; // beams are counted by the quantizer, not the engine
        s
    });
    assert_eq!(m.map().unwrap().observed_cells(), want);
    // Write-back: the resident tiles are gone with the device, and the mapper says so.
    config.gpu.write_through = false;
    let mut m = crate::Mapper::new(config).unwrap();
    assert!(m.insert(&scans).is_err());
    let e = m.map().unwrap_err();
    assert!(
        matches!(
            e,
            Error::Gpu(GpuError::Stopped {
                host_is_current: false,
                ..
            })
        ),
        "{e}"
    );
    assert!(
        e.to_string().contains("stopped after an earlier failure"),
        "{e}"
    );
}

#[test]
fn backend_auto_falls_back_to_the_cpu_and_loses_nothing() {
    if !gpu_or_skip("backend_auto_falls_back_to_the_cpu_and_loses_nothing") {
        return;
    }
    let scans = lidar_scans(8);
    for (write_through, budget, falls_back) in [
        (true, 1u64 << 30, true),
        // Write-back with nothing resident: the host map is current, so auto can go on.
        (false, 0, true),
        // Write-back with dirty resident tiles: they are lost, so auto must fail.
        (false, 1 << 30, false),
    ] {
        let mut config = faulty(lidar_config(), 1);
        config.backend = crate::BackendChoice::Auto;
        config.gpu.testing.auto_accepts_software = true;
        config.gpu.write_through = write_through;
        config.gpu.pool_budget_bytes = budget;
        let mut m = crate::Mapper::new(config.clone()).unwrap();
        assert!(m.backend_note().starts_with("gpu"), "{}", m.backend_note());
        let adapter = m.adapter_name();
        let r = m.insert(&scans);
        println!(
            "write_through {write_through}, budget {budget}: {r:?}; {}",
            m.backend_note()
        );
        if falls_back {
            r.unwrap();
            assert!(m.backend_note().starts_with("cpu"), "{}", m.backend_note());
            assert!(
                m.backend_note().contains("injected fault"),
                "{}",
                m.backend_note()
            );
            let (want, want_stats) = cpu_result(&config, &scans);
            assert_eq!(*m.stats(), want_stats);
            assert_eq!(m.map().unwrap().observed_cells(), want);
            assert_eq!(m.take_kernel_seconds(), None);
            // One warning, returned rather than printed, naming the adapter.
            let notes = m.take_notes();
            assert_eq!(notes.len(), 1, "{notes:?}");
            assert!(notes[0].contains("continuing on the CPU path"), "{notes:?}");
            assert!(notes[0].contains("injected fault"), "{notes:?}");
            assert!(notes[0].contains(&adapter), "{notes:?}");
            assert!(m.take_notes().is_empty(), "taking empties the notes");
        } else {
            let e = r.unwrap_err();
            assert_eq!(e.index, 2);
            assert!(e.to_string().contains("cannot take over"), "{e}");
        }
    }
}

/// `map` without the tiles in `gone`, as a host dropping them (a rolling window) has it.
fn without(map: &crate::map::TileMap, gone: &[crate::map::TileCoord]) -> crate::map::TileMap {
    let mut kept = crate::map::TileMap::new();
    for t in map.tiles().iter().filter(|t| !gone.contains(&t.coord)) {
        let s = kept.slot_or_insert(t.coord);
        kept.set_tile_cells(s, t.cells.clone());
    }
    kept
}

#[test]
fn forgotten_tiles_are_neither_written_back_nor_reused() {
    if !gpu_or_skip("forgotten_tiles_are_neither_written_back_nor_reused") {
        return;
    }
    let scans = lidar_scans(8);
    let (q, beams) = lidar_quantized(&scans);
    let mut config = lidar_config();
    config.backend = crate::BackendChoice::Cpu;
    // The CPU path over the same window: the first scans, the west half dropped, the rest.
    let mut cpu = crate::Mapper::new(config.clone()).unwrap();
    cpu.insert(&scans[..4]).unwrap();
    let first = cpu.map().unwrap().clone();
    let gone: Vec<_> = first
        .tiles()
        .iter()
        .map(|t| t.coord)
        .filter(|c| c.0 < 0)
        .collect();
    assert!(!gone.is_empty() && gone.len() < first.tile_count());
    cpu.replace_map(without(&first, &gone)).unwrap();
    cpu.insert(&scans[4..]).unwrap();
    let want = cpu.map().unwrap().observed_cells();
    let (unwindowed, _) = cpu_result(&config, &scans);
    assert_ne!(
        want, unwindowed,
        "the later scans see the dropped tiles again"
    );
    for write_through in [true, false] {
        let mut config = lidar_config();
        config.gpu.write_through = write_through;
        let mut gpu = engine(&config, &q);
        let mut map = crate::map::TileMap::new();
        gpu.insert_batch(&mut map, &beams[..4]).unwrap();
        let resident = gpu.resident_tiles();
        gpu.forget_tiles(&gone);
        gpu.forget_tiles(&gone); // twice: nothing more to forget
        assert_eq!(gpu.resident_tiles(), resident - gone.len());
        // Write-back: the forgotten tiles' changes never reach the host.
        gpu.sync_to_host(&mut map).unwrap();
        let mut map = without(&map, &gone);
        assert_eq!(
            map.observed_cells(),
            without(&first, &gone).observed_cells(),
            "write_through {write_through}"
        );
        for chunk in beams[4..].chunks(2) {
            gpu.insert_batch(&mut map, chunk).unwrap();
        }
        gpu.sync_to_host(&mut map).unwrap();
        assert_eq!(map.observed_cells(), want, "write_through {write_through}");
    }
}

#[test]
fn binned_batches_split_by_tiles_give_the_cpu_result() {
    if !gpu_or_skip("binned_batches_split_by_tiles_give_the_cpu_result") {
        return;
    }
    let scans = lidar_scans(5);
    for write_through in [true, false] {
        let mut config = lidar_config();
        config.backend = crate::BackendChoice::Gpu;
        config.gpu.write_through = write_through;
        config.gpu.testing.max_binned_tiles = Some(3);
        let want = cpu_result(&config, &scans);
        let mut m = crate::Mapper::new(config).unwrap();
        m.insert(&scans).unwrap();
        let counts = m.take_gpu_counts().unwrap();
        assert!(counts.batches > 5, "split by tiles: {counts:?}");
        assert_eq!(m.stats().cell_updates, want.1.cell_updates);
        assert_eq!(
            m.map().unwrap().observed_cells(),
            want.0,
            "write_through {write_through}"
        );
    }
}

/// A scan whose hits crowd into one block, after earlier batches: with llvmpipe's loop
/// budget (forced here on any adapter) the block is cut into parts, consecutive
/// dispatches of the scan's one submission with its marks carried between them, to the
/// CPU's bits; the scans after it map as before.
#[test]
fn a_scan_over_the_loop_budget_is_cut_into_parts_after_earlier_batches() {
    if !gpu_or_skip("a_scan_over_the_loop_budget_is_cut_into_parts_after_earlier_batches") {
        return;
    }
    // The widest spread, and a scan whose 180 hits all land around the robot: one block
    // then takes 180 hits' spread squares, more steps than one invocation may loop.
    let mut scans = lidar_scans(6);
    let mut crowded = scans[0].clone();
    crowded.ranges = vec![Some(0.02); 180];
    scans.insert(4, crowded);
    for write_through in [true, false] {
        let mut config = lidar_config();
        config.spread = Some(crate::sensor::Spread {
            radius: crate::sensor::MAX_SPREAD_RADIUS,
            strength: 0.7,
        });
        config.backend = crate::BackendChoice::Gpu;
        config.gpu.write_through = write_through;
        config.gpu.testing.binned_batch_items = Some(1);
        config.gpu.testing.loop_budget = Some(super::binned::LOOP_BUDGET);
        let want = cpu_result(&config, &scans);
        let mut m = crate::Mapper::new(config).unwrap();
        m.insert(&scans).unwrap();
        let counts = m.take_gpu_counts().unwrap();
        // One submission per scan; one dispatch each but the crowded one's, which has
        // several.
        assert_eq!(counts.batches, scans.len() as u64, "{counts:?}");
        assert!(counts.dispatches > counts.batches, "{counts:?}");
        assert_eq!(m.stats().cell_updates, want.1.cell_updates);
        assert_eq!(
            m.map().unwrap().observed_cells(),
            want.0,
            "write_through {write_through}"
        );
    }
}

/// Blocks cut into parts under a budget far below llvmpipe's, so that most blocks of
/// cone scans with spread are: every fusion rule and the fuzzy filter, to the CPU's bits.
#[test]
fn blocks_cut_into_parts_give_the_cpu_result() {
    if !gpu_or_skip("blocks_cut_into_parts_give_the_cpu_result") {
        return;
    }
    use crate::model::Fusion;
    let spread = Some(crate::sensor::Spread {
        radius: 3,
        strength: 0.7,
    });
    let ring = |n: usize, max: f32| {
        (0..4)
            .map(|i| {
                let t = i as f64;
                crate::scan::Scan {
                    pose: crate::scan::Pose2::new(0.3 * t, -0.2 * t, 0.5 * t),
                    sensor: 0,
                    layout: None,
                    line_max_range: None,
                    time: None,
                    ranges: (0..n)
                        .map(|b| Some(max * (0.3 + 0.6 * ((b * 7 + i) % 10) as f32 / 10.0)))
                        .collect(),
                }
            })
            .collect::<Vec<_>>()
    };
    let fuzzy = crate::fuzzy::Filter::Fuzzy(crate::fuzzy::FuzzyModel::default());
    // Lidar blocks loop once per step, cone blocks some 86 times (the CORDIC and spread).
    for (preset, scans, budget) in [
        ("sonar16", ring(16, 3.0), 3_000),
        ("ir6", ring(6, 0.8), 3_000),
        ("lidar", lidar_scans(4), 600),
    ] {
        for (fusion, filter) in [
            (Fusion::Max, crate::fuzzy::Filter::Bayes),
            (Fusion::Sum, crate::fuzzy::Filter::Bayes),
            (Fusion::Carve, crate::fuzzy::Filter::Bayes),
            (Fusion::Max, fuzzy),
        ] {
            let mut config =
                crate::MapperConfig::new(crate::sensor::Robot::preset(preset).unwrap());
            config.fusion = fusion;
            config.filter = filter;
            config.spread = spread;
            config.backend = crate::BackendChoice::Gpu;
            config.gpu.testing.loop_budget = Some(budget);
            let want = cpu_result(&config, &scans);
            let mut m = crate::Mapper::new(config).unwrap();
            m.insert(&scans).unwrap();
            let counts = m.take_gpu_counts().unwrap();
            let name = format!("{preset} {fusion:?} {filter:?}: {counts:?}");
            assert!(counts.dispatches > counts.batches, "{name}");
            assert_eq!(counts.submissions, counts.batches, "{name}");
            assert_eq!(m.stats().cell_updates, want.1.cell_updates, "{name}");
            assert_eq!(m.map().unwrap().observed_cells(), want.0, "{name}");
        }
    }
}
