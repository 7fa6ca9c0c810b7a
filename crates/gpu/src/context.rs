//! Adapter selection and the device the engine runs on.

use std::collections::HashMap;
use std::fmt;
use std::sync::Mutex;

use bytemuck::Pod;
use wgpu::util::DeviceExt;

use crate::{GpuBuf, Variant, WG};

/// Size of a buffer of no elements. A binding must hold at least one element of the
/// array type its shader declares (a `vec4<f32>` is 16 bytes, the solvers' structs more),
/// whatever Rust element type the host gave it; 256 bytes covers every one the engine
/// declares, so an empty particle set binds like any other.
pub const EMPTY_BUFFER_BYTES: u64 = 256;

/// Environment variable that forces an adapter: `auto`, `gpu`, `software` or a name substring.
pub const ADAPTER_ENV: &str = "LF_ADAPTER";

/// Which adapter to run on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum AdapterChoice {
    /// A real GPU when one is present, else the software adapter.
    Auto,
    /// A discrete, integrated or virtual GPU; an error if there is none.
    Gpu,
    /// A software (CPU) adapter such as Mesa lavapipe.
    Software,
    /// The first adapter whose name contains this text (case-insensitive).
    Named(String),
}

impl AdapterChoice {
    /// Parses `auto`, `gpu`, `software` (or `cpu`), anything else is a name.
    pub fn parse(s: &str) -> Self {
        match s.trim().to_ascii_lowercase().as_str() {
            "" | "auto" => Self::Auto,
            "gpu" => Self::Gpu,
            "software" | "cpu" | "lavapipe" => Self::Software,
            _ => Self::Named(s.trim().to_string()),
        }
    }

    /// The explicit choice if given, else `$LF_ADAPTER`, else `Auto`.
    pub fn resolve(explicit: Option<&str>) -> Self {
        match explicit {
            Some(s) => Self::parse(s),
            None => std::env::var(ADAPTER_ENV)
                .map(|s| Self::parse(&s))
                .unwrap_or(Self::Auto),
        }
    }
}

impl fmt::Display for AdapterChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            AdapterChoice::Auto => write!(f, "auto"),
            AdapterChoice::Gpu => write!(f, "gpu"),
            AdapterChoice::Software => write!(f, "software"),
            AdapterChoice::Named(n) => write!(f, "`{n}`"),
        }
    }
}

#[derive(Debug)]
pub enum GpuError {
    NoAdapter {
        wanted: AdapterChoice,
        available: Vec<String>,
    },
    Device {
        adapter: String,
        message: String,
    },
}

impl fmt::Display for GpuError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GpuError::NoAdapter { wanted, available } => {
                write!(
                    f,
                    "no adapter matches {wanted} (set --adapter or {ADAPTER_ENV}); "
                )?;
                if available.is_empty() {
                    write!(
                        f,
                        "wgpu found no adapter at all: install a Vulkan driver, e.g. Debian's \
                         mesa-vulkan-drivers for the software adapter"
                    )
                } else {
                    write!(f, "available: {}", available.join(", "))
                }
            }
            GpuError::Device { adapter, message } => {
                write!(
                    f,
                    "could not create a device on adapter {adapter}: {message}"
                )
            }
        }
    }
}

impl std::error::Error for GpuError {}

/// Why a buffer could not be read back to the host.
#[derive(Debug, thiserror::Error)]
pub enum ReadbackError {
    #[error("the device was lost while waiting for a readback: {0}")]
    Poll(#[from] wgpu::PollError),
    #[error("{pending} buffer maps did not complete within 60 s")]
    Timeout { pending: usize },
    #[error("mapping a buffer for reading failed: {0}")]
    Map(#[from] wgpu::BufferAsyncError),
    #[error("viewing a mapped buffer failed: {0}")]
    View(#[from] wgpu::MapRangeError),
}

/// A device and queue plus the engine's pipeline cache.
pub struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    /// Keyed by everything a pipeline is composed from, owned.
    pipelines: Mutex<HashMap<(Variant, String), wgpu::ComputePipeline>>,
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    format!(
        "{} ({:?}, {:?}, {})",
        info.name, info.device_type, info.backend, info.driver_info
    )
}

fn is_gpu(t: wgpu::DeviceType) -> bool {
    matches!(
        t,
        wgpu::DeviceType::DiscreteGpu
            | wgpu::DeviceType::IntegratedGpu
            | wgpu::DeviceType::VirtualGpu
    )
}

fn instance() -> (wgpu::Instance, wgpu::Backends) {
    let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY);
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = backends;
    (wgpu::Instance::new(desc), backends)
}

/// Every adapter wgpu can see, described in words.
pub fn list_adapters() -> Vec<String> {
    let (instance, backends) = instance();
    pollster::block_on(instance.enumerate_adapters(backends))
        .iter()
        .map(|a| describe(&a.get_info()))
        .collect()
}

impl Gpu {
    /// Opens the adapter `choice` names. Prefers discrete over integrated GPUs.
    pub fn new(choice: &AdapterChoice) -> Result<Self, GpuError> {
        Self::new_nth(choice, 0)
    }

    /// [`Self::new`], taking the `nth` (modulo their count) of the matching adapters of
    /// the best kind present: rank r of a multi-GPU node opens GPU r mod count, never a
    /// software adapter beside them.
    pub fn new_nth(choice: &AdapterChoice, nth: usize) -> Result<Self, GpuError> {
        let (instance, backends) = instance();
        let adapters = pollster::block_on(instance.enumerate_adapters(backends));
        let rank = |a: &wgpu::Adapter| match a.get_info().device_type {
            wgpu::DeviceType::DiscreteGpu => 0,
            wgpu::DeviceType::IntegratedGpu => 1,
            wgpu::DeviceType::VirtualGpu => 2,
            wgpu::DeviceType::Cpu => 3,
            wgpu::DeviceType::Other => 4,
        };
        let mut sorted: Vec<&wgpu::Adapter> = adapters.iter().collect();
        sorted.sort_by_key(|a| rank(a));
        let matching: Vec<&wgpu::Adapter> = sorted
            .iter()
            .copied()
            .filter(|a| {
                let info = a.get_info();
                match choice {
                    AdapterChoice::Auto => {
                        is_gpu(info.device_type) || info.device_type == wgpu::DeviceType::Cpu
                    }
                    AdapterChoice::Gpu => is_gpu(info.device_type),
                    AdapterChoice::Software => info.device_type == wgpu::DeviceType::Cpu,
                    AdapterChoice::Named(n) => info.name.to_lowercase().contains(&n.to_lowercase()),
                }
            })
            .collect();
        let best: Vec<&wgpu::Adapter> = match matching.first() {
            Some(first) => matching
                .iter()
                .copied()
                .filter(|a| rank(a) == rank(first))
                .collect(),
            None => Vec::new(),
        };
        let pick = (!best.is_empty()).then(|| best[nth % best.len()]);
        let Some(adapter) = pick else {
            return Err(GpuError::NoAdapter {
                wanted: choice.clone(),
                available: adapters.iter().map(|a| describe(&a.get_info())).collect(),
            });
        };
        let info = adapter.get_info();
        let have = adapter.limits();
        // Ask for the large-buffer limits the adapter has; everything else stays default.
        let limits = wgpu::Limits {
            max_storage_buffer_binding_size: have.max_storage_buffer_binding_size.min(1 << 30),
            max_buffer_size: have.max_buffer_size.min(1 << 32),
            max_uniform_buffer_binding_size: have.max_uniform_buffer_binding_size.min(1 << 30),
            max_storage_buffers_per_shader_stage: have.max_storage_buffers_per_shader_stage.min(16),
            max_bind_groups: have.max_bind_groups.min(4),
            ..wgpu::Limits::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("lfluids"),
            // Subgroups where the adapter has them: the software GEMM shares its B loads
            // across a subgroup (`Gpu::subgroup_size`).
            required_features: adapter.features() & wgpu::Features::SUBGROUP,
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|e| GpuError::Device {
            adapter: describe(&info),
            message: e.to_string(),
        })?;
        Ok(Self::from_device(device, queue, info))
    }

    /// Wraps a device that another wgpu application already owns.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue, info: wgpu::AdapterInfo) -> Self {
        Self {
            device,
            queue,
            info,
            pipelines: Mutex::new(HashMap::new()),
        }
    }

    /// The adapter in words, for the line every command prints.
    pub fn describe(&self) -> String {
        describe(&self.info)
    }

    /// True on a software adapter (lavapipe): kernels pick their CPU-friendly variants.
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    /// The subgroup size when the device has subgroup operations and the adapter runs
    /// compute shaders at one fixed size that divides a 64-invocation workgroup (lavapipe:
    /// 8 lanes of 256-bit SIMD); kernels that exchange values across a subgroup are
    /// compiled for that size and need it to be fixed.
    pub fn subgroup_size(&self) -> Option<u32> {
        let (lo, hi) = (self.info.subgroup_min_size, self.info.subgroup_max_size);
        (self.device.features().contains(wgpu::Features::SUBGROUP)
            && lo == hi
            && lo.is_power_of_two()
            && lo <= 64)
            .then_some(lo)
    }

    /// Largest storage binding in bytes; bigger work is chunked to fit.
    pub fn max_binding_bytes(&self) -> u64 {
        self.device.limits().max_storage_buffer_binding_size
    }

    /// The compute pipeline for `entry` of `shader` (a [`crate::Shader`] or a
    /// [`Variant`]), composed and compiled once per device. Panics when the variant does
    /// not compose: the `shader_variants_validate` tests compose every variant beforehand.
    pub fn pipeline<S>(&self, shader: &S, entry: &str) -> wgpu::ComputePipeline
    where
        S: Clone + Into<Variant>,
    {
        let variant: Variant = shader.clone().into();
        let mut cache = self.pipelines.lock().unwrap();
        let key = (variant.clone(), entry.to_string());
        cache
            .entry(key)
            .or_insert_with(|| {
                let source = variant.compose().unwrap_or_else(|e| panic!("{e}"));
                let module = self
                    .device
                    .create_shader_module(wgpu::ShaderModuleDescriptor {
                        label: Some(&variant.label()),
                        source: wgpu::ShaderSource::Wgsl(source.into()),
                    });
                self.device
                    .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                        label: Some(entry),
                        layout: None,
                        module: &module,
                        entry_point: Some(entry),
                        compilation_options: Default::default(),
                        cache: None,
                    })
            })
            .clone()
    }

    /// A storage buffer holding `data`.
    pub fn upload<T: Pod>(&self, label: &str, data: &[T]) -> GpuBuf<T> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let buffer = if bytes.is_empty() {
            self.raw_storage(label, EMPTY_BUFFER_BYTES)
        } else {
            self.device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some(label),
                    contents: bytes,
                    usage: storage_usage(),
                })
        };
        GpuBuf::wrap(buffer, data.len())
    }

    /// A zeroed storage buffer of `len` elements.
    pub fn zeros<T: Pod>(&self, label: &str, len: usize) -> GpuBuf<T> {
        let bytes = (len * std::mem::size_of::<T>()) as u64;
        let bytes = if bytes == 0 {
            EMPTY_BUFFER_BYTES
        } else {
            bytes
        };
        GpuBuf::wrap(self.raw_storage(label, bytes), len)
    }

    fn raw_storage(&self, label: &str, size: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: size.next_multiple_of(4),
            usage: storage_usage(),
            mapped_at_creation: false,
        })
    }

    /// Overwrites the start of `buf` with `data`.
    pub fn write<T: Pod>(&self, buf: &GpuBuf<T>, data: &[T]) {
        assert!(
            data.len() <= buf.len,
            "write of {} into buffer of {}",
            data.len(),
            buf.len
        );
        if !data.is_empty() {
            self.queue
                .write_buffer(&buf.buffer, 0, bytemuck::cast_slice(data));
        }
    }

    /// A uniform buffer holding `value` (kernel parameters).
    pub fn uniform<T: Pod>(&self, label: &str, value: &T) -> wgpu::Buffer {
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::bytes_of(value),
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            })
    }

    /// Binds `resources` to group 0 of `pipeline`, at bindings 0, 1, 2, ...
    pub fn bind(
        &self,
        pipeline: &wgpu::ComputePipeline,
        resources: &[wgpu::BindingResource<'_>],
    ) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry<'_>> = resources
            .iter()
            .enumerate()
            .map(|(i, r)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: r.clone(),
            })
            .collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        })
    }

    /// Workgroup grid for `threads` invocations of a 64-wide 1-D kernel, wrapped into
    /// 2-D so it never exceeds 65535 groups per dimension (shaders use `flat_index`).
    pub fn groups(threads: u32) -> (u32, u32) {
        let groups = threads.div_ceil(WG).max(1);
        if groups <= 65535 {
            (groups, 1)
        } else {
            (65535, groups.div_ceil(65535))
        }
    }

    pub fn encoder(&self) -> wgpu::CommandEncoder {
        self.device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None })
    }

    pub fn submit(&self, encoder: wgpu::CommandEncoder) {
        self.queue.submit([encoder.finish()]);
    }

    /// Blocks until all submitted work is done.
    pub fn wait(&self) {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .expect("device lost while waiting");
    }

    /// Maps `buffers` for reading (blocking) after the work submitted so far. Polls until
    /// every map callback has run: a single wait can return before a callback fires when
    /// the queue was already idle at map time (seen on lavapipe).
    pub fn map_read(&self, buffers: &[&wgpu::Buffer]) -> Result<(), ReadbackError> {
        use std::sync::{Arc, Mutex};
        type MapResult = Arc<Mutex<Option<Result<(), wgpu::BufferAsyncError>>>>;
        let results: Vec<MapResult> = buffers
            .iter()
            .map(|b| {
                let slot = Arc::new(Mutex::new(None));
                let done = slot.clone();
                b.slice(..).map_async(wgpu::MapMode::Read, move |r| {
                    *done.lock().expect("map lock") = Some(r)
                });
                slot
            })
            .collect();
        let start = std::time::Instant::now();
        loop {
            self.device.poll(wgpu::PollType::wait_indefinitely())?;
            let pending = results
                .iter()
                .filter(|r| r.lock().expect("map lock").is_none())
                .count();
            if pending == 0 {
                break;
            }
            if start.elapsed() > std::time::Duration::from_secs(60) {
                return Err(ReadbackError::Timeout { pending });
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        for r in results {
            r.lock().expect("map lock").take().expect("checked above")?;
        }
        Ok(())
    }

    /// Copies `buf` back to the host (blocking).
    pub fn read<T: Pod>(&self, buf: &GpuBuf<T>) -> Vec<T> {
        self.read_range(buf, 0, buf.len)
    }

    /// Copies elements `start..start+len` of `buf` back to the host (blocking).
    pub fn read_range<T: Pod>(&self, buf: &GpuBuf<T>, start: usize, len: usize) -> Vec<T> {
        let size = std::mem::size_of::<T>();
        let bytes = (len * size) as u64;
        if bytes == 0 {
            return Vec::new();
        }
        let padded = bytes.next_multiple_of(4);
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: padded,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self.encoder();
        enc.copy_buffer_to_buffer(&buf.buffer, (start * size) as u64, &staging, 0, padded);
        self.submit(enc);
        self.map_read(&[&staging]).expect("readback map failed");
        let slice = staging.slice(..);
        let view = slice.get_mapped_range().expect("readback view");
        let out: Vec<T> = bytemuck::pod_collect_to_vec(&view[..bytes as usize]);
        drop(view);
        staging.unmap();
        out
    }
}

/// A compute dispatch of `threads` invocations with one bind group.
pub fn dispatch(
    pass: &mut wgpu::ComputePass<'_>,
    pipeline: &wgpu::ComputePipeline,
    bind: &wgpu::BindGroup,
    threads: u32,
) {
    let (x, y) = Gpu::groups(threads);
    pass.set_pipeline(pipeline);
    pass.set_bind_group(0, bind, &[]);
    pass.dispatch_workgroups(x, y, 1);
}

fn storage_usage() -> wgpu::BufferUsages {
    wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST
}
