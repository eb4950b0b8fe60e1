//! # rtdrive-ipc
//!
//! The inter-process interface of rtdrive: the payloads the plant, the controller and
//! the client exchange, the names of the services that carry them, their sizing, and
//! typed endpoints over [iceoryx2](https://docs.rs/iceoryx2) 0.10.
//!
//! ## Why iceoryx2, and why these wrappers
//!
//! The control loop runs at a hard rate; every microsecond between "plant state
//! measured" and "torque applied" is control error. iceoryx2 passes a sample by writing
//! it once into shared memory and handing the reader an offset: a one-way hand-over
//! costs about 0.5 µs with a spinning receiver, with no kernel involvement, no
//! serialisation and no daemon.
//!
//! Raw iceoryx2 leaves three decisions to every caller that must be the same in every
//! process: the service name, the payload layout, and the QoS (queue depths, port and
//! node limits) with which the service is created. A mismatch means a service that
//! cannot be opened, or — worse — gigabytes of preallocated memory locked by
//! `mlockall`. This crate makes those decisions once:
//!
//! * [`payload`]: `#[repr(C)]` POD payloads with versioned type names;
//! * [`names`]: `rtdrive/<instance>/<service>`, the pair's real-time services
//!   `rtdrive/<instance>/rt/<pairing>/…`, and validated instance names;
//! * [`qos`]: one const, deliberately small QoS per service;
//! * [`IpcConfig`] / [`open_node`]: root path, prefix and queue depths, with the
//!   iceoryx2 configuration built in code (no config file is looked up);
//! * [`pubsub`] and [`event`]: typed publishers/subscribers and wake-ups;
//! * [`discovery`]: "is instance X running?" for the client, and the clean-up of dead nodes;
//! * [`claim`]: one daemon per instance and role, and the ownership of iceoryx2's files;
//! * [`boot_prefix`]: a shared-memory prefix drawn anew at every boot.
//!
//! ## Example
//!
//! ```
//! use rtdrive_ipc::{open_node, IpcConfig, StatePublisher, StateSample, StateSubscriber};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let mut config = IpcConfig::for_instance(format!("doc-{}", std::process::id()));
//! config.root_path = format!("/tmp/rtdrive-doc-{}/", std::process::id());
//!
//! let node = open_node(&config, "rtdrive-bench-doc")?;
//! // The pair's real-time state service (the daemons' RT threads): `config.rt(pairing)`;
//! // `config` alone is the telemetry copy everyone else reads.
//! let rt = config.rt(rtdrive_ipc::Pairing::draw());
//! let mut state_rx = StateSubscriber::create(&node, &rt)?;
//! let state_tx = StatePublisher::create(&node, &rt)?;
//!
//! state_tx.publish(&StateSample {
//!     seq: 1,
//!     x: 0.5,
//!     flags: StateSample::VALID_POSE | StateSample::SIMULATED,
//!     ..Default::default()
//! })?;
//!
//! let latest = state_rx.take_latest()?.expect("a sample was published");
//! assert_eq!(latest.seq, 1);
//! assert_eq!(latest.x, 0.5);
//! # drop((state_rx, state_tx, node));
//! # let _ = std::fs::remove_dir_all(&config.root_path);
//! # Ok(())
//! # }
//! ```
//!
//! ## Rules of use
//!
//! * **Ports are single-threaded.** Publishers, subscribers, listeners and notifiers
//!   are neither `Send` nor `Sync` (iceoryx2's `ipc::Service` uses `Rc` internally).
//!   Create them on the thread that uses them; a [`Node`](iceoryx2::node::Node) is
//!   `Send`.
//! * **Create everything at start-up.** Creating a node cleans up resources of dead
//!   processes (a millisecond or two); creating ports maps shared memory; the first
//!   send/receive after a peer port appears maps the new connection. In steady state
//!   receive, notify and wait allocate nothing; publish makes one small allocation
//!   inside iceoryx2 0.10 (see [`pubsub`] and `tests/no_alloc.rs`).
//! * **Signals are yours.** By default nodes do not install signal handlers
//!   ([`IpcConfig::iceoryx_signal_handling`]).
//! * **Isolation** between setups on one machine comes from the instance name (in
//!   every service name) and the `prefix` (on every shared-memory object); `root_path`
//!   only places iceoryx2's files.

#![deny(missing_docs)]

pub mod boot_prefix;
pub mod claim;
pub mod config;
pub mod discovery;
pub mod error;
pub mod event;
pub mod names;
pub mod payload;
pub mod pubsub;
pub mod qos;

pub use boot_prefix::{BootPrefix, BootPrefixError, BOOT_PREFIX_FILE};
pub use claim::{
    check_ownership, global_segments, restrict_global_segments, Claim, ClaimError, OwnershipError,
};
pub use config::{open_node, ConfigError, IpcConfig, NodeError};
pub use discovery::{
    alive_node_names, instance_alive, list_processes, live_pid, remove_dead_nodes, role_alive,
    running_instances, DeadNodeCleanup, DiscoveryError, Liveness, ProcessInfo,
};
pub use error::{NotifyError, OpenError, PublishError, ReceiveError, WaitError};
pub use event::{Listener, Notifier, Wake};
pub use names::{
    node_name, rt_service_name, InstanceName, InstanceNameError, Pairing, Role, ServiceId,
    ServiceKind,
};
pub use payload::{
    CommandKind, ControlMode, ControllerStatus, FaultCause, Odometry, OperatingState, Payload,
    PlantStatus, PoseSample, Setpoint, SetpointKind, StateReason, StateSample, StatusPayload,
    UnknownDiscriminant, WheelTorqueCommand,
};
pub use pubsub::{
    CommandPublisher, CommandSubscriber, ControllerStatusPublisher, Drain, OdometryPublisher,
    OdometrySubscriber, Origin, PlantStatusPublisher, PosePublisher, PoseSubscriber,
    PublishOrNotifyError, Publisher, PublisherBuilder, SetpointPublisher, SetpointSubscriber,
    StatePublisher, StateSubscriber, StatusPublisher, StatusSubscriber, Subscriber,
    SubscriberBuilder, SubscriberStats,
};

/// The iceoryx2 crate this crate is built on, for callers that need its types
/// (`Node`, `ipc::Service`) without a separate dependency.
pub use iceoryx2;

/// The iceoryx2 node type used by all rtdrive endpoints.
pub type IpcNode = iceoryx2::node::Node<iceoryx2::service::ipc::Service>;
