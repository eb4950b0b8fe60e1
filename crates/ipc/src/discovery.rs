//! Finding running rtdrive processes.
//!
//! iceoryx2 keeps a record of every node under the configured root path and prefix and
//! can tell whether the owning process is still alive (it holds a lock that dies with
//! the process). rtdrive daemons name their nodes `rtdrive-<role>-<instance>`
//! ([`crate::names::node_name`]), so listing nodes answers "is instance X already
//! running?" and "which instances exist on this machine?" without any extra registry
//! or pid file. Only processes using the same `root_path` and `prefix` are visible.
//!
//! Listing reads a few small files per node; it is meant for the client and for
//! start-up checks, not for a real-time loop.

use iceoryx2::node::{NodeCleanupFailure, NodeListFailure, NodeView};
use iceoryx2::prelude::{ipc, CallbackProgression, Node, NodeState};

use crate::config::{ConfigError, IpcConfig};
use crate::names::{parse_node_name, InstanceName, Role};

/// Whether a listed node's process is still running.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Liveness {
    /// The process is alive.
    Alive,
    /// The process died without cleaning up; the next node creation removes its
    /// resources.
    Dead,
}

/// One rtdrive process found by [`list_processes`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProcessInfo {
    /// Its role, from the node name.
    pub role: Role,
    /// Its instance, from the node name.
    pub instance: InstanceName,
    /// Its process id.
    pub pid: i32,
    /// Its executable's file name.
    pub executable: String,
    /// Alive or dead.
    pub liveness: Liveness,
}

/// Listing nodes failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DiscoveryError {
    /// The [`IpcConfig`] is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// iceoryx2 could not list the nodes under the root path.
    #[error("cannot list iceoryx2 nodes under {root_path:?}: {source}")]
    List {
        /// The configured root path.
        root_path: String,
        /// iceoryx2's reason.
        #[source]
        source: NodeListFailure,
    },
}

/// Every rtdrive node (of any instance) under `config`'s root path and prefix.
///
/// Nodes whose details cannot be read (another user's, or half-created) and nodes not
/// named by [`crate::names::node_name`] are skipped.
pub fn list_processes(config: &IpcConfig) -> Result<Vec<ProcessInfo>, DiscoveryError> {
    let iox = config.iceoryx_config()?;
    let mut found = Vec::new();
    let mut note = |liveness, details: &Option<iceoryx2::node::NodeDetails>| {
        if let Some(d) = details {
            if let Some((role, instance)) = parse_node_name(d.name().as_str()) {
                found.push(ProcessInfo {
                    role,
                    instance,
                    pid: d.process_id().value(),
                    executable: d.executable().to_string(),
                    liveness,
                });
            }
        }
    };
    let listed = Node::<ipc::Service>::list(&iox, |state| {
        match &state {
            NodeState::Alive(view) => note(Liveness::Alive, view.details()),
            NodeState::Dead(view) => note(Liveness::Dead, view.details()),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    });
    match listed {
        Ok(()) => Ok(found),
        Err(source) => Err(DiscoveryError::List {
            root_path: config.root_path.clone(),
            source,
        }),
    }
}

/// The unique id and name of every live iceoryx2 node under `config`'s root path and prefix
/// (rtdrive's or not; nodes without readable details are left out). For telling which process
/// sent a sample ([`crate::Origin::node`]).
pub fn alive_node_names(config: &IpcConfig) -> Result<Vec<(u128, String)>, DiscoveryError> {
    let iox = config.iceoryx_config()?;
    let mut found = Vec::new();
    let listed = Node::<ipc::Service>::list(&iox, |state| {
        if let NodeState::Alive(view) = &state {
            if let Some(d) = view.details() {
                found.push((view.id().value(), d.name().as_str().to_string()));
            }
        }
        CallbackProgression::Continue
    });
    match listed {
        Ok(()) => Ok(found),
        Err(source) => Err(DiscoveryError::List {
            root_path: config.root_path.clone(),
            source,
        }),
    }
}

/// Whether a live process of `role` exists for `config`'s instance.
pub fn role_alive(config: &IpcConfig, role: Role) -> Result<bool, DiscoveryError> {
    Ok(live_pid(config, role)?.is_some())
}

/// The pid of a live process of `role` for `config`'s instance, if there is one.
pub fn live_pid(config: &IpcConfig, role: Role) -> Result<Option<i32>, DiscoveryError> {
    let instance = config.instance_name()?;
    Ok(list_processes(config)?
        .iter()
        .find(|p| p.role == role && p.instance == instance && p.liveness == Liveness::Alive)
        .map(|p| p.pid))
}

/// Whether `config`'s instance is running, i.e. its controller
/// (`rtdrive-controller-<instance>`) is alive.
pub fn instance_alive(config: &IpcConfig) -> Result<bool, DiscoveryError> {
    role_alive(config, Role::Controller)
}

/// Names of the instances that have at least one live process, sorted, without repeats.
pub fn running_instances(config: &IpcConfig) -> Result<Vec<InstanceName>, DiscoveryError> {
    let mut v: Vec<InstanceName> = list_processes(config)?
        .into_iter()
        .filter(|p| p.liveness == Liveness::Alive)
        .map(|p| p.instance)
        .collect();
    v.sort_by(|a, b| a.as_str().cmp(b.as_str()));
    v.dedup();
    Ok(v)
}

/// What [`remove_dead_nodes`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DeadNodeCleanup {
    /// Names of the dead nodes whose resources were removed.
    pub removed: Vec<String>,
    /// Dead nodes whose resources could not be removed, with iceoryx2's reason.
    pub failed: Vec<(String, NodeCleanupFailure)>,
    /// Nodes whose state could not be determined (half-created, or unreadable).
    pub undetermined: usize,
}

/// Removes the resources of every dead node under `config`'s root path and prefix: the
/// files and shared memory of processes that died without cleaning up (SIGKILL, a crash).
///
/// iceoryx2 does the same silently whenever a node is created; a daemon calls this at start,
/// once it holds its [`crate::Claim`] and before it opens its nodes, so that it can log what a
/// crashed predecessor left. Takes on the order of a millisecond: never on the real-time path.
pub fn remove_dead_nodes(config: &IpcConfig) -> Result<DeadNodeCleanup, DiscoveryError> {
    let iox = config.iceoryx_config()?;
    let mut report = DeadNodeCleanup::default();
    let listed = Node::<ipc::Service>::list(&iox, |state| {
        match state {
            NodeState::Dead(view) => {
                let name = view
                    .details()
                    .as_ref()
                    .map_or_else(|| format!("{:?}", view.id()), |d| d.name().to_string());
                match view.try_remove_stale_resources() {
                    Ok(()) => report.removed.push(name),
                    Err(e) => report.failed.push((name, e)),
                }
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.undetermined += 1,
            NodeState::Alive(_) => {}
        }
        CallbackProgression::Continue
    });
    match listed {
        Ok(()) => Ok(report),
        Err(source) => Err(DiscoveryError::List {
            root_path: config.root_path.clone(),
            source,
        }),
    }
}
