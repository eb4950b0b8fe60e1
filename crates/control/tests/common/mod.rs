//! Shared fixtures of the control tests: the paper's scenarios as typed values.
#![allow(dead_code)]

use nalgebra::Vector2;
use rtdrive_control::dynamic::{DynamicGains, DynamicParams};
use rtdrive_control::kinematic::{KinematicGains, WheelGeometry};
use rtdrive_control::tracking::{Reference, TrackingGains};

pub const R61: WheelGeometry = WheelGeometry {
    wheel_radius: 100.0,
    axle_length: 500.0,
};
pub const R61_EST: WheelGeometry = WheelGeometry {
    wheel_radius: 190.0,
    axle_length: 150.0,
};

pub fn gains_61() -> KinematicGains {
    KinematicGains {
        k_v: 50.0 / 660.0,
        lambda: 0.04,
        sigma: 0.8,
        gamma: Vector2::new(164511274.12562492, 329022.5482512499),
    }
}

pub fn gains_62(actuator: bool) -> DynamicGains {
    DynamicGains {
        lambda: 0.5,
        sigma: 1.0,
        kb: Vector2::new(1.0, 1.0),
        gamma_d: Vector2::new(1.0, 1.0),
        gamma_a: if actuator {
            Vector2::new(1e4, 1.0)
        } else {
            Vector2::new(1.0, 1.0)
        },
        adapt_min_rho: 0.0,
    }
}

pub const TRUTH_62: DynamicParams = DynamicParams {
    mass: 10.0,
    inertia: 1.0,
    wheel_radius: 100.0,
    wheel_radius_over_axle: 0.2,
};

pub fn gains_64() -> TrackingGains {
    TrackingGains {
        kbv: 1.0 / 6.0,
        kbw: 5.0 / 3.0,
        ke3: 3.0,
        ks3: 10.0,
        kalpha: 0.5,
        sat: 3.0,
        vmax_track: 1.0,
        d_min: 1.0,
        d_max: 3.6,
    }
}

pub const REF_64: Reference = Reference {
    x0: 0.0,
    y0: -5.0,
    theta0: 0.0,
    v: 1.0,
    omega: 0.2,
};

/// |a − b| ≤ rel·|b| (or ≤ abs when b is tiny).
pub fn close(a: f64, b: f64, rel: f64, abs: f64) -> bool {
    (a - b).abs() <= rel * b.abs() || (a - b).abs() <= abs
}

#[track_caller]
pub fn assert_close(what: &str, a: f64, b: f64, rel: f64, abs: f64) {
    assert!(
        close(a, b, rel, abs),
        "{what}: got {a:e}, want {b:e} (rel {:e})",
        ((a - b) / b).abs()
    );
}

/// Path of a file under the repository root.
pub fn repo_path(rel: &str) -> std::path::PathBuf {
    rtdrive_testkit::repo_path(rel)
}
