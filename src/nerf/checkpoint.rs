//! Checkpoints in the safetensors format: an 8-byte little-endian header
//! length, a JSON header naming each tensor's dtype, shape and byte range, and
//! the raw little-endian data. vknerf stores its parameters as F32 tensors and
//! the model configuration (JSON) and training state in `__metadata__`, so a
//! checkpoint carries everything needed to rebuild the model. Written to a
//! temporary file and renamed, so a crash never leaves half a checkpoint.

use std::collections::BTreeMap;
use std::path::Path;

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
        for t in self.tensors.values() {
            for v in &t.data {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        Ok(out)
    }

    /// Writes the checkpoint atomically (temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::io::write_atomic(path, &self.to_bytes()?)
    }

    /// Reads a checkpoint; errors name the file and the field at fault.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(path, &bytes)
    }

    /// Decodes safetensors bytes (`path` is only used in error messages).
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self> {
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
        let header = header
            .as_object()
            .ok_or_else(|| invalid(path, "header is not a JSON object"))?;
        let data = &bytes[data_start..];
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
            .filter(|(k, _)| !matches!(k.as_str(), "config" | "step" | "format"))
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
