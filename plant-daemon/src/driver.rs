//! The loop thread's driver: the iceoryx2 ports around a [`PlantCore`], and the two clocks.
//!
//! # Overview
//!
//! [`PlantLoop`] owns the ports of the loop thread ([`LoopPorts`]: state publisher, command
//! subscriber, command-event listener) and a [`PlantCore`]. Its per-tick surface is two methods:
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
//!   two periods ahead. Between ticks it blocks in [`Listener::wait_until`] on the command event
//!   and drains on every wake, so each command is timestamped on arrival; the window closes at
//!   the absolute time `guard_ns` before the next tick (`wait_until` is a `ppoll` on the
//!   listener's socket with a high-resolution timeout; `Listener::wait_timeout` cannot be used:
//!   its socket timeout is rounded to the kernel's jiffy, 4 ms at `CONFIG_HZ=250`), and the
//!   ticker's `clock_nanosleep` sleeps the rest (see [`RealtimeTiming::for_period`] for the
//!   guard). Nothing spins.
//! * [`PlantLoop::lockstep_cycle`] / [`run_lockstep`](PlantLoop::run_lockstep) — no timers:
//!   publish state j, block on the command event (`wait_until`, in chunks of at most 100 ms)
//!   until the command answering j arrives (or `lockstep_timeout` passes: watchdog), advance,
//!   repeat.
//!
//! Both check the shutdown flag once per tick (and in every wake of a wait); once it is raised,
//! the next tick is the last: a normal state, at most a period later, carrying `END_OF_RUN`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use rtdrive_ipc::{
    CommandSubscriber, IpcConfig, IpcNode, Listener, OpenError, PublishError, ReceiveError,
    ServiceKind, StatePublisher, StateSample, WaitError, Wake,
};
use rtdrive_rt::ticker::TickerError;
use rtdrive_rt::{monotonic_now_ns, Release, Ticker};

use crate::backend::{BackendError, PlantBackend};
use crate::core::{EndReason, PlantCore};

/// A fault that ends the loop.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LoopError {
    /// The backend failed.
    #[error("backend: {0}")]
    Backend(#[from] BackendError),
    /// Publishing the state failed.
    #[error(transparent)]
    Publish(#[from] PublishError),
    /// Receiving commands failed.
    #[error(transparent)]
    Receive(#[from] ReceiveError),
    /// Waiting on the command event failed (other than by a signal).
    #[error(transparent)]
    Wait(#[from] WaitError),
    /// The ticker could not be built.
    #[error("ticker: {0}")]
    Ticker(#[from] TickerError),
}

/// The loop thread's ports. Create them on the loop thread (they are not `Send`).
pub struct LoopPorts {
    /// Publishes [`StateSample`]s and notifies the state event.
    pub state_tx: StatePublisher,
    /// Receives commands.
    pub cmd_rx: CommandSubscriber,
    /// Wakes on the command event.
    pub cmd_wake: Listener,
}

impl LoopPorts {
    /// Opens the three ports on `node` for `ipc`'s instance.
    pub fn open(node: &IpcNode, ipc: &IpcConfig) -> Result<Self, OpenError> {
        Ok(LoopPorts {
            state_tx: StatePublisher::create(node, ipc)?,
            cmd_rx: CommandSubscriber::create(node, ipc)?,
            cmd_wake: Listener::create(node, ipc, ServiceKind::Command)?,
        })
    }
}

/// Timing of the real-time run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RealtimeTiming {
    /// The listen window closes this long before each tick (the ticker sleeps the rest).
    pub guard_ns: u64,
}

impl RealtimeTiming {
    /// Upper bound of the default guard.
    pub const MAX_GUARD_NS: u64 = 50_000;

    /// The default for `period_ns`: guard `min(50 µs, period / 10)`.
    ///
    /// The guard is meant to cover `wait_until`'s lateness after its deadline (timer expiry and
    /// wake-up of the loop thread) plus the drain after it, so that the tick is released by the
    /// ticker's `clock_nanosleep`. On the reference VM (2 vCPU, no PREEMPT_RT) that lateness is
    /// 13–15 µs at p50, 26–50 µs at p99, ≈ 100 µs at worst (`tests/wait_precision.rs`): the
    /// 50 µs guard at 1 kHz and the 20 µs guard at 5 kHz let the ticker release 99.5 % and
    /// 96 % of the ticks. At 10 kHz the 10 µs guard is below even the median lateness: nearly
    /// every window ends a few µs after the tick is due (`listen_overruns` ≈ ticks) and the
    /// tick goes out straight after the wait returns (plant wake lateness p50 5 µs, p99 19 µs).
    /// That measured better than a 20 µs guard (`period / 5`), which pays two timer wake-ups per
    /// period (three 5 s runs each: loop utilisation 0.49 instead of 0.33, 1.7–2.6 % instead
    /// of 0.5–0.7 % missing commands, 186–392 instead of 36–109 skipped ticks).
    ///
    /// A window that ends after the tick only delays that tick by the excess. Commands
    /// arriving inside the guard are drained right after the tick and judged by their
    /// `t_publish_ns`, so the guard costs no command, only the arrival timestamp of one that
    /// answers within it (a controller released a quarter period after the tick answers well
    /// before).
    pub fn for_period(period_ns: u64) -> Self {
        RealtimeTiming {
            guard_ns: (period_ns / 10).min(Self::MAX_GUARD_NS),
        }
    }
}

/// The first grid point `k · period_ns` at least two periods after `now_ns`.
pub fn grid_start(now_ns: u64, period_ns: u64) -> u64 {
    now_ns
        .saturating_add(2 * period_ns)
        .div_ceil(period_ns)
        .saturating_mul(period_ns)
}

/// The loop: ports plus core. See the [module docs](self).
pub struct PlantLoop<B: PlantBackend> {
    core: PlantCore<B>,
    ports: LoopPorts,
}

impl<B: PlantBackend> PlantLoop<B> {
    /// A loop over a started `core`.
    pub fn new(core: PlantCore<B>, ports: LoopPorts) -> Self {
        PlantLoop { core, ports }
    }

    /// The core.
    pub fn core(&self) -> &PlantCore<B> {
        &self.core
    }

    /// The ports.
    pub fn ports(&self) -> &LoopPorts {
        &self.ports
    }

    /// Gaps in the controller's command `seq` seen by the subscriber (queue overflows, or
    /// commands published while the plant was not subscribed).
    pub fn command_seq_gaps(&self) -> u64 {
        self.ports.cmd_rx.stats().missed
    }

    /// Takes every pending command off the subscriber; each is timestamped when taken and must
    /// have beaten `deadline_ns` (see [`PlantCore::on_command`]). Returns how many were taken.
    pub fn drain_commands(&mut self, deadline_ns: u64) -> Result<usize, LoopError> {
        let mut n = 0;
        while let Some(cmd) = self.ports.cmd_rx.try_receive()? {
            self.core
                .on_command(&cmd, monotonic_now_ns(), deadline_ns)?;
            n += 1;
        }
        Ok(n)
    }

    /// One tick: advance the core, publish and notify the state. Returns the end of the run when
    /// this state carried `END_OF_RUN`.
    pub fn tick(&mut self, rel: &Release) -> Result<Option<EndReason>, LoopError> {
        let t = self.core.tick(rel)?;
        self.publish(t.sample)?;
        Ok(t.end)
    }

    fn publish(&mut self, mut sample: StateSample) -> Result<(), LoopError> {
        let t_pub = monotonic_now_ns();
        sample.t_pub_ns = t_pub;
        self.ports.state_tx.publish(&sample)?;
        self.core.published(&sample, t_pub);
        if let Err(e) = self.ports.state_tx.notify() {
            self.core.notify_failed(e);
        }
        Ok(())
    }

    /// Ends the run at once after a fault: publishes the final `END_OF_RUN` state (see
    /// [`PlantCore::finish`]) and leaves the robot safe.
    pub fn finish(&mut self, reason: EndReason) -> Result<(), LoopError> {
        if self.core.end().is_some() {
            return Ok(());
        }
        let last = self.core.finish(reason);
        match self.publish(last) {
            Ok(()) => Ok(()),
            Err(e) => {
                self.core.abandon(reason);
                Err(e)
            }
        }
    }

    /// Ends the run after a fault: best effort to tell the controller, robot safe in any case.
    pub fn fail(&mut self) {
        if self.core.end().is_none() && self.finish(EndReason::Failed).is_err() {
            self.core.abandon(EndReason::Failed);
        }
    }

    /// Starts the real-time clock: the ticker on the grid, tick 0 at the first grid point at
    /// least two periods ahead.
    pub fn start_realtime(&mut self, timing: RealtimeTiming) -> Result<RealtimeClock, LoopError> {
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
    ) -> Result<Option<EndReason>, LoopError> {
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
        self.listen_until(close, next, shutdown)?;
        Ok(None)
    }

    /// The real-time run (see the [module docs](self)): [`start_realtime`](Self::start_realtime),
    /// then [`realtime_cycle`](Self::realtime_cycle) until the run ends.
    pub fn run_realtime(
        &mut self,
        shutdown: &AtomicBool,
        timing: RealtimeTiming,
    ) -> Result<EndReason, LoopError> {
        let mut clock = self.start_realtime(timing)?;
        loop {
            if let Some(end) = self.realtime_cycle(&mut clock, shutdown)? {
                return Ok(end);
            }
        }
    }

    /// Blocks on the command event until the absolute time `close` ([`Listener::wait_until`]),
    /// draining on every wake; `deadline` is the next tick (a command must beat it, and a wait
    /// that returns after it counts as a listen overrun).
    fn listen_until(
        &mut self,
        close: u64,
        deadline: u64,
        shutdown: &AtomicBool,
    ) -> Result<(), LoopError> {
        loop {
            if shutdown.load(Ordering::Relaxed) {
                return Ok(());
            }
            let closed = match self.ports.cmd_wake.wait_until(close) {
                Ok(Wake::Notified { .. }) | Err(WaitError::Interrupted { .. }) => false,
                Ok(Wake::TimedOut) => true,
                Err(e) => return Err(e.into()),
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
    ) -> Result<Option<EndReason>, LoopError> {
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
            match self.ports.cmd_wake.wait_until(until) {
                Ok(_) | Err(WaitError::Interrupted { .. }) => {}
                Err(e) => return Err(e.into()),
            }
        }
    }

    /// The lockstep run (see the [module docs](self)).
    pub fn run_lockstep(
        &mut self,
        shutdown: &AtomicBool,
        timeout: Duration,
    ) -> Result<EndReason, LoopError> {
        let mut clock = self.start_lockstep(timeout);
        loop {
            if let Some(end) = self.lockstep_cycle(&mut clock, shutdown)? {
                return Ok(end);
            }
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_start_is_on_the_grid_two_periods_ahead() {
        let p = 1_000_000;
        for now in [0, 1, 999_999, 1_000_000, 5_432_100] {
            let g = grid_start(now, p);
            assert_eq!(g % p, 0);
            assert!(g >= now + 2 * p && g < now + 3 * p, "now {now} → {g}");
        }
    }

    #[test]
    fn guard_is_small() {
        assert_eq!(RealtimeTiming::for_period(1_000_000).guard_ns, 50_000);
        assert_eq!(RealtimeTiming::for_period(200_000).guard_ns, 20_000);
        assert_eq!(RealtimeTiming::for_period(100_000).guard_ns, 10_000);
    }
}
