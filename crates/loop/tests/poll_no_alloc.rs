//! The poll windows allocate nothing: a counting global allocator watches a whole
//! state-released run (`run_on_state`) that polls for every state, and realtime plant cycles
//! that poll for every command.

mod common;

use std::sync::atomic::AtomicBool;

use common::*;
use rtdrive_ipc::{Setpoint, StateSample, WheelTorqueCommand};
use rtdrive_loop::controller::{run_on_state, Ended};
use rtdrive_loop::timing::LoopTiming;
use rtdrive_loop::transport::{ControllerTransport, Newest, Wake};
use rtdrive_rt::alloc_counter::{count_allocations, CountingAllocator};
use rtdrive_rt::monotonic_now_ns;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator::new();

const STATES: usize = 200;

/// States due `offset` after each 1 kHz tick, taken from a fixed array; commands counted.
struct Ticks {
    due: [StateSample; STATES],
    next: usize,
    commands: usize,
}

impl Ticks {
    fn pending(&self) -> bool {
        self.next < STATES && self.due[self.next].t_pub_ns <= monotonic_now_ns()
    }
}

impl ControllerTransport for Ticks {
    type Error = Never;
    fn take_newest_state(&mut self) -> Result<Option<Newest<StateSample>>, Never> {
        let mut newest = None;
        let mut skipped = 0;
        while self.pending() {
            if newest.is_some() {
                skipped += 1;
            }
            newest = Some(self.due[self.next]);
            self.next += 1;
        }
        Ok(newest.map(|value| Newest { value, skipped }))
    }
    fn next_state(&mut self) -> Result<Option<StateSample>, Never> {
        unreachable!("lockstep only")
    }
    fn next_setpoint(&mut self) -> Result<Option<Setpoint>, Never> {
        Ok(None)
    }
    fn publish_command(&mut self, _: &WheelTorqueCommand) -> Result<(), Never> {
        self.commands += 1;
        Ok(())
    }
    fn wait_for_state_until(&mut self, deadline_ns: u64) -> Result<Wake, Never> {
        if !self.pending() {
            let until = if self.next < STATES {
                self.due[self.next].t_pub_ns.min(deadline_ns)
            } else {
                deadline_ns
            };
            let left = until.saturating_sub(monotonic_now_ns());
            std::thread::sleep(std::time::Duration::from_nanos(left));
        }
        Ok(if self.pending() {
            Wake::Ready
        } else {
            Wake::TimedOut
        })
    }
}

#[test]
fn a_state_released_run_that_polls_for_every_state_never_allocates() {
    // Windows wide enough that the test thread's own sleeps (not realtime) end inside them.
    let timing = LoopTiming::at_rate(1000.0, None, None, None).with_state_poll(400_000, 400_000);
    rtdrive_rt::setup::set_timer_slack(1).unwrap();
    let (mut cycle, counters) = cycle_timed(timing);
    let first = monotonic_now_ns() / P * P + 5 * P;
    let mut io = Ticks {
        due: [state(0, 0); STATES],
        next: 0,
        commands: 0,
    };
    for (k, s) in io.due.iter_mut().enumerate() {
        *s = state(k as u64 + 1, first + k as u64 * P + 300_000);
    }
    io.due[STATES - 1].flags |= StateSample::END_OF_RUN;
    let shutdown = AtomicBool::new(false);
    let mut ended = None;
    let n = count_allocations(|| ended = Some(run_on_state(&mut cycle, &mut io, &shutdown)));
    assert_eq!(ended, Some(Ended::EndOfRun));
    let k = counters.snapshot();
    // A preempted test may miss windows (then the blocking wait takes the state); the poll
    // path must have run.
    assert!(k.state_poll_hits >= 1, "{k:?}");
    assert!(io.commands >= STATES / 2);
    assert_eq!(n, 0, "the poll path allocated");
}

/// The cycle's end of the setpoint channels (an operator command from the ring, a target from
/// the seqlock cell, nothing) allocates nothing.
#[test]
fn the_setpoint_inlet_hands_over_targets_and_operator_commands_without_allocating() {
    use rtdrive_ipc::SetpointKind;
    let (mut feed, mut inlet) = rtdrive_loop::inlet::setpoint_channel(100.0).unwrap();
    let goal = Setpoint {
        kind: SetpointKind::Goal as u32,
        goal: [1.0, 2.0, 0.5],
        ..Default::default()
    };
    let stop = Setpoint {
        kind: SetpointKind::Stop as u32,
        ..Default::default()
    };
    let mut got = [None; 3];
    for round in 0..100u64 {
        feed.offer(goal, 1, (round + 1) * 20_000_000);
        feed.offer(stop, 2, (round + 1) * 20_000_000);
        let n = count_allocations(|| {
            got = [inlet.take(), inlet.take(), inlet.take()];
        });
        assert_eq!(n, 0, "round {round}: the inlet allocated");
        assert_eq!(got[0].map(|s| s.kind), Some(SetpointKind::Stop as u32));
        assert_eq!(got[1].map(|s| s.goal), Some(goal.goal));
        assert_eq!(got[2], None);
    }
}
