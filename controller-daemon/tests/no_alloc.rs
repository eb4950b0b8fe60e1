//! The control cycle allocates nothing of its own: a counting global allocator watches
//! `ControlCycle::on_release` over many cycles, fresh, stale and invalid, and a plant restart
//! (a new incarnation: the law starts again from a copy of its initial state).
//!
//! iceoryx2 0.10 makes exactly one ~48-byte allocation per publish (an `Rc` around each loan,
//! freed when the sample is sent; see `rtdrive_ipc::pubsub`). The daemon installs
//! `rtdrive_rt::rt_alloc::RtAllocator` and gives its RT thread a pool, so that allocation never
//! reaches the system allocator. The test pins both numbers: one pool allocation per published
//! command, zero calls into the system allocator.

use rtdrive_config::service::ServiceConfig;
use rtdrive_controller::transport::IpcControllerTransport;
use rtdrive_ipc::{open_node, CommandSubscriber, StatePublisher, StateSample};
use rtdrive_loop::controller::{ControlCycle, LoopCounters, Outlets};
use rtdrive_loop::transport::ControllerTransport;
use rtdrive_rt::rt_alloc::{reserve_for_current_thread, thread_stats, RtAllocator};
use rtdrive_rt::{monotonic_now_ns, Release};
use std::sync::Arc;

#[global_allocator]
static ALLOCATOR: RtAllocator = RtAllocator::new();

fn sample(seq: u64, t: f64, x: f64, now: u64) -> StateSample {
    StateSample {
        seq,
        t_pub_ns: now,
        sim_time_s: t,
        x,
        y: 0.0,
        theta: 0.0,
        flags: StateSample::VALID_POSE | StateSample::VALID_VELOCITY | StateSample::SIMULATED,
        ..Default::default()
    }
}

#[test]
fn control_cycle_never_calls_the_system_allocator() {
    let isolated = rtdrive_testkit::IsolatedIpc::new("noalloc");
    let ipc = isolated.config.clone();
    let text = include_str!("../../config/tracking-bounded-torque.toml");
    let setup = toml::from_str::<rtdrive_control::Scenario>(text)
        .unwrap()
        .build()
        .unwrap();
    let service = ServiceConfig {
        ipc: ipc.clone(),
        ..Default::default()
    };
    let timing = service.timing(setup.rate_hz);

    // The pair's real-time services, as the daemons' RT threads open them.
    let rt = ipc.rt(rtdrive_ipc::Pairing::draw());
    let node = open_node(&ipc, "rtdrive-controller-noalloc").unwrap();
    let (mut feed, inlet) = rtdrive_loop::inlet::setpoint_channel(100.0).unwrap();
    let mut goal_ns = 0u64;
    let (telemetry_tx, mut telemetry_rx) = rtdrive_rt::Handoff::new(4096).unwrap().split();
    let mut io = IpcControllerTransport::open(&node, &rt, inlet, telemetry_tx).unwrap();
    let plant = open_node(&ipc, "rtdrive-plant-noalloc").unwrap();
    let state_tx = StatePublisher::create(&plant, &rt).unwrap();
    let mut command_rx = CommandSubscriber::create(&plant, &rt).unwrap();

    let (outlets, mut rx) = Outlets::with_capacity(1 << 14).unwrap();
    let counters = Arc::new(LoopCounters::default());
    let mut cycle = ControlCycle::for_setup(&setup, timing, Arc::clone(&counters), outlets);

    reserve_for_current_thread(4096).unwrap();
    let mut seq = 0;
    let release = |index: u64| {
        let now = monotonic_now_ns();
        Release {
            index,
            planned_ns: now,
            actual_ns: now,
            skipped: 0,
        }
    };
    // Warm-up: the first publish/receive of each connection maps shared memory.
    for k in 0..50 {
        seq += 1;
        state_tx
            .publish(&sample(seq, seq as f64 * 1e-3, 10.0, monotonic_now_ns()))
            .unwrap();
        // The operator's setpoints, as the setpoint thread hands them over.
        if k == 10 {
            let stop = rtdrive_ipc::Setpoint::new(rtdrive_ipc::SetpointKind::Stop);
            feed.offer(stop, 1, monotonic_now_ns());
        }
        if k == 20 {
            let go = rtdrive_ipc::Setpoint::new(rtdrive_ipc::SetpointKind::Resume);
            feed.offer(go, 1, monotonic_now_ns());
        }
        cycle.on_release(&mut io, release(k));
        while command_rx.try_receive().unwrap().is_some() {}
    }
    assert_eq!(counters.snapshot().setpoints, 2, "warm-up setpoints taken");
    let (mut pool, mut system, mut published) = (0, 0, 0);
    let mut incarnation = 0;
    for k in 50..2050u64 {
        if k == 1500 {
            // The plant restarts: a new incarnation counting from seq 1 again.
            incarnation = 7;
            seq = 0;
        }
        // Fresh samples, an invalid one every 100 cycles, and a stale stretch.
        let stale = (1000..1100).contains(&k);
        if k == 1000 {
            // Let the last sample age past max_state_age: the stale path runs from here.
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        if !stale {
            seq += 1;
            let x = if k % 100 == 0 { f64::NAN } else { 10.0 };
            state_tx
                .publish(&StateSample {
                    incarnation,
                    ..sample(seq, seq as f64 * 1e-3, x, monotonic_now_ns())
                })
                .unwrap();
        }
        let before = counters.snapshot().commands;
        let r = release(k);
        let stats_before = thread_stats();
        cycle.on_release(&mut io, r);
        let stats_after = thread_stats();
        published += counters.snapshot().commands - before;
        pool += stats_after.pool_allocations - stats_before.pool_allocations;
        system += stats_after.system_allocations - stats_before.system_allocations;
        while command_rx.try_receive().unwrap().is_some() {}
        rx.discard();
        telemetry_rx.drain(|_| {});
        if k % 200 == 0 {
            // A goal from outside now and then: the cycle takes it from the target cell.
            let mut goal = rtdrive_ipc::Setpoint::new(rtdrive_ipc::SetpointKind::Goal);
            goal.goal = [1.0, 0.5, 0.0];
            // On the feed's own clock, 200 ms apart: each is its publisher's turn.
            goal_ns += 200_000_000;
            feed.offer(goal, 2, goal_ns);
        }
    }
    let c = counters.snapshot();
    assert!(c.setpoints >= 2 + 9, "the goals reached the cycle: {c:?}");
    // The law steps until the plant restarts at cycle 1500; from there the instance is held
    // (the hold path is measured too).
    assert!(c.steps > 1300 && c.invalid >= 14 && c.stale >= 90, "{c:?}");
    assert_eq!(c.plant_restarts, 1, "{c:?}");
    assert_eq!(
        c.operating_state,
        rtdrive_ipc::OperatingState::Held as u32,
        "{c:?}"
    );
    assert!(published >= 1900, "{c:?}");
    assert_eq!(system, 0, "the cycle never calls the system allocator");
    assert_eq!(
        pool, published,
        "one pool block per publish (iceoryx2's loan), none of ours"
    );

    // The operator's go after the plant's restart (taken inside the measured cycles), then the
    // state-released cycle: wait on the state event, act on the state, take the stale path
    // when none comes. The same numbers hold.
    feed.offer(
        rtdrive_ipc::Setpoint::new(rtdrive_ipc::SetpointKind::Resume),
        1,
        monotonic_now_ns(),
    );
    cycle.release_on_state(monotonic_now_ns());
    let (mut pool, mut system, mut published) = (0, 0, 0);
    let before_all = counters.snapshot();
    for k in 0..2000u64 {
        let stale = (1000..1010).contains(&k);
        if !stale {
            seq += 1;
            let x = if k % 100 == 0 { f64::NAN } else { 10.0 };
            state_tx
                .publish(&StateSample {
                    incarnation,
                    ..sample(seq, seq as f64 * 1e-3, x, monotonic_now_ns())
                })
                .unwrap();
        } else {
            // Nothing published: let the stale deadline pass.
            std::thread::sleep(std::time::Duration::from_millis(4));
        }
        let before = counters.snapshot().commands;
        let stats_before = thread_stats();
        let deadline = monotonic_now_ns() + 20_000;
        let _ = io.wait_for_state_until(deadline.min(cycle.next_state_deadline()));
        cycle.on_state_event(&mut io);
        let stats_after = thread_stats();
        published += counters.snapshot().commands - before;
        pool += stats_after.pool_allocations - stats_before.pool_allocations;
        system += stats_after.system_allocations - stats_before.system_allocations;
        while command_rx.try_receive().unwrap().is_some() {}
        rx.discard();
        telemetry_rx.drain(|_| {});
        if k % 200 == 0 {
            // A goal from outside now and then: the cycle takes it from the target cell.
            let mut goal = rtdrive_ipc::Setpoint::new(rtdrive_ipc::SetpointKind::Goal);
            goal.goal = [1.0, 0.5, 0.0];
            // On the feed's own clock, 200 ms apart: each is its publisher's turn.
            goal_ns += 200_000_000;
            feed.offer(goal, 2, goal_ns);
        }
    }
    let c = counters.snapshot();
    assert!(
        c.steps - before_all.steps > 1900 && c.stale - before_all.stale >= 5,
        "{c:?}"
    );
    assert_eq!(
        system, 0,
        "the state-released cycle never calls the system allocator"
    );
    assert_eq!(pool, published, "one pool block per publish, none of ours");
    drop(isolated);
}
