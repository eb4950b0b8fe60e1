//! Live view of a running instance: the status services and the one-line progress display.
//!
//! Both daemons publish a status a few times a second from their non-real-time threads
//! (`ControllerStatus` on `status`, `PlantStatus` on `plant_status`, each with a history of one,
//! so a client that attaches late still gets the latest at once). [`Monitor`] subscribes to both
//! and keeps the newest of each; reading them never disturbs the loops. [`StatusLine`] draws them
//! on stderr: one line redrawn in place on a terminal, a plain line once a second otherwise (logs,
//! CI), and never anything on stdout, which belongs to the report.

use crate::report::num;
use rtdrive_control::scenario::EstimateKey;
use rtdrive_ipc::{
    node_name, open_node, ControllerStatus, FaultCause, IpcConfig, IpcNode, Odometry,
    OdometrySubscriber, OperatingState, PlantStatus, PosePublisher, PoseSample, Role, Setpoint,
    SetpointPublisher, StateSample, StateSubscriber, StatusSubscriber,
};
use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// Subscriptions to an instance's two status services.
pub struct Monitor {
    controller_rx: StatusSubscriber<ControllerStatus>,
    plant_rx: StatusSubscriber<PlantStatus>,
    pub controller: Option<ControllerStatus>,
    pub plant: Option<PlantStatus>,
    /// The plant status before the newest, for its tick rate.
    pub previous_plant: Option<PlantStatus>,
    setpoint_tx: Option<SetpointPublisher>,
    setpoint_seq: u64,
    pose_tx: Option<PosePublisher>,
    pose_seq: u64,
    /// The telemetry states, once [`watch_states`](Self::watch_states) asked for them.
    states_rx: Option<StateSubscriber>,
    /// The newest state seen.
    pub state: Option<StateSample>,
    /// The odometry, once [`watch_odometry`](Self::watch_odometry) asked for it.
    odometry_rx: Option<OdometrySubscriber>,
    /// The newest odometry seen.
    pub odometry: Option<Odometry>,
    ipc: IpcConfig,
    // Declared last: ports drop before their node.
    _node: IpcNode,
}

impl Monitor {
    /// Opens a client node of `ipc`'s instance and subscribes to both status services.
    pub fn open(ipc: &IpcConfig) -> Result<Monitor, String> {
        let instance = ipc.instance_name().map_err(|e| e.to_string())?;
        let node =
            open_node(ipc, &node_name(Role::Client, &instance)).map_err(|e| e.to_string())?;
        let controller_rx =
            StatusSubscriber::<ControllerStatus>::create(&node, ipc).map_err(|e| e.to_string())?;
        let plant_rx =
            StatusSubscriber::<PlantStatus>::create(&node, ipc).map_err(|e| e.to_string())?;
        Ok(Monitor {
            controller_rx,
            plant_rx,
            controller: None,
            plant: None,
            previous_plant: None,
            setpoint_tx: None,
            setpoint_seq: 0,
            pose_tx: None,
            pose_seq: 0,
            states_rx: None,
            state: None,
            odometry_rx: None,
            odometry: None,
            ipc: ipc.clone(),
            _node: node,
        })
    }

    /// Takes the newest statuses; true if either is new.
    pub fn poll(&mut self) -> bool {
        let mut new = false;
        if let Ok(Some(s)) = self.controller_rx.take_latest() {
            self.controller = Some(s);
            new = true;
        }
        if let Ok(Some(s)) = self.plant_rx.take_latest() {
            self.previous_plant = self.plant.replace(s);
            new = true;
        }
        if let Some(Ok(Some(s))) = self.states_rx.as_mut().map(|rx| rx.take_latest()) {
            self.state = Some(s);
        }
        if let Some(Ok(Some(o))) = self.odometry_rx.as_mut().map(|rx| rx.take_latest()) {
            self.odometry = Some(o);
        }
        new
    }

    /// From now on [`poll`](Self::poll) takes the newest odometry too (`telemetry/odometry`),
    /// into [`odometry`](Self::odometry).
    pub fn watch_odometry(&mut self) -> Result<(), String> {
        if self.odometry_rx.is_none() {
            let rx =
                OdometrySubscriber::create(&self._node, &self.ipc).map_err(|e| e.to_string())?;
            self.odometry_rx = Some(rx);
        }
        Ok(())
    }

    /// From now on [`poll`](Self::poll) takes the newest state too (`telemetry/state`), into
    /// [`state`](Self::state).
    pub fn watch_states(&mut self) -> Result<(), String> {
        if self.states_rx.is_none() {
            let rx = StateSubscriber::create(&self._node, &self.ipc).map_err(|e| e.to_string())?;
            self.states_rx = Some(rx);
        }
        Ok(())
    }

    /// Publishes a setpoint to the instance's controller (which polls for it every cycle). The
    /// `seq` is filled in.
    pub fn publish_setpoint(&mut self, setpoint: &Setpoint) -> Result<(), String> {
        if self.setpoint_tx.is_none() {
            let tx = SetpointPublisher::builder(&self._node, &self.ipc)
                .notifier(false)
                .create()
                .map_err(|e| e.to_string())?;
            self.setpoint_tx = Some(tx);
        }
        self.setpoint_seq += 1;
        let sp = Setpoint {
            seq: self.setpoint_seq,
            ..*setpoint
        };
        match &self.setpoint_tx {
            Some(tx) => tx.publish(&sp).map_err(|e| e.to_string()),
            None => Err("no setpoint publisher".into()),
        }
    }

    /// Publishes `pose` (`[x, y, theta]`, measured now) on the instance's pose service, as an
    /// external localisation would: a hardware bridge takes it as its pose.
    pub fn publish_pose(&mut self, pose: [f64; 3]) -> Result<(), String> {
        if self.pose_tx.is_none() {
            let tx = PosePublisher::builder(&self._node, &self.ipc)
                .create()
                .map_err(|e| e.to_string())?;
            self.pose_tx = Some(tx);
        }
        self.pose_seq += 1;
        let sample = PoseSample {
            seq: self.pose_seq,
            t_measured_ns: rtdrive_rt::monotonic_now_ns(),
            x: pose[0],
            y: pose[1],
            theta: pose[2],
            flags: PoseSample::VALID,
            ..Default::default()
        };
        match &self.pose_tx {
            Some(tx) => tx.publish(&sample).map_err(|e| e.to_string()),
            None => Err("no pose publisher".into()),
        }
    }

    /// Polls until a controller status arrives whose `pid` is `pid` (any pid if `None`), or
    /// `timeout` passes, or `give_up()` says to stop waiting.
    pub fn wait_for_controller(
        &mut self,
        pid: Option<u32>,
        timeout: Duration,
        mut give_up: impl FnMut() -> bool,
    ) -> Option<ControllerStatus> {
        let until = Instant::now() + timeout;
        loop {
            self.poll();
            if let Some(s) = self.controller {
                if pid.is_none_or(|p| s.pid == p) {
                    return Some(s);
                }
            }
            if Instant::now() >= until || give_up() {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The plant's tick rate from its last two statuses (Hz), when it can be told.
    pub fn plant_tick_rate(&self) -> Option<f64> {
        let (a, b) = (self.previous_plant?, self.plant?);
        let dt = b.t_ns.checked_sub(a.t_ns)? as f64 * 1e-9;
        (dt > 0.0 && b.ticks > a.ticks).then(|| (b.ticks - a.ticks) as f64 / dt)
    }
}

/// The estimates of a status (`[wheel radius, axle length, mass, inertia]`, NaN where the law
/// does not estimate the parameter) by their `[estimate]` key, without the absent ones.
pub fn status_estimates(estimates: &[f64; 4]) -> impl Iterator<Item = (EstimateKey, f64)> + '_ {
    EstimateKey::ALL
        .into_iter()
        .zip(estimates.iter().copied())
        .filter(|(_, v)| !v.is_nan())
}

/// The estimates of a status, labelled, without the ones the law does not have; one the
/// loader would refuse as an `[estimate]` value is marked `(not physical)`.
pub fn estimates_text(estimates: &[f64; 4]) -> String {
    status_estimates(estimates)
        .map(|(k, v)| {
            let mark = if k.check(v).is_ok() {
                ""
            } else {
                " (not physical)"
            };
            format!("{} {}{mark}", k.symbol(), num(v))
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// One line of progress from the newest statuses.
pub fn status_text(
    c: Option<&ControllerStatus>,
    p: Option<&PlantStatus>,
    duration_s: Option<f64>,
) -> String {
    let mut parts = Vec::new();
    match c {
        Some(c) => {
            parts.push(operating_text(c));
            let t = match duration_s {
                Some(d) => format!("t {:.2}/{} s", c.sim_time_s, num(d)),
                None => format!("t {:.2} s", c.sim_time_s),
            };
            parts.push(t);
            if c.error_norm.is_finite() {
                parts.push(format!("error {}", num(c.error_norm)));
            }
            parts.push(format!("{:.1} Hz", c.rate_hz));
            parts.push(format!(
                "{} cycles, {} misses, {} stale",
                c.cycles, c.misses, c.stale
            ));
            parts.push(format!("wake p99 {:.1} us", c.wake_p99_ns as f64 / 1e3));
            let e = estimates_text(&c.estimates);
            if !e.is_empty() {
                parts.push(e);
            }
        }
        None => parts.push("waiting for the controller".into()),
    }
    match p {
        Some(p) => parts.push(format!(
            "plant {} ticks, {} late, {} watchdog, e2e p99 {:.1} us",
            p.ticks,
            p.late_commands,
            p.watchdog_trips,
            p.e2e_p99_ns as f64 / 1e3
        )),
        None => parts.push("waiting for the plant".into()),
    }
    parts.join(" | ")
}

/// The operating state of a status in a few words: `held`, `active`, `stopping`,
/// `FAULT bus_lost`, with `(output failed)` when an output stopped.
pub fn operating_text(c: &ControllerStatus) -> String {
    let state = match c.operating() {
        Ok(OperatingState::Fault) => format!(
            "FAULT {}",
            c.fault().unwrap_or(FaultCause::DriveFault).as_str()
        ),
        Ok(s) => s.as_str().to_string(),
        Err(_) => "unknown state".into(),
    };
    if c.flags & ControllerStatus::OUTPUT_FAILED != 0 {
        format!("{state} (output failed)")
    } else {
        state
    }
}

/// The progress display on stderr.
pub struct StatusLine {
    tty: bool,
    every: Duration,
    last: Option<Instant>,
    drawn: bool,
}

impl StatusLine {
    pub fn new(live: bool) -> StatusLine {
        let tty = live && std::io::stderr().is_terminal();
        StatusLine {
            tty,
            every: if tty {
                Duration::from_millis(100)
            } else {
                Duration::from_secs(1)
            },
            last: None,
            drawn: false,
        }
    }

    /// Shows `text` if it is time to (redrawn in place on a terminal).
    pub fn show(&mut self, text: &str) {
        if self.last.is_some_and(|t| t.elapsed() < self.every) {
            return;
        }
        self.last = Some(Instant::now());
        let mut err = std::io::stderr().lock();
        if self.tty {
            let width = terminal_width().unwrap_or(160).saturating_sub(1);
            let line: String = text.chars().take(width).collect();
            let _ = write!(err, "\r\x1b[2K{line}");
            self.drawn = true;
        } else {
            let _ = writeln!(err, "{text}");
        }
        let _ = err.flush();
    }

    /// Erases the drawn line (before other output).
    pub fn clear(&mut self) {
        if self.drawn {
            let _ = write!(std::io::stderr(), "\r\x1b[2K");
            self.drawn = false;
        }
    }
}

impl Drop for StatusLine {
    fn drop(&mut self) {
        self.clear();
    }
}

fn terminal_width() -> Option<usize> {
    // SAFETY: TIOCGWINSZ writes a winsize into the pointed-to struct.
    unsafe {
        let mut ws: libc::winsize = std::mem::zeroed();
        (libc::ioctl(libc::STDERR_FILENO, libc::TIOCGWINSZ, &mut ws) == 0 && ws.ws_col > 0)
            .then_some(ws.ws_col as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_line_names_progress_and_health() {
        let c = ControllerStatus {
            cycles: 1200,
            misses: 1,
            stale: 2,
            sim_time_s: 1.2,
            error_norm: 0.5,
            rate_hz: 999.96,
            wake_p99_ns: 38_100,
            estimates: [101.0, f64::NAN, f64::NAN, f64::NAN],
            ..Default::default()
        };
        let p = PlantStatus {
            ticks: 1201,
            late_commands: 3,
            e2e_p99_ns: 52_000,
            ..Default::default()
        };
        assert_eq!(
            status_text(Some(&c), Some(&p), Some(25.0)),
            "held | t 1.20/25 s | error 0.5 | 1000.0 Hz | 1200 cycles, 1 misses, 2 stale | wake p99 \
             38.1 us | R̂ 101 | plant 1201 ticks, 3 late, 0 watchdog, e2e p99 52.0 us"
        );
        let faulted = ControllerStatus {
            operating_state: OperatingState::Fault as u32,
            fault_cause: FaultCause::BusLost as u32,
            flags: ControllerStatus::OUTPUT_FAILED,
            ..c
        };
        assert!(status_text(Some(&faulted), None, None)
            .starts_with("FAULT bus_lost (output failed) | t 1.20 s"));
        assert_eq!(
            status_text(None, None, None),
            "waiting for the controller | waiting for the plant"
        );
    }

    #[test]
    fn estimates_the_loader_would_refuse_are_marked_not_physical() {
        assert_eq!(
            estimates_text(&[f64::NAN, f64::NAN, 43.1, -3.5]),
            "m̂ 43.1 Î -3.5 (not physical)"
        );
        assert_eq!(estimates_text(&[f64::NAN; 4]), "");
    }
}
