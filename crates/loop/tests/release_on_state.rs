//! The state-released cycle (`ControlCycle::on_state_event`, `run_on_state`) over an in-memory
//! transport: it acts on the newest state once, counts the states it skipped, takes the stale
//! path when no state comes by the plant's tick + max_state_age, and never runs the law twice
//! for one state.

mod common;

use std::sync::atomic::AtomicBool;

use common::*;
use rtdrive_ipc::{StateSample, WheelTorqueCommand};
use rtdrive_loop::controller::Flow;
use rtdrive_rt::monotonic_now_ns;

#[test]
fn the_newest_of_queued_states_is_acted_on_once_and_the_rest_counted() {
    let (mut c, counters) = cycle();
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    c.release_on_state(now);
    for seq in 1..=3 {
        q.states.push_back(state(seq, now));
    }
    assert_eq!(c.on_state_event(&mut q), Some(Flow::Continue));
    assert_eq!(q.commands.len(), 1);
    assert_eq!(q.commands[0].answers_seq, 3);
    let k = counters.snapshot();
    assert_eq!((k.steps, k.skipped_states, k.cycles), (1, 2, 1));
    // A wake for a state already handled (or the same state again) runs nothing.
    assert_eq!(c.on_state_event(&mut q), None);
    q.states.push_back(state(3, now));
    assert_eq!(c.on_state_event(&mut q), None);
    assert_eq!(
        q.commands.len(),
        1,
        "the law never runs twice for one state"
    );
    assert_eq!(counters.snapshot().steps, 1);
    // The stale deadline follows the state's tick.
    assert_eq!(
        c.next_state_deadline(),
        now / P * P + P + 2 * P,
        "tick + period + max_state_age"
    );
}

#[test]
fn no_state_by_tick_plus_max_age_takes_the_stale_path_once_per_period() {
    let (mut c, counters) = cycle();
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    // A state published 10 periods ago: its stale deadline has long passed.
    let old = now - 10 * P;
    c.release_on_state(old);
    q.states.push_back(state(1, old));
    // Acted on (and found stale by its age).
    assert_eq!(c.on_state_event(&mut q), Some(Flow::Continue));
    assert_eq!(counters.snapshot().stale, 1);
    // Nothing new and the deadline passed: a stale cycle, and the next deadline a period ahead
    // of now, not one per period missed.
    assert_eq!(c.on_state_event(&mut q), Some(Flow::Continue));
    let k = counters.snapshot();
    assert_eq!((k.stale, k.steps), (2, 0));
    assert!(c.next_state_deadline() > now && c.next_state_deadline() <= now + P);
    assert_eq!(c.on_state_event(&mut q), None, "not due yet");
    assert!(q
        .commands
        .iter()
        .all(|c| c.flags & WheelTorqueCommand::STALE_INPUT != 0 && c.u == [0.0, 0.0]));
}

#[test]
fn run_on_state_waits_to_the_stale_deadline_and_ends_on_end_of_run() {
    let (mut c, counters) = cycle();
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    q.states.push_back(state(1, now));
    let mut end = state(2, now);
    end.flags |= StateSample::END_OF_RUN;
    q.states.push_back(end);
    let shutdown = AtomicBool::new(false);
    // Both queued: the newest (END_OF_RUN) is taken, the first counted as skipped.
    let ended = rtdrive_loop::controller::run_on_state(&mut c, &mut q, &shutdown);
    assert_eq!(ended, rtdrive_loop::controller::Ended::EndOfRun);
    assert_eq!(counters.snapshot().skipped_states, 1);
    // The run reads the real clock for its first deadline, at one instant since `now`.
    let after = monotonic_now_ns();
    assert_eq!(q.waits.len(), 1);
    let deadline = |t: u64| t / P * P + P + 2 * P;
    assert!(
        (deadline(now)..=deadline(after)).contains(&q.waits[0]) && q.waits[0].is_multiple_of(P),
        "{} is the tick after the run's start + max_state_age",
        q.waits[0]
    );
}

#[test]
fn a_leaving_controller_publishes_the_safe_output_flagged_leaving_last() {
    let (mut c, counters) = cycle();
    let now = monotonic_now_ns();
    let mut q = Queue::at(now);
    c.release_on_state(now);
    q.states.push_back(state(7, now));
    assert_eq!(c.on_state_event(&mut q), Some(Flow::Continue));
    let driving = q.commands[0];
    assert_eq!(driving.flags & WheelTorqueCommand::LEAVING, 0);
    c.leave(&mut q);
    let last = *q.commands.last().unwrap();
    assert_eq!(q.commands.len(), 2);
    assert_ne!(last.flags & WheelTorqueCommand::LEAVING, 0);
    assert_eq!(last.answers_seq, 7, "answers the last state taken");
    assert_eq!(last.u, [0.0, 0.0], "the safe output");
    assert_eq!(last.kind, driving.kind);
    assert!(last.seq > driving.seq);
    assert_eq!(counters.snapshot().commands, 2);
}

#[test]
fn the_leaving_command_is_in_the_recording_log_and_no_cycle_is_counted() {
    let (mut c, counters, mut rx) = cycle_of("tracking-bounded-torque");
    let mut q = Queue::default();
    c.leave(&mut q);
    let log = rx.log.pop().expect("the leaving command is logged");
    let cmd = log.command.unwrap();
    assert_ne!(cmd.flags & WheelTorqueCommand::LEAVING, 0);
    assert_eq!(rx.records.pop(), None, "no cycle record");
    assert_eq!(counters.snapshot().cycles, 0);
}
