//! The non-RT side: draining the loop's rings into histograms, logging its events, and
//! publishing `PlantStatus`.
//!
//! # Overview
//!
//! [`Monitor`] owns the consumer ends of the two [`Handoff`](rtdrive_rt::Handoff) rings the loop
//! thread fills ([`CycleRecord`]s and [`PlantEvent`]s), the [`CycleHistograms`], and optionally a
//! [`PlantStatusPublisher`] on the non-RT thread's own node. [`Monitor::poll`] is called at
//! `status_hz` (and once more at the end): it drains both rings, writes one log line per event
//! (rate-limited for late and invalid commands: one summary line per poll) and publishes a
//! status sample.
//!
//! # Why
//!
//! Everything that formats, allocates or may block on I/O (stderr, histograms) is here, on a
//! thread whose latency does not matter. The RT thread only pushes `Copy` values and never waits
//! for this side: a full ring drops the newest item and counts it.
//!
//! Histograms: `wake_lateness` (real-time clock only: in lockstep nothing sleeps to a deadline),
//! `e2e` (state published → command received; includes late commands' latencies, which the
//! loop reports through [`PlantEvent::LateCommand`]), and for a hardware bridge `bus_rtt` (each
//! period's bus transaction, request sent → last reply byte).

use std::sync::Arc;

use rtdrive_ipc::{PlantStatus, PlantStatusPublisher};
use rtdrive_rt::cycle::{HistogramError, Measure, MeasureHistogram};
use rtdrive_rt::{monotonic_now_ns, Consumer, CycleHistograms, CycleRecord, HistogramSummary};

use crate::mcap::McapSink;
use rtdrive_edge::record::RecordingReport;
use rtdrive_edge::record::{Forwarded, OutputAlarm, RecordingThread};
use rtdrive_edge::runtime::{InstanceDir, LatchedFault};
use rtdrive_ipc::FaultCause;
use rtdrive_loop::plant::{PlantEvent, SharedStatus, TickLog};

/// `PlantStatus::flags` bits (defined with the payload).
pub mod status_flags {
    use rtdrive_ipc::PlantStatus;
    pub const WATCHDOG_ACTIVE: u32 = PlantStatus::WATCHDOG_ACTIVE;
    pub const ENDED: u32 = PlantStatus::ENDED;
    pub const LOCKSTEP: u32 = PlantStatus::LOCKSTEP;
    pub const SIMULATED: u32 = PlantStatus::SIMULATED;
    pub const OUTPUT_FAILED: u32 = PlantStatus::OUTPUT_FAILED;
    pub const TORQUE_OFF: u32 = PlantStatus::TORQUE_OFF;
    pub const STOPPING: u32 = PlantStatus::STOPPING;
    pub const STANDSTILL: u32 = PlantStatus::STANDSTILL;
}

/// The histograms every plant reports, by report name.
pub const MEASURES: [(&str, Measure); 2] = [
    ("wake_lateness", Measure::WakeLateness),
    ("e2e", Measure::EndToEnd),
];

/// The histogram a hardware bridge reports too: each period's bus round trip.
pub const BUS_MEASURE: (&str, Measure) = ("bus_rtt", Measure::BusRoundTrip);

/// Writes one log line to stderr.
pub fn log(args: std::fmt::Arguments<'_>) {
    rtdrive_edge::log::line("rtdrive-plant", args);
}

/// See the [module docs](self).
pub struct Monitor {
    records: Consumer<CycleRecord>,
    events: Consumer<PlantEvent>,
    shared: Arc<SharedStatus>,
    hist: CycleHistograms,
    status: Option<PlantStatusPublisher>,
    status_seq: u64,
    realtime: bool,
    status_flags: u32,
    pid: u32,
    scenario_digest: u64,
    period_ns: u64,
    incarnation: u32,
    /// The recording, on its own thread (it drains the tick log's ring itself).
    recording: Option<RecordingThread<McapSink>>,
    recording_report: Option<RecordingReport>,
    /// A failed recording, said again while the loop runs on.
    alarm: OutputAlarm,
    /// Where a latched fault is kept for the next start of the plant.
    runtime: Option<InstanceDir>,
    /// What the latched fault's file should say of it (the backend's error, once known).
    fault_detail: String,
    /// A bridge's external pose counts, for the report.
    pose: Option<Arc<rtdrive_dynamixel::pose::PoseCounters>>,
}

impl Monitor {
    /// A monitor over the consumer ends of the loop's rings.
    pub fn new(
        records: Consumer<CycleRecord>,
        events: Consumer<PlantEvent>,
        shared: Arc<SharedStatus>,
        realtime: bool,
        simulated: bool,
    ) -> Result<Self, HistogramError> {
        let mut status_flags = 0;
        if !realtime {
            status_flags |= status_flags::LOCKSTEP;
        }
        if simulated {
            status_flags |= status_flags::SIMULATED;
        }
        Ok(Monitor {
            records,
            events,
            shared,
            hist: CycleHistograms::new()?,
            status: None,
            status_seq: 0,
            realtime,
            status_flags,
            pid: std::process::id(),
            scenario_digest: 0,
            period_ns: 0,
            incarnation: 0,
            recording: None,
            recording_report: None,
            alarm: OutputAlarm::default(),
            runtime: None,
            fault_detail: String::new(),
            pose: None,
        })
    }

    /// Reports these external pose counts (a bridge's).
    pub fn set_pose_counters(&mut self, counters: Arc<rtdrive_dynamixel::pose::PoseCounters>) {
        self.pose = Some(counters);
    }

    /// The external pose counts now, when there are any.
    pub fn pose_counts(&self) -> Option<rtdrive_dynamixel::pose::PoseCounts> {
        self.pose.as_ref().map(|c| c.snapshot())
    }

    /// Keeps the plant's latched faults in `dir` (written when one latches, removed when a reset
    /// clears it), for the next start of the plant.
    pub fn set_runtime_dir(&mut self, dir: InstanceDir) {
        self.runtime = Some(dir);
    }

    /// The backend's error that latched the fault, for the file (before the last poll).
    pub fn set_fault_detail(&mut self, detail: impl Into<String>) {
        self.fault_detail = detail.into();
    }

    /// Keeps `cause` as the latched fault now (the run ended on it).
    pub fn latch_fault_now(&self, cause: FaultCause) {
        self.keep_fault(Some(cause));
    }

    /// Keeps `cause` in the runtime directory (a fault latched), or removes it (`None`: a reset
    /// cleared it).
    fn keep_fault(&self, cause: Option<FaultCause>) {
        let Some(dir) = &self.runtime else { return };
        let result = match cause {
            Some(c) => dir.latch_fault(&LatchedFault::new(c, &self.fault_detail, self.incarnation)),
            None => dir.clear_fault(),
        };
        if let Err(e) = result {
            log(format_args!(
                "error: cannot keep the latched fault in {}: {e}; a restarted plant would not \
                 know of it",
                dir.path().display()
            ));
        }
    }

    /// Records the ticks of `ticks` and the events and statuses into `sink` from now on, on
    /// the recording thread this starts.
    pub fn set_recording(
        &mut self,
        ticks: Consumer<TickLog>,
        sink: McapSink,
    ) -> std::io::Result<()> {
        self.recording = Some(RecordingThread::spawn("rtdrive-plant-rec", sink, ticks)?);
        Ok(())
    }

    /// Finishes the recording (after the last [`poll`](Self::poll)); its report.
    pub fn finish_recording(&mut self) -> Option<RecordingReport> {
        if let Some(rec) = self.recording.take() {
            let report = rec.finish();
            let dropped = report.dropped_cycle_logs;
            if dropped > 0 {
                log(format_args!(
                    "warning: {dropped} tick logs dropped from the recording (ring full)"
                ));
            }
            self.recording_report = Some(report);
        }
        self.recording_report.clone()
    }

    /// The report of the finished recording, if any.
    pub fn recording_report(&self) -> Option<&RecordingReport> {
        self.recording_report.as_ref()
    }

    /// What the status says this plant runs: the scenario digest and the period.
    pub fn set_identity(&mut self, scenario_digest: u64, period_ns: u64, incarnation: u32) {
        self.scenario_digest = scenario_digest;
        self.period_ns = period_ns;
        self.incarnation = incarnation;
    }

    /// Loop cycles recorded so far: the progress systemd's watchdog is fed with.
    pub fn progress(&self) -> u64 {
        self.hist.counters().cycles
    }

    /// Publishes `PlantStatus` through `publisher` from now on.
    pub fn set_status_publisher(&mut self, publisher: PlantStatusPublisher) {
        self.status = Some(publisher);
    }

    /// Drains both rings, logs, and publishes a status sample.
    pub fn poll(&mut self) {
        let realtime = self.realtime;
        let hist = &mut self.hist;
        self.records.drain(|r| {
            if realtime {
                hist.record(&r);
            } else if let Some(e2e) = r.end_to_end_ns() {
                hist.record_value(Measure::EndToEnd, e2e, r.index);
            }
        });
        self.hist.set_dropped_records(self.records.dropped());
        self.drain_events();
        self.publish_status();
    }

    fn drain_events(&mut self) {
        let mut late = 0u64;
        let mut late_max: Option<u64> = None;
        let mut late_example = None;
        let mut invalid = 0u64;
        let mut invalid_example = None;
        let hist = &mut self.hist;
        let mut lines = Vec::new();
        let mut all = Vec::new();
        let mut latched = Vec::new();
        let recording = self.recording.is_some();
        self.events.drain(|e| {
            if recording {
                all.push(e);
            }
            match e {
                PlantEvent::LateCommand {
                    published,
                    answers_seq,
                    latency_ns,
                } => {
                    late += 1;
                    if let Some(l) = latency_ns {
                        hist.record_value(Measure::EndToEnd, l, answers_seq);
                        late_max = Some(late_max.map_or(l, |m: u64| m.max(l)));
                    }
                    late_example.get_or_insert((answers_seq, published));
                }
                PlantEvent::InvalidCommand {
                    published,
                    seq,
                    reason,
                } => {
                    invalid += 1;
                    invalid_example.get_or_insert((seq, published, reason));
                }
                PlantEvent::FaultLatched { cause, .. } => {
                    latched.push(Some(cause));
                    lines.push(describe(&e));
                }
                PlantEvent::FaultCleared { .. } => {
                    latched.push(None);
                    lines.push(describe(&e));
                }
                other => lines.push(describe(&other)),
            }
        });
        for cause in latched {
            self.keep_fault(cause);
        }
        if let Some(rec) = &self.recording {
            let now = monotonic_now_ns();
            for e in all {
                rec.forward(Forwarded::Event(e, now));
            }
        }
        for l in lines {
            log(format_args!("{l}"));
        }
        if let Some((answers, published)) = late_example {
            let lat = late_max
                .map(|l| format!(", latency up to {:.1} us", l as f64 / 1e3))
                .unwrap_or_default();
            let why = if answers == published {
                "arrived after the tick that ended its period".to_string()
            } else {
                format!("state {published} was already the newest")
            };
            log(format_args!(
                "{late} late command(s), not applied (e.g. answering state {answers}: {why}{lat})"
            ));
        }
        if let Some((seq, published, reason)) = invalid_example {
            log(format_args!(
                "{invalid} invalid command(s) rejected (e.g. command {seq}: {reason}; newest state {published})"
            ));
        }
    }

    fn publish_status(&mut self) {
        let Some(publisher) = &self.status else {
            return;
        };
        let snap = self.shared.snapshot();
        let e2e = self.hist.summary(Measure::EndToEnd);
        let mut flags = self.status_flags;
        if snap.watchdog_active {
            flags |= status_flags::WATCHDOG_ACTIVE;
        }
        if snap.ended {
            flags |= status_flags::ENDED;
        }
        if snap.torque_off {
            flags |= status_flags::TORQUE_OFF;
        }
        if snap.stopping {
            flags |= status_flags::STOPPING;
        }
        if snap.standstill {
            flags |= status_flags::STANDSTILL;
        }
        let failure = self.recording.as_ref().and_then(|r| r.failure());
        if self.alarm.check("the recording", failure.as_deref(), log) {
            flags |= status_flags::OUTPUT_FAILED;
        }
        self.status_seq += 1;
        let status = PlantStatus {
            seq: self.status_seq,
            t_ns: monotonic_now_ns(),
            ticks: snap.ticks,
            watchdog_trips: snap.watchdog_trips,
            late_commands: snap.late_commands,
            commands: snap.commands,
            e2e_p50_ns: e2e.p50,
            e2e_p99_ns: e2e.p99,
            e2e_max_ns: e2e.max,
            sim_time_s: snap.sim_time_s,
            scenario_digest: self.scenario_digest,
            period_ns: self.period_ns,
            incarnation: self.incarnation,
            pid: self.pid,
            flags,
            clock: u32::from(!self.realtime),
            fault_cause: snap.fault.map_or(0, |c| c as u32),
            reserved: 0,
        };
        if let Some(rec) = &self.recording {
            rec.forward(Forwarded::Status(status));
        }
        if let Err(e) = publisher.publish(&status) {
            log(format_args!("cannot publish plant status: {e}"));
        } else {
            let _ = publisher.notify();
        }
    }

    /// One measure's histogram.
    pub fn measure(&self, m: Measure) -> &MeasureHistogram {
        self.hist.measure(m)
    }

    /// The measures this plant reports: [`MEASURES`], and [`BUS_MEASURE`] when its backend
    /// made bus transactions (a simulator has none).
    pub fn reported_measures(&self) -> Vec<(&'static str, Measure)> {
        let mut v = MEASURES.to_vec();
        if self.hist.summary(BUS_MEASURE.1).count > 0 {
            v.push(BUS_MEASURE);
        }
        v
    }

    /// `{name: summary}` of the reported measures.
    pub fn summaries(&self) -> Vec<(&'static str, HistogramSummary)> {
        self.reported_measures()
            .iter()
            .map(|(name, m)| (*name, self.hist.summary(*m)))
            .collect()
    }

    /// Records the loop dropped because its ring was full.
    pub fn dropped_records(&self) -> u64 {
        self.records.dropped()
    }

    /// Events the loop dropped because its ring was full.
    pub fn dropped_events(&self) -> u64 {
        self.events.dropped()
    }
}

/// The log line of an event.
pub fn describe(e: &PlantEvent) -> String {
    match e {
        PlantEvent::Started { first_tick_ns } => {
            format!("loop started; tick 0 at CLOCK_MONOTONIC {first_tick_ns} ns")
        }
        PlantEvent::WatchdogTripped { tick, missing } => format!(
            "watchdog tripped at tick {tick}: no fresh command for {missing} period(s); the controlled stop brings the robot to rest and holds it"
        ),
        PlantEvent::WatchdogCleared { tick, zeroed } => format!(
            "watchdog cleared at tick {tick}: commands are back after {zeroed} period(s) of the watchdog's stop"
        ),
        PlantEvent::LateCommand {
            published,
            answers_seq,
            ..
        } => format!("late command answering state {answers_seq} (newest {published})"),
        PlantEvent::InvalidCommand {
            published,
            seq,
            reason,
        } => format!("invalid command {seq} rejected: {reason} (newest state {published})"),
        PlantEvent::Skipped { tick, ticks } => format!(
            "loop thread stalled: {ticks} tick(s) skipped before tick {tick} (their periods were still advanced)"
        ),
        PlantEvent::NotifyFailed { tick } => {
            format!("tick {tick}: cannot notify the state event (the state was published; counted in notify_errors)")
        }
        PlantEvent::Diverged { tick, t_s } => format!(
            "state diverged at tick {tick} (t = {t_s:.3} s): ending the run"
        ),
        PlantEvent::ControllerLeft { seq } => {
            format!("the controller left (its command {seq}): the controlled stop from now on")
        }
        PlantEvent::Ended { seq, reason } => format!(
            "run ended ({}): final state {seq} published with END_OF_RUN",
            reason.as_str()
        ),
        PlantEvent::FaultLatched {
            tick,
            cause,
            torque_off,
        } => format!(
            "FAULT latched at tick {tick}: {}{}; no command is applied until `rtdrive reset` \
             finds the cause gone",
            cause.as_str(),
            if *torque_off {
                " (stop category 0: torque off, no working drive left; without a brake the \
                 robot coasts)"
            } else {
                ""
            }
        ),
        PlantEvent::FaultCleared { tick, cause } => format!(
            "fault {} cleared by an operator's reset at tick {tick}: the drives are back, the \
             robot held",
            cause.as_str()
        ),
        PlantEvent::ResetFailed { tick, cause, error } => format!(
            "reset at tick {tick} refused: {} is still present{}",
            cause.as_str(),
            error.map(|e| format!(" ({e})")).unwrap_or_default()
        ),
        PlantEvent::StopBegan {
            tick,
            cause,
            v,
            omega,
        } => format!(
            "controlled stop ({}) began at tick {tick} from v = {v:.4} m/s, omega = {omega:.4} rad/s",
            cause.as_str()
        ),
        PlantEvent::AtRest {
            tick,
            cause,
            travelled_m,
            planned_m,
        } => format!(
            "at rest at tick {tick} after the {} stop: {travelled_m:.4} m rolled (profile \
             {planned_m:.4} m); holding the wheels' positions",
            cause.as_str()
        ),
        PlantEvent::StopLeft { tick } => {
            format!("tick {tick}: a law command ends the controlled stop")
        }
        PlantEvent::TorqueAtRest { tick, on: false } => {
            format!("tick {tick}: at rest for [stop] torque_off_after_s: torque off")
        }
        PlantEvent::TorqueAtRest { tick, on: true } => {
            format!("tick {tick}: torque back on, holding")
        }
        PlantEvent::Settled {
            periods,
            at_rest,
            travelled_m,
        } => format!(
            "after the end of the run: {} after {periods} period(s) of the controlled stop \
             ({travelled_m:.4} m rolled); torque off",
            if *at_rest { "at rest" } else { "NOT at rest within [stop] settle_max_s" }
        ),
    }
}
