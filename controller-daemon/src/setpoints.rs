//! The controller's setpoint thread: what other processes send, and what they may read.
//!
//! # Overview
//!
//! The real-time thread's ports are on the pair's services only (`rtdrive/<instance>/rt/
//! <pairing>/…`); no other process's port ever connects to them. This thread, on its own node
//! and at normal priority, is where other processes meet the controller:
//!
//! * it receives `rtdrive/<instance>/setpoint` every millisecond, with the publisher port each
//!   setpoint came from, and hands it to the cycle through [`SetpointFeed`]: targets at most at
//!   `[controller] setpoint_rate_hz` per publisher (the newest wins), operator commands (`stop`,
//!   `resume`, `reset`) all of them, in order. A publisher that sends targets faster is counted
//!   and logged once a second;
//! * it republishes every command the cycle published on `rtdrive/<instance>/telemetry/command`
//!   (same payload, same type name) for clients, gateways and recorders.
//!
//! A port that cannot be created (another process holds every slot of a public service) is
//! retried every second and logged once: the loop runs on, held as it started.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rtdrive_ipc::{
    node_name, open_node, CommandPublisher, IpcConfig, Role, SetpointSubscriber, WheelTorqueCommand,
};
use rtdrive_loop::inlet::{FeedCounters, SetpointFeed};
use rtdrive_rt::{monotonic_now_ns, Consumer};

/// How often the thread receives and republishes.
const ROUND: Duration = Duration::from_millis(1);
/// Rounds between two attempts to create a port that failed.
const RETRY_EVERY: u32 = 1000;
/// Setpoints taken per round at most (every publisher's queue twice over), which bounds a round
/// against a publisher that sends as fast as it can.
const DRAIN_LIMIT: usize = 2 * 8 * 16;

/// What the thread did, for the controller's report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SetpointThreadCounters {
    /// The feed's counts (received, taken, superseded by a flood, operator commands).
    pub feed: FeedCounters,
    /// Commands republished on `telemetry/command`.
    pub commands_published: u64,
    /// Commands the ring had no room for (the thread fell behind).
    pub commands_dropped: u64,
    /// Seconds in which some publisher flooded (its targets were superseded).
    pub flood_seconds: u64,
}

/// Starts the setpoint thread; it ends once `done` is raised.
pub fn spawn(
    ipc: IpcConfig,
    mut feed: SetpointFeed,
    rate_hz: f64,
    mut commands: Consumer<WheelTorqueCommand>,
    done: Arc<AtomicBool>,
) -> std::io::Result<std::thread::JoinHandle<SetpointThreadCounters>> {
    std::thread::Builder::new()
        .name("rtdrive-ctl-setpoints".into())
        .spawn(move || {
            let mut counters = SetpointThreadCounters::default();
            let name = match ipc.instance_name() {
                Ok(i) => format!("{}-setpoints", node_name(Role::Controller, &i)),
                Err(_) => "rtdrive-controller-setpoints".into(),
            };
            let node = match open_node(&ipc, &name) {
                Ok(n) => Some(n),
                Err(e) => {
                    crate::log!("error: no setpoints, no command telemetry: {e}");
                    None
                }
            };
            let mut rx: Option<SetpointSubscriber> = None;
            let mut tx: Option<CommandPublisher> = None;
            let (mut rx_warned, mut tx_warned) = (false, false);
            let mut round: u32 = 0;
            let mut second = Instant::now();
            while !done.load(Ordering::Acquire) {
                if let (Some(node), true) = (&node, round.is_multiple_of(RETRY_EVERY)) {
                    if rx.is_none() {
                        match SetpointSubscriber::create(node, &ipc) {
                            Ok(s) => {
                                if rx_warned {
                                    crate::log!("setpoints are received again");
                                }
                                rx = Some(s);
                            }
                            Err(e) if !rx_warned => {
                                rx_warned = true;
                                crate::log!(
                                    "error: cannot receive setpoints ({e}); retrying every \
                                     second (no operator's command reaches the loop meanwhile)"
                                );
                            }
                            Err(_) => {}
                        }
                    }
                    if tx.is_none() {
                        match CommandPublisher::create(node, &ipc) {
                            Ok(p) => tx = Some(p),
                            Err(e) if !tx_warned => {
                                tx_warned = true;
                                crate::log!(
                                    "warning: no command telemetry yet ({e}); retrying every \
                                     second"
                                );
                            }
                            Err(_) => {}
                        }
                    }
                }
                if let Some(rx) = &mut rx {
                    for _ in 0..DRAIN_LIMIT {
                        match rx.try_receive_with_origin() {
                            Ok(Some((sp, from))) => {
                                feed.offer(sp, from.publisher, monotonic_now_ns())
                            }
                            Ok(None) => break,
                            Err(_) => break,
                        }
                    }
                }
                feed.flush(monotonic_now_ns());
                commands.drain(|c| match &tx {
                    Some(p) if p.publish_and_notify(&c).is_ok() => counters.commands_published += 1,
                    _ => counters.commands_dropped += 1,
                });
                if second.elapsed() >= Duration::from_secs(1) {
                    second = Instant::now();
                    let floods = feed.floods();
                    if !floods.is_empty() {
                        counters.flood_seconds += 1;
                    }
                    for f in floods {
                        crate::log!(
                            "warning: setpoint flood: publisher {:x} (pid {}) sent {} targets in \
                             the last second, {} taken (at most {rate_hz} Hz per publisher, the \
                             newest first), {} superseded",
                            f.publisher,
                            f.sender_pid,
                            f.received,
                            f.received - f.superseded,
                            f.superseded
                        );
                    }
                }
                round = round.wrapping_add(1);
                std::thread::sleep(ROUND);
            }
            counters.commands_dropped += commands.dropped();
            counters.feed = feed.counters();
            drop((rx, tx));
            drop(node);
            counters
        })
}
