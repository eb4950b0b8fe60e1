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
        /// Switch the control law to [`Setpoint::law`] / [`Setpoint::variant`].
        Law = 4,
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
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("rtdrive.WheelTorqueCommand.v1")]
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
    /// [`WheelTorqueCommand::INVALID_INPUT`], [`WheelTorqueCommand::LEAVING`].
    pub flags: u32,
    /// [`StateSample::incarnation`] of the state this command answers: a plant rejects a
    /// command of another incarnation (an answer to the previous process's seq). A foreign
    /// controller copies it from the state it answers.
    pub incarnation: u32,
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
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("rtdrive.Setpoint.v1")]
pub struct Setpoint {
    /// Sequence number, incremented by the publisher.
    pub seq: u64,
    /// Goal pose `(x, y, theta)` for [`SetpointKind::Goal`].
    pub goal: [f64; 3],
    /// Reference `(x0, y0, theta0, v, omega)` for [`SetpointKind::Reference`].
    pub reference: [f64; 5],
    /// A [`SetpointKind`] as `u32`.
    pub kind: u32,
    /// Control-law id for [`SetpointKind::Law`] (ids defined by the control crate).
    pub law: u32,
    /// Law variant id for [`SetpointKind::Law`].
    pub variant: u32,
}

impl Setpoint {
    /// Typed view of [`Setpoint::kind`].
    pub fn setpoint_kind(&self) -> Result<SetpointKind, UnknownDiscriminant> {
        SetpointKind::try_from(self.kind)
    }

    /// True when every floating-point field is finite.
    pub fn is_finite(&self) -> bool {
        self.goal
            .iter()
            .chain(self.reference.iter())
            .all(|v| v.is_finite())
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
#[type_name("rtdrive.ControllerStatus.v2")]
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
    /// A [`ControlMode`] as `u32`.
    pub mode: u32,
    /// Process id of the controller.
    pub pid: u32,
    /// Free-form flags (defined by the controller).
    pub flags: u32,
    /// The law family: 1 kinematic, 2 dynamic, 3 dynamic with actuator adaptation, 4 tracking.
    pub law: u32,
    /// The clock: 0 realtime, 1 lockstep.
    pub clock: u32,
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
            mode: ControlMode::Regulate as u32,
            pid: 0,
            flags: 0,
            law: 0,
            clock: 0,
        }
    }
}

impl ControllerStatus {
    /// Typed view of [`ControllerStatus::mode`].
    pub fn control_mode(&self) -> Result<ControlMode, UnknownDiscriminant> {
        ControlMode::try_from(self.mode)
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
#[type_name("rtdrive.PlantStatus.v2")]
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
    /// Free-form flags (defined by the plant).
    pub flags: u32,
    /// The clock: 0 realtime, 1 lockstep.
    pub clock: u32,
    /// The plant process's incarnation ([`StateSample::incarnation`]).
    pub incarnation: u32,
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

// Pin the shared-memory layouts: a change here is a wire-format change (bump `.vN`).
const _: () = assert!(core::mem::size_of::<StateSample>() == 88);
const _: () = assert!(core::mem::size_of::<WheelTorqueCommand>() == 64);
const _: () = assert!(core::mem::size_of::<Setpoint>() == 88);
const _: () = assert!(core::mem::size_of::<ControllerStatus>() == 216);
const _: () = assert!(core::mem::size_of::<PlantStatus>() == 112);
const _: () = assert!(core::mem::size_of::<PoseSample>() == 120);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enums_round_trip_and_reject_unknown() {
        for v in 0..4 {
            assert_eq!(u32::from(CommandKind::try_from(v).unwrap()), v);
            assert_eq!(u32::from(ControlMode::try_from(v).unwrap()), v);
        }
        for v in 1..5 {
            assert_eq!(u32::from(SetpointKind::try_from(v).unwrap()), v);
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
    fn type_names_are_explicit() {
        // SAFETY: `type_name` is unsafe only because implementors promise uniqueness.
        let name = unsafe { <StateSample as ZeroCopySend>::type_name() };
        assert_eq!(name, "rtdrive.StateSample.v1");
    }
}
