//! The reference generator of velocity commands (SPEC §11), judged on what the wheels would
//! see: the sampled speeds themselves. Their first and second differences are the acceleration
//! and jerk a speed limiter of the kind diff_drive_controller uses measures, so the three
//! failures reported against such limiters are each a named test here, with a replica of the
//! reported limiter as the negative control that shows the check catches the failure.

mod common;

use common::repo_path;
use rtdrive_control::scenario::{CommandSection, MotionSection, Scenario, Variant};
use rtdrive_control::shaper::{AxisLimits, MotionLimits};
use rtdrive_control::sim;
use rtdrive_control::velocity::{Start, Twist, VelocityReference};
use rtdrive_testkit::Rng;

/// Relative slack for floating-point rounding in the limit checks.
const TOL: f64 = 1e-9;

/// One axis's samples, checked against its limits at every cycle: |v| ≤ V, |Δv| ≤ A·dt,
/// |Δ²v| ≤ J·dt², as measured from the samples alone. Returns the first violation.
fn check_samples(v: &[f64], lim: &AxisLimits, dt: f64) -> Result<(), String> {
    for (k, x) in v.iter().enumerate() {
        if x.abs() > lim.speed * (1.0 + TOL) {
            return Err(format!("cycle {k}: speed {x} beyond {}", lim.speed));
        }
    }
    for (k, w) in v.windows(2).enumerate() {
        let a = (w[1] - w[0]) / dt;
        if a.abs() > lim.accel * (1.0 + TOL) + TOL {
            return Err(format!("cycle {k}: acceleration {a} beyond {}", lim.accel));
        }
    }
    for (k, w) in v.windows(3).enumerate() {
        let j = (w[2] - 2.0 * w[1] + w[0]) / (dt * dt);
        if j.abs() > lim.jerk * (1.0 + 1e-6) + 1e-12 / (dt * dt) {
            return Err(format!("cycle {k}: jerk {j} beyond {}", lim.jerk));
        }
    }
    Ok(())
}

/// Whether any two successive samples have opposite signs (a reversal of the motion).
fn reversal(v: &[f64]) -> Option<usize> {
    v.windows(2).position(|w| w[0] * w[1] < 0.0)
}

fn axis_limits(speed: f64, accel: f64, jerk: f64) -> AxisLimits {
    AxisLimits { speed, accel, jerk }
}

fn generator(limits: MotionLimits, dt: f64, timeout: f64) -> VelocityReference {
    let mut g = VelocityReference::new(limits, dt, timeout).unwrap();
    g.begin(&Start {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
        v: 0.0,
        omega: 0.0,
    })
    .unwrap();
    g
}

/// `n` cycles of a held command from rest: the linear speeds.
fn held_step(lim: AxisLimits, dt: f64, target: f64, n: usize) -> Vec<f64> {
    let limits = MotionLimits {
        linear: lim,
        angular: lim,
    };
    let mut g = generator(limits, dt, 0.0);
    g.command(Twist {
        v: target,
        omega: 0.0,
    })
    .unwrap();
    (0..n).map(|_| g.step().v).collect()
}

/// A replica of the speed limiter diff_drive_controller used (velocity, acceleration and jerk
/// clamped in turn against the previous outputs), with the reported defects as switches.
#[derive(Clone, Copy)]
struct ReplicaLimiter {
    lim: AxisLimits,
    /// ros2_controllers #242: the acceleration baseline is the previous *command*.
    baseline_is_command: bool,
    /// control_toolbox #240: the jerk bound computed with 2·dt² instead of dt².
    jerk_factor: f64,
    use_jerk: bool,
}

impl ReplicaLimiter {
    fn run(&self, commands: &[f64], dt: f64) -> Vec<f64> {
        let (mut v0, mut v1, mut last_cmd) = (0.0f64, 0.0f64, 0.0f64);
        let mut out = Vec::with_capacity(commands.len() + 1);
        out.push(0.0); // from rest
        for &cmd in commands {
            let base = if self.baseline_is_command {
                last_cmd
            } else {
                v0
            };
            let mut v = cmd;
            if self.use_jerk {
                let (dv, dv0) = (v - v0, v0 - v1);
                let dt2 = self.jerk_factor * dt * dt;
                let da = (dv - dv0).clamp(-self.lim.jerk * dt2, self.lim.jerk * dt2);
                v = v0 + dv0 + da;
            }
            v = base + (v - base).clamp(-self.lim.accel * dt, self.lim.accel * dt);
            v = v.clamp(-self.lim.speed, self.lim.speed);
            last_cmd = cmd;
            v1 = v0;
            v0 = v;
            out.push(v);
        }
        out
    }
}

const LIM: AxisLimits = AxisLimits {
    speed: 1.0,
    accel: 0.5,
    jerk: 2.0,
};

/// ros2_controllers #242: "the acceleration limiting is only applied for one frame" — a step
/// from 0 to 1 m/s went 0 → 0.001 → 1.0.
#[test]
fn the_acceleration_limit_acts_in_every_cycle_of_a_step_not_for_one_cycle_only() {
    let dt = 1e-3;
    let n = 4000;
    let v = held_step(LIM, dt, 1.0, n);
    check_samples(&v, &LIM, dt).unwrap();
    // The profile the limits allow: 1/A + A/J = 2.25 s to 1 m/s, and not a cycle sooner.
    let reached = v.iter().position(|&x| x == 1.0).expect("reached");
    let allowed = LIM.speed / LIM.accel + LIM.accel / LIM.jerk;
    assert!(
        (reached as f64 * dt - allowed).abs() <= 2.0 * dt,
        "reached at {} s, the limits allow {allowed} s",
        reached as f64 * dt
    );
    // Negative control: the reported limiter fails the same check at its second cycle.
    let replica = ReplicaLimiter {
        lim: LIM,
        baseline_is_command: true,
        jerk_factor: 1.0,
        use_jerk: false,
    };
    let bad = replica.run(&vec![1.0; n], dt);
    let e = check_samples(&bad, &LIM, dt).unwrap_err();
    assert!(e.starts_with("cycle 1: acceleration"), "{e}");
}

/// ros_controllers #359: "with a low jerk limit set the robot goes backward a bit after
/// stopping".
#[test]
fn stopping_under_the_jerk_limit_never_drives_the_robot_backwards() {
    let dt = 1e-3;
    for &(cruise, stop_after) in &[(1.0, 4000), (0.6, 700), (0.05, 150), (1.0, 1200)] {
        // Up to `cruise` (stopped mid-acceleration for the shorter ones), then a zero command.
        let limits = MotionLimits {
            linear: LIM,
            angular: LIM,
        };
        let mut g = generator(limits, dt, 0.0);
        g.command(Twist {
            v: cruise,
            omega: -cruise,
        })
        .unwrap();
        let mut v = Vec::new();
        let mut w = Vec::new();
        for k in 0..stop_after + 6000 {
            if k == stop_after {
                g.command(Twist::ZERO).unwrap();
            }
            let r = g.step();
            v.push(r.v);
            w.push(r.omega);
        }
        for s in [&v, &w] {
            check_samples(s, &LIM, dt).unwrap();
            assert_eq!(reversal(s), None, "cruise {cruise}, stop at {stop_after}");
            assert_eq!(*s.last().unwrap(), 0.0, "at rest");
        }
        assert!(g.at_rest());
    }
    // Negative control: the reported limiter (jerk clamped on the second difference of the
    // outputs) goes backwards when it stops from 1 m/s.
    let replica = ReplicaLimiter {
        lim: LIM,
        baseline_is_command: false,
        jerk_factor: 1.0,
        use_jerk: true,
    };
    let mut commands = vec![1.0; 4000];
    commands.extend(vec![0.0; 6000]);
    let bad = replica.run(&commands, dt);
    assert!(reversal(&bad).is_some(), "the replica reverses");
}

/// control_toolbox #240: "the jerk reaches 40 m/s³ (2 times the configured limit)".
#[test]
fn the_jerk_stays_within_its_limit_not_twice_it() {
    for &dt in &[1e-3, 2e-3, 1e-4] {
        let n = (6.0 / dt) as usize;
        for &target in &[1.0, 0.2, -0.7, 0.01] {
            let v = held_step(LIM, dt, target, n);
            check_samples(&v, &LIM, dt).unwrap();
            // The jerk does reach its limit (the profile is time-optimal), exactly.
            let peak = v
                .windows(3)
                .map(|w| ((w[2] - 2.0 * w[1] + w[0]) / (dt * dt)).abs())
                .fold(0.0, f64::max);
            assert!(
                peak > 0.9 * LIM.jerk && peak <= LIM.jerk * (1.0 + 1e-6) + 1e-12 / (dt * dt),
                "dt {dt} target {target}: peak jerk {peak}"
            );
            // And the target is met without overshoot.
            let beyond = v.iter().any(|&x| (x - target) * target.signum() > 1e-12);
            assert!(!beyond, "dt {dt} target {target}: overshoot");
            assert_eq!(*v.last().unwrap(), target);
        }
    }
    // Negative control: the factor-2 limiter reaches twice the jerk limit.
    let dt = 1e-3;
    let replica = ReplicaLimiter {
        lim: LIM,
        baseline_is_command: false,
        jerk_factor: 2.0,
        use_jerk: true,
    };
    let bad = replica.run(&vec![1.0; 4000], dt);
    let e = check_samples(&bad, &LIM, dt).unwrap_err();
    assert!(e.contains("jerk"), "{e}");
    // While its acceleration ramps up (the first 0.1 s; it also jerks hard on arrival).
    let peak = bad[..100]
        .windows(3)
        .map(|w| ((w[2] - 2.0 * w[1] + w[0]) / (dt * dt)).abs())
        .fold(0.0, f64::max);
    assert!((peak / LIM.jerk - 2.0).abs() < 0.01, "replica peak {peak}");
}

/// Random command streams (10–50 Hz, random twists, some beyond the limits, some reversing,
/// pauses longer than the timeout), random limits and rates: in every cycle, on both axes,
/// every limit holds, no two samples have opposite signs without a stop at zero between them,
/// and while one target is held the speed never passes it by more than the acceleration at the
/// time it was set forces (`v + a|a|/(2J)`, zero from any steady state).
#[test]
fn random_command_streams_keep_every_limit_in_every_cycle() {
    let mut rng = Rng::new(0x5eed_0022);
    for case in 0..300 {
        let lin = axis_limits(
            rng.range(0.1, 2.0),
            rng.range(0.1, 3.0),
            rng.range(0.5, 30.0),
        );
        let ang = axis_limits(
            rng.range(0.2, 3.0),
            rng.range(0.2, 6.0),
            rng.range(1.0, 60.0),
        );
        let limits = MotionLimits {
            linear: lin,
            angular: ang,
        };
        let dt = *rng.pick(&[1e-3, 5e-4, 2e-3, 4e-3]);
        let timeout = *rng.pick(&[0.0, 0.1, 0.5]);
        let mut g = generator(limits, dt, timeout);
        let steps = (8.0 / dt) as usize;
        let mut next_cmd = 0usize;
        let (mut v, mut w) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
        // The target in force and the bound on passing it, per axis.
        let mut held = [(0.0f64, 0.0f64, 0.0f64); 2];
        let mut targets = (f64::NAN, f64::NAN);
        for k in 0..steps {
            if k == next_cmd {
                let burst = rng.unit() < 0.1;
                let scale = if rng.unit() < 0.2 { 1.5 } else { 1.0 };
                g.command(Twist {
                    v: rng.sym(scale * lin.speed),
                    omega: rng.sym(scale * ang.speed),
                })
                .unwrap();
                let rate = rng.range(10.0, 50.0);
                // Now and then a pause of a second: the timeout acts.
                let gap = if burst { 1.0 } else { 1.0 / rate };
                next_cmd = k + ((gap / dt).round() as usize).max(1);
            }
            let target = g.target();
            let (lax, aax) = g.axes();
            for (i, (ax, t, l)) in [(lax, target.v, lin), (aax, target.omega, ang)]
                .into_iter()
                .enumerate()
            {
                let prev = if i == 0 { targets.0 } else { targets.1 };
                if t != prev {
                    let goal = t.clamp(-l.speed, l.speed);
                    let v_stop = ax.v + ax.a * ax.a.abs() / (2.0 * l.jerk);
                    // The range it may cover (through zero when the sign differs, which lies
                    // between the speed and the goal then).
                    let lo = ax.v.min(v_stop).min(goal);
                    let hi = ax.v.max(v_stop).max(goal);
                    held[i] = (goal, lo, hi);
                }
            }
            targets = (target.v, target.omega);
            let r = g.step();
            for (i, x) in [r.v, r.omega].into_iter().enumerate() {
                let (_, lo, hi) = held[i];
                let tol = 1e-9 * (1.0 + hi.abs().max(lo.abs()));
                assert!(
                    x >= lo - tol && x <= hi + tol,
                    "case {case} cycle {k} axis {i}: {x} outside [{lo}, {hi}]"
                );
            }
            v.push(r.v);
            w.push(r.omega);
        }
        check_samples(&v, &lin, dt).unwrap_or_else(|e| panic!("case {case} linear: {e}"));
        check_samples(&w, &ang, dt).unwrap_or_else(|e| panic!("case {case} angular: {e}"));
        assert_eq!(reversal(&v), None, "case {case} linear");
        assert_eq!(reversal(&w), None, "case {case} angular");
        let (lax, aax) = g.axes();
        for (ax, l) in [(lax, lin), (aax, ang)] {
            assert!(ax.a.abs() <= l.accel * (1.0 + TOL), "case {case}");
        }
    }
}

/// The generator is deterministic: two runs of one command stream agree bit for bit (what
/// lockstep = sim needs of it).
#[test]
fn one_command_stream_gives_one_reference_bit_for_bit() {
    let limits = MotionLimits {
        linear: LIM,
        angular: axis_limits(1.5, 2.0, 10.0),
    };
    let run = || {
        let mut rng = Rng::new(7);
        let mut g = generator(limits, 1e-3, 0.5);
        let mut out = Vec::new();
        for k in 0..20_000 {
            if k % 40 == 0 {
                g.command(Twist {
                    v: rng.sym(1.0),
                    omega: rng.sym(1.5),
                })
                .unwrap();
            }
            let r = g.step();
            out.push([r.x, r.y, r.theta, r.v, r.omega, r.v_dot, r.omega_dot].map(f64::to_bits));
        }
        out
    };
    assert_eq!(run(), run());
}

// ---- the simulator: the 6.4 law tracking velocity commands at 1 kHz ----

fn velocity_scenario(variant: Variant, commands: Vec<CommandSection>, duration: f64) -> Scenario {
    let text =
        std::fs::read_to_string(repo_path("config/tracking-velocity-commands.toml")).unwrap();
    let mut s: Scenario = toml::from_str(&text).unwrap();
    s.variant = variant;
    s.commands = commands;
    s.duration_s = duration;
    s.cmd_timeout_ms = Some(500.0);
    s.motion = Some(MotionSection {
        v_max: Some(0.5),
        omega_max: Some(1.0),
        accel_max: Some(0.5),
        omega_accel_max: Some(1.0),
        jerk_max: Some(2.5),
        omega_jerk_max: Some(5.0),
    });
    s
}

/// The step of the issue: (0.3 m/s, 0.2 rad/s), commanded at 20 Hz for 5 s, then no more.
fn step_stream() -> Vec<CommandSection> {
    (0..100)
        .map(|i| CommandSection {
            t: i as f64 * 0.05,
            v: 0.3,
            omega: 0.2,
        })
        .collect()
}

/// The time a shaped axis takes from rest to `v` (or from `v` to rest) at zero acceleration.
fn profile_time(l: &AxisLimits, v: f64) -> f64 {
    let v = v.abs();
    if v * l.jerk >= l.accel * l.accel {
        v / l.accel + l.accel / l.jerk
    } else {
        2.0 * (v / l.jerk).sqrt()
    }
}

#[test]
fn a_velocity_step_is_reached_in_the_time_the_limits_allow_and_a_stale_stream_stops_the_robot() {
    // Settling the law adds beyond the shaper's profile: measured 0.000–0.001 s for both
    // variants here (the reference starts at the robot and the law's feedforward carries the
    // shaped acceleration), bounded at 0.05 s.
    const LAW_SETTLING_S: f64 = 0.05;
    for variant in [Variant::Backstepping, Variant::Switching] {
        let setup = velocity_scenario(variant, step_stream(), 8.0)
            .build()
            .unwrap();
        let lim = setup.motion;
        let t_up = profile_time(&lim.linear, 0.3).max(profile_time(&lim.angular, 0.2));
        let t_down = t_up; // the same profile, backwards
        let last = 4.95;
        let timeout = setup.cmd_timeout_s;
        let mut rows = Vec::new();
        let summary = sim::run(&setup, |r| rows.push(*r));
        assert_eq!(summary.diverged_at, None);
        assert_eq!(
            summary.saturated_steps, 0,
            "{variant:?}: within the drive limits"
        );
        let within = |r: &sim::Row| {
            (r.velocity.0 - 0.3).abs() <= 0.02 * 0.3 && (r.velocity.1 - 0.2).abs() <= 0.02 * 0.2
        };
        // Reached: the first sample from which (v, ω) stay within 2 % until the stream ends.
        let streaming: Vec<_> = rows.iter().filter(|r| r.t <= last).collect();
        let from = streaming
            .iter()
            .rposition(|r| !within(r))
            .map_or(0, |i| i + 1);
        let reached = streaming[from].t;
        let shaped = |r: &&sim::Row| {
            let q = r.step.reference.unwrap();
            (q.v - 0.3).abs() <= 0.02 * 0.3 && (q.omega - 0.2).abs() <= 0.02 * 0.2
        };
        let reference_reached = streaming[streaming
            .iter()
            .rposition(|r| !shaped(r))
            .map_or(0, |i| i + 1)]
        .t;
        eprintln!(
            "{variant:?}: within 2 % of (0.3, 0.2) from t = {reached:.3} s, the shaped reference \
             from {reference_reached:.3} s (law settling {:.3} s); the profiles end at {t_up:.3} s",
            reached - reference_reached
        );
        assert!(
            reached <= t_up + LAW_SETTLING_S,
            "{variant:?}: reached at {reached} s, allowed {t_up} + {LAW_SETTLING_S}"
        );
        assert!(
            reached - reference_reached <= LAW_SETTLING_S,
            "{variant:?}: the law settles in {} s",
            reached - reference_reached
        );
        assert!(
            reached >= 0.8 * t_up,
            "{variant:?}: faster than the limits?"
        );
        // Until the timeout the robot keeps going.
        let stale_at = last + timeout;
        let before = rows.iter().filter(|r| r.t > last && r.t < stale_at - 0.01);
        assert!(before.clone().count() > 400);
        for r in before {
            assert!(
                within(r),
                "{variant:?}: slowed before the timeout at {}",
                r.t
            );
        }
        // Then to rest within the timeout plus the shaper's stopping time (plus the settling),
        // never backwards, and it stays there.
        let rest = |r: &sim::Row| r.velocity.0.abs() <= 1e-3 && r.velocity.1.abs() <= 1e-3;
        let settled = rows
            .iter()
            .rposition(|r| !rest(r))
            .map(|i| rows[i + 1].t)
            .expect("it moved");
        eprintln!(
            "{variant:?}: last command {last} s, stale at {stale_at} s, at rest (|v|, |ω| ≤ 1e-3) \
             from {settled:.3} s; timeout + stop allow {:.3} s",
            stale_at + t_down
        );
        assert!(
            settled <= stale_at + t_down + LAW_SETTLING_S,
            "{variant:?}: at rest only from {settled} s"
        );
        // The shaped reference never reverses; the robot, tracking its position, corrects the
        // last of its lag with a creep backwards this small.
        let after: Vec<_> = rows.iter().filter(|r| r.t > stale_at).collect();
        let slowest = after.iter().map(|r| r.velocity.0).fold(0.0, f64::min);
        let backwards: f64 = after.iter().map(|r| r.velocity.0.min(0.0)).sum::<f64>() * 1e-3;
        eprintln!(
            "{variant:?}: after the timeout the robot's slowest v {slowest:.2e} m/s, {:.2e} m \
             backwards in all",
            -backwards
        );
        for r in &after {
            assert!(r.step.reference.unwrap().v >= 0.0, "the reference reversed");
        }
        assert!(slowest >= -1e-3, "{variant:?}: backwards at {slowest} m/s");
        assert!(
            -backwards <= 5e-4,
            "{variant:?}: {} m backwards",
            -backwards
        );
        // The robot stops where the reference stops.
        assert!(summary.final_error < 1e-3, "{}", summary.final_error);
        let r = rows.last().unwrap().step.reference.unwrap();
        assert_eq!((r.v, r.omega), (0.0, 0.0));
    }
}

#[test]
fn the_shipped_velocity_scenario_follows_its_commands() {
    let setup = rtdrive_control::scenario::Scenario::build(
        &toml::from_str(
            &std::fs::read_to_string(repo_path("config/tracking-velocity-commands.toml")).unwrap(),
        )
        .unwrap(),
    )
    .unwrap();
    let mut worst = 0.0f64;
    let summary = sim::run(&setup, |r| worst = worst.max(r.step.error));
    assert_eq!(summary.diverged_at, None);
    assert!(worst < 0.01, "largest tracking error {worst}");
    assert!(summary.final_state.v.abs() < 1e-3, "at rest at the end");
    assert!(summary.switches.is_empty(), "tracked throughout");
}
