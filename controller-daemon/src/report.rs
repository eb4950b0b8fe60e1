//! `controller.json`: what the controller measured and what the scenario produced.
//!
//! The client reads this file (with the plant's) to print the deadline report and the same JSON
//! summary as `rtdrive sim`; its fields are listed in `docs/runtime.md`.

use rtdrive_config::service::LoopTiming;
use rtdrive_control::sim::Peaks;
use rtdrive_control::Estimates;
use rtdrive_loop::controller::CounterSnapshot;
use rtdrive_rt::cycle::CycleCounters;
use rtdrive_rt::HistogramSummary;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The scenario outcome as the controller saw it (the plant has the final pose).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Outcome {
    /// Law steps recorded (rows).
    pub steps: u64,
    /// Per-period peaks, as `rtdrive sim` computes them.
    pub peaks: Peaks,
    pub estimates: Estimates,
    /// `[t, "approach->track"]`.
    pub switches: Vec<(f64, String)>,
    pub saturated_steps: u64,
    pub last_sim_time_s: Option<f64>,
    /// The reference (x_r, y_r, θ_r) the tracking law followed at its last step: the final
    /// error of a run driven by velocity commands is measured against it (their reference
    /// exists only in the controller), as `rtdrive sim` does.
    #[serde(default)]
    pub last_reference: Option<[f64; 3]>,
    /// Whether velocity commands drove the reference at the last step.
    #[serde(default)]
    pub last_reference_from_commands: bool,
}

/// The whole report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ControllerReport {
    pub role: String,
    pub pid: u32,
    pub instance: String,
    pub scenario: String,
    pub law: String,
    pub variant: String,
    pub clock: String,
    pub rate_hz: f64,
    pub timing: LoopTimingJson,
    pub cpu: Option<usize>,
    /// The real-time setup, step by step (`rtdrive_rt::RtReport`).
    pub rt: serde_json::Value,
    pub rt_all_applied: bool,
    pub counters: CounterSnapshot,
    /// Counters derived from the cycle records (misses, stale, invalid, skipped, dropped).
    pub records: CycleCounters,
    /// Rows (CSV, outcome) and events (log, recording) the RT thread could not hand off (ring
    /// full, `controller.handoff_capacity`): lost, and counted here.
    #[serde(default)]
    pub dropped_rows: u64,
    #[serde(default)]
    pub dropped_events: u64,
    /// `wake_lateness`, `compute`, `state_age`, `cycle_end`, in ns.
    pub histograms: BTreeMap<String, HistogramSummary>,
    pub outcome: Outcome,
    pub csv_error: Option<String>,
    /// Rows of `run.csv` not written because it reached `record.csv_max_bytes`.
    #[serde(default)]
    pub csv_rows_over_cap: u64,
    /// Why the loop ended: `end_of_run`, `signal`, or an error.
    pub ended_by: String,
    /// Allocations of the RT thread during the loop (pool-served vs system allocator).
    pub rt_loop_allocations: crate::run::LoopAllocations,
    /// CPU time (user + system, s) of the main (non-RT) thread — histograms, status, CSV —
    /// over the whole run. The MCAP recording's thread is `recording.thread_cpu_s`.
    #[serde(default)]
    pub main_thread_cpu_s: Option<f64>,
    /// The MCAP recording, when one was made.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<rtdrive_edge::record::RecordingReport>,
    /// The calibration written to `estimates.toml` (`None`: the law estimates nothing, or no
    /// `--out`): the table, the estimates left out with the reason, the file or why not.
    #[serde(default)]
    pub calibration: Option<rtdrive_config::calibration::CalibrationReport>,
    /// The operating states of the run: how it started, every change, how it ended.
    #[serde(default)]
    pub operating: OperatingReport,
    /// What the setpoint thread received and handed over (floods included) and republished.
    #[serde(default)]
    pub setpoint_thread: crate::setpoints::SetpointThreadCounters,
}

/// `operating` in `controller.json`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct OperatingReport {
    /// The state the controller started in (`held`, `active`) and why (`start`,
    /// `operator_word`, `unrequested_restart`, …).
    pub start: String,
    pub start_reason: String,
    /// The state at the end, its latched fault (`none`) and why.
    pub end: String,
    pub end_cause: String,
    pub end_reason: String,
    /// Changes of state (the first [`MAX`](crate::recorder) of them), and how many in all.
    pub transitions: Vec<TransitionJson>,
    pub transitions_total: u64,
}

/// One change of operating state.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TransitionJson {
    pub cycle: u64,
    pub sim_time_s: f64,
    pub from: String,
    pub to: String,
    pub reason: String,
    pub cause: String,
}

/// [`LoopTiming`] as JSON.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LoopTimingJson {
    /// `on_state` or `offset` (realtime clock; lockstep ignores it).
    #[serde(default)]
    pub release: String,
    pub period_ns: u64,
    pub release_offset_ns: u64,
    pub max_state_age_ns: u64,
    pub deadline_ns: u64,
    /// `on_state`: the state poll window, from this long before each expected tick …
    #[serde(default)]
    pub state_poll_lead_ns: u64,
    /// … to this long after it (0: no window).
    #[serde(default)]
    pub state_poll_ns: u64,
}

impl LoopTimingJson {
    /// The timing of a run released by `release`.
    pub fn new(t: LoopTiming, release: rtdrive_config::service::ReleaseMode) -> Self {
        LoopTimingJson {
            release: release.as_str().into(),
            period_ns: t.period_ns,
            release_offset_ns: t.release_offset_ns,
            max_state_age_ns: t.max_state_age_ns,
            deadline_ns: t.deadline_ns,
            state_poll_lead_ns: t.state_poll_lead_ns,
            state_poll_ns: t.state_poll_ns,
        }
    }
}
