//! GPU-specific behaviour: the integer helpers of `common.wgsl` agree with `fixed.rs` on
//! the device, adapter choice and `auto`'s refusal of software adapters, errors instead
//! of panics. Every test first asks [`gpu_support::gpu_or_skip`].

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
    let device = &ctx.device;
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("conegrid.test.helpers"),
        source: wgpu::ShaderSource::Wgsl(shaders::compose(kernel).into()),
    });
    let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("conegrid.test.helpers"),
        layout: None,
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    });
    let data: Vec<[i32; 4]> = inputs
        .iter()
        .map(|&(x, y, axis)| [x, y, axis as i32, 0])
        .collect();
    let input = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("conegrid.test.input"),
        contents: bytemuck::cast_slice(&data),
        usage: wgpu::BufferUsages::STORAGE,
    });
    let size = (inputs.len() * 16) as u64;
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
        label: Some("conegrid.test.helpers"),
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
        label: Some("conegrid.test.helpers"),
    });
    {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("conegrid.test.helpers"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &bg, &[]);
        pass.dispatch_workgroups((inputs.len() as u32).div_ceil(64), 1, 1);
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
