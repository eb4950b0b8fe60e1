//! `rtdrive status`, `rtdrive goal`, `rtdrive stop`: acting on an instance that is already
//! running, whoever started it (`rtdrive run` in another terminal, or the daemons started on
//! their own by a service manager).
//!
//! An instance is found by name only: the daemons' iceoryx2 nodes are named
//! `rtdrive-<role>-<instance>` and iceoryx2 can list them and tell whether their processes are
//! alive (`rtdrive_ipc::discovery`), so there is no pid file to go stale. The client must use the
//! same `root_path` and `prefix` as the daemons (the same service file, or the same
//! `--service-set ipc.…`).
//!
//! `goal`, `stop`, `resume` and `reset` publish a `Setpoint`; the controller polls the setpoint
//! service every cycle and applies it between two steps. After publishing, the client waits for
//! the controller's next status, which proves the controller has cycled (and so read the
//! setpoint) since, and for the operating state the command asks for (`docs/runtime.md`,
//! "Operating states"): a goal only changes the target, and only `resume` lets the robot move.
//!
//! `goal X Y THETA` moves the goal of a regulation law. A tracking law has no goal but a
//! reference; for it `goal X Y THETA` sends a reference that stands still at that pose (v = ω = 0),
//! and `goal --reference X0 Y0 THETA0 V OMEGA` sends any reference, whose t = 0 is the plant's
//! current time. Which family runs is told by the controller's reported law.

use crate::live::{self, Monitor, StatusLine};
use crate::report::num;
use crate::BadConfig;
use anyhow::{anyhow, bail, Result};
use clap::Args;
use rtdrive_ipc::{
    ControlMode, ControllerStatus, FaultCause, IpcConfig, Liveness, Odometry, OperatingState,
    PlantStatus, Role, Setpoint, SetpointKind, StateSample,
};
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How long to wait for a status of a live controller (it publishes several a second).
const STATUS_TIMEOUT: Duration = Duration::from_secs(3);
/// How long `stop` waits for the daemons to end after SIGTERM.
const STOP_TIMEOUT: Duration = Duration::from_secs(10);

/// Which instance, and where its services live.
#[derive(Debug, Clone, Args)]
pub struct Attach {
    /// Instance name; default: the service file's `[ipc] instance` (built in: `default`).
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// Service file of the instance (only its `[ipc]` table is used: root path and prefix).
    #[arg(long, value_name = "FILE")]
    pub service: Option<PathBuf>,
    /// Override a service key, e.g. `--service-set ipc.root_path=/tmp/rtdrive-x/` (repeatable).
    #[arg(long = "service-set", value_name = "KEY=VALUE")]
    pub service_overrides: Vec<String>,
}

/// Show the status of a running instance.
///
/// Prints the controller's latest `ControllerStatus` (simulated time, error, loop rate, misses,
/// stale samples, wake-up latency, and the estimates with their units, each marked physical or
/// not as an `[estimate]` value of the scenario), the plant's `PlantStatus` when there is one, and
/// the robot's odometry (pose, twist, wheel speeds and positions, with their stamp).
/// Fails (exit 1) if the instance has no running controller.
#[derive(Debug, Args)]
#[command(after_long_help = crate::EXIT_CODES_HELP)]
pub struct StatusArgs {
    #[command(flatten)]
    pub attach: Attach,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Keep showing the status (one line, redrawn) until Ctrl-C or the instance ends.
    #[arg(long, conflicts_with = "json")]
    pub watch: bool,
}

/// Send a new goal (or reference) to a running instance.
///
/// Regulation laws: drive to (X, Y, THETA). Tracking laws: track a reference standing still at
/// (X, Y, THETA), or with `--reference` any reference (x0, y0, theta0, v, omega) starting now.
#[derive(Debug, Args)]
#[command(after_long_help = crate::EXIT_CODES_HELP)]
pub struct GoalArgs {
    #[command(flatten)]
    pub attach: Attach,
    /// The goal pose: X Y THETA (length unit of the scenario, rad).
    #[arg(
        num_args = 3,
        value_names = ["X", "Y", "THETA"],
        allow_negative_numbers = true,
        required_unless_present = "reference",
        conflicts_with = "reference"
    )]
    pub pose: Vec<f64>,
    /// A tracking reference instead: X0 Y0 THETA0 V OMEGA (straight line or circle from now on).
    #[arg(
        long,
        num_args = 5,
        value_names = ["X0", "Y0", "THETA0", "V", "OMEGA"],
        allow_negative_numbers = true
    )]
    pub reference: Option<Vec<f64>>,
}

/// Stop a running instance: hold the robot, then end both daemons.
///
/// Sends a `Stop` setpoint (the instance goes `stopping`, then `held` once the robot is at
/// rest), then SIGTERM to the instance's controller and plant, which write their reports and
/// exit. With `--hold` the daemons keep running and the instance stays held: no motion until
/// `rtdrive resume`, also across a restart of the controller.
#[derive(Debug, Args)]
#[command(after_long_help = crate::EXIT_CODES_HELP)]
pub struct StopArgs {
    #[command(flatten)]
    pub attach: Attach,
    /// Only hold the robot; leave the daemons running (held until `rtdrive resume`).
    #[arg(long)]
    pub hold: bool,
}

/// Drive a running instance by velocity commands: the twist (V, OMEGA), sent as a navigation
/// stack or a joystick would, `--rate` times a second.
///
/// The controller's tracking law follows a reference integrated from the commands, shaped
/// within the scenario's `[motion]` limits (SPEC §11); each command holds for the scenario's
/// `cmd_timeout_ms` after its receipt. With `--for S` the command is sent for S seconds, else
/// until Ctrl-C; then a zero twist, and the robot decelerates to rest along the shaper and stays
/// `active`. A held instance takes the commands but does not move until `rtdrive resume`. An
/// instance running a regulation law refuses velocity commands (exit 2).
#[derive(Debug, Args)]
#[command(after_long_help = crate::EXIT_CODES_HELP)]
pub struct DriveArgs {
    #[command(flatten)]
    pub attach: Attach,
    /// Forward speed V (the scenario's length unit per second) and yaw rate OMEGA (rad/s).
    #[arg(
        num_args = 2,
        value_names = ["V", "OMEGA"],
        allow_negative_numbers = true,
        required = true
    )]
    pub twist: Vec<f64>,
    /// Send for this long, s (0 < S <= 86400); default until Ctrl-C.
    #[arg(long = "for", value_name = "S")]
    pub for_s: Option<f64>,
    /// Commands a second, 1..=100 (the controller takes at most `controller.setpoint_rate_hz`,
    /// 100 by default, from one sender).
    #[arg(long, value_name = "HZ", default_value_t = 20.0)]
    pub rate: f64,
}

/// Let a held instance move again: `held` (or `stopping`) → `active`.
///
/// The operator's go: the law runs again toward the current goal or reference, from where the
/// robot is. Refused (exit 1) while a fault is latched: `rtdrive reset` first.
#[derive(Debug, Args)]
#[command(after_long_help = crate::EXIT_CODES_HELP)]
pub struct ResumeArgs {
    #[command(flatten)]
    pub attach: Attach,
}

/// Clear a latched fault whose cause is gone: `fault` → `held`.
///
/// The plant brings its drives back (a servo with a hardware error is rebooted, a tripped Bus
/// Watchdog cleared) and holds the robot; nothing moves until `rtdrive resume`. Exit 1 when the
/// cause is still present. `--pose X Y THETA` first gives the plant the robot's pose (a refused
/// odometry resume: `odometry_refused`), as an external localisation would.
#[derive(Debug, Args)]
#[command(after_long_help = crate::EXIT_CODES_HELP)]
pub struct ResetArgs {
    #[command(flatten)]
    pub attach: Attach,
    /// The robot's pose: X Y THETA (m, rad), published on the instance's pose service first.
    #[arg(long, num_args = 3, value_names = ["X", "Y", "THETA"], allow_negative_numbers = true)]
    pub pose: Option<Vec<f64>>,
}

/// The running daemons of an instance.
struct Found {
    ipc: IpcConfig,
    controller: Vec<i32>,
    plant: Vec<i32>,
}

impl Found {
    fn describe(&self) -> String {
        let pids = |v: &[i32]| {
            v.iter()
                .map(|p| p.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let mut parts = Vec::new();
        if !self.controller.is_empty() {
            parts.push(format!("controller pid {}", pids(&self.controller)));
        }
        if !self.plant.is_empty() {
            parts.push(format!("plant pid {}", pids(&self.plant)));
        }
        parts.join(", ")
    }
}

fn ipc_config(a: &Attach) -> Result<IpcConfig> {
    let mut service = rtdrive_config::load_service(a.service.as_deref(), &a.service_overrides)?;
    if let Some(i) = &a.instance {
        service.ipc.instance = i.clone();
        service
            .ipc
            .validate()
            .map_err(|e| rtdrive_config::ConfigError::Key {
                file: "--instance".into(),
                key: "ipc.instance".into(),
                problem: e.to_string(),
            })?;
    }
    Ok(service.ipc)
}

fn find(ipc: IpcConfig) -> Result<Found> {
    // Another user's files: say whose, and how to act as them, not iceoryx2's listing error.
    rtdrive_ipc::check_ownership(&ipc)?;
    let mut controller = BTreeSet::new();
    let mut plant = BTreeSet::new();
    for p in rtdrive_ipc::list_processes(&ipc)
        .map_err(|e| anyhow!("cannot look for running daemons: {e}"))?
    {
        if p.liveness != Liveness::Alive || p.instance.as_str() != ipc.instance {
            continue;
        }
        match p.role {
            Role::Controller => controller.insert(p.pid),
            Role::Plant => plant.insert(p.pid),
            _ => false,
        };
    }
    Ok(Found {
        ipc,
        controller: controller.into_iter().collect(),
        plant: plant.into_iter().collect(),
    })
}

/// The instance with a live controller, or a clear error.
fn find_controller(a: &Attach) -> Result<Found> {
    let found = find(ipc_config(a)?)?;
    if found.controller.is_empty() {
        let ipc = &found.ipc;
        if !found.plant.is_empty() {
            bail!(
                "instance `{}` has a running plant ({}) but no controller",
                ipc.instance,
                found.describe()
            );
        }
        let others: Vec<String> = rtdrive_ipc::running_instances(ipc)
            .map(|v| v.iter().map(|i| i.to_string()).collect())
            .unwrap_or_default();
        let hint = if others.is_empty() {
            format!(
                "no rtdrive instance is running under {} (prefix {})",
                ipc.root_path, ipc.prefix
            )
        } else {
            format!("running instances: {}", others.join(", "))
        };
        bail!("no running instance `{}`: {hint}", ipc.instance);
    }
    Ok(found)
}

fn mode_name(m: u32) -> &'static str {
    match ControlMode::try_from(m) {
        Ok(ControlMode::Regulate) => "regulate",
        Ok(ControlMode::Approach) => "approach",
        Ok(ControlMode::Track) => "track",
        Ok(ControlMode::SafeStop) => "safe stop",
        Ok(ControlMode::Hold) => "hold",
        Err(_) => "unknown",
    }
}

/// The operating state's name of a status (`held`, `active`, `stopping`, `fault`).
pub(crate) fn state_name(c: &ControllerStatus) -> &'static str {
    c.operating().map_or("unknown", OperatingState::as_str)
}

/// The latched fault's name of a status, if any.
fn fault_name(c: &ControllerStatus) -> Option<&'static str> {
    match (c.operating(), c.fault()) {
        (Ok(OperatingState::Fault), Ok(f)) => Some(f.as_str()),
        (Ok(OperatingState::Fault), Err(_)) => Some(FaultCause::DriveFault.as_str()),
        _ => None,
    }
}

/// What to do next from a status's operating state, for the operator.
pub(crate) fn next_step(c: &ControllerStatus) -> String {
    match c.operating() {
        Ok(OperatingState::Held) => "held: no motion until `rtdrive resume`".into(),
        Ok(OperatingState::Stopping) => {
            "stopping: the robot is brought to rest, then held until `rtdrive resume`".into()
        }
        Ok(OperatingState::Active) => "active: the law drives the robot".into(),
        Ok(OperatingState::Fault) => format!(
            "FAULT {}: no motion until the cause is gone and `rtdrive reset`, then `rtdrive resume`",
            fault_name(c).unwrap_or("drive_fault")
        ),
        Err(_) => "in an unknown operating state".into(),
    }
}

fn us(ns: u64) -> String {
    format!("{:.1} us", ns as f64 / 1e3)
}

/// Checks what the statuses can tell about the two daemons' configurations.
fn disagreement(m: &Monitor) -> Option<String> {
    let c = m.controller.as_ref()?;
    // Both statuses name the scenario they run (a digest of it after overrides) and the period.
    if let Some(p) = m.plant.as_ref() {
        if c.scenario_digest != 0 && p.scenario_digest != 0 {
            if c.period_ns != p.period_ns {
                return Some(format!(
                    "the controller runs at a period of {} ns but the plant at {} ns: they were \
                     started with different rate_hz; restart both from the same scenario file",
                    c.period_ns, p.period_ns
                ));
            }
            if c.scenario_digest != p.scenario_digest {
                return Some(format!(
                    "the controller runs scenario digest {:016x} but the plant {:016x}: they were \
                     started from different scenario files or overrides; restart both from the same one",
                    c.scenario_digest, p.scenario_digest
                ));
            }
            return None;
        }
    }
    let plant_rate = m.plant_tick_rate()?;
    let c_rate = c.rate_hz;
    if c_rate > 0.0 && ((plant_rate - c_rate) / c_rate).abs() > 0.05 {
        return Some(format!(
            "the controller cycles at {c_rate:.1} Hz but the plant ticks at {plant_rate:.1} Hz: \
             they were started with different rate_hz (or scenarios); restart both from the same \
             scenario and service files"
        ));
    }
    None
}

/// The estimates of a status, one line each with name, unit and whether the loader would
/// accept it as an `[estimate]` value; nothing for a law without estimates.
fn estimates_block(estimates: &[f64; 4]) -> String {
    let mut s = String::new();
    if live::status_estimates(estimates).next().is_some() {
        s += "  estimates (in the scenario's units, those of its [robot] table):\n";
        for (key, value) in live::status_estimates(estimates) {
            s += &format!("    {}\n", crate::report::estimate_line(key, value));
        }
    }
    s
}

/// The estimates by `[estimate]` key: value, unit, and whether the loader would accept it
/// (`physical`; if not, `problem` says why).
fn estimate_json(estimates: &[f64; 4]) -> serde_json::Value {
    live::status_estimates(estimates)
        .map(|(key, value)| {
            let problem = key
                .check(value)
                .err()
                .map(|e| format!("{} {}", e.key, e.problem));
            let entry = serde_json::json!({
                "symbol": key.symbol(), "value": value.is_finite().then_some(value),
                "unit": key.unit(), "physical": problem.is_none(), "problem": problem,
            });
            (key.name().to_string(), entry)
        })
        .collect::<serde_json::Map<_, _>>()
        .into()
}

fn status_json(found: &Found, m: &Monitor) -> serde_json::Value {
    let c = m.controller.as_ref().map(|c| {
        serde_json::json!({
            "pid": c.pid, "seq": c.seq, "cycles": c.cycles, "misses": c.misses, "stale": c.stale,
            // `law` 4: the tracking law, the one that takes velocity commands.
            "velocity_commands": if c.law == 4 { "accepted" } else { "refused: a regulation law" },
            "velocity_applied": c.velocity_commands, "velocity_timeouts": c.velocity_timeouts,
            "invalid": c.invalid, "skipped": c.skipped, "saturated": c.saturated,
            "sim_time_s": c.sim_time_s,
            "error_norm": if c.error_norm.is_finite() { Some(c.error_norm) } else { None },
            "estimates": c.estimates.iter().map(|e| (!e.is_nan()).then_some(*e)).collect::<Vec<_>>(),
            "estimate": estimate_json(&c.estimates),
            "rate_hz": c.rate_hz, "wake_p50_ns": c.wake_p50_ns, "wake_p99_ns": c.wake_p99_ns,
            "wake_max_ns": c.wake_max_ns, "compute_p99_ns": c.compute_p99_ns,
            "mode": mode_name(c.mode),
            "operating_state": state_name(c),
            "fault_cause": fault_name(c),
            "state_reason": c.reason().map_or("unknown", rtdrive_ipc::StateReason::as_str),
            "output_failed": c.flags & ControllerStatus::OUTPUT_FAILED != 0,
        })
    });
    let p = m.plant.as_ref().map(|p| {
        serde_json::json!({
            "pid": p.pid, "seq": p.seq, "ticks": p.ticks, "watchdog_trips": p.watchdog_trips,
            "late_commands": p.late_commands, "commands": p.commands,
            "e2e_p50_ns": p.e2e_p50_ns, "e2e_p99_ns": p.e2e_p99_ns, "e2e_max_ns": p.e2e_max_ns,
            "sim_time_s": p.sim_time_s, "tick_rate_hz": m.plant_tick_rate(),
            "fault_cause": p.fault().map(FaultCause::as_str),
            "torque_off": p.flags & PlantStatus::TORQUE_OFF != 0,
            "stopping": p.flags & PlantStatus::STOPPING != 0,
            "standstill": p.flags & PlantStatus::STANDSTILL != 0,
            "output_failed": p.flags & PlantStatus::OUTPUT_FAILED != 0,
        })
    });
    let o = m.odometry.as_ref().map(|o| {
        serde_json::json!({
            "stamp_ns": o.t_state_ns, "sim_time_s": o.sim_time_s,
            "pose": [o.x, o.y, o.theta], "twist": [o.v, o.omega],
            "wheel_speeds": [o.wheel_speed_r, o.wheel_speed_l],
            "wheel_positions": [o.wheel_position_r, o.wheel_position_l],
            "pose_source": if o.flags & StateSample::POSE_EXTERNAL != 0 { "external" } else { "odometry" },
            "states": o.states, "states_lost": o.states_lost, "seq": o.seq,
        })
    });
    serde_json::json!({
        "instance": found.ipc.instance,
        "operating_state": m.controller.as_ref().map(state_name),
        "odometry": o,
        "controller_pids": found.controller,
        "plant_pids": found.plant,
        "controller": c,
        "plant": p,
        "disagreement": disagreement(m),
    })
}

fn status_text(
    found: &Found,
    c: &ControllerStatus,
    p: Option<&PlantStatus>,
    m: &Monitor,
) -> String {
    let mut s = format!("instance {}: {}\n", found.ipc.instance, found.describe());
    s += &format!(
        "operating state: {} ({}){}\n",
        next_step(c),
        c.reason()
            .map_or("unknown", rtdrive_ipc::StateReason::as_str),
        if c.flags & ControllerStatus::OUTPUT_FAILED != 0 {
            "; an output (recording, run.csv) failed and is incomplete"
        } else {
            ""
        }
    );
    s += &format!(
        "controller: mode {}, t = {} s, error {}, {:.1} Hz\n",
        mode_name(c.mode),
        num(c.sim_time_s),
        if c.error_norm.is_finite() {
            num(c.error_norm)
        } else {
            "-".into()
        },
        c.rate_hz
    );
    s += &format!(
        "  {} cycles, {} misses, {} stale, {} invalid, {} skipped, {} saturated\n",
        c.cycles, c.misses, c.stale, c.invalid, c.skipped, c.saturated
    );
    s += &format!(
        "  wake lateness p50 {}, p99 {}, max {}; compute p99 {}\n",
        us(c.wake_p50_ns),
        us(c.wake_p99_ns),
        us(c.wake_max_ns),
        us(c.compute_p99_ns)
    );
    s += &estimates_block(&c.estimates);
    match p {
        Some(p) => {
            let rate = m
                .plant_tick_rate()
                .map(|r| format!(" ({r:.1} Hz)"))
                .unwrap_or_default();
            s += &format!(
                "plant: t = {} s, {} ticks{rate}, {} commands, {} late, {} watchdog trips\n",
                num(p.sim_time_s),
                p.ticks,
                p.commands,
                p.late_commands,
                p.watchdog_trips
            );
            s += &format!(
                "  end-to-end p50 {}, p99 {}, max {}\n",
                us(p.e2e_p50_ns),
                us(p.e2e_p99_ns),
                us(p.e2e_max_ns)
            );
            if p.flags & PlantStatus::STANDSTILL != 0 {
                s += "  the plant holds the robot at rest\n";
            } else if p.flags & PlantStatus::STOPPING != 0 {
                s += "  the plant's controlled stop is bringing the robot to rest\n";
            }
            if let Some(f) = p.fault() {
                s += &format!(
                    "  FAULT {} latched{}\n",
                    f.as_str(),
                    if p.flags & PlantStatus::TORQUE_OFF != 0 {
                        ", torque off (stop category 0: without a brake the robot coasts)"
                    } else {
                        ""
                    }
                );
            }
        }
        None => s += "plant: no status (not running?)\n",
    }
    if let Some(o) = &m.odometry {
        s += &odometry_text(o);
    }
    s
}

/// The odometry block of `rtdrive status`.
fn odometry_text(o: &Odometry) -> String {
    format!(
        "odometry at t = {} s ({}): x = {:.4}, y = {:.4}, theta = {:.4}; v = {:.4}, omega = {:.4}\n  \
         wheels (right, left): speed {:.4}, {:.4} rad/s; position {:.4}, {:.4} rad\n",
        num(o.sim_time_s),
        if o.flags & StateSample::POSE_EXTERNAL != 0 {
            "external pose"
        } else {
            "dead-reckoned"
        },
        o.x,
        o.y,
        o.theta,
        o.v,
        o.omega,
        o.wheel_speed_r,
        o.wheel_speed_l,
        o.wheel_position_r,
        o.wheel_position_l
    )
}

/// Gathers the statuses: the controller's, and two of the plant's for its tick rate.
fn gather(found: &Found) -> Result<Monitor> {
    let mut m = Monitor::open(&found.ipc).map_err(|e| anyhow!("ipc: {e}"))?;
    if m.wait_for_controller(None, STATUS_TIMEOUT, || false)
        .is_none()
    {
        bail!(
            "instance `{}` has a running controller ({}) but it published no status within {} s",
            found.ipc.instance,
            found.describe(),
            STATUS_TIMEOUT.as_secs()
        );
    }
    if !found.plant.is_empty() {
        let until = Instant::now() + Duration::from_millis(700);
        while Instant::now() < until && m.plant_tick_rate().is_none() {
            m.poll();
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    Ok(m)
}

pub fn status(a: &StatusArgs) -> Result<crate::Outcome> {
    let found = find_controller(&a.attach)?;
    let mut m = gather(&found)?;
    if !found.plant.is_empty() {
        match m.watch_odometry() {
            Ok(()) => {
                let until = Instant::now() + Duration::from_millis(300);
                while m.odometry.is_none() && Instant::now() < until {
                    m.poll();
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            Err(e) => eprintln!("warning: no odometry ({e})"),
        }
    }
    if a.watch {
        return watch(&found, &mut m);
    }
    let Some(c) = m.controller else {
        bail!("no controller status");
    };
    if a.json {
        println!("{}", status_json(&found, &m));
    } else {
        print!("{}", status_text(&found, &c, m.plant.as_ref(), &m));
    }
    if let Some(d) = disagreement(&m) {
        return Err(BadConfig(format!("the controller and the plant disagree: {d}")).into());
    }
    Ok(crate::Outcome::Success)
}

fn watch(found: &Found, m: &mut Monitor) -> Result<crate::Outcome> {
    let interrupted = Arc::new(AtomicBool::new(false));
    for s in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(s, Arc::clone(&interrupted))?;
    }
    let mut line = StatusLine::new(true);
    let mut last_new = Instant::now();
    while !interrupted.load(Ordering::Relaxed) {
        if m.poll() {
            last_new = Instant::now();
        }
        line.show(&live::status_text(
            m.controller.as_ref(),
            m.plant.as_ref(),
            None,
        ));
        if last_new.elapsed() > STATUS_TIMEOUT && !rtdrive_ipc::instance_alive(&found.ipc)? {
            line.clear();
            eprintln!("instance `{}` ended", found.ipc.instance);
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(crate::Outcome::Success)
}

/// Publishes `sp` and waits until the controller has cycled since (its next status).
fn deliver(m: &mut Monitor, sp: &Setpoint) -> Result<bool> {
    let seen = m.controller.map(|c| c.seq).unwrap_or(0);
    m.publish_setpoint(sp)
        .map_err(|e| anyhow!("cannot send the setpoint: {e}"))?;
    let until = Instant::now() + STATUS_TIMEOUT;
    while Instant::now() < until {
        m.poll();
        if m.controller.is_some_and(|c| c.seq > seen) {
            return Ok(true);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(false)
}

/// Refuses a goal or reference no robot can reach before any instance is looked for (exit 2).
fn check_goal_range(a: &GoalArgs) -> Result<()> {
    let (x, y, v, omega) = match (&a.reference, a.pose.as_slice()) {
        (Some(r), _) => (r[0], r[1], r[3], r[4]),
        (None, &[x, y, _]) => (x, y, 0.0, 0.0),
        _ => return Ok(()),
    };
    let numbers = a.reference.as_ref().map_or(&a.pose[..], |r| &r[..]);
    if !numbers.iter().all(|n| n.is_finite()) {
        return Err(BadConfig("goal: every number must be finite".into()).into());
    }
    let w = rtdrive_control::scenario::DEFAULT_WORKSPACE;
    if !w.contains_position(x, y) || v.abs() > w.speed_max || omega.abs() > w.yaw_rate_max {
        return Err(BadConfig(format!(
            "goal: outside any robot's range: |x|, |y| <= {}, |v| <= {}, |omega| <= {} (the \
             scenario's [workspace] may be narrower; the controller checks that one)",
            w.position_max, w.speed_max, w.yaw_rate_max
        ))
        .into());
    }
    Ok(())
}

pub fn goal(a: &GoalArgs) -> Result<crate::Outcome> {
    check_goal_range(a)?;
    let found = find_controller(&a.attach)?;
    let mut m = gather(&found)?;
    // `ControllerStatus::law` 4: the tracking law.
    let tracking = m.controller.is_some_and(|c| c.law == 4);
    let (sp, what) = match (&a.reference, a.pose.as_slice()) {
        (Some(r), _) => (
            Setpoint {
                reference: [r[0], r[1], r[2], r[3], r[4]],
                ..Setpoint::new(SetpointKind::Reference)
            },
            format!(
                "reference x0 = {}, y0 = {}, theta0 = {}, v = {}, omega = {} (from now on)",
                num(r[0]),
                num(r[1]),
                num(r[2]),
                num(r[3]),
                num(r[4])
            ),
        ),
        (None, &[x, y, theta]) if tracking => (
            Setpoint {
                reference: [x, y, theta, 0.0, 0.0],
                ..Setpoint::new(SetpointKind::Reference)
            },
            format!(
                "a reference standing at ({}, {}, {}) (the controller runs a tracking law)",
                num(x),
                num(y),
                num(theta)
            ),
        ),
        (None, &[x, y, theta]) => (
            Setpoint {
                goal: [x, y, theta],
                ..Setpoint::new(SetpointKind::Goal)
            },
            format!("goal ({}, {}, {})", num(x), num(y), num(theta)),
        ),
        _ => {
            return Err(BadConfig(
                "goal: give X Y THETA or --reference X0 Y0 THETA0 V OMEGA".into(),
            )
            .into())
        }
    };
    debug_assert!(sp.is_finite());
    let rejected_before = m.controller.map(|c| c.setpoints_rejected);
    let delivered = deliver(&mut m, &sp)?;
    if let (Some(before), Some(c)) = (rejected_before, m.controller) {
        if c.setpoints_rejected > before {
            return Err(BadConfig(format!(
                "goal: the controller of instance {} rejected {what}: outside the scenario's \
                 [workspace], or not for its law",
                found.ipc.instance
            ))
            .into());
        }
    }
    println!(
        "sent {what} to instance {} ({})",
        found.ipc.instance,
        found.describe()
    );
    if !delivered {
        eprintln!(
            "warning: the controller published no status since; it may not have read the setpoint"
        );
    }
    if let Some(c) = m.controller {
        if c.operating() != Ok(OperatingState::Active) {
            println!("the instance is {}; the goal is kept for it", next_step(&c));
        }
    }
    Ok(crate::Outcome::Success)
}

/// Refuses a twist or a duration no instance takes before any instance is looked for (exit 2).
fn check_drive_args(a: &DriveArgs) -> Result<(f64, f64)> {
    let [v, omega] = a.twist[..] else {
        return Err(BadConfig("drive: give V OMEGA".into()).into());
    };
    let w = rtdrive_control::scenario::DEFAULT_WORKSPACE;
    if !(v.is_finite() && omega.is_finite())
        || v.abs() > w.speed_max
        || omega.abs() > w.yaw_rate_max
    {
        return Err(BadConfig(format!(
            "drive: V and OMEGA must be finite with |V| <= {} and |OMEGA| <= {} (the scenario's \
             [motion] limits shape them further)",
            w.speed_max, w.yaw_rate_max
        ))
        .into());
    }
    if let Some(t) = a.for_s {
        if !(t.is_finite() && t > 0.0 && t <= 86_400.0) {
            return Err(BadConfig(format!("drive: --for {t}: allowed 0 < S <= 86400")).into());
        }
    }
    if !(a.rate.is_finite() && (1.0..=100.0).contains(&a.rate)) {
        return Err(BadConfig(format!("drive: --rate {}: allowed 1..=100", a.rate)).into());
    }
    Ok((v, omega))
}

/// A velocity setpoint of (v, omega), stamped now.
pub(crate) fn velocity_setpoint(v: f64, omega: f64) -> Setpoint {
    Setpoint {
        velocity: [v, omega],
        ..Setpoint::new(SetpointKind::Velocity)
    }
}

/// An instance that takes velocity commands, found and attached to: its name, the monitor
/// (watching the telemetry states too) and its controller's status. A regulation law refuses
/// velocity commands: a usage error (exit 2) before anything is sent.
pub(crate) fn attach_for_velocity(
    attach: &Attach,
    what: &str,
) -> Result<(String, Monitor, ControllerStatus)> {
    let found = find_controller(attach)?;
    let mut m = gather(&found)?;
    let Some(c) = m.controller else {
        bail!("no controller status from instance {}", found.ipc.instance);
    };
    // `ControllerStatus::law` 4: the tracking law; every other law regulates to a goal.
    if c.law != 4 {
        return Err(BadConfig(format!(
            "{what}: instance {} runs a regulation law: it refuses velocity commands (they need \
             a tracking law); give it a goal with `rtdrive goal X Y THETA`",
            found.ipc.instance
        ))
        .into());
    }
    if let Err(e) = m.watch_states() {
        eprintln!("warning: no measured speeds to show ({e})");
    }
    Ok((found.ipc.instance.clone(), m, c))
}

pub fn drive(a: &DriveArgs) -> Result<crate::Outcome> {
    let (v, omega) = check_drive_args(a)?;
    let (instance, mut m, c) = attach_for_velocity(&a.attach, "drive")?;
    let interrupted = Arc::new(AtomicBool::new(false));
    for s in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(s, Arc::clone(&interrupted))?;
    }
    if c.operating() != Ok(OperatingState::Active) {
        println!(
            "instance {} is {}; the commands are taken meanwhile",
            instance,
            next_step(&c)
        );
    }
    let (applied_before, rejected_before) = (c.velocity_commands, c.setpoints_rejected);
    let every = Duration::from_secs_f64(1.0 / a.rate);
    let start = Instant::now();
    let until = a.for_s.map(|t| start + Duration::from_secs_f64(t));
    let mut next = start;
    let mut next_line = start;
    let mut sent = 0u64;
    println!(
        "driving instance {} at v = {}, omega = {} ({} commands a second{})",
        instance,
        num(v),
        num(omega),
        num(a.rate),
        match a.for_s {
            Some(t) => format!(" for {} s", num(t)),
            None => ", until Ctrl-C".into(),
        }
    );
    while !interrupted.load(Ordering::Relaxed) && until.is_none_or(|u| Instant::now() < u) {
        m.publish_setpoint(&velocity_setpoint(v, omega))
            .map_err(|e| anyhow!("cannot send the velocity command: {e}"))?;
        sent += 1;
        m.poll();
        if Instant::now() >= next_line {
            next_line += Duration::from_secs(1);
            println!("{}", drive_line(&m, v, omega));
            if let Some(c) = m.controller {
                if c.velocity_commands == applied_before
                    && c.setpoints_rejected > rejected_before
                    && start.elapsed() > Duration::from_millis(500)
                {
                    eprintln!(
                        "error: instance {} rejects the velocity commands (see its log)",
                        instance
                    );
                    return Ok(crate::Outcome::Failed);
                }
            }
        }
        next += every;
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    // The end: a zero twist (a few, in case one is superseded), so the robot decelerates at
    // once rather than at the command's timeout.
    for _ in 0..3 {
        m.publish_setpoint(&velocity_setpoint(0.0, 0.0))
            .map_err(|e| anyhow!("cannot send the zero command: {e}"))?;
        std::thread::sleep(Duration::from_millis(20));
    }
    // A status made after the zero twist had time to arrive.
    let zero_sent_ns = rtdrive_rt::monotonic_now_ns() + 50_000_000;
    let c = wait_status(&mut m, STATUS_TIMEOUT, |c| c.t_ns > zero_sent_ns);
    println!("{}", drive_line(&m, 0.0, 0.0));
    let applied = c.map_or(0, |c| c.velocity_commands.saturating_sub(applied_before));
    println!(
        "sent {} velocity commands and a zero twist; the controller applied {applied} (it takes \
         at most its setpoint rate from one sender, the newest first)",
        sent
    );
    if applied == 0 {
        eprintln!(
            "error: instance {} applied none of the velocity commands (see its log)",
            instance
        );
        return Ok(crate::Outcome::Failed);
    }
    Ok(crate::Outcome::Success)
}

/// One line of `rtdrive drive`: the commanded and the measured twist, the operating state.
fn drive_line(m: &Monitor, v: f64, omega: f64) -> String {
    let measured = m.state.map_or("measured: none yet".to_string(), |s| {
        format!("measured v = {:.4}, omega = {:.4}", s.v, s.omega)
    });
    let state = m.controller.map_or("no status".to_string(), |c| {
        format!(
            "{} ({} velocity commands applied, {} timed out)",
            c.operating().map_or("unknown", OperatingState::as_str),
            c.velocity_commands,
            c.velocity_timeouts
        )
    });
    format!("commanded v = {v}, omega = {omega}; {measured}; {state}")
}

/// Waits up to `timeout` for a controller status that `done` accepts; the last one seen.
fn wait_status(
    m: &mut Monitor,
    timeout: Duration,
    done: impl Fn(&ControllerStatus) -> bool,
) -> Option<ControllerStatus> {
    let until = Instant::now() + timeout;
    loop {
        m.poll();
        if m.controller.as_ref().is_some_and(&done) || Instant::now() >= until {
            return m.controller;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

pub fn resume(a: &ResumeArgs) -> Result<crate::Outcome> {
    let found = find_controller(&a.attach)?;
    let mut m = gather(&found)?;
    let rejected_before = m.controller.map_or(0, |c| c.setpoints_rejected);
    deliver(&mut m, &Setpoint::new(SetpointKind::Resume))?;
    let c = wait_status(&mut m, STATUS_TIMEOUT, |c| {
        c.operating() == Ok(OperatingState::Active) || c.setpoints_rejected > rejected_before
    });
    match c {
        Some(c) if c.operating() == Ok(OperatingState::Active) => {
            println!("instance {}: {}", found.ipc.instance, next_step(&c));
            Ok(crate::Outcome::Success)
        }
        Some(c) => {
            eprintln!(
                "error: instance {} did not resume: {}",
                found.ipc.instance,
                next_step(&c)
            );
            Ok(crate::Outcome::Failed)
        }
        None => bail!("no controller status after the resume"),
    }
}

/// How long `reset` waits for the fault to clear: the controller's reset window (a second) and
/// the plant's bring-up of its drives.
const RESET_TIMEOUT: Duration = Duration::from_secs(5);

pub fn reset(a: &ResetArgs) -> Result<crate::Outcome> {
    if let Some(p) = &a.pose {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(BadConfig("reset --pose: every number must be finite".into()).into());
        }
    }
    let found = find_controller(&a.attach)?;
    let mut m = gather(&found)?;
    let Some(before) = m.controller else {
        bail!("no controller status");
    };
    let mut sp = Setpoint::new(SetpointKind::Reset);
    if let Some(p) = &a.pose {
        let pose = [p[0], p[1], p[2]];
        // The plant takes the newest fresh pose; a few samples over 50 ms reach a subscriber
        // that connects lazily.
        for _ in 0..5 {
            m.publish_pose(pose)
                .map_err(|e| anyhow!("cannot publish the pose: {e}"))?;
            std::thread::sleep(Duration::from_millis(10));
        }
        println!(
            "published the pose ({}, {}, {}) on rtdrive/{}/pose",
            num(pose[0]),
            num(pose[1]),
            num(pose[2]),
            found.ipc.instance
        );
        sp.pose = pose;
        sp.flags |= Setpoint::HAS_POSE;
    }
    if before.operating() != Ok(OperatingState::Fault) {
        deliver(&mut m, &sp)?;
        println!(
            "instance {}: no fault to reset; {}",
            found.ipc.instance,
            next_step(&before)
        );
        return Ok(crate::Outcome::Success);
    }
    deliver(&mut m, &sp)?;
    let c = wait_status(&mut m, RESET_TIMEOUT, |c| {
        c.operating() != Ok(OperatingState::Fault)
    });
    match c {
        Some(c) if c.operating() != Ok(OperatingState::Fault) => {
            println!(
                "instance {}: fault {} cleared; {}",
                found.ipc.instance,
                fault_name(&before).unwrap_or("drive_fault"),
                next_step(&c)
            );
            Ok(crate::Outcome::Success)
        }
        Some(c) => {
            let plant = m
                .plant
                .and_then(|p| p.fault())
                .map(|f| format!(" (the plant still reports {})", f.as_str()))
                .unwrap_or_default();
            eprintln!(
                "error: instance {}: reset refused: fault {} is still present{plant}; see the \
                 daemons' logs",
                found.ipc.instance,
                fault_name(&c).unwrap_or("drive_fault")
            );
            Ok(crate::Outcome::Failed)
        }
        None => bail!("no controller status after the reset"),
    }
}

pub fn stop(a: &StopArgs) -> Result<crate::Outcome> {
    let found = find(ipc_config(&a.attach)?)?;
    let ipc = &found.ipc;
    if found.controller.is_empty() && found.plant.is_empty() {
        bail!(
            "no running instance `{}` under {} (prefix {})",
            ipc.instance,
            ipc.root_path,
            ipc.prefix
        );
    }
    if !found.controller.is_empty() {
        let mut m = Monitor::open(ipc).map_err(|e| anyhow!("ipc: {e}"))?;
        m.wait_for_controller(None, STATUS_TIMEOUT, || false);
        let delivered = deliver(&mut m, &Setpoint::new(SetpointKind::Stop))?;
        let state = wait_status(&mut m, Duration::from_millis(500), |c| {
            c.operating() != Ok(OperatingState::Active)
        });
        println!(
            "sent stop to instance {}{}",
            ipc.instance,
            match (delivered, state) {
                (true, Some(c)) => format!(": {}", next_step(&c)),
                _ => " (not confirmed: no status since)".into(),
            }
        );
    } else {
        println!("instance {} has no controller: no stop sent", ipc.instance);
    }
    if a.hold {
        println!(
            "--hold: the daemons keep running ({}); `rtdrive resume` lets the robot move again, \
             `rtdrive stop` ends them",
            found.describe()
        );
        return Ok(crate::Outcome::Success);
    }
    let mut signalled = Vec::new();
    for (name, pids) in [
        (crate::launch::CONTROLLER, &found.controller),
        (crate::launch::PLANT, &found.plant),
    ] {
        for &pid in pids {
            if crate::launch::send_signal(pid as u32, libc::SIGTERM) {
                signalled.push(format!("{name} pid {pid}"));
            } else {
                eprintln!(
                    "warning: cannot signal {name} pid {pid}: {}",
                    std::io::Error::last_os_error()
                );
            }
        }
    }
    println!("sent SIGTERM to {}", signalled.join(", "));
    let until = Instant::now() + STOP_TIMEOUT;
    loop {
        let left = find(ipc.clone())?;
        if left.controller.is_empty() && left.plant.is_empty() {
            println!("instance {} stopped", ipc.instance);
            return Ok(crate::Outcome::Success);
        }
        if Instant::now() >= until {
            eprintln!(
                "error: still running {} s after SIGTERM: {}",
                STOP_TIMEOUT.as_secs(),
                left.describe()
            );
            return Ok(crate::Outcome::Failed);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_names_each_estimate_with_its_unit_and_marks_the_unphysical_ones() {
        let e = [f64::NAN, f64::NAN, 43.118396, -3.0241650912228115];
        assert_eq!(
            estimates_block(&e),
            "  estimates (in the scenario's units, those of its [robot] table):\n    \
             m̂ mass           43.1184      mass          physical\n    \
             Î inertia        -3.02417     mass·length²  not physical: estimate.inertia must be in \
             (0, inf), got -3.0241650912228115\n"
        );
        assert_eq!(
            estimates_block(&[f64::NAN; 4]),
            "",
            "a law without estimates"
        );
        let j = estimate_json(&e);
        assert_eq!(j["mass"]["physical"], true);
        assert_eq!(j["mass"]["unit"], "mass");
        assert_eq!(j["inertia"]["physical"], false);
        assert_eq!(
            j["inertia"]["problem"],
            "estimate.inertia must be in (0, inf), got -3.0241650912228115"
        );
        assert!(j.get("wheel_radius").is_none(), "not estimated by the law");
    }
}
