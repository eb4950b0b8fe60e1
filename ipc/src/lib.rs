//! rtdrive IPC (draft)
pub mod config;
pub mod discovery;
pub mod error;
pub mod event;
pub mod names;
pub mod payload;
pub mod pubsub;
pub mod qos;
pub mod signals;

pub use config::{open_node, ConfigError, IpcConfig, NodeError};
pub use error::{NotifyError, OpenError, PublishError, ReceiveError, WaitError};
pub use event::{Listener, Notifier, Wake};
pub use names::{InstanceName, InstanceNameError, Role, ServiceId, ServiceKind};
pub use payload::*;
pub use pubsub::*;
