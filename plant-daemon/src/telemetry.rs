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
use rtdrive_ipc::{node_name, open_node, IpcConfig, Role, StatePublisher, StateSample};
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
            let mut round: u32 = 0;
            let mut failed_once = false;
            loop {
                let ending = done.load(Ordering::Acquire);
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
                states.drain(|s| match &publisher {
                    Some(p) => match p.publish_and_notify(&s) {
                        Ok(()) => c.states_published += 1,
                        Err(_) => c.publish_errors += 1,
                    },
                    None => c.publish_errors += 1,
                });
                c.states_dropped = states.dropped();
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
