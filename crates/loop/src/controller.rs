//! One control cycle, on the real-time thread, and the two runs that repeat it.
//!
//! # Overview
//!
//! The cycle is a struct with one method per trigger — a timer release
//! ([`ControlCycle::on_release`], realtime clock) or a new sample ([`ControlCycle::on_sample`],
//! lockstep) — over any [`ControllerTransport`]. [`run_realtime`] and [`run_lockstep`] repeat it
//! until the plant ends the run, the shutdown flag is raised or the plant turns out to run
//! another scenario.
//!
//! # Why
//!
//! The rules of `docs/runtime.md` (fresh, stale, invalid; limits last; count everything) are
//! what a benchmark of transports compares under, and what the fail-safe guarantees rest on:
//! they live here once, so the product (iceoryx2) and the bench's socket loops run the same
//! decisions, and tests can drive a cycle without any daemon around it.
//!
//! Nothing here allocates, locks or formats: results leave through wait-free rings
//! ([`rtdrive_rt::Producer`]) and atomic counters. (The iceoryx2 transport's publish makes one
//! ~48-byte allocation inside iceoryx2 0.10, which the daemon serves from the thread's pool.)

use crate::command::{command_kind_of, control_mode_of};
use crate::operating::{Cycled, Operating, Refusal, ResetOutcome, Transition};
use crate::timing::{first_release, tick_of, LoopTiming};
use crate::transport::{ControllerTransport, Wake};
use rtdrive_control::angles::Pose;
use rtdrive_control::goals::GoalSchedule;
use rtdrive_control::scenario::{TorqueLimits, Workspace, DEFAULT_WORKSPACE};
use rtdrive_control::sim::Row;
use rtdrive_control::tracking::Reference;
use rtdrive_control::velocity::{CommandSchedule, Twist};
use rtdrive_control::{CommandRefusal, Controller, Measurement, PlantInput, PlantState};
use rtdrive_ipc::{
    CommandKind, ControlMode, FaultCause, OperatingState, Setpoint, SetpointKind, StateReason,
    StateSample, WheelTorqueCommand,
};
use rtdrive_rt::{
    monotonic_now_ns, Consumer, CycleRecord, DeadlineMonitor, Handoff, Producer, Release, Ticker,
};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

/// Counters of the loop, shared with the non-RT thread (relaxed atomics: no locks).
#[derive(Debug, Default)]
pub struct LoopCounters {
    /// Releases (realtime) or samples handled (lockstep).
    pub cycles: AtomicU64,
    /// Law steps run (fresh, valid samples).
    pub steps: AtomicU64,
    pub misses: AtomicU64,
    /// Cycles that commanded the safe output because the state was stale.
    pub stale: AtomicU64,
    /// Cycles that commanded the safe output because the state was invalid.
    pub invalid: AtomicU64,
    /// Releases with no new sample while the last one was still fresh.
    pub no_new_sample: AtomicU64,
    /// Releases before the plant's first sample.
    pub waiting_for_plant: AtomicU64,
    /// States taken off the queue with a newer one and never acted on (after a stall).
    pub skipped_states: AtomicU64,
    /// Commands clamped by the torque limits.
    pub saturated: AtomicU64,
    pub publish_errors: AtomicU64,
    pub receive_errors: AtomicU64,
    pub setpoints: AtomicU64,
    pub setpoints_rejected: AtomicU64,
    /// `seq` of the last setpoint received.
    pub last_setpoint_seq: AtomicU64,
    /// Commands published.
    pub commands: AtomicU64,
    /// Samples of a new plant incarnation after the first (plant restarts seen).
    pub plant_restarts: AtomicU64,
    /// State poll windows entered (state-released cycle with a poll window).
    pub state_polls: AtomicU64,
    /// Poll windows that ended with a state taken (the others ended in a blocking wait).
    pub state_poll_hits: AtomicU64,
    /// Time spent polling, over all windows, ns: the CPU the windows cost.
    pub state_poll_ns: AtomicU64,
    /// Resets that found the fault's cause still present when their window closed.
    pub resets_failed: AtomicU64,
    /// Velocity setpoints applied (SPEC §11), scripted `[[commands]]` not counted.
    pub velocity_commands: AtomicU64,
    /// Velocity commands that timed out (`cmd_timeout_ms` after their receipt, no newer one):
    /// the target became zero (a live value of the generator, stored every law step).
    pub velocity_timeouts: AtomicU64,
    /// The operating state now ([`OperatingState`] as `u32`; a live value, not a count).
    pub operating_state: AtomicU32,
    /// The latched fault now ([`FaultCause`] as `u32`).
    pub fault_cause: AtomicU32,
    /// Why the operating state is what it is ([`StateReason`] as `u32`).
    pub state_reason: AtomicU32,
}

impl LoopCounters {
    fn bump(c: &AtomicU64) {
        c.fetch_add(1, Ordering::Relaxed);
    }

    /// A state poll window closed after `spent_ns` of polling; `hit`: it took the state (the
    /// plant's counterpart: `PlantCore::command_polled`).
    fn state_poll_ended(&self, spent_ns: u64, hit: bool) {
        if hit {
            Self::bump(&self.state_poll_hits);
        }
        self.state_poll_ns.fetch_add(spent_ns, Ordering::Relaxed);
    }

    /// A plain snapshot.
    pub fn snapshot(&self) -> CounterSnapshot {
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        CounterSnapshot {
            cycles: g(&self.cycles),
            steps: g(&self.steps),
            misses: g(&self.misses),
            stale: g(&self.stale),
            invalid: g(&self.invalid),
            no_new_sample: g(&self.no_new_sample),
            waiting_for_plant: g(&self.waiting_for_plant),
            skipped_states: g(&self.skipped_states),
            saturated: g(&self.saturated),
            publish_errors: g(&self.publish_errors),
            receive_errors: g(&self.receive_errors),
            setpoints: g(&self.setpoints),
            setpoints_rejected: g(&self.setpoints_rejected),
            last_setpoint_seq: g(&self.last_setpoint_seq),
            commands: g(&self.commands),
            plant_restarts: g(&self.plant_restarts),
            state_polls: g(&self.state_polls),
            state_poll_hits: g(&self.state_poll_hits),
            state_poll_ns: g(&self.state_poll_ns),
            resets_failed: g(&self.resets_failed),
            velocity_commands: g(&self.velocity_commands),
            velocity_timeouts: g(&self.velocity_timeouts),
            operating_state: self.operating_state.load(Ordering::Relaxed),
            fault_cause: self.fault_cause.load(Ordering::Relaxed),
            state_reason: self.state_reason.load(Ordering::Relaxed),
        }
    }

    /// The operating state as the loop last stored it.
    pub fn operating(&self) -> (OperatingState, FaultCause, StateReason) {
        let s = self.snapshot();
        (
            OperatingState::try_from(s.operating_state).unwrap_or(OperatingState::Held),
            FaultCause::try_from(s.fault_cause).unwrap_or(FaultCause::DriveFault),
            StateReason::try_from(s.state_reason).unwrap_or(StateReason::Start),
        )
    }
}

/// [`LoopCounters`] as plain numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct CounterSnapshot {
    pub cycles: u64,
    pub steps: u64,
    pub misses: u64,
    pub stale: u64,
    pub invalid: u64,
    pub no_new_sample: u64,
    pub waiting_for_plant: u64,
    #[serde(default)]
    pub skipped_states: u64,
    pub saturated: u64,
    pub publish_errors: u64,
    pub receive_errors: u64,
    pub setpoints: u64,
    pub setpoints_rejected: u64,
    pub last_setpoint_seq: u64,
    pub commands: u64,
    #[serde(default)]
    pub plant_restarts: u64,
    #[serde(default)]
    pub state_polls: u64,
    #[serde(default)]
    pub state_poll_hits: u64,
    #[serde(default)]
    pub state_poll_ns: u64,
    #[serde(default)]
    pub resets_failed: u64,
    /// [`LoopCounters::velocity_commands`].
    #[serde(default)]
    pub velocity_commands: u64,
    /// [`LoopCounters::velocity_timeouts`].
    #[serde(default)]
    pub velocity_timeouts: u64,
    /// [`OperatingState`] code at the snapshot.
    #[serde(default)]
    pub operating_state: u32,
    /// [`FaultCause`] code at the snapshot.
    #[serde(default)]
    pub fault_cause: u32,
    /// [`StateReason`] code at the snapshot.
    #[serde(default)]
    pub state_reason: u32,
}

/// Something the non-RT thread should log. Small and `Copy`: the RT thread never formats.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The first sample of the plant arrived.
    PlantStarted {
        cycle: u64,
        seq: u64,
        incarnation: u32,
    },
    /// A sample of another plant incarnation arrived: the plant restarted. Sequence tracking,
    /// the law's mode and lift and the reference clock started again (the estimates were
    /// kept unless configured otherwise).
    PlantRestarted {
        cycle: u64,
        seq: u64,
        previous: u32,
        incarnation: u32,
        estimates_kept: bool,
    },
    /// States went stale: the safe output is commanded and adaptation frozen.
    StaleBegan {
        cycle: u64,
        last_seq: u64,
        age_ns: u64,
    },
    /// Fresh states returned.
    StaleEnded {
        cycle: u64,
        seq: u64,
    },
    /// A state was rejected.
    Invalid {
        cycle: u64,
        seq: u64,
        reason: InvalidReason,
    },
    /// A setpoint was applied (the payload travels along: it is recorded and replayed).
    /// `plant_time_s` and `incarnation`: the plant time and plant it was applied at (a
    /// reference's t = 0).
    Setpoint {
        cycle: u64,
        kind: u32,
        setpoint: Setpoint,
        plant_time_s: f64,
        incarnation: u32,
    },
    /// A setpoint was rejected, and why.
    SetpointRejected {
        cycle: u64,
        kind: u32,
        setpoint: Setpoint,
        reason: SetpointRefusal,
    },
    /// The operating state changed.
    Operating {
        cycle: u64,
        transition: Transition,
        /// Plant time of the newest state, s.
        sim_time_s: f64,
    },
    /// A reset's window closed with the fault's cause still present.
    ResetFailed {
        cycle: u64,
        cause: FaultCause,
    },
    /// The plant published its last state before its run was over (a signal or a fault,
    /// [`StateSample::STOPPED_EARLY`]): the controller waits for the next plant.
    PlantLeft {
        cycle: u64,
        seq: u64,
        fault: Option<FaultCause>,
    },
    PublishFailed {
        cycle: u64,
    },
    EndOfRun {
        seq: u64,
    },
    /// The (simulated) plant runs another scenario or rate than this controller.
    Mismatch {
        seq: u64,
        what: Mismatch,
    },
}

/// Why a setpoint was not applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SetpointRefusal {
    /// A field is NaN or infinite.
    NotFinite,
    /// The kind is not one of [`SetpointKind`].
    UnknownKind,
    /// A goal for a tracking law; a reference or a velocity command for a regulation law.
    NotForThisLaw,
    /// A goal or reference outside the workspace.
    OutsideWorkspace,
    /// Sent before this controller started (a previous controller's, kept by the service's
    /// history): the operator's last word is kept in the runtime directory instead.
    SentBeforeStart,
    /// `resume` while a fault is latched: reset it first.
    Faulted(FaultCause),
    /// A kind this build does not implement (a law switch).
    NotImplemented,
}

impl SetpointRefusal {
    /// The reason, for the log and the recording.
    pub fn as_str(self) -> &'static str {
        match self {
            SetpointRefusal::NotFinite => "not finite",
            SetpointRefusal::UnknownKind => "unknown kind",
            SetpointRefusal::NotForThisLaw => "not for this law",
            SetpointRefusal::OutsideWorkspace => "outside the workspace",
            SetpointRefusal::SentBeforeStart => "sent before this controller started",
            SetpointRefusal::Faulted(_) => "a fault is latched: reset it first",
            SetpointRefusal::NotImplemented => "not implemented",
        }
    }
}

/// The operator's target: a regulation goal, or a tracking reference with its start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// A regulation goal `(x, y, theta)`.
    Goal { x: f64, y: f64, theta: f64 },
    /// A tracking reference that started at plant time `t0_s` of plant `incarnation`.
    Reference {
        reference: Reference,
        t0_s: f64,
        incarnation: u32,
    },
}

/// How a controller starts: in which operating state, why, toward which target, and from when
/// setpoints are its own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    /// `held` or `active`.
    pub state: OperatingState,
    pub reason: StateReason,
    /// The operator's target (`None`: the scenario's own).
    pub target: Option<Target>,
    /// Setpoints sent (`Setpoint::t_sent_ns`) before this `CLOCK_MONOTONIC` instant are
    /// refused: they belong to a previous controller's life.
    pub setpoints_from_ns: u64,
}

impl Start {
    /// Active on the scenario's own target, taking every setpoint: a run that starts itself
    /// (a test, the benchmark's loops, `rtdrive run`).
    pub const ACTIVE: Start = Start {
        state: OperatingState::Active,
        reason: StateReason::SupervisedRun,
        target: None,
        setpoints_from_ns: 0,
    };
}

/// A fault raised from outside the cycle (the daemon's non-RT thread, e.g. a plant status with
/// another scenario digest), taken by the next cycle: lock-free, one relaxed load per cycle.
#[derive(Debug, Default)]
pub struct FaultInput {
    cause: AtomicU32,
}

impl FaultInput {
    /// Raises `cause` (while it is present); `FaultCause::None` says it is gone.
    pub fn set(&self, cause: FaultCause) {
        self.cause.store(cause as u32, Ordering::Relaxed);
    }

    /// The cause present now, if any.
    pub fn get(&self) -> Option<FaultCause> {
        match FaultCause::try_from(self.cause.load(Ordering::Relaxed)) {
            Ok(FaultCause::None) => None,
            Ok(c) => Some(c),
            Err(_) => Some(FaultCause::DriveFault),
        }
    }
}

/// How a simulated plant disagrees with the controller's scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mismatch {
    /// Its time advances `plant_period_s` per sample, not one controller period.
    Rate { plant_period_s: f64 },
    /// Its first sample is not the scenario's initial state.
    InitialState { x: f64, y: f64, theta: f64 },
}

/// Why a state was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InvalidReason {
    NonFinite,
    MissingValidity,
    OutOfRange,
}

/// Whether the loop goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    /// The plant published the last sample of the run (its duration reached, or diverged).
    EndOfRun,
}

/// What one cycle saw and did, for the recording (and hence replay): the new state it acted
/// on, the clock reading it judged that state's age by, the command it published, the cycle's
/// timing and the law's estimates after it. Small and `Copy`; pushed once per cycle that took a
/// new state or published a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleLog {
    /// Release index (realtime) or sample index (lockstep).
    pub cycle: u64,
    /// [`ControllerTransport::clock_ns`] as the cycle read it (the state-age clock).
    pub clock_ns: u64,
    /// The new state the cycle took (also an invalid, stale or final one).
    pub state: Option<StateSample>,
    /// The command it published.
    pub command: Option<WheelTorqueCommand>,
    /// Actual − planned release, ns.
    pub wake_lateness_ns: i64,
    /// Law + limits, ns (0 when the law did not run).
    pub compute_ns: u64,
    /// Age of the state the cycle judged, ns (`u64::MAX`: none).
    pub state_age_ns: u64,
    /// Cycle end − planned release, ns (0: the leaving command, sent outside a cycle).
    pub cycle_end_ns: u64,
    /// The law's estimates after the cycle, `[R, L, m, I]`, NaN where not estimated.
    pub estimates: [f64; 4],
    /// The fault raised from outside the cycle ([`FaultInput`]) as the cycle read it, a
    /// [`FaultCause`] code (0: none): what a replay feeds back.
    pub fault_input: u32,
}

impl CycleLog {
    const fn empty(cycle: u64, clock_ns: u64) -> Self {
        CycleLog {
            cycle,
            clock_ns,
            state: None,
            command: None,
            wake_lateness_ns: 0,
            compute_ns: 0,
            state_age_ns: u64::MAX,
            cycle_end_ns: 0,
            estimates: [f64::NAN; 4],
            fault_input: 0,
        }
    }
}

/// The RT-side channels to the recorder.
pub struct Outlets {
    pub records: Producer<CycleRecord>,
    pub rows: Producer<Row>,
    pub events: Producer<Event>,
    /// One [`CycleLog`] per cycle that took a state or published a command.
    pub log: Producer<CycleLog>,
}

/// The recorder's ends of [`Outlets`].
pub struct OutletReceivers {
    pub records: Consumer<CycleRecord>,
    pub rows: Consumer<Row>,
    pub events: Consumer<Event>,
    pub log: Consumer<CycleLog>,
}

impl Outlets {
    /// Four rings of `capacity` entries each (allocated here, never on the loop); the
    /// recorder's ends go with them.
    pub fn with_capacity(
        capacity: usize,
    ) -> Result<(Outlets, OutletReceivers), rtdrive_rt::handoff::HandoffError> {
        let (records, records_rx) = Handoff::new(capacity)?.split();
        let (rows, rows_rx) = Handoff::new(capacity)?.split();
        let (events, events_rx) = Handoff::new(capacity)?.split();
        let (log, log_rx) = Handoff::new(capacity)?.split();
        Ok((
            Outlets {
                records,
                rows,
                events,
                log,
            },
            OutletReceivers {
                records: records_rx,
                rows: rows_rx,
                events: events_rx,
                log: log_rx,
            },
        ))
    }
}

impl OutletReceivers {
    /// Takes and drops everything pending (for a caller that only counts or measures).
    pub fn discard(&mut self) {
        self.records.drain(|_| {});
        self.rows.drain(|_| {});
        self.events.drain(|_| {});
        self.log.drain(|_| {});
    }
}

/// Everything one control cycle needs, preallocated.
pub struct ControlCycle {
    controller: Controller,
    limits: TorqueLimits,
    kind: CommandKind,
    regulation: bool,
    timing: LoopTiming,
    /// Bound on |x|, |y|, |v|, |ω| beyond which a state is out of range.
    range_bound: f64,
    /// The scenario's `[workspace]`: a state outside is out of range too; goals and references
    /// must lie in it (in [`DEFAULT_WORKSPACE`] without one).
    workspace: Option<Workspace>,
    /// The scenario's initial state, to recognise a simulated plant running another scenario.
    initial: PlantState,
    period_s: f64,
    monitor: DeadlineMonitor,
    /// Goal pose of a regulation law (the laws regulate to the origin of the goal frame).
    goal: Pose,
    /// The scenario's `[[goals]]`, consulted by plant time as `rtdrive sim` does.
    goals: GoalSchedule,
    /// The scenario's `[[commands]]` (velocity commands, SPEC §11), received by plant time as
    /// `rtdrive sim` receives them.
    commands: CommandSchedule,
    /// Plant time at which the current tracking reference started.
    reference_t0: f64,
    /// The plant incarnation the samples come from (`None` before the first).
    incarnation: Option<u32>,
    /// This controller's pairing, stamped on every command ([`WheelTorqueCommand::origin`]).
    origin: u64,
    /// The law as it started: what a restarted plant's run starts from again.
    initial_controller: Controller,
    /// Keep the adapted estimates when the plant restarts (they describe the robot).
    keep_estimates_on_restart: bool,
    last_seq: Option<u64>,
    last_t_pub_ns: u64,
    /// State-released cycle: when to take the stale path if no new state has arrived.
    stale_at_ns: u64,
    /// State-released cycle: the poll window around the next expected state, `[from, until)`
    /// (empty: block only).
    poll_from_ns: u64,
    poll_until_ns: u64,
    /// State-released cycle: cycles run so far (the records' index).
    event_index: u64,
    /// Plant time of the newest sample.
    last_sim_time_s: f64,
    stale: bool,
    /// The operating state: whether the law's output is applied.
    operating: Operating,
    /// A plant restart leaves an active instance active (`[controller] resume_after_restart`).
    resume_after_restart: bool,
    /// The robot is at rest when both wheels turn slower than this, rad/s.
    rest_wheel_speed: f64,
    /// The newest state said the robot is at rest.
    at_rest: bool,
    /// Setpoints sent before this instant are refused ([`Start::setpoints_from_ns`]).
    setpoints_from_ns: u64,
    /// A start's reference resumes its clock on this plant incarnation at this time.
    reference_resume: Option<(u32, f64)>,
    /// The current plant's samples contradict the scenario (cleared by a new plant).
    mismatch_seen: bool,
    /// Faults raised from outside the cycle.
    fault_input: Option<std::sync::Arc<FaultInput>>,
    /// A new goal arrived: restart the lift at the next sample.
    lift_restart: bool,
    command_seq: u64,
    /// The log of the cycle in progress.
    log: CycleLog,
    counters: std::sync::Arc<LoopCounters>,
    out: Outlets,
}

impl ControlCycle {
    /// The cycle of `setup`'s law, limits and initial state: what every controller (the daemon,
    /// the replay, the bench's socket loops) runs.
    pub fn for_setup(
        setup: &rtdrive_control::Setup,
        timing: LoopTiming,
        counters: std::sync::Arc<LoopCounters>,
        out: Outlets,
    ) -> Self {
        let mut cycle = Self::new(
            setup.controller.clone(),
            setup.limits,
            &setup.initial_state,
            timing,
            counters,
            out,
        );
        cycle.workspace = setup.workspace;
        cycle.goals = setup.goals.clone();
        cycle.commands = setup.commands.clone();
        // A simulator with `[noise]` publishes its first state as measured.
        cycle.initial = setup.first_sample();
        cycle
    }

    pub fn new(
        controller: Controller,
        limits: TorqueLimits,
        initial: &PlantState,
        timing: LoopTiming,
        counters: std::sync::Arc<LoopCounters>,
        out: Outlets,
    ) -> Self {
        let safe = controller.safe_input();
        let kind = command_kind_of(&safe);
        // The regulation laws command wheels; the tracker commands force and moment.
        let regulation = kind != CommandKind::ForceMoment;
        let range_bound = rtdrive_control::sim::divergence_scale(initial);
        ControlCycle {
            initial_controller: controller.clone(),
            incarnation: None,
            origin: DEFAULT_ORIGIN,
            keep_estimates_on_restart: true,
            controller,
            limits,
            kind,
            regulation,
            timing,
            range_bound,
            workspace: None,
            initial: *initial,
            period_s: timing.period_ns as f64 * 1e-9,
            monitor: DeadlineMonitor::new(timing.deadline_ns),
            goal: Pose {
                x: 0.0,
                y: 0.0,
                theta: 0.0,
            },
            goals: GoalSchedule::default(),
            commands: CommandSchedule::default(),
            reference_t0: 0.0,
            last_seq: None,
            last_t_pub_ns: 0,
            stale_at_ns: 0,
            poll_from_ns: 0,
            poll_until_ns: 0,
            event_index: 0,
            last_sim_time_s: 0.0,
            stale: false,
            operating: Operating::new(
                OperatingState::Active,
                StateReason::SupervisedRun,
                reset_window(timing.period_ns),
            ),
            resume_after_restart: false,
            rest_wheel_speed: DEFAULT_REST_WHEEL_SPEED,
            at_rest: false,
            setpoints_from_ns: 0,
            reference_resume: None,
            mismatch_seen: false,
            fault_input: None,
            lift_restart: false,
            command_seq: 0,
            log: CycleLog::empty(0, 0),
            counters,
            out,
        }
    }

    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// Whether a restarted plant keeps the adapted estimates (default) or starts the law from
    /// the scenario's initial estimates again.
    pub fn keep_estimates_on_restart(mut self, keep: bool) -> Self {
        self.keep_estimates_on_restart = keep;
        self
    }

    /// Starts in `start`'s operating state, toward its target (without one, the scenario's),
    /// refusing setpoints sent before its instant. Without this call a cycle starts as
    /// [`Start::ACTIVE`].
    pub fn with_start(mut self, start: Start) -> Self {
        self.operating = Operating::new(
            start.state,
            start.reason,
            reset_window(self.timing.period_ns),
        );
        self.setpoints_from_ns = start.setpoints_from_ns;
        match start.target {
            None => {}
            Some(Target::Goal { x, y, theta }) => {
                let goal = Pose { x, y, theta };
                if self.regulation && goal != self.goal {
                    self.goal = goal;
                    self.lift_restart = true;
                }
            }
            Some(Target::Reference {
                reference,
                t0_s,
                incarnation,
            }) if !self.regulation => {
                self.controller.set_reference(reference);
                self.reference_resume = Some((incarnation, t0_s));
            }
            // A reference kept for a regulation law (another scenario): not used.
            Some(Target::Reference { .. }) => {}
        }
        self.share_operating();
        self
    }

    /// A plant restart leaves an active instance active instead of holding it (the choice for a
    /// robot that must recover unattended; faults still latch).
    pub fn resume_after_restart(mut self, resume: bool) -> Self {
        self.resume_after_restart = resume;
        self
    }

    /// The robot counts as at rest when both wheels turn slower than `rad_s` (a stop then
    /// ends in `held`).
    pub fn rest_wheel_speed(mut self, rad_s: f64) -> Self {
        self.rest_wheel_speed = rad_s;
        self
    }

    /// Stamps `origin` (the daemon's [`Pairing`](rtdrive_ipc::Pairing)) on every command
    /// instead of [`DEFAULT_ORIGIN`]: the plant applies the commands of its pairing only.
    pub fn with_origin(mut self, origin: u64) -> Self {
        self.origin = origin;
        self
    }

    /// Takes faults raised by another thread from `input` (one relaxed load per cycle).
    pub fn fault_input(mut self, input: std::sync::Arc<FaultInput>) -> Self {
        self.fault_input = Some(input);
        self
    }

    /// The operating state.
    pub fn operating(&self) -> &Operating {
        &self.operating
    }

    fn share_operating(&self) {
        let c = &self.counters;
        c.operating_state
            .store(self.operating.state() as u32, Ordering::Relaxed);
        c.fault_cause
            .store(self.operating.cause() as u32, Ordering::Relaxed);
        c.state_reason
            .store(self.operating.reason() as u32, Ordering::Relaxed);
    }

    fn transitioned(&mut self, t: Option<Transition>, cycle: u64) {
        if let Some(transition) = t {
            let _ = self.out.events.push(Event::Operating {
                cycle,
                transition,
                sim_time_s: self.last_sim_time_s,
            });
            self.share_operating();
        }
    }

    /// The newest sample's plant incarnation is the one tracked; a new one (the plant
    /// restarted) starts the run's state again: sequence tracking (this sample is new by
    /// definition), the law's mode and lift, the reference clock. Parameter estimates are kept
    /// unless [`keep_estimates_on_restart`](Self::keep_estimates_on_restart) says otherwise.
    /// A restarted simulator starts from the scenario's initial state, so the lift starts from
    /// the scenario's lifted angles; any other plant (the robot did not move) or a changed
    /// goal restarts the lift from the measured pose.
    fn track_incarnation(&mut self, s: &StateSample, cycle: u64) {
        match self.incarnation {
            None => {
                let _ = self.out.events.push(Event::PlantStarted {
                    cycle,
                    seq: s.seq,
                    incarnation: s.incarnation,
                });
            }
            Some(previous) if previous != s.incarnation => {
                self.controller
                    .restart_from(&self.initial_controller, self.keep_estimates_on_restart);
                self.reference_t0 = s.sim_time_s;
                let origin = Pose {
                    x: 0.0,
                    y: 0.0,
                    theta: 0.0,
                };
                self.lift_restart = !s.has(StateSample::SIMULATED) || self.goal != origin;
                self.last_seq = None;
                self.mismatch_seen = false;
                LoopCounters::bump(&self.counters.plant_restarts);
                let _ = self.out.events.push(Event::PlantRestarted {
                    cycle,
                    seq: s.seq,
                    previous,
                    incarnation: s.incarnation,
                    estimates_kept: self.keep_estimates_on_restart,
                });
                let t = self.operating.plant_restarted(self.resume_after_restart);
                self.transitioned(t, cycle);
            }
            Some(_) => {}
        }
        if let Some((incarnation, t0_s)) = self.reference_resume.take() {
            // A kept reference goes on with its own clock on the plant it started on; on any
            // other plant its t = 0 is now.
            self.reference_t0 = if incarnation == s.incarnation {
                t0_s
            } else {
                s.sim_time_s
            };
        }
        self.incarnation = Some(s.incarnation);
    }

    /// Realtime clock, offset release: one timer release.
    pub fn on_release<T: ControllerTransport>(&mut self, io: &mut T, release: Release) -> Flow {
        LoopCounters::bump(&self.counters.cycles);
        self.poll_setpoints(io, release.index);
        let newest = self.take_newest(io);
        self.run_cycle(io, release, newest)
    }

    /// Realtime clock, released by the state: call after every wake of
    /// [`ControllerTransport::wait_for_state_until`] (with the deadline
    /// [`next_state_deadline`](Self::next_state_deadline)). Runs one cycle when a new state is
    /// pending — the newest, once: older ones queued behind it are counted in
    /// `skipped_states` — or when the deadline passed without one (the stale path, one cycle per
    /// period); returns `None` for a wake with nothing to do (a notification for a state already
    /// handled, or a signal).
    ///
    /// The cycle's planned release is the plant tick that produced the state, so its wake-up
    /// lateness is the state's way from the tick to this thread, and a miss is a publish after
    /// the next tick: the plant's own on-time rule.
    pub fn on_state_event<T: ControllerTransport>(&mut self, io: &mut T) -> Option<Flow> {
        let p = self.timing.period_ns;
        let newest = self.take_newest(io);
        let now = io.clock_ns();
        let release = match newest {
            Some(s) if self.is_new(&s) => {
                let tick = tick_of(s.t_pub_ns, p);
                // A foreign publisher's far-future timestamp must not overflow the deadline.
                self.stale_at_ns = tick
                    .saturating_add(p)
                    .saturating_add(self.timing.max_state_age_ns);
                self.plan_poll(tick.saturating_add(p));
                tick
            }
            _ if now >= self.stale_at_ns => {
                let due = self.stale_at_ns;
                // One stale cycle per period; after a stall, the next one a period from now.
                self.stale_at_ns = (due + p).max(tick_of(now, p) + p);
                self.plan_poll(tick_of(now, p) + p);
                due
            }
            _ => return None,
        };
        let release = self.next_event_release(release, now);
        LoopCounters::bump(&self.counters.cycles);
        self.poll_setpoints(io, release.index);
        Some(self.run_cycle(io, release, newest))
    }

    /// The controller is stopping: publishes its last command, the safe output flagged
    /// [`WheelTorqueCommand::LEAVING`] (answering the last state taken), so the plant zeroes its
    /// input at once instead of holding the last one until its watchdog trips. The daemons call
    /// it when the loop ends by a signal or a mismatch; the plant's own end needs none.
    pub fn leave<T: ControllerTransport>(&mut self, io: &mut T) {
        let now = io.clock_ns();
        let release = self.next_event_release(now, now);
        self.log = CycleLog::empty(release.index, now);
        self.publish(
            io,
            self.controller.safe_input(),
            self.last_seq.unwrap_or(0),
            release,
            ControlMode::SafeStop,
            WheelTorqueCommand::LEAVING,
        );
        // The recording shows the last command too (no cycle record: no cycle ran).
        self.log.estimates = self.controller.estimates().to_array();
        let _ = self.out.log.push(self.log);
    }

    /// The release of the next cycle not made by the timer (a state, the stale path, leaving).
    fn next_event_release(&mut self, planned_ns: u64, actual_ns: u64) -> Release {
        self.event_index += 1;
        Release {
            index: self.event_index,
            planned_ns,
            actual_ns,
            skipped: 0,
        }
    }

    /// When the state-released cycle must run without a new state (the stale path): the plant
    /// tick after the last state's, plus `max_state_age`.
    pub fn next_state_deadline(&self) -> u64 {
        self.stale_at_ns
    }

    /// The poll window around the plant tick `next_tick_ns`, where the next state is expected.
    fn plan_poll(&mut self, next_tick_ns: u64) {
        if self.timing.state_poll_ns == 0 {
            return;
        }
        self.poll_from_ns = next_tick_ns.saturating_sub(self.timing.state_poll_lead_ns);
        self.poll_until_ns = next_tick_ns
            .saturating_add(self.timing.state_poll_ns)
            .min(self.stale_at_ns);
    }

    /// How the state-released run waits at `now_ns`: inside the poll window it looks for the
    /// state without blocking; before the window it blocks until the window opens (or a state
    /// arrives); after it, until the stale deadline (or a state arrives). Before the plant's
    /// first state, and with no window configured, it only blocks.
    pub fn state_wait(&self, now_ns: u64) -> StateWait {
        if now_ns < self.poll_from_ns {
            StateWait::BlockUntil(self.poll_from_ns.min(self.stale_at_ns))
        } else if now_ns < self.poll_until_ns {
            StateWait::Poll {
                until_ns: self.poll_until_ns,
            }
        } else {
            StateWait::BlockUntil(self.stale_at_ns)
        }
    }

    /// Switches the cycle to release by state ([`run_on_state`] does it): misses are then
    /// publishes after the next plant tick, whatever `deadline_us` says, and the first stale
    /// deadline is `max_state_age` after the next tick from `now_ns`.
    pub fn release_on_state(&mut self, now_ns: u64) {
        let p = self.timing.period_ns;
        self.monitor = DeadlineMonitor::new(p);
        self.stale_at_ns = tick_of(now_ns, p)
            .saturating_add(p)
            .saturating_add(self.timing.max_state_age_ns);
    }

    /// A sample not handled yet: a newer `seq` of the same plant incarnation, or any sample of
    /// another incarnation (a restarted plant counts from 0 again).
    fn is_new(&self, s: &StateSample) -> bool {
        self.incarnation != Some(s.incarnation) || self.last_seq.is_none_or(|last| s.seq > last)
    }

    /// Drains the state queue to the newest state, counting the ones it skipped.
    fn take_newest<T: ControllerTransport>(&mut self, io: &mut T) -> Option<StateSample> {
        match io.take_newest_state() {
            Ok(Some(n)) => {
                if n.skipped > 0 {
                    self.counters
                        .skipped_states
                        .fetch_add(u64::from(n.skipped), Ordering::Relaxed);
                }
                Some(n.value)
            }
            Ok(None) => None,
            Err(_) => {
                LoopCounters::bump(&self.counters.receive_errors);
                None
            }
        }
    }

    /// One realtime cycle on the newest state taken (if any): the rules of `docs/runtime.md`,
    /// "Controller loop".
    fn run_cycle<T: ControllerTransport>(
        &mut self,
        io: &mut T,
        release: Release,
        newest: Option<StateSample>,
    ) -> Flow {
        let mut rec = CycleRecord::from_release(&release);
        let now = io.clock_ns();
        self.log = CycleLog::empty(release.index, now);
        let flow = match newest {
            Some(s) if self.is_new(&s) => {
                let age = now.saturating_sub(s.t_pub_ns);
                rec.set_state_age_ns(Some(age));
                self.log.state = Some(s);
                self.new_sample(io, &mut rec, &s, release, Some(age))
            }
            _ => {
                // A fault raised outside latches even while no state comes (before the plant's
                // first, or while it is gone).
                if let Some(cause) = self.fault_input.as_ref().and_then(|f| f.get()) {
                    let t = self.operating.fault(cause);
                    self.transitioned(t, release.index);
                }
                match self.last_seq {
                    None => LoopCounters::bump(&self.counters.waiting_for_plant),
                    Some(last) => {
                        let age = now.saturating_sub(self.last_t_pub_ns);
                        if age > self.timing.max_state_age_ns {
                            rec.set_state_age_ns(Some(age));
                            self.command_safe(io, &mut rec, last, release, SafeCause::Stale(age));
                        } else {
                            LoopCounters::bump(&self.counters.no_new_sample);
                        }
                    }
                }
                Flow::Continue
            }
        };
        self.finish(rec);
        flow
    }

    /// Lockstep clock: one new sample (the caller woke on the state event).
    pub fn on_sample<T: ControllerTransport>(
        &mut self,
        io: &mut T,
        s: &StateSample,
        index: u64,
    ) -> Flow {
        let now = io.clock_ns();
        self.log = CycleLog::empty(index, now);
        self.log.state = Some(*s);
        let release = Release {
            index,
            planned_ns: now,
            actual_ns: now,
            skipped: 0,
        };
        let mut rec = CycleRecord::from_release(&release);
        LoopCounters::bump(&self.counters.cycles);
        self.poll_setpoints(io, index);
        rec.set_state_age_ns(Some(now.saturating_sub(s.t_pub_ns)));
        let flow = self.new_sample(io, &mut rec, s, release, None);
        self.finish(rec);
        flow
    }

    /// A sample not handled yet (`age`: its age when the realtime cycle took it; lockstep
    /// judges no age): the plant's identity and scenario, the end of its run, then the cycle.
    fn new_sample<T: ControllerTransport>(
        &mut self,
        io: &mut T,
        rec: &mut CycleRecord,
        s: &StateSample,
        release: Release,
        age: Option<u64>,
    ) -> Flow {
        self.track_incarnation(s, release.index);
        self.last_seq = Some(s.seq);
        self.last_t_pub_ns = s.t_pub_ns;
        if let Some(what) = self.mismatch(s) {
            if !self.mismatch_seen {
                self.mismatch_seen = true;
                let _ = self.out.events.push(Event::Mismatch { seq: s.seq, what });
            }
            let t = self.operating.fault(FaultCause::ScenarioMismatch);
            self.transitioned(t, release.index);
        }
        if s.has(StateSample::END_OF_RUN) {
            if !s.has(StateSample::STOPPED_EARLY) {
                let _ = self.out.events.push(Event::EndOfRun { seq: s.seq });
                return Flow::EndOfRun;
            }
            // The plant stops before its run is over: its fault latches here too, and the
            // controller waits for the next plant (nothing to answer: nobody applies it).
            let fault = s.fault();
            if let Some(cause) = fault {
                let t = self.operating.fault(cause);
                self.transitioned(t, release.index);
            }
            let _ = self.out.events.push(Event::PlantLeft {
                cycle: release.index,
                seq: s.seq,
                fault,
            });
            return Flow::Continue;
        }
        match age {
            Some(age) if age > self.timing.max_state_age_ns => {
                self.command_safe(io, rec, s.seq, release, SafeCause::Stale(age))
            }
            _ => self.handle_sample(io, rec, s, release),
        }
        Flow::Continue
    }

    /// Whether `s` shows the robot at rest: the plant holds it ([`StateSample::STANDSTILL`]),
    /// or both measured wheel speeds are below the rest speed.
    fn is_at_rest(&self, s: &StateSample) -> bool {
        if s.has(StateSample::STANDSTILL) {
            return true;
        }
        let slow = |w: f64| w.is_finite() && w.abs() <= self.rest_wheel_speed;
        s.has(StateSample::VALID_WHEELS) && slow(s.wheel_speed_r) && slow(s.wheel_speed_l)
    }

    /// The operating state's part of a new state: faults it reports or that were raised
    /// outside, the end of a stop, a pending reset.
    fn operate_on(&mut self, s: &StateSample, cycle: u64) {
        let external = self.fault_input.as_ref().and_then(|f| f.get());
        self.log.fault_input = external.map_or(0, |c| c as u32);
        let reported = s.fault();
        if let Some(cause) = reported.or(external) {
            let t = self.operating.fault(cause);
            self.transitioned(t, cycle);
        }
        let cause_present = reported.is_some() || external.is_some() || self.mismatch_seen;
        self.at_rest = self.is_at_rest(s);
        match self.operating.cycle(self.at_rest, cause_present) {
            Some(Cycled::Transition(t)) | Some(Cycled::Reset(ResetOutcome::Cleared(t))) => {
                self.transitioned(Some(t), cycle)
            }
            Some(Cycled::Reset(ResetOutcome::Failed(cause))) => {
                LoopCounters::bump(&self.counters.resets_failed);
                let _ = self.out.events.push(Event::ResetFailed { cycle, cause });
            }
            None => {}
        }
    }

    fn finish(&mut self, mut rec: CycleRecord) {
        rec.set_cycle_end(monotonic_now_ns());
        if self.monitor.classify(&mut rec) {
            LoopCounters::bump(&self.counters.misses);
        }
        if self.log.state.is_some() || self.log.command.is_some() {
            let log = &mut self.log;
            log.wake_lateness_ns = rec.wake_lateness_ns as i64;
            log.compute_ns = u64::from(rec.compute_ns);
            log.state_age_ns = rec.state_age_ns;
            log.cycle_end_ns = rec.response_ns;
            log.estimates = self.controller.estimates().to_array();
            let _ = self.out.log.push(*log);
        }
        let _ = self.out.records.push(rec);
    }

    /// A simulated plant's time is `seq` periods and its sample 0 is the scenario's start: a
    /// plant started with another rate or scenario file shows at once.
    fn mismatch(&self, s: &StateSample) -> Option<Mismatch> {
        // The final sample of a run (END_OF_RUN) may be published off the period grid, e.g.
        // when the plant is stopped by a signal.
        if !s.has(StateSample::SIMULATED) || s.has(StateSample::END_OF_RUN) {
            return None;
        }
        if s.seq > 0 {
            let expected = s.seq as f64 * self.period_s;
            if (s.sim_time_s - expected).abs() > 1e-6 * expected {
                return Some(Mismatch::Rate {
                    plant_period_s: s.sim_time_s / s.seq as f64,
                });
            }
        } else {
            let i = &self.initial;
            let off = |a: f64, b: f64| (a - b).abs() > 1e-9 * (1.0 + b.abs());
            if off(s.x, i.x) || off(s.y, i.y) || off(s.theta, i.theta) {
                return Some(Mismatch::InitialState {
                    x: s.x,
                    y: s.y,
                    theta: s.theta,
                });
            }
        }
        None
    }

    fn validity(&self, s: &StateSample) -> Result<(), InvalidReason> {
        if !s.is_finite() {
            return Err(InvalidReason::NonFinite);
        }
        if !s.has(StateSample::VALID_POSE | StateSample::VALID_VELOCITY) {
            return Err(InvalidReason::MissingValidity);
        }
        let state = PlantState {
            x: s.x,
            y: s.y,
            theta: s.theta,
            v: s.v,
            omega: s.omega,
        };
        if rtdrive_control::sim::diverged(&state, self.range_bound)
            || self.workspace.is_some_and(|w| !w.contains(&state))
        {
            return Err(InvalidReason::OutOfRange);
        }
        Ok(())
    }

    /// A new sample, fresh by age: check it, run the law, publish.
    fn handle_sample<T: ControllerTransport>(
        &mut self,
        io: &mut T,
        rec: &mut CycleRecord,
        s: &StateSample,
        release: Release,
    ) {
        self.last_sim_time_s = s.sim_time_s;
        self.operate_on(s, release.index);
        if let Err(reason) = self.validity(s) {
            let _ = self.out.events.push(Event::Invalid {
                cycle: release.index,
                seq: s.seq,
                reason,
            });
            self.command_safe(io, rec, s.seq, release, SafeCause::Invalid);
            return;
        }
        if self.stale {
            self.stale = false;
            self.controller.set_adaptation_frozen(false);
            let _ = self.out.events.push(Event::StaleEnded {
                cycle: release.index,
                seq: s.seq,
            });
        }
        if !self.operating.law_applies() {
            // Held, stopping or faulted: the law does not run, the plant holds the robot.
            self.publish(
                io,
                self.controller.safe_input(),
                s.seq,
                release,
                ControlMode::Hold,
                0,
            );
            return;
        }
        let start = monotonic_now_ns();
        if let Some(goal) = self.goals.update(s.sim_time_s).filter(|g| *g != self.goal) {
            self.goal = goal;
            self.lift_restart = true;
        }
        let m = self.measurement(s);
        if self.lift_restart {
            self.lift_restart = false;
            self.controller.restart_lift(Pose {
                x: m.x,
                y: m.y,
                theta: m.theta,
            });
        }
        if let Some(twist) = self.commands.due(s.sim_time_s) {
            // Validated against the law and the limits when the scenario was built.
            let _ = self.controller.command_velocity(twist);
        }
        let step = self.controller.step(&m);
        if let Some(v) = self.controller.velocity_reference() {
            self.counters
                .velocity_timeouts
                .store(v.timeouts(), Ordering::Relaxed);
        }
        let (applied, saturated) = self.limits.enforce(step.input);
        rec.set_compute(start, monotonic_now_ns());
        LoopCounters::bump(&self.counters.steps);
        let mut flags = 0;
        if saturated {
            flags |= WheelTorqueCommand::SATURATED;
            LoopCounters::bump(&self.counters.saturated);
        }
        self.publish(
            io,
            applied,
            s.seq,
            release,
            control_mode_of(step.mode),
            flags,
        );
        let state = PlantState {
            x: s.x,
            y: s.y,
            theta: s.theta,
            v: s.v,
            omega: s.omega,
        };
        let _ = self.out.rows.push(Row {
            t: s.sim_time_s,
            state,
            wheel_speeds: (s.wheel_speed_r, s.wheel_speed_l),
            velocity: (s.v, s.omega),
            step,
            applied,
            saturated,
            estimates: self.controller.estimates(),
            reference_from_commands: self.controller.reference_from_commands(),
        });
    }

    /// The measurement the law sees: the state in the goal frame (regulation) or with the
    /// reference's clock (tracking).
    fn measurement(&self, s: &StateSample) -> Measurement {
        if self.regulation {
            let g = &self.goal;
            let (sg, cg) = g.theta.sin_cos();
            let (dx, dy) = (s.x - g.x, s.y - g.y);
            Measurement {
                t: s.sim_time_s,
                x: cg * dx + sg * dy,
                y: -sg * dx + cg * dy,
                theta: s.theta - g.theta,
                v: s.v,
                omega: s.omega,
            }
        } else {
            Measurement {
                t: s.sim_time_s - self.reference_t0,
                x: s.x,
                y: s.y,
                theta: s.theta,
                v: s.v,
                omega: s.omega,
            }
        }
    }

    fn command_safe<T: ControllerTransport>(
        &mut self,
        io: &mut T,
        rec: &mut CycleRecord,
        answers: u64,
        release: Release,
        cause: SafeCause,
    ) {
        match cause {
            SafeCause::Stale(age_ns) => {
                rec.mark_stale_input();
                LoopCounters::bump(&self.counters.stale);
                if !self.stale {
                    self.stale = true;
                    let _ = self.out.events.push(Event::StaleBegan {
                        cycle: release.index,
                        last_seq: answers,
                        age_ns,
                    });
                }
            }
            SafeCause::Invalid => {
                rec.mark_invalid_input();
                LoopCounters::bump(&self.counters.invalid);
            }
        }
        self.controller.set_adaptation_frozen(true);
        let flags = match cause {
            SafeCause::Stale(_) => WheelTorqueCommand::STALE_INPUT,
            SafeCause::Invalid => WheelTorqueCommand::INVALID_INPUT,
        };
        self.publish(
            io,
            self.controller.safe_input(),
            answers,
            release,
            ControlMode::SafeStop,
            flags,
        );
    }

    fn publish<T: ControllerTransport>(
        &mut self,
        io: &mut T,
        input: PlantInput,
        answers: u64,
        release: Release,
        mode: ControlMode,
        flags: u32,
    ) {
        self.command_seq += 1;
        let flags = if self.operating.reset_pending() {
            flags | WheelTorqueCommand::RESET
        } else {
            flags
        };
        let command = WheelTorqueCommand {
            seq: self.command_seq,
            answers_seq: answers,
            t_release_ns: release.actual_ns,
            t_publish_ns: monotonic_now_ns(),
            u: input.components(),
            kind: self.kind as u32,
            mode: mode as u32,
            flags,
            incarnation: self.incarnation.unwrap_or(0),
            origin: self.origin,
        };
        self.log.command = Some(command);
        if io.publish_command(&command).is_err() {
            LoopCounters::bump(&self.counters.publish_errors);
            let _ = self.out.events.push(Event::PublishFailed {
                cycle: release.index,
            });
        } else {
            LoopCounters::bump(&self.counters.commands);
        }
    }

    /// Applies pending setpoints (non-blocking).
    fn poll_setpoints<T: ControllerTransport>(&mut self, io: &mut T, cycle: u64) {
        while let Ok(Some(sp)) = io.next_setpoint() {
            LoopCounters::bump(&self.counters.setpoints);
            self.counters
                .last_setpoint_seq
                .store(sp.seq, Ordering::Relaxed);
            match self.apply_setpoint(&sp, cycle) {
                Ok(()) => {
                    let _ = self.out.events.push(Event::Setpoint {
                        cycle,
                        kind: sp.kind,
                        setpoint: sp,
                        plant_time_s: self.last_sim_time_s,
                        incarnation: self.incarnation.unwrap_or(0),
                    });
                }
                Err(reason) => {
                    LoopCounters::bump(&self.counters.setpoints_rejected);
                    let _ = self.out.events.push(Event::SetpointRejected {
                        cycle,
                        kind: sp.kind,
                        setpoint: sp,
                        reason,
                    });
                }
            }
        }
    }

    /// Applies one setpoint. Goals and references change the target in any operating state
    /// (they take effect at once only while `active`); stop, resume and reset are the
    /// operator's commands to the operating state.
    fn apply_setpoint(&mut self, sp: &Setpoint, cycle: u64) -> Result<(), SetpointRefusal> {
        if sp.t_sent_ns < self.setpoints_from_ns {
            return Err(SetpointRefusal::SentBeforeStart);
        }
        if !sp.is_finite() {
            return Err(SetpointRefusal::NotFinite);
        }
        let bounds = self.workspace.unwrap_or(DEFAULT_WORKSPACE);
        let kind = sp
            .setpoint_kind()
            .map_err(|_| SetpointRefusal::UnknownKind)?;
        match kind {
            SetpointKind::Goal => {
                if !self.regulation {
                    return Err(SetpointRefusal::NotForThisLaw);
                }
                if !bounds.contains_position(sp.goal[0], sp.goal[1]) {
                    return Err(SetpointRefusal::OutsideWorkspace);
                }
                let goal = Pose {
                    x: sp.goal[0],
                    y: sp.goal[1],
                    theta: sp.goal[2],
                };
                if goal != self.goal {
                    // The lift restarts at the next sample, in the new goal frame; the same goal
                    // again keeps it (and the scenario's lifted start angles).
                    self.goal = goal;
                    self.lift_restart = true;
                }
                Ok(())
            }
            SetpointKind::Reference => {
                if self.regulation {
                    return Err(SetpointRefusal::NotForThisLaw);
                }
                let [x0, y0, theta0, v, omega] = sp.reference;
                let state = PlantState {
                    x: x0,
                    y: y0,
                    theta: 0.0,
                    v,
                    omega,
                };
                if !bounds.contains(&state) {
                    return Err(SetpointRefusal::OutsideWorkspace);
                }
                self.controller.set_reference(Reference {
                    x0,
                    y0,
                    theta0,
                    v,
                    omega,
                });
                self.reference_t0 = self.last_sim_time_s;
                self.reference_resume = None;
                Ok(())
            }
            SetpointKind::Stop => {
                let t = self.operating.stop(self.at_rest);
                self.transitioned(t, cycle);
                Ok(())
            }
            SetpointKind::Resume => match self.operating.resume() {
                Ok(t) => {
                    if t.is_some() {
                        // The law starts its run again where the robot is now (it may have
                        // moved while held), keeping its estimates and the target.
                        self.controller.restart_from(&self.initial_controller, true);
                        self.lift_restart = true;
                    }
                    self.transitioned(t, cycle);
                    Ok(())
                }
                Err(Refusal::Faulted(cause)) => Err(SetpointRefusal::Faulted(cause)),
            },
            SetpointKind::Reset => {
                self.operating.reset();
                Ok(())
            }
            SetpointKind::Velocity => {
                let twist = Twist {
                    v: sp.velocity[0],
                    omega: sp.velocity[1],
                };
                // In force from this cycle on for `cmd_timeout_ms`, counted in periods: the
                // timeout runs from the receipt on this host, whatever the sender's clock says.
                match self.controller.command_velocity(twist) {
                    Ok(()) => {
                        LoopCounters::bump(&self.counters.velocity_commands);
                        Ok(())
                    }
                    Err(CommandRefusal::RegulationLaw) => Err(SetpointRefusal::NotForThisLaw),
                    Err(CommandRefusal::Invalid(_)) => Err(SetpointRefusal::NotFinite),
                }
            }
            SetpointKind::Law => Err(SetpointRefusal::NotImplemented),
        }
    }
}

enum SafeCause {
    Stale(u64),
    Invalid,
}

/// How a run of the cycle ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ended {
    /// The plant published the last sample of its run.
    EndOfRun,
    /// The shutdown flag was raised.
    Signal,
}

impl Ended {
    fn of(flow: Flow) -> Option<Ended> {
        match flow {
            Flow::Continue => None,
            Flow::EndOfRun => Some(Ended::EndOfRun),
        }
    }
}

/// Cycles a reset waits for the fault's cause to go: one second of periods, at least 50.
fn reset_window(period_ns: u64) -> u32 {
    (1_000_000_000 / period_ns.max(1)).clamp(50, 100_000) as u32
}

/// Default [`ControlCycle::rest_wheel_speed`], rad/s: about two velocity steps of an X-series
/// servo (0.229 rpm = 0.024 rad/s); a wheel of 33 mm then rolls below 1.7 mm/s.
pub const DEFAULT_REST_WHEEL_SPEED: f64 = 0.05;

/// The origin a cycle stamps on its commands unless told its pairing
/// ([`ControlCycle::with_origin`]), and the one a plant core accepts unless paired
/// ([`crate::plant::CoreConfig::origin`]): loops that are their own pair (the bench's socket
/// loops, replays, the tests) agree without being told. No daemon's pairing is 0
/// ([`rtdrive_ipc::Pairing::draw`]), so a paired plant refuses a command that leaves it unset.
pub const DEFAULT_ORIGIN: u64 = 0;

/// The origin of a plant daemon that no controller has paired with yet: no controller's pairing
/// is this ([`rtdrive_ipc::Pairing::draw`]), so it applies no command.
pub const UNPAIRED: u64 = u64::MAX;

/// The realtime run: releases on the absolute grid `k · period + release_offset`
/// ([`Ticker`]: `clock_nanosleep(TIMER_ABSTIME)`), one [`ControlCycle::on_release`] each,
/// until the run ends. `shutdown` is checked before every release.
pub fn run_realtime<T: ControllerTransport>(
    cycle: &mut ControlCycle,
    io: &mut T,
    timing: &LoopTiming,
    shutdown: &AtomicBool,
) -> Result<Ended, rtdrive_rt::ticker::TickerError> {
    let first = first_release(monotonic_now_ns(), timing);
    let mut ticker = Ticker::new(timing.period_ns, first)?;
    loop {
        if shutdown.load(Ordering::Relaxed) {
            return Ok(Ended::Signal);
        }
        let release = ticker.wait();
        if let Some(end) = Ended::of(cycle.on_release(io, release)) {
            return Ok(end);
        }
    }
}

/// How the state-released run waits next ([`ControlCycle::state_wait`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateWait {
    /// Inside the poll window: look for the state without blocking, until `until_ns`.
    Poll { until_ns: u64 },
    /// Block on the state event until a state may be pending or this absolute time.
    BlockUntil(u64),
}

/// The realtime run released by the state, until the run ends: one
/// [`ControlCycle::on_state_event`] after every wake of a blocking
/// [`ControllerTransport::wait_for_state_until`] to an absolute deadline, and, inside the poll
/// window around each expected plant tick (`state_poll_lead`, `state_poll`; none by default in
/// [`LoopTiming::at_rate`]), after every look at the state queue without blocking
/// ([`ControlCycle::state_wait`]).
///
/// The window is bounded: it closes at an absolute time at most `state_poll_lead +
/// state_poll` after it opened, whatever arrives, and the run blocks again until the next one,
/// so polling costs at most that share of each period (counted in `state_poll_ns`) and never
/// the throttling an unbounded spin under `SCHED_FIFO` earns. Why: `docs/runtime.md`, "Poll
/// windows". `shutdown` is checked after every wake and every look (at least once per period).
pub fn run_on_state<T: ControllerTransport>(
    cycle: &mut ControlCycle,
    io: &mut T,
    shutdown: &AtomicBool,
) -> Ended {
    cycle.release_on_state(monotonic_now_ns());
    // When the current poll window was entered, while in it.
    let mut polling_since: Option<u64> = None;
    loop {
        if shutdown.load(Ordering::Relaxed) {
            return Ended::Signal;
        }
        let now = monotonic_now_ns();
        match cycle.state_wait(now) {
            StateWait::Poll { .. } => {
                if polling_since.is_none() {
                    polling_since = Some(now);
                    LoopCounters::bump(&cycle.counters.state_polls);
                }
                core::hint::spin_loop();
            }
            StateWait::BlockUntil(deadline) => {
                if let Some(since) = polling_since.take() {
                    cycle.counters.state_poll_ended(now - since, false);
                }
                if io.wait_for_state_until(deadline).is_err() {
                    LoopCounters::bump(&cycle.counters.receive_errors);
                    // A transport that cannot wait must not turn this loop into a spin.
                    let left = deadline.saturating_sub(monotonic_now_ns());
                    std::thread::sleep(std::time::Duration::from_nanos(left));
                }
            }
        }
        let flow = cycle.on_state_event(io);
        if flow.is_some() {
            if let Some(since) = polling_since.take() {
                // Up to the look that found the state (the cycle itself is not polling).
                cycle
                    .counters
                    .state_poll_ended(now.saturating_sub(since), true);
            }
        }
        if let Some(end) = flow.and_then(Ended::of) {
            return end;
        }
    }
}

/// The lockstep run: blocks on the state event and handles every state in order
/// ([`ControlCycle::on_sample`]), until the run ends. The wait is chunked so that `shutdown`
/// is checked at least every 100 ms.
pub fn run_lockstep<T: ControllerTransport>(
    cycle: &mut ControlCycle,
    io: &mut T,
    shutdown: &AtomicBool,
) -> Ended {
    const CHUNK_NS: u64 = 100_000_000;
    let mut index = 0;
    loop {
        if shutdown.load(Ordering::Relaxed) {
            return Ended::Signal;
        }
        // An error or an interruption only means "look again".
        let _: Result<Wake, _> = io.wait_for_state_until(monotonic_now_ns() + CHUNK_NS);
        while let Ok(Some(sample)) = io.next_state() {
            index += 1;
            if let Some(end) = Ended::of(cycle.on_sample(io, &sample, index)) {
                return end;
            }
        }
    }
}
