//! [`IpcConfig`]: where an instance's shared resources live, and how to open a node.
//!
//! iceoryx2 normally finds its configuration by probing `config/iceoryx2.toml` in the
//! *working directory*, then the user's and the system's config directories. A daemon
//! whose behaviour depends on the directory it was started from is a debugging trap,
//! so rtdrive never uses that lookup: [`IpcConfig::iceoryx_config`] builds an
//! [`iceoryx2::config::Config`] from scratch (`Config::default()` reads no file) and
//! [`open_node`] hands it to every node explicitly. One path inside iceoryx2 0.10 still looks:
//! cleaning up a dead node that left no details file falls back to `Config::global_config()`,
//! which probes `config/iceoryx2.toml` in the working directory, the user's and `/etc/iceoryx2/`
//! (seen with strace); under the shipped units all three are writable only by root or the
//! service user.
//!
//! Two settings isolate rtdrive from other iceoryx2 users and test runs from each other:
//!
//! * `root_path`: directory for iceoryx2's files (static service configs, node
//!   monitoring files, the unix-datagram sockets used for event wake-ups).
//! * `prefix`: prepended to every file *and* to every POSIX shared-memory object
//!   (`/dev/shm/<prefix>…`). Shared memory has one flat, machine-wide namespace, so
//!   `root_path` alone does **not** separate two setups that use the same service
//!   names; the service names (which contain the instance) and the prefix do.
//!
//! The iceoryx2 defaults for anything rtdrive does not size per service are also set
//! small here (see [`crate::qos`] for why sizes matter).

use iceoryx2::config::Config;
use iceoryx2::node::NodeCreationFailure;
use iceoryx2::prelude::{
    ipc, BackpressureStrategy, FileName, Node, NodeBuilder, NodeName, Path, SemanticString,
    SignalHandlingMode,
};
use serde::{Deserialize, Serialize};

use crate::names::{InstanceName, InstanceNameError, Pairing, ServiceId, ServiceKind};
use crate::qos;

/// Longest accepted `root_path`, in bytes.
///
/// Event wake-ups go through unix datagram sockets named
/// `<root_path><prefix><39-digit port id>.event`, and a socket path must fit the
/// 108-byte `sun_path`; 48 + 12 + 39 + 6 leaves room.
pub const MAX_ROOT_PATH_LEN: usize = 48;

/// Longest accepted `prefix`, in bytes (see [`MAX_ROOT_PATH_LEN`]).
pub const MAX_PREFIX_LEN: usize = 12;

/// IPC settings shared by every rtdrive process of an instance.
///
/// Deserialises from e.g. the `[ipc]` table of a TOML file; unknown keys are an error
/// and every key has a default.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// Instance name, `[A-Za-z0-9_-]{1,64}`; services are `rtdrive/<instance>/…`.
    pub instance: String,
    /// Absolute directory for iceoryx2's files (at most [`MAX_ROOT_PATH_LEN`] bytes).
    pub root_path: String,
    /// Prefix of every iceoryx2 file and shared-memory object, `[A-Za-z0-9_.-]{1,12}`.
    pub prefix: String,
    /// Draw the prefix anew at every boot instead of using `prefix`: the first daemon to start
    /// after a boot draws `rt<8 random hex digits>_` into `<root_path>shm-prefix`, and every
    /// process of the installation uses that (see [`crate::boot_prefix`]). Needs a root path
    /// of this user's that other users cannot enter (the units' `/run/rtdrive/`, mode 0750).
    pub boot_prefix: bool,
    /// Queue depth of state subscribers (the controller's input).
    pub state_buffer: usize,
    /// Queue depth of command subscribers (the plant's input).
    pub command_buffer: usize,
    /// Let iceoryx2 handle SIGINT/SIGTERM (its `SignalHandlingMode::HandleTerminationRequests`).
    ///
    /// Off by default: rtdrive daemons install their own handlers. See [`open_node`] for
    /// what "off" guarantees. When on, iceoryx2 captures SIGINT/SIGTERM (they no longer
    /// terminate the process) once `Node::wait` is first called.
    pub iceoryx_signal_handling: bool,
    /// The pairing whose real-time state and command services the endpoints built with this
    /// config are on; `None` (every config read from a file): the telemetry services. Only
    /// the daemons' real-time threads set it ([`IpcConfig::rt`]).
    #[serde(skip)]
    pub pairing: Option<Pairing>,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            instance: "default".to_owned(),
            root_path: "/tmp/rtdrive/".to_owned(),
            prefix: "rtdrive_".to_owned(),
            boot_prefix: false,
            state_buffer: qos::RT_STATE.default_buffer,
            command_buffer: qos::RT_COMMAND.default_buffer,
            iceoryx_signal_handling: false,
            pairing: None,
        }
    }
}

/// An [`IpcConfig`] value is unusable.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// `instance` is not a valid instance name.
    #[error(transparent)]
    Instance(#[from] InstanceNameError),
    /// `root_path` is unusable.
    #[error("invalid ipc root_path {path:?}: {reason}")]
    RootPath {
        /// The rejected path.
        path: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// `prefix` is unusable.
    #[error("invalid ipc prefix {prefix:?}: {reason}")]
    Prefix {
        /// The rejected prefix.
        prefix: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A queue depth is outside `1..=max` of its service.
    #[error("invalid ipc {field} = {value}: must be between 1 and {max} (the service's subscriber_max_buffer_size)")]
    Buffer {
        /// The config key.
        field: &'static str,
        /// The rejected value.
        value: usize,
        /// Largest value the service supports.
        max: usize,
    },
}

/// [`open_node`] failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NodeError {
    /// The [`IpcConfig`] is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The node name is not accepted by iceoryx2 (at most 128 bytes).
    #[error("invalid iceoryx2 node name {name:?} (at most 128 bytes)")]
    InvalidNodeName {
        /// The rejected name.
        name: String,
    },
    /// iceoryx2 could not generate a node id: its node-counter segment is unusable.
    #[error(
        "cannot create iceoryx2 node {name:?}: its node-counter segment {} is unusable (overwritten \
         by another user? it is world-writable, see docs/install.md): stop rtdrive's units, remove \
         it and start again",
        segments.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    )]
    GlobalSegment {
        /// The node name.
        name: String,
        /// The segments of the prefix found in `/dev/shm`.
        segments: Vec<std::path::PathBuf>,
    },
    /// The node-counter segment could not be restricted to this user.
    #[error(
        "cannot create iceoryx2 node {name:?}: cannot restrict its node-counter segment {} to \
         this user (chmod 0600): {reason}",
        path.display()
    )]
    Restrict {
        /// The node name.
        name: String,
        /// The segment.
        path: std::path::PathBuf,
        /// The system's reason.
        reason: String,
    },
    /// iceoryx2 could not create the node.
    #[error("cannot create iceoryx2 node {name:?} under {root_path:?}: {source}")]
    Create {
        /// The node name.
        name: String,
        /// The configured root path.
        root_path: String,
        /// iceoryx2's reason.
        #[source]
        source: NodeCreationFailure,
    },
}

impl IpcConfig {
    /// A default config for `instance`.
    pub fn for_instance(instance: impl Into<String>) -> Self {
        Self {
            instance: instance.into(),
            ..Self::default()
        }
    }

    /// This config for a real-time thread of `pairing`: its state and command endpoints are
    /// on the pair's services `rtdrive/<instance>/rt/<pairing>/…`, which nobody but the two
    /// daemons' real-time threads opens (`docs/runtime.md`, "Services").
    pub fn rt(&self, pairing: Pairing) -> IpcConfig {
        IpcConfig {
            pairing: Some(pairing),
            ..self.clone()
        }
    }

    /// The service of `kind` an endpoint built with this config is on.
    pub fn service_id(&self, kind: ServiceKind) -> Result<ServiceId, ConfigError> {
        Ok(ServiceId::with_pairing(
            self.instance_name()?,
            kind,
            self.pairing,
        ))
    }

    /// The validated instance name.
    pub fn instance_name(&self) -> Result<InstanceName, ConfigError> {
        Ok(InstanceName::new(&self.instance)?)
    }

    /// Checks every field; the builders and [`open_node`] call this too.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.instance_name()?;
        self.root_path()?;
        self.prefix()?;
        check_buffer("state_buffer", self.state_buffer, &qos::RT_STATE)?;
        check_buffer("command_buffer", self.command_buffer, &qos::RT_COMMAND)?;
        Ok(())
    }

    /// The subscriber queue depth this config asks for on `kind` (`state_buffer` and
    /// `command_buffer` size the real-time services' queues).
    pub fn buffer_for(&self, kind: ServiceKind) -> usize {
        match (kind, self.pairing) {
            (ServiceKind::State, Some(_)) => self.state_buffer,
            (ServiceKind::Command, Some(_)) => self.command_buffer,
            (other, p) => qos::qos_of(other, p.is_some()).default_buffer,
        }
    }

    /// `root_path`, validated and with a trailing `/`.
    pub fn root_path(&self) -> Result<String, ConfigError> {
        let err = |reason| ConfigError::RootPath {
            path: self.root_path.clone(),
            reason,
        };
        let p = self.root_path.as_str();
        if !p.starts_with('/') {
            return Err(err("must be an absolute path"));
        }
        if !p
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"/_.-".contains(&b))
        {
            return Err(err("only A-Z, a-z, 0-9, '/', '_', '.' and '-' are allowed"));
        }
        if p.split('/').any(|c| c == "..") {
            return Err(err("must not contain '..'"));
        }
        let mut p = p.to_owned();
        if !p.ends_with('/') {
            p.push('/');
        }
        if p.len() > MAX_ROOT_PATH_LEN {
            return Err(err(
                "longer than 48 bytes (event socket paths must fit into 108 bytes)",
            ));
        }
        Ok(p)
    }

    fn prefix(&self) -> Result<&str, ConfigError> {
        let err = |reason| ConfigError::Prefix {
            prefix: self.prefix.clone(),
            reason,
        };
        let p = self.prefix.as_str();
        if p.is_empty() {
            return Err(err("must not be empty"));
        }
        if p.len() > MAX_PREFIX_LEN {
            return Err(err("longer than 12 bytes"));
        }
        if !p
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"_.-".contains(&b))
        {
            return Err(err("only A-Z, a-z, 0-9, '_', '.' and '-' are allowed"));
        }
        Ok(p)
    }

    /// Builds the iceoryx2 configuration for this instance; reads no file.
    pub fn iceoryx_config(&self) -> Result<Config, ConfigError> {
        self.validate()?;
        let root = self.root_path()?;
        let root = Path::new(root.as_bytes()).map_err(|_| ConfigError::RootPath {
            path: self.root_path.clone(),
            reason: "rejected by iceoryx2",
        })?;
        let prefix = FileName::new(self.prefix()?.as_bytes()).map_err(|_| ConfigError::Prefix {
            prefix: self.prefix.clone(),
            reason: "rejected by iceoryx2",
        })?;

        let mut config = Config::default();
        config.global.set_root_path(&root);
        config.global.prefix = prefix;

        // Small defaults for anything not sized explicitly per service (rtdrive sizes all
        // of its services, but a port created through the raw iceoryx2 API on one of our
        // nodes must not silently get the large defaults).
        let ps = &mut config.defaults.publish_subscribe;
        ps.max_publishers = 1;
        ps.max_subscribers = 4;
        ps.max_nodes = qos::MAX_NODES;
        ps.subscriber_max_buffer_size = 4;
        ps.subscriber_max_borrowed_samples = 2;
        ps.publisher_max_loaned_samples = 2;
        ps.publisher_history_size = 1;
        ps.enable_safe_overflow = true;
        ps.backpressure_strategy = BackpressureStrategy::DiscardData;
        // Per-subscriber heap buffer for connections of departed publishers (default 128).
        ps.subscriber_expired_connection_buffer = 4;

        let ev = &mut config.defaults.event;
        ev.max_listeners = qos::EVENT.max_listeners;
        ev.max_notifiers = qos::EVENT.max_notifiers;
        ev.max_nodes = qos::EVENT.max_nodes;
        ev.event_id_max_value = qos::EVENT.event_id_max_value;

        let rr = &mut config.defaults.request_response;
        rr.max_servers = 1;
        rr.max_clients = 2;
        rr.max_nodes = qos::MAX_NODES;
        rr.max_active_requests_per_client = 1;
        rr.max_response_buffer_size = 2;
        rr.max_borrowed_responses_per_pending_response = 1;
        rr.max_loaned_requests = 1;
        rr.server_max_loaned_responses_per_request = 1;
        rr.client_expired_connection_buffer = 4;
        rr.server_expired_connection_buffer = 4;

        let bb = &mut config.defaults.blackboard;
        bb.max_readers = 4;
        bb.max_nodes = qos::MAX_NODES;

        Ok(config)
    }
}

fn check_buffer(
    field: &'static str,
    value: usize,
    qos: &qos::ServiceQos,
) -> Result<(), ConfigError> {
    let max = qos.subscriber_max_buffer_size;
    if value == 0 || value > max {
        return Err(ConfigError::Buffer { field, value, max });
    }
    Ok(())
}

/// Creates an iceoryx2 node named `name` with `config`'s iceoryx2 configuration.
///
/// Use [`crate::names::node_name`] for daemons (`rtdrive-controller-<instance>` …) so
/// that [`crate::discovery`] can find them.
///
/// Creating a node also removes the resources of dead nodes (processes that crashed)
/// under the same root path/prefix; that takes on the order of a millisecond or two,
/// so create nodes during start-up, never on the real-time path.
///
/// # Signals
///
/// Unless `iceoryx_signal_handling` is set, the node is created with
/// `SignalHandlingMode::Disabled`: iceoryx2 then never installs a signal handler (in
/// 0.10 its process-wide SIGINT/SIGTERM capture is installed lazily, on the first
/// `Node::wait` of a node in `HandleTerminationRequests` mode, and rtdrive's ports never
/// trigger it). SIGINT/SIGTERM keep whatever disposition the process gives them; the
/// test `signals_untouched` checks this for every endpoint type.
pub fn open_node(config: &IpcConfig, name: &str) -> Result<Node<ipc::Service>, NodeError> {
    let iox_config = config.iceoryx_config()?;
    let node_name = NodeName::new(name).map_err(|_| NodeError::InvalidNodeName {
        name: name.to_owned(),
    })?;
    let mode = if config.iceoryx_signal_handling {
        SignalHandlingMode::HandleTerminationRequests
    } else {
        SignalHandlingMode::Disabled
    };
    restrict_global_segment(config, &iox_config, &node_name)?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&iox_config)
        .signal_handling_mode(mode)
        .create::<ipc::Service>()
        .map_err(|source| match source {
            NodeCreationFailure::UnableToGenerateUniqueNodeId => NodeError::GlobalSegment {
                name: name.to_owned(),
                segments: crate::claim::global_segments(config),
            },
            source => NodeError::Create {
                name: name.to_owned(),
                root_path: config.root_path.clone(),
                source,
            },
        })
}

/// Opens, or creates, iceoryx2's node-counter segment of `config`'s prefix on its own — the
/// first step of a node's creation — and closes it to other users (mode 0600) at once.
///
/// iceoryx2 0.10 creates that segment with mode 0666 whatever the umask (`enable_global_access`
/// in its `GlobalManagementSegment`), so any local user could overwrite it and make every later
/// node creation fail. The segment is made here through the same call iceoryx2 makes
/// (`UniqueSystemId::generate` for a node, which only increments the counter once more), and
/// restricted before the rest of the node is built: the segment is open to others only between
/// iceoryx2's `fchmod` and this process's `chmod`, a few microseconds (docs/install.md,
/// "Residual risk"). A process that opened it in that window keeps its descriptor; one that
/// comes later is refused by the kernel. Every process of the installation runs as one user, so
/// 0600 takes nothing from them. A segment of another user is left alone (the ownership check
/// refuses it, see [`crate::check_ownership`]).
fn restrict_global_segment(
    config: &IpcConfig,
    iox_config: &Config,
    node_name: &NodeName,
) -> Result<(), NodeError> {
    use iceoryx2::prelude::ipc::Service;
    use iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
    use iceoryx2::unique_id_generator::{Entity, UniqueIdGenerator};
    // A failure here (an overwritten segment) is the node creation's to report.
    let _ = UniqueSystemId::generate::<Service>(Entity::Node(node_name.clone()), iox_config);
    crate::claim::restrict_global_segments(config).map_err(|e| NodeError::Restrict {
        name: node_name.as_str().to_owned(),
        path: e.path,
        reason: e.source.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        let c = IpcConfig::default();
        c.validate().unwrap();
        let iox = c.iceoryx_config().unwrap();
        assert_eq!(iox.global.root_path().as_bytes(), b"/tmp/rtdrive/");
        assert_eq!(iox.global.prefix.as_bytes(), b"rtdrive_");
    }

    #[test]
    fn rejects_bad_values() {
        let bad = |f: fn(&mut IpcConfig)| {
            let mut c = IpcConfig::default();
            f(&mut c);
            c.validate().unwrap_err()
        };
        assert!(matches!(
            bad(|c| c.root_path = "relative/".into()),
            ConfigError::RootPath { .. }
        ));
        assert!(matches!(
            bad(|c| c.root_path = format!("/{}", "x".repeat(60))),
            ConfigError::RootPath { .. }
        ));
        assert!(matches!(
            bad(|c| c.prefix = "a/b".into()),
            ConfigError::Prefix { .. }
        ));
        assert!(matches!(
            bad(|c| c.state_buffer = 0),
            ConfigError::Buffer { .. }
        ));
        assert!(matches!(
            bad(|c| c.instance = "a b".into()),
            ConfigError::Instance(_)
        ));
    }
}
