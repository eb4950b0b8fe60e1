//! Evidence for the plant's listen window (`rtdrive_plant::driver`): how long
//! `Listener::wait_timeout` really sleeps for timeouts shorter than a control period, and how
//! late `Listener::wait_until` returns after its absolute deadline — the number the window's
//! guard before each tick must cover.
//!
//! Prints only (timings vary by machine): run with
//! `cargo test -p rtdrive-plant --test wait_precision -- --ignored --nocapture`.
//! The loop thread's RT settings are applied as far as permitted (`SCHED_FIFO` 80, timer slack
//! 1 ns, memory locked; a failed step is printed). On the reference VM (2 vCPU, CONFIG_HZ=250)
//! a 50–750 µs `wait_timeout` sleeps ≈ 8 ms (the socket timeout runs on jiffies), while
//! `wait_until` returns a few µs after its deadline (see `RealtimeTiming::for_period`).

mod common;

use std::time::Duration;

use rtdrive_ipc::{open_node, Listener, ServiceKind, Wake};
use rtdrive_rt::{monotonic_now_ns, RtSettings};

const TRIES: usize = 200;

fn percentiles(mut v: Vec<u64>) -> String {
    v.sort_unstable();
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    format!(
        "min {} p50 {} p90 {} p99 {} max {}",
        v[0],
        at(0.5),
        at(0.9),
        at(0.99),
        v[v.len() - 1]
    )
}

#[test]
#[ignore = "prints timings; run explicitly"]
fn wait_timeout_vs_wait_until() {
    let report = rtdrive_rt::apply(&RtSettings::default());
    for step in &report.steps {
        println!("rt: {step}");
    }
    let env = common::Env::new("waitp");
    let node = open_node(&env.ipc, "rtdrive-bench-waitp").unwrap();
    let listener = Listener::create(&node, &env.ipc, ServiceKind::Command).unwrap();
    for us in [20u64, 50, 200, 500, 750] {
        let mut by_timeout = Vec::new();
        for _ in 0..20 {
            let t0 = monotonic_now_ns();
            let _ = listener.wait_timeout(Duration::from_micros(us));
            by_timeout.push((monotonic_now_ns() - t0) / 1_000);
        }
        let mut late = Vec::new();
        for _ in 0..TRIES {
            let deadline = monotonic_now_ns() + us * 1_000;
            assert_eq!(listener.wait_until(deadline).unwrap(), Wake::TimedOut);
            late.push(monotonic_now_ns().saturating_sub(deadline) / 1_000);
        }
        println!(
            "{us:>4} us: wait_timeout slept {} us; wait_until returned {} us after its deadline",
            percentiles(by_timeout),
            percentiles(late)
        );
    }
    drop((listener, node));
}
