//! Heap allocations of the plant loop's cycles, counted by `rtdrive_rt`'s counting allocator.
//!
//! The loop thread of this test runs the daemon's own per-cycle code
//! ([`PlantLoop::realtime_cycle`]: ticker sleep, drain, advance, publish + notify, listen
//! window until its deadline with `Listener::wait_until`; [`PlantLoop::lockstep_cycle`]:
//! advance, publish + notify, blocking wait, drain) against a controller on another thread that answers every state. Allocations
//! are counted per thread, so only the loop's own count: after a warm-up that establishes the
//! iceoryx2 connections, N cycles must make exactly N allocations — the one small block
//! iceoryx2 0.10 makes inside every `publish` (see `rtdrive_ipc::pubsub`), one publish per
//! cycle — and nothing else.

mod common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Barrier};
use std::time::Duration;

use rtdrive_ipc::{
    open_node, CommandKind, CommandPublisher, IpcConfig, Listener, ServiceKind, StateSubscriber,
    WheelTorqueCommand,
};
use rtdrive_loop::timing::RealtimeTiming;
use rtdrive_rt::alloc_counter::{measure_allocations, CountingAllocator};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator::new();

/// Allocations iceoryx2 0.10 makes per `publish` (its per-loan `Rc`).
const ALLOCS_PER_PUBLISH: u64 = 1;
const WARM_UP: u64 = 50;
const CYCLES: u64 = 1000;

/// A controller thread answering every state with a small push, until `stop`.
fn controller(ipc: IpcConfig, ready: Arc<Barrier>, stop: Arc<AtomicBool>) -> u64 {
    // `ipc` is the pair's real-time config: stamp its pairing.
    let origin = ipc.pairing.unwrap().0;
    let node = open_node(&ipc, &format!("rtdrive-bench-{}-ctl", ipc.instance)).unwrap();
    let mut rx = StateSubscriber::builder(&node, &ipc)
        .buffer_size(16)
        .create()
        .unwrap();
    let wake = Listener::create(&node, &ipc, ServiceKind::State).unwrap();
    let tx = CommandPublisher::create(&node, &ipc).unwrap();
    ready.wait();
    let mut seq = 0;
    while !stop.load(Ordering::Relaxed) {
        let _ = wake.wait_timeout(Duration::from_millis(10));
        while let Some(s) = rx.try_receive().unwrap() {
            seq += 1;
            let now = rtdrive_rt::monotonic_now_ns();
            tx.publish(&WheelTorqueCommand {
                seq,
                answers_seq: s.seq,
                t_release_ns: now,
                t_publish_ns: now,
                u: [0.5, 0.01],
                kind: CommandKind::ForceMoment as u32,
                incarnation: s.incarnation,
                origin,
                ..Default::default()
            })
            .unwrap();
            tx.notify().unwrap();
        }
    }
    seq
}

fn with_controller<R>(env: &common::Env, f: impl FnOnce() -> R) -> (R, u64) {
    let ready = Arc::new(Barrier::new(2));
    let stop = Arc::new(AtomicBool::new(false));
    let ctl = {
        let (ipc, ready, stop) = (env.rt.clone(), Arc::clone(&ready), Arc::clone(&stop));
        std::thread::spawn(move || controller(ipc, ready, stop))
    };
    ready.wait();
    let r = f();
    stop.store(true, Ordering::Relaxed);
    let answered = ctl.join().unwrap();
    (r, answered)
}

#[test]
fn realtime_cycles_allocate_only_inside_publish() {
    assert!(CountingAllocator::is_installed());
    let env = common::Env::new("naRT");
    let shutdown = AtomicBool::new(false);
    let ((stats, commands), answered) = with_controller(&env, || {
        let mut lp = common::plant_loop(&env, true);
        let mut clock = lp
            .start_realtime(RealtimeTiming::for_period(1_000_000))
            .unwrap();
        for _ in 0..WARM_UP {
            assert!(lp.realtime_cycle(&mut clock, &shutdown).unwrap().is_none());
        }
        let before = lp.core().counters();
        let (r, stats) = measure_allocations(|| {
            for _ in 0..CYCLES {
                lp.realtime_cycle(&mut clock, &shutdown)?;
            }
            Ok::<_, rtdrive_plant::driver::LoopError>(())
        });
        r.unwrap();
        let after = lp.core().counters();
        assert_eq!(after.ticks - before.ticks, CYCLES);
        drop(lp);
        (stats, after.commands - before.commands)
    });
    println!(
        "realtime: {CYCLES} cycles ({commands} fresh commands applied, {answered} answers sent): \
         {} allocations, {} bytes, {} frees",
        stats.allocations, stats.bytes, stats.deallocations
    );
    assert!(
        commands > 0,
        "the measured cycles must have handled commands"
    );
    assert_eq!(stats.allocations, CYCLES * ALLOCS_PER_PUBLISH);
}

#[test]
fn lockstep_cycles_allocate_only_inside_publish() {
    assert!(CountingAllocator::is_installed());
    let env = common::Env::new("naLS");
    let shutdown = AtomicBool::new(false);
    let ((stats, commands), _) = with_controller(&env, || {
        let mut lp = common::plant_loop(&env, false);
        let mut clock = lp.start_lockstep(Duration::from_secs(2));
        for _ in 0..WARM_UP {
            lp.lockstep_cycle(&mut clock, &shutdown).unwrap();
        }
        let before = lp.core().counters();
        let (r, stats) = measure_allocations(|| {
            for _ in 0..CYCLES {
                lp.lockstep_cycle(&mut clock, &shutdown)?;
            }
            Ok::<_, rtdrive_plant::driver::LoopError>(())
        });
        r.unwrap();
        let after = lp.core().counters();
        assert_eq!(
            after.missing_commands, before.missing_commands,
            "no timeouts"
        );
        drop(lp);
        (stats, after.commands - before.commands)
    });
    println!(
        "lockstep: {CYCLES} cycles ({commands} commands): {} allocations, {} bytes, {} frees",
        stats.allocations, stats.bytes, stats.deallocations
    );
    assert_eq!(commands, CYCLES);
    assert_eq!(stats.allocations, CYCLES * ALLOCS_PER_PUBLISH);
}
