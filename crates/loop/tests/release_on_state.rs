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

/// A 1 kHz cycle polling from 20 µs before each expected tick to 100 µs after it.
fn polling_cycle(
    max_state_age_ns: Option<u64>,
    window_ns: u64,
) -> (
    rtdrive_loop::controller::ControlCycle,
    std::sync::Arc<rtdrive_loop::controller::LoopCounters>,
) {
    let timing = rtdrive_loop::timing::LoopTiming::at_rate(1000.0, None, max_state_age_ns, None)
        .with_state_poll(20_000, window_ns);
    cycle_timed(timing)
}

#[test]
fn the_poll_window_opens_before_the_next_expected_tick_and_closes_after_it() {
    use rtdrive_loop::controller::StateWait;
    let (mut c, _) = polling_cycle(None, 100_000);
    let now = monotonic_now_ns();
    let tick = now / P * P;
    let mut q = Queue::at(tick + 30_000);
    c.release_on_state(tick);
    // Before the plant's first state there is no expected tick: block to the stale deadline.
    assert_eq!(c.state_wait(tick), StateWait::BlockUntil(tick + 3 * P));
    q.states.push_back(state(1, tick + 30_000));
    assert_eq!(c.on_state_event(&mut q), Some(Flow::Continue));
    let next = tick + P;
    assert_eq!(
        c.state_wait(tick + 40_000),
        StateWait::BlockUntil(next - 20_000),
        "blocks until the window opens"
    );
    let open = StateWait::Poll {
        until_ns: next + 100_000,
    };
    assert_eq!(c.state_wait(next - 20_000), open);
    assert_eq!(c.state_wait(next + 99_999), open);
    assert_eq!(
        c.state_wait(next + 100_000),
        StateWait::BlockUntil(next + 2 * P),
        "after the window: block to the stale deadline (tick + period + max_state_age)"
    );
    // No window configured: block only, whatever the time.
    let (mut b, _) = polling_cycle(None, 0);
    b.release_on_state(tick);
    q.states.push_back(state(1, tick + 30_000));
    assert_eq!(b.on_state_event(&mut q), Some(Flow::Continue));
    for t in [next - 20_000, next, next + 50_000] {
        assert_eq!(b.state_wait(t), StateWait::BlockUntil(next + 2 * P));
    }
}

#[test]
fn the_stale_path_opens_the_window_around_the_tick_after_it() {
    use rtdrive_loop::controller::StateWait;
    let (mut c, counters) = polling_cycle(None, 100_000);
    let now = monotonic_now_ns();
    let old = now - 10 * P;
    let mut q = Queue::at(now);
    c.release_on_state(old);
    q.states.push_back(state(1, old));
    assert_eq!(c.on_state_event(&mut q), Some(Flow::Continue));
    assert_eq!(
        c.on_state_event(&mut q),
        Some(Flow::Continue),
        "stale cycle"
    );
    assert_eq!(counters.snapshot().stale, 2);
    // The next stale cycle is due at the next tick itself, and the window closes there: a
    // state that comes later wakes the blocking wait or finds the next window.
    let next = now / P * P + P;
    assert_eq!(c.next_state_deadline(), next);
    assert_eq!(
        c.state_wait(next - 20_000),
        StateWait::Poll { until_ns: next }
    );
    assert_eq!(c.state_wait(next), StateWait::BlockUntil(next));
}

/// States that appear in the queue at given `CLOCK_MONOTONIC` instants; the wait really
/// blocks (sleeps) until the deadline or the next state's instant.
struct Arriving {
    queue: Queue,
    due: std::collections::VecDeque<(u64, StateSample)>,
}

impl Arriving {
    fn arrive(&mut self) {
        let now = monotonic_now_ns();
        while self.due.front().is_some_and(|(t, _)| *t <= now) {
            let (_, s) = self.due.pop_front().unwrap();
            self.queue.states.push_back(s);
        }
    }
}

impl rtdrive_loop::transport::ControllerTransport for Arriving {
    type Error = Never;
    fn take_newest_state(
        &mut self,
    ) -> Result<Option<rtdrive_loop::transport::Newest<StateSample>>, Never> {
        self.arrive();
        self.queue.take_newest_state()
    }
    fn next_state(&mut self) -> Result<Option<StateSample>, Never> {
        self.arrive();
        self.queue.next_state()
    }
    fn next_setpoint(&mut self) -> Result<Option<rtdrive_ipc::Setpoint>, Never> {
        self.queue.next_setpoint()
    }
    fn publish_command(&mut self, c: &WheelTorqueCommand) -> Result<(), Never> {
        self.queue.publish_command(c)
    }
    fn wait_for_state_until(
        &mut self,
        deadline_ns: u64,
    ) -> Result<rtdrive_loop::transport::Wake, Never> {
        self.queue.waits.push(deadline_ns);
        self.arrive();
        if self.queue.states.is_empty() {
            let until = self
                .due
                .front()
                .map_or(deadline_ns, |(t, _)| (*t).min(deadline_ns));
            let left = until.saturating_sub(monotonic_now_ns());
            std::thread::sleep(std::time::Duration::from_nanos(left));
            self.arrive();
        }
        Ok(if self.queue.states.is_empty() {
            rtdrive_loop::transport::Wake::TimedOut
        } else {
            rtdrive_loop::transport::Wake::Ready
        })
    }
}

/// The run's transport: state 1 now, the `END_OF_RUN` state 2 due at `at(next tick)`.
fn arriving(now: u64, at: impl Fn(u64) -> u64) -> Arriving {
    let mut end = state(2, 0);
    end.flags |= StateSample::END_OF_RUN;
    let mut a = Arriving {
        queue: Queue::default(),
        due: Default::default(),
    };
    a.queue.states.push_back(state(1, now));
    let next = now / P * P + P;
    end.t_pub_ns = at(next);
    a.due.push_back((end.t_pub_ns, end));
    a
}

#[test]
fn a_state_published_inside_the_poll_window_is_taken_without_blocking_for_it() {
    // A generous window and state age, so that no preemption of the test outlasts them.
    let (mut c, counters) = polling_cycle(Some(2_000_000_000), 500_000_000);
    let now = monotonic_now_ns();
    // Due well after the window opens, so that the test's own sleep to the opening (not
    // realtime) ends before it.
    let mut io = arriving(now, |next| next + 100_000_000);
    let shutdown = AtomicBool::new(false);
    let ended = rtdrive_loop::controller::run_on_state(&mut c, &mut io, &shutdown);
    assert_eq!(ended, rtdrive_loop::controller::Ended::EndOfRun);
    let next = now / P * P + P;
    // One wait for state 1 (pending at once), one until the window opened; none after.
    assert_eq!(io.queue.waits.len(), 2, "{:?}", io.queue.waits);
    assert_eq!(io.queue.waits[1], next - 20_000);
    let k = counters.snapshot();
    assert_eq!((k.state_polls, k.state_poll_hits), (1, 1));
    assert!(
        k.state_poll_ns > 0 && k.state_poll_ns <= 100_020_000,
        "polled from the window's opening until the state: {} ns",
        k.state_poll_ns
    );
    // State 1 answered; the END_OF_RUN state ends the run without a command.
    assert_eq!(io.queue.commands.len(), 1);
}

#[test]
fn a_state_after_the_poll_window_is_taken_by_the_blocking_wait() {
    let (mut c, counters) = polling_cycle(Some(2_000_000_000), 200_000);
    let now = monotonic_now_ns();
    let mut io = arriving(now, |next| next + 5_000_000);
    let shutdown = AtomicBool::new(false);
    let ended = rtdrive_loop::controller::run_on_state(&mut c, &mut io, &shutdown);
    assert_eq!(ended, rtdrive_loop::controller::Ended::EndOfRun);
    let next = now / P * P + P;
    let k = counters.snapshot();
    // (A test preempted across the whole window never enters it: at most one.)
    assert!(k.state_polls <= 1, "{k:?}");
    assert_eq!(k.state_poll_hits, 0, "the window ended empty");
    // After the window the run blocked until the stale deadline, and the state woke it.
    assert_eq!(*io.queue.waits.last().unwrap(), next + 2_000_000_000);
    // State 1 answered; the END_OF_RUN state ends the run without a command.
    assert_eq!(io.queue.commands.len(), 1);
    assert_eq!(counters.snapshot().stale, 0);
}
