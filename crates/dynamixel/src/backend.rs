//! [`DynamixelBackend`]: the plant backend that drives two X-series wheel servos.
//!
//! # Overview
//!
//! * **Laws → modes.** A torque law (wheel torques, or body force/moment split with the nominal
//!   geometry) runs the servos in Current Control Mode with Goal Current = τ / k_t, clamped to the
//!   Current Limit and the configured gear-side torque limit; a kinematic law (wheel speeds) runs
//!   them in Velocity Control Mode with Goal Velocity rounded to 0.229 rpm and clamped likewise.
//! * **Start-up** (may allocate, may take a few transactions): ping both IDs, read Model Number
//!   and Firmware Version, Torque Enable = 0, check Operating Mode (set it), Return Delay Time
//!   (set 0 when allowed) and the Baud Rate register, read the limits, arm the Bus Watchdog, zero
//!   the goals, Torque Enable = 1 last, then the first reading. What it found and changed is in
//!   [`DynamixelBackend::start_report`].
//! * **Every period** ([`advance`](crate::plant_api::backend::PlantBackend::advance)): one bus
//!   transaction, a Sync Write of both goals followed by one Sync Read (or Fast Sync Read) of
//!   Present Current, Velocity and Position of both servos (10 bytes each); every
//!   [`CHECK_EVERY_PERIODS`]th period a one-byte check of the tables besides (below). A missing or corrupt
//!   reply costs at most `reply_timeout_us` and leaves the period's sample invalid; nothing is
//!   replayed or made up. `max_missed_periods` misses in a row are a lost bus.
//! * **Odometry** from Present Position (32-bit wrap handled) and Present Velocity with the
//!   *nominal* geometry, dead-reckoned from the configured start pose, or across a restart from
//!   the saved odometry ([`DynamixelConfig::resume`], [`crate::odometry`]).
//! * **Faults.** A status with the Alert bit makes the bridge read Hardware Error Status and
//!   fail with [`BackendError::Fault`] naming the wheel and the error; after more than a Bus
//!   Watchdog without an answer (a host stall of the bridge, or a bus that lost its bytes) it
//!   reads the watchdog and reports a trip the same way. A start after a latched fault
//!   (`StartContext::torque_off`) changes nothing that would clear what the servos latched and
//!   leaves torque off; a hardware error found at start leaves torque off too
//!   ([`PlantBackend::fault`]). Only [`PlantBackend::enable`], an operator's reset, clears them:
//!   a Reboot of a servo with a hardware error, the configuration again, the odometry re-anchored
//!   on the rebooted positions, then Torque Enable.
//! * **Tables changed behind the bridge.** The port is the bridge's alone ([`crate::serial`]:
//!   `flock`, `TIOCEXCL`), but root, or a process that opened the tty before, can still write to
//!   the servos. So while torque is on, every [`CHECK_EVERY_PERIODS`]th period the bridge reads
//!   one register of both servos, in turn Torque Enable, Bus Watchdog, Torque Enable, Operating
//!   Mode, and compares it with what it set: torque switched off, a disarmed or changed Bus
//!   Watchdog, another mode (a reboot or a factory reset of a servo shows as all three) fail the
//!   run with [`FaultCause::ServoTableChanged`] (a tripped watchdog with
//!   [`FaultCause::BusWatchdogTripped`]), the path every other fault takes: latched, torque off
//!   on both servos until an operator's reset configures them again. The check is a transaction
//!   of its own (a second read before the first's reply would collide on the half-duplex bus),
//!   made right after a command's goal write, when the period's reading is out and the bus idle
//!   until the next tick, so that no state and no goal waits for it; when no command comes, at
//!   the latest [`CHECK_EVERY_PERIODS`] periods later after the period's reading. Torque switched
//!   off is seen within `4 × CHECK_EVERY_PERIODS` periods (`2 ×` while commands come every
//!   period), every checked register within twice that. Its bus time is in
//!   [`BusStats::checks`] and the fields after it.
//! * **A power cycle** since the saved odometry shows in the Bus Watchdog register (RAM, 0 after
//!   power-up; the bridge arms it and never clears it at its end): the resume is refused and the
//!   pose is unknown until one is given ([`crate::odometry`]).
//!
//! Timing is [`CommandTiming::OnArrival`]: `apply` writes the goal at once. Without a real-time
//! loop (`StartContext::realtime == false`, the conformance suite and tests) `advance` itself
//! waits for the end of each period on the `CLOCK_MONOTONIC` grid, so a period is a period of
//! real time for the servos; behind the grid it catches up at twice the rate, not back to back (a
//! read right after a goal's write would show the servos before they could act on it).
//!
//! **Stops** are the plant core's controlled stop, sent as ordinary goals (Goal Current from
//! Present Position and Velocity, or Goal Velocity with a position correction); `disable` is
//! Torque Enable = 0 (stop category 0), for a fault that leaves no working drive and for a
//! robot at rest.
//!
//! After `start` no call allocates (`tests/no_alloc.rs`).

use rtdrive_control::plant::PlantModel;
use rtdrive_control::{PlantInput, PlantState};
use serde::Deserialize;

use crate::plant_api::backend::{
    input_kind_name, BackendError, BackendInfo, CommandTiming, Geometry, InputKinds, Period,
    PlantBackend, Sample, StartContext, Validity,
};
use crate::pose::{PoseCell, PoseCounters, PoseGate, PoseLimits, Verdict};
use rtdrive_ipc::FaultCause;
use std::sync::Arc;

use crate::odometry::{self, AnchorCell, OdometryAnchor, Resumed};

use crate::protocol::{self, inst, status_error, Decoder, FastBlock, MAX_PACKET};
use crate::serial::{latency_timer_warning, monotonic_ns, sleep_until_ns, SerialPort};
use crate::table::{self, mode, Field, Units};

fn d_baud() -> u32 {
    1_000_000
}
fn d_right() -> u8 {
    1
}
fn d_left() -> u8 {
    2
}
fn d_plus() -> f64 {
    1.0
}
fn d_minus() -> f64 {
    -1.0
}
fn d_cur() -> f64 {
    2.69
}
fn d_kt() -> f64 {
    1.78
}
fn d_vel() -> f64 {
    0.229
}
fn d_ticks() -> f64 {
    4096.0
}
fn d_torque() -> f64 {
    4.1
}
fn d_speed() -> f64 {
    4.8
}
fn d_timeout() -> u32 {
    3_000
}
fn d_watchdog() -> u32 {
    100
}
fn d_true() -> bool {
    true
}
fn d_missed() -> u32 {
    20
}
fn d_pose_age() -> f64 {
    50.0
}
fn d_pose_future() -> f64 {
    2.0
}
fn d_pose_jump_m() -> f64 {
    0.25
}
fn d_pose_jump_rad() -> f64 {
    0.5
}
fn d_pose_fixes() -> u32 {
    5
}
fn d_pose_rate() -> f64 {
    400.0
}
/// The `[plant.dynamixel]` service table.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamixelConfig {
    /// Serial device (`/dev/ttyUSB0`, `/dev/serial/by-id/…`).
    pub port: String,
    /// Baud rate (57 600 … 4 500 000).
    #[serde(default = "d_baud")]
    pub baud: u32,
    /// ID of the right wheel's servo.
    #[serde(default = "d_right")]
    pub right_id: u8,
    /// ID of the left wheel's servo.
    #[serde(default = "d_left")]
    pub left_id: u8,
    /// +1 when the right servo's positive direction drives the wheel forward, else −1.
    #[serde(default = "d_plus")]
    pub right_sign: f64,
    /// Same for the left servo (−1: mounted mirrored).
    #[serde(default = "d_minus")]
    pub left_sign: f64,
    /// Current unit, mA.
    #[serde(default = "d_cur")]
    pub current_unit_ma: f64,
    /// Torque constant, N·m/A.
    #[serde(default = "d_kt")]
    pub torque_constant: f64,
    /// Velocity unit, rpm.
    #[serde(default = "d_vel")]
    pub velocity_unit_rpm: f64,
    /// Encoder ticks per output revolution.
    #[serde(default = "d_ticks")]
    pub ticks_per_rev: f64,
    /// Largest wheel torque commanded, N·m (gear side).
    #[serde(default = "d_torque")]
    pub max_torque: f64,
    /// Largest wheel speed commanded, rad/s (gear side).
    #[serde(default = "d_speed")]
    pub max_speed: f64,
    /// Longest wait for a reply, µs.
    #[serde(default = "d_timeout")]
    pub reply_timeout_us: u32,
    /// Bus Watchdog, ms (rounded to 20 ms units, 20 … 2540; 0 leaves it off).
    #[serde(default = "d_watchdog")]
    pub bus_watchdog_ms: u32,
    /// Nominal wheel radius R, m (odometry and force/moment split).
    pub wheel_radius: f64,
    /// Nominal axle length L, m.
    pub axle_length: f64,
    /// Start pose `[x, y, theta]` of the dead reckoning.
    #[serde(default)]
    pub start_pose: [f64; 3],
    /// Use Fast Sync Read (firmware ≥ 45); `false`: plain Sync Read.
    #[serde(default = "d_true")]
    pub fast_sync_read: bool,
    /// Set Return Delay Time to 0 at start when it is not.
    #[serde(default = "d_true")]
    pub zero_return_delay: bool,
    /// Consecutive missed readings that count as a lost bus.
    #[serde(default = "d_missed")]
    pub max_missed_periods: u32,
    /// An external pose older than this is not used (odometry is), ms; 0: never used.
    #[serde(default = "d_pose_age")]
    pub pose_max_age_ms: f64,
    /// The iceoryx2 node name of the one pose source ([`crate::pose`]); empty: none (the
    /// operator's `rtdrive reset --pose` only).
    #[serde(default)]
    pub pose_source: String,
    /// At most this many fixes a second are taken from the source (newest wins), Hz.
    #[serde(default = "d_pose_rate")]
    pub pose_max_rate_hz: f64,
    /// A fix stamped further than this in the future is refused, ms.
    #[serde(default = "d_pose_future")]
    pub pose_future_ms: f64,
    /// A fix further than this from the odometry's pose is refused (until agreeing fixes
    /// re-localise), m.
    #[serde(default = "d_pose_jump_m")]
    pub pose_max_jump_m: f64,
    /// Likewise for the heading, rad.
    #[serde(default = "d_pose_jump_rad")]
    pub pose_max_jump_rad: f64,
    /// Refused jumps in a row that agree with each other before the newest is taken as a
    /// re-localisation.
    #[serde(default = "d_pose_fixes")]
    pub pose_relocalize_fixes: u32,
    /// The workspace's bound on |x| and |y| (`[workspace] position_max`), m; `None`: the
    /// default workspace's.
    #[serde(skip)]
    pub workspace_position_max: Option<f64>,
    /// The saved odometry of a previous run of the bridge: the start continues from it instead
    /// of `start_pose` ([`crate::odometry`]).
    #[serde(skip)]
    pub resume: Option<OdometryAnchor>,
    /// Largest wheel travel since `resume` that is believed, m (more: the servos were
    /// power-cycled or replaced, and the pose is unknown until one is given); `None`: half a
    /// turn of the nominal wheel.
    #[serde(default)]
    pub resume_max_travel_m: Option<f64>,
}

impl DynamixelConfig {
    /// Bytes on the bus in one period under `law` (zero goals and data, so no byte stuffing):
    /// the Sync Write of a command applied on arrival, the tick's Sync Write of the goals, and
    /// the read of both servos' present block with its reply (one combined status for a Fast
    /// Sync Read, one status per servo for a Sync Read). At 10 bits a byte,
    /// [`crate::serial::wire_time_ns`] of it is the time the bus is busy each period.
    pub fn period_bytes(&self, law: Law) -> usize {
        2 * self.goal_write_bytes(law) + self.read_bytes()
    }

    /// Bytes of one Sync Write of both goals under `law`.
    pub fn goal_write_bytes(&self, law: Law) -> usize {
        let mut buf = [0u8; 128];
        let ids = [self.right_id, self.left_id];
        match law {
            Law::Torque => {
                protocol::sync_write(&mut buf, table::GOAL_CURRENT.addr, &ids, &[[0u8; 2]; 2])
            }
            Law::Speed => {
                protocol::sync_write(&mut buf, table::GOAL_VELOCITY.addr, &ids, &[[0u8; 4]; 2])
            }
        }
        .unwrap_or(0)
    }

    /// Bytes of one period's read of both servos' present block with its reply.
    pub fn read_bytes(&self) -> usize {
        let mut buf = [0u8; 128];
        let ids = [self.right_id, self.left_id];
        let f = table::PRESENT_BLOCK;
        let data = [0u8; table::PRESENT_BLOCK.len as usize];
        if self.fast_sync_read {
            protocol::fast_sync_read(&mut buf, f.addr, f.len, &ids).unwrap_or(0)
                + protocol::fast_sync_status(&mut buf, &[(ids[0], 0, &data), (ids[1], 0, &data)])
                    .unwrap_or(0)
        } else {
            protocol::sync_read(&mut buf, f.addr, f.len, &ids).unwrap_or(0)
                + 2 * protocol::status(&mut buf, ids[0], 0, &data).unwrap_or(0)
        }
    }

    /// A config with every default, for `port` and the nominal geometry.
    pub fn new(port: &str, wheel_radius: f64, axle_length: f64) -> Self {
        DynamixelConfig {
            port: port.to_string(),
            baud: d_baud(),
            right_id: d_right(),
            left_id: d_left(),
            right_sign: d_plus(),
            left_sign: d_minus(),
            current_unit_ma: d_cur(),
            torque_constant: d_kt(),
            velocity_unit_rpm: d_vel(),
            ticks_per_rev: d_ticks(),
            max_torque: d_torque(),
            max_speed: d_speed(),
            reply_timeout_us: d_timeout(),
            bus_watchdog_ms: d_watchdog(),
            wheel_radius,
            axle_length,
            start_pose: [0.0; 3],
            fast_sync_read: true,
            zero_return_delay: true,
            max_missed_periods: d_missed(),
            pose_max_age_ms: d_pose_age(),
            pose_source: String::new(),
            pose_max_rate_hz: d_pose_rate(),
            pose_future_ms: d_pose_future(),
            pose_max_jump_m: d_pose_jump_m(),
            pose_max_jump_rad: d_pose_jump_rad(),
            pose_relocalize_fixes: d_pose_fixes(),
            workspace_position_max: None,
            resume: None,
            resume_max_travel_m: None,
        }
    }

    /// The bridge's bounds on an external fix ([`crate::pose::PoseGate`]).
    pub fn pose_limits(&self) -> PoseLimits {
        PoseLimits {
            max_age_ns: (self.pose_max_age_ms * 1e6) as u64,
            future_ns: (self.pose_future_ms * 1e6) as u64,
            max_jump_m: self.pose_max_jump_m,
            max_jump_rad: self.pose_max_jump_rad,
            relocalize_fixes: self.pose_relocalize_fixes,
            position_max: self
                .workspace_position_max
                .unwrap_or(rtdrive_control::scenario::DEFAULT_WORKSPACE.position_max),
        }
    }

    /// The register units.
    pub fn units(&self) -> Units {
        Units {
            current_unit_ma: self.current_unit_ma,
            torque_constant: self.torque_constant,
            velocity_unit_rpm: self.velocity_unit_rpm,
            ticks_per_rev: self.ticks_per_rev,
        }
    }
}

/// Which law drives the servos.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Law {
    /// Wheel torques or force/moment → Current Control Mode.
    Torque,
    /// Wheel speeds → Velocity Control Mode.
    Speed,
}

impl Law {
    /// The law a scenario's plant model needs.
    pub fn of_model(model: PlantModel) -> Self {
        match model {
            PlantModel::Kinematic => Law::Speed,
            PlantModel::Dynamic => Law::Torque,
        }
    }

    fn operating_mode(self) -> u8 {
        match self {
            Law::Torque => mode::CURRENT,
            Law::Speed => mode::VELOCITY,
        }
    }
}

/// What start-up found and changed, per servo (0 right, 1 left).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StartReport {
    /// Model Number.
    pub model: [u16; 2],
    /// Firmware Version.
    pub firmware: [u8; 2],
    /// Human-readable notes (mode set, return delay changed, baud register, latency timer).
    pub notes: Vec<String>,
}

/// Bus statistics, for histograms and reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusStats {
    /// Per-period transactions done.
    pub transactions: u64,
    /// Of those, without a complete reply.
    pub missed: u64,
    /// Round trip of the last complete transaction (request written → reply read), ns.
    pub last_round_trip_ns: u64,
    /// Largest round trip seen, ns.
    pub max_round_trip_ns: u64,
    /// Sum of round trips, ns (mean = sum / (transactions − missed)).
    pub sum_round_trip_ns: u64,
    /// Checks of the servos' tables made (see the module docs, "Tables changed behind the
    /// bridge"): one transaction each, beside the periods'.
    pub checks: u64,
    /// Of those, without a complete reply (asked again at the next check).
    pub checks_missed: u64,
    /// Sum of the answered checks' round trips (request written → reply read), ns.
    pub check_sum_round_trip_ns: u64,
    /// Largest check round trip, ns.
    pub check_max_round_trip_ns: u64,
}

/// Every how many periods the bridge checks one register of its servos' tables (module docs,
/// "Tables changed behind the bridge").
pub const CHECK_EVERY_PERIODS: u64 = 4;

/// The registers checked, in turn: Torque Enable every other check.
const CHECKED: [Field; 4] = [
    table::TORQUE_ENABLE,
    table::BUS_WATCHDOG,
    table::TORQUE_ENABLE,
    table::OPERATING_MODE,
];

/// `BackendError::Fault::axis` of a check that found a register changed, by checked register
/// and servo.
fn changed_axis(f: Field, side: usize) -> &'static str {
    const TORQUE: [&str; 2] = [
        "right wheel: torque switched off behind the bridge",
        "left wheel: torque switched off behind the bridge",
    ];
    const WATCHDOG: [&str; 2] = [
        "right wheel: bus watchdog changed behind the bridge",
        "left wheel: bus watchdog changed behind the bridge",
    ];
    const MODE: [&str; 2] = [
        "right wheel: operating mode changed behind the bridge",
        "left wheel: operating mode changed behind the bridge",
    ];
    let names = if f == table::TORQUE_ENABLE {
        TORQUE
    } else if f == table::BUS_WATCHDOG {
        WATCHDOG
    } else {
        MODE
    };
    names[side.min(1)]
}

/// Reads the status(es) answering a (Fast) Sync Read of `len` bytes of both servos `ids` from
/// `port` until both came or `deadline` passed; each servo's data into `data[s][..len]`, its
/// error byte into `errors[s]`. Returns which servos answered.
#[allow(clippy::too_many_arguments)]
fn read_sync_reply(
    port: &SerialPort,
    dec: &mut Decoder,
    rx: &mut [u8],
    ids: &[u8; 2],
    fast: bool,
    len: usize,
    deadline: u64,
    data: &mut [[u8; 10]; 2],
    errors: &mut [u8; 2],
) -> Result<[bool; 2], crate::serial::IoError> {
    let mut got = [false; 2];
    'read: while !(got[0] && got[1]) {
        let k = port.read_until(rx, deadline)?;
        if k == 0 {
            break;
        }
        for i in 0..k {
            if let Some(Ok(())) = dec.push(rx[i]) {
                let p = dec.packet();
                if p.instruction != inst::STATUS {
                    continue;
                }
                if fast {
                    let mut blocks: [Option<FastBlock<'_>>; 2] = [None; 2];
                    if protocol::fast_sync_blocks(&p, len, &mut blocks).is_ok() {
                        for b in blocks.iter().flatten() {
                            if let Some(s) = ids.iter().position(|&id| id == b.id) {
                                data[s][..len].copy_from_slice(b.data);
                                errors[s] = b.error;
                                got[s] = true;
                            }
                        }
                    }
                } else if let Some(s) = ids.iter().position(|&id| id == p.id) {
                    if p.data().len() == len {
                        data[s][..len].copy_from_slice(p.data());
                        errors[s] = p.error().unwrap_or(0);
                        got[s] = true;
                    }
                }
                if got[0] && got[1] {
                    break 'read;
                }
            }
        }
    }
    Ok(got)
}

const SIDES: [&str; 2] = ["right wheel", "left wheel"];
const DEVICES: [&str; 2] = ["right servo", "left servo"];

/// `BackendError::Fault::axis` names: wheel and error, static for the real-time path.
fn fault_axis(side: usize, bits: u8) -> &'static str {
    const NAMES: [[&str; 6]; 2] = [
        [
            "right wheel: overload",
            "right wheel: electrical shock",
            "right wheel: motor encoder",
            "right wheel: overheating",
            "right wheel: input voltage",
            "right wheel: hardware error",
        ],
        [
            "left wheel: overload",
            "left wheel: electrical shock",
            "left wheel: motor encoder",
            "left wheel: overheating",
            "left wheel: input voltage",
            "left wheel: hardware error",
        ],
    ];
    let k = match table::hw_error_name(bits) {
        "overload" => 0,
        "electrical shock" => 1,
        "motor encoder" => 2,
        "overheating" => 3,
        "input voltage" => 4,
        _ => 5,
    };
    NAMES[side.min(1)][k]
}

const WATCHDOG_AXIS: [&str; 2] = ["right wheel: bus watchdog", "left wheel: bus watchdog"];

/// Why a single request failed (start-up and fault paths).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Txn {
    NoReply,
    Io,
}

/// The DYNAMIXEL bridge. See the [module docs](self).
pub struct DynamixelBackend {
    cfg: DynamixelConfig,
    law: Law,
    units: Units,
    ids: [u8; 2],
    signs: [f64; 2],
    port: Option<SerialPort>,
    dec: Decoder,
    tx: [u8; 2 * MAX_PACKET],
    rx: [u8; 128],
    current_limit: [u16; 2],
    velocity_limit: [u32; 2],
    /// Goals in register units (current or velocity).
    goal: [i32; 2],
    /// The held goal of each servo in register steps, unrounded, and its register limit.
    goal_steps: [(f64, f64); 2],
    /// Each goal's rounding error, carried into the next ([`table::round_with_feedback`]).
    goal_carried: [f64; 2],
    /// `apply` rounded the goals since the last period's transaction.
    rounded_since_cycle: bool,
    started: bool,
    realtime: bool,
    period_ns: u64,
    start_ns: u64,
    periods: u64,
    t_s: f64,
    /// When the servos last answered a whole transaction: they surely heard the bridge then.
    last_answered_ns: u64,
    /// When the last period's transaction was sent.
    last_cycle_ns: u64,
    last_pos: [i32; 2],
    /// Each wheel's angle since start, rad, from Present Position (wraps unrolled).
    wheel_angles: [f64; 2],
    pose: [f64; 3],
    wheels: [f64; 2],
    v: f64,
    omega: f64,
    validity: Validity,
    measured_ns: u64,
    /// The round trip of this period's transaction, if one completed.
    round_trip_this_period: Option<u64>,
    consecutive_missed: u32,
    stats: BusStats,
    report: StartReport,
    /// The fixes of `rtdrive/<instance>/pose` and the counts, when attached
    /// ([`DynamixelBackend::set_pose_input`]).
    pose_in: Option<(Arc<PoseCell>, Arc<PoseCounters>)>,
    /// The judge of every new fix.
    gate: PoseGate,
    /// The cell's generation last judged.
    fix_generation: u64,
    /// `t_measured_ns` of the fix the pose last grew from.
    applied_fix_ns: Option<u64>,
    /// The pose is a measured one (a fix was taken, or the saved odometry resumed): a fix far
    /// from it is a jump.
    pose_known: bool,
    /// The start pose is set: fixes may be judged.
    fuse_ready: bool,
    /// This period's pose is anchored on a fresh external fix.
    pose_external: bool,
    /// Where each period's odometry anchor goes ([`DynamixelBackend::set_anchor_output`]).
    anchor_out: Option<Arc<AnchorCell>>,
    /// Whether each servo's Bus Watchdog was armed when the bridge came up (0: power-cycled
    /// since the last bridge armed it).
    armed_since_power_up: [bool; 2],
    /// The resume of the saved odometry was refused and no external pose has come since.
    pose_unknown: bool,
    /// A servo reported a hardware error at start: torque stays off until `enable`.
    start_fault: Option<FaultCause>,
    /// Torque is on.
    enabled: bool,
    /// The Bus Watchdog value the bridge armed (0: off).
    watchdog_units: u32,
    /// Periods since the last check of the servos' tables.
    periods_since_check: u64,
    /// How many checks were answered: the index of the next register in [`CHECKED`].
    checks_answered: u64,
}

impl std::fmt::Debug for DynamixelBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DynamixelBackend")
            .field("port", &self.cfg.port)
            .field("law", &self.law)
            .field("started", &self.started)
            .finish()
    }
}

impl DynamixelBackend {
    /// A bridge for `law` (see [`Law::of_model`]). Nothing is opened until `start`.
    pub fn new(cfg: DynamixelConfig, law: Law) -> Self {
        let limits = cfg.pose_limits();
        DynamixelBackend {
            units: cfg.units(),
            ids: [cfg.right_id, cfg.left_id],
            signs: [cfg.right_sign, cfg.left_sign],
            cfg,
            law,
            port: None,
            dec: Decoder::new(),
            tx: [0; 2 * MAX_PACKET],
            rx: [0; 128],
            current_limit: [0; 2],
            velocity_limit: [0; 2],
            goal: [0; 2],
            goal_steps: [(0.0, 0.0); 2],
            goal_carried: [0.0; 2],
            rounded_since_cycle: false,
            started: false,
            realtime: false,
            period_ns: 0,
            start_ns: 0,
            periods: 0,
            t_s: 0.0,
            last_answered_ns: 0,
            last_cycle_ns: 0,
            last_pos: [0; 2],
            wheel_angles: [0.0; 2],
            pose: [0.0; 3],
            wheels: [0.0; 2],
            v: 0.0,
            omega: 0.0,
            validity: Validity::default(),
            measured_ns: 0,
            round_trip_this_period: None,
            consecutive_missed: 0,
            stats: BusStats::default(),
            report: StartReport::default(),
            pose_in: None,
            gate: PoseGate::new(limits),
            fix_generation: 0,
            applied_fix_ns: None,
            pose_known: false,
            fuse_ready: false,
            pose_external: false,
            anchor_out: None,
            armed_since_power_up: [false; 2],
            pose_unknown: false,
            start_fault: None,
            enabled: false,
            watchdog_units: 0,
            periods_since_check: 0,
            checks_answered: 0,
        }
    }

    /// Gives the bridge its port, opened already ([`SerialPort::open`]: exclusive): `start`
    /// uses it instead of opening `port` itself. A daemon opens it before its real-time setup,
    /// so that a port held by another plant is refused with [`crate::serial::OpenError`]'s
    /// whole message, before anything else is started.
    pub fn set_port(&mut self, port: SerialPort) {
        self.port = Some(port);
    }

    /// Ends the bridge as a killed process would (tests of a restart): its port closed, and
    /// nothing more sent — the goals stay in force until the servos' Bus Watchdog stops them.
    pub fn abandon(mut self) {
        drop(self.port.take());
        std::mem::forget(self);
    }

    /// Bytes on the bus of one check of the servos' tables (a one-byte read of both, with its
    /// reply).
    pub fn check_bytes(cfg: &DynamixelConfig) -> usize {
        let mut buf = [0u8; 64];
        let ids = [cfg.right_id, cfg.left_id];
        let f = table::TORQUE_ENABLE;
        if cfg.fast_sync_read {
            protocol::fast_sync_read(&mut buf, f.addr, f.len, &ids).unwrap_or(0)
                + protocol::fast_sync_status(&mut buf, &[(ids[0], 0, &[0]), (ids[1], 0, &[0])])
                    .unwrap_or(0)
        } else {
            protocol::sync_read(&mut buf, f.addr, f.len, &ids).unwrap_or(0)
                + 2 * protocol::status(&mut buf, ids[0], 0, &[0]).unwrap_or(0)
        }
    }

    /// Reads the next register of [`CHECKED`] of both servos and compares it with what the
    /// bridge set (module docs, "Tables changed behind the bridge"). A check without a whole
    /// reply is counted and asked again next time; a lost bus is the periods' to find.
    fn check_tables(&mut self) -> Result<(), BackendError> {
        self.periods_since_check = 0;
        let f = CHECKED[(self.checks_answered % CHECKED.len() as u64) as usize];
        let io = BackendError::Communication { device: "bus" };
        let n = if self.cfg.fast_sync_read {
            protocol::fast_sync_read(&mut self.tx, f.addr, f.len, &self.ids)
        } else {
            protocol::sync_read(&mut self.tx, f.addr, f.len, &self.ids)
        }
        .map_err(|_| io)?;
        let timeout = self.timeout_ns();
        let Some(port) = self.port.as_ref() else {
            return Err(BackendError::NotStarted);
        };
        port.discard_input();
        self.dec.reset();
        let t_send = monotonic_ns();
        port.write_all(&self.tx[..n], t_send + timeout)
            .map_err(|_| io)?;
        let mut data = [[0u8; 10]; 2];
        let mut errors = [0u8; 2];
        let got = read_sync_reply(
            port,
            &mut self.dec,
            &mut self.rx,
            &self.ids,
            self.cfg.fast_sync_read,
            f.len as usize,
            t_send + timeout,
            &mut data,
            &mut errors,
        )
        .map_err(|_| io)?;
        self.stats.checks += 1;
        if !(got[0] && got[1]) {
            self.stats.checks_missed += 1;
            return Ok(());
        }
        let rt = monotonic_ns() - t_send;
        self.stats.check_sum_round_trip_ns += rt;
        self.stats.check_max_round_trip_ns = self.stats.check_max_round_trip_ns.max(rt);
        self.checks_answered += 1;
        let want = if f == table::TORQUE_ENABLE {
            1
        } else if f == table::BUS_WATCHDOG {
            self.watchdog_units
        } else {
            self.law.operating_mode() as u32
        };
        for s in 0..2 {
            if errors[s] & status_error::ALERT != 0 {
                // A hardware error switched the servo off itself: the period's reading of the
                // Hardware Error Status names it (servo_hardware_error), not a changed table.
                continue;
            }
            let v = data[s][0] as u32;
            if f == table::BUS_WATCHDOG && v == table::WATCHDOG_TRIPPED as u32 {
                return Err(BackendError::Fault {
                    axis: WATCHDOG_AXIS[s],
                    code: v,
                    cause: FaultCause::BusWatchdogTripped,
                });
            }
            if v != want {
                return Err(BackendError::Fault {
                    axis: changed_axis(f, s),
                    code: v,
                    cause: FaultCause::ServoTableChanged,
                });
            }
        }
        Ok(())
    }

    /// Publishes the odometry anchor (pose and Present Positions) into `cell` every period, and
    /// at start what became of [`DynamixelConfig::resume`], for a non-real-time thread to save
    /// and report.
    pub fn set_anchor_output(&mut self, cell: Arc<AnchorCell>) {
        self.anchor_out = Some(cell);
    }

    fn publish_anchor(&self) {
        if let Some(cell) = &self.anchor_out {
            cell.publish(&OdometryAnchor {
                pose: self.pose,
                positions: self.last_pos,
                ids: self.ids,
            });
        }
    }

    /// The start pose: the saved odometry advanced by the wheel turns since it when there is
    /// one the wheels can have come from, else `start_pose`. Needs the first reading.
    fn start_pose(&mut self) -> Resumed {
        self.pose = self.cfg.start_pose;
        let Some(a) = self.cfg.resume else {
            return Resumed::NoAnchor;
        };
        if a.ids != self.ids {
            return Resumed::OtherServos { ids: a.ids };
        }
        if self.cfg.bus_watchdog_ms > 0 && !self.armed_since_power_up.iter().all(|&a| a) {
            return Resumed::PowerCycled;
        }
        let travel_m = [0, 1].map(|s| self.wheel_travel_m(s, a.positions[s], self.last_pos[s]));
        let axle = self.cfg.axle_length;
        let max_travel = self
            .cfg
            .resume_max_travel_m
            .unwrap_or(std::f64::consts::PI * self.cfg.wheel_radius);
        match odometry::resume(&a, travel_m, axle, max_travel) {
            Some(pose) => {
                self.pose = pose;
                Resumed::Resumed { travel_m }
            }
            None => Resumed::Refused { travel_m },
        }
    }

    /// Attaches the external pose input: the fixes a [`crate::pose::PoseReceiver`] hands on
    /// (in the daemon, on a thread of its own: [`crate::pose::PoseInput`]) and the counts both
    /// keep. While the last fix taken is at most `pose_max_age_ms` old the bridge reports it as
    /// the pose (flag `POSE_EXTERNAL`) and dead-reckons on from it; otherwise odometry alone.
    pub fn set_pose_input(&mut self, cell: Arc<PoseCell>, counters: Arc<PoseCounters>) {
        self.pose_in = Some((cell, counters));
    }

    /// Whether the newest sample's pose is the external one.
    pub fn pose_is_external(&self) -> bool {
        self.pose_external
    }

    /// Judges the newest fix once ([`PoseGate`]); one taken becomes the pose, and odometry
    /// carries the pose on from it until the next. The pose counts as external while the fix it
    /// grew from is fresh (a pose feed slower than the loop, 200 Hz against 1 kHz, must not hold
    /// the pose still between its fixes).
    fn fuse_external(&mut self, now: u64) {
        self.pose_external = false;
        if !self.fuse_ready {
            return;
        }
        let Some((cell, counters)) = self.pose_in.as_ref() else {
            return;
        };
        let (fix, counters) = (cell.read(), Arc::clone(counters));
        if let Some(fix) = fix.filter(|f| f.generation != self.fix_generation) {
            self.fix_generation = fix.generation;
            let known = self.pose_known && !self.pose_unknown;
            let bump = |a: &std::sync::atomic::AtomicU64| {
                a.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            };
            let taken = match self.gate.judge(&fix, now, &self.pose, known) {
                Verdict::Accepted(p) => Some(p),
                Verdict::Operator(p) => {
                    bump(&counters.operator);
                    Some(p)
                }
                Verdict::Relocalized(p) => {
                    let moved = (p[0] - self.pose[0]).hypot(p[1] - self.pose[1]);
                    for (cell, v) in counters
                        .last_relocalization
                        .iter()
                        .zip([p[0], p[1], p[2], moved])
                    {
                        cell.store(v.to_bits(), std::sync::atomic::Ordering::Release);
                    }
                    bump(&counters.relocalizations);
                    Some(p)
                }
                Verdict::Outside => {
                    bump(&counters.outside);
                    None
                }
                Verdict::Future => {
                    bump(&counters.future);
                    None
                }
                Verdict::Stale => {
                    bump(&counters.stale);
                    None
                }
                Verdict::Jump => {
                    bump(&counters.jumps);
                    None
                }
            };
            if let Some(p) = taken {
                bump(&counters.accepted);
                self.pose = p;
                self.applied_fix_ns = Some(fix.pose.t_measured_ns);
                self.pose_known = true;
                // A fix is the pose a refused resume lacked.
                self.pose_unknown = false;
            }
        }
        let max_age = self.gate.limits().max_age_ns;
        if let Some(t) = self.applied_fix_ns {
            self.pose_external = max_age > 0 && now.saturating_sub(t) <= max_age;
        }
    }

    /// What start-up found and changed.
    pub fn start_report(&self) -> &StartReport {
        &self.report
    }

    /// Bus statistics.
    pub fn bus_stats(&self) -> BusStats {
        self.stats
    }

    fn geometry(&self) -> Geometry {
        Geometry {
            wheel_radius: self.cfg.wheel_radius,
            axle_length: self.cfg.axle_length,
        }
    }

    fn timeout_ns(&self) -> u64 {
        self.cfg.reply_timeout_us as u64 * 1_000
    }

    /// Sends `tx[..len]` and waits for one status from `id`; copies its data into `out`.
    fn request(&mut self, len: usize, id: u8, out: &mut [u8]) -> Result<(u8, usize), Txn> {
        let Some(port) = self.port.as_ref() else {
            return Err(Txn::Io);
        };
        port.discard_input();
        self.dec.reset();
        let deadline = monotonic_ns() + self.timeout_ns();
        port.write_all(&self.tx[..len], deadline)
            .map_err(|_| Txn::Io)?;
        loop {
            let n = port
                .read_until(&mut self.rx, deadline)
                .map_err(|_| Txn::Io)?;
            if n == 0 {
                return Err(Txn::NoReply);
            }
            for i in 0..n {
                if let Some(Ok(())) = self.dec.push(self.rx[i]) {
                    let p = self.dec.packet();
                    if p.instruction == inst::STATUS && p.id == id {
                        let data = p.data();
                        let k = data.len().min(out.len());
                        out[..k].copy_from_slice(&data[..k]);
                        return Ok((p.error().unwrap_or(0), k));
                    }
                }
            }
        }
    }

    fn ping(&mut self, s: usize) -> Result<(), BackendError> {
        let dev = BackendError::Communication { device: DEVICES[s] };
        for _ in 0..3 {
            let n = protocol::ping(&mut self.tx, self.ids[s]).map_err(|_| dev)?;
            let mut d = [0u8; 3];
            if self.request(n, self.ids[s], &mut d).is_ok() {
                return Ok(());
            }
        }
        Err(dev)
    }

    fn read_reg(&mut self, s: usize, f: Field) -> Result<u32, BackendError> {
        let dev = BackendError::Communication { device: DEVICES[s] };
        let n = protocol::read(&mut self.tx, self.ids[s], f.addr, f.len).map_err(|_| dev)?;
        let mut d = [0u8; 4];
        let (_, k) = self.request(n, self.ids[s], &mut d).map_err(|_| dev)?;
        if k != f.len as usize {
            return Err(dev);
        }
        Ok(u32::from_le_bytes(d))
    }

    fn write_reg(&mut self, s: usize, f: Field, v: u32) -> Result<u8, BackendError> {
        let dev = BackendError::Communication { device: DEVICES[s] };
        let bytes = v.to_le_bytes();
        let n = protocol::write(&mut self.tx, self.ids[s], f.addr, &bytes[..f.len as usize])
            .map_err(|_| dev)?;
        let (err, _) = self.request(n, self.ids[s], &mut []).map_err(|_| dev)?;
        Ok(err & !status_error::ALERT)
    }

    /// Encodes the Sync Write of the goals at `tx[..]`; returns its length.
    fn encode_goals(&mut self) -> usize {
        let r = match self.law {
            Law::Torque => protocol::sync_write(
                &mut self.tx,
                table::GOAL_CURRENT.addr,
                &self.ids,
                &[
                    (self.goal[0] as i16).to_le_bytes(),
                    (self.goal[1] as i16).to_le_bytes(),
                ],
            ),
            Law::Speed => protocol::sync_write(
                &mut self.tx,
                table::GOAL_VELOCITY.addr,
                &self.ids,
                &[self.goal[0].to_le_bytes(), self.goal[1].to_le_bytes()],
            ),
        };
        r.unwrap_or(0)
    }

    fn send_goals(&mut self) -> Result<(), BackendError> {
        let n = self.encode_goals();
        let deadline = monotonic_ns() + self.timeout_ns();
        let port = self.port.as_ref().ok_or(BackendError::NotStarted)?;
        port.write_all(&self.tx[..n], deadline)
            .map_err(|_| BackendError::Communication { device: "bus" })
    }

    /// Zero goals, and no rounding error carried into the next.
    fn zero_goals(&mut self) {
        self.goal = [0; 2];
        self.goal_steps = [(0.0, 0.0); 2];
        self.goal_carried = [0.0; 2];
    }

    /// Rounds the held goals to register steps, with error feedback: once per command, and once
    /// per period while a command is held, so the goals average the command whether it is
    /// applied once or every period.
    fn round_goals(&mut self) {
        for s in 0..2 {
            let (steps, limit) = self.goal_steps[s];
            self.goal[s] = table::round_with_feedback(steps, limit, &mut self.goal_carried[s]);
        }
    }

    /// The goals of `input` (validated by the caller) in register steps, unrounded, with each
    /// servo's register limit.
    fn goal_steps_of(&self, input: &PlantInput) -> [(f64, f64); 2] {
        let g = self.geometry();
        let wheel = match *input {
            PlantInput::WheelSpeeds { right, left } | PlantInput::WheelTorques { right, left } => {
                [right, left]
            }
            PlantInput::ForceMoment { force, moment } => {
                let fr = force * g.wheel_radius;
                let mr = 2.0 * moment * g.wheel_radius / g.axle_length;
                [(fr + mr) / 2.0, (fr - mr) / 2.0]
            }
        };
        let mut out = [(0.0, 0.0); 2];
        for s in 0..2 {
            out[s] = match self.law {
                Law::Torque => {
                    let tau =
                        (self.signs[s] * wheel[s]).clamp(-self.cfg.max_torque, self.cfg.max_torque);
                    (
                        self.units.current_steps(tau / self.units.torque_constant),
                        self.current_limit[s] as f64,
                    )
                }
                Law::Speed => {
                    let w =
                        (self.signs[s] * wheel[s]).clamp(-self.cfg.max_speed, self.cfg.max_speed);
                    (self.units.velocity_steps(w), self.velocity_limit[s] as f64)
                }
            };
        }
        out
    }

    fn inputs(&self) -> InputKinds {
        InputKinds {
            wheel_speeds: self.law == Law::Speed,
            wheel_torques: self.law == Law::Torque,
            force_moment: self.law == Law::Torque,
        }
    }

    /// Counts one period of the plant's clock (lockstep: waits for its end on the wall clock,
    /// the servos' time passing by itself).
    fn count_period(&mut self, period: Period) -> Result<(), BackendError> {
        if !self.started {
            return Err(BackendError::NotStarted);
        }
        self.periods += 1;
        if !self.realtime {
            let grid = self.start_ns + self.periods * period.ns;
            sleep_until_ns(grid.max(self.last_cycle_ns + period.ns / 2));
        }
        self.t_s = self.periods as f64 * period.s;
        self.round_trip_this_period = None;
        Ok(())
    }

    /// One bus transaction: goals out, present values in. Updates the sample.
    fn cycle(&mut self) -> Result<(), BackendError> {
        if !self.rounded_since_cycle {
            self.round_goals();
        }
        self.rounded_since_cycle = false;
        let mut n = self.encode_goals();
        let Some(port) = self.port.as_ref() else {
            return Err(BackendError::NotStarted);
        };
        port.discard_input();
        self.dec.reset();
        let f = table::PRESENT_BLOCK;
        let read = if self.cfg.fast_sync_read {
            protocol::fast_sync_read(&mut self.tx[n..], f.addr, f.len, &self.ids)
        } else {
            protocol::sync_read(&mut self.tx[n..], f.addr, f.len, &self.ids)
        };
        n += read.map_err(|_| BackendError::Communication { device: "bus" })?;
        let t_send = monotonic_ns();
        self.last_cycle_ns = t_send;
        let deadline = t_send + self.timeout_ns();
        let io = BackendError::Communication { device: "bus" };
        port.write_all(&self.tx[..n], deadline).map_err(|_| io)?;
        let mut data = [[0u8; 10]; 2];
        let mut errors = [0u8; 2];
        let got = read_sync_reply(
            port,
            &mut self.dec,
            &mut self.rx,
            &self.ids,
            self.cfg.fast_sync_read,
            f.len as usize,
            deadline,
            &mut data,
            &mut errors,
        )
        .map_err(|_| io)?;
        let now = monotonic_ns();
        self.stats.transactions += 1;
        if !(got[0] && got[1]) {
            self.stats.missed += 1;
            self.validity = Validity::default();
            self.consecutive_missed += 1;
            if self.consecutive_missed > self.cfg.max_missed_periods {
                return Err(BackendError::Communication { device: "bus" });
            }
            return Ok(());
        }
        self.consecutive_missed = 0;
        let unheard_ns = now.saturating_sub(self.last_answered_ns);
        self.last_answered_ns = now;
        let rt = now - t_send;
        self.round_trip_this_period = Some(rt);
        self.stats.last_round_trip_ns = rt;
        self.stats.max_round_trip_ns = self.stats.max_round_trip_ns.max(rt);
        self.stats.sum_round_trip_ns += rt;
        self.measured_ns = now;
        // Latched hardware errors: read which, report by name. With torque off (a latched
        // fault, or a hardware error found at start) it is what the bridge already knows, kept
        // for `fault()` until an operator's reset reboots the servo.
        for s in 0..2 {
            if errors[s] & status_error::ALERT != 0 && !self.enabled {
                self.start_fault
                    .get_or_insert(FaultCause::ServoHardwareError);
            } else if errors[s] & status_error::ALERT != 0 {
                let bits = self.read_reg(s, table::HARDWARE_ERROR_STATUS)? as u8;
                return Err(BackendError::Fault {
                    axis: fault_axis(s, bits),
                    code: bits as u32,
                    cause: FaultCause::ServoHardwareError,
                });
            }
        }
        // After more than a Bus Watchdog without an answer (a host stall of the bridge, or a bus
        // that lost its bytes) the servos may have stopped for good: ask them.
        let wd_ns = self.cfg.bus_watchdog_ms as u64 * 1_000_000;
        if wd_ns > 0 && unheard_ns > wd_ns {
            for s in 0..2 {
                if self.read_reg(s, table::BUS_WATCHDOG)? == table::WATCHDOG_TRIPPED as u32 {
                    return Err(BackendError::Fault {
                        axis: WATCHDOG_AXIS[s],
                        code: table::WATCHDOG_TRIPPED as u32,
                        cause: FaultCause::BusWatchdogTripped,
                    });
                }
            }
        }
        self.odometry(&data);
        self.fuse_external(now);
        self.publish_anchor();
        Ok(())
    }

    /// How far wheel `s` rolled forward while its Present Position went from `from` to `to`
    /// (32-bit wrap included), m, with the nominal radius.
    fn wheel_travel_m(&self, s: usize, from: i32, to: i32) -> f64 {
        let dticks = table::position_delta(from, to);
        self.signs[s] * self.units.angle_rad(dticks as i64) * self.cfg.wheel_radius
    }

    fn odometry(&mut self, data: &[[u8; 10]; 2]) {
        let g = self.geometry();
        let mut ds = [0.0; 2];
        for s in 0..2 {
            let d = &data[s];
            let vel = i32::from_le_bytes([d[2], d[3], d[4], d[5]]);
            let pos = i32::from_le_bytes([d[6], d[7], d[8], d[9]]);
            ds[s] = self.wheel_travel_m(s, self.last_pos[s], pos);
            let dticks = table::position_delta(self.last_pos[s], pos);
            self.wheel_angles[s] += self.signs[s] * self.units.angle_rad(dticks as i64);
            self.last_pos[s] = pos;
            self.wheels[s] = self.signs[s] * self.units.velocity_rad_s(vel);
        }
        odometry::advance_pose(&mut self.pose, ds, g.axle_length);
        self.v = g.wheel_radius * (self.wheels[0] + self.wheels[1]) / 2.0;
        self.omega = g.wheel_radius * (self.wheels[0] - self.wheels[1]) / g.axle_length;
        self.validity = Validity::ALL;
    }

    /// Torque off on both servos, goals zero (stop category 0). Best effort: a lost bus leaves
    /// the servos to their own Bus Watchdog.
    /// Both servos let go in the same instant: one Sync Write of Torque Enable 0, then zero
    /// goals (RAM, writable with torque off: a later torque-on starts from nothing), then each
    /// servo's write again for its status. Zeroing the goals first would, in velocity mode,
    /// brake the wheel released second for a bus round trip and turn the robot.
    fn torque_off(&mut self) {
        if let Ok(n) = protocol::sync_write(
            &mut self.tx,
            table::TORQUE_ENABLE.addr,
            &self.ids,
            &[[0u8]; 2],
        ) {
            let deadline = monotonic_ns() + self.timeout_ns();
            if let Some(port) = self.port.as_ref() {
                let _ = port.write_all(&self.tx[..n], deadline);
            }
        }
        self.zero_goals();
        let _ = self.send_goals();
        for s in 0..2 {
            let _ = self.write_reg(s, table::TORQUE_ENABLE, 0);
        }
        self.enabled = false;
    }

    /// Mode, Return Delay Time, limits and a freshly armed Bus Watchdog for servo `s` (torque
    /// must be off: the mode is EEPROM).
    fn configure(&mut self, s: usize) -> Result<(), BackendError> {
        let want_mode = self.law.operating_mode();
        self.write_reg(s, table::TORQUE_ENABLE, 0)?;
        let m = self.read_reg(s, table::OPERATING_MODE)? as u8;
        if m != want_mode {
            self.write_reg(s, table::OPERATING_MODE, want_mode as u32)?;
            self.report
                .notes
                .push(format!("{}: Operating Mode {m} -> {want_mode}", DEVICES[s]));
        }
        let rdt = self.read_reg(s, table::RETURN_DELAY_TIME)?;
        if rdt != 0 {
            if self.cfg.zero_return_delay {
                self.write_reg(s, table::RETURN_DELAY_TIME, 0)?;
                self.report.notes.push(format!(
                    "{}: Return Delay Time {} us -> 0",
                    DEVICES[s],
                    rdt * 2
                ));
            } else {
                self.report.notes.push(format!(
                    "{}: Return Delay Time is {} us",
                    DEVICES[s],
                    rdt * 2
                ));
            }
        }
        self.current_limit[s] = self.read_reg(s, table::CURRENT_LIMIT)? as u16;
        self.velocity_limit[s] = self.read_reg(s, table::VELOCITY_LIMIT)?;
        // 0 clears a tripped watchdog; then arm it.
        self.write_reg(s, table::BUS_WATCHDOG, 0)?;
        self.watchdog_units = 0;
        if self.cfg.bus_watchdog_ms > 0 {
            let units = (self.cfg.bus_watchdog_ms / table::WATCHDOG_UNIT_MS).clamp(1, 127);
            self.write_reg(s, table::BUS_WATCHDOG, units)?;
            self.watchdog_units = units;
        }
        Ok(())
    }

    /// Torque Enable = 1 on both servos (goals zero first); a servo that refuses it has a
    /// hardware error, named in the returned fault, and both are left without torque.
    fn torque_on(&mut self) -> Result<(), BackendError> {
        self.zero_goals();
        self.send_goals()?;
        for s in 0..2 {
            if self.write_reg(s, table::TORQUE_ENABLE, 1)? != 0 {
                let bits = self.read_reg(s, table::HARDWARE_ERROR_STATUS)? as u8;
                self.torque_off();
                return Err(BackendError::Fault {
                    axis: fault_axis(s, bits),
                    code: bits as u32,
                    cause: FaultCause::ServoHardwareError,
                });
            }
        }
        self.enabled = true;
        Ok(())
    }

    /// Reboots servo `s` (clears its latched hardware error; RAM back to defaults, Present
    /// Position within one turn) and waits until it answers again (at most [`REBOOT_WAIT_NS`]).
    fn reboot(&mut self, s: usize) -> Result<(), BackendError> {
        let n = protocol::reboot(&mut self.tx, self.ids[s])
            .map_err(|_| BackendError::Communication { device: DEVICES[s] })?;
        // Its status comes before it restarts; a lost one is no reason to stop waiting.
        let _ = self.request(n, self.ids[s], &mut []);
        let until = monotonic_ns() + REBOOT_WAIT_NS;
        while monotonic_ns() < until {
            sleep_until_ns(monotonic_ns() + 10_000_000);
            if self.ping(s).is_ok() {
                self.report.notes.push(format!(
                    "{}: rebooted to clear its hardware error",
                    DEVICES[s]
                ));
                return Ok(());
            }
        }
        Err(BackendError::Communication { device: DEVICES[s] })
    }

    /// Start-up on the bus: ping, identify, note whether each Bus Watchdog was still armed (a
    /// power cycle clears it), configure, torque on. With `torque_off` (a fault was latched
    /// before this start) nothing is configured that would clear what the servos latched, and
    /// torque stays off; a hardware error found on the way leaves torque off too
    /// ([`PlantBackend::fault`]).
    fn bring_up(&mut self, torque_off: bool) -> Result<(), BackendError> {
        for s in 0..2 {
            self.ping(s)?;
        }
        for s in 0..2 {
            let model = self.read_reg(s, table::MODEL_NUMBER)? as u16;
            let fw = self.read_reg(s, table::FIRMWARE_VERSION)? as u8;
            self.report.model[s] = model;
            self.report.firmware[s] = fw;
            self.armed_since_power_up[s] = self.read_reg(s, table::BUS_WATCHDOG)? != 0;
            let code = self.read_reg(s, table::BAUD_RATE)? as u8;
            if table::baud_of_code(code) != Some(self.cfg.baud) {
                self.report.notes.push(format!(
                    "{}: Baud Rate register says {:?}, port runs at {}",
                    DEVICES[s],
                    table::baud_of_code(code),
                    self.cfg.baud
                ));
            }
            let hw = self.read_reg(s, table::HARDWARE_ERROR_STATUS)? as u8;
            if hw != 0 {
                self.report.notes.push(format!(
                    "{}: hardware error {} (Hardware Error Status {hw:#04x}): torque stays off \
                     until an operator's reset",
                    DEVICES[s],
                    table::hw_error_name(hw)
                ));
                self.start_fault = Some(FaultCause::ServoHardwareError);
            }
            if torque_off {
                self.write_reg(s, table::TORQUE_ENABLE, 0)?;
                self.current_limit[s] = self.read_reg(s, table::CURRENT_LIMIT)? as u16;
                self.velocity_limit[s] = self.read_reg(s, table::VELOCITY_LIMIT)?;
            } else {
                self.configure(s)?;
            }
        }
        if torque_off || self.start_fault.is_some() {
            self.torque_off();
            return Ok(());
        }
        match self.torque_on() {
            Err(BackendError::Fault { cause, .. }) => {
                self.start_fault = Some(cause);
                Ok(())
            }
            other => other,
        }
    }
}

/// Longest wait for a rebooted servo to answer again.
const REBOOT_WAIT_NS: u64 = 1_000_000_000;

impl PlantBackend for DynamixelBackend {
    fn name(&self) -> &'static str {
        "dynamixel"
    }

    fn info(&self) -> BackendInfo {
        BackendInfo {
            timing: CommandTiming::OnArrival,
            simulated: false,
            supports_lockstep: false,
            inputs: self.inputs(),
            geometry: self.geometry(),
        }
    }

    fn start(&mut self, ctx: &StartContext) -> Result<Sample, BackendError> {
        self.started = false;
        self.report = StartReport::default();
        if let Some(w) = latency_timer_warning(&self.cfg.port) {
            self.report.notes.push(w);
        }
        if self.port.is_none() {
            let port = SerialPort::open(&self.cfg.port, self.cfg.baud).map_err(|_| {
                BackendError::Communication {
                    device: "serial port",
                }
            })?;
            self.port = Some(port);
        }
        self.periods_since_check = 0;
        self.checks_answered = 0;
        self.start_fault = None;
        self.pose_unknown = false;
        self.fuse_ready = false;
        self.bring_up(ctx.torque_off)?;
        self.realtime = ctx.realtime;
        self.period_ns = ctx.period.ns;
        self.stats = BusStats::default();
        self.consecutive_missed = 0;
        self.last_answered_ns = monotonic_ns();
        // First reading: positions become the odometry's origin.
        self.cycle()?;
        if self.validity != Validity::ALL {
            self.cycle()?;
        }
        if self.validity != Validity::ALL {
            return Err(BackendError::Communication { device: "bus" });
        }
        self.wheel_angles = [0.0; 2];
        // Start pose: the external one when fresh, else the saved odometry carried on, else the
        // configured one.
        let resumed = self.start_pose();
        if resumed != Resumed::NoAnchor {
            self.report.notes.push(format!("odometry: {resumed}"));
        }
        self.pose_unknown = resumed.refused();
        self.pose_known = matches!(resumed, Resumed::Resumed { .. });
        self.fix_generation = 0;
        self.applied_fix_ns = None;
        self.fuse_ready = true;
        self.fuse_external(monotonic_ns());
        if let Some(cell) = &self.anchor_out {
            cell.set_resumed(resumed);
        }
        self.publish_anchor();
        self.start_ns = monotonic_ns();
        self.periods = 0;
        self.t_s = 0.0;
        self.started = true;
        self.sample()
    }

    fn apply(&mut self, input: &PlantInput) -> Result<(), BackendError> {
        if !self.started {
            return Err(BackendError::NotStarted);
        }
        if !self.inputs().accepts(input) {
            return Err(BackendError::InputMismatch {
                backend: "dynamixel",
                got: input_kind_name(input),
            });
        }
        if !input.is_finite() {
            return Err(BackendError::NonFiniteInput);
        }
        self.goal_steps = self.goal_steps_of(input);
        self.round_goals();
        self.rounded_since_cycle = true;
        self.send_goals()?;
        // The goal is out and the period's reading too: the bus is idle until the next tick.
        if self.enabled && self.periods_since_check >= CHECK_EVERY_PERIODS {
            self.check_tables()?;
        }
        Ok(())
    }

    fn advance(&mut self, period: Period) -> Result<(), BackendError> {
        self.count_period(period)?;
        self.cycle()?;
        self.periods_since_check += 1;
        // No command came to make the check after: make it here, after the reading.
        if self.enabled && self.periods_since_check >= 2 * CHECK_EVERY_PERIODS {
            self.check_tables()?;
        }
        Ok(())
    }

    /// A period of a stall: counted, not measured. One bus transaction per skipped period
    /// would take longer than the periods it catches up on and never let the loop recover; the
    /// last period of the catch-up measures the robot once (its `measured_ns` says when).
    fn advance_late(&mut self, period: Period) -> Result<(), BackendError> {
        self.count_period(period)
    }

    fn sample(&mut self) -> Result<Sample, BackendError> {
        if !self.started {
            return Err(BackendError::NotStarted);
        }
        Ok(Sample {
            t_s: self.t_s,
            measured_ns: Some(self.measured_ns),
            state: PlantState {
                x: self.pose[0],
                y: self.pose[1],
                theta: self.pose[2],
                v: self.v,
                omega: self.omega,
            },
            wheel_speeds: self.wheels,
            wheel_angles: self.wheel_angles,
            validity: Validity {
                // A refused resume: odometry of a pose nobody knows is no measurement.
                pose: self.validity.pose && !self.pose_unknown,
                ..self.validity
            },
            pose_external: self.pose_external && self.validity.pose,
            bus_round_trip_ns: self.round_trip_this_period,
        })
    }

    /// Torque off at once; the Bus Watchdog stays armed (the next bridge reads it to tell a
    /// restart from a power cycle).
    fn shutdown(&mut self) {
        if self.port.is_none() {
            return;
        }
        self.torque_off();
        self.started = false;
        self.port = None;
    }

    fn fault(&self) -> Option<FaultCause> {
        self.start_fault
            .or(self.pose_unknown.then_some(FaultCause::OdometryRefused))
    }

    fn disable(&mut self) {
        if self.port.is_some() {
            self.torque_off();
        }
    }

    fn enable(&mut self) -> Result<(), BackendError> {
        if !self.started {
            return Err(BackendError::NotStarted);
        }
        let mut rebooted = false;
        for s in 0..2 {
            if self.read_reg(s, table::HARDWARE_ERROR_STATUS)? != 0 {
                self.reboot(s)?;
                rebooted = true;
            }
        }
        for s in 0..2 {
            self.configure(s)?;
        }
        if rebooted {
            // A reboot restarted Present Position within a turn: the odometry goes on from the
            // positions as they are now (the robot stood still without torque, or coasted a
            // little that nobody measured).
            for s in 0..2 {
                self.last_pos[s] = self.read_reg(s, table::PRESENT_POSITION)? as i32;
            }
        }
        self.torque_on()?;
        self.start_fault = None;
        self.last_answered_ns = monotonic_ns();
        Ok(())
    }
}

impl Drop for DynamixelBackend {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The wheel names used in faults, by servo index (0 right, 1 left).
pub fn side_name(s: usize) -> &'static str {
    SIDES[s.min(1)]
}
