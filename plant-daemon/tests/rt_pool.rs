//! With the daemon's global allocator (`rtdrive_rt::rt_alloc::RtAllocator`) and a pool reserved
//! on the loop thread, as `rtdrive-plant` runs it: after warm-up the loop thread never calls
//! the system allocator, and each cycle takes exactly one pool block (iceoryx2's per-publish
//! `Rc`). Complements `no_alloc.rs`, which counts every allocation with the counting allocator.

mod common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use rtdrive_ipc::{
    open_node, CommandKind, CommandPublisher, Listener, ServiceKind, StateSubscriber,
    WheelTorqueCommand,
};
use rtdrive_loop::timing::RealtimeTiming;
use rtdrive_rt::rt_alloc::{reserve_for_current_thread, thread_stats, RtAllocator};

#[global_allocator]
static ALLOCATOR: RtAllocator = RtAllocator::new();

const WARM_UP: u64 = 50;
const CYCLES: u64 = 1000;

#[test]
fn realtime_cycles_never_call_the_system_allocator() {
    let env = common::Env::new("pool");
    let stop = Arc::new(AtomicBool::new(false));
    let ctl = {
        let (ipc, stop, origin) = (env.rt.clone(), Arc::clone(&stop), env.pairing.0);
        std::thread::spawn(move || {
            let node = open_node(&ipc, "rtdrive-bench-pool-ctl").unwrap();
            let mut rx = StateSubscriber::builder(&node, &ipc)
                .buffer_size(16)
                .create()
                .unwrap();
            let wake = Listener::create(&node, &ipc, ServiceKind::State).unwrap();
            let tx = CommandPublisher::create(&node, &ipc).unwrap();
            let mut seq = 0;
            while !stop.load(Ordering::Relaxed) {
                let _ = wake.wait_timeout(Duration::from_millis(10));
                while let Some(s) = rx.try_receive().unwrap() {
                    seq += 1;
                    tx.publish(&WheelTorqueCommand {
                        seq,
                        answers_seq: s.seq,
                        t_publish_ns: rtdrive_rt::monotonic_now_ns(),
                        u: [0.5, 0.0],
                        kind: CommandKind::ForceMoment as u32,
                        incarnation: s.incarnation,
                        origin,
                        ..Default::default()
                    })
                    .unwrap();
                    tx.notify().unwrap();
                }
            }
        })
    };
    let mut lp = common::plant_loop(&env, true);
    reserve_for_current_thread(1024).unwrap();
    let shutdown = AtomicBool::new(false);
    let mut clock = lp
        .start_realtime(RealtimeTiming::for_period(1_000_000))
        .unwrap();
    for _ in 0..WARM_UP {
        lp.realtime_cycle(&mut clock, &shutdown).unwrap();
    }
    let before = thread_stats();
    let commands_before = lp.core().counters().commands;
    for _ in 0..CYCLES {
        lp.realtime_cycle(&mut clock, &shutdown).unwrap();
    }
    let after = thread_stats();
    let commands = lp.core().counters().commands - commands_before;
    stop.store(true, Ordering::Relaxed);
    ctl.join().unwrap();
    drop(lp);
    println!(
        "{CYCLES} cycles, {commands} commands: pool {}, system {}, exhausted {}",
        after.pool_allocations - before.pool_allocations,
        after.system_allocations - before.system_allocations,
        after.exhausted - before.exhausted
    );
    assert!(commands > 0);
    assert_eq!(after.system_allocations, before.system_allocations);
    assert_eq!(after.pool_allocations - before.pool_allocations, CYCLES);
}
