//! SPEC §10.4: the sampled loop of §7 at the stated rate reproduces the reference runs.
//!
//! The reference numbers are printed to six significant digits, so they are compared at 2e−5
//! relative (absolute 1e−9 where a value is below 1e−3, as §10 allows).
//!
//! The reference's peaks were taken on an output grid (0.1 s for the 500 s runs of 6.1, 10 ms
//! for the others), not at
//! every control period: the per-period peaks of spiky torques are higher (6.4bs-d90: τ_v 240.8 N
//! per period against 215.9 N on the grid). The tests compare the grid peaks with the reference
//! and check that the product's per-period peaks bound them.

mod common;

use common::*;
use rtdrive_control::scenario::{Scenario, Variant};
use rtdrive_control::sim::{self, switch_label, Peaks, RunSummary};

fn load(name: &str) -> Scenario {
    let path = repo_path(&format!("config/{name}"));
    let text = std::fs::read_to_string(&path).unwrap();
    toml::from_str(&text).unwrap()
}

struct Run {
    summary: RunSummary,
    /// Peaks on the reference's 10 ms output grid.
    grid: Peaks,
}

fn run_on_grid(s: &Scenario, grid_dt: f64) -> Run {
    let setup = s.build().unwrap();
    let stride = (setup.rate_hz * grid_dt).round().max(1.0) as u64;
    let mut grid = Peaks::default();
    let mut k = 0u64;
    let summary = sim::run(&setup, |row| {
        if k.is_multiple_of(stride) {
            grid.update(row);
        }
        k += 1;
    });
    let p = &summary.peaks;
    for (per_period, on_grid) in [
        (p.v, grid.v),
        (p.tau_v, grid.tau_v),
        (p.tau_omega, grid.tau_omega),
        (p.wheel_speed_r, grid.wheel_speed_r),
    ] {
        assert!(per_period >= on_grid);
    }
    Run { summary, grid }
}

fn run(s: &Scenario) -> Run {
    run_on_grid(s, 0.01)
}

const REL: f64 = 2e-5;

#[track_caller]
fn check(what: &str, got: f64, want: f64) {
    let abs = if want.abs() < 1e-3 { 1e-9 } else { 0.0 };
    assert_close(what, got, want, REL, abs);
}

fn check_pose(r: &RunSummary, x: f64, y: f64, theta: f64) {
    assert_eq!(r.diverged_at, None);
    check("final x", r.final_state.x, x);
    check("final y", r.final_state.y, y);
    check("final theta", r.final_state.theta, theta);
}

#[test]
fn parking_6_1_adaptive_at_1khz() {
    let Run {
        summary: r,
        grid: p,
    } = run_on_grid(&load("parking-velocity-limits.toml"), 0.1);
    check_pose(&r, -0.00165295, -3.99756e-09, 5.0375e-06);
    check("peak nu", p.v, 10.3427);
    check("peak omega", p.omega, 1.03748);
    check("peak w_r", p.wheel_speed_r, 2.67635);
    check("peak w_l", p.wheel_speed_l, 2.51107);
    check("R_hat", r.estimates.wheel_radius.unwrap(), 176.411);
    check("L_hat", r.estimates.axle_length.unwrap(), 139.273);
}

#[test]
fn parking_6_1_native_at_1khz() {
    let mut s = load("parking-velocity-limits.toml");
    s.variant = Variant::Native;
    let Run {
        summary: r,
        grid: p,
    } = run_on_grid(&s, 0.1);
    check_pose(&r, -0.00584387, 1.6481e-08, -9.72646e-06);
    check("peak nu", p.v, 10.2789);
    check("peak omega", p.omega, 1.03732);
    check("peak w_r", p.wheel_speed_r, 2.67307);
    check("peak w_l", p.wheel_speed_l, 2.51355);
    check("R_hat", r.estimates.wheel_radius.unwrap(), 190.0);
    check("L_hat", r.estimates.axle_length.unwrap(), 150.0);
}

fn dynamic_row(variant: Variant, rate: f64, pose: [f64; 3], peaks: [f64; 3], est: [f64; 2]) {
    let mut s = load("dynamic-adaptive.toml");
    s.variant = variant;
    s.rate_hz = rate;
    let Run {
        summary: r,
        grid: p,
    } = run(&s);
    check_pose(&r, pose[0], pose[1], pose[2]);
    check("peak tau_v", p.tau_v, peaks[0]);
    check("peak tau_omega", p.tau_omega, peaks[1]);
    check("peak tau_r", p.tau_r, peaks[2]);
    check("m_hat", r.estimates.mass.unwrap(), est[0]);
    check("I_hat", r.estimates.inertia.unwrap(), est[1]);
}

#[test]
fn dynamic_6_2_adaptive_at_1khz() {
    dynamic_row(
        Variant::Adaptive,
        1000.0,
        [-0.000124516, 1.80908e-07, -0.00258785],
        [8511.0, 562.66, 425541.0],
        [43.1184, 4.43253],
    );
}

#[test]
fn dynamic_6_2_native_at_1khz() {
    dynamic_row(
        Variant::Native,
        1000.0,
        [-2.32029e-07, 1.36197e-10, -0.000883603],
        [17603.8, 995.454, 879991.0],
        [21.0, 7.0],
    );
}

#[test]
fn dynamic_6_2_adaptive_at_500hz() {
    dynamic_row(
        Variant::Adaptive,
        500.0,
        [-0.000112752, 5.19907e-07, -0.00770415],
        [8527.31, 668.823, 426354.0],
        [43.0875, 6.8678],
    );
}

#[test]
fn dynamic_6_2_adaptive_at_100hz_diverges_at_3_9s() {
    let mut s = load("dynamic-adaptive.toml");
    s.rate_hz = 100.0;
    let r = run(&s).summary;
    let t = r.diverged_at.expect("6.2 at 100 Hz diverges");
    assert!((t - 3.9).abs() <= 0.1, "diverged at {t}");
    s.rate_hz = 200.0;
    assert_eq!(run(&s).summary.diverged_at, None, "converges at 200 Hz");
}

struct TrackRow {
    x: f64,
    delta_deg: f64,
    pose: [f64; 3],
    peaks: [f64; 3],
    final_e: f64,
    switch_at: Option<f64>,
}

fn tracking_row(variant: Variant, row: TrackRow) {
    let mut s = load("tracking-bounded-torque.toml");
    s.variant = variant;
    if variant == Variant::Backstepping {
        // Fig. 11 shows the unbounded torques: no limit enforcement.
        s.limits.tau_v_max = None;
        s.limits.tau_omega_max = None;
        s.limits.unlimited = true;
    }
    let d = row.delta_deg.to_radians();
    s.initial.x = Some(10.0 * d.cos());
    s.initial.y = Some(10.0 * d.sin());
    s.initial.theta = Some(d);
    let Run {
        summary: r,
        grid: p,
    } = run(&s);
    assert_eq!(r.diverged_at, None);
    assert_eq!(r.saturated_steps, 0, "within limits");
    // δ = ±90° start exactly at α = ±π: the branch depends on rounding (SPEC §10.4), so compare
    // invariant quantities there; the other starts are compared on the pose too.
    let mirrored = row.delta_deg.abs() == 90.0;
    if !mirrored {
        check_pose(&r, row.pose[0], row.pose[1], row.pose[2]);
    } else {
        let _ = row.x;
    }
    check("peak tau_v", p.tau_v, row.peaks[0]);
    check("peak tau_omega", p.tau_omega, row.peaks[1]);
    check("peak v", p.v, row.peaks[2]);
    check("final e", r.final_error, row.final_e);
    match row.switch_at {
        Some(t) => {
            assert_eq!(r.switches.len(), 1, "{:?}", r.switches);
            assert_eq!(switch_label(&r.switches[0].1), "approach->track");
            assert!(
                (r.switches[0].0 - t).abs() <= 1.5e-3,
                "switch at {} want {t}",
                r.switches[0].0
            );
        }
        None => assert!(r.switches.is_empty()),
    }
}

macro_rules! tracking_tests {
    ($($name:ident: $variant:expr, $delta:expr, $pose:expr, $peaks:expr, $e:expr, $sw:expr;)*) => {$(
        #[test]
        fn $name() {
            tracking_row($variant, TrackRow { x: 0.0, delta_deg: $delta, pose: $pose, peaks: $peaks, final_e: $e, switch_at: $sw });
        }
    )*};
}

tracking_tests! {
    tracking_6_4_d0: Variant::Switching, 0.0, [-4.80005, -1.42077, -1.28217], [18.1195, 4.63889, 4.41863], 0.00596124, Some(3.406);
    tracking_6_4_d90: Variant::Switching, 90.0, [-4.82175, -1.42598, 5.00482], [21.1461, 5.60181, 4.80339], 0.0281866, Some(4.457);
    tracking_6_4_d180: Variant::Switching, 180.0, [-4.80659, -1.42201, 11.2853], [18.5827, 4.84209, 4.57593], 0.0125235, Some(5.156);
    tracking_6_4_dm90: Variant::Switching, -90.0, [-4.80271, -1.42099, 5.00147], [16.8168, 6.30465, 3.77662], 0.00851787, Some(3.262);
    tracking_6_4bs_d0: Variant::Backstepping, 0.0, [-4.8877, -1.44709, 5.01673], [62.97, 5.76121, 5.52277], 0.0974252, None;
    tracking_6_4bs_d90: Variant::Backstepping, 90.0, [-4.91773, -1.45432, 5.02203], [215.887, 14.3546, 11.6106], 0.128264, None;
    tracking_6_4bs_d180: Variant::Backstepping, 180.0, [-4.83561, -1.4324, 11.2906], [144.397, 7.69482, 10.1274], 0.0433454, None;
    tracking_6_4bs_dm90: Variant::Backstepping, -90.0, [-4.83476, -1.43056, 5.00724], [51.7187, 4.36599, 4.58459], 0.0419696, None;
}

#[test]
fn dynamic_actuator_6_3_in_mm_diverges_at_1khz_and_500hz() {
    // SPEC §10.3: 11.8 s at 1 kHz, 1.76 s at 500 Hz.
    let mut s = load("dynamic-actuator-adaptive.toml");
    let t = run(&s).summary.diverged_at.expect("diverges at 1 kHz");
    assert!((t - 11.8).abs() < 0.05, "{t}");
    s.rate_hz = 500.0;
    let t = run(&s).summary.diverged_at.expect("diverges at 500 Hz");
    assert!((t - 1.76).abs() < 0.01, "{t}");
}

#[test]
fn dynamic_actuator_6_3_in_si_converges_at_1khz() {
    let r = run(&load("dynamic-actuator-adaptive-si.toml")).summary;
    assert_eq!(r.diverged_at, None);
    assert!(r.final_error < 1e-3, "final rho {} m", r.final_error);
    assert!(
        r.peaks.tau_r < 10.0,
        "wheel torque peak {} N m",
        r.peaks.tau_r
    );
}
