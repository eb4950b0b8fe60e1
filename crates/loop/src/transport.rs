//! What the loop needs of a transport, and nothing more.
//!
//! # Overview
//!
//! The controller cycle and the plant loop are written once, against two small traits:
//!
//! | trait | implemented by | operations |
//! | --- | --- | --- |
//! | [`ControllerTransport`] | the controller daemon (iceoryx2), the bench's socket loops, replay | newest state, next state, next setpoint, publish command, wait for a state |
//! | [`PlantTransport`] | the plant daemon (iceoryx2), the bench's socket loops | publish state, notify, next command, wait for a command |
//!
//! Every operation but the two waits returns at once. A wait blocks until input may be pending
//! or an absolute `CLOCK_MONOTONIC` deadline passes — never by spinning: under `SCHED_FIFO`
//! a spinning thread is throttled by the kernel (~50 ms lost per second). The loops' bounded
//! poll windows (`docs/runtime.md`, "Poll windows") call the non-blocking operations in a
//! loop instead of waiting, for a few tens of µs a period, never through a wait.
//!
//! # Why
//!
//! The rules of `docs/runtime.md` (fresh, stale, invalid; on time, late, missing; the watchdog;
//! the listen window) decide what a benchmark of two transports measures. If each transport
//! carried its own copy of them, the copies would drift and the comparison would compare rules,
//! not transports. With the rules here once, two transports that pass the same payloads make the
//! same decisions by construction; what differs is only what these traits hide.
//!
//! The traits are shaped for what the loop grows into: a controller released by the state
//! itself waits with [`ControllerTransport::wait_for_state_until`]; a state that reports how many
//! older ones it replaced ([`Newest::skipped`]) lets the cycle act on the newest after a stall and
//! count the rest; payloads carry everything else (a plant's incarnation, a controller announcing
//! that it leaves), so no transport needs to know about them.

use rtdrive_ipc::{Setpoint, StateSample, WheelTorqueCommand};

/// How a wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Input may be pending: take it with the non-blocking calls.
    Ready,
    /// The deadline passed with nothing pending.
    TimedOut,
    /// A signal interrupted the wait: check the shutdown flag, then wait again.
    Interrupted,
}

/// The newest of the values pending, and how many older ones it replaced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Newest<T> {
    /// The newest value.
    pub value: T,
    /// Older values taken off the queue with it and discarded.
    pub skipped: u32,
}

/// A transport error: small, `Copy` (the loop threads never allocate or format), displayable
/// by the non-RT side.
pub trait TransportError: std::error::Error + Copy + Send + Sync + 'static {}

impl<E: std::error::Error + Copy + Send + Sync + 'static> TransportError for E {}

/// The controller's end: receives states and setpoints, publishes commands.
pub trait ControllerTransport {
    /// What can go wrong.
    type Error: TransportError;

    /// Takes every pending state and returns the newest (`None` when nothing is pending).
    fn take_newest_state(&mut self) -> Result<Option<Newest<StateSample>>, Self::Error>;

    /// Takes the oldest pending state (lockstep handles every state in order).
    fn next_state(&mut self) -> Result<Option<StateSample>, Self::Error>;

    /// Takes the oldest pending setpoint.
    fn next_setpoint(&mut self) -> Result<Option<Setpoint>, Self::Error>;

    /// Publishes a command and wakes the plant.
    fn publish_command(&mut self, command: &WheelTorqueCommand) -> Result<(), Self::Error>;

    /// Blocks until a state may be pending or `CLOCK_MONOTONIC` reaches `deadline_ns`.
    fn wait_for_state_until(&mut self, deadline_ns: u64) -> Result<Wake, Self::Error>;

    /// The clock the cycle judges a state's age by (`CLOCK_MONOTONIC` ns), read once per
    /// cycle right after the state is taken. Live transports keep the default; a replay
    /// returns the instant the recorded cycle read, so the same stale/fresh decisions follow.
    /// (Compute time and publish stamps are measurements, not decision inputs: they always
    /// read the real clock.)
    fn clock_ns(&mut self) -> u64 {
        rtdrive_rt::monotonic_now_ns()
    }
}

/// The plant's end: publishes states, receives commands.
pub trait PlantTransport {
    /// What can go wrong.
    type Error: TransportError;

    /// Publishes a state (not yet waking the controller: see [`notify_state`](Self::notify_state)).
    fn publish_state(&mut self, state: &StateSample) -> Result<(), Self::Error>;

    /// Wakes the controller for the state just published. Transports whose publish already
    /// wakes the receiver (a datagram socket) do nothing here.
    fn notify_state(&mut self) -> Result<(), Self::Error>;

    /// Takes the oldest pending command.
    fn next_command(&mut self) -> Result<Option<WheelTorqueCommand>, Self::Error>;

    /// Blocks until a command may be pending or `CLOCK_MONOTONIC` reaches `deadline_ns`.
    fn wait_for_command_until(&mut self, deadline_ns: u64) -> Result<Wake, Self::Error>;

    /// Commands the transport saw go missing (gaps in the controller's command `seq`), when
    /// it can tell; 0 otherwise.
    fn command_seq_gaps(&self) -> u64 {
        0
    }

    /// Called once per tick, before the tick: a transport whose controller changed (a new
    /// pairing, or its controller gone) joins the new pair's services and returns the origin
    /// the core must now accept ([`crate::plant::PlantCore::pair_with`]). Transports that are
    /// their own pair keep the default: nothing changes.
    fn repair(&mut self) -> Option<u64> {
        None
    }
}
