//! How big a hash-grid model a scene gets (`vknerf train --size auto|N`,
//! `--max-params`, `--max-mb`): the table size T from what the training
//! images can teach, within the device's memory and the user's budget.
//! `--size auto` is the default of the hash-grid presets
//! ([`ModelConfig::default_table_size`]); `demo` keeps the table measured for
//! the built-in scene ([`FIXED_SIZE_PRESETS`]).
//!
//! # The rule (`--size auto`)
//!
//! A table entry is learnt from the pixels whose rays cross it, so the
//! table should hold no more floats than the pixels that see the scene can
//! pin down. [`SceneStats::scene_pixels`] counts those: every training
//! pixel, less those an alpha channel marks as background (a Blender
//! object's white surroundings teach the table nothing but "empty", which
//! the occupancy grid already skips). The table gets
//! `T = 2^round(log2(TABLE_FLOATS_PER_SCENE_PIXEL * scene_pixels / (L F)))`
//! entries at its finest levels, within [`MIN_AUTO_LOG2_TABLE`] and
//! [`MAX_AUTO_LOG2_TABLE`], and no more than the finest level's grid has
//! vertices (`(N_max + 1)^3`: a larger table holds nothing but unused
//! rows). The level count L = 16, the features per level F = 2 and the
//! networks' 64 neurons stay Instant-NGP's (its ablation found F = 2 the
//! best trade-off; fewer levels and narrower networks are what `vknerf-bench
//! frontier` measures before the rule takes them), and N_max already follows
//! the image size ([`super::n_max_for_image`]).
//!
//! The constant comes from lego at 200 x 200 pixels, 600 s on 2 lavapipe
//! cores (BENCHMARKS.md, "Quality against time"): 2^17 reached 30.33 dB,
//! 2^19 30.10 dB with 3.3 times the parameters, 2^15 29.78 dB. Lego's 100
//! training images at 200 pixels hold about 1.1 M pixels that see the
//! object, and 2^17 entries x 16 levels x 2 features are about 4 floats per
//! such pixel. At 800 pixels the rule gives Instant-NGP's own 2^19 (the
//! cap), and a 64-pixel test scene 2^14.
//!
//! `vknerf-bench frontier` tested it (BENCHMARKS.md, "Model size", one run
//! a point): on lego at 300 s the rule's 2^17 is in the plateau of 2^16 to
//! 2^19 (within 0.4 dB), every smaller table about 0.9 dB lower; on the
//! generated object at 120 s its 2^15 is within 0.4 dB of 2^19; on fox at
//! 120 s the images' 2^19 (every pixel of a capture without alpha counts)
//! trailed 2^17 by 1.3 dB, which trains 27 % more steps in the time.
//!
//! # The budget term
//!
//! A table entry is also learnt only as often as samples land on it, so a
//! short run cannot fill a large table, and a smaller table trains more
//! steps in the same time. For a time budget, where the run's samples are
//! known ([`SizeRequest::budget_samples`]: its seconds times the rate of a
//! few probe steps on the images' table, `crate::nerf::run::budget_samples`),
//! the table is no larger than
//! `2^round(log2(samples / SAMPLES_PER_TABLE_ENTRY))`
//! ([`budget_log2_table`]); the term only ever lowers the images' table.
//! The constant, 720 samples per entry, puts most scenes and budgets of
//! the frontier at their best table or within the run-to-run spread of it
//! (BENCHMARKS.md, "The budget term at 720 samples per table entry"; means
//! of the runs at each table, held-out PSNR): fox at 300 s (about 55 M
//! samples -> 2^16, the best: 26.51 dB against 26.20 for 2^17 and 26.13
//! for 2^18; 2^17 in the machine's faster minutes, over 66.7 M samples),
//! lego at 300 s (-> 2^16, the best of the sweep),
//! fox at 120 s (19-36 M samples as the machine's speed moves -> 2^15 or
//! 2^16: 23.35 and 23.61 dB in one run each, against 23.74 for 2^17's mean
//! of three), the unbounded layout at 120 s (24-26 M -> 2^15, its best
//! mean, where the haze makes seeds differ by 3.9 dB). The first
//! constant, 180 (set from fox at 120 s alone), gave fox at 300 s 2^18 and
//! lego at 300 s 2^17, each below 2^16. Where it costs: the unbounded
//! layout at 300 s (58-97 M samples -> 2^16 or 2^17) scored best at 2^18
//! (27.44 dB by the mean of two runs, 26.31 for 2^17, 25.87 for one run of
//! 2^16), on 3 held-out views whose seeds spread by 2 dB. Lego at 600 s
//! and the generated object at 120 s keep the images' 2^17 and 2^15 (their
//! budgets are above them). The term cannot lower 2^19 once a run trains
//! 267 M samples (720 x 2^18.5): at 120 s, a device of 2.2 M samples/s,
//! about ten times this CPU's rate. The probe reads the machine's speed of
//! the moment, so a budget near a boundary between two tables gets either.
//!
//! # Limits
//!
//! The table must fit one storage buffer (`maxStorageBufferRange`) and,
//! with its gradient and Adam's two moments (16 bytes a float), a quarter
//! of the largest heap. `--max-params N` (or `--max-mb M`, the f32
//! parameters' bytes in MiB) lowers an automatic table until the whole
//! model fits; a fixed `--size N` beyond any of these is an error naming
//! the limit and the flag.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::ModelConfig;
use crate::data::Dataset;
use crate::error::{Error, Result};

/// Floats of hash table per scene pixel, the rule's constant (module doc).
pub const TABLE_FLOATS_PER_SCENE_PIXEL: f64 = 4.0;

/// Trained samples per table entry over a run, the budget term's constant
/// (module doc).
pub const SAMPLES_PER_TABLE_ENTRY: f64 = 720.0;

/// The smallest table the rule picks, 2^14: a floor chosen, not measured.
/// The frontier's 2^13 points neither support nor refute it: 2^13 was within
/// 0.2 dB of the best on the generated object and 0.85 dB below the best on
/// lego at 300 s; on the unbounded layout at 120 s its two seeds ended 3.2
/// dB apart (BENCHMARKS.md).
pub const MIN_AUTO_LOG2_TABLE: u32 = 14;

/// The largest table the rule picks: Instant-NGP's 2^19 for its 800-pixel
/// scenes. `--size N` goes beyond it where a scene needs more.
pub const MAX_AUTO_LOG2_TABLE: u32 = 19;

/// The smallest table `--max-params` may shrink an automatic one to, 2^10.
pub const MIN_CAPPED_LOG2_TABLE: u32 = 10;

/// The range `--size N` accepts.
pub const LOG2_TABLE_RANGE: std::ops::RangeInclusive<u32> = 10..=24;

/// Bytes the training holds per table float: the value, its gradient and
/// Adam's two moments.
const TRAINING_BYTES_PER_FLOAT: u64 = 16;

/// The hash table's size: chosen from the scene, or fixed at 2^N entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum TableSize {
    /// [`auto_log2_table`] of the training set, lowered by the budget
    /// (`--size auto`, the default of the hash-grid presets).
    Auto,
    /// The preset's own table (`--size preset`: Instant-NGP's 2^19 for
    /// `instant_ngp`; the default of [`FIXED_SIZE_PRESETS`]).
    Preset,
    /// 2^N entries.
    Log2(u32),
}

impl FromStr for TableSize {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        if s.eq_ignore_ascii_case("auto") {
            return Ok(TableSize::Auto);
        }
        if s.eq_ignore_ascii_case("preset") {
            return Ok(TableSize::Preset);
        }
        let bad = || {
            Error::Invalid(format!(
                "--size '{s}': use auto, preset, or N for a table of 2^N entries ({} to {})",
                LOG2_TABLE_RANGE.start(),
                LOG2_TABLE_RANGE.end()
            ))
        };
        let n: u32 = s.trim().parse().map_err(|_| bad())?;
        if !LOG2_TABLE_RANGE.contains(&n) {
            return Err(bad());
        }
        Ok(TableSize::Log2(n))
    }
}

impl fmt::Display for TableSize {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TableSize::Auto => write!(f, "auto"),
            TableSize::Preset => write!(f, "preset"),
            TableSize::Log2(n) => write!(f, "{n}"),
        }
    }
}

/// What the sizing rule reads of a training set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SceneStats {
    /// Training images (every scale's copies included).
    pub images: u32,
    /// Their pixels.
    pub pixels: u64,
    /// The pixels that see the scene: those with alpha of at least one half
    /// where an image has alpha, every pixel of an image without.
    pub scene_pixels: u64,
    /// The longest image side.
    pub longest_side: u32,
}

impl SceneStats {
    /// The statistics of `dataset`'s frames.
    pub fn of(dataset: &Dataset) -> Self {
        let mut s = SceneStats {
            images: dataset.frames.len() as u32,
            pixels: 0,
            scene_pixels: 0,
            longest_side: 0,
        };
        for f in &dataset.frames {
            let img = &f.image;
            let n = img.width as u64 * img.height as u64;
            s.pixels += n;
            s.longest_side = s.longest_side.max(img.width.max(img.height));
            s.scene_pixels += if img.channels == 4 {
                img.pixels.chunks_exact(4).filter(|p| p[3] >= 128).count() as u64
            } else {
                n
            };
        }
        s
    }
}

/// The device memory a model must fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryLimits {
    /// `maxStorageBufferRange`, bytes.
    pub max_storage_buffer_range: u64,
    /// The largest heap, bytes (0: unknown).
    pub max_heap_bytes: u64,
}

impl MemoryLimits {
    /// The limits of the device `info` describes.
    pub fn of(info: &crate::vk::DeviceInfo) -> Self {
        MemoryLimits {
            max_storage_buffer_range: info.max_storage_buffer_range,
            max_heap_bytes: info.max_heap_bytes,
        }
    }

    /// No limit (sizing without a device).
    pub const NONE: MemoryLimits = MemoryLimits {
        max_storage_buffer_range: u64::MAX,
        max_heap_bytes: 0,
    };
}

/// What a user asks of the model's size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SizeRequest {
    /// The table (`None`: the preset's default,
    /// [`ModelConfig::default_table_size`], `auto` for the hash-grid presets;
    /// [`TableSize::Preset`]: the preset's own, as [`ModelConfig::preset_for`]
    /// sized it).
    pub table: Option<TableSize>,
    /// At most this many parameters (`--max-params`, or `--max-mb` as
    /// `MiB * 2^20 / 4`).
    pub max_params: Option<u64>,
    /// The samples a time budget will train (its seconds times the
    /// device's measured rate: `crate::nerf::run::budget_samples`): `--size
    /// auto` takes no table larger than [`budget_log2_table`] of them.
    /// `None`: no budget term (a step budget: a smaller table trains no
    /// more steps of a fixed count).
    pub budget_samples: Option<u64>,
}

/// Presets whose table was measured for one scene and is kept unless a
/// `--size` is given: `demo`, sized to the built-in scene (its 2^17 scored
/// 27.50 dB against the rule's 2^15 at 27.23 dB on the generated object at
/// 120 s, `docs/frontier/generated.md`).
pub const FIXED_SIZE_PRESETS: &[&str] = &["demo"];

impl ModelConfig {
    /// The table a model of this preset gets where no `--size` is given:
    /// [`TableSize::Auto`] for the hash-grid presets, [`TableSize::Preset`]
    /// for [`FIXED_SIZE_PRESETS`] (a dense preset has no table).
    pub fn default_table_size(&self) -> TableSize {
        if self.dense.is_some() || FIXED_SIZE_PRESETS.contains(&self.preset.as_str()) {
            TableSize::Preset
        } else {
            TableSize::Auto
        }
    }
}

impl SizeRequest {
    /// The table asked for: [`SizeRequest::table`], or where that is `None`
    /// the preset's default ([`ModelConfig::default_table_size`]).
    pub fn table_for(&self, config: &ModelConfig) -> TableSize {
        self.table.unwrap_or_else(|| config.default_table_size())
    }

    /// The cap in parameters of `--max-params` and `--max-mb` (the smaller
    /// where both are given).
    pub fn cap(max_params: Option<u64>, max_mb: Option<f64>) -> Result<Option<u64>> {
        let from_mb = match max_mb {
            Some(m) if !(m.is_finite() && m > 0.0) => {
                return Err(Error::Invalid(format!(
                    "--max-mb {m}: give a positive size in MiB (of the f32 parameters)"
                )))
            }
            Some(m) => Some((m * (1u64 << 20) as f64 / 4.0).floor() as u64),
            None => None,
        };
        if max_params == Some(0) {
            return Err(Error::Invalid(
                "--max-params 0: give the largest parameter count the model may have".into(),
            ));
        }
        Ok(match (max_params, from_mb) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        })
    }
}

/// The size a model was given, and why (printed at the start of training,
/// stored in `metrics.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sizing {
    /// What was asked: `auto`, N, or `preset` (the preset's own table).
    pub requested: String,
    /// log2 of the table's entries (the hash-grid models; `None`: dense).
    pub log2_table: Option<u32>,
    /// The rule's own choice before any cap (`--size auto` only): the
    /// smaller of the images' table and the budget's.
    pub rule_log2_table: Option<u32>,
    /// The budget's table ([`budget_log2_table`]), where the run's samples
    /// were known.
    #[serde(default)]
    pub budget_log2_table: Option<u32>,
    /// The samples the budget term read.
    #[serde(default)]
    pub budget_samples: Option<u64>,
    /// Levels and features per level (the hash-grid models).
    pub levels: Option<u32>,
    /// Features per level.
    pub features: Option<u32>,
    /// The finest level's resolution N_max.
    pub n_max: Option<u32>,
    /// The model's trainable parameters.
    pub parameters: u64,
    /// The parameter cap honoured, if any.
    pub max_params: Option<u64>,
    /// The scene's statistics the rule read.
    pub scene: SceneStats,
    /// One line per decision.
    pub notes: Vec<String>,
}

impl Sizing {
    /// One line for the console.
    pub fn summary(&self) -> String {
        let p = self.parameters;
        match (self.log2_table, self.levels, self.features, self.n_max) {
            (Some(t), Some(l), Some(f), Some(n)) => format!(
                "size {}: table 2^{t}, {l} levels x {f} features, N_max {n}; {p} parameters \
                 ({:.1} MiB as f32); {}",
                self.requested,
                p as f64 * 4.0 / (1u64 << 20) as f64,
                self.notes.join("; ")
            ),
            _ => format!(
                "size: {p} parameters ({:.1} MiB as f32); {}",
                p as f64 * 4.0 / (1u64 << 20) as f64,
                self.notes.join("; ")
            ),
        }
    }
}

/// The rule's table (log2 of its entries) for a scene of `stats`, a grid of
/// `levels` levels of `features` features and finest resolution `n_max`
/// (module doc).
pub fn auto_log2_table(stats: &SceneStats, levels: u32, features: u32, n_max: u32) -> u32 {
    let floats = TABLE_FLOATS_PER_SCENE_PIXEL * stats.scene_pixels.max(1) as f64;
    let entries = floats / (levels.max(1) * features.max(1)) as f64;
    let by_pixels = entries.log2().round().max(0.0) as u32;
    let vertices = (n_max as f64 + 1.0).powi(3);
    let by_grid = vertices.log2().ceil() as u32;
    by_pixels
        .min(by_grid)
        .clamp(MIN_AUTO_LOG2_TABLE, MAX_AUTO_LOG2_TABLE)
}

/// The budget term's table (log2 of its entries) for a run that trains
/// `samples` samples: `round(log2(samples / SAMPLES_PER_TABLE_ENTRY))`, within
/// [`MIN_AUTO_LOG2_TABLE`] and [`MAX_AUTO_LOG2_TABLE`] (module doc).
pub fn budget_log2_table(samples: u64) -> u32 {
    let entries = samples.max(1) as f64 / SAMPLES_PER_TABLE_ENTRY;
    (entries.log2().round().max(0.0) as u32).clamp(MIN_AUTO_LOG2_TABLE, MAX_AUTO_LOG2_TABLE)
}

impl ModelConfig {
    /// Trainable parameters: what Adam steps (the table, the networks, the
    /// appearance and warp codes, the deformation network).
    pub fn parameter_count(&self) -> u64 {
        if let Some(d) = &self.dense {
            let one = (d.trunk.n_params() + d.color.n_params()) as u64;
            let fields = if d.fine_samples > 0 && !d.shared_network {
                2
            } else {
                1
            };
            return one * fields;
        }
        let mut n = self.encoding.n_params() as u64
            + self.network.n_params() as u64
            + self.rgb_network.n_params() as u64;
        if let Some(a) = &self.appearance {
            n += (a.images as u64 + 1) * a.dims as u64;
        }
        if let Some(d) = &self.deformation {
            n += d.network.n_params() as u64 + d.images as u64 * d.encoding.code_dims as u64;
        }
        n
    }

    /// This configuration sized by `request` for a scene of `stats` on a
    /// device of `limits` (module doc), with what was decided. A dense
    /// preset keeps its size: `--size N` is refused for it, and a cap below
    /// its parameters is an error.
    pub fn sized(
        mut self,
        request: &SizeRequest,
        stats: &SceneStats,
        limits: &MemoryLimits,
    ) -> Result<(Self, Sizing)> {
        let mut notes = Vec::new();
        let cap = request.max_params;
        let mut sizing = Sizing {
            requested: match request.table {
                Some(t) => t.to_string(),
                None => format!("{} (default)", self.default_table_size()),
            },
            log2_table: None,
            rule_log2_table: None,
            budget_log2_table: None,
            budget_samples: request.budget_samples,
            levels: None,
            features: None,
            n_max: None,
            parameters: 0,
            max_params: cap,
            scene: *stats,
            notes: Vec::new(),
        };
        if self.dense.is_some() {
            if let Some(TableSize::Log2(n)) = request.table {
                return Err(Error::Invalid(format!(
                    "--size {n} sets a hash table; the dense preset '{}' has none \
                     (its size is its networks')",
                    self.preset
                )));
            }
            let p = self.parameter_count();
            if let Some(c) = cap.filter(|&c| p > c) {
                return Err(Error::Invalid(format!(
                    "the dense preset '{}' has {p} parameters, more than the cap of {c} \
                     (--max-params / --max-mb); a hash-grid preset can be shrunk to fit",
                    self.preset
                )));
            }
            notes.push(format!(
                "the dense preset '{}' has a fixed size",
                self.preset
            ));
            sizing.parameters = p;
            sizing.notes = notes;
            return Ok((self, sizing));
        }
        let e = self.encoding;
        let n_max = e.max_resolution().round() as u32;
        let floats_at = |t: u32| {
            let mut g = e;
            g.log2_hashmap_size = t;
            g.n_params() as u64
        };
        // The largest table the device holds: one buffer, and with its
        // gradient and moments a quarter of the largest heap.
        let fits = |t: u32| {
            let bytes = 4 * floats_at(t);
            bytes <= limits.max_storage_buffer_range
                && (limits.max_heap_bytes == 0
                    || TRAINING_BYTES_PER_FLOAT * floats_at(t) <= limits.max_heap_bytes / 4)
        };
        let params_at = |t: u32| {
            let mut c = self.clone();
            c.encoding.log2_hashmap_size = t;
            c.parameter_count()
        };
        let t = match request.table_for(&self) {
            TableSize::Log2(t) => {
                if !fits(t) {
                    let largest = (1..t).rev().find(|&s| fits(s)).unwrap_or(1);
                    return Err(Error::Invalid(format!(
                        "--size {t}: a table of {} MiB exceeds this device's memory \
                         (maxStorageBufferRange {} MiB, or with its gradient and moments a \
                         quarter of the largest heap); use --size {largest} or lower",
                        (4 * floats_at(t)) >> 20,
                        limits.max_storage_buffer_range >> 20
                    )));
                }
                if let Some(c) = cap.filter(|&c| params_at(t) > c) {
                    return Err(Error::Invalid(format!(
                        "--size {t} gives {} parameters, more than the cap of {c} \
                         (--max-params / --max-mb); lower --size or use --size auto",
                        params_at(t)
                    )));
                }
                notes.push(format!("table fixed by --size {t}"));
                t
            }
            table => {
                let start = if table == TableSize::Auto {
                    let mut rule =
                        auto_log2_table(stats, e.n_levels, e.n_features_per_level, n_max);
                    notes.push(format!(
                        "auto: {} of {} training pixels see the scene, \
                         {TABLE_FLOATS_PER_SCENE_PIXEL} table floats each -> 2^{rule}",
                        stats.scene_pixels, stats.pixels
                    ));
                    if let Some(samples) = request.budget_samples {
                        let b = budget_log2_table(samples);
                        sizing.budget_log2_table = Some(b);
                        if b < rule {
                            rule = b;
                            notes.push(format!(
                                "the budget trains about {:.1}M samples, \
                                 {SAMPLES_PER_TABLE_ENTRY} per table entry -> 2^{b}",
                                samples as f64 / 1e6
                            ));
                        }
                    }
                    sizing.rule_log2_table = Some(rule);
                    rule
                } else {
                    notes.push(format!("the preset's table, 2^{}", e.log2_hashmap_size));
                    e.log2_hashmap_size
                };
                let mut t = start;
                while t > 1 && !fits(t) {
                    t -= 1;
                }
                if t < start {
                    notes.push(format!("lowered to 2^{t} to fit the device's memory"));
                }
                if let Some(c) = cap {
                    let before = t;
                    while t > MIN_CAPPED_LOG2_TABLE && params_at(t) > c {
                        t -= 1;
                    }
                    if params_at(t) > c {
                        return Err(Error::Invalid(format!(
                            "--max-params / --max-mb: {c} parameters is below the smallest \
                             model of preset '{}' (table 2^{t}: {} parameters, of which the \
                             networks and codes hold {}); raise the cap",
                            self.preset,
                            params_at(t),
                            params_at(t) - floats_at(t)
                        )));
                    }
                    if t < before {
                        notes.push(format!("lowered to 2^{t} for the cap of {c} parameters"));
                    }
                }
                t
            }
        };
        self.encoding.log2_hashmap_size = t;
        self.validate()?;
        sizing.log2_table = Some(t);
        sizing.levels = Some(e.n_levels);
        sizing.features = Some(e.n_features_per_level);
        sizing.n_max = Some(n_max);
        sizing.parameters = self.parameter_count();
        sizing.notes = notes;
        Ok((self, sizing))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const AUTO: SizeRequest = SizeRequest {
        table: Some(TableSize::Auto),
        max_params: None,
        budget_samples: None,
    };

    const PRESET: SizeRequest = SizeRequest {
        table: Some(TableSize::Preset),
        max_params: None,
        budget_samples: None,
    };

    fn stats(images: u32, side: u32, scene_fraction: f64) -> SceneStats {
        let pixels = images as u64 * side as u64 * side as u64;
        SceneStats {
            images,
            pixels,
            scene_pixels: (pixels as f64 * scene_fraction) as u64,
            longest_side: side,
        }
    }

    fn auto(s: &SceneStats) -> u32 {
        let n_max = super::super::n_max_for_image(s.longest_side);
        auto_log2_table(s, 16, 2, n_max)
    }

    #[test]
    fn the_rule_grows_with_the_images() {
        // Lego at 200 px (30.4 % of its pixels see the object, measured;
        // 28 % here): 2^17;
        // at 800 px Instant-NGP's 2^19; a 64-pixel scene the floor.
        assert_eq!(auto(&stats(100, 200, 0.28)), 17);
        assert_eq!(auto(&stats(100, 800, 0.28)), 19);
        assert_eq!(auto(&stats(100, 64, 0.3)), MIN_AUTO_LOG2_TABLE);
        // Never smaller for more images, more pixels or more of them on the
        // scene.
        let mut last = 0;
        for side in [16, 32, 64, 100, 128, 200, 256, 400, 800, 1600] {
            for images in [4, 25, 100, 400] {
                for frac in [0.1, 0.3, 1.0] {
                    let t = auto(&stats(images, side, frac));
                    assert!((MIN_AUTO_LOG2_TABLE..=MAX_AUTO_LOG2_TABLE).contains(&t));
                    assert!(t <= auto(&stats(images * 2, side, frac)));
                    assert!(t <= auto(&stats(images, side * 2, frac)));
                    assert!(t <= auto(&stats(images, side, (frac * 2.0).min(1.0))));
                }
            }
            let t = auto(&stats(100, side, 0.3));
            assert!(t >= last, "{side} px: 2^{t} after 2^{last}");
            last = t;
        }
    }

    #[test]
    fn table_size_parses() {
        assert_eq!("auto".parse::<TableSize>().unwrap(), TableSize::Auto);
        assert_eq!("Preset".parse::<TableSize>().unwrap(), TableSize::Preset);
        assert_eq!("17".parse::<TableSize>().unwrap(), TableSize::Log2(17));
        for bad in ["9", "25", "x", "-1", ""] {
            let e = bad.parse::<TableSize>().unwrap_err().to_string();
            assert!(e.contains("--size"), "{e}");
        }
    }

    #[test]
    fn caps_in_mib_are_parameters_of_four_bytes() {
        assert_eq!(SizeRequest::cap(None, Some(1.0)).unwrap(), Some(262_144));
        assert_eq!(SizeRequest::cap(Some(1000), Some(1.0)).unwrap(), Some(1000));
        assert_eq!(SizeRequest::cap(None, None).unwrap(), None);
        assert!(SizeRequest::cap(None, Some(0.0)).is_err());
        assert!(SizeRequest::cap(Some(0), None).is_err());
    }

    #[test]
    fn sizing_honours_the_cap_and_the_device() {
        let cfg = ModelConfig::instant_ngp(512);
        let s = stats(100, 200, 0.28);
        let (c, z) = cfg.clone().sized(&AUTO, &s, &MemoryLimits::NONE).unwrap();
        assert_eq!(c.encoding.log2_hashmap_size, 17);
        assert_eq!(z.parameters, c.parameter_count());
        // A cap of a million parameters: the largest table under it.
        let req = SizeRequest {
            table: Some(TableSize::Auto),
            max_params: Some(1_000_000),
            ..Default::default()
        };
        let (c, z) = cfg.clone().sized(&req, &s, &MemoryLimits::NONE).unwrap();
        assert!(z.parameters <= 1_000_000, "{}", z.parameters);
        let mut bigger = c.clone();
        bigger.encoding.log2_hashmap_size += 1;
        assert!(bigger.parameter_count() > 1_000_000);
        // A cap below the networks: an error naming the flag.
        let req = SizeRequest {
            table: Some(TableSize::Auto),
            max_params: Some(1000),
            ..Default::default()
        };
        let e = cfg
            .clone()
            .sized(&req, &s, &MemoryLimits::NONE)
            .unwrap_err();
        assert!(e.to_string().contains("--max-params"), "{e}");
        // A fixed size over the cap or the device: errors naming the flag.
        let req = SizeRequest {
            table: Some(TableSize::Log2(19)),
            max_params: Some(1_000_000),
            ..Default::default()
        };
        let e = cfg
            .clone()
            .sized(&req, &s, &MemoryLimits::NONE)
            .unwrap_err();
        assert!(e.to_string().contains("--size 19"), "{e}");
        let small = MemoryLimits {
            max_storage_buffer_range: 8 << 20,
            max_heap_bytes: 0,
        };
        let req = SizeRequest {
            table: Some(TableSize::Log2(19)),
            max_params: None,
            ..Default::default()
        };
        let e = cfg.clone().sized(&req, &s, &small).unwrap_err();
        assert!(e.to_string().contains("maxStorageBufferRange"), "{e}");
        // Auto within an 8 MiB buffer: lowered, and says so.
        let (c, z) = cfg.clone().sized(&AUTO, &s, &small).unwrap();
        assert!(4 * c.encoding.n_params() as u64 <= 8 << 20);
        assert!(
            z.notes.iter().any(|n| n.contains("memory")),
            "{:?}",
            z.notes
        );
        // --size preset: the preset's table, lowered only by a cap.
        let (c, _) = cfg.clone().sized(&PRESET, &s, &MemoryLimits::NONE).unwrap();
        assert_eq!(c, cfg);
        let req = SizeRequest {
            table: Some(TableSize::Preset),
            max_params: Some(3_000_000),
            ..Default::default()
        };
        let (c, _) = cfg.sized(&req, &s, &MemoryLimits::NONE).unwrap();
        assert!(c.parameter_count() <= 3_000_000);
        assert!(c.encoding.log2_hashmap_size < 19);
    }

    #[test]
    fn size_preset_keeps_the_presets_table() {
        let cfg = ModelConfig::instant_ngp(512);
        let s = stats(100, 200, 0.28);
        let preset = SizeRequest {
            table: Some(TableSize::Preset),
            max_params: None,
            ..Default::default()
        };
        let (c, z) = cfg.clone().sized(&preset, &s, &MemoryLimits::NONE).unwrap();
        assert_eq!(c.encoding, cfg.encoding);
        assert_eq!(z.requested, "preset");
        // auto differs on this scene (2^17 against the preset's 2^19).
        let (a, _) = cfg.clone().sized(&AUTO, &s, &MemoryLimits::NONE).unwrap();
        assert_eq!(a.encoding.log2_hashmap_size, 17);
        // No --size is auto for the hash-grid presets, and says so.
        let (d, z) = cfg
            .sized(&SizeRequest::default(), &s, &MemoryLimits::NONE)
            .unwrap();
        assert_eq!(d, a);
        assert_eq!(z.requested, "auto (default)");
        assert_eq!(z.rule_log2_table, Some(17));
    }

    #[test]
    fn fixed_size_presets_and_dense_ones_keep_their_size_by_default() {
        let s = stats(100, 200, 0.28);
        for cfg in [ModelConfig::demo(), ModelConfig::nerf()] {
            assert_eq!(
                cfg.default_table_size(),
                TableSize::Preset,
                "{}",
                cfg.preset
            );
            let (c, _) = cfg
                .clone()
                .sized(&SizeRequest::default(), &s, &MemoryLimits::NONE)
                .unwrap();
            assert_eq!(c, cfg);
        }
        for name in ["instant_ngp", "instant_ngp_mip", "nerfies"] {
            let cfg = ModelConfig::preset(name).unwrap();
            assert_eq!(cfg.default_table_size(), TableSize::Auto, "{name}");
        }
    }

    #[test]
    fn the_budget_term_only_ever_lowers_the_table() {
        let cfg = ModelConfig::instant_ngp(512);
        // Fox at 270x480: every pixel counts, the images' rule gives the cap.
        let s = stats(50, 480, 1.0);
        let at = |samples: Option<u64>| {
            let req = SizeRequest {
                budget_samples: samples,
                ..AUTO
            };
            cfg.clone().sized(&req, &s, &MemoryLimits::NONE).unwrap()
        };
        assert_eq!(at(None).0.encoding.log2_hashmap_size, 19);
        // 300 s at fox's rate (BENCHMARKS.md, "The budget term"): 55 M
        // samples -> 2^16, the table that scored best; 120 s: 23 M -> 2^15.
        let (c, z) = at(Some(55_000_000));
        assert_eq!(c.encoding.log2_hashmap_size, 16);
        assert_eq!(
            (z.rule_log2_table, z.budget_log2_table),
            (Some(16), Some(16))
        );
        assert_eq!(at(Some(23_000_000)).0.encoding.log2_hashmap_size, 15);
        assert!(
            z.notes.iter().any(|n| n.contains("budget")),
            "{:?}",
            z.notes
        );
        // A GPU's budget: the images' table stands, and no note.
        let (c, z) = at(Some(2_000_000_000));
        assert_eq!(c.encoding.log2_hashmap_size, 19);
        assert!(
            !z.notes.iter().any(|n| n.contains("budget")),
            "{:?}",
            z.notes
        );
        // A tiny budget: the floor.
        assert_eq!(
            at(Some(1000)).0.encoding.log2_hashmap_size,
            MIN_AUTO_LOG2_TABLE
        );
        // More samples never give a smaller table; the term never raises
        // the images' table (lego at 200 px: 2^17 however long).
        let lego = stats(100, 200, 0.28);
        let mut last = 0;
        for k in 10..34 {
            let samples = 1u64 << k;
            let b = budget_log2_table(samples);
            assert!(b >= last);
            last = b;
            let req = SizeRequest {
                budget_samples: Some(samples),
                ..AUTO
            };
            let (c, _) = cfg.clone().sized(&req, &lego, &MemoryLimits::NONE).unwrap();
            assert_eq!(c.encoding.log2_hashmap_size, b.min(17));
        }
        // The fixed sizes and the preset's table ignore the budget.
        let req = SizeRequest {
            table: Some(TableSize::Log2(18)),
            budget_samples: Some(1000),
            ..AUTO
        };
        let (c, _) = cfg.clone().sized(&req, &s, &MemoryLimits::NONE).unwrap();
        assert_eq!(c.encoding.log2_hashmap_size, 18);
        let req = SizeRequest {
            table: Some(TableSize::Preset),
            budget_samples: Some(1000),
            ..AUTO
        };
        assert_eq!(
            cfg.clone().sized(&req, &s, &MemoryLimits::NONE).unwrap().0,
            cfg
        );
        // No --size is auto, and reads the budget.
        let req = SizeRequest {
            table: None,
            budget_samples: Some(1000),
            ..AUTO
        };
        let (c, _) = cfg.clone().sized(&req, &s, &MemoryLimits::NONE).unwrap();
        assert_eq!(c.encoding.log2_hashmap_size, MIN_AUTO_LOG2_TABLE);
    }

    #[test]
    fn dense_presets_keep_their_size() {
        let cfg = ModelConfig::nerf();
        let s = stats(100, 200, 0.28);
        let (c, z) = cfg.clone().sized(&AUTO, &s, &MemoryLimits::NONE).unwrap();
        assert_eq!(c, cfg);
        assert_eq!(z.parameters, cfg.parameter_count());
        let req = SizeRequest {
            table: Some(TableSize::Log2(16)),
            max_params: None,
            ..Default::default()
        };
        assert!(cfg.sized(&req, &s, &MemoryLimits::NONE).is_err());
    }
}
