//! The deadline report of a daemon run: did the loop keep its deadlines, and under which
//! real-time settings?
//!
//! Built from the two report files only ([`Deadlines::new`]), so the same report comes out of a
//! run the client started and of files copied from a robot. It has three parts:
//!
//! * one latency table per daemon, every histogram the daemon wrote (count, min, p50, p90, p99,
//!   p99.9, p99.99, max in µs), in the protocol's order;
//! * the counters that say whether the loop was whole: cycles, misses, stale/invalid samples,
//!   releases without a new sample, late and missing commands, watchdog trips;
//! * the real-time setup of both daemons step by step (applied, or failed with the reason) and
//!   the cores they ran on, because latency numbers mean little without them;
//!
//! and ends with one verdict line, `deadlines: PASS 0 misses, 0 missing commands in 20000 cycles
//! at 1000 Hz` (PASS iff the controller missed no deadline and the plant had a fresh command for
//! every period: a loop that kept its deadlines but lost its commands did not work), which
//! scripts can grep. Without a plant report the line counts the misses alone. The JSON form
//! (`"deadlines"` of `rtdrive run --json`) carries the same numbers, latencies in ns as in the
//! daemons' files.

use crate::daemon_report::{ControllerReport, PlantReport, RtJson};
use crate::report::num;
use rtdrive_rt::HistogramSummary;
use serde::{Serialize, Serializer};
use std::io::{self, Write};

/// The controller's histograms, in the protocol's order (others the file has follow).
const CONTROLLER_ORDER: &[&str] = &["wake_lateness", "compute", "state_age", "cycle_end"];
/// The plant's histograms, in the protocol's order.
const PLANT_ORDER: &[&str] = &["wake_lateness", "e2e", "end_to_end", "bus_rtt"];

/// Histograms by name, serialised as a JSON object in their given order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Histograms(pub Vec<(String, HistogramSummary)>);

impl Serialize for Histograms {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_map(self.0.iter().map(|(k, v)| (k, v)))
    }
}

fn ordered(
    map: &std::collections::BTreeMap<String, HistogramSummary>,
    order: &[&str],
) -> Histograms {
    let mut v: Vec<(String, HistogramSummary)> = order
        .iter()
        .filter_map(|k| map.get(*k).map(|h| (k.to_string(), *h)))
        .collect();
    for (k, h) in map {
        if !order.contains(&k.as_str()) {
            v.push((k.clone(), *h));
        }
    }
    Histograms(v)
}

/// One real-time setup step.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RtStepView {
    pub name: String,
    /// `applied`, `failed` or `skipped`.
    pub status: String,
    pub detail: Option<String>,
}

/// The real-time setup of one daemon.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RtView {
    /// The configured core.
    pub cpu: Option<usize>,
    /// The CPUs the loop thread may run on, as queried after the setup.
    pub affinity: Option<Vec<u64>>,
    /// Scheduling policy and priority in force.
    pub policy: Option<String>,
    pub all_applied: bool,
    pub steps: Vec<RtStepView>,
}

impl RtView {
    fn new(cpu: Option<usize>, rt: Option<&RtJson>) -> Self {
        let steps: Vec<RtStepView> = rt
            .map(|r| {
                r.steps
                    .iter()
                    .map(|s| RtStepView {
                        name: s.name.clone(),
                        status: s.outcome.status.clone(),
                        detail: s.outcome.detail.clone(),
                    })
                    .collect()
            })
            .unwrap_or_default();
        RtView {
            cpu,
            affinity: rt.and_then(RtJson::affinity),
            policy: rt.and_then(RtJson::policy),
            all_applied: !steps.iter().any(|s| s.status == "failed"),
            steps,
        }
    }

    /// `CPU 1` or `CPU 1 (affinity 0,1)` when the two differ, or `any CPU`.
    fn cores(&self) -> String {
        let affinity = self
            .affinity
            .as_ref()
            .map(|a| a.iter().map(u64::to_string).collect::<Vec<_>>().join(","));
        match (self.cpu, affinity) {
            (Some(c), Some(a)) if a == c.to_string() => format!("CPU {c}"),
            (Some(c), Some(a)) => format!("CPU {c} requested, affinity {a}"),
            (Some(c), None) => format!("CPU {c} requested"),
            (None, Some(a)) => format!("not pinned (affinity {a})"),
            (None, None) => "not pinned".into(),
        }
    }
}

/// Controller counters of the report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ControllerCountersView {
    pub cycles: u64,
    pub steps: u64,
    pub misses: u64,
    pub stale: u64,
    pub invalid: u64,
    pub no_new_sample: u64,
    pub waiting_for_plant: u64,
    pub saturated: u64,
    /// Periods the timer skipped after a stall (no release, so no cycle).
    pub skipped_periods: u64,
    pub dropped_records: u64,
    /// State poll windows entered, those that took the state, time spent in them (ns).
    pub state_polls: u64,
    pub state_poll_hits: u64,
    pub state_poll_ns: u64,
}

/// One daemon's part of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControllerPart {
    pub pid: u32,
    pub ended_by: String,
    /// The operating states: started, ended, changes.
    pub operating: crate::daemon_report::OperatingJson,
    /// Latencies in ns.
    pub histograms: Histograms,
    pub counters: ControllerCountersView,
    pub rt: RtView,
}

/// The plant's part of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlantPart {
    pub pid: u32,
    pub ended_by: Option<String>,
    /// Latencies in ns.
    pub histograms: Histograms,
    pub counters: crate::daemon_report::PlantCounters,
    pub rt: RtView,
}

/// The deadline report; see the module documentation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Deadlines {
    /// `PASS` or `FAIL`.
    pub verdict: &'static str,
    /// The verdict line, as printed.
    pub summary: String,
    pub instance: String,
    pub clock: String,
    /// What released the controller's cycle (`on_state`, `offset`; empty for lockstep).
    pub release: String,
    pub rate_hz: f64,
    pub period_ns: u64,
    pub deadline_ns: u64,
    pub cycles: u64,
    pub misses: u64,
    pub stale_samples: u64,
    pub invalid_samples: u64,
    pub no_new_sample: u64,
    pub late_commands: Option<u64>,
    pub missing_commands: Option<u64>,
    pub watchdog_trips: Option<u64>,
    /// Unit of every histogram value.
    pub unit: &'static str,
    pub controller: ControllerPart,
    /// Absent when the plant wrote no report (it crashed or was killed).
    pub plant: Option<PlantPart>,
}

impl Deadlines {
    pub fn new(c: &ControllerReport, p: Option<&PlantReport>) -> Self {
        let k = &c.counters;
        let missing = p.map(|p| p.counters.missing_commands);
        let pass = k.misses == 0 && missing.unwrap_or(0) == 0;
        let verdict = if pass { "PASS" } else { "FAIL" };
        let plural =
            |n: u64, one: &'static str, many: &'static str| if n == 1 { one } else { many };
        let missing_text = match missing {
            Some(m) => format!(", {m} {}", plural(m, "missing command", "missing commands")),
            None => String::new(),
        };
        let summary = format!(
            "deadlines: {verdict} {} {}{missing_text} in {} cycles at {} Hz",
            k.misses,
            plural(k.misses, "miss", "misses"),
            k.cycles,
            num(c.rate_hz)
        );
        Deadlines {
            verdict,
            summary,
            instance: c.instance.clone(),
            clock: c.clock.clone(),
            release: if c.clock == "lockstep" {
                String::new()
            } else {
                c.timing.release.clone()
            },
            rate_hz: c.rate_hz,
            period_ns: c.timing.period_ns,
            deadline_ns: c.timing.deadline_ns,
            cycles: k.cycles,
            misses: k.misses,
            stale_samples: k.stale,
            invalid_samples: k.invalid,
            no_new_sample: k.no_new_sample,
            late_commands: p.map(|p| p.counters.late_commands),
            missing_commands: p.map(|p| p.counters.missing_commands),
            watchdog_trips: p.map(|p| p.counters.watchdog_trips),
            unit: "ns",
            controller: ControllerPart {
                pid: c.pid,
                ended_by: c.ended_by.clone(),
                operating: c.operating.clone(),
                histograms: ordered(&c.histograms, CONTROLLER_ORDER),
                counters: ControllerCountersView {
                    cycles: k.cycles,
                    steps: k.steps,
                    misses: k.misses,
                    stale: k.stale,
                    invalid: k.invalid,
                    no_new_sample: k.no_new_sample,
                    waiting_for_plant: k.waiting_for_plant,
                    saturated: k.saturated,
                    skipped_periods: c.records.skipped_periods,
                    dropped_records: c.records.dropped_records,
                    state_polls: k.state_polls,
                    state_poll_hits: k.state_poll_hits,
                    state_poll_ns: k.state_poll_ns,
                },
                rt: RtView::new(c.cpu, c.rt.as_ref()),
            },
            plant: p.map(|p| PlantPart {
                pid: p.pid,
                ended_by: p.ended_by.clone(),
                histograms: ordered(&p.histograms, PLANT_ORDER),
                counters: p.counters,
                rt: RtView::new(p.core(), p.rt.as_ref()),
            }),
        }
    }

    /// The report as text; the verdict line comes last.
    pub fn write_text(&self, out: &mut impl Write) -> io::Result<()> {
        let release = match self.release.as_str() {
            "" => String::new(),
            "on_state" => ", released on state".to_string(),
            other => format!(", released by {other}"),
        };
        writeln!(
            out,
            "deadline report: instance {}, clock {}{release}, {} Hz (period {} us, deadline {} us)",
            self.instance,
            self.clock,
            num(self.rate_hz),
            us(self.period_ns),
            us(self.deadline_ns)
        )?;
        writeln!(
            out,
            "{:<28}{:>9}{:>9}{:>9}{:>9}{:>9}{:>9}{:>9}{:>9}",
            "latency (us)", "count", "min", "p50", "p90", "p99", "p99.9", "p99.99", "max"
        )?;
        let mut tables = vec![("controller", &self.controller.histograms)];
        if let Some(p) = &self.plant {
            tables.push(("plant", &p.histograms));
        }
        for (role, hists) in tables {
            for (name, h) in &hists.0 {
                writeln!(
                    out,
                    "{:<28}{:>9}{:>9}{:>9}{:>9}{:>9}{:>9}{:>9}{:>9}",
                    format!("  {role} {name}"),
                    h.count,
                    us(h.min),
                    us(h.p50),
                    us(h.p90),
                    us(h.p99),
                    us(h.p999),
                    us(h.p9999),
                    us(h.max)
                )?;
            }
        }
        let k = &self.controller.counters;
        writeln!(
            out,
            "controller: {} cycles, {} law steps, {} misses, {} stale, {} invalid, {} without a new sample, \
             {} before the plant started, {} periods skipped, {} saturated, {} records dropped (pid {}, ended by {})",
            k.cycles,
            k.steps,
            k.misses,
            k.stale,
            k.invalid,
            k.no_new_sample,
            k.waiting_for_plant,
            k.skipped_periods,
            k.saturated,
            k.dropped_records,
            self.controller.pid,
            self.controller.ended_by
        )?;
        match &self.plant {
            Some(p) => {
                let c = &p.counters;
                writeln!(
                    out,
                    "plant:      {} ticks, {} skipped, {} commands applied, {} late commands, {} missing commands, \
                     {} watchdog trips ({} periods zeroed) (pid {}{})",
                    c.ticks,
                    c.skipped_ticks,
                    c.commands,
                    c.late_commands,
                    c.missing_commands,
                    c.watchdog_trips,
                    c.watchdog_periods_zeroed,
                    p.pid,
                    p.ended_by
                        .as_ref()
                        .map(|e| format!(", ended by {e}"))
                        .unwrap_or_default()
                )?;
            }
            None => writeln!(out, "plant:      no report (plant.json missing)")?,
        }
        let o = &self.controller.operating;
        if !o.start.is_empty() {
            let fault = if o.end == "fault" {
                format!(" {}", o.end_cause)
            } else {
                String::new()
            };
            writeln!(
                out,
                "operating state: started {} ({}), ended {}{fault} ({}), {} change{}",
                o.start,
                o.start_reason,
                o.end,
                o.end_reason,
                o.transitions_total,
                if o.transitions_total == 1 { "" } else { "s" }
            )?;
        }
        // What the poll windows did and cost (docs/runtime.md, "Poll windows"), as a share of
        // the run's periods.
        let run_ns = (self.period_ns * k.cycles).max(1) as f64;
        let share = |ns: u64| 100.0 * ns as f64 / run_ns;
        let mut polls = Vec::new();
        if k.state_polls > 0 {
            polls.push(format!(
                "controller took {} of {} states in its window ({:.1} % of its core)",
                k.state_poll_hits,
                k.state_polls,
                share(k.state_poll_ns)
            ));
        }
        if let Some(c) = self.plant.as_ref().map(|p| &p.counters) {
            if c.command_polls > 0 {
                polls.push(format!(
                    "plant took {} of {} commands in its window ({:.1} % of its core)",
                    c.command_poll_hits,
                    c.command_polls,
                    share(c.command_poll_ns)
                ));
            }
        }
        if !polls.is_empty() {
            writeln!(out, "poll windows: {}", polls.join("; "))?;
        }
        writeln!(out, "real-time settings:")?;
        let mut parts = vec![("controller", &self.controller.rt)];
        if let Some(p) = &self.plant {
            parts.push(("plant", &p.rt));
        }
        for (role, rt) in &parts {
            if rt.steps.is_empty() {
                writeln!(out, "  {role:<10} none reported")?;
            }
            for s in &rt.steps {
                let status = match s.status.as_str() {
                    "failed" => "FAILED",
                    other => other,
                };
                match &s.detail {
                    Some(d) => writeln!(out, "  {role:<10} {:<16} {status}: {d}", s.name)?,
                    None => writeln!(out, "  {role:<10} {:<16} {status}", s.name)?,
                }
            }
            if let Some(p) = &rt.policy {
                writeln!(out, "  {role:<10} {:<16} {p}", "in force")?;
            }
        }
        let cores: Vec<String> = parts
            .iter()
            .map(|(role, rt)| format!("{role} on {}", rt.cores()))
            .collect();
        writeln!(out, "cores: {}", cores.join(", "))?;
        writeln!(out, "{}", self.summary)
    }
}

/// ns as µs with one decimal.
fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(count: u64, base: u64) -> HistogramSummary {
        HistogramSummary {
            count,
            min: base,
            p50: 2 * base,
            p90: 3 * base,
            p99: 4 * base,
            p999: 5 * base,
            p9999: 6 * base,
            max: 7 * base,
            mean: 2.5 * base as f64,
        }
    }

    fn fixed(misses: u64) -> (ControllerReport, PlantReport) {
        let rt: RtJson = serde_json::from_value(serde_json::json!({
            "steps": [
                {"name": "cpu_affinity", "outcome": {"status": "applied", "detail": "pinned to CPU 1"}},
                {"name": "cpu_dma_latency", "outcome": {"status": "failed", "detail": "No such file or directory"}},
                {"name": "sched_fifo", "outcome": {"status": "skipped"}}
            ],
            "in_force": {"policy": "SCHED_FIFO", "priority": 80, "affinity": [1]}
        }))
        .unwrap();
        let c = ControllerReport {
            pid: 42,
            instance: "default".into(),
            clock: "realtime".into(),
            rate_hz: 1000.0,
            timing: crate::daemon_report::TimingJson {
                release: "on_state".into(),
                period_ns: 1_000_000,
                release_offset_ns: 250_000,
                max_state_age_ns: 2_000_000,
                deadline_ns: 1_000_000,
                ..Default::default()
            },
            cpu: Some(1),
            rt: Some(rt),
            counters: crate::daemon_report::ControllerCounters {
                cycles: 20000,
                steps: 19990,
                misses,
                stale: 1,
                invalid: 0,
                no_new_sample: 6,
                waiting_for_plant: 2,
                state_polls: 15000,
                state_poll_hits: 14000,
                state_poll_ns: 200_000_000,
                ..Default::default()
            },
            histograms: [
                ("cycle_end".to_string(), h(20000, 300_000)),
                ("compute".to_string(), h(19990, 1_000)),
                ("state_age".to_string(), h(19997, 250_000)),
                ("wake_lateness".to_string(), h(20000, 4_000)),
            ]
            .into_iter()
            .collect(),
            ended_by: "end_of_run".into(),
            ..Default::default()
        };
        let p = PlantReport {
            pid: 43,
            cpu: serde_json::json!({"loop_cpu": 0}),
            counters: crate::daemon_report::PlantCounters {
                ticks: 20001,
                commands: 19990,
                periods: 20000,
                skipped_ticks: 0,
                late_commands: 3,
                missing_commands: 10,
                watchdog_trips: 0,
                watchdog_periods_zeroed: 0,
                external_pose_states: 0,
                command_polls: 20000,
                command_poll_hits: 19000,
                command_poll_ns: 100_000_000,
            },
            histograms: [
                ("e2e".to_string(), h(19993, 20_000)),
                ("wake_lateness".to_string(), h(20001, 5_000)),
            ]
            .into_iter()
            .collect(),
            ..Default::default()
        };
        (c, p)
    }

    #[test]
    fn text_report_of_a_fixed_run() {
        let (c, p) = fixed(0);
        let d = Deadlines::new(&c, Some(&p));
        let mut out = Vec::new();
        d.write_text(&mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        let expected = "\
deadline report: instance default, clock realtime, released on state, 1000 Hz (period 1000.0 us, deadline 1000.0 us)
latency (us)                    count      min      p50      p90      p99    p99.9   p99.99      max
  controller wake_lateness      20000      4.0      8.0     12.0     16.0     20.0     24.0     28.0
  controller compute            19990      1.0      2.0      3.0      4.0      5.0      6.0      7.0
  controller state_age          19997    250.0    500.0    750.0   1000.0   1250.0   1500.0   1750.0
  controller cycle_end          20000    300.0    600.0    900.0   1200.0   1500.0   1800.0   2100.0
  plant wake_lateness           20001      5.0     10.0     15.0     20.0     25.0     30.0     35.0
  plant e2e                     19993     20.0     40.0     60.0     80.0    100.0    120.0    140.0
controller: 20000 cycles, 19990 law steps, 0 misses, 1 stale, 0 invalid, 6 without a new sample, 2 before the plant started, 0 periods skipped, 0 saturated, 0 records dropped (pid 42, ended by end_of_run)
plant:      20001 ticks, 0 skipped, 19990 commands applied, 3 late commands, 10 missing commands, 0 watchdog trips (0 periods zeroed) (pid 43)
poll windows: controller took 14000 of 15000 states in its window (1.0 % of its core); plant took 19000 of 20000 commands in its window (0.5 % of its core)
real-time settings:
  controller cpu_affinity     applied: pinned to CPU 1
  controller cpu_dma_latency  FAILED: No such file or directory
  controller sched_fifo       skipped
  controller in force         SCHED_FIFO priority 80
  plant      none reported
cores: controller on CPU 1, plant on CPU 0 requested
deadlines: FAIL 0 misses, 10 missing commands in 20000 cycles at 1000 Hz
";
        assert_eq!(text, expected);
    }

    #[test]
    fn verdict_fails_on_missing_commands_even_without_a_miss() {
        let (c, mut p) = fixed(0);
        p.counters.missing_commands = 2000;
        let d = Deadlines::new(&c, Some(&p));
        assert_eq!(d.verdict, "FAIL");
        assert_eq!(
            d.summary,
            "deadlines: FAIL 0 misses, 2000 missing commands in 20000 cycles at 1000 Hz"
        );
        p.counters.missing_commands = 0;
        let d = Deadlines::new(&c, Some(&p));
        assert_eq!(d.verdict, "PASS");
        assert_eq!(
            d.summary,
            "deadlines: PASS 0 misses, 0 missing commands in 20000 cycles at 1000 Hz"
        );
    }

    #[test]
    fn verdict_fails_on_any_miss() {
        let (c, p) = fixed(3);
        let d = Deadlines::new(&c, Some(&p));
        assert_eq!(d.verdict, "FAIL");
        assert_eq!(
            d.summary,
            "deadlines: FAIL 3 misses, 10 missing commands in 20000 cycles at 1000 Hz"
        );
        let (c, _) = fixed(1);
        let d = Deadlines::new(&c, None);
        assert_eq!(
            d.summary,
            "deadlines: FAIL 1 miss in 20000 cycles at 1000 Hz"
        );
        let mut out = Vec::new();
        d.write_text(&mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        assert!(
            text.contains("plant:      no report (plant.json missing)"),
            "{text}"
        );
        assert!(text.ends_with("deadlines: FAIL 1 miss in 20000 cycles at 1000 Hz\n"));
    }

    #[test]
    fn json_keeps_the_histogram_order_and_counters() {
        let (c, p) = fixed(0);
        let d = Deadlines::new(&c, Some(&p));
        let text = serde_json::to_string(&d).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["verdict"], "FAIL", "10 missing commands");
        assert_eq!(v["late_commands"], 3);
        assert_eq!(v["stale_samples"], 1);
        assert_eq!(v["plant"]["histograms"]["e2e"]["p99"], 80_000);
        assert_eq!(v["controller"]["rt"]["steps"][1]["status"], "failed");
        let order = ["wake_lateness", "compute", "state_age", "cycle_end"];
        let at = |k: &str| text.find(&format!("\"{k}\":{{")).unwrap();
        assert!(order.windows(2).all(|w| at(w[0]) < at(w[1])), "{text}");
    }
}
