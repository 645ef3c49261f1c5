//! Timestamp-query profiler owned by the context: a named scope per dispatch or
//! stage, results in milliseconds with `timestampPeriod` applied. It takes
//! the device, not the context, so that the context can own it one way only.

use ash::vk;

use crate::error::{Result, VkCall};

/// Scopes one submission can time.
pub const MAX_SCOPES: u32 = 256;

/// One timed scope of a submission.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ScopeTiming {
    /// The name given to `Recorder::begin_scope`.
    pub name: String,
    /// Device time between the scope's two timestamps.
    pub ms: f64,
}

pub(crate) struct Profiler {
    pub pool: vk::QueryPool,
    period_ns: f64,
    pub enabled: bool,
}

impl Profiler {
    pub fn new(device: &ash::Device, period_ns: f32, enabled: bool) -> Result<Self> {
        let info = vk::QueryPoolCreateInfo::default()
            .query_type(vk::QueryType::TIMESTAMP)
            .query_count(MAX_SCOPES * 2);
        let pool = unsafe { device.create_query_pool(&info, None) }.call("vkCreateQueryPool")?;
        Ok(Profiler {
            pool,
            period_ns: period_ns as f64,
            enabled,
        })
    }

    pub fn destroy(&self, device: &ash::Device) {
        unsafe { device.destroy_query_pool(self.pool, None) };
    }

    /// Reads `count` scopes (2 queries each) written by the last submission.
    pub fn read(&self, device: &ash::Device, names: &[String]) -> Result<Vec<ScopeTiming>> {
        if names.is_empty() || !self.enabled {
            return Ok(Vec::new());
        }
        let mut ticks = vec![0u64; names.len() * 2];
        unsafe {
            device.get_query_pool_results(
                self.pool,
                0,
                &mut ticks,
                vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
            )
        }
        .call("vkGetQueryPoolResults")?;
        Ok(names
            .iter()
            .enumerate()
            .map(|(i, name)| ScopeTiming {
                name: name.clone(),
                ms: ticks[2 * i + 1].saturating_sub(ticks[2 * i]) as f64 * self.period_ns * 1e-6,
            })
            .collect())
    }
}
