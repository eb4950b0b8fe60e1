//! The motion shaper: a target speed reached within limits on speed, acceleration and jerk.
//!
//! # Overview
//!
//! [`Shaper`] shapes the two speeds of a unicycle, the forward speed v and the yaw rate ω, each
//! on its own [`Axis`]: given a target, every [`step`](Shaper::step) of one sampling period
//! returns the speed and acceleration to follow now. Every controlled stop of the plant uses it
//! (a target of zero), and so does the reference generator of velocity commands.
//!
//! Each axis follows the time-optimal jerk-limited profile from its current speed and
//! acceleration to the target at zero acceleration (three phases: jerk ±J to a peak
//! acceleration, a hold at it, jerk ∓J back to zero), re-planned every step from where the last
//! step left it and sampled one period ahead. So, exactly and in every step:
//!
//! * |v| never exceeds the speed limit once within it (the target is clamped to it), |a| ≤ A,
//!   and |Δa| ≤ J·dt between two steps;
//! * the target is never overshot: the last phase brings the acceleration to zero exactly as the
//!   speed reaches the target. (Only a target moved, mid-course, inside the speed that the
//!   acceleration still adds while the jerk limit brings it to zero — `v + a|a|/(2J)` — is
//!   passed, and by no more than that: no jerk-limited motion can do better.)
//! * a stop never reverses the sign of the speed, and a target of the other sign is reached
//!   through a stop at zero: the speed passes zero with zero acceleration;
//! * the arrival is smooth: the speed is set to the target and the acceleration to zero once
//!   the profile ends within the step.
//!
//! # Why sampled continuous profiles
//!
//! A discrete rate limiter that clamps the acceleration, then the jerk, each cycle (the way
//! several robot drivers do) overshoots its target or ends with a reversal when it stops,
//! because it cannot see how much speed it will still gain while its acceleration ramps back to
//! zero. Planning the whole profile each step sees it; and since the rest of a time-optimal
//! profile is the time-optimal profile from where it has got to, re-planning every step
//! follows one profile and never drifts. The samples lie on a continuous curve that keeps the
//! limits everywhere, so they keep them too. A step costs a few floating-point operations and
//! allocates nothing.

/// The limits of one axis (speed, acceleration, jerk; in the scenario's units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisLimits {
    /// Largest |speed|.
    pub speed: f64,
    /// Largest |acceleration|.
    pub accel: f64,
    /// Largest |jerk|.
    pub jerk: f64,
}

impl AxisLimits {
    /// Whether every limit is finite and positive.
    pub fn is_valid(&self) -> bool {
        [self.speed, self.accel, self.jerk]
            .iter()
            .all(|x| x.is_finite() && *x > 0.0)
    }

    /// The distance (or angle) of a stop from speed `v` at zero acceleration, with the profile
    /// of [`Axis`]: `v²/(2A) + |v|·A/(2J)` when A is reached, less when it is not.
    pub fn stop_distance(&self, v: f64) -> f64 {
        let v = v.abs();
        let (a, j) = (self.accel, self.jerk);
        if v * j >= a * a {
            v * v / (2.0 * a) + v * a / (2.0 * j)
        } else {
            // Triangular: the peak deceleration √(vJ) is below A; the time is 2√(v/J).
            v * (v / j).sqrt()
        }
    }
}

/// One shaped axis: its speed and acceleration now.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Axis {
    /// Speed.
    pub v: f64,
    /// Acceleration.
    pub a: f64,
}

/// A phase of constant jerk.
#[derive(Debug, Clone, Copy)]
struct Phase {
    jerk: f64,
    duration: f64,
}

impl Axis {
    /// An axis at speed `v`, not accelerating.
    pub fn at(v: f64) -> Axis {
        Axis { v, a: 0.0 }
    }

    /// One period `dt` toward `target` within `lim`; returns the new state. A non-finite target
    /// or state, or invalid limits, leave the axis where it is (the caller checks its inputs:
    /// this never makes a step up).
    pub fn step(&mut self, target: f64, lim: &AxisLimits, dt: f64) -> Axis {
        if !(target.is_finite()
            && self.v.is_finite()
            && self.a.is_finite()
            && lim.is_valid()
            && dt.is_finite()
            && dt > 0.0)
        {
            return *self;
        }
        let mut target = target.clamp(-lim.speed, lim.speed);
        // A target beyond zero is reached through a stop at zero: no reversal at speed.
        if self.v != 0.0 && target != 0.0 && target.signum() != self.v.signum() {
            target = 0.0;
        }
        let phases = plan(self.v, self.a, target, lim);
        let total: f64 = phases.iter().map(|p| p.duration).sum();
        if dt >= total {
            *self = Axis { v: target, a: 0.0 };
            return *self;
        }
        let (mut v, mut a, mut left) = (self.v, self.a, dt);
        for p in phases {
            let t = p.duration.min(left);
            v += a * t + 0.5 * p.jerk * t * t;
            a += p.jerk * t;
            left -= t;
            if left <= 0.0 {
                break;
            }
        }
        // On the curve up to rounding: keep the limit exact; a profile that ends within a
        // rounding error of this step has arrived (rounding must not carry it past the target).
        a = a.clamp(-lim.accel, lim.accel);
        let eps = 1e-12 * (lim.speed + lim.accel * dt);
        let crossed = (v - target) * (self.v - target) < 0.0;
        let ending = a.abs() <= lim.jerk * dt;
        if total - dt <= 1e-9 * dt || (crossed && ending && (v - target).abs() <= eps) {
            *self = Axis { v: target, a: 0.0 };
            return *self;
        }
        // A speed past zero by a rounding error (a target moved beyond zero just as a stop
        // ends, where v + a|a|/(2J) is zero) is zero: the sign never reverses between steps.
        let v = if v * self.v < 0.0 && v.abs() <= eps {
            0.0
        } else {
            v
        };
        *self = Axis { v, a };
        *self
    }
}

/// The time-optimal profile from (v0, a0) to (target, 0): up to three phases of constant jerk.
fn plan(v0: f64, a0: f64, target: f64, lim: &AxisLimits) -> [Phase; 3] {
    let (acc, jerk) = (lim.accel, lim.jerk);
    let none = Phase {
        jerk: 0.0,
        duration: 0.0,
    };
    // The speed reached if the acceleration is brought to zero now, at full jerk.
    let v_stop = v0 + a0 * a0.abs() / (2.0 * jerk);
    let gap = target - v_stop;
    if gap.abs() <= 1e-12 * (1.0 + target.abs()) {
        return [
            Phase {
                jerk: -a0.signum() * jerk,
                duration: a0.abs() / jerk,
            },
            none,
            none,
        ];
    }
    // Mirrored so that the speed must rise.
    let s = gap.signum();
    let (a0m, dv) = (s * a0, s * (target - v0));
    let peak = (jerk * dv + 0.5 * a0m * a0m).max(0.0).sqrt().min(acc);
    let j1 = if peak >= a0m { jerk } else { -jerk };
    let t1 = (peak - a0m).abs() / jerk;
    let gained1 = (peak * peak - a0m * a0m) / (2.0 * j1);
    let gained3 = peak * peak / (2.0 * jerk);
    let t2 = if peak > 0.0 {
        ((dv - gained1 - gained3) / peak).max(0.0)
    } else {
        0.0
    };
    [
        Phase {
            jerk: s * j1,
            duration: t1,
        },
        Phase {
            jerk: 0.0,
            duration: t2,
        },
        Phase {
            jerk: -s * jerk,
            duration: peak / jerk,
        },
    ]
}

/// The limits of both speeds of a unicycle (`[motion]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLimits {
    /// Forward speed v.
    pub linear: AxisLimits,
    /// Yaw rate ω.
    pub angular: AxisLimits,
}

/// Both speeds of a unicycle, shaped. See the [module docs](self).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shaper {
    limits: MotionLimits,
    /// Forward speed and acceleration.
    pub linear: Axis,
    /// Yaw rate and angular acceleration.
    pub angular: Axis,
}

impl Shaper {
    /// A shaper at speeds (v, ω), not accelerating.
    pub fn new(limits: MotionLimits, v: f64, omega: f64) -> Self {
        Shaper {
            limits,
            linear: Axis::at(v),
            angular: Axis::at(omega),
        }
    }

    pub fn limits(&self) -> &MotionLimits {
        &self.limits
    }

    /// One period `dt` toward (v, ω); returns the shaped (v, ω).
    pub fn step(&mut self, v: f64, omega: f64, dt: f64) -> (f64, f64) {
        let l = self.linear.step(v, &self.limits.linear, dt);
        let w = self.angular.step(omega, &self.limits.angular, dt);
        (l.v, w.v)
    }

    /// Whether both speeds have reached zero, not accelerating.
    pub fn at_rest(&self) -> bool {
        self.linear == Axis::default() && self.angular == Axis::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIM: AxisLimits = AxisLimits {
        speed: 0.5,
        accel: 1.0,
        jerk: 5.0,
    };

    /// Runs `axis` toward `target` until it is there (at most `n` steps); every step checked:
    /// the limits, no overshoot beyond what the starting acceleration forces, no reversal.
    fn run(mut axis: Axis, target: f64, lim: &AxisLimits, dt: f64, n: usize) -> (usize, f64) {
        let v0 = axis.v;
        let v_stop = axis.v + axis.a * axis.a.abs() / (2.0 * lim.jerk);
        let mut travelled = 0.0;
        for k in 0..n {
            let before = axis;
            let now = axis.step(target, lim, dt);
            travelled += 0.5 * (before.v + now.v) * dt;
            let tol = 1e-9;
            assert!(now.a.abs() <= lim.accel * (1.0 + tol), "step {k}: {now:?}");
            assert!(
                (now.a - before.a).abs() <= lim.jerk * dt * (1.0 + tol),
                "step {k}: jerk {}",
                (now.a - before.a) / dt
            );
            if before.v.abs() <= lim.speed {
                assert!(now.v.abs() <= lim.speed * (1.0 + tol), "step {k}: {now:?}");
            }
            let goal = target.clamp(-lim.speed, lim.speed);
            let tol = 1e-9 * (1.0 + goal.abs());
            if v0 <= goal {
                assert!(
                    now.v <= goal.max(v_stop) + tol,
                    "step {k}: overshoot {now:?}"
                );
            } else {
                assert!(
                    now.v >= goal.min(v_stop) - tol,
                    "step {k}: overshoot {now:?}"
                );
            }
            if goal == 0.0 {
                assert!(now.v * v0 >= 0.0, "step {k}: reversal {now:?}");
            }
            if now == (Axis { v: goal, a: 0.0 }) {
                return (k + 1, travelled);
            }
        }
        panic!("not there after {n} steps: {axis:?}");
    }

    #[test]
    fn a_stop_keeps_every_limit_in_every_step_never_reverses_and_travels_its_bound() {
        for &dt in &[1e-3, 1e-4, 5e-3, 0.02] {
            for &v in &[0.5, 0.3, 0.05, 0.001, -0.4] {
                let (_, d) = run(Axis::at(v), 0.0, &LIM, dt, 100_000);
                let bound = LIM.stop_distance(v);
                // The samples' trapezoid rule against the continuous profile's distance.
                assert!(
                    (d.abs() - bound).abs() <= 0.02 * bound + LIM.speed * dt,
                    "v {v} dt {dt}: {d} vs {bound}"
                );
            }
        }
    }

    #[test]
    fn any_target_from_any_reachable_state_is_met_exactly_without_overshoot() {
        let mut rng = 0x1234_5678_9abc_def0u64;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..2000 {
            let lim = AxisLimits {
                speed: 0.1 + next(),
                accel: 0.1 + 3.0 * next(),
                jerk: 0.5 + 20.0 * next(),
            };
            let dt = [1e-3, 1e-4, 2e-3][(next() * 3.0) as usize % 3];
            // A state the shaper itself reached on the way to an earlier target.
            let mut axis = Axis::at((next() - 0.5) * lim.speed);
            let first = (next() - 0.5) * 2.0 * lim.speed;
            for _ in 0..(next() * 300.0) as usize {
                axis.step(first, &lim, dt);
            }
            let target = (next() - 0.5) * 3.0 * lim.speed;
            let same_side = axis.v * target >= 0.0;
            if same_side {
                run(axis, target, &lim, dt, 1_000_000);
            } else {
                // Through zero: first a stop there, then the target.
                let (_, _) = run(axis, 0.0, &lim, dt, 1_000_000);
            }
        }
    }

    #[test]
    fn a_target_of_the_other_sign_is_reached_through_a_stop_at_zero() {
        let mut axis = Axis::at(0.4);
        let mut crossed_at = None;
        for k in 0..20_000 {
            let before = axis.v;
            axis.step(-0.4, &LIM, 1e-3);
            if before > 0.0 && axis.v <= 0.0 {
                crossed_at = Some((k, axis));
            }
            if axis == (Axis { v: -0.4, a: 0.0 }) {
                break;
            }
        }
        let (_, at) = crossed_at.expect("it crossed zero");
        assert_eq!(at, Axis { v: 0.0, a: 0.0 }, "at rest when it passed zero");
        assert_eq!(axis, Axis { v: -0.4, a: 0.0 });
    }

    #[test]
    fn a_target_moved_past_zero_as_a_stop_ends_never_reverses_by_rounding() {
        // One step before a stop at zero ends, the target moves to the speed's own side: the
        // profile first brings the acceleration to zero, at v + a|a|/(2J) = 0 exactly, which
        // rounding put at +2.9e-18.
        let lim = AxisLimits {
            speed: 0.9530815737201932,
            accel: 3.8859755007921915,
            jerk: 51.09320695414983,
        };
        let mut axis = Axis {
            v: -0.000408745655633196,
            a: 0.20437282781659938,
        };
        let mut prev = axis.v;
        for _ in 0..1000 {
            let now = axis.step(-0.9624238159695411, &lim, 0.004);
            assert!(now.v * prev >= 0.0, "{prev} -> {now:?}");
            prev = now.v;
        }
        assert_eq!(axis, Axis::at(-0.9530815737201932));
    }

    #[test]
    fn nothing_is_made_up_from_bad_inputs() {
        let mut axis = Axis::at(0.2);
        assert_eq!(axis.step(f64::NAN, &LIM, 1e-3), Axis::at(0.2));
        let bad = AxisLimits { jerk: 0.0, ..LIM };
        assert_eq!(axis.step(0.0, &bad, 1e-3), Axis::at(0.2));
        assert_eq!(axis.step(0.0, &LIM, 0.0), Axis::at(0.2));
    }

    #[test]
    fn the_stop_distance_is_the_profiles() {
        // Trapezoid: v²/(2A) + vA/(2J).
        assert!((LIM.stop_distance(0.5) - (0.125 + 0.05)).abs() < 1e-15);
        // Triangle (v J < A²): v·√(v/J).
        let v = 0.1;
        assert!((LIM.stop_distance(v) - v * (v / 5.0f64).sqrt()).abs() < 1e-15);
    }
}
