//! The bench's socket loops allocate nothing per cycle: a counting global allocator watches the
//! product's controller cycle over UDS and UDP, fresh and stale cycles alike. The transport's
//! error adapters are on that path too (a failed `send` must not build a `String`), so cycles
//! whose sends overflow the peer's queue are watched as well (over UDS those sends fail, and are
//! counted as publish errors).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use rtdrive_benches::socket_loop::{ControllerLink, PlantLink};
use rtdrive_benches::transport::{free_udp_ports, Endpoint};
use rtdrive_config::service::ServiceConfig;
use rtdrive_ipc::StateSample;
use rtdrive_loop::controller::{ControlCycle, LoopCounters, Outlets};
use rtdrive_loop::transport::{ControllerTransport, PlantTransport, Wake};
use rtdrive_rt::alloc_counter::{count_allocations, CountingAllocator};
use rtdrive_rt::{monotonic_now_ns, Release};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator::new();

fn sample(seq: u64, now: u64) -> StateSample {
    StateSample {
        seq,
        t_pub_ns: now,
        sim_time_s: seq as f64 * 1e-3,
        x: 1.0,
        flags: StateSample::VALID_POSE | StateSample::VALID_VELOCITY | StateSample::SIMULATED,
        ..Default::default()
    }
}

/// Sets its flag when dropped.
struct SetOnDrop<'a>(&'a AtomicBool);

impl Drop for SetOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
    }
}

/// States the plant publishes per transport.
const STATES: u64 = 1200;

/// A release now, as the offset timer would make it.
fn release(index: u64) -> Release {
    let now = monotonic_now_ns();
    Release {
        index,
        planned_ns: now,
        actual_ns: now,
        skipped: 0,
    }
}

fn pairs(dir: &std::path::Path) -> Vec<(&'static str, Endpoint, Endpoint)> {
    let (c, p) = free_udp_ports().unwrap();
    let (cs, ps) = (dir.join("c.sock"), dir.join("p.sock"));
    vec![
        (
            "udp",
            Endpoint::Udp { own: c, peer: p },
            Endpoint::Udp { own: p, peer: c },
        ),
        (
            "uds",
            Endpoint::Uds {
                own: cs.clone(),
                peer: ps.clone(),
            },
            Endpoint::Uds { own: ps, peer: cs },
        ),
    ]
}

#[test]
fn socket_loop_cycles_never_allocate() {
    assert!(CountingAllocator::is_installed());
    let dir = std::env::temp_dir().join(format!("rtdrive-noalloc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let setup = rtdrive_config::load(rtdrive_testkit::config_path("tracking-bounded-torque.toml"))
        .unwrap()
        .setup;
    let timing = ServiceConfig::default().timing(setup.rate_hz);
    for (what, ctl_ep, plant_ep) in pairs(&dir) {
        let (published_all, done) = (AtomicBool::new(false), AtomicBool::new(false));
        let (published_all, done) = (&published_all, &done);
        let counters = Arc::new(LoopCounters::default());
        std::thread::scope(|s| {
            // The plant, on its own thread (the counters are per thread): publishes a state,
            // waits for its answer, and pauses once until the controller's state went stale
            // (however late this machine runs the controller's thread). Then it stops reading,
            // so the controller's sends overflow its queue.
            let seen = Arc::clone(&counters);
            s.spawn(move || {
                let mut plant = PlantLink::open(&plant_ep, true, true).unwrap();
                for seq in 1..=STATES {
                    if seq == STATES / 2 {
                        let pausing = std::time::Instant::now();
                        while seen.stale.load(Ordering::Relaxed) == 0
                            && pausing.elapsed() < std::time::Duration::from_secs(5)
                        {
                            std::thread::sleep(std::time::Duration::from_millis(1));
                        }
                    }
                    plant
                        .publish_state(&sample(seq, monotonic_now_ns()))
                        .unwrap();
                    let deadline = monotonic_now_ns() + 50_000_000;
                    'answer: while plant.wait_for_command_until(deadline).unwrap() == Wake::Ready {
                        while let Some(c) = plant.next_command().unwrap() {
                            if c.answers_seq == seq {
                                break 'answer;
                            }
                        }
                    }
                }
                published_all.store(true, Ordering::Release);
                while !done.load(Ordering::Acquire) {
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
            });
            // Releases the plant however this side ends (a failed assertion included).
            let _release_plant = SetOnDrop(done);
            let mut ctl = ControllerLink::open(&ctl_ep, true, true).unwrap();
            let (outlets, mut rx) = Outlets::with_capacity(1 << 12).unwrap();
            let mut cycle = ControlCycle::for_setup(&setup, timing, Arc::clone(&counters), outlets);
            let mut drain = || rx.discard();
            let (mut allocations, mut k) = (0, 0u64);
            while !published_all.load(Ordering::Acquire) {
                let n = count_allocations(|| {
                    let _ = ctl.wait_for_state_until(monotonic_now_ns() + 1_000_000);
                    cycle.on_release(&mut ctl, release(k));
                });
                // The first cycles warm the sockets' buffers; count from then on.
                if k >= 100 {
                    allocations += n;
                }
                drain();
                k += 1;
            }
            let c = counters.snapshot();
            assert!(c.steps >= STATES / 2 && c.stale >= 1, "{what}: {c:?}");
            assert_eq!(allocations, 0, "{what}: the loop over sockets allocated");

            // The plant reads no more and the last state ages past max_state_age: every cycle
            // publishes the safe output until the plant's queue is full; the failed sends are
            // counted, and nothing allocates.
            std::thread::sleep(std::time::Duration::from_millis(5));
            let errors_before = counters.snapshot().publish_errors;
            let mut n = 0;
            for j in 0..3000u64 {
                n += count_allocations(|| {
                    cycle.on_release(&mut ctl, release(k + j));
                });
                drain();
            }
            let errors = counters.snapshot().publish_errors - errors_before;
            // A full UDS queue fails the send (EAGAIN); UDP drops at the receiver and never
            // tells the sender (the plant sees the gap in the commands' `seq`).
            if what == "uds" {
                assert!(
                    errors > 0,
                    "{what}: the queue never overflowed: {:?}",
                    counters.snapshot()
                );
            }
            assert_eq!(n, 0, "{what}: a failing send allocated");
        });
    }
    let _ = std::fs::remove_dir_all(&dir);
}
