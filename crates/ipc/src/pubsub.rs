//! Typed publishers and subscribers for the rtdrive payloads.
//!
//! The wrappers exist so that nobody outside this crate picks a service name, a payload
//! type or a QoS value by hand: the payload type determines the service
//! ([`Payload::SERVICE`]), the instance comes from the [`IpcConfig`], and the QoS comes
//! from the const table in [`crate::qos`]. Both sides of every service therefore agree
//! by construction, whichever process starts first.
//!
//! # Hot path
//!
//! [`Publisher::publish`] is `loan_uninit` → `write_payload` → `send`: the value is
//! written once, straight into a shared-memory slot, and the subscriber reads it in
//! place (its wrapper copies the small POD value out and releases the slot at once).
//!
//! Heap use in steady state (checked by this crate's `tests/no_alloc.rs` with a
//! counting allocator):
//!
//! * [`Subscriber::try_receive`], [`Subscriber::take_latest`], [`Publisher::notify`],
//!   [`Listener::wait_timeout`](crate::Listener::wait_timeout),
//!   [`Listener::wait_until`](crate::Listener::wait_until): no allocation.
//! * [`Publisher::publish`]: exactly **one** small allocation (and its free), made by
//!   iceoryx2 0.10 itself: every loan wraps its bookkeeping in an `Rc`
//!   (`ChunkMutSharedState::new` in `iceoryx2/src/port/details/chunk_mut_shared_state.rs`,
//!   via `SingleThreaded::new` in `iceoryx2-cal/src/arc_sync_policy/single_threaded.rs`).
//!   Every public iceoryx2 send path goes through it, so it cannot be avoided from
//!   here. It is a fixed ~48-byte block, served by the allocator's thread cache
//!   without system calls once warm.
//!
//! The exception is *connection changes*: the first `publish`/`receive`/`notify` after
//! a port of the other side appeared or vanished (a client attaching a monitor, a
//! daemon restarting) maps the new connection's shared memory, which allocates and
//! makes system calls. Create all ports during start-up.
//!
//! # Threads
//!
//! The wrappers hold iceoryx2 `ipc::Service` ports, which are single-threaded
//! (`Rc` inside): they are neither `Send` nor `Sync`. Create each port on the thread
//! that uses it (each thread may use its own node, or share a node created earlier on
//! it; `Node` itself is `Send`).
//!
//! ```compile_fail
//! fn needs_send<T: Send>() {}
//! needs_send::<rtdrive_ipc::StatePublisher>(); // error: `Rc<…>` cannot be sent between threads
//! ```

use core::marker::PhantomData;

use iceoryx2::port::notifier::Notifier as IoxNotifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::{ipc, BackpressureStrategy, Node, ServiceName};
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::config::IpcConfig;
use crate::error::{NotifyError, OpenError, PublishError, ReceiveError};
use crate::names::{ServiceId, ServiceKind};
use crate::payload::{
    ControllerStatus, Payload, PlantStatus, Setpoint, StateSample, WheelTorqueCommand,
};
use crate::payload::{Odometry, PoseSample};
use crate::qos;

/// Publishes [`StateSample`]s (the plant).
pub type StatePublisher = Publisher<StateSample>;
/// Receives [`StateSample`]s (the controller, monitors).
pub type StateSubscriber = Subscriber<StateSample>;
/// Publishes [`WheelTorqueCommand`]s (the controller).
pub type CommandPublisher = Publisher<WheelTorqueCommand>;
/// Receives [`WheelTorqueCommand`]s (the plant, monitors).
pub type CommandSubscriber = Subscriber<WheelTorqueCommand>;
/// Publishes [`Setpoint`]s (the client, scenario runners).
pub type SetpointPublisher = Publisher<Setpoint>;
/// Receives [`Setpoint`]s (the controller).
pub type SetpointSubscriber = Subscriber<Setpoint>;
/// Publishes a status payload: [`ControllerStatus`] or [`PlantStatus`]
/// (any [`StatusPayload`](crate::StatusPayload)).
pub type StatusPublisher<T> = Publisher<T>;
/// Receives a status payload: [`ControllerStatus`] or [`PlantStatus`].
pub type StatusSubscriber<T> = Subscriber<T>;

/// Controller status publisher.
pub type ControllerStatusPublisher = StatusPublisher<ControllerStatus>;
/// Plant status publisher.
pub type PlantStatusPublisher = StatusPublisher<PlantStatus>;
/// Publisher of external poses (`rtdrive/<instance>/pose`).
pub type PosePublisher = Publisher<PoseSample>;
/// Subscriber of external poses.
pub type PoseSubscriber = Subscriber<PoseSample>;
/// The odometry on `telemetry/odometry` (the plant's telemetry thread).
pub type OdometryPublisher = Publisher<Odometry>;
/// A reader of the odometry.
pub type OdometrySubscriber = Subscriber<Odometry>;

pub(crate) fn service_id<T: Payload>(config: &IpcConfig) -> Result<ServiceId, OpenError> {
    Ok(config.service_id(T::SERVICE)?)
}

pub(crate) fn iox_service_name(service: ServiceId) -> Result<ServiceName, OpenError> {
    ServiceName::new(&service.name()).map_err(|_| OpenError::ServiceName { service })
}

/// Opens or creates the publish-subscribe service of `T` with the QoS of the table.
fn open_pubsub<T: Payload>(
    node: &Node<ipc::Service>,
    service: ServiceId,
) -> Result<PubSubFactory<ipc::Service, T, ()>, OpenError> {
    let q = qos::of(service);
    node.service_builder(&iox_service_name(service)?)
        .publish_subscribe::<T>()
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .max_nodes(q.max_nodes)
        .subscriber_max_buffer_size(q.subscriber_max_buffer_size)
        .history_size(q.history_size)
        .subscriber_max_borrowed_samples(q.subscriber_max_borrowed_samples)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|source| OpenError::PubSub { service, source })
}

/// Opens or creates the event service paired with `service`.
pub(crate) fn open_event(
    node: &Node<ipc::Service>,
    service: ServiceId,
) -> Result<EventFactory<ipc::Service>, OpenError> {
    let q = qos::event_of(service);
    node.service_builder(&iox_service_name(service)?)
        .event()
        .max_notifiers(q.max_notifiers)
        .max_listeners(q.max_listeners)
        .max_nodes(q.max_nodes)
        .event_id_max_value(q.event_id_max_value)
        .open_or_create()
        .map_err(|source| OpenError::Event { service, source })
}

pub(crate) fn create_notifier(
    node: &Node<ipc::Service>,
    service: ServiceId,
) -> Result<IoxNotifier<ipc::Service>, OpenError> {
    open_event(node, service)?
        .notifier_builder()
        .create()
        .map_err(|source| OpenError::Notifier { service, source })
}

/// Builder of a [`Publisher`]; from [`Publisher::builder`].
#[must_use]
pub struct PublisherBuilder<'a, T: Payload> {
    node: &'a Node<ipc::Service>,
    config: &'a IpcConfig,
    notifier: bool,
    _payload: PhantomData<T>,
}

impl<T: Payload> PublisherBuilder<'_, T> {
    /// Whether to also create a notifier on the paired event service (default `true`),
    /// needed for [`Publisher::notify`].
    pub fn notifier(mut self, enable: bool) -> Self {
        self.notifier = enable;
        self
    }

    /// Opens or creates the service and creates the port(s).
    pub fn create(self) -> Result<Publisher<T>, OpenError> {
        self.config.validate()?;
        let service = service_id::<T>(self.config)?;
        let q = qos::of(service);
        let factory = open_pubsub::<T>(self.node, service)?;
        let port = factory
            .publisher_builder()
            .max_loaned_samples(q.publisher_max_loaned_samples)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|source| OpenError::Publisher { service, source })?;
        let notifier = if self.notifier {
            Some(create_notifier(self.node, service)?)
        } else {
            None
        };
        Ok(Publisher {
            service,
            port,
            notifier,
        })
    }
}

/// Zero-copy publisher of `T` on its service of the configured instance.
///
/// Not `Send`: use it on the thread that created it.
pub struct Publisher<T: Payload> {
    service: ServiceId,
    port: IoxPublisher<ipc::Service, T, ()>,
    notifier: Option<IoxNotifier<ipc::Service>>,
}

impl<T: Payload> Publisher<T> {
    /// Starts building a publisher of `T` on `node` for `config`'s instance.
    pub fn builder<'a>(
        node: &'a Node<ipc::Service>,
        config: &'a IpcConfig,
    ) -> PublisherBuilder<'a, T> {
        PublisherBuilder {
            node,
            config,
            notifier: true,
            _payload: PhantomData,
        }
    }

    /// Shorthand for `Publisher::builder(node, config).create()`.
    pub fn create(node: &Node<ipc::Service>, config: &IpcConfig) -> Result<Self, OpenError> {
        Self::builder(node, config).create()
    }

    /// The service this publisher writes to.
    pub fn service(&self) -> ServiceId {
        self.service
    }

    /// Writes `value` into a shared-memory sample and delivers it to every subscriber.
    ///
    /// Never blocks: a full subscriber queue drops its oldest sample. In steady state
    /// the only heap use is iceoryx2's one small per-loan allocation (see the
    /// [module docs](self)).
    pub fn publish(&self, value: &T) -> Result<(), PublishError> {
        let service = self.service;
        let sample = self
            .port
            .loan_uninit()
            .map_err(|source| PublishError::Loan { service, source })?;
        let sample = sample.write_payload(*value);
        sample
            .send()
            .map_err(|source| PublishError::Send { service, source })?;
        Ok(())
    }

    /// Wakes the listeners of the paired event service; returns how many were notified.
    pub fn notify(&self) -> Result<usize, NotifyError> {
        let service = self.service;
        match &self.notifier {
            Some(n) => n
                .notify()
                .map_err(|source| NotifyError::Notify { service, source }),
            None => Err(NotifyError::NoNotifier { service }),
        }
    }

    /// [`publish`](Self::publish) then [`notify`](Self::notify) (if a notifier exists).
    pub fn publish_and_notify(&self, value: &T) -> Result<(), PublishOrNotifyError> {
        self.publish(value)?;
        if self.notifier.is_some() {
            self.notify()?;
        }
        Ok(())
    }
}

/// [`Publisher::publish_and_notify`] failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PublishOrNotifyError {
    /// Publishing failed (nothing was notified).
    #[error(transparent)]
    Publish(#[from] PublishError),
    /// The sample was published but the wake-up failed.
    #[error(transparent)]
    Notify(#[from] NotifyError),
}

/// Builder of a [`Subscriber`]; from [`Subscriber::builder`].
#[must_use]
pub struct SubscriberBuilder<'a, T: Payload> {
    node: &'a Node<ipc::Service>,
    config: &'a IpcConfig,
    buffer: Option<usize>,
    history: bool,
    _payload: PhantomData<T>,
}

impl<T: Payload> SubscriberBuilder<'_, T> {
    /// Queue depth of this subscriber (default: `state_buffer` / `command_buffer` of
    /// the config, or the QoS table's `default_buffer` for the other services). Must be
    /// within `1..=subscriber_max_buffer_size` of the service.
    pub fn buffer_size(mut self, depth: usize) -> Self {
        self.buffer = Some(depth);
        self
    }

    /// Whether to receive the publisher's history (its last sample) on connecting
    /// (default `true`; services without history ignore it).
    pub fn history(mut self, enable: bool) -> Self {
        self.history = enable;
        self
    }

    /// Opens or creates the service and creates the port.
    pub fn create(self) -> Result<Subscriber<T>, OpenError> {
        self.config.validate()?;
        let service = service_id::<T>(self.config)?;
        let q = qos::of(service);
        let buffer = self
            .buffer
            .unwrap_or_else(|| self.config.buffer_for(T::SERVICE));
        if buffer == 0 || buffer > q.subscriber_max_buffer_size {
            return Err(OpenError::BufferSize {
                service,
                requested: buffer,
                max: q.subscriber_max_buffer_size,
            });
        }
        let history = if self.history {
            q.history_size.min(buffer)
        } else {
            0
        };
        let factory = open_pubsub::<T>(self.node, service)?;
        let port = factory
            .subscriber_builder()
            .buffer_size(buffer)
            .history_request(history)
            .create()
            .map_err(|source| OpenError::Subscriber { service, source })?;
        Ok(Subscriber {
            service,
            port,
            last_seq: None,
            last_drain: Drain::default(),
            stats: SubscriberStats::default(),
            drain_limit: 4 * q.subscriber_max_buffer_size,
        })
    }
}

/// What one [`Subscriber::take_latest`] call consumed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Drain {
    /// Samples taken off the queue (0 when nothing was pending).
    pub received: u32,
    /// Older samples taken off the queue and thrown away (`received - 1`, or 0).
    pub discarded: u32,
    /// Samples never seen at all: gaps in `seq`, i.e. overwritten in the full queue (or
    /// published while no subscriber existed) before they could be taken.
    pub missed: u64,
}

/// Counters over the lifetime of a [`Subscriber`].
///
/// `missed` and `restarts` follow the `seq` of the samples, which is meaningful for
/// the single-publisher services (state, command, status, plant_status). On
/// `setpoint`, which several clients may publish to, they mix the clients' sequences.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SubscriberStats {
    /// Samples taken off the queue.
    pub received: u64,
    /// Samples taken off the queue by [`Subscriber::take_latest`] but not returned.
    pub discarded: u64,
    /// Samples lost to gaps in `seq` (see [`Drain::missed`]).
    pub missed: u64,
    /// Times `seq` went backwards or repeated (the publisher restarted).
    pub restarts: u64,
}

/// Where a received sample came from: the iceoryx2 node and publisher port that sent it (their
/// system-wide unique ids, as in the sample's header; a publisher that ends and another that
/// starts differ). A node's name is found with [`crate::discovery::alive_node_names`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Origin {
    /// The sending node's `UniqueNodeId`.
    pub node: u128,
    /// The sending publisher's `UniquePublisherId`.
    pub publisher: u128,
}

/// Zero-copy subscriber of `T` on its service of the configured instance.
///
/// Not `Send`: use it on the thread that created it.
pub struct Subscriber<T: Payload> {
    service: ServiceId,
    port: IoxSubscriber<ipc::Service, T, ()>,
    last_seq: Option<u64>,
    last_drain: Drain,
    stats: SubscriberStats,
    drain_limit: usize,
}

impl<T: Payload> Subscriber<T> {
    /// Starts building a subscriber of `T` on `node` for `config`'s instance.
    pub fn builder<'a>(
        node: &'a Node<ipc::Service>,
        config: &'a IpcConfig,
    ) -> SubscriberBuilder<'a, T> {
        SubscriberBuilder {
            node,
            config,
            buffer: None,
            history: true,
            _payload: PhantomData,
        }
    }

    /// Shorthand for `Subscriber::builder(node, config).create()`.
    pub fn create(node: &Node<ipc::Service>, config: &IpcConfig) -> Result<Self, OpenError> {
        Self::builder(node, config).create()
    }

    /// The service this subscriber reads.
    pub fn service(&self) -> ServiceId {
        self.service
    }

    /// The kind of the service this subscriber reads.
    pub fn kind(&self) -> ServiceKind {
        self.service.kind
    }

    /// The queue depth of this subscriber.
    pub fn buffer_size(&self) -> usize {
        self.port.buffer_size()
    }

    /// Takes the oldest pending sample, if any (copied out; the slot is released).
    pub fn try_receive(&mut self) -> Result<Option<T>, ReceiveError> {
        let value = self.receive_one()?.map(|(v, _)| v);
        if value.is_some() {
            self.stats.received += 1;
        }
        Ok(value)
    }

    /// Like [`try_receive`](Self::try_receive), with the sample's [`Origin`]: the node and
    /// publisher port that sent it, from the sample's header (a publisher cannot choose them
    /// the way it chooses its payload's fields). On a service several publishers send on, each
    /// publisher's samples queue apart, so one that floods overwrites only its own.
    pub fn try_receive_with_origin(&mut self) -> Result<Option<(T, Origin)>, ReceiveError> {
        let value = self.receive_one()?;
        if value.is_some() {
            self.stats.received += 1;
        }
        Ok(value)
    }

    /// Drains the queue and returns only the newest sample, if any.
    ///
    /// What was consumed is reported by [`last_drain`](Self::last_drain) and summed in
    /// [`stats`](Self::stats). At most `4 × subscriber_max_buffer_size` samples are
    /// taken per call, which bounds the call's duration against a runaway publisher.
    pub fn take_latest(&mut self) -> Result<Option<T>, ReceiveError> {
        let missed_before = self.stats.missed;
        let mut latest = None;
        let mut received: u32 = 0;
        while (received as usize) < self.drain_limit {
            match self.receive_one()?.map(|(v, _)| v) {
                Some(v) => {
                    latest = Some(v);
                    received += 1;
                }
                None => break,
            }
        }
        let discarded = received.saturating_sub(1);
        self.last_drain = Drain {
            received,
            discarded,
            missed: self.stats.missed - missed_before,
        };
        self.stats.received += u64::from(received);
        self.stats.discarded += u64::from(discarded);
        Ok(latest)
    }

    /// What the last [`take_latest`](Self::take_latest) consumed.
    pub fn last_drain(&self) -> Drain {
        self.last_drain
    }

    /// Lifetime counters.
    pub fn stats(&self) -> SubscriberStats {
        self.stats
    }

    /// Whether a sample is pending.
    pub fn has_samples(&self) -> Result<bool, ReceiveError> {
        self.port.has_samples().map_err(|e| ReceiveError {
            service: self.service,
            source: e.into(),
        })
    }

    fn receive_one(&mut self) -> Result<Option<(T, Origin)>, ReceiveError> {
        use iceoryx2::service::header::payload_header::PayloadHeader;
        let sample = self.port.receive().map_err(|source| ReceiveError {
            service: self.service,
            source,
        })?;
        let Some(sample) = sample else {
            return Ok(None);
        };
        let value = *sample.payload();
        let header = sample.header();
        let from = Origin {
            node: header.node_id().value(),
            publisher: header.publisher_id().value(),
        };
        drop(sample);
        let seq = value.seq();
        if let Some(prev) = self.last_seq {
            if seq > prev {
                // Saturating: a foreign publisher may jump by nearly 2^64.
                self.stats.missed = self.stats.missed.saturating_add(seq - prev - 1);
            } else {
                self.stats.restarts += 1;
            }
        }
        self.last_seq = Some(seq);
        Ok(Some((value, from)))
    }
}
