//! The instance's runtime directory: what must outlive a daemon process, but not a boot.
//!
//! # Overview
//!
//! Each instance has one directory, `<root_path><prefix><instance>/` (mode 0750): beside the
//! instance's iceoryx2 files and claims, so it shares their owner and their life. Under the
//! shipped units the root path is their `RuntimeDirectory=` (`/run/rtdrive/`), a tmpfs that a
//! boot empties: nothing here survives a reboot, by design (after a boot every instance starts
//! as its service file says, held by default).
//!
//! | file | written by | what | read by |
//! | --- | --- | --- | --- |
//! | `operator.json` | the controller's non-RT thread, on every operator's word | the operator's last word: `held`, or `active` with its goal or reference ([`OperatorWord`]) | a starting controller: it starts from this, not from the scenario |
//! | `controller.running` | the controller, at start; removed at its clean exit | its pid and start time ([`RunMarker`]) | a starting controller: still there means the last one did not end cleanly (a crash, a watchdog kill), a restart nobody asked for |
//! | `plant.fault` | the plant's non-RT thread, when a fault ends or starts a run | the latched fault ([`LatchedFault`]) | a starting plant: it comes up faulted, drives off, until a reset clears it (and removes the file) |
//! | `pairing.json` | the controller, at start, once its real-time ports hold the pair's services | its pairing, pid and start time ([`PairingRecord`]) | the plant's telemetry thread, every 10 ms (the writer's process every 1 ms): it joins the pair's services and applies that origin's commands only, while that process lives |
//!
//! Every file is replaced whole (written beside it, synced, renamed over it), so a reader sees
//! the old or the new one, never half; every read is bounded ([`MAX_FILE_BYTES`]) and a file
//! that does not parse is an error naming it, which the daemons take as "start held".
//!
//! # Why files, and why here
//!
//! A setpoint service with a history hands a restarted controller whatever its last living
//! publisher sent, or nothing: what the robot does after a restart would depend on which client
//! happens to be alive. The operator's last word has to be state that outlives the controller
//! and that the controller alone writes. A file in the runtime directory is that, costs the RT
//! thread nothing (it is written by the non-RT thread, after the cycle already acts on it), and
//! an operator can read it (`cat /run/rtdrive/<prefix><instance>/operator.json`).

use std::io::{self, Read};
use std::path::{Path, PathBuf};

use rtdrive_ipc::{FaultCause, IpcConfig};
use serde::{Deserialize, Serialize};

/// Largest runtime file read, bytes: these files hold a few hundred.
pub const MAX_FILE_BYTES: u64 = 64 << 10;

/// A runtime file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeFileError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path}: larger than {MAX_FILE_BYTES} bytes: not a file rtdrive wrote")]
    TooLarge { path: PathBuf },
    #[error("{path}: {problem}")]
    Malformed { path: PathBuf, problem: String },
}

/// Which operating state the operator's last word asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WordState {
    /// `rtdrive stop --hold` (a stop in progress is kept as held).
    Held,
    /// `rtdrive resume`, or a start active.
    Active,
}

/// The operator's target, as kept.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum WordTarget {
    /// A regulation goal (scenario units, rad).
    Goal { x: f64, y: f64, theta: f64 },
    /// A tracking reference, started at plant time `t0_s` of plant `incarnation`.
    Reference {
        x0: f64,
        y0: f64,
        theta0: f64,
        v: f64,
        omega: f64,
        t0_s: f64,
        incarnation: u32,
    },
}

impl WordTarget {
    /// The control cycle's target.
    pub fn to_cycle(self) -> rtdrive_loop::controller::Target {
        use rtdrive_loop::controller::Target;
        match self {
            WordTarget::Goal { x, y, theta } => Target::Goal { x, y, theta },
            WordTarget::Reference {
                x0,
                y0,
                theta0,
                v,
                omega,
                t0_s,
                incarnation,
            } => Target::Reference {
                reference: rtdrive_control::tracking::Reference {
                    x0,
                    y0,
                    theta0,
                    v,
                    omega,
                },
                t0_s,
                incarnation,
            },
        }
    }

    /// The kept form of a control cycle's target.
    pub fn of_cycle(t: rtdrive_loop::controller::Target) -> WordTarget {
        use rtdrive_loop::controller::Target;
        match t {
            Target::Goal { x, y, theta } => WordTarget::Goal { x, y, theta },
            Target::Reference {
                reference: r,
                t0_s,
                incarnation,
            } => WordTarget::Reference {
                x0: r.x0,
                y0: r.y0,
                theta0: r.theta0,
                v: r.v,
                omega: r.omega,
                t0_s,
                incarnation,
            },
        }
    }
}

/// The operator's last word (`operator.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorWord {
    /// Held or active.
    pub state: WordState,
    /// The goal or reference the operator gave; `None`: the scenario's own.
    pub target: Option<WordTarget>,
    /// The scenario it was given for (`LoadedScenario::digest`, hex): a target of another
    /// scenario is not used.
    pub scenario_digest: String,
    /// What gave it (e.g. `setpoint 12 from pid 4242`, `start`).
    pub by: String,
    /// When it was written, Unix seconds.
    pub written_unix_s: f64,
}

/// A controller's presence (`controller.running`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunMarker {
    pub pid: u32,
    /// Start time, Unix seconds.
    pub started_unix_s: f64,
}

/// The controller's pairing with the plant (`pairing.json`): which real-time services the
/// plant joins and whose commands it applies (`docs/runtime.md`, "Services").
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairingRecord {
    /// The [`Pairing`](rtdrive_ipc::Pairing), 16 hex digits.
    pub pairing: String,
    /// The controller's pid.
    pub pid: u32,
    /// The controller's start time in clock ticks since boot (`/proc/<pid>/stat`, field 22):
    /// with the pid, the process itself (a pid may be reused).
    pub start_ticks: u64,
}

impl PairingRecord {
    /// This process's record for `pairing`.
    pub fn of_this_process(pairing: rtdrive_ipc::Pairing) -> PairingRecord {
        let pid = std::process::id();
        PairingRecord {
            pairing: pairing.to_string(),
            pid,
            start_ticks: process_start_ticks(pid).unwrap_or(0),
        }
    }

    /// The pairing, if the record names a valid one.
    pub fn pairing(&self) -> Option<rtdrive_ipc::Pairing> {
        rtdrive_ipc::Pairing::parse(&self.pairing)
    }

    /// Whether the controller that wrote it still runs (its pid, with the same start time).
    pub fn controller_alive(&self) -> bool {
        self.pid != 0 && process_start_ticks(self.pid) == Some(self.start_ticks)
    }
}

/// The start time of process `pid` in clock ticks since boot (`/proc/<pid>/stat`, field 22);
/// `None` when it does not run.
pub fn process_start_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: count after it.
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(19)?.parse().ok()
}

/// The plant's latched fault (`plant.fault`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatchedFault {
    /// The cause, as `FaultCause::as_str` names it.
    pub cause: String,
    /// What the plant said of it (the backend's error).
    pub detail: String,
    /// The plant incarnation that latched it (hex).
    pub incarnation: String,
    /// When, Unix seconds.
    pub latched_unix_s: f64,
}

impl LatchedFault {
    /// A fault of `cause` latched now by plant `incarnation`.
    pub fn new(cause: FaultCause, detail: impl Into<String>, incarnation: u32) -> Self {
        LatchedFault {
            cause: cause.as_str().into(),
            detail: detail.into(),
            incarnation: format!("{incarnation:08x}"),
            latched_unix_s: unix_now_s(),
        }
    }

    /// The typed cause (an unknown name reads as [`FaultCause::DriveFault`]: still a fault).
    pub fn fault_cause(&self) -> FaultCause {
        match FaultCause::from_name(&self.cause) {
            Some(FaultCause::None) | None => FaultCause::DriveFault,
            Some(c) => c,
        }
    }
}

/// Seconds since the Unix epoch, for the files' human-readable times.
pub fn unix_now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// The runtime directory of one instance. See the [module docs](self).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InstanceDir {
    path: PathBuf,
}

const OPERATOR: &str = "operator.json";
const CONTROLLER_RUNNING: &str = "controller.running";
const PLANT_FAULT: &str = "plant.fault";
const PAIRING: &str = "pairing.json";

impl InstanceDir {
    /// The directory of `ipc`'s instance (not created yet).
    pub fn of(ipc: &IpcConfig) -> InstanceDir {
        InstanceDir {
            path: PathBuf::from(format!("{}{}{}", ipc.root_path, ipc.prefix, ipc.instance)),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Creates the directory (and the root path) if missing, mode 0750.
    pub fn create(&self) -> io::Result<()> {
        use std::os::unix::fs::DirBuilderExt;
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o750)
            .create(&self.path)
    }

    fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    fn read<T: serde::de::DeserializeOwned>(
        &self,
        name: &str,
    ) -> Result<Option<T>, RuntimeFileError> {
        let path = self.file(name);
        let io = |source| RuntimeFileError::Io {
            path: path.clone(),
            source,
        };
        // Non-blocking: a FIFO planted under the name must not hang the start.
        use std::os::unix::fs::OpenOptionsExt;
        let file = match std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NONBLOCK)
            .open(&path)
        {
            Ok(f) => f,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io(e)),
        };
        if !file.metadata().map_err(io)?.is_file() {
            return Err(RuntimeFileError::Malformed {
                path,
                problem: "not a regular file".into(),
            });
        }
        let mut text = String::new();
        file.take(MAX_FILE_BYTES + 1)
            .read_to_string(&mut text)
            .map_err(io)?;
        if text.len() as u64 > MAX_FILE_BYTES {
            return Err(RuntimeFileError::TooLarge { path });
        }
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| RuntimeFileError::Malformed {
                path,
                problem: e.to_string(),
            })
    }

    fn write<T: Serialize>(&self, name: &str, value: &T) -> io::Result<()> {
        self.create()?;
        let mut text = serde_json::to_string_pretty(value).map_err(io::Error::other)?;
        text.push('\n');
        crate::files::write_bytes_atomically(&self.file(name), text.as_bytes())
    }

    fn remove(&self, name: &str) -> io::Result<()> {
        match std::fs::remove_file(self.file(name)) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    }

    /// The operator's last word, if one is kept.
    pub fn operator_word(&self) -> Result<Option<OperatorWord>, RuntimeFileError> {
        self.read(OPERATOR)
    }

    /// Keeps `word` as the operator's last word.
    pub fn write_operator_word(&self, word: &OperatorWord) -> io::Result<()> {
        self.write(OPERATOR, word)
    }

    /// The controller's marker left by the last controller, if it did not end cleanly.
    pub fn previous_controller(&self) -> Result<Option<RunMarker>, RuntimeFileError> {
        self.read(CONTROLLER_RUNNING)
    }

    /// Marks this controller as running (removed by [`controller_ended`](Self::controller_ended)
    /// at a clean exit).
    pub fn controller_started(&self) -> io::Result<()> {
        self.write(
            CONTROLLER_RUNNING,
            &RunMarker {
                pid: std::process::id(),
                started_unix_s: unix_now_s(),
            },
        )
    }

    /// This controller ends cleanly (a signal, the end of the run): its restart is asked for.
    pub fn controller_ended(&self) -> io::Result<()> {
        self.remove(CONTROLLER_RUNNING)
    }

    /// The controller's pairing, if one was written.
    pub fn pairing(&self) -> Result<Option<PairingRecord>, RuntimeFileError> {
        self.read(PAIRING)
    }

    /// Writes this controller's pairing (after its real-time ports hold the pair's services).
    pub fn write_pairing(&self, record: &PairingRecord) -> io::Result<()> {
        self.write(PAIRING, record)
    }

    /// The path of the pairing file (for a watcher's `stat`).
    pub fn pairing_path(&self) -> PathBuf {
        self.file(PAIRING)
    }

    /// The plant's latched fault, if one is kept.
    pub fn latched_fault(&self) -> Result<Option<LatchedFault>, RuntimeFileError> {
        self.read(PLANT_FAULT)
    }

    /// Keeps `fault` as the plant's latched fault.
    pub fn latch_fault(&self, fault: &LatchedFault) -> io::Result<()> {
        self.write(PLANT_FAULT, fault)
    }

    /// A reset cleared the plant's fault.
    pub fn clear_fault(&self) -> io::Result<()> {
        self.remove(PLANT_FAULT)
    }

    /// A supervised run (`rtdrive run`) starts a new life of the instance: the operator's word,
    /// the controller's marker and a latched fault of an earlier run go (the plant's bring-up
    /// still finds a drive that reports a fault). Returns the fault it removed, if any.
    pub fn start_new_life(&self) -> Result<Option<LatchedFault>, RuntimeFileError> {
        let fault = self.latched_fault().unwrap_or(None);
        for name in [OPERATOR, CONTROLLER_RUNNING, PLANT_FAULT] {
            self.remove(name).map_err(|source| RuntimeFileError::Io {
                path: self.file(name),
                source,
            })?;
        }
        Ok(fault)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(tag: &str) -> InstanceDir {
        let mut ipc = IpcConfig::for_instance(format!("rt-{tag}"));
        ipc.root_path = format!("/tmp/rtdrive-runtime-{tag}-{}/", std::process::id());
        let _ = std::fs::remove_dir_all(&ipc.root_path);
        InstanceDir::of(&ipc)
    }

    #[test]
    fn the_operators_word_survives_a_restart_and_a_supervised_run_starts_without_it() {
        let d = dir("word");
        assert_eq!(d.operator_word().unwrap(), None);
        let word = OperatorWord {
            state: WordState::Held,
            target: Some(WordTarget::Goal {
                x: 2.0,
                y: 3.0,
                theta: 0.0,
            }),
            scenario_digest: "00ff".into(),
            by: "setpoint 3".into(),
            written_unix_s: 1.0,
        };
        d.write_operator_word(&word).unwrap();
        assert_eq!(d.operator_word().unwrap(), Some(word));
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(d.path()).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o750);
        d.controller_started().unwrap();
        assert_eq!(
            d.previous_controller().unwrap().unwrap().pid,
            std::process::id()
        );
        d.controller_ended().unwrap();
        assert_eq!(d.previous_controller().unwrap(), None);
        d.latch_fault(&LatchedFault::new(FaultCause::BusLost, "gone", 7))
            .unwrap();
        let removed = d.start_new_life().unwrap().unwrap();
        assert_eq!(removed.fault_cause(), FaultCause::BusLost);
        assert_eq!(d.operator_word().unwrap(), None);
        assert_eq!(d.latched_fault().unwrap(), None);
        let _ = std::fs::remove_dir_all(d.path().parent().unwrap());
    }

    #[test]
    fn a_runtime_file_that_is_not_ours_is_an_error_naming_it() {
        let d = dir("bad");
        d.create().unwrap();
        std::fs::write(d.path().join("operator.json"), "{\"state\": \"flying\"}").unwrap();
        let e = d.operator_word().unwrap_err().to_string();
        assert!(e.contains("operator.json") && e.contains("flying"), "{e}");
        std::fs::write(
            d.path().join("plant.fault"),
            vec![b' '; MAX_FILE_BYTES as usize + 10],
        )
        .unwrap();
        let e = d.latched_fault().unwrap_err().to_string();
        assert!(
            e.contains("plant.fault") && e.contains("larger than"),
            "{e}"
        );
        std::fs::create_dir(d.path().join("controller.running")).unwrap();
        assert!(d.previous_controller().is_err());
        let _ = std::fs::remove_dir_all(d.path().parent().unwrap());
    }

    #[test]
    fn an_unknown_fault_name_is_still_a_fault() {
        let mut f = LatchedFault::new(FaultCause::BusLost, "", 1);
        f.cause = "gremlins".into();
        assert_eq!(f.fault_cause(), FaultCause::DriveFault);
        f.cause = "none".into();
        assert_eq!(f.fault_cause(), FaultCause::DriveFault);
    }
}
