//! [`SystemdNotifier`] says `READY=1` at the first sign that the loop ran, never at set-up.
//! (The daemons' `tests/systemd.rs` check the whole protocol through each binary.)

use rtdrive_edge::systemd::SystemdNotifier;
use rtdrive_testkit::systemd::FakeSystemd;

#[test]
fn ready_comes_once_at_the_first_progress_that_shows_a_cycle_not_at_set_up() {
    let mut sd = FakeSystemd::bind("notifier");
    let socket = sd
        .env()
        .into_iter()
        .find(|(k, _)| k == "NOTIFY_SOCKET")
        .unwrap()
        .1;
    // The only test of this binary: no other thread reads the environment.
    std::env::set_var("NOTIFY_SOCKET", socket);
    std::env::remove_var("WATCHDOG_USEC");
    let mut notifier = SystemdNotifier::new();
    notifier.ready_when_running("controlling 6.2 at 1000 Hz");
    notifier.progress(0);
    sd.poll();
    assert!(sd.messages.is_empty(), "ready at set-up: {:?}", sd.messages);
    notifier.progress(1);
    notifier.progress(2);
    sd.poll();
    let sent: Vec<&str> = sd.messages.iter().map(|(_, m)| m.as_str()).collect();
    assert_eq!(sent, ["READY=1\nSTATUS=controlling 6.2 at 1000 Hz\n"]);
}
