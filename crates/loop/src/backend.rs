//! The plant backend: what the plant loop drives, be it the simulated unicycle or, later, a
//! bridge to real motor drives.
//!
//! # Overview
//!
//! The loop (see [`crate::plant`]) owns timing, the command protocol, the watchdog, the
//! controlled stop and publishing; a [`PlantBackend`] owns the robot. The loop talks to it
//! through these calls:
//!
//! | call | simulator ([`SimulatorBackend`]) | hardware bridge |
//! | --- | --- | --- |
//! | [`start`](PlantBackend::start) | reset to the scenario's initial state | open the bus, enable the drives, first reading |
//! | [`apply`](PlantBackend::apply) | store the input held over the coming period (acting from the scenario's loop delay after the tick, SPEC §7.1) | send the set-point to the drives *now* |
//! | [`advance`](PlantBackend::advance) | integrate the held input over one period (RK4) | latch encoders / cycle the fieldbus; real time passed by itself |
//! | [`sample`](PlantBackend::sample) | the state after the last period, wheel angles included | the latest measurement (wheel positions too), with its timestamp and validity |
//! | [`disable`](PlantBackend::disable) | no input acts until `enable` | torque off on every drive (stop category 0) |
//! | [`enable`](PlantBackend::enable) | inputs act again | clear what the drives latched, torque on |
//!
//! There is no "zero torque" call: zero torque is no stop for a moving robot (it coasts, and
//! rolls on a slope). Every stop with a working drive is the plant core's controlled stop
//! ([`crate::stop`]), made of ordinary `apply` calls from the wheel angles and speeds the
//! samples carry; `disable` is for what leaves no working drive, and for a robot at rest.
//!
//! # Why `apply` and `advance` are separate
//!
//! A simulator applies a command *at the tick* and lets it act over the whole period (that is
//! what makes a lockstep run reproduce `rtdrive sim` exactly). A motor drive must get a command
//! *when it arrives*: holding it until the next tick would add up to a period of dead time.
//! Splitting "this is the input now" from "a period has ended" serves both: the loop asks
//! [`BackendInfo::timing`] and calls `apply` at the tick ([`CommandTiming::AtTick`]) or on arrival
//! ([`CommandTiming::OnArrival`]), and calls `advance` once per period either way.
//!
//! # Contract
//!
//! Every backend must keep these rules; [`crate::conformance`] checks them, and a hardware bridge
//! runs the same suite against its wire-level emulator.
//!
//! * **Call order.** `start` once, then any sequence of `apply`, `advance`, `sample`,
//!   `disable` and `enable`; `shutdown` last. Calls before `start` fail with
//!   [`BackendError::NotStarted`] (`disable` and `shutdown` do nothing then).
//! * **Real-time safety.** After `start`, no call may allocate, block longer than a small fraction
//!   of a period, or log: they run on the SCHED_FIFO loop thread. Errors are `Copy` values.
//! * **Inputs.** `apply` accepts the kinds listed in [`BackendInfo::inputs`]; any other kind fails
//!   with [`BackendError::InputMismatch`] and a non-finite input with
//!   [`BackendError::NonFiniteInput`], both leaving the previous input in force. An accepted input
//!   stays in force until the next `apply` (zero-order hold): the backend never invents a
//!   command.
//! * **Zero.** The zero input of an accepted kind produces no actuation effort: a robot at rest
//!   stays at rest, exactly for a simulator.
//! * **`disable`** is infallible, idempotent, and takes effect immediately: afterwards the
//!   drives exert no effort (torque off) and no `apply` moves the robot until `enable`, which
//!   brings them back holding the last input (the core applies its own right after).
//! * **Wheel angles.** [`Sample::wheel_angles`], when the wheels are valid, is each wheel's
//!   angle since start (continuous, no wrap), so that its change over a period agrees with the
//!   wheel speeds: the controlled stop holds a position with them.
//! * **Samples.** [`Sample::t_s`] increases strictly from one `advance` to the next;
//!   [`Sample::measured_ns`] (hardware) is `CLOCK_MONOTONIC` and never decreases. Quantities the
//!   backend could not measure this period are marked invalid in [`Sample::validity`] rather
//!   than reported as an error: a missed encoder frame is a degraded sample, not a fault. A valid
//!   quantity is finite; wheel speeds, when valid, agree with (ν, ω) through the geometry in
//!   [`BackendInfo::geometry`]: `w_r = (ν + L ω / 2) / R`, `w_l = (ν − L ω / 2) / R`.
//! * **Errors** from `apply`, `advance` or `sample` are faults the run cannot continue through
//!   (lost bus, drive fault, mismatched input from a buggy caller): no working drive is left to
//!   stop with, so the loop shuts the backend down (torque off), publishes a final state and
//!   exits with a runtime failure.

use rtdrive_control::delay::{DelayLine, LoopDelay};
use rtdrive_control::noise::MeasurementNoise;
use rtdrive_control::plant::{InputMismatch, PlantModel};
use rtdrive_control::{PlantInput, PlantState, RobotParams, Unicycle};
use rtdrive_ipc::{FaultCause, StateSample};

pub use crate::timing::Period;

/// When the loop hands a command to the backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandTiming {
    /// At the tick that ends the period the command was computed for; the backend holds it
    /// over that period (simulators: the sampled-data order of the offline simulator).
    AtTick,
    /// As soon as it arrives (motor drives: no added dead time). At ticks the loop calls `apply`
    /// only to enforce the watchdog's zero input.
    OnArrival,
}

/// Which [`PlantInput`] kinds a backend takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct InputKinds {
    /// [`PlantInput::WheelSpeeds`].
    pub wheel_speeds: bool,
    /// [`PlantInput::WheelTorques`].
    pub wheel_torques: bool,
    /// [`PlantInput::ForceMoment`].
    pub force_moment: bool,
}

impl InputKinds {
    /// Whether `input`'s kind is accepted.
    pub fn accepts(&self, input: &PlantInput) -> bool {
        match input {
            PlantInput::WheelSpeeds { .. } => self.wheel_speeds,
            PlantInput::WheelTorques { .. } => self.wheel_torques,
            PlantInput::ForceMoment { .. } => self.force_moment,
        }
    }
}

/// Wheel geometry, for wheel speeds ⇄ body velocities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// Wheel radius R.
    pub wheel_radius: f64,
    /// Axle length L (distance between the wheels).
    pub axle_length: f64,
}

impl Geometry {
    /// Wheel speeds `(w_r, w_l)` of the body velocities `(v, ω)`.
    pub fn wheel_speeds(&self, v: f64, omega: f64) -> [f64; 2] {
        [
            (v + self.axle_length * omega / 2.0) / self.wheel_radius,
            (v - self.axle_length * omega / 2.0) / self.wheel_radius,
        ]
    }
}

/// What the loop must know about a backend before it starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackendInfo {
    /// When commands are applied.
    pub timing: CommandTiming,
    /// The state is simulated (sets `SIMULATED` on every published sample).
    pub simulated: bool,
    /// The backend can run without a wall clock (`--clock lockstep`); hardware cannot.
    pub supports_lockstep: bool,
    /// Accepted input kinds.
    pub inputs: InputKinds,
    /// The robot's wheel geometry.
    pub geometry: Geometry,
}

/// Which fields of a [`Sample`] hold a measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Validity {
    /// `x`, `y`, `theta`.
    pub pose: bool,
    /// `v`, `omega`.
    pub velocity: bool,
    /// The wheel speeds and angles.
    pub wheels: bool,
}

impl Validity {
    /// Everything valid.
    pub const ALL: Validity = Validity {
        pose: true,
        velocity: true,
        wheels: true,
    };

    /// The `StateSample::VALID_*` bits of this validity.
    pub fn flags(&self) -> u32 {
        let mut f = 0;
        if self.pose {
            f |= StateSample::VALID_POSE;
        }
        if self.velocity {
            f |= StateSample::VALID_VELOCITY;
        }
        if self.wheels {
            f |= StateSample::VALID_WHEELS;
        }
        f
    }
}

/// One measurement of the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Backend time of the measurement, s since `start` (simulator: simulated time).
    pub t_s: f64,
    /// `CLOCK_MONOTONIC` ns at which the measurement was taken (hardware: the drive's
    /// timestamp mapped to the host clock); `None` when time is simulated.
    pub measured_ns: Option<u64>,
    /// Pose and body velocities.
    pub state: PlantState,
    /// Wheel angular speeds `[w_r, w_l]`, rad/s.
    pub wheel_speeds: [f64; 2],
    /// Wheel angles `[φ_r, φ_l]` since start, rad, continuous (valid with the wheel speeds).
    pub wheel_angles: [f64; 2],
    /// Which of the above are measurements (`wheels`: speeds and angles).
    pub validity: Validity,
    /// The pose is an external measurement (`rtdrive/<instance>/pose`), not odometry; sets
    /// `StateSample::POSE_EXTERNAL`. Always false for a simulator.
    pub pose_external: bool,
    /// Round trip of the bus transaction that measured this sample, when one was made in this
    /// period (a hardware bridge; `None` for a simulator, and for a bridge that reused its last
    /// measurement after a stall). The plant's `bus_rtt` histogram.
    pub bus_round_trip_ns: Option<u64>,
}

/// A backend fault. `Copy` and allocation-free, so the RT thread can hand it on as it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum BackendError {
    /// A call other than `start` came first.
    #[error("backend used before start")]
    NotStarted,
    /// `apply` got an input kind the backend does not take.
    #[error("backend `{backend}` does not take {got} inputs")]
    InputMismatch {
        /// The backend.
        backend: &'static str,
        /// The rejected kind.
        got: &'static str,
    },
    /// `apply` got a NaN or infinite input.
    #[error("non-finite input")]
    NonFiniteInput,
    /// A drive reported a fault.
    #[error("drive fault {code:#x} on {axis}")]
    Fault {
        /// Which drive/axis.
        axis: &'static str,
        /// The drive's fault code.
        code: u32,
        /// What kind of fault it is, as the operating states name it.
        cause: FaultCause,
    },
    /// Communication with a device was lost.
    #[error("lost communication with {device}")]
    Communication {
        /// Which device.
        device: &'static str,
    },
}

impl BackendError {
    /// The operating states' name of this fault: a lost bus, a drive's own fault, or a
    /// [`FaultCause::DriveFault`] for a misuse of the backend.
    pub fn fault_cause(&self) -> FaultCause {
        match self {
            BackendError::Fault { cause, .. } => *cause,
            BackendError::Communication { .. } => FaultCause::BusLost,
            _ => FaultCause::DriveFault,
        }
    }
}

/// The name of an input's kind, for errors.
pub fn input_kind_name(input: &PlantInput) -> &'static str {
    match input {
        PlantInput::WheelSpeeds { .. } => "wheel-speed",
        PlantInput::WheelTorques { .. } => "wheel-torque",
        PlantInput::ForceMoment { .. } => "force/moment",
    }
}

/// How the loop starts a backend.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartContext {
    /// The loop's period.
    pub period: Period,
    /// Whether the loop runs on the wall clock (`false`: lockstep, simulated time only).
    pub realtime: bool,
    /// A fault that leaves no working drive was latched before this start (a previous plant
    /// process ended on it): bring the drives up without torque, and leave what they latched
    /// themselves (a hardware error, a tripped Bus Watchdog) for [`PlantBackend::enable`].
    pub torque_off: bool,
}

/// A robot the plant loop can drive. See the [module docs](self) for the contract.
pub trait PlantBackend {
    /// Short name for logs and reports (`"simulator"`).
    fn name(&self) -> &'static str;

    /// Capabilities; constant over the backend's life.
    fn info(&self) -> BackendInfo;

    /// Brings the robot up and returns its first sample (t = 0).
    fn start(&mut self, ctx: &StartContext) -> Result<Sample, BackendError>;

    /// Makes `input` the actuation in force (see [`CommandTiming`] for when it is called).
    fn apply(&mut self, input: &PlantInput) -> Result<(), BackendError>;

    /// One period of the plant's clock has ended.
    fn advance(&mut self, period: Period) -> Result<(), BackendError>;

    /// One period that ended while the loop was stalled has ended: the loop catches up over
    /// several periods in one tick and calls this for every one but the last, which gets
    /// [`advance`](Self::advance). Hardware time has passed by itself, so a bridge must not
    /// measure these periods one after another on the bus (each transaction would take real
    /// time the loop no longer has); it only counts them, and the last period's transaction
    /// measures the robot once. Default: [`advance`](Self::advance) — a simulator integrates
    /// every period, so a stalled run stays identical to an unstalled one.
    fn advance_late(&mut self, period: Period) -> Result<(), BackendError> {
        self.advance(period)
    }

    /// The latest measurement.
    fn sample(&mut self) -> Result<Sample, BackendError>;

    /// Torque off at once (stop category 0: a fault that leaves no working drive, or a robot at
    /// rest whose torque may go). Infallible, idempotent; until [`enable`](Self::enable) no
    /// input moves the robot.
    fn disable(&mut self);

    /// Leaves the robot for good (end of run, at rest; or after a failure). Default:
    /// [`disable`](Self::disable).
    fn shutdown(&mut self) {
        self.disable();
    }

    /// A fault the robot has now that keeps it from moving (found at start or since, e.g. a
    /// pose that cannot be trusted, a drive that reports an error): the plant latches it and
    /// applies no command until a reset finds it gone. Default: none.
    fn fault(&self) -> Option<FaultCause> {
        None
    }

    /// Brings the drives back after [`disable`](Self::disable) (an operator's reset, or motion
    /// after a rest with torque off): clears what they latched (a servo's hardware error, a
    /// tripped watchdog), configures them again and enables torque, holding the zero input.
    /// `Err` when a drive cannot be brought back (the cause persists).
    fn enable(&mut self) -> Result<(), BackendError>;
}

/// The simulated robot: [`rtdrive_control::Unicycle`] (kinematic or dynamic), integrated by RK4
/// exactly as the offline simulator does, including the scenario's loop delay (SPEC §7.1): the
/// input applied at a tick acts from `delay` after it, through the same
/// [`DelayLine`] the offline simulator uses; with the scenario's wheel friction. `disable` is
/// not delayed. With the scenario's `[noise]` its samples are measurements of the state
/// ([`MeasurementNoise`], period by period), as the offline simulator's controller sees them.
/// Its wheel angles are the distance and heading it integrated, through the true geometry
/// (`φ_r,l = (s ± L ψ/2)/R`), exact for a held input on the frictionless models.
#[derive(Debug, Clone)]
pub struct SimulatorBackend {
    plant: Unicycle,
    /// What a sample adds to the true state (`None`: the state itself).
    noise: Option<MeasurementNoise>,
    initial: PlantState,
    /// The inputs applied at the last ticks (the newest held over the coming period), and which
    /// of them act when; before any `apply`, the zero of the model's input.
    line: DelayLine,
    /// Periods advanced since start.
    periods: u64,
    t_s: f64,
    started: bool,
    /// Torque off: the zero input acts, whatever is applied, until `enable`.
    disabled: bool,
    /// Distance rolled since start (trapezoid of v over each period).
    distance: f64,
    /// Heading at start (ψ = θ − θ0).
    theta0: f64,
}

impl SimulatorBackend {
    /// A simulator of `robot` under `model`, starting at `initial`, without a loop delay.
    pub fn new(robot: RobotParams, model: PlantModel, initial: PlantState) -> Self {
        Self::with_delay(robot, model, initial, LoopDelay::NONE)
    }

    /// A simulator whose applied inputs act `delay` after their tick (SPEC §7.1).
    pub fn with_delay(
        robot: RobotParams,
        model: PlantModel,
        initial: PlantState,
        delay: LoopDelay,
    ) -> Self {
        SimulatorBackend {
            plant: Unicycle::new(robot, model, initial),
            noise: None,
            initial,
            line: DelayLine::new(delay, Self::zero_of(model)),
            periods: 0,
            t_s: 0.0,
            started: false,
            disabled: false,
            distance: 0.0,
            theta0: initial.theta,
        }
    }

    /// The simulator of a validated scenario, with its loop delay and its measurement noise.
    pub fn from_setup(setup: &rtdrive_control::Setup) -> Self {
        let mut sim = Self::with_delay(
            setup.robot,
            setup.plant_model,
            setup.initial_state,
            setup.delay,
        );
        sim.noise = setup.noise;
        sim.plant = setup.plant();
        sim
    }

    /// The same simulator with friction and a slope on its (dynamic) robot.
    pub fn with_resistance(mut self, r: rtdrive_control::plant::Resistance) -> Self {
        self.plant = self.plant.clone().with_resistance(r);
        self
    }

    /// Wheel angles of distance `s` and heading change `psi`.
    fn wheel_angles(&self, s: f64, psi: f64) -> [f64; 2] {
        let p = self.plant.params();
        [
            (s + p.axle_length * psi / 2.0) / p.wheel_radius,
            (s - p.axle_length * psi / 2.0) / p.wheel_radius,
        ]
    }

    /// The model's own zero input.
    fn zero_of(model: PlantModel) -> PlantInput {
        match model {
            PlantModel::Kinematic => PlantInput::WheelSpeeds {
                right: 0.0,
                left: 0.0,
            },
            PlantModel::Dynamic => PlantInput::ForceMoment {
                force: 0.0,
                moment: 0.0,
            },
        }
    }

    /// The simulated state (for tests).
    pub fn state(&self) -> PlantState {
        self.plant.state()
    }
}

impl PlantBackend for SimulatorBackend {
    fn name(&self) -> &'static str {
        "simulator"
    }

    fn info(&self) -> BackendInfo {
        let p = self.plant.params();
        let kinematic = self.plant.model() == PlantModel::Kinematic;
        BackendInfo {
            timing: CommandTiming::AtTick,
            simulated: true,
            supports_lockstep: true,
            inputs: InputKinds {
                wheel_speeds: kinematic,
                wheel_torques: !kinematic,
                force_moment: !kinematic,
            },
            geometry: Geometry {
                wheel_radius: p.wheel_radius,
                axle_length: p.axle_length,
            },
        }
    }

    fn start(&mut self, _ctx: &StartContext) -> Result<Sample, BackendError> {
        self.plant.set_state(self.initial);
        self.line.clear();
        self.periods = 0;
        self.t_s = 0.0;
        self.started = true;
        self.disabled = false;
        self.distance = 0.0;
        self.theta0 = self.initial.theta;
        self.sample()
    }

    fn apply(&mut self, input: &PlantInput) -> Result<(), BackendError> {
        if !self.started {
            return Err(BackendError::NotStarted);
        }
        if !self.info().inputs.accepts(input) {
            return Err(BackendError::InputMismatch {
                backend: "simulator",
                got: input_kind_name(input),
            });
        }
        if !input.is_finite() {
            return Err(BackendError::NonFiniteInput);
        }
        if !self.disabled {
            self.line.set(*input);
        }
        Ok(())
    }

    fn advance(&mut self, period: Period) -> Result<(), BackendError> {
        if !self.started {
            return Err(BackendError::NotStarted);
        }
        let v0 = self.plant.state().v;
        let line = &mut self.line;
        line.advance(&mut self.plant, period.s)
            .map_err(|InputMismatch| BackendError::InputMismatch {
                backend: "simulator",
                got: input_kind_name(&line.commanded()),
            })?;
        self.distance += 0.5 * (v0 + self.plant.state().v) * period.s;
        self.periods += 1;
        // Accumulated like the loop's own clock would be: k · dt, not a running sum, so that
        // t_s is exactly the offline simulator's t_k.
        self.t_s = self.periods as f64 * period.s;
        Ok(())
    }

    fn sample(&mut self) -> Result<Sample, BackendError> {
        if !self.started {
            return Err(BackendError::NotStarted);
        }
        let (state, (wr, wl)) = match &self.noise {
            // The noise of the period, however often it is read.
            Some(n) => {
                let m = n.measure(self.periods, &self.plant.state());
                (m.state, m.wheel_speeds)
            }
            None => (self.plant.state(), self.plant.wheel_speeds()),
        };
        let truth = self.plant.state();
        Ok(Sample {
            t_s: self.t_s,
            measured_ns: None,
            state,
            wheel_speeds: [wr, wl],
            wheel_angles: self.wheel_angles(self.distance, truth.theta - self.theta0),
            validity: Validity::ALL,
            pose_external: false,
            bus_round_trip_ns: None,
        })
    }

    fn disable(&mut self) {
        self.line.clear();
        self.disabled = true;
    }

    fn enable(&mut self) -> Result<(), BackendError> {
        if !self.started {
            return Err(BackendError::NotStarted);
        }
        self.disabled = false;
        Ok(())
    }
}
