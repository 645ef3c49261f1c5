//! File output that loses nothing: write to a temporary file beside the target,
//! then rename it into place.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Writes `bytes` to `path` atomically (temporary file + rename), creating
/// the parent folder if needed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temp_beside(path)?;
    std::fs::write(&tmp, bytes).map_err(|source| Error::Io {
        path: tmp.clone(),
        source,
    })?;
    rename_into_place(&tmp, path)
}

/// The temporary file an atomic write of `path` goes to before its rename:
/// `.NAME.tmpPID` beside `path` (so the rename stays on one file system),
/// with `path`'s parent folder created.
pub fn temp_beside(path: &Path) -> Result<PathBuf> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
    }
    let name = path
        .file_name()
        .ok_or_else(|| Error::Invalid(format!("{}: not a file path", path.display())))?;
    Ok(path.with_file_name(format!(
        ".{}.tmp{}",
        name.to_string_lossy(),
        std::process::id()
    )))
}

/// Renames the finished temporary file `tmp` ([`temp_beside`]) to `path`;
/// on failure removes `tmp` and names `path`.
pub fn rename_into_place(tmp: &Path, path: &Path) -> Result<()> {
    std::fs::rename(tmp, path).map_err(|source| {
        let _ = std::fs::remove_file(tmp);
        Error::Io {
            path: path.to_path_buf(),
            source,
        }
    })
}

/// Fault injection for the kill-and-resume test (`tests/suite/resume.rs`):
/// `VKNERF_FAULT_PAUSE_BEFORE_EVAL_MS=N` makes `vknerf train` sleep N ms
/// after its final checkpoint, before the held-out evaluation.
pub const FAULT_PAUSE_BEFORE_EVAL_ENV: &str = "VKNERF_FAULT_PAUSE_BEFORE_EVAL_MS";

/// Sleeps for the milliseconds the environment variable `var` names, if it
/// is set to a number (the fault-injection switches; docs/reliability.md).
pub fn fault_pause(var: &str) {
    if let Some(ms) = std::env::var(var).ok().and_then(|v| v.parse::<u64>().ok()) {
        std::thread::sleep(std::time::Duration::from_millis(ms));
    }
}

/// The current UTC time as `YYYY-MM-DDTHH:MM:SSZ`.
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + (month <= 2) as i64;
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// The git commit this binary was built from (or "unknown").
pub const GIT_COMMIT: &str = env!("VKNERF_GIT_COMMIT");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_atomic_replaces_and_leaves_no_temporary_file() {
        let dir = std::env::temp_dir().join(format!("vknerf-io-test-{}", std::process::id()));
        let path = dir.join("sub").join("out.json");
        write_atomic(&path, b"first").unwrap();
        write_atomic(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        let names: Vec<_> = std::fs::read_dir(path.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("out.json")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn write_atomic_names_the_file_it_cannot_write() {
        let err = write_atomic(Path::new("/proc/vknerf-cannot-write/x.json"), b"x").unwrap_err();
        assert!(
            err.to_string().contains("/proc/vknerf-cannot-write"),
            "{err}"
        );
    }

    #[test]
    fn utc_now_is_iso_8601() {
        let s = utc_now();
        assert_eq!(s.len(), 20, "{s}");
        assert!(
            s.starts_with("20") && s.ends_with('Z') && &s[10..11] == "T",
            "{s}"
        );
    }
}
