//! What every rtdrive daemon shares at its edge: command-line arguments, loading the scenario and
//! service files they name, and the shutdown flag that SIGTERM/SIGINT raise.
//!
//! The controller and the plant take the same arguments on purpose: the client (or a systemd unit)
//! starts both from one scenario and one service file, and a mismatch between them (a different
//! rate, another scenario) is then a configuration error rather than a silent drift.

use crate::service::{Clock, ServiceConfig};
use crate::{load_service, load_with_overrides, ConfigError, LoadedScenario};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// Arguments of `rtdrive-controller` and `rtdrive-plant`.
#[derive(Debug, Clone, clap::Args)]
pub struct DaemonArgs {
    /// Scenario file (TOML).
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    /// Service file (TOML): instance, cores, real-time settings; built-in defaults if absent.
    #[arg(long, value_name = "FILE")]
    pub service: Option<PathBuf>,
    /// Instance name (overrides `[ipc] instance`).
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// Override a scenario key, e.g. `--set rate_hz=500` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Override a service key, e.g. `--service-set controller.rt.cpu=1` (repeatable).
    #[arg(long = "service-set", value_name = "KEY=VALUE")]
    pub service_overrides: Vec<String>,
    /// Plant clock (overrides `[plant] clock`).
    #[arg(long, value_enum)]
    pub clock: Option<ClockArg>,
    /// Directory for the report, histograms and (controller) the run's CSV.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// `--clock`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ClockArg {
    Realtime,
    Lockstep,
}

/// A daemon's configuration, loaded and validated.
#[derive(Debug, Clone)]
pub struct DaemonConfig {
    pub scenario: LoadedScenario,
    pub service: ServiceConfig,
    pub out: Option<PathBuf>,
}

impl DaemonArgs {
    /// Loads both files and applies the command-line overrides.
    pub fn load(&self) -> Result<DaemonConfig, ConfigError> {
        let scenario = load_with_overrides(&self.scenario, &self.overrides)?;
        let mut service = load_service(self.service.as_deref(), &self.service_overrides)?;
        if let Some(instance) = &self.instance {
            service.ipc.instance = instance.clone();
            service.ipc.validate().map_err(|e| ConfigError::Key {
                file: "--instance".into(),
                key: "ipc.instance".into(),
                problem: e.to_string(),
            })?;
        }
        if let Some(clock) = self.clock {
            service.plant.clock = match clock {
                ClockArg::Realtime => Clock::Realtime,
                ClockArg::Lockstep => Clock::Lockstep,
            };
        }
        Ok(DaemonConfig {
            scenario,
            service,
            out: self.out.clone(),
        })
    }
}

/// A flag raised by SIGTERM or SIGINT (and SIGHUP): the loop checks it once per cycle and ends
/// cleanly, so recordings are flushed and histograms written.
pub fn shutdown_flag() -> std::io::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for signal in [
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGHUP,
    ] {
        signal_hook::flag::register(signal, Arc::clone(&flag))?;
    }
    Ok(flag)
}

/// systemd integration: readiness, status text, and the service watchdog.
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
        }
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
