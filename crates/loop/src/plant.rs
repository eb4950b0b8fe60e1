//! The plant loop's logic, without the IPC around it: which input acts over each period, the
//! command watchdog, the counters, the end of the run, and the records handed to the non-RT
//! thread.
//!
//! # Overview
//!
//! [`PlantCore`] is fed two things by the plant loop ([`crate::plant_loop`]):
//!
//! * every received command, with its receive time, through [`PlantCore::on_command`];
//! * every tick, through [`PlantCore::tick`], which advances the backend over the periods that
//!   ended and returns the [`StateSample`] to publish (the driver stamps `t_pub_ns`, publishes it
//!   and reports back with [`PlantCore::published`]).
//!
//! The protocol rules of `docs/runtime.md` ("Plant loop") live here:
//!
//! * A command is **fresh** for the period starting at state `j` when it answers `j` and arrived
//!   before the tick that ends the period. Arrival is the receive time when the command was
//!   received during the listen window; a command found in the drain right after the tick also
//!   counts as on time when its own `t_publish_ns` (the same `CLOCK_MONOTONIC`, and no earlier than
//!   state `j`'s publication) is before the tick. Several fresh commands: the newest wins (the
//!   others count as `superseded_commands`).
//! * A command answering an older state, or arriving after its tick, is **late**: counted, never
//!   applied. One answering a state not yet published, or that does not decode for this backend,
//!   is **invalid**: counted, never applied.
//! * A period without a fresh command is a **missing command**: the previous input is held
//!   (zero-order hold; before the first command that is the zero input). When the run of
//!   consecutive missing periods reaches `watchdog_periods`, that period and every following one
//!   run the controlled stop instead (`watchdog_periods_zeroed`), and one **watchdog trip** is
//!   counted and reported; the next fresh command clears it. In lockstep a timeout trips the
//!   watchdog at once ([`PlantCore::lockstep_timeout`]).
//! * **Controlled stops** ([`crate::stop`]): a command that asks for one (the controller
//!   holds: mode `Hold`; its input was stale or invalid: `SafeStop`), the controller's `LEAVING`,
//!   a watchdog trip, a latched fault that leaves the drives working, and the end of the run
//!   ([`PlantCore::settle`]) all bring the robot to rest along the `[motion]` profile and hold it
//!   there by its wheel positions; states carry `STANDSTILL` once it is at rest. A law command
//!   ends the stop. Only a fault that leaves no working drive switches torque off at once (stop
//!   category 0); otherwise torque goes off at rest only: after `[stop] torque_off_after_s`
//!   while the run goes on (back on, holding, if the robot starts to roll), and at the end.
//! * After `steps` periods, or when a state is non-finite or beyond the offline simulator's
//!   divergence bound ([`rtdrive_control::sim::diverged`]), the published state carries
//!   `END_OF_RUN` and the run is over.
//!
//! # Why
//!
//! Keeping this free of ports, clocks and threads makes every rule unit-testable with fabricated
//! times, and gives `tests/no_alloc.rs` one small surface to prove allocation-free. Nothing here
//! allocates after [`PlantCore::new`], formats text or makes a system call other than reading
//! the clock: events for the log are small `Copy` values pushed through a
//! [`Handoff`](rtdrive_rt::Handoff) ring, like the [`CycleRecord`]s.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;

use rtdrive_control::PlantInput;
use rtdrive_ipc::{FaultCause, StateSample, WheelTorqueCommand};
use rtdrive_rt::{CycleRecord, Producer, Release};
use serde::Serialize;

use crate::backend::{
    BackendError, BackendInfo, CommandTiming, Period, PlantBackend, Sample, StartContext,
};
use crate::command::{to_plant_input, CommandReject};
use crate::stop::{PlantStop, StopCause, StopConfig, REST_CONFIRM_S};
use rtdrive_ipc::ControlMode;

/// Fixed parameters of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoreConfig {
    /// The loop's period.
    pub period: Period,
    /// Periods in the run (the scenario's `steps`).
    pub steps: u64,
    /// Consecutive periods without a fresh command before the zero input.
    pub watchdog_periods: u32,
    /// The scenario's zero input (also what `CommandKind::Zero` means).
    pub zero: PlantInput,
    /// Divergence bound ([`rtdrive_control::sim::divergence_scale`] of the initial state).
    pub divergence_scale: f64,
    /// Wall-clock run (`false`: lockstep).
    pub realtime: bool,
    /// This plant process's incarnation ([`StateSample::incarnation`]): stamped on every state;
    /// only commands that echo it are applied. The daemon draws a random one at every start.
    pub incarnation: u32,
    /// The scenario's `[limits]`: a command beyond them is refused (its controller clamps on its
    /// last line, so only a foreign or broken publisher sends one).
    pub limits: rtdrive_control::scenario::TorqueLimits,
    /// A fault latched before this process started (kept in the instance's runtime directory):
    /// the run starts faulted, with the drives off when the cause leaves no working drive.
    pub latched_fault: Option<FaultCause>,
    /// The origin ([`WheelTorqueCommand::origin`]) of the controller this plant is paired with
    /// at start: only its commands are applied. The daemon starts
    /// [`UNPAIRED`](crate::controller::UNPAIRED) and pairs with [`PlantCore::pair_with`]; loops
    /// that are their own pair keep [`DEFAULT_ORIGIN`](crate::controller::DEFAULT_ORIGIN).
    pub origin: u64,
    /// The controlled stop: limits, feedback, what it commands.
    pub stop: StopConfig,
}

impl CoreConfig {
    /// The run of `setup` (its rate, steps, safe input as the zero and divergence bound) with
    /// the service's watchdog: what every plant (the daemon, the bench's socket loops) runs.
    pub fn for_setup(
        setup: &rtdrive_control::Setup,
        watchdog_periods: u32,
        realtime: bool,
    ) -> Self {
        CoreConfig {
            period: Period::from_rate(setup.rate_hz),
            steps: setup.steps,
            watchdog_periods,
            zero: setup.controller.safe_input(),
            divergence_scale: rtdrive_control::sim::divergence_scale(&setup.initial_state),
            realtime,
            incarnation: 1,
            limits: setup.limits,
            latched_fault: None,
            origin: crate::controller::DEFAULT_ORIGIN,
            stop: StopConfig::for_setup(setup, crate::controller::DEFAULT_REST_WHEEL_SPEED),
        }
    }
}

/// Counters of a run, as reported in `plant.json`.
///
/// Invariants: `commands + missing_commands == periods`; `watchdog_periods_zeroed <=
/// missing_commands`; `ticks + skipped_ticks == periods + 1` (tick 0 advances nothing) for a run
/// that ended at a tick — completed, diverged or stopped by a signal — and one more tick when a
/// fault added a final sample; every command received before the end is counted once more, as
/// applied (`commands`), `superseded_commands`, `late_commands`, `invalid_commands` or
/// `controller_left`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Counters {
    /// States published (tick 0 and the final `END_OF_RUN` state included).
    pub ticks: u64,
    /// Periods the plant advanced (`steps` for a complete run).
    pub periods: u64,
    /// Periods advanced under a fresh command.
    pub commands: u64,
    /// Commands that answered an older state or arrived after their tick (not applied).
    pub late_commands: u64,
    /// Periods without a fresh command (held input or watchdog zero).
    pub missing_commands: u64,
    /// Times the watchdog tripped (once per run of missing periods that reached the limit).
    pub watchdog_trips: u64,
    /// Periods advanced under the watchdog (its controlled stop).
    pub watchdog_periods_zeroed: u64,
    /// Every command received.
    pub commands_received: u64,
    /// Fresh commands replaced by a newer fresh one before their tick.
    pub superseded_commands: u64,
    /// Commands rejected (non-finite, unknown or foreign kind, answering an unpublished state).
    pub invalid_commands: u64,
    /// Commands announcing that the controller left ([`WheelTorqueCommand::LEAVING`]): the
    /// input became zero at once.
    pub controller_left: u64,
    /// Ticks the real-time grid skipped after a stall (their periods are still advanced).
    pub skipped_ticks: u64,
    /// Failed state-event notifications.
    pub notify_errors: u64,
    /// Listen-window waits that returned only after the next tick was due (the wait's
    /// lateness after the window's close exceeded the guard, or the thread stalled).
    pub listen_overruns: u64,
    /// Commands rejected because they answer another plant incarnation (a controller still
    /// answering the previous plant process); counted in `invalid_commands` too.
    pub other_incarnation_commands: u64,
    /// Commands rejected because another than the paired controller sent them
    /// ([`WheelTorqueCommand::origin`]); counted in `invalid_commands` too.
    pub other_origin_commands: u64,
    /// The tick that ended the first period run under a fresh command: how many periods it
    /// took this plant to get control (after a restart: how fast control resumed).
    pub first_command_tick: Option<u64>,
    /// Periods advanced with a latched fault (no command applied).
    pub faulted_periods: u64,
    /// Resets tried ([`WheelTorqueCommand::RESET`] with a fault latched), and those that
    /// cleared it.
    pub resets_tried: u64,
    pub resets_cleared: u64,
    /// States published with an external pose ([`StateSample::POSE_EXTERNAL`]: a hardware
    /// bridge fed by `rtdrive/<instance>/pose`; always 0 for a simulator).
    pub external_pose_states: u64,
    /// Command poll windows entered (realtime clock with a command poll window).
    pub command_polls: u64,
    /// Poll windows that ended with the command answering the state (the others ended in the
    /// blocking listen).
    pub command_poll_hits: u64,
    /// Time spent polling, over all windows, ns: the CPU the windows cost.
    pub command_poll_ns: u64,
    /// Controlled stops begun (the end of the run's included).
    pub stops: u64,
    /// Periods the controlled stop commanded the drives (settling after the end included).
    pub stop_periods: u64,
    /// Periods advanced after the end of the run, to bring the robot to rest before its torque
    /// went off (not in `periods`).
    pub settle_periods: u64,
    /// Times torque went off at rest while the run went on (`[stop] torque_off_after_s`), and
    /// times it came back on because the robot started to roll.
    pub torque_off_at_rest: u64,
    pub torque_back_on: u64,
}

/// The last controlled stop, for `plant.json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StopRecord {
    /// Why it began.
    pub cause: StopCause,
    /// The tick it began at.
    pub began_tick: u64,
    /// Speeds it began from, by the wheels.
    pub v0: f64,
    pub omega0: f64,
    /// Where its profile brings the robot, from where it began, m.
    pub planned_m: f64,
    /// The distance the wheels rolled since it began (to rest, once `at_rest`), m, and the
    /// heading they turned, rad.
    pub travelled_m: f64,
    pub turned_rad: f64,
    /// Periods from its beginning to rest (`None`: not at rest yet).
    pub periods_to_rest: Option<u64>,
    /// The robot came to rest.
    pub at_rest: bool,
    /// It ended with the run's end: torque off at rest (or after `settle_max_s` regardless).
    pub torque_off: bool,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EndReason {
    /// All `steps` periods ran.
    Completed,
    /// The state became non-finite or exploded.
    Diverged,
    /// SIGTERM/SIGINT/SIGHUP.
    Signal,
    /// A runtime fault (backend or IPC).
    Failed,
}

impl EndReason {
    /// Whether the run itself is over (a controller ends with it), as opposed to this plant
    /// process stopping early ([`StateSample::STOPPED_EARLY`]).
    pub fn run_is_over(self) -> bool {
        matches!(self, EndReason::Completed | EndReason::Diverged)
    }
}

impl EndReason {
    /// snake_case name.
    pub fn as_str(self) -> &'static str {
        match self {
            EndReason::Completed => "completed",
            EndReason::Diverged => "diverged",
            EndReason::Signal => "signal",
            EndReason::Failed => "failed",
        }
    }
}

/// Something the log should say, from the RT thread (`Copy`, formatted on the non-RT thread).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlantEvent {
    /// Tick 0 is at `first_tick_ns` (`CLOCK_MONOTONIC`).
    Started {
        /// Planned time of tick 0.
        first_tick_ns: u64,
    },
    /// The watchdog tripped at `tick`: zero input from now on.
    WatchdogTripped {
        /// Tick whose period is the first zeroed one.
        tick: u64,
        /// Periods without a fresh command so far.
        missing: u32,
    },
    /// Fresh commands are back at `tick` after `zeroed` zeroed periods.
    WatchdogCleared {
        /// Tick of the first fresh period.
        tick: u64,
        /// Periods the trip zeroed.
        zeroed: u64,
    },
    /// A late command.
    LateCommand {
        /// Newest published state when it arrived.
        published: u64,
        /// The state it answers.
        answers_seq: u64,
        /// `t_recv − t_pub` of the answered state, when known and this is its first answer.
        latency_ns: Option<u64>,
    },
    /// A rejected command.
    InvalidCommand {
        /// Newest published state when it arrived.
        published: u64,
        /// The command's `seq`.
        seq: u64,
        /// Why.
        reason: CommandReject,
    },
    /// The grid skipped `ticks` ticks before `tick` (a stall of the loop thread).
    Skipped {
        /// The tick reached.
        tick: u64,
        /// Ticks skipped.
        ticks: u64,
    },
    /// Waking the controller for a published state failed (the transport's error is counted in
    /// `notify_errors`).
    NotifyFailed {
        /// The tick.
        tick: u64,
    },
    /// The state diverged at simulated time `t_s`.
    Diverged {
        /// The tick.
        tick: u64,
        /// Simulated time.
        t_s: f64,
    },
    /// The controller announced it is leaving (command `seq`): zero input from now on.
    ControllerLeft {
        /// The command's `seq`.
        seq: u64,
    },
    /// A fault latched at `tick`: no command is applied until a reset clears it.
    FaultLatched {
        /// The tick (0: at start).
        tick: u64,
        /// Its cause.
        cause: FaultCause,
        /// The drives were switched off (stop category 0).
        torque_off: bool,
    },
    /// An operator's reset cleared the latched fault at `tick`.
    FaultCleared {
        /// The tick.
        tick: u64,
        /// The cause that was latched.
        cause: FaultCause,
    },
    /// A reset found the cause still present.
    ResetFailed {
        /// The tick.
        tick: u64,
        /// The cause still latched.
        cause: FaultCause,
        /// The backend's error, when enabling the drives failed.
        error: Option<BackendError>,
    },
    /// The run ended.
    Ended {
        /// Last published sequence number.
        seq: u64,
        /// Why.
        reason: EndReason,
    },
    /// A controlled stop began at `tick`, from speeds (v, ω).
    StopBegan {
        tick: u64,
        cause: StopCause,
        v: f64,
        omega: f64,
    },
    /// The stopped robot came to rest at `tick`, `travelled_m` from where the stop began
    /// (`planned_m` the profile's distance).
    AtRest {
        tick: u64,
        cause: StopCause,
        travelled_m: f64,
        planned_m: f64,
    },
    /// A law command ended the stop at `tick`.
    StopLeft { tick: u64 },
    /// Torque went off at rest (`[stop] torque_off_after_s`), or came back on (`on`) because
    /// the robot started to roll or a law command came.
    TorqueAtRest { tick: u64, on: bool },
    /// The end of the run left the robot with torque off, `at_rest` or not (after
    /// `settle_max_s`).
    Settled {
        periods: u64,
        at_rest: bool,
        travelled_m: f64,
    },
}

/// Live values the non-RT thread reads for `PlantStatus` (relaxed atomics, written once per tick).
#[derive(Debug, Default)]
pub struct SharedStatus {
    ticks: AtomicU64,
    commands: AtomicU64,
    late_commands: AtomicU64,
    watchdog_trips: AtomicU64,
    sim_time_bits: AtomicU64,
    watchdog_active: AtomicBool,
    ended: AtomicBool,
    fault: AtomicU32,
    torque_off: AtomicBool,
    stopping: AtomicBool,
    standstill: AtomicBool,
}

/// A snapshot of [`SharedStatus`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StatusSnapshot {
    /// States published.
    pub ticks: u64,
    /// Fresh commands applied.
    pub commands: u64,
    /// Late commands.
    pub late_commands: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
    /// Simulated time of the last state, s.
    pub sim_time_s: f64,
    /// The watchdog is zeroing the input now.
    pub watchdog_active: bool,
    /// The run is over.
    pub ended: bool,
    /// The latched fault, if any.
    pub fault: Option<FaultCause>,
    /// The drives are without torque.
    pub torque_off: bool,
    /// The plant's controlled stop commands the drives.
    pub stopping: bool,
    /// The robot is held at rest.
    pub standstill: bool,
}

impl SharedStatus {
    /// Reads every value.
    pub fn snapshot(&self) -> StatusSnapshot {
        StatusSnapshot {
            ticks: self.ticks.load(Ordering::Relaxed),
            commands: self.commands.load(Ordering::Relaxed),
            late_commands: self.late_commands.load(Ordering::Relaxed),
            watchdog_trips: self.watchdog_trips.load(Ordering::Relaxed),
            sim_time_s: f64::from_bits(self.sim_time_bits.load(Ordering::Relaxed)),
            watchdog_active: self.watchdog_active.load(Ordering::Relaxed),
            ended: self.ended.load(Ordering::Relaxed),
            fault: match FaultCause::try_from(self.fault.load(Ordering::Relaxed)) {
                Ok(FaultCause::None) => None,
                Ok(c) => Some(c),
                Err(_) => Some(FaultCause::DriveFault),
            },
            torque_off: self.torque_off.load(Ordering::Relaxed),
            stopping: self.stopping.load(Ordering::Relaxed),
            standstill: self.standstill.load(Ordering::Relaxed),
        }
    }
}

/// One period as the plant ran it, for the recording: pushed per period when a tick log is
/// attached ([`PlantCore::set_tick_log`]). Small and `Copy`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickLog {
    /// The period's end tick j (the state published next has `seq = tick`).
    pub tick: u64,
    /// When the tick began, `CLOCK_MONOTONIC` ns.
    pub t_ns: u64,
    /// Plant time at the end of the period, s.
    pub sim_time_s: f64,
    /// The input applied over the period (its `components`).
    pub input: [f64; 2],
    /// Its `CommandKind` code.
    pub kind: u32,
    /// `seq` of the command applied or held (0: none, or the watchdog's zero).
    pub command_seq: u64,
    /// How the input was chosen.
    pub choice: TickChoice,
    /// Consecutive periods without a fresh command, this one included.
    pub missing_periods: u32,
    /// When the fresh command applied over the period was received, `CLOCK_MONOTONIC` ns
    /// (0: no fresh command).
    pub received_ns: u64,
    /// Its end-to-end latency: received − the publication of the state it answers, ns (0: no
    /// fresh command).
    pub end_to_end_ns: u64,
    /// Wake-up lateness of the tick that advanced this period (actual − planned release), on
    /// the tick's last period only: the one whose state it publishes, as the loop's histogram
    /// counts it (`None` for the earlier periods of a catch-up).
    pub wake_lateness_ns: Option<u64>,
    /// The bus round trip that measured this period's state (a hardware bridge; `None` for a
    /// simulator or a period not measured).
    pub bus_rtt_ns: Option<u64>,
}

/// How the input of a period was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TickChoice {
    Fresh,
    Held,
    WatchdogZero,
    /// A fault is latched: the zero input, whatever the commands said.
    Faulted,
}

/// What [`PlantCore::tick`] produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// The state to publish (`t_pub_ns` still 0: the driver stamps it).
    pub sample: StateSample,
    /// Set when this state ends the run (`END_OF_RUN` is already in its flags).
    pub end: Option<EndReason>,
}

/// The input chosen for one period.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Choice {
    Fresh(PlantInput),
    Hold(PlantInput),
    Zero,
    /// A latched fault: zero input (the commands are still counted as they came).
    Faulted,
}

/// The plant loop's logic. See the [module docs](self).
pub struct PlantCore<B: PlantBackend> {
    cfg: CoreConfig,
    backend: B,
    info: BackendInfo,
    records: Producer<CycleRecord>,
    events: Producer<PlantEvent>,
    ticks: Option<Producer<TickLog>>,
    shared: Arc<SharedStatus>,
    counters: Counters,
    started: bool,
    /// Release index of tick 0 (the ticker may have skipped before the first release).
    index_offset: Option<u64>,
    /// Newest published state's seq, and its publication time.
    published: Option<u64>,
    t_pub: u64,
    prev_t_pub: u64,
    /// Whether the newest / the previous state already got an answer (for e2e).
    answered: bool,
    prev_answered: bool,
    /// Release of the tick being run, then published.
    release: Release,
    tick_start_ns: u64,
    /// Record of the newest published tick (e2e is filled in when its answer arrives).
    pending: Option<CycleRecord>,
    /// The newest sample and its simulated time (periods · dt).
    sample: Sample,
    s: f64,
    fresh: Option<PlantInput>,
    fresh_seq: u64,
    /// Receive time of the fresh command and publish time of the state it answers.
    fresh_received: (u64, u64),
    held: PlantInput,
    held_seq: u64,
    missing_run: u32,
    tripped: bool,
    zeroed_in_trip: u64,
    timed_out: bool,
    stop_requested: Option<EndReason>,
    end: Option<EndReason>,
    diverged_at: Option<f64>,
    first_tick_ns: Option<u64>,
    /// The latched fault: no command is applied while it is set.
    fault: Option<FaultCause>,
    /// The drives are switched off (a fault that leaves no working drive).
    torque_off: bool,
    /// Period count at the last reset attempt (attempts are spaced by [`RESET_SPACING`]).
    last_reset_attempt: Option<u64>,
    /// The fresh command asks for a stop, and why; the command in force does.
    fresh_stop: Option<StopCause>,
    held_stop: Option<StopCause>,
    /// The controlled stop in progress.
    stop: Option<PlantStop>,
    /// Its record (the last stop's, once it ended).
    stop_record: Option<StopRecord>,
    /// Consecutive periods at rest under the stop.
    rest_periods: u64,
    /// The stop's robot has been at rest for [`REST_CONFIRM_S`]: it is held (`STANDSTILL`)
    /// until the stop ends.
    standstill: bool,
    /// Torque off at rest (`[stop] torque_off_after_s`; the stop goes on when it comes back).
    parked: bool,
    /// The end of the run has left the robot (torque off).
    settled: bool,
    /// The sample that ended the run (what `last_sample` reports after it).
    final_sample: Option<(Sample, f64)>,
}

/// Periods between two attempts of a pending reset (the controller asks every period for up
/// to a second; a drive re-enabled on the bus must not be hammered).
const RESET_SPACING: u64 = 100;

impl<B: PlantBackend> PlantCore<B> {
    /// A core driving `backend`; `records`/`events` are the RT ends of the rings to the non-RT
    /// thread, `shared` its live status.
    pub fn new(
        cfg: CoreConfig,
        backend: B,
        records: Producer<CycleRecord>,
        events: Producer<PlantEvent>,
        shared: Arc<SharedStatus>,
    ) -> Self {
        let info = backend.info();
        PlantCore {
            cfg,
            backend,
            info,
            records,
            events,
            ticks: None,
            shared,
            counters: Counters::default(),
            started: false,
            index_offset: None,
            published: None,
            t_pub: 0,
            prev_t_pub: 0,
            answered: false,
            prev_answered: false,
            release: Release::default(),
            tick_start_ns: 0,
            pending: None,
            sample: Sample {
                t_s: 0.0,
                measured_ns: None,
                state: rtdrive_control::PlantState {
                    x: 0.0,
                    y: 0.0,
                    theta: 0.0,
                    v: 0.0,
                    omega: 0.0,
                },
                wheel_speeds: [0.0; 2],
                wheel_angles: [0.0; 2],
                validity: Default::default(),
                pose_external: false,
                bus_round_trip_ns: None,
            },
            s: 0.0,
            fresh: None,
            fresh_seq: 0,
            fresh_received: (0, 0),
            held: cfg.zero,
            held_seq: 0,
            missing_run: 0,
            tripped: false,
            zeroed_in_trip: 0,
            timed_out: false,
            stop_requested: None,
            end: None,
            diverged_at: None,
            first_tick_ns: None,
            fault: None,
            torque_off: false,
            last_reset_attempt: None,
            fresh_stop: None,
            held_stop: None,
            stop: None,
            stop_record: None,
            rest_periods: 0,
            standstill: false,
            parked: false,
            settled: false,
            final_sample: None,
        }
    }

    /// Hands one [`TickLog`] per period to `ticks` too (the recording); pushes never block,
    /// drops are counted by the ring.
    pub fn set_tick_log(&mut self, ticks: Producer<TickLog>) {
        self.ticks = Some(ticks);
    }

    /// Starts the backend (before tick 0). A fault latched before this start, or one the
    /// backend finds at start, makes the run start faulted.
    pub fn start(&mut self) -> Result<(), BackendError> {
        let latched = self.cfg.latched_fault;
        let ctx = StartContext {
            period: self.cfg.period,
            realtime: self.cfg.realtime,
            torque_off: latched.is_some_and(FaultCause::leaves_no_drive),
        };
        self.sample = self.backend.start(&ctx)?;
        self.s = 0.0;
        self.started = true;
        if let Some(cause) = latched.or_else(|| self.backend.fault()) {
            self.latch(cause, 0);
        }
        Ok(())
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<FaultCause> {
        self.fault
    }

    /// Latches `cause`: no command applies until a reset clears it; a cause that leaves no
    /// working drive switches the drives off (stop category 0).
    fn latch(&mut self, cause: FaultCause, tick: u64) {
        if self.fault.is_some() {
            return;
        }
        self.fault = Some(cause);
        self.fresh = None;
        self.held = self.cfg.zero;
        self.held_seq = 0;
        if cause.leaves_no_drive() {
            // Stop category 0: no working drive is left to stop with.
            self.backend.disable();
            self.torque_off = true;
            self.end_stop(tick);
        }
        // Otherwise the controlled stop takes over from the next period.
        self.events.push(PlantEvent::FaultLatched {
            tick,
            cause,
            torque_off: self.torque_off,
        });
        self.share();
    }

    /// An operator's reset reached the plant: bring the drives back and clear the fault when its
    /// cause is gone. Attempts are spaced by [`RESET_SPACING`] periods.
    fn try_reset(&mut self) {
        let Some(cause) = self.fault else { return };
        let now = self.counters.periods;
        if self
            .last_reset_attempt
            .is_some_and(|at| now < at + RESET_SPACING)
        {
            return;
        }
        self.last_reset_attempt = Some(now);
        self.counters.resets_tried += 1;
        let tick = self.published.unwrap_or(0);
        if self.torque_off {
            if let Err(e) = self.backend.enable() {
                self.events.push(PlantEvent::ResetFailed {
                    tick,
                    cause,
                    error: Some(e),
                });
                return;
            }
            self.torque_off = false;
        }
        if let Some(still) = self.backend.fault() {
            self.events.push(PlantEvent::ResetFailed {
                tick,
                cause: still,
                error: None,
            });
            self.share();
            return;
        }
        self.fault = None;
        self.counters.resets_cleared += 1;
        self.events.push(PlantEvent::FaultCleared { tick, cause });
        self.share();
    }

    /// Pairs the plant with the controller of `origin` (its [`WheelTorqueCommand::origin`]):
    /// from now on only its commands are applied
    /// ([`UNPAIRED`](crate::controller::UNPAIRED): none). No allocation, no system call.
    pub fn pair_with(&mut self, origin: u64) {
        self.cfg.origin = origin;
    }

    /// The run's parameters (its [`origin`](CoreConfig::origin) as last paired).
    pub fn config(&self) -> &CoreConfig {
        &self.cfg
    }

    /// The backend.
    pub fn backend(&self) -> &B {
        &self.backend
    }

    /// The counters so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// The newest sample and its simulated time; after the end of the run, the sample that
    /// ended it (not what settling the robot measured after).
    pub fn last_sample(&self) -> (Sample, f64) {
        self.final_sample.unwrap_or((self.sample, self.s))
    }

    /// The newest sample the backend gave (after the end of the run, what settling the robot
    /// measured).
    pub fn current_sample(&self) -> Sample {
        self.sample
    }

    /// The controlled stop in progress, if any.
    pub fn stop(&self) -> Option<&PlantStop> {
        self.stop.as_ref()
    }

    /// The last controlled stop (the one in progress, or the last that ended).
    pub fn stop_record(&self) -> Option<StopRecord> {
        self.stop_record
    }

    /// The end of the run has left the robot: at rest and torque off (or after
    /// `settle_max_s`, torque off regardless).
    pub fn settled(&self) -> bool {
        self.settled
    }

    /// Seq of the newest published state.
    pub fn published_seq(&self) -> Option<u64> {
        self.published
    }

    /// Set once the run is over.
    pub fn end(&self) -> Option<EndReason> {
        self.end
    }

    /// Simulated time at which the run diverged.
    pub fn diverged_at(&self) -> Option<f64> {
        self.diverged_at
    }

    /// Planned time of tick 0 (real-time clock).
    pub fn first_tick_ns(&self) -> Option<u64> {
        self.first_tick_ns
    }

    /// Whether a fresh command for the coming period is in hand.
    pub fn has_fresh(&self) -> bool {
        self.fresh.is_some()
    }

    /// Whether a command answering the newest state published has arrived (on time or late).
    pub fn latest_answered(&self) -> bool {
        self.answered
    }

    /// The loop polled for a command for `spent_ns`; `hit`: the state was answered in it.
    pub fn command_polled(&mut self, hit: bool, spent_ns: u64) {
        self.counters.command_polls += 1;
        self.counters.command_poll_hits += u64::from(hit);
        self.counters.command_poll_ns += spent_ns;
    }

    /// Lockstep: the command for the newest state did not come in time; the coming period gets
    /// the zero input and trips the watchdog.
    pub fn lockstep_timeout(&mut self) {
        self.timed_out = true;
    }

    /// Asks for the run to end at the next tick (a signal): that tick advances as usual and its
    /// state carries `END_OF_RUN`, so the final state is a real one, on the grid, with
    /// `sim_time_s = seq · period` like every other.
    pub fn request_end(&mut self, reason: EndReason) {
        self.stop_requested.get_or_insert(reason);
    }

    /// Records the planned time of tick 0 and reports the start.
    pub fn set_first_tick(&mut self, first_tick_ns: u64) {
        self.first_tick_ns = Some(first_tick_ns);
        self.events.push(PlantEvent::Started { first_tick_ns });
    }

    /// A listen-window wait returned after the next tick was due.
    pub fn listen_overrun(&mut self) {
        self.counters.listen_overruns += 1;
    }

    /// A notification of the state event failed.
    pub fn notify_failed(&mut self) {
        self.counters.notify_errors += 1;
        self.events.push(PlantEvent::NotifyFailed {
            tick: self.published.unwrap_or(0),
        });
    }

    /// Classifies a received command; `t_recv_ns` is when it was taken from the subscriber,
    /// `deadline_ns` the planned time of the tick it must beat (`u64::MAX` in lockstep).
    ///
    /// An [`CommandTiming::OnArrival`] backend gets a fresh command at once, hence the `Result`.
    pub fn on_command(
        &mut self,
        cmd: &WheelTorqueCommand,
        t_recv_ns: u64,
        deadline_ns: u64,
    ) -> Result<(), BackendError> {
        self.counters.commands_received += 1;
        if self.end.is_some() {
            return Ok(());
        }
        // Only the paired controller's commands count, its LEAVING too.
        if cmd.origin != self.cfg.origin {
            self.counters.other_origin_commands += 1;
            return self.invalid(
                cmd,
                CommandReject::OtherOrigin {
                    origin: cmd.origin,
                    ours: self.cfg.origin,
                },
            );
        }
        // Leaving zeroes the input whatever incarnation it answers: the safe direction.
        if cmd.flags & WheelTorqueCommand::LEAVING != 0 {
            return self.controller_left(cmd);
        }
        if cmd.incarnation != self.cfg.incarnation {
            self.counters.other_incarnation_commands += 1;
            return self.invalid(
                cmd,
                CommandReject::OtherIncarnation {
                    incarnation: cmd.incarnation,
                    ours: self.cfg.incarnation,
                },
            );
        }
        let Some(published) = self.published else {
            // Nothing published yet: it belongs to another run.
            return self.invalid(
                cmd,
                CommandReject::FutureState {
                    answers_seq: cmd.answers_seq,
                    published: 0,
                },
            );
        };
        if cmd.answers_seq > published {
            return self.invalid(
                cmd,
                CommandReject::FutureState {
                    answers_seq: cmd.answers_seq,
                    published,
                },
            );
        }
        if cmd.flags & WheelTorqueCommand::RESET != 0 {
            self.try_reset();
        }
        let input = match to_plant_input(cmd, self.info.inputs, self.cfg.zero) {
            Ok(u) if self.cfg.limits.enforce(u).1 => {
                return self.invalid(cmd, CommandReject::BeyondLimits)
            }
            Ok(u) => u,
            Err(reason) => return self.invalid(cmd, reason),
        };
        if cmd.answers_seq == published {
            let trusted = cmd.t_publish_ns >= self.t_pub;
            let on_time = t_recv_ns < deadline_ns || (trusted && cmd.t_publish_ns < deadline_ns);
            if on_time {
                if self.fresh.is_some() {
                    self.counters.superseded_commands += 1;
                }
                let stop = stop_asked_by(cmd);
                self.fresh = Some(input);
                self.fresh_stop = stop;
                self.fresh_seq = cmd.seq;
                self.fresh_received = (t_recv_ns, self.t_pub);
                if !self.answered {
                    self.answered = true;
                    if let Some(rec) = &mut self.pending {
                        rec.set_end_to_end_ns(Some(t_recv_ns.saturating_sub(self.t_pub)));
                    }
                }
                // A law's command acts on arrival; a stop is the core's, at the tick (as is a
                // command that must first bring the torque back).
                if self.info.timing == CommandTiming::OnArrival
                    && self.fault.is_none()
                    && stop.is_none()
                    && !self.torque_off
                    && !self.parked
                {
                    self.backend.apply(&input)?;
                }
                return Ok(());
            }
        }
        self.counters.late_commands += 1;
        let latency_ns = if cmd.answers_seq == published && !self.answered {
            self.answered = true;
            Some(t_recv_ns.saturating_sub(self.t_pub))
        } else if cmd.answers_seq + 1 == published && !self.prev_answered && self.prev_t_pub > 0 {
            self.prev_answered = true;
            Some(t_recv_ns.saturating_sub(self.prev_t_pub))
        } else {
            None
        };
        self.events.push(PlantEvent::LateCommand {
            published,
            answers_seq: cmd.answers_seq,
            latency_ns,
        });
        Ok(())
    }

    /// The controller's last command: whatever it carries, the controlled stop runs from the
    /// next tick on (a torque held for `watchdog_periods` after the controller is gone is what
    /// this avoids).
    fn controller_left(&mut self, cmd: &WheelTorqueCommand) -> Result<(), BackendError> {
        self.counters.controller_left += 1;
        // A fresh command of this period that the LEAVING one replaces is counted as superseded,
        // so that every command received is counted once.
        if self.fresh.take().is_some() {
            self.counters.superseded_commands += 1;
        }
        self.held = self.cfg.zero;
        self.held_seq = 0;
        self.held_stop = Some(StopCause::ControllerLeft);
        self.events
            .push(PlantEvent::ControllerLeft { seq: cmd.seq });
        Ok(())
    }

    fn invalid(
        &mut self,
        cmd: &WheelTorqueCommand,
        reason: CommandReject,
    ) -> Result<(), BackendError> {
        self.counters.invalid_commands += 1;
        self.events.push(PlantEvent::InvalidCommand {
            published: self.published.unwrap_or(0),
            seq: cmd.seq,
            reason,
        });
        Ok(())
    }

    /// The input for the period that just ended (steps 1 of the protocol); with a latched fault
    /// the commands are counted as they came but the zero input applies.
    fn choose(&mut self, tick: u64) -> Choice {
        let choice = self.choose_command(tick);
        if self.fault.is_some() {
            self.counters.faulted_periods += 1;
            return Choice::Faulted;
        }
        choice
    }

    fn choose_command(&mut self, tick: u64) -> Choice {
        let timed_out = std::mem::take(&mut self.timed_out);
        if let Some(u) = self.fresh.take() {
            self.counters.commands += 1;
            self.counters.first_command_tick.get_or_insert(tick);
            self.missing_run = 0;
            self.held = u;
            self.held_seq = self.fresh_seq;
            self.held_stop = self.fresh_stop.take();
            if self.tripped {
                self.tripped = false;
                self.events.push(PlantEvent::WatchdogCleared {
                    tick,
                    zeroed: self.zeroed_in_trip,
                });
                self.zeroed_in_trip = 0;
            }
            return Choice::Fresh(u);
        }
        self.counters.missing_commands += 1;
        self.missing_run = self.missing_run.saturating_add(1);
        if timed_out {
            self.missing_run = self.missing_run.max(self.cfg.watchdog_periods);
        }
        if self.missing_run < self.cfg.watchdog_periods {
            return Choice::Hold(self.held);
        }
        if !self.tripped {
            self.tripped = true;
            self.counters.watchdog_trips += 1;
            self.events.push(PlantEvent::WatchdogTripped {
                tick,
                missing: self.missing_run,
            });
        }
        self.counters.watchdog_periods_zeroed += 1;
        self.zeroed_in_trip += 1;
        Choice::Zero
    }

    /// Advances over one period under the chosen input (`late`: a period of a stall that later
    /// periods of this tick follow); returns true if the state diverged.
    fn advance_one(&mut self, tick: u64, late: bool) -> Result<bool, BackendError> {
        let choice = self.choose(tick);
        let stop = match choice {
            Choice::Fresh(_) | Choice::Hold(_) => self.held_stop,
            Choice::Zero => Some(StopCause::Watchdog),
            Choice::Faulted => Some(StopCause::Fault),
        };
        let zero = self.cfg.zero;
        let (input, apply_now) = if self.torque_off {
            (zero, false)
        } else if let Some(cause) = stop {
            match self.stop_input(tick, cause) {
                Some(u) => (u, true),
                None => (zero, false), // torque off at rest
            }
        } else {
            let u = match choice {
                Choice::Fresh(u) | Choice::Hold(u) => u,
                Choice::Zero | Choice::Faulted => zero,
            };
            self.end_stop(tick);
            let unparked = self.parked;
            if self.parked {
                self.torque_back_on(tick);
            }
            // Bringing the torque back may have failed (a fault latched).
            let drives = !self.torque_off && !self.parked && self.fault.is_none();
            let at_tick = self.info.timing == CommandTiming::AtTick || unparked;
            (if drives { u } else { zero }, drives && at_tick)
        };
        if apply_now {
            self.backend.apply(&input)?;
        }
        if late {
            self.backend.advance_late(self.cfg.period)?;
        } else {
            self.backend.advance(self.cfg.period)?;
        }
        self.sample = self.backend.sample()?;
        self.after_sample(tick);
        self.counters.periods += 1;
        self.s = self.counters.periods as f64 * self.cfg.period.s;
        if let Some(ticks) = &mut self.ticks {
            let (how, seq) = match choice {
                Choice::Fresh(_) => (TickChoice::Fresh, self.held_seq),
                Choice::Hold(_) => (TickChoice::Held, self.held_seq),
                Choice::Zero => (TickChoice::WatchdogZero, 0),
                Choice::Faulted => (TickChoice::Faulted, 0),
            };
            let (received_ns, end_to_end_ns) = match choice {
                Choice::Fresh(_) => {
                    let (recv, state_pub) = self.fresh_received;
                    (recv, recv.saturating_sub(state_pub))
                }
                _ => (0, 0),
            };
            ticks.push(TickLog {
                tick,
                t_ns: self.tick_start_ns,
                sim_time_s: self.s,
                input: input.components(),
                kind: crate::command::command_kind_of(&input) as u32,
                command_seq: seq,
                choice: how,
                missing_periods: self.missing_run,
                received_ns,
                end_to_end_ns,
                wake_lateness_ns: (!late).then_some(self.release.lateness_ns()),
                bus_rtt_ns: self.sample.bus_round_trip_ns,
            });
        }
        let diverged =
            rtdrive_control::sim::diverged(&self.sample.state, self.cfg.divergence_scale);
        Ok(diverged)
    }

    /// One tick (`rel` from the ticker, or made up by the lockstep driver): pushes the previous
    /// tick's record, advances over every period since the newest published state, and returns
    /// the state to publish.
    pub fn tick(&mut self, rel: &Release) -> Result<Tick, BackendError> {
        self.tick_start_ns = rtdrive_rt::monotonic_now_ns();
        if !self.started {
            return Err(BackendError::NotStarted);
        }
        self.release = *rel;
        if let Some(rec) = self.pending.take() {
            self.records.push(rec);
        }
        let offset = *self.index_offset.get_or_insert(rel.index);
        let index = rel.index.saturating_sub(offset).min(self.cfg.steps);
        let mut end = None;
        if let Some(last) = self.published {
            let periods = index.saturating_sub(last).max(1);
            if periods > 1 {
                self.counters.skipped_ticks += periods - 1;
                self.events.push(PlantEvent::Skipped {
                    tick: last + periods,
                    ticks: periods - 1,
                });
            }
            for k in 0..periods {
                if self.counters.periods >= self.cfg.steps {
                    break;
                }
                let tick = self.counters.periods + 1;
                if self.advance_one(tick, k + 1 < periods)? {
                    self.diverged_at = Some(self.s);
                    self.events.push(PlantEvent::Diverged { tick, t_s: self.s });
                    end = Some(EndReason::Diverged);
                    break;
                }
            }
            if end.is_none() && self.counters.periods >= self.cfg.steps {
                end = Some(EndReason::Completed);
            }
        }
        if end.is_none() {
            end = self.stop_requested;
        }
        let seq = self.counters.periods;
        let mut flags = self.sample.validity.flags();
        if self.info.simulated {
            flags |= StateSample::SIMULATED;
        }
        if self.sample.pose_external {
            flags |= StateSample::POSE_EXTERNAL;
            self.counters.external_pose_states += 1;
        }
        if let Some(cause) = self.fault {
            flags |= StateSample::fault_flags(cause);
        }
        if self.standstill {
            flags |= StateSample::STANDSTILL;
        }
        if let Some(reason) = end {
            flags |= StateSample::END_OF_RUN;
            if !reason.run_is_over() {
                flags |= StateSample::STOPPED_EARLY;
            }
            self.end = end;
            self.final_sample = Some((self.sample, self.s));
        }
        Ok(Tick {
            sample: self.state_sample(seq, flags),
            end,
        })
    }

    fn state_sample(&self, seq: u64, flags: u32) -> StateSample {
        let st = &self.sample.state;
        StateSample {
            seq,
            t_pub_ns: 0,
            sim_time_s: self.s,
            x: st.x,
            y: st.y,
            theta: st.theta,
            v: st.v,
            omega: st.omega,
            wheel_speed_r: self.sample.wheel_speeds[0],
            wheel_speed_l: self.sample.wheel_speeds[1],
            flags,
            incarnation: self.cfg.incarnation,
        }
    }

    /// The driver published `sample` at `t_pub_ns`.
    pub fn published(&mut self, sample: &StateSample, t_pub_ns: u64) {
        self.published = Some(sample.seq);
        self.prev_t_pub = self.t_pub;
        self.t_pub = t_pub_ns;
        self.prev_answered = self.answered;
        self.answered = false;
        self.counters.ticks += 1;
        let mut rec = CycleRecord::from_release(&self.release);
        rec.index = sample.seq;
        rec.set_compute(self.tick_start_ns, t_pub_ns);
        rec.set_cycle_end(t_pub_ns);
        rec.set_bus_rtt_ns(self.sample.bus_round_trip_ns);
        self.pending = Some(rec);
        if let Some(reason) = self.end {
            self.finish_records(sample.seq, reason);
        }
        self.share();
    }

    /// Ends the run at once after a failure: returns the final state to publish — the next seq
    /// at the next period's time, so the sequence stays consistent, with `END_OF_RUN` and
    /// `STOPPED_EARLY`, the fault's cause when it is one (`fault`), and *no* validity flags
    /// (nothing was measured for that time). A backend's fault (`fault` set) leaves no working
    /// drive: torque goes off at once. Any other failure (the transport's) leaves the drives to
    /// [`settle`](Self::settle). A signal ends the run through
    /// [`request_end`](Self::request_end) instead.
    pub fn finish(&mut self, reason: EndReason, fault: Option<FaultCause>) -> StateSample {
        self.end = Some(reason);
        self.final_sample = Some((self.sample, self.s));
        if let Some(cause) = fault {
            self.latch(cause, self.published.map_or(0, |s| s + 1));
            self.backend.shutdown();
            self.settled = true;
        }
        let seq = self.published.map_or(0, |s| s + 1);
        let mut flags = StateSample::END_OF_RUN | StateSample::STOPPED_EARLY;
        if let Some(cause) = self.fault {
            flags |= StateSample::fault_flags(cause);
        }
        if self.info.simulated {
            flags |= StateSample::SIMULATED;
        }
        let mut sample = self.state_sample(seq, flags);
        sample.sim_time_s = seq as f64 * self.cfg.period.s;
        sample
    }

    /// Marks the run failed when the final state could not be published (the drives are left
    /// to [`settle`](Self::settle)).
    pub fn abandon(&mut self, reason: EndReason) {
        self.end = Some(reason);
        self.final_sample.get_or_insert((self.sample, self.s));
        if let Some(rec) = self.pending.take() {
            self.records.push(rec);
        }
        self.events.push(PlantEvent::Ended {
            seq: self.published.unwrap_or(0),
            reason,
        });
        self.share();
    }

    fn finish_records(&mut self, seq: u64, reason: EndReason) {
        if let Some(rec) = self.pending.take() {
            self.records.push(rec);
        }
        self.events.push(PlantEvent::Ended { seq, reason });
    }

    fn share(&self) {
        let s = &self.shared;
        let c = &self.counters;
        s.ticks.store(c.ticks, Ordering::Relaxed);
        s.commands.store(c.commands, Ordering::Relaxed);
        s.late_commands.store(c.late_commands, Ordering::Relaxed);
        s.watchdog_trips.store(c.watchdog_trips, Ordering::Relaxed);
        s.sim_time_bits.store(self.s.to_bits(), Ordering::Relaxed);
        s.watchdog_active.store(self.tripped, Ordering::Relaxed);
        s.ended.store(self.end.is_some(), Ordering::Relaxed);
        s.fault
            .store(self.fault.map_or(0, |c| c as u32), Ordering::Relaxed);
        s.torque_off
            .store(self.torque_off || self.parked, Ordering::Relaxed);
        s.stopping.store(self.stop.is_some(), Ordering::Relaxed);
        s.standstill.store(self.standstill, Ordering::Relaxed);
    }

    /// The controlled stop's input for the coming period (`cause`: why a stop is asked for);
    /// begins one when none is in progress. `None`: the torque is off at rest.
    fn stop_input(&mut self, tick: u64, cause: StopCause) -> Option<PlantInput> {
        if self.stop.is_none() {
            let st = PlantStop::begin(
                &self.cfg.stop,
                self.info.geometry,
                self.cfg.period.s,
                &self.sample,
                cause,
            );
            let m = *st.start();
            self.counters.stops += 1;
            self.rest_periods = 0;
            self.standstill = false;
            self.stop_record = Some(StopRecord {
                cause,
                began_tick: tick,
                v0: m.v,
                omega0: m.omega,
                planned_m: 0.0,
                travelled_m: 0.0,
                turned_rad: 0.0,
                periods_to_rest: None,
                at_rest: false,
                torque_off: false,
            });
            self.events.push(PlantEvent::StopBegan {
                tick,
                cause,
                v: m.v,
                omega: m.omega,
            });
            self.stop = Some(st);
        }
        if self.parked {
            return None;
        }
        let st = self.stop.as_mut()?;
        self.counters.stop_periods += 1;
        Some(st.input(&self.sample).0)
    }

    /// A law command ends the stop in progress.
    fn end_stop(&mut self, tick: u64) {
        if self.stop.take().is_some() {
            self.rest_periods = 0;
            self.standstill = false;
            self.events.push(PlantEvent::StopLeft { tick });
        }
    }

    /// Torque back on after a rest with it off; a drive that cannot be brought back latches a
    /// fault.
    fn torque_back_on(&mut self, tick: u64) {
        match self.backend.enable() {
            Ok(()) => {
                self.parked = false;
                self.counters.torque_back_on += 1;
                self.events
                    .push(PlantEvent::TorqueAtRest { tick, on: true });
            }
            Err(e) => {
                self.parked = false;
                self.latch(e.fault_cause(), tick);
                if !self.torque_off {
                    self.backend.disable();
                    self.torque_off = true;
                }
            }
        }
    }

    /// Periods of rest under the stop, torque off after `torque_off_after_s` at rest, back on
    /// when a parked robot starts to roll.
    fn after_sample(&mut self, tick: u64) {
        let Some(st) = &self.stop else { return };
        if st.at_rest(&self.sample) {
            self.rest_periods += 1;
        } else {
            self.rest_periods = 0;
        }
        let confirm = rest_confirm_periods(self.cfg.period);
        if self.rest_periods >= confirm {
            self.standstill = true;
        }
        if let Some(rec) = &mut self.stop_record {
            let [d, psi] = st.travel();
            if rec.periods_to_rest.is_none() {
                rec.travelled_m = d;
                rec.turned_rad = psi;
                rec.planned_m = st.planned_travel()[0];
            }
            if self.rest_periods == confirm && rec.periods_to_rest.is_none() {
                // At rest since `confirm` periods: the stop ended then.
                let periods = (tick - rec.began_tick + 1).saturating_sub(confirm);
                rec.periods_to_rest = Some(periods);
                rec.at_rest = true;
                self.events.push(PlantEvent::AtRest {
                    tick,
                    cause: rec.cause,
                    travelled_m: d,
                    planned_m: rec.planned_m,
                });
            }
        }
        if self.parked && !st.at_rest(&self.sample) {
            // It rolls with its torque off (a slope, a push): hold it again, from where it is.
            self.torque_back_on(tick);
            self.standstill = false;
            self.rest_periods = 0;
            if let Some(st) = &mut self.stop {
                *st = PlantStop::begin(
                    &self.cfg.stop,
                    self.info.geometry,
                    self.cfg.period.s,
                    &self.sample,
                    st.cause(),
                );
            }
        } else if let Some(after) = self.cfg.stop.torque_off_after_s {
            let at_rest_s = self.rest_periods as f64 * self.cfg.period.s;
            if !self.parked && at_rest_s >= after {
                self.backend.disable();
                self.parked = true;
                self.counters.torque_off_at_rest += 1;
                self.events
                    .push(PlantEvent::TorqueAtRest { tick, on: false });
            }
        }
    }

    /// Torque off now, for good (a backend error while settling).
    pub fn shutdown_now(&mut self) {
        self.backend.shutdown();
        self.settled = true;
        self.share();
    }

    /// After the end of the run: one period of the controlled stop (the run's stop goes on, or
    /// one begins), until the robot has been at rest for [`REST_CONFIRM_S`]; then its torque
    /// goes off (`shutdown`) — also after `[stop] settle_max_s` without rest. Returns `true`
    /// once the robot is left. Nothing is published: the run is over; the periods count in
    /// `settle_periods`, not `periods`.
    pub fn settle(&mut self) -> Result<bool, BackendError> {
        if self.settled {
            return Ok(true);
        }
        let tick = self.published.unwrap_or(0) + 1 + self.counters.settle_periods;
        let max = (self.cfg.stop.settle_max_s / self.cfg.period.s).ceil() as u64;
        let confirm = rest_confirm_periods(self.cfg.period);
        let done =
            self.torque_off || self.rest_periods >= confirm || self.counters.settle_periods >= max;
        if done {
            let at_rest = self.rest_periods >= confirm;
            self.backend.shutdown();
            self.settled = true;
            let travelled_m = self.stop.as_ref().map_or(0.0, |st| st.travel()[0]);
            if let Some(rec) = &mut self.stop_record {
                rec.torque_off = true;
            }
            self.events.push(PlantEvent::Settled {
                periods: self.counters.settle_periods,
                at_rest,
                travelled_m,
            });
            self.share();
            return Ok(true);
        }
        self.counters.settle_periods += 1;
        // A stop in progress goes on (its cause stays); otherwise the end of the run begins one.
        if let Some(u) = self.stop_input(tick, StopCause::EndOfRun) {
            self.backend.apply(&u)?;
        }
        self.backend.advance(self.cfg.period)?;
        self.sample = self.backend.sample()?;
        self.after_sample(tick);
        Ok(false)
    }
}

/// Periods of [`REST_CONFIRM_S`] at `period` (at least one).
fn rest_confirm_periods(period: Period) -> u64 {
    ((REST_CONFIRM_S / period.s).ceil() as u64).max(1)
}

/// The stop a command asks for: its controller holds the robot (`Hold`), or its input was stale
/// or invalid (`SafeStop`).
fn stop_asked_by(cmd: &WheelTorqueCommand) -> Option<StopCause> {
    let unsafe_input = WheelTorqueCommand::STALE_INPUT | WheelTorqueCommand::INVALID_INPUT;
    match cmd.control_mode() {
        Ok(ControlMode::Hold) => Some(StopCause::Held),
        Ok(ControlMode::SafeStop) => Some(StopCause::SafeStop),
        _ if cmd.flags & unsafe_input != 0 => Some(StopCause::SafeStop),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::SimulatorBackend;
    use rtdrive_control::plant::PlantModel;
    use rtdrive_control::{PlantState, RobotParams};
    use rtdrive_ipc::CommandKind;
    use rtdrive_rt::{Consumer, Handoff};

    const P: u64 = 1_000_000;

    struct Rig {
        core: PlantCore<SimulatorBackend>,
        records: Consumer<CycleRecord>,
        events: Consumer<PlantEvent>,
        now: u64,
    }

    fn rig(steps: u64, watchdog: u32) -> Rig {
        let robot = RobotParams {
            wheel_radius: 0.1,
            axle_length: 0.5,
            mass: 5.0,
            inertia: 1.0,
        };
        let s0 = PlantState {
            x: 1.0,
            y: 2.0,
            theta: 0.5,
            v: 0.0,
            omega: 0.0,
        };
        let backend = SimulatorBackend::new(robot, PlantModel::Dynamic, s0);
        let (rp, rc) = Handoff::new(64).unwrap().split();
        let (ep, ec) = Handoff::new(64).unwrap().split();
        let cfg = CoreConfig {
            period: Period::from_rate(1000.0),
            steps,
            watchdog_periods: watchdog,
            zero: PlantInput::ForceMoment {
                force: 0.0,
                moment: 0.0,
            },
            divergence_scale: rtdrive_control::sim::divergence_scale(&s0),
            realtime: true,
            incarnation: 1,
            limits: Default::default(),
            latched_fault: None,
            origin: crate::controller::DEFAULT_ORIGIN,
            stop: StopConfig::for_robot(
                &robot,
                PlantInput::ForceMoment {
                    force: 0.0,
                    moment: 0.0,
                },
                0.05,
            ),
        };
        let mut core = PlantCore::new(cfg, backend, rp, ep, Arc::new(SharedStatus::default()));
        core.start().unwrap();
        Rig {
            core,
            records: rc,
            events: ec,
            now: 10 * P,
        }
    }

    impl Rig {
        /// Tick at the grid point `index`; returns the published sample.
        fn tick(&mut self, index: u64) -> Tick {
            let planned = 10 * P + index * P;
            self.now = planned + 20_000;
            let t = self
                .core
                .tick(&Release {
                    index,
                    planned_ns: planned,
                    actual_ns: self.now,
                    skipped: 0,
                })
                .unwrap();
            self.now += 5_000;
            self.core.published(&t.sample, self.now);
            t
        }

        fn command(&mut self, answers: u64, force: f64, after_ns: u64) {
            let t = self.now + after_ns;
            let cmd = WheelTorqueCommand {
                seq: answers + 100,
                answers_seq: answers,
                t_publish_ns: t,
                u: [force, 0.0],
                kind: CommandKind::ForceMoment as u32,
                incarnation: 1,
                ..Default::default()
            };
            let deadline = 10 * P + (answers + 1) * P;
            self.core.on_command(&cmd, t, deadline).unwrap();
        }

        fn events(&mut self) -> Vec<PlantEvent> {
            let mut v = Vec::new();
            self.events.drain(|e| v.push(e));
            v
        }
    }

    /// The simulator, counting which advance the core called.
    struct Counting {
        sim: SimulatorBackend,
        late: u32,
        measured: u32,
    }

    impl PlantBackend for Counting {
        fn name(&self) -> &'static str {
            "counting"
        }
        fn info(&self) -> crate::backend::BackendInfo {
            self.sim.info()
        }
        fn start(&mut self, ctx: &StartContext) -> Result<Sample, BackendError> {
            self.sim.start(ctx)
        }
        fn apply(&mut self, input: &PlantInput) -> Result<(), BackendError> {
            self.sim.apply(input)
        }
        fn advance(&mut self, period: Period) -> Result<(), BackendError> {
            self.measured += 1;
            self.sim.advance(period)
        }
        fn advance_late(&mut self, period: Period) -> Result<(), BackendError> {
            self.late += 1;
            self.sim.advance(period)
        }
        fn sample(&mut self) -> Result<Sample, BackendError> {
            self.sim.sample()
        }
        fn disable(&mut self) {
            self.sim.disable()
        }
        fn enable(&mut self) -> Result<(), BackendError> {
            self.sim.enable()
        }
    }

    /// The simulator whose drives can be off, and whose `enable` fails `refuse` times first.
    struct Drives {
        sim: SimulatorBackend,
        torque_off: bool,
        started_torque_off: bool,
        refuse: u32,
        enables: u32,
    }

    impl PlantBackend for Drives {
        fn name(&self) -> &'static str {
            "drives"
        }
        fn info(&self) -> crate::backend::BackendInfo {
            self.sim.info()
        }
        fn start(&mut self, ctx: &StartContext) -> Result<Sample, BackendError> {
            self.torque_off = ctx.torque_off;
            self.started_torque_off = ctx.torque_off;
            self.sim.start(ctx)
        }
        fn apply(&mut self, input: &PlantInput) -> Result<(), BackendError> {
            assert!(!self.torque_off || input.components() == [0.0, 0.0]);
            self.sim.apply(input)
        }
        fn advance(&mut self, period: Period) -> Result<(), BackendError> {
            self.sim.advance(period)
        }
        fn sample(&mut self) -> Result<Sample, BackendError> {
            self.sim.sample()
        }
        fn disable(&mut self) {
            self.torque_off = true;
            self.sim.disable()
        }
        fn enable(&mut self) -> Result<(), BackendError> {
            self.enables += 1;
            if self.refuse > 0 {
                self.refuse -= 1;
                return Err(BackendError::Fault {
                    axis: "right wheel: overload",
                    code: 0x20,
                    cause: FaultCause::ServoHardwareError,
                });
            }
            self.torque_off = false;
            self.sim.enable()
        }
    }

    fn faulted_rig(latched: FaultCause, refuse: u32) -> (PlantCore<Drives>, Consumer<PlantEvent>) {
        let r = rig(1000, 1000);
        let (rp, _rc) = Handoff::new(4096).unwrap().split();
        let (ep, ec) = Handoff::new(64).unwrap().split();
        let mut cfg = r.core.cfg;
        cfg.latched_fault = Some(latched);
        let backend = Drives {
            sim: r.core.backend.clone(),
            torque_off: false,
            started_torque_off: false,
            refuse,
            enables: 0,
        };
        let mut core = PlantCore::new(cfg, backend, rp, ep, Arc::new(SharedStatus::default()));
        core.start().unwrap();
        (core, ec)
    }

    /// Ticks `core` at `index` and answers the state with a force of `force` (flags `flags`).
    fn tick_and_answer(core: &mut PlantCore<Drives>, index: u64, force: f64, flags: u32) -> Tick {
        let planned = 10 * P + index * P;
        let t = core
            .tick(&Release {
                index,
                planned_ns: planned,
                actual_ns: planned,
                skipped: 0,
            })
            .unwrap();
        core.published(&t.sample, planned + 1_000);
        let cmd = WheelTorqueCommand {
            seq: index + 1,
            answers_seq: t.sample.seq,
            t_publish_ns: planned + 2_000,
            u: [force, 0.0],
            kind: CommandKind::ForceMoment as u32,
            flags,
            incarnation: 1,
            ..Default::default()
        };
        core.on_command(&cmd, planned + 2_000, planned + P).unwrap();
        t
    }

    #[test]
    fn a_fault_latched_before_the_start_keeps_the_drives_off_and_applies_no_command_until_a_reset()
    {
        let (mut core, mut events) = faulted_rig(FaultCause::BusWatchdogTripped, 0);
        assert!(
            core.backend().started_torque_off,
            "brought up without torque"
        );
        for k in 0..20 {
            let t = tick_and_answer(&mut core, k, 3.0, 0);
            assert_eq!(t.sample.fault(), Some(FaultCause::BusWatchdogTripped));
            assert_eq!(t.sample.v, 0.0, "no command moved the robot");
        }
        let c = core.counters();
        assert_eq!((c.commands, c.faulted_periods), (19, 19));
        // The operator's reset reaches the plant: drives back, fault cleared, commands apply.
        tick_and_answer(&mut core, 20, 0.0, WheelTorqueCommand::RESET);
        assert_eq!(core.fault(), None);
        assert!(!core.backend().torque_off);
        for k in 21..30 {
            tick_and_answer(&mut core, k, 3.0, 0);
        }
        let t = tick_and_answer(&mut core, 30, 3.0, 0);
        assert_eq!(t.sample.fault(), None);
        assert!(t.sample.v > 0.0, "commands apply again");
        let mut seen = Vec::new();
        events.drain(|e| seen.push(e));
        assert!(matches!(
            seen.as_slice(),
            [
                PlantEvent::FaultLatched {
                    tick: 0,
                    cause: FaultCause::BusWatchdogTripped,
                    torque_off: true
                },
                PlantEvent::FaultCleared { .. }
            ]
        ));
    }

    #[test]
    fn a_reset_that_cannot_bring_the_drives_back_keeps_the_fault_and_retries_only_after_its_spacing(
    ) {
        let (mut core, mut events) = faulted_rig(FaultCause::ServoHardwareError, 1);
        tick_and_answer(&mut core, 0, 0.0, 0);
        for k in 1..=RESET_SPACING {
            tick_and_answer(&mut core, k, 0.0, WheelTorqueCommand::RESET);
        }
        assert_eq!(core.backend().enables, 1, "one attempt per spacing");
        assert_eq!(core.fault(), Some(FaultCause::ServoHardwareError));
        tick_and_answer(&mut core, RESET_SPACING + 1, 0.0, WheelTorqueCommand::RESET);
        assert_eq!(core.backend().enables, 2);
        assert_eq!(core.fault(), None);
        let c = core.counters();
        assert_eq!((c.resets_tried, c.resets_cleared), (2, 1));
        let mut failed = 0;
        events.drain(|e| failed += u32::from(matches!(e, PlantEvent::ResetFailed { .. })));
        assert_eq!(failed, 1);
    }

    #[test]
    fn a_run_ended_by_a_fault_or_a_signal_stops_early_and_a_completed_one_does_not() {
        let mut r = rig(5, 3);
        r.tick(0);
        let last = r.core.finish(EndReason::Failed, Some(FaultCause::BusLost));
        assert!(last.has(StateSample::END_OF_RUN | StateSample::STOPPED_EARLY));
        assert_eq!(last.fault(), Some(FaultCause::BusLost));

        let mut r = rig(5, 3);
        r.tick(0);
        r.core.request_end(EndReason::Signal);
        let t = r.tick(1);
        assert!(t
            .sample
            .has(StateSample::END_OF_RUN | StateSample::STOPPED_EARLY));
        assert_eq!(t.sample.fault(), None);

        let mut r = rig(2, 3);
        for k in 0..2 {
            r.tick(k);
        }
        let t = r.tick(2);
        assert!(t.sample.has(StateSample::END_OF_RUN));
        assert!(!t.sample.has(StateSample::STOPPED_EARLY), "the run is over");
    }

    #[test]
    fn a_tick_after_a_stall_advances_the_skipped_periods_late_and_measures_the_last() {
        let r = rig(20, 5);
        let (rp, _rc) = Handoff::new(64).unwrap().split();
        let (ep, _ec) = Handoff::new(64).unwrap().split();
        let backend = Counting {
            sim: r.core.backend.clone(),
            late: 0,
            measured: 0,
        };
        let mut core = PlantCore::new(
            r.core.cfg,
            backend,
            rp,
            ep,
            Arc::new(SharedStatus::default()),
        );
        core.start().unwrap();
        let release = |index: u64| Release {
            index,
            planned_ns: 10 * P + index * P,
            actual_ns: 10 * P + index * P + 20_000,
            skipped: 0,
        };
        for index in [0, 1, 6] {
            let t = core.tick(&release(index)).unwrap();
            core.published(&t.sample, 10 * P + index * P + 30_000);
        }
        // Tick 1: one period; tick 6: five, four of them late.
        assert_eq!((core.backend.measured, core.backend.late), (2, 4));
        assert_eq!(core.counters().periods, 6);
    }

    #[test]
    fn a_command_beyond_the_limits_or_of_an_unknown_mode_is_refused_and_never_applied() {
        let mut r = rig(20, 5);
        r.core.cfg.limits.tau_v_max = Some(10.0);
        r.tick(0);
        let mut bad = |force: f64, mode: u32| {
            let cmd = WheelTorqueCommand {
                seq: 7,
                answers_seq: 0,
                t_publish_ns: r.now + 1_000,
                u: [force, 0.0],
                kind: CommandKind::ForceMoment as u32,
                mode,
                incarnation: 1,
                ..Default::default()
            };
            r.core.on_command(&cmd, r.now + 2_000, 11 * P).unwrap();
        };
        bad(-1.797e308, 0);
        bad(10.5, 0);
        bad(5.0, 77);
        let t1 = r.tick(1);
        assert_eq!(t1.sample.v, 0.0, "none of them pushed the robot");
        let c = r.core.counters();
        assert_eq!((c.invalid_commands, c.commands), (3, 0));
        // At the limit itself (what a controller's clamp gives) it is applied.
        r.command(1, 10.0, 100_000);
        assert!(r.tick(2).sample.v > 0.0);
        assert_eq!(r.core.counters().commands, 1);
    }

    #[test]
    fn a_leaving_controller_starts_the_controlled_stop_at_once_not_after_the_watchdog() {
        let mut r = rig(20, 5);
        r.tick(0);
        r.command(0, 5.0, 100_000);
        let t1 = r.tick(1);
        assert!(t1.sample.v > 0.0);
        // Its last command: the safe output (here a non-zero value, to show it is not applied)
        // flagged LEAVING, answering the state it last took.
        let cmd = WheelTorqueCommand {
            seq: 999,
            answers_seq: 1,
            t_publish_ns: r.now + 1_000,
            u: [7.0, 0.0],
            kind: CommandKind::ForceMoment as u32,
            incarnation: 1,
            flags: WheelTorqueCommand::LEAVING,
            ..Default::default()
        };
        r.core.on_command(&cmd, r.now + 2_000, 12 * P).unwrap();
        let v1 = t1.sample.v;
        let t2 = r.tick(2);
        // The stop brakes over the very next period: its +7 N is not applied.
        assert!(t2.sample.v < v1, "braking after the controller left");
        assert_eq!(
            r.core.stop().map(|s| s.cause()),
            Some(StopCause::ControllerLeft)
        );
        let c = r.core.counters();
        assert_eq!(
            (c.controller_left, c.commands, c.missing_commands),
            (1, 1, 1)
        );
        assert_eq!(c.watchdog_trips, 0, "zero before the watchdog's periods");
        assert!(r
            .events()
            .iter()
            .any(|e| matches!(e, PlantEvent::ControllerLeft { seq: 999 })));
    }

    #[test]
    fn a_command_answering_another_incarnation_is_rejected_and_never_applied() {
        let mut r = rig(20, 5);
        let t0 = r.tick(0);
        assert_eq!(
            t0.sample.incarnation, 1,
            "every state carries the incarnation"
        );
        // The previous plant process's controller answers "its" seq 0 with a push.
        let cmd = WheelTorqueCommand {
            seq: 5,
            answers_seq: 0,
            t_publish_ns: r.now + 1_000,
            u: [5.0, 0.0],
            kind: CommandKind::ForceMoment as u32,
            incarnation: 0xdead_beef,
            ..Default::default()
        };
        r.core.on_command(&cmd, r.now + 2_000, 11 * P).unwrap();
        assert!(!r.core.has_fresh());
        let t1 = r.tick(1);
        assert_eq!(t1.sample.v, 0.0, "the foreign answer never moved the robot");
        let c = r.core.counters();
        assert_eq!(
            (c.invalid_commands, c.other_incarnation_commands, c.commands),
            (1, 1, 0)
        );
        assert_eq!(c.first_command_tick, None);
        assert!(r.events().iter().any(|e| matches!(
            e,
            PlantEvent::InvalidCommand {
                reason: CommandReject::OtherIncarnation {
                    incarnation: 0xdead_beef,
                    ours: 1
                },
                ..
            }
        )));
        // This incarnation's answer is applied, and the first command's tick is reported.
        r.command(1, 5.0, 100_000);
        assert!(r.tick(2).sample.v > 0.0);
        assert_eq!(r.core.counters().first_command_tick, Some(2));
    }

    #[test]
    fn a_command_of_another_origin_than_the_paired_controller_is_refused_counted_and_never_applied()
    {
        let mut r = rig(20, 5);
        r.core.pair_with(0x0123_4567_89ab_cdef);
        r.tick(0);
        // A foreign publisher: this plant's incarnation copied from its states, a push, and a
        // LEAVING that would zero the input, neither of them from the paired controller.
        for (flags, origin) in [
            (0, 0),
            (0, 0x0123_4567_89ab_cdee),
            (WheelTorqueCommand::LEAVING, 7),
        ] {
            let cmd = WheelTorqueCommand {
                seq: 9,
                answers_seq: 0,
                t_publish_ns: r.now + 1_000,
                u: [50.0, 0.0],
                kind: CommandKind::ForceMoment as u32,
                incarnation: 1,
                flags,
                origin,
                ..Default::default()
            };
            r.core.on_command(&cmd, r.now + 2_000, 11 * P).unwrap();
        }
        assert!(!r.core.has_fresh());
        assert_eq!(
            r.tick(1).sample.v,
            0.0,
            "no foreign command moved the robot"
        );
        let c = r.core.counters();
        assert_eq!(
            (
                c.other_origin_commands,
                c.invalid_commands,
                c.controller_left,
                c.commands
            ),
            (3, 3, 0, 0)
        );
        assert!(r.events().iter().any(|e| matches!(
            e,
            PlantEvent::InvalidCommand {
                reason: CommandReject::OtherOrigin {
                    origin: 0,
                    ours: 0x0123_4567_89ab_cdef
                },
                ..
            }
        )));
        // The paired controller's answer is applied.
        let cmd = WheelTorqueCommand {
            seq: 10,
            answers_seq: 1,
            t_publish_ns: r.now + 1_000,
            u: [5.0, 0.0],
            kind: CommandKind::ForceMoment as u32,
            incarnation: 1,
            origin: 0x0123_4567_89ab_cdef,
            ..Default::default()
        };
        r.core.on_command(&cmd, r.now + 2_000, 12 * P).unwrap();
        assert!(r.tick(2).sample.v > 0.0);
        assert_eq!(r.core.counters().commands, 1);
        // Unpaired, nothing is applied, not even a command that leaves its origin unset.
        r.core.pair_with(crate::controller::UNPAIRED);
        r.command(2, 5.0, 1_000);
        assert_eq!(r.core.counters().other_origin_commands, 4);
    }

    #[test]
    fn fresh_commands_are_applied_and_e2e_recorded() {
        let mut r = rig(3, 3);
        assert_eq!(r.tick(0).sample.seq, 0);
        r.command(0, 5.0, 300_000);
        let t1 = r.tick(1);
        assert_eq!(t1.sample.seq, 1);
        assert!(t1.sample.v > 0.0, "pushed forward: {:?}", t1.sample);
        assert_eq!(r.core.counters().commands, 1);
        assert_eq!(r.core.counters().missing_commands, 0);
        let rec = r.records.pop().unwrap();
        assert_eq!(rec.index, 0);
        assert_eq!(rec.end_to_end_ns(), Some(300_000));
        assert_eq!(rec.wake_lateness_ns, 20_000);
        r.command(1, 0.0, 100_000);
        r.tick(2);
        r.command(2, 0.0, 100_000);
        let t3 = r.tick(3);
        assert_eq!(t3.end, Some(EndReason::Completed));
        assert!(t3
            .sample
            .has(StateSample::END_OF_RUN | StateSample::SIMULATED));
        let c = r.core.counters();
        assert_eq!((c.ticks, c.periods, c.commands), (4, 3, 3));
        assert!(matches!(
            r.events().last(),
            Some(PlantEvent::Ended {
                seq: 3,
                reason: EndReason::Completed
            })
        ));
    }

    #[test]
    fn hold_then_watchdog_then_recovery() {
        let mut r = rig(20, 3);
        r.tick(0);
        r.command(0, 5.0, 100_000);
        r.tick(1);
        let v1 = r.tick(1 + 1).sample.v; // missing 1: held → accelerates further
        let c = r.core.counters();
        assert_eq!((c.commands, c.missing_commands), (1, 1));
        let v3 = r.tick(3).sample.v; // missing 2: held
        assert!(v3 > v1);
        let v4 = r.tick(4).sample.v; // missing 3: the watchdog's stop, trip
        assert!(v4 < v3, "the watchdog's stop brakes");
        assert_eq!(r.core.stop().map(|s| s.cause()), Some(StopCause::Watchdog));
        let c = r.core.counters();
        assert_eq!(
            (
                c.missing_commands,
                c.watchdog_trips,
                c.watchdog_periods_zeroed
            ),
            (3, 1, 1)
        );
        r.tick(5);
        assert_eq!(r.core.counters().watchdog_trips, 1, "one trip per episode");
        r.command(5, 1.0, 100_000);
        r.tick(6);
        let ev = r.events();
        assert!(ev.contains(&PlantEvent::WatchdogTripped {
            tick: 4,
            missing: 3
        }));
        assert!(ev.contains(&PlantEvent::WatchdogCleared { tick: 6, zeroed: 2 }));
        assert!(ev.contains(&PlantEvent::StopLeft { tick: 6 }));
        assert!(r.core.stop().is_none(), "a law command ends the stop");
        let c = r.core.counters();
        assert_eq!(c.commands + c.missing_commands, c.periods);
    }

    #[test]
    fn late_invalid_and_superseded_commands() {
        let mut r = rig(10, 3);
        r.tick(0);
        r.tick(1);
        // Answers state 0 while state 1 is the newest: late, with the latency of state 0.
        r.command(0, 1.0, 10_000);
        // Answers a state that does not exist yet.
        r.command(7, 1.0, 10_000);
        // Two answers to state 1: the newest wins.
        r.command(1, 1.0, 10_000);
        r.command(1, 2.0, 20_000);
        // Wrong kind for a dynamic plant.
        let cmd = WheelTorqueCommand {
            answers_seq: 1,
            kind: CommandKind::WheelSpeeds as u32,
            incarnation: 1,
            ..Default::default()
        };
        r.core.on_command(&cmd, r.now, u64::MAX).unwrap();
        let c = r.core.counters();
        assert_eq!(
            (
                c.late_commands,
                c.invalid_commands,
                c.superseded_commands,
                c.commands_received
            ),
            (1, 2, 1, 5)
        );
        let ev = r.events();
        assert!(matches!(
            ev[0],
            PlantEvent::LateCommand {
                answers_seq: 0,
                latency_ns: Some(_),
                ..
            }
        ));
        // An answer to state 2 received after tick 3 and published after it: late.
        r.tick(2);
        let deadline = 10 * P + 3 * P;
        let cmd = WheelTorqueCommand {
            answers_seq: 2,
            t_publish_ns: deadline + 1,
            kind: CommandKind::Zero as u32,
            incarnation: 1,
            ..Default::default()
        };
        r.core.on_command(&cmd, deadline + 10, deadline).unwrap();
        assert_eq!(r.core.counters().late_commands, 2);
        // Received after the tick but published before it: on time.
        let cmd = WheelTorqueCommand {
            t_publish_ns: deadline - 1,
            ..cmd
        };
        r.core.on_command(&cmd, deadline + 10, deadline).unwrap();
        assert!(r.core.has_fresh());
    }

    #[test]
    fn skipped_ticks_still_advance_every_period() {
        let mut r = rig(10, 3);
        r.tick(0);
        let t = r.tick(4);
        assert_eq!(t.sample.seq, 4);
        assert!((t.sample.sim_time_s - 0.004).abs() < 1e-15);
        let c = r.core.counters();
        assert_eq!((c.periods, c.skipped_ticks, c.missing_commands), (4, 3, 4));
        // A skip past the end is clamped to the run.
        let t = r.tick(50);
        assert_eq!(t.sample.seq, 10);
        assert_eq!(t.end, Some(EndReason::Completed));
    }

    #[test]
    fn lockstep_timeout_zeroes_at_once() {
        let mut r = rig(10, 3);
        r.tick(0);
        r.command(0, 5.0, 1);
        r.tick(1);
        r.core.lockstep_timeout();
        r.tick(2);
        let c = r.core.counters();
        assert_eq!((c.watchdog_trips, c.watchdog_periods_zeroed), (1, 1));
    }

    #[test]
    fn divergence_ends_the_run() {
        let mut r = rig(100, 3);
        r.tick(0);
        // An absurd force: ~1e12 m/s after one period, beyond 1e6 · (1 + |p0|).
        r.command(0, 1e16, 1);
        let t = r.tick(1);
        assert_eq!(t.end, Some(EndReason::Diverged));
        assert!(t.sample.has(StateSample::END_OF_RUN));
        assert_eq!(r.core.diverged_at(), Some(0.001));
    }

    #[test]
    fn a_requested_end_ends_at_the_next_tick() {
        let mut r = rig(100, 3);
        r.tick(0);
        r.tick(1);
        r.core.request_end(EndReason::Signal);
        let t = r.tick(2);
        assert_eq!(t.end, Some(EndReason::Signal));
        assert_eq!(t.sample.seq, 2);
        assert!(t
            .sample
            .has(StateSample::END_OF_RUN | StateSample::VALID_POSE));
        assert!((t.sample.sim_time_s - 0.002).abs() < 1e-15);
        let c = r.core.counters();
        assert_eq!((c.ticks, c.periods), (3, 2));
    }

    #[test]
    fn finish_after_a_fault_keeps_time_consistent_and_flags_nothing_valid() {
        let mut r = rig(100, 3);
        r.tick(0);
        r.tick(1);
        let last = r.core.finish(EndReason::Failed, None);
        assert_eq!(last.seq, 2);
        assert!(last.has(StateSample::END_OF_RUN));
        assert!(!last.has(StateSample::VALID_POSE) && !last.has(StateSample::VALID_VELOCITY));
        assert!((last.sim_time_s - 0.002).abs() < 1e-15);
        r.core.published(&last, r.now + 1);
        assert_eq!(r.core.counters().ticks, 3);
        assert_eq!(r.core.counters().periods, 1);
    }

    /// The 6.4 scenario of the paper (δ = 0), `duration_s` at `rate_hz` with `delay_us`.
    fn tracking_setup(duration_s: f64, rate_hz: f64, delay_us: f64) -> rtdrive_control::Setup {
        use rtdrive_control::scenario::*;
        Scenario {
            scenario: "6.4".into(),
            law: LawKind::Tracking,
            variant: Variant::Switching,
            rate_hz,
            duration_s,
            robot: RobotSection {
                wheel_radius: 0.1,
                axle_length: 0.5,
                mass: Some(5.0),
                inertia: Some(1.0),
                ..Default::default()
            },
            estimate: EstimateSection::default(),
            initial: InitialSection {
                x: Some(10.0),
                y: Some(0.0),
                theta: Some(0.0),
                v: Some(0.0),
                omega: Some(0.0),
                ..Default::default()
            },
            reference: Some(ReferenceSection {
                x: 0.0,
                y: -5.0,
                theta: 0.0,
                v: 1.0,
                omega: 0.2,
            }),
            gains: GainsSection {
                kbv: Some(1.0 / 6.0),
                kbw: Some(5.0 / 3.0),
                ke3: Some(3.0),
                ks3: Some(10.0),
                kalpha: Some(0.5),
                sat: Some(3.0),
                vmax_track: Some(1.0),
                d_min: Some(1.0),
                d_max: Some(3.6),
                ..Default::default()
            },
            limits: LimitsSection {
                tau_v_max: Some(100.0),
                tau_omega_max: Some(50.0),
                ..Default::default()
            },
            workspace: None,
            timing: LoopSection {
                delay_us: Some(delay_us),
            },
            adaptation: None,
            noise: None,
            goals: Vec::new(),
            goal_tolerance: None,
            motion: None,
            commands: Vec::new(),
            cmd_timeout_ms: None,
        }
        .build()
        .unwrap()
    }

    /// The core over the scenario's simulator, fed each period the command the offline
    /// simulator's controller computes from the published state, reproduces `sim::run` bit for
    /// bit at every period, with and without a loop delay (SPEC §7.1).
    #[test]
    fn an_at_tick_simulator_with_a_delay_reproduces_the_offline_simulator() {
        for (rate, us) in [
            (1000.0, 0.0),
            (1000.0, 250.0),
            (1000.0, 1500.0),
            (200.0, 5000.0),
        ] {
            let setup = tracking_setup(1.0, rate, us);
            let mut offline = Vec::new();
            let summary = rtdrive_control::sim::run(&setup, |row| offline.push(row.state));
            offline.push(summary.final_state);
            let (rp, _rc) = Handoff::new(4096).unwrap().split();
            let (ep, _ec) = Handoff::new(64).unwrap().split();
            let cfg = CoreConfig {
                period: Period::from_rate(rate),
                steps: setup.steps,
                watchdog_periods: 3,
                zero: setup.controller.safe_input(),
                divergence_scale: rtdrive_control::sim::divergence_scale(&setup.initial_state),
                realtime: false,
                incarnation: 1,
                limits: setup.limits,
                latched_fault: None,
                origin: crate::controller::DEFAULT_ORIGIN,
                stop: StopConfig::for_setup(&setup, 0.05),
            };
            let backend = SimulatorBackend::from_setup(&setup);
            let mut core = PlantCore::new(cfg, backend, rp, ep, Arc::new(SharedStatus::default()));
            core.start().unwrap();
            let mut controller = setup.controller.clone();
            for k in 0..=setup.steps {
                let t = core
                    .tick(&Release {
                        index: k,
                        planned_ns: k,
                        actual_ns: k,
                        skipped: 0,
                    })
                    .unwrap();
                let st = t.sample;
                let want = offline[k as usize];
                assert_eq!(
                    (st.x, st.y, st.theta, st.v, st.omega),
                    (want.x, want.y, want.theta, want.v, want.omega),
                    "{rate} Hz, d = {us} µs, period {k}"
                );
                core.published(&st, k);
                if t.end.is_some() {
                    break;
                }
                let step = controller.step(&rtdrive_control::Measurement {
                    t: st.sim_time_s,
                    x: st.x,
                    y: st.y,
                    theta: st.theta,
                    v: st.v,
                    omega: st.omega,
                });
                let (u, _) = setup.limits.enforce(step.input);
                let [a, b] = u.components();
                let cmd = WheelTorqueCommand {
                    seq: k,
                    answers_seq: k,
                    t_publish_ns: k,
                    u: [a, b],
                    kind: CommandKind::ForceMoment as u32,
                    incarnation: 1,
                    ..Default::default()
                };
                core.on_command(&cmd, k, u64::MAX).unwrap();
            }
            assert_eq!(core.counters().commands, setup.steps);
            assert_eq!(core.end(), Some(EndReason::Completed));
        }
    }
}
