//! A scenario's `[workspace]` in the loop: a measured state outside it never reaches the law
//! (invalid: the safe output), and a goal or reference outside it is refused, as is one beyond
//! the default range when the scenario has no workspace.

mod common;

use common::*;
use rtdrive_control::scenario::WorkspaceSection;
use rtdrive_ipc::{Setpoint, SetpointKind, StateSample, WheelTorqueCommand};
use rtdrive_loop::controller::Flow;
use rtdrive_rt::monotonic_now_ns;

fn with_workspace(scenario: &str) -> rtdrive_control::Setup {
    let path = format!(
        "{}/../../config/{scenario}.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let mut s: rtdrive_control::Scenario =
        toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    s.workspace = Some(WorkspaceSection {
        position_max: 20.0,
        speed_max: 5.0,
        yaw_rate_max: 2.0,
    });
    s.build().unwrap()
}

#[test]
fn a_state_outside_the_workspace_is_invalid_and_answered_with_the_safe_output() {
    let (mut c, counters, _rx) = cycle_for(&with_workspace("tracking-bounded-torque"));
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    c.release_on_state(now);
    let at = |seq: u64, x: f64, v: f64| StateSample {
        x,
        v,
        ..state(seq, now)
    };
    for (seq, s) in [
        (1, at(1, 10.0, 1.0)),
        (2, at(2, 25.0, 1.0)),
        (3, at(3, 10.0, 6.0)),
    ] {
        q.states.push_back(s);
        assert_eq!(c.on_state_event(&mut q), Some(Flow::Continue), "seq {seq}");
    }
    let flags: Vec<bool> = q
        .commands
        .iter()
        .map(|c| c.flags & WheelTorqueCommand::INVALID_INPUT != 0)
        .collect();
    assert_eq!(flags, [false, true, true], "x = 25 and v = 6 are outside");
    assert!(q.commands[1..].iter().all(|c| c.u == [0.0, 0.0]));
    let k = counters.snapshot();
    assert_eq!((k.steps, k.invalid), (1, 2));
}

#[test]
fn goals_and_references_outside_the_workspace_are_refused() {
    let goal = |x: f64, y: f64| Setpoint {
        kind: SetpointKind::Goal as u32,
        goal: [x, y, 0.0],
        ..Default::default()
    };
    let reference = |x0: f64, v: f64| Setpoint {
        kind: SetpointKind::Reference as u32,
        reference: [x0, 0.0, 0.0, v, 0.0],
        ..Default::default()
    };
    let now = monotonic_now_ns();
    let apply = |setup: &rtdrive_control::Setup, sp: Setpoint| {
        let (mut c, counters, _rx) = cycle_for(setup);
        let mut q = Queue::at(now);
        c.release_on_state(now);
        q.setpoints.push_back(sp);
        q.states.push_back(StateSample {
            x: 10.0,
            ..state(1, now)
        });
        c.on_state_event(&mut q);
        let k = counters.snapshot();
        (k.setpoints, k.setpoints_rejected)
    };
    let tracking = with_workspace("tracking-bounded-torque");
    assert_eq!(apply(&tracking, reference(15.0, 1.0)), (1, 0));
    assert_eq!(apply(&tracking, reference(25.0, 1.0)), (1, 1));
    assert_eq!(apply(&tracking, reference(15.0, 7.0)), (1, 1));
    // The parking scenario (lengths in mm) has no workspace: the default range bounds goals.
    let parking = setup_of("parking-velocity-limits");
    assert_eq!(parking.workspace, None);
    assert_eq!(apply(&parking, goal(100.0, -50.0)), (1, 0));
    assert_eq!(apply(&parking, goal(1e308, 1e308)), (1, 1));
    assert_eq!(apply(&parking, goal(0.0, -2e6)), (1, 1));
}
