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
//! `goal` and `stop` publish a `Setpoint`; the controller polls the setpoint service every cycle
//! and applies it between two steps. After publishing, the client waits for the controller's next
//! status, which proves the controller has cycled (and so read the setpoint) since.
//!
//! `goal X Y THETA` moves the goal of a regulation law. A tracking law has no goal but a
//! reference; for it `goal X Y THETA` sends a reference that stands still at that pose (v = ω = 0),
//! and `goal --reference X0 Y0 THETA0 V OMEGA` sends any reference, whose t = 0 is the plant's
//! current time. Which family runs is told by the controller's reported mode (approach/track:
//! tracking; regulate: regulation — also what a tracking controller reports before its first
//! step, so use `--reference` then).

use crate::live::{self, Monitor, StatusLine};
use crate::report::num;
use crate::BadConfig;
use anyhow::{anyhow, bail, Result};
use clap::Args;
use rtdrive_ipc::{
    ControlMode, ControllerStatus, IpcConfig, Liveness, PlantStatus, Role, Setpoint, SetpointKind,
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
/// not as an `[estimate]` value of the scenario) and the plant's `PlantStatus` when there is one.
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

/// Stop a running instance: safe stop, then end both daemons.
///
/// Sends a `Stop` setpoint (the controller commands zero until another setpoint arrives), then
/// SIGTERM to the instance's controller and plant, which write their reports and exit. With
/// `--hold` the daemons keep running, holding the robot at rest.
#[derive(Debug, Args)]
#[command(after_long_help = crate::EXIT_CODES_HELP)]
pub struct StopArgs {
    #[command(flatten)]
    pub attach: Attach,
    /// Only command the safe stop; leave the daemons running.
    #[arg(long)]
    pub hold: bool,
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
        Err(_) => "unknown",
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
            "invalid": c.invalid, "skipped": c.skipped, "saturated": c.saturated,
            "sim_time_s": c.sim_time_s,
            "error_norm": if c.error_norm.is_finite() { Some(c.error_norm) } else { None },
            "estimates": c.estimates.iter().map(|e| (!e.is_nan()).then_some(*e)).collect::<Vec<_>>(),
            "estimate": estimate_json(&c.estimates),
            "rate_hz": c.rate_hz, "wake_p50_ns": c.wake_p50_ns, "wake_p99_ns": c.wake_p99_ns,
            "wake_max_ns": c.wake_max_ns, "compute_p99_ns": c.compute_p99_ns,
            "mode": mode_name(c.mode),
        })
    });
    let p = m.plant.as_ref().map(|p| {
        serde_json::json!({
            "pid": p.pid, "seq": p.seq, "ticks": p.ticks, "watchdog_trips": p.watchdog_trips,
            "late_commands": p.late_commands, "commands": p.commands,
            "e2e_p50_ns": p.e2e_p50_ns, "e2e_p99_ns": p.e2e_p99_ns, "e2e_max_ns": p.e2e_max_ns,
            "sim_time_s": p.sim_time_s, "tick_rate_hz": m.plant_tick_rate(),
        })
    });
    serde_json::json!({
        "instance": found.ipc.instance,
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
        }
        None => s += "plant: no status (not running?)\n",
    }
    s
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
    let mode = m
        .controller
        .and_then(|c| ControlMode::try_from(c.mode).ok());
    let tracking = matches!(mode, Some(ControlMode::Approach | ControlMode::Track));
    let (sp, what) = match (&a.reference, a.pose.as_slice()) {
        (Some(r), _) => (
            Setpoint {
                kind: SetpointKind::Reference as u32,
                reference: [r[0], r[1], r[2], r[3], r[4]],
                ..Default::default()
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
                kind: SetpointKind::Reference as u32,
                reference: [x, y, theta, 0.0, 0.0],
                ..Default::default()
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
                kind: SetpointKind::Goal as u32,
                goal: [x, y, theta],
                ..Default::default()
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
    Ok(crate::Outcome::Success)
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
        let sp = Setpoint {
            kind: SetpointKind::Stop as u32,
            ..Default::default()
        };
        let delivered = deliver(&mut m, &sp)?;
        println!(
            "sent stop to instance {}: the controller commands the safe (zero) output{}",
            ipc.instance,
            if delivered {
                ""
            } else {
                " (not confirmed: no status since)"
            }
        );
    } else {
        println!("instance {} has no controller: no stop sent", ipc.instance);
    }
    if a.hold {
        println!(
            "--hold: the daemons keep running ({}); `rtdrive goal` resumes, `rtdrive stop` ends them",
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
