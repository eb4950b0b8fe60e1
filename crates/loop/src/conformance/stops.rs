//! Every stop path of the plant core, run over any backend: how far the robot went, and how
//! still it was then held.
//!
//! # Overview
//!
//! [`run_stop_path`] drives a [`PlantCore`] over a backend as a controller would — commands
//! answering each published state, with fabricated times — pushes the robot for a given number
//! of periods, then takes one [`StopPath`]: the controller holds (`Hold` commands), its input
//! turns stale (`SafeStop` commands flagged stale), it leaves (`LEAVING`), it falls silent (the
//! watchdog), the run ends, or a signal ends it. It measures by the backend's own wheels, from
//! the trigger: the distance to rest, the bound `v²/(2A) + v·A/(2J) + v·T` of the `[motion]`
//! profile from the speed the stop began at (T the path's detection time), and how far the held
//! robot moved afterwards. The tests of each backend (`tests/controlled_stops.rs` here, the
//! DYNAMIXEL bridge's against its emulator) assert on those numbers.
//!
//! # Why here
//!
//! The stop belongs to the plant core, but whether a backend lets it stop and hold the robot
//! (its wheel angles, its latency, its drive's own loop) is the backend's part of the contract,
//! like the rest of this suite.

use std::sync::Arc;

use rtdrive_control::PlantInput;
use rtdrive_ipc::{ControlMode, WheelTorqueCommand};
use rtdrive_rt::{Consumer, CycleRecord, Handoff, Release};

use super::{fail, Failure};
use crate::backend::PlantBackend;
use crate::command::command_kind_of;
use crate::plant::{CoreConfig, EndReason, PlantCore, PlantEvent, SharedStatus};
use crate::stop::{motion_of, StopCause};

/// One way a stop begins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopPath {
    /// The controller holds the robot (`held`, `stopping`): commands in mode `Hold`.
    Held,
    /// The controller's input is stale: commands in mode `SafeStop`, flagged `STALE_INPUT`.
    StaleInput,
    /// The controller leaves (a signal, `rtdrive stop`): its `LEAVING` command, then nothing.
    ControllerLeft,
    /// The controller falls silent (killed): the plant's command watchdog.
    Watchdog,
    /// The run's last period passes.
    EndOfRun,
    /// A signal ends the plant's run (SIGTERM).
    Signal,
}

impl StopPath {
    /// Every path.
    pub const ALL: [StopPath; 6] = [
        StopPath::Held,
        StopPath::StaleInput,
        StopPath::ControllerLeft,
        StopPath::Watchdog,
        StopPath::EndOfRun,
        StopPath::Signal,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            StopPath::Held => "held",
            StopPath::StaleInput => "stale input",
            StopPath::ControllerLeft => "controller left",
            StopPath::Watchdog => "watchdog",
            StopPath::EndOfRun => "end of run",
            StopPath::Signal => "signal",
        }
    }

    /// The stop cause the plant core reports for this path.
    pub fn cause(self) -> StopCause {
        match self {
            StopPath::Held => StopCause::Held,
            StopPath::StaleInput => StopCause::SafeStop,
            StopPath::ControllerLeft => StopCause::ControllerLeft,
            StopPath::Watchdog => StopCause::Watchdog,
            StopPath::EndOfRun | StopPath::Signal => StopCause::EndOfRun,
        }
    }

    /// Whether the run ends on this path (the robot is then settled and left with its torque
    /// off, not held).
    pub fn ends_the_run(self) -> bool {
        matches!(self, StopPath::EndOfRun | StopPath::Signal)
    }
}

/// How a stop run is set up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopRunSpec {
    /// The plant core's configuration (its `steps` is replaced: the run lasts as long as the
    /// path needs).
    pub core: CoreConfig,
    /// The law's command that pushes the robot (of the core's input kind).
    pub push: PlantInput,
    /// Periods it pushes before the stop's trigger.
    pub push_periods: u64,
    /// How long the robot is watched once at rest, s (in-run stops: held; end of run: until the
    /// torque went off).
    pub hold_s: f64,
    /// The longest a stop may take to come to rest, s.
    pub max_stop_s: f64,
}

/// What a stop run measured, by the backend's wheels from the trigger.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopRun {
    pub path: StopPath,
    /// Speed when the stop was triggered, and when the plant's stop began (the watchdog's
    /// periods later, for that path).
    pub v_trigger: f64,
    pub v_begin: f64,
    /// The path's detection time: from the trigger to the stop's first period, s.
    pub detect_s: f64,
    /// `(v²/(2A) + v·A/(2J) + v·T) · 1.1` from `v_begin`, m.
    pub bound_m: f64,
    /// Distance from the trigger to rest, m, and the farthest it got.
    pub rest_m: f64,
    pub farthest_m: f64,
    /// Time from the trigger to rest, s.
    pub to_rest_s: f64,
    /// The largest distance from where it came to rest while it was then watched, m, over
    /// `watched_s`.
    pub held_drift_m: f64,
    pub watched_s: f64,
    /// |v| at the end.
    pub final_speed: f64,
    /// The core reported the path's stop cause.
    pub cause_reported: bool,
    /// The states flagged `STANDSTILL` while held (in-run paths).
    pub standstill_states: u64,
    /// Times torque went off at rest (`[stop] torque_off_after_s`), and came back on because
    /// the parked robot started to roll.
    pub torque_off_at_rest: u64,
    pub torque_back_on: u64,
}

/// Runs `path` over `backend`. See the [module docs](self).
pub fn run_stop_path<B: PlantBackend>(
    backend: B,
    spec: &StopRunSpec,
    path: StopPath,
) -> Result<StopRun, Failure> {
    const C: &str = "stop_paths";
    let mut cfg = spec.core;
    let dt = cfg.period.s;
    let hold_periods = (spec.hold_s / dt).ceil() as u64;
    let max_periods = (spec.max_stop_s / dt).ceil() as u64;
    cfg.steps = match path {
        StopPath::EndOfRun => spec.push_periods,
        _ => spec.push_periods + max_periods + hold_periods + 10,
    };
    let (mut core, mut events_rx, _records) = started_core(C, cfg, backend, 4096)?;
    let g = core.backend().info().geometry;
    let mut now_ns = 1_000_000_000u64;
    let mut seq = 0u64;
    let publish = |core: &mut PlantCore<B>, index: u64, now_ns: &mut u64| {
        *now_ns += cfg.period.ns;
        let rel = Release {
            index,
            planned_ns: *now_ns,
            actual_ns: *now_ns,
            skipped: 0,
        };
        let t = core.tick(&rel).map_err(|e| fail(C, format!("tick: {e}")))?;
        core.published(&t.sample, *now_ns + 1);
        Ok::<_, Failure>(t)
    };
    let command = |core: &mut PlantCore<B>, seq: &mut u64, u: PlantInput, mode, flags, now| {
        *seq += 1;
        let answers = core.published_seq().unwrap_or(0);
        let c = u.components();
        let cmd = WheelTorqueCommand {
            seq: *seq,
            answers_seq: answers,
            t_release_ns: now,
            t_publish_ns: now + 2,
            u: c,
            kind: command_kind_of(&u) as u32,
            mode: mode as u32,
            flags,
            incarnation: core.config().incarnation,
            origin: core.config().origin,
        };
        core.on_command(&cmd, now + 3, u64::MAX)
            .map_err(|e| fail(C, format!("on_command: {e}")))
    };
    let zero = cfg.zero;
    publish(&mut core, 0, &mut now_ns)?;
    for k in 1..=spec.push_periods {
        command(
            &mut core,
            &mut seq,
            spec.push,
            ControlMode::Track,
            0,
            now_ns,
        )?;
        publish(&mut core, k, &mut now_ns)?;
    }
    let (trigger, _) = core.last_sample();
    if !trigger.validity.wheels {
        return Err(fail(C, "no valid wheels at the trigger"));
    }
    let start = motion_of(&trigger, &g);
    let mut index = spec.push_periods;
    let mut farthest: f64 = 0.0;
    let mut rested: Option<(u64, f64)> = None;
    let mut held_drift: f64 = 0.0;
    let mut watched = 0u64;
    let mut standstill = 0u64;
    let mut last = trigger;
    let mut periods_after = 0u64;
    let mut left_sent = false;
    if path == StopPath::Signal {
        core.request_end(EndReason::Signal);
    }
    if path.ends_the_run() {
        // The run ends at the next tick (the law's push still in force over that period), and
        // is settled from there.
        if path == StopPath::Signal {
            command(
                &mut core,
                &mut seq,
                spec.push,
                ControlMode::Track,
                0,
                now_ns,
            )?;
            index += 1;
            let t = publish(&mut core, index, &mut now_ns)?;
            if t.end.is_none() {
                return Err(fail(
                    C,
                    "a requested end did not end the run at the next tick",
                ));
            }
            periods_after += 1;
        } else if core.end().is_none() {
            return Err(fail(C, "the run did not end after its last period"));
        }
        loop {
            let done = core.settle().map_err(|e| fail(C, format!("settle: {e}")))?;
            periods_after += 1;
            last = core.current_sample();
            if last.validity.wheels {
                let travel = motion_of(&last, &g).s - start.s;
                farthest = farthest.max(travel);
                match rested {
                    None if done => rested = Some((periods_after, travel)),
                    Some((_, at)) => held_drift = held_drift.max((travel - at).abs()),
                    None => {}
                }
            }
            if done {
                break;
            }
            if periods_after > max_periods + hold_periods {
                return Err(fail(C, "settling never ended"));
            }
        }
        if !core
            .stop_record()
            .is_some_and(|r| r.at_rest && r.torque_off)
        {
            return Err(fail(
                C,
                format!(
                    "{}: the end of the run left the robot not at rest: {:?}",
                    path.as_str(),
                    core.stop_record()
                ),
            ));
        }
    } else {
        for _ in 0..(max_periods + hold_periods) {
            match path {
                StopPath::Held => {
                    command(&mut core, &mut seq, zero, ControlMode::Hold, 0, now_ns)?;
                }
                StopPath::StaleInput => command(
                    &mut core,
                    &mut seq,
                    zero,
                    ControlMode::SafeStop,
                    WheelTorqueCommand::STALE_INPUT,
                    now_ns,
                )?,
                StopPath::ControllerLeft if !left_sent => {
                    left_sent = true;
                    command(
                        &mut core,
                        &mut seq,
                        zero,
                        ControlMode::SafeStop,
                        WheelTorqueCommand::LEAVING,
                        now_ns,
                    )?;
                }
                _ => {}
            }
            index += 1;
            let t = publish(&mut core, index, &mut now_ns)?;
            periods_after += 1;
            last = core.current_sample();
            if !last.validity.wheels {
                continue;
            }
            let travel = motion_of(&last, &g).s - start.s;
            farthest = farthest.max(travel);
            let at_rest = t.sample.flags & rtdrive_ipc::StateSample::STANDSTILL != 0;
            match rested {
                None if at_rest => rested = Some((periods_after, travel)),
                Some((_, at)) => {
                    held_drift = held_drift.max((travel - at).abs());
                    watched += 1;
                    standstill += u64::from(at_rest);
                    if watched >= hold_periods {
                        break;
                    }
                }
                None => {}
            }
        }
    }
    let mut v_begin = None;
    let mut cause_reported = false;
    events_rx.drain(|e| {
        if let PlantEvent::StopBegan { v, cause, .. } = e {
            if v_begin.is_none() {
                v_begin = Some(v);
                cause_reported = cause == path.cause();
            }
        }
    });
    let Some((rest_periods, rest_m)) = rested else {
        return Err(fail(
            C,
            format!(
                "{}: not at rest {} s after the trigger at {} m/s",
                path.as_str(),
                spec.max_stop_s,
                start.v
            ),
        ));
    };
    let v_begin = v_begin.ok_or_else(|| fail(C, "no StopBegan event"))?;
    let detect_periods = match path {
        StopPath::Watchdog => u64::from(cfg.watchdog_periods),
        StopPath::Signal => 2,
        _ => 1,
    };
    let detect_s = detect_periods as f64 * dt;
    let lim = &cfg.stop.motion.linear;
    let bound_m = 1.1 * (lim.stop_distance(v_begin) + v_begin.abs() * detect_s);
    Ok(StopRun {
        path,
        v_trigger: start.v,
        v_begin,
        detect_s,
        bound_m,
        rest_m,
        farthest_m: farthest,
        to_rest_s: rest_periods as f64 * dt,
        held_drift_m: held_drift,
        watched_s: if path.ends_the_run() {
            0.0
        } else {
            watched as f64 * dt
        },
        final_speed: motion_of(&last, &g).v.abs(),
        cause_reported,
        standstill_states: standstill,
        torque_off_at_rest: core.counters().torque_off_at_rest,
        torque_back_on: core.counters().torque_back_on,
    })
}

/// The same push with the torque simply switched off at the trigger (what every stop was
/// before): the distance the robot rolled by `after_s` and its speed then, by its wheels.
pub fn run_zero_torque<B: PlantBackend>(
    backend: B,
    spec: &StopRunSpec,
    after_s: f64,
) -> Result<(f64, f64), Failure> {
    const C: &str = "zero_torque";
    let mut cfg = spec.core;
    let dt = cfg.period.s;
    cfg.steps = u64::MAX / 2;
    let (mut core, _events, _records) = started_core(C, cfg, backend, 64)?;
    let g = core.backend().info().geometry;
    let mut now_ns = 1_000_000_000u64;
    let mut start = None;
    let total = spec.push_periods + (after_s / dt).ceil() as u64;
    for k in 0..=total {
        now_ns += cfg.period.ns;
        let rel = Release {
            index: k,
            planned_ns: now_ns,
            actual_ns: now_ns,
            skipped: 0,
        };
        let t = core.tick(&rel).map_err(|e| fail(C, format!("tick: {e}")))?;
        core.published(&t.sample, now_ns + 1);
        if k == spec.push_periods {
            start = Some(motion_of(&core.current_sample(), &g));
        }
        let u = if k < spec.push_periods {
            spec.push
        } else {
            cfg.zero
        };
        let cmd = WheelTorqueCommand {
            seq: k + 1,
            answers_seq: t.sample.seq,
            t_publish_ns: now_ns + 2,
            u: u.components(),
            kind: command_kind_of(&u) as u32,
            mode: ControlMode::Track as u32,
            incarnation: cfg.incarnation,
            ..Default::default()
        };
        core.on_command(&cmd, now_ns + 3, u64::MAX)
            .map_err(|e| fail(C, format!("on_command: {e}")))?;
    }
    let start = start.ok_or_else(|| fail(C, "no trigger"))?;
    let end = motion_of(&core.current_sample(), &g);
    Ok((end.s - start.s, end.v.abs()))
}

/// A started plant core over `backend`, with an event ring of `event_capacity` and the
/// consumers of its rings (kept alive by the caller for the run).
#[allow(clippy::type_complexity)]
fn started_core<B: PlantBackend>(
    check: &'static str,
    cfg: CoreConfig,
    backend: B,
    event_capacity: usize,
) -> Result<(PlantCore<B>, Consumer<PlantEvent>, Consumer<CycleRecord>), Failure> {
    let (records, records_rx) = Handoff::new(1024)
        .map_err(|e| fail(check, format!("ring: {e}")))?
        .split();
    let (events, events_rx) = Handoff::new(event_capacity)
        .map_err(|e| fail(check, format!("ring: {e}")))?
        .split();
    let mut core = PlantCore::new(
        cfg,
        backend,
        records,
        events,
        Arc::new(SharedStatus::default()),
    );
    core.start()
        .map_err(|e| fail(check, format!("start failed: {e}")))?;
    Ok((core, events_rx, records_rx))
}
