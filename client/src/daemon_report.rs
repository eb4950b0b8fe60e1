//! The daemons' report files (`controller.json`, `plant.json`) as the client reads them, and the
//! sim-shaped [`RunSummary`] rebuilt from the two.
//!
//! The files are the contract of `docs/runtime.md` ("Reports"), not the daemons' Rust types: the
//! client declares only the fields it uses, every one with a default, so a daemon that adds a
//! field (or a plant backend that leaves one out) does not break the report. The controller has
//! the scenario outcome (law steps, peaks, estimates, switches); the plant has the final state and
//! whether the run diverged; [`run_summary`] puts them together so the rest of the client can
//! reuse the report code of `rtdrive sim` unchanged.

use rtdrive_control::controller::Law;
use rtdrive_control::scenario::Setup;
use rtdrive_control::sim::{Peaks, RunSummary};
use rtdrive_control::tracking::{Switch, TrackingMode};
use rtdrive_control::{Estimates, PlantState};
use rtdrive_rt::HistogramSummary;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// One step of a daemon's real-time setup (`rtdrive_rt::RtStep` as JSON).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct RtStepJson {
    pub name: String,
    pub outcome: RtOutcomeJson,
}

/// `{"status": "applied" | "failed" | "skipped", "detail": "..."}`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct RtOutcomeJson {
    pub status: String,
    #[serde(default)]
    pub detail: Option<String>,
}

/// A daemon's `rt` object (`rtdrive_rt::RtReport` as JSON).
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct RtJson {
    pub steps: Vec<RtStepJson>,
    /// What was verifiably in force afterwards (policy, priority, affinity, ...).
    pub in_force: Option<serde_json::Value>,
    pub in_force_error: Option<String>,
}

impl RtJson {
    /// The CPUs the RT thread may run on, as queried after the setup.
    pub fn affinity(&self) -> Option<Vec<u64>> {
        let a = self.in_force.as_ref()?.get("affinity")?.as_array()?;
        a.iter().map(|v| v.as_u64()).collect()
    }

    /// `SCHED_FIFO priority 80` style, from what is in force.
    pub fn policy(&self) -> Option<String> {
        let f = self.in_force.as_ref()?;
        let policy = f.get("policy")?;
        let policy = policy
            .as_str()
            .map(str::to_string)
            .unwrap_or_else(|| policy.to_string());
        let priority = f.get("priority").and_then(|p| p.as_i64()).unwrap_or(0);
        Some(format!("{policy} priority {priority}"))
    }
}

/// The controller's loop counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(default)]
pub struct ControllerCounters {
    pub cycles: u64,
    pub steps: u64,
    pub misses: u64,
    pub stale: u64,
    pub invalid: u64,
    pub no_new_sample: u64,
    pub waiting_for_plant: u64,
    pub saturated: u64,
    pub publish_errors: u64,
    pub receive_errors: u64,
    pub setpoints: u64,
    pub commands: u64,
    /// State poll windows entered, those that took the state, and the time spent in them (ns).
    pub state_polls: u64,
    pub state_poll_hits: u64,
    pub state_poll_ns: u64,
}

/// Counters derived from the cycle records (`rtdrive_rt::cycle::CycleCounters`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(default)]
pub struct RecordCounters {
    pub cycles: u64,
    pub deadline_misses: u64,
    pub stale_inputs: u64,
    pub invalid_inputs: u64,
    pub skipped_periods: u64,
    pub dropped_records: u64,
    pub saturated_values: u64,
}

/// The controller's loop timing.
#[derive(Debug, Clone, PartialEq, Eq, Default, Deserialize)]
#[serde(default)]
pub struct TimingJson {
    /// `on_state` or `offset` (empty in reports of builds before release modes).
    pub release: String,
    pub period_ns: u64,
    pub release_offset_ns: u64,
    pub max_state_age_ns: u64,
    pub deadline_ns: u64,
    /// `on_state`: the state poll window, from this long before each expected tick …
    pub state_poll_lead_ns: u64,
    /// … to this long after it (0: no window).
    pub state_poll_ns: u64,
}

/// The scenario outcome as the controller saw it.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct OutcomeJson {
    pub steps: u64,
    pub peaks: Peaks,
    pub estimates: Estimates,
    pub switches: Vec<(f64, String)>,
    pub saturated_steps: u64,
    pub last_sim_time_s: Option<f64>,
    /// The reference (x_r, y_r, θ_r) of the tracking law's last step.
    pub last_reference: Option<[f64; 3]>,
    /// Whether velocity commands drove that reference.
    pub last_reference_from_commands: bool,
}

/// `controller.json`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct ControllerReport {
    pub pid: u32,
    pub instance: String,
    pub scenario: String,
    pub law: String,
    pub variant: String,
    pub clock: String,
    pub rate_hz: f64,
    pub timing: TimingJson,
    pub cpu: Option<usize>,
    pub rt: Option<RtJson>,
    pub rt_all_applied: bool,
    pub counters: ControllerCounters,
    pub records: RecordCounters,
    /// `wake_lateness`, `compute`, `state_age`, `cycle_end`, in ns.
    pub histograms: BTreeMap<String, HistogramSummary>,
    pub outcome: OutcomeJson,
    pub csv_error: Option<String>,
    pub ended_by: String,
    /// The final estimates as written to `estimates.toml` (adaptive laws).
    pub calibration: Option<rtdrive_config::calibration::CalibrationReport>,
    /// The operating states of the run (`docs/runtime.md`, "Operating states").
    pub operating: OperatingJson,
}

/// `operating` in `controller.json`: how the run started and ended.
#[derive(Debug, Clone, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(default)]
pub struct OperatingJson {
    pub start: String,
    pub start_reason: String,
    pub end: String,
    pub end_cause: String,
    pub end_reason: String,
    pub transitions_total: u64,
}

/// The plant's counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(default)]
pub struct PlantCounters {
    /// States published (tick 0 and the final END_OF_RUN sample included).
    pub ticks: u64,
    /// Periods the plant advanced.
    pub periods: u64,
    /// Ticks the real-time grid skipped after a stall (their periods still advanced).
    pub skipped_ticks: u64,
    pub commands: u64,
    pub late_commands: u64,
    pub missing_commands: u64,
    pub watchdog_trips: u64,
    pub watchdog_periods_zeroed: u64,
    /// States whose pose came from `rtdrive/<instance>/pose` (a hardware bridge).
    pub external_pose_states: u64,
    /// Command poll windows entered, those that took the command, and the time spent (ns).
    pub command_polls: u64,
    pub command_poll_hits: u64,
    pub command_poll_ns: u64,
}

/// The plant's final state.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct FinalJson {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub omega: f64,
    pub t: f64,
}

/// `plant.json`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(default)]
pub struct PlantReport {
    pub pid: u32,
    pub instance: String,
    /// The scenario name, if the plant reports it.
    pub scenario: Option<String>,
    pub clock: String,
    pub rate_hz: f64,
    pub period_ns: u64,
    /// The core: a number, or an object whose `loop_cpu` is the CPU the loop ran on.
    pub cpu: serde_json::Value,
    pub rt: Option<RtJson>,
    pub counters: PlantCounters,
    /// `wake_lateness`, `e2e`, in ns.
    pub histograms: BTreeMap<String, HistogramSummary>,
    #[serde(rename = "final")]
    pub final_state: Option<FinalJson>,
    pub diverged_at: Option<f64>,
    /// Why the run ended (`completed`, `diverged`, `signal`, ...).
    #[serde(alias = "end")]
    pub ended_by: Option<String>,
    pub error: Option<String>,
}

impl PlantReport {
    /// The CPU the plant's loop ran on, as far as the report tells.
    pub fn core(&self) -> Option<usize> {
        let v = match &self.cpu {
            serde_json::Value::Object(o) => o.get("loop_cpu")?,
            other => other,
        };
        v.as_u64().and_then(|c| usize::try_from(c).ok())
    }
}

/// Reads and parses one report file.
pub fn read<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// `"approach->track"` back into a [`Switch`] (the controller reports labels).
fn parse_switch(label: &str) -> Option<Switch> {
    let mode = |s: &str| match s {
        "approach" => Some(TrackingMode::Approach),
        "track" => Some(TrackingMode::Track),
        _ => None,
    };
    let (from, to) = label.split_once("->")?;
    Some(Switch {
        from: mode(from)?,
        to: mode(to)?,
    })
}

/// The outcome of a daemon run in the shape of `rtdrive_control::sim::run`'s summary.
///
/// Periods run come from the plant's final time (the plant ran the periods; in realtime the
/// controller may have skipped a few), the final state and divergence from the plant, everything
/// the law computed from the controller. Without a plant report the last state the controller saw
/// is unknown: the initial state stands in and the caller says so.
pub fn run_summary(
    setup: &Setup,
    controller: &ControllerReport,
    plant: Option<&PlantReport>,
) -> RunSummary {
    let dt = setup.period();
    let o = &controller.outcome;
    let fin = plant.and_then(|p| p.final_state);
    let (final_state, final_time, steps) = match fin {
        Some(f) => (
            PlantState {
                x: f.x,
                y: f.y,
                theta: f.theta,
                v: f.v,
                omega: f.omega,
            },
            f.t,
            (f.t / dt).round().max(0.0) as u64,
        ),
        None => (
            setup.initial_state,
            o.last_sim_time_s.map_or(0.0, |t| t + dt),
            o.steps,
        ),
    };
    let final_error = match setup.controller.law() {
        // Velocity commands' reference exists only in the controller: its last step's.
        Law::Tracking { .. } if o.last_reference_from_commands && o.last_reference.is_some() => {
            let r = o.last_reference.unwrap_or_default();
            (r[0] - final_state.x).hypot(r[1] - final_state.y)
        }
        Law::Tracking { reference, .. } => {
            let r = reference.at(final_time);
            (r.x - final_state.x).hypot(r.y - final_state.y)
        }
        // The goal in force at the last law step, as `rtdrive sim` measures it.
        _ => {
            let goal = setup.goals.pose(setup.goals.index_at(final_time - dt));
            (final_state.x - goal.x).hypot(final_state.y - goal.y)
        }
    };
    RunSummary {
        steps,
        final_time,
        final_state,
        final_error,
        estimates: o.estimates,
        diverged_at: plant.and_then(|p| p.diverged_at),
        switches: o
            .switches
            .iter()
            .filter_map(|(t, l)| parse_switch(l).map(|s| (*t, s)))
            .collect(),
        peaks: o.peaks,
        saturated_steps: o.saturated_steps,
        // The daemons report neither; `rtdrive sim` of the same scenario does.
        estimate_range: Default::default(),
        on_bounds: Default::default(),
        final_measured: None,
        goals: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn switch_labels_round_trip() {
        let s = parse_switch("approach->track").unwrap();
        assert_eq!(rtdrive_control::sim::switch_label(&s), "approach->track");
        assert!(parse_switch("track").is_none());
        assert!(parse_switch("walk->run").is_none());
    }

    #[test]
    fn reports_tolerate_missing_and_extra_fields() {
        let c: ControllerReport =
            serde_json::from_str(r#"{"rate_hz": 1000.0, "new_field": 1, "rt": null}"#).unwrap();
        assert_eq!(c.rate_hz, 1000.0);
        assert!(c.rt.is_none());
        let p: PlantReport = serde_json::from_str(
            r#"{"counters": {"ticks": 5, "extra": 2}, "final": {"x": 1, "y": 2, "theta": 0, "v": 0, "omega": 0, "t": 0.005}}"#,
        )
        .unwrap();
        assert_eq!(p.counters.ticks, 5);
        assert_eq!(p.final_state.unwrap().y, 2.0);
    }
}
