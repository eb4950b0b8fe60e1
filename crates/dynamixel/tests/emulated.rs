//! The bridge against the wire-level emulator over a pty: the backend conformance suite, and the
//! documented outcome of every injected fault.

use rtdrive_control::{PlantInput, RobotParams};
use rtdrive_dynamixel::emulator::{Emulator, EmulatorConfig, Faults};
use rtdrive_dynamixel::plant_api::backend::{BackendError, Period, PlantBackend, StartContext};
use rtdrive_dynamixel::plant_api::conformance::{run_all, Spec};
use rtdrive_dynamixel::table;
use rtdrive_dynamixel::{DynamixelBackend, DynamixelConfig, Law};

/// A small robot on two XM430s.
const ROBOT: RobotParams = RobotParams {
    wheel_radius: 0.033,
    axle_length: 0.16,
    mass: 1.5,
    inertia: 0.01,
};

/// The tests of this file run one at a time: each drives an emulator thread in wall-clock time,
/// and on a 2-vCPU machine parallel runs turn into scheduling jitter in the comparisons.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn emulator(faults: Faults) -> Emulator {
    let mut c = EmulatorConfig::new(ROBOT);
    c.faults = faults;
    // Start the left encoder just below the 32-bit wrap.
    c.position_offset_ticks = [0, i32::MAX as i64 - 2000];
    Emulator::spawn(c).expect("emulator")
}

fn config(emu: &Emulator) -> DynamixelConfig {
    let mut c = DynamixelConfig::new(emu.path(), ROBOT.wheel_radius, ROBOT.axle_length);
    c.reply_timeout_us = 20_000; // generous: the VM is noisy
    c
}

fn report(name: &str, outcomes: &[rtdrive_dynamixel::plant_api::conformance::Outcome]) {
    for o in outcomes {
        println!("{name}: {} {:?}", o.check, o.result);
    }
    let failed: Vec<_> = outcomes.iter().filter(|o| o.result.is_err()).collect();
    assert!(failed.is_empty(), "{name}: {failed:#?}");
}

#[test]
fn conformance_current_mode_with_torques() {
    let _serial = serial();
    let emu = emulator(Faults::default());
    let spec = Spec {
        period: Period::from_rate(500.0),
        periods: 100,
        // Small torques (0.8 m/s²): two runs of the same input differ by the VM's scheduling
        // jitter times the acceleration, which must stay inside rest_tolerance.
        forward: PlantInput::WheelTorques {
            right: 0.02,
            left: 0.02,
        },
        turn: PlantInput::WheelTorques {
            right: 0.03,
            left: -0.01,
        },
        rest_tolerance: 0.01,
        wheel_tolerance: 1e-9,
    };
    let outcomes = run_all(
        || {
            emu.reset();
            DynamixelBackend::new(config(&emu), Law::Torque)
        },
        &spec,
    );
    report("current", &outcomes);
    assert_eq!(emu.register(0, table::TORQUE_ENABLE), 0);
    assert_eq!(emu.register(1, table::TORQUE_ENABLE), 0);
}

#[test]
fn conformance_velocity_mode_with_wheel_speeds() {
    let _serial = serial();
    let emu = emulator(Faults::default());
    let spec = Spec {
        period: Period::from_rate(500.0),
        periods: 100,
        forward: PlantInput::WheelSpeeds {
            right: 3.0,
            left: 3.0,
        },
        turn: PlantInput::WheelSpeeds {
            right: 3.0,
            left: 1.0,
        },
        rest_tolerance: 0.01,
        wheel_tolerance: 1e-9,
    };
    let outcomes = run_all(
        || {
            emu.reset();
            DynamixelBackend::new(config(&emu), Law::Speed)
        },
        &spec,
    );
    report("velocity", &outcomes);
}

fn ctx() -> StartContext {
    StartContext {
        period: Period::from_rate(500.0),
        realtime: false,
    }
}

fn drive(b: &mut DynamixelBackend, n: usize) -> (usize, usize, Option<BackendError>) {
    let (mut valid, mut invalid) = (0, 0);
    for _ in 0..n {
        if let Err(e) = b.advance(Period::from_rate(500.0)) {
            return (valid, invalid, Some(e));
        }
        let s = b.sample().unwrap();
        if s.validity.pose && s.validity.velocity && s.validity.wheels {
            valid += 1;
        } else {
            assert!(!s.validity.pose && !s.validity.velocity && !s.validity.wheels);
            invalid += 1;
        }
    }
    (valid, invalid, None)
}

fn forward() -> PlantInput {
    PlantInput::WheelSpeeds {
        right: 2.0,
        left: 2.0,
    }
}

#[test]
fn dropped_and_corrupted_and_stalled_replies_give_invalid_samples() {
    let _serial = serial();
    for (name, faults) in [
        (
            "drop",
            Faults {
                drop_every: Some(10),
                ..Faults::default()
            },
        ),
        (
            "crc",
            Faults {
                corrupt_crc_every: Some(10),
                ..Faults::default()
            },
        ),
        (
            "stall",
            Faults {
                stall_every: Some(10),
                stall_ms: 30,
                ..Faults::default()
            },
        ),
    ] {
        let emu = emulator(Faults::default());
        let mut b = DynamixelBackend::new(config(&emu), Law::Speed);
        b.start(&ctx()).unwrap();
        emu.set_faults(faults);
        b.apply(&forward()).unwrap();
        let (valid, invalid, err) = drive(&mut b, 100);
        assert_eq!(err, None, "{name}");
        assert!(invalid >= 5, "{name}: only {invalid} invalid samples");
        assert!(valid >= 70, "{name}: only {valid} valid samples");
        assert_eq!(b.bus_stats().missed as usize, invalid, "{name}");
        b.shutdown();
        assert_eq!(emu.register(0, table::TORQUE_ENABLE), 0, "{name}");
        assert_eq!(emu.register(1, table::TORQUE_ENABLE), 0, "{name}");
        let st = emu.stats();
        println!("{name}: valid {valid}, invalid {invalid}, emulator {st:?}");
    }
}

#[test]
fn overload_is_a_named_fault_and_torque_ends_disabled() {
    let _serial = serial();
    let emu = emulator(Faults::default());
    let mut b = DynamixelBackend::new(config(&emu), Law::Torque);
    b.start(&ctx()).unwrap();
    emu.set_faults(Faults {
        overload_at_s: Some(0.1),
        overload_servo: 1,
        ..Faults::default()
    });
    b.apply(&PlantInput::WheelTorques {
        right: 0.05,
        left: 0.05,
    })
    .unwrap();
    let (_, _, err) = drive(&mut b, 500);
    let e = err.expect("a fault");
    assert_eq!(
        e,
        BackendError::Fault {
            axis: "left wheel: overload",
            code: table::hw_error::OVERLOAD as u32
        }
    );
    assert!(e.to_string().contains("left wheel: overload"), "{e}");
    b.safe_stop();
    b.shutdown();
    assert_eq!(emu.register(0, table::TORQUE_ENABLE), 0);
    assert_eq!(emu.register(1, table::TORQUE_ENABLE), 0);
}

#[test]
fn vanished_bus_is_a_communication_error_and_the_watchdog_stops_the_wheels() {
    let _serial = serial();
    let emu = emulator(Faults::default());
    let mut b = DynamixelBackend::new(config(&emu), Law::Speed);
    b.start(&ctx()).unwrap();
    b.apply(&forward()).unwrap();
    let (valid, _, err) = drive(&mut b, 50);
    assert_eq!((valid, err), (50, None));
    emu.set_faults(Faults {
        vanish_at_s: Some(0.0),
        ..Faults::default()
    });
    let (_, _, err) = drive(&mut b, 200);
    assert!(
        matches!(err, Some(BackendError::Communication { .. })),
        "{err:?}"
    );
    b.shutdown();
    // No bus: torque cannot be disabled, but the servos' watchdog (100 ms) stops them.
    std::thread::sleep(std::time::Duration::from_millis(400));
    assert_eq!(
        emu.register(0, table::BUS_WATCHDOG),
        table::WATCHDOG_TRIPPED as u32
    );
    let w = emu.wheel_speeds();
    assert!(w[0].abs() < 1e-6 && w[1].abs() < 1e-6, "{w:?}");
}

#[test]
fn start_refuses_nothing_valid_and_reports_the_servos() {
    let _serial = serial();
    let emu = emulator(Faults::default());
    let mut b = DynamixelBackend::new(config(&emu), Law::Torque);
    let s = b.start(&ctx()).unwrap();
    assert_eq!(s.t_s, 0.0);
    let r = b.start_report();
    assert_eq!(r.model, [table::model::XM430_W350; 2]);
    assert_eq!(r.firmware, [48, 48]);
    assert!(
        r.notes
            .iter()
            .any(|n| n.contains("Return Delay Time 500 us -> 0")),
        "{r:?}"
    );
    assert!(
        r.notes.iter().any(|n| n.contains("Operating Mode 3 -> 0")),
        "{r:?}"
    );
    assert_eq!(emu.register(0, table::OPERATING_MODE), 0);
    assert_eq!(emu.register(0, table::BUS_WATCHDOG), 5);
    assert_eq!(emu.register(1, table::TORQUE_ENABLE), 1);
    // A torque-mode bridge refuses wheel speeds.
    assert!(matches!(
        b.apply(&forward()),
        Err(BackendError::InputMismatch { .. })
    ));
    drop(b);
    assert_eq!(emu.register(1, table::TORQUE_ENABLE), 0);
}

#[test]
fn missing_servo_fails_start() {
    let _serial = serial();
    let emu = emulator(Faults::default());
    let mut c = config(&emu);
    c.left_id = 9;
    c.reply_timeout_us = 2_000;
    let mut b = DynamixelBackend::new(c, Law::Speed);
    assert_eq!(
        b.start(&ctx()),
        Err(BackendError::Communication {
            device: "left servo"
        })
    );
}

#[test]
fn a_catch_up_after_a_stall_is_one_bus_transaction_and_each_period_one_round_trip() {
    let _serial = serial();
    let emu = emulator(Faults::default());
    let mut b = DynamixelBackend::new(config(&emu), Law::Speed);
    let period = Period::from_rate(500.0);
    b.start(&StartContext {
        period,
        realtime: true,
    })
    .unwrap();
    b.apply(&forward()).unwrap();
    let before = b.bus_stats().transactions;
    b.advance(period).unwrap();
    let rtt = b.sample().unwrap().bus_round_trip_ns;
    assert!(rtt.is_some_and(|ns| ns > 0), "{rtt:?}");
    assert_eq!(b.bus_stats().transactions, before + 1);
    // A stall of five periods: four counted late, the last one measured, on the bus once.
    for _ in 0..4 {
        b.advance_late(period).unwrap();
        assert_eq!(b.sample().unwrap().bus_round_trip_ns, None);
    }
    b.advance(period).unwrap();
    let s = b.sample().unwrap();
    assert!(s.bus_round_trip_ns.is_some());
    assert!((s.t_s - 6.0 * period.s).abs() < 1e-12, "t = {}", s.t_s);
    assert_eq!(b.bus_stats().transactions, before + 2);
    b.shutdown();
}
