//! Service settings: how the daemons of one robot run, as opposed to *what* they run.
//!
//! A scenario file says which law, robot and rate; the service file (`config/service.toml`)
//! says which instance name, which cores, which real-time settings, how stale a state may be
//! and how long the plant waits for a command. The same scenario then runs on a developer
//! laptop and on the robot computer with only the service file changed. Every key has a
//! default, so an empty file (or none) is valid.

use rtdrive_ipc::IpcConfig;
use rtdrive_rt::RtSettings;
use serde::{Deserialize, Serialize};

/// How the plant's time advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Clock {
    /// Wall clock: one period per period of `CLOCK_MONOTONIC` (service, benchmarks).
    #[default]
    Realtime,
    /// Simulated time: the plant advances one period when the command answering its last
    /// sample arrives, as fast as the machine allows; deterministic.
    Lockstep,
}

impl Clock {
    pub fn as_str(self) -> &'static str {
        match self {
            Clock::Realtime => "realtime",
            Clock::Lockstep => "lockstep",
        }
    }
}

/// `[controller]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerSettings {
    /// Real-time settings of the control thread (`[controller.rt]`); its `cpu` is the core.
    pub rt: RtSettings,
    /// Exit with code 3 when a real-time step cannot be applied, instead of warning.
    pub require_realtime: bool,
    /// What releases the realtime cycle: `on_state` (the state's arrival) or `offset` (a timer
    /// `release_offset_us` after each plant tick).
    pub release: ReleaseMode,
    /// Release offset after the plant's tick, µs (default: a quarter period); `offset` mode only.
    pub release_offset_us: Option<f64>,
    /// A state older than this at release is stale, µs (default: two periods).
    pub max_state_age_us: Option<f64>,
    /// A cycle ending later than this after its planned release is a miss, µs (default: one period).
    pub deadline_us: Option<f64>,
    /// `on_state` mode: after each expected plant tick, look for the state without blocking
    /// for this long before blocking on the state event, µs; 0: block only (default:
    /// `min(100, period / 4)`). `docs/runtime.md`, "Poll windows".
    pub state_poll_us: Option<f64>,
    /// `on_state` mode: start that poll this long before the expected tick, µs (default:
    /// `min(40, period / 10)`).
    pub state_poll_lead_us: Option<f64>,
    /// `ControllerStatus` publishing rate, Hz.
    pub status_hz: f64,
    /// Capacity of the RT → non-RT record rings, records.
    pub handoff_capacity: usize,
    /// When the plant restarts (a new incarnation), keep the law's adapted parameter
    /// estimates (they describe the robot, not the run); `false`: start again from the
    /// scenario's `[estimate]`.
    pub keep_estimates_on_plant_restart: bool,
    /// The operating state a controller starts in when the instance's runtime directory keeps
    /// no operator's word (the first start after a boot): `held` (the default: no motion
    /// until `rtdrive resume`) or `active` (warned at every start). `docs/runtime.md`,
    /// "Operating states".
    pub start: StartState,
    /// After a restart nobody asked for (a crash, a watchdog kill) and after a plant restart,
    /// resume the operator's last word instead of holding: the choice for a robot that must
    /// recover unattended. Latched faults still need `rtdrive reset`.
    pub resume_after_restart: bool,
    /// A stop ends (`stopping` → `held`) once both wheels turn slower than this, rad/s.
    pub rest_wheel_speed: f64,
    /// Targets (goals, references) taken from one setpoint publisher at most this often, Hz: a
    /// faster publisher's newest target waits for its turn (the newest wins) and the flood is
    /// counted and logged once a second. Operator commands (stop, resume, reset) are exempt.
    pub setpoint_rate_hz: f64,
}

/// `[controller] start`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StartState {
    /// No motion until an operator's `rtdrive resume`.
    #[default]
    Held,
    /// The law drives from the first state.
    Active,
}

impl StartState {
    pub fn as_str(self) -> &'static str {
        match self {
            StartState::Held => "held",
            StartState::Active => "active",
        }
    }
}

impl Default for ControllerSettings {
    fn default() -> Self {
        ControllerSettings {
            rt: RtSettings {
                cpu: Some(1),
                ..RtSettings::default()
            },
            require_realtime: false,
            release: ReleaseMode::default(),
            release_offset_us: None,
            max_state_age_us: None,
            deadline_us: None,
            state_poll_us: None,
            state_poll_lead_us: None,
            status_hz: 5.0,
            handoff_capacity: 16384,
            keep_estimates_on_plant_restart: true,
            start: StartState::Held,
            resume_after_restart: false,
            rest_wheel_speed: rtdrive_loop::controller::DEFAULT_REST_WHEEL_SPEED,
            setpoint_rate_hz: 100.0,
        }
    }
}

/// Which plant backend runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BackendKind {
    /// The dynamic unicycle of the control core.
    #[default]
    Simulator,
    /// Two DYNAMIXEL X-series wheel servos over Protocol 2.0 (`[plant.dynamixel]`).
    Dynamixel,
}

impl BackendKind {
    pub fn as_str(self) -> &'static str {
        match self {
            BackendKind::Simulator => "simulator",
            BackendKind::Dynamixel => "dynamixel",
        }
    }
}

/// The operating mode of the servos (`[plant.dynamixel] mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DynamixelMode {
    /// Current Control Mode: takes wheel torques and force/moment (dynamic laws).
    Current,
    /// Velocity Control Mode: takes wheel speeds (kinematic laws).
    Velocity,
}

/// Baud rates of the X-series Baud Rate register (57 600 … 4 500 000 are allowed here).
pub const DYNAMIXEL_BAUDS: [u32; 7] = [
    57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000,
];

/// `[plant.dynamixel]`: the bridge to two X-series wheel servos. Defaults are an XM430-W350
/// pair (IDs 1 right, 2 left mirrored) at 1 Mbps; the plant daemon turns this into
/// `rtdrive_dynamixel::DynamixelConfig`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DynamixelSettings {
    /// Serial device (`/dev/ttyUSB0`, `/dev/serial/by-id/…`, or the emulator's pty).
    pub port: String,
    /// Baud rate, one of [`DYNAMIXEL_BAUDS`].
    pub baud: u32,
    /// IDs of the right and left wheel's servo.
    pub right_id: u8,
    pub left_id: u8,
    /// +1 when servo-positive drives the wheel forward, −1 when mounted mirrored.
    pub right_sign: f64,
    pub left_sign: f64,
    /// Operating mode; default: the one the scenario's law needs.
    pub mode: Option<DynamixelMode>,
    /// Register units: current (mA), torque constant (N·m/A), velocity (rpm), ticks/rev.
    pub current_unit_ma: f64,
    pub torque_constant: f64,
    pub velocity_unit_rpm: f64,
    pub ticks_per_rev: f64,
    /// Gear-side limits: wheel torque (N·m) and wheel speed (rad/s).
    pub max_torque: f64,
    pub max_speed: f64,
    /// Longest wait for a reply, µs.
    pub reply_timeout_us: u32,
    /// Bus Watchdog, ms (20 … 2540). 0 leaves it off, which is refused unless
    /// `allow_no_bus_watchdog = true`: it is the one stop that does not depend on the host.
    pub bus_watchdog_ms: u32,
    /// Accept `bus_watchdog_ms = 0` (warned at every start).
    pub allow_no_bus_watchdog: bool,
    /// Consecutive missed readings that count as a lost bus.
    pub max_missed_periods: u32,
    /// Fast Sync Read (firmware ≥ 45) instead of Sync Read.
    pub fast_sync_read: bool,
    /// Set Return Delay Time to 0 at start.
    pub zero_return_delay: bool,
    /// Nominal wheel radius / axle length, m; default the scenario's `[estimate]`, else `[robot]`.
    pub wheel_radius: Option<f64>,
    pub axle_length: Option<f64>,
    /// Start pose `[x, y, theta]` of the odometry when no fresh external pose is there.
    pub start_pose: [f64; 3],
    /// An external pose (`rtdrive/<instance>/pose`) older than this is not used, ms; 0: never.
    pub pose_max_age_ms: f64,
    /// The one pose source: the iceoryx2 node name its publisher's node has (≤ 128 bytes);
    /// every other publisher's poses are counted and dropped. "": none (only the operator's
    /// `rtdrive reset --pose`).
    pub pose_source: String,
    /// The source's poses taken at most this often, Hz (the newest wins).
    pub pose_max_rate_hz: f64,
    /// A pose stamped further than this in the future is refused, ms.
    pub pose_future_ms: f64,
    /// A pose further than this from the odometry is refused, m, until `pose_relocalize_fixes`
    /// of them agree with each other (a re-localisation).
    pub pose_max_jump_m: f64,
    /// The same for the heading, rad.
    pub pose_max_jump_rad: f64,
    /// Refused poses in a row that agree with each other to re-localise.
    pub pose_relocalize_fixes: u32,
    /// Where the bridge keeps its odometry across restarts (pose and servo positions, saved
    /// every 200 ms and at exit); relative to `--out`, else the working directory; "": off.
    pub odometry_file: String,
    /// Largest wheel travel since the saved odometry that a restart believes, m: at most one
    /// wheel turn (2πR); default half a turn (πR).
    pub resume_max_travel_m: Option<f64>,
}

impl Default for DynamixelSettings {
    fn default() -> Self {
        DynamixelSettings {
            port: "/dev/ttyUSB0".into(),
            baud: 1_000_000,
            right_id: 1,
            left_id: 2,
            right_sign: 1.0,
            left_sign: -1.0,
            mode: None,
            current_unit_ma: 2.69,
            torque_constant: 1.78,
            velocity_unit_rpm: 0.229,
            ticks_per_rev: 4096.0,
            max_torque: 4.1,
            max_speed: 4.8,
            reply_timeout_us: 3_000,
            bus_watchdog_ms: 100,
            allow_no_bus_watchdog: false,
            max_missed_periods: 20,
            fast_sync_read: true,
            zero_return_delay: true,
            wheel_radius: None,
            axle_length: None,
            start_pose: [0.0; 3],
            pose_max_age_ms: 50.0,
            pose_source: String::new(),
            pose_max_rate_hz: 400.0,
            pose_future_ms: 2.0,
            pose_max_jump_m: 0.25,
            pose_max_jump_rad: 0.5,
            pose_relocalize_fixes: 5,
            odometry_file: String::new(),
            resume_max_travel_m: None,
        }
    }
}

impl DynamixelSettings {
    /// Checks every range (keys relative to `plant.dynamixel`).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let key = |k: &str| format!("plant.dynamixel.{k}");
        if self.port.trim().is_empty() {
            return Err((key("port"), "must name a serial device".into()));
        }
        if !DYNAMIXEL_BAUDS.contains(&self.baud) {
            return Err((
                key("baud"),
                format!(
                    "must be one of {DYNAMIXEL_BAUDS:?} (57 600 … 4 500 000), got {}",
                    self.baud
                ),
            ));
        }
        for (k, id) in [("right_id", self.right_id), ("left_id", self.left_id)] {
            if id > 252 {
                return Err((key(k), format!("must be in [0, 252], got {id}")));
            }
        }
        if self.right_id == self.left_id {
            return Err((
                key("left_id"),
                format!("must differ from right_id, both are {}", self.left_id),
            ));
        }
        for (k, s) in [
            ("right_sign", self.right_sign),
            ("left_sign", self.left_sign),
        ] {
            if s != 1.0 && s != -1.0 {
                return Err((key(k), format!("must be 1 or -1, got {s}")));
            }
        }
        let positive = [
            ("current_unit_ma", self.current_unit_ma, 1000.0),
            ("torque_constant", self.torque_constant, 100.0),
            ("velocity_unit_rpm", self.velocity_unit_rpm, 100.0),
            ("ticks_per_rev", self.ticks_per_rev, 1e7),
            ("max_torque", self.max_torque, 1000.0),
            ("max_speed", self.max_speed, 1000.0),
        ];
        for (k, v, hi) in positive {
            if !(v.is_finite() && v > 0.0 && v <= hi) {
                return Err((key(k), format!("must be in (0, {hi}], got {v}")));
            }
        }
        for (k, v) in [
            ("wheel_radius", self.wheel_radius),
            ("axle_length", self.axle_length),
        ] {
            if let Some(v) = v {
                if !(v.is_finite() && v > 0.0) {
                    return Err((key(k), format!("must be in (0, inf) m, got {v}")));
                }
            }
        }
        if !(100..=1_000_000).contains(&self.reply_timeout_us) {
            return Err((
                key("reply_timeout_us"),
                format!("must be in [100, 1000000], got {}", self.reply_timeout_us),
            ));
        }
        if self.bus_watchdog_ms == 0 && !self.allow_no_bus_watchdog {
            return Err((
                key("bus_watchdog_ms"),
                "must be in [20, 2540]: 0 turns the servos' Bus Watchdog off, the one stop that \
                 does not depend on this computer (set plant.dynamixel.allow_no_bus_watchdog = \
                 true to accept that), got 0"
                    .into(),
            ));
        }
        if self.bus_watchdog_ms != 0 && !(20..=2540).contains(&self.bus_watchdog_ms) {
            return Err((
                key("bus_watchdog_ms"),
                format!(
                    "must be in [20, 2540] (0: off, with allow_no_bus_watchdog = true), got {}",
                    self.bus_watchdog_ms
                ),
            ));
        }
        if !(1..=10_000).contains(&self.max_missed_periods) {
            return Err((
                key("max_missed_periods"),
                format!("must be in [1, 10000], got {}", self.max_missed_periods),
            ));
        }
        if !self.start_pose.iter().all(|v| v.is_finite()) {
            return Err((
                key("start_pose"),
                format!("must be finite, got {:?}", self.start_pose),
            ));
        }
        if !(self.pose_max_age_ms.is_finite()
            && self.pose_max_age_ms >= 0.0
            && self.pose_max_age_ms <= 10_000.0)
        {
            return Err((
                key("pose_max_age_ms"),
                format!("must be in [0, 10000] ms, got {}", self.pose_max_age_ms),
            ));
        }
        if self.pose_source.len() > 128 || self.pose_source.chars().any(char::is_control) {
            return Err((
                key("pose_source"),
                format!(
                    "must be an iceoryx2 node name of at most 128 bytes without control \
                     characters (\"\": no pose source), got {:?}",
                    self.pose_source
                ),
            ));
        }
        let ranges = [
            (
                "pose_max_rate_hz",
                self.pose_max_rate_hz,
                1.0,
                1000.0,
                "[1, 1000] Hz",
                true,
            ),
            (
                "pose_future_ms",
                self.pose_future_ms,
                0.0,
                1000.0,
                "[0, 1000] ms",
                true,
            ),
            (
                "pose_max_jump_m",
                self.pose_max_jump_m,
                0.0,
                1000.0,
                "(0, 1000] m",
                false,
            ),
            (
                "pose_max_jump_rad",
                self.pose_max_jump_rad,
                0.0,
                std::f64::consts::PI,
                "(0, 3.14159] rad",
                false,
            ),
        ];
        for (k, v, lo, hi, range, closed_below) in ranges {
            let above_lo = if closed_below { v >= lo } else { v > lo };
            if !(v.is_finite() && above_lo && v <= hi) {
                return Err((key(k), format!("must be in {range}, got {v}")));
            }
        }
        if !(2..=1000).contains(&self.pose_relocalize_fixes) {
            return Err((
                key("pose_relocalize_fixes"),
                format!("must be in [2, 1000], got {}", self.pose_relocalize_fixes),
            ));
        }
        if let Some(t) = self.resume_max_travel_m {
            if !(t.is_finite() && t > 0.0) {
                return Err((
                    key("resume_max_travel_m"),
                    format!("must be in (0, one wheel turn] m, got {t}"),
                ));
            }
        }
        Ok(())
    }

    /// The resume bound for wheel radius `r`: `resume_max_travel_m`, or half a turn; a bound
    /// beyond one turn is refused (a power cycle puts Present Position within a turn of
    /// anything, so more travel than that cannot be told from one).
    pub fn resume_travel_for_radius(&self, r: f64) -> Result<f64, (String, String)> {
        let turn = std::f64::consts::TAU * r;
        match self.resume_max_travel_m {
            None => Ok(turn / 2.0),
            Some(t) if t <= turn => Ok(t),
            Some(t) => Err((
                "plant.dynamixel.resume_max_travel_m".into(),
                format!("must be in (0, {turn:.4}] m (one turn of the {r} m wheel), got {t}"),
            )),
        }
    }
}

/// `[plant]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantSettings {
    /// Real-time settings of the plant thread (`[plant.rt]`); its `cpu` is the core.
    pub rt: RtSettings,
    pub require_realtime: bool,
    pub clock: Clock,
    pub backend: BackendKind,
    /// Periods without a fresh command before the plant applies zero torque.
    pub watchdog_periods: u32,
    /// In lockstep, how long the plant waits for a command before its watchdog fires, ms.
    pub lockstep_timeout_ms: u64,
    /// `PlantStatus` publishing rate, Hz.
    pub status_hz: f64,
    /// `telemetry/odometry` publishing rate, Hz (the newest state's odometry at most this often).
    pub odometry_hz: f64,
    /// Realtime clock: after publishing a state, look for the command answering it without
    /// blocking for this long before blocking on the command event, µs; 0: block only
    /// (default: `min(50, period / 4)`). `docs/runtime.md`, "Poll windows".
    pub command_poll_us: Option<f64>,
    /// `[plant.dynamixel]`, used when `backend = "dynamixel"`.
    pub dynamixel: Option<DynamixelSettings>,
}

impl Default for PlantSettings {
    fn default() -> Self {
        PlantSettings {
            rt: RtSettings {
                cpu: Some(0),
                ..RtSettings::default()
            },
            require_realtime: false,
            clock: Clock::Realtime,
            backend: BackendKind::Simulator,
            watchdog_periods: 3,
            lockstep_timeout_ms: 2000,
            status_hz: 5.0,
            odometry_hz: 50.0,
            command_poll_us: None,
            dynamixel: None,
        }
    }
}

/// A whole service file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ServiceConfig {
    pub ipc: IpcConfig,
    pub controller: ControllerSettings,
    pub plant: PlantSettings,
    pub record: RecordSettings,
    pub stop: StopSettings,
}

/// `[stop]`: the plant's controlled stop (docs/runtime.md, "Controlled stops"). Its profile's
/// limits are the scenario's `[motion]`; these say how it holds and when torque may go.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StopSettings {
    /// Bandwidth of the stop's position feedback, Hz.
    pub bandwidth_hz: f64,
    /// Torque off after this long at rest while the service runs, s (it comes back on, holding,
    /// if the robot starts to roll, and before any motion); `None` (the default): never while
    /// it runs. At the end of a run (and of `rtdrive run`) torque goes off once at rest.
    pub torque_off_after_s: Option<f64>,
    /// The end of a run waits this long at most for the robot to come to rest before its
    /// torque goes off regardless, s (keep it below the units' `TimeoutStopSec=`).
    pub settle_max_s: f64,
}

impl Default for StopSettings {
    fn default() -> Self {
        StopSettings {
            bandwidth_hz: rtdrive_loop::stop::DEFAULT_STOP_BANDWIDTH_HZ,
            torque_off_after_s: None,
            settle_max_s: 5.0,
        }
    }
}

impl StopSettings {
    /// Checks every range (keys relative to the file).
    pub fn validate(&self) -> Result<(), (String, String)> {
        if !(self.bandwidth_hz.is_finite() && self.bandwidth_hz > 0.0 && self.bandwidth_hz <= 50.0)
        {
            return Err((
                "stop.bandwidth_hz".into(),
                format!("must be in (0, 50] Hz, got {}", self.bandwidth_hz),
            ));
        }
        if let Some(t) = self.torque_off_after_s {
            if !(t.is_finite() && (0.0..=86_400.0).contains(&t)) {
                return Err((
                    "stop.torque_off_after_s".into(),
                    format!("must be in [0, 86400] s (leave it out: never), got {t}"),
                ));
            }
        }
        if !(self.settle_max_s.is_finite() && self.settle_max_s > 0.0 && self.settle_max_s <= 60.0)
        {
            return Err((
                "stop.settle_max_s".into(),
                format!("must be in (0, 60] s, got {}", self.settle_max_s),
            ));
        }
        Ok(())
    }

    /// The plant core's stop for `setup`, with these settings and the rest speed
    /// `rest_wheel_speed`.
    pub fn config_for(
        &self,
        setup: &rtdrive_control::Setup,
        rest_wheel_speed: f64,
    ) -> rtdrive_loop::stop::StopConfig {
        let mut c = rtdrive_loop::stop::StopConfig::for_setup(setup, rest_wheel_speed);
        c.bandwidth_hz = self.bandwidth_hz;
        c.torque_off_after_s = self.torque_off_after_s;
        c.settle_max_s = self.settle_max_s;
        c
    }
}

/// `[record]`: where and how each daemon records its run as MCAP (`--record FILE` overrides
/// `path`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordSettings {
    /// Directory (relative: to the daemon's working directory, e.g. a systemd `StateDirectory`)
    /// or `.mcap` file to record into; `None`: no recording. In a directory each start records
    /// into `controller-<unix seconds>.mcap` / `plant-<unix seconds>.mcap`.
    pub path: Option<std::path::PathBuf>,
    /// Size cap of one file, bytes: a file reaching it is closed (complete, with summary) and
    /// recording goes on in `<name>-001.mcap`, … (0: no cap). Default 512 MiB.
    pub max_bytes: u64,
    /// Cap of all this daemon's recordings in the directory together, bytes: before each file
    /// is opened (at every start and rotation) the oldest are deleted until the rest plus one
    /// full file (`max_bytes`) fit (0: keep everything). Only the daemon's own files are
    /// touched (`controller-*.mcap` / `plant-*.mcap`, or `<name>-*.mcap` of a file path).
    /// Default 4 GiB: a service that records every start never fills the disk unless told to.
    pub max_total_bytes: u64,
    /// Decimation of the Foxglove pose and transform channels, Hz (the full-rate state is on
    /// `/rtdrive/controller/state` regardless).
    pub pose_hz: f64,
    /// Chunk compression of the recordings.
    pub compression: RecordCompression,
    /// Cap of the controller's per-period `run.csv` in `--out`, bytes (0: none): rows beyond
    /// it are counted, not written, so a service cannot fill its disk with it. The previous
    /// run's file is kept beside it as `run.previous.csv`, capped alike.
    pub csv_max_bytes: u64,
    /// `fsync` each recording at every time-based flush (once per second of log time), so
    /// that a power cut loses at most that second rather than what the page cache held; its
    /// cost is in BENCHMARKS.md ("Recording").
    pub sync_on_flush: bool,
}

/// `[record] compression`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RecordCompression {
    /// zstd level 1: the smallest files, what Foxglove and the MCAP tools default to.
    #[default]
    Zstd,
    /// LZ4: less CPU per message, larger files.
    Lz4,
    /// None: the least CPU, about twice zstd's size.
    None,
}

impl Default for RecordSettings {
    fn default() -> Self {
        RecordSettings {
            path: None,
            max_bytes: 512 << 20,
            max_total_bytes: 4 << 30,
            pose_hz: 50.0,
            compression: RecordCompression::Zstd,
            csv_max_bytes: 256 << 20,
            sync_on_flush: false,
        }
    }
}

pub use rtdrive_loop::timing::{LoopTiming, ReleaseMode};

/// What one offset-released cycle needs between its release and its publish, at least: a
/// timer wake-up and the publish (measured on the reference VM: wake-up p50 15–20 µs, the law
/// under 1 µs). A release offset that leaves less before the plant's listen window closes
/// cannot meet the on-time rule.
pub const CYCLE_BUDGET_NS: u64 = 20_000;

/// The largest `controller.release_offset_us`, `max_state_age_us` and `deadline_us`: 10 s.
pub const MAX_LOOP_TIME_US: f64 = 1e7;

impl ServiceConfig {
    /// Checks ranges that serde cannot (the caller adds the file name).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let c = &self.controller;
        // At most 10 s: a longer state age, offset or deadline means nothing for a control
        // loop, and 1e308 µs would overflow the loop's nanosecond deadlines.
        let positive = |v: Option<f64>, key: &str| match v {
            Some(x) if !(x.is_finite() && x > 0.0 && x <= MAX_LOOP_TIME_US) => Err((
                key.to_string(),
                format!("must be in (0, {MAX_LOOP_TIME_US}] µs, got {x}"),
            )),
            _ => Ok(()),
        };
        positive(c.release_offset_us, "controller.release_offset_us")?;
        positive(c.max_state_age_us, "controller.max_state_age_us")?;
        positive(c.deadline_us, "controller.deadline_us")?;
        if !(c.setpoint_rate_hz.is_finite()
            && c.setpoint_rate_hz > 0.0
            && c.setpoint_rate_hz <= 10_000.0)
        {
            return Err((
                "controller.setpoint_rate_hz".into(),
                format!("must be in (0, 10000], got {}", c.setpoint_rate_hz),
            ));
        }
        if !(c.status_hz.is_finite() && c.status_hz > 0.0 && c.status_hz <= 100.0) {
            return Err((
                "controller.status_hz".into(),
                format!("must be in (0, 100], got {}", c.status_hz),
            ));
        }
        if !(self.plant.status_hz.is_finite()
            && self.plant.status_hz > 0.0
            && self.plant.status_hz <= 100.0)
        {
            return Err((
                "plant.status_hz".into(),
                format!("must be in (0, 100], got {}", self.plant.status_hz),
            ));
        }
        if !(self.plant.odometry_hz.is_finite()
            && self.plant.odometry_hz > 0.0
            && self.plant.odometry_hz <= 1000.0)
        {
            return Err((
                "plant.odometry_hz".into(),
                format!("must be in (0, 1000], got {}", self.plant.odometry_hz),
            ));
        }
        if !(c.rest_wheel_speed.is_finite()
            && c.rest_wheel_speed > 0.0
            && c.rest_wheel_speed <= 10.0)
        {
            return Err((
                "controller.rest_wheel_speed".into(),
                format!("must be in (0, 10] rad/s, got {}", c.rest_wheel_speed),
            ));
        }
        self.stop.validate()?;
        if !(16..=1 << 22).contains(&c.handoff_capacity) {
            return Err((
                "controller.handoff_capacity".into(),
                format!("must be in [16, 4194304], got {}", c.handoff_capacity),
            ));
        }
        if !(1..=600_000).contains(&self.plant.lockstep_timeout_ms) {
            return Err((
                "plant.lockstep_timeout_ms".into(),
                format!(
                    "must be in [1, 600000] ms (0 would zero every period), got {}",
                    self.plant.lockstep_timeout_ms
                ),
            ));
        }
        if !(1..=1000).contains(&self.plant.watchdog_periods) {
            return Err((
                "plant.watchdog_periods".into(),
                format!("must be in [1, 1000], got {}", self.plant.watchdog_periods),
            ));
        }
        let r = &self.record;
        if !(r.pose_hz.is_finite() && r.pose_hz > 0.0 && r.pose_hz <= 10_000.0) {
            return Err((
                "record.pose_hz".into(),
                format!("must be in (0, 10000], got {}", r.pose_hz),
            ));
        }
        if r.max_bytes != 0 && r.max_bytes < 1 << 20 {
            return Err((
                "record.max_bytes".into(),
                format!(
                    "must be 0 (no cap) or at least 1048576, got {}",
                    r.max_bytes
                ),
            ));
        }
        if r.max_total_bytes != 0 && (r.max_bytes == 0 || r.max_total_bytes < 2 * r.max_bytes) {
            return Err((
                "record.max_total_bytes".into(),
                format!(
                    "must be 0 (keep everything) or at least twice record.max_bytes (which must \
                     then be set), got {} with max_bytes = {}",
                    r.max_total_bytes, r.max_bytes
                ),
            ));
        }
        match (self.plant.backend, &self.plant.dynamixel) {
            (BackendKind::Dynamixel, None) => {
                return Err((
                    "plant.dynamixel".into(),
                    "backend = \"dynamixel\" needs a [plant.dynamixel] table (at least `port`)"
                        .into(),
                ))
            }
            (_, Some(d)) => d.validate()?,
            _ => {}
        }
        self.ipc
            .validate()
            .map_err(|e| ("ipc".to_string(), e.to_string()))?;
        for (key, rt) in [("controller.rt", &c.rt), ("plant.rt", &self.plant.rt)] {
            rt.validate()
                .map_err(|e| (key.to_string(), e.to_string()))?;
        }
        Ok(())
    }

    /// The controller's timing at `rate_hz`.
    /// Checks the timing that needs the scenario's rate (the caller adds the file name): with
    /// `release = "offset"`, the release offset plus [`CYCLE_BUDGET_NS`] must end before the next
    /// tick minus the plant's listen guard (`docs/runtime.md`, the plant's on-time rule).
    pub fn validate_timing(&self, rate_hz: f64) -> Result<(), (String, String)> {
        let p = rtdrive_loop::timing::period_ns(rate_hz);
        // A poll window is a bounded share of the period, never a spin through it.
        let c = &self.controller;
        for (v, key, share, divisor) in [
            (c.state_poll_us, "controller.state_poll_us", "half", 2),
            (
                c.state_poll_lead_us,
                "controller.state_poll_lead_us",
                "a quarter",
                4,
            ),
            (
                self.plant.command_poll_us,
                "plant.command_poll_us",
                "half",
                2,
            ),
        ] {
            if let Some(x) = v {
                let max_us = (p / divisor) as f64 / 1e3;
                if !(x.is_finite() && (0.0..=max_us).contains(&x)) {
                    return Err((
                        key.into(),
                        format!(
                            "must be in [0, {max_us}] µs at {rate_hz} Hz (0 = block only; at \
                             most {share} of the period {} µs), got {x}",
                            p as f64 / 1e3
                        ),
                    ));
                }
            }
        }
        if self.controller.release != ReleaseMode::Offset {
            return Ok(());
        }
        let t = self.timing(rate_hz);
        let guard = rtdrive_loop::timing::RealtimeTiming::for_period(t.period_ns).guard_ns;
        let latest = t.period_ns.saturating_sub(guard + CYCLE_BUDGET_NS);
        if t.release_offset_ns > latest {
            return Err((
                "controller.release_offset_us".into(),
                format!(
                    "must be in (0, {}] µs at {rate_hz} Hz (period {} µs − listen guard {} µs − \
                     cycle budget {} µs), got {}: commands would miss the plant's tick",
                    latest as f64 / 1e3,
                    t.period_ns as f64 / 1e3,
                    guard as f64 / 1e3,
                    CYCLE_BUDGET_NS as f64 / 1e3,
                    t.release_offset_ns as f64 / 1e3
                ),
            ));
        }
        Ok(())
    }

    pub fn timing(&self, rate_hz: f64) -> LoopTiming {
        let c = &self.controller;
        let t = LoopTiming::at_rate(
            rate_hz,
            us_to_ns(c.release_offset_us),
            us_to_ns(c.max_state_age_us),
            us_to_ns(c.deadline_us),
        );
        let (lead, window) = rtdrive_loop::timing::default_state_poll(t.period_ns);
        t.with_state_poll(
            us_to_ns(c.state_poll_lead_us).unwrap_or(lead),
            us_to_ns(c.state_poll_us).unwrap_or(window),
        )
    }

    /// The plant's realtime listen timing at `rate_hz`: the default guard and `[plant]
    /// command_poll_us`.
    pub fn plant_timing(&self, rate_hz: f64) -> rtdrive_loop::timing::RealtimeTiming {
        let p = rtdrive_loop::timing::period_ns(rate_hz);
        let window = us_to_ns(self.plant.command_poll_us)
            .unwrap_or_else(|| rtdrive_loop::timing::default_command_poll(p));
        rtdrive_loop::timing::RealtimeTiming::for_period(p).with_command_poll(window)
    }
}

/// A service file's µs value in ns, rounded (`None` stays `None`: the default applies).
fn us_to_ns(us: Option<f64>) -> Option<u64> {
    us.map(|x| (x * 1e3).round() as u64)
}
