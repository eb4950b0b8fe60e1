//! The controller speaks systemd's notification protocol as its `Type=notify` unit expects.
//! The test plays systemd (`rtdrive_testkit::systemd`) and the plant: `READY=1` once the loop
//! runs (it has answered states), `WATCHDOG=1` at twice the rate the watchdog needs, none while
//! the real-time thread alone is stalled (the thread that talks to systemd runs on), and
//! `STOPPING=1` on SIGTERM.

mod common;

use rtdrive_testkit::systemd::FakeSystemd;

#[test]
fn ready_watchdog_at_its_rate_none_while_the_loop_stalls_and_stopping() {
    let mut sd = FakeSystemd::bind("controller");
    let env = sd.env();
    let env: Vec<(&str, &str)> = env.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
    let mut rig = common::Rig::start("sd", &env);
    let mut commands_before_ready = 0;
    let pid = rig.child.id();
    let played = sd.play(pid, |sd, running| {
        if running {
            rig.publish_state();
        }
        let got = rig.commands().len();
        if !sd.ready() {
            commands_before_ready += got;
        }
        rig.child.try_wait().unwrap()
    });
    assert!(
        commands_before_ready > 0,
        "READY=1 only once the loop runs (it had answered states): {:?}\n{}",
        sd.messages,
        rig.stderr()
    );
    sd.assert_protocol(played);
}
