//! The plant's loop: a [`PlantCore`] over any [`PlantTransport`], and the two clocks.
//!
//! # Overview
//!
//! [`PlantLoop`] owns the transport of the loop thread (state out, commands in, a wait for
//! commands) and a [`PlantCore`]. Its per-tick surface is two methods:
//!
//! * [`PlantLoop::drain_commands`] — take every pending command off the subscriber and classify
//!   it with its receive time;
//! * [`PlantLoop::tick`] — advance the core, stamp, publish and notify the state.
//!
//! The two clocks compose them into one *cycle* each, the unit `tests/no_alloc.rs` measures;
//! the runs repeat the cycle until the run ends:
//!
//! * [`PlantLoop::realtime_cycle`] / [`run_realtime`](PlantLoop::run_realtime) — ticks on the
//!   absolute grid `k · period_ns` through [`Ticker`], tick 0 at the first grid point at least
//!   two periods ahead. After the publish it drains the command subscriber without blocking
//!   for at most [`RealtimeTiming::command_poll_ns`] until the answering command is in (the
//!   bounded poll window of `docs/runtime.md`); then it blocks in
//!   [`PlantTransport::wait_for_command_until`] and drains on every wake, so each command is
//!   timestamped on arrival; the window closes at the absolute time `guard_ns` before the next
//!   tick, and the ticker's `clock_nanosleep` sleeps the rest (see [`RealtimeTiming::for_period`]
//!   for the guard). Nothing spins past the poll window. (The iceoryx2 transport waits with a `ppoll` on the
//!   listener's socket: iceoryx2's own `wait_timeout` rounds to the kernel's jiffy, 4 ms at
//!   `CONFIG_HZ=250`.)
//! * [`PlantLoop::lockstep_cycle`] / [`run_lockstep`](PlantLoop::run_lockstep) — no timers:
//!   publish state j, block on the command wait (in chunks of at most 100 ms)
//!   until the command answering j arrives (or `lockstep_timeout` passes: watchdog), advance,
//!   repeat.
//!
//! Both check the shutdown flag once per tick (and in every wake of a wait); once it is raised,
//! the next tick is the last: a normal state, at most a period later, carrying `END_OF_RUN`.
//!
//! After the last state the run is over but the robot may still move: both runs go on
//! [settling](PlantCore::settle) it on the same clock — the controlled stop, nothing
//! published — until it has been at rest for a moment, and only then switch its torque off.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use rtdrive_ipc::{FaultCause, StateSample};
use rtdrive_rt::ticker::TickerError;
use rtdrive_rt::{monotonic_now_ns, Release, Ticker};

use crate::backend::{BackendError, PlantBackend};
use crate::plant::{EndReason, PlantCore};
use crate::timing::{grid_start, RealtimeTiming};
use crate::transport::{PlantTransport, TransportError, Wake};

/// A fault that ends the loop; `E` is the transport's error.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LoopError<E: TransportError> {
    /// The backend failed.
    #[error("backend: {0}")]
    Backend(#[from] BackendError),
    /// The transport failed (publish, receive or wait).
    #[error(transparent)]
    Transport(E),
    /// The ticker could not be built.
    #[error("ticker: {0}")]
    Ticker(#[from] TickerError),
}

/// The loop: transport plus core. See the [module docs](self).
pub struct PlantLoop<B: PlantBackend, T: PlantTransport> {
    core: PlantCore<B>,
    transport: T,
    /// Command poll windows in a row that ended without the command.
    empty_polls: u32,
    /// Ticks since the last command poll window.
    ticks_since_poll: u32,
}

/// After this many command poll windows in a row end without the command (a controller that
/// answers later than the window: released by an offset, or stalled), the plant polls only
/// every [`PROBE_EVERY`]th tick until a window takes the command again.
pub const BACK_OFF_AFTER: u32 = 8;
/// See [`BACK_OFF_AFTER`].
pub const PROBE_EVERY: u32 = 8;

impl<B: PlantBackend, T: PlantTransport> PlantLoop<B, T> {
    /// A loop over a started `core`.
    pub fn new(core: PlantCore<B>, transport: T) -> Self {
        PlantLoop {
            core,
            transport,
            empty_polls: 0,
            ticks_since_poll: 0,
        }
    }

    /// The core.
    pub fn core(&self) -> &PlantCore<B> {
        &self.core
    }

    /// The transport.
    pub fn transport(&self) -> &T {
        &self.transport
    }

    /// Gaps in the controller's command `seq` seen by the transport (queue overflows, or
    /// commands published while the plant was not subscribed).
    pub fn command_seq_gaps(&self) -> u64 {
        self.transport.command_seq_gaps()
    }

    /// Takes every pending command off the subscriber; each is timestamped when taken and must
    /// have beaten `deadline_ns` (see [`PlantCore::on_command`]). Returns how many were taken.
    pub fn drain_commands(&mut self, deadline_ns: u64) -> Result<usize, LoopError<T::Error>> {
        let mut n = 0;
        while let Some(cmd) = self
            .transport
            .next_command()
            .map_err(LoopError::Transport)?
        {
            self.core
                .on_command(&cmd, monotonic_now_ns(), deadline_ns)?;
            n += 1;
        }
        Ok(n)
    }

    /// One tick: advance the core, publish and notify the state. Returns the end of the run when
    /// this state carried `END_OF_RUN`.
    pub fn tick(&mut self, rel: &Release) -> Result<Option<EndReason>, LoopError<T::Error>> {
        let t = self.core.tick(rel)?;
        self.publish(t.sample)?;
        Ok(t.end)
    }

    fn publish(&mut self, mut sample: StateSample) -> Result<(), LoopError<T::Error>> {
        let t_pub = monotonic_now_ns();
        sample.t_pub_ns = t_pub;
        self.transport
            .publish_state(&sample)
            .map_err(LoopError::Transport)?;
        self.core.published(&sample, t_pub);
        if self.transport.notify_state().is_err() {
            self.core.notify_failed();
        }
        Ok(())
    }

    /// Ends the run at once after a fault: publishes the final `END_OF_RUN` state (see
    /// [`PlantCore::finish`]; `fault`: the cause it latches, reported in that state) and leaves
    /// the robot safe.
    pub fn finish(
        &mut self,
        reason: EndReason,
        fault: Option<FaultCause>,
    ) -> Result<(), LoopError<T::Error>> {
        if self.core.end().is_some() {
            return Ok(());
        }
        let last = self.core.finish(reason, fault);
        match self.publish(last) {
            Ok(()) => Ok(()),
            Err(e) => {
                self.core.abandon(reason);
                Err(e)
            }
        }
    }

    /// Ends the run after a failure: best effort to tell the controller (with `fault`, the cause
    /// a backend's error latches: torque off at once, no drive is left to stop with); a
    /// failure of anything else (the transport) leaves working drives, which settle the robot
    /// before their torque goes off.
    pub fn fail(&mut self, fault: Option<FaultCause>) {
        if self.core.end().is_none() && self.finish(EndReason::Failed, fault).is_err() {
            self.core.abandon(EndReason::Failed);
        }
        if !self.core.settled() {
            let realtime = self.core.config().realtime;
            let _ = self.settle(realtime);
        }
    }

    /// Settles the robot after the end of the run (see [`PlantCore::settle`]): one period of
    /// the controlled stop per period of the clock (`realtime`: on a fresh grid; lockstep: as
    /// fast as the backend advances), until it is left at rest with its torque off. A backend
    /// error ends it at once with the torque off.
    pub fn settle(&mut self, realtime: bool) -> Result<(), LoopError<T::Error>> {
        let mut ticker = if realtime {
            let period_ns = self.core.config().period.ns;
            Some(Ticker::new(period_ns, monotonic_now_ns() + period_ns)?)
        } else {
            None
        };
        loop {
            if let Some(t) = &mut ticker {
                t.wait();
            }
            match self.core.settle() {
                Ok(true) => return Ok(()),
                Ok(false) => {}
                Err(e) => {
                    self.core.abandon(EndReason::Failed);
                    self.core.shutdown_now();
                    return Err(e.into());
                }
            }
        }
    }

    /// Starts the real-time clock: the ticker on the grid, tick 0 at the first grid point at
    /// least two periods ahead.
    pub fn start_realtime(
        &mut self,
        timing: RealtimeTiming,
    ) -> Result<RealtimeClock, LoopError<T::Error>> {
        let period_ns = self.core.config().period.ns;
        let first = grid_start(monotonic_now_ns(), period_ns);
        let ticker = Ticker::new(period_ns, first)?;
        self.core.set_first_tick(first);
        Ok(RealtimeClock { ticker, timing })
    }

    /// One real-time cycle: sleep to the tick, drain what arrived since the window closed, tick
    /// (advance, publish, notify), then listen for commands until the window closes. Returns the
    /// end of the run when it ended at this tick.
    pub fn realtime_cycle(
        &mut self,
        clock: &mut RealtimeClock,
        shutdown: &AtomicBool,
    ) -> Result<Option<EndReason>, LoopError<T::Error>> {
        let rel = clock.ticker.wait();
        if shutdown.load(Ordering::Relaxed) {
            self.core.request_end(EndReason::Signal);
        }
        self.drain_commands(rel.planned_ns)?;
        if let Some(end) = self.tick(&rel)? {
            return Ok(Some(end));
        }
        let next = clock.ticker.next_release_ns();
        let close = next.saturating_sub(clock.timing.guard_ns);
        if clock.timing.command_poll_ns > 0 {
            self.ticks_since_poll = self.ticks_since_poll.saturating_add(1);
            if self.empty_polls < BACK_OFF_AFTER || self.ticks_since_poll >= PROBE_EVERY {
                self.ticks_since_poll = 0;
                let hit = self.poll_command(clock.timing.command_poll_ns, close, next)?;
                self.empty_polls = if hit {
                    0
                } else {
                    self.empty_polls.saturating_add(1)
                };
            }
        }
        self.listen_until(close, next, shutdown)?;
        Ok(None)
    }

    /// Looks for the command answering the state just published, without blocking, until it
    /// arrives or `window_ns` has passed (at the latest at `close`, where the listen window
    /// ends); then the blocking listen takes over. `deadline` is the next tick. Bounded by the
    /// window, so it costs at most the window per period. Returns whether the command came.
    fn poll_command(
        &mut self,
        window_ns: u64,
        close: u64,
        deadline: u64,
    ) -> Result<bool, LoopError<T::Error>> {
        let since = monotonic_now_ns();
        let until = since.saturating_add(window_ns).min(close);
        let mut now = since;
        while now < until {
            self.drain_commands(deadline)?;
            if self.core.latest_answered() {
                self.core.command_polled(true, now - since);
                return Ok(true);
            }
            core::hint::spin_loop();
            now = monotonic_now_ns();
        }
        self.core.command_polled(false, now - since);
        Ok(false)
    }

    /// The real-time run (see the [module docs](self)): [`start_realtime`](Self::start_realtime),
    /// then [`realtime_cycle`](Self::realtime_cycle) until the run ends.
    pub fn run_realtime(
        &mut self,
        shutdown: &AtomicBool,
        timing: RealtimeTiming,
    ) -> Result<EndReason, LoopError<T::Error>> {
        let mut clock = self.start_realtime(timing)?;
        let end = loop {
            if let Some(end) = self.realtime_cycle(&mut clock, shutdown)? {
                break end;
            }
        };
        self.settle(true)?;
        Ok(end)
    }

    /// Blocks on the command wait until the absolute time `close`,
    /// draining on every wake; `deadline` is the next tick (a command must beat it, and a wait
    /// that returns after it counts as a listen overrun).
    fn listen_until(
        &mut self,
        close: u64,
        deadline: u64,
        shutdown: &AtomicBool,
    ) -> Result<(), LoopError<T::Error>> {
        loop {
            if shutdown.load(Ordering::Relaxed) {
                return Ok(());
            }
            let closed = match self.transport.wait_for_command_until(close) {
                Ok(Wake::Ready | Wake::Interrupted) => false,
                Ok(Wake::TimedOut) => true,
                Err(e) => return Err(LoopError::Transport(e)),
            };
            if monotonic_now_ns() > deadline {
                self.core.listen_overrun();
            }
            self.drain_commands(deadline)?;
            if closed {
                return Ok(());
            }
        }
    }

    /// Starts the lockstep clock (no timers; tick indices count from 0).
    pub fn start_lockstep(&mut self, timeout: Duration) -> LockstepClock {
        self.core.set_first_tick(monotonic_now_ns());
        LockstepClock {
            index: 0,
            timeout_ns: u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX),
        }
    }

    /// One lockstep step: tick (advance under the command in hand, publish, notify), then block
    /// on the command event until the command answering this state arrives or the timeout
    /// passes (then the next period is zeroed by the watchdog). Returns the end of the run when
    /// it ended.
    pub fn lockstep_cycle(
        &mut self,
        clock: &mut LockstepClock,
        shutdown: &AtomicBool,
    ) -> Result<Option<EndReason>, LoopError<T::Error>> {
        // The flag is checked at least this often (a signal may be delivered to another thread).
        const CHUNK_NS: u64 = 100_000_000;
        let now = monotonic_now_ns();
        let rel = Release {
            index: clock.index,
            planned_ns: now,
            actual_ns: now,
            skipped: 0,
        };
        clock.index += 1;
        if let Some(end) = self.tick(&rel)? {
            return Ok(Some(end));
        }
        let deadline = monotonic_now_ns().saturating_add(clock.timeout_ns);
        loop {
            self.drain_commands(u64::MAX)?;
            if self.core.has_fresh() {
                return Ok(None);
            }
            if shutdown.load(Ordering::Relaxed) {
                // Stop waiting: the next cycle's tick ends the run.
                self.core.request_end(EndReason::Signal);
                return Ok(None);
            }
            let now = monotonic_now_ns();
            if now >= deadline {
                self.core.lockstep_timeout();
                return Ok(None);
            }
            let until = deadline.min(now.saturating_add(CHUNK_NS));
            if let Err(e) = self.transport.wait_for_command_until(until) {
                return Err(LoopError::Transport(e));
            }
        }
    }

    /// The lockstep run (see the [module docs](self)).
    pub fn run_lockstep(
        &mut self,
        shutdown: &AtomicBool,
        timeout: Duration,
    ) -> Result<EndReason, LoopError<T::Error>> {
        let mut clock = self.start_lockstep(timeout);
        let end = loop {
            if let Some(end) = self.lockstep_cycle(&mut clock, shutdown)? {
                break end;
            }
        };
        self.settle(false)?;
        Ok(end)
    }
}

/// State of the real-time clock between cycles.
#[derive(Debug, Clone)]
pub struct RealtimeClock {
    ticker: Ticker,
    timing: RealtimeTiming,
}

impl RealtimeClock {
    /// The ticker (next release, period).
    pub fn ticker(&self) -> &Ticker {
        &self.ticker
    }
}

/// State of the lockstep clock between cycles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LockstepClock {
    index: u64,
    timeout_ns: u64,
}
