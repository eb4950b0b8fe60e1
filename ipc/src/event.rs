//! Wake-ups: a [`Listener`] blocks until a peer calls [`Notifier::notify`] (or
//! [`Publisher::notify`](crate::Publisher::notify)) on the same service.
//!
//! Every data service has an iceoryx2 event service of the same name. Data and
//! wake-up are separate on purpose: a real-time loop that runs on its own clock never
//! pays for wake-ups (it polls with [`Subscriber::take_latest`](crate::Subscriber::take_latest)),
//! while a lockstep simulation (the plant waits for the controller's answer before
//! advancing time) blocks in [`Listener::wait_timeout`].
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
use iceoryx2::prelude::{ipc, Node};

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
    /// Nothing arrived before the timeout (or, for [`Listener::try_wait`], nothing was
    /// pending).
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
        let service = ServiceId::new(config.instance_name()?, kind);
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
    pub fn wait_timeout(&self, timeout: Duration) -> Result<Wake, WaitError> {
        self.outcome(self.port.timed_wait(|_| {}, timeout))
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
        let service = ServiceId::new(config.instance_name()?, kind);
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
