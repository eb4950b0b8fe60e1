//! A restarted plant (a new incarnation, its `seq` counting from 0 again): the cycle resets its
//! sequence tracking, the law's run state and the reference clock, keeps the estimates unless
//! told otherwise, and every command echoes the incarnation of the state it answers. With
//! `resume_after_restart` (the unattended choice) it is controlled from its first sample; by
//! default the instance is held until an operator resumes (`tests/operating_states.rs`).

mod common;

use common::*;
use rtdrive_ipc::{StateSample, WheelTorqueCommand};
use rtdrive_loop::controller::{ControlCycle, Event, Flow};
use rtdrive_rt::monotonic_now_ns;

const A: u32 = 0x1111_1111;
const B: u32 = 0x2222_2222;

/// A simulated plant's sample `seq` of `incarnation`, at the scenario's initial pose (which
/// seq 0 must have).
fn sim_state(setup: &rtdrive_control::Setup, seq: u64, incarnation: u32, now: u64) -> StateSample {
    let s0 = setup.initial_state;
    StateSample {
        seq,
        t_pub_ns: now,
        sim_time_s: seq as f64 / setup.rate_hz,
        x: s0.x,
        y: s0.y,
        theta: s0.theta,
        // Moving: the adaptive laws' estimates change only with the speeds.
        v: 0.2,
        omega: 0.1,
        flags: StateSample::VALID_POSE | StateSample::VALID_VELOCITY | StateSample::SIMULATED,
        incarnation,
        ..Default::default()
    }
}

/// Feeds `states` one per state event; every one must run a cycle.
fn feed(c: &mut ControlCycle, q: &mut Queue, states: impl IntoIterator<Item = StateSample>) {
    for s in states {
        q.states.push_back(s);
        assert_eq!(c.on_state_event(q), Some(Flow::Continue), "{s:?}");
    }
}

#[test]
fn with_resume_after_restart_a_restarted_plant_is_controlled_from_its_first_sample() {
    let setup = setup_of("dynamic-adaptive");
    let (c, counters, mut rx) = cycle_of("dynamic-adaptive");
    let mut c = c.resume_after_restart(true);
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    c.release_on_state(now);
    feed(
        &mut c,
        &mut q,
        (0..=40).map(|k| sim_state(&setup, k, A, now)),
    );
    assert!(q.commands.iter().all(|cmd| cmd.incarnation == A));
    let adapted = c.controller().estimates();

    // The new plant process starts again at seq 0: acted on at once, not taken for old.
    feed(&mut c, &mut q, [sim_state(&setup, 0, B, now)]);
    let cmd = *q.commands.last().unwrap();
    assert_eq!((cmd.answers_seq, cmd.incarnation), (0, B));
    let unsafe_flags = WheelTorqueCommand::STALE_INPUT | WheelTorqueCommand::INVALID_INPUT;
    assert_eq!(
        cmd.flags & unsafe_flags,
        0,
        "a law step, not the safe output"
    );
    feed(
        &mut c,
        &mut q,
        (1..=3).map(|k| sim_state(&setup, k, B, now)),
    );
    let k = counters.snapshot();
    assert_eq!(
        (k.steps, k.plant_restarts, k.stale, k.invalid),
        (45, 1, 0, 0)
    );
    assert!(q.commands.iter().rev().take(4).all(|c| c.incarnation == B));

    // Kept: the restart step adapted from the estimates the first run had reached.
    let (mut fresh, _, _) = cycle_of("dynamic-adaptive");
    let mut fq = Queue::at(now);
    fresh.release_on_state(now);
    feed(&mut fresh, &mut fq, [sim_state(&setup, 0, B, now)]);
    assert_ne!(c.controller().estimates(), fresh.controller().estimates());
    assert_ne!(adapted, setup.controller.estimates());

    let mut events = Vec::new();
    rx.events.drain(|e| events.push(e));
    assert!(
        matches!(
            events.as_slice(),
            [
                Event::PlantStarted {
                    seq: 0,
                    incarnation: A,
                    ..
                },
                Event::PlantRestarted {
                    seq: 0,
                    previous: A,
                    incarnation: B,
                    estimates_kept: true,
                    ..
                }
            ]
        ),
        "{events:?}"
    );
}

#[test]
fn without_keeping_estimates_a_restart_runs_the_law_as_from_the_start() {
    let setup = setup_of("dynamic-adaptive");
    let (c, _, _) = cycle_of("dynamic-adaptive");
    let mut c = c
        .keep_estimates_on_restart(false)
        .resume_after_restart(true);
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    c.release_on_state(now);
    feed(
        &mut c,
        &mut q,
        (0..=40).map(|k| sim_state(&setup, k, A, now)),
    );
    feed(
        &mut c,
        &mut q,
        (0..=5).map(|k| sim_state(&setup, k, B, now)),
    );

    let (mut fresh, _, _) = cycle_of("dynamic-adaptive");
    let mut fq = Queue::at(now);
    fresh.release_on_state(now);
    feed(
        &mut fresh,
        &mut fq,
        (0..=5).map(|k| sim_state(&setup, k, B, now)),
    );
    // Bit for bit: the lift, the estimates and the commands are those of a first run.
    assert_eq!(c.controller().estimates(), fresh.controller().estimates());
    let tail: Vec<[u64; 2]> = q.commands[q.commands.len() - 6..]
        .iter()
        .map(|c| c.u.map(f64::to_bits))
        .collect();
    let first: Vec<[u64; 2]> = fq.commands.iter().map(|c| c.u.map(f64::to_bits)).collect();
    assert_eq!(tail, first);
}

#[test]
fn the_reference_clock_starts_again_with_the_new_plant() {
    // A hardware bridge's plant time is its own uptime: a restarted bridge starts at another
    // time than the old one stopped; the reference restarts from its t = 0 regardless.
    let now = monotonic_now_ns();
    let at = |seq: u64, t: f64, incarnation: u32| StateSample {
        sim_time_s: t,
        incarnation,
        ..state(seq, now)
    };
    // The reference the law sees at the first sample of `states`' last incarnation.
    let last_reference = |states: Vec<StateSample>| {
        let (c, _, mut rx) = cycle_of("tracking-bounded-torque");
        let mut c = c.resume_after_restart(true);
        let mut q = Queue::at(now);
        c.release_on_state(now);
        feed(&mut c, &mut q, states);
        let mut last = None;
        while let Some(r) = rx.rows.pop() {
            last = r.step.reference;
        }
        last.unwrap()
    };
    let restarted = last_reference(
        (0..20)
            .map(|k| at(k, 3.0 + k as f64 * 1e-3, A))
            .chain([at(0, 7.5, B)])
            .collect(),
    );
    assert_eq!(
        restarted,
        last_reference(vec![at(0, 0.0, B)]),
        "reference at t = 0"
    );
    // (Without the reset it would be the reference at 7.5 s: another point.)
    assert_ne!(restarted, last_reference(vec![at(0, 7.5, B)]));
}
