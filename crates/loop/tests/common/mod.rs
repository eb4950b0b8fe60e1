//! What the controller-cycle tests share: an in-memory transport and cycles of the shipped
//! scenarios.

#![allow(dead_code)]

use std::collections::VecDeque;
use std::sync::Arc;

use rtdrive_ipc::{Setpoint, StateSample, WheelTorqueCommand};
use rtdrive_loop::controller::{ControlCycle, LoopCounters, OutletReceivers, Outlets};
use rtdrive_loop::timing::LoopTiming;
use rtdrive_loop::transport::{ControllerTransport, Newest, Wake};

/// States queued in memory; commands collected. (The transports themselves are tested over
/// iceoryx2 and sockets in their own crates.)
#[derive(Default)]
pub struct Queue {
    pub states: VecDeque<StateSample>,
    pub setpoints: VecDeque<Setpoint>,
    pub commands: Vec<WheelTorqueCommand>,
    pub waits: Vec<u64>,
    /// The instant the cycle judges states' ages by; `None`: the real clock.
    pub clock_ns: Option<u64>,
}

impl Queue {
    /// A queue whose clock stands at `now_ns`: states stamped `now_ns` stay fresh however long
    /// the test takes (a preempted test must not see them go stale 2 ms later).
    pub fn at(now_ns: u64) -> Queue {
        Queue {
            clock_ns: Some(now_ns),
            ..Queue::default()
        }
    }
}

#[derive(Debug, Clone, Copy, thiserror::Error)]
#[error("never fails")]
pub struct Never;

impl ControllerTransport for Queue {
    type Error = Never;
    fn take_newest_state(&mut self) -> Result<Option<Newest<StateSample>>, Never> {
        let n = self.states.len();
        let newest = self.states.pop_back();
        self.states.clear();
        Ok(newest.map(|value| Newest {
            value,
            skipped: n as u32 - 1,
        }))
    }
    fn next_state(&mut self) -> Result<Option<StateSample>, Never> {
        Ok(self.states.pop_front())
    }
    fn next_setpoint(&mut self) -> Result<Option<Setpoint>, Never> {
        Ok(self.setpoints.pop_front())
    }
    fn publish_command(&mut self, c: &WheelTorqueCommand) -> Result<(), Never> {
        self.commands.push(*c);
        Ok(())
    }
    fn wait_for_state_until(&mut self, deadline_ns: u64) -> Result<Wake, Never> {
        self.waits.push(deadline_ns);
        Ok(if self.states.is_empty() {
            Wake::TimedOut
        } else {
            Wake::Ready
        })
    }
    fn clock_ns(&mut self) -> u64 {
        self.clock_ns.unwrap_or_else(rtdrive_rt::monotonic_now_ns)
    }
}

/// The period of the 1 kHz cycles, ns.
pub const P: u64 = 1_000_000;

/// A shipped scenario, `config/<name>.toml`.
pub fn setup_of(scenario: &str) -> rtdrive_control::Setup {
    let path = format!(
        "{}/../../config/{scenario}.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap();
    toml::from_str::<rtdrive_control::Scenario>(&text)
        .unwrap()
        .build()
        .unwrap()
}

/// The cycle of a shipped scenario at 1 kHz, with its rings' receivers.
pub fn cycle_of(scenario: &str) -> (ControlCycle, Arc<LoopCounters>, OutletReceivers) {
    cycle_for(&setup_of(scenario))
}

/// The cycle of `setup` at 1 kHz, with its rings' receivers.
pub fn cycle_for(
    setup: &rtdrive_control::Setup,
) -> (ControlCycle, Arc<LoopCounters>, OutletReceivers) {
    let (outlets, rx) = Outlets::with_capacity(1024).unwrap();
    let counters = Arc::new(LoopCounters::default());
    let timing = LoopTiming::at_rate(1000.0, None, None, None);
    let c = ControlCycle::for_setup(setup, timing, Arc::clone(&counters), outlets);
    (c, counters, rx)
}

/// The tracking scenario's cycle at 1 kHz with `timing`; the receivers are leaked.
pub fn cycle_timed(timing: LoopTiming) -> (ControlCycle, Arc<LoopCounters>) {
    let (outlets, rx) = Outlets::with_capacity(1024).unwrap();
    std::mem::forget(rx);
    let counters = Arc::new(LoopCounters::default());
    let setup = setup_of("tracking-bounded-torque");
    let c = ControlCycle::for_setup(&setup, timing, Arc::clone(&counters), outlets);
    (c, counters)
}

/// The tracking scenario's cycle; the receivers are leaked (the rings never block a full
/// producer anyway).
pub fn cycle() -> (ControlCycle, Arc<LoopCounters>) {
    let (c, counters, rx) = cycle_of("tracking-bounded-torque");
    std::mem::forget(rx);
    (c, counters)
}

/// A valid state of plant time `seq` ms.
pub fn state(seq: u64, t_pub_ns: u64) -> StateSample {
    StateSample {
        seq,
        t_pub_ns,
        sim_time_s: seq as f64 * 1e-3,
        x: 0.5,
        y: -0.2,
        flags: StateSample::VALID_POSE | StateSample::VALID_VELOCITY,
        ..Default::default()
    }
}
