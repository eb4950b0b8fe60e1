//! Evidence for `rtdrive_plant::alarm`: how long `Listener::wait_timeout` really sleeps for
//! timeouts shorter than a control period, and how precisely the alarm ends the same wait.
//!
//! Prints only (timings vary by machine): run with
//! `cargo test -p rtdrive-plant --test wait_precision -- --ignored --nocapture`.
//! On the reference VM (CONFIG_HZ=250) a 50–750 µs timeout sleeps ≈ 8 ms (the socket timeout
//! runs on jiffies), while the alarm ends the wait 20–70 µs after its deadline.

mod common;

use std::time::Duration;

use rtdrive_ipc::{open_node, Listener, ServiceKind, WaitError};
use rtdrive_plant::alarm::TickAlarm;
use rtdrive_rt::monotonic_now_ns;

#[test]
#[ignore = "prints timings; run explicitly"]
fn wait_timeout_vs_alarm() {
    let env = common::Env::new("waitp");
    let node = open_node(&env.ipc, "rtdrive-bench-waitp").unwrap();
    let listener = Listener::create(&node, &env.ipc, ServiceKind::Command).unwrap();
    let mut alarm = TickAlarm::for_current_thread().unwrap();
    for us in [50u64, 200, 500, 750] {
        let mut by_timeout = Vec::new();
        let mut by_alarm = Vec::new();
        for _ in 0..20 {
            let t0 = monotonic_now_ns();
            let _ = listener.wait_timeout(Duration::from_micros(us));
            by_timeout.push((monotonic_now_ns() - t0) / 1_000);

            let deadline = monotonic_now_ns() + us * 1_000;
            alarm.arm(deadline, 50_000).unwrap();
            let r = listener.wait_timeout(Duration::from_millis(50));
            let late = monotonic_now_ns().saturating_sub(deadline) / 1_000;
            alarm.disarm();
            assert!(matches!(r, Err(WaitError::Interrupted { .. })), "{r:?}");
            by_alarm.push(late);
        }
        by_timeout.sort();
        by_alarm.sort();
        println!(
            "timeout {us:>4} us: wait_timeout slept {}..{} us (median {}); \
             alarm ended the wait {}..{} us late (median {})",
            by_timeout[0], by_timeout[19], by_timeout[10], by_alarm[0], by_alarm[19], by_alarm[10]
        );
    }
    drop((alarm, listener, node));
}
