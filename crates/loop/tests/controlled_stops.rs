//! Every stop path of the plant core over the simulator of the paper's 6.4 robot: the robot
//! comes to rest within `v²/(2A) + v·A/(2J) + v·T` (+10 %) of where the stop was triggered and
//! is held within 5 mm for 5 s — on the frictionless model, and with wheel friction on a 5°
//! slope — while the same push followed by zero torque (every stop before) rolls on.
//!
//! The distances are written to stderr (`stops: …` lines), whether the test passes or not.

mod common;

use rtdrive_control::plant::{Resistance, Slope, WheelFriction};
use rtdrive_control::PlantInput;
use rtdrive_loop::backend::SimulatorBackend;
use rtdrive_loop::conformance::stops::{run_stop_path, run_zero_torque, StopPath, StopRunSpec};
use rtdrive_loop::plant::CoreConfig;

macro_rules! summary {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), "stops: {}", format_args!($($arg)*));
    }};
}

/// The 6.4 scenario's plant core (1 kHz, watchdog 3 periods) and a 60 N push for 0.2 s:
/// 2.4 m/s at the trigger.
fn spec() -> (rtdrive_control::Setup, StopRunSpec) {
    let setup = common::setup_of("tracking-bounded-torque");
    let core = CoreConfig::for_setup(&setup, 3, false);
    let spec = StopRunSpec {
        core,
        push: PlantInput::ForceMoment {
            force: 60.0,
            moment: 0.0,
        },
        push_periods: 200,
        hold_s: 5.0,
        max_stop_s: 3.0,
    };
    (setup, spec)
}

fn rough(setup: &rtdrive_control::Setup) -> SimulatorBackend {
    SimulatorBackend::from_setup(setup).with_resistance(Resistance {
        friction: WheelFriction {
            viscous: 0.05,
            coulomb: 0.2,
        },
        // Falling along the robot's heading (6.4 starts at theta = 0): it drives downhill.
        slope: Slope {
            angle: 5f64.to_radians(),
            downhill: 0.0,
        },
    })
}

fn check_every_path(what: &str, make: impl Fn() -> SimulatorBackend) {
    let (_setup, spec) = spec();
    for path in StopPath::ALL {
        let r = run_stop_path(make(), &spec, path).unwrap_or_else(|e| panic!("{what}: {e}"));
        summary!(
            "{what}, {}: from {:.3} m/s (stop began at {:.3} m/s, detected in {:.0} ms): at rest \
             after {:.4} m in {:.3} s (bound {:.4} m, farthest {:.4} m); then held within \
             {:.2e} m for {:.1} s, final |v| {:.1e} m/s",
            path.as_str(),
            r.v_trigger,
            r.v_begin,
            r.detect_s * 1e3,
            r.rest_m,
            r.to_rest_s,
            r.bound_m,
            r.farthest_m,
            r.held_drift_m,
            r.watched_s,
            r.final_speed
        );
        assert!(r.v_trigger >= 0.3, "{what} {path:?}: {r:?}");
        assert!(r.cause_reported, "{what} {path:?}: cause {r:?}");
        assert!(
            r.rest_m <= r.bound_m && r.farthest_m <= r.bound_m,
            "{what} {path:?}: {r:?}"
        );
        assert!(r.rest_m >= 0.0, "{what} {path:?}: reversed {r:?}");
        assert!(r.final_speed < 0.01, "{what} {path:?}: {r:?}");
        if !path.ends_the_run() {
            assert!(r.watched_s >= 5.0, "{what} {path:?}: {r:?}");
            assert!(r.held_drift_m <= 0.005, "{what} {path:?}: {r:?}");
            assert_eq!(
                r.standstill_states as f64,
                (r.watched_s / spec.core.period.s).round(),
                "{what} {path:?}: every held state is flagged STANDSTILL"
            );
        }
    }
}

#[test]
fn every_stop_path_brings_the_frictionless_robot_to_rest_within_its_bound_and_holds_it() {
    let (setup, _) = spec();
    check_every_path("6.4 frictionless", || SimulatorBackend::from_setup(&setup));
}

#[test]
fn every_stop_path_holds_a_robot_with_friction_on_a_5_degree_slope() {
    let (setup, _) = spec();
    check_every_path("6.4 with friction on 5 deg", || rough(&setup));
}

#[test]
fn the_same_push_followed_by_zero_torque_rolls_on() {
    let (setup, spec) = spec();
    let bound = run_stop_path(SimulatorBackend::from_setup(&setup), &spec, StopPath::Held)
        .unwrap()
        .bound_m;
    let (free, v_free) = run_zero_torque(SimulatorBackend::from_setup(&setup), &spec, 5.0).unwrap();
    let (hill, v_hill) = run_zero_torque(rough(&setup), &spec, 5.0).unwrap();
    summary!(
        "zero torque after the same push: frictionless {free:.3} m in 5 s, still at {v_free:.3} \
         m/s; with friction on 5 deg {hill:.3} m, still at {v_hill:.3} m/s (the controlled \
         stop's bound: {bound:.3} m)"
    );
    assert!(free > 10.0 * bound && v_free > 2.0, "{free} {v_free}");
    assert!(hill > 2.0 * bound && v_hill > 0.01, "{hill} {v_hill}");
}

/// `[stop] torque_off_after_s`: a held robot's torque goes off once it has been at rest that
/// long, and comes back on, holding it again, when the parked robot starts to roll — on the
/// flat it stays off; on a frictionless 5° slope the robot rolls each time and is caught each
/// time, within 5 mm of where it first came to rest.
#[test]
fn torque_goes_off_after_its_time_at_rest_and_back_on_when_the_parked_robot_rolls() {
    let (setup, mut spec) = spec();
    spec.core.stop.torque_off_after_s = Some(1.0);
    let flat = run_stop_path(SimulatorBackend::from_setup(&setup), &spec, StopPath::Held).unwrap();
    let sloped = SimulatorBackend::from_setup(&setup).with_resistance(Resistance {
        friction: WheelFriction::default(),
        slope: Slope {
            angle: 5f64.to_radians(),
            downhill: 0.0,
        },
    });
    let slope = run_stop_path(sloped, &spec, StopPath::Held).unwrap();
    for (what, r) in [("flat", &flat), ("5 deg slope", &slope)] {
        summary!(
            "torque off after 1 s at rest, {what}: off {} times, back on {} times; held within \
             {:.2e} m over {:.1} s",
            r.torque_off_at_rest,
            r.torque_back_on,
            r.held_drift_m,
            r.watched_s
        );
        assert!(
            r.watched_s >= 5.0 && r.held_drift_m <= 0.005,
            "{what}: {r:?}"
        );
    }
    assert_eq!(
        (flat.torque_off_at_rest, flat.torque_back_on),
        (1, 0),
        "{flat:?}"
    );
    assert!(
        slope.torque_off_at_rest >= 2 && slope.torque_back_on >= 2,
        "{slope:?}"
    );
    // Without the setting, torque never goes off while the run goes on.
    spec.core.stop.torque_off_after_s = None;
    let never = run_stop_path(SimulatorBackend::from_setup(&setup), &spec, StopPath::Held).unwrap();
    assert_eq!(never.torque_off_at_rest, 0, "{never:?}");
}
