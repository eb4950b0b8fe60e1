//! The operating states: whether the law's output may reach the wheels.
//!
//! # Overview
//!
//! One small state machine, [`Operating`], that the control cycle consults every cycle and
//! feeds with what happened: an operator's command (stop, resume, reset), a fault the plant
//! reports, a plant that restarted, a robot that came to rest.
//!
//! | state | the cycle publishes | left by |
//! | --- | --- | --- |
//! | `held` | the hold (mode `Hold`): the law does not run | `rtdrive resume` |
//! | `active` | the law's output | `rtdrive stop --hold`, a fault, a plant restart |
//! | `stopping` | the hold, until the robot is at rest | rest (→ `held`), resume |
//! | `fault` | the hold; a plant with a latched fault applies nothing | `rtdrive reset` once the cause is gone (→ `held`) |
//!
//! # Why
//!
//! A robot left running must not move by itself: after a restart nobody asked for (a crash, a
//! watchdog kill, a fault exit) it waits for an operator, and a fault stays latched until an
//! operator resets it, whatever the setpoints say (IEC 60204-1 §9.2.5.4, the restart interlock
//! of ISO 13849). Setpoints only *ask*: a goal changes the target in any state, and only
//! [`resume`](Operating::resume) turns the law on. Keeping the rules in one place makes them
//! the same for the daemon, the replay and the benchmark's loops, and testable without any of
//! them. Nothing here allocates, formats or reads a clock.

use rtdrive_ipc::{FaultCause, OperatingState, StateReason};

/// A change of operating state, for the log and the recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transition {
    pub from: OperatingState,
    pub to: OperatingState,
    pub reason: StateReason,
    /// The latched fault (`FaultCause::None` outside `fault`).
    pub cause: FaultCause,
}

/// Why an operator's command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// `resume` while a fault is latched: reset it first.
    Faulted(FaultCause),
}

/// How a pending reset ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResetOutcome {
    /// The fault is cleared: the instance is `held`.
    Cleared(Transition),
    /// The window passed with the cause still present.
    Failed(FaultCause),
}

/// The operating state machine. See the [module docs](self).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Operating {
    state: OperatingState,
    reason: StateReason,
    cause: FaultCause,
    /// Cycles a requested reset still waits for the cause to go (0: no reset pending).
    reset_left: u32,
    /// Cycles a reset waits at most.
    reset_window: u32,
}

impl Operating {
    /// Starts in `state` (`held` or `active`; a start in `stopping` or `fault` is taken as
    /// `held`) for `reason`; a reset waits at most `reset_window` cycles for the cause to go.
    pub fn new(state: OperatingState, reason: StateReason, reset_window: u32) -> Self {
        let state = match state {
            OperatingState::Active => OperatingState::Active,
            _ => OperatingState::Held,
        };
        Operating {
            state,
            reason,
            cause: FaultCause::None,
            reset_left: 0,
            reset_window: reset_window.max(1),
        }
    }

    pub fn state(&self) -> OperatingState {
        self.state
    }

    pub fn reason(&self) -> StateReason {
        self.reason
    }

    /// The latched fault (`FaultCause::None` outside `fault`).
    pub fn cause(&self) -> FaultCause {
        self.cause
    }

    /// The law's output reaches the wheels.
    pub fn law_applies(&self) -> bool {
        self.state == OperatingState::Active
    }

    /// A reset is pending: commands carry `WheelTorqueCommand::RESET`.
    pub fn reset_pending(&self) -> bool {
        self.reset_left > 0
    }

    fn go(&mut self, to: OperatingState, reason: StateReason) -> Option<Transition> {
        if to == self.state {
            return None;
        }
        let from = self.state;
        self.state = to;
        self.reason = reason;
        if to != OperatingState::Fault {
            self.cause = FaultCause::None;
            self.reset_left = 0;
        }
        Some(Transition {
            from,
            to,
            reason,
            cause: self.cause,
        })
    }

    /// `rtdrive stop --hold`: `active` → `stopping` (or straight to `held` when the robot is
    /// already at rest). A fault stays a fault; `held` and `stopping` stay.
    pub fn stop(&mut self, at_rest: bool) -> Option<Transition> {
        match self.state {
            OperatingState::Active => {
                let to = if at_rest {
                    OperatingState::Held
                } else {
                    OperatingState::Stopping
                };
                self.go(to, StateReason::Operator)
            }
            _ => None,
        }
    }

    /// `rtdrive resume`: `held` or `stopping` → `active`; refused while a fault is latched.
    pub fn resume(&mut self) -> Result<Option<Transition>, Refusal> {
        match self.state {
            OperatingState::Fault => Err(Refusal::Faulted(self.cause)),
            _ => Ok(self.go(OperatingState::Active, StateReason::Operator)),
        }
    }

    /// `rtdrive reset`: in `fault`, waits up to the reset window for the cause to go (see
    /// [`cycle`](Self::cycle)); elsewhere nothing to reset.
    pub fn reset(&mut self) {
        if self.state == OperatingState::Fault {
            self.reset_left = self.reset_window;
        }
    }

    /// A fault latched (reported by the plant, or found by the controller): from any state to
    /// `fault`. A second cause while latched keeps the first.
    pub fn fault(&mut self, cause: FaultCause) -> Option<Transition> {
        if self.state == OperatingState::Fault {
            return None;
        }
        self.cause = cause;
        self.reset_left = 0;
        self.go(OperatingState::Fault, StateReason::Fault)
    }

    /// The plant restarted (a new incarnation): an `active` or `stopping` instance is `held`
    /// until an operator resumes, unless `resume_after_restart` (the unattended choice).
    pub fn plant_restarted(&mut self, resume_after_restart: bool) -> Option<Transition> {
        match self.state {
            OperatingState::Active | OperatingState::Stopping if !resume_after_restart => {
                self.go(OperatingState::Held, StateReason::PlantRestarted)
            }
            _ => None,
        }
    }

    /// A state was taken: `at_rest` whether the robot is at rest, `cause_present` whether the
    /// latched fault's cause is still there (the plant still reports a fault, the mismatch is
    /// still seen). Ends a stop at rest, and a pending reset once the cause is gone or its
    /// window has passed.
    pub fn cycle(&mut self, at_rest: bool, cause_present: bool) -> Option<Cycled> {
        match self.state {
            OperatingState::Stopping if at_rest => self
                .go(OperatingState::Held, StateReason::AtRest)
                .map(Cycled::Transition),
            OperatingState::Fault if self.reset_left > 0 => {
                if !cause_present {
                    return self
                        .go(OperatingState::Held, StateReason::Operator)
                        .map(|t| Cycled::Reset(ResetOutcome::Cleared(t)));
                }
                self.reset_left -= 1;
                (self.reset_left == 0).then_some(Cycled::Reset(ResetOutcome::Failed(self.cause)))
            }
            _ => None,
        }
    }
}

/// What [`Operating::cycle`] changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cycled {
    /// A stop ended at rest.
    Transition(Transition),
    /// A pending reset ended.
    Reset(ResetOutcome),
}

#[cfg(test)]
mod tests {
    use super::*;
    use OperatingState::*;

    fn held() -> Operating {
        Operating::new(Held, StateReason::Start, 3)
    }

    #[test]
    fn only_resume_leaves_held_and_a_stop_of_a_moving_robot_passes_through_stopping() {
        let mut o = held();
        assert!(!o.law_applies());
        assert_eq!(o.stop(false), None);
        assert_eq!(o.plant_restarted(false), None);
        let t = o.resume().unwrap().unwrap();
        assert_eq!(
            (t.from, t.to, t.reason),
            (Held, Active, StateReason::Operator)
        );
        assert!(o.law_applies());
        assert_eq!(o.stop(false).unwrap().to, Stopping);
        assert_eq!(o.cycle(false, false), None);
        match o.cycle(true, false) {
            Some(Cycled::Transition(t)) => {
                assert_eq!(
                    (t.from, t.to, t.reason),
                    (Stopping, Held, StateReason::AtRest)
                )
            }
            other => panic!("{other:?}"),
        }
        o.resume().unwrap();
        assert_eq!(o.stop(true).unwrap().to, Held);
    }

    #[test]
    fn a_fault_latches_refuses_resume_and_clears_only_by_a_reset_once_its_cause_is_gone() {
        let mut o = Operating::new(Active, StateReason::Start, 3);
        let t = o.fault(FaultCause::BusWatchdogTripped).unwrap();
        assert_eq!((t.to, t.cause), (Fault, FaultCause::BusWatchdogTripped));
        // A second cause keeps the first; nothing else leaves the fault.
        assert_eq!(o.fault(FaultCause::BusLost), None);
        assert_eq!(o.cause(), FaultCause::BusWatchdogTripped);
        assert_eq!(
            o.resume(),
            Err(Refusal::Faulted(FaultCause::BusWatchdogTripped))
        );
        assert_eq!(o.plant_restarted(true), None);
        assert_eq!(o.stop(true), None);
        // The cause going away by itself clears nothing without a reset.
        assert_eq!(o.cycle(true, false), None);
        assert_eq!(o.state(), Fault);
        // A reset waits its window for the cause to go, then says it failed.
        o.reset();
        assert!(o.reset_pending());
        assert_eq!(o.cycle(true, true), None);
        assert_eq!(o.cycle(true, true), None);
        assert_eq!(
            o.cycle(true, true),
            Some(Cycled::Reset(ResetOutcome::Failed(
                FaultCause::BusWatchdogTripped
            )))
        );
        assert!(!o.reset_pending());
        assert_eq!(o.state(), Fault);
        // A reset with the cause gone: held, never active.
        o.reset();
        match o.cycle(false, false) {
            Some(Cycled::Reset(ResetOutcome::Cleared(t))) => {
                assert_eq!((t.from, t.to), (Fault, Held))
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(o.cause(), FaultCause::None);
        assert!(!o.law_applies());
    }

    #[test]
    fn a_plant_restart_holds_a_moving_instance_unless_it_may_resume_unattended() {
        let mut o = Operating::new(Active, StateReason::Start, 3);
        assert_eq!(o.plant_restarted(true), None);
        assert!(o.law_applies());
        let t = o.plant_restarted(false).unwrap();
        assert_eq!((t.to, t.reason), (Held, StateReason::PlantRestarted));
    }

    #[test]
    fn a_start_can_only_be_held_or_active() {
        for s in [Stopping, Fault, Held] {
            assert_eq!(Operating::new(s, StateReason::Start, 1).state(), Held);
        }
        assert_eq!(
            Operating::new(Active, StateReason::Start, 1).state(),
            Active
        );
    }
}
