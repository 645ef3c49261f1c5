//! The Vulkan context: instance (with validation on request), device, compute
//! queue, allocator, pipeline cache and the timestamp profiler.

use std::ffi::{c_char, CStr, CString};
use std::mem::ManuallyDrop;
use std::sync::{Arc, Mutex};

use ash::vk;
use gpu_allocator::vulkan::{Allocator, AllocatorCreateDesc};

use super::device::{self, DeviceInfo};
use super::profiler::Profiler;
use super::validation::{messenger_info, ValidationCounts, ValidationLog};
use crate::error::{Error, Result, VkCall};

const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

/// How to open a [`Context`].
#[derive(Debug, Clone, Default)]
pub struct ContextOptions {
    /// Load the Khronos validation layer with synchronization validation and
    /// collect its messages (`VKNERF_VALIDATION=1`).
    pub validation: bool,
    /// Device index or name substring (`VKNERF_DEVICE`).
    pub device: Option<String>,
    /// Test switch: treat device buffers as not host-visible even where they
    /// are (as on lavapipe), so uploads and downloads go through staging
    /// buffers and copies, the path discrete GPUs take.
    #[doc(hidden)]
    pub force_staging: bool,
    /// Test switch: lower the device's limits to these after the device is
    /// queried ([`super::device::LimitOverrides`]).
    #[doc(hidden)]
    pub limit_overrides: Option<super::device::LimitOverrides>,
}

impl ContextOptions {
    /// Options from `VKNERF_VALIDATION` and `VKNERF_DEVICE`.
    pub fn from_env() -> Self {
        let validation = std::env::var("VKNERF_VALIDATION")
            .map(|v| !matches!(v.as_str(), "" | "0" | "false" | "off"))
            .unwrap_or(false);
        ContextOptions {
            validation,
            device: std::env::var("VKNERF_DEVICE").ok(),
            force_staging: false,
            limit_overrides: None,
        }
    }
}

/// The user's cache folder for vknerf: `$XDG_CACHE_HOME/vknerf` or `~/.cache/vknerf`.
pub fn cache_dir() -> Option<std::path::PathBuf> {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .filter(|v| !v.is_empty())
        .map(std::path::PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| std::path::PathBuf::from(h).join(".cache")))?;
    Some(base.join("vknerf"))
}

/// Where this device's `VkPipelineCache` is kept; `VKNERF_PIPELINE_CACHE=0` disables it.
fn pipeline_cache_path(info: &DeviceInfo) -> Option<std::path::PathBuf> {
    if std::env::var("VKNERF_PIPELINE_CACHE").is_ok_and(|v| v == "0") {
        return None;
    }
    Some(cache_dir()?.join(format!("pipeline-cache-{}.bin", info.pipeline_cache_uuid)))
}

/// Everything whose lifetime ends with the device. Buffers and pipelines hold an
/// `Arc` of it so they can free themselves.
pub(crate) struct Inner {
    _entry: ash::Entry,
    pub instance: ash::Instance,
    /// The chosen physical device (format queries).
    pub physical: vk::PhysicalDevice,
    debug: Option<(ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    pub device: ash::Device,
    pub allocator: ManuallyDrop<Mutex<Allocator>>,
    pub pipeline_cache: vk::PipelineCache,
    /// The pipelines alive in this context by what they were built from
    /// (`super::pipeline::Pipeline`: the same kernel twice shares one).
    pub pipelines: Mutex<
        std::collections::HashMap<
            super::pipeline::PipelineKey,
            std::sync::Weak<super::pipeline::PipelineObjects>,
        >,
    >,
    /// Where the pipeline cache is persisted (`None`: not persisted).
    pipeline_cache_path: Option<std::path::PathBuf>,
    /// Keeps the messenger's user data alive until the instance is gone.
    _log: Arc<ValidationLog>,
}

impl Drop for Inner {
    fn drop(&mut self) {
        unsafe {
            let _ = self.device.device_wait_idle();
            ManuallyDrop::drop(&mut self.allocator);
            if let Some(path) = &self.pipeline_cache_path {
                if let Ok(data) = self.device.get_pipeline_cache_data(self.pipeline_cache) {
                    // Losing the cache only costs compile time at the next start.
                    let _ = crate::io::write_atomic(path, &data);
                }
            }
            self.device
                .destroy_pipeline_cache(self.pipeline_cache, None);
            self.device.destroy_device(None);
            if let Some((loader, messenger)) = self.debug.take() {
                loader.destroy_debug_utils_messenger(messenger, None);
            }
            self.instance.destroy_instance(None);
        }
    }
}

/// Queue, command pool and fence: used by one submission at a time.
pub(crate) struct Submitter {
    pub queue: vk::Queue,
    pub pool: vk::CommandPool,
    pub fence: vk::Fence,
    /// The one command buffer every submission records into, re-recorded
    /// each time (allocated on the first submission).
    pub cmd: vk::CommandBuffer,
    /// The descriptor pool every submission's sets come from, reset before
    /// each submission and grown when one needs more.
    pub descriptors: super::recorder::DescriptorArena,
}

/// A Vulkan compute context. Create one per thread of work; buffers and
/// pipelines made from it may outlive it only until [`Context::finish`].
pub struct Context {
    pub(crate) inner: Arc<Inner>,
    pub(crate) submitter: Mutex<Submitter>,
    pub(crate) profiler: Profiler,
    info: DeviceInfo,
    log: Arc<ValidationLog>,
    validation: bool,
    pub(crate) force_staging: bool,
    limit_overrides: Option<super::device::LimitOverrides>,
    /// The last [`super::pipeline::KEPT_PIPELINES`] pipelines built or
    /// shared, kept alive after their models are dropped so that the next
    /// model of the same configuration compiles nothing; released before the
    /// device goes.
    pub(crate) kept_pipelines:
        Mutex<std::collections::VecDeque<Arc<super::pipeline::PipelineObjects>>>,
}

/// Device memory held by a context's allocator ([`Context::memory_in_use`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MemoryInUse {
    /// Bytes in live allocations.
    pub allocated_bytes: u64,
    /// Bytes in the device memory blocks the allocator has taken from the
    /// driver (live allocations and the free space between them).
    pub capacity_bytes: u64,
}

/// What the validation layer said over a context's whole life.
#[derive(Debug, Clone)]
pub struct ValidationReport {
    /// Whether the layer was loaded at all.
    pub enabled: bool,
    /// Every warning and error, teardown (leaked objects) included (the
    /// first [`super::MAX_KEPT_MESSAGES`] in full).
    pub messages: Vec<String>,
    /// All of them counted, by severity.
    pub counts: ValidationCounts,
}

impl Context {
    /// Opens a context with options from the environment.
    pub fn from_env() -> Result<Self> {
        Self::new(&ContextOptions::from_env())
    }

    /// Opens the instance, picks a device and creates the compute queue.
    pub fn new(options: &ContextOptions) -> Result<Self> {
        let entry = unsafe { ash::Entry::load() }.map_err(|e| Error::Loader(e.to_string()))?;
        let log = Arc::new(ValidationLog::default());

        let mut layers: Vec<*const c_char> = Vec::new();
        let mut extensions: Vec<*const c_char> = Vec::new();
        if options.validation {
            let available = unsafe { entry.enumerate_instance_layer_properties() }
                .call("vkEnumerateInstanceLayerProperties")?;
            let found = available
                .iter()
                .any(|l| (unsafe { CStr::from_ptr(l.layer_name.as_ptr()) }) == VALIDATION_LAYER);
            if !found {
                return Err(Error::NoValidationLayer);
            }
            layers.push(VALIDATION_LAYER.as_ptr());
            extensions.push(ash::ext::debug_utils::NAME.as_ptr());
        }
        let app_name = CString::new("vknerf").unwrap();
        let app = vk::ApplicationInfo::default()
            .application_name(&app_name)
            .engine_name(&app_name)
            .api_version(vk::API_VERSION_1_3);
        let enables = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
        let mut features =
            vk::ValidationFeaturesEXT::default().enabled_validation_features(&enables);
        // A messenger in the create-info chain also reports instance creation and destruction.
        let mut chained = messenger_info(Arc::as_ptr(&log));
        let mut create = vk::InstanceCreateInfo::default()
            .application_info(&app)
            .enabled_layer_names(&layers)
            .enabled_extension_names(&extensions);
        if options.validation {
            create = create.push_next(&mut features).push_next(&mut chained);
        }
        let instance = unsafe { entry.create_instance(&create, None) }.map_err(|e| match e {
            vk::Result::ERROR_INCOMPATIBLE_DRIVER => Error::NoDevice(
                "the Vulkan loader found no driver (ERROR_INCOMPATIBLE_DRIVER)".into(),
            ),
            result => Error::Vulkan {
                call: "vkCreateInstance",
                result,
            },
        })?;
        let debug = if options.validation {
            let loader = ash::ext::debug_utils::Instance::new(&entry, &instance);
            let info = messenger_info(Arc::as_ptr(&log));
            match unsafe { loader.create_debug_utils_messenger(&info, None) } {
                Ok(m) => Some((loader, m)),
                Err(result) => {
                    unsafe { instance.destroy_instance(None) };
                    return Err(Error::Vulkan {
                        call: "vkCreateDebugUtilsMessengerEXT",
                        result,
                    });
                }
            }
        } else {
            None
        };
        let destroy_instance =
            |debug: Option<(ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>| unsafe {
                if let Some((l, m)) = debug {
                    l.destroy_debug_utils_messenger(m, None);
                }
                instance.destroy_instance(None);
            };

        let chosen = match device::candidates(&instance)
            .and_then(|list| device::choose(list, options.device.as_deref()))
        {
            Ok(mut c) => {
                if let Some(o) = &options.limit_overrides {
                    o.apply(&mut c.info);
                }
                c
            }
            Err(e) => {
                destroy_instance(debug);
                return Err(e);
            }
        };
        let opened = Self::open_device(
            entry,
            instance.clone(),
            debug,
            chosen,
            log.clone(),
            options.validation,
        );
        match opened.map(|mut ctx| {
            ctx.force_staging = options.force_staging;
            ctx.limit_overrides = options.limit_overrides.clone();
            ctx
        }) {
            Ok(ctx) => Ok(ctx),
            Err((e, debug)) => {
                destroy_instance(debug);
                Err(e)
            }
        }
    }

    #[allow(clippy::type_complexity)]
    fn open_device(
        entry: ash::Entry,
        instance: ash::Instance,
        debug: Option<(ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
        chosen: device::Candidate,
        log: Arc<ValidationLog>,
        validation: bool,
    ) -> std::result::Result<
        Self,
        (
            Error,
            Option<(ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
        ),
    > {
        let info = chosen.info.clone();
        let priorities = [1.0f32];
        let queue_info = [vk::DeviceQueueCreateInfo::default()
            .queue_family_index(chosen.queue_family)
            .queue_priorities(&priorities)];
        let mut ext_names: Vec<*const c_char> = Vec::new();
        let mut atomic = vk::PhysicalDeviceShaderAtomicFloatFeaturesEXT::default()
            .shader_buffer_float32_atomic_add(info.float_atomic_add)
            .shader_buffer_float32_atomics(info.float_atomic_add)
            .shader_shared_float32_atomic_add(info.shared_float_atomic_add)
            .shader_shared_float32_atomics(info.shared_float_atomic_add);
        let mut f13 = vk::PhysicalDeviceVulkan13Features::default()
            .synchronization2(true)
            .maintenance4(true)
            .subgroup_size_control(true)
            .compute_full_subgroups(true);
        let mut f12 = vk::PhysicalDeviceVulkan12Features::default()
            .buffer_device_address(true)
            .shader_float16(info.float16)
            .shader_buffer_int64_atomics(info.int64_atomics)
            .scalar_block_layout(true)
            .host_query_reset(true);
        let mut f11 =
            vk::PhysicalDeviceVulkan11Features::default().storage_buffer16_bit_access(false);
        let base = vk::PhysicalDeviceFeatures::default().shader_int64(true);
        let mut create = vk::DeviceCreateInfo::default()
            .queue_create_infos(&queue_info)
            .enabled_features(&base)
            .push_next(&mut f11)
            .push_next(&mut f12)
            .push_next(&mut f13);
        if info.float_atomic_add || info.shared_float_atomic_add {
            ext_names.push(ash::ext::shader_atomic_float::NAME.as_ptr());
            create = create.push_next(&mut atomic);
        }
        create = create.enabled_extension_names(&ext_names);
        let device = match unsafe { instance.create_device(chosen.physical, &create, None) } {
            Ok(d) => d,
            Err(result) => {
                return Err((
                    Error::Vulkan {
                        call: "vkCreateDevice",
                        result,
                    },
                    debug,
                ))
            }
        };
        let fail = |device: &ash::Device, e: Error| {
            unsafe { device.destroy_device(None) };
            e
        };
        let allocator = match Allocator::new(&AllocatorCreateDesc {
            instance: instance.clone(),
            device: device.clone(),
            physical_device: chosen.physical,
            debug_settings: Default::default(),
            buffer_device_address: true,
            allocation_sizes: gpu_allocator::AllocationSizes::new(64 << 20, 16 << 20),
        }) {
            Ok(a) => a,
            Err(source) => {
                return Err((
                    fail(
                        &device,
                        Error::Alloc {
                            name: "allocator".into(),
                            bytes: 0,
                            source,
                        },
                    ),
                    debug,
                ))
            }
        };
        let queue = unsafe { device.get_device_queue(chosen.queue_family, 0) };
        let pool_info = vk::CommandPoolCreateInfo::default()
            .queue_family_index(chosen.queue_family)
            .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
        let pool = unsafe { device.create_command_pool(&pool_info, None) };
        let fence = unsafe { device.create_fence(&vk::FenceCreateInfo::default(), None) };
        let cache_path = pipeline_cache_path(&info);
        let initial = cache_path
            .as_ref()
            .and_then(|p| std::fs::read(p).ok())
            .unwrap_or_default();
        // Drivers validate the header (vendor, device, cache UUID) and ignore
        // data that is not theirs, so a stale or foreign file is harmless.
        let cache = unsafe {
            device.create_pipeline_cache(
                &vk::PipelineCacheCreateInfo::default().initial_data(&initial),
                None,
            )
        };
        let (pool, fence, cache) = match (pool, fence, cache) {
            (Ok(p), Ok(f), Ok(c)) => (p, f, c),
            (_, _, Err(result)) | (_, Err(result), _) | (Err(result), _, _) => {
                drop(allocator);
                return Err((
                    fail(
                        &device,
                        Error::Vulkan {
                            call: "vkCreateCommandPool/Fence/PipelineCache",
                            result,
                        },
                    ),
                    debug,
                ));
            }
        };
        let inner = Arc::new(Inner {
            _entry: entry,
            instance,
            physical: chosen.physical,
            debug,
            device,
            allocator: ManuallyDrop::new(Mutex::new(allocator)),
            pipeline_cache: cache,
            pipelines: Mutex::new(std::collections::HashMap::new()),
            pipeline_cache_path: cache_path,
            _log: log.clone(),
        });
        let profiler = Profiler::new(&inner.device, info.timestamp_period_ns, info.timestamps)
            .map_err(|e| {
                unsafe {
                    inner.device.destroy_fence(fence, None);
                    inner.device.destroy_command_pool(pool, None);
                }
                (e, None)
            })?;
        Ok(Context {
            inner,
            submitter: Mutex::new(Submitter {
                queue,
                pool,
                fence,
                cmd: vk::CommandBuffer::null(),
                descriptors: Default::default(),
            }),
            profiler,
            info,
            log,
            validation,
            force_staging: false,
            limit_overrides: None,
            kept_pipelines: Mutex::new(Default::default()),
        })
    }

    /// The limit overrides this context was opened with (a test switch:
    /// [`ContextOptions::limit_overrides`]).
    #[doc(hidden)]
    pub fn limit_overrides(&self) -> Option<&super::device::LimitOverrides> {
        self.limit_overrides.as_ref()
    }

    /// The chosen device's properties.
    pub fn info(&self) -> &DeviceInfo {
        &self.info
    }

    /// Device memory this context's allocator holds: bytes in live
    /// allocations and bytes in the memory blocks they are carved from.
    pub fn memory_in_use(&self) -> MemoryInUse {
        let allocator = self
            .inner
            .allocator
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let report = allocator.generate_report();
        MemoryInUse {
            allocated_bytes: report.total_allocated_bytes,
            capacity_bytes: report.total_capacity_bytes,
        }
    }

    /// Whether the validation layer is loaded.
    pub fn validation_enabled(&self) -> bool {
        self.validation
    }

    /// Validation messages kept so far (the first
    /// [`super::MAX_KEPT_MESSAGES`]; empty when the layer is off).
    pub fn validation_messages(&self) -> Vec<String> {
        self.log.messages()
    }

    /// Removes and returns the validation messages reported so far.
    pub fn take_validation_messages(&self) -> Vec<String> {
        self.log.take()
    }

    /// How many validation messages were reported so far, by severity
    /// (taken ones included); `None` when the layer is off.
    pub fn validation_counts(&self) -> Option<ValidationCounts> {
        self.validation.then(|| self.log.counts())
    }

    /// Tears the context down and returns everything the validation layer said,
    /// leaked-object reports from device destruction included. Fails if buffers
    /// or pipelines made from this context are still alive.
    pub fn finish(self) -> Result<ValidationReport> {
        let log = self.log.clone();
        let enabled = self.validation;
        let inner = self.inner.clone();
        drop(self);
        let alive = Arc::strong_count(&inner) - 1;
        if alive > 0 {
            return Err(Error::Invalid(format!(
                "Context::finish: {alive} buffer(s) or pipeline(s) are still alive; drop them first"
            )));
        }
        drop(inner);
        Ok(ValidationReport {
            enabled,
            messages: log.take(),
            counts: log.counts(),
        })
    }

    /// Every device vknerf could use, best first, with its properties.
    pub fn list_devices() -> Result<Vec<DeviceInfo>> {
        let entry = unsafe { ash::Entry::load() }.map_err(|e| Error::Loader(e.to_string()))?;
        let app = vk::ApplicationInfo::default().api_version(vk::API_VERSION_1_3);
        let instance = unsafe {
            entry.create_instance(
                &vk::InstanceCreateInfo::default().application_info(&app),
                None,
            )
        }
        .call("vkCreateInstance")?;
        let list = device::candidates(&instance).map(|l| l.into_iter().map(|c| c.info).collect());
        unsafe { instance.destroy_instance(None) };
        list
    }

    pub(crate) fn device(&self) -> &ash::Device {
        &self.inner.device
    }
}

impl Drop for Context {
    fn drop(&mut self) {
        self.kept_pipelines
            .get_mut()
            .unwrap_or_else(|e| e.into_inner())
            .clear();
        unsafe {
            let _ = self.inner.device.device_wait_idle();
            self.profiler.destroy(&self.inner.device);
            let s = self.submitter.get_mut().unwrap_or_else(|e| e.into_inner());
            s.descriptors.destroy(&self.inner.device);
            self.inner.device.destroy_fence(s.fence, None);
            self.inner.device.destroy_command_pool(s.pool, None);
        }
    }
}

/// The device flags both command-line tools take (`--device`, `--validation`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct DeviceArgs {
    /// Device index or name substring (overrides VKNERF_DEVICE).
    #[arg(long, global = true)]
    pub device: Option<String>,
    /// Load the Khronos validation layer (also VKNERF_VALIDATION=1).
    #[arg(long, global = true)]
    pub validation: bool,
}

impl DeviceArgs {
    /// Opens a context from the environment with these flags on top.
    pub fn open(&self) -> Result<Context> {
        let mut options = ContextOptions::from_env();
        options.validation |= self.validation;
        if self.device.is_some() {
            options.device = self.device.clone();
        }
        Context::new(&options)
    }
}
