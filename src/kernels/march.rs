//! Host side of `glsl/march_count.comp`, `glsl/march_scan.comp` and
//! `glsl/march_write.comp`: Instant-NGP's ray marcher over the occupancy
//! bitfield ([`crate::kernels::occupancy`]). Oracle (and the exact step,
//! skip and compaction rules): [`crate::oracle::march`].
//!
//! [`Marcher::record`] records three stages, deterministic end to end:
//! 1. `march_count`: one invocation per ray marches it and writes its sample
//!    count (at most `max_samples`);
//! 2. `march_scan`: an in-place exclusive prefix sum of the counts
//!    (`[n_rays + 1]`, the last element the total), blocks of 1024 scanned in
//!    shared memory, block totals scanned recursively, then added back;
//! 3. `march_write`: every ray marches again and writes its samples at its
//!    offset, if `offset + count <= capacity` (else its count is 0: rays
//!    beyond capacity are dropped whole, a prefix of the rays always fits).
//!
//! Outputs use the layout `glsl/composite.comp` reads: `rays` (offset,
//! count), per-sample `dt` and `t` (world units), plus positions normalised
//! to the march domain (the hash encoding's input) and directions (the SH
//! encoding's input). `totals = [written, wanted]` stays on the device; read
//! it only when the sample count is needed.

use crate::error::{Error, Result};
pub use crate::oracle::march::{MarchParams, MAX_ITERATIONS};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` in `glsl/common/march.glsl`.
    pub struct MarchPush {
        pub n_rays: u32,
        pub capacity: u32,
        pub max_samples: u32,
        pub res: u32,
        pub cascades: u32,
        pub jitter: u32,
        pub seed: u32,
        pub box_min_x: f32,
        pub box_min_y: f32,
        pub box_min_z: f32,
        pub inv_size_x: f32,
        pub inv_size_y: f32,
        pub inv_size_z: f32,
        pub dt_min: f32,
        pub dt_max: f32,
        pub cone_angle: f32,
        pub dt_to_cells: f32,
        pub near: f32,
    }
}

impl MarchPush {
    /// The push constants for `n_rays` rays marched with `params` into
    /// `capacity` sample slots, the first samples jittered from `seed`.
    pub fn new(params: &MarchParams, n_rays: u32, capacity: u32, seed: Option<u32>) -> Self {
        MarchPush {
            n_rays,
            capacity,
            max_samples: params.max_samples,
            res: params.layout.res,
            cascades: params.layout.cascades,
            jitter: seed.is_some() as u32,
            seed: seed.unwrap_or(0),
            box_min_x: params.box_min[0],
            box_min_y: params.box_min[1],
            box_min_z: params.box_min[2],
            inv_size_x: params.inv_size[0],
            inv_size_y: params.inv_size[1],
            inv_size_z: params.inv_size[2],
            dt_min: params.dt_min,
            dt_max: params.dt_max,
            cone_angle: params.cone_angle,
            dt_to_cells: params.dt_to_cells,
            near: params.near,
        }
    }
}

push_constants! {
    /// Mirrors `Push` in `glsl/march_scan.comp`.
    pub struct ScanPush {
        pub n: u32,
        pub phase: u32,
    }
}

/// Elements each scan invocation handles.
const SCAN_ITEMS: u32 = 4;

/// The rays to march.
#[derive(Debug, Clone, Copy)]
pub struct RayBuffers<'a> {
    /// origins: `[n_rays, 3]` f32, world units.
    pub origins: &'a Buffer,
    /// dirs: `[n_rays, 3]` f32, unit length.
    pub dirs: &'a Buffer,
}

/// Where the samples go. The capacity `S` is the smallest of
/// `positions / 12`, `dirs / 12`, `dt / 4`, `t / 4` bytes.
#[derive(Debug, Clone, Copy)]
pub struct MarchBuffers<'a> {
    /// rays: `[n_rays]` (u32 offset, u32 count), the compositor's `rays`.
    pub rays: &'a Buffer,
    /// positions: `[S, 3]` f32, normalised to the march domain, in `[0, 1]^3`.
    pub positions: &'a Buffer,
    /// dirs: `[S, 3]` f32, the ray's direction.
    pub dirs: &'a Buffer,
    /// dt: `[S]` f32, step length (world units).
    pub dt: &'a Buffer,
    /// t: `[S]` f32, distance along the ray (world units).
    pub t: &'a Buffer,
    /// totals: `[2]` u32, (samples written, samples all rays wanted).
    pub totals: &'a Buffer,
}

/// The ray marcher.
pub struct Marcher {
    count: Pipeline,
    write: Pipeline,
    count_resume: Pipeline,
    write_resume: Pipeline,
    scan: Pipeline,
    /// `[max_rays + 1]` u32: counts, then offsets.
    offsets: Buffer,
    /// Block totals of each scan level.
    levels: Vec<Buffer>,
    max_rays: u32,
    max_groups: u32,
}

impl Marcher {
    /// Builds the pipelines and scratch space for batches of up to `max_rays`.
    pub fn new(ctx: &Context, max_rays: u32) -> Result<Self> {
        let info = ctx.info();
        // One ray per invocation, loops of uneven length (as the compositor).
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(128);
        let march = |name: &str, spirv: &[u8], bindings: u32| {
            ctx.create_pipeline(
                &PipelineDesc::new(name, spirv, bindings)
                    .push::<MarchPush>()
                    .local_size([wg, 1, 1]),
            )
        };
        let count = march("march_count", shaders::MARCH_COUNT, 4)?;
        let write = march("march_write", shaders::MARCH_WRITE, 10)?;
        let count_resume = march("march_count_resume", shaders::MARCH_COUNT_RESUME, 5)?;
        let write_resume = march("march_write_resume", shaders::MARCH_WRITE_RESUME, 11)?;
        let scan_wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        let spec = [(3, Spec::U32(SCAN_ITEMS)), (4, Spec::U32(scan_wg))];
        let scan = ctx.create_pipeline(
            &PipelineDesc::new("march_scan", shaders::MARCH_SCAN, 2)
                .push::<ScanPush>()
                .local_size([scan_wg, 1, 1])
                .spec(&spec),
        )?;
        let max_groups = info.max_workgroup_count[0];
        if max_rays as u64 + 1 > max_groups as u64 * wg as u64 {
            return Err(Error::Limit(format!(
                "march: {max_rays} rays need more than the device's {max_groups} workgroups"
            )));
        }
        let per_block = (scan_wg * SCAN_ITEMS) as u64;
        let mut levels = Vec::new();
        let mut n = max_rays as u64 + 1;
        loop {
            let blocks = n.div_ceil(per_block);
            levels.push(
                ctx.create_buffer(&format!("march scan level {}", levels.len()), 4 * blocks)?,
            );
            if blocks <= 1 {
                break;
            }
            n = blocks;
        }
        Ok(Marcher {
            count,
            write,
            count_resume,
            write_resume,
            scan,
            offsets: ctx.create_buffer("march offsets", 4 * (max_rays as u64 + 1))?,
            levels,
            max_rays,
            max_groups,
        })
    }

    /// The rays per batch at most.
    pub fn max_rays(&self) -> u32 {
        self.max_rays
    }

    /// `[max_rays + 1]` u32: after [`Marcher::record`], the exclusive offsets
    /// of the sample counts (element `n_rays` the total).
    pub fn offsets(&self) -> &Buffer {
        &self.offsets
    }

    /// Records an in-place exclusive prefix sum of the first `n` u32 of
    /// `data` (`n <= max_rays + 1`).
    pub fn record_scan<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        data: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n as u64 > self.max_rays as u64 + 1 {
            return Err(Error::Invalid(format!(
                "march_scan: {n} elements, built for at most {}",
                self.max_rays as u64 + 1
            )));
        }
        data.require("march", "scan data", 4 * n as u64)?;
        self.scan_level(rec, data, n, 0)
    }

    fn scan_level<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        data: &'a Buffer,
        n: u32,
        level: usize,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let per_block = self.scan.local_size()[0] * SCAN_ITEMS;
        let blocks = n.div_ceil(per_block);
        let sums = &self.levels[level];
        let mut push = ScanPush { n, phase: 0 };
        rec.dispatch(
            &self.scan,
            &[Bind::ReadWrite(data), Bind::Write(sums)],
            bytemuck::bytes_of(&push),
            [blocks, 1, 1],
        )?;
        if blocks > 1 {
            self.scan_level(rec, sums, blocks, level + 1)?;
            push.phase = 1;
            rec.dispatch(
                &self.scan,
                &[Bind::ReadWrite(data), Bind::Read(sums)],
                bytemuck::bytes_of(&push),
                [blocks, 1, 1],
            )?;
        }
        Ok(())
    }

    /// Records the march of `n_rays` rays through `bitfield` (the occupancy
    /// grid's, laid out as `params.layout`); `seed` jitters each ray's first
    /// sample (training), `None` for rendering. Zero rays only zero `totals`.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &MarchParams,
        rays: &RayBuffers<'a>,
        bitfield: &'a Buffer,
        out: &MarchBuffers<'a>,
        n_rays: u32,
        seed: Option<u32>,
    ) -> Result<()> {
        self.record_passes(rec, params, rays, bitfield, out, n_rays, seed, None)
    }

    /// Records one round of a march in rounds (the renderer's, which stops
    /// marching rays that have terminated): each ray goes on from
    /// `t_state[ray]` (`[n_rays]` f32, 0 before the first round) for at most
    /// `limit` samples, and those that fit leave in `t_state` where the next
    /// round goes on (negative once their march is over; the compositor sets
    /// it too when a ray terminates). The count pass leaves each ray's
    /// `t_state` at its first sample (-1 if it has none), so the write pass
    /// walks the empty space before it only once; rays that do not fit keep
    /// that and are retried from there (the same samples). Oracle:
    /// [`crate::oracle::march::march_ray_from`].
    #[allow(clippy::too_many_arguments)]
    pub fn record_round<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &MarchParams,
        rays: &RayBuffers<'a>,
        bitfield: &'a Buffer,
        out: &MarchBuffers<'a>,
        n_rays: u32,
        limit: u32,
        t_state: &'a Buffer,
    ) -> Result<()> {
        t_state.require("march", "t_state", 4 * n_rays as u64)?;
        let round = MarchParams {
            max_samples: limit,
            ..*params
        };
        self.record_passes(
            rec,
            &round,
            rays,
            bitfield,
            out,
            n_rays,
            None,
            Some(t_state),
        )
    }

    /// Re-marches the rays of an earlier [`Marcher::record`] (same rays,
    /// bitfield, parameters and `seed`) keeping ray `r`'s first `limits[r]`
    /// samples (`limits`: `[n_rays]` u32 or longer, entries past `n_rays`
    /// ignored; each at most the ray's count there), packed anew: bit for
    /// bit the earlier march's first samples, since the march only stops
    /// sooner. Training passes the compositor's `samples_used` to drop the
    /// samples behind each ray's termination before the network's
    /// backward, as instant-ngp compacts its samples. No count pass: the
    /// limits are the counts (`march_write` marches each ray for
    /// `offsets[r + 1] - offsets[r]` samples), scanned in place. At most
    /// `capacity` samples are written (and no more than `out` holds): the
    /// rays past it are dropped whole, as in any march.
    #[allow(clippy::too_many_arguments)]
    pub fn record_limited<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &MarchParams,
        rays: &RayBuffers<'a>,
        bitfield: &'a Buffer,
        out: &MarchBuffers<'a>,
        n_rays: u32,
        seed: Option<u32>,
        limits: &'a Buffer,
        capacity: u32,
    ) -> Result<()> {
        let Some(mut push) = self.prepare(rec, params, rays, bitfield, out, n_rays, seed)? else {
            return Ok(());
        };
        push.capacity = push.capacity.min(capacity);
        limits.require("march", "limits", 4 * n_rays as u64)?;
        // The copy may bring entries past n_rays along; the exclusive scan
        // of n_rays + 1 elements never reads the last one's value.
        rec.copy(limits, &self.offsets);
        self.record_scan(rec, &self.offsets, n_rays + 1)?;
        rec.dispatch(
            &self.write,
            &self.write_binds(rays, bitfield, out),
            bytemuck::bytes_of(&push),
            [self.write.groups_for(n_rays as u64), 1, 1],
        )
    }

    /// Checks a march's arguments and returns its push constants; `None`
    /// (with `totals` zeroed) for zero rays.
    #[allow(clippy::too_many_arguments)]
    fn prepare<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &MarchParams,
        rays: &RayBuffers<'a>,
        bitfield: &'a Buffer,
        out: &MarchBuffers<'a>,
        n_rays: u32,
        seed: Option<u32>,
    ) -> Result<Option<MarchPush>> {
        if n_rays == 0 {
            out.totals.require("march", "totals", 8)?;
            rec.fill(out.totals, 0);
            return Ok(None);
        }
        if n_rays > self.max_rays {
            return Err(Error::Invalid(format!(
                "march: {n_rays} rays, built for at most {}",
                self.max_rays
            )));
        }
        if params.max_samples == 0 || params.max_samples > MAX_ITERATIONS {
            return Err(Error::Invalid(format!(
                "march: max_samples {} must lie in 1..={MAX_ITERATIONS}",
                params.max_samples
            )));
        }
        let r = n_rays as u64;
        rays.origins.require("march", "origins", 12 * r)?;
        rays.dirs.require("march", "dirs", 12 * r)?;
        bitfield.require("march", "bitfield", 4 * params.layout.words() as u64)?;
        out.rays.require("march", "rays", 8 * r)?;
        out.totals.require("march", "totals", 8)?;
        let capacity = (out.positions.size() / 12)
            .min(out.dirs.size() / 12)
            .min(out.dt.size() / 4)
            .min(out.t.size() / 4)
            .min(u32::MAX as u64) as u32;
        Ok(Some(MarchPush::new(params, n_rays, capacity, seed)))
    }

    /// The write pass's bindings (`glsl/common/march_write.glsl`, 0 to 9).
    fn write_binds<'a>(
        &'a self,
        rays: &RayBuffers<'a>,
        bitfield: &'a Buffer,
        out: &MarchBuffers<'a>,
    ) -> Vec<Bind<'a>> {
        vec![
            Bind::Read(rays.origins),
            Bind::Read(rays.dirs),
            Bind::Read(bitfield),
            Bind::Read(&self.offsets),
            Bind::Write(out.rays),
            Bind::Write(out.positions),
            Bind::Write(out.dirs),
            Bind::Write(out.dt),
            Bind::Write(out.t),
            Bind::Write(out.totals),
        ]
    }

    #[allow(clippy::too_many_arguments)]
    fn record_passes<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &MarchParams,
        rays: &RayBuffers<'a>,
        bitfield: &'a Buffer,
        out: &MarchBuffers<'a>,
        n_rays: u32,
        seed: Option<u32>,
        t_state: Option<&'a Buffer>,
    ) -> Result<()> {
        let Some(push) = self.prepare(rec, params, rays, bitfield, out, n_rays, seed)? else {
            return Ok(());
        };
        let r = n_rays as u64;
        let groups = self.count.groups_for(r + 1);
        debug_assert!(groups <= self.max_groups);
        let mut count_binds = vec![
            Bind::Read(rays.origins),
            Bind::Read(rays.dirs),
            Bind::Read(bitfield),
            Bind::Write(&self.offsets),
        ];
        let (count, write) = match t_state {
            Some(ts) => {
                count_binds.push(Bind::ReadWrite(ts));
                (&self.count_resume, &self.write_resume)
            }
            None => (&self.count, &self.write),
        };
        rec.dispatch(
            count,
            &count_binds,
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )?;
        self.record_scan(rec, &self.offsets, n_rays + 1)?;
        let mut write_binds = self.write_binds(rays, bitfield, out);
        if let Some(ts) = t_state {
            write_binds.push(Bind::ReadWrite(ts));
        }
        rec.dispatch(
            write,
            &write_binds,
            bytemuck::bytes_of(&push),
            [write.groups_for(r), 1, 1],
        )
    }
}
