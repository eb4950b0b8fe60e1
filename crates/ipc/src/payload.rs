//! Plain-old-data payloads carried by the rtdrive services.
//!
//! Every payload is `#[repr(C)]`, `Copy` and built only from fixed-size fields
//! (`u64`, `u32`, `f64` and fixed arrays). That is what lets iceoryx2 place the value
//! directly in shared memory and hand the *same bytes* to the other process: no
//! serialisation, no pointers, no heap. The derive `ZeroCopySend` (iceoryx2's own,
//! re-exported from `iceoryx2::prelude`) checks at compile time that every field is
//! itself shareable.
//!
//! Each type carries an explicit, versioned `#[type_name(...)]`. iceoryx2 stores the type
//! name, size and alignment in the service's static configuration and refuses to open a
//! service whose payload differs, so a controller and a plant built from mismatched
//! versions of this crate fail loudly at start-up instead of misreading each other's
//! bytes. Bump the `.vN` suffix whenever a layout changes. (Without the attribute the
//! name would be `core::any::type_name`, i.e. the Rust module path, which would change
//! with a harmless refactor.)
//!
//! Fields are ordered so that no interior padding is needed; the `size_of` assertions
//! at the bottom of this file pin the layouts.
//!
//! Enumerations travel as `u32` (an out-of-range value from a foreign or newer peer is
//! a recoverable error, not undefined behaviour); the typed views are [`CommandKind`],
//! [`ControlMode`] and [`SetpointKind`], each with `TryFrom<u32>`.

use core::fmt::Debug;

use iceoryx2::prelude::ZeroCopySend;

use crate::names::ServiceKind;

mod sealed {
    pub trait Sealed {}
    impl Sealed for super::StateSample {}
    impl Sealed for super::WheelTorqueCommand {}
    impl Sealed for super::Setpoint {}
    impl Sealed for super::ControllerStatus {}
    impl Sealed for super::PlantStatus {}
    impl Sealed for super::PoseSample {}
    impl Sealed for super::Odometry {}
}

/// A payload type that belongs to exactly one rtdrive service.
///
/// Implemented for the five payloads of this module and sealed (a foreign type on an
/// rtdrive service would only fail at open time with `IncompatibleTypes`); the generic
/// endpoints ([`crate::Publisher`], [`crate::Subscriber`]) use it to find the service
/// name and QoS.
pub trait Payload: sealed::Sealed + Debug + Copy + ZeroCopySend + 'static {
    /// The service that carries this payload.
    const SERVICE: ServiceKind;

    /// The publisher's sequence number of this sample (monotonic per publisher run).
    fn seq(&self) -> u64;
}

/// Marker for the payloads of the two status services ([`ControllerStatus`] on
/// `status`, [`PlantStatus`] on `plant_status`).
pub trait StatusPayload: Payload {}

/// An integer read from a payload does not name a variant of the expected enum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{value} is not a valid {type_name} discriminant")]
pub struct UnknownDiscriminant {
    /// The Rust name of the enum that was expected.
    pub type_name: &'static str,
    /// The value found in the payload.
    pub value: u32,
}

macro_rules! u32_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident { $( $(#[$vmeta:meta])* $variant:ident = $value:literal ),+ $(,)? }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name {
            $( $(#[$vmeta])* $variant = $value ),+
        }

        impl TryFrom<u32> for $name {
            type Error = UnknownDiscriminant;
            fn try_from(value: u32) -> Result<Self, Self::Error> {
                match value {
                    $( $value => Ok(Self::$variant), )+
                    _ => Err(UnknownDiscriminant { type_name: stringify!($name), value }),
                }
            }
        }

        impl From<$name> for u32 {
            fn from(value: $name) -> u32 {
                value as u32
            }
        }
    };
}

u32_enum! {
    /// What the two numbers of [`WheelTorqueCommand::u`] mean: the scenario's input.
    pub enum CommandKind {
        /// No actuation; `u` is ignored (treated as zero).
        Zero = 0,
        /// `u = [w_r, w_l]`: right/left wheel angular speeds in rad/s.
        WheelSpeeds = 1,
        /// `u = [tau_r, tau_l]`: right/left wheel torques in N·m.
        WheelTorques = 2,
        /// `u = [tau_v, tau_omega]`: body force (N) and yaw moment (N·m).
        ForceMoment = 3,
    }
}

u32_enum! {
    /// The controller's operating mode, reported in commands and status.
    pub enum ControlMode {
        /// Hold / regulate to the current goal pose.
        Regulate = 0,
        /// Drive towards a goal pose.
        Approach = 1,
        /// Track a reference trajectory.
        Track = 2,
        /// Bring the robot to rest; entered on stale or invalid input.
        SafeStop = 3,
        /// The operating state is not `active` (held, stopping, fault): the law's output is not
        /// applied and the plant brings the robot to rest and keeps it there.
        Hold = 4,
    }
}

u32_enum! {
    /// The controller's operating state (`docs/runtime.md`, "Operating states"): whether the
    /// law's output reaches the wheels.
    pub enum OperatingState {
        /// The law's output is not applied; the robot is stopped and kept at rest. Only
        /// `rtdrive resume` leaves it.
        Held = 0,
        /// The law runs on the current goal or reference.
        Active = 1,
        /// A stop in progress: `held` once the robot is at rest.
        Stopping = 2,
        /// A latched fault ([`FaultCause`]): no motion until the cause is gone and an operator's
        /// `rtdrive reset` (then `held`).
        Fault = 3,
    }
}

impl OperatingState {
    /// The name `rtdrive status` and the reports use.
    pub fn as_str(self) -> &'static str {
        match self {
            OperatingState::Held => "held",
            OperatingState::Active => "active",
            OperatingState::Stopping => "stopping",
            OperatingState::Fault => "fault",
        }
    }
}

u32_enum! {
    /// Why an instance is in [`OperatingState::Fault`]. The plant's causes travel in the bits
    /// [`StateSample::FAULT_CAUSE_SHIFT`].. of its states' flags.
    pub enum FaultCause {
        /// No fault.
        None = 0,
        /// A servo reported a hardware error (overload, overheating, …): stop category 0.
        ServoHardwareError = 1,
        /// The bus to the drives does not answer (adapter unplugged, cable cut): stop category 0.
        BusLost = 2,
        /// The servos' own Bus Watchdog tripped (they heard nothing for too long).
        BusWatchdogTripped = 3,
        /// The saved odometry was refused at start (the servos were power-cycled): the pose is
        /// unknown until one is given.
        OdometryRefused = 4,
        /// The plant runs another scenario or rate than the controller.
        ScenarioMismatch = 5,
        /// Another fault of the drive backend.
        DriveFault = 6,
        /// A servo's control table no longer holds what the bridge set (torque switched off,
        /// the Bus Watchdog or the mode changed, a reboot or a reset): another process reached
        /// the bus. Stop category 0.
        ServoTableChanged = 7,
    }
}

impl FaultCause {
    /// The name `rtdrive status` and the reports use.
    pub fn as_str(self) -> &'static str {
        match self {
            FaultCause::None => "none",
            FaultCause::ServoHardwareError => "servo_hardware_error",
            FaultCause::BusLost => "bus_lost",
            FaultCause::BusWatchdogTripped => "bus_watchdog_tripped",
            FaultCause::OdometryRefused => "odometry_refused",
            FaultCause::ScenarioMismatch => "scenario_mismatch",
            FaultCause::DriveFault => "drive_fault",
            FaultCause::ServoTableChanged => "servo_table_changed",
        }
    }

    /// The cause of `name` ([`as_str`](Self::as_str)), if it is one.
    pub fn from_name(name: &str) -> Option<FaultCause> {
        (0..=7)
            .filter_map(|v| FaultCause::try_from(v).ok())
            .find(|c| c.as_str() == name)
    }

    /// Whether the drives are left without torque (stop category 0, IEC 60204-1): no working
    /// drive is left to stop or hold the robot.
    pub fn leaves_no_drive(self) -> bool {
        matches!(
            self,
            FaultCause::ServoHardwareError
                | FaultCause::BusLost
                | FaultCause::BusWatchdogTripped
                | FaultCause::DriveFault
                | FaultCause::ServoTableChanged
        )
    }
}

u32_enum! {
    /// Meaning of a [`Setpoint`].
    pub enum SetpointKind {
        /// Drive to [`Setpoint::goal`] `(x, y, theta)`.
        Goal = 1,
        /// Track [`Setpoint::reference`] `(x0, y0, theta0, v, omega)`.
        Reference = 2,
        /// Stop the robot.
        Stop = 3,
        /// Switch the control law to [`Setpoint::law`] / [`Setpoint::variant`] (not
        /// implemented: refused).
        Law = 4,
        /// Leave `held` (or `stopping`) for `active`: the operator's go.
        Resume = 5,
        /// Clear a latched fault whose cause is gone (then `held`); with
        /// [`Setpoint::HAS_POSE`] the pose [`Setpoint::pose`] is given to the plant first.
        Reset = 6,
        /// A velocity command [`Setpoint::velocity`] `(v, omega)` (not implemented: refused).
        Velocity = 7,
    }
}

/// Plant state, published by the plant (simulator or robot driver) every tick.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("rtdrive.StateSample.v1")]
pub struct StateSample {
    /// Sequence number, incremented by the publisher for every sample.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` time in ns at which the sample was published.
    pub t_pub_ns: u64,
    /// Plant (simulation) time in seconds.
    pub sim_time_s: f64,
    /// Position x in m.
    pub x: f64,
    /// Position y in m.
    pub y: f64,
    /// Heading in rad.
    pub theta: f64,
    /// Forward speed in m/s.
    pub v: f64,
    /// Yaw rate in rad/s.
    pub omega: f64,
    /// Right wheel angular speed in rad/s.
    pub wheel_speed_r: f64,
    /// Left wheel angular speed in rad/s.
    pub wheel_speed_l: f64,
    /// Bit set of `StateSample::VALID_*`, [`StateSample::SIMULATED`], [`StateSample::END_OF_RUN`].
    pub flags: u32,
    /// The plant process's incarnation: a random non-zero id drawn at every start. A change
    /// tells the controller the plant restarted (its `seq` begins again); commands echo it
    /// (`WheelTorqueCommand::incarnation`), so a plant only accepts answers to its own states.
    /// (It occupies what was the struct's tail padding: the layout is unchanged.)
    pub incarnation: u32,
}

impl StateSample {
    /// `x`, `y`, `theta` are valid.
    pub const VALID_POSE: u32 = 1 << 0;
    /// `v`, `omega` are valid.
    pub const VALID_VELOCITY: u32 = 1 << 1;
    /// `wheel_speed_r`, `wheel_speed_l` are valid.
    pub const VALID_WHEELS: u32 = 1 << 2;
    /// The sample comes from a simulated plant.
    pub const SIMULATED: u32 = 1 << 3;
    /// Last sample of a run: the plant stops publishing after it.
    pub const END_OF_RUN: u32 = 1 << 4;
    /// `x`, `y`, `theta` are the fresh external pose of `rtdrive/<instance>/pose`, not
    /// odometry (hardware bridge only; clear: odometry, or a simulator).
    pub const POSE_EXTERNAL: u32 = 1 << 5;
    /// The plant holds a latched fault, whose [`FaultCause`] is in the bits from
    /// [`FAULT_CAUSE_SHIFT`](Self::FAULT_CAUSE_SHIFT): it applies no command until a reset
    /// ([`WheelTorqueCommand::RESET`]) finds the cause gone.
    pub const FAULT: u32 = 1 << 6;
    /// The plant is holding the robot at rest by itself (its controlled stop has ended).
    pub const STANDSTILL: u32 = 1 << 7;
    /// With [`END_OF_RUN`](Self::END_OF_RUN): the plant process stops before its run is over
    /// (a signal, or a fault): a controller stays up for the next plant. Without it the run
    /// itself is over (its duration reached, or it diverged) and the controller ends too.
    pub const STOPPED_EARLY: u32 = 1 << 8;
    /// First bit of the 8-bit [`FaultCause`] code of a [`FAULT`](Self::FAULT) state.
    pub const FAULT_CAUSE_SHIFT: u32 = 16;
    const FAULT_CAUSE_MASK: u32 = 0xff << Self::FAULT_CAUSE_SHIFT;

    /// The latched fault this state reports (`None` without [`FAULT`](Self::FAULT)); an unknown
    /// code from a newer or foreign plant reads as [`FaultCause::DriveFault`].
    pub fn fault(&self) -> Option<FaultCause> {
        if !self.has(Self::FAULT) {
            return None;
        }
        let code = (self.flags & Self::FAULT_CAUSE_MASK) >> Self::FAULT_CAUSE_SHIFT;
        Some(match FaultCause::try_from(code) {
            Ok(FaultCause::None) | Err(_) => FaultCause::DriveFault,
            Ok(c) => c,
        })
    }

    /// The flags of a state that reports `cause` as a latched fault.
    pub fn fault_flags(cause: FaultCause) -> u32 {
        Self::FAULT | ((cause as u32) << Self::FAULT_CAUSE_SHIFT)
    }

    /// True when every floating-point field is finite (no NaN, no infinity).
    pub fn is_finite(&self) -> bool {
        [
            self.sim_time_s,
            self.x,
            self.y,
            self.theta,
            self.v,
            self.omega,
            self.wheel_speed_r,
            self.wheel_speed_l,
        ]
        .iter()
        .all(|v| v.is_finite())
    }

    /// True when all bits of `flag` are set.
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag == flag
    }
}

impl Payload for StateSample {
    const SERVICE: ServiceKind = ServiceKind::State;
    fn seq(&self) -> u64 {
        self.seq
    }
}

/// Actuation command, published by the controller in answer to a [`StateSample`].
///
/// Layout v2 (72 bytes, no padding): `seq u64, answers_seq u64, t_release_ns u64,
/// t_publish_ns u64, u [f64; 2], kind u32, mode u32, flags u32, incarnation u32, origin u64`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("rtdrive.WheelTorqueCommand.v2")]
pub struct WheelTorqueCommand {
    /// Sequence number, incremented by the controller for every command.
    pub seq: u64,
    /// `seq` of the [`StateSample`] this command answers.
    pub answers_seq: u64,
    /// `CLOCK_MONOTONIC` ns at which the controller was released for this cycle.
    pub t_release_ns: u64,
    /// `CLOCK_MONOTONIC` ns at which the command was published.
    pub t_publish_ns: u64,
    /// The two inputs; their meaning is given by [`WheelTorqueCommand::kind`].
    pub u: [f64; 2],
    /// A [`CommandKind`] as `u32`.
    pub kind: u32,
    /// A [`ControlMode`] as `u32`.
    pub mode: u32,
    /// Bit set of [`WheelTorqueCommand::SATURATED`], [`WheelTorqueCommand::STALE_INPUT`],
    /// [`WheelTorqueCommand::INVALID_INPUT`], [`WheelTorqueCommand::LEAVING`],
    /// [`WheelTorqueCommand::RESET`].
    pub flags: u32,
    /// [`StateSample::incarnation`] of the state this command answers: a plant rejects a
    /// command of another incarnation (an answer to the previous process's seq). A foreign
    /// controller copies it from the state it answers.
    pub incarnation: u32,
    /// The [`Pairing`](crate::Pairing) of the controller that sent it: a plant applies
    /// commands of the controller it is paired with only (`docs/runtime.md`, "Services").
    /// (v2: appended; v1 ended at `incarnation`.)
    pub origin: u64,
}

impl WheelTorqueCommand {
    /// The law's output was clipped to the actuator limits.
    pub const SATURATED: u32 = 1 << 0;
    /// The state this command answers was older than the staleness bound.
    pub const STALE_INPUT: u32 = 1 << 1;
    /// The state was rejected (non-finite or flagged invalid); this is a safe command.
    pub const INVALID_INPUT: u32 = 1 << 2;
    /// The controller is stopping (a signal, `rtdrive stop`): its last command, the safe
    /// output. The plant holds the zero input from now on, without waiting for its watchdog.
    pub const LEAVING: u32 = 1 << 3;
    /// An operator's `rtdrive reset` is pending: a plant holding a latched fault clears it when
    /// its cause is gone (and reports so by the states' [`StateSample::FAULT`] going away).
    pub const RESET: u32 = 1 << 4;

    /// Typed view of [`WheelTorqueCommand::kind`].
    pub fn command_kind(&self) -> Result<CommandKind, UnknownDiscriminant> {
        CommandKind::try_from(self.kind)
    }

    /// Typed view of [`WheelTorqueCommand::mode`].
    pub fn control_mode(&self) -> Result<ControlMode, UnknownDiscriminant> {
        ControlMode::try_from(self.mode)
    }

    /// True when both inputs are finite.
    pub fn is_finite(&self) -> bool {
        self.u.iter().all(|v| v.is_finite())
    }

    /// True when all bits of `flag` are set.
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag == flag
    }
}

impl Payload for WheelTorqueCommand {
    const SERVICE: ServiceKind = ServiceKind::Command;
    fn seq(&self) -> u64 {
        self.seq
    }
}

/// Operator or scenario request to the controller.
///
/// Layout v2 (144 bytes, no padding): `seq u64, t_sent_ns u64, goal [f64; 3], reference
/// [f64; 5], velocity [f64; 2], pose [f64; 3], kind u32, flags u32, sender_pid u32, law u32,
/// variant u32, reserved u32`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("rtdrive.Setpoint.v2")]
pub struct Setpoint {
    /// Sequence number, incremented by the publisher.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` ns at which the sender sent it. A controller does not apply a setpoint
    /// sent before it started (a history sample of a previous controller's life) nor one
    /// stamped in its future.
    pub t_sent_ns: u64,
    /// Goal pose `(x, y, theta)` for [`SetpointKind::Goal`].
    pub goal: [f64; 3],
    /// Reference `(x0, y0, theta0, v, omega)` for [`SetpointKind::Reference`].
    pub reference: [f64; 5],
    /// `(v, omega)` for [`SetpointKind::Velocity`].
    pub velocity: [f64; 2],
    /// `(x, y, theta)` for [`SetpointKind::Reset`] with [`Setpoint::HAS_POSE`].
    pub pose: [f64; 3],
    /// A [`SetpointKind`] as `u32`.
    pub kind: u32,
    /// Bit set of [`Setpoint::HAS_POSE`].
    pub flags: u32,
    /// Process id of the sender (0: not given), for the log.
    pub sender_pid: u32,
    /// Control-law id for [`SetpointKind::Law`] (ids defined by the control crate).
    pub law: u32,
    /// Law variant id for [`SetpointKind::Law`].
    pub variant: u32,
    /// Zero.
    pub reserved: u32,
}

impl Setpoint {
    /// [`Setpoint::pose`] holds a pose (a `Reset` that gives the plant its pose).
    pub const HAS_POSE: u32 = 1 << 0;

    /// A setpoint of `kind` stamped now by this process (the other fields zero).
    pub fn new(kind: SetpointKind) -> Self {
        Setpoint {
            kind: kind as u32,
            t_sent_ns: crate::event::monotonic_now_ns(),
            sender_pid: std::process::id(),
            ..Default::default()
        }
    }

    /// Typed view of [`Setpoint::kind`].
    pub fn setpoint_kind(&self) -> Result<SetpointKind, UnknownDiscriminant> {
        SetpointKind::try_from(self.kind)
    }

    /// True when every floating-point field is finite.
    pub fn is_finite(&self) -> bool {
        self.goal
            .iter()
            .chain(self.reference.iter())
            .chain(self.velocity.iter())
            .chain(self.pose.iter())
            .all(|v| v.is_finite())
    }

    /// True when all bits of `flag` are set.
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag == flag
    }
}

impl Payload for Setpoint {
    const SERVICE: ServiceKind = ServiceKind::Setpoint;
    fn seq(&self) -> u64 {
        self.seq
    }
}

/// Periodic health and performance report of the controller (service `status`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("rtdrive.ControllerStatus.v4")]
pub struct ControllerStatus {
    /// Sequence number of this report.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` ns at which the report was made.
    pub t_ns: u64,
    /// Control cycles run.
    pub cycles: u64,
    /// Cycles that missed their deadline.
    pub misses: u64,
    /// Cycles that saw a stale state.
    pub stale: u64,
    /// Cycles that saw an invalid state.
    pub invalid: u64,
    /// States that were never processed (overwritten or drained before use).
    pub skipped: u64,
    /// Cycles whose output saturated.
    pub saturated: u64,
    /// Plant time of the last processed state, s.
    pub sim_time_s: f64,
    /// Distance to goal or tracking error norm.
    pub error_norm: f64,
    /// Parameter estimates `[wheel radius, axle length, mass, inertia]`; NaN where the law
    /// does not estimate the parameter.
    pub estimates: [f64; 4],
    /// Achieved control rate in Hz.
    pub rate_hz: f64,
    /// Median wake-up latency, ns.
    pub wake_p50_ns: u64,
    /// 99th percentile wake-up latency, ns.
    pub wake_p99_ns: u64,
    /// Largest wake-up latency, ns.
    pub wake_max_ns: u64,
    /// 99th percentile of the law's compute time, ns.
    pub compute_p99_ns: u64,
    /// Digest of the scenario the controller runs (after overrides); equal digests, same
    /// scenario. See [`PlantStatus::scenario_digest`].
    pub scenario_digest: u64,
    /// Configured control period, ns.
    pub period_ns: u64,
    /// `seq` of the last setpoint received (0: none yet).
    pub last_setpoint_seq: u64,
    /// Setpoints applied.
    pub setpoints_applied: u64,
    /// Setpoints rejected (not finite, unknown kind, or not for this law).
    pub setpoints_rejected: u64,
    /// Velocity setpoints applied (v4).
    pub velocity_commands: u64,
    /// Velocity commands that timed out: `cmd_timeout_ms` after their receipt with no newer
    /// one, the target became zero (v4).
    pub velocity_timeouts: u64,
    /// A [`ControlMode`] as `u32`.
    pub mode: u32,
    /// Process id of the controller.
    pub pid: u32,
    /// Bit set of [`ControllerStatus::OUTPUT_FAILED`].
    pub flags: u32,
    /// The law family: 1 kinematic, 2 dynamic, 3 dynamic with actuator adaptation, 4 tracking.
    pub law: u32,
    /// The clock: 0 realtime, 1 lockstep.
    pub clock: u32,
    /// The [`OperatingState`] as `u32`.
    pub operating_state: u32,
    /// The latched [`FaultCause`] as `u32` (0 outside `fault`).
    pub fault_cause: u32,
    /// Why the instance is in its operating state, a [`StateReason`] code.
    pub state_reason: u32,
    /// Zero.
    pub reserved: u32,
}

u32_enum! {
    /// Why an instance is in its [`OperatingState`] (the last transition's cause).
    pub enum StateReason {
        /// The service's `[controller] start` (no operator's word was kept).
        Start = 0,
        /// The operator's last word, kept in the runtime directory across a restart.
        OperatorWord = 1,
        /// An operator's command (stop, resume, reset).
        Operator = 2,
        /// A restart nobody asked for (a crash, a watchdog kill): held until `rtdrive resume`.
        UnrequestedRestart = 3,
        /// The plant restarted (a new incarnation).
        PlantRestarted = 4,
        /// A fault latched.
        Fault = 5,
        /// The robot came to rest after a stop.
        AtRest = 6,
        /// A supervised run (`rtdrive run`, `rtdrive demo`) started active.
        SupervisedRun = 7,
    }
}

impl StateReason {
    /// The name the reports use.
    pub fn as_str(self) -> &'static str {
        match self {
            StateReason::Start => "start",
            StateReason::OperatorWord => "operator_word",
            StateReason::Operator => "operator",
            StateReason::UnrequestedRestart => "unrequested_restart",
            StateReason::PlantRestarted => "plant_restarted",
            StateReason::Fault => "fault",
            StateReason::AtRest => "at_rest",
            StateReason::SupervisedRun => "supervised_run",
        }
    }
}

impl Default for ControllerStatus {
    /// All counters zero, estimates NaN ("not estimated").
    fn default() -> Self {
        Self {
            seq: 0,
            t_ns: 0,
            cycles: 0,
            misses: 0,
            stale: 0,
            invalid: 0,
            skipped: 0,
            saturated: 0,
            sim_time_s: 0.0,
            error_norm: 0.0,
            estimates: [f64::NAN; 4],
            rate_hz: 0.0,
            wake_p50_ns: 0,
            wake_p99_ns: 0,
            wake_max_ns: 0,
            compute_p99_ns: 0,
            scenario_digest: 0,
            period_ns: 0,
            last_setpoint_seq: 0,
            setpoints_applied: 0,
            setpoints_rejected: 0,
            velocity_commands: 0,
            velocity_timeouts: 0,
            mode: ControlMode::Regulate as u32,
            pid: 0,
            flags: 0,
            law: 0,
            clock: 0,
            operating_state: OperatingState::Held as u32,
            fault_cause: 0,
            state_reason: 0,
            reserved: 0,
        }
    }
}

impl ControllerStatus {
    /// [`ControllerStatus::flags`]: an output (the recording, `run.csv`) failed and is
    /// incomplete; the loop runs on.
    pub const OUTPUT_FAILED: u32 = 1 << 0;

    /// Typed view of [`ControllerStatus::mode`].
    pub fn control_mode(&self) -> Result<ControlMode, UnknownDiscriminant> {
        ControlMode::try_from(self.mode)
    }

    /// Typed view of [`ControllerStatus::operating_state`].
    pub fn operating(&self) -> Result<OperatingState, UnknownDiscriminant> {
        OperatingState::try_from(self.operating_state)
    }

    /// Typed view of [`ControllerStatus::fault_cause`].
    pub fn fault(&self) -> Result<FaultCause, UnknownDiscriminant> {
        FaultCause::try_from(self.fault_cause)
    }

    /// Typed view of [`ControllerStatus::state_reason`].
    pub fn reason(&self) -> Result<StateReason, UnknownDiscriminant> {
        StateReason::try_from(self.state_reason)
    }
}

impl Payload for ControllerStatus {
    const SERVICE: ServiceKind = ServiceKind::Status;
    fn seq(&self) -> u64 {
        self.seq
    }
}
impl StatusPayload for ControllerStatus {}

/// Periodic health and latency report of the plant (service `plant_status`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("rtdrive.PlantStatus.v3")]
pub struct PlantStatus {
    /// Sequence number of this report.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` ns at which the report was made.
    pub t_ns: u64,
    /// Plant ticks run.
    pub ticks: u64,
    /// Times the command watchdog fired (no fresh command in time).
    pub watchdog_trips: u64,
    /// Commands that arrived after their tick.
    pub late_commands: u64,
    /// Commands applied.
    pub commands: u64,
    /// Median state-publish to command-receive latency, ns.
    pub e2e_p50_ns: u64,
    /// 99th percentile end-to-end latency, ns.
    pub e2e_p99_ns: u64,
    /// Largest end-to-end latency, ns.
    pub e2e_max_ns: u64,
    /// Plant time, s.
    pub sim_time_s: f64,
    /// Digest of the scenario the plant runs (after overrides); a controller with another
    /// digest runs another scenario.
    pub scenario_digest: u64,
    /// Configured period, ns.
    pub period_ns: u64,
    /// Process id of the plant.
    pub pid: u32,
    /// Bit set of [`PlantStatus::WATCHDOG_ACTIVE`], [`PlantStatus::ENDED`],
    /// [`PlantStatus::LOCKSTEP`], [`PlantStatus::SIMULATED`], [`PlantStatus::OUTPUT_FAILED`],
    /// [`PlantStatus::TORQUE_OFF`], [`PlantStatus::STOPPING`], [`PlantStatus::STANDSTILL`].
    pub flags: u32,
    /// The clock: 0 realtime, 1 lockstep.
    pub clock: u32,
    /// The plant process's incarnation ([`StateSample::incarnation`]).
    pub incarnation: u32,
    /// The plant's latched [`FaultCause`] as `u32` (0: none).
    pub fault_cause: u32,
    /// Zero.
    pub reserved: u32,
}

impl PlantStatus {
    /// [`PlantStatus::flags`]: the command watchdog is zeroing the input.
    pub const WATCHDOG_ACTIVE: u32 = 1 << 0;
    /// [`PlantStatus::flags`]: the run is over.
    pub const ENDED: u32 = 1 << 1;
    /// [`PlantStatus::flags`]: lockstep clock (simulated time only).
    pub const LOCKSTEP: u32 = 1 << 2;
    /// [`PlantStatus::flags`]: the backend is a simulator.
    pub const SIMULATED: u32 = 1 << 3;
    /// [`PlantStatus::flags`]: an output (the recording) failed and is incomplete.
    pub const OUTPUT_FAILED: u32 = 1 << 4;
    /// [`PlantStatus::flags`]: the drives are without torque (stop category 0, or at rest
    /// after `[stop] torque_off_after_s`).
    pub const TORQUE_OFF: u32 = 1 << 5;
    /// [`PlantStatus::flags`]: the plant's controlled stop commands the drives.
    pub const STOPPING: u32 = 1 << 6;
    /// [`PlantStatus::flags`]: the robot is held at rest.
    pub const STANDSTILL: u32 = 1 << 7;

    /// Typed view of [`PlantStatus::fault_cause`] (`None`: no fault).
    pub fn fault(&self) -> Option<FaultCause> {
        match FaultCause::try_from(self.fault_cause) {
            Ok(FaultCause::None) => None,
            Ok(c) => Some(c),
            Err(_) => Some(FaultCause::DriveFault),
        }
    }
}

impl Payload for PlantStatus {
    const SERVICE: ServiceKind = ServiceKind::PlantStatus;
    fn seq(&self) -> u64 {
        self.seq
    }
}
impl StatusPayload for PlantStatus {}

/// An external pose of the robot, from any localisation process (motion capture, SLAM, the
/// emulator's ground truth), on `rtdrive/<instance>/pose`.
///
/// Layout (little-endian, 120 bytes, no padding): `seq u64, t_measured_ns u64, x f64, y f64,
/// theta f64, covariance [f64; 9], flags u32, reserved u32`. A publisher in another language
/// mirrors it field for field (docs/runtime.md shows one in Python).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("rtdrive.PoseSample.v1")]
pub struct PoseSample {
    /// Publisher's sequence number.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` ns at which the pose was true (the measurement, not the publish).
    pub t_measured_ns: u64,
    /// Position x in m.
    pub x: f64,
    /// Position y in m.
    pub y: f64,
    /// Heading in rad.
    pub theta: f64,
    /// Covariance of (x, y, θ), row-major 3×3; meaningful with [`PoseSample::HAS_COVARIANCE`].
    pub covariance: [f64; 9],
    /// [`PoseSample::VALID`], [`PoseSample::HAS_COVARIANCE`].
    pub flags: u32,
    /// Zero.
    pub reserved: u32,
}

impl PoseSample {
    /// The pose is a measurement (clear: the localiser has lost track; ignore it).
    pub const VALID: u32 = 1 << 0;
    /// `covariance` is filled in.
    pub const HAS_COVARIANCE: u32 = 1 << 1;

    /// Valid and finite.
    pub fn is_usable(&self) -> bool {
        self.flags & Self::VALID != 0
            && self.x.is_finite()
            && self.y.is_finite()
            && self.theta.is_finite()
    }
}

impl Payload for PoseSample {
    const SERVICE: ServiceKind = ServiceKind::Pose;
    fn seq(&self) -> u64 {
        self.seq
    }
}

/// The robot's odometry on `rtdrive/<instance>/telemetry/odometry`: pose, twist, wheel speeds
/// and wheel positions, with the stamp of the state they come from.
///
/// The plant's telemetry thread makes it from the states its real-time thread hands over (the
/// loop pays nothing beyond that copy) and publishes the newest at `[plant] odometry_hz`. The
/// pose, twist and wheel speeds are the state's; the wheel positions are the wheels' turns
/// since this plant process started, integrated from the wheel speeds of every state
/// (trapezoidal, over plant time). A state the handoff ring lost is bridged by one trapezoid
/// across the gap and counted in `states_lost`.
///
/// Layout (little-endian, 120 bytes, no padding): `seq u64, t_state_ns u64, sim_time_s f64,
/// x f64, y f64, theta f64, v f64, omega f64, wheel_speed_r f64, wheel_speed_l f64,
/// wheel_position_r f64, wheel_position_l f64, states u64, states_lost u64, flags u32,
/// incarnation u32`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("rtdrive.Odometry.v1")]
pub struct Odometry {
    /// Publisher's sequence number.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` ns at which the state was published ([`StateSample::t_pub_ns`]).
    pub t_state_ns: u64,
    /// Plant time of the state, s.
    pub sim_time_s: f64,
    /// Position x, m.
    pub x: f64,
    /// Position y, m.
    pub y: f64,
    /// Heading, rad.
    pub theta: f64,
    /// Forward speed, m/s.
    pub v: f64,
    /// Yaw rate, rad/s.
    pub omega: f64,
    /// Right wheel angular speed, rad/s.
    pub wheel_speed_r: f64,
    /// Left wheel angular speed, rad/s.
    pub wheel_speed_l: f64,
    /// Right wheel's angle turned since the plant started, rad.
    pub wheel_position_r: f64,
    /// Left wheel's angle turned since the plant started, rad.
    pub wheel_position_l: f64,
    /// States integrated into the wheel positions.
    pub states: u64,
    /// States the telemetry handoff lost (bridged by one step across the gap).
    pub states_lost: u64,
    /// The state's flags ([`StateSample::VALID_POSE`] …, [`StateSample::POSE_EXTERNAL`],
    /// [`StateSample::STANDSTILL`], [`StateSample::FAULT`]).
    pub flags: u32,
    /// The plant process's incarnation ([`StateSample::incarnation`]).
    pub incarnation: u32,
}

impl Odometry {
    /// The odometry of `state`, with the wheel positions and counts given.
    pub fn of(state: &StateSample, wheel_position: [f64; 2], states: u64, lost: u64) -> Self {
        Odometry {
            seq: 0,
            t_state_ns: state.t_pub_ns,
            sim_time_s: state.sim_time_s,
            x: state.x,
            y: state.y,
            theta: state.theta,
            v: state.v,
            omega: state.omega,
            wheel_speed_r: state.wheel_speed_r,
            wheel_speed_l: state.wheel_speed_l,
            wheel_position_r: wheel_position[0],
            wheel_position_l: wheel_position[1],
            states,
            states_lost: lost,
            flags: state.flags,
            incarnation: state.incarnation,
        }
    }
}

impl Payload for Odometry {
    const SERVICE: ServiceKind = ServiceKind::Odometry;
    fn seq(&self) -> u64 {
        self.seq
    }
}

// Pin the shared-memory layouts: a change here is a wire-format change (bump `.vN`).
const _: () = assert!(core::mem::size_of::<StateSample>() == 88);
const _: () = assert!(core::mem::size_of::<WheelTorqueCommand>() == 72);
const _: () = assert!(core::mem::size_of::<Setpoint>() == 144);
const _: () = assert!(core::mem::size_of::<ControllerStatus>() == 248);
const _: () = assert!(core::mem::size_of::<PlantStatus>() == 120);
const _: () = assert!(core::mem::size_of::<PoseSample>() == 120);
const _: () = assert!(core::mem::size_of::<Odometry>() == 120);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enums_round_trip_and_reject_unknown() {
        for v in 0..4 {
            assert_eq!(u32::from(CommandKind::try_from(v).unwrap()), v);
            assert_eq!(u32::from(ControlMode::try_from(v).unwrap()), v);
        }
        for v in 1..8 {
            assert_eq!(u32::from(SetpointKind::try_from(v).unwrap()), v);
        }
        for v in 0..4 {
            assert_eq!(u32::from(OperatingState::try_from(v).unwrap()), v);
        }
        for v in 0..8 {
            let c = FaultCause::try_from(v).unwrap();
            assert_eq!(FaultCause::from_name(c.as_str()), Some(c));
        }
        let e = CommandKind::try_from(7).unwrap_err();
        assert_eq!(e.to_string(), "7 is not a valid CommandKind discriminant");
        assert!(SetpointKind::try_from(0).is_err());
    }

    #[test]
    fn finite_checks() {
        let mut s = StateSample::default();
        assert!(s.is_finite());
        s.omega = f64::NAN;
        assert!(!s.is_finite());
        let mut c = WheelTorqueCommand::default();
        assert!(c.is_finite());
        c.u[1] = f64::INFINITY;
        assert!(!c.is_finite());
        assert!(ControllerStatus::default()
            .estimates
            .iter()
            .all(|e| e.is_nan()));
    }

    #[test]
    fn a_state_carries_its_latched_fault_in_its_flags() {
        let mut s = StateSample {
            flags: StateSample::VALID_POSE,
            ..Default::default()
        };
        assert_eq!(s.fault(), None);
        s.flags |= StateSample::fault_flags(FaultCause::BusWatchdogTripped);
        assert_eq!(s.fault(), Some(FaultCause::BusWatchdogTripped));
        assert!(s.has(StateSample::VALID_POSE));
        // A foreign plant's unknown code is still a fault.
        s.flags = StateSample::FAULT | (200 << StateSample::FAULT_CAUSE_SHIFT);
        assert_eq!(s.fault(), Some(FaultCause::DriveFault));
        s.flags = StateSample::FAULT;
        assert_eq!(s.fault(), Some(FaultCause::DriveFault));
    }

    #[test]
    fn type_names_are_explicit() {
        // SAFETY: `type_name` is unsafe only because implementors promise uniqueness.
        let name = unsafe { <StateSample as ZeroCopySend>::type_name() };
        assert_eq!(name, "rtdrive.StateSample.v1");
    }
}
