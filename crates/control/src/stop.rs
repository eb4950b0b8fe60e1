//! The controlled stop: a moving robot brought to rest under control, then held there.
//!
//! # Overview
//!
//! [`Stop`] is the plant's own controller for every stop that still has a working drive (stop
//! category 1 of IEC 60204-1): it needs nothing from the law's controller, only what the wheels
//! measure. It works in the wheels' own coordinates, the distance rolled `s = R (φ_r + φ_l)/2`
//! and the heading turned `ψ = R (φ_r − φ_l)/L`, with their rates v and ω:
//!
//! 1. **Decelerate** along the [`Shaper`]'s profile from the speeds the stop began at to zero,
//!    within the `[motion]` limits on acceleration and jerk; the profile's integral is the
//!    reference position, so the robot is made to stop *where the profile stops*, at
//!    `v²/(2A) + v·A/(2J)` from where it began.
//! 2. **Hold** that position once the profile has ended: the reference stays, and the same
//!    feedback keeps the wheels there.
//!
//! For a torque drive ([`StopOutput::Effort`]) each axis gets feedforward plus PID on the
//! position error: `F = m (a_ref + k_d e_v + k_p e_s + k_i ∫e_s)`, `M = I (α_ref + …)`, the
//! gains placing a triple pole at the configured bandwidth. For a drive that takes wheel speeds
//! ([`StopOutput::Speed`]) the profile's speed is commanded with a PI correction on the
//! position error. The integral is what holds a robot on a slope: a speed loop alone lets it
//! creep below one encoder velocity step, a position loop with integral action does not.
//!
//! # Why in the plant, and in wheel coordinates
//!
//! A stop must work when the controller is gone (its watchdog), when its input is stale, and at
//! the end of the run after the controller has left; so it is the plant's. And it must not
//! depend on the pose, which may come from outside and may be wrong: wheel angles are the one
//! measurement every drive has. Nothing here allocates; a step is a few dozen flops.

use crate::shaper::{MotionLimits, Shaper};

/// How hard the stop's feedback pulls, and what it drives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopTuning {
    /// Closed-loop bandwidth of the position feedback, Hz (the triple pole's frequency); it is
    /// capped at a fifth of a radian per period, so that the discrete loop stays well damped at
    /// any rate.
    pub bandwidth_hz: f64,
    /// What the stop commands.
    pub drive: StopDrive,
}

/// What the stop commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopDrive {
    /// Body force and yaw moment, from the robot's mass and yaw inertia.
    Effort {
        /// Mass m.
        mass: f64,
        /// Yaw inertia I.
        inertia: f64,
    },
    /// Body speeds (v, ω), for drives that run their own speed loop.
    Speed,
}

/// What the wheels measure, in the stop's coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelMotion {
    /// Distance rolled, `R (φ_r + φ_l)/2`.
    pub s: f64,
    /// Heading turned, `R (φ_r − φ_l)/L`.
    pub psi: f64,
    /// Forward speed.
    pub v: f64,
    /// Yaw rate.
    pub omega: f64,
}

impl WheelMotion {
    /// The motion of wheel angles `[φ_r, φ_l]` and speeds `[w_r, w_l]` on wheels of radius `r`
    /// an axle `l` apart.
    pub fn of_wheels(angles: [f64; 2], speeds: [f64; 2], r: f64, l: f64) -> Self {
        WheelMotion {
            s: r * (angles[0] + angles[1]) / 2.0,
            psi: r * (angles[0] - angles[1]) / l,
            v: r * (speeds[0] + speeds[1]) / 2.0,
            omega: r * (speeds[0] - speeds[1]) / l,
        }
    }

    fn is_finite(&self) -> bool {
        self.s.is_finite() && self.psi.is_finite() && self.v.is_finite() && self.omega.is_finite()
    }
}

/// One step's command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopOutput {
    /// Body force and moment.
    Effort { force: f64, moment: f64 },
    /// Body speeds.
    Speed { v: f64, omega: f64 },
}

/// One axis of the stop: the reference and the error integral.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    /// Reference position and speed.
    pos: f64,
    speed: f64,
    /// ∫ e dt.
    integral: f64,
}

/// A controlled stop in progress. See the [module docs](self).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stop {
    shaper: Shaper,
    tuning: StopTuning,
    dt: f64,
    tracks: [Track; 2],
    /// Gains (k_p, k_d, k_i) of the effort loop, or (k_p, 0, k_i) of the speed loop.
    kp: f64,
    kd: f64,
    ki: f64,
    /// The integral term may add at most this to each axis's command (acceleration of the
    /// effort loop, speed of the speed loop), so that it never winds up beyond what a slope
    /// can ask.
    integral_cap: [f64; 2],
    /// Distance and angle from where the stop began to the reference now.
    began_at: [f64; 2],
    /// The measured motion the stop began from.
    start: WheelMotion,
}

impl Stop {
    /// A stop beginning now from `now`, the profile within `limits`, stepped every `dt`.
    pub fn begin(limits: MotionLimits, tuning: StopTuning, dt: f64, now: &WheelMotion) -> Stop {
        let now = if now.is_finite() {
            *now
        } else {
            WheelMotion {
                s: 0.0,
                psi: 0.0,
                v: 0.0,
                omega: 0.0,
            }
        };
        let wn = (std::f64::consts::TAU * tuning.bandwidth_hz).min(0.2 / dt);
        let (kp, kd, ki) = match tuning.drive {
            StopDrive::Effort { .. } => (3.0 * wn * wn, 3.0 * wn, wn * wn * wn),
            StopDrive::Speed => (2.0 * wn, 0.0, wn * wn),
        };
        let cap = |a: &crate::shaper::AxisLimits| match tuning.drive {
            StopDrive::Effort { .. } => a.accel,
            StopDrive::Speed => 0.25 * a.speed,
        };
        Stop {
            shaper: Shaper::new(limits, now.v, now.omega),
            tuning,
            dt,
            tracks: [
                Track {
                    pos: now.s,
                    speed: now.v,
                    integral: 0.0,
                },
                Track {
                    pos: now.psi,
                    speed: now.omega,
                    integral: 0.0,
                },
            ],
            kp,
            kd,
            ki,
            integral_cap: [cap(&limits.linear), cap(&limits.angular)],
            began_at: [now.s, now.psi],
            start: now,
        }
    }

    /// The motion the stop began from.
    pub fn start(&self) -> &WheelMotion {
        &self.start
    }

    /// The command for the coming period from the motion measured now (`None`: nothing valid
    /// was measured this period; the profile goes on, the feedback waits).
    pub fn step(&mut self, now: Option<&WheelMotion>) -> StopOutput {
        let before = [self.shaper.linear, self.shaper.angular];
        let (v1, w1) = self.shaper.step(0.0, 0.0, self.dt);
        let after = [v1, w1];
        let measured = now.filter(|m| m.is_finite());
        let mut out = [0.0; 2];
        for axis in 0..2 {
            let t = &mut self.tracks[axis];
            let (v0, v_next) = (before[axis].v, after[axis]);
            let accel = (v_next - v0) / self.dt;
            let feedback = match measured {
                Some(m) => {
                    let (pos, speed) = if axis == 0 {
                        (m.s, m.v)
                    } else {
                        (m.psi, m.omega)
                    };
                    let e = t.pos - pos;
                    let cap = self.integral_cap[axis];
                    if self.ki > 0.0 {
                        t.integral =
                            (t.integral + e * self.dt).clamp(-cap / self.ki, cap / self.ki);
                    }
                    self.kp * e + self.kd * (t.speed - speed) + self.ki * t.integral
                }
                None => 0.0,
            };
            out[axis] = match self.tuning.drive {
                StopDrive::Effort { .. } => accel + feedback,
                StopDrive::Speed => v_next + feedback,
            };
            t.pos += 0.5 * (v0 + v_next) * self.dt;
            t.speed = v_next;
        }
        match self.tuning.drive {
            StopDrive::Effort { mass, inertia } => StopOutput::Effort {
                force: mass * out[0],
                moment: inertia * out[1],
            },
            StopDrive::Speed => StopOutput::Speed {
                v: out[0],
                omega: out[1],
            },
        }
    }

    /// The profile has reached zero: from here on the stop holds the position it ended at.
    pub fn holding(&self) -> bool {
        self.shaper.at_rest()
    }

    /// Distance and angle of the reference from where the stop began: where the profile
    /// brings the robot (once [`holding`](Self::holding), where it is held).
    pub fn reference_travel(&self) -> [f64; 2] {
        [
            self.tracks[0].pos - self.began_at[0],
            self.tracks[1].pos - self.began_at[1],
        ]
    }

    /// Where the reference is now: `[s, ψ]`.
    pub fn reference(&self) -> [f64; 2] {
        [self.tracks[0].pos, self.tracks[1].pos]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shaper::AxisLimits;

    const LIMITS: MotionLimits = MotionLimits {
        linear: AxisLimits {
            speed: 1.0,
            accel: 2.0,
            jerk: 20.0,
        },
        angular: AxisLimits {
            speed: 2.0,
            accel: 4.0,
            jerk: 40.0,
        },
    };

    /// A point mass and a yaw inertia pushed by the stop's effort, with a constant disturbance
    /// force (a slope) and Coulomb-like friction opposing motion.
    fn run_effort(v0: f64, w0: f64, slope_force: f64, periods: usize) -> (Stop, Vec<WheelMotion>) {
        let (m, i, dt) = (5.0, 1.0, 1e-3);
        let tuning = StopTuning {
            bandwidth_hz: 3.0,
            drive: StopDrive::Effort {
                mass: m,
                inertia: i,
            },
        };
        let mut x = WheelMotion {
            s: 0.0,
            psi: 0.0,
            v: v0,
            omega: w0,
        };
        let mut stop = Stop::begin(LIMITS, tuning, dt, &x);
        let mut path = Vec::new();
        for _ in 0..periods {
            let StopOutput::Effort { force, moment } = stop.step(Some(&x)) else {
                panic!("effort drive gives effort");
            };
            let n = 10;
            let h = dt / n as f64;
            for _ in 0..n {
                let a = (force + slope_force) / m;
                let alpha = moment / i;
                x.s += x.v * h + 0.5 * a * h * h;
                x.v += a * h;
                x.psi += x.omega * h + 0.5 * alpha * h * h;
                x.omega += alpha * h;
            }
            path.push(x);
        }
        (stop, path)
    }

    #[test]
    fn an_effort_stop_comes_to_rest_within_the_profiles_distance_and_holds_there() {
        let v0 = 0.8;
        let (stop, path) = run_effort(v0, 1.0, 0.0, 5000);
        let bound = LIMITS.linear.stop_distance(v0);
        let last = path.last().unwrap();
        assert!(stop.holding());
        assert!(
            (last.s - stop.reference_travel()[0]).abs() < 1e-6,
            "held at the profile's end"
        );
        assert!(last.s <= 1.02 * bound, "{} > {bound}", last.s);
        assert!(last.v.abs() < 1e-6 && last.omega.abs() < 1e-6);
        let max_s = path.iter().map(|x| x.s).fold(f64::MIN, f64::max);
        assert!(max_s <= 1.02 * bound, "overshoot {max_s} vs {bound}");
        assert!(
            (stop.reference_travel()[0] - bound).abs() < 1e-3 * bound,
            "the reference travels the profile's distance: {} vs {bound}",
            stop.reference_travel()[0]
        );
    }

    #[test]
    fn an_effort_stop_holds_a_robot_on_a_slope_where_zero_effort_would_let_it_roll() {
        // 5 kg on 5 degrees: 4.3 N downhill.
        let slope = -5.0 * 9.81 * 5f64.to_radians().sin();
        let (stop, path) = run_effort(0.5, 0.0, slope, 8000);
        let at_hold = stop.reference_travel()[0];
        let tail = &path[3000..];
        let drift = tail
            .iter()
            .map(|x| (x.s - at_hold).abs())
            .fold(0.0, f64::max);
        assert!(drift < 5e-3, "drift {drift} m on the slope");
        assert!(path.last().unwrap().v.abs() < 1e-4);
    }

    #[test]
    fn a_speed_stop_commands_the_profile_and_pulls_the_position_back() {
        let dt = 1e-3;
        let tuning = StopTuning {
            bandwidth_hz: 3.0,
            drive: StopDrive::Speed,
        };
        let mut x = WheelMotion {
            s: 0.0,
            psi: 0.0,
            v: 0.6,
            omega: 0.0,
        };
        let mut stop = Stop::begin(LIMITS, tuning, dt, &x);
        let creep = 0.002; // the drive's speed loop lets the robot creep at 2 mm/s
        for _ in 0..6000 {
            let StopOutput::Speed { v, omega } = stop.step(Some(&x)) else {
                panic!("speed drive gives speeds");
            };
            x.v = v - creep;
            x.omega = omega;
            x.s += x.v * dt;
            x.psi += x.omega * dt;
        }
        let target = stop.reference_travel()[0];
        assert!((x.s - target).abs() < 1e-3, "{} vs {target}", x.s);
        assert!(target <= 1.01 * LIMITS.linear.stop_distance(0.6));
    }

    #[test]
    fn a_stop_without_measurements_follows_the_profile_and_a_non_finite_start_is_at_rest() {
        let tuning = StopTuning {
            bandwidth_hz: 3.0,
            drive: StopDrive::Speed,
        };
        let start = WheelMotion {
            s: 0.0,
            psi: 0.0,
            v: 0.5,
            omega: 0.0,
        };
        let mut stop = Stop::begin(LIMITS, tuning, 1e-3, &start);
        let StopOutput::Speed { v, .. } = stop.step(None) else {
            unreachable!()
        };
        assert!(v > 0.0 && v <= 0.5);
        let bad = WheelMotion {
            v: f64::NAN,
            ..start
        };
        let mut stop = Stop::begin(LIMITS, tuning, 1e-3, &bad);
        assert_eq!(stop.step(None), StopOutput::Speed { v: 0.0, omega: 0.0 });
        assert!(stop.holding());
    }
}
