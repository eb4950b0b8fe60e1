//! The daemons' first step on the IPC side: claim the instance's role, then clean up after
//! processes that died.
//!
//! Both before anything else is opened or written, so that the loser of two daemons started at
//! the same moment exits having touched nothing (see [`rtdrive_ipc::claim`] for why a lock and
//! not a look), and so that a crashed predecessor's files are gone, and logged, before this
//! daemon creates its own.

use rtdrive_ipc::{Claim, ClaimError, IpcConfig, Role};

/// Claims `role` of `ipc`'s instance and removes dead nodes' resources, logging what was
/// removed under `daemon`'s name. A clean-up failure is a warning, not a reason to stop.
pub fn claim_instance(daemon: &str, ipc: &IpcConfig, role: Role) -> Result<Claim, ClaimError> {
    let claim = Claim::take(ipc, role)?;
    match rtdrive_ipc::remove_dead_nodes(ipc) {
        Ok(cleanup) => {
            if !cleanup.removed.is_empty() {
                crate::log::line(
                    daemon,
                    format_args!(
                        "removed what {} dead process(es) left: {}",
                        cleanup.removed.len(),
                        cleanup.removed.join(", ")
                    ),
                );
            }
            for (node, why) in &cleanup.failed {
                crate::log::line(
                    daemon,
                    format_args!("warning: cannot remove the dead node {node}: {why:?}"),
                );
            }
            if cleanup.undetermined > 0 {
                crate::log::line(
                    daemon,
                    format_args!(
                        "warning: {} iceoryx2 node(s) under {} are neither alive nor dead \
                         (half-created or unreadable); left in place",
                        cleanup.undetermined, ipc.root_path
                    ),
                );
            }
        }
        Err(e) => crate::log::line(
            daemon,
            format_args!("warning: cannot look for dead nodes: {e}"),
        ),
    }
    Ok(claim)
}
