//! systemd's notification protocol (`Type=notify`): readiness, status text, the watchdog.

/// The notifier of one daemon.
///
/// With `Type=notify` and `WatchdogSec=` in the unit, systemd restarts a daemon whose loop stops
/// making progress. The notifier pets the watchdog only when the loop's cycle counter advanced
/// since the last pet, so a stuck real-time thread is caught even though the (non-RT) thread
/// that talks to systemd still runs. Every call is a no-op outside systemd.
#[derive(Debug)]
pub struct SystemdNotifier {
    watchdog_every: Option<std::time::Duration>,
    last_pet: std::time::Instant,
    last_progress: u64,
    /// The status text to send with `READY=1` once the loop has run a cycle.
    ready_status: Option<String>,
}

impl Default for SystemdNotifier {
    fn default() -> Self {
        Self::new()
    }
}

impl SystemdNotifier {
    pub fn new() -> Self {
        SystemdNotifier {
            // Pet at twice the rate systemd requires.
            watchdog_every: sd_notify::watchdog_enabled().map(|d| d / 2),
            last_pet: std::time::Instant::now(),
            last_progress: 0,
            ready_status: None,
        }
    }

    /// Sends `READY=1` (with `status`) at the first [`progress`](Self::progress) that shows
    /// the loop ran: set-up alone is not ready.
    pub fn ready_when_running(&mut self, status: &str) {
        self.ready_status = Some(status.to_string());
    }

    /// Start-up is complete.
    pub fn ready(&self, status: &str) {
        let _ = sd_notify::notify(&[
            sd_notify::NotifyState::Ready,
            sd_notify::NotifyState::Status(status),
        ]);
    }

    /// Pets the watchdog if the loop advanced (`progress`: a counter of cycles) and it is due.
    pub fn progress(&mut self, progress: u64) {
        if progress > 0 {
            if let Some(status) = self.ready_status.take() {
                self.ready(&status);
            }
        }
        let Some(every) = self.watchdog_every else {
            return;
        };
        if progress > self.last_progress && self.last_pet.elapsed() >= every {
            self.last_progress = progress;
            self.last_pet = std::time::Instant::now();
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
        }
    }

    /// Shutting down.
    pub fn stopping(&self) {
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    }
}
