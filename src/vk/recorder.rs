//! A recording of dispatches, fills and copies over named buffers. Each command
//! declares what it reads and writes; the recorder derives the buffer memory
//! barriers (synchronization2) from that, so kernel code never writes an access
//! mask, and every barrier is still explicit in the recorded command stream.

use std::collections::HashMap;

use ash::vk;

use super::buffer::Buffer;
use super::context::Context;
use super::pipeline::{texel_bytes, Descriptor, Pipeline};
use super::profiler::{ScopeTiming, MAX_SCOPES};
use crate::error::{Error, Result, VkCall};

/// How a dispatch uses one of its buffers. The position in the slice passed to
/// [`Recorder::dispatch`] is the binding number; the pipeline's
/// [`Descriptor`] kind for it decides the access flags of its barriers
/// (uniform and uniform texel bindings only take [`Bind::Read`]).
#[derive(Debug, Clone, Copy)]
pub enum Bind<'a> {
    /// Only read.
    Read(&'a Buffer),
    /// Only written (every element the kernel touches is overwritten).
    Write(&'a Buffer),
    /// Read and written, atomics included.
    ReadWrite(&'a Buffer),
}

impl<'a> Bind<'a> {
    fn buffer(&self) -> &'a Buffer {
        match *self {
            Bind::Read(b) | Bind::Write(b) | Bind::ReadWrite(b) => b,
        }
    }
    fn reads(&self) -> bool {
        !matches!(self, Bind::Write(_))
    }
    fn writes(&self) -> bool {
        !matches!(self, Bind::Read(_))
    }
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct BarrierOp {
    buffer: vk::Buffer,
    src_stage: vk::PipelineStageFlags2,
    src_access: vk::AccessFlags2,
    dst_stage: vk::PipelineStageFlags2,
    dst_access: vk::AccessFlags2,
}

enum Cmd<'a> {
    Barriers(Vec<BarrierOp>),
    Dispatch {
        pipeline: &'a Pipeline,
        buffers: Vec<(&'a Buffer, Descriptor)>,
        push: Vec<u8>,
        groups: [u32; 3],
    },
    Fill {
        buffer: &'a Buffer,
        value: u32,
    },
    Copy {
        src: &'a Buffer,
        dst: &'a Buffer,
        bytes: u64,
    },
    Timestamp(u32),
}

/// Hazard state of one buffer within a recording.
#[derive(Default, Clone, Copy)]
struct BufState {
    /// The last write, if any: its stage and access.
    write: Option<(vk::PipelineStageFlags2, vk::AccessFlags2)>,
    /// Stages the last write has already been made visible to.
    visible_to: vk::PipelineStageFlags2,
    /// Accesses it has been made visible to (a shader stage's storage, uniform
    /// and sampled reads each need their own).
    visible_access: vk::AccessFlags2,
    /// Stages that read the buffer since the last write.
    reads: vk::PipelineStageFlags2,
}

/// A list of commands over buffers, submitted with [`Context::submit`].
pub struct Recorder<'a> {
    ctx: &'a Context,
    cmds: Vec<Cmd<'a>>,
    states: HashMap<vk::Buffer, BufState>,
    scope_names: Vec<String>,
    open_scopes: Vec<u32>,
    omit_barriers: bool,
    barrier_count: usize,
}

const COMPUTE: vk::PipelineStageFlags2 = vk::PipelineStageFlags2::COMPUTE_SHADER;
const TRANSFER: vk::PipelineStageFlags2 = vk::PipelineStageFlags2::TRANSFER;

impl<'a> Recorder<'a> {
    fn new(ctx: &'a Context) -> Self {
        Recorder {
            ctx,
            cmds: Vec::new(),
            states: HashMap::new(),
            scope_names: Vec::new(),
            open_scopes: Vec::new(),
            omit_barriers: false,
            barrier_count: 0,
        }
    }

    /// Test-only switch: record no barriers at all, so that synchronization
    /// validation can be shown to catch the hazards they would have prevented.
    #[doc(hidden)]
    pub fn omit_barriers_for_test(&mut self) {
        self.omit_barriers = true;
    }

    /// Buffer barriers recorded so far.
    pub fn barrier_count(&self) -> usize {
        self.barrier_count
    }

    /// Declares an access and returns the barrier it needs, if any.
    fn access(
        &mut self,
        buffer: &Buffer,
        stage: vk::PipelineStageFlags2,
        read: Option<vk::AccessFlags2>,
        write: Option<vk::AccessFlags2>,
    ) -> Option<BarrierOp> {
        let state = self.states.entry(buffer.raw).or_default();
        let mut src_stage = vk::PipelineStageFlags2::NONE;
        let mut src_access = vk::AccessFlags2::NONE;
        let mut dst_access = vk::AccessFlags2::NONE;
        if let (Some(r), Some((ws, wa))) = (read, state.write) {
            // Read after write: make the write available and visible here.
            if !state.visible_to.contains(stage) || !state.visible_access.contains(r) {
                src_stage |= ws;
                src_access |= wa;
                dst_access |= r;
            }
        }
        if let Some(w) = write {
            if let Some((ws, wa)) = state.write {
                // Write after write: order them and make the first available.
                src_stage |= ws;
                src_access |= wa;
                dst_access |= w;
            }
            if !state.reads.is_empty() {
                // Write after read: an execution dependency suffices.
                src_stage |= state.reads;
                dst_access |= w;
            }
        }
        if let Some(w) = write {
            state.write = Some((stage, w));
            state.visible_to = vk::PipelineStageFlags2::NONE;
            state.visible_access = vk::AccessFlags2::NONE;
            state.reads = vk::PipelineStageFlags2::NONE;
        } else if let Some(r) = read {
            state.reads |= stage;
            state.visible_to |= stage;
            state.visible_access |= r;
        }
        (!src_stage.is_empty()).then_some(BarrierOp {
            buffer: buffer.raw,
            src_stage,
            src_access,
            dst_stage: stage,
            dst_access,
        })
    }

    fn push_barriers(&mut self, ops: Vec<BarrierOp>) {
        if ops.is_empty() || self.omit_barriers {
            return;
        }
        self.barrier_count += ops.len();
        self.cmds.push(Cmd::Barriers(ops));
    }

    /// Records a dispatch of `pipeline` over `groups` workgroups. `binds[i]` is
    /// binding `i`; `push` is the push-constant block (its size must match the
    /// pipeline's).
    pub fn dispatch(
        &mut self,
        pipeline: &'a Pipeline,
        binds: &[Bind<'a>],
        push: &[u8],
        groups: [u32; 3],
    ) -> Result<()> {
        let info = self.ctx.info();
        if binds.len() as u32 != pipeline.bindings {
            return Err(Error::Invalid(format!(
                "{}: {} buffers bound, the kernel has {} bindings",
                pipeline.name(),
                binds.len(),
                pipeline.bindings
            )));
        }
        if push.len() as u32 != pipeline.push_constant_bytes {
            return Err(Error::Invalid(format!(
                "{}: {} bytes of push constants, the kernel takes {}",
                pipeline.name(),
                push.len(),
                pipeline.push_constant_bytes
            )));
        }
        if groups
            .iter()
            .zip(info.max_workgroup_count)
            .any(|(&g, m)| g > m)
        {
            return Err(Error::Limit(format!(
                "{}: {:?} workgroups exceed the device's maxComputeWorkGroupCount {:?}; split \
                 the work",
                pipeline.name(),
                groups,
                info.max_workgroup_count
            )));
        }
        for (i, (b, &kind)) in binds.iter().zip(&pipeline.descriptors).enumerate() {
            let buf = b.buffer();
            let bad = |what: &str| {
                Err(Error::Limit(format!(
                    "{}: binding {i}: buffer '{}' ({} bytes) {what}",
                    pipeline.name(),
                    buf.name(),
                    buf.size()
                )))
            };
            match kind {
                Descriptor::Storage if buf.size() > info.max_storage_buffer_range => {
                    return Err(Error::Limit(format!(
                        "{}: buffer '{}' of {} bytes ({} MiB) exceeds the device's storage-buffer \
                         range (maxStorageBufferRange {} bytes, {} MiB); chunk it",
                        pipeline.name(),
                        buf.name(),
                        buf.size(),
                        buf.size() >> 20,
                        info.max_storage_buffer_range,
                        info.max_storage_buffer_range >> 20
                    )));
                }
                Descriptor::Storage => {}
                _ if b.writes() => {
                    return Err(Error::Invalid(format!(
                        "{}: binding {i} is {kind:?}, read-only, but buffer '{}' is bound for writing",
                        pipeline.name(),
                        buf.name()
                    )));
                }
                Descriptor::Uniform if buf.size() > info.max_uniform_buffer_range => {
                    return bad(&format!(
                        "exceeds the device's uniform-buffer range ({} bytes)",
                        info.max_uniform_buffer_range
                    ));
                }
                Descriptor::Uniform => {}
                Descriptor::UniformTexel(format) => {
                    let texels = buf.padded_size() / texel_bytes(format).unwrap_or(u64::MAX);
                    if texels == 0 || texels > info.max_texel_buffer_elements {
                        return bad(&format!(
                            "holds {texels} {format:?} texels, the device's texel buffers hold 1..={}",
                            info.max_texel_buffer_elements
                        ));
                    }
                }
            }
        }
        // Merge the accesses of a buffer bound more than once.
        let mut merged: Vec<(&'a Buffer, vk::AccessFlags2, vk::AccessFlags2)> = Vec::new();
        for (b, &kind) in binds.iter().zip(&pipeline.descriptors) {
            let read = if b.reads() {
                kind.read_access()
            } else {
                vk::AccessFlags2::NONE
            };
            let write = if b.writes() {
                vk::AccessFlags2::SHADER_STORAGE_WRITE
            } else {
                vk::AccessFlags2::NONE
            };
            match merged.iter_mut().find(|(m, _, _)| m.raw == b.buffer().raw) {
                Some(m) => {
                    m.1 |= read;
                    m.2 |= write;
                }
                None => merged.push((b.buffer(), read, write)),
            }
        }
        let mut ops = Vec::new();
        for (buf, r, w) in merged {
            let read = (!r.is_empty()).then_some(r);
            let write = (!w.is_empty()).then_some(w);
            ops.extend(self.access(buf, COMPUTE, read, write));
        }
        self.push_barriers(ops);
        self.cmds.push(Cmd::Dispatch {
            pipeline,
            buffers: binds
                .iter()
                .zip(&pipeline.descriptors)
                .map(|(b, &kind)| (b.buffer(), kind))
                .collect(),
            push: push.to_vec(),
            groups,
        });
        Ok(())
    }

    /// Fills the whole buffer with a 32-bit pattern (`0` clears it).
    pub fn fill(&mut self, buffer: &'a Buffer, value: u32) {
        let op = self.access(
            buffer,
            TRANSFER,
            None,
            Some(vk::AccessFlags2::TRANSFER_WRITE),
        );
        self.push_barriers(op.into_iter().collect());
        self.cmds.push(Cmd::Fill { buffer, value });
    }

    /// Copies all of `src` (at most `dst`'s size) to the start of `dst`.
    pub fn copy(&mut self, src: &'a Buffer, dst: &'a Buffer) {
        let mut ops: Vec<BarrierOp> = self
            .access(src, TRANSFER, Some(vk::AccessFlags2::TRANSFER_READ), None)
            .into_iter()
            .collect();
        ops.extend(self.access(dst, TRANSFER, None, Some(vk::AccessFlags2::TRANSFER_WRITE)));
        self.push_barriers(ops);
        self.cmds.push(Cmd::Copy {
            src,
            dst,
            bytes: src.size().min(dst.size()),
        });
    }

    /// Opens a named timing scope; close it with [`Recorder::end_scope`].
    pub fn begin_scope(&mut self, name: &str) -> Result<()> {
        let index = self.scope_names.len() as u32;
        if index >= MAX_SCOPES {
            return Err(Error::Limit(format!(
                "more than {MAX_SCOPES} timing scopes in one submission"
            )));
        }
        self.scope_names.push(name.to_string());
        self.open_scopes.push(index);
        self.cmds.push(Cmd::Timestamp(2 * index));
        Ok(())
    }

    /// Closes the innermost open scope.
    pub fn end_scope(&mut self) -> Result<()> {
        let index = self
            .open_scopes
            .pop()
            .ok_or_else(|| Error::Invalid("end_scope without begin_scope".into()))?;
        self.cmds.push(Cmd::Timestamp(2 * index + 1));
        Ok(())
    }
}

/// Descriptor sets and descriptors of each type.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub(crate) struct DescriptorCounts {
    sets: u32,
    types: Vec<(vk::DescriptorType, u32)>,
}

impl DescriptorCounts {
    fn add(&mut self, ty: vk::DescriptorType, n: u32) {
        match self.types.iter_mut().find(|(t, _)| *t == ty) {
            Some((_, c)) => *c += n,
            None => self.types.push((ty, n)),
        }
    }

    fn get(&self, ty: vk::DescriptorType) -> u32 {
        self.types
            .iter()
            .find(|(t, _)| *t == ty)
            .map_or(0, |&(_, c)| c)
    }

    /// Whether a pool of these counts holds `need`.
    fn holds(&self, need: &DescriptorCounts) -> bool {
        self.sets >= need.sets && need.types.iter().all(|&(t, c)| self.get(t) >= c)
    }
}

/// The descriptor pool a context's submissions share: reset (not destroyed)
/// before each submission, and replaced by one twice as large when a
/// submission needs more than it holds, so that a training run of thousands
/// of steps creates a handful of pools, not one per submission.
#[derive(Debug, Default)]
pub(crate) struct DescriptorArena {
    pool: vk::DescriptorPool,
    capacity: DescriptorCounts,
}

impl DescriptorArena {
    /// Returns an empty pool that holds `need` (the previous submission's
    /// sets are released: it has completed).
    fn prepare(
        &mut self,
        device: &ash::Device,
        need: &DescriptorCounts,
    ) -> Result<vk::DescriptorPool> {
        if self.pool != vk::DescriptorPool::null() && self.capacity.holds(need) {
            unsafe {
                device.reset_descriptor_pool(self.pool, vk::DescriptorPoolResetFlags::empty())
            }
            .call("vkResetDescriptorPool")?;
            return Ok(self.pool);
        }
        // Grow to twice what is asked (at least 64 sets), keeping every type
        // the old pool held.
        let mut capacity = DescriptorCounts {
            sets: (2 * need.sets).max(self.capacity.sets).max(64),
            types: self.capacity.types.clone(),
        };
        for &(t, c) in &need.types {
            let want = (2 * c).max(64);
            match capacity.types.iter_mut().find(|(ty, _)| *ty == t) {
                Some((_, have)) => *have = (*have).max(want),
                None => capacity.types.push((t, want)),
            }
        }
        if capacity.types.is_empty() {
            capacity
                .types
                .push((vk::DescriptorType::STORAGE_BUFFER, 64));
        }
        let sizes: Vec<vk::DescriptorPoolSize> = capacity
            .types
            .iter()
            .map(|&(ty, descriptor_count)| vk::DescriptorPoolSize {
                ty,
                descriptor_count,
            })
            .collect();
        let pool = unsafe {
            device.create_descriptor_pool(
                &vk::DescriptorPoolCreateInfo::default()
                    .max_sets(capacity.sets)
                    .pool_sizes(&sizes),
                None,
            )
        }
        .call("vkCreateDescriptorPool")?;
        self.destroy(device);
        self.pool = pool;
        self.capacity = capacity;
        Ok(pool)
    }

    /// Destroys the pool (the context's teardown).
    pub(crate) fn destroy(&mut self, device: &ash::Device) {
        if self.pool != vk::DescriptorPool::null() {
            unsafe { device.destroy_descriptor_pool(self.pool, None) };
            self.pool = vk::DescriptorPool::null();
            self.capacity = DescriptorCounts::default();
        }
    }
}

impl Context {
    /// Starts a recording.
    pub fn recorder(&self) -> Recorder<'_> {
        Recorder::new(self)
    }

    /// Records the commands into a command buffer, submits it, waits for it and
    /// returns the timings of its scopes.
    pub fn submit(&self, rec: Recorder<'_>) -> Result<Vec<ScopeTiming>> {
        if !rec.open_scopes.is_empty() {
            return Err(Error::Invalid(format!(
                "{} timing scope(s) left open",
                rec.open_scopes.len()
            )));
        }
        let device = self.device();
        let mut guard = self.submitter.lock().unwrap_or_else(|e| e.into_inner());
        let sub = &mut *guard;
        let timestamps = self.profiler.enabled && !rec.scope_names.is_empty();

        // The descriptors this submission needs, by type.
        let mut need = DescriptorCounts::default();
        for c in &rec.cmds {
            let Cmd::Dispatch { buffers, .. } = c else {
                continue;
            };
            need.sets += 1;
            for (_, kind) in buffers {
                need.add(kind.descriptor_type(), 1);
            }
        }
        let desc_pool = sub.descriptors.prepare(device, &need)?;
        if sub.cmd == vk::CommandBuffer::null() {
            let alloc = vk::CommandBufferAllocateInfo::default()
                .command_pool(sub.pool)
                .level(vk::CommandBufferLevel::PRIMARY)
                .command_buffer_count(1);
            sub.cmd = unsafe { device.allocate_command_buffers(&alloc) }
                .call("vkAllocateCommandBuffers")?[0];
        }
        let cmd = sub.cmd;
        // Buffer views of the uniform texel bindings, made per dispatch and
        // destroyed once the submission has completed (or failed).
        let mut views: Vec<vk::BufferView> = Vec::new();
        let cleanup = |views: &[vk::BufferView]| unsafe {
            for &view in views {
                device.destroy_buffer_view(view, None);
            }
        };
        let mut submitted = false;
        let result = (|| -> Result<()> {
            unsafe {
                // The pool's RESET_COMMAND_BUFFER flag lets this begin reset
                // the previous submission's recording (it has completed:
                // every submission waits for its fence).
                device
                    .begin_command_buffer(
                        cmd,
                        &vk::CommandBufferBeginInfo::default()
                            .flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT),
                    )
                    .call("vkBeginCommandBuffer")?;
                if timestamps {
                    device.cmd_reset_query_pool(
                        cmd,
                        self.profiler.pool,
                        0,
                        rec.scope_names.len() as u32 * 2,
                    );
                }
                for c in &rec.cmds {
                    match c {
                        Cmd::Barriers(ops) => {
                            let barriers: Vec<_> = ops
                                .iter()
                                .map(|o| {
                                    vk::BufferMemoryBarrier2::default()
                                        .src_stage_mask(o.src_stage)
                                        .src_access_mask(o.src_access)
                                        .dst_stage_mask(o.dst_stage)
                                        .dst_access_mask(o.dst_access)
                                        .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                                        .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                                        .buffer(o.buffer)
                                        .offset(0)
                                        .size(vk::WHOLE_SIZE)
                                })
                                .collect();
                            device.cmd_pipeline_barrier2(
                                cmd,
                                &vk::DependencyInfo::default().buffer_memory_barriers(&barriers),
                            );
                        }
                        Cmd::Dispatch {
                            pipeline,
                            buffers,
                            push,
                            groups,
                        } => {
                            let layouts = [pipeline.objects.set_layout];
                            let set = device
                                .allocate_descriptor_sets(
                                    &vk::DescriptorSetAllocateInfo::default()
                                        .descriptor_pool(desc_pool)
                                        .set_layouts(&layouts),
                                )
                                .call("vkAllocateDescriptorSets")?[0];
                            let mut infos: Vec<[vk::DescriptorBufferInfo; 1]> =
                                Vec::with_capacity(buffers.len());
                            let mut texels: Vec<[vk::BufferView; 1]> =
                                Vec::with_capacity(buffers.len());
                            for &(b, kind) in buffers {
                                // Uniform ranges must name their size (at most
                                // maxUniformBufferRange, checked when recorded).
                                let range = match kind {
                                    Descriptor::Uniform => b.size(),
                                    _ => vk::WHOLE_SIZE,
                                };
                                infos.push([vk::DescriptorBufferInfo::default()
                                    .buffer(b.raw)
                                    .offset(0)
                                    .range(range)]);
                                if let Descriptor::UniformTexel(format) = kind {
                                    let texel = texel_bytes(format).unwrap_or(1);
                                    let view = device
                                        .create_buffer_view(
                                            &vk::BufferViewCreateInfo::default()
                                                .buffer(b.raw)
                                                .format(format)
                                                .offset(0)
                                                .range(b.padded_size() / texel * texel),
                                            None,
                                        )
                                        .call("vkCreateBufferView")?;
                                    views.push(view);
                                    texels.push([view]);
                                } else {
                                    texels.push([vk::BufferView::null()]);
                                }
                            }
                            let writes: Vec<_> = buffers
                                .iter()
                                .enumerate()
                                .map(|(i, &(_, kind))| {
                                    let write = vk::WriteDescriptorSet::default()
                                        .dst_set(set)
                                        .dst_binding(i as u32)
                                        .descriptor_type(kind.descriptor_type());
                                    match kind {
                                        Descriptor::UniformTexel(_) => {
                                            write.texel_buffer_view(&texels[i])
                                        }
                                        _ => write.buffer_info(&infos[i]),
                                    }
                                })
                                .collect();
                            device.update_descriptor_sets(&writes, &[]);
                            device.cmd_bind_pipeline(
                                cmd,
                                vk::PipelineBindPoint::COMPUTE,
                                pipeline.objects.raw,
                            );
                            device.cmd_bind_descriptor_sets(
                                cmd,
                                vk::PipelineBindPoint::COMPUTE,
                                pipeline.objects.layout,
                                0,
                                &[set],
                                &[],
                            );
                            if !push.is_empty() {
                                device.cmd_push_constants(
                                    cmd,
                                    pipeline.objects.layout,
                                    vk::ShaderStageFlags::COMPUTE,
                                    0,
                                    push,
                                );
                            }
                            device.cmd_dispatch(cmd, groups[0], groups[1], groups[2]);
                        }
                        Cmd::Fill { buffer, value } => {
                            device.cmd_fill_buffer(cmd, buffer.raw, 0, vk::WHOLE_SIZE, *value);
                        }
                        Cmd::Copy { src, dst, bytes } => {
                            let region = [vk::BufferCopy {
                                src_offset: 0,
                                dst_offset: 0,
                                size: *bytes,
                            }];
                            device.cmd_copy_buffer(cmd, src.raw, dst.raw, &region);
                        }
                        Cmd::Timestamp(q) => {
                            if timestamps {
                                device.cmd_write_timestamp2(
                                    cmd,
                                    vk::PipelineStageFlags2::ALL_COMMANDS,
                                    self.profiler.pool,
                                    *q,
                                );
                            }
                        }
                    }
                }
                // Make every device write visible to the host once the fence signals.
                let to_host = [vk::MemoryBarrier2::default()
                    .src_stage_mask(vk::PipelineStageFlags2::ALL_COMMANDS)
                    .src_access_mask(vk::AccessFlags2::MEMORY_WRITE)
                    .dst_stage_mask(vk::PipelineStageFlags2::HOST)
                    .dst_access_mask(vk::AccessFlags2::HOST_READ)];
                device.cmd_pipeline_barrier2(
                    cmd,
                    &vk::DependencyInfo::default().memory_barriers(&to_host),
                );
                device.end_command_buffer(cmd).call("vkEndCommandBuffer")?;
                let cmds = [cmd];
                let submit = [vk::SubmitInfo::default().command_buffers(&cmds)];
                device
                    .queue_submit(sub.queue, &submit, sub.fence)
                    .call("vkQueueSubmit")?;
                submitted = true;
                let waited = device
                    .wait_for_fences(&[sub.fence], true, u64::MAX)
                    .call("vkWaitForFences");
                device.reset_fences(&[sub.fence]).call("vkResetFences")?;
                waited
            }
        })();
        cleanup(&views);
        if result.is_err() && !submitted {
            // A recording that failed half-way leaves the command buffer in
            // the recording state, where it cannot be begun again: free it,
            // and the next submission allocates a fresh one.
            unsafe { device.free_command_buffers(sub.pool, &[cmd]) };
            sub.cmd = vk::CommandBuffer::null();
        }
        result?;
        if timestamps {
            self.profiler.read(device, &rec.scope_names)
        } else {
            Ok(Vec::new())
        }
    }
}
