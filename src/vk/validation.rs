//! Collects what the Khronos validation layer says through a debug-utils messenger.

use std::ffi::{c_void, CStr};
use std::sync::Mutex;

use ash::vk;

/// Messages a [`ValidationLog`] keeps the text of; later ones are only
/// counted, so that a layer repeating a message every submission cannot grow
/// the process without bound over a long run.
pub const MAX_KEPT_MESSAGES: usize = 256;

/// How many messages the validation layer (or the loader) reported, by
/// severity.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ValidationCounts {
    /// Every message (errors and warnings).
    pub count: u64,
    /// Messages of severity error.
    pub errors: u64,
    /// Messages of severity warning.
    pub warnings: u64,
}

#[derive(Debug, Default)]
struct LogState {
    messages: Vec<String>,
    counts: ValidationCounts,
}

/// Every warning and error the validation layer (or the loader) reported: the
/// first [`MAX_KEPT_MESSAGES`] in full, all of them counted.
#[derive(Debug, Default)]
pub struct ValidationLog {
    state: Mutex<LogState>,
}

impl ValidationLog {
    fn lock(&self) -> std::sync::MutexGuard<'_, LogState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Messages kept so far.
    pub fn messages(&self) -> Vec<String> {
        self.lock().messages.clone()
    }

    /// Removes and returns the messages kept so far (the counts stay).
    pub fn take(&self) -> Vec<String> {
        std::mem::take(&mut self.lock().messages)
    }

    /// Messages reported so far, by severity (those taken included).
    pub fn counts(&self) -> ValidationCounts {
        self.lock().counts
    }

    fn push(&self, severity: vk::DebugUtilsMessageSeverityFlagsEXT, message: String) {
        let mut state = self.lock();
        state.counts.count += 1;
        if severity.contains(vk::DebugUtilsMessageSeverityFlagsEXT::ERROR) {
            state.counts.errors += 1;
        } else {
            state.counts.warnings += 1;
        }
        if state.messages.len() < MAX_KEPT_MESSAGES {
            state.messages.push(message);
        }
    }
}

/// The messenger callback; `user_data` points at a live [`ValidationLog`].
pub(crate) unsafe extern "system" fn debug_callback(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    kind: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    user_data: *mut c_void,
) -> vk::Bool32 {
    if data.is_null() || user_data.is_null() {
        return vk::FALSE;
    }
    let data = &*data;
    let text = if data.p_message.is_null() {
        String::from("(no message)")
    } else {
        CStr::from_ptr(data.p_message)
            .to_string_lossy()
            .into_owned()
    };
    let log = &*(user_data as *const ValidationLog);
    let message = format!("[{severity:?} {kind:?}] {text}");
    if std::env::var_os("VKNERF_VALIDATION_PRINT").is_some() {
        eprintln!("vknerf validation: {message}");
    }
    log.push(severity, message);
    vk::FALSE
}

/// Create-info for a messenger that reports warnings and errors of every type.
pub(crate) fn messenger_info(
    log: *const ValidationLog,
) -> vk::DebugUtilsMessengerCreateInfoEXT<'static> {
    vk::DebugUtilsMessengerCreateInfoEXT::default()
        .message_severity(
            vk::DebugUtilsMessageSeverityFlagsEXT::WARNING
                | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
        )
        .message_type(
            vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
        )
        .pfn_user_callback(Some(debug_callback))
        .user_data(log as *mut c_void)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_every_message_by_severity_and_keeps_a_bounded_number() {
        let log = ValidationLog::default();
        let n = MAX_KEPT_MESSAGES + 10;
        for i in 0..n {
            let severity = if i % 2 == 0 {
                vk::DebugUtilsMessageSeverityFlagsEXT::ERROR
            } else {
                vk::DebugUtilsMessageSeverityFlagsEXT::WARNING
            };
            log.push(severity, format!("message {i}"));
        }
        let counts = log.counts();
        assert_eq!(counts.count, n as u64);
        assert_eq!(counts.errors + counts.warnings, n as u64);
        assert_eq!(counts.errors, n.div_ceil(2) as u64);
        assert_eq!(log.messages().len(), MAX_KEPT_MESSAGES);
        assert_eq!(log.take().len(), MAX_KEPT_MESSAGES);
        assert!(log.messages().is_empty());
        assert_eq!(log.counts(), counts, "taking the messages keeps the counts");
    }
}
