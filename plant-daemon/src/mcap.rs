//! The plant's MCAP recording (`--record FILE.mcap`, `[record] path`), written on the non-RT
//! recording thread ([`rtdrive_edge::record::RecordingThread`]): one `/rtdrive/plant/tick` per period (the input applied, fresh / held / watchdog
//! zero), the loop's events on `/rtdrive/plant/events` and every status published.

use rtdrive_edge::args::DaemonConfig;
use rtdrive_edge::record::{options, run_info, RecordingReport, RecordingSink};
use rtdrive_ipc::PlantStatus;
use rtdrive_loop::plant::{PlantEvent, TickChoice, TickLog};
use rtdrive_record::{Event, EventKind, PlantTick, Record, Recorder};

/// The plant's recording sink.
pub struct McapSink {
    rec: Option<Recorder>,
    error: Option<String>,
    last_sim_time_s: f64,
}

impl McapSink {
    /// Opens the recording at `path`.
    pub fn create(path: &std::path::Path, cfg: &DaemonConfig) -> anyhow::Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        let rec = Recorder::create(path, options(cfg, "plant", path), run_info("plant", cfg))
            .map_err(|e| anyhow::anyhow!("cannot record into {}: {e}", path.display()))?;
        let mut sink = McapSink {
            rec: Some(rec),
            error: None,
            last_sim_time_s: 0.0,
        };
        sink.log_pruned();
        Ok(sink)
    }

    /// Logs the old recordings the retention deleted (at start and at each rotation).
    fn log_pruned(&mut self) {
        if let Some(rec) = self.rec.as_mut() {
            rtdrive_edge::record::log_pruned(rec, crate::monitor::log);
        }
    }

    fn write(&mut self, record: Record) {
        let Some(rec) = self.rec.as_mut() else {
            return;
        };
        match rec.write(&record) {
            Ok(()) => self.log_pruned(),
            Err(e) => {
                crate::monitor::log(format_args!("error: recording stopped: {e}"));
                self.error = Some(e.to_string());
                self.rec = None;
            }
        }
    }
}

impl RecordingSink for McapSink {
    type Log = TickLog;
    type Event = PlantEvent;
    type Status = PlantStatus;

    /// One period.
    fn log(&mut self, t: &TickLog) {
        self.last_sim_time_s = t.sim_time_s;
        self.write(Record::PlantTick(PlantTick {
            tick: t.tick,
            t_ns: t.t_ns,
            sim_time_s: t.sim_time_s,
            u0: t.input[0],
            u1: t.input[1],
            kind: t.kind,
            command_seq: t.command_seq,
            fresh: t.choice == TickChoice::Fresh,
            held: t.choice == TickChoice::Held,
            watchdog_zeroed: t.choice == TickChoice::WatchdogZero,
            faulted: t.choice == TickChoice::Faulted,
            missing_periods: t.missing_periods,
            received_ns: t.received_ns,
            end_to_end_ns: t.end_to_end_ns,
            wake_lateness_ns: t.wake_lateness_ns,
            bus_rtt_ns: t.bus_rtt_ns,
        }));
    }

    /// An event of the loop, seen at `now_ns`.
    fn event(&mut self, e: &PlantEvent, now_ns: u64) {
        let t = self.last_sim_time_s;
        let ev = |kind: EventKind| Event::new(kind, now_ns, t);
        let record = match *e {
            PlantEvent::Started { first_tick_ns } => {
                ev(EventKind::RunStarted).with_value(first_tick_ns as f64)
            }
            PlantEvent::WatchdogTripped { tick, missing } => ev(EventKind::WatchdogTripped)
                .with_seq(tick)
                .with_value(f64::from(missing)),
            PlantEvent::WatchdogCleared { tick, zeroed } => ev(EventKind::WatchdogCleared)
                .with_seq(tick)
                .with_value(zeroed as f64),
            PlantEvent::LateCommand {
                answers_seq,
                latency_ns,
                ..
            } => {
                let e = ev(EventKind::LateCommand).with_seq(answers_seq);
                match latency_ns {
                    Some(l) => e.with_value(l as f64),
                    None => e,
                }
            }
            PlantEvent::InvalidCommand { seq, reason, .. } => {
                ev(EventKind::Other("invalid_command".into()))
                    .with_seq(seq)
                    .with_reason(reason.to_string())
            }
            PlantEvent::Skipped { tick, ticks } => ev(EventKind::Other("skipped_ticks".into()))
                .with_seq(tick)
                .with_value(ticks as f64),
            PlantEvent::NotifyFailed { tick } => {
                ev(EventKind::Other("notify_failed".into())).with_seq(tick)
            }
            PlantEvent::Diverged { tick, t_s } => ev(EventKind::Other("diverged".into()))
                .with_seq(tick)
                .with_value(t_s),
            PlantEvent::ControllerLeft { seq } => {
                ev(EventKind::Other("controller_left".into())).with_seq(seq)
            }
            PlantEvent::Ended { seq, reason } => ev(EventKind::RunEnded)
                .with_seq(seq)
                .with_reason(reason.as_str()),
            PlantEvent::FaultLatched {
                tick,
                cause,
                torque_off,
            } => ev(EventKind::FaultLatched)
                .with_seq(tick)
                .with_reason(format!(
                    "{}{}",
                    cause.as_str(),
                    if torque_off { ", torque off" } else { "" }
                )),
            PlantEvent::FaultCleared { tick, cause } => ev(EventKind::FaultCleared)
                .with_seq(tick)
                .with_reason(cause.as_str()),
            PlantEvent::ResetFailed { tick, cause, error } => ev(EventKind::ResetFailed)
                .with_seq(tick)
                .with_reason(match error {
                    Some(e) => format!("{}: {e}", cause.as_str()),
                    None => cause.as_str().to_string(),
                }),
            PlantEvent::StopBegan { tick, cause, v, .. } => {
                ev(EventKind::Other("stop_began".into()))
                    .with_seq(tick)
                    .with_value(v)
                    .with_reason(cause.as_str())
            }
            PlantEvent::AtRest {
                tick,
                cause,
                travelled_m,
                ..
            } => ev(EventKind::Other("at_rest".into()))
                .with_seq(tick)
                .with_value(travelled_m)
                .with_reason(cause.as_str()),
            PlantEvent::StopLeft { tick } => {
                ev(EventKind::Other("stop_left".into())).with_seq(tick)
            }
            PlantEvent::TorqueAtRest { tick, on } => ev(EventKind::Other(
                if on {
                    "torque_on"
                } else {
                    "torque_off_at_rest"
                }
                .into(),
            ))
            .with_seq(tick),
            PlantEvent::Settled {
                periods,
                at_rest,
                travelled_m,
            } => ev(EventKind::Other("settled".into()))
                .with_seq(periods)
                .with_value(travelled_m)
                .with_reason(if at_rest { "at_rest" } else { "not_at_rest" }),
        };
        self.write(Record::PlantEvent(record));
    }

    /// A status the daemon published.
    fn status(&mut self, s: &PlantStatus) {
        self.write(Record::PlantStatus(s.into()));
    }

    /// Closes the chunk in progress if it is older than the flush interval.
    fn flush_due(&mut self, now_ns: u64) {
        if let Some(rec) = self.rec.as_mut() {
            if let Err(e) = rec.flush_due(now_ns) {
                crate::monitor::log(format_args!("error: recording stopped: {e}"));
                self.error = Some(e.to_string());
                self.rec = None;
            }
        }
    }

    /// Finishes the file (summary, index).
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
        report.error = self.error.take();
        report
    }

    fn failure(&self) -> Option<String> {
        self.error.clone()
    }
}
