//! A minimal SPIR-V reader: just enough to check that a kernel's declared
//! bindings (and their descriptor types) and push-constant block match what
//! its Rust wrapper passes, so a hand-written `#[repr(C)]` copy of a GLSL block
//! cannot drift.

use std::collections::HashMap;

use ash::vk;

use crate::error::{Error, Result};

/// What a compute kernel's SPIR-V declares.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Reflection {
    /// Binding numbers of descriptor set 0.
    pub bindings: Vec<u32>,
    /// The descriptor type of each of `bindings`, in the same order.
    pub descriptor_types: Vec<vk::DescriptorType>,
    /// Byte offsets of the push-constant block's members, in declaration order.
    pub push_offsets: Vec<u32>,
    /// Size of the push-constant block (last member's offset plus its size).
    pub push_bytes: u32,
}

const OP_TYPE_INT: u32 = 21;
const OP_TYPE_FLOAT: u32 = 22;
const OP_TYPE_VECTOR: u32 = 23;
const OP_TYPE_IMAGE: u32 = 25;
const OP_TYPE_SAMPLER: u32 = 26;
const OP_TYPE_SAMPLED_IMAGE: u32 = 27;
const OP_TYPE_ARRAY: u32 = 28;
const OP_TYPE_RUNTIME_ARRAY: u32 = 29;
const OP_TYPE_STRUCT: u32 = 30;
const OP_TYPE_POINTER: u32 = 32;
const OP_VARIABLE: u32 = 59;
const OP_DECORATE: u32 = 71;
const OP_MEMBER_DECORATE: u32 = 72;
const DECORATION_BUFFER_BLOCK: u32 = 3;
const DECORATION_BINDING: u32 = 33;
const DECORATION_OFFSET: u32 = 35;
const DIM_BUFFER: u32 = 5;
const STORAGE_UNIFORM_CONSTANT: u32 = 0;
const STORAGE_UNIFORM: u32 = 2;
const STORAGE_PUSH_CONSTANT: u32 = 9;
const STORAGE_STORAGE_BUFFER: u32 = 12;
const STORAGE_PHYSICAL_BUFFER: u32 = 5349;

/// A type a descriptor may point to.
#[derive(Clone, Copy)]
enum Resource {
    /// `OpTypeImage`: its dimensionality and `Sampled` operand.
    Image {
        dim: u32,
        sampled: u32,
    },
    /// `OpTypeSampledImage` of this image type.
    SampledImage(u32),
    Sampler,
    /// An array of this element type (arrays of descriptors).
    Array(u32),
}

/// The descriptor type of a variable of `storage` class pointing at `ty`.
fn descriptor_type(
    storage: u32,
    mut ty: u32,
    resources: &HashMap<u32, Resource>,
    buffer_blocks: &[u32],
) -> Option<vk::DescriptorType> {
    while let Some(Resource::Array(elem)) = resources.get(&ty) {
        ty = *elem;
    }
    match storage {
        STORAGE_STORAGE_BUFFER => Some(vk::DescriptorType::STORAGE_BUFFER),
        STORAGE_UNIFORM if buffer_blocks.contains(&ty) => Some(vk::DescriptorType::STORAGE_BUFFER),
        STORAGE_UNIFORM => Some(vk::DescriptorType::UNIFORM_BUFFER),
        STORAGE_UNIFORM_CONSTANT => Some(match *resources.get(&ty)? {
            Resource::Image { dim, sampled } => match (dim == DIM_BUFFER, sampled == 2) {
                (true, false) => vk::DescriptorType::UNIFORM_TEXEL_BUFFER,
                (true, true) => vk::DescriptorType::STORAGE_TEXEL_BUFFER,
                (false, false) => vk::DescriptorType::SAMPLED_IMAGE,
                (false, true) => vk::DescriptorType::STORAGE_IMAGE,
            },
            Resource::SampledImage(image) => match resources.get(&image) {
                Some(Resource::Image { dim, .. }) if *dim == DIM_BUFFER => {
                    vk::DescriptorType::UNIFORM_TEXEL_BUFFER
                }
                _ => vk::DescriptorType::COMBINED_IMAGE_SAMPLER,
            },
            Resource::Sampler => vk::DescriptorType::SAMPLER,
            Resource::Array(_) => return None,
        }),
        _ => None,
    }
}

/// Reads bindings and the push-constant layout from SPIR-V words.
pub fn reflect(words: &[u32]) -> Result<Reflection> {
    if words.len() < 5 || words[0] != 0x0723_0203 {
        return Err(Error::Invalid("not a SPIR-V module".into()));
    }
    let mut sizes: HashMap<u32, u32> = HashMap::new();
    let mut structs: HashMap<u32, Vec<u32>> = HashMap::new();
    let mut pointers: HashMap<u32, (u32, u32)> = HashMap::new();
    let mut offsets: HashMap<(u32, u32), u32> = HashMap::new();
    let mut resources: HashMap<u32, Resource> = HashMap::new();
    let mut buffer_blocks = Vec::new();
    // Variable id -> (storage class, pointee type).
    let mut variables: HashMap<u32, (u32, u32)> = HashMap::new();
    // (variable id, binding), in declaration order.
    let mut decorated: Vec<(u32, u32)> = Vec::new();
    let mut push_type = None;
    let mut i = 5;
    while i < words.len() {
        let count = (words[i] >> 16) as usize;
        let op = words[i] & 0xffff;
        if count == 0 || i + count > words.len() {
            return Err(Error::Invalid("truncated SPIR-V instruction".into()));
        }
        let w = &words[i..i + count];
        match op {
            OP_TYPE_INT | OP_TYPE_FLOAT => {
                sizes.insert(w[1], w[2] / 8);
            }
            OP_TYPE_VECTOR => {
                let s = sizes.get(&w[2]).copied().unwrap_or(0) * w[3];
                sizes.insert(w[1], s);
            }
            OP_TYPE_STRUCT => {
                structs.insert(w[1], w[2..].to_vec());
            }
            OP_TYPE_IMAGE if count >= 9 => {
                resources.insert(
                    w[1],
                    Resource::Image {
                        dim: w[3],
                        sampled: w[7],
                    },
                );
            }
            OP_TYPE_SAMPLER => {
                resources.insert(w[1], Resource::Sampler);
            }
            OP_TYPE_SAMPLED_IMAGE => {
                resources.insert(w[1], Resource::SampledImage(w[2]));
            }
            OP_TYPE_ARRAY | OP_TYPE_RUNTIME_ARRAY => {
                resources.insert(w[1], Resource::Array(w[2]));
            }
            OP_TYPE_POINTER => {
                pointers.insert(w[1], (w[2], w[3]));
                if w[2] == STORAGE_PHYSICAL_BUFFER {
                    sizes.insert(w[1], 8);
                }
            }
            OP_VARIABLE if w[3] == STORAGE_PUSH_CONSTANT => {
                push_type = pointers.get(&w[1]).map(|p| p.1);
            }
            OP_VARIABLE => {
                if let Some(&(_, pointee)) = pointers.get(&w[1]) {
                    variables.insert(w[2], (w[3], pointee));
                }
            }
            OP_DECORATE if w[2] == DECORATION_BINDING => decorated.push((w[1], w[3])),
            OP_DECORATE if w[2] == DECORATION_BUFFER_BLOCK => buffer_blocks.push(w[1]),
            OP_MEMBER_DECORATE if w[3] == DECORATION_OFFSET => {
                offsets.insert((w[1], w[2]), w[4]);
            }
            _ => {}
        }
        i += count;
    }
    // Binding -> descriptor type; aliased bindings must agree.
    let mut types: Vec<(u32, vk::DescriptorType)> = Vec::new();
    for (var, binding) in decorated {
        let ty = variables
            .get(&var)
            .and_then(|&(storage, pointee)| {
                descriptor_type(storage, pointee, &resources, &buffer_blocks)
            })
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "binding {binding} is a resource that is not a buffer, texel buffer, image or sampler"
                ))
            })?;
        match types.iter().find(|(b, _)| *b == binding) {
            Some(&(_, other)) if other != ty => {
                return Err(Error::Invalid(format!(
                    "binding {binding} is declared as both {other:?} and {ty:?}"
                )))
            }
            Some(_) => {}
            None => types.push((binding, ty)),
        }
    }
    types.sort_unstable_by_key(|&(b, _)| b);
    let mut out = Reflection {
        bindings: types.iter().map(|&(b, _)| b).collect(),
        descriptor_types: types.iter().map(|&(_, t)| t).collect(),
        ..Default::default()
    };
    if let Some(ty) = push_type {
        let members = structs
            .get(&ty)
            .ok_or_else(|| Error::Invalid("push-constant block is not a struct".into()))?;
        for m in 0..members.len() as u32 {
            out.push_offsets
                .push(offsets.get(&(ty, m)).copied().unwrap_or(0));
        }
        if let (Some(&last_off), Some(last_ty)) = (out.push_offsets.last(), members.last()) {
            let size = sizes.get(last_ty).copied().ok_or_else(|| {
                Error::Invalid(
                    "push-constant block ends in a member that is not a scalar or vector".into(),
                )
            })?;
            out.push_bytes = last_off + size;
        }
    }
    Ok(out)
}

/// A `#[repr(C)]` push-constant block whose field offsets are known, so
/// pipeline creation can compare them with the GLSL block's. Implement it with
/// [`crate::push_constants!`].
pub trait PushConstants: bytemuck::Pod {
    /// Byte offset of every field, in declaration order.
    const OFFSETS: &'static [u32];
}

impl PushConstants for () {
    const OFFSETS: &'static [u32] = &[];
}

/// Declares a `#[repr(C)]`, `Pod` push-constant struct and its field offsets.
/// Fields must be laid out without implicit padding (add explicit `_pad` fields).
#[macro_export]
macro_rules! push_constants {
    ($(#[$meta:meta])* $vis:vis struct $name:ident { $($(#[$fmeta:meta])* $fvis:vis $field:ident : $ty:ty),* $(,)? }) => {
        $(#[$meta])*
        #[repr(C)]
        #[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
        $vis struct $name { $($(#[$fmeta])* $fvis $field: $ty),* }
        impl $crate::vk::PushConstants for $name {
            const OFFSETS: &'static [u32] = &[$(::std::mem::offset_of!($name, $field) as u32),*];
        }
    };
}
