//! The controller's iceoryx2 transport: the ports of the RT thread behind
//! [`ControllerTransport`].
//!
//! Everything the cycle decides lives in `rtdrive_loop::controller`; this is only how states,
//! setpoints and commands cross iceoryx2 (`docs/runtime.md`, "Services"). The RT thread's ports
//! are on the pair's real-time services only (`rtdrive/<instance>/rt/<pairing>/…`), which no
//! other process opens; setpoints come from the setpoint thread through
//! [`SetpointInlet`], and every command goes to it too for `telemetry/command`.

use rtdrive_ipc::{
    CommandPublisher, IpcConfig, IpcNode, Listener, OpenError, PublishOrNotifyError, ReceiveError,
    ServiceKind, Setpoint, StateSample, StateSubscriber, WaitError, Wake as IpcWake,
    WheelTorqueCommand,
};
use rtdrive_loop::inlet::SetpointInlet;
use rtdrive_loop::transport::{ControllerTransport, Newest, Wake};
use rtdrive_rt::Producer;

/// What the iceoryx2 ports of the controller can fail with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum IpcError {
    /// Receiving a state or setpoint failed.
    #[error(transparent)]
    Receive(#[from] ReceiveError),
    /// Publishing or notifying a command failed.
    #[error(transparent)]
    Publish(#[from] PublishOrNotifyError),
    /// Waiting on the state event failed.
    #[error(transparent)]
    Wait(#[from] WaitError),
}

/// The ports the cycle uses, all created on the RT thread (they are not `Send`).
pub struct IpcControllerTransport {
    /// Receives states.
    pub state_rx: StateSubscriber,
    /// Wakes on the state event.
    pub state_wake: Listener,
    /// Publishes commands and notifies the command event.
    pub command_tx: CommandPublisher,
    /// Setpoints from the setpoint thread.
    pub setpoints: SetpointInlet,
    /// Every command published, to the setpoint thread for `telemetry/command` (a full ring
    /// drops it for the readers, counted).
    pub telemetry: Producer<WheelTorqueCommand>,
    /// The test hook that stalls this thread alone ([`rtdrive_edge::test_hook`]), if armed.
    pub stall: Option<rtdrive_edge::test_hook::StallHook>,
    /// The test hook that writes down this thread's system calls beyond the cycle's
    /// ([`rtdrive_edge::test_hook::SyscallWatch`]), if armed.
    pub syscalls: Option<rtdrive_edge::test_hook::SyscallWatch>,
}

impl IpcControllerTransport {
    /// Opens the three ports on `node`; `rt` is the instance's config for this controller's
    /// pairing ([`IpcConfig::rt`]).
    pub fn open(
        node: &IpcNode,
        rt: &IpcConfig,
        setpoints: SetpointInlet,
        telemetry: Producer<WheelTorqueCommand>,
    ) -> Result<Self, OpenError> {
        Ok(IpcControllerTransport {
            state_rx: StateSubscriber::create(node, rt)?,
            state_wake: Listener::create(node, rt, ServiceKind::State)?,
            command_tx: CommandPublisher::create(node, rt)?,
            setpoints,
            telemetry,
            stall: None,
            syscalls: None,
        })
    }
}

impl ControllerTransport for IpcControllerTransport {
    type Error = IpcError;

    fn take_newest_state(&mut self) -> Result<Option<Newest<StateSample>>, IpcError> {
        if let Some(hook) = &self.stall {
            hook.check();
        }
        let value = self.state_rx.take_latest()?;
        // The watch counts cycles with a state from the peer: a plant that comes up late
        // connects before the watch starts.
        if let (Some(watch), Some(_)) = (&mut self.syscalls, &value) {
            watch.check();
        }
        Ok(value.map(|value| Newest {
            value,
            skipped: self.state_rx.last_drain().discarded,
        }))
    }

    fn next_state(&mut self) -> Result<Option<StateSample>, IpcError> {
        Ok(self.state_rx.try_receive()?)
    }

    fn next_setpoint(&mut self) -> Result<Option<Setpoint>, IpcError> {
        Ok(self.setpoints.take())
    }

    fn publish_command(&mut self, command: &WheelTorqueCommand) -> Result<(), IpcError> {
        let sent = self.command_tx.publish_and_notify(command);
        self.telemetry.push(*command);
        Ok(sent?)
    }

    fn wait_for_state_until(&mut self, deadline_ns: u64) -> Result<Wake, IpcError> {
        match self.state_wake.wait_until(deadline_ns) {
            Ok(IpcWake::Notified { .. }) => Ok(Wake::Ready),
            Ok(IpcWake::TimedOut) => Ok(Wake::TimedOut),
            Err(WaitError::Interrupted { .. }) => Ok(Wake::Interrupted),
            Err(e) => Err(e.into()),
        }
    }
}
