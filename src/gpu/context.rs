//! [`GpuContext`]: the one owner of the wgpu instance, adapter, device, queue, pipelines
//! and bind group layouts; adapter choice and the adapter report of `conegrid devices`.
//!
//! The standard wgpu variables are honoured: `WGPU_BACKEND` picks the backends,
//! `WGPU_ADAPTER_NAME` an adapter by name substring (after an explicit `AdapterChoice`), and
//! `WGPU_POWER_PREF` (`high`, `low`, `none`; default high) orders the rest. Every wgpu
//! error is turned into a [`GpuError`] naming the adapter; nothing here panics.
//!
//! Without `WGPU_BACKEND`, `BackendChoice::Auto` probes only the backends that can hold a
//! hardware adapter it would use (Vulkan, Metal, DX12): probing GL makes Mesa print
//! `error: XDG_RUNTIME_DIR is invalid ...` on a headless machine, and `auto` would rank
//! a GL adapter last anyway. `BackendChoice::Gpu` and `conegrid devices` probe every backend.

use super::binned::FuseVariant;
use super::shaders::{self, Stage};
use crate::error::GpuError;
use std::collections::HashMap;
use std::fmt;
use std::sync::{Arc, Mutex};

/// Results of this module and the engine.
pub(crate) type GpuResult<T> = std::result::Result<T, GpuError>;

/// Which backends to probe when `WGPU_BACKEND` does not say.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Probe {
    /// Vulkan, Metal and DX12: where `BackendChoice::Auto` finds hardware.
    Primary,
    /// Every backend wgpu has, GL included.
    All,
}

/// Which adapters may be chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct AdapterPolicy {
    pub probe: Probe,
    /// Refuse software adapters (llvmpipe, WARP, ...), for `BackendChoice::Auto`.
    pub hardware_only: bool,
}

/// What `conegrid devices` prints about one adapter.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub struct AdapterReport {
    /// The adapter's name as the driver reports it (what an adapter name is matched against).
    pub name: String,
    /// Vulkan, Metal, Dx12, Gl, ...
    pub backend: String,
    /// DiscreteGpu, IntegratedGpu, VirtualGpu, Cpu, Other.
    pub device_type: String,
    /// The driver's name.
    pub driver: String,
    /// The driver's version and build details.
    pub driver_info: String,
    /// Whether the auto backend would use it (software adapters are refused).
    pub hardware: bool,
    /// The largest storage buffer one binding may see, bytes (bounds the tile pool's chunks).
    pub max_storage_buffer_binding_size: u64,
    /// The largest buffer the device allocates, bytes.
    pub max_buffer_size: u64,
    /// The most workgroups one dispatch may have along each dimension.
    pub max_compute_workgroups_per_dimension: u32,
    /// The most storage buffers one shader may bind (the stages need several).
    pub max_storage_buffers_per_shader_stage: u32,
    /// The most invocations one workgroup may have.
    pub max_compute_invocations_per_workgroup: u32,
    /// Whether the adapter can time compute passes (`TIMESTAMP_QUERY`), which conegrid
    /// then uses for kernel times; nothing else depends on it.
    pub timestamp_query: bool,
}

impl AdapterReport {
    fn new(adapter: &wgpu::Adapter) -> Self {
        let info = adapter.get_info();
        let l = adapter.limits();
        AdapterReport {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: info.driver.clone(),
            driver_info: info.driver_info.clone(),
            hardware: info.device_type != wgpu::DeviceType::Cpu,
            max_storage_buffer_binding_size: l.max_storage_buffer_binding_size,
            max_buffer_size: l.max_buffer_size,
            max_compute_workgroups_per_dimension: l.max_compute_workgroups_per_dimension,
            max_storage_buffers_per_shader_stage: l.max_storage_buffers_per_shader_stage,
            max_compute_invocations_per_workgroup: l.max_compute_invocations_per_workgroup,
            timestamp_query: adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY),
        }
    }
}

fn mib(bytes: u64) -> String {
    if bytes >= 1 << 20 {
        format!("{} MiB", bytes >> 20)
    } else {
        format!("{bytes} B")
    }
}

impl fmt::Display for AdapterReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} ({}, {}{})",
            self.name,
            self.backend,
            self.device_type,
            if self.hardware {
                ""
            } else {
                ", software: not used by the auto backend"
            }
        )?;
        writeln!(f, "  driver: {} {}", self.driver, self.driver_info)?;
        writeln!(
            f,
            "  max storage buffer binding: {}, max buffer: {}",
            mib(self.max_storage_buffer_binding_size),
            mib(self.max_buffer_size)
        )?;
        writeln!(
            f,
            "  max workgroups per dimension: {}, storage buffers per stage: {}, invocations per workgroup: {}",
            self.max_compute_workgroups_per_dimension,
            self.max_storage_buffers_per_shader_stage,
            self.max_compute_invocations_per_workgroup
        )?;
        write!(
            f,
            "  kernel timing (timestamp queries): {}",
            if self.timestamp_query { "yes" } else { "no" }
        )
    }
}

/// An instance of the backends `WGPU_BACKEND` names, else of those `probe` says. Only
/// these are initialised, so an unwanted backend's driver is never even loaded.
fn instance(probe: Probe) -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle().with_env();
    desc.backends = wgpu::Backends::from_env().unwrap_or(match probe {
        Probe::Primary => wgpu::Backends::PRIMARY,
        Probe::All => wgpu::Backends::all(),
    });
    wgpu::Instance::new(desc)
}

/// Every adapter of the backends `WGPU_BACKEND` allows (all by default).
pub fn list_adapters() -> Vec<AdapterReport> {
    let inst = instance(Probe::All);
    pollster::block_on(inst.enumerate_adapters(wgpu::Backends::all()))
        .iter()
        .map(AdapterReport::new)
        .collect()
}

/// One compiled stage.
pub(crate) struct StagePipeline {
    pub stage: Stage,
    pub pipeline: wgpu::ComputePipeline,
    pub bind_group_layout: wgpu::BindGroupLayout,
    /// Invocations per workgroup, read from the parsed shader.
    pub workgroup: u32,
    /// The module and layout, for variants with other pipeline constants.
    module: wgpu::ShaderModule,
    layout: wgpu::PipelineLayout,
}

impl StagePipeline {
    /// The stage's pipeline with override constants `constants`, on the same layout.
    fn variant(&self, device: &wgpu::Device, constants: &[(&str, f64)]) -> wgpu::ComputePipeline {
        compute_pipeline(device, self.stage, &self.layout, &self.module, constants)
    }
}

/// Device-level errors reported outside an error scope (device loss, uncaptured errors).
#[derive(Default)]
struct Fault {
    lost: Option<String>,
    uncaptured: Option<(Kind, String)>,
}

/// The variant a wgpu error becomes (the adapter is added by [`GpuContext::fail`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kind {
    DeviceLost,
    OutOfMemory,
    Planning,
    Wgpu,
}

impl Kind {
    fn of(e: &wgpu::Error) -> Kind {
        match e {
            wgpu::Error::OutOfMemory { .. } => Kind::OutOfMemory,
            _ => Kind::Wgpu,
        }
    }

    fn error(self, adapter: String, message: String) -> GpuError {
        match self {
            Kind::DeviceLost => GpuError::DeviceLost { adapter, message },
            Kind::OutOfMemory => GpuError::OutOfMemory { adapter, message },
            Kind::Planning => GpuError::Planning { adapter, message },
            Kind::Wgpu => GpuError::Wgpu { adapter, message },
        }
    }
}

/// The GPU state every batch uses, built once.
pub(crate) struct GpuContext {
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    /// `conegrid.score`, for scan matching ([`super::score`]).
    pub score: StagePipeline,
    /// The mapping stage (`shaders/fuse.wgsl`, the binned pipeline), built as the variant
    /// for rays with `max` fusion and no spread; [`GpuContext::fuse_pipeline`] builds the
    /// others.
    pub fuse: StagePipeline,
    fuse_variants: Mutex<HashMap<FuseVariant, wgpu::ComputePipeline>>,
    /// Whether `TIMESTAMP_QUERY` was enabled on the device (the only optional feature
    /// conegrid asks for, and only where the adapter has it).
    pub timestamps: bool,
    fault: Arc<Mutex<Fault>>,
    // Kept last so it is dropped after the device.
    _instance: wgpu::Instance,
}

/// The order `WGPU_POWER_PREF` asks for (lower is better).
fn rank(info: &wgpu::AdapterInfo, pref: wgpu::PowerPreference) -> (u8, u8) {
    use wgpu::DeviceType as D;
    let ty = match (pref, info.device_type) {
        (wgpu::PowerPreference::LowPower, D::IntegratedGpu) => 0,
        (wgpu::PowerPreference::LowPower, D::DiscreteGpu) => 1,
        (wgpu::PowerPreference::None, D::Cpu) => 4,
        (wgpu::PowerPreference::None, _) => 0,
        (_, D::DiscreteGpu) => 0,
        (_, D::IntegratedGpu) => 1,
        (_, D::VirtualGpu) => 2,
        (_, D::Other) => 3,
        (_, D::Cpu) => 4,
    };
    // The GL backend is the last resort for compute.
    let backend = match info.backend {
        wgpu::Backend::Gl => 1,
        _ => 0,
    };
    (ty, backend)
}

/// Whether an adapter of `name` and `driver` is llvmpipe (on Vulkan, lavapipe: name
/// "llvmpipe (LLVM 15.0.6, 256 bits)", driver "llvmpipe"; on GL the same name).
fn llvmpipe(name: &str, driver: &str) -> bool {
    [name, driver]
        .iter()
        .any(|s| s.to_ascii_lowercase().contains("llvmpipe"))
}

fn is_llvmpipe(info: &wgpu::AdapterInfo) -> bool {
    llvmpipe(&info.name, &info.driver)
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    format!("{} ({:?}, {:?})", info.name, info.backend, info.device_type)
}

impl GpuContext {
    /// Picks an adapter and builds the device and pipelines.
    ///
    /// `name`: a case-insensitive substring of the adapter name (`AdapterChoice`); without
    /// it `WGPU_ADAPTER_NAME` is used; without that the adapters are ordered by
    /// `WGPU_POWER_PREF` (high performance by default). `policy` says which backends to
    /// probe and whether software adapters such as llvmpipe are refused (for
    /// `BackendChoice::Auto`). `timestamps: false` asks for no optional feature at all, as on an adapter
    /// without them; else timestamp queries are enabled where the adapter supports them.
    pub fn new(
        name: Option<&str>,
        policy: AdapterPolicy,
        timestamps: bool,
    ) -> GpuResult<GpuContext> {
        let inst = instance(policy.probe);
        let adapters = pollster::block_on(inst.enumerate_adapters(wgpu::Backends::all()));
        let no_adapter = |message: String| GpuError::NoAdapter { message };
        if adapters.is_empty() {
            return Err(no_adapter(format!(
                "no GPU adapter found{}",
                match std::env::var("WGPU_BACKEND") {
                    Ok(b) => format!(" for WGPU_BACKEND={b}"),
                    Err(_) if policy.probe == Probe::Primary =>
                        " (Vulkan, Metal or DX12; WGPU_BACKEND=gl to try GL)".to_string(),
                    Err(_) => String::new(),
                }
            )));
        }
        let env_name = std::env::var("WGPU_ADAPTER_NAME")
            .ok()
            .filter(|s| !s.is_empty());
        let (wanted, source) = match (name, env_name.as_deref()) {
            (Some(n), _) => (Some(n.to_string()), "the requested adapter"),
            (None, Some(n)) => (Some(n.to_string()), "WGPU_ADAPTER_NAME"),
            (None, None) => (None, ""),
        };
        let all: Vec<String> = adapters.iter().map(|a| describe(&a.get_info())).collect();
        let mut candidates: Vec<wgpu::Adapter> = match &wanted {
            Some(name) => {
                let w = name.to_lowercase();
                let c: Vec<_> = adapters
                    .into_iter()
                    .filter(|a| a.get_info().name.to_lowercase().contains(&w))
                    .collect();
                if c.is_empty() {
                    return Err(no_adapter(format!(
                        "no adapter name contains {name:?} ({source}); adapters: {}",
                        all.join("; ")
                    )));
                }
                c
            }
            None => adapters,
        };
        if policy.hardware_only {
            let before = candidates.len();
            candidates.retain(|a| a.get_info().device_type != wgpu::DeviceType::Cpu);
            if candidates.is_empty() {
                return Err(no_adapter(format!(
                    "only software adapters found ({}); auto does not use them{}",
                    all.join("; "),
                    if before > 0 {
                        "; the gpu backend uses one anyway"
                    } else {
                        ""
                    }
                )));
            }
        }
        let pref =
            wgpu::PowerPreference::from_env().unwrap_or(wgpu::PowerPreference::HighPerformance);
        candidates.sort_by_key(|a| rank(&a.get_info(), pref));
        let adapter = candidates.swap_remove(0);
        Self::with_adapter(inst, adapter, timestamps)
    }

    fn with_adapter(
        inst: wgpu::Instance,
        adapter: wgpu::Adapter,
        timestamps: bool,
    ) -> GpuResult<GpuContext> {
        let info = adapter.get_info();
        let who = describe(&info);
        let have = adapter.limits();
        // WebGPU-class requirements only; larger buffers where the adapter allows them.
        let mut required = wgpu::Limits::downlevel_defaults();
        required.max_storage_buffers_per_shader_stage = 8;
        required.max_storage_buffer_binding_size = have.max_storage_buffer_binding_size;
        required.max_buffer_size = have.max_buffer_size;
        // The only optional feature, and only for kernel timing: everything else runs on
        // the WebGPU core.
        let timestamps = timestamps && adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let required_features = if timestamps {
            wgpu::Features::TIMESTAMP_QUERY
        } else {
            wgpu::Features::empty()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("conegrid.device"),
            required_features,
            required_limits: required.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Wgpu {
            adapter: who.clone(),
            message: format!("cannot open the device: {e}"),
        })?;
        let fault = Arc::new(Mutex::new(Fault::default()));
        {
            let f = fault.clone();
            device.set_device_lost_callback(move |reason, message| {
                if let Ok(mut f) = f.lock() {
                    f.lost = Some(format!("device lost ({reason:?}): {message}"));
                }
            });
            let f = fault.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                if let Ok(mut f) = f.lock() {
                    f.uncaptured
                        .get_or_insert_with(|| (Kind::of(&e), e.to_string()));
                }
            }));
        }
        let (score, fuse) = {
            let scope = Scopes::push(&device);
            let score = build_stage(&device, shaders::SCORE, super::score::entries());
            let fuse = build_stage_with(
                &device,
                shaders::FUSE,
                fuse_entries(),
                &FUSE_EAGER.constants(),
            );
            let shader_error = |message: String| GpuError::InvalidShader {
                adapter: who.clone(),
                message,
            };
            if let Err((_, e)) = scope.pop() {
                return Err(shader_error(format!("building the pipelines: {e}")));
            }
            (score.map_err(shader_error)?, fuse.map_err(shader_error)?)
        };
        let fuse_eager_pipeline = fuse.pipeline.clone();
        let ctx = GpuContext {
            info,
            limits: required,
            device,
            queue,
            score,
            fuse,
            fuse_variants: Mutex::new(HashMap::from([(FUSE_EAGER, fuse_eager_pipeline)])),
            timestamps,
            fault,
            _instance: inst,
        };
        ctx.check()?;
        Ok(ctx)
    }

    /// The pipeline of `shaders/fuse.wgsl` for `variant`, built on first use (on
    /// llvmpipe a build takes a noticeable fraction of a second, so only the variants a
    /// run needs are built).
    pub fn fuse_pipeline(&self, variant: FuseVariant) -> GpuResult<wgpu::ComputePipeline> {
        let mut built = self
            .fuse_variants
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        if let Some(p) = built.get(&variant) {
            return Ok(p.clone());
        }
        let scope = Scopes::push(&self.device);
        let pipeline = self.fuse.variant(&self.device, &variant.constants());
        if let Err((_, e)) = scope.pop() {
            return Err(GpuError::InvalidShader {
                adapter: self.adapter_summary(),
                message: format!("building the fuse pipeline {variant:?}: {e}"),
            });
        }
        built.insert(variant, pipeline.clone());
        Ok(pipeline)
    }

    /// `name (backend, type)` of the adapter in use.
    pub fn adapter_summary(&self) -> String {
        describe(&self.info)
    }

    /// Whether the adapter is llvmpipe (Mesa's software rasterizer, lavapipe on Vulkan),
    /// whose shader compiler stops a workgroup after 65,535 loop iterations in all: the
    /// only adapter whose submissions the binned planner bounds by loop iterations
    /// ([`super::binned::LOOP_BUDGET`]). On any other adapter the shaders' loop-budget
    /// probe still reports a cut-off invocation, so a driver with a limit of its own
    /// fails a batch instead of losing cells.
    pub fn loop_limited(&self) -> bool {
        is_llvmpipe(&self.info)
    }

    /// A [`GpuError`] of variant `kind` naming the adapter.
    pub fn fail(&self, kind: Kind, what: impl fmt::Display) -> GpuError {
        kind.error(self.adapter_summary(), what.to_string())
    }

    /// Fails if the device was lost or reported an error outside an error scope.
    pub fn check(&self) -> GpuResult<()> {
        let f = self
            .fault
            .lock()
            .map_err(|_| self.fail(Kind::Wgpu, "error state poisoned"))?;
        if let Some(m) = &f.lost {
            return Err(self.fail(Kind::DeviceLost, m));
        }
        if let Some((kind, m)) = &f.uncaptured {
            return Err(self.fail(*kind, m));
        }
        Ok(())
    }

    /// Runs `f` inside out-of-memory and validation error scopes; any error they catch,
    /// or a device loss, becomes a [`GpuError`] saying what was being done.
    pub fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> GpuResult<T> {
        let scope = Scopes::push(&self.device);
        let out = f();
        scope
            .pop()
            .map_err(|(kind, e)| self.fail(kind, format_args!("{what}: {e}")))?;
        self.check().map_err(|e| e.doing(what))?;
        Ok(out)
    }

    /// Blocks until the queue is idle.
    pub fn wait(&self, what: &str) -> GpuResult<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| self.fail(Kind::Wgpu, format_args!("{what}: {e}")))?;
        self.check()
    }

    /// Labelled buffer creation inside error scopes.
    pub fn buffer(
        &self,
        label: &str,
        size: u64,
        usage: wgpu::BufferUsages,
    ) -> GpuResult<wgpu::Buffer> {
        if size > self.limits.max_buffer_size {
            return Err(self.fail(
                Kind::Planning,
                format_args!(
                    "{label}: {size} bytes exceed the adapter's max buffer size {}",
                    self.limits.max_buffer_size
                ),
            ));
        }
        self.scoped(&format!("allocating {label} ({size} bytes)"), || {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        })
    }
}

/// An out-of-memory scope with a validation scope inside it.
struct Scopes {
    oom: wgpu::ErrorScopeGuard,
    validation: wgpu::ErrorScopeGuard,
}

impl Scopes {
    fn push(device: &wgpu::Device) -> Scopes {
        let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        Scopes { oom, validation }
    }

    fn pop(self) -> std::result::Result<(), (Kind, String)> {
        let v = pollster::block_on(self.validation.pop());
        let o = pollster::block_on(self.oom.pop());
        match (o, v) {
            (Some(e), _) => Err((Kind::OutOfMemory, format!("out of GPU memory: {e}"))),
            (None, Some(e)) => Err((Kind::Wgpu, e.to_string())),
            (None, None) => Ok(()),
        }
    }
}

pub(crate) fn storage(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

/// Binding 0: a stage's parameters of `bytes` (uniform, at a dynamic offset).
pub(crate) fn params_entry(bytes: u64) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding: 0,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: true,
            min_binding_size: wgpu::BufferSize::new(bytes),
        },
        count: None,
    }
}

/// `shaders/fuse.wgsl`: params (one per part, at a dynamic offset), beams, tables,
/// blocks, items, work, counters, carry.
fn fuse_entries() -> Vec<wgpu::BindGroupLayoutEntry> {
    let params = params_entry(std::mem::size_of::<super::binned::FuseParams>() as u64);
    let mut entries = vec![params];
    entries.extend((1..=4).map(|b| storage(b, true)));
    entries.extend((5..=7).map(|b| storage(b, false)));
    entries
}

/// The variant of the fuse stage built with the context: rays, `max` fusion, no spread
/// (the default mapping of a lidar log).
const FUSE_EAGER: FuseVariant = FuseVariant {
    fusion: super::layout::FUSION_MAX,
    cones: false,
    spread: false,
    carry: false,
};

/// Builds one stage's pipeline; an error is the message of a
/// [`GpuError::InvalidShader`].
fn build_stage(
    device: &wgpu::Device,
    stage: Stage,
    entries: Vec<wgpu::BindGroupLayoutEntry>,
) -> Result<StagePipeline, String> {
    build_stage_with(device, stage, entries, &[])
}

/// A stage's pipeline for `entries`, with override constants `constants`.
fn build_stage_with(
    device: &wgpu::Device,
    stage: Stage,
    entries: Vec<wgpu::BindGroupLayoutEntry>,
    constants: &[(&str, f64)],
) -> Result<StagePipeline, String> {
    let module = stage.parse()?;
    let workgroup = shaders::workgroup_invocations(&module, shaders::ENTRY_POINT)
        .ok_or_else(|| format!("shaders/{}.wgsl has no entry point main", stage.name))?;
    let source = stage.full_source();
    let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(stage.label),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    });
    let bind_group_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(stage.label),
        entries: &entries,
    });
    let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(stage.label),
        bind_group_layouts: &[Some(&bind_group_layout)],
        immediate_size: 0,
    });
    let pipeline = compute_pipeline(device, stage, &layout, &shader, constants);
    Ok(StagePipeline {
        stage,
        pipeline,
        bind_group_layout,
        workgroup,
        module: shader,
        layout,
    })
}

fn compute_pipeline(
    device: &wgpu::Device,
    stage: Stage,
    layout: &wgpu::PipelineLayout,
    module: &wgpu::ShaderModule,
    constants: &[(&str, f64)],
) -> wgpu::ComputePipeline {
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(stage.label),
        layout: Some(layout),
        module,
        entry_point: Some(shaders::ENTRY_POINT),
        compilation_options: wgpu::PipelineCompilationOptions {
            constants,
            ..Default::default()
        },
        cache: None,
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn only_llvmpipe_is_loop_limited() {
        use super::llvmpipe;
        assert!(llvmpipe("llvmpipe (LLVM 15.0.6, 256 bits)", "llvmpipe"));
        assert!(llvmpipe("LLVMPIPE (LLVM 19.1.7, 256 bits)", ""));
        assert!(!llvmpipe("NVIDIA H100 80GB HBM3", "NVIDIA"));
        assert!(!llvmpipe("Microsoft Basic Render Driver", ""));
        assert!(!llvmpipe("AMD Radeon Graphics (RADV PHOENIX)", "radv"));
    }
}
