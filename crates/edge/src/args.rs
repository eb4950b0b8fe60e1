//! The daemons' command line: the arguments `rtdrive-controller` and `rtdrive-plant` share, and
//! loading the scenario and service files they name.
//!
//! The controller and the plant take the same arguments on purpose: the client (or a systemd unit)
//! starts both from one scenario and one service file, and a mismatch between them (a different
//! rate, another scenario) is then a configuration error rather than a silent drift.

use rtdrive_config::service::{BackendKind, Clock, ServiceConfig};
use rtdrive_config::{load_service, load_with_overrides, ConfigError, LoadedScenario};
use std::path::PathBuf;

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
    /// Record the run as MCAP into FILE (overrides `[record] path`).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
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
    /// Where to record: `--record`, else `[record] path` (see [`DaemonConfig::record_path`]).
    pub record: Option<PathBuf>,
    /// The run's files as given, for the recording's attachments and replay.
    pub files: RunFiles,
}

/// The scenario and service files of a run, verbatim, with the overrides applied to them.
#[derive(Debug, Clone, Default)]
pub struct RunFiles {
    pub scenario_name: String,
    pub scenario_text: String,
    pub overrides: Vec<String>,
    pub service_name: Option<String>,
    pub service_text: Option<String>,
    pub service_overrides: Vec<String>,
}

impl DaemonConfig {
    /// The MCAP file `role` records into: the configured path itself when it ends in `.mcap`,
    /// else `<path>/<role>-<unix seconds>-<pid>.mcap` (a directory, e.g. a systemd service's
    /// `StateDirectory`: every start of the service gets its own file). Two starts in one
    /// second differ by their pid, and the recorder creates the file with `O_EXCL`
    /// ([`crate::record::options`]: `create_new`), passing over a name that exists anyway (a
    /// pid reused within the second, a clock set back), so none is ever overwritten.
    pub fn record_path(&self, role: &str) -> Option<PathBuf> {
        let p = self.record.as_ref()?;
        if !self.records_into_dir() {
            Some(p.clone())
        } else {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            Some(p.join(format!("{role}-{secs}-{}.mcap", std::process::id())))
        }
    }
}

impl DaemonConfig {
    /// Whether the configured recording path is a directory (one file per start) rather than
    /// an `.mcap` file.
    pub fn records_into_dir(&self) -> bool {
        self.record
            .as_ref()
            .is_some_and(|p| p.extension().is_none_or(|e| e != "mcap"))
    }
}

impl DaemonArgs {
    /// Loads both files and applies the command-line overrides.
    pub fn load(&self) -> Result<DaemonConfig, ConfigError> {
        let scenario = load_with_overrides(&self.scenario, &self.overrides)?;
        let mut service = load_service(self.service.as_deref(), &self.service_overrides)?;
        // This boot's shared-memory prefix, drawn by the first daemon to start (and by
        // `rtdrive run`, which starts them) before anything is named after it.
        service
            .ipc
            .resolve_boot_prefix(rtdrive_ipc::BootPrefix::Draw)
            .map_err(|e| ConfigError::Key {
                file: self.service.as_deref().map_or_else(
                    || "<service defaults>".to_string(),
                    |p| p.display().to_string(),
                ),
                key: "ipc.boot_prefix".into(),
                problem: e.to_string(),
            })?;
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
        service
            .validate_timing(scenario.setup.rate_hz)
            .map_err(|(key, problem)| ConfigError::Key {
                file: self.service.as_deref().map_or_else(
                    || "<service defaults>".to_string(),
                    |p| p.display().to_string(),
                ),
                key,
                problem,
            })?;
        check_geofence(&self.scenario, self.service.as_deref(), &scenario, &service)?;
        let read = |p: &std::path::Path| {
            std::fs::read_to_string(p).map_err(|error| ConfigError::Read {
                file: p.display().to_string(),
                error,
            })
        };
        let files = RunFiles {
            scenario_name: file_name(&self.scenario),
            scenario_text: read(&self.scenario)?,
            overrides: self.overrides.clone(),
            service_name: self.service.as_deref().map(file_name),
            service_text: self.service.as_deref().map(read).transpose()?,
            service_overrides: self.service_overrides.clone(),
        };
        let record = self.record.clone().or_else(|| service.record.path.clone());
        // Found now, before anything runs, not at the end of a run whose report is then lost.
        if let Some(dir) = &self.out {
            check_writable(dir, "--out", "out")?;
        }
        if let Some(path) = &record {
            let dir = if path.extension().is_some_and(|e| e == "mcap") {
                path.parent().unwrap_or(std::path::Path::new("."))
            } else {
                path.as_path()
            };
            check_writable(dir, "--record", "record.path")?;
        }
        Ok(DaemonConfig {
            scenario,
            service,
            out: self.out.clone(),
            record,
            files,
        })
    }
}

/// A scenario run on real hardware (any backend but the simulator) must name the robot's own
/// range in `[workspace]`: the controller refuses every measured state, reference and goal
/// outside it, and without one the default range (±1e6 in position, there only to catch a
/// mistyped value) fences nothing a robot can reach. The paper's scenarios on the simulator
/// keep it optional.
fn check_geofence(
    scenario_file: &std::path::Path,
    service_file: Option<&std::path::Path>,
    scenario: &LoadedScenario,
    service: &ServiceConfig,
) -> Result<(), ConfigError> {
    let backend = service.plant.backend;
    if backend == BackendKind::Simulator || scenario.setup.workspace.is_some() {
        return Ok(());
    }
    let d = rtdrive_control::scenario::DEFAULT_WORKSPACE;
    Err(ConfigError::Key {
        file: scenario_file.display().to_string(),
        key: "workspace".into(),
        problem: format!(
            "missing: a scenario run on a hardware backend (plant.backend = \"{}\" in {}) must \
             have a [workspace] table (position_max, speed_max, yaw_rate_max: the robot's \
             physical range, in the scenario's units), which the controller enforces on every \
             state, reference and goal; the default range (|x|, |y| <= {}, |v| <= {}, |omega| \
             <= {}) fences nothing a robot can reach",
            backend.as_str(),
            service_file.map_or_else(
                || "the service defaults".to_string(),
                |p| p.display().to_string()
            ),
            d.position_max,
            d.speed_max,
            d.yaw_rate_max
        ),
    })
}

/// Whether this process can create files in `dir` (or, if it does not exist yet, create it
/// in its nearest existing ancestor), checked with `access(2)`: nothing is written.
fn check_writable(dir: &std::path::Path, flag: &str, key: &str) -> Result<(), ConfigError> {
    let fail = |problem: String| ConfigError::Key {
        file: flag.into(),
        key: key.into(),
        problem,
    };
    let dir = if dir.as_os_str().is_empty() {
        std::path::Path::new(".")
    } else {
        dir
    };
    let mut existing = dir;
    while !existing.exists() {
        existing = match existing.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => std::path::Path::new("."),
        };
    }
    if !existing.is_dir() {
        return Err(fail(format!(
            "cannot write into {}: {} is not a directory",
            dir.display(),
            existing.display()
        )));
    }
    let c = std::ffi::CString::new(existing.as_os_str().as_encoded_bytes())
        .map_err(|_| fail(format!("{}: the path holds a NUL byte", dir.display())))?;
    // SAFETY: `c` is a valid NUL-terminated path.
    if unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) } != 0 {
        let e = std::io::Error::last_os_error();
        return Err(fail(format!(
            "cannot write into {}: {} ({e}); give this user write access or choose another directory",
            dir.display(),
            existing.display()
        )));
    }
    Ok(())
}

fn file_name(p: &std::path::Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn load(record: Option<&str>, service_overrides: &[&str]) -> DaemonConfig {
        DaemonArgs {
            scenario: Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../config/dynamic-adaptive.toml"),
            service: None,
            instance: None,
            overrides: vec![],
            service_overrides: service_overrides.iter().map(|s| s.to_string()).collect(),
            clock: None,
            out: None,
            record: record.map(PathBuf::from),
        }
        .load()
        .unwrap()
    }

    #[test]
    fn a_record_file_is_used_as_given_and_a_directory_gets_one_file_per_role_and_start() {
        assert_eq!(
            load(Some("/x/run.mcap"), &[]).record_path("plant"),
            Some(PathBuf::from("/x/run.mcap"))
        );
        assert_eq!(load(None, &[]).record_path("plant"), None);
        // The service file's [record] path, when --record is absent.
        let p = load(None, &["record.path=\"rec\""])
            .record_path("controller")
            .unwrap();
        assert_eq!(p.parent(), Some(Path::new("rec")));
        let name = p.file_name().unwrap().to_str().unwrap();
        let (secs, pid) = name
            .strip_prefix("controller-")
            .and_then(|n| n.strip_suffix(".mcap"))
            .and_then(|n| n.split_once('-'))
            .unwrap();
        assert!(secs.parse::<u64>().unwrap() > 1_700_000_000, "{name}");
        assert_eq!(pid.parse::<u32>().unwrap(), std::process::id(), "{name}");
        // A member of the retention's family, and recorded without ever replacing a file.
        let cfg = load(None, &["record.path=\"rec\""]);
        let options = crate::record::options(&cfg, "controller", &p);
        assert!(options.create_new);
        assert!(options.retention.unwrap().is_member(name), "{name}");
        assert!(
            !crate::record::options(
                &load(Some("/x/run.mcap"), &[]),
                "c",
                Path::new("/x/run.mcap")
            )
            .create_new
        );
        // The run's files travel along verbatim for the attachments.
        let cfg = load(None, &[]);
        assert_eq!(cfg.files.scenario_name, "dynamic-adaptive.toml");
        assert!(cfg.files.scenario_text.contains("[gains]"));
    }

    fn load_on(scenario: &str, service: &str) -> Result<DaemonConfig, ConfigError> {
        let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
        DaemonArgs {
            scenario: config.join(scenario),
            service: Some(config.join(service)),
            instance: None,
            overrides: vec![],
            service_overrides: vec![],
            clock: None,
            out: None,
            record: None,
        }
        .load()
    }

    #[test]
    fn a_scenario_without_a_workspace_is_refused_on_a_hardware_backend_naming_the_file_and_key() {
        let err = load_on("tracking-bounded-torque.toml", "robot-dynamixel.toml").unwrap_err();
        assert_eq!(err.key(), Some("workspace"), "{err}");
        assert!(
            err.file().ends_with("tracking-bounded-torque.toml"),
            "{err}"
        );
        let text = err.to_string();
        assert!(text.contains("plant.backend = \"dynamixel\""), "{text}");
        assert!(text.contains("robot-dynamixel.toml"), "{text}");
        assert!(text.contains("[workspace]"), "{text}");
        // The DYNAMIXEL scenarios have theirs; the paper's run on the simulator without one.
        for s in ["dynamixel-tracking.toml", "dynamixel-regulation.toml"] {
            let cfg = load_on(s, "robot-dynamixel.toml").unwrap();
            assert!(cfg.scenario.setup.workspace.is_some(), "{s}");
        }
        for s in [
            "tracking-bounded-torque.toml",
            "dynamic-adaptive.toml",
            "parking-velocity-limits.toml",
        ] {
            let cfg = load_on(s, "service.toml").unwrap();
            assert!(cfg.scenario.setup.workspace.is_none(), "{s}");
        }
    }
}
