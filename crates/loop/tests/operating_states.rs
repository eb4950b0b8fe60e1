//! The operating states in the control cycle: no law command while held, stopping or faulted;
//! only an operator's resume turns the law on; a fault latches until a reset finds its cause
//! gone; setpoints of a previous life are refused.

mod common;

use common::*;
use rtdrive_ipc::{
    ControlMode, FaultCause, OperatingState, Setpoint, SetpointKind, StateReason, StateSample,
    WheelTorqueCommand,
};
use rtdrive_loop::controller::{
    ControlCycle, Event, FaultInput, Flow, SetpointRefusal, Start, Target,
};
use rtdrive_loop::operating::Transition;
use rtdrive_rt::monotonic_now_ns;
use std::sync::Arc;

const A: u32 = 0x1111_1111;
const B: u32 = 0x2222_2222;

/// A simulated plant's sample `seq` of `incarnation` at the scenario's initial pose, moving.
fn sim(setup: &rtdrive_control::Setup, seq: u64, incarnation: u32, now: u64) -> StateSample {
    let s0 = setup.initial_state;
    StateSample {
        seq,
        t_pub_ns: now,
        sim_time_s: seq as f64 / setup.rate_hz,
        x: s0.x,
        y: s0.y,
        theta: s0.theta,
        v: 0.2,
        omega: 0.1,
        wheel_speed_r: 2.0,
        wheel_speed_l: 1.5,
        flags: StateSample::VALID_POSE
            | StateSample::VALID_VELOCITY
            | StateSample::VALID_WHEELS
            | StateSample::SIMULATED,
        incarnation,
    }
}

fn at_rest(mut s: StateSample) -> StateSample {
    s.v = 0.0;
    s.omega = 0.0;
    s.wheel_speed_r = 0.01;
    s.wheel_speed_l = -0.02;
    s
}

fn setpoint(kind: SetpointKind, seq: u64) -> Setpoint {
    Setpoint {
        seq,
        ..Setpoint::new(kind)
    }
}

/// Feeds one state (and the setpoints before it) and returns the command it got.
fn step(c: &mut ControlCycle, q: &mut Queue, s: StateSample) -> WheelTorqueCommand {
    q.states.push_back(s);
    assert_eq!(c.on_state_event(q), Some(Flow::Continue), "{s:?}");
    *q.commands.last().unwrap()
}

fn is_law(cmd: &WheelTorqueCommand) -> bool {
    cmd.control_mode().unwrap() != ControlMode::Hold
        && cmd.control_mode().unwrap() != ControlMode::SafeStop
}

fn transitions(rx: &mut rtdrive_loop::controller::OutletReceivers) -> Vec<Transition> {
    let mut v = Vec::new();
    rx.events.drain(|e| {
        if let Event::Operating { transition, .. } = e {
            v.push(transition)
        }
    });
    v
}

fn held_start() -> Start {
    Start {
        state: OperatingState::Held,
        reason: StateReason::Start,
        target: None,
        setpoints_from_ns: 0,
    }
}

#[test]
fn a_held_start_commands_no_law_until_resume_and_a_goal_only_changes_the_target() {
    let setup = setup_of("dynamic-adaptive");
    let (c, counters, mut rx) = cycle_of("dynamic-adaptive");
    let mut c = c.with_start(held_start());
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    c.release_on_state(now);
    for k in 0..20 {
        let cmd = step(&mut c, &mut q, sim(&setup, k, A, now));
        assert_eq!(cmd.control_mode(), Ok(ControlMode::Hold));
        assert_eq!(cmd.u, [0.0, 0.0]);
    }
    // A goal while held: taken, but nothing moves.
    q.setpoints.push_back(Setpoint {
        goal: [0.1, 0.2, 0.0],
        ..setpoint(SetpointKind::Goal, 1)
    });
    let cmd = step(&mut c, &mut q, sim(&setup, 20, A, now));
    assert_eq!(cmd.control_mode(), Ok(ControlMode::Hold));
    let k = counters.snapshot();
    assert_eq!((k.steps, k.setpoints, k.setpoints_rejected), (0, 1, 0));
    assert_eq!(k.operating_state, OperatingState::Held as u32);
    // The operator's resume: the law runs, toward the goal given while held.
    q.setpoints.push_back(setpoint(SetpointKind::Resume, 2));
    let cmd = step(&mut c, &mut q, sim(&setup, 21, A, now));
    assert!(is_law(&cmd), "{cmd:?}");
    assert_eq!(counters.snapshot().steps, 1);
    assert_eq!(
        counters.operating(),
        (
            OperatingState::Active,
            FaultCause::None,
            StateReason::Operator
        )
    );
    let t = transitions(&mut rx);
    assert_eq!(t.len(), 1, "{t:?}");
    assert_eq!(
        (t[0].from, t[0].to),
        (OperatingState::Held, OperatingState::Active)
    );
}

#[test]
fn a_plant_restart_holds_an_active_instance_until_an_operator_resumes() {
    let setup = setup_of("dynamic-adaptive");
    let (mut c, counters, mut rx) = cycle_of("dynamic-adaptive");
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    c.release_on_state(now);
    for k in 0..10 {
        assert!(is_law(&step(&mut c, &mut q, sim(&setup, k, A, now))));
    }
    // A new plant process: nobody asked it to move.
    for k in 0..10 {
        let cmd = step(&mut c, &mut q, sim(&setup, k, B, now));
        assert_eq!(cmd.control_mode(), Ok(ControlMode::Hold), "seq {k}");
        assert_eq!(cmd.incarnation, B);
    }
    assert_eq!(counters.snapshot().steps, 10);
    let t = transitions(&mut rx);
    assert_eq!(t.len(), 1);
    assert_eq!(
        (t[0].to, t[0].reason),
        (OperatingState::Held, StateReason::PlantRestarted)
    );
    q.setpoints.push_back(setpoint(SetpointKind::Resume, 1));
    assert!(is_law(&step(&mut c, &mut q, sim(&setup, 10, B, now))));
}

#[test]
fn a_fault_the_plant_reports_latches_until_a_reset_finds_its_cause_gone() {
    let setup = setup_of("dynamic-adaptive");
    let (mut c, counters, mut rx) = cycle_of("dynamic-adaptive");
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    c.release_on_state(now);
    assert!(is_law(&step(&mut c, &mut q, sim(&setup, 0, A, now))));
    let faulted = |seq| {
        let mut s = sim(&setup, seq, A, now);
        s.flags |= StateSample::fault_flags(FaultCause::BusWatchdogTripped);
        s
    };
    let cmd = step(&mut c, &mut q, faulted(1));
    assert_eq!(cmd.control_mode(), Ok(ControlMode::Hold));
    assert_eq!(
        counters.operating().0,
        OperatingState::Fault,
        "a fault latches at once"
    );
    // Resume is refused while the fault is latched.
    q.setpoints.push_back(setpoint(SetpointKind::Resume, 1));
    assert!(!is_law(&step(&mut c, &mut q, faulted(2))));
    assert_eq!(counters.snapshot().setpoints_rejected, 1);
    let mut refused = None;
    let mut path = Vec::new();
    rx.events.drain(|e| match e {
        Event::SetpointRejected { reason, .. } => refused = Some(reason),
        Event::Operating { transition, .. } => path.push(transition),
        _ => {}
    });
    assert_eq!(
        refused,
        Some(SetpointRefusal::Faulted(FaultCause::BusWatchdogTripped))
    );
    // The plant stops reporting it: still latched, no law, no RESET asked of the plant.
    for k in 3..6 {
        let cmd = step(&mut c, &mut q, sim(&setup, k, A, now));
        assert!(!is_law(&cmd) && !cmd.has(WheelTorqueCommand::RESET));
    }
    assert_eq!(counters.operating().0, OperatingState::Fault);
    // A reset while the plant still reports it: the commands ask the plant to clear it; when
    // the window passes with the cause still there, the reset failed.
    q.setpoints.push_back(setpoint(SetpointKind::Reset, 2));
    let mut seq = 6;
    let mut asked = 0;
    while counters.snapshot().resets_failed == 0 {
        let cmd = step(&mut c, &mut q, faulted(seq));
        asked += u32::from(cmd.has(WheelTorqueCommand::RESET));
        seq += 1;
        assert!(seq < 5000, "the reset never ended");
    }
    assert!(asked >= 50, "{asked}");
    assert_eq!(counters.operating().0, OperatingState::Fault);
    // A reset with the cause gone: held, not active.
    q.setpoints.push_back(setpoint(SetpointKind::Reset, 3));
    assert!(step(&mut c, &mut q, faulted(seq)).has(WheelTorqueCommand::RESET));
    let cmd = step(&mut c, &mut q, sim(&setup, seq + 1, A, now));
    assert!(!is_law(&cmd));
    assert_eq!(
        counters.operating(),
        (
            OperatingState::Held,
            FaultCause::None,
            StateReason::Operator
        )
    );
    q.setpoints.push_back(setpoint(SetpointKind::Resume, 4));
    assert!(is_law(&step(&mut c, &mut q, sim(&setup, seq + 2, A, now))));
    path.extend(transitions(&mut rx));
    let states: Vec<_> = path.iter().map(|t| t.to).collect();
    assert_eq!(
        states,
        [
            OperatingState::Fault,
            OperatingState::Held,
            OperatingState::Active
        ]
    );
    assert_eq!(path[0].cause, FaultCause::BusWatchdogTripped);
}

#[test]
fn a_stop_of_a_moving_robot_is_stopping_until_the_wheels_rest_then_held() {
    let setup = setup_of("dynamic-adaptive");
    let (mut c, counters, mut rx) = cycle_of("dynamic-adaptive");
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    c.release_on_state(now);
    assert!(is_law(&step(&mut c, &mut q, sim(&setup, 0, A, now))));
    q.setpoints.push_back(setpoint(SetpointKind::Stop, 1));
    for k in 1..5 {
        assert!(!is_law(&step(&mut c, &mut q, sim(&setup, k, A, now))));
        assert_eq!(counters.operating().0, OperatingState::Stopping);
    }
    step(&mut c, &mut q, at_rest(sim(&setup, 5, A, now)));
    assert_eq!(
        counters.operating(),
        (OperatingState::Held, FaultCause::None, StateReason::AtRest)
    );
    // The plant saying it holds the robot is rest too.
    q.setpoints.push_back(setpoint(SetpointKind::Resume, 2));
    assert!(is_law(&step(&mut c, &mut q, sim(&setup, 6, A, now))));
    q.setpoints.push_back(setpoint(SetpointKind::Stop, 3));
    step(&mut c, &mut q, sim(&setup, 7, A, now));
    let mut standstill = sim(&setup, 8, A, now);
    standstill.flags |= StateSample::STANDSTILL;
    step(&mut c, &mut q, standstill);
    assert_eq!(counters.operating().0, OperatingState::Held);
    let path: Vec<_> = transitions(&mut rx).iter().map(|t| t.to).collect();
    use OperatingState::*;
    assert_eq!(path, [Stopping, Held, Active, Stopping, Held]);
}

#[test]
fn setpoints_sent_before_the_controller_started_are_refused() {
    let setup = setup_of("dynamic-adaptive");
    let (c, counters, mut rx) = cycle_of("dynamic-adaptive");
    let now = monotonic_now_ns();
    let mut c = c.with_start(Start {
        setpoints_from_ns: now,
        ..held_start()
    });
    let mut q = Queue::at(now);
    c.release_on_state(now);
    // A resume kept in the service's history since a previous controller's life.
    q.setpoints.push_back(Setpoint {
        t_sent_ns: now - 1,
        ..setpoint(SetpointKind::Resume, 7)
    });
    assert!(!is_law(&step(&mut c, &mut q, sim(&setup, 0, A, now))));
    let mut refused = Vec::new();
    rx.events.drain(|e| {
        if let Event::SetpointRejected { reason, .. } = e {
            refused.push(reason);
        }
    });
    assert_eq!(refused, [SetpointRefusal::SentBeforeStart]);
    assert_eq!(counters.operating().0, OperatingState::Held);
    q.setpoints.push_back(Setpoint {
        t_sent_ns: now,
        ..setpoint(SetpointKind::Resume, 8)
    });
    assert!(is_law(&step(&mut c, &mut q, sim(&setup, 1, A, now))));
}

#[test]
fn a_plant_that_stops_early_leaves_the_controller_waiting_with_its_fault_latched() {
    let setup = setup_of("dynamic-adaptive");
    let (mut c, counters, mut rx) = cycle_of("dynamic-adaptive");
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    c.release_on_state(now);
    step(&mut c, &mut q, sim(&setup, 0, A, now));
    let mut last = sim(&setup, 1, A, now);
    last.flags = StateSample::END_OF_RUN
        | StateSample::STOPPED_EARLY
        | StateSample::SIMULATED
        | StateSample::fault_flags(FaultCause::ServoHardwareError);
    q.states.push_back(last);
    assert_eq!(c.on_state_event(&mut q), Some(Flow::Continue));
    assert_eq!(
        counters.operating().0,
        OperatingState::Fault,
        "the fault the plant ended on latches here"
    );
    assert_eq!(q.commands.len(), 1, "nothing answers the last state");
    let mut left = None;
    rx.events.drain(|e| {
        if let Event::PlantLeft { fault, .. } = e {
            left = Some(fault);
        }
    });
    assert_eq!(left, Some(Some(FaultCause::ServoHardwareError)));
    // A plant that stops for a signal: the controller goes on too.
    let (mut c, _, _) = cycle_of("dynamic-adaptive");
    let mut q = Queue::at(now);
    c.release_on_state(now);
    let mut last = sim(&setup, 0, A, now);
    last.flags |= StateSample::END_OF_RUN | StateSample::STOPPED_EARLY;
    q.states.push_back(last);
    assert_eq!(c.on_state_event(&mut q), Some(Flow::Continue));
    // The end of the run itself ends the cycle.
    let mut end = sim(&setup, 1, A, now);
    end.flags |= StateSample::END_OF_RUN;
    q.states.push_back(end);
    assert_eq!(c.on_state_event(&mut q), Some(Flow::EndOfRun));
}

#[test]
fn a_plant_of_another_scenario_latches_a_mismatch_fault_instead_of_ending_the_loop() {
    let setup = setup_of("dynamic-adaptive");
    let (c, counters, _rx) = cycle_of("dynamic-adaptive");
    let input = Arc::new(FaultInput::default());
    let mut c = c.fault_input(Arc::clone(&input));
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    c.release_on_state(now);
    let mut other = sim(&setup, 0, A, now);
    other.x += 1.0;
    assert!(!is_law(&step(&mut c, &mut q, other)));
    assert_eq!(
        counters.operating(),
        (
            OperatingState::Fault,
            FaultCause::ScenarioMismatch,
            StateReason::Fault
        )
    );
    // The same plant's samples keep the cause present: a reset fails.
    q.setpoints.push_back(setpoint(SetpointKind::Reset, 1));
    let mut k = 1;
    while counters.snapshot().resets_failed == 0 {
        step(&mut c, &mut q, sim(&setup, k, A, now));
        k += 1;
        assert!(k < 5000, "the reset never ended");
    }
    assert_eq!(counters.operating().0, OperatingState::Fault);
    // A plant of this scenario (a new incarnation) takes the cause away; a reset clears it.
    step(&mut c, &mut q, sim(&setup, 0, B, now));
    q.setpoints.push_back(setpoint(SetpointKind::Reset, 2));
    step(&mut c, &mut q, sim(&setup, 1, B, now));
    assert_eq!(counters.operating().0, OperatingState::Held);
    // A fault raised by another thread (a plant status of another digest) latches too.
    input.set(FaultCause::ScenarioMismatch);
    step(&mut c, &mut q, sim(&setup, 2, B, now));
    assert_eq!(counters.operating().0, OperatingState::Fault);
    input.set(FaultCause::None);
    q.setpoints.push_back(setpoint(SetpointKind::Reset, 3));
    step(&mut c, &mut q, sim(&setup, 3, B, now));
    assert_eq!(counters.operating().0, OperatingState::Held);
}

#[test]
fn a_kept_reference_goes_on_with_its_own_clock_on_the_plant_it_started_on() {
    let now = monotonic_now_ns();
    let reference = rtdrive_control::tracking::Reference {
        x0: 1.0,
        y0: 2.0,
        theta0: 0.5,
        v: 0.3,
        omega: 0.1,
    };
    // The reference the law sees at a sample at plant time 4 s, with the reference kept from
    // plant time 1 s of plant A.
    let seen = |incarnation: u32| {
        let (c, _, mut rx) = cycle_of("tracking-bounded-torque");
        let mut c = c.with_start(Start {
            state: OperatingState::Active,
            reason: StateReason::OperatorWord,
            target: Some(Target::Reference {
                reference,
                t0_s: 1.0,
                incarnation: A,
            }),
            setpoints_from_ns: 0,
        });
        let mut q = Queue::at(now);
        c.release_on_state(now);
        step(
            &mut c,
            &mut q,
            StateSample {
                sim_time_s: 4.0,
                incarnation,
                ..state(4000, now)
            },
        );
        rx.rows.pop().unwrap().step.reference.unwrap()
    };
    assert_eq!(
        seen(A),
        reference.at(3.0),
        "three seconds into the reference"
    );
    assert_eq!(
        seen(B),
        reference.at(0.0),
        "another plant: its t = 0 is now"
    );
}

/// A velocity command (`rtdrive drive`, `rtdrive teleop`) to a held instance is taken but moves
/// nothing: the commands stay the hold until the operator's resume.
#[test]
fn velocity_commands_to_a_held_instance_move_nothing_until_resume() {
    let setup = setup_of("velocity-drive");
    let (c, counters, _rx) = cycle_of("velocity-drive");
    let mut c = c.with_start(held_start());
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    c.release_on_state(now);
    for k in 0..50 {
        if k % 10 == 0 {
            q.setpoints.push_back(Setpoint {
                velocity: [0.3, 0.2],
                ..setpoint(SetpointKind::Velocity, k + 1)
            });
        }
        let cmd = step(&mut c, &mut q, sim(&setup, k, A, now));
        assert_eq!(cmd.control_mode(), Ok(ControlMode::Hold), "cycle {k}");
        assert_eq!(cmd.u, [0.0, 0.0], "cycle {k}");
    }
    assert_eq!(counters.snapshot().steps, 0);
    assert_eq!(
        counters.snapshot().operating_state,
        OperatingState::Held as u32
    );
    q.setpoints.push_back(setpoint(SetpointKind::Resume, 100));
    q.setpoints.push_back(Setpoint {
        velocity: [0.3, 0.2],
        ..setpoint(SetpointKind::Velocity, 101)
    });
    let cmd = step(&mut c, &mut q, sim(&setup, 50, A, now));
    assert!(is_law(&cmd), "{cmd:?}");
}
