//! The plant's telemetry thread: what other processes may read, and whom the loop pairs with.
//!
//! # Overview
//!
//! The loop thread's real-time ports are on the paired controller's services only
//! (`rtdrive/<instance>/rt/<pairing>/…`): no other process's port ever connects to them, so no
//! other process's coming and going costs the loop a system call. This thread does the rest, on
//! its own node:
//!
//! * every state the loop published comes through a wait-free ring and is republished on
//!   `rtdrive/<instance>/telemetry/state` (same payload, same type name) for clients, gateways
//!   and live views, with a wake-up on its event;
//! * from the same states it keeps the robot's odometry — the pose, twist and wheel speeds of
//!   the newest state, and wheel positions integrated from every state's wheel speeds — and
//!   publishes it on `rtdrive/<instance>/telemetry/odometry` at `[plant] odometry_hz`
//!   ([`OdometryTrack`]): the loop pays nothing for it beyond the copy into the ring;
//! * every 10 ms it looks at the instance's `pairing.json` (a `stat`, and a read when it
//!   changed), every millisecond at the controller that wrote it: a controller that runs is the pairing the
//!   loop joins at its next tick, one whose process is gone leaves the loop unpaired (its
//!   commands are applied no more, whoever sends them on its services).
//!
//! Telemetry is best effort: a full ring or a failed publish loses samples for the readers,
//! counted, and never slows the loop.

use std::os::unix::fs::MetadataExt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use rtdrive_edge::runtime::{InstanceDir, PairingRecord};
use rtdrive_ipc::{
    node_name, open_node, IpcConfig, Odometry, OdometryPublisher, Role, StatePublisher, StateSample,
};
use rtdrive_loop::controller::UNPAIRED;
use rtdrive_rt::Consumer;

use crate::driver::PairingSlot;
use crate::monitor::log;

/// How often the thread drains the ring and republishes.
const ROUND: Duration = Duration::from_millis(1);
/// Rounds between two looks at the pairing file.
const WATCH_EVERY: u32 = 10;
/// Rounds between two attempts to create a telemetry publisher that failed.
const RETRY_EVERY: u32 = 1000;

/// What the thread did, for the plant's report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct TelemetryCounters {
    /// States republished on `telemetry/state`.
    pub states_published: u64,
    /// States the ring had no room for (the thread fell behind).
    pub states_dropped: u64,
    /// Publishes that failed.
    pub publish_errors: u64,
    /// Pairings taken (a controller started).
    pub pairings: u64,
    /// Times the paired controller's process was found gone.
    pub controllers_gone: u64,
    /// Odometry samples published on `telemetry/odometry`.
    pub odometry_published: u64,
}

/// The robot's odometry, kept from the stream of states: wheel positions integrated from the
/// wheel speeds (trapezoidal over plant time), the rest the newest state's.
///
/// Pure and allocation-free, so the integration is tested without a plant.
#[derive(Debug, Clone, Default)]
pub struct OdometryTrack {
    last: Option<StateSample>,
    /// Right, left wheel angle since the first state, rad.
    position: [f64; 2],
    states: u64,
    lost: u64,
}

impl OdometryTrack {
    /// Takes one state.
    pub fn take(&mut self, s: &StateSample) {
        let wheels = s.has(StateSample::VALID_WHEELS)
            && s.wheel_speed_r.is_finite()
            && s.wheel_speed_l.is_finite();
        if let Some(p) = &self.last {
            let dt = s.sim_time_s - p.sim_time_s;
            // A state of another incarnation or from the past starts a new step; a step of
            // more than a second is a pause, not motion known from two speeds.
            if wheels && p.incarnation == s.incarnation && dt > 0.0 && dt <= 1.0 {
                self.position[0] += 0.5 * (p.wheel_speed_r + s.wheel_speed_r) * dt;
                self.position[1] += 0.5 * (p.wheel_speed_l + s.wheel_speed_l) * dt;
            }
        }
        self.states += 1;
        if wheels {
            self.last = Some(*s);
        }
    }

    /// Counts states the ring lost (the next step bridges them).
    pub fn take_lost(&mut self, lost: u64) {
        self.lost += lost;
    }

    /// The odometry at the newest state (`None` before a state with wheel speeds).
    pub fn odometry(&self) -> Option<Odometry> {
        self.last
            .map(|s| Odometry::of(&s, self.position, self.states, self.lost))
    }
}

/// Publishes the newest odometry at most `hz` times a second, by the states' stamps.
struct OdometryOut {
    publisher: Option<OdometryPublisher>,
    period_ns: u64,
    next_ns: u64,
    seq: u64,
}

impl OdometryOut {
    fn new(hz: f64) -> Self {
        OdometryOut {
            publisher: None,
            period_ns: (1e9 / hz).round().max(1.0) as u64,
            next_ns: 0,
            seq: 0,
        }
    }

    /// Publishes `track`'s odometry if its state is due.
    fn offer(&mut self, track: &OdometryTrack, c: &mut TelemetryCounters) {
        let Some(mut o) = track.odometry() else {
            return;
        };
        if o.t_state_ns < self.next_ns {
            return;
        }
        // The next one a period on (on the grid, so the rate holds however states fall); after
        // a pause, or at the first, a period from this one.
        self.next_ns = if self.next_ns == 0 || o.t_state_ns - self.next_ns >= self.period_ns {
            o.t_state_ns + self.period_ns
        } else {
            self.next_ns + self.period_ns
        };
        let Some(p) = &self.publisher else {
            return;
        };
        self.seq += 1;
        o.seq = self.seq;
        match p.publish_and_notify(&o) {
            Ok(()) => c.odometry_published += 1,
            Err(_) => c.publish_errors += 1,
        }
    }
}

/// Watches the pairing file and the controller that wrote it.
pub struct PairingWatch {
    runtime: InstanceDir,
    slot: Arc<PairingSlot>,
    /// `(inode, mtime ns, length)` of the file last read.
    seen: Option<(u64, i64, u64)>,
    record: Option<PairingRecord>,
    counters: TelemetryCounters,
    /// Rounds the loop has not joined the wanted pairing.
    unjoined_rounds: u32,
}

impl PairingWatch {
    /// A watch of `runtime`'s pairing file for the loop's `slot`.
    pub fn new(runtime: InstanceDir, slot: Arc<PairingSlot>) -> Self {
        PairingWatch {
            runtime,
            slot,
            seen: None,
            record: None,
            counters: TelemetryCounters::default(),
            unjoined_rounds: 0,
        }
    }

    /// One look: reads the file if it changed, and asks the loop for the pairing of a
    /// controller that runs (or for none).
    pub fn check(&mut self) {
        self.look_at_file();
        self.check_controller();
    }

    /// Reads the pairing file if it changed (a `stat`, and a read when it did).
    fn look_at_file(&mut self) {
        let meta = std::fs::symlink_metadata(self.runtime.pairing_path()).ok();
        let key = meta.map(|m| (m.ino(), m.mtime_nsec() + m.mtime() * 1_000_000_000, m.len()));
        if key != self.seen {
            self.seen = key;
            self.record = match self.runtime.pairing() {
                Ok(r) => r,
                Err(e) => {
                    log(format_args!("warning: {e}: not paired with any controller"));
                    None
                }
            };
        }
    }

    /// Asks the loop for the pairing of the controller last read if its process runs (one read
    /// of `/proc/<pid>/stat`), for none otherwise.
    pub fn check_controller(&mut self) {
        let wanted = match &self.record {
            Some(r) if r.controller_alive() => r.pairing().map_or(UNPAIRED, |p| p.0),
            _ => UNPAIRED,
        };
        let before = self.slot.wanted.swap(wanted, Ordering::AcqRel);
        if before != wanted {
            self.unjoined_rounds = 0;
            match &self.record {
                Some(r) if wanted != UNPAIRED => {
                    self.counters.pairings += 1;
                    log(format_args!(
                        "paired with the controller pid {} (pairing {}): its commands only are \
                         applied, on rtdrive/{}/rt/{}/",
                        r.pid,
                        r.pairing,
                        self.instance(),
                        r.pairing
                    ));
                }
                Some(r) => {
                    self.counters.controllers_gone += 1;
                    log(format_args!(
                        "the paired controller pid {} (pairing {}) is gone: no command is \
                         applied until a controller starts",
                        r.pid, r.pairing
                    ));
                }
                None => {}
            }
        } else if wanted != UNPAIRED && self.slot.joined.load(Ordering::Acquire) != wanted {
            self.unjoined_rounds += 1;
            if self.unjoined_rounds == 100 {
                log(format_args!(
                    "error: the loop could not join the controller's services (pairing {:016x}; \
                     {} failures): no command is applied",
                    wanted,
                    self.slot.join_failures.load(Ordering::Relaxed)
                ));
            }
        }
    }

    fn instance(&self) -> String {
        self.runtime
            .path()
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    }
}

/// Starts the telemetry thread; it ends once `done` is raised and the ring is drained.
/// The pairing file is looked at once before it returns, so a plant that starts beside a
/// running controller pairs before its first tick.
pub fn spawn(
    ipc: IpcConfig,
    runtime: InstanceDir,
    slot: Arc<PairingSlot>,
    mut states: Consumer<StateSample>,
    done: Arc<AtomicBool>,
    odometry_hz: f64,
) -> std::io::Result<std::thread::JoinHandle<TelemetryCounters>> {
    let mut watch = PairingWatch::new(runtime, slot);
    watch.check();
    std::thread::Builder::new()
        .name("plant-telemetry".into())
        .spawn(move || {
            let name = match ipc.instance_name() {
                Ok(i) => format!("{}-telemetry", node_name(Role::Plant, &i)),
                Err(_) => "rtdrive-plant-telemetry".into(),
            };
            let node = match open_node(&ipc, &name) {
                Ok(n) => Some(n),
                Err(e) => {
                    log(format_args!("warning: no telemetry: {e}"));
                    None
                }
            };
            let mut publisher: Option<StatePublisher> = None;
            let mut track = OdometryTrack::default();
            let mut odometry = OdometryOut::new(odometry_hz);
            let mut round: u32 = 0;
            let mut failed_once = false;
            loop {
                let ending = done.load(Ordering::Acquire);
                if odometry.publisher.is_none() && round.is_multiple_of(RETRY_EVERY) {
                    if let Some(node) = &node {
                        odometry.publisher = OdometryPublisher::create(node, &ipc).ok();
                    }
                }
                if publisher.is_none() && round.is_multiple_of(RETRY_EVERY) {
                    if let Some(node) = &node {
                        match StatePublisher::create(node, &ipc) {
                            Ok(p) => publisher = Some(p),
                            Err(e) if !failed_once => {
                                failed_once = true;
                                log(format_args!(
                                    "warning: no state telemetry yet ({e}); retrying every second"
                                ));
                            }
                            Err(_) => {}
                        }
                    }
                }
                let c = &mut watch.counters;
                states.drain(|s| {
                    match &publisher {
                        Some(p) => match p.publish_and_notify(&s) {
                            Ok(()) => c.states_published += 1,
                            Err(_) => c.publish_errors += 1,
                        },
                        None => c.publish_errors += 1,
                    }
                    track.take(&s);
                    odometry.offer(&track, c);
                });
                let dropped = states.dropped();
                track.take_lost(dropped - c.states_dropped);
                c.states_dropped = dropped;
                if ending {
                    break;
                }
                // The controller's process every round (a crashed one's commands count no more
                // within a millisecond), the file every WATCH_EVERY rounds.
                if round.is_multiple_of(WATCH_EVERY) {
                    watch.check();
                } else {
                    watch.check_controller();
                }
                round = round.wrapping_add(1);
                std::thread::sleep(ROUND);
            }
            drop(publisher);
            drop(node);
            watch.counters
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(t: f64, wr: f64, wl: f64) -> StateSample {
        StateSample {
            t_pub_ns: (t * 1e9) as u64 + 1,
            sim_time_s: t,
            wheel_speed_r: wr,
            wheel_speed_l: wl,
            flags: StateSample::VALID_POSE | StateSample::VALID_WHEELS,
            incarnation: 7,
            ..Default::default()
        }
    }

    #[test]
    fn wheel_positions_are_the_trapezoidal_integral_of_the_wheel_speeds_over_plant_time() {
        let mut t = OdometryTrack::default();
        assert_eq!(t.odometry(), None);
        // Right wheel speeding up linearly (exact under the trapezoid), left constant, 1 kHz.
        for k in 0..=1000 {
            let s = k as f64 * 1e-3;
            t.take(&state(s, 2.0 * s, -1.5));
        }
        let o = t.odometry().unwrap();
        assert!((o.wheel_position_r - 1.0).abs() < 1e-12, "{o:?}");
        assert!((o.wheel_position_l + 1.5).abs() < 1e-12, "{o:?}");
        assert_eq!((o.states, o.states_lost, o.incarnation), (1001, 0, 7));
        assert_eq!(o.sim_time_s, 1.0);
        // A gap the ring lost is bridged by one step and counted; a state without wheel
        // speeds, one from the past and a pause of over a second add nothing.
        t.take_lost(3);
        t.take(&state(1.004, 2.0, -1.5));
        let mut no_wheels = state(1.005, 100.0, 100.0);
        no_wheels.flags = StateSample::VALID_POSE;
        t.take(&no_wheels);
        t.take(&state(0.5, 100.0, 100.0));
        t.take(&state(3.0, 2.0, -1.5));
        let o = t.odometry().unwrap();
        assert!((o.wheel_position_r - 1.008).abs() < 1e-9, "{o:?}");
        assert!((o.wheel_position_l + 1.506).abs() < 1e-9, "{o:?}");
        assert_eq!(o.states_lost, 3);
        assert_eq!(o.sim_time_s, 3.0);
    }

    #[test]
    fn odometry_is_offered_at_its_rate_by_the_states_stamps_without_bursts_after_a_pause() {
        let mut out = OdometryOut::new(50.0);
        let mut c = TelemetryCounters::default();
        let mut t = OdometryTrack::default();
        let mut due = Vec::new();
        // 1 kHz states for 1 s, then a 0.5 s pause, then 0.1 s more.
        let stamps = (0..1000).chain(1500..1600).map(|k| k as f64 * 1e-3);
        for s in stamps {
            t.take(&state(s, 1.0, 1.0));
            let before = out.next_ns;
            out.offer(&t, &mut c);
            if out.next_ns != before {
                due.push(s);
            }
        }
        // Every 20 ms in the first second, the first state after the pause, then every 20 ms.
        assert_eq!(due.len(), 50 + 5, "{due:?}");
        assert!(due[..50]
            .windows(2)
            .all(|w| ((w[1] - w[0]) - 0.02).abs() < 1.5e-3));
        assert!((due[50] - 1.5).abs() < 1e-9, "{due:?}");
        // No publisher in this test: nothing counted as published.
        assert_eq!(c.odometry_published, 0);
    }
}
