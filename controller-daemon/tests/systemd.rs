//! The daemon speaks systemd's notification protocol as its `Type=notify` unit expects. The
//! test plays systemd: it binds a `NOTIFY_SOCKET` datagram socket, sets `WATCHDOG_USEC`, starts
//! the controller and plays its plant, and reads what the daemon says: `READY=1` once the loop
//! runs, `WATCHDOG=1` at twice the rate the watchdog needs, none while the real-time thread
//! alone is stalled (through the test hook, `RTDRIVE_TEST_STALL_MS` + SIGUSR2: the thread that
//! talks to systemd runs on), and `STOPPING=1` on SIGTERM.

mod common;

use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};

const WATCHDOG_USEC: u64 = 400_000;
const STALL_MS: u64 = 1500;

#[test]
fn ready_watchdog_at_its_rate_none_while_the_loop_stalls_and_stopping() {
    let path = std::env::temp_dir().join(format!("rtdrive-notify-{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let socket = UnixDatagram::bind(&path).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(1)))
        .unwrap();
    let usec = WATCHDOG_USEC.to_string();
    let stall = STALL_MS.to_string();
    let mut rig = common::Rig::start(
        "sd",
        &[
            ("NOTIFY_SOCKET", path.to_str().unwrap()),
            ("WATCHDOG_USEC", &usec),
            (rtdrive_edge::test_hook::STALL_ENV, &stall),
        ],
    );
    // WATCHDOG_PID is not set: sd-notify then accepts the variable for this process.
    let start = Instant::now();
    let mut messages: Vec<(Duration, String)> = Vec::new();
    let mut buf = [0u8; 4096];
    let mut stalled_at = None;
    let mut terminated_at = None;
    let mut commands_before_ready = 0;
    loop {
        let now = start.elapsed();
        assert!(
            now < Duration::from_secs(30),
            "no exit: {messages:?}\n{}",
            rig.stderr()
        );
        if let Some(status) = rig.child.try_wait().unwrap() {
            assert!(status.success(), "{status}");
            break;
        }
        if terminated_at.is_none() {
            rig.publish_state();
        }
        while let Ok(n) = socket.recv(&mut buf) {
            let text = String::from_utf8_lossy(&buf[..n]).into_owned();
            messages.push((start.elapsed(), text));
        }
        let got = rig.commands().len();
        if !messages.iter().any(|(_, m)| m.contains("READY=1")) {
            commands_before_ready += got;
        }
        // 1.5 s of normal running, then the stall, then 1.5 s more, then SIGTERM.
        if stalled_at.is_none() && now > Duration::from_millis(1500) {
            rig.signal(libc::SIGUSR2);
            stalled_at = Some(now);
        }
        if terminated_at.is_none() && now > Duration::from_millis(1500 + STALL_MS + 1500) {
            rig.signal(libc::SIGTERM);
            terminated_at = Some(now);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    while let Ok(n) = socket.recv(&mut buf) {
        messages.push((
            start.elapsed(),
            String::from_utf8_lossy(&buf[..n]).into_owned(),
        ));
    }
    let _ = std::fs::remove_file(&path);
    let at = |what: &str| -> Vec<Duration> {
        messages
            .iter()
            .filter(|(_, m)| m.lines().any(|l| l == what))
            .map(|(t, _)| *t)
            .collect()
    };
    let ready = at("READY=1");
    assert_eq!(ready.len(), 1, "{messages:?}");
    assert!(
        commands_before_ready > 0,
        "READY=1 only once the loop runs (it had answered states): {messages:?}"
    );
    let pets = at("WATCHDOG=1");
    let stalled = stalled_at.unwrap();
    let stall_end = stalled + Duration::from_millis(STALL_MS);
    // Before the stall: every WATCHDOG_USEC / 2 (200 ms), so at least 4 in the 1.5 s, counting
    // from READY (allowing one late pet on a loaded machine).
    let before = pets
        .iter()
        .filter(|t| **t > ready[0] && **t < stalled)
        .count();
    let expected = (stalled - ready[0]).as_micros() as u64 / (WATCHDOG_USEC / 2);
    assert!(
        before as u64 + 1 >= expected && expected >= 3,
        "{before} pets before the stall, {expected} due: {messages:?}"
    );
    // While the loop alone is stalled: none (the first 200 ms may still see one pet already due).
    let during = pets
        .iter()
        .filter(|t| **t > stalled + Duration::from_millis(250) && **t < stall_end)
        .count();
    assert_eq!(during, 0, "pets while the loop was stalled: {messages:?}");
    // And again after it.
    let after = pets
        .iter()
        .filter(|t| **t > stall_end && **t < terminated_at.unwrap())
        .count();
    assert!(after >= 3, "{after} pets after the stall: {messages:?}");
    let stopping = at("STOPPING=1");
    assert_eq!(stopping.len(), 1, "{messages:?}");
    assert!(stopping[0] >= terminated_at.unwrap());
}
