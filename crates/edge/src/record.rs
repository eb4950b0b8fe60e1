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
}

impl<S: RecordingSink> RecordingThread<S> {
    /// Starts the thread `name`, which records the logs of `logs` into `sink`.
    pub fn spawn(
        name: &str,
        mut sink: S,
        mut logs: rtdrive_rt::handoff::Consumer<S::Log>,
    ) -> std::io::Result<Self> {
        let (forward, forwarded) = std::sync::mpsc::channel::<Forwarded<S::Event, S::Status>>();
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
        })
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
