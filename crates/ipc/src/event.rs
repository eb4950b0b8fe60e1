//! Wake-ups: a [`Listener`] blocks until a peer calls [`Notifier::notify`] (or
//! [`Publisher::notify`](crate::Publisher::notify)) on the same service.
//!
//! Every data service has an iceoryx2 event service of the same name. Data and
//! wake-up are separate on purpose: a real-time loop that runs on its own clock never
//! pays for wake-ups (it polls with [`Subscriber::take_latest`](crate::Subscriber::take_latest)),
//! while a lockstep simulation (the plant waits for the controller's answer before
//! advancing time) blocks in [`Listener::wait_timeout`], and a loop that must be back on
//! its own clock at a precise instant (the plant's listen window between ticks) blocks in
//! [`Listener::wait_until`].
//!
//! A wake-up goes through a unix datagram socket and is therefore much slower than the
//! ≈0.5 µs of a sample read by a spinning receiver, and slower than a bare unix socket
//! too. Use it where blocking matters more than latency.
//!
//! Notifications are counted, not queued with data: several `notify` calls before a
//! wait are reported as one wake-up with a count. After waking, drain the data
//! subscriber; do not assume one sample per wake-up.
//!
//! Like all ports, [`Listener`] and [`Notifier`] are single-threaded (not `Send`).

use core::time::Duration;

use iceoryx2::port::listener::{Listener as IoxListener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier as IoxNotifier;
use iceoryx2::prelude::{ipc, FileDescriptorBased, Node};

use crate::config::IpcConfig;
use crate::error::{NotifyError, OpenError, WaitError};
use crate::names::{ServiceId, ServiceKind};
use crate::pubsub::{create_notifier, open_event};

/// Result of a wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// At least one notification arrived; `count` notifications were consumed.
    Notified {
        /// Notifications consumed by this wait (≥ 1).
        count: u64,
    },
    /// Nothing arrived before the timeout or deadline (or, for [`Listener::try_wait`],
    /// nothing was pending).
    TimedOut,
}

impl Wake {
    /// True for [`Wake::Notified`].
    pub fn is_notified(&self) -> bool {
        matches!(self, Wake::Notified { .. })
    }
}

/// Waiting side of a service's event channel.
pub struct Listener {
    service: ServiceId,
    port: IoxListener<ipc::Service>,
}

impl Listener {
    /// Creates a listener on the event service of `kind` of `config`'s instance.
    pub fn create(
        node: &Node<ipc::Service>,
        config: &IpcConfig,
        kind: ServiceKind,
    ) -> Result<Self, OpenError> {
        config.validate()?;
        let service = config.service_id(kind)?;
        let port = open_event(node, service)?
            .listener_builder()
            .create()
            .map_err(|source| OpenError::Listener { service, source })?;
        Ok(Self { service, port })
    }

    /// The service this listener waits on.
    pub fn service(&self) -> ServiceId {
        self.service
    }

    /// Blocks until a notification arrives or `timeout` passes.
    ///
    /// A signal delivered to this thread ends the wait with [`WaitError::Interrupted`]
    /// so that a daemon's termination flag is seen promptly.
    ///
    /// The timeout is coarse: iceoryx2 0.10 implements it as a `recv` with `SO_RCVTIMEO`
    /// on the listener's unix datagram socket, and the kernel runs socket timeouts on the
    /// jiffy clock, so any timeout below one jiffy (4 ms at `CONFIG_HZ=250`) sleeps one to
    /// three jiffies (a 50 µs timeout returns after ≈ 8 ms on the reference VM). Use
    /// [`wait_until`](Self::wait_until) where the end of the wait must be precise.
    pub fn wait_timeout(&self, timeout: Duration) -> Result<Wake, WaitError> {
        self.outcome(self.port.timed_wait(|_| {}, timeout))
    }

    /// Blocks until a notification arrives or `CLOCK_MONOTONIC` reaches `deadline_ns`
    /// (absolute, in nanoseconds, the clock of `rtdrive_rt::monotonic_now_ns`); returns at
    /// once with [`Wake::TimedOut`] when the deadline has passed and nothing is pending.
    ///
    /// Unlike [`wait_timeout`](Self::wait_timeout) this ends on time: it waits in
    /// `ppoll(2)` for the listener's socket to become readable, and `ppoll`'s timeout is a
    /// high-resolution timer (µs-precise; no timer slack for `SCHED_FIFO` threads or with
    /// `PR_SET_TIMERSLACK` 1 ns), not the `SO_RCVTIMEO` socket timeout iceoryx2's own
    /// timed wait uses, which the kernel rounds up to its jiffy (4 ms at `CONFIG_HZ=250`:
    /// a 50 µs timeout sleeps ≈ 8 ms). Each round first consumes pending notifications
    /// without blocking (iceoryx2's `try_wait`), then polls for the time still left; a
    /// readable socket that yields no notification (a wake-up already consumed with an
    /// earlier one) polls again. Checking before blocking also clears iceoryx2's
    /// "notified" state, so a notification racing the previous wait is never lost.
    ///
    /// Like [`wait_timeout`](Self::wait_timeout), a signal delivered to this thread ends
    /// the wait with [`WaitError::Interrupted`] (`ppoll` is never restarted after a signal
    /// handler, whatever `SA_RESTART` says). A `ppoll` failure is [`WaitError::Poll`].
    ///
    /// Allocates nothing; system calls: `clock_gettime` (vDSO), `ppoll`, and the
    /// non-blocking `recv`s of iceoryx2's `try_wait`.
    pub fn wait_until(&self, deadline_ns: u64) -> Result<Wake, WaitError> {
        // SAFETY: the descriptor is owned by the iceoryx2 port, which `self` owns, so it
        // stays open for the whole call; it is only polled here, never read or closed.
        let fd = unsafe { self.port.file_descriptor().native_handle() };
        loop {
            if let wake @ Wake::Notified { .. } = self.try_wait()? {
                return Ok(wake);
            }
            let now = monotonic_now_ns();
            if now >= deadline_ns {
                return Ok(Wake::TimedOut);
            }
            let left = deadline_ns - now;
            let timeout = libc::timespec {
                tv_sec: (left / NANOS_PER_SEC) as libc::time_t,
                tv_nsec: (left % NANOS_PER_SEC) as libc::c_long,
            };
            let mut pfd = libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd, a valid timespec, no signal mask change (null).
            let rc = unsafe { libc::ppoll(&mut pfd, 1, &timeout, core::ptr::null()) };
            if rc < 0 {
                let service = self.service;
                return Err(match last_errno() {
                    libc::EINTR => WaitError::Interrupted { service },
                    errno => WaitError::Poll { service, errno },
                });
            }
            if pfd.revents & libc::POLLNVAL != 0 {
                return Err(WaitError::Poll {
                    service: self.service,
                    errno: libc::EBADF,
                });
            }
            // rc == 0 (time is up) or readable: the next round takes what is pending and
            // returns, or sees the deadline.
        }
    }

    /// Consumes pending notifications without blocking.
    pub fn try_wait(&self) -> Result<Wake, WaitError> {
        self.outcome(self.port.try_wait(|_| {}))
    }

    /// Blocks until a notification arrives.
    pub fn wait(&self) -> Result<Wake, WaitError> {
        self.outcome(self.port.blocking_wait(|_| {}))
    }

    fn outcome(&self, r: Result<u64, ListenerWaitError>) -> Result<Wake, WaitError> {
        let service = self.service;
        match r {
            Ok(0) => Ok(Wake::TimedOut),
            Ok(count) => Ok(Wake::Notified { count }),
            Err(ListenerWaitError::InterruptSignal) => Err(WaitError::Interrupted { service }),
            Err(source) => Err(WaitError::Wait { service, source }),
        }
    }
}

const NANOS_PER_SEC: u64 = 1_000_000_000;

/// `CLOCK_MONOTONIC` in nanoseconds (vDSO, no allocation).
pub(crate) fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    (ts.tv_sec as u64)
        .saturating_mul(NANOS_PER_SEC)
        .saturating_add(ts.tv_nsec as u64)
}

/// The calling thread's `errno` (no allocation: an OS `io::Error` is a plain code).
fn last_errno() -> i32 {
    std::io::Error::last_os_error()
        .raw_os_error()
        .unwrap_or(libc::EIO)
}

/// Notifying side of a service's event channel, for processes that wake a peer without
/// publishing on that service themselves (e.g. a lockstep clock).
pub struct Notifier {
    service: ServiceId,
    port: IoxNotifier<ipc::Service>,
}

impl Notifier {
    /// Creates a notifier on the event service of `kind` of `config`'s instance.
    pub fn create(
        node: &Node<ipc::Service>,
        config: &IpcConfig,
        kind: ServiceKind,
    ) -> Result<Self, OpenError> {
        config.validate()?;
        let service = config.service_id(kind)?;
        let port = create_notifier(node, service)?;
        Ok(Self { service, port })
    }

    /// The service this notifier signals.
    pub fn service(&self) -> ServiceId {
        self.service
    }

    /// Wakes every listener of the service; returns how many were notified.
    pub fn notify(&self) -> Result<usize, NotifyError> {
        let service = self.service;
        self.port
            .notify()
            .map_err(|source| NotifyError::Notify { service, source })
    }
}
