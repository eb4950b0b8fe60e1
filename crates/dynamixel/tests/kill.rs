//! A bridge process killed with SIGKILL mid-motion: the servos' Bus Watchdog stops the wheels.
//!
//! The test re-runs its own binary as the child (`bridge_child`, ignored unless asked for), which
//! starts a `DynamixelBackend` on the parent's in-process emulator and drives forward until killed.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rtdrive_control::{PlantInput, RobotParams};
use rtdrive_dynamixel::emulator::{Emulator, EmulatorConfig};
use rtdrive_dynamixel::plant_api::backend::{Period, PlantBackend, StartContext};
use rtdrive_dynamixel::table;
use rtdrive_dynamixel::{DynamixelBackend, DynamixelConfig, Law};

const ROBOT: RobotParams = RobotParams {
    wheel_radius: 0.033,
    axle_length: 0.16,
    mass: 1.5,
    inertia: 0.01,
};
const WATCHDOG_MS: u32 = 100;
const ENV: &str = "RTDRIVE_DXL_CHILD_PORT";

#[test]
#[ignore = "child process of bridge_killed_mid_motion_stops_within_the_bus_watchdog"]
fn bridge_child() {
    let Ok(port) = std::env::var(ENV) else {
        return;
    };
    let mut c = DynamixelConfig::new(&port, ROBOT.wheel_radius, ROBOT.axle_length);
    c.bus_watchdog_ms = WATCHDOG_MS;
    c.reply_timeout_us = 20_000;
    let mut b = DynamixelBackend::new(c, Law::Speed);
    let period = Period::from_rate(500.0);
    b.start(&StartContext {
        period,
        realtime: false,
        torque_off: false,
    })
    .expect("start");
    b.apply(&PlantInput::WheelSpeeds {
        right: 3.0,
        left: 3.0,
    })
    .expect("apply");
    println!("DXL_CHILD_MOVING");
    loop {
        b.advance(period).expect("advance");
    }
}

/// The bridge child, killed if an attempt fails before it kills it: a repeated attempt must not
/// meet the last one's bridge.
struct KilledOnDrop(std::process::Child);

impl Drop for KilledOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn bridge_killed_mid_motion_stops_within_the_bus_watchdog() {
    rtdrive_testkit::host::retry_if_disturbed(
        "bridge_killed_mid_motion_stops_within_the_bus_watchdog",
        || {
            let emu = Emulator::spawn(EmulatorConfig::new(ROBOT)).unwrap();
            let mut child = KilledOnDrop(
                Command::new(std::env::current_exe().unwrap())
                    .args(["--exact", "bridge_child", "--ignored", "--nocapture"])
                    .env(ENV, emu.path())
                    .stdout(Stdio::piped())
                    .spawn()
                    .unwrap(),
            );
            let child = &mut child.0;
            let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
            assert!(
                lines.any(|l| l.is_ok_and(|l| l.contains("DXL_CHILD_MOVING"))),
                "the child did not start"
            );
            let t = Instant::now();
            while emu.wheel_speeds()[0] < 2.9 && t.elapsed() < Duration::from_secs(10) {
                std::thread::sleep(Duration::from_millis(5));
            }
            std::thread::sleep(Duration::from_millis(200));
            let w = emu.wheel_speeds();
            assert!(
                w[0] > 2.9 && w[1] > 2.9,
                "not moving before the kill: {w:?}"
            );
            let killed = Instant::now();
            child.kill().unwrap(); // SIGKILL
            child.wait().unwrap();
            let mut stopped = None;
            while killed.elapsed() < Duration::from_secs(3) {
                let w = emu.wheel_speeds();
                if w[0].abs() < 1e-3 && w[1].abs() < 1e-3 {
                    stopped = Some(killed.elapsed());
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            let stopped = stopped.expect("wheels still turning 3 s after the kill");
            println!("wheels stopped {stopped:?} after SIGKILL (watchdog {WATCHDOG_MS} ms)");
            for s in 0..2 {
                assert_eq!(
                    emu.register(s, table::BUS_WATCHDOG),
                    table::WATCHDOG_TRIPPED as u32
                );
            }
            // Generous margin for the VM; the lower bound shows it was the watchdog that stopped them.
            assert!(
                stopped < Duration::from_millis(WATCHDOG_MS as u64 + 400),
                "{stopped:?}"
            );
            assert!(
                stopped > Duration::from_millis(WATCHDOG_MS as u64 / 2),
                "{stopped:?}"
            );
        },
    );
}
