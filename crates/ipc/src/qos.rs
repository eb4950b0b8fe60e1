//! The quality-of-service table: one fixed, small sizing per service.
//!
//! iceoryx2 preallocates everything a service can ever need when the service is
//! *created*: every publisher's data segment holds enough samples for every possible
//! subscriber buffer, borrow, loan and history slot, and the management segments hold
//! slots for the maximum number of ports and nodes. Its defaults are generous; under
//! `mlockall(MCL_FUTURE)` a daemon then locks (and the kernel must back) all of it. So
//! every limit is set explicitly here, sized for rtdrive's real topology: the pair's
//! real-time services carry one publisher and one subscriber, the two daemons' real-time
//! threads (`RT_*`), and everything another process may read or send is on the public
//! services, sized for a few clients and gateways at once (`TELEMETRY_*`, `SETPOINT`,
//! `STATUS`, `POSE`). The `tests/footprint.rs` of this crate measures what one instance maps,
//! all of which `mlockall` locks.
//!
//! The table is `const` and is the *only* source of these numbers: whichever process
//! comes first creates the service with them and every later
//! [`open_or_create`](iceoryx2::service::builder::publish_subscribe::Builder::open_or_create)
//! requests exactly the same values, so a controller and a plant started in either
//! order always agree. Per-process choices (how deep a subscriber's own queue is) are
//! port settings bounded by `subscriber_max_buffer_size`, never service settings.
//!
//! All publish-subscribe services use *safe overflow* (a full subscriber queue drops
//! its oldest sample) and publishers use `BackpressureStrategy::DiscardData`, so a
//! publisher never blocks on a slow or stalled reader.

use crate::names::{ServiceId, ServiceKind};

/// Sizing of one publish-subscribe service and of its publishers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceQos {
    /// Publishers that may exist at once.
    pub max_publishers: usize,
    /// Subscribers that may exist at once.
    pub max_subscribers: usize,
    /// Nodes (≈ processes) that may have the service open at once.
    pub max_nodes: usize,
    /// Largest queue a subscriber may ask for.
    pub subscriber_max_buffer_size: usize,
    /// Samples a publisher keeps for late-joining subscribers.
    pub history_size: usize,
    /// Samples a subscriber may hold unreleased (the wrappers hold at most one).
    pub subscriber_max_borrowed_samples: usize,
    /// Samples a publisher may have loaned at once (the wrappers loan one).
    pub publisher_max_loaned_samples: usize,
    /// Subscriber queue depth when neither the config nor the builder sets one.
    pub default_buffer: usize,
}

/// Sizing of the event (wake-up) service paired with every data service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventQos {
    /// Notifiers that may exist at once.
    pub max_notifiers: usize,
    /// Listeners that may exist at once.
    pub max_listeners: usize,
    /// Nodes that may have the service open at once.
    pub max_nodes: usize,
    /// Largest event id; rtdrive only uses id 0.
    pub event_id_max_value: usize,
}

/// Nodes on a pair's real-time service: the two daemons' real-time threads, and a dead
/// predecessor of either whose node is not yet cleaned up (a restarted plant joins the pair's
/// services and removes it).
pub const RT_NODES: usize = 3;

/// Nodes on a public service: plant, controller, their telemetry threads, clients, gateways
/// and a benchmark, and spare slots for dead nodes not yet cleaned up.
pub const PUBLIC_NODES: usize = 16;

/// The defaults for anything rtdrive does not size per service (a port created through the
/// raw iceoryx2 API on one of its nodes).
pub const MAX_NODES: usize = PUBLIC_NODES;

/// `rtdrive/<instance>/rt/<pairing>/state`: the plant's real-time thread publishes, the
/// controller's real-time thread reads. One of each: a third port could only be a foreign
/// one, and a foreign port's coming and going would cost the real-time threads system calls.
pub const RT_STATE: ServiceQos = ServiceQos {
    max_publishers: 1,
    max_subscribers: 1,
    max_nodes: RT_NODES,
    subscriber_max_buffer_size: 16,
    history_size: 1,
    subscriber_max_borrowed_samples: 2,
    publisher_max_loaned_samples: 2,
    default_buffer: 4,
};

/// `rtdrive/<instance>/rt/<pairing>/command`: the controller's real-time thread publishes, the
/// plant's real-time thread reads. No history: a late plant must not apply an old command.
pub const RT_COMMAND: ServiceQos = ServiceQos {
    max_publishers: 1,
    max_subscribers: 1,
    max_nodes: RT_NODES,
    subscriber_max_buffer_size: 16,
    history_size: 0,
    subscriber_max_borrowed_samples: 2,
    publisher_max_loaned_samples: 2,
    default_buffer: 4,
};

/// `rtdrive/<instance>/telemetry/state`: the plant's telemetry thread republishes every state
/// it published to the controller; clients, gateways, a live view read. Two publishers: the
/// plant's and a spare, so that one foreign publisher on the service by mistake does not keep
/// a restarted plant's telemetry out. History 1: a reader that attaches late gets the newest.
pub const TELEMETRY_STATE: ServiceQos = ServiceQos {
    max_publishers: 2,
    max_subscribers: 8,
    max_nodes: PUBLIC_NODES,
    subscriber_max_buffer_size: 16,
    history_size: 1,
    subscriber_max_borrowed_samples: 2,
    publisher_max_loaned_samples: 2,
    default_buffer: 4,
};

/// `rtdrive/<instance>/telemetry/command`: the controller's telemetry thread republishes every
/// command it published to the plant. Nobody applies these (the plant reads only the pair's
/// real-time service), so a history sample is harmless.
pub const TELEMETRY_COMMAND: ServiceQos = TELEMETRY_STATE;

/// `rtdrive/<instance>/setpoint`: clients, gateways, scenario runners publish; the controller's
/// setpoint thread reads every setpoint in order (deeper queue; every publisher has a queue of
/// its own in iceoryx2, so one publisher's flood overwrites only its own). History 1: a
/// controller started after the client still gets the last request (it refuses it when it was
/// sent before the controller started).
pub const SETPOINT: ServiceQos = ServiceQos {
    max_publishers: 8,
    max_subscribers: 4,
    max_nodes: PUBLIC_NODES,
    subscriber_max_buffer_size: 16,
    history_size: 1,
    subscriber_max_borrowed_samples: 2,
    publisher_max_loaned_samples: 2,
    default_buffer: 16,
};

/// `rtdrive/<instance>/telemetry/status`: the controller's non-RT thread publishes a few times
/// a second.
pub const STATUS: ServiceQos = ServiceQos {
    max_publishers: 2,
    max_subscribers: 8,
    max_nodes: PUBLIC_NODES,
    subscriber_max_buffer_size: 4,
    history_size: 1,
    subscriber_max_borrowed_samples: 2,
    publisher_max_loaned_samples: 2,
    default_buffer: 2,
};

/// `rtdrive/<instance>/telemetry/plant_status`: the plant's non-RT thread publishes a few times
/// a second.
pub const PLANT_STATUS: ServiceQos = STATUS;

/// `rtdrive/<instance>/pose`: a localisation process (motion capture, a SLAM node, the
/// emulator) publishes; the hardware bridge reads only the newest. History 1: a bridge that
/// starts after the publisher still gets a start pose.
pub const POSE: ServiceQos = ServiceQos {
    max_publishers: 2,
    max_subscribers: 4,
    max_nodes: PUBLIC_NODES,
    subscriber_max_buffer_size: 8,
    history_size: 1,
    subscriber_max_borrowed_samples: 2,
    publisher_max_loaned_samples: 2,
    default_buffer: 4,
};

/// `rtdrive/<instance>/telemetry/odometry`: the plant's telemetry thread publishes at
/// `[plant] odometry_hz`; clients, gateways and live views read. History 1: a reader that
/// attaches late gets the newest.
pub const ODOMETRY: ServiceQos = TELEMETRY_STATE;

/// The event service of a pair's real-time service: one notifier, one listener.
pub const RT_EVENT: EventQos = EventQos {
    max_notifiers: 1,
    max_listeners: 1,
    max_nodes: RT_NODES,
    event_id_max_value: 1,
};

/// The event service of every public service.
pub const EVENT: EventQos = EventQos {
    max_notifiers: 8,
    max_listeners: 8,
    max_nodes: PUBLIC_NODES,
    event_id_max_value: 1,
};

/// The QoS of `kind`'s public service (the telemetry copy for state and command).
pub const fn qos(kind: ServiceKind) -> &'static ServiceQos {
    qos_of(kind, false)
}

/// The QoS of `kind`'s service: the pair's real-time one (`rt`, state and command only) or the
/// public one.
pub const fn qos_of(kind: ServiceKind, rt: bool) -> &'static ServiceQos {
    match (kind, rt) {
        (ServiceKind::State, true) => &RT_STATE,
        (ServiceKind::Command, true) => &RT_COMMAND,
        (ServiceKind::State, false) => &TELEMETRY_STATE,
        (ServiceKind::Command, false) => &TELEMETRY_COMMAND,
        (ServiceKind::Setpoint, _) => &SETPOINT,
        (ServiceKind::Status, _) => &STATUS,
        (ServiceKind::PlantStatus, _) => &PLANT_STATUS,
        (ServiceKind::Pose, _) => &POSE,
        (ServiceKind::Odometry, _) => &ODOMETRY,
    }
}

/// The QoS of `service`.
pub fn of(service: ServiceId) -> &'static ServiceQos {
    qos_of(service.kind, service.is_rt())
}

/// The QoS of the event service paired with `service`.
pub fn event_of(service: ServiceId) -> &'static EventQos {
    if service.is_rt() {
        &RT_EVENT
    } else {
        &EVENT
    }
}
