//! GPU-specific behaviour: the integer helpers of `common.wgsl` agree with `fixed.rs` on
//! the device, adapter choice and `auto`'s refusal of software adapters, errors instead
//! of panics. Every test first asks [`gpu_support::gpu_or_skip`].

#[path = "support/gpu.rs"]
mod gpu_support;

use conegrid::gpu::{shaders, GpuContext};
use gpu_support::gpu_or_skip;
use wgpu::util::DeviceExt;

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
    let ctx = GpuContext::new(None, false).unwrap();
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
        let (bearing, magnitude) = conegrid::fixed::cordic(x, y);
        let off = (bearing.wrapping_sub(axis) as i32).unsigned_abs();
        let w = conegrid::fixed::weigh(x, y & 511);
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
    let ctx = GpuContext::new(None, false).unwrap();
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

fn lidar_scans(n: usize) -> Vec<conegrid::scan::Scan> {
    (0..n)
        .map(|i| {
            let t = i as f64;
            conegrid::scan::Scan {
                pose: conegrid::scan::Pose2::new(-15.0 + 1.5 * t, 0.5 * t, 0.3 * t),
                sensor: 0,
                layout: None,
                line_max_range: None,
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
    use conegrid::gpu::GpuMapper;
    use conegrid::map::TileMap;
    let mut config = conegrid::MapperConfig::new(conegrid::sensor::Robot::preset("lidar").unwrap());
    config.gpu.pool_budget_bytes = 5 * 16384 + 100; // five tiles
    let cpu_config = {
        let mut c = config.clone();
        c.backend = conegrid::BackendChoice::Cpu;
        c
    };
    let mut cpu = conegrid::Mapper::new(cpu_config).unwrap();
    let q = cpu.quantizer().clone();
    let mut gpu = GpuMapper::new(&config, &q).unwrap();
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

#[test]
fn auto_uses_only_hardware_adapters() {
    if !gpu_or_skip("auto_uses_only_hardware_adapters") {
        return;
    }
    let wanted = std::env::var("WGPU_ADAPTER_NAME")
        .unwrap_or_default()
        .to_lowercase();
    let adapters: Vec<_> = conegrid::gpu::list_adapters()
        .into_iter()
        .filter(|a| a.name.to_lowercase().contains(&wanted))
        .collect();
    let mut config = conegrid::MapperConfig::new(conegrid::sensor::Robot::preset("lidar").unwrap());
    config.backend = conegrid::BackendChoice::Auto;
    let m = conegrid::Mapper::new(config).unwrap();
    let note = m.backend_note().to_string();
    println!("auto: {note}");
    if adapters.iter().any(|a| a.hardware) {
        assert!(note.starts_with("gpu"), "{note}");
    } else {
        assert!(note.starts_with("cpu"), "{note}");
        assert!(note.contains("software"), "the note says why: {note}");
    }
}

#[test]
fn adapters_are_listed_with_their_limits() {
    if !gpu_or_skip("adapters_are_listed_with_their_limits") {
        return;
    }
    let list = conegrid::gpu::list_adapters();
    assert!(!list.is_empty());
    for a in &list {
        let text = a.to_string();
        println!("{text}");
        assert!(text.contains(&a.name));
        assert!(text.contains("max storage buffer binding"));
        assert!(a.max_compute_workgroups_per_dimension >= 65535);
    }
}

#[test]
fn an_unknown_adapter_name_is_an_error_naming_the_adapters() {
    // No GPU needed: with or without adapters this must be an error, not a panic.
    let mut config = conegrid::MapperConfig::new(conegrid::sensor::Robot::preset("lidar").unwrap());
    config.backend = conegrid::BackendChoice::Gpu;
    config.adapter.name = Some("no-such-adapter-3f9a".into());
    match conegrid::Mapper::new(config) {
        Ok(_) => panic!("an adapter called no-such-adapter-3f9a exists?"),
        Err(e) => {
            let msg = e.to_string();
            println!("{msg}");
            assert!(matches!(e, conegrid::Error::Gpu(_)), "{msg}");
            assert!(
                msg.contains("no-such-adapter-3f9a") || msg.contains("no GPU adapter"),
                "{msg}"
            );
        }
    }
}
