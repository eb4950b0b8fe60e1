//! The plant's iceoryx2 transport: the loop thread's ports behind [`PlantTransport`].
//!
//! The loop itself — the clocks, the listen window, the tick — is
//! [`rtdrive_loop::plant_loop::PlantLoop`], shared with the bench's socket loops; this module is
//! only how states and commands cross iceoryx2 (`docs/runtime.md`, "Services"). The command wait
//! is [`Listener::wait_until`], a `ppoll` on the listener's socket with a high-resolution
//! timeout: iceoryx2's own `wait_timeout` rounds its socket timeout to the kernel's jiffy (4 ms
//! at `CONFIG_HZ=250`).

use rtdrive_ipc::{
    CommandSubscriber, IpcConfig, IpcNode, Listener, NotifyError, OpenError, PublishError,
    ReceiveError, ServiceKind, StatePublisher, StateSample, WaitError, Wake as IpcWake,
    WheelTorqueCommand,
};
use rtdrive_loop::transport::{PlantTransport, Wake};

/// What the plant's iceoryx2 ports can fail with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum IpcError {
    /// Publishing the state failed.
    #[error(transparent)]
    Publish(#[from] PublishError),
    /// Notifying the state event failed.
    #[error(transparent)]
    Notify(#[from] NotifyError),
    /// Receiving commands failed.
    #[error(transparent)]
    Receive(#[from] ReceiveError),
    /// Waiting on the command event failed (other than by a signal).
    #[error(transparent)]
    Wait(#[from] WaitError),
}

/// The loop thread's ports. Create them on the loop thread (they are not `Send`).
pub struct LoopPorts {
    /// Publishes [`StateSample`]s and notifies the state event.
    pub state_tx: StatePublisher,
    /// Receives commands.
    pub cmd_rx: CommandSubscriber,
    /// Wakes on the command event.
    pub cmd_wake: Listener,
    /// The test hook that stalls this thread alone ([`rtdrive_edge::test_hook`]), if armed.
    pub stall: Option<rtdrive_edge::test_hook::StallHook>,
}

impl LoopPorts {
    /// Opens the three ports on `node` for `ipc`'s instance.
    pub fn open(node: &IpcNode, ipc: &IpcConfig) -> Result<Self, OpenError> {
        Ok(LoopPorts {
            state_tx: StatePublisher::create(node, ipc)?,
            cmd_rx: CommandSubscriber::create(node, ipc)?,
            cmd_wake: Listener::create(node, ipc, ServiceKind::Command)?,
            stall: None,
        })
    }
}

impl PlantTransport for LoopPorts {
    type Error = IpcError;

    fn publish_state(&mut self, state: &StateSample) -> Result<(), IpcError> {
        if let Some(hook) = &self.stall {
            hook.check();
        }
        Ok(self.state_tx.publish(state)?)
    }

    fn notify_state(&mut self) -> Result<(), IpcError> {
        self.state_tx.notify()?;
        Ok(())
    }

    fn next_command(&mut self) -> Result<Option<WheelTorqueCommand>, IpcError> {
        Ok(self.cmd_rx.try_receive()?)
    }

    fn wait_for_command_until(&mut self, deadline_ns: u64) -> Result<Wake, IpcError> {
        match self.cmd_wake.wait_until(deadline_ns) {
            Ok(IpcWake::Notified { .. }) => Ok(Wake::Ready),
            Ok(IpcWake::TimedOut) => Ok(Wake::TimedOut),
            Err(WaitError::Interrupted { .. }) => Ok(Wake::Interrupted),
            Err(e) => Err(e.into()),
        }
    }

    fn command_seq_gaps(&self) -> u64 {
        self.cmd_rx.stats().missed
    }
}

/// The product's plant loop: the shared loop over iceoryx2.
pub type PlantLoop<B> = rtdrive_loop::plant_loop::PlantLoop<B, LoopPorts>;

/// A fault that ends the product's plant loop.
pub type LoopError = rtdrive_loop::plant_loop::LoopError<IpcError>;
