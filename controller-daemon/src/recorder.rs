//! The controller's non-real-time side: everything the RT thread must not do.
//!
//! It drains the RT thread's rings into HDR histograms, the run's CSV and the scenario outcome
//! (peaks, switches, estimates), turns events into log lines, publishes `ControllerStatus` a few
//! times a second, and writes the report and histogram files at the end. It runs on the main
//! thread, which is not real-time, so allocation, formatting and file I/O are fine here. The
//! MCAP recording runs on a thread of its own ([`RecordingThread`]): it takes the cycle logs
//! from their ring directly, and this thread forwards it the events and statuses.

use crate::mcap::McapSink;
use crate::report::{ControllerReport, Outcome};
use crate::report::{OperatingReport, TransitionJson};
use rtdrive_config::calibration::{self, Calibration, CalibrationReport, Origin};
use rtdrive_config::LoadedScenario;
use rtdrive_control::scenario::Setup;
use rtdrive_control::sim::{switch_label, Peaks, Row};
use rtdrive_control::Estimates;
use rtdrive_control::Mode;
use rtdrive_edge::files::write_calibration;
use rtdrive_edge::record::{Forwarded, OutputAlarm, RecordingThread};
use rtdrive_edge::runtime::{unix_now_s, InstanceDir, OperatorWord, WordState, WordTarget};
use rtdrive_ipc::{
    ControlMode, ControllerStatus, ControllerStatusPublisher, OperatingState, SetpointKind,
};
use rtdrive_loop::controller::CycleLog;
use rtdrive_loop::controller::{
    CounterSnapshot, Event, InvalidReason, LoopCounters, Mismatch, OutletReceivers,
};
use rtdrive_record::csv::CsvRecorder;
use rtdrive_rt::cycle::Measure;
use rtdrive_rt::Consumer;
use rtdrive_rt::{monotonic_now_ns, CycleHistograms};
use std::path::Path;
use std::sync::Arc;

/// CSV write size: small, so each `write` syscall is short (see
/// [`CsvRecorder::create_with_buffer`]).
const CSV_BUFFER_BYTES: usize = 16 << 10;

/// What the controller's status says it runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    pub scenario_digest: u64,
    pub period_ns: u64,
    /// `ControllerStatus::law`.
    pub law: u32,
    /// `ControllerStatus::clock`.
    pub clock: u32,
}

/// Accumulates a run.
pub struct Recorder {
    records: Consumer<rtdrive_rt::CycleRecord>,
    rows: Consumer<Row>,
    events: Consumer<Event>,
    /// The cycle logs' ring while nothing records them (emptied and discarded).
    unrecorded_logs: Option<Consumer<CycleLog>>,
    histograms: CycleHistograms,
    counters: Arc<LoopCounters>,
    peaks: Peaks,
    switches: Vec<(f64, String)>,
    last_row: Option<Row>,
    rows_taken: u64,
    csv: Option<CsvRecorder>,
    csv_error: Option<String>,
    status_seq: u64,
    last_status_cycles: u64,
    last_status_ns: u64,
    rate_hz: f64,
    identity: Identity,
    mcap: Option<RecordingThread<McapSink>>,
    /// The law's estimates before its first step.
    initial_estimates: Estimates,
    /// Where the operator's last word is kept, and the word as the loop last made it.
    runtime: Option<(InstanceDir, OperatorWord)>,
    /// The word could not be written (said once).
    word_error: bool,
    /// A failed output (recording, `run.csv`), said again while the loop runs on.
    alarm: OutputAlarm,
    /// The run's operating states: start, transitions, end.
    operating: OperatingReport,
    /// Velocity commands since the last line about them (they come at 10–50 Hz).
    velocity_log: VelocityLog,
}

/// The log of velocity setpoints: the first of a stream and each refusal reason's first said
/// at once, the rest summed up in one line a second.
#[derive(Debug, Default)]
struct VelocityLog {
    /// When the last line was written (0: none yet, or the stream paused for a second).
    last_line_ns: u64,
    applied: u64,
    rejected: u64,
    last: Option<(f64, f64)>,
    last_refusal: Option<rtdrive_loop::controller::SetpointRefusal>,
}

impl VelocityLog {
    /// Whether `e` is a velocity setpoint, taken into the summary (and logged when it is
    /// the first of a stream or a new refusal).
    fn take(&mut self, e: &Event, now_ns: u64) -> bool {
        let (applied, setpoint, refusal) = match *e {
            Event::Setpoint { setpoint, .. } => (true, setpoint, None),
            Event::SetpointRejected {
                setpoint, reason, ..
            } => (false, setpoint, Some(reason)),
            _ => return false,
        };
        if setpoint.setpoint_kind() != Ok(SetpointKind::Velocity) {
            return false;
        }
        let paused = now_ns.saturating_sub(self.last_line_ns) >= 2_000_000_000;
        let new_refusal = refusal.is_some() && refusal != self.last_refusal;
        self.last_refusal = refusal;
        if paused || new_refusal {
            log_event(e);
            self.last_line_ns = now_ns;
            (self.applied, self.rejected) = (0, 0);
            return true;
        }
        if applied {
            self.applied += 1;
        } else {
            self.rejected += 1;
        }
        self.last = Some((setpoint.velocity[0], setpoint.velocity[1]));
        self.flush(now_ns, false);
        true
    }

    /// The summary line, once a second while commands come (`force`: now, if any).
    fn flush(&mut self, now_ns: u64, force: bool) {
        let due = now_ns.saturating_sub(self.last_line_ns) >= 1_000_000_000;
        if (due || force) && self.applied + self.rejected > 0 {
            let (v, omega) = self.last.unwrap_or((0.0, 0.0));
            crate::log!(
                "velocity commands: {} applied, {} rejected since the last line; the last (v, omega) = ({v}, {omega})",
                self.applied,
                self.rejected
            );
            (self.applied, self.rejected) = (0, 0);
            self.last_line_ns = now_ns;
        }
    }
}

/// At most this many transitions are kept in the report (the log has them all).
const MAX_REPORTED_TRANSITIONS: usize = 1000;

impl Recorder {
    /// `csv`: where to write the run's CSV, if anywhere; `mcap`: the recording, if any (its
    /// thread starts here).
    pub fn new(
        inlets: OutletReceivers,
        counters: Arc<LoopCounters>,
        setup: &Setup,
        identity: Identity,
        csv: Option<(&Path, u64)>,
        mcap: Option<McapSink>,
    ) -> anyhow::Result<Self> {
        let OutletReceivers {
            records,
            rows,
            events,
            log,
        } = inlets;
        let (mcap, unrecorded_logs) = match mcap {
            Some(sink) => (
                Some(
                    RecordingThread::spawn("rtdrive-ctl-rec", sink, log)
                        .map_err(|e| anyhow::anyhow!("cannot start the recording thread: {e}"))?,
                ),
                None,
            ),
            None => (None, Some(log)),
        };
        let csv = match csv {
            Some((p, max_bytes)) => {
                // A restart into the same --out keeps the run before (its header may differ:
                // another law, so no appending).
                match rtdrive_edge::files::keep_previous(p) {
                    Ok(Some(kept)) => crate::log!(
                        "kept the previous run's {} as {}",
                        p.display(),
                        kept.display()
                    ),
                    Ok(None) => {}
                    Err(e) => crate::log!(
                        "warning: cannot keep the previous {}: {e}; it is replaced",
                        p.display()
                    ),
                }
                let csv = CsvRecorder::create_with_buffer(p, setup, CSV_BUFFER_BYTES)
                    .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", p.display()))?;
                Some(if max_bytes > 0 {
                    csv.with_max_bytes(max_bytes)
                } else {
                    csv
                })
            }
            None => None,
        };
        Ok(Recorder {
            records,
            rows,
            events,
            unrecorded_logs,
            histograms: CycleHistograms::new()?,
            counters,
            peaks: Peaks::default(),
            switches: Vec::new(),
            last_row: None,
            rows_taken: 0,
            csv,
            csv_error: None,
            status_seq: 0,
            last_status_cycles: 0,
            last_status_ns: monotonic_now_ns(),
            rate_hz: setup.rate_hz,
            identity,
            mcap,
            initial_estimates: setup.controller.estimates(),
            runtime: None,
            word_error: false,
            alarm: OutputAlarm::default(),
            operating: OperatingReport::default(),
            velocity_log: VelocityLog::default(),
        })
    }

    /// Keeps the operator's last word in `dir`, starting from `word` (written now), and
    /// reports the start state `start` for `reason`.
    pub fn set_operator_word(
        &mut self,
        dir: InstanceDir,
        word: OperatorWord,
        start: OperatingState,
        reason: rtdrive_ipc::StateReason,
    ) {
        self.operating.start = start.as_str().into();
        self.operating.start_reason = reason.as_str().into();
        self.runtime = Some((dir, word));
        self.write_word();
    }

    fn write_word(&mut self) {
        let Some((dir, word)) = &mut self.runtime else {
            return;
        };
        word.written_unix_s = unix_now_s();
        match dir.write_operator_word(word) {
            Ok(()) => self.word_error = false,
            Err(e) if !self.word_error => {
                self.word_error = true;
                crate::log!(
                    "error: cannot keep the operator's word in {}: {e}; a restarted controller \
                     would start as [controller] start says",
                    dir.path().display()
                );
            }
            Err(_) => {}
        }
    }

    /// What an event changes of the operator's word: a goal or reference given, the state
    /// now held or active.
    fn follow_word(&mut self, e: &Event) {
        let Some((_, word)) = &mut self.runtime else {
            return;
        };
        match *e {
            Event::Setpoint {
                setpoint,
                plant_time_s,
                incarnation,
                ..
            } => {
                let target = match setpoint.setpoint_kind() {
                    Ok(SetpointKind::Goal) => {
                        let [x, y, theta] = setpoint.goal;
                        WordTarget::Goal { x, y, theta }
                    }
                    Ok(SetpointKind::Reference) => {
                        let [x0, y0, theta0, v, omega] = setpoint.reference;
                        WordTarget::Reference {
                            x0,
                            y0,
                            theta0,
                            v,
                            omega,
                            t0_s: plant_time_s,
                            incarnation,
                        }
                    }
                    _ => return,
                };
                word.target = Some(target);
                word.by = format!("setpoint {} from pid {}", setpoint.seq, setpoint.sender_pid);
            }
            Event::Operating { transition, .. } => {
                // Only an active instance's word is active: a hold of any kind (an operator's
                // stop, a plant restart, a fault) stays a hold across a restart.
                let state = if transition.to == OperatingState::Active {
                    WordState::Active
                } else {
                    WordState::Held
                };
                if state == word.state {
                    return;
                }
                word.state = state;
                word.by = format!(
                    "{} -> {} ({})",
                    transition.from.as_str(),
                    transition.to.as_str(),
                    transition.reason.as_str()
                );
            }
            _ => return,
        }
        self.write_word();
    }

    fn note_transition(&mut self, e: &Event) {
        if let Event::Operating {
            cycle,
            transition,
            sim_time_s,
        } = *e
        {
            self.operating.transitions_total += 1;
            if self.operating.transitions.len() < MAX_REPORTED_TRANSITIONS {
                self.operating.transitions.push(TransitionJson {
                    cycle,
                    sim_time_s,
                    from: transition.from.as_str().into(),
                    to: transition.to.as_str().into(),
                    reason: transition.reason.as_str().into(),
                    cause: transition.cause.as_str().into(),
                });
            }
        }
    }

    /// Takes everything the RT thread handed over so far.
    pub fn drain(&mut self) {
        self.records.drain_into(&mut self.histograms);
        while let Some(row) = self.rows.pop() {
            self.peaks.update(&row);
            if let Some(sw) = row.step.switch {
                self.switches.push((row.t, switch_label(&sw)));
                crate::log!("t = {:.3} s: switch {}", row.t, switch_label(&sw));
            }
            if let Some(csv) = &mut self.csv {
                csv.record(&row);
                if let (None, Some(e)) = (&self.csv_error, csv.error()) {
                    // Said when it happens: a full disk found only at exit is found too late.
                    crate::log!(
                        "error: run.csv stopped at t = {:.3} s: {e} (the loop goes on; the reports are still written at the end)",
                        row.t
                    );
                    self.csv_error = Some(e.to_string());
                }
                if csv.rows_over_cap() == 1 {
                    crate::log!(
                        "warning: run.csv reached record.csv_max_bytes at t = {:.3} s: further rows are counted, not written",
                        row.t
                    );
                }
            }
            self.rows_taken += 1;
            self.last_row = Some(row);
        }
        if let Some(logs) = &mut self.unrecorded_logs {
            logs.drain(|_| {});
        }
        let now = monotonic_now_ns();
        while let Some(e) = self.events.pop() {
            if !self.velocity_log.take(&e, now) {
                log_event(&e);
            }
            self.follow_word(&e);
            self.note_transition(&e);
            if let Some(rec) = &self.mcap {
                rec.forward(Forwarded::Event(e, now));
            }
        }
    }

    /// Whether an output (the recording, `run.csv`) has failed; says so again every
    /// [`OutputAlarm::REPEAT`] while the loop runs on.
    pub fn output_failed(&mut self) -> bool {
        let failure = self
            .mcap
            .as_ref()
            .and_then(|r| r.failure())
            .map(|e| format!("the recording: {e}"))
            .or_else(|| self.csv_error.clone().map(|e| format!("run.csv: {e}")));
        self.alarm
            .check("an output", failure.as_deref(), |a| crate::log!("{a}"))
    }

    /// The current status, for `rtdrive status`.
    pub fn status(&mut self) -> ControllerStatus {
        let c = self.counters.snapshot();
        let flags = if self.output_failed() {
            ControllerStatus::OUTPUT_FAILED
        } else {
            0
        };
        let now = monotonic_now_ns();
        let dt = (now - self.last_status_ns) as f64 * 1e-9;
        let rate = if dt > 0.0 {
            (c.cycles - self.last_status_cycles) as f64 / dt
        } else {
            0.0
        };
        self.last_status_ns = now;
        self.last_status_cycles = c.cycles;
        self.status_seq += 1;
        let wake = self.histograms.summary(Measure::WakeLateness);
        let compute = self.histograms.summary(Measure::Compute);
        let (sim_time_s, error_norm, estimates, mode) = match &self.last_row {
            Some(r) => (
                r.t,
                r.step.error,
                r.estimates.to_array(),
                match r.step.mode {
                    Mode::Regulate => ControlMode::Regulate,
                    Mode::Approach => ControlMode::Approach,
                    Mode::Track => ControlMode::Track,
                },
            ),
            None => (0.0, f64::NAN, [f64::NAN; 4], ControlMode::Regulate),
        };
        // Only an active instance runs the law: otherwise the commands are the hold.
        let mode = if c.operating_state == OperatingState::Active as u32 {
            mode
        } else {
            ControlMode::Hold
        };
        ControllerStatus {
            seq: self.status_seq,
            t_ns: now,
            cycles: c.cycles,
            misses: c.misses,
            stale: c.stale,
            invalid: c.invalid,
            skipped: self.histograms.counters().skipped_periods,
            saturated: c.saturated,
            sim_time_s,
            error_norm,
            estimates,
            rate_hz: if rate > 0.0 { rate } else { self.rate_hz },
            wake_p50_ns: wake.p50,
            wake_p99_ns: wake.p99,
            wake_max_ns: wake.max,
            compute_p99_ns: compute.p99,
            mode: mode as u32,
            scenario_digest: self.identity.scenario_digest,
            period_ns: self.identity.period_ns,
            last_setpoint_seq: c.last_setpoint_seq,
            setpoints_applied: c.setpoints - c.setpoints_rejected,
            setpoints_rejected: c.setpoints_rejected,
            velocity_commands: c.velocity_commands,
            velocity_timeouts: c.velocity_timeouts,
            pid: std::process::id(),
            flags,
            law: self.identity.law,
            clock: self.identity.clock,
            operating_state: c.operating_state,
            fault_cause: c.fault_cause,
            state_reason: c.state_reason,
            reserved: 0,
        }
    }

    /// Publishes the status (errors are logged, never fatal: status is best effort).
    pub fn publish_status(&mut self, tx: &ControllerStatusPublisher) {
        let status = self.status();
        if let Some(rec) = &self.mcap {
            rec.forward(Forwarded::Status(status));
        }
        if let Err(e) = tx.publish(&status) {
            crate::log!("warning: status not published: {e}");
        }
    }

    pub fn counters(&self) -> CounterSnapshot {
        self.counters.snapshot()
    }

    /// Writes the calibration (`estimates.toml`: the final estimates as the `[estimate]` table
    /// of `scenario`, the scenario that ran), the report and the histograms, and closes the CSV.
    pub fn finish(
        mut self,
        mut report: ControllerReport,
        out: Option<&Path>,
        scenario: &LoadedScenario,
    ) -> anyhow::Result<()> {
        self.drain();
        self.velocity_log.flush(monotonic_now_ns(), true);
        if let Some(csv) = self.csv.take() {
            report.csv_rows_over_cap = csv.rows_over_cap();
            if let Err(e) = csv.finish() {
                self.csv_error.get_or_insert(e.to_string());
            }
        }
        report.counters = self.counters.snapshot();
        report.records = *self.histograms.counters();
        report.histograms = CONTROLLER_MEASURES
            .iter()
            .map(|m| (histogram_name(*m).to_string(), self.histograms.summary(*m)))
            .collect();
        report.outcome = Outcome {
            steps: self.rows_taken,
            peaks: self.peaks,
            estimates: self.last_row.map(|r| r.estimates).unwrap_or_default(),
            switches: self.switches.clone(),
            saturated_steps: report.counters.saturated,
            last_sim_time_s: self.last_row.map(|r| r.t),
            last_reference: self
                .last_row
                .and_then(|r| r.step.reference)
                .map(|r| [r.x, r.y, r.theta]),
            last_reference_from_commands: self.last_row.is_some_and(|r| r.reference_from_commands),
        };
        report.csv_error = self.csv_error.clone();
        let (state, cause, reason) = self.counters.operating();
        self.operating.end = state.as_str().into();
        self.operating.end_cause = cause.as_str().into();
        self.operating.end_reason = reason.as_str().into();
        report.operating = std::mem::take(&mut self.operating);
        report.dropped_rows = self.rows.dropped();
        report.dropped_events = self.events.dropped();
        for (n, what) in [
            (report.dropped_rows, "rows"),
            (report.dropped_events, "events"),
        ] {
            if n > 0 {
                crate::log!(
                    "warning: {n} {what} dropped (ring full: raise controller.handoff_capacity)"
                );
            }
        }
        if let Some(rec) = self.mcap.take() {
            // The thread writes what is left, the summary and the index.
            let r = rec.finish();
            let dropped = r.dropped_cycle_logs;
            if dropped > 0 {
                crate::log!("warning: {dropped} cycle logs dropped from the recording (ring full)");
            }
            report.recording = Some(r);
        }
        // Before any step the estimates are the scenario's own.
        let estimates = self
            .last_row
            .map_or(self.initial_estimates, |r| r.estimates);
        let calibration = Calibration::new(
            &scenario.scenario,
            &scenario.source,
            &estimates,
            report.counters.steps,
        )
        .with_on_bounds(
            &scenario.setup,
            &self.last_row.map(|r| r.step.on_bounds).unwrap_or_default(),
        );
        log_estimates(&calibration);
        let mut calibration_error = None;
        if let Some(dir) = out {
            std::fs::create_dir_all(dir)?;
            // The calibration first: a few hundred bytes, and what the next run starts from.
            let mut file = None;
            if calibration.has_estimates() {
                let path = dir.join(calibration::FILE_NAME);
                match write_calibration(&path, &calibration) {
                    Ok(()) => {
                        crate::log!(
                            "wrote {}: the final estimates as the [estimate] table of {}",
                            path.display(),
                            calibration.source
                        );
                        file = Some(path.display().to_string());
                    }
                    Err(e) => {
                        crate::log!("error: cannot write {}: {e}", path.display());
                        calibration_error = Some(format!("{}: {e}", path.display()));
                    }
                }
            }
            report.calibration = calibration.has_estimates().then(|| CalibrationReport {
                file,
                error: calibration_error.clone(),
                calibration,
            });
        }
        report.main_thread_cpu_s = rtdrive_rt::thread_cpu_s();
        let recording_error = report.recording.as_ref().and_then(|r| r.error.clone());
        if let Some(dir) = out {
            // The small report next: with little room left it is what must get out.
            let json = serde_json::to_vec_pretty(&report)?;
            write_atomically(&dir.join("controller.json"), |f| {
                std::io::Write::write_all(f, &json)
            })?;
            for m in CONTROLLER_MEASURES.iter() {
                let h = self.histograms.measure(*m);
                let base = dir.join(format!("controller-{}", histogram_name(*m)));
                write_atomically(&base.with_extension("hgrm"), |f| {
                    h.write_hgrm(f, &Default::default())
                        .map_err(std::io::Error::other)
                })?;
                write_atomically(&base.with_extension("hist"), |f| h.write_cyclictest(f))?;
                // The raw histogram (HdrHistogram V2), for exact merging across runs.
                write_atomically(&base.with_extension("hdr"), |f| h.write_hdr(f))?;
            }
        }
        if let Some(e) = &self.csv_error {
            anyhow::bail!("the run's CSV is incomplete: {e}");
        }
        if let Some(e) = recording_error {
            anyhow::bail!("the recording is incomplete: {e}");
        }
        if let Some(e) = calibration_error {
            anyhow::bail!("the calibration was not written: {e}");
        }
        Ok(())
    }
}

/// The final estimates, one log line, and a warning per estimate left out of `estimates.toml`.
fn log_estimates(c: &Calibration) {
    if !c.has_estimates() {
        crate::log!(
            "law {} estimates no parameters: no {}",
            c.law.as_str(),
            calibration::FILE_NAME
        );
        return;
    }
    let shown: Vec<String> = c
        .table
        .iter()
        .filter(|e| e.origin == Origin::Estimate)
        .map(|e| {
            format!(
                "{} {} = {}",
                e.key.symbol(),
                e.key.name(),
                calibration::toml_float(e.value)
            )
        })
        .chain(c.omitted.iter().map(|o| {
            let v = o.value.map_or("non-finite".into(), calibration::toml_float);
            format!("{} {} = {v} (not physical)", o.key.symbol(), o.key.name())
        }))
        .collect();
    crate::log!(
        "final estimates after {} law steps (the scenario's units): {}",
        c.steps,
        shown.join(", ")
    );
    for line in c.omitted_lines() {
        crate::log!("warning: {}: {line}", calibration::FILE_NAME);
    }
    for line in c.on_bound_lines() {
        crate::log!(
            "warning: {}: not to be trusted: {line}",
            calibration::FILE_NAME
        );
    }
}

/// The measures a controller reports (end-to-end is the plant's: it receives the command; the
/// bus round trip is a hardware plant's).
pub const CONTROLLER_MEASURES: [Measure; 4] = [
    Measure::WakeLateness,
    Measure::Compute,
    Measure::StateAge,
    Measure::Response,
];

/// The measure's name in files and reports.
pub fn histogram_name(m: Measure) -> &'static str {
    match m {
        Measure::Response => "cycle_end",
        other => other.name(),
    }
}

pub use rtdrive_edge::files::write_atomically;

fn log_event(e: &Event) {
    match *e {
        Event::PlantStarted { cycle, seq, incarnation } => crate::log!("cycle {cycle}: first state (seq {seq}) from the plant (incarnation {incarnation:08x})"),
        Event::PlantRestarted { cycle, seq, previous, incarnation, estimates_kept } => crate::log!(
            "warning: cycle {cycle}: the plant restarted (incarnation {previous:08x} -> {incarnation:08x}, first state seq {seq}): \
             sequence, mode and reference clock start again, estimates {}",
            if estimates_kept { "kept" } else { "reset to the scenario's" }
        ),
        Event::StaleBegan { cycle, last_seq, age_ns } => crate::log!(
            "warning: cycle {cycle}: state stale (last seq {last_seq}, {:.3} ms old): commanding zero, adaptation frozen",
            age_ns as f64 * 1e-6
        ),
        Event::StaleEnded { cycle, seq } => crate::log!("cycle {cycle}: fresh state again (seq {seq}): control resumed"),
        Event::Invalid { cycle, seq, reason } => {
            let why = match reason {
                InvalidReason::NonFinite => "non-finite value",
                InvalidReason::MissingValidity => "pose or velocity flagged invalid",
                InvalidReason::OutOfRange => "value out of range",
            };
            crate::log!("warning: cycle {cycle}: state seq {seq} rejected ({why}): commanding zero")
        }
        Event::Setpoint { cycle, kind, setpoint, .. } => crate::log!(
            "cycle {cycle}: setpoint {} ({}) from pid {} applied",
            setpoint.seq,
            kind_name(kind),
            setpoint.sender_pid
        ),
        Event::SetpointRejected { cycle, kind, setpoint, reason } => crate::log!(
            "warning: cycle {cycle}: setpoint {} ({}) from pid {} rejected: {}",
            setpoint.seq,
            kind_name(kind),
            setpoint.sender_pid,
            match reason {
                rtdrive_loop::controller::SetpointRefusal::Faulted(c) =>
                    format!("fault {} is latched: `rtdrive reset` first", c.as_str()),
                other => other.as_str().to_string(),
            }
        ),
        Event::Operating { cycle, transition: t, sim_time_s } => {
            let what = format!(
                "cycle {cycle} (t = {sim_time_s:.3} s): operating state {} -> {} ({})",
                t.from.as_str(),
                t.to.as_str(),
                t.reason.as_str()
            );
            match t.to {
                OperatingState::Fault => crate::log!(
                    "error: {what}: FAULT {} latched; no motion until the cause is gone and `rtdrive reset`",
                    t.cause.as_str()
                ),
                OperatingState::Held if t.reason == rtdrive_ipc::StateReason::PlantRestarted => crate::log!(
                    "warning: {what}: the plant restarted; held until `rtdrive resume` \
                     ([controller] resume_after_restart = true resumes by itself)"
                ),
                _ => crate::log!("{what}"),
            }
        }
        Event::ResetFailed { cycle, cause } => crate::log!(
            "warning: cycle {cycle}: reset refused: fault {} is still present",
            cause.as_str()
        ),
        Event::PlantLeft { cycle, seq, fault } => match fault {
            Some(c) => crate::log!(
                "error: cycle {cycle}: the plant stopped on a fault ({}) at its state {seq}; waiting for the next plant",
                c.as_str()
            ),
            None => crate::log!(
                "warning: cycle {cycle}: the plant stopped before the end of its run (state {seq}); waiting for the next plant"
            ),
        },
        Event::PublishFailed { cycle } => crate::log!("error: cycle {cycle}: command not published"),
        Event::EndOfRun { seq } => crate::log!("end of run (plant seq {seq})"),
        Event::Mismatch { seq, what } => match what {
            Mismatch::Rate { plant_period_s } => crate::log!(
                "error: the plant runs at {:.6} Hz (sample seq {seq}), not this scenario's rate: the controller and plant configs disagree",
                1.0 / plant_period_s
            ),
            Mismatch::InitialState { x, y, theta } => crate::log!(
                "error: the plant started at ({x}, {y}, {theta}), not at this scenario's initial state: the controller and plant configs disagree (different scenario?)"
            ),
        },
    }
}

/// A setpoint kind's name for the log.
fn kind_name(kind: u32) -> &'static str {
    match SetpointKind::try_from(kind) {
        Ok(SetpointKind::Goal) => "goal",
        Ok(SetpointKind::Reference) => "reference",
        Ok(SetpointKind::Stop) => "stop",
        Ok(SetpointKind::Law) => "law",
        Ok(SetpointKind::Resume) => "resume",
        Ok(SetpointKind::Reset) => "reset",
        Ok(SetpointKind::Velocity) => "velocity",
        Err(_) => "unknown kind",
    }
}
