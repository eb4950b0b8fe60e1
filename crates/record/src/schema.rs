//! The recorded messages: one protobuf message per kind of data, declared once.
//!
//! Every message below is a `prost` struct *and* a static schema description
//! ([`Described::SPEC`]) produced by the same macro invocation, so the bytes on the wire and
//! the `FileDescriptorSet` embedded in the MCAP file describe the same fields by construction.
//!
//! Two families:
//! * `rtdrive.*` — the daemons' own data, field for field: the IPC payloads of
//!   [`rtdrive_ipc`] plus what the receiving side adds (receive time, cycle timing). Every
//!   floating-point value is a protobuf `double`, which is written as its 8 raw IEEE-754 bytes:
//!   NaN payloads, ±Inf and −0.0 survive a round trip bit for bit (a JSON encoding could not).
//!   Plain `f64` fields are declared `required` to `prost`, which makes it write them always:
//!   proto3's implicit presence skips a field equal to its default, and `-0.0 == 0.0`, so a
//!   negative zero would come back positive. The embedded schema still says a plain proto3
//!   `double`; a proto3 decoder reads an explicitly written default like any other value.
//!   Enumerations stay the `u32` codes of the payloads (with a name string where a person reads
//!   it, as in [`ModeSwitch`]); events carry their kind as a string ([`EventKind`] is the typed
//!   view), so a new kind needs no schema change.
//! * `foxglove.*` — [`PoseInFrame`], [`PosesInFrame`], [`FrameTransform`] and their parts,
//!   identical in package, names, numbers and types to Foxglove's published schemas, so the
//!   Foxglove 3D panel draws the robot and its reference without any conversion.
//!
//! Times are `CLOCK_MONOTONIC` nanoseconds (the clock both daemons share), which is also the
//! MCAP log time; Foxglove `Timestamp`s carry the same instant split into seconds and nanos.

use rtdrive_ipc::{
    ControllerStatus, OperatingState, PlantStatus, Setpoint, StateSample, WheelTorqueCommand,
};

pub use crate::descriptor::{Described, FieldSpec, MessageSpec};
pub use prost_types::Timestamp;

/// Declares protobuf messages: the `prost` struct plus its [`Described`] implementation.
///
/// Field syntax: `TAG name: RustType [prost words] => ".type.Name";` (the type name only for
/// message fields).
macro_rules! proto_messages {
    ($(
        $(#[$meta:meta])*
        message $name:ident = $full:tt in $file:tt uses [$($dep:ty),*] {
            $( $(#[$fmeta:meta])* $tag:literal $field:ident : $rty:ty [$($w:ident),+] $(=> $tn:tt)? ; )*
        }
    )*) => {$(
        $(#[$meta])*
        #[derive(Clone, PartialEq, ::prost::Message)]
        pub struct $name {
            $( $(#[$fmeta])* #[prost($($w),+, tag = $tag)] pub $field: $rty, )*
        }

        impl Described for $name {
            const SPEC: MessageSpec = MessageSpec {
                full_name: $full,
                file: $file,
                deps: &[$(&<$dep as Described>::SPEC),*],
                fields: &[$(FieldSpec {
                    name: stringify!($field),
                    number: $tag,
                    words: &[$(stringify!($w)),+],
                    type_name: proto_messages!(@type_name $($tn)?),
                }),*],
            };
        }
    )*};
    (@type_name) => { None };
    (@type_name $tn:tt) => { Some($tn) };
}

proto_messages! {
    /// A state sample as the controller received it: every [`StateSample`] field plus the
    /// receive time. Topic `/rtdrive/controller/state`.
    message StateReceived = "rtdrive.StateReceived" in "rtdrive/StateReceived.proto" uses [] {
        /// Plant's sequence number.
        1 seq: u64 [uint64];
        /// Publish time, `CLOCK_MONOTONIC` ns (the plant's clock reading).
        2 t_pub_ns: u64 [uint64];
        /// Receive time, `CLOCK_MONOTONIC` ns (when the controller drained it).
        3 t_recv_ns: u64 [uint64];
        /// Plant time, s.
        4 sim_time_s: f64 [double, required];
        /// Position x, m.
        5 x: f64 [double, required];
        /// Position y, m.
        6 y: f64 [double, required];
        /// Heading, rad.
        7 theta: f64 [double, required];
        /// Forward speed, m/s.
        8 v: f64 [double, required];
        /// Yaw rate, rad/s.
        9 omega: f64 [double, required];
        /// Right wheel speed, rad/s.
        10 wheel_speed_r: f64 [double, required];
        /// Left wheel speed, rad/s.
        11 wheel_speed_l: f64 [double, required];
        /// `StateSample::flags`.
        12 flags: u32 [uint32];
        /// Index of the controller cycle that took it (release index, or sample index in
        /// lockstep); `t_recv_ns` is that cycle's state-age clock reading.
        13 cycle: u64 [uint64];
        /// `StateSample::incarnation`: the plant process that published it.
        14 incarnation: u32 [uint32];
    }

    /// A command as the controller sent it, with the timing of the cycle that made it.
    /// Topic `/rtdrive/controller/command`.
    message CommandSent = "rtdrive.CommandSent" in "rtdrive/CommandSent.proto" uses [] {
        /// Controller's sequence number.
        1 seq: u64 [uint64];
        /// `seq` of the state this command answers.
        2 answers_seq: u64 [uint64];
        /// Release time of the cycle, `CLOCK_MONOTONIC` ns.
        3 t_release_ns: u64 [uint64];
        /// Publish time, `CLOCK_MONOTONIC` ns.
        4 t_publish_ns: u64 [uint64];
        /// First input (meaning given by `kind`).
        5 u0: f64 [double, required];
        /// Second input.
        6 u1: f64 [double, required];
        /// `CommandKind` code.
        7 kind: u32 [uint32];
        /// `ControlMode` code.
        8 mode: u32 [uint32];
        /// `WheelTorqueCommand::flags`.
        9 flags: u32 [uint32];
        /// Wake-up lateness of the cycle (actual − planned release), ns.
        10 wake_lateness_ns: i64 [int64];
        /// Compute time (law + limits), ns.
        11 compute_ns: u64 [uint64];
        /// Age of the state when read (read time − its publish time), ns.
        12 state_age_ns: u64 [uint64];
        /// Index of the controller cycle that sent it.
        13 cycle: u64 [uint64];
        /// The cycle's state-age clock reading, `CLOCK_MONOTONIC` ns (what replay feeds back).
        14 clock_ns: u64 [uint64];
        /// `WheelTorqueCommand::incarnation`: the plant incarnation it answers.
        15 incarnation: u32 [uint32];
        /// Cycle end − planned release, ns: what the cycle's deadline is judged on (0: the
        /// leaving command, sent outside a cycle).
        16 cycle_end_ns: u64 [uint64];
        /// The fault raised outside the cycle that the cycle read (a `FaultCause` code, 0:
        /// none): a replay feeds it back.
        17 fault_input: u32 [uint32];
    }

    /// A setpoint as the controller received it. Topic `/rtdrive/controller/setpoint`.
    message SetpointRecord = "rtdrive.Setpoint" in "rtdrive/Setpoint.proto" uses [] {
        /// Publisher's sequence number.
        1 seq: u64 [uint64];
        /// Receive time, `CLOCK_MONOTONIC` ns.
        2 t_recv_ns: u64 [uint64];
        /// Goal x, m.
        3 goal_x: f64 [double, required];
        /// Goal y, m.
        4 goal_y: f64 [double, required];
        /// Goal heading, rad.
        5 goal_theta: f64 [double, required];
        /// Reference start x, m.
        6 ref_x0: f64 [double, required];
        /// Reference start y, m.
        7 ref_y0: f64 [double, required];
        /// Reference start heading, rad.
        8 ref_theta0: f64 [double, required];
        /// Reference speed, m/s.
        9 ref_v: f64 [double, required];
        /// Reference yaw rate, rad/s.
        10 ref_omega: f64 [double, required];
        /// `SetpointKind` code.
        11 kind: u32 [uint32];
        /// Control-law id.
        12 law: u32 [uint32];
        /// Law variant id.
        13 variant: u32 [uint32];
        /// Index of the controller cycle that took it.
        14 cycle: u64 [uint64];
        /// The controller applied it (false: rejected).
        15 applied: bool [bool];
        /// When the sender sent it, `CLOCK_MONOTONIC` ns (0 in files before `Setpoint.v2`).
        16 t_sent_ns: u64 [uint64];
        /// Velocity command v.
        17 vel_v: f64 [double, required];
        /// Velocity command ω.
        18 vel_omega: f64 [double, required];
        /// A reset's pose x.
        19 pose_x: f64 [double, required];
        /// A reset's pose y.
        20 pose_y: f64 [double, required];
        /// A reset's pose θ.
        21 pose_theta: f64 [double, required];
        /// `Setpoint::flags`.
        22 flags: u32 [uint32];
        /// The sender's pid (0: not given).
        23 sender_pid: u32 [uint32];
        /// Why it was rejected (empty: applied).
        24 reason: String [string];
    }

    /// [`ControllerStatus`], field for field. Topic `/rtdrive/controller/status`.
    message ControllerStatusRecord = "rtdrive.ControllerStatus" in "rtdrive/ControllerStatus.proto" uses [] {
        /// Report sequence number.
        1 seq: u64 [uint64];
        /// Report time, `CLOCK_MONOTONIC` ns.
        2 t_ns: u64 [uint64];
        /// Cycles run.
        3 cycles: u64 [uint64];
        /// Deadline misses.
        4 misses: u64 [uint64];
        /// Stale cycles.
        5 stale: u64 [uint64];
        /// Invalid-state cycles.
        6 invalid: u64 [uint64];
        /// States never processed.
        7 skipped: u64 [uint64];
        /// Saturated outputs.
        8 saturated: u64 [uint64];
        /// Plant time of the last processed state, s.
        9 sim_time_s: f64 [double, required];
        /// Goal distance or tracking error norm.
        10 error_norm: f64 [double, required];
        /// Wheel radius estimate (NaN: not estimated), m.
        11 estimate_wheel_radius: f64 [double, required];
        /// Axle length estimate (NaN: not estimated), m.
        12 estimate_axle_length: f64 [double, required];
        /// Mass estimate (NaN: not estimated), kg.
        13 estimate_mass: f64 [double, required];
        /// Inertia estimate (NaN: not estimated), kg·m².
        14 estimate_inertia: f64 [double, required];
        /// Achieved rate, Hz.
        15 rate_hz: f64 [double, required];
        /// Median wake-up latency, ns.
        16 wake_p50_ns: u64 [uint64];
        /// p99 wake-up latency, ns.
        17 wake_p99_ns: u64 [uint64];
        /// Largest wake-up latency, ns.
        18 wake_max_ns: u64 [uint64];
        /// p99 compute time, ns.
        19 compute_p99_ns: u64 [uint64];
        /// Scenario digest.
        20 scenario_digest: u64 [uint64];
        /// Control period, ns.
        21 period_ns: u64 [uint64];
        /// Last setpoint seq received.
        22 last_setpoint_seq: u64 [uint64];
        /// Setpoints applied.
        23 setpoints_applied: u64 [uint64];
        /// Setpoints rejected.
        24 setpoints_rejected: u64 [uint64];
        /// `ControlMode` code.
        25 mode: u32 [uint32];
        /// Controller pid.
        26 pid: u32 [uint32];
        /// Controller flags.
        27 flags: u32 [uint32];
        /// Law family.
        28 law: u32 [uint32];
        /// Clock (0 realtime, 1 lockstep).
        29 clock: u32 [uint32];
        /// `OperatingState` code.
        30 operating_state: u32 [uint32];
        /// Latched `FaultCause` code (0: none).
        31 fault_cause: u32 [uint32];
        /// `StateReason` code.
        32 state_reason: u32 [uint32];
        /// The operating state's name (`held`, `active`, `stopping`, `fault`).
        33 operating_state_name: String [string];
        /// Velocity setpoints applied.
        34 velocity_commands: u64 [uint64];
        /// Velocity commands that timed out.
        35 velocity_timeouts: u64 [uint64];
    }

    /// [`PlantStatus`], field for field. Topic `/rtdrive/plant/status`.
    message PlantStatusRecord = "rtdrive.PlantStatus" in "rtdrive/PlantStatus.proto" uses [] {
        /// Report sequence number.
        1 seq: u64 [uint64];
        /// Report time, `CLOCK_MONOTONIC` ns.
        2 t_ns: u64 [uint64];
        /// Ticks run.
        3 ticks: u64 [uint64];
        /// Watchdog trips.
        4 watchdog_trips: u64 [uint64];
        /// Late commands.
        5 late_commands: u64 [uint64];
        /// Commands applied.
        6 commands: u64 [uint64];
        /// Median end-to-end latency, ns.
        7 e2e_p50_ns: u64 [uint64];
        /// p99 end-to-end latency, ns.
        8 e2e_p99_ns: u64 [uint64];
        /// Largest end-to-end latency, ns.
        9 e2e_max_ns: u64 [uint64];
        /// Plant time, s.
        10 sim_time_s: f64 [double, required];
        /// Scenario digest.
        11 scenario_digest: u64 [uint64];
        /// Period, ns.
        12 period_ns: u64 [uint64];
        /// Plant pid.
        13 pid: u32 [uint32];
        /// Plant flags.
        14 flags: u32 [uint32];
        /// Clock (0 realtime, 1 lockstep).
        15 clock: u32 [uint32];
        /// The plant process's incarnation.
        16 incarnation: u32 [uint32];
        /// Latched `FaultCause` code (0: none).
        17 fault_cause: u32 [uint32];
    }

    /// The adaptive law's parameter estimates; absent fields are not estimated by the law.
    /// Topic `/rtdrive/controller/estimates`.
    message Estimates = "rtdrive.Estimates" in "rtdrive/Estimates.proto" uses [] {
        /// Time of the estimate, `CLOCK_MONOTONIC` ns.
        1 t_ns: u64 [uint64];
        /// Plant time, s.
        2 sim_time_s: f64 [double, required];
        /// R̂, wheel radius, m.
        3 wheel_radius: Option<f64> [double, optional];
        /// L̂, axle length, m.
        4 axle_length: Option<f64> [double, optional];
        /// m̂, mass, kg.
        5 mass: Option<f64> [double, optional];
        /// Î, yaw inertia, kg·m².
        6 inertia: Option<f64> [double, optional];
        /// Index of the controller cycle after which these were the estimates.
        7 cycle: u64 [uint64];
    }

    /// The operating state changed (held, active, stopping, fault). Topic
    /// `/rtdrive/controller/operating`.
    message OperatingTransition = "rtdrive.OperatingTransition" in "rtdrive/OperatingTransition.proto" uses [] {
        /// When the non-RT thread saw it, `CLOCK_MONOTONIC` ns.
        1 t_ns: u64 [uint64];
        /// Plant time of the newest state, s.
        2 sim_time_s: f64 [double, required];
        /// Previous `OperatingState` code.
        3 from_state: u32 [uint32];
        /// New `OperatingState` code.
        4 to_state: u32 [uint32];
        /// Previous state's name.
        5 from_name: String [string];
        /// New state's name.
        6 to_name: String [string];
        /// Why (`StateReason` name: `operator`, `fault`, `at_rest`, `plant_restarted`, …).
        7 reason: String [string];
        /// The latched fault's name (`none` outside `fault`).
        8 cause: String [string];
        /// Index of the controller cycle in which it happened.
        9 cycle: u64 [uint64];
    }

    /// The controller changed mode. Topic `/rtdrive/controller/mode`.
    message ModeSwitch = "rtdrive.ModeSwitch" in "rtdrive/ModeSwitch.proto" uses [] {
        /// Time of the switch, `CLOCK_MONOTONIC` ns.
        1 t_ns: u64 [uint64];
        /// Plant time, s.
        2 sim_time_s: f64 [double, required];
        /// Previous `ControlMode` code.
        3 from_mode: u32 [uint32];
        /// New `ControlMode` code.
        4 to_mode: u32 [uint32];
        /// Previous mode's name.
        5 from_name: String [string];
        /// New mode's name.
        6 to_name: String [string];
        /// Why (e.g. `setpoint`, `stale`, `invalid`, `goal_reached`).
        7 cause: String [string];
        /// `seq` of the state or setpoint that caused it (0: none).
        8 seq: u64 [uint64];
    }

    /// Something happened: see [`EventKind`] for the kinds. Topics `/rtdrive/controller/events`
    /// and `/rtdrive/plant/events`.
    message Event = "rtdrive.Event" in "rtdrive/Event.proto" uses [] {
        /// Time of the event, `CLOCK_MONOTONIC` ns.
        1 t_ns: u64 [uint64];
        /// Plant time, s.
        2 sim_time_s: f64 [double, required];
        /// Kind, one of [`EventKind::as_str`].
        3 kind: String [string];
        /// `seq` of the sample or command concerned (0: none).
        4 seq: u64 [uint64];
        /// Human-readable detail (e.g. why a state was invalid).
        5 reason: String [string];
        /// A number qualifying the event (age, lateness in ns…), if any.
        6 value: Option<f64> [double, optional];
    }

    /// One plant tick: what was applied. Topic `/rtdrive/plant/tick`.
    message PlantTick = "rtdrive.PlantTick" in "rtdrive/PlantTick.proto" uses [] {
        /// Tick index j.
        1 tick: u64 [uint64];
        /// Tick time, `CLOCK_MONOTONIC` ns.
        2 t_ns: u64 [uint64];
        /// Plant time at the end of the tick, s.
        3 sim_time_s: f64 [double, required];
        /// First input applied.
        4 u0: f64 [double, required];
        /// Second input applied.
        5 u1: f64 [double, required];
        /// `CommandKind` code of the input applied.
        6 kind: u32 [uint32];
        /// `seq` of the command applied (0: none).
        7 command_seq: u64 [uint64];
        /// A fresh command answering the previous tick was applied.
        8 fresh: bool [bool];
        /// The previous command was held (zero-order hold).
        9 held: bool [bool];
        /// The watchdog zeroed the input.
        10 watchdog_zeroed: bool [bool];
        /// Consecutive periods without a fresh command.
        11 missing_periods: u32 [uint32];
        /// When the fresh command applied was received, `CLOCK_MONOTONIC` ns (0: none).
        12 received_ns: u64 [uint64];
        /// Its end-to-end latency (received − the answered state's publication), ns (0: none).
        13 end_to_end_ns: u64 [uint64];
        /// Wake-up lateness of the plant's tick (actual − planned), ns; on the tick's last
        /// period only (absent for the earlier periods of a catch-up, and in older files).
        14 wake_lateness_ns: Option<u64> [uint64, optional];
        /// The bus round trip that measured the period's state, ns (a hardware bridge only).
        15 bus_rtt_ns: Option<u64> [uint64, optional];
        /// A fault was latched: no command applied, the zero input held.
        16 faulted: bool [bool];
    }

    /// `foxglove.Vector3`.
    message Vector3 = "foxglove.Vector3" in "foxglove/Vector3.proto" uses [] {
        /// x.
        1 x: f64 [double, required];
        /// y.
        2 y: f64 [double, required];
        /// z.
        3 z: f64 [double, required];
    }

    /// `foxglove.Quaternion`.
    message Quaternion = "foxglove.Quaternion" in "foxglove/Quaternion.proto" uses [] {
        /// x.
        1 x: f64 [double, required];
        /// y.
        2 y: f64 [double, required];
        /// z.
        3 z: f64 [double, required];
        /// w.
        4 w: f64 [double, required];
    }

    /// `foxglove.Pose`: position and orientation.
    message Pose = "foxglove.Pose" in "foxglove/Pose.proto" uses [Quaternion, Vector3] {
        /// Position.
        1 position: Option<Vector3> [message, optional] => ".foxglove.Vector3";
        /// Orientation.
        2 orientation: Option<Quaternion> [message, optional] => ".foxglove.Quaternion";
    }

    /// `foxglove.PoseInFrame`: the robot's pose. Topic `/rtdrive/pose`.
    message PoseInFrame = "foxglove.PoseInFrame" in "foxglove/PoseInFrame.proto" uses [Pose, Timestamp] {
        /// Timestamp of the pose.
        1 timestamp: Option<Timestamp> [message, optional] => ".google.protobuf.Timestamp";
        /// Frame of reference.
        2 frame_id: String [string];
        /// The pose.
        3 pose: Option<Pose> [message, optional] => ".foxglove.Pose";
    }

    /// `foxglove.PosesInFrame`: the reference trajectory. Topic `/rtdrive/reference`.
    message PosesInFrame = "foxglove.PosesInFrame" in "foxglove/PosesInFrame.proto" uses [Pose, Timestamp] {
        /// Timestamp.
        1 timestamp: Option<Timestamp> [message, optional] => ".google.protobuf.Timestamp";
        /// Frame of reference.
        2 frame_id: String [string];
        /// The poses.
        3 poses: Vec<Pose> [message, repeated] => ".foxglove.Pose";
    }

    /// `foxglove.FrameTransform`: `world` → `base_link`. Topic `/rtdrive/tf`.
    message FrameTransform = "foxglove.FrameTransform" in "foxglove/FrameTransform.proto" uses [Quaternion, Vector3, Timestamp] {
        /// Timestamp.
        1 timestamp: Option<Timestamp> [message, optional] => ".google.protobuf.Timestamp";
        /// Parent frame.
        2 parent_frame_id: String [string];
        /// Child frame.
        3 child_frame_id: String [string];
        /// Translation.
        4 translation: Option<Vector3> [message, optional] => ".foxglove.Vector3";
        /// Rotation.
        5 rotation: Option<Quaternion> [message, optional] => ".foxglove.Quaternion";
    }
}

/// The fixed world frame of the recorded poses.
pub const WORLD_FRAME: &str = "world";
/// The robot's body frame.
pub const BASE_FRAME: &str = "base_link";

/// Splits `CLOCK_MONOTONIC` nanoseconds into a protobuf `Timestamp`.
pub fn timestamp(t_ns: u64) -> Timestamp {
    Timestamp {
        seconds: (t_ns / 1_000_000_000) as i64,
        nanos: (t_ns % 1_000_000_000) as i32,
    }
}

/// Inverse of [`timestamp`] (negative times clamp to 0).
pub fn timestamp_ns(ts: &Timestamp) -> u64 {
    (ts.seconds.max(0) as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.nanos.max(0) as u64)
}

/// A planar pose `(x, y, θ)` as a Foxglove pose (z = 0, rotation about z).
pub fn planar_pose(x: f64, y: f64, theta: f64) -> Pose {
    Pose {
        position: Some(Vector3 { x, y, z: 0.0 }),
        orientation: Some(yaw_quaternion(theta)),
    }
}

/// The unit quaternion of a rotation by `theta` about z.
pub fn yaw_quaternion(theta: f64) -> Quaternion {
    let (s, c) = (0.5 * theta).sin_cos();
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: s,
        w: c,
    }
}

impl StateReceived {
    /// The record of `sample`, received at `t_recv_ns`.
    pub fn new(sample: &StateSample, t_recv_ns: u64) -> Self {
        Self {
            seq: sample.seq,
            t_pub_ns: sample.t_pub_ns,
            t_recv_ns,
            sim_time_s: sample.sim_time_s,
            x: sample.x,
            y: sample.y,
            theta: sample.theta,
            v: sample.v,
            omega: sample.omega,
            wheel_speed_r: sample.wheel_speed_r,
            wheel_speed_l: sample.wheel_speed_l,
            flags: sample.flags,
            cycle: 0,
            incarnation: sample.incarnation,
        }
    }

    /// The payload as it was received (for replay).
    pub fn sample(&self) -> StateSample {
        StateSample {
            seq: self.seq,
            t_pub_ns: self.t_pub_ns,
            sim_time_s: self.sim_time_s,
            x: self.x,
            y: self.y,
            theta: self.theta,
            v: self.v,
            omega: self.omega,
            wheel_speed_r: self.wheel_speed_r,
            wheel_speed_l: self.wheel_speed_l,
            flags: self.flags,
            incarnation: self.incarnation,
        }
    }

    /// The robot's pose in [`WORLD_FRAME`], stamped with the publish time.
    pub fn pose_in_frame(&self) -> PoseInFrame {
        PoseInFrame {
            timestamp: Some(timestamp(self.t_pub_ns)),
            frame_id: WORLD_FRAME.to_string(),
            pose: Some(planar_pose(self.x, self.y, self.theta)),
        }
    }

    /// The transform [`WORLD_FRAME`] → [`BASE_FRAME`], stamped with the publish time.
    pub fn frame_transform(&self) -> FrameTransform {
        FrameTransform {
            timestamp: Some(timestamp(self.t_pub_ns)),
            parent_frame_id: WORLD_FRAME.to_string(),
            child_frame_id: BASE_FRAME.to_string(),
            translation: Some(Vector3 {
                x: self.x,
                y: self.y,
                z: 0.0,
            }),
            rotation: Some(yaw_quaternion(self.theta)),
        }
    }
}

/// Timing of the control cycle that produced a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleTiming {
    /// Actual − planned release, ns (negative if early).
    pub wake_lateness_ns: i64,
    /// Law + limits compute time, ns.
    pub compute_ns: u64,
    /// Age of the state when read, ns.
    pub state_age_ns: u64,
    /// Cycle end − planned release, ns.
    pub cycle_end_ns: u64,
}

impl CommandSent {
    /// The record of `command`, made in a cycle with `timing`.
    pub fn new(command: &WheelTorqueCommand, timing: CycleTiming) -> Self {
        Self {
            seq: command.seq,
            answers_seq: command.answers_seq,
            t_release_ns: command.t_release_ns,
            t_publish_ns: command.t_publish_ns,
            u0: command.u[0],
            u1: command.u[1],
            kind: command.kind,
            mode: command.mode,
            flags: command.flags,
            wake_lateness_ns: timing.wake_lateness_ns,
            compute_ns: timing.compute_ns,
            state_age_ns: timing.state_age_ns,
            cycle_end_ns: timing.cycle_end_ns,
            cycle: 0,
            clock_ns: 0,
            incarnation: command.incarnation,
            fault_input: 0,
        }
    }

    /// The payload as it was sent, but for its `origin` (the controller's pairing, which the
    /// recording does not keep: 0).
    pub fn command(&self) -> WheelTorqueCommand {
        WheelTorqueCommand {
            seq: self.seq,
            answers_seq: self.answers_seq,
            t_release_ns: self.t_release_ns,
            t_publish_ns: self.t_publish_ns,
            u: [self.u0, self.u1],
            kind: self.kind,
            mode: self.mode,
            flags: self.flags,
            incarnation: self.incarnation,
            // The pairing is the process's, not a decision of the cycle: not recorded.
            origin: 0,
        }
    }

    /// The cycle timing recorded with the command.
    pub fn timing(&self) -> CycleTiming {
        CycleTiming {
            wake_lateness_ns: self.wake_lateness_ns,
            compute_ns: self.compute_ns,
            state_age_ns: self.state_age_ns,
            cycle_end_ns: self.cycle_end_ns,
        }
    }
}

impl SetpointRecord {
    /// The record of `setpoint`, received at `t_recv_ns`.
    pub fn new(setpoint: &Setpoint, t_recv_ns: u64) -> Self {
        let [goal_x, goal_y, goal_theta] = setpoint.goal;
        let [ref_x0, ref_y0, ref_theta0, ref_v, ref_omega] = setpoint.reference;
        Self {
            seq: setpoint.seq,
            t_recv_ns,
            goal_x,
            goal_y,
            goal_theta,
            ref_x0,
            ref_y0,
            ref_theta0,
            ref_v,
            ref_omega,
            kind: setpoint.kind,
            law: setpoint.law,
            variant: setpoint.variant,
            cycle: 0,
            applied: true,
            t_sent_ns: setpoint.t_sent_ns,
            vel_v: setpoint.velocity[0],
            vel_omega: setpoint.velocity[1],
            pose_x: setpoint.pose[0],
            pose_y: setpoint.pose[1],
            pose_theta: setpoint.pose[2],
            flags: setpoint.flags,
            sender_pid: setpoint.sender_pid,
            reason: String::new(),
        }
    }

    /// The payload as it was received.
    pub fn setpoint(&self) -> Setpoint {
        Setpoint {
            seq: self.seq,
            goal: [self.goal_x, self.goal_y, self.goal_theta],
            reference: [
                self.ref_x0,
                self.ref_y0,
                self.ref_theta0,
                self.ref_v,
                self.ref_omega,
            ],
            kind: self.kind,
            law: self.law,
            variant: self.variant,
            t_sent_ns: self.t_sent_ns,
            velocity: [self.vel_v, self.vel_omega],
            pose: [self.pose_x, self.pose_y, self.pose_theta],
            flags: self.flags,
            sender_pid: self.sender_pid,
            reserved: 0,
        }
    }
}

impl SetpointRecord {
    /// The reference trajectory of a [`SetpointKind::Reference`](rtdrive_ipc::SetpointKind)
    /// setpoint as Foxglove poses: the unicycle path from `(ref_x0, ref_y0, ref_theta0)` at
    /// constant `ref_v`, `ref_omega`, sampled at `n` points over `duration_s` (plant time from
    /// the reference's start), stamped `t_ns`.
    pub fn reference_poses(&self, t_ns: u64, duration_s: f64, n: usize) -> PosesInFrame {
        let (x0, y0, th0, v, w) = (
            self.ref_x0,
            self.ref_y0,
            self.ref_theta0,
            self.ref_v,
            self.ref_omega,
        );
        let poses = (0..n)
            .map(|i| {
                let t = if n > 1 {
                    duration_s * i as f64 / (n - 1) as f64
                } else {
                    0.0
                };
                let th = th0 + w * t;
                let (x, y) = if w.abs() < 1e-9 {
                    (x0 + v * t * th0.cos(), y0 + v * t * th0.sin())
                } else {
                    (
                        x0 + v / w * (th.sin() - th0.sin()),
                        y0 - v / w * (th.cos() - th0.cos()),
                    )
                };
                planar_pose(x, y, th)
            })
            .collect();
        PosesInFrame {
            timestamp: Some(timestamp(t_ns)),
            frame_id: WORLD_FRAME.to_string(),
            poses,
        }
    }
}

impl From<&ControllerStatus> for ControllerStatusRecord {
    fn from(s: &ControllerStatus) -> Self {
        let [estimate_wheel_radius, estimate_axle_length, estimate_mass, estimate_inertia] =
            s.estimates;
        Self {
            seq: s.seq,
            t_ns: s.t_ns,
            cycles: s.cycles,
            misses: s.misses,
            stale: s.stale,
            invalid: s.invalid,
            skipped: s.skipped,
            saturated: s.saturated,
            sim_time_s: s.sim_time_s,
            error_norm: s.error_norm,
            estimate_wheel_radius,
            estimate_axle_length,
            estimate_mass,
            estimate_inertia,
            rate_hz: s.rate_hz,
            wake_p50_ns: s.wake_p50_ns,
            wake_p99_ns: s.wake_p99_ns,
            wake_max_ns: s.wake_max_ns,
            compute_p99_ns: s.compute_p99_ns,
            scenario_digest: s.scenario_digest,
            period_ns: s.period_ns,
            last_setpoint_seq: s.last_setpoint_seq,
            setpoints_applied: s.setpoints_applied,
            setpoints_rejected: s.setpoints_rejected,
            velocity_commands: s.velocity_commands,
            velocity_timeouts: s.velocity_timeouts,
            mode: s.mode,
            pid: s.pid,
            flags: s.flags,
            law: s.law,
            clock: s.clock,
            operating_state: s.operating_state,
            fault_cause: s.fault_cause,
            state_reason: s.state_reason,
            operating_state_name: s
                .operating()
                .map_or("unknown", OperatingState::as_str)
                .to_string(),
        }
    }
}

impl From<&ControllerStatusRecord> for ControllerStatus {
    fn from(r: &ControllerStatusRecord) -> Self {
        Self {
            seq: r.seq,
            t_ns: r.t_ns,
            cycles: r.cycles,
            misses: r.misses,
            stale: r.stale,
            invalid: r.invalid,
            skipped: r.skipped,
            saturated: r.saturated,
            sim_time_s: r.sim_time_s,
            error_norm: r.error_norm,
            estimates: [
                r.estimate_wheel_radius,
                r.estimate_axle_length,
                r.estimate_mass,
                r.estimate_inertia,
            ],
            rate_hz: r.rate_hz,
            wake_p50_ns: r.wake_p50_ns,
            wake_p99_ns: r.wake_p99_ns,
            wake_max_ns: r.wake_max_ns,
            compute_p99_ns: r.compute_p99_ns,
            scenario_digest: r.scenario_digest,
            period_ns: r.period_ns,
            last_setpoint_seq: r.last_setpoint_seq,
            setpoints_applied: r.setpoints_applied,
            setpoints_rejected: r.setpoints_rejected,
            velocity_commands: r.velocity_commands,
            velocity_timeouts: r.velocity_timeouts,
            mode: r.mode,
            pid: r.pid,
            flags: r.flags,
            law: r.law,
            clock: r.clock,
            operating_state: r.operating_state,
            fault_cause: r.fault_cause,
            state_reason: r.state_reason,
            reserved: 0,
        }
    }
}

impl From<&PlantStatus> for PlantStatusRecord {
    fn from(s: &PlantStatus) -> Self {
        Self {
            seq: s.seq,
            t_ns: s.t_ns,
            ticks: s.ticks,
            watchdog_trips: s.watchdog_trips,
            late_commands: s.late_commands,
            commands: s.commands,
            e2e_p50_ns: s.e2e_p50_ns,
            e2e_p99_ns: s.e2e_p99_ns,
            e2e_max_ns: s.e2e_max_ns,
            sim_time_s: s.sim_time_s,
            scenario_digest: s.scenario_digest,
            period_ns: s.period_ns,
            pid: s.pid,
            flags: s.flags,
            clock: s.clock,
            incarnation: s.incarnation,
            fault_cause: s.fault_cause,
        }
    }
}

impl From<&PlantStatusRecord> for PlantStatus {
    fn from(r: &PlantStatusRecord) -> Self {
        Self {
            seq: r.seq,
            t_ns: r.t_ns,
            ticks: r.ticks,
            watchdog_trips: r.watchdog_trips,
            late_commands: r.late_commands,
            commands: r.commands,
            e2e_p50_ns: r.e2e_p50_ns,
            e2e_p99_ns: r.e2e_p99_ns,
            e2e_max_ns: r.e2e_max_ns,
            sim_time_s: r.sim_time_s,
            scenario_digest: r.scenario_digest,
            period_ns: r.period_ns,
            pid: r.pid,
            flags: r.flags,
            clock: r.clock,
            incarnation: r.incarnation,
            fault_cause: r.fault_cause,
            reserved: 0,
        }
    }
}

impl Estimates {
    /// Estimates from the status convention `[R, L, m, I]` with NaN meaning "not estimated".
    pub fn from_status_array(t_ns: u64, sim_time_s: f64, estimates: [f64; 4]) -> Self {
        let some = |v: f64| (!v.is_nan()).then_some(v);
        Self {
            t_ns,
            sim_time_s,
            wheel_radius: some(estimates[0]),
            axle_length: some(estimates[1]),
            mass: some(estimates[2]),
            inertia: some(estimates[3]),
            cycle: 0,
        }
    }
}

/// The kinds of [`Event`], as the strings stored in [`Event::kind`].
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum EventKind {
    /// The controller's input became stale.
    StaleBegan,
    /// Fresh samples returned.
    StaleEnded,
    /// A state was rejected; [`Event::reason`] says why.
    InvalidState,
    /// The plant's command watchdog fired (input zeroed).
    WatchdogTripped,
    /// Fresh commands returned after a watchdog trip.
    WatchdogCleared,
    /// A command arrived after its tick.
    LateCommand,
    /// A control cycle missed its deadline.
    DeadlineMiss,
    /// The run started.
    RunStarted,
    /// The run ended.
    RunEnded,
    /// The plant restarted (a new incarnation); [`Event::reason`] names both.
    PlantRestarted,
    /// A fault latched; [`Event::reason`] names its cause.
    FaultLatched,
    /// An operator's reset cleared a latched fault.
    FaultCleared,
    /// A reset found the fault's cause still present.
    ResetFailed,
    /// The plant stopped before its run was over (a signal, a fault).
    PlantLeft,
    /// Any other kind (kept as written).
    Other(String),
}

impl EventKind {
    /// The stored string.
    pub fn as_str(&self) -> &str {
        match self {
            Self::StaleBegan => "stale_began",
            Self::StaleEnded => "stale_ended",
            Self::InvalidState => "invalid_state",
            Self::WatchdogTripped => "watchdog_tripped",
            Self::WatchdogCleared => "watchdog_cleared",
            Self::LateCommand => "late_command",
            Self::DeadlineMiss => "deadline_miss",
            Self::RunStarted => "run_started",
            Self::RunEnded => "run_ended",
            Self::PlantRestarted => "plant_restarted",
            Self::FaultLatched => "fault_latched",
            Self::FaultCleared => "fault_cleared",
            Self::ResetFailed => "reset_failed",
            Self::PlantLeft => "plant_left",
            Self::Other(s) => s,
        }
    }

    /// The kind named by `s` (never fails: unknown names become [`EventKind::Other`]).
    pub fn parse(s: &str) -> Self {
        match s {
            "stale_began" => Self::StaleBegan,
            "stale_ended" => Self::StaleEnded,
            "invalid_state" => Self::InvalidState,
            "watchdog_tripped" => Self::WatchdogTripped,
            "watchdog_cleared" => Self::WatchdogCleared,
            "late_command" => Self::LateCommand,
            "deadline_miss" => Self::DeadlineMiss,
            "run_started" => Self::RunStarted,
            "run_ended" => Self::RunEnded,
            "plant_restarted" => Self::PlantRestarted,
            "fault_latched" => Self::FaultLatched,
            "fault_cleared" => Self::FaultCleared,
            "reset_failed" => Self::ResetFailed,
            "plant_left" => Self::PlantLeft,
            other => Self::Other(other.to_string()),
        }
    }
}

impl Event {
    /// An event of `kind` at `t_ns`.
    pub fn new(kind: EventKind, t_ns: u64, sim_time_s: f64) -> Self {
        Self {
            t_ns,
            sim_time_s,
            kind: kind.as_str().to_string(),
            ..Default::default()
        }
    }

    /// Sets the related sequence number.
    pub fn with_seq(mut self, seq: u64) -> Self {
        self.seq = seq;
        self
    }

    /// Sets the reason text.
    pub fn with_reason(mut self, reason: impl Into<String>) -> Self {
        self.reason = reason.into();
        self
    }

    /// Sets the qualifying number.
    pub fn with_value(mut self, value: f64) -> Self {
        self.value = Some(value);
        self
    }

    /// Typed view of [`Event::kind`].
    pub fn event_kind(&self) -> EventKind {
        EventKind::parse(&self.kind)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn event_kinds_round_trip_through_their_strings() {
        for kind in [
            EventKind::StaleBegan,
            EventKind::StaleEnded,
            EventKind::InvalidState,
            EventKind::WatchdogTripped,
            EventKind::WatchdogCleared,
            EventKind::LateCommand,
            EventKind::DeadlineMiss,
            EventKind::RunStarted,
            EventKind::RunEnded,
            EventKind::PlantRestarted,
            EventKind::FaultLatched,
            EventKind::FaultCleared,
            EventKind::ResetFailed,
            EventKind::PlantLeft,
            EventKind::Other("custom".into()),
        ] {
            assert_eq!(EventKind::parse(kind.as_str()), kind);
        }
    }

    #[test]
    fn timestamps_split_and_join() {
        let ts = timestamp(12_345_678_901);
        assert_eq!((ts.seconds, ts.nanos), (12, 345_678_901));
        assert_eq!(timestamp_ns(&ts), 12_345_678_901);
    }

    #[test]
    fn yaw_quaternion_is_a_unit_rotation_about_z() {
        let q = yaw_quaternion(std::f64::consts::FRAC_PI_2);
        assert!((q.z - q.w).abs() < 1e-15 && (q.z * q.z + q.w * q.w - 1.0).abs() < 1e-15);
        assert_eq!((q.x, q.y), (0.0, 0.0));
    }

    #[test]
    fn estimates_from_the_status_array_drop_nan() {
        let e = Estimates::from_status_array(5, 0.5, [0.05, f64::NAN, 10.0, f64::NAN]);
        assert_eq!(e.wheel_radius, Some(0.05));
        assert_eq!(e.axle_length, None);
        assert_eq!(e.mass, Some(10.0));
        assert_eq!(e.inertia, None);
    }

    #[test]
    fn reference_poses_follow_the_unicycle() {
        let straight = SetpointRecord {
            ref_v: 2.0,
            ref_theta0: 0.0,
            ..Default::default()
        }
        .reference_poses(7, 1.0, 3);
        let p = straight.poses[2].position.as_ref().unwrap();
        assert_eq!((p.x, p.y), (2.0, 0.0));
        assert_eq!(straight.frame_id, WORLD_FRAME);

        // A circle of radius v/ω = 1 around (0, 1): a half turn ends at (0, 2).
        let circle = SetpointRecord {
            ref_v: 1.0,
            ref_omega: 1.0,
            ..Default::default()
        }
        .reference_poses(0, std::f64::consts::PI, 5);
        let end = circle.poses[4].position.as_ref().unwrap();
        assert!(
            end.x.abs() < 1e-12 && (end.y - 2.0).abs() < 1e-12,
            "{end:?}"
        );
        for pose in &circle.poses {
            let p = pose.position.as_ref().unwrap();
            assert!((p.x.hypot(p.y - 1.0) - 1.0).abs() < 1e-12);
        }
    }
}
