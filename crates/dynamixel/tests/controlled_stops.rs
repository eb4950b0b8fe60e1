//! Every stop path of the plant core over the bridge, against the emulated servos of
//! `config/dynamixel-tracking.toml`'s robot (1.8 kg on two XM430-W350 with their gearbox
//! friction): from near the servos' top speed the robot comes to rest within
//! `v²/(2A) + v·A/(2J) + v·T` (+10 %) by its wheels and by the emulator's truth, and is held
//! within 5 mm for 5 s — on the flat and on a 5° slope it drives down — while with zero torque
//! it rolls down that slope. Distances are written to stderr (`stops: …` lines).

use rtdrive_control::plant::Slope;
use rtdrive_control::{PlantInput, PlantState};
use rtdrive_dynamixel::emulator::{Emulator, EmulatorConfig};
use rtdrive_dynamixel::plant_api::conformance::stops::{
    run_stop_path, run_zero_torque, StopPath, StopRunSpec,
};
use rtdrive_dynamixel::{DynamixelBackend, DynamixelConfig, Law};
use rtdrive_loop::plant::CoreConfig;
use rtdrive_testkit::host::retry_if_disturbed;

macro_rules! summary {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), "stops: {}", format_args!($($arg)*));
    }};
}

/// The tests of this file run one at a time (each drives an emulator in wall-clock time).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn setup() -> rtdrive_control::Setup {
    let path = rtdrive_testkit::repo_path("config/dynamixel-tracking.toml");
    rtdrive_config::load(&path).unwrap().setup
}

/// The emulator of the scenario's robot, at rest at the origin heading +x, on a floor falling
/// towards +x by `slope_deg`.
fn emulator(setup: &rtdrive_control::Setup, slope_deg: f64) -> Emulator {
    let mut c = EmulatorConfig::new(setup.robot);
    c.friction = setup.friction;
    c.initial = PlantState {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
        v: 0.0,
        omega: 0.0,
    };
    c.slope = Slope {
        angle: slope_deg.to_radians(),
        downhill: 0.0,
    };
    c.baud = 4_000_000;
    Emulator::spawn(c).expect("emulator")
}

fn bridge(emu: &Emulator, setup: &rtdrive_control::Setup) -> DynamixelBackend {
    let mut c = DynamixelConfig::new(
        emu.path(),
        setup.robot.wheel_radius,
        setup.robot.axle_length,
    );
    c.baud = 4_000_000;
    c.reply_timeout_us = 20_000;
    DynamixelBackend::new(c, Law::Torque)
}

/// The scenario's plant core at 1 kHz (the service's 3-period watchdog), pushed with 12 N for
/// 0.3 s: the servos near their top speed (0.158 m/s at no load).
fn spec(setup: &rtdrive_control::Setup) -> StopRunSpec {
    StopRunSpec {
        core: CoreConfig::for_setup(setup, 3, false),
        push: PlantInput::ForceMoment {
            force: 12.0,
            moment: 0.0,
        },
        push_periods: 300,
        hold_s: 5.0,
        max_stop_s: 2.0,
    }
}

fn every_path_on(slope_deg: f64) {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let setup = setup();
    let spec = spec(&setup);
    for path in StopPath::ALL {
        let name = format!("emulator, {slope_deg} deg, {}", path.as_str());
        retry_if_disturbed(&name, || {
            let emu = emulator(&setup, slope_deg);
            let start = emu.state();
            let r = run_stop_path(bridge(&emu, &setup), &spec, path)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            let truth = emu.state();
            let true_m = (truth.x - start.x).hypot(truth.y - start.y);
            summary!(
                "{name}: from {:.4} m/s (stop began at {:.4} m/s): at rest after {:.4} m by the \
                 wheels in {:.3} s (bound {:.4} m, farthest {:.4} m); held within {:.2e} m for \
                 {:.1} s; the emulated robot {true_m:.4} m from the start, |v| {:.1e} m/s",
                r.v_trigger,
                r.v_begin,
                r.rest_m,
                r.to_rest_s,
                r.bound_m,
                r.farthest_m,
                r.held_drift_m,
                r.watched_s,
                truth.v.abs()
            );
            assert!(r.v_trigger >= 0.12, "{name}: {r:?}");
            assert!(r.cause_reported, "{name}: {r:?}");
            assert!(
                r.rest_m <= r.bound_m && r.farthest_m <= r.bound_m,
                "{name}: {r:?}"
            );
            assert!(r.final_speed < 0.01, "{name}: {r:?}");
            if !path.ends_the_run() {
                assert!(
                    r.watched_s >= 5.0 && r.held_drift_m <= 0.005,
                    "{name}: {r:?}"
                );
                assert!(truth.v.abs() < 0.01, "{name}: {truth:?}");
            }
        });
    }
}

#[test]
fn every_stop_path_stops_and_holds_the_emulated_robot_on_the_flat() {
    every_path_on(0.0);
}

#[test]
fn every_stop_path_stops_and_holds_the_emulated_robot_on_a_5_degree_slope() {
    every_path_on(5.0);
}

#[test]
fn with_zero_torque_the_emulated_robot_rolls_down_the_slope() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let setup = setup();
    let spec = spec(&setup);
    retry_if_disturbed("zero torque on the emulator", || {
        let flat = emulator(&setup, 0.0);
        let (on_flat, v_flat) = run_zero_torque(bridge(&flat, &setup), &spec, 3.0).unwrap();
        let hill = emulator(&setup, 5.0);
        let (on_hill, v_hill) = run_zero_torque(bridge(&hill, &setup), &spec, 3.0).unwrap();
        let bound = spec.core.stop.motion.linear.stop_distance(0.15);
        summary!(
            "zero torque after the same push, 3 s later: on the flat {on_flat:.4} m (|v| \
             {v_flat:.3} m/s), on 5 deg {on_hill:.4} m (|v| {v_hill:.3} m/s); the controlled \
             stop from 0.15 m/s: {bound:.4} m"
        );
        assert!(
            on_hill > 10.0 * bound && v_hill > 0.05,
            "{on_hill} {v_hill}"
        );
        assert!(on_flat > bound, "{on_flat}");
    });
}
