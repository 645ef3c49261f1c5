//! Compute pipelines from embedded SPIR-V.
//!
//! Every kernel binds its buffers at set 0, bindings 0..n (storage buffers
//! unless [`PipelineDesc::uniform`] or [`PipelineDesc::uniform_texel`] says
//! otherwise), takes one push-constant block, and reads its workgroup size from
//! specialization constants 0 (x), 1 (y), 2 (z) via `local_size_x_id`;
//! kernel-specific knobs use constant ids from 3 up.

use std::sync::Arc;

use ash::vk;

use super::context::{Context, Inner};
use super::reflect::{reflect, PushConstants};
use crate::error::{Error, Result, VkCall};

/// A specialization-constant value (all are 32 bits wide).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Spec {
    /// `layout(constant_id = N) const uint`.
    U32(u32),
    /// `const int`.
    I32(i32),
    /// `const float`.
    F32(f32),
    /// `const bool`.
    Bool(bool),
}

impl Spec {
    fn bits(self) -> u32 {
        match self {
            Spec::U32(v) => v,
            Spec::I32(v) => v as u32,
            Spec::F32(v) => v.to_bits(),
            Spec::Bool(v) => v as u32,
        }
    }
}

/// What kind of descriptor one binding of set 0 is. Every kind binds a whole
/// [`super::Buffer`]; only storage buffers may be written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Descriptor {
    /// A `buffer` block (the default for every binding).
    Storage,
    /// A `uniform` block: read-only, the buffer at most `maxUniformBufferRange`
    /// bytes.
    Uniform,
    /// A `samplerBuffer` / `textureBuffer` read with `texelFetch`, through a
    /// buffer view of this format over the whole buffer: read-only, at most
    /// `maxTexelBufferElements` texels.
    UniformTexel(vk::Format),
}

impl Descriptor {
    /// The Vulkan descriptor type.
    pub fn descriptor_type(self) -> vk::DescriptorType {
        match self {
            Descriptor::Storage => vk::DescriptorType::STORAGE_BUFFER,
            Descriptor::Uniform => vk::DescriptorType::UNIFORM_BUFFER,
            Descriptor::UniformTexel(_) => vk::DescriptorType::UNIFORM_TEXEL_BUFFER,
        }
    }

    /// The shader access a read through this descriptor is (for barriers).
    pub(crate) fn read_access(self) -> vk::AccessFlags2 {
        match self {
            Descriptor::Storage => vk::AccessFlags2::SHADER_STORAGE_READ,
            Descriptor::Uniform => vk::AccessFlags2::UNIFORM_READ,
            Descriptor::UniformTexel(_) => vk::AccessFlags2::SHADER_SAMPLED_READ,
        }
    }
}

/// Bytes per texel of the formats a uniform texel buffer may use here (32-bit
/// and 16-bit float, 32-bit integer, 8-bit normalised channels).
pub(crate) fn texel_bytes(format: vk::Format) -> Option<u64> {
    use vk::Format as F;
    Some(match format {
        F::R32_SFLOAT | F::R32_UINT | F::R32_SINT => 4,
        F::R32G32_SFLOAT | F::R32G32_UINT | F::R32G32_SINT => 8,
        F::R32G32B32A32_SFLOAT | F::R32G32B32A32_UINT | F::R32G32B32A32_SINT => 16,
        F::R16_SFLOAT => 2,
        F::R16G16_SFLOAT => 4,
        F::R16G16B16A16_SFLOAT => 8,
        F::R8G8B8A8_UNORM | F::R8G8B8A8_SNORM => 4,
        _ => return None,
    })
}

fn type_name(ty: vk::DescriptorType) -> &'static str {
    match ty {
        vk::DescriptorType::STORAGE_BUFFER => "a storage buffer",
        vk::DescriptorType::UNIFORM_BUFFER => "a uniform buffer",
        vk::DescriptorType::UNIFORM_TEXEL_BUFFER => "a uniform texel buffer",
        vk::DescriptorType::STORAGE_TEXEL_BUFFER => "a storage texel buffer",
        vk::DescriptorType::SAMPLED_IMAGE => "a sampled image",
        vk::DescriptorType::STORAGE_IMAGE => "a storage image",
        vk::DescriptorType::COMBINED_IMAGE_SAMPLER => "a combined image sampler",
        vk::DescriptorType::SAMPLER => "a sampler",
        _ => "another descriptor type",
    }
}

/// What a compute pipeline is made of.
#[derive(Debug, Clone)]
pub struct PipelineDesc<'a> {
    /// Debug name; also the name the profiler and errors use.
    pub name: &'a str,
    /// SPIR-V words as bytes (from [`crate::shaders`]).
    pub spirv: &'a [u8],
    /// Number of buffers at set 0, bindings `0..bindings`.
    pub bindings: u32,
    /// Bindings that are not storage buffers, as `(binding, kind)`.
    pub descriptors: Vec<(u32, Descriptor)>,
    /// Size of the push-constant block in bytes (0 for none).
    pub push_constant_bytes: u32,
    /// Field offsets of the Rust push-constant struct
    /// ([`super::PushConstants::OFFSETS`]); checked against the SPIR-V block.
    pub push_offsets: &'a [u32],
    /// Workgroup size (specialization constants 0, 1, 2).
    pub local_size: [u32; 3],
    /// Further specialization constants as `(constant_id, value)`, ids from 3.
    pub spec: &'a [(u32, Spec)],
    /// Require this subgroup size (subgroup size control), e.g. for kernels
    /// whose reductions assume full subgroups. `None` leaves it to the driver.
    pub subgroup_size: Option<u32>,
}

impl<'a> PipelineDesc<'a> {
    /// A kernel with `bindings` storage buffers, no push constants, a 64-wide
    /// workgroup and no further specialization constants.
    pub fn new(name: &'a str, spirv: &'a [u8], bindings: u32) -> Self {
        PipelineDesc {
            name,
            spirv,
            bindings,
            descriptors: Vec::new(),
            push_constant_bytes: 0,
            push_offsets: &[],
            local_size: [64, 1, 1],
            spec: &[],
            subgroup_size: None,
        }
    }

    /// Sets the push-constant block to `P`.
    pub fn push<P: PushConstants>(mut self) -> Self {
        self.push_constant_bytes = std::mem::size_of::<P>() as u32;
        self.push_offsets = P::OFFSETS;
        self
    }

    /// Sets the workgroup size.
    pub fn local_size(mut self, size: [u32; 3]) -> Self {
        self.local_size = size;
        self
    }

    /// Sets the specialization constants from id 3 up.
    pub fn spec(mut self, spec: &'a [(u32, Spec)]) -> Self {
        self.spec = spec;
        self
    }

    /// Declares `binding` a uniform buffer (a `uniform` block).
    pub fn uniform(self, binding: u32) -> Self {
        self.descriptor(binding, Descriptor::Uniform)
    }

    /// Declares `binding` a uniform texel buffer read through a view of
    /// `format` (a `samplerBuffer` or `textureBuffer`).
    pub fn uniform_texel(self, binding: u32, format: vk::Format) -> Self {
        self.descriptor(binding, Descriptor::UniformTexel(format))
    }

    /// Declares the kind of `binding` (replacing an earlier declaration).
    pub fn descriptor(mut self, binding: u32, kind: Descriptor) -> Self {
        self.descriptors.retain(|&(b, _)| b != binding);
        self.descriptors.push((binding, kind));
        self
    }

    /// The kind of every binding `0..bindings`.
    fn kinds(&self) -> Result<Vec<Descriptor>> {
        let mut kinds = vec![Descriptor::Storage; self.bindings as usize];
        for &(b, kind) in &self.descriptors {
            let slot = kinds.get_mut(b as usize).ok_or_else(|| {
                Error::Invalid(format!(
                    "{}: binding {b} declared {kind:?}, the kernel has {} bindings",
                    self.name, self.bindings
                ))
            })?;
            *slot = kind;
        }
        Ok(kinds)
    }
}

/// A compute pipeline with its layouts.
///
/// Pipelines of one context built from the same SPIR-V, bindings, push
/// constants, workgroup size and specialization constants share one set of
/// Vulkan objects ([`PipelineObjects`]): a second model of a configuration
/// (a checkpoint restored beside its trainer, a render-only model, a probe's
/// model rebuilt) costs no second compile. The objects go with the last
/// pipeline that holds them.
pub struct Pipeline {
    /// The Vulkan objects, shared with the context's other pipelines of the
    /// same kernel (they go with the last holder).
    pub(crate) objects: Arc<PipelineObjects>,
    pub(crate) bindings: u32,
    /// The kind of every binding.
    pub(crate) descriptors: Vec<Descriptor>,
    pub(crate) push_constant_bytes: u32,
    local_size: [u32; 3],
    name: String,
}

/// The Vulkan objects behind one or more [`Pipeline`]s of a context,
/// destroyed when the last of them is dropped.
pub(crate) struct PipelineObjects {
    pub(crate) raw: vk::Pipeline,
    pub(crate) layout: vk::PipelineLayout,
    pub(crate) set_layout: vk::DescriptorSetLayout,
    inner: Arc<Inner>,
}

impl Drop for PipelineObjects {
    fn drop(&mut self) {
        unsafe {
            self.inner.device.destroy_pipeline(self.raw, None);
            self.inner.device.destroy_pipeline_layout(self.layout, None);
            self.inner
                .device
                .destroy_descriptor_set_layout(self.set_layout, None);
        }
    }
}

/// How many pipelines a context keeps alive after their models drop
/// ([`Pipeline`]): about four models' kernels, so that a model rebuilt from
/// a checkpoint, a render-only copy or a probe's model reuses them, while a
/// sweep over many configurations holds no more than a few models' worth.
pub const KEPT_PIPELINES: usize = 256;

/// What makes two pipelines the same: 128 bits of two hashes (SipHash and
/// FNV-1a) of the SPIR-V, the binding kinds, the push-constant layout, the
/// workgroup size, the specialization constants and the subgroup size.
pub(crate) type PipelineKey = (u64, u64);

fn pipeline_key(desc: &PipelineDesc<'_>, kinds: &[Descriptor]) -> PipelineKey {
    use std::hash::{Hash, Hasher};
    let mut sip = std::collections::hash_map::DefaultHasher::new();
    let mut fnv = crate::hash::Fnv1a::new();
    let spec: Vec<(u32, u32)> = desc.spec.iter().map(|&(id, v)| (id, v.bits())).collect();
    for h in [&mut sip as &mut dyn Hasher, &mut fnv] {
        desc.spirv.hash(&mut HashInto(h));
        kinds.hash(&mut HashInto(h));
        (desc.push_constant_bytes, desc.push_offsets).hash(&mut HashInto(h));
        (desc.local_size, &spec, desc.subgroup_size).hash(&mut HashInto(h));
    }
    (sip.finish(), fnv.finish())
}

/// A `&mut dyn Hasher` as a `Hasher` (so `Hash::hash` can feed either).
struct HashInto<'h>(&'h mut dyn std::hash::Hasher);

impl std::hash::Hasher for HashInto<'_> {
    fn finish(&self) -> u64 {
        self.0.finish()
    }
    fn write(&mut self, bytes: &[u8]) {
        self.0.write(bytes)
    }
}

impl Pipeline {
    /// The pipeline `desc` describes, on `objects`.
    fn of(desc: &PipelineDesc<'_>, kinds: Vec<Descriptor>, objects: Arc<PipelineObjects>) -> Self {
        Pipeline {
            objects,
            bindings: desc.bindings,
            descriptors: kinds,
            push_constant_bytes: desc.push_constant_bytes,
            local_size: desc.local_size,
            name: desc.name.to_string(),
        }
    }

    /// The debug name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The kind of descriptor `binding` is.
    pub fn descriptor(&self, binding: u32) -> Option<Descriptor> {
        self.descriptors.get(binding as usize).copied()
    }

    /// Workgroup size it was built with.
    pub fn local_size(&self) -> [u32; 3] {
        self.local_size
    }

    /// Workgroups needed to cover `n` invocations along x.
    pub fn groups_for(&self, n: u64) -> u32 {
        n.div_ceil(self.local_size[0] as u64).max(1) as u32
    }

    /// [`Self::groups_for`] `n` invocations, one per `what` ("rays",
    /// "points"), or an [`Error::Limit`] naming the kernel when that is more
    /// than `max_groups` (the device's `maxComputeWorkGroupCount[0]`).
    pub fn groups_within(&self, n: u64, what: &str, max_groups: u32) -> Result<u32> {
        let groups = n.div_ceil(self.local_size[0] as u64).max(1);
        if groups > max_groups as u64 {
            return Err(Error::Limit(format!(
                "{}: {n} {what} need {groups} workgroups, the device allows {max_groups}; split \
                 the batch",
                self.name
            )));
        }
        Ok(groups as u32)
    }

    /// A grid covering `n` invocations for a kernel that numbers them
    /// `(group.y * groups.x + group.x) * size.x + local.x`: one row of
    /// workgroups while it fits `max_groups` (the device's
    /// `maxComputeWorkGroupCount`, x and y), else rows of `max_groups[0]`.
    pub fn grid_for(&self, n: u64, max_groups: [u32; 2]) -> Option<[u32; 3]> {
        let g = n.div_ceil(self.local_size[0] as u64).max(1);
        let gx = g.min(max_groups[0].max(1) as u64);
        let gy = g.div_ceil(gx);
        (gy <= max_groups[1] as u64).then_some([gx as u32, gy as u32, 1])
    }
}

impl std::fmt::Debug for Pipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Pipeline({:?}, local size {:?})",
            self.name, self.local_size
        )
    }
}

impl Context {
    /// Keeps `objects` among the last [`KEPT_PIPELINES`] (the oldest goes).
    fn keep(&self, objects: &Arc<PipelineObjects>) {
        let mut kept = self
            .kept_pipelines
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if let Some(i) = kept.iter().position(|k| Arc::ptr_eq(k, objects)) {
            kept.remove(i);
        }
        kept.push_back(objects.clone());
        while kept.len() > KEPT_PIPELINES {
            kept.pop_front();
        }
    }

    /// Builds a compute pipeline; checks the workgroup size and push-constant
    /// size against the device's limits.
    pub fn create_pipeline(&self, desc: &PipelineDesc<'_>) -> Result<Pipeline> {
        let info = self.info();
        let invocations: u64 = desc.local_size.iter().map(|&v| v as u64).product();
        if invocations == 0
            || invocations > info.max_workgroup_invocations as u64
            || desc
                .local_size
                .iter()
                .zip(info.max_workgroup_size)
                .any(|(&a, b)| a > b)
        {
            return Err(Error::Limit(format!(
                "{}: workgroup size {:?} exceeds the device's maxComputeWorkGroupSize {:?} \
                 or maxComputeWorkGroupInvocations {}",
                desc.name, desc.local_size, info.max_workgroup_size, info.max_workgroup_invocations
            )));
        }
        if desc.push_constant_bytes > info.max_push_constants {
            return Err(Error::Limit(format!(
                "{}: {} bytes of push constants, the device's maxPushConstantsSize is {}; no \
                 option changes a kernel's push constants: this device cannot run vknerf",
                desc.name, desc.push_constant_bytes, info.max_push_constants
            )));
        }
        let words = ash::util::read_spv(&mut std::io::Cursor::new(desc.spirv))
            .map_err(|e| Error::Invalid(format!("{}: bad SPIR-V: {e}", desc.name)))?;
        let refl = reflect(&words).map_err(|e| Error::Invalid(format!("{}: {e}", desc.name)))?;
        if let Some(&b) = refl.bindings.iter().find(|&&b| b >= desc.bindings) {
            return Err(Error::Invalid(format!(
                "{}: the kernel declares binding {b}, the wrapper binds {}",
                desc.name, desc.bindings
            )));
        }
        let kinds = desc.kinds()?;
        for (&b, &ty) in refl.bindings.iter().zip(&refl.descriptor_types) {
            let declared = kinds[b as usize];
            if declared.descriptor_type() != ty {
                return Err(Error::Invalid(format!(
                    "{}: binding {b} is {} in the kernel, the wrapper declares {}",
                    desc.name,
                    type_name(ty),
                    type_name(declared.descriptor_type())
                )));
            }
        }
        for (b, kind) in kinds.iter().enumerate() {
            let Descriptor::UniformTexel(format) = *kind else {
                continue;
            };
            let supported = texel_bytes(format).is_some() && {
                let props = unsafe {
                    self.inner
                        .instance
                        .get_physical_device_format_properties(self.inner.physical, format)
                };
                props
                    .buffer_features
                    .contains(vk::FormatFeatureFlags::UNIFORM_TEXEL_BUFFER)
            };
            if !supported {
                return Err(Error::Limit(format!(
                    "{}: binding {b}: the device cannot read {format:?} through a uniform texel buffer",
                    desc.name
                )));
            }
        }
        if refl.push_bytes != desc.push_constant_bytes || refl.push_offsets != desc.push_offsets {
            return Err(Error::Invalid(format!(
                "{}: push-constant block mismatch: GLSL has offsets {:?} ({} bytes), Rust has {:?} ({} bytes)",
                desc.name, refl.push_offsets, refl.push_bytes, desc.push_offsets, desc.push_constant_bytes
            )));
        }
        let key = pipeline_key(desc, &kinds);
        let shared = self
            .inner
            .pipelines
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&key)
            .and_then(std::sync::Weak::upgrade);
        if let Some(objects) = shared {
            self.keep(&objects);
            return Ok(Pipeline::of(desc, kinds, objects));
        }
        let device = self.device();
        let module = unsafe {
            device.create_shader_module(&vk::ShaderModuleCreateInfo::default().code(&words), None)
        }
        .call("vkCreateShaderModule")?;

        let bindings: Vec<_> = kinds
            .iter()
            .enumerate()
            .map(|(i, kind)| {
                vk::DescriptorSetLayoutBinding::default()
                    .binding(i as u32)
                    .descriptor_type(kind.descriptor_type())
                    .descriptor_count(1)
                    .stage_flags(vk::ShaderStageFlags::COMPUTE)
            })
            .collect();
        let set_layout = unsafe {
            device.create_descriptor_set_layout(
                &vk::DescriptorSetLayoutCreateInfo::default().bindings(&bindings),
                None,
            )
        };
        let set_layout = match set_layout {
            Ok(l) => l,
            Err(result) => {
                unsafe { device.destroy_shader_module(module, None) };
                return Err(Error::Vulkan {
                    call: "vkCreateDescriptorSetLayout",
                    result,
                });
            }
        };
        let ranges = [vk::PushConstantRange::default()
            .stage_flags(vk::ShaderStageFlags::COMPUTE)
            .offset(0)
            .size(desc.push_constant_bytes)];
        let set_layouts = [set_layout];
        let mut layout_info = vk::PipelineLayoutCreateInfo::default().set_layouts(&set_layouts);
        if desc.push_constant_bytes > 0 {
            layout_info = layout_info.push_constant_ranges(&ranges);
        }
        let layout = match unsafe { device.create_pipeline_layout(&layout_info, None) } {
            Ok(l) => l,
            Err(result) => unsafe {
                device.destroy_descriptor_set_layout(set_layout, None);
                device.destroy_shader_module(module, None);
                return Err(Error::Vulkan {
                    call: "vkCreatePipelineLayout",
                    result,
                });
            },
        };

        let mut values: Vec<(u32, u32)> =
            (0..3).map(|i| (i, desc.local_size[i as usize])).collect();
        values.extend(desc.spec.iter().map(|&(id, v)| (id, v.bits())));
        let entries: Vec<_> = values
            .iter()
            .enumerate()
            .map(|(i, &(id, _))| vk::SpecializationMapEntry {
                constant_id: id,
                offset: (i * 4) as u32,
                size: 4,
            })
            .collect();
        let data: Vec<u32> = values.iter().map(|&(_, v)| v).collect();
        let spec_info = vk::SpecializationInfo::default()
            .map_entries(&entries)
            .data(bytemuck::cast_slice(&data));
        let mut required = vk::PipelineShaderStageRequiredSubgroupSizeCreateInfo::default();
        let mut stage = vk::PipelineShaderStageCreateInfo::default()
            .stage(vk::ShaderStageFlags::COMPUTE)
            .module(module)
            .name(c"main")
            .specialization_info(&spec_info);
        if let Some(size) = desc.subgroup_size {
            required = required.required_subgroup_size(size);
            stage = stage.push_next(&mut required);
        }
        let create = [vk::ComputePipelineCreateInfo::default()
            .stage(stage)
            .layout(layout)];
        let result =
            unsafe { device.create_compute_pipelines(self.inner.pipeline_cache, &create, None) };
        unsafe { device.destroy_shader_module(module, None) };
        let raw = match result {
            Ok(p) => p[0],
            Err((_, result)) => unsafe {
                device.destroy_pipeline_layout(layout, None);
                device.destroy_descriptor_set_layout(set_layout, None);
                return Err(Error::Vulkan {
                    call: "vkCreateComputePipelines",
                    result,
                });
            },
        };
        let objects = Arc::new(PipelineObjects {
            raw,
            layout,
            set_layout,
            inner: self.inner.clone(),
        });
        // Two threads building the same kernel at once both compile it; the
        // later one's objects are the ones shared from here on.
        let mut pipelines = self
            .inner
            .pipelines
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        pipelines.retain(|_, w| w.strong_count() > 0);
        pipelines.insert(key, Arc::downgrade(&objects));
        drop(pipelines);
        self.keep(&objects);
        Ok(Pipeline::of(desc, kinds, objects))
    }
}
