//! The controller speaks systemd's notification protocol as its `Type=notify` unit expects.
//! The test plays systemd (`rtdrive_testkit::systemd`) and the plant: `READY=1` once the loop
//! runs, with no plant yet (the controller's unit is ordered before the plant's), `WATCHDOG=1`
//! at twice the rate the watchdog needs, none while the real-time thread alone is stalled (the
//! thread that talks to systemd runs on), and `STOPPING=1` on SIGTERM.

mod common;

use rtdrive_testkit::systemd::FakeSystemd;

#[test]
fn ready_watchdog_at_its_rate_none_while_the_loop_stalls_and_stopping() {
    let mut sd = FakeSystemd::bind("controller");
    let env = sd.env();
    let env: Vec<(&str, &str)> = env.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
    let mut rig = common::Rig::start("sd", &env);
    let (mut commands_before_ready, mut commands_after_ready) = (0, 0);
    let pid = rig.child.id();
    let played = sd.play(pid, |sd, running| {
        // The plant starts only once the controller is ready, as `Before=` orders their units.
        if running && sd.ready() {
            rig.publish_state();
        }
        let got = rig.commands().len();
        if sd.ready() {
            commands_after_ready += got;
        } else {
            commands_before_ready += got;
        }
        rig.child.try_wait().unwrap()
    });
    assert_eq!(
        commands_before_ready,
        0,
        "a command before any state: {}",
        rig.stderr()
    );
    assert!(
        commands_after_ready > 0,
        "the ready controller answered no state: {:?}\n{}",
        sd.messages,
        rig.stderr()
    );
    sd.assert_protocol(played);
}
