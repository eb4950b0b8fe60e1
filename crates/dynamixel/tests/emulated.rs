//! The bridge against the wire-level emulator over a pty: the backend conformance suite, and the
//! documented outcome of every injected fault.

use rtdrive_control::{PlantInput, PlantState, RobotParams};
use rtdrive_dynamixel::emulator::{Emulator, EmulatorConfig, Faults, PoseFeed};
use rtdrive_dynamixel::odometry::{AnchorCell, OdometryAnchor, Resumed};
use rtdrive_dynamixel::plant_api::backend::{BackendError, Period, PlantBackend, StartContext};
use rtdrive_dynamixel::plant_api::conformance::{run_all, Spec};
use rtdrive_dynamixel::plant_api::stop::StopConfig;
use rtdrive_dynamixel::table;
use rtdrive_dynamixel::{DynamixelBackend, DynamixelConfig, Law};
use rtdrive_ipc::FaultCause;
use rtdrive_testkit::host::retry_if_disturbed;
use std::sync::Arc;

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
    retry_if_disturbed("conformance_current_mode_with_torques", || {
        let emu = emulator(Faults::default());
        let spec = Spec {
            period: Period::from_rate(500.0),
            periods: 100,
            // Small torques (1.1 m/s² net of the 0.012 N·m Coulomb friction): two runs of the
            // same input differ by the VM's scheduling jitter times the acceleration, which must
            // stay inside rest_tolerance.
            forward: PlantInput::WheelTorques {
                right: 0.04,
                left: 0.04,
            },
            turn: PlantInput::WheelTorques {
                right: 0.05,
                left: -0.01,
            },
            rest_tolerance: 0.01,
            wheel_tolerance: 1e-9,
            stop: StopConfig::for_robot(
                &ROBOT,
                PlantInput::WheelTorques {
                    right: 0.0,
                    left: 0.0,
                },
                0.05,
            ),
            hold_tolerance_m: 0.005,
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
    });
}

#[test]
fn conformance_velocity_mode_with_wheel_speeds() {
    let _serial = serial();
    retry_if_disturbed("conformance_velocity_mode_with_wheel_speeds", || {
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
            stop: StopConfig::for_robot(
                &ROBOT,
                PlantInput::WheelSpeeds {
                    right: 0.0,
                    left: 0.0,
                },
                0.05,
            ),
            hold_tolerance_m: 0.005,
        };
        let outcomes = run_all(
            || {
                emu.reset();
                DynamixelBackend::new(config(&emu), Law::Speed)
            },
            &spec,
        );
        report("velocity", &outcomes);
    });
}

fn ctx() -> StartContext {
    StartContext {
        period: Period::from_rate(500.0),
        realtime: false,
        torque_off: false,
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

/// A velocity-mode bridge on `emu`, started and driving forward.
fn started_forward(emu: &Emulator) -> DynamixelBackend {
    let mut b = DynamixelBackend::new(config(emu), Law::Speed);
    b.start(&ctx()).unwrap();
    b.apply(&forward()).unwrap();
    b
}

/// `shutdown`, and both servos' torque off in the emulator's tables.
fn stop_with_torque_off(mut b: DynamixelBackend, emu: &Emulator) {
    b.shutdown();
    assert_eq!(emu.register(0, table::TORQUE_ENABLE), 0);
    assert_eq!(emu.register(1, table::TORQUE_ENABLE), 0);
}

/// `n` periods of at least 2 ms each (the wall-clock emulator moves between them).
fn paced(b: &mut DynamixelBackend, n: usize) -> Result<(), BackendError> {
    for _ in 0..n {
        std::thread::sleep(std::time::Duration::from_millis(2));
        b.advance(Period::from_rate(500.0))?;
    }
    Ok(())
}

#[test]
fn dropped_and_corrupted_and_stalled_replies_give_invalid_samples() {
    let _serial = serial();
    retry_if_disturbed(
        "dropped_and_corrupted_and_stalled_replies_give_invalid_samples",
        || {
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
        },
    );
}

#[test]
fn overload_is_a_named_fault_and_torque_ends_disabled() {
    let _serial = serial();
    retry_if_disturbed("overload_is_a_named_fault_and_torque_ends_disabled", || {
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
                code: table::hw_error::OVERLOAD as u32,
                cause: rtdrive_ipc::FaultCause::ServoHardwareError,
            }
        );
        assert!(e.to_string().contains("left wheel: overload"), "{e}");
        stop_with_torque_off(b, &emu);
    });
}

#[test]
fn vanished_bus_is_a_communication_error_and_the_watchdog_stops_the_wheels() {
    let _serial = serial();
    retry_if_disturbed(
        "vanished_bus_is_a_communication_error_and_the_watchdog_stops_the_wheels",
        || {
            let emu = emulator(Faults::default());
            let mut b = started_forward(&emu);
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
        },
    );
}

#[test]
fn start_refuses_nothing_valid_and_reports_the_servos() {
    let _serial = serial();
    retry_if_disturbed("start_refuses_nothing_valid_and_reports_the_servos", || {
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
    });
}

#[test]
fn missing_servo_fails_start() {
    let _serial = serial();
    retry_if_disturbed("missing_servo_fails_start", || {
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
    });
}

#[test]
fn a_catch_up_after_a_stall_is_one_bus_transaction_and_each_period_one_round_trip() {
    let _serial = serial();
    retry_if_disturbed(
        "a_catch_up_after_a_stall_is_one_bus_transaction_and_each_period_one_round_trip",
        || {
            let emu = emulator(Faults::default());
            let mut b = DynamixelBackend::new(config(&emu), Law::Speed);
            let period = Period::from_rate(500.0);
            b.start(&StartContext {
                period,
                realtime: true,
                torque_off: false,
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
        },
    );
}

/// Largest distance between the bridge's pose and the emulator's true one over `n` periods of
/// at least 2 ms, and how many of them had an external pose.
fn pose_error_over(b: &mut DynamixelBackend, emu: &Emulator, n: usize) -> (f64, usize) {
    let (mut worst, mut external) = (0.0f64, 0);
    for _ in 0..n {
        paced(b, 1).unwrap();
        let s = b.sample().unwrap();
        let t = emu.state();
        worst = worst.max((s.state.x - t.x).hypot(s.state.y - t.y));
        external += usize::from(s.pose_external);
    }
    (worst, external)
}

#[test]
fn an_external_pose_anchors_the_pose_and_odometry_carries_it_between_fixes() {
    let _serial = serial();
    retry_if_disturbed(
        "an_external_pose_anchors_the_pose_and_odometry_carries_it_between_fixes",
        || {
            let ipc = rtdrive_testkit::IsolatedIpc::new("dxl-pose");
            let emu = emulator(Faults::default());
            // The bridge believes a wheel radius 10 % too large: its odometry runs 10 % long.
            let mut c = config(&emu);
            c.wheel_radius = ROBOT.wheel_radius * 1.1;
            c.pose_max_age_ms = 50.0;
            c.pose_source = "rtdrive-dxl-emu".into();
            let mut b = DynamixelBackend::new(c.clone(), Law::Speed);
            let mut feed = PoseFeed::new(ipc.config.clone());
            feed.rate_hz = 100.0; // slower than the loop: odometry fills in between fixes
            let feed = emu.publish_pose(feed).unwrap();
            std::thread::sleep(std::time::Duration::from_millis(100));
            let input = rtdrive_dynamixel::pose::PoseInput::spawn(
                &ipc.config,
                "pose-test",
                rtdrive_dynamixel::pose::ReceiverConfig {
                    source: c.pose_source.clone(),
                    max_rate_hz: c.pose_max_rate_hz,
                },
                |line| println!("{line}"),
            )
            .unwrap();
            b.set_pose_input(input.cell.clone(), input.counters.clone());
            b.start(&ctx()).unwrap();
            b.apply(&PlantInput::WheelSpeeds {
                right: 3.0,
                left: 2.0,
            })
            .unwrap();
            // With the feed: within a few 10 ms fixes of the truth (a fix's 10 % odometry drift over
            // 10 ms at ~0.08 m/s is under 0.1 mm; the rest is the emulator moving between reads).
            let (with_feed, external) = pose_error_over(&mut b, &emu, 500);
            let published = feed.stop().unwrap();
            // Without it: after the last fix ages out, odometry alone, 10 % long.
            let (without, external_after) = pose_error_over(&mut b, &emu, 500);
            b.shutdown();
            println!(
        "{published} fixes; pose error with the feed {with_feed:.2e} m ({external}/500 external), \
         without {without:.2e} m ({external_after}/500 external)"
    );
            assert!(external >= 450, "{external} of 500 periods external");
            assert!(with_feed < 2e-3, "{with_feed} m from the truth with fixes");
            // 50 ms of the 1 s after the feed stopped may still count as external.
            assert!(
                external_after <= 30,
                "{external_after} external after the feed stopped"
            );
            assert!(without > 5e-3, "odometry alone stayed within {without} m");
            assert!(without > 4.0 * with_feed, "{without} vs {with_feed}");
        },
    );
}

#[test]
fn a_host_stall_of_the_emulator_is_not_bus_silence_to_its_watchdog() {
    let _serial = serial();
    retry_if_disturbed(
        "a_host_stall_of_the_emulator_is_not_bus_silence_to_its_watchdog",
        || {
            let emu = emulator(Faults::default());
            let mut b = started_forward(&emu);
            paced(&mut b, 50).unwrap();
            // The emulator is not scheduled for 1.5 Bus Watchdog times while the bridge keeps writing
            // (its replies time out meanwhile: the emulator is not answering either).
            std::thread::scope(|s| {
                s.spawn(|| emu.hold_for(std::time::Duration::from_millis(150)));
                std::thread::sleep(std::time::Duration::from_millis(5));
                paced(&mut b, 20).unwrap();
            });
            paced(&mut b, 50).unwrap();
            let st = emu.stats();
            println!("emulator after the hold: {st:?}");
            assert!(st.host_stalls >= 1, "{st:?}");
            assert_eq!(st.watchdog_trips, 0, "{st:?}");
            assert_ne!(
                emu.register(0, table::BUS_WATCHDOG),
                table::WATCHDOG_TRIPPED as u32
            );
            let w = emu.wheel_speeds();
            assert!(
                w[0].abs() > 1.0 && w[1].abs() > 1.0,
                "the wheels stopped: {w:?}"
            );
            b.shutdown();
        },
    );
}

#[test]
fn a_bus_that_lost_its_bytes_past_the_watchdog_is_a_named_fault_once_it_answers_again() {
    let _serial = serial();
    retry_if_disturbed(
        "a_bus_that_lost_its_bytes_past_the_watchdog_is_a_named_fault_once_it_answers_again",
        || {
            let emu = emulator(Faults::default());
            let mut b = started_forward(&emu);
            paced(&mut b, 50).unwrap();
            // The servos hear nothing for twice their 100 ms Bus Watchdog; the bridge's own loop never
            // stalls, its replies just time out (20 ms each), fewer than max_missed_periods of them.
            emu.set_faults(Faults {
                deaf_at_s: Some(0.0),
                deaf_ms: 200,
                ..Faults::default()
            });
            let err = paced(&mut b, 400).expect_err("the tripped watchdog is noticed");
            let st = emu.stats();
            println!("{err}; emulator {st:?}");
            assert!(st.watchdog_trips >= 1 && st.deaf_bytes > 0, "{st:?}");
            assert!(
                matches!(err, BackendError::Fault { code, .. } if code == table::WATCHDOG_TRIPPED as u32),
                "{err:?}"
            );
            assert!(err.to_string().contains("bus watchdog"), "{err}");
            stop_with_torque_off(b, &emu);
        },
    );
}

#[test]
fn a_held_torque_is_rounded_with_error_feedback_every_period_not_once() {
    let _serial = serial();
    retry_if_disturbed(
        "a_held_torque_is_rounded_with_error_feedback_every_period_not_once",
        || {
            let emu = emulator(Faults::default());
            let c = config(&emu);
            // 2.4 Goal Current steps on the right wheel: held, plain rounding would write 2 every period.
            let step_nm = c.current_unit_ma * 1e-3 * c.torque_constant;
            let mut b = DynamixelBackend::new(c, Law::Torque);
            b.start(&ctx()).unwrap();
            b.apply(&PlantInput::WheelTorques {
                right: 2.4 * step_nm,
                left: 0.0,
            })
            .unwrap();
            // Each period's transaction writes the goal before its read, so after `advance` returns the
            // emulator holds that period's goal.
            let mut sum = 0;
            for _ in 0..10 {
                b.advance(Period::from_rate(500.0)).unwrap();
                sum += emu.register(0, table::GOAL_CURRENT) as u16 as i16 as i64;
            }
            b.shutdown();
            assert!(
                (23..=25).contains(&sum),
                "10 periods of a held 2.4 steps wrote {sum} steps"
            );
        },
    );
}

/// A bridge on `emu` that publishes its odometry anchor into `cell`, resuming `resume`.
fn bridge_with_anchor(
    emu: &Emulator,
    cell: &Arc<AnchorCell>,
    resume: Option<OdometryAnchor>,
) -> DynamixelBackend {
    let mut c = config(emu);
    c.resume = resume;
    let mut b = DynamixelBackend::new(c, Law::Speed);
    b.set_anchor_output(cell.clone());
    b.start(&ctx()).unwrap();
    b
}

fn distance(a: &PlantState, b: &PlantState) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

#[test]
fn a_killed_and_restarted_bridge_carries_its_odometry_on_with_the_wheel_turns_since_the_saved_anchor(
) {
    let _serial = serial();
    retry_if_disturbed("a_killed_and_restarted_bridge_carries_its_odometry_on_with_the_wheel_turns_since_the_saved_anchor", || {
    let emu = emulator(Faults::default());
    let cell = Arc::new(AnchorCell::default());
    let mut a = bridge_with_anchor(&emu, &cell, None);
    a.apply(&PlantInput::WheelSpeeds {
        right: 3.0,
        left: 2.0,
    })
    .unwrap();
    paced(&mut a, 400).unwrap();
    // The anchor a daemon saved last; the bridge drives on 100 more periods, then dies without
    // a word (SIGKILL: the goals stay until the servos' Bus Watchdog stops the wheels).
    let saved = cell.read().expect("an anchor every period");
    paced(&mut a, 100).unwrap();
    a.abandon();
    std::thread::sleep(std::time::Duration::from_millis(300));
    let truth = emu.state();

    let mut b = bridge_with_anchor(&emu, &cell, Some(saved));
    let resumed = b.sample().unwrap().state;
    let outcome = cell.resumed();
    let notes = b.start_report().notes.clone();
    b.shutdown();
    let mut fresh = bridge_with_anchor(&emu, &cell, None);
    let from_start_pose = fresh.sample().unwrap().state;
    fresh.shutdown();
    println!(
        "truth {truth:?}\nresumed {resumed:?} ({outcome:?}, {notes:?})\nwithout the anchor \
         {from_start_pose:?}"
    );
    let Some(Resumed::Resumed { travel_m }) = outcome else {
        panic!("not resumed: {outcome:?}");
    };
    // The 100 periods and the coast after the anchor are in the travel: 0.2 s at 0.08 m/s.
    assert!(travel_m.iter().all(|d| *d > 5e-3), "{travel_m:?}");
    assert!(notes.iter().any(|n| n.contains("resumed")), "{notes:?}");
    assert!(
        distance(&resumed, &truth) < 3e-3,
        "resumed {:.2e} m from the truth",
        distance(&resumed, &truth)
    );
    assert!((resumed.theta - truth.theta).abs() < 0.02);
    assert_eq!(cell.resumed(), Some(Resumed::NoAnchor));
    assert!(
        distance(&from_start_pose, &truth) > 0.05,
        "the robot did not move"
    );
    });
}

#[test]
fn a_saved_anchor_the_wheels_cannot_have_come_from_is_refused_and_the_pose_is_unknown_until_one_is_given(
) {
    let _serial = serial();
    retry_if_disturbed("a_saved_anchor_the_wheels_cannot_have_come_from_is_refused_and_the_pose_is_unknown_until_one_is_given", || {
    let emu = emulator(Faults::default());
    let cell = Arc::new(AnchorCell::default());
    let mut a = started_forward(&emu);
    paced(&mut a, 200).unwrap();
    a.shutdown();
    let here = bridge_with_anchor(&emu, &cell, None);
    let mut anchor = cell.read().unwrap();
    drop(here);
    anchor.pose = [5.0, 5.0, 1.0];
    // Servos power-cycled: their positions are 100 turns from the saved ones.
    let mut power_cycled = anchor;
    power_cycled.positions[0] = power_cycled.positions[0].wrapping_add(409_600);
    let mut b = bridge_with_anchor(&emu, &cell, Some(power_cycled));
    let s = b.sample().unwrap();
    assert!(
        matches!(cell.resumed(), Some(Resumed::Refused { travel_m }) if travel_m[0].abs() > 20.0),
        "{:?}",
        cell.resumed()
    );
    // The pose is unknown: not a measurement, and the fault until one is given.
    assert!(!s.validity.pose && s.validity.velocity, "{:?}", s.validity);
    assert_eq!(b.fault(), Some(FaultCause::OdometryRefused));
    paced(&mut b, 2).unwrap();
    assert_eq!(b.fault(), Some(FaultCause::OdometryRefused), "it stays until a pose is given");
    // The pose given (the operator's `rtdrive reset --pose X Y THETA` publishes it; a
    // localiser's fix does the same): the fault is gone and the pose is the one given.
    let poses = Arc::new(rtdrive_dynamixel::pose::PoseCell::default());
    let pose_counts = Arc::new(rtdrive_dynamixel::pose::PoseCounters::default());
    b.set_pose_input(poses.clone(), pose_counts.clone());
    poses.publish(
        &rtdrive_ipc::PoseSample {
            seq: 1,
            t_measured_ns: rtdrive_dynamixel::serial::monotonic_ns(),
            x: 1.0,
            y: -0.5,
            theta: 0.25,
            flags: rtdrive_ipc::PoseSample::VALID,
            ..Default::default()
        },
        true,
    );
    paced(&mut b, 2).unwrap();
    let s = b.sample().unwrap();
    assert_eq!(
        b.fault(),
        None,
        "a given pose clears odometry_refused: {:?}",
        pose_counts.snapshot()
    );
    assert!(s.validity.pose, "{:?}", s.validity);
    assert!(
        (s.state.x - 1.0).abs() < 1e-3 && (s.state.y + 0.5).abs() < 1e-3,
        "{:?}",
        s.state
    );
    drop(b);
    // Another pair of servos.
    let mut other = anchor;
    other.ids = [3, 4];
    let b = bridge_with_anchor(&emu, &cell, Some(other));
    assert_eq!(cell.resumed(), Some(Resumed::OtherServos { ids: [3, 4] }));
    assert_eq!(b.fault(), Some(FaultCause::OdometryRefused));
    drop(b);
    // Within the travel bound, but the servos were power-cycled since the anchor (their Bus
    // Watchdog reads 0 again): refused too, the positions mean nothing now.
    emu.power_cycle();
    std::thread::sleep(std::time::Duration::from_millis(200));
    let b = bridge_with_anchor(&emu, &cell, Some(anchor));
    assert_eq!(cell.resumed(), Some(Resumed::PowerCycled));
    assert_eq!(b.fault(), Some(FaultCause::OdometryRefused));
    drop(b);
    // The same anchor of this power-up (the bridge just above armed the watchdog again), the
    // positions as saved now: resumed where it was saved.
    let here = bridge_with_anchor(&emu, &cell, None);
    let mut anchor = cell.read().unwrap();
    drop(here);
    anchor.pose = [5.0, 5.0, 1.0];
    let mut b = bridge_with_anchor(&emu, &cell, Some(anchor));
    let s = b.sample().unwrap().state;
    assert!(matches!(cell.resumed(), Some(Resumed::Resumed { .. })), "{:?}", cell.resumed());
    assert_eq!(b.fault(), None);
    assert!(
        (s.x - 5.0).abs() < 1e-3 && (s.y - 5.0).abs() < 1e-3,
        "{s:?}"
    );
    });
}

/// The emulated servos answer like hardware that the host's other load never delays: their bus
/// thread runs `SCHED_FIFO` below the daemons where the process may (root here, as CI runs).
#[test]
fn the_bus_thread_runs_realtime_where_the_process_may() {
    let emu = emulator(Faults::default());
    // SAFETY: geteuid(2) has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        assert!(emu.stats().bus_thread_realtime, "{:?}", emu.stats());
    } else {
        println!(
            "not root: bus thread realtime {}",
            emu.stats().bus_thread_realtime
        );
    }
}

/// An operator's reset after an overload: the bridge reboots the servo (its hardware error
/// cleared, its RAM and multi-turn position restarted), configures it again, re-anchors the
/// odometry on the rebooted positions and enables torque; the pose does not jump.
#[test]
fn enable_after_an_overload_reboots_the_servo_and_brings_torque_back_without_a_pose_jump() {
    let _serial = serial();
    retry_if_disturbed(
        "enable_after_an_overload_reboots_the_servo_and_brings_torque_back_without_a_pose_jump",
        || {
            let emu = emulator(Faults::default());
            let mut b = DynamixelBackend::new(config(&emu), Law::Torque);
            b.start(&ctx()).unwrap();
            emu.set_faults(Faults {
                overload_at_s: Some(0.05),
                overload_servo: 0,
                ..Faults::default()
            });
            let (_, _, err) = drive(&mut b, 200);
            assert!(
                matches!(
                    err,
                    Some(BackendError::Fault {
                        cause: FaultCause::ServoHardwareError,
                        ..
                    })
                ),
                "{err:?}"
            );
            let before = b.sample().unwrap().state;
            b.disable();
            assert_eq!(emu.register(0, table::TORQUE_ENABLE), 0);
            assert_ne!(emu.register(0, table::HARDWARE_ERROR_STATUS), 0);
            b.enable().expect("the reset brings the drives back");
            assert_eq!(emu.register(0, table::HARDWARE_ERROR_STATUS), 0);
            assert_eq!(
                [0, 1].map(|s| emu.register(s, table::TORQUE_ENABLE)),
                [1, 1]
            );
            assert!(emu.register(0, table::BUS_WATCHDOG) > 0, "armed again");
            assert_eq!(b.fault(), None);
            b.advance(Period::from_rate(500.0)).unwrap();
            let after = b.sample().unwrap().state;
            let jump = (after.x - before.x).hypot(after.y - before.y);
            println!("reset after an overload: pose moved {jump:.2e} m over the reboot");
            assert!(jump < 5e-3, "the odometry jumped {jump} m over the reboot");
            stop_with_torque_off(b, &emu);
        },
    );
}
