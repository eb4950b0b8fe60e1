//! The bus belongs to the plant: a second opener of the serial port is refused before it has
//! touched anything (`flock`, whoever it runs as), other users' opens are refused by the kernel
//! (`TIOCEXCL`), and what reaches the servos behind the bridge anyway (root, or a descriptor
//! opened before the plant's) is noticed within a bounded number of periods and faults.
//!
//! Everything runs against the wire-level emulator on a pty. The tests that act as another
//! process on the pty (root's second descriptor, user `nobody`) need root and say so when they
//! are skipped.

use rtdrive_control::{PlantInput, RobotParams};
use rtdrive_dynamixel::backend::CHECK_EVERY_PERIODS;
use rtdrive_dynamixel::emulator::{Emulator, EmulatorConfig};
use rtdrive_dynamixel::plant_api::backend::{BackendError, Period, PlantBackend, StartContext};
use rtdrive_dynamixel::serial::{OpenError, SerialPort};
use rtdrive_dynamixel::{protocol, table};
use rtdrive_dynamixel::{DynamixelBackend, DynamixelConfig, Law};
use rtdrive_ipc::FaultCause;
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::process::Command;
use std::time::{Duration, Instant};

const ROBOT: RobotParams = RobotParams {
    wheel_radius: 0.033,
    axle_length: 0.16,
    mass: 1.5,
    inertia: 0.01,
};

/// One emulator-driven test at a time (wall-clock emulator on a 2-vCPU machine).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

fn config(emu: &Emulator) -> DynamixelConfig {
    let mut c = DynamixelConfig::new(emu.path(), ROBOT.wheel_radius, ROBOT.axle_length);
    c.reply_timeout_us = 20_000; // generous: the VM is noisy
    c
}

fn ctx() -> StartContext {
    StartContext {
        period: Period::from_rate(500.0),
        realtime: false,
        torque_off: false,
    }
}

fn forward() -> PlantInput {
    PlantInput::WheelSpeeds {
        right: 2.0,
        left: 2.0,
    }
}

/// One period as the plant loop runs it with a controller: the command's goal, then the tick.
fn period(b: &mut DynamixelBackend) -> Result<(), BackendError> {
    b.apply(&forward())?;
    b.advance(Period::from_rate(500.0))
}

/// `sh -c CMD` as user `nobody` (uid and gid 65534; the standard library drops root's
/// supplementary groups when it changes the uid).
fn as_nobody(cmd: &str) -> std::process::Output {
    Command::new("sh")
        .args(["-c", cmd])
        .uid(65534)
        .gid(65534)
        .output()
        .unwrap()
}

#[test]
fn a_second_plant_on_the_port_is_refused_naming_the_holder_and_the_first_drives_on_with_torque() {
    let _serial = serial();
    let emu = Emulator::spawn(EmulatorConfig::new(ROBOT)).unwrap();
    let mut first = DynamixelBackend::new(config(&emu), Law::Speed);
    first.start(&ctx()).unwrap();
    for _ in 0..20 {
        period(&mut first).unwrap();
    }
    let before = emu.stats().instructions;

    // Another plant's open, at another baud rate: refused before it changed the line or wrote.
    let refused = SerialPort::open(emu.path(), 57_600).unwrap_err();
    let msg = refused.to_string();
    println!("second opener: {msg}");
    assert!(matches!(refused, OpenError::Busy { .. }), "{refused:?}");
    assert!(msg.contains(emu.path()), "{msg}");
    // The holder is this very process (the first bridge's descriptor).
    assert!(
        msg.contains(&format!("pid {}", std::process::id())),
        "the holder is named: {msg}"
    );
    assert!(msg.contains("one plant per bus"), "{msg}");
    // A whole second bridge: its start fails on the port and leaves the servos alone.
    let mut second = DynamixelBackend::new(config(&emu), Law::Speed);
    let e = second.start(&ctx()).unwrap_err();
    assert_eq!(
        e,
        BackendError::Communication {
            device: "serial port"
        }
    );
    drop(second);
    assert_eq!(
        emu.stats().instructions,
        before,
        "the refused opener sent nothing to the servos"
    );

    // The first one drives on: its line settings and its servos' torque are untouched.
    for _ in 0..50 {
        period(&mut first).unwrap();
    }
    let s = first.sample().unwrap();
    assert!(s.validity.velocity && s.state.v > 0.01, "{s:?}");
    for servo in 0..2 {
        assert_eq!(
            emu.register(servo, table::TORQUE_ENABLE),
            1,
            "servo {servo}"
        );
    }
    first.shutdown();
    drop(first);
    // Closed, the port is free for the next plant.
    SerialPort::open(emu.path(), 1_000_000).expect("the port is free once the first is gone");
}

#[test]
fn another_user_cannot_open_the_port_while_the_plant_holds_it_and_can_once_it_is_closed() {
    if !is_root() {
        eprintln!("skipped: opening the port as another user needs root");
        return;
    }
    let _serial = serial();
    let emu = Emulator::spawn(EmulatorConfig::new(ROBOT)).unwrap();
    let path = emu.path().to_string();
    // As an adapter's node would be to a member of its group: open to that user.
    std::fs::set_permissions(&path, std::os::unix::fs::PermissionsExt::from_mode(0o666)).unwrap();
    let open_rw = format!("exec 3<>{path} && echo opened");
    let control = as_nobody(&open_rw);
    assert!(
        control.status.success(),
        "without the plant nobody may open it (else the test proves nothing): {}",
        String::from_utf8_lossy(&control.stderr)
    );

    let port = SerialPort::open(&path, 1_000_000).unwrap();
    assert!(port.is_exclusive(), "TIOCEXCL is set");
    let refused = as_nobody(&open_rw);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    println!(
        "nobody while the plant holds {path}: exit {:?}, {stderr}",
        refused.status.code()
    );
    assert!(!refused.status.success(), "nobody opened the held port");
    assert!(
        stderr.contains("busy"),
        "refused by TIOCEXCL (EBUSY), not by permissions: {stderr}"
    );
    // Root is not held off by TIOCEXCL, but a second plant is by the lock.
    assert!(matches!(
        SerialPort::open(&path, 1_000_000),
        Err(OpenError::Busy { .. })
    ));

    drop(port);
    let after = as_nobody(&open_rw);
    assert!(
        after.status.success(),
        "closing the port clears TIOCEXCL although the pty stays open: {}",
        String::from_utf8_lossy(&after.stderr)
    );
}

/// A packet written onto the emulator's bus through a descriptor of the pty of its own, as
/// root or a process that opened the port before the plant would (`TIOCEXCL` stops neither).
fn behind_the_bridge(emu: &Emulator, packet: &[u8]) {
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(emu.path())
        .unwrap();
    f.write_all(packet).unwrap();
}

fn write_packet(id: u8, f: table::Field, v: u32) -> Vec<u8> {
    let mut buf = [0u8; 64];
    let n = protocol::write(&mut buf, id, f.addr, &v.to_le_bytes()[..f.len as usize]).unwrap();
    buf[..n].to_vec()
}

/// Waits (≤ 1 s) until `changed` holds of the emulator: the hostile write reached the servo.
fn until(emu: &Emulator, changed: impl Fn(&Emulator) -> bool) {
    let t0 = Instant::now();
    while !changed(emu) {
        assert!(
            t0.elapsed() < Duration::from_secs(1),
            "the write never arrived"
        );
        std::thread::sleep(Duration::from_micros(200));
    }
}

#[test]
fn torque_switched_off_or_a_table_changed_behind_the_bridge_faults_within_a_bounded_number_of_periods(
) {
    if !is_root() {
        eprintln!("skipped: a second descriptor of the held port needs root");
        return;
    }
    let _serial = serial();
    let ids = [1u8, 2u8];
    type Tamper = fn(&Emulator, [u8; 2]);
    let cases: [(&str, Tamper, FaultCause, u64); 4] = [
        (
            "torque off (left)",
            |emu, ids| {
                behind_the_bridge(emu, &write_packet(ids[1], table::TORQUE_ENABLE, 0));
                until(emu, |e| e.register(1, table::TORQUE_ENABLE) == 0);
            },
            FaultCause::ServoTableChanged,
            // Torque Enable is every other check; checks every CHECK_EVERY_PERIODS with commands.
            2 * CHECK_EVERY_PERIODS + 1,
        ),
        (
            "bus watchdog disarmed (right)",
            |emu, ids| {
                behind_the_bridge(emu, &write_packet(ids[0], table::BUS_WATCHDOG, 0));
                until(emu, |e| e.register(0, table::BUS_WATCHDOG) == 0);
            },
            FaultCause::ServoTableChanged,
            4 * CHECK_EVERY_PERIODS + 1,
        ),
        (
            "operating mode changed (right: torque off, position mode, torque on)",
            |emu, ids| {
                behind_the_bridge(emu, &write_packet(ids[0], table::TORQUE_ENABLE, 0));
                until(emu, |e| e.register(0, table::TORQUE_ENABLE) == 0);
                behind_the_bridge(
                    emu,
                    &write_packet(ids[0], table::OPERATING_MODE, table::mode::POSITION as u32),
                );
                behind_the_bridge(emu, &write_packet(ids[0], table::TORQUE_ENABLE, 1));
                until(emu, |e| {
                    e.register(0, table::OPERATING_MODE) == table::mode::POSITION as u32
                        && e.register(0, table::TORQUE_ENABLE) == 1
                });
            },
            FaultCause::ServoTableChanged,
            4 * CHECK_EVERY_PERIODS + 1,
        ),
        (
            "rebooted (left: its RAM back to defaults)",
            |emu, ids| {
                let mut buf = [0u8; 32];
                let n = protocol::reboot(&mut buf, ids[1]).unwrap();
                behind_the_bridge(emu, &buf[..n]);
                until(emu, |e| e.register(1, table::BUS_WATCHDOG) == 0);
            },
            FaultCause::ServoTableChanged,
            // It does not answer while it boots (the periods' readings miss): counted from
            // when it answers again.
            2 * CHECK_EVERY_PERIODS + 1,
        ),
    ];
    for (name, tamper, cause, bound) in cases {
        let emu = Emulator::spawn(EmulatorConfig::new(ROBOT)).unwrap();
        let mut c = config(&emu);
        // The reboot's 100 ms without an answer must not count as a lost bus here.
        c.max_missed_periods = 1000;
        let mut b = DynamixelBackend::new(c, Law::Speed);
        b.start(&ctx()).unwrap();
        for _ in 0..40 {
            period(&mut b).unwrap();
        }
        let checks_before = b.bus_stats().checks;
        assert!(
            checks_before >= 8,
            "{name}: {checks_before} checks in 40 periods"
        );
        tamper(&emu, ids);
        // Periods until the fault, counted from the first one the servos answer again.
        let mut answered = 0u64;
        let fault = loop {
            match period(&mut b) {
                Ok(()) => {
                    answered += u64::from(b.sample().unwrap().validity.velocity);
                    assert!(
                        answered <= 10 * bound,
                        "{name}: no fault after {answered} periods"
                    );
                }
                Err(e) => break e,
            }
        };
        println!("{name}: {fault} after {answered} answered periods (bound {bound})");
        match fault {
            BackendError::Fault { cause: c, .. } => assert_eq!(c, cause, "{name}: {fault}"),
            other => panic!("{name}: {other}"),
        }
        assert!(answered <= bound, "{name}: {answered} periods > {bound}");
        // As the plant does on a fault: torque off on both (stop category 0).
        b.disable();
        for servo in 0..2 {
            assert_eq!(emu.register(servo, table::TORQUE_ENABLE), 0, "{name}");
        }
        b.shutdown();
    }
}

/// The bus time the checks cost, measured against the emulator at 1 and 4 Mbps with commands
/// every period, as the plant runs: how many, their round trip, and their share of the bus
/// time beside the periods' transactions. Printed; asserted on counts only.
#[test]
fn the_table_checks_cost_one_short_transaction_every_check_period() {
    let _serial = serial();
    for baud in [1_000_000u32, 4_000_000] {
        let mut ec = EmulatorConfig::new(ROBOT);
        ec.baud = baud;
        let emu = Emulator::spawn(ec).unwrap();
        let mut c = config(&emu);
        c.baud = baud;
        let check_bytes = DynamixelBackend::check_bytes(&c);
        let period_bytes = c.period_bytes(Law::Speed);
        let mut b = DynamixelBackend::new(c, Law::Speed);
        b.start(&ctx()).unwrap();
        let n = 1000u64;
        for _ in 0..n {
            period(&mut b).unwrap();
        }
        let st = b.bus_stats();
        b.shutdown();
        let answered = st.checks - st.checks_missed;
        let check_mean_us = st.check_sum_round_trip_ns as f64 / answered.max(1) as f64 / 1e3;
        let period_mean_us =
            st.sum_round_trip_ns as f64 / (st.transactions - st.missed).max(1) as f64 / 1e3;
        let wire = |bytes: usize| rtdrive_dynamixel::serial::wire_time_ns(bytes, baud) as f64 / 1e3;
        println!(
            "{baud} baud, {n} periods: {} checks ({} unanswered), {check_bytes} bytes each \
             ({:.0} µs on the wire), round trip mean {check_mean_us:.0} µs, max {:.0} µs; a \
             period's bytes {period_bytes} (both goal writes and the read, {:.0} µs on the wire), \
             its transaction's round trip mean {period_mean_us:.0} µs: the checks add {:.1} % to the bus time",
            st.checks,
            st.checks_missed,
            wire(check_bytes),
            st.check_max_round_trip_ns as f64 / 1e3,
            wire(period_bytes),
            100.0 * st.check_sum_round_trip_ns as f64 / st.sum_round_trip_ns.max(1) as f64,
        );
        // One check per CHECK_EVERY_PERIODS periods (the start's periods and the last
        // period's rounding aside).
        let want = n / CHECK_EVERY_PERIODS;
        assert!(
            st.checks + 2 >= want && st.checks <= want + 2,
            "{} checks in {n} periods, want {want}",
            st.checks
        );
        assert!(
            answered >= want * 9 / 10,
            "{answered} of {} answered",
            st.checks
        );
    }
}
