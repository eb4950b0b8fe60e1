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
