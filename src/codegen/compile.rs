//! Run-time compile of generated GLSL (a compute shader, [`super::mlp`] or
//! [`super::dense`]) to SPIR-V with shaderc, cached per source in memory and on
//! disk under `$XDG_CACHE_HOME/vknerf/spirv/<hash>.spv` (else `~/.cache/...`).
//! Includes resolve to `glsl/common/*.glsl` as `build.rs` embeds them.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Instant;

// Links Debian's static glslang archives that the run-time shaderc needs.
use glslang_link as _;

use crate::error::{Error, Result};
use crate::hash::Fnv1a;

/// Bumped whenever the compile options change, so stale cache files are ignored.
const CACHE_VERSION: &str = "vknerf-mlp-fast-spirv-1";

/// How one kernel's SPIR-V was obtained.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CompileInfo {
    /// Kernel name.
    pub name: String,
    /// Bytes of generated GLSL.
    pub glsl_bytes: usize,
    /// `"shaderc"`, `"memory"` or `"disk"`.
    pub source: String,
    /// shaderc's compile time (0 when cached).
    pub shaderc_ms: f64,
    /// `vkCreateComputePipelines` time (lavapipe compiles at the first dispatch).
    pub pipeline_ms: f64,
}

/// FNV-1a of `parts`, each followed by a 0xff byte (no UTF-8 text holds
/// one, so the parts' boundaries are part of the key).
fn fnv1a64(parts: &[&str]) -> u64 {
    use std::hash::Hasher;
    let mut h = Fnv1a::new();
    for p in parts {
        h.write(p.as_bytes());
        h.write_u8(0xff);
    }
    h.finish()
}

fn memory_cache() -> &'static Mutex<HashMap<u64, Arc<Vec<u8>>>> {
    static CACHE: OnceLock<Mutex<HashMap<u64, Arc<Vec<u8>>>>> = OnceLock::new();
    CACHE.get_or_init(|| Mutex::new(HashMap::new()))
}

/// `$XDG_CACHE_HOME/vknerf/spirv`, else `$HOME/.cache/vknerf/spirv`.
pub fn spirv_cache_dir() -> Option<PathBuf> {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME")
                .filter(|v| !v.is_empty())
                .map(|h| PathBuf::from(h).join(".cache"))
        })?;
    Some(base.join("vknerf").join("spirv"))
}

fn is_spirv(bytes: &[u8]) -> bool {
    bytes.len() >= 20 && bytes.len().is_multiple_of(4) && bytes[..4] == 0x0723_0203u32.to_le_bytes()
}

/// Compiles `source` (a compute shader) to SPIR-V, through the memory and disk caches.
/// Returns the SPIR-V, where it came from and shaderc's time in ms.
pub fn compile_glsl(name: &str, source: &str) -> Result<(Arc<Vec<u8>>, &'static str, f64)> {
    // The key covers every include a source could use.
    let mut parts = vec![CACHE_VERSION, source];
    parts.extend(crate::shaders::COMMON_GLSL.iter().map(|(_, text)| *text));
    let key = fnv1a64(&parts);
    if let Some(s) = memory_cache()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .get(&key)
    {
        return Ok((s.clone(), "memory", 0.0));
    }
    let path = spirv_cache_dir().map(|d| d.join(format!("{key:016x}.spv")));
    if let Some(bytes) = path.as_ref().and_then(|p| std::fs::read(p).ok()) {
        if is_spirv(&bytes) {
            let bytes = Arc::new(bytes);
            memory_cache()
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .insert(key, bytes.clone());
            return Ok((bytes, "disk", 0.0));
        }
    }
    let start = Instant::now();
    let compiler = shaderc::Compiler::new()
        .map_err(|e| Error::Invalid(format!("shaderc: cannot create a compiler: {e}")))?;
    let mut options = shaderc::CompileOptions::new()
        .map_err(|e| Error::Invalid(format!("shaderc: cannot create compile options: {e}")))?;
    options.set_target_env(
        shaderc::TargetEnv::Vulkan,
        shaderc::EnvVersion::Vulkan1_3 as u32,
    );
    options.set_target_spirv(shaderc::SpirvVersion::V1_6);
    // LLVM optimises the straight-line code anyway; spirv-opt on tens of
    // thousands of lines only costs compile time.
    options.set_optimization_level(shaderc::OptimizationLevel::Zero);
    options.set_include_callback(|requested, _ty, requester, _depth| {
        crate::shaders::COMMON_GLSL
            .iter()
            .find(|(file, _)| *file == requested)
            .map(|(file, text)| shaderc::ResolvedInclude {
                resolved_name: format!("glsl/common/{file}"),
                content: (*text).into(),
            })
            .ok_or_else(|| format!("{requester}: cannot include {requested} (not in glsl/common)"))
    });
    let artifact = compiler
        .compile_into_spirv(
            source,
            shaderc::ShaderKind::Compute,
            name,
            "main",
            Some(&options),
        )
        .map_err(|e| Error::Invalid(format!("{name}: generated GLSL does not compile: {e}")))?;
    let ms = start.elapsed().as_secs_f64() * 1e3;
    let bytes = Arc::new(artifact.as_binary_u8().to_vec());
    if let Some(p) = &path {
        // A cache that cannot be written only costs the next run a compile.
        let _ = crate::io::write_atomic(p, &bytes);
    }
    memory_cache()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .insert(key, bytes.clone());
    Ok((bytes, "shaderc", ms))
}
