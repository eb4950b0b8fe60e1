//! The controller's MCAP recording (`--record FILE.mcap`, `[record] path`), written on the
//! non-RT thread from what the RT thread hands off ([`CycleLog`], [`Event`]).
//!
//! Per cycle that took a state or published a command: the state as received
//! (`/rtdrive/controller/state`, log time = the cycle's state-age clock reading), the command
//! with the cycle's timing (`/rtdrive/controller/command`), the estimates of an adaptive law
//! (`/rtdrive/controller/estimates`), and mode changes. The Foxglove pose and transform are
//! decimated to `[record] pose_hz` (default 50 Hz: a display rate; the full-rate pose is on the
//! state channel). Setpoints, events and every status published go in too.

use rtdrive_edge::args::DaemonConfig;
use rtdrive_edge::record::{options, run_info, RecordingReport, RecordingSink};
use rtdrive_ipc::{ControlMode, ControllerStatus, SetpointKind, StateSample, WheelTorqueCommand};
use rtdrive_loop::controller::{CycleLog, Event, InvalidReason, Start};
use rtdrive_record::schema::{planar_pose, timestamp, WORLD_FRAME};
use rtdrive_record::{
    CommandSent, CycleTiming, EventKind, ModeSwitch, OperatingTransition, PosesInFrame, Record,
    Recorder, SetpointRecord, StateReceived,
};

/// The controller's recording sink.
pub struct McapSink {
    rec: Option<Recorder>,
    error: Option<String>,
    pose_every_ns: u64,
    next_pose_ns: u64,
    last_mode: Option<u32>,
    last_sim_time_s: f64,
    /// The scenario's reference or goal, written once the first state arrives.
    reference: Option<PosesInFrame>,
}

impl McapSink {
    /// Opens the recording at `path`; `start` (how the controller starts) goes into the run's
    /// metadata, so that a replay starts the cycle the same way.
    pub fn create(
        path: &std::path::Path,
        cfg: &DaemonConfig,
        start: &Start,
    ) -> anyhow::Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        let mut info = run_info("controller", cfg);
        for (k, v) in rtdrive_edge::record::start_metadata(start) {
            info.run.insert(k, v);
        }
        let rec = Recorder::create(path, options(cfg, "controller", path), info)
            .map_err(|e| anyhow::anyhow!("cannot record into {}: {e}", path.display()))?;
        let reference = match &cfg.scenario.scenario.reference {
            Some(r) => Some(
                SetpointRecord {
                    ref_x0: r.x,
                    ref_y0: r.y,
                    ref_theta0: r.theta,
                    ref_v: r.v,
                    ref_omega: r.omega,
                    ..Default::default()
                }
                .reference_poses(0, cfg.scenario.setup.duration_s, 400),
            ),
            // A regulation law drives to the origin of its goal frame (the scenario's goal).
            None => Some(PosesInFrame {
                timestamp: None,
                frame_id: WORLD_FRAME.to_string(),
                poses: vec![planar_pose(0.0, 0.0, 0.0)],
            }),
        };
        let mut sink = McapSink {
            rec: Some(rec),
            error: None,
            pose_every_ns: (1e9 / cfg.service.record.pose_hz).round() as u64,
            next_pose_ns: 0,
            last_mode: None,
            last_sim_time_s: 0.0,
            reference,
        };
        sink.log_pruned();
        Ok(sink)
    }

    /// Logs the old recordings the retention deleted (at start and at each rotation).
    fn log_pruned(&mut self) {
        if let Some(rec) = self.rec.as_mut() {
            rtdrive_edge::record::log_pruned(rec, |m| crate::log!("{m}"));
        }
    }

    fn write(&mut self, record: Record) {
        let Some(rec) = self.rec.as_mut() else {
            return;
        };
        match rec.write(&record) {
            Ok(()) => self.log_pruned(),
            Err(e) => {
                crate::log!("error: recording stopped: {e}");
                self.error = Some(e.to_string());
                self.rec = None;
            }
        }
    }

    fn state(&mut self, log: &CycleLog, s: &StateSample) {
        let mut state = StateReceived::new(s, log.clock_ns);
        state.cycle = log.cycle;
        self.last_sim_time_s = s.sim_time_s;
        if let Some(mut reference) = self.reference.take() {
            reference.timestamp = Some(timestamp(s.t_pub_ns));
            self.write(Record::Reference(reference));
        }
        if s.t_pub_ns >= self.next_pose_ns && s.is_finite() {
            self.next_pose_ns = s.t_pub_ns.saturating_add(self.pose_every_ns);
            self.write(Record::Pose(state.pose_in_frame()));
            self.write(Record::Transform(state.frame_transform()));
        }
        self.write(Record::State(state));
    }

    fn command(&mut self, log: &CycleLog, c: &WheelTorqueCommand) {
        let timing = CycleTiming {
            wake_lateness_ns: log.wake_lateness_ns,
            compute_ns: log.compute_ns,
            state_age_ns: log.state_age_ns,
            cycle_end_ns: log.cycle_end_ns,
        };
        let mut sent = CommandSent::new(c, timing);
        sent.cycle = log.cycle;
        sent.clock_ns = log.clock_ns;
        sent.fault_input = log.fault_input;
        self.write(Record::Command(sent));
        if log.estimates.iter().any(|e| !e.is_nan()) {
            let mut e = rtdrive_record::Estimates::from_status_array(
                c.t_publish_ns,
                self.last_sim_time_s,
                log.estimates,
            );
            e.cycle = log.cycle;
            self.write(Record::Estimates(e));
        }
        if self.last_mode != Some(c.mode) {
            let cause = if c.flags & WheelTorqueCommand::STALE_INPUT != 0 {
                "stale"
            } else if c.flags & WheelTorqueCommand::INVALID_INPUT != 0 {
                "invalid"
            } else if self.last_mode.is_none() {
                "start"
            } else {
                "law"
            };
            let from = self.last_mode.unwrap_or(c.mode);
            self.write(Record::ModeSwitch(ModeSwitch {
                t_ns: c.t_publish_ns,
                sim_time_s: self.last_sim_time_s,
                from_mode: from,
                to_mode: c.mode,
                from_name: mode_name(from).into(),
                to_name: mode_name(c.mode).into(),
                cause: cause.into(),
                seq: c.answers_seq,
            }));
            self.last_mode = Some(c.mode);
        }
    }
}

impl RecordingSink for McapSink {
    type Log = CycleLog;
    type Event = Event;
    type Status = ControllerStatus;

    /// One cycle's log.
    fn log(&mut self, log: &CycleLog) {
        if let Some(s) = &log.state {
            self.state(log, s);
        }
        if let Some(c) = &log.command {
            self.command(log, c);
        }
    }

    /// An event of the loop, at `now_ns` (when the non-RT thread saw it).
    fn event(&mut self, e: &Event, now_ns: u64) {
        let t = self.last_sim_time_s;
        let ev = |kind: EventKind| rtdrive_record::Event::new(kind, now_ns, t);
        let record = match *e {
            Event::PlantStarted { seq, .. } => ev(EventKind::RunStarted).with_seq(seq),
            Event::PlantRestarted {
                seq,
                previous,
                incarnation,
                estimates_kept,
                ..
            } => ev(EventKind::PlantRestarted)
                .with_seq(seq)
                .with_reason(format!(
                    "incarnation {previous:08x} -> {incarnation:08x}, estimates {}",
                    if estimates_kept { "kept" } else { "reset" }
                )),
            Event::StaleBegan {
                last_seq, age_ns, ..
            } => ev(EventKind::StaleBegan)
                .with_seq(last_seq)
                .with_value(age_ns as f64),
            Event::StaleEnded { seq, .. } => ev(EventKind::StaleEnded).with_seq(seq),
            Event::Invalid { seq, reason, .. } => ev(EventKind::InvalidState)
                .with_seq(seq)
                .with_reason(match reason {
                    InvalidReason::NonFinite => "non-finite value",
                    InvalidReason::MissingValidity => "pose or velocity flagged invalid",
                    InvalidReason::OutOfRange => "value out of range",
                }),
            Event::Setpoint {
                cycle, setpoint, ..
            }
            | Event::SetpointRejected {
                cycle, setpoint, ..
            } => {
                let mut sp = SetpointRecord::new(&setpoint, now_ns);
                sp.cycle = cycle;
                sp.applied = matches!(e, Event::Setpoint { .. });
                if let Event::SetpointRejected { reason, .. } = e {
                    sp.reason = reason.as_str().into();
                }
                if sp.applied && setpoint.setpoint_kind() == Ok(SetpointKind::Reference) {
                    self.write(Record::Reference(sp.reference_poses(now_ns, 60.0, 400)));
                }
                self.write(Record::Setpoint(sp));
                return;
            }
            Event::PublishFailed { cycle } => {
                ev(EventKind::Other("publish_failed".into())).with_seq(cycle)
            }
            Event::EndOfRun { seq } => ev(EventKind::RunEnded).with_seq(seq),
            Event::Mismatch { seq, .. } => {
                ev(EventKind::Other("config_mismatch".into())).with_seq(seq)
            }
            Event::Operating {
                cycle,
                transition: tr,
                sim_time_s,
            } => {
                self.write(Record::Operating(OperatingTransition {
                    t_ns: now_ns,
                    sim_time_s,
                    from_state: tr.from as u32,
                    to_state: tr.to as u32,
                    from_name: tr.from.as_str().into(),
                    to_name: tr.to.as_str().into(),
                    reason: tr.reason.as_str().into(),
                    cause: tr.cause.as_str().into(),
                    cycle,
                }));
                return;
            }
            Event::ResetFailed { cycle, cause } => ev(EventKind::ResetFailed)
                .with_seq(cycle)
                .with_reason(cause.as_str()),
            Event::PlantLeft { seq, fault, .. } => ev(EventKind::PlantLeft)
                .with_seq(seq)
                .with_reason(fault.map_or("stopped early", |c| c.as_str())),
        };
        self.write(Record::ControllerEvent(record));
    }

    /// A status the daemon published.
    fn status(&mut self, s: &ControllerStatus) {
        self.write(Record::ControllerStatus(s.into()));
    }

    /// Closes the chunk in progress if it is older than the flush interval (call it
    /// periodically: an idle recorder otherwise keeps it in memory).
    fn flush_due(&mut self, now_ns: u64) {
        if let Some(rec) = self.rec.as_mut() {
            if let Err(e) = rec.flush_due(now_ns) {
                crate::log!("error: recording stopped: {e}");
                self.error = Some(e.to_string());
                self.rec = None;
            }
        }
    }

    /// Finishes the file (summary, index): complete after a signal too.
    fn finish(mut self, dropped_cycle_logs: u64) -> RecordingReport {
        let mut report = RecordingReport {
            dropped_cycle_logs,
            ..Default::default()
        };
        if let Some(rec) = self.rec.take() {
            match rec.finish() {
                Ok(summary) => report.fill(&summary),
                Err(e) => self.error = Some(e.to_string()),
            }
        }
        report.error = self.error;
        report
    }

    fn failure(&self) -> Option<String> {
        self.error.clone()
    }
}

fn mode_name(code: u32) -> &'static str {
    match code {
        c if c == ControlMode::Regulate as u32 => "Regulate",
        c if c == ControlMode::Approach as u32 => "Approach",
        c if c == ControlMode::Track as u32 => "Track",
        c if c == ControlMode::SafeStop as u32 => "SafeStop",
        c if c == ControlMode::Hold as u32 => "Hold",
        _ => "Unknown",
    }
}
