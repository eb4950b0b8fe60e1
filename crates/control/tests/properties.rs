//! SPEC §10.2: the properties every law must have, each a test.

mod common;

use common::*;
use core::f64::consts::PI;
use nalgebra::Vector2;
use rtdrive_control::angles::Polar;
use rtdrive_control::dynamic::{DynamicParams, DynamicRegulator, DynamicState, DynamicVariant};
use rtdrive_control::kinematic::{
    k_of_lambda, v1, KinematicRegulator, KinematicVariant, WheelGeometry,
};
use rtdrive_control::projection::{Parameter, ParameterBound, Projection};
use rtdrive_control::scenario::{Scenario, Variant};
use rtdrive_control::sim;
use rtdrive_control::tracking::errata::TrackerForm;
use rtdrive_control::tracking::{
    approach_law, approach_lyapunov, approach_lyapunov_rate, d_max_rule, torque_bounds,
    track_law_form, track_lyapunov, track_lyapunov_rate, SpeedBounds, TrackingMode, TrackingState,
};
use rtdrive_testkit::Rng;

/// Directional derivative of `v` along `f` at `x`, by a Richardson-extrapolated central difference.
fn rate_along<const N: usize>(
    v: &impl Fn(&[f64; N]) -> f64,
    f: &[f64; N],
    x: &[f64; N],
    h: f64,
) -> f64 {
    let d = |h: f64| {
        let mut a = *x;
        let mut b = *x;
        for i in 0..N {
            a[i] += h * f[i];
            b[i] -= h * f[i];
        }
        (v(&a) - v(&b)) / (2.0 * h)
    };
    (4.0 * d(h / 2.0) - d(h)) / 3.0
}

/// A difference step that moves every coordinate by at most ~1e-3 of its size.
fn step_for<const N: usize>(f: &[f64; N], x: &[f64; N]) -> f64 {
    let worst = (0..N)
        .map(|i| f[i].abs() / (x[i].abs() + 1.0))
        .fold(1e-12, f64::max);
    1e-3 / worst
}

/// Sum of |∂V/∂x_i · f_i|: the size of the terms that cancel into V', the scale that a finite
/// difference's rounding error is relative to.
fn term_scale<const N: usize>(
    v: impl Fn(&[f64; N]) -> f64,
    f: &[f64; N],
    x: &[f64; N],
    h: f64,
) -> f64 {
    (0..N)
        .map(|i| {
            let mut fi = [0.0; N];
            fi[i] = f[i];
            rate_along(&v, &fi, x, h).abs()
        })
        .sum()
}

/// Relative agreement, scaled by the larger of the terms that make up V'.
fn agrees(fd: f64, closed: f64, scale: f64) -> bool {
    (fd - closed).abs() <= 1e-6 * scale.max(closed.abs()).max(1e-12)
}

const SAMPLES: usize = 500;

#[test]
fn kinematic_lyapunov_identity() {
    let mut rng = Rng::new(61);
    for variant in [
        KinematicVariant::Adaptive,
        KinematicVariant::AdaptiveQ,
        KinematicVariant::Ideal,
    ] {
        for _ in 0..SAMPLES {
            let x0 = [
                rng.range(1.0, 400.0),
                rng.range(-PI, PI),
                rng.range(-PI, PI),
                1.0 / rng.range(60.0, 250.0),
                rng.range(100.0, 800.0) / rng.range(60.0, 250.0),
            ];
            let truth = R61;
            let make = |x: &[f64; 5]| {
                let mut law = KinematicRegulator::new(gains_61(), variant, R61_EST, truth, 1000.0);
                if variant != KinematicVariant::Ideal {
                    law.set_eta_hat(Vector2::new(x[3], x[4]));
                }
                law
            };
            let polar = |x: &[f64; 5]| Polar {
                rho: x[0],
                phi: x[1],
                beta: x[2],
            };
            // Closed loop: the robot executes (ν, ω) = (R η̂1 ν_d, (R/L) η̂2 ω_d).
            let field = |x: &[f64; 5]| {
                let law = make(x);
                let q = polar(x);
                let free = law.evaluate(q, None);
                let eta_hat = law.eta_hat();
                let nu = truth.wheel_radius * eta_hat.x * free.nu_d;
                let omega = truth.wheel_radius / truth.axle_length * eta_hat.y * free.omega_d;
                let mismatch = (nu - free.nu_d, omega - free.omega_d);
                let out = law.evaluate(q, Some(mismatch));
                let (s, c) = q.beta.sin_cos();
                let f = [
                    -nu * c,
                    nu * s / q.rho,
                    nu * s / q.rho - omega,
                    out.eta_hat_rate.x,
                    out.eta_hat_rate.y,
                ];
                (f, mismatch)
            };
            let (f, mismatch) = field(&x0);
            let v = |x: &[f64; 5]| make(x).lyapunov(polar(x), truth);
            let h = step_for(&f, &x0);
            let fd = rate_along(&v, &f, &x0, h);
            let closed = make(&x0).lyapunov_rate(polar(&x0), Some(mismatch));
            let scale = term_scale(v, &f, &x0, h);
            assert!(
                agrees(fd, closed, scale),
                "{variant:?} at {x0:?}: fd {fd} closed {closed}"
            );
            assert!(closed <= 0.0);
        }
    }
}

fn dynamic_identity(actuator: bool) {
    let mut rng = Rng::new(if actuator { 63 } else { 62 });
    let truth = TRUTH_62;
    for _ in 0..SAMPLES {
        // x = (ρ, φ, β, v, ω, m̂, Î, R̂, (R/L)^)
        let x0 = [
            rng.range(0.5, 40.0),
            rng.range(-PI, PI),
            rng.range(-PI, PI),
            rng.range(-2.0, 2.0),
            rng.range(-3.0, 3.0),
            rng.range(1.0, 80.0),
            rng.range(-5.0, 8.0),
            if actuator {
                rng.range(50.0, 200.0)
            } else {
                truth.wheel_radius
            },
            if actuator {
                rng.range(0.1, 0.4)
            } else {
                truth.wheel_radius_over_axle
            },
        ];
        let make = |x: &[f64; 9]| {
            let est = DynamicParams {
                mass: x[5],
                inertia: x[6],
                wheel_radius: x[7],
                wheel_radius_over_axle: x[8],
            };
            DynamicRegulator::new(
                gains_62(actuator),
                DynamicVariant::Adaptive,
                actuator,
                est,
                truth,
                1000.0,
            )
        };
        let state = |x: &[f64; 9]| DynamicState {
            polar: Polar {
                rho: x[0],
                phi: x[1],
                beta: x[2],
            },
            v: x[3],
            omega: x[4],
        };
        let law = make(&x0);
        let s = state(&x0);
        let out = law.evaluate(s);
        // The robot applies the true actuator map to the commanded wheel torques.
        let force = (out.tau_r + out.tau_l) / truth.wheel_radius;
        let moment = (out.tau_r - out.tau_l) / (2.0 * truth.wheel_radius_over_axle);
        let (sb, cb) = s.polar.beta.sin_cos();
        let rho = s.polar.rho;
        let f = [
            -rho * s.v * cb,
            s.v * sb,
            s.v * sb - s.omega,
            s.v * s.v * cb + force / (rho * truth.mass),
            moment / truth.inertia,
            out.rates.mass,
            out.rates.inertia,
            out.rates.wheel_radius,
            out.rates.wheel_radius_over_axle,
        ];
        let v = |x: &[f64; 9]| make(x).lyapunov(state(x), truth);
        let h = step_for(&f, &x0);
        let fd = rate_along(&v, &f, &x0, h);
        let closed = law.lyapunov_rate(s);
        let scale = term_scale(v, &f, &x0, h);
        assert!(
            agrees(fd, closed, scale),
            "actuator={actuator} at {x0:?}: fd {fd} closed {closed}"
        );
    }
}

#[test]
fn dynamic_lyapunov_identity() {
    dynamic_identity(false);
}

#[test]
fn dynamic_actuator_lyapunov_identity() {
    dynamic_identity(true);
}

/// A random tracking point x = (x, y, θ, v, ω, t), positions within ±`half_width`.
fn random_tracking_point(rng: &mut Rng, half_width: f64) -> [f64; 6] {
    [
        rng.range(-half_width, half_width),
        rng.range(-half_width, half_width),
        rng.range(-PI, PI),
        rng.range(-2.0, 2.0),
        rng.range(-1.5, 1.5),
        rng.range(0.0, 30.0),
    ]
}

/// The robot state of a tracking point.
fn tracking_state(x: &[f64; 6]) -> TrackingState {
    TrackingState {
        x: x[0],
        y: x[1],
        theta: x[2],
        v: x[3],
        omega: x[4],
    }
}

/// The closed-loop vector field of a tracking point under a law's torques (t advances at 1).
fn tracking_field(
    s: &TrackingState,
    out: &rtdrive_control::tracking::TrackingOutput,
    m: f64,
    iz: f64,
) -> [f64; 6] {
    [
        s.v * s.theta.cos(),
        s.v * s.theta.sin(),
        s.omega,
        out.tau_v / m,
        out.tau_omega / iz,
        1.0,
    ]
}

/// Fraction of random states at which the tracker's identity fails, for one form of (21)/(22).
fn tracker_identity_failures(form: TrackerForm, positive_rates: &mut usize) -> f64 {
    let g = gains_64();
    let (m, iz) = (5.0, 1.0);
    let mut rng = Rng::new(64);
    let mut failures = 0;
    for _ in 0..SAMPLES {
        let x0 = random_tracking_point(&mut rng, 8.0);
        let s = tracking_state(&x0);
        let r = REF_64.at(x0[5]);
        let out = track_law_form(&g, m, iz, &s, &r, form);
        let f = tracking_field(&s, &out, m, iz);
        let v = |x: &[f64; 6]| track_lyapunov(&g, &tracking_state(x), &REF_64.at(x[5]), form);
        let fd = rate_along(&v, &f, &x0, 1e-4);
        let closed = track_lyapunov_rate(&g, &s, &r, form);
        if !agrees(fd, closed, 1.0) {
            failures += 1;
        }
        if fd > 1e-9 {
            *positive_rates += 1;
        }
    }
    failures as f64 / SAMPLES as f64
}

#[test]
fn tracker_lyapunov_identity_and_the_printed_forms_negative_control() {
    let mut positive = 0;
    assert_eq!(
        tracker_identity_failures(TrackerForm::CORRECTED, &mut positive),
        0.0
    );
    assert_eq!(positive, 0, "V1d' <= 0 everywhere with the corrected forms");
    // The printed (21) (no Ke3 weight) and (22) (−v_r cos e3) break the identity at a sizeable
    // share of random states, and V1d' turns positive at some.
    for form in [TrackerForm::PRINTED_21, TrackerForm::PRINTED_22] {
        let mut positive = 0;
        let fails = tracker_identity_failures(form, &mut positive);
        assert!(
            fails > 0.05,
            "{form:?}: the identity failed at only {fails}"
        );
        assert!(positive > 0, "{form:?}: V1d' never positive");
    }
}

#[test]
fn approach_lyapunov_identity() {
    let g = gains_64();
    let (m, iz) = (5.0, 1.0);
    let mut rng = Rng::new(65);
    let mut checked = 0;
    while checked < SAMPLES {
        let x0 = random_tracking_point(&mut rng, 15.0);
        let s = tracking_state(&x0);
        let r = REF_64.at(x0[5]);
        let out = approach_law(&g, m, iz, &s, &r);
        // α is wrapped: stay away from the ±π cut and from e → 0, where V2d is not smooth.
        if out.dist < 0.5 || out.alpha.abs() > PI - 0.05 {
            continue;
        }
        let f = tracking_field(&s, &out, m, iz);
        let v = |x: &[f64; 6]| approach_lyapunov(&g, &tracking_state(x), &REF_64.at(x[5]));
        let fd = rate_along(&v, &f, &x0, 1e-5);
        let closed = approach_lyapunov_rate(&g, &s, &r);
        assert!(
            agrees(fd, closed, 1.0),
            "at {x0:?}: fd {fd} closed {closed}"
        );
        checked += 1;
    }
}

#[test]
fn design_constants() {
    assert!((k_of_lambda(0.04) - 78.545).abs() < 5e-4);
    assert!((d_max_rule(1.0, 3.0) - 3.6056).abs() < 5e-5);
    let speeds = SpeedBounds {
        v_max: 2.0,
        omega_max: 1.5,
        v_rmax: 1.0,
        omega_rmax: 0.2,
    };
    let (tv, tw) = torque_bounds(&gains_64(), 5.0, 1.0, &speeds, 3.6);
    assert!((tv - 71.83).abs() < 5e-3, "{tv}");
    assert!((tw - 10.30).abs() < 5e-3, "{tw}");
}

#[test]
fn removable_singularities_give_finite_outputs() {
    let k = KinematicRegulator::new(
        gains_61(),
        KinematicVariant::AdaptiveQ,
        R61_EST,
        R61,
        1000.0,
    );
    let d = DynamicRegulator::new(
        gains_62(true),
        DynamicVariant::Adaptive,
        true,
        TRUTH_62,
        TRUTH_62,
        1000.0,
    );
    for rho in [0.0, 1e-300, 1e-9, 1.0] {
        for beta in [0.0, 1e-300, -1e-9, 1e-7, 5e-5, 1.0] {
            let q = Polar {
                rho,
                phi: 0.3,
                beta,
            };
            let o = k.evaluate(q, Some((0.1, -0.1)));
            assert!([
                o.nu_d,
                o.omega_d,
                o.wheel_speed_r,
                o.wheel_speed_l,
                o.eta_hat_rate.x,
                o.eta_hat_rate.y
            ]
            .iter()
            .all(|c| c.is_finite()));
            let o = d.evaluate(DynamicState {
                polar: q,
                v: 0.5,
                omega: 0.1,
            });
            assert!([
                o.tau_v,
                o.tau_omega,
                o.tau_r,
                o.tau_l,
                o.rates.mass,
                o.rates.wheel_radius
            ]
            .iter()
            .all(|c| c.is_finite()));
        }
    }
}

fn load(name: &str) -> Scenario {
    let text = std::fs::read_to_string(repo_path(&format!("config/{name}"))).unwrap();
    toml::from_str(&text).unwrap()
}

/// Runs a kinematic scenario and checks, at every period: ρ never increases, V never increases
/// (composite V, or V1 for `ideal`), and |η̃_i/η_i| < 1. Returns the max |η̃_i/η_i| and the peaks
/// of |ν_d|, |ω_d|, |ν|, |ω|.
fn kinematic_run_properties(s: &Scenario) -> ([f64; 2], [f64; 4]) {
    let setup = s.build().unwrap();
    let truth = WheelGeometry {
        wheel_radius: s.robot.wheel_radius,
        axle_length: s.robot.axle_length,
    };
    let eta = truth.eta();
    let lambda = s.gains.lambda.unwrap();
    let gamma = s.gains.gamma.unwrap();
    let est0 = WheelGeometry {
        wheel_radius: s.estimate.wheel_radius.unwrap(),
        axle_length: s.estimate.axle_length.unwrap(),
    };
    let mut eta_hat = if s.variant == Variant::Ideal {
        eta
    } else {
        est0.eta()
    };
    let mut prev: Option<(f64, f64)> = None; // (ρ, V)
    let mut worst = [0.0f64; 2];
    let mut peaks = [0.0f64; 4];
    let mut violations = (0u64, 0u64);
    let r = sim::run(&setup, |row| {
        let q = row.step.polar.unwrap();
        let e = eta_hat - eta;
        let v = v1(lambda, q)
            + gamma[0] * e.x * e.x / (2.0 * eta.x)
            + gamma[1] * e.y * e.y / (2.0 * eta.y);
        for i in 0..2 {
            worst[i] = worst[i].max((e[i] / eta[i]).abs());
        }
        if let Some((rho_prev, v_prev)) = prev {
            // ρ' = −(η̂1/η1) k_v ρ cos²β ≤ 0 holds in continuous time. Under a zero-order hold ρ
            // can rise by O(T²) where cos β crosses 0 within a period (seen: 6.6e−12 relative once
            // in 6.1): allow 1e−10 relative, far below any visible motion.
            if q.rho > rho_prev * (1.0 + 1e-10) + 1e-300 {
                violations.0 += 1;
            }
            if v > v_prev * (1.0 + 1e-12) + 1e-300 {
                violations.1 += 1;
            }
        }
        prev = Some((q.rho, v));
        let d = row.step.designed;
        for (p, x) in peaks
            .iter_mut()
            .zip([d.nu_d, d.omega_d, row.velocity.0, row.velocity.1])
        {
            *p = p.max(x.abs());
        }
        let est = row.estimates;
        eta_hat = Vector2::new(
            1.0 / est.wheel_radius.unwrap(),
            est.axle_length.unwrap() / est.wheel_radius.unwrap(),
        );
    });
    assert_eq!(r.diverged_at, None);
    assert_eq!(
        violations,
        (0, 0),
        "(rho increases, V increases) in {} periods",
        r.steps
    );
    (worst, peaks)
}

#[test]
fn parking_6_1_rho_and_v_never_increase_and_gamma_rule_holds() {
    let mut s = load("parking-velocity-limits.toml");
    let (worst, _) = kinematic_run_properties(&s);
    assert!(worst[0] < 1.0 && worst[1] < 1.0);
    assert!(
        (worst[0] - 0.474).abs() < 1e-3 && (worst[1] - 0.842).abs() < 1e-3,
        "{worst:?}: the initial errors"
    );
    s.variant = Variant::Ideal;
    kinematic_run_properties(&s);
}

#[test]
fn parking_6_1l_limits_hold() {
    let s = load("parking-guaranteed-limits.toml");
    let (worst, peaks) = kinematic_run_properties(&s);
    assert!(worst[0] < 1.0 && worst[1] < 1.0, "{worst:?}");
    let [nu_d, omega_d, nu, omega] = peaks;
    assert!(
        nu_d <= 25.0 && omega_d <= 0.25 && nu <= 50.0 && omega <= 0.5,
        "{peaks:?}"
    );
    // Reference maxima (SPEC §10.2): 0.567, 0.155, 0.303, 0.0245.
    for (got, want) in peaks.iter().zip([0.567, 0.155, 0.303, 0.0245]) {
        assert!((got - want).abs() <= 0.01 * want, "{peaks:?}");
    }
}

/// Classic RK4 on an array state.
fn rk4<const N: usize>(f: &impl Fn(&[f64; N]) -> [f64; N], x: &[f64; N], h: f64) -> [f64; N] {
    let add = |a: &[f64; N], b: &[f64; N], k: f64| {
        let mut o = *a;
        for i in 0..N {
            o[i] += k * b[i];
        }
        o
    };
    let k1 = f(x);
    let k2 = f(&add(x, &k1, h / 2.0));
    let k3 = f(&add(x, &k2, h / 2.0));
    let k4 = f(&add(x, &k3, h));
    let mut o = *x;
    for i in 0..N {
        o[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    o
}

#[test]
fn dynamic_6_2_composite_v_never_increases() {
    // Continuous time: the implementation's law and adaptation rates in closed loop with the
    // polar model, integrated finely. V3 must never increase.
    let truth = TRUTH_62;
    let make = |x: &[f64; 7]| {
        let est = DynamicParams {
            mass: x[5],
            inertia: x[6],
            ..truth
        };
        DynamicRegulator::new(
            gains_62(false),
            DynamicVariant::Adaptive,
            false,
            est,
            truth,
            1000.0,
        )
    };
    let state = |x: &[f64; 7]| DynamicState {
        polar: Polar {
            rho: x[0],
            phi: x[1],
            beta: x[2],
        },
        v: x[3],
        omega: x[4],
    };
    let field = |x: &[f64; 7]| {
        let s = state(x);
        let out = make(x).evaluate(s);
        let (sb, cb) = s.polar.beta.sin_cos();
        [
            -s.polar.rho * s.v * cb,
            s.v * sb,
            s.v * sb - s.omega,
            s.v * s.v * cb + out.tau_v / (s.polar.rho * truth.mass),
            out.tau_omega / truth.inertia,
            out.rates.mass,
            out.rates.inertia,
        ]
    };
    let mut x = [35.5, 1.8, -1.5, 0.0, 0.0, 21.0, 7.0];
    let v0 = make(&x).lyapunov(state(&x), truth);
    let mut prev = v0;
    let h = 1e-4;
    for k in 0..600_000 {
        x = rk4(&field, &x, h);
        let v = make(&x).lyapunov(state(&x), truth);
        assert!(
            v <= prev * (1.0 + 1e-12),
            "V3 increased at t = {}: {prev} -> {v}",
            (k + 1) as f64 * h
        );
        prev = v;
    }
    // V3 keeps the parameter-error terms (m̂ does not converge to m): it settles, it does not vanish.
    assert!(prev < v0 && x[0] < 1e-3, "V3 {v0} -> {prev}, rho {}", x[0]);

    // Sampled at 1 kHz (ZOH, forward-Euler estimates) V3 is only nearly monotone: the hold adds
    // O(T²) per period. Keep that visible and bounded.
    let s = load("dynamic-adaptive.toml");
    let setup = s.build().unwrap();
    let mut law = make(&[0.0, 0.0, 0.0, 0.0, 0.0, 21.0, 7.0]);
    let (mut prev, mut first, mut worst_rise) = (f64::INFINITY, None, 0.0f64);
    sim::run(&setup, |row| {
        let q = row.step.polar.unwrap();
        let v = law.lyapunov(
            DynamicState {
                polar: q,
                v: row.state.v / q.rho,
                omega: row.state.omega,
            },
            truth,
        );
        first.get_or_insert(v);
        if v > prev {
            worst_rise = worst_rise.max((v - prev) / prev);
        }
        prev = v;
        let e = row.estimates;
        law.set_estimate(DynamicParams {
            mass: e.mass.unwrap(),
            inertia: e.inertia.unwrap(),
            ..truth
        });
    });
    assert!(
        worst_rise < 1e-3,
        "largest one-period rise of V3: {worst_rise:e}"
    );
    assert!(prev < first.unwrap());
}

#[test]
fn tracking_6_4_bounded_torques_one_switch_and_v1d_decreasing_in_track_mode() {
    let g = gains_64();
    for delta in [0.0f64, 90.0, 180.0, -90.0] {
        let mut s = load("tracking-bounded-torque.toml");
        let d = delta.to_radians();
        (s.initial.x, s.initial.y, s.initial.theta) =
            (Some(10.0 * d.cos()), Some(10.0 * d.sin()), Some(d));
        let setup = s.build().unwrap();
        let mut after_switch_max_e: f64 = 0.0;
        let mut prev_v1d: Option<f64> = None;
        let mut increases = 0;
        let r = sim::run(&setup, |row| {
            if row.step.mode == rtdrive_control::Mode::Track {
                after_switch_max_e = after_switch_max_e.max(row.step.error);
                let st = TrackingState {
                    x: row.state.x,
                    y: row.state.y,
                    theta: row.state.theta,
                    v: row.state.v,
                    omega: row.state.omega,
                };
                let v = track_lyapunov(
                    &g,
                    &st,
                    &row.step.reference.unwrap(),
                    TrackerForm::CORRECTED,
                );
                if let Some(p) = prev_v1d {
                    if v > p * (1.0 + 1e-9) {
                        increases += 1;
                    }
                }
                prev_v1d = Some(v);
            }
        });
        assert!(
            r.peaks.tau_v <= 100.0 && r.peaks.tau_omega <= 50.0,
            "δ = {delta}: {:?}",
            r.peaks
        );
        assert_eq!(r.saturated_steps, 0);
        assert_eq!(r.switches.len(), 1);
        assert_eq!(r.switches[0].1.to, TrackingMode::Track);
        assert!(after_switch_max_e <= g.d_max);
        assert!(
            r.final_error <= 0.03,
            "δ = {delta}: final e {}",
            r.final_error
        );
        assert_eq!(increases, 0, "δ = {delta}: V1d increased in track mode");
        // Backstepping alone exceeds 100 N for δ = π/2 and π.
        if delta == 90.0 || delta == 180.0 {
            s.variant = Variant::Backstepping;
            s.limits.tau_v_max = None;
            s.limits.unlimited = true;
            let r = sim::run(&s.build().unwrap(), |_| {});
            assert!(r.peaks.tau_v > 100.0, "δ = {delta}: {}", r.peaks.tau_v);
        }
    }
}

#[test]
fn rho0_warnings_name_the_configured_and_the_needed_value() {
    let w = load("parking-velocity-limits.toml")
        .build()
        .unwrap()
        .warnings;
    assert!(
        w.iter()
            .any(|m| m.contains("rho0 = 660") && m.contains("7854.46")),
        "{w:?}"
    );
    let mut s = load("parking-guaranteed-limits.toml");
    assert!(s
        .build()
        .unwrap()
        .warnings
        .iter()
        .all(|m| !m.contains("cannot guarantee")));
    s.limits.rho0 = Some(5000.0);
    let w = s.build().unwrap().warnings;
    assert!(
        w.iter()
            .any(|m| m.contains("rho0 = 5000") && m.contains("10491.18")),
        "{w:?}"
    );
}

#[test]
fn estimates_hold_inside_the_adaptation_dead_zone_and_move_outside_it() {
    let mut gains = gains_62(true);
    gains.adapt_min_rho = 0.01;
    let est = DynamicParams {
        mass: 2.0 * TRUTH_62.mass,
        inertia: 2.0 * TRUTH_62.inertia,
        wheel_radius: 1.1 * TRUTH_62.wheel_radius,
        wheel_radius_over_axle: 1.1 * TRUTH_62.wheel_radius_over_axle,
    };
    let mut law =
        DynamicRegulator::new(gains, DynamicVariant::Adaptive, true, est, TRUTH_62, 1000.0);
    let at = |rho| DynamicState {
        polar: Polar {
            rho,
            phi: 0.3,
            beta: 0.2,
        },
        v: 0.5,
        omega: -0.1,
    };
    // Inside: the law still acts, the estimates do not move although their rates are not zero.
    let out = law.step(at(0.005));
    assert!(
        out.rates.mass != 0.0 && out.rates.wheel_radius != 0.0,
        "{out:?}"
    );
    assert!(out.tau_r.is_finite() && out.tau_r != 0.0);
    assert_eq!(law.estimate(), est);
    // At and beyond the edge they move by one Euler step of their rates.
    let out = law.step(at(0.01));
    let e = law.estimate();
    assert_eq!(e.mass, est.mass + 1e-3 * out.rates.mass);
    assert_eq!(
        e.wheel_radius,
        est.wheel_radius + 1e-3 * out.rates.wheel_radius
    );
}

// SPEC §7.3: the smooth projection never increases the composite V's derivative, at random
// states with the estimates on, in and just inside the boundary layer, whenever the true
// parameters lie in the bounds' inner set; with the truth outside the bounds it can (the
// assumption is needed).

const LAYER: f64 = 0.1;

fn bound(parameter: Parameter, lo: f64, hi: f64) -> ParameterBound {
    ParameterBound::new(parameter, lo, hi, LAYER).unwrap()
}

/// An estimate on a bound, in the boundary layer, or just inside the inner set, on either side.
fn near_the_boundary(rng: &mut Rng, b: &ParameterBound) -> f64 {
    let (c, r, a) = (0.5 * (b.lo + b.hi), 0.5 * (b.hi - b.lo), 1.0 - LAYER);
    let side = if rng.unit() < 0.5 { -1.0 } else { 1.0 };
    let u = match rng.below(4) {
        0 => 1.0,
        // f uniform in (0, 1): |θ − c|/r = sqrt(a² + f (1 − a²)).
        1 | 2 => (a * a + rng.range(0.0, 1.0) * (1.0 - a * a)).sqrt(),
        _ => a * (1.0 - 1e-3 * rng.unit()),
    };
    c + side * r * u
}

/// The closed-loop field at a point, the law's closed-form V' and the projection's term.
type ProjectedField<const N: usize> = ([f64; N], f64, f64);

/// One law's check: `field` gives, at a random point x (estimates placed by
/// `near_the_boundary`), the closed-loop vector field with the projected estimate rates, the
/// unprojected closed form V' and the projection's own term Σ w_i θ̃_i (Proj_i − τ_i).
/// Asserts the identity V' = closed form + projection term at every point (a finite difference of
/// V along the field); returns how many points had the projection strictly lower V', and at how
/// many it raised V' above the unprojected law's.
fn projected_derivative_check<const N: usize>(
    what: &str,
    samples: usize,
    point: &mut dyn FnMut(&mut Rng) -> [f64; N],
    field: &dyn Fn(&[f64; N]) -> ProjectedField<N>,
    v: &dyn Fn(&[f64; N]) -> f64,
    seed: u64,
) -> (usize, usize) {
    let mut rng = Rng::new(seed);
    let (mut lowered, mut raised) = (0, 0);
    for _ in 0..samples {
        let x0 = point(&mut rng);
        let (f, closed, correction) = field(&x0);
        let h = step_for(&f, &x0);
        let fd = rate_along(&v, &f, &x0, h);
        // V is quadratic along the line, so the difference has no truncation error, only the
        // rounding of V over the step: with the estimates on a bound, far from the truth, V is
        // large (6.1's γ1 is 1.6e8) and that floor exceeds 1e-6 of the terms.
        let rounding = 64.0 * f64::EPSILON * v(&x0).abs() / h;
        let scale = term_scale(v, &f, &x0, h).max(rounding * 1e6);
        assert!(
            agrees(fd, closed + correction, scale),
            "{what} at {x0:?}: fd {fd}, closed form {closed} + projection term {correction} (scale {scale}, h {h})"
        );
        // Raised: the projection's term positive, or the measured V' above the law's own.
        if correction > 0.0 || fd > closed + 1e-6 * scale.max(closed.abs()) {
            raised += 1;
        }
        lowered += (correction < 0.0) as usize;
    }
    (lowered, raised)
}

/// The kinematic law (6.1) with bounds on η = (1/R, L/R); `truth` is the robot.
fn kinematic_projection(truth: WheelGeometry, seed: u64) -> (usize, usize) {
    // R in [60, 250], L in [100, 800]: 6.1's truth (100, 500) is deep inside.
    let bounds = [
        bound(Parameter::InverseWheelRadius, 1.0 / 250.0, 1.0 / 60.0),
        bound(Parameter::AxleOverWheelRadius, 100.0 / 250.0, 800.0 / 60.0),
    ];
    let make = |x: &[f64; 5]| {
        let mut law = KinematicRegulator::new(
            gains_61(),
            KinematicVariant::Adaptive,
            R61_EST,
            truth,
            1000.0,
        )
        .with_projection(Projection::new([Some(bounds[0]), Some(bounds[1])], true));
        law.set_eta_hat(Vector2::new(x[3], x[4]));
        law
    };
    let polar = |x: &[f64; 5]| Polar {
        rho: x[0],
        phi: x[1],
        beta: x[2],
    };
    let eta = truth.eta();
    let gamma = gains_61().gamma;
    let field = |x: &[f64; 5]| {
        let law = make(x);
        let q = polar(x);
        let out = law.evaluate(q, None);
        let rate = out.eta_hat_rate;
        let projected = law.projected_rate(rate);
        let nu = truth.wheel_radius * x[3] * out.nu_d;
        let omega = truth.wheel_radius / truth.axle_length * x[4] * out.omega_d;
        let (s, c) = q.beta.sin_cos();
        let f = [
            -nu * c,
            nu * s / q.rho,
            nu * s / q.rho - omega,
            projected.x,
            projected.y,
        ];
        let correction = gamma.x / eta.x * (x[3] - eta.x) * (projected.x - rate.x)
            + gamma.y / eta.y * (x[4] - eta.y) * (projected.y - rate.y);
        (f, law.lyapunov_rate(q, None), correction)
    };
    let v = |x: &[f64; 5]| make(x).lyapunov(polar(x), truth);
    let mut point = |rng: &mut Rng| {
        [
            rng.range(1.0, 400.0),
            rng.range(-PI, PI),
            rng.range(-PI, PI),
            near_the_boundary(rng, &bounds[0]),
            near_the_boundary(rng, &bounds[1]),
        ]
    };
    projected_derivative_check("kinematic", SAMPLES, &mut point, &field, &v, seed)
}

/// The dynamic law (6.2, or 6.3 with `actuator`) with bounds on (m, I[, R, R/L]).
fn dynamic_projection(actuator: bool, truth: DynamicParams, seed: u64) -> (usize, usize) {
    let bounds = [
        bound(Parameter::Mass, 2.0, 50.0),
        bound(Parameter::Inertia, 0.2, 5.0),
        bound(Parameter::WheelRadius, 50.0, 200.0),
        bound(Parameter::WheelRadiusOverAxle, 0.1, 0.4),
    ];
    let gains = gains_62(actuator);
    let projection = Projection::new(
        if actuator {
            bounds.map(Some)
        } else {
            [Some(bounds[0]), Some(bounds[1]), None, None]
        },
        true,
    );
    let make = |x: &[f64; 9]| {
        let est = DynamicParams {
            mass: x[5],
            inertia: x[6],
            wheel_radius: x[7],
            wheel_radius_over_axle: x[8],
        };
        DynamicRegulator::new(
            gains,
            DynamicVariant::Adaptive,
            actuator,
            est,
            truth,
            1000.0,
        )
        .with_projection(projection)
    };
    let state = |x: &[f64; 9]| DynamicState {
        polar: Polar {
            rho: x[0],
            phi: x[1],
            beta: x[2],
        },
        v: x[3],
        omega: x[4],
    };
    let field = |x: &[f64; 9]| {
        let law = make(x);
        let s = state(x);
        let out = law.evaluate(s);
        let p = law.projected_rates(out.rates);
        // The robot applies the true actuator map to the commanded wheel torques.
        let force = (out.tau_r + out.tau_l) / truth.wheel_radius;
        let moment = (out.tau_r - out.tau_l) / (2.0 * truth.wheel_radius_over_axle);
        let (sb, cb) = s.polar.beta.sin_cos();
        let rho = s.polar.rho;
        let f = [
            -rho * s.v * cb,
            s.v * sb,
            s.v * sb - s.omega,
            s.v * s.v * cb + force / (rho * truth.mass),
            moment / truth.inertia,
            p.mass,
            p.inertia,
            p.wheel_radius,
            p.wheel_radius_over_axle,
        ];
        let r = out.rates;
        let mut correction = gains.gamma_d.x * (x[5] - truth.mass) * (p.mass - r.mass)
            + gains.gamma_d.y * (x[6] - truth.inertia) * (p.inertia - r.inertia);
        if actuator {
            correction += gains.gamma_a.x / truth.wheel_radius
                * (x[7] - truth.wheel_radius)
                * (p.wheel_radius - r.wheel_radius)
                + gains.gamma_a.y / truth.wheel_radius_over_axle
                    * (x[8] - truth.wheel_radius_over_axle)
                    * (p.wheel_radius_over_axle - r.wheel_radius_over_axle);
        }
        (f, law.lyapunov_rate(s), correction)
    };
    let v = |x: &[f64; 9]| make(x).lyapunov(state(x), truth);
    let mut point = |rng: &mut Rng| {
        [
            rng.range(0.5, 40.0),
            rng.range(-PI, PI),
            rng.range(-PI, PI),
            rng.range(-2.0, 2.0),
            rng.range(-3.0, 3.0),
            near_the_boundary(rng, &bounds[0]),
            near_the_boundary(rng, &bounds[1]),
            if actuator {
                near_the_boundary(rng, &bounds[2])
            } else {
                truth.wheel_radius
            },
            if actuator {
                near_the_boundary(rng, &bounds[3])
            } else {
                truth.wheel_radius_over_axle
            },
        ]
    };
    let what = if actuator {
        "dynamic_actuator"
    } else {
        "dynamic"
    };
    projected_derivative_check(what, SAMPLES, &mut point, &field, &v, seed)
}

#[test]
fn the_projection_never_raises_the_lyapunov_derivative_on_or_near_the_bounds() {
    // The estimates sit on or next to a bound at every point: about half the law's rates point
    // outward there and are curtailed.
    let checks = [
        ("kinematic", kinematic_projection(R61, 71)),
        ("dynamic", dynamic_projection(false, TRUTH_62, 72)),
        ("dynamic_actuator", dynamic_projection(true, TRUTH_62, 73)),
    ];
    for (what, (lowered, raised)) in checks {
        assert_eq!(
            raised, 0,
            "{what}: the projection raised V' at {raised} points"
        );
        assert!(
            lowered > SAMPLES / 5,
            "{what}: the projection acted at only {lowered} of {SAMPLES} points"
        );
    }
}

#[test]
fn with_the_truth_outside_the_bounds_the_projection_can_raise_the_lyapunov_derivative() {
    // The negative control of the argument's assumption: robots heavier than the upper bound on
    // m̂ (50) and with a wheel radius below the lower bound on 1/R̂'s range. An estimate held at
    // the bound while the law pushes it toward the truth makes θ̃ (Proj − τ) positive.
    let heavy = DynamicParams {
        mass: 80.0,
        ..TRUTH_62
    };
    let (_, raised) = dynamic_projection(false, heavy, 74);
    assert!(
        raised > 0,
        "dynamic: V' never rose with the truth outside the bounds"
    );
    let small_wheels = WheelGeometry {
        wheel_radius: 40.0,
        axle_length: 200.0,
    };
    let (_, raised) = kinematic_projection(small_wheels, 75);
    assert!(
        raised > 0,
        "kinematic: V' never rose with the truth outside the bounds"
    );
}
