//! Physical-device choice and the properties kernels are tuned from.

use std::ffi::CStr;

use ash::vk;

use crate::error::{Error, Result, VkCall};

/// What vknerf needs to know about the chosen device. Every tuning knob a
/// kernel takes is derived from these values, never assumed.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DeviceInfo {
    /// Index in `vkEnumeratePhysicalDevices` order.
    pub index: usize,
    /// `deviceName`.
    pub name: String,
    /// Discrete, integrated, virtual, CPU or other.
    pub device_type: String,
    /// `driverName` and `driverInfo`.
    pub driver: String,
    /// `apiVersion` as major.minor.patch.
    pub api_version: String,
    /// Default subgroup size.
    pub subgroup_size: u32,
    /// Smallest and largest subgroup size selectable with subgroup size control.
    pub min_subgroup_size: u32,
    /// See `min_subgroup_size`.
    pub max_subgroup_size: u32,
    /// `maxComputeSharedMemorySize` in bytes.
    pub max_shared_memory: u32,
    /// `maxComputeWorkGroupInvocations`.
    pub max_workgroup_invocations: u32,
    /// `maxComputeWorkGroupSize`.
    pub max_workgroup_size: [u32; 3],
    /// `maxComputeWorkGroupCount`.
    pub max_workgroup_count: [u32; 3],
    /// `maxStorageBufferRange` in bytes.
    pub max_storage_buffer_range: u64,
    /// `maxUniformBufferRange` in bytes.
    pub max_uniform_buffer_range: u64,
    /// `maxTexelBufferElements`.
    pub max_texel_buffer_elements: u64,
    /// `maxPushConstantsSize` in bytes.
    pub max_push_constants: u32,
    /// The size of the largest device-local memory heap (`VkMemoryHeap::size`)
    /// in bytes: no one buffer can be larger.
    pub max_heap_bytes: u64,
    /// Nanoseconds per timestamp tick.
    pub timestamp_period_ns: f32,
    /// Whether the compute queue writes timestamps.
    pub timestamps: bool,
    /// `shaderBufferFloat32AtomicAdd` (VK_EXT_shader_atomic_float).
    pub float_atomic_add: bool,
    /// `shaderSharedFloat32AtomicAdd`.
    pub shared_float_atomic_add: bool,
    /// Subgroup arithmetic operations in compute shaders.
    pub subgroup_arithmetic: bool,
    /// Subgroup shuffle operations in compute shaders.
    pub subgroup_shuffle: bool,
    /// `shaderFloat16`.
    pub float16: bool,
    /// `shaderBufferInt64Atomics` (Vulkan 1.2): 64-bit integer atomics on
    /// storage buffers, which the fixed-point reductions of reproducible
    /// training use (`TableGradVariant::FixedPoint`).
    pub int64_atomics: bool,
    /// `pipelineCacheUUID` in hex: names the persisted pipeline cache.
    pub pipeline_cache_uuid: String,
}

impl std::fmt::Display for DeviceInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "device #{}: {} ({})",
            self.index, self.name, self.device_type
        )?;
        writeln!(f, "  driver: {}, Vulkan {}", self.driver, self.api_version)?;
        writeln!(
            f,
            "  subgroup size {} (selectable {}..{}), shared memory {} KiB, workgroup up to {} invocations",
            self.subgroup_size,
            self.min_subgroup_size,
            self.max_subgroup_size,
            self.max_shared_memory / 1024,
            self.max_workgroup_invocations
        )?;
        writeln!(
            f,
            "  storage buffer range {} MiB, uniform buffer range {} KiB, texel buffer {} elements, push constants {} B, timestamp period {} ns",
            self.max_storage_buffer_range >> 20,
            self.max_uniform_buffer_range >> 10,
            self.max_texel_buffer_elements,
            self.max_push_constants,
            self.timestamp_period_ns
        )?;
        write!(
            f,
            "  float32 atomic add: buffer {}, shared {}; subgroup arithmetic {}, shuffle {}; float16 {}",
            self.float_atomic_add,
            self.shared_float_atomic_add,
            self.subgroup_arithmetic,
            self.subgroup_shuffle,
            self.float16
        )
    }
}

fn type_rank(t: vk::PhysicalDeviceType) -> u32 {
    match t {
        vk::PhysicalDeviceType::DISCRETE_GPU => 0,
        vk::PhysicalDeviceType::INTEGRATED_GPU => 1,
        vk::PhysicalDeviceType::VIRTUAL_GPU => 2,
        vk::PhysicalDeviceType::CPU => 3,
        _ => 4,
    }
}

fn type_name(t: vk::PhysicalDeviceType) -> &'static str {
    match t {
        vk::PhysicalDeviceType::DISCRETE_GPU => "discrete GPU",
        vk::PhysicalDeviceType::INTEGRATED_GPU => "integrated GPU",
        vk::PhysicalDeviceType::VIRTUAL_GPU => "virtual GPU",
        vk::PhysicalDeviceType::CPU => "CPU",
        _ => "other",
    }
}

/// A candidate device with the queue family vknerf would use on it.
pub(crate) struct Candidate {
    pub physical: vk::PhysicalDevice,
    pub queue_family: u32,
    pub info: DeviceInfo,
}

fn c_str(chars: &[std::ffi::c_char]) -> String {
    // SAFETY: Vulkan guarantees NUL-terminated fixed-size strings.
    unsafe { CStr::from_ptr(chars.as_ptr()) }
        .to_string_lossy()
        .into_owned()
}

/// Lists every Vulkan 1.3 device with a compute queue, best first
/// (discrete > integrated > virtual > CPU).
pub(crate) fn candidates(instance: &ash::Instance) -> Result<Vec<Candidate>> {
    let physicals =
        unsafe { instance.enumerate_physical_devices() }.call("vkEnumeratePhysicalDevices")?;
    let mut out = Vec::new();
    for (index, &physical) in physicals.iter().enumerate() {
        let mut subgroup = vk::PhysicalDeviceSubgroupProperties::default();
        let mut size_control = vk::PhysicalDeviceSubgroupSizeControlProperties::default();
        let mut driver = vk::PhysicalDeviceDriverProperties::default();
        let mut props2 = vk::PhysicalDeviceProperties2::default()
            .push_next(&mut subgroup)
            .push_next(&mut size_control)
            .push_next(&mut driver);
        unsafe { instance.get_physical_device_properties2(physical, &mut props2) };
        let props = props2.properties;
        if vk::api_version_minor(props.api_version) < 3
            && vk::api_version_major(props.api_version) == 1
        {
            continue;
        }
        let families = unsafe { instance.get_physical_device_queue_family_properties(physical) };
        // Prefer a compute-capable family with timestamps.
        let Some((family, fam)) = families
            .iter()
            .enumerate()
            .filter(|(_, f)| f.queue_flags.contains(vk::QueueFlags::COMPUTE))
            .max_by_key(|(_, f)| f.timestamp_valid_bits)
        else {
            continue;
        };
        let exts = unsafe { instance.enumerate_device_extension_properties(physical) }
            .call("vkEnumerateDeviceExtensionProperties")?;
        let has_atomic_float = exts
            .iter()
            .any(|e| c_str(&e.extension_name) == "VK_EXT_shader_atomic_float");
        let mut atomic = vk::PhysicalDeviceShaderAtomicFloatFeaturesEXT::default();
        let mut f12 = vk::PhysicalDeviceVulkan12Features::default();
        let mut feats = vk::PhysicalDeviceFeatures2::default().push_next(&mut f12);
        if has_atomic_float {
            feats = feats.push_next(&mut atomic);
        }
        unsafe { instance.get_physical_device_features2(physical, &mut feats) };
        let limits = props.limits;
        let memory = unsafe { instance.get_physical_device_memory_properties(physical) };
        let max_heap_bytes = memory.memory_heaps[..memory.memory_heap_count as usize]
            .iter()
            .filter(|h| h.flags.contains(vk::MemoryHeapFlags::DEVICE_LOCAL))
            .map(|h| h.size)
            .max()
            .unwrap_or(0);
        let stages_ok = subgroup
            .supported_stages
            .contains(vk::ShaderStageFlags::COMPUTE);
        let info = DeviceInfo {
            index,
            name: c_str(&props.device_name),
            device_type: type_name(props.device_type).to_string(),
            driver: format!(
                "{} {}",
                c_str(&driver.driver_name),
                c_str(&driver.driver_info)
            ),
            api_version: format!(
                "{}.{}.{}",
                vk::api_version_major(props.api_version),
                vk::api_version_minor(props.api_version),
                vk::api_version_patch(props.api_version)
            ),
            subgroup_size: subgroup.subgroup_size,
            min_subgroup_size: size_control.min_subgroup_size,
            max_subgroup_size: size_control.max_subgroup_size,
            max_shared_memory: limits.max_compute_shared_memory_size,
            max_workgroup_invocations: limits.max_compute_work_group_invocations,
            max_workgroup_size: limits.max_compute_work_group_size,
            max_workgroup_count: limits.max_compute_work_group_count,
            max_storage_buffer_range: limits.max_storage_buffer_range as u64,
            max_uniform_buffer_range: limits.max_uniform_buffer_range as u64,
            max_texel_buffer_elements: limits.max_texel_buffer_elements as u64,
            max_push_constants: limits.max_push_constants_size,
            max_heap_bytes,
            timestamp_period_ns: limits.timestamp_period,
            timestamps: fam.timestamp_valid_bits > 0,
            float_atomic_add: has_atomic_float
                && atomic.shader_buffer_float32_atomic_add == vk::TRUE,
            shared_float_atomic_add: has_atomic_float
                && atomic.shader_shared_float32_atomic_add == vk::TRUE,
            subgroup_arithmetic: stages_ok
                && subgroup
                    .supported_operations
                    .contains(vk::SubgroupFeatureFlags::ARITHMETIC),
            subgroup_shuffle: stages_ok
                && subgroup
                    .supported_operations
                    .contains(vk::SubgroupFeatureFlags::SHUFFLE),
            float16: f12.shader_float16 == vk::TRUE,
            int64_atomics: f12.shader_buffer_int64_atomics == vk::TRUE,
            pipeline_cache_uuid: props
                .pipeline_cache_uuid
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect(),
        };
        let _ = type_rank;
        out.push((
            type_rank(props.device_type),
            Candidate {
                physical,
                queue_family: family as u32,
                info,
            },
        ));
    }
    out.sort_by_key(|(rank, c)| (*rank, c.info.index));
    Ok(out.into_iter().map(|(_, c)| c).collect())
}

/// Picks a device: the best ranked, or the one `selector` names (an index in
/// enumeration order, or a case-insensitive substring of the device name).
pub(crate) fn choose(mut list: Vec<Candidate>, selector: Option<&str>) -> Result<Candidate> {
    if list.is_empty() {
        return Err(Error::NoDevice(
            "no Vulkan 1.3 device with a compute queue was found".into(),
        ));
    }
    let Some(sel) = selector.map(str::trim).filter(|s| !s.is_empty()) else {
        return Ok(list.remove(0));
    };
    let names: Vec<String> = list
        .iter()
        .map(|c| format!("#{} {}", c.info.index, c.info.name))
        .collect();
    let pos = if let Ok(i) = sel.parse::<usize>() {
        list.iter().position(|c| c.info.index == i)
    } else {
        let needle = sel.to_lowercase();
        list.iter()
            .position(|c| c.info.name.to_lowercase().contains(&needle))
    };
    match pos {
        Some(p) => Ok(list.remove(p)),
        None => Err(Error::NoDevice(format!(
            "VKNERF_DEVICE={sel} matches none of: {}",
            names.join(", ")
        ))),
    }
}

/// Limits to lower a device's to (a test switch: `tests/suite/limits.rs` checks
/// each limit's error and the defaults' adaptation on a device whose limits
/// it lowered). Each set field replaces the device's value where it is
/// smaller; the device itself is unchanged, so this only tests vknerf's own
/// checks.
#[doc(hidden)]
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LimitOverrides {
    /// `maxStorageBufferRange` in bytes.
    pub max_storage_buffer_range: Option<u64>,
    /// `maxComputeWorkGroupCount`.
    pub max_workgroup_count: Option<[u32; 3]>,
    /// `maxComputeSharedMemorySize` in bytes.
    pub max_shared_memory: Option<u32>,
    /// `maxPushConstantsSize` in bytes.
    pub max_push_constants: Option<u32>,
    /// The largest device-local heap in bytes.
    pub max_heap_bytes: Option<u64>,
}

impl LimitOverrides {
    /// `info` with each overridden limit lowered to the override.
    pub fn apply(&self, info: &mut DeviceInfo) {
        if let Some(r) = self.max_storage_buffer_range {
            info.max_storage_buffer_range = info.max_storage_buffer_range.min(r);
        }
        if let Some(c) = self.max_workgroup_count {
            for (m, c) in info.max_workgroup_count.iter_mut().zip(c) {
                *m = (*m).min(c);
            }
        }
        if let Some(s) = self.max_shared_memory {
            info.max_shared_memory = info.max_shared_memory.min(s);
        }
        if let Some(p) = self.max_push_constants {
            info.max_push_constants = info.max_push_constants.min(p);
        }
        if let Some(h) = self.max_heap_bytes {
            info.max_heap_bytes = info.max_heap_bytes.min(h);
        }
    }
}
