//! A controller stopped by SIGTERM (as `rtdrive stop` and systemd stop it) publishes, as its
//! last command, the safe output flagged `LEAVING`, so the plant zeroes its input at once
//! instead of holding the last torque until its watchdog trips. The test plays the plant: it
//! publishes states, reads the commands, and signals the daemon.

mod common;

use std::time::{Duration, Instant};

#[test]
fn sigterm_makes_the_controllers_last_command_the_safe_output_flagged_leaving() {
    let mut rig = common::Rig::start("lv", &[]);
    let mut received = Vec::new();
    let mut signalled = None;
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        assert!(Instant::now() < deadline, "the controller did not stop");
        if let Some(status) = rig.child.try_wait().unwrap() {
            assert!(status.success(), "{status}");
            break;
        }
        // States at ~1 kHz until the controller has answered 200 of them, then SIGTERM (states
        // keep coming, as from a plant that is still running).
        rig.publish_state();
        std::thread::sleep(Duration::from_millis(1));
        received.extend(rig.commands());
        if signalled.is_none() && received.len() >= 200 {
            rig.signal(libc::SIGTERM);
            signalled = Some(received.len());
        }
    }
    received.extend(rig.commands());
    let before = signalled.expect("the controller answered 200 states");
    let last = received.last().unwrap();
    let leaving = rtdrive_ipc::WheelTorqueCommand::LEAVING;
    assert_ne!(
        last.flags & leaving,
        0,
        "last command {last:?}\n{}",
        rig.stderr()
    );
    assert_eq!(last.u, [0.0, 0.0], "the safe output");
    assert_eq!(
        received.iter().filter(|c| c.flags & leaving != 0).count(),
        1,
        "exactly one LEAVING command"
    );
    assert!(
        received[..before].iter().any(|c| c.u != [0.0, 0.0]),
        "the law drove before the signal"
    );
}
