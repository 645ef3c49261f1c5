//! Buffers through gpu-allocator, each with a debug name.
//!
//! Every buffer is device-local and may be bound as a storage buffer, a uniform
//! buffer or a uniform texel buffer, and read through its device address: the
//! usage flags only permit those bindings (their size limits apply to what a
//! dispatch binds, checked by the recorder, not to the buffer). Where its memory type is also host
//! visible (lavapipe, integrated GPUs, resizable BAR) it is mapped and read or
//! written directly; elsewhere uploads and downloads go through a staging buffer.

use std::sync::Arc;

use ash::vk;
use gpu_allocator::vulkan::{Allocation, AllocationCreateDesc, AllocationScheme};
use gpu_allocator::MemoryLocation;

use super::context::{Context, Inner};
use crate::error::{Error, Result, VkCall};

/// Every buffer's `VkBuffer` spans a whole number of these bytes (one 4-float
/// texel): a kernel may fetch the last texel of a texel view that a buffer of
/// `3 n` floats only partly fills (the lane-per-sample hash forward and table
/// backward read positions as 2-float texels) and stay in bounds.
pub const BUFFER_PAD: u64 = 16;

/// A buffer on the device.
pub struct Buffer {
    pub(crate) raw: vk::Buffer,
    allocation: Option<Allocation>,
    size: u64,
    /// The `VkBuffer`'s size: `size` rounded up to [`BUFFER_PAD`] bytes.
    padded: u64,
    name: String,
    address: vk::DeviceAddress,
    /// Whether the host reads and writes it through its mapping (false for
    /// memory that is not host-visible, or when staging is forced).
    direct: bool,
    inner: Arc<Inner>,
}

impl std::fmt::Debug for Buffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Buffer({:?}, {} bytes)", self.name, self.size)
    }
}

impl Buffer {
    /// Size in bytes, as requested.
    pub fn size(&self) -> u64 {
        self.size
    }

    /// Bytes the `VkBuffer` spans: [`Buffer::size`] rounded up to
    /// [`BUFFER_PAD`] (at least 16). Texel-buffer views span this, so a view of
    /// 2- or 4-float texels covers the texel a trailing float starts.
    pub fn padded_size(&self) -> u64 {
        self.padded
    }

    /// The debug name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Device address, for `buffer_reference` access in shaders.
    pub fn device_address(&self) -> u64 {
        self.address
    }

    /// Fails unless the buffer holds at least `bytes` bytes; the message names
    /// the kernel, the argument and the buffer.
    pub fn require(&self, kernel: &str, what: &str, bytes: u64) -> Result<()> {
        if self.size < bytes {
            return Err(Error::Invalid(format!(
                "{kernel}: {what} buffer '{}' holds {} bytes, {bytes} needed",
                self.name, self.size
            )));
        }
        Ok(())
    }

    /// Whether the host reads and writes the buffer's memory directly.
    pub fn is_mapped(&self) -> bool {
        self.direct
            && self
                .allocation
                .as_ref()
                .is_some_and(|a| a.mapped_ptr().is_some())
    }

    /// Copies `src` into the mapped memory at byte `offset`; false if not mapped.
    fn write_mapped(&self, offset: usize, src: &[u8]) -> bool {
        let Some(ptr) = self
            .allocation
            .as_ref()
            .and_then(|a| a.mapped_ptr())
            .filter(|_| self.direct)
        else {
            return false;
        };
        assert!(offset + src.len() <= self.size as usize);
        // SAFETY: the mapping spans the allocation, which holds `size` bytes; the
        // device is idle on this buffer between submissions (submit waits).
        unsafe {
            std::ptr::copy_nonoverlapping(
                src.as_ptr(),
                (ptr.as_ptr() as *mut u8).add(offset),
                src.len(),
            )
        };
        true
    }

    /// Copies mapped memory into `dst`; false if not mapped.
    fn read_mapped(&self, dst: &mut [u8]) -> bool {
        let Some(ptr) = self
            .allocation
            .as_ref()
            .and_then(|a| a.mapped_ptr())
            .filter(|_| self.direct)
        else {
            return false;
        };
        assert!(dst.len() <= self.size as usize);
        // SAFETY: as in `write_mapped`.
        unsafe {
            std::ptr::copy_nonoverlapping(ptr.as_ptr() as *const u8, dst.as_mut_ptr(), dst.len())
        };
        true
    }
}

impl Drop for Buffer {
    fn drop(&mut self) {
        unsafe { self.inner.device.destroy_buffer(self.raw, None) };
        if let Some(a) = self.allocation.take() {
            let mut alloc = self
                .inner
                .allocator
                .lock()
                .unwrap_or_else(|e| e.into_inner());
            let _ = alloc.free(a);
        }
    }
}

impl Context {
    fn make_buffer(&self, name: &str, bytes: u64, location: MemoryLocation) -> Result<Buffer> {
        let size = bytes.max(4).next_multiple_of(BUFFER_PAD);
        let heap = self.info().max_heap_bytes;
        if heap > 0 && size > heap {
            return Err(Error::Limit(format!(
                "buffer '{name}' of {bytes} bytes ({} MiB) exceeds the device's largest memory \
                 heap (VkMemoryHeap size {heap} bytes, {} MiB)",
                bytes >> 20,
                heap >> 20
            )));
        }
        let device = &self.inner.device;
        let info = vk::BufferCreateInfo::default()
            .size(size)
            .usage(
                vk::BufferUsageFlags::STORAGE_BUFFER
                    | vk::BufferUsageFlags::UNIFORM_BUFFER
                    | vk::BufferUsageFlags::UNIFORM_TEXEL_BUFFER
                    | vk::BufferUsageFlags::TRANSFER_SRC
                    | vk::BufferUsageFlags::TRANSFER_DST
                    | vk::BufferUsageFlags::SHADER_DEVICE_ADDRESS,
            )
            .sharing_mode(vk::SharingMode::EXCLUSIVE);
        let raw = unsafe { device.create_buffer(&info, None) }.call("vkCreateBuffer")?;
        let requirements = unsafe { device.get_buffer_memory_requirements(raw) };
        let allocation = self
            .inner
            .allocator
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .allocate(&AllocationCreateDesc {
                name,
                requirements,
                location,
                linear: true,
                allocation_scheme: AllocationScheme::GpuAllocatorManaged,
            });
        let allocation = match allocation {
            Ok(a) => a,
            Err(source) => {
                unsafe { device.destroy_buffer(raw, None) };
                return Err(Error::Alloc {
                    name: name.into(),
                    bytes,
                    source,
                });
            }
        };
        let buffer = Buffer {
            raw,
            allocation: None,
            size: bytes,
            padded: size,
            name: name.to_string(),
            address: 0,
            direct: location != MemoryLocation::GpuOnly || !self.force_staging,
            inner: self.inner.clone(),
        };
        let mut buffer = buffer;
        unsafe { device.bind_buffer_memory(raw, allocation.memory(), allocation.offset()) }
            .call("vkBindBufferMemory")?;
        buffer.allocation = Some(allocation);
        buffer.address = unsafe {
            device.get_buffer_device_address(&vk::BufferDeviceAddressInfo::default().buffer(raw))
        };
        self.set_debug_name(raw, name);
        Ok(buffer)
    }

    fn set_debug_name(&self, raw: vk::Buffer, name: &str) {
        if !self.validation_enabled() {
            return;
        }
        let loader = ash::ext::debug_utils::Device::new(&self.inner.instance, &self.inner.device);
        if let Ok(cname) = std::ffi::CString::new(name) {
            let info = vk::DebugUtilsObjectNameInfoEXT::default()
                .object_handle(raw)
                .object_name(&cname);
            let _ = unsafe { loader.set_debug_utils_object_name(&info) };
        }
    }

    /// A zero-initialised device buffer of `bytes` bytes.
    pub fn create_buffer(&self, name: &str, bytes: u64) -> Result<Buffer> {
        let buffer = self.make_buffer(name, bytes, MemoryLocation::GpuOnly)?;
        if !buffer.write_mapped(0, &vec![0u8; bytes as usize]) {
            let mut rec = self.recorder();
            rec.fill(&buffer, 0);
            self.submit(rec)?;
        }
        Ok(buffer)
    }

    /// A device buffer holding `data`.
    pub fn buffer_from<T: bytemuck::Pod>(&self, name: &str, data: &[T]) -> Result<Buffer> {
        let bytes = std::mem::size_of_val(data) as u64;
        let buffer = self.make_buffer(name, bytes, MemoryLocation::GpuOnly)?;
        self.upload(&buffer, data)?;
        Ok(buffer)
    }

    /// Writes `data` at the start of `buffer`.
    pub fn upload<T: bytemuck::Pod>(&self, buffer: &Buffer, data: &[T]) -> Result<()> {
        let src: &[u8] = bytemuck::cast_slice(data);
        if src.len() as u64 > buffer.size {
            return Err(Error::Invalid(format!(
                "upload of {} bytes into buffer '{}' of {} bytes",
                src.len(),
                buffer.name,
                buffer.size
            )));
        }
        if src.is_empty() || buffer.write_mapped(0, src) {
            return Ok(());
        }
        let staging =
            self.make_buffer("staging upload", src.len() as u64, MemoryLocation::CpuToGpu)?;
        if !staging.write_mapped(0, src) {
            return Err(Error::Limit("staging buffer is not host visible".into()));
        }
        let mut rec = self.recorder();
        rec.copy(&staging, buffer);
        self.submit(rec)?;
        Ok(())
    }

    /// Reads the whole buffer as a vector of `T` (its size must be a multiple of `T`'s).
    pub fn download<T: bytemuck::Pod>(&self, buffer: &Buffer) -> Result<Vec<T>> {
        let elem = std::mem::size_of::<T>() as u64;
        if !buffer.size.is_multiple_of(elem) {
            return Err(Error::Invalid(format!(
                "buffer '{}' of {} bytes is not a whole number of {}-byte elements",
                buffer.name, buffer.size, elem
            )));
        }
        let mut out = vec![T::zeroed(); (buffer.size / elem) as usize];
        if out.is_empty() || buffer.read_mapped(bytemuck::cast_slice_mut(&mut out)) {
            return Ok(out);
        }
        let staging =
            self.make_buffer("staging download", buffer.size, MemoryLocation::GpuToCpu)?;
        let mut rec = self.recorder();
        rec.copy(buffer, &staging);
        self.submit(rec)?;
        if !staging.read_mapped(bytemuck::cast_slice_mut(&mut out)) {
            return Err(Error::Limit("staging buffer is not host visible".into()));
        }
        Ok(out)
    }
}
