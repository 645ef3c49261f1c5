//! Checkpoints in the safetensors format: an 8-byte little-endian header
//! length, a JSON header naming each tensor's dtype, shape and byte range, and
//! the raw little-endian data. vknerf stores its parameters as F32 tensors (F16
//! in a half-precision export, below) and
//! the model configuration (JSON) and training state in `__metadata__`, so a
//! checkpoint carries everything needed to rebuild the model. Written to a
//! temporary file and renamed, so a crash never leaves half a checkpoint.
//!
//! Integrity: `__metadata__.checksum` is `crc32:XXXXXXXX`, the CRC-32 (IEEE)
//! of the header serialized as canonical JSON without the checksum field
//! (keys sorted, no whitespace) followed by the tensor data; [`Checkpoint::
//! from_bytes`] verifies it and refuses a file whose bytes disagree.
//! Checkpoints written before the checksum (no such field) still load,
//! unverified. [`Checkpoint::save_keeping_previous`] keeps the last good
//! checkpoint as `NAME.prev.safetensors` and [`Checkpoint::load_or_previous`]
//! falls back to it (docs/reliability.md, "Kill and resume").
//!
//! Precision: a tensor is stored as `F32`, or as `F16` (IEEE half precision)
//! in a checkpoint written for distribution ([`Checkpoint::for_distribution`],
//! `vknerf export checkpoint --half`). [`Checkpoint::from_bytes`] reads both
//! and widens F16 to f32 (exactly: every f16 is an f32), so the rest of vknerf
//! sees f32 alone; [`Tensor::dtype`] remembers how the file stored it. A file
//! with an F16 tensor says `vknerf-2`, so an older vknerf refuses it as newer
//! than it reads instead of misreading it; a file of F32 tensors alone still
//! says `vknerf-1`.
//!
//! A checkpoint for distribution keeps what `render`, `eval`, `export` and
//! `view` read: the configuration, the parameter tensors, the occupancy grid
//! and every metadata field (the scene and its cameras, the box, the seed, the
//! step, the training seconds; 26 KiB of header for lego's 100 training
//! cameras). It drops Adam's moments
//! (`NAME.adam_m`, `NAME.adam_v`: two thirds of a training checkpoint's
//! parameter bytes), which only training reads, so `vknerf train --resume`
//! refuses it, naming the file and the missing tensors
//! ([`Checkpoint::missing_optimiser_state`]): restarting the moments at zero
//! would not continue the run (`nerf::model::check_optimiser_state`).
//!
//! In half precision every parameter is rounded to the nearest f16: a relative
//! error of at most 2^-11 where |v| >= 2^-14, an absolute one of at most
//! 2^-25 below (f16's subnormals; the smallest values become zero). A value
//! that is not finite or lies beyond f16's range (|v| > 65504) is an error
//! naming the tensor, never saturated to 65504 or infinity. The tensors of
//! [`EXACT_TENSORS`] stay F32, as they are: the occupancy grid is not a
//! parameter whose rounding the field absorbs but the state the marcher's
//! bitfield is rebuilt from on restore, each cell compared with
//! `min(threshold, mean of cascade 0)`, so rounding the cells near the
//! threshold would flip them and change which samples are marched. It costs 8
//! MiB of lego's 28 MiB half-precision file (one 128^3 cascade); its bitfield
//! alone would be 256 KiB, but a model restored from a bitfield has no grid to
//! rebuild it from, which the restore does not support yet. Integer-like state (the step, the seed, the ray count)
//! lives in `__metadata__` as decimal strings and is never rounded.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use super::config::ModelConfig;
use crate::error::{Error, Result};

/// How a tensor is stored in the file (in memory it is f32 either way).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Dtype {
    /// safetensors `F32`: 4 bytes a value, as trained.
    #[default]
    F32,
    /// safetensors `F16`: 2 bytes a value, rounded to nearest on writing,
    /// widened to f32 (exactly) on reading.
    F16,
}

impl Dtype {
    /// The safetensors name (`F32`, `F16`).
    pub fn name(self) -> &'static str {
        match self {
            Dtype::F32 => "F32",
            Dtype::F16 => "F16",
        }
    }

    /// Bytes a value.
    pub fn size(self) -> usize {
        match self {
            Dtype::F32 => 4,
            Dtype::F16 => 2,
        }
    }

    /// The largest finite magnitude it stores.
    pub fn max(self) -> f32 {
        match self {
            Dtype::F32 => f32::MAX,
            Dtype::F16 => half::f16::MAX.to_f32(),
        }
    }

    /// `v` as this dtype stores it (F16: rounded to the nearest f16).
    fn round(self, v: f32) -> f32 {
        match self {
            Dtype::F32 => v,
            Dtype::F16 => half::f16::from_f32(v).to_f32(),
        }
    }

    fn parse(name: &str) -> Option<Self> {
        [Dtype::F32, Dtype::F16]
            .into_iter()
            .find(|d| d.name() == name)
    }
}

impl std::fmt::Display for Dtype {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One named tensor: f32 values, stored in the file as `dtype`.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Shape (row-major).
    pub shape: Vec<usize>,
    /// Values, `shape.iter().product()` of them.
    pub data: Vec<f32>,
    /// How the file stores it. With [`Dtype::F16`], [`Checkpoint::to_bytes`]
    /// rounds each value to the nearest f16 and refuses one that f16 cannot
    /// hold; [`Tensor::to_dtype`] rounds them in memory too, so that the
    /// tensor equals what a file gives back.
    pub dtype: Dtype,
}

impl Tensor {
    /// An F32 tensor of `shape` holding `data`.
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Self {
        Tensor {
            shape,
            data,
            dtype: Dtype::F32,
        }
    }

    /// Bytes of data in the file.
    pub fn stored_bytes(&self) -> usize {
        self.data.len() * self.dtype.size()
    }

    /// This tensor (named `name` in errors) stored as `dtype`, its values
    /// rounded as `dtype` stores them; an error naming the tensor, the count
    /// and the first offending value where a value is not finite or lies
    /// beyond `dtype`'s range (never saturated).
    pub fn to_dtype(&self, name: &str, dtype: Dtype) -> Result<Tensor> {
        check_storable(name, &self.data, dtype)?;
        Ok(Tensor {
            shape: self.shape.clone(),
            data: self.data.iter().map(|&v| dtype.round(v)).collect(),
            dtype,
        })
    }
}

/// An error naming tensor `name` unless every value of `data` is finite and
/// within `dtype`'s range.
fn check_storable(name: &str, data: &[f32], dtype: Dtype) -> Result<()> {
    let bad = |v: &f32| !v.is_finite() || v.abs() > dtype.max();
    let Some(first) = data.iter().position(bad) else {
        return Ok(());
    };
    let hint = match dtype {
        Dtype::F16 => "; keep the checkpoint in full precision (export it without --half)",
        Dtype::F32 => "; the model diverged: export a checkpoint from before",
    };
    Err(Error::Invalid(format!(
        "checkpoint tensor '{name}': {} value(s) are not finite numbers within {dtype}'s range \
         (|v| <= {}); the first, at index {first}, is {}{hint}",
        data.iter().filter(|v| bad(v)).count(),
        dtype.max(),
        data[first]
    )))
}

/// The tensors a half-precision checkpoint keeps in F32, as they are (the
/// module doc says why).
pub const EXACT_TENSORS: &[&str] = &[OCCUPANCY_TENSOR];

/// The occupancy grid's tensor (an Instant-NGP model's).
pub const OCCUPANCY_TENSOR: &str = "occupancy_grid";

/// The suffixes of the optimiser's tensors: Adam's first and second moments
/// of the parameter tensor `NAME` are `NAME.adam_m` and `NAME.adam_v`.
pub const OPTIMISER_SUFFIXES: [&str; 2] = [".adam_m", ".adam_v"];

/// Whether the tensor `name` is optimiser state (a moment of Adam's).
pub fn is_optimiser_state(name: &str) -> bool {
    OPTIMISER_SUFFIXES.iter().any(|s| name.ends_with(s))
}

/// A model's parameters, configuration and training state.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// The model configuration.
    pub config: ModelConfig,
    /// Training steps taken.
    pub step: u64,
    /// Further string metadata (e.g. the dataset path, the scene box).
    pub metadata: BTreeMap<String, String>,
    /// Named tensors, in name order.
    pub tensors: BTreeMap<String, Tensor>,
}

/// The newest checkpoint format this build reads and writes
/// (`__metadata__.format` is `vknerf-N`): 1, F32 tensors alone (what a
/// checkpoint without F16 tensors is still written as, so that an older
/// vknerf reads it); 2, F16 tensors too ([`HALF_FORMAT_VERSION`]).
pub const FORMAT_VERSION: u32 = 2;

/// The format of a checkpoint that holds an F16 tensor.
pub const HALF_FORMAT_VERSION: u32 = 2;

fn invalid(path: &Path, what: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("{}: {what}", path.display()))
}

/// The metadata key of the checksum.
const CHECKSUM_KEY: &str = "checksum";

/// Fault injection for the kill-and-resume test (`tests/suite/resume.rs`):
/// `VKNERF_FAULT_SLOW_CHECKPOINT_MS=N` sleeps N ms between the two halves of
/// the temporary file and again between keeping the previous checkpoint and
/// renaming the new one into place, so a kill can land inside a write.
pub const FAULT_SLOW_CHECKPOINT_ENV: &str = "VKNERF_FAULT_SLOW_CHECKPOINT_MS";

/// CRC-32 of `header` (with `__metadata__.checksum` removed) as canonical
/// JSON, followed by `data`, as `crc32:XXXXXXXX`.
fn checksum(header: &serde_json::Map<String, Value>, data: &[u8]) -> Result<String> {
    let mut header = header.clone();
    if let Some(Value::Object(meta)) = header.get_mut("__metadata__") {
        meta.remove(CHECKSUM_KEY);
    }
    let canonical = serde_json::to_vec(&Value::Object(header))
        .map_err(|e| Error::Invalid(format!("checkpoint header: {e}")))?;
    let mut crc = crc32fast::Hasher::new();
    crc.update(&canonical);
    crc.update(data);
    Ok(format!("crc32:{:08x}", crc.finalize()))
}

/// The previous checkpoint kept beside `path`: `NAME.prev.safetensors` for
/// `NAME.safetensors` (`NAME.prev` for a name without that extension).
pub fn previous_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map_or_else(|| "checkpoint".into(), |n| n.to_string_lossy().into_owned());
    let prev = match name.strip_suffix(".safetensors") {
        Some(stem) => format!("{stem}.prev.safetensors"),
        None => format!("{name}.prev"),
    };
    path.with_file_name(prev)
}

impl Checkpoint {
    /// Encodes the checkpoint as safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let mut header = serde_json::Map::new();
        let mut meta = serde_json::Map::new();
        let config = serde_json::to_string(&self.config)
            .map_err(|e| Error::Invalid(format!("checkpoint config: {e}")))?;
        meta.insert("config".into(), Value::String(config));
        meta.insert("step".into(), Value::String(self.step.to_string()));
        let half = self.tensors.values().any(|t| t.dtype == Dtype::F16);
        let format = if half { HALF_FORMAT_VERSION } else { 1 };
        meta.insert("format".into(), Value::String(format!("vknerf-{format}")));
        for (k, v) in &self.metadata {
            meta.insert(k.clone(), Value::String(v.clone()));
        }
        header.insert("__metadata__".into(), Value::Object(meta));
        let mut offset = 0usize;
        let mut data = Vec::new();
        for (name, t) in &self.tensors {
            let n: usize = t.shape.iter().product();
            if n != t.data.len() {
                return Err(Error::Invalid(format!(
                    "checkpoint tensor '{name}': shape {:?} holds {n} values, data has {}",
                    t.shape,
                    t.data.len()
                )));
            }
            let bytes = t.stored_bytes();
            header.insert(
                name.clone(),
                json!({ "dtype": t.dtype.name(), "shape": t.shape, "data_offsets": [offset, offset + bytes] }),
            );
            offset += bytes;
            data.reserve(bytes);
            match t.dtype {
                Dtype::F32 => {
                    for v in &t.data {
                        data.extend_from_slice(&v.to_le_bytes());
                    }
                }
                Dtype::F16 => {
                    check_storable(name, &t.data, Dtype::F16)?;
                    for v in &t.data {
                        data.extend_from_slice(&half::f16::from_f32(*v).to_le_bytes());
                    }
                }
            }
        }
        let sum = checksum(&header, &data)?;
        if let Some(Value::Object(meta)) = header.get_mut("__metadata__") {
            meta.insert(CHECKSUM_KEY.into(), Value::String(sum));
        }
        let mut head = serde_json::to_vec(&Value::Object(header))
            .map_err(|e| Error::Invalid(format!("checkpoint header: {e}")))?;
        // Pad the header with spaces so the data starts 8-byte aligned.
        while (8 + head.len()) % 8 != 0 {
            head.push(b' ');
        }
        let mut out = Vec::with_capacity(8 + head.len() + offset);
        out.extend_from_slice(&(head.len() as u64).to_le_bytes());
        out.extend_from_slice(&head);
        out.extend_from_slice(&data);
        Ok(out)
    }

    /// Writes the checkpoint atomically (temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::io::write_atomic(path, &self.to_bytes()?)
    }

    /// Writes the checkpoint to `path` and keeps the one it replaces, if that
    /// one is intact, as [`previous_path`] (`NAME.prev.safetensors`), so that
    /// a kill at any instant leaves at least one valid checkpoint:
    /// 1. the new bytes go to a temporary file beside `path`, flushed to
    ///    disk (a kill here leaves `path` and the previous one as they were);
    /// 2. the current `path`, if its checksum verifies, is renamed to the
    ///    previous one (a kill here leaves the previous one; `path` is
    ///    missing and [`Self::load_or_previous`] falls back);
    /// 3. the temporary file is renamed to `path`.
    ///
    /// A corrupt current file is not kept: it is replaced and the previous
    /// good one stays. Stale temporary files of killed runs are removed.
    pub fn save_keeping_previous(&self, path: &Path) -> Result<()> {
        let bytes = self.to_bytes()?;
        let tmp = crate::io::temp_beside(path)?;
        remove_stale_temps(path, &tmp);
        let io = |source| Error::Io {
            path: tmp.clone(),
            source,
        };
        {
            let mut f = std::fs::File::create(&tmp).map_err(io)?;
            let half = bytes.len() / 2;
            f.write_all(&bytes[..half]).map_err(io)?;
            crate::io::fault_pause(FAULT_SLOW_CHECKPOINT_ENV);
            f.write_all(&bytes[half..]).map_err(io)?;
            f.sync_all().map_err(io)?;
        }
        if path.exists() && Self::verify_file(path).is_ok() {
            let prev = previous_path(path);
            std::fs::rename(path, &prev).map_err(|source| Error::Io { path: prev, source })?;
            crate::io::fault_pause(FAULT_SLOW_CHECKPOINT_ENV);
        }
        crate::io::rename_into_place(&tmp, path)
    }

    /// Checks that the file at `path` is a whole checkpoint: its checksum
    /// matches its bytes (without decoding its tensors), or for a checkpoint
    /// written before the checksum, it decodes.
    pub fn verify_file(path: &Path) -> Result<()> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let (header, data) = split(path, &bytes)?;
        let summed = header
            .get("__metadata__")
            .is_some_and(|m| m.get(CHECKSUM_KEY).is_some());
        match summed {
            true => verify(path, &header, data),
            false => Self::from_bytes(path, &bytes).map(|_| ()),
        }
    }

    /// [`Self::load`] `path`, or where it is missing or fails to load (a
    /// kill between the two renames of [`Self::save_keeping_previous`], a
    /// corrupt file), the previous checkpoint beside it, saying so on stderr.
    /// Returns the checkpoint and the file it came from. Errors (neither
    /// loads) name both files.
    pub fn load_or_previous(path: &Path) -> Result<(Self, PathBuf)> {
        let latest = match Self::load(path) {
            Ok(ck) => return Ok((ck, path.to_path_buf())),
            Err(e) => e,
        };
        let prev = previous_path(path);
        if !prev.exists() {
            return Err(latest);
        }
        match Self::load(&prev) {
            Ok(ck) => {
                eprintln!(
                    "warning: {latest}\nwarning: using the previous checkpoint {} (step {}) instead",
                    prev.display(),
                    ck.step
                );
                Ok((ck, prev))
            }
            Err(e) => Err(Error::Invalid(format!(
                "no usable checkpoint: {latest}; and the previous one: {e}"
            ))),
        }
    }

    /// Reads a checkpoint; errors name the file and the field at fault.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(path, &bytes)
    }

    /// Decodes safetensors bytes (`path` is only used in error messages),
    /// verifying the checksum where the file has one (after the fields, so
    /// that a field that does not parse is named).
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self> {
        let (header, data) = split(path, bytes)?;
        let header = &header;
        let meta = header
            .get("__metadata__")
            .and_then(Value::as_object)
            .ok_or_else(|| {
                invalid(
                    path,
                    "missing field __metadata__ (not a vknerf checkpoint?)",
                )
            })?;
        let meta_str = |key: &str| -> Result<&str> {
            meta.get(key)
                .and_then(Value::as_str)
                .ok_or_else(|| invalid(path, format!("missing field __metadata__.{key}")))
        };
        // The format first: a newer file's config may not parse here.
        if let Some(v) = meta.get("format") {
            let f = v.as_str().unwrap_or_default();
            match f
                .strip_prefix("vknerf-")
                .and_then(|n| n.parse::<u32>().ok())
            {
                Some(n) if (1..=FORMAT_VERSION).contains(&n) => {}
                Some(n) if n > FORMAT_VERSION => {
                    return Err(invalid(
                        path,
                        format!(
                            "field __metadata__.format: the checkpoint is format {f}, newer \
                             than this vknerf reads (up to vknerf-{FORMAT_VERSION}); use the \
                             vknerf that wrote it, or a newer one"
                        ),
                    ))
                }
                _ => {
                    return Err(invalid(
                        path,
                        format!("field __metadata__.format: {v} is not vknerf-N"),
                    ))
                }
            }
        }
        let config: ModelConfig = serde_json::from_str(meta_str("config")?)
            .map_err(|e| invalid(path, format!("field __metadata__.config: {e}")))?;
        config
            .validate()
            .map_err(|e| invalid(path, format!("field __metadata__.config: {e}")))?;
        let step = meta_str("step")?
            .parse::<u64>()
            .map_err(|e| invalid(path, format!("field __metadata__.step: {e}")))?;
        let metadata = meta
            .iter()
            .filter(|(k, _)| !matches!(k.as_str(), "config" | "step" | "format" | CHECKSUM_KEY))
            .filter_map(|(k, v)| v.as_str().map(|s| (k.clone(), s.to_string())))
            .collect();
        let mut tensors = BTreeMap::new();
        for (name, entry) in header.iter().filter(|(k, _)| *k != "__metadata__") {
            let field =
                |f: &str| invalid(path, format!("tensor '{name}': bad or missing field {f}"));
            let dtype = entry
                .get("dtype")
                .and_then(Value::as_str)
                .and_then(Dtype::parse)
                .ok_or_else(|| {
                    let read = entry
                        .get("dtype")
                        .map_or("missing".into(), Value::to_string);
                    invalid(
                        path,
                        format!("tensor '{name}': field dtype is {read}; vknerf reads F32 and F16"),
                    )
                })?;
            let shape: Vec<usize> = entry
                .get("shape")
                .and_then(Value::as_array)
                .and_then(|a| a.iter().map(|v| v.as_u64().map(|x| x as usize)).collect())
                .ok_or_else(|| field("shape"))?;
            let offsets: Vec<usize> = entry
                .get("data_offsets")
                .and_then(Value::as_array)
                .and_then(|a| a.iter().map(|v| v.as_u64().map(|x| x as usize)).collect())
                .filter(|o: &Vec<usize>| o.len() == 2)
                .ok_or_else(|| field("data_offsets"))?;
            let n = shape
                .iter()
                .try_fold(dtype.size(), |a, &d| a.checked_mul(d))
                .ok_or_else(|| field("shape (its size overflows)"))?;
            let (begin, end) = (offsets[0], offsets[1]);
            if end < begin || end - begin != n || end > data.len() {
                return Err(field(
                    "data_offsets (do not match the shape or the file size)",
                ));
            }
            let bytes = &data[begin..end];
            let values = match dtype {
                Dtype::F32 => bytes
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                    .collect(),
                Dtype::F16 => bytes
                    .chunks_exact(2)
                    .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
                    .collect(),
            };
            tensors.insert(
                name.clone(),
                Tensor {
                    shape,
                    data: values,
                    dtype,
                },
            );
        }
        // Last, so that a damaged field is named as such; what parses but
        // differs from what was written is caught here.
        verify(path, header, data)?;
        Ok(Checkpoint {
            config,
            step,
            metadata,
            tensors,
        })
    }

    /// This checkpoint for distribution (`vknerf export checkpoint`): the
    /// same configuration, metadata and step, without the optimiser's
    /// tensors ([`is_optimiser_state`]), every other tensor stored as
    /// `dtype` (its values rounded as the file will hold them, so the result
    /// equals what its bytes load back as) except those of
    /// [`EXACT_TENSORS`], which stay F32. An error names the first tensor
    /// holding a value that is not finite or lies beyond `dtype`'s range
    /// ([`Tensor::to_dtype`]).
    pub fn for_distribution(&self, dtype: Dtype) -> Result<Checkpoint> {
        let mut tensors = BTreeMap::new();
        for (name, t) in &self.tensors {
            if is_optimiser_state(name) {
                continue;
            }
            let stored = match EXACT_TENSORS.contains(&name.as_str()) {
                true => Dtype::F32,
                false => dtype,
            };
            tensors.insert(name.clone(), t.to_dtype(name, stored)?);
        }
        Ok(Checkpoint {
            config: self.config.clone(),
            step: self.step,
            metadata: self.metadata.clone(),
            tensors,
        })
    }

    /// The parameter tensors (neither optimiser state nor [`EXACT_TENSORS`])
    /// whose Adam moments (`NAME.adam_m` and `NAME.adam_v`) the checkpoint
    /// lacks: all of them for one written for distribution, none for one
    /// that training wrote. Resuming needs the moments.
    pub fn missing_optimiser_state(&self) -> Vec<&str> {
        self.tensors
            .keys()
            .map(String::as_str)
            .filter(|n| !is_optimiser_state(n) && !EXACT_TENSORS.contains(n))
            .filter(|n| {
                OPTIMISER_SUFFIXES
                    .iter()
                    .any(|s| !self.tensors.contains_key(&format!("{n}{s}")))
            })
            .collect()
    }

    /// The tensor `name`, or an error naming the file's missing tensor.
    pub fn tensor(&self, name: &str) -> Result<&Tensor> {
        self.tensors.get(name).ok_or_else(|| {
            Error::Invalid(format!(
                "checkpoint has no tensor '{name}' (it has: {})",
                self.tensors.keys().cloned().collect::<Vec<_>>().join(", ")
            ))
        })
    }
}

/// The header (a JSON object) and the data of safetensors `bytes`.
fn split<'b>(path: &Path, bytes: &'b [u8]) -> Result<(serde_json::Map<String, Value>, &'b [u8])> {
    if bytes.len() < 8 {
        return Err(invalid(
            path,
            "not a safetensors file (shorter than its 8-byte header length)",
        ));
    }
    let head_len = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
    let data_start = usize::try_from(head_len)
        .ok()
        .and_then(|h| h.checked_add(8))
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| {
            invalid(
                path,
                format!("header length {head_len} runs past the end of the file"),
            )
        })?;
    let header: Value = serde_json::from_slice(&bytes[8..data_start])
        .map_err(|e| invalid(path, format!("header is not JSON: {e}")))?;
    match header {
        Value::Object(h) => Ok((h, &bytes[data_start..])),
        _ => Err(invalid(path, "header is not a JSON object")),
    }
}

/// Checks `__metadata__.checksum`, where present, against the header and
/// `data`; checkpoints written before the checksum have none and pass.
fn verify(path: &Path, header: &serde_json::Map<String, Value>, data: &[u8]) -> Result<()> {
    let Some(stored) = header.get("__metadata__").and_then(|m| m.get(CHECKSUM_KEY)) else {
        return Ok(());
    };
    let stored = stored
        .as_str()
        .ok_or_else(|| invalid(path, "field __metadata__.checksum is not a string"))?;
    let actual = checksum(header, data)?;
    if stored != actual {
        return Err(invalid(
            path,
            format!(
                "corrupt checkpoint: field __metadata__.checksum is {stored} but the header and \
                 data give {actual} (the file was truncated or overwritten)"
            ),
        ));
    }
    Ok(())
}

/// Removes the temporary files that killed runs left beside `path`
/// (`.NAME.tmpPID` of another process), keeping `current`.
fn remove_stale_temps(path: &Path, current: &Path) {
    let (Some(dir), Some(name)) = (path.parent(), path.file_name()) else {
        return;
    };
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let prefix = format!(".{}.tmp", name.to_string_lossy());
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        let stale = e.file_name().to_string_lossy().starts_with(&prefix)
            && p.file_name() != current.file_name();
        if stale {
            let _ = std::fs::remove_file(&p);
        }
    }
}

impl Checkpoint {
    /// An error naming the first tensor that holds an infinite or NaN value
    /// (how many, and the first one's index), so that a checkpoint is never
    /// written with one ([`crate::nerf::run::save_finite`] calls it before
    /// every save of a training run).
    pub fn check_finite(&self) -> Result<()> {
        for (name, t) in &self.tensors {
            let bad = t.data.iter().filter(|v| !v.is_finite()).count();
            if let Some(first) = t.data.iter().position(|v| !v.is_finite()) {
                return Err(Error::Invalid(format!(
                    "checkpoint tensor '{name}' holds {bad} non-finite value(s) (the first at \
                     index {first}: {}); the previous checkpoint is kept; lower the learning \
                     rate (--lr) and resume from it",
                    t.data[first]
                )));
            }
        }
        Ok(())
    }
}

/// What [`export`] read and wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportReport {
    /// The checkpoint file read (the previous one kept beside the one named,
    /// where that one did not load: [`Checkpoint::load_or_previous`]).
    pub from: PathBuf,
    /// The file written.
    pub to: PathBuf,
    /// Bytes of the file read.
    pub bytes_before: u64,
    /// Bytes of the file written.
    pub bytes_after: u64,
    /// The tensors written: name, shape and dtype.
    pub written: Vec<(String, Vec<usize>, Dtype)>,
    /// The tensors left out (the optimiser's).
    pub dropped: Vec<String>,
}

impl ExportReport {
    /// Lines for a person: the file read, the file written, each tensor and
    /// the bytes before and after.
    pub fn summary(&self) -> String {
        let mut s = format!(
            "read {} ({} bytes); wrote {} ({} bytes, {:.1} % of it): {} tensors",
            self.from.display(),
            self.bytes_before,
            self.to.display(),
            self.bytes_after,
            100.0 * self.bytes_after as f64 / self.bytes_before.max(1) as f64,
            self.written.len()
        );
        for (name, shape, dtype) in &self.written {
            let values: usize = shape.iter().product();
            s += &format!(
                "\n  {name} {shape:?} {dtype} ({} bytes)",
                values * dtype.size()
            );
        }
        if !self.dropped.is_empty() {
            s += &format!(
                "\n  left out (optimiser state): {}",
                self.dropped.join(", ")
            );
        }
        s
    }
}

/// `vknerf export checkpoint`: the checkpoint at `input` (or the previous one
/// beside it) written to `out` for distribution
/// ([`Checkpoint::for_distribution`] with `dtype`), atomically. Refuses an
/// `out` that is the file read (the export would replace the training
/// checkpoint).
pub fn export(input: &Path, out: &Path, dtype: Dtype) -> Result<ExportReport> {
    let (ck, from) = Checkpoint::load_or_previous(input)?;
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same(&from, out) {
        return Err(invalid(
            out,
            "--out is the checkpoint being exported; write the export to another file",
        ));
    }
    let exported = ck.for_distribution(dtype).map_err(|e| match e {
        Error::Invalid(m) => invalid(&from, m),
        other => other,
    })?;
    let bytes = exported.to_bytes()?;
    crate::io::write_atomic(out, &bytes)?;
    let bytes_before = std::fs::metadata(&from)
        .map_err(|source| Error::Io {
            path: from.clone(),
            source,
        })?
        .len();
    Ok(ExportReport {
        written: exported
            .tensors
            .iter()
            .map(|(n, t)| (n.clone(), t.shape.clone(), t.dtype))
            .collect(),
        dropped: ck
            .tensors
            .keys()
            .filter(|n| !exported.tensors.contains_key(*n))
            .cloned()
            .collect(),
        from,
        to: out.to_path_buf(),
        bytes_before,
        bytes_after: bytes.len() as u64,
    })
}
