//! The reference generator of velocity commands: a stream of twists (v, ω) turned into a
//! reference unicycle that the tracking laws follow.
//!
//! # Overview
//!
//! A local planner, a joystick or a fleet manager commands twists at 10–50 Hz, each valid until
//! the next or a timeout. The tracking laws of SPEC §6 do not take a twist: they take a
//! reference trajectory `(x_r, y_r, θ_r)` with its speeds `(v_r, ω_r)` and their derivatives
//! `(v_r', ω_r')` (v̄' and ω̄' contain them). [`VelocityReference`] makes one, once per control
//! period, with no allocation:
//!
//! 1. the commanded twist is the **target** of the motion [`Shaper`], which reaches it within the
//!    `[motion]` limits on speed, acceleration and jerk, exactly (see [`crate::shaper`]); the
//!    shaped speeds are `v_r`, `ω_r`, the shaper's accelerations are `v_r'`, `ω_r'`;
//! 2. the shaped twist is **integrated** into the reference pose: over each period the speeds are
//!    the cubic Hermite interpolants of their sampled values and accelerations (exact for a
//!    constant-jerk phase), θ_r is their integral in closed form, x_r and y_r by Simpson's rule
//!    (SPEC §11);
//! 3. the pose starts from the robot's **measured** pose (and measured twist, clamped into the
//!    limits) when velocity control begins or resumes after a hold, and from then on evolves from
//!    the shaped twist alone: the measurement never moves the reference, so the law's errors are
//!    the robot's errors against the commanded motion;
//! 4. a command older than the **timeout** becomes a zero target: the reference decelerates along
//!    the shaper and waits, still active, for the next command (0 disables the timeout).
//!
//! # Why a reference, not a speed setpoint
//!
//! A twist fed straight to a speed loop lets the robot drift: nothing brings back the distance
//! lost while it was slow to follow. Tracking the integral of the shaped twist does, with the
//! paper's bounded-torque laws, unchanged. And because the shaped speeds are C¹ (the jerk is
//! bounded), v_r' and ω_r' are continuous, so the laws' torques have no steps when a command
//! changes: an acceleration-limited ramp alone would make v_r' jump and with it τ_v = m(v̄' + …).
//!
//! The generator is advanced by the control period, never by a clock: the offline simulator and
//! the real-time cycle that step it once per period produce the same reference bit for bit.

use crate::shaper::{Axis, MotionLimits, Shaper};
use crate::tracking::ReferenceState;

/// A commanded twist: forward speed and yaw rate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    pub v: f64,
    pub omega: f64,
}

impl Twist {
    pub const ZERO: Twist = Twist { v: 0.0, omega: 0.0 };

    pub fn is_finite(&self) -> bool {
        self.v.is_finite() && self.omega.is_finite()
    }
}

/// A measured pose and twist: where the reference starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub omega: f64,
}

impl Start {
    fn is_finite(&self) -> bool {
        [self.x, self.y, self.theta, self.v, self.omega]
            .iter()
            .all(|c| c.is_finite())
    }
}

/// Longest command timeout, s: beyond an hour it is a typo for "disabled" (0).
pub const MAX_CMD_TIMEOUT_S: f64 = 3600.0;

/// Why a generator could not be made, started or commanded.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum VelocityError {
    #[error("the motion limits must be finite and positive")]
    InvalidLimits,
    #[error("the control period must be finite and positive, got {0}")]
    InvalidPeriod(f64),
    #[error("the command timeout must be in [0, 3600] s (0 disables it), got {0}")]
    InvalidTimeout(f64),
    #[error("a velocity command must be finite, got v = {v}, omega = {omega}")]
    NotFinite { v: f64, omega: f64 },
    #[error("velocity control cannot start from a non-finite measured state")]
    StartNotFinite,
}

/// The reference of velocity commands. See the [module docs](self).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityReference {
    shaper: Shaper,
    dt: f64,
    /// Periods a command stays in force (`None`: no timeout).
    timeout_periods: Option<u64>,
    /// Velocity control is selected (it survives a hold; [`restart`](Self::restart) keeps it).
    engaged: bool,
    /// The pose has been initialised from a measurement since velocity control (re)started.
    started: bool,
    /// Reference pose at the current sample.
    x: f64,
    y: f64,
    theta: f64,
    /// The last command since the start, and the periods it has been in force.
    command: Option<Twist>,
    age: u64,
    /// The last command has timed out (the target is zero until the next one).
    timed_out: bool,
    /// Commands that timed out, over the generator's life.
    timeouts: u64,
}

impl VelocityReference {
    /// A generator (not engaged) shaping within `limits`, advanced every `period_s`, with a
    /// command timeout of `cmd_timeout_s` seconds (0: none). The timeout is counted in periods,
    /// rounded to the nearest (at least one).
    pub fn new(
        limits: MotionLimits,
        period_s: f64,
        cmd_timeout_s: f64,
    ) -> Result<Self, VelocityError> {
        if !(limits.linear.is_valid() && limits.angular.is_valid()) {
            return Err(VelocityError::InvalidLimits);
        }
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(VelocityError::InvalidPeriod(period_s));
        }
        if !(cmd_timeout_s.is_finite() && (0.0..=MAX_CMD_TIMEOUT_S).contains(&cmd_timeout_s)) {
            return Err(VelocityError::InvalidTimeout(cmd_timeout_s));
        }
        let timeout_periods =
            (cmd_timeout_s > 0.0).then(|| ((cmd_timeout_s / period_s).round() as u64).max(1));
        Ok(VelocityReference {
            shaper: Shaper::new(limits, 0.0, 0.0),
            dt: period_s,
            timeout_periods,
            engaged: false,
            started: false,
            x: 0.0,
            y: 0.0,
            theta: 0.0,
            command: None,
            age: 0,
            timed_out: false,
            timeouts: 0,
        })
    }

    pub fn limits(&self) -> &MotionLimits {
        self.shaper.limits()
    }

    pub fn period(&self) -> f64 {
        self.dt
    }

    /// The command timeout in periods (`None`: disabled).
    pub fn timeout_periods(&self) -> Option<u64> {
        self.timeout_periods
    }

    /// Selects velocity control: the next [`begin`](Self::begin) starts the reference.
    pub fn engage(&mut self) {
        if !self.engaged {
            self.engaged = true;
            self.restart();
        }
    }

    /// Leaves velocity control (another reference takes over).
    pub fn disengage(&mut self) {
        self.engaged = false;
        self.restart();
    }

    pub fn is_engaged(&self) -> bool {
        self.engaged
    }

    /// Whether the reference has started from a measurement (and is stepping).
    pub fn is_started(&self) -> bool {
        self.started
    }

    /// Velocity control starts again (after a hold): the next sample re-initialises the pose,
    /// and the command in force is dropped, so nothing moves until a new command comes. The
    /// engagement and the timeout count stay.
    pub fn restart(&mut self) {
        self.started = false;
        self.command = None;
        self.age = 0;
        self.timed_out = false;
    }

    /// Starts the reference at the measured pose and twist (the twist clamped into the speed
    /// limits, not accelerating), and engages velocity control.
    pub fn begin(&mut self, at: &Start) -> Result<(), VelocityError> {
        if !at.is_finite() {
            return Err(VelocityError::StartNotFinite);
        }
        let l = *self.shaper.limits();
        self.shaper = Shaper::new(
            l,
            at.v.clamp(-l.linear.speed, l.linear.speed),
            at.omega.clamp(-l.angular.speed, l.angular.speed),
        );
        self.x = at.x;
        self.y = at.y;
        self.theta = at.theta;
        self.engaged = true;
        self.started = true;
        Ok(())
    }

    /// A command received now: it is the target from the next [`step`](Self::step) on, for the
    /// timeout. A target beyond the speed limits is shaped to the limit. A non-finite command is
    /// refused and changes nothing.
    pub fn command(&mut self, cmd: Twist) -> Result<(), VelocityError> {
        if !cmd.is_finite() {
            return Err(VelocityError::NotFinite {
                v: cmd.v,
                omega: cmd.omega,
            });
        }
        self.command = Some(cmd);
        self.age = 0;
        self.timed_out = false;
        Ok(())
    }

    /// The target the next step shapes toward: the command in force, or zero (none yet, or it
    /// timed out).
    pub fn target(&self) -> Twist {
        match self.command {
            Some(c) if !self.stale() => c,
            _ => Twist::ZERO,
        }
    }

    fn stale(&self) -> bool {
        self.timeout_periods.is_some_and(|n| self.age >= n)
    }

    /// Whether the last command has timed out (the target is zero until the next one).
    pub fn timed_out(&self) -> bool {
        self.timed_out
    }

    /// How many commands have timed out.
    pub fn timeouts(&self) -> u64 {
        self.timeouts
    }

    /// The shaped speeds and accelerations now: (linear, angular).
    pub fn axes(&self) -> (Axis, Axis) {
        (self.shaper.linear, self.shaper.angular)
    }

    /// The reference at the current sample.
    pub fn state(&self) -> ReferenceState {
        ReferenceState {
            x: self.x,
            y: self.y,
            theta: self.theta,
            v: self.shaper.linear.v,
            omega: self.shaper.angular.v,
            v_dot: self.shaper.linear.a,
            omega_dot: self.shaper.angular.a,
        }
    }

    /// Whether the reference is at rest with a zero target.
    pub fn at_rest(&self) -> bool {
        self.shaper.at_rest() && self.target() == Twist::ZERO
    }

    /// One control period: the reference at the current sample, then the generator advanced to
    /// the next (the command timed out first if it is due to). Before [`begin`](Self::begin) the
    /// reference stays where it is.
    pub fn step(&mut self) -> ReferenceState {
        let now = self.state();
        if !self.started {
            return now;
        }
        if self.command.is_some() && !self.timed_out && self.stale() {
            self.timed_out = true;
            self.timeouts += 1;
        }
        let target = self.target();
        if self.command.is_some() {
            self.age = self.age.saturating_add(1);
        }
        let dt = self.dt;
        let (v0, a0, w0, al0, th0) = (now.v, now.v_dot, now.omega, now.omega_dot, self.theta);
        self.shaper.step(target.v, target.omega, dt);
        let (v1, a1) = (self.shaper.linear.v, self.shaper.linear.a);
        let (w1, al1) = (self.shaper.angular.v, self.shaper.angular.a);
        // Hermite cubics through the sampled speeds and accelerations: θ in closed form at the
        // end and the middle of the period, the speed at the middle.
        let th1 = th0 + dt * 0.5 * (w0 + w1) + dt * dt * (al0 - al1) / 12.0;
        let th_m =
            th0 + dt * (13.0 * w0 + 3.0 * w1) / 32.0 + dt * dt * (11.0 * al0 - 5.0 * al1) / 192.0;
        let v_m = 0.5 * (v0 + v1) + dt * (a0 - a1) / 8.0;
        // Simpson's rule for x' = v cos θ, y' = v sin θ.
        let (s0, c0) = th0.sin_cos();
        let (sm, cm) = th_m.sin_cos();
        let (s1, c1) = th1.sin_cos();
        self.x += dt / 6.0 * (v0 * c0 + 4.0 * v_m * cm + v1 * c1);
        self.y += dt / 6.0 * (v0 * s0 + 4.0 * v_m * sm + v1 * s1);
        self.theta = th1;
        now
    }
}

/// One of a scenario's `[[commands]]`: from plant time `t` on, the twist (v, ω).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScriptedCommand {
    pub t: f64,
    pub twist: Twist,
}

/// Scripted velocity commands by plant time: each is received once, at the first sample at or
/// after its time (within half a period, as [`GoalSchedule`](crate::goals::GoalSchedule)).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CommandSchedule {
    commands: Vec<ScriptedCommand>,
    slack: f64,
    next: usize,
}

impl CommandSchedule {
    /// A schedule of `commands` (times strictly increasing; the loader checks) for a loop of
    /// period `period_s`.
    pub fn new(commands: Vec<ScriptedCommand>, period_s: f64) -> Self {
        CommandSchedule {
            commands,
            slack: 0.5 * period_s,
            next: 0,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.commands.is_empty()
    }

    pub fn commands(&self) -> &[ScriptedCommand] {
        &self.commands
    }

    /// The command received at the sample at plant time `t`: the latest of those due since the
    /// last call (`None`: none is due). Allocates nothing.
    pub fn due(&mut self, t: f64) -> Option<Twist> {
        let mut out = None;
        while let Some(c) = self.commands.get(self.next) {
            if c.t - self.slack > t {
                break;
            }
            out = Some(c.twist);
            self.next += 1;
        }
        out
    }

    /// From the start again (a restarted plant clock).
    pub fn rewind(&mut self) {
        self.next = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shaper::AxisLimits;
    use crate::tracking::Reference;

    const LIMITS: MotionLimits = MotionLimits {
        linear: AxisLimits {
            speed: 0.5,
            accel: 1.0,
            jerk: 10.0,
        },
        angular: AxisLimits {
            speed: 1.0,
            accel: 2.0,
            jerk: 20.0,
        },
    };

    fn started(timeout: f64) -> VelocityReference {
        let mut g = VelocityReference::new(LIMITS, 1e-3, timeout).unwrap();
        g.begin(&Start {
            x: 1.0,
            y: -2.0,
            theta: 0.3,
            v: 0.0,
            omega: 0.0,
        })
        .unwrap();
        g
    }

    #[test]
    fn a_constant_command_integrates_to_the_arc_of_the_constant_reference() {
        // Start already at the commanded twist: the reference is the arc of SPEC §6.6.
        let mut g = VelocityReference::new(LIMITS, 1e-3, 0.0).unwrap();
        let start = Start {
            x: 1.0,
            y: -2.0,
            theta: 0.3,
            v: 0.4,
            omega: 0.7,
        };
        g.begin(&start).unwrap();
        g.command(Twist { v: 0.4, omega: 0.7 }).unwrap();
        let arc = Reference {
            x0: 1.0,
            y0: -2.0,
            theta0: 0.3,
            v: 0.4,
            omega: 0.7,
        };
        let mut worst = 0.0f64;
        for k in 0..20_000 {
            let r = g.step();
            let a = arc.at(k as f64 * 1e-3);
            worst = worst
                .max((r.x - a.x).abs())
                .max((r.y - a.y).abs())
                .max((r.theta - a.theta).abs());
            assert_eq!((r.v, r.omega, r.v_dot, r.omega_dot), (0.4, 0.7, 0.0, 0.0));
        }
        assert!(worst < 1e-11, "{worst}");
    }

    #[test]
    fn the_pose_is_the_integral_of_the_sampled_twist() {
        // Random commands at 20 Hz: the pose against a fine integration (100 substeps per
        // period) of the same sampled speeds' Hermite interpolants.
        let mut g = started(0.0);
        let mut rng = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut x, mut y, mut th) = (1.0, -2.0, 0.3);
        let mut prev = g.state();
        g.step();
        for k in 1..10_000 {
            if k % 50 == 0 {
                g.command(Twist {
                    v: (next() - 0.5) * 1.2,
                    omega: (next() - 0.5) * 2.4,
                })
                .unwrap();
            }
            let now = g.step();
            let n = 100;
            let h = 1e-3 / n as f64;
            let herm = |p0: f64, d0: f64, p1: f64, d1: f64, s: f64| {
                let (s2, s3) = (s * s, s * s * s);
                (2.0 * s3 - 3.0 * s2 + 1.0) * p0
                    + (s3 - 2.0 * s2 + s) * 1e-3 * d0
                    + (-2.0 * s3 + 3.0 * s2) * p1
                    + (s3 - s2) * 1e-3 * d1
            };
            for i in 0..n {
                let s = (i as f64 + 0.5) / n as f64;
                let v = herm(prev.v, prev.v_dot, now.v, now.v_dot, s);
                let w = herm(prev.omega, prev.omega_dot, now.omega, now.omega_dot, s);
                let th_mid = th + 0.5 * h * w;
                x += h * v * th_mid.cos();
                y += h * v * th_mid.sin();
                th += h * w;
            }
            prev = now;
            assert!((now.theta - th).abs() < 1e-6, "k {k}");
            assert!(
                (now.x - x).abs() < 1e-6 && (now.y - y).abs() < 1e-6,
                "k {k}"
            );
        }
    }

    #[test]
    fn a_stale_command_becomes_a_zero_target_and_the_reference_stays_active() {
        let mut g = started(0.25);
        assert_eq!(g.timeout_periods(), Some(250));
        g.command(Twist {
            v: 0.3,
            omega: -0.2,
        })
        .unwrap();
        for _ in 0..250 {
            g.step();
            assert!(!g.timed_out());
        }
        assert_eq!(g.target(), Twist::ZERO, "stale at 250 periods = 0.25 s");
        g.step();
        assert!(g.timed_out() && g.timeouts() == 1 && g.is_engaged());
        for _ in 0..10_000 {
            g.step();
        }
        assert!(g.at_rest(), "{:?}", g.axes());
        assert_eq!(g.timeouts(), 1, "counted once");
        // A new command goes on without anyone's act.
        g.command(Twist { v: 0.1, omega: 0.0 }).unwrap();
        assert!(!g.timed_out());
        // 0.1 m/s takes 0.2 s at A = 1, J = 10: there within the timeout of 0.25 s.
        for _ in 0..240 {
            g.step();
        }
        assert_eq!(g.state().v, 0.1);
    }

    #[test]
    fn a_zero_timeout_disables_it() {
        let mut g = started(0.0);
        assert_eq!(g.timeout_periods(), None);
        g.command(Twist { v: 0.2, omega: 0.1 }).unwrap();
        for _ in 0..100_000 {
            g.step();
        }
        assert!(!g.timed_out());
        assert_eq!((g.state().v, g.state().omega), (0.2, 0.1));
    }

    #[test]
    fn bad_inputs_are_refused_and_change_nothing() {
        assert_eq!(
            VelocityReference::new(LIMITS, 1e-3, -1.0),
            Err(VelocityError::InvalidTimeout(-1.0))
        );
        assert!(VelocityReference::new(LIMITS, 1e-3, f64::NAN).is_err());
        assert!(VelocityReference::new(LIMITS, 0.0, 0.5).is_err());
        let mut bad = LIMITS;
        bad.angular.jerk = 0.0;
        assert_eq!(
            VelocityReference::new(bad, 1e-3, 0.5),
            Err(VelocityError::InvalidLimits)
        );
        let mut g = started(0.5);
        g.command(Twist { v: 0.2, omega: 0.0 }).unwrap();
        let before = g;
        assert!(g
            .command(Twist {
                v: f64::NAN,
                omega: 0.0
            })
            .is_err());
        assert_eq!(g, before);
        let nan = Start {
            x: f64::INFINITY,
            y: 0.0,
            theta: 0.0,
            v: 0.0,
            omega: 0.0,
        };
        assert_eq!(g.begin(&nan), Err(VelocityError::StartNotFinite));
        assert_eq!(g, before);
    }

    #[test]
    fn a_restart_drops_the_command_and_starts_again_from_the_next_measurement() {
        let mut g = started(0.0);
        g.command(Twist { v: 0.3, omega: 0.2 }).unwrap();
        for _ in 0..3000 {
            g.step();
        }
        g.restart();
        assert!(g.is_engaged() && !g.is_started());
        assert_eq!(g.target(), Twist::ZERO);
        let frozen = g.state();
        assert_eq!(g.step(), frozen, "not stepping before it starts");
        g.begin(&Start {
            x: 5.0,
            y: 6.0,
            theta: -1.0,
            v: 0.01,
            omega: 9.0,
        })
        .unwrap();
        let r = g.state();
        assert_eq!(
            (r.x, r.y, r.theta, r.v, r.omega),
            (5.0, 6.0, -1.0, 0.01, 1.0)
        );
        for _ in 0..5000 {
            g.step();
        }
        assert!(g.at_rest(), "no command after the restart: it stops");
    }

    #[test]
    fn scripted_commands_are_received_once_at_the_sample_nearest_their_time() {
        let c = |t: f64, v: f64| ScriptedCommand {
            t,
            twist: Twist { v, omega: 0.0 },
        };
        let mut s = CommandSchedule::new(vec![c(0.0, 1.0), c(1.0, 2.0), c(1.0006, 3.0)], 1e-3);
        assert_eq!(s.due(0.0).map(|t| t.v), Some(1.0));
        assert_eq!(s.due(0.001), None);
        assert_eq!(s.due(0.9999999999999999).map(|t| t.v), Some(2.0));
        assert_eq!(s.due(1.0), None);
        assert_eq!(s.due(1.001).map(|t| t.v), Some(3.0));
        s.rewind();
        assert_eq!(
            s.due(5.0).map(|t| t.v),
            Some(3.0),
            "the latest of those due"
        );
    }
}
