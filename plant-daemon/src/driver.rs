//! The plant's iceoryx2 transport: the loop thread's ports behind [`PlantTransport`].
//!
//! The loop itself — the clocks, the listen window, the tick — is
//! [`rtdrive_loop::plant_loop::PlantLoop`], shared with the bench's socket loops; this module is
//! only how states and commands cross iceoryx2 (`docs/runtime.md`, "Services"): on the paired
//! controller's real-time services `rtdrive/<instance>/rt/<pairing>/…`, which the loop thread
//! joins when the controller's pairing changes ([`PlantTransport::repair`]), and a copy of every
//! state to the telemetry thread. The command wait
//! is [`Listener::wait_until`], a `ppoll` on the listener's socket with a high-resolution
//! timeout: iceoryx2's own `wait_timeout` rounds its socket timeout to the kernel's jiffy (4 ms
//! at `CONFIG_HZ=250`).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use rtdrive_ipc::{
    CommandSubscriber, IpcConfig, IpcNode, Listener, NotifyError, OpenError, Pairing, PublishError,
    ReceiveError, ServiceKind, StatePublisher, StateSample, WaitError, Wake as IpcWake,
    WheelTorqueCommand,
};
use rtdrive_loop::controller::UNPAIRED;
use rtdrive_loop::transport::{PlantTransport, Wake};
use rtdrive_rt::Producer;

/// What the plant's iceoryx2 ports can fail with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum IpcError {
    /// Publishing the state failed.
    #[error(transparent)]
    Publish(#[from] PublishError),
    /// Notifying the state event failed.
    #[error(transparent)]
    Notify(#[from] NotifyError),
    /// Receiving commands failed.
    #[error(transparent)]
    Receive(#[from] ReceiveError),
    /// Waiting on the command event failed (other than by a signal).
    #[error(transparent)]
    Wait(#[from] WaitError),
}

/// The pair's real-time ports: the state to the controller, its commands and their wake-up.
pub struct PairPorts {
    /// Publishes [`StateSample`]s and notifies the state event.
    pub state_tx: StatePublisher,
    /// Receives commands.
    pub cmd_rx: CommandSubscriber,
    /// Wakes on the command event.
    pub cmd_wake: Listener,
}

impl PairPorts {
    /// Opens the pair's three ports on `node`; `rt` is the instance's config for the pairing
    /// ([`IpcConfig::rt`]).
    pub fn open(node: &IpcNode, rt: &IpcConfig) -> Result<Self, OpenError> {
        Ok(PairPorts {
            state_tx: StatePublisher::create(node, rt)?,
            cmd_rx: CommandSubscriber::create(node, rt)?,
            cmd_wake: Listener::create(node, rt, ServiceKind::Command)?,
        })
    }
}

/// The pairing the loop thread is asked to take and the one it took, shared with the thread
/// that watches the runtime directory (`docs/runtime.md`, "Services").
#[derive(Debug)]
pub struct PairingSlot {
    /// The pairing asked for ([`UNPAIRED`]: none); written by the watcher.
    pub wanted: AtomicU64,
    /// The pairing whose services the loop thread joined ([`UNPAIRED`]: none).
    pub joined: AtomicU64,
    /// Times joining a pair's services failed.
    pub join_failures: AtomicU64,
}

impl Default for PairingSlot {
    fn default() -> Self {
        PairingSlot {
            wanted: AtomicU64::new(UNPAIRED),
            joined: AtomicU64::new(UNPAIRED),
            join_failures: AtomicU64::new(0),
        }
    }
}

/// The loop thread's ports. Create them on the loop thread (they are not `Send`).
///
/// The state goes to the telemetry thread too (a wait-free ring: it republishes it on
/// `rtdrive/<instance>/telemetry/state`), and to the paired controller's real-time service when
/// paired. Unpaired, no command arrives and the command wait sleeps to its deadline.
pub struct LoopPorts {
    pair: Option<(u64, PairPorts)>,
    /// The origin the core accepts.
    origin: u64,
    slot: Arc<PairingSlot>,
    telemetry: Producer<StateSample>,
    ipc: IpcConfig,
    /// Command gaps of the pairs left.
    gaps_before: u64,
    /// The test hook that stalls this thread alone ([`rtdrive_edge::test_hook`]), if armed.
    pub stall: Option<rtdrive_edge::test_hook::StallHook>,
    /// The test hook that writes down this thread's system calls beyond the cycle's
    /// ([`rtdrive_edge::test_hook::SyscallWatch`]), if armed.
    pub syscalls: Option<rtdrive_edge::test_hook::SyscallWatch>,
    // Declared last: dropped after the ports.
    node: IpcNode,
}

impl LoopPorts {
    /// The ports of the loop thread on its `node` for `ipc`'s instance, unpaired: they join a
    /// pair's services when `slot` asks for it, at the next tick.
    pub fn new(
        node: IpcNode,
        ipc: &IpcConfig,
        slot: Arc<PairingSlot>,
        telemetry: Producer<StateSample>,
    ) -> Self {
        LoopPorts {
            pair: None,
            origin: UNPAIRED,
            slot,
            telemetry,
            ipc: ipc.clone(),
            gaps_before: 0,
            stall: None,
            syscalls: None,
            node,
        }
    }

    /// Joins the services of `pairing` now (before the loop: a plant that starts beside a
    /// running controller). Returns the origin the core must accept.
    pub fn pair_now(&mut self) -> Result<u64, OpenError> {
        let wanted = self.slot.wanted.load(Ordering::Acquire);
        if wanted != UNPAIRED {
            self.join(wanted)?;
        }
        Ok(self.origin)
    }

    /// The thread's node (a backend creates its own ports on it).
    pub fn node(&self) -> &IpcNode {
        &self.node
    }

    fn join(&mut self, pairing: u64) -> Result<(), OpenError> {
        if let Some((_, old)) = self.pair.take() {
            self.gaps_before += old.cmd_rx.stats().missed;
        }
        self.origin = pairing;
        let ports = PairPorts::open(&self.node, &self.ipc.rt(Pairing(pairing)))?;
        self.pair = Some((pairing, ports));
        self.slot.joined.store(pairing, Ordering::Release);
        Ok(())
    }
}

impl PlantTransport for LoopPorts {
    type Error = IpcError;

    fn publish_state(&mut self, state: &StateSample) -> Result<(), IpcError> {
        if let Some(hook) = &self.stall {
            hook.check();
        }
        // The watch counts cycles with a controller paired: its ports connect before it starts.
        if let (Some(watch), Some(_)) = (&mut self.syscalls, &self.pair) {
            watch.check();
        }
        // Telemetry is best effort: a full ring drops this state for the readers, counted.
        self.telemetry.push(*state);
        match &self.pair {
            Some((_, p)) => Ok(p.state_tx.publish(state)?),
            None => Ok(()),
        }
    }

    fn notify_state(&mut self) -> Result<(), IpcError> {
        if let Some((_, p)) = &self.pair {
            p.state_tx.notify()?;
        }
        Ok(())
    }

    fn next_command(&mut self) -> Result<Option<WheelTorqueCommand>, IpcError> {
        match &mut self.pair {
            Some((_, p)) => Ok(p.cmd_rx.try_receive()?),
            None => Ok(None),
        }
    }

    fn wait_for_command_until(&mut self, deadline_ns: u64) -> Result<Wake, IpcError> {
        let Some((_, p)) = &self.pair else {
            // Unpaired: nothing can come; sleep to the deadline (a signal ends it early).
            return Ok(sleep_until(deadline_ns));
        };
        match p.cmd_wake.wait_until(deadline_ns) {
            Ok(IpcWake::Notified { .. }) => Ok(Wake::Ready),
            Ok(IpcWake::TimedOut) => Ok(Wake::TimedOut),
            Err(WaitError::Interrupted { .. }) => Ok(Wake::Interrupted),
            Err(e) => Err(e.into()),
        }
    }

    fn command_seq_gaps(&self) -> u64 {
        self.gaps_before
            + self
                .pair
                .as_ref()
                .map_or(0, |(_, p)| p.cmd_rx.stats().missed)
    }

    fn repair(&mut self) -> Option<u64> {
        let wanted = self.slot.wanted.load(Ordering::Relaxed);
        if wanted == self.origin {
            return None;
        }
        if wanted == UNPAIRED {
            // The controller is gone: its commands count no more. Its services stay joined
            // (nobody else can be on them, and leaving costs system calls for nothing).
            self.origin = UNPAIRED;
            self.slot.joined.store(UNPAIRED, Ordering::Release);
            return Some(UNPAIRED);
        }
        if self.pair.as_ref().is_some_and(|(p, _)| *p == wanted) {
            self.origin = wanted;
            self.slot.joined.store(wanted, Ordering::Release);
            return Some(wanted);
        }
        // A new controller: join its services (a peer's start: the one time this thread opens
        // ports after its start, at the cost of the file-system work that takes).
        if self.join(wanted).is_err() {
            self.slot.join_failures.fetch_add(1, Ordering::Relaxed);
            // Until the watcher asks again, nothing is applied.
            self.origin = wanted;
            self.pair = None;
            self.slot.joined.store(UNPAIRED, Ordering::Release);
            return Some(UNPAIRED);
        }
        Some(wanted)
    }
}

/// Sleeps until `CLOCK_MONOTONIC` reaches `deadline_ns` (`clock_nanosleep`, absolute).
fn sleep_until(deadline_ns: u64) -> Wake {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: a valid timespec; no remainder is asked for with TIMER_ABSTIME.
    let rc = unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            core::ptr::null_mut(),
        )
    };
    if rc == libc::EINTR {
        Wake::Interrupted
    } else {
        Wake::TimedOut
    }
}

/// The product's plant loop: the shared loop over iceoryx2.
pub type PlantLoop<B> = rtdrive_loop::plant_loop::PlantLoop<B, LoopPorts>;

/// A fault that ends the product's plant loop.
pub type LoopError = rtdrive_loop::plant_loop::LoopError<IpcError>;
