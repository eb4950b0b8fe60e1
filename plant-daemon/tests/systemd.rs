//! The plant speaks systemd's notification protocol as its `Type=notify` unit expects, held to
//! the same checks as the controller (`rtdrive_testkit::systemd`): `READY=1` once its loop
//! ticks, `WATCHDOG=1` at twice the rate the watchdog needs, none while its real-time thread
//! alone is stalled, `STOPPING=1` on SIGTERM. No controller runs: the plant ticks on its own
//! (its command watchdog holds the input at zero).

mod common;

use rtdrive_testkit::systemd::FakeSystemd;
use std::time::Duration;

#[test]
fn ready_watchdog_at_its_rate_none_while_the_loop_stalls_and_stopping() {
    let env = common::Env::new("sd");
    let mut sd = FakeSystemd::bind("plant");
    let mut cmd = env.plant(&["--clock", "realtime", "--set", "duration_s=600"]);
    cmd.envs(sd.env());
    // A file, not a pipe nobody reads (a full pipe would block the daemon).
    let log = env.out.with_extension("log");
    cmd.stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap());
    let mut child = cmd.spawn().unwrap();
    let played = sd.play(child.id(), |_, _| child.try_wait().unwrap());
    let stderr = std::fs::read_to_string(&log).unwrap_or_default();
    let _ = std::fs::remove_file(&log);
    sd.assert_protocol(played);
    // The stall was seen by the loop itself: its ticks were skipped, not replayed.
    assert!(stderr.contains("loop thread stalled"), "{stderr}");
    let report = env.report();
    let skipped = common::counter(&report, "skipped_ticks");
    let stall_ticks = Duration::from_millis(rtdrive_testkit::systemd::STALL_MS).as_millis() as u64;
    assert!(
        skipped >= stall_ticks / 2,
        "{skipped} ticks skipped for a {stall_ticks}-period stall"
    );
}
