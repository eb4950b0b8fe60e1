//! Measures the bus round trip of one period's transaction against the emulator at 1 Mbps and
//! 4.5 Mbps and prints it next to the wire-time formula of the crate docs. Asserts only outcomes
//! (every period answered, round trip at least the wire time), never a wall-time bound.

use rtdrive_control::{PlantInput, RobotParams};
use rtdrive_dynamixel::emulator::{Emulator, EmulatorConfig};
use rtdrive_dynamixel::plant_api::backend::{Period, PlantBackend, StartContext};
use rtdrive_dynamixel::serial::wire_time_ns;
use rtdrive_dynamixel::{DynamixelBackend, DynamixelConfig, Law};

const ROBOT: RobotParams = RobotParams {
    wheel_radius: 0.033,
    axle_length: 0.16,
    mass: 1.5,
    inertia: 0.01,
};

#[test]
fn round_trip_against_the_wire_time() {
    rtdrive_testkit::host::retry_if_disturbed("round_trip_against_the_wire_time", || {
        for baud in [1_000_000, 4_500_000] {
            let mut ec = EmulatorConfig::new(ROBOT);
            ec.baud = baud;
            let emu = Emulator::spawn(ec).unwrap();
            let mut c = DynamixelConfig::new(emu.path(), ROBOT.wheel_radius, ROBOT.axle_length);
            c.baud = baud;
            c.reply_timeout_us = 20_000;
            let mut b = DynamixelBackend::new(c, Law::Torque);
            let period = Period::from_rate(500.0);
            b.start(&StartContext {
                period,
                realtime: false,
                torque_off: false,
            })
            .unwrap();
            b.apply(&PlantInput::WheelTorques {
                right: 0.01,
                left: 0.01,
            })
            .unwrap();
            let before = b.bus_stats();
            let n = 200;
            let mut rts = Vec::with_capacity(n);
            for _ in 0..n {
                b.advance(period).unwrap();
                rts.push(b.bus_stats().last_round_trip_ns);
            }
            let st = b.bus_stats();
            assert_eq!(st.missed, before.missed, "{baud}: missed replies");
            rts.sort_unstable();
            // Sync Write (2 × 2-byte goals) 20 B + Fast Sync Read request 16 B + status 36 B.
            let wire = wire_time_ns(20 + 16 + 36, baud);
            println!(
            "{baud} baud: wire time {:.1} us; round trip median {:.1} us, p99 {:.1} us, max {:.1} us",
            wire as f64 / 1e3,
            rts[n / 2] as f64 / 1e3,
            rts[n * 99 / 100] as f64 / 1e3,
            st.max_round_trip_ns as f64 / 1e3
        );
            assert!(
                rts[0] >= wire,
                "{baud}: round trip {} < wire {wire}",
                rts[0]
            );
        }
    });
}
