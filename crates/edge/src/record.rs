//! What every daemon's MCAP recording carries about its run, and what it reports.

use crate::args::DaemonConfig;
use rtdrive_config::service::RecordCompression;
use rtdrive_record::{Compression, RecorderOptions, RecordingSummary, Retention, RunInfo};
use std::path::PathBuf;

/// Builds the run information every recording of `role` carries: the scenario and service
/// files as attachments (`scenario.toml`, `service.toml`) and the overrides as metadata.
pub fn run_info(role: &str, cfg: &DaemonConfig) -> RunInfo {
    let f = &cfg.files;
    let mut info = RunInfo::new(role)
        .attach_toml("scenario.toml", f.scenario_text.clone())
        .build_key("version", env!("CARGO_PKG_VERSION"));
    if let Some(text) = &f.service_text {
        info = info.attach_toml("service.toml", text.clone());
    }
    let setup = &cfg.scenario.setup;
    let run = [
        ("scenario_file", f.scenario_name.clone()),
        ("scenario_overrides", f.overrides.join("\n")),
        ("service_file", f.service_name.clone().unwrap_or_default()),
        ("service_overrides", f.service_overrides.join("\n")),
        ("scenario", setup.name.clone()),
        ("law", setup.law.as_str().to_string()),
        ("rate_hz", setup.rate_hz.to_string()),
        ("clock", cfg.service.plant.clock.as_str().to_string()),
        ("instance", cfg.service.ipc.instance.clone()),
        ("scenario_digest", format!("{:016x}", cfg.scenario.digest())),
    ];
    for (k, v) in run {
        info.run.insert(k.to_string(), v);
    }
    info
}

/// The recorder options of the service's `[record]` section for `role`'s recording at `path`:
/// its size cap, and with `max_total_bytes` the retention of its family — `<role>-*.mcap` when
/// the daemon records into a directory, `<stem>-*.mcap` when into a file.
pub fn options(cfg: &DaemonConfig, role: &str, path: &std::path::Path) -> RecorderOptions {
    let r = &cfg.service.record;
    let family = if cfg.records_into_dir() {
        role.to_string()
    } else {
        path.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| role.to_string())
    };
    RecorderOptions {
        compression: match r.compression {
            RecordCompression::Zstd => Compression::Zstd,
            RecordCompression::Lz4 => Compression::Lz4,
            RecordCompression::None => Compression::None,
        },
        max_file_bytes: (r.max_bytes > 0).then_some(r.max_bytes),
        retention: (r.max_total_bytes > 0).then_some(Retention {
            max_total_bytes: r.max_total_bytes,
            family,
        }),
        sync_on_flush: r.sync_on_flush,
        // One file per start in a directory: never one over another's.
        create_new: cfg.records_into_dir(),
        ..Default::default()
    }
}

/// What the recording did, for the report (`recording` in `controller.json` / `plant.json`).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct RecordingReport {
    /// The files written and still on disk.
    pub files: Vec<PathBuf>,
    /// Recordings deleted to stay under `[record] max_total_bytes`, oldest first.
    #[serde(default)]
    pub pruned: Vec<PathBuf>,
    /// Messages per topic, over all files.
    pub messages: std::collections::BTreeMap<String, u64>,
    pub bytes: u64,
    /// Per-cycle (controller) or per-tick (plant) logs the RT thread could not hand off (ring
    /// full): missing from the file, and counted here.
    pub dropped_cycle_logs: u64,
    /// The first write error; recording stopped there (the loop went on).
    pub error: Option<String>,
    /// CPU time (user + system) of the recording thread over the run, s: what recording costs.
    #[serde(default)]
    pub thread_cpu_s: Option<f64>,
    /// `[record] sync_on_flush`: the syncs made (one per second of log time) and the time the
    /// recording thread waited in them, s.
    #[serde(default)]
    pub flush_syncs: u64,
    #[serde(default)]
    pub flush_sync_s: f64,
}

impl RecordingReport {
    /// Copies the files, counts and size of a finished recording.
    pub fn fill(&mut self, summary: &RecordingSummary) {
        self.files = summary
            .files
            .iter()
            .map(|f| f.path.clone())
            .filter(|p| !summary.pruned.contains(p))
            .collect();
        self.pruned = summary.pruned.clone();
        self.messages = summary
            .counts
            .iter()
            .map(|(k, v)| (k.to_string(), *v))
            .collect();
        self.bytes = summary.total_bytes();
        self.flush_syncs = summary.flush_syncs;
        self.flush_sync_s = summary.flush_sync_s;
    }
}

/// Logs, through `log`, the old recordings the retention of `rec` deleted since the last call
/// (call it after creating the recorder and after each write: rotations happen inside writes).
pub fn log_pruned(
    rec: &mut rtdrive_record::Recorder,
    mut log: impl FnMut(std::fmt::Arguments<'_>),
) {
    for p in rec.newly_pruned() {
        log(format_args!(
            "recording: deleted {} (record.max_total_bytes)",
            p.display()
        ));
    }
}

/// What a daemon's recording writes: the loop's per-cycle logs (from their wait-free ring) and
/// the events and statuses the daemon's main thread forwards.
pub trait RecordingSink: Send + 'static {
    /// The loop's per-cycle (per-tick) log.
    type Log: Copy + Send + 'static;
    /// An event of the loop.
    type Event: Send + 'static;
    /// A status the daemon published.
    type Status: Send + 'static;
    /// Writes one log.
    fn log(&mut self, log: &Self::Log);
    /// Writes an event the main thread took at `now_ns`.
    fn event(&mut self, event: &Self::Event, now_ns: u64);
    /// Writes a published status.
    fn status(&mut self, status: &Self::Status);
    /// Writes the open chunk out if it is older than the flush interval.
    fn flush_due(&mut self, now_ns: u64);
    /// Finishes the file; `dropped_logs`: logs the loop could not hand off.
    fn finish(self, dropped_logs: u64) -> RecordingReport;
    /// Why the recording stopped, once it has (a write failed: a full disk, an I/O error).
    fn failure(&self) -> Option<String> {
        None
    }
}

/// What a daemon's main thread forwards to its recording thread.
#[derive(Debug, Clone, Copy)]
pub enum Forwarded<E, S> {
    /// An event of the loop and when the main thread took it, ns.
    Event(E, u64),
    /// A status the daemon published.
    Status(S),
}

/// How often the recording thread drains the log ring when nothing is forwarded.
const RECORDING_POLL: std::time::Duration = std::time::Duration::from_millis(10);

/// A daemon's recorder on a thread of its own.
///
/// Why a thread of its own rather than the daemon's main thread: writing and compressing the
/// file is the costliest non-real-time work (a few % of a core at 10 kHz), and a slow or full
/// disk can block a `write` for a long time. On its own thread it delays neither the status,
/// the histograms nor the systemd watchdog the main thread keeps, and its CPU time is measured
/// alone ([`RecordingReport::thread_cpu_s`]).
///
/// Order: the thread takes the forwarded messages, then drains the log ring, then writes the
/// messages. A message about a cycle (an event the loop pushed after that cycle's log) is
/// therefore always written after that cycle's log.
pub struct RecordingThread<S: RecordingSink> {
    forward: Option<std::sync::mpsc::Sender<Forwarded<S::Event, S::Status>>>,
    thread: std::thread::JoinHandle<RecordingReport>,
    /// Why the recording stopped, as soon as the thread saw it (for the status and the log).
    failure: std::sync::Arc<std::sync::Mutex<Option<String>>>,
}

impl<S: RecordingSink> RecordingThread<S> {
    /// Starts the thread `name`, which records the logs of `logs` into `sink`.
    pub fn spawn(
        name: &str,
        mut sink: S,
        mut logs: rtdrive_rt::handoff::Consumer<S::Log>,
    ) -> std::io::Result<Self> {
        let (forward, forwarded) = std::sync::mpsc::channel::<Forwarded<S::Event, S::Status>>();
        let failure = std::sync::Arc::new(std::sync::Mutex::new(None));
        let seen = std::sync::Arc::clone(&failure);
        let thread = std::thread::Builder::new()
            .name(name.to_string())
            .spawn(move || {
                use std::sync::mpsc::RecvTimeoutError;
                let mut pending = Vec::new();
                loop {
                    let mut open = match forwarded.recv_timeout(RECORDING_POLL) {
                        Ok(m) => {
                            pending.push(m);
                            true
                        }
                        Err(RecvTimeoutError::Timeout) => true,
                        Err(RecvTimeoutError::Disconnected) => false,
                    };
                    while open {
                        match forwarded.try_recv() {
                            Ok(m) => pending.push(m),
                            Err(std::sync::mpsc::TryRecvError::Empty) => break,
                            Err(std::sync::mpsc::TryRecvError::Disconnected) => open = false,
                        }
                    }
                    logs.drain(|l| sink.log(&l));
                    for m in pending.drain(..) {
                        match m {
                            Forwarded::Event(e, now_ns) => sink.event(&e, now_ns),
                            Forwarded::Status(s) => sink.status(&s),
                        }
                    }
                    sink.flush_due(rtdrive_rt::monotonic_now_ns());
                    if let Some(e) = sink.failure() {
                        let mut f = seen.lock().unwrap_or_else(|p| p.into_inner());
                        f.get_or_insert(e);
                    }
                    if !open {
                        break;
                    }
                }
                let mut report = sink.finish(logs.dropped());
                report.thread_cpu_s = rtdrive_rt::thread_cpu_s();
                report
            })?;
        Ok(RecordingThread {
            forward: Some(forward),
            thread,
            failure,
        })
    }

    /// Why the recording stopped, once it has (the loop goes on without it).
    pub fn failure(&self) -> Option<String> {
        self.failure
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Hands `message` to the recorder (never blocks).
    pub fn forward(&self, message: Forwarded<S::Event, S::Status>) {
        if let Some(f) = &self.forward {
            // A thread that ended early reports why at finish.
            let _ = f.send(message);
        }
    }

    /// Lets the thread write what is left, finish the file and end; its report.
    pub fn finish(mut self) -> RecordingReport {
        self.forward = None;
        self.thread.join().unwrap_or_else(|_| RecordingReport {
            error: Some("the recording thread panicked".into()),
            ..Default::default()
        })
    }
}

/// A failed output (the recording, `run.csv`) said loudly and again: when it fails and then every
/// [`OutputAlarm::REPEAT`] while the daemon runs on, so that a journal read later still shows
/// it; the loop itself never stops for an output.
#[derive(Debug, Default)]
pub struct OutputAlarm {
    since: Option<std::time::Instant>,
    last: Option<std::time::Instant>,
}

impl OutputAlarm {
    /// How often a failed output is said again.
    pub const REPEAT: std::time::Duration = std::time::Duration::from_secs(30);

    /// Looks at `failure` (`what`: the output's name); logs through `log` when due. Returns
    /// whether an output has failed.
    pub fn check(
        &mut self,
        what: &str,
        failure: Option<&str>,
        mut log: impl FnMut(std::fmt::Arguments<'_>),
    ) -> bool {
        let Some(e) = failure else {
            return self.since.is_some();
        };
        let now = std::time::Instant::now();
        let since = *self.since.get_or_insert(now);
        if self
            .last
            .is_none_or(|t| now.duration_since(t) >= Self::REPEAT)
        {
            self.last = Some(now);
            log(format_args!(
                "error: {what} stopped {:.0} s ago and is incomplete: {e}; the loop runs on \
                 (the exit code will be 5)",
                now.duration_since(since).as_secs_f64()
            ));
        }
        true
    }
}

#[cfg(test)]
mod alarm_tests {
    use super::*;

    #[test]
    fn a_failed_output_is_said_at_once_and_not_again_before_its_repeat() {
        let mut alarm = OutputAlarm::default();
        let mut lines = Vec::new();
        assert!(!alarm.check("the recording", None, |a| lines.push(a.to_string())));
        assert!(
            alarm.check("the recording", Some("No space left on device"), |a| lines
                .push(a.to_string()))
        );
        assert!(
            alarm.check("the recording", Some("No space left on device"), |a| lines
                .push(a.to_string()))
        );
        assert_eq!(lines.len(), 1, "{lines:?}");
        assert!(lines[0].contains("No space left") && lines[0].contains("exit code will be 5"));
        // Once failed, always reported as failed.
        assert!(alarm.check("the recording", None, |_| {}));
    }
}

/// The `rtdrive.run` metadata keys of how a controller started (its [`Start`]), so that a replay
/// starts the cycle the same way.
///
/// [`Start`]: rtdrive_loop::controller::Start
pub fn start_metadata(start: &rtdrive_loop::controller::Start) -> Vec<(String, String)> {
    let target = start
        .target
        .map(|t| {
            serde_json::to_string(&crate::runtime::WordTarget::of_cycle(t)).unwrap_or_default()
        })
        .unwrap_or_default();
    vec![
        ("start_state".into(), start.state.as_str().into()),
        ("start_reason".into(), start.reason.as_str().into()),
        ("start_target".into(), target),
        (
            "setpoints_from_ns".into(),
            start.setpoints_from_ns.to_string(),
        ),
    ]
}

/// The [`Start`] a recording's `rtdrive.run` metadata (`run`) says, if it says one (recordings
/// made before the operating states started active on the scenario's target: `None`).
///
/// [`Start`]: rtdrive_loop::controller::Start
pub fn start_of_metadata(
    run: &std::collections::BTreeMap<String, String>,
) -> Result<Option<rtdrive_loop::controller::Start>, String> {
    use rtdrive_ipc::{OperatingState, StateReason};
    let Some(state) = run.get("start_state") else {
        return Ok(None);
    };
    let state = match state.as_str() {
        "held" => OperatingState::Held,
        "active" => OperatingState::Active,
        other => return Err(format!("start_state {other:?} is not held or active")),
    };
    let reason = run
        .get("start_reason")
        .and_then(|r| {
            (0..=7)
                .filter_map(|v| StateReason::try_from(v).ok())
                .find(|s| s.as_str() == r)
        })
        .unwrap_or(StateReason::Start);
    let target = match run.get("start_target").map(String::as_str) {
        None | Some("") => None,
        Some(text) => Some(
            serde_json::from_str::<crate::runtime::WordTarget>(text)
                .map_err(|e| format!("start_target: {e}"))?
                .to_cycle(),
        ),
    };
    let setpoints_from_ns = match run.get("setpoints_from_ns") {
        None => 0,
        Some(v) => v
            .parse()
            .map_err(|e| format!("setpoints_from_ns {v:?}: {e}"))?,
    };
    Ok(Some(rtdrive_loop::controller::Start {
        state,
        reason,
        target,
        setpoints_from_ns,
    }))
}

#[cfg(test)]
mod start_tests {
    use super::*;
    use rtdrive_ipc::{OperatingState, StateReason};
    use rtdrive_loop::controller::{Start, Target};

    #[test]
    fn a_start_survives_the_recordings_metadata() {
        let start = Start {
            state: OperatingState::Held,
            reason: StateReason::UnrequestedRestart,
            target: Some(Target::Goal {
                x: 1.5,
                y: -0.25,
                theta: 3.0,
            }),
            setpoints_from_ns: 123_456_789,
        };
        let run = start_metadata(&start).into_iter().collect();
        assert_eq!(start_of_metadata(&run), Ok(Some(start)));
        assert_eq!(start_of_metadata(&Default::default()), Ok(None));
    }
}
