//! The files a run leaves in `--out DIR`: `plant.json` and one `.hgrm` + `.hist` pair per
//! measure, written so that a reader never sees half a file.
//!
//! # Overview
//!
//! * [`PlantReport`] is the JSON report of `docs/runtime.md` ("Reports"): `role`, `pid`,
//!   `instance`, `clock`, `rate_hz`, `period_ns`, `rt` (the `RtReport`), `cpu`, `histograms`
//!   (`{measure: HistogramSummary}` in ns), `counters`, `final` and `diverged_at`, plus `end`
//!   (why the run ended), `error`, `backend`, `scenario` and `warnings`.
//! * [`write_outputs`] writes `plant.json` first — the small report is what must get out when
//!   the disk is nearly full — then `plant-<measure>.hgrm` (HdrHistogram percentile
//!   distribution, µs), `plant-<measure>.hist` (cyclictest-style 1 µs buckets) and `.hdr` with
//!   `rtdrive_rt`'s writers. Readers take the files once the daemon has exited.
//! * [`CpuReport`]: where the loop ran and what it cost (`getrusage`), for interpreting latencies.
//!
//! # Why write-then-rename
//!
//! Scripts and dashboards may read `DIR` while a run is ending. Each file is written to a
//! temporary name in the same directory and renamed into place; `rename(2)` within a file system
//! is atomic, so a reader sees either no file or a whole one.

use std::collections::BTreeMap;
use std::io;
use std::path::{Path, PathBuf};

use rtdrive_rt::cycle::HgrmOptions;
use rtdrive_rt::{HistogramSummary, RtReport};
use serde::Serialize;

use crate::monitor::Monitor;
use rtdrive_loop::plant::Counters;

/// Resource usage from `getrusage`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Usage {
    /// User CPU time, s.
    pub user_s: f64,
    /// System CPU time, s.
    pub system_s: f64,
    /// Voluntary context switches (blocking waits).
    pub voluntary_switches: u64,
    /// Involuntary context switches (preemptions).
    pub involuntary_switches: u64,
    /// Minor page faults.
    pub minor_faults: u64,
    /// Major page faults.
    pub major_faults: u64,
    /// Peak resident set, KiB (process only; the kernel reports the process's for a thread).
    pub max_rss_kib: u64,
}

impl Usage {
    /// `getrusage(who)`: `RUSAGE_SELF` (process) or `RUSAGE_THREAD` (calling thread).
    pub fn of(who: libc::c_int) -> Option<Usage> {
        // SAFETY: rusage is plain data and `ru` a valid out-pointer.
        let ru = unsafe {
            let mut ru: libc::rusage = std::mem::zeroed();
            if libc::getrusage(who, &mut ru) != 0 {
                return None;
            }
            ru
        };
        let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
        Some(Usage {
            user_s: secs(ru.ru_utime),
            system_s: secs(ru.ru_stime),
            voluntary_switches: ru.ru_nvcsw as u64,
            involuntary_switches: ru.ru_nivcsw as u64,
            minor_faults: ru.ru_minflt as u64,
            major_faults: ru.ru_majflt as u64,
            max_rss_kib: ru.ru_maxrss as u64,
        })
    }

    /// The calling thread's usage.
    pub fn thread() -> Option<Usage> {
        Self::of(libc::RUSAGE_THREAD)
    }

    /// The process's usage.
    pub fn process() -> Option<Usage> {
        Self::of(libc::RUSAGE_SELF)
    }
}

/// The CPU the calling thread runs on now.
pub fn current_cpu() -> Option<usize> {
    // SAFETY: no arguments; returns -1 on error.
    let c = unsafe { libc::sched_getcpu() };
    usize::try_from(c).ok()
}

/// Where the loop ran and what it cost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct CpuReport {
    /// CPU the loop thread was on at its end.
    pub loop_cpu: Option<usize>,
    /// The loop thread's usage over its life.
    pub loop_thread: Option<Usage>,
    /// Wall time of the loop (tick 0 to its end), s.
    pub loop_wall_s: Option<f64>,
    /// Loop thread CPU time / loop wall time.
    pub loop_utilization: Option<f64>,
    /// The whole process at exit.
    pub process: Option<Usage>,
}

/// The simulated robot's state at the end.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct FinalState {
    /// Position x.
    pub x: f64,
    /// Position y.
    pub y: f64,
    /// Heading (continuous).
    pub theta: f64,
    /// Forward speed.
    pub v: f64,
    /// Yaw rate.
    pub omega: f64,
    /// Simulated time, s.
    pub t: f64,
}

/// The report's counters: the loop's plus what the non-RT side saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
pub struct ReportCounters {
    /// The loop's counters.
    #[serde(flatten)]
    pub loop_counters: Counters,
    /// Gaps in the command `seq` (queue overflow, or commands sent before the plant subscribed).
    pub command_seq_gaps: u64,
    /// Cycle records lost because the ring to the non-RT thread was full.
    pub dropped_records: u64,
    /// Events lost because the ring to the non-RT thread was full.
    pub dropped_events: u64,
}

/// Allocations of the loop thread during its loop (same field as the controller's report).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
pub struct LoopAllocations {
    /// Served by the loop thread's pool (iceoryx2's bookkeeping inside each publish).
    pub pool: u64,
    /// Calls into the system allocator: 0 in steady state.
    pub system: u64,
    /// Of those, small allocations that found the pool empty.
    pub pool_exhausted: u64,
}

/// `DIR/plant.json`.
#[derive(Debug, Serialize)]
pub struct PlantReport<'a> {
    /// Always `"plant"`.
    pub role: &'static str,
    /// Process id.
    pub pid: u32,
    /// The instance.
    pub instance: String,
    /// `realtime` or `lockstep`.
    pub clock: &'static str,
    /// The scenario's rate.
    pub rate_hz: f64,
    /// `round(1e9 / rate_hz)`.
    pub period_ns: u64,
    /// The scenario's name.
    pub scenario: String,
    /// The backend's name.
    pub backend: &'static str,
    /// `[plant] require_realtime`.
    pub require_realtime: bool,
    /// The RT setup, step by step (absent if the loop thread never reported).
    pub rt: Option<&'a RtReport>,
    /// CPU placement and usage.
    pub cpu: CpuReport,
    /// `{measure: summary}` in ns.
    pub histograms: BTreeMap<&'static str, HistogramSummary>,
    /// Counters.
    pub counters: ReportCounters,
    /// The final state.
    #[serde(rename = "final")]
    pub final_state: FinalState,
    /// Simulated time of divergence.
    pub diverged_at: Option<f64>,
    /// `completed`, `diverged`, `signal`, `failed` or `realtime_not_met`.
    pub end: &'static str,
    /// Planned `CLOCK_MONOTONIC` time of tick 0.
    pub first_tick_ns: Option<u64>,
    /// The loop thread's allocations during the loop (pool vs system allocator).
    pub rt_loop_allocations: LoopAllocations,
    /// The runtime failure, if any.
    pub error: Option<String>,
    /// The fault that error latched (`servo_hardware_error`, `bus_lost`, …): the daemon exits 4
    /// and a restarted plant keeps the drives off until `rtdrive reset`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fault: Option<&'static str>,
    /// Scenario warnings.
    pub warnings: &'a [String],
    /// The MCAP recording, when one was made.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording: Option<&'a rtdrive_edge::record::RecordingReport>,
    /// The last controlled stop (the end of the run's, usually): why, from what speed, the
    /// profile's and the rolled distance, whether the robot came to rest and its torque went
    /// off (docs/runtime.md, "Controlled stops").
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stop: Option<rtdrive_loop::plant::StopRecord>,
    /// The robot as the backend measured it last, after the end's controlled stop (`final` is
    /// the run's last published state, before it): where it stood when torque went off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub settled: Option<FinalState>,
    /// A bridge's external pose: what came, what was dropped or refused and why
    /// (`rtdrive_dynamixel::pose`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pose: Option<rtdrive_dynamixel::pose::PoseCounts>,
}

use rtdrive_edge::files::write_bytes_atomically as write_atomic;

/// A file of the output directory could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {source}", path.display())]
pub struct OutputError {
    /// The file.
    pub path: PathBuf,
    /// Why.
    #[source]
    pub source: io::Error,
}

/// Writes `plant.json` and then the histogram files into `dir` (created if missing). Returns
/// the files written.
pub fn write_outputs(
    dir: &Path,
    report: &PlantReport<'_>,
    monitor: &Monitor,
) -> Result<Vec<PathBuf>, OutputError> {
    let err = |path: &Path| {
        let path = path.to_path_buf();
        move |source| OutputError { path, source }
    };
    std::fs::create_dir_all(dir).map_err(err(dir))?;
    let mut written = Vec::new();
    // The small report first: with little room left it is what must get out.
    let path = dir.join("plant.json");
    let mut json = serde_json::to_vec_pretty(report).map_err(|e| OutputError {
        path: path.clone(),
        source: io::Error::other(e),
    })?;
    json.push(b'\n');
    write_atomic(&path, &json).map_err(err(&path))?;
    written.push(path);
    for (name, measure) in monitor.reported_measures() {
        let h = monitor.measure(measure);
        let path = dir.join(format!("plant-{name}.hgrm"));
        let mut buf = Vec::new();
        h.write_hgrm(&mut buf, &HgrmOptions::default())
            .map_err(|e| OutputError {
                path: path.clone(),
                source: io::Error::other(e.to_string()),
            })?;
        write_atomic(&path, &buf).map_err(err(&path))?;
        written.push(path);

        let path = dir.join(format!("plant-{name}.hist"));
        let mut buf = Vec::new();
        h.write_cyclictest(&mut buf).map_err(err(&path))?;
        write_atomic(&path, &buf).map_err(err(&path))?;
        written.push(path);

        // The raw histogram (HdrHistogram V2), for exact merging across runs.
        let path = dir.join(format!("plant-{name}.hdr"));
        let mut buf = Vec::new();
        h.write_hdr(&mut buf).map_err(err(&path))?;
        write_atomic(&path, &buf).map_err(err(&path))?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("rtdrive-plant-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("x.json");
        write_atomic(&p, b"{}").unwrap();
        write_atomic(&p, b"{\"a\":1}").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"{\"a\":1}");
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn usage_is_available() {
        let u = Usage::thread().unwrap();
        assert!(u.user_s >= 0.0);
        assert!(current_cpu().is_some());
    }
}
