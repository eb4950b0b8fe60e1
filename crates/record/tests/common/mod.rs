//! Shared helpers of the recording tests: sample records and temporary directories.
#![allow(dead_code)]

use std::path::PathBuf;

use rtdrive_ipc::{ControllerStatus, PlantStatus, Setpoint, StateSample, WheelTorqueCommand};
use rtdrive_record::schema::{planar_pose, timestamp};
use rtdrive_record::*;

/// A quiet NaN with a payload (a NaN that is not the canonical one).
pub const NAN_PAYLOAD: f64 = f64::from_bits(0x7ff8_0000_dead_beef);
/// A negative signalling-pattern NaN.
pub const NEG_NAN: f64 = f64::from_bits(0xfff0_0000_0000_0001);
/// The smallest positive subnormal.
pub const SUBNORMAL: f64 = f64::from_bits(1);

/// A fresh, empty directory for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rtdrive-record-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A state sample whose floats are the awkward values (NaN payloads, ±Inf, −0.0, subnormal).
pub fn special_state(seq: u64, t: u64) -> StateSample {
    StateSample {
        seq,
        t_pub_ns: t,
        sim_time_s: -0.0,
        x: NAN_PAYLOAD,
        y: f64::INFINITY,
        theta: f64::NEG_INFINITY,
        v: NEG_NAN,
        omega: SUBNORMAL,
        wheel_speed_r: f64::MAX,
        wheel_speed_l: -1.0e-300,
        flags: StateSample::VALID_POSE | StateSample::SIMULATED,
        incarnation: 1,
    }
}

/// One record of every topic at time `t`, using the awkward float values throughout.
pub fn one_of_each(t: u64) -> Vec<Record> {
    let state = StateReceived::new(&special_state(7, t), t + 11);
    let cmd = WheelTorqueCommand {
        seq: 8,
        answers_seq: 7,
        t_release_ns: t + 1,
        t_publish_ns: t + 12,
        u: [-0.0, NAN_PAYLOAD],
        kind: 2,
        mode: 3,
        flags: WheelTorqueCommand::SATURATED,
        incarnation: 1,
        origin: 0,
    };
    let setpoint = Setpoint {
        seq: 9,
        goal: [1.5, -0.0, f64::INFINITY],
        reference: [NEG_NAN, 2.0, 3.0, -4.0, SUBNORMAL],
        kind: 2,
        law: 4,
        variant: 1,
        t_sent_ns: t + 11,
        velocity: [-0.0, 0.25],
        pose: [1.0, SUBNORMAL, -3.0],
        flags: Setpoint::HAS_POSE,
        sender_pid: 4242,
        reserved: 0,
    };
    let cs = ControllerStatus {
        seq: 3,
        t_ns: t + 13,
        cycles: 1000,
        misses: 2,
        sim_time_s: 1.0,
        error_norm: -0.0,
        estimates: [0.05, f64::NAN, NAN_PAYLOAD, f64::NEG_INFINITY],
        rate_hz: 999.5,
        wake_max_ns: u64::MAX,
        pid: 4242,
        ..Default::default()
    };
    let ps = PlantStatus {
        seq: 4,
        t_ns: t + 14,
        ticks: 1001,
        watchdog_trips: 1,
        sim_time_s: f64::NEG_INFINITY,
        e2e_p99_ns: 55_000,
        clock: 1,
        ..Default::default()
    };
    vec![
        Record::Pose(state.pose_in_frame()),
        Record::Transform(state.frame_transform()),
        Record::State(state),
        Record::Command(CommandSent::new(
            &cmd,
            CycleTiming {
                wake_lateness_ns: -1234,
                compute_ns: 5678,
                state_age_ns: 9012,
                cycle_end_ns: 34_567,
            },
        )),
        Record::Setpoint(SetpointRecord::new(&setpoint, t + 15)),
        Record::ControllerStatus((&cs).into()),
        Record::PlantStatus((&ps).into()),
        Record::Estimates(Estimates {
            t_ns: t + 16,
            sim_time_s: 1.0,
            wheel_radius: Some(-0.0),
            axle_length: None,
            mass: Some(NAN_PAYLOAD),
            inertia: Some(f64::INFINITY),
            cycle: 7,
        }),
        Record::ModeSwitch(ModeSwitch {
            t_ns: t + 17,
            sim_time_s: 2.0,
            from_mode: 2,
            to_mode: 3,
            from_name: "Track".into(),
            to_name: "SafeStop".into(),
            cause: "stale".into(),
            seq: 7,
        }),
        Record::Operating(OperatingTransition {
            t_ns: t + 17,
            sim_time_s: -0.0,
            from_state: 1,
            to_state: 3,
            from_name: "active".into(),
            to_name: "fault".into(),
            reason: "fault".into(),
            cause: "bus_watchdog_tripped".into(),
            cycle: 7,
        }),
        Record::ControllerEvent(
            Event::new(EventKind::InvalidState, t + 18, NEG_NAN)
                .with_seq(7)
                .with_reason("x is NaN")
                .with_value(-0.0),
        ),
        Record::PlantEvent(Event::new(EventKind::WatchdogTripped, t + 19, 2.5).with_seq(12)),
        Record::PlantTick(PlantTick {
            tick: 12,
            t_ns: t + 20,
            sim_time_s: 0.012,
            u0: -0.0,
            u1: f64::NEG_INFINITY,
            kind: 2,
            command_seq: 0,
            fresh: false,
            held: true,
            watchdog_zeroed: true,
            missing_periods: 5,
            received_ns: t + 17,
            end_to_end_ns: 41_000,
            wake_lateness_ns: Some(u64::MAX),
            bus_rtt_ns: None,
            faulted: true,
        }),
        Record::Reference(PosesInFrame {
            timestamp: Some(timestamp(t + 21)),
            frame_id: "world".into(),
            poses: vec![
                planar_pose(0.0, 0.0, 0.0),
                planar_pose(1.0, -0.0, NAN_PAYLOAD),
            ],
        }),
    ]
}

/// A realistic cycle of the controller at time `t`: state, command, estimates.
pub fn cycle(k: u64, t: u64) -> [Record; 3] {
    let phase = k as f64 * 1e-3;
    let sample = StateSample {
        seq: k,
        t_pub_ns: t,
        sim_time_s: phase,
        x: phase.cos(),
        y: phase.sin(),
        theta: phase + std::f64::consts::FRAC_PI_2,
        v: 1.0 + 0.01 * (3.0 * phase).sin(),
        omega: 1.0,
        wheel_speed_r: 21.0 + 0.1 * phase.sin(),
        wheel_speed_l: 19.0 - 0.1 * phase.sin(),
        flags: 0b1111,
        incarnation: 1,
    };
    let cmd = WheelTorqueCommand {
        seq: k,
        answers_seq: k,
        t_release_ns: t + 250_000,
        t_publish_ns: t + 262_000,
        u: [0.3 * phase.cos(), 0.2 * phase.sin()],
        kind: 2,
        mode: 2,
        flags: 0,
        incarnation: 1,
        origin: 0,
    };
    [
        Record::State(StateReceived::new(&sample, t + 251_000)),
        Record::Command(CommandSent::new(
            &cmd,
            CycleTiming {
                wake_lateness_ns: 3_000 + (k % 17) as i64 * 100,
                compute_ns: 8_000 + (k % 13) * 50,
                state_age_ns: 251_000 + (k % 7) * 10,
                cycle_end_ns: 260_000 + (k % 11) * 30,
            },
        )),
        Record::Estimates(Estimates {
            t_ns: t + 262_500,
            sim_time_s: phase,
            wheel_radius: Some(0.05 + 1e-4 * (-phase).exp()),
            axle_length: Some(0.3 - 1e-3 * (-phase).exp()),
            mass: Some(10.0 + 0.5 * (-phase).exp()),
            inertia: Some(0.5 + 0.05 * (-phase).exp()),
            cycle: k,
        }),
    ]
}

/// Byte-exact comparison of records: protobuf writes doubles as their raw bits, so equal
/// encodings mean every float is bit-identical (NaN payloads and signs included).
pub fn assert_same(a: &Record, b: &Record) {
    assert_eq!(a.topic(), b.topic());
    assert_eq!(a.encode(), b.encode(), "{:?} vs {:?}", a, b);
}

/// The plant's tick `j` at time `t`: the fresh command answering tick `j − 1` applied.
pub fn plant_tick(j: u64, t: u64) -> Record {
    Record::PlantTick(PlantTick {
        tick: j,
        t_ns: t,
        sim_time_s: j as f64 * 1e-3,
        u0: 0.1,
        u1: -0.1,
        kind: 2,
        command_seq: j.saturating_sub(1),
        fresh: true,
        ..Default::default()
    })
}
