//! A test hook: stall a daemon's real-time thread alone.
//!
//! With `RTDRIVE_TEST_STALL_MS=<ms>` in the environment, SIGUSR2 makes the real-time thread
//! sleep that long once, at its next cycle, while the daemon's other threads run on. A test
//! uses it to show that the systemd watchdog is not petted while only the loop is stuck
//! (SIGSTOP would stop every thread, the petting one included, and prove nothing). Without the
//! variable nothing is installed; with it, the loop's check is one relaxed atomic load.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// The environment variable that arms the hook.
pub const STALL_ENV: &str = "RTDRIVE_TEST_STALL_MS";

/// An armed hook (see the module docs).
#[derive(Debug)]
pub struct StallHook {
    requested: Arc<AtomicBool>,
    stall: std::time::Duration,
}

impl StallHook {
    /// Installs the SIGUSR2 handler when [`STALL_ENV`] is set; `None` otherwise.
    pub fn from_env() -> std::io::Result<Option<StallHook>> {
        let Some(ms) = std::env::var(STALL_ENV)
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
        else {
            return Ok(None);
        };
        let requested = Arc::new(AtomicBool::new(false));
        signal_hook::flag::register(signal_hook::consts::SIGUSR2, Arc::clone(&requested))?;
        Ok(Some(StallHook {
            requested,
            stall: std::time::Duration::from_millis(ms),
        }))
    }

    /// Sleeps the calling thread for the configured time if SIGUSR2 came since the last call.
    pub fn check(&self) {
        if self.requested.swap(false, Ordering::Relaxed) {
            std::thread::sleep(self.stall);
        }
    }
}
