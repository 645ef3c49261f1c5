//! Checkpoints in the safetensors format: an 8-byte little-endian header
//! length, a JSON header naming each tensor's dtype, shape and byte range, and
//! the raw little-endian data. vknerf stores its parameters as F32 tensors and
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

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use super::config::ModelConfig;
use crate::error::{Error, Result};

/// One named f32 tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Shape (row-major).
    pub shape: Vec<usize>,
    /// Values, `shape.iter().product()` of them.
    pub data: Vec<f32>,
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

/// The checkpoint format this build writes (`__metadata__.format` is
/// `vknerf-{FORMAT_VERSION}`) and the newest it reads.
pub const FORMAT_VERSION: u32 = 1;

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
        meta.insert(
            "format".into(),
            Value::String(format!("vknerf-{FORMAT_VERSION}")),
        );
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
            header.insert(
                name.clone(),
                json!({ "dtype": "F32", "shape": t.shape, "data_offsets": [offset, offset + 4 * n] }),
            );
            offset += 4 * n;
            data.reserve(4 * n);
            for v in &t.data {
                data.extend_from_slice(&v.to_le_bytes());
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
            if entry.get("dtype").and_then(Value::as_str) != Some("F32") {
                return Err(field("dtype (vknerf stores F32)"));
            }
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
                .try_fold(4usize, |a, &d| a.checked_mul(d))
                .ok_or_else(|| field("shape (its size overflows)"))?;
            let (begin, end) = (offsets[0], offsets[1]);
            if end < begin || end - begin != n || end > data.len() {
                return Err(field(
                    "data_offsets (do not match the shape or the file size)",
                ));
            }
            let values = data[begin..end]
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect();
            tensors.insert(
                name.clone(),
                Tensor {
                    shape,
                    data: values,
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
