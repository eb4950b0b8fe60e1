//! Measurement noise and quantisation of the simulated robot: a scenario's `[noise]`.
//!
//! A real robot's controller never sees the true state: it sees odometry from wheel encoders that
//! count in steps, velocities a drive reports in its own units, and noise on all of it. Near a
//! goal that is what makes the adaptation drift (the rates of the dynamic laws carry 1/ρ), so the
//! simulator can measure the same way. [`MeasurementNoise::measure`] turns the true state of
//! period `k` into what the controller receives:
//!
//! 1. Gaussian noise of the configured standard deviations on x, y, θ, ν and ω;
//! 2. `encoder_steps` (per wheel revolution): the pose in the resolution of encoder odometry, x and
//!    y in steps of the wheel travel of one count, 2πR/steps, and θ in steps of (2πR/steps)/L,
//!    the heading change of one count of one wheel;
//! 3. `wheel_speed_step`: the wheel speeds (rad/s) in the drive's velocity unit (a DYNAMIXEL
//!    X-series reports 0.229 rpm = 0.02398 rad/s), and (ν, ω) from those wheel speeds, so the
//!    sample's wheel speeds and body velocities agree through the geometry.
//!
//! The noise of period `k` is a pure function of the seed and `k` (a counter-based generator:
//! SplitMix64 of the pair, Box–Muller for the normals), not of how often a sample is read: the
//! offline simulator and the plant daemon's simulator backend, which reads its sample more than
//! once a period, draw exactly the same numbers, and a lockstep run still equals `rtdrive sim`
//! bit for bit. The model models the resolution of odometry, not its drift: the true pose is the
//! reference the steps are counted from. Nothing allocates.

use crate::plant::{PlantState, RobotParams};
use core::f64::consts::PI;

/// The validated `[noise]` of a scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasurementNoise {
    pub seed: u64,
    /// Standard deviation of the noise on x and on y (the scenario's length unit).
    pub position_std: f64,
    /// Standard deviation of the noise on θ, rad.
    pub heading_std: f64,
    /// Standard deviation of the noise on ν (length/s).
    pub speed_std: f64,
    /// Standard deviation of the noise on ω, rad/s.
    pub yaw_rate_std: f64,
    /// Encoder counts per wheel revolution (`None`: the pose is not quantised).
    pub encoder_steps: Option<u32>,
    /// The wheel speeds' unit, rad/s (`None`: not quantised).
    pub wheel_speed_step: Option<f64>,
    /// The true wheel radius and axle length (the geometry of the quantisation).
    pub wheel_radius: f64,
    pub axle_length: f64,
}

/// A measurement: the state the controller receives and the wheel speeds (w_r, w_l) with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    pub state: PlantState,
    pub wheel_speeds: (f64, f64),
}

impl MeasurementNoise {
    /// No noise yet, for `robot`'s geometry.
    pub fn for_robot(robot: &RobotParams, seed: u64) -> Self {
        MeasurementNoise {
            seed,
            position_std: 0.0,
            heading_std: 0.0,
            speed_std: 0.0,
            yaw_rate_std: 0.0,
            encoder_steps: None,
            wheel_speed_step: None,
            wheel_radius: robot.wheel_radius,
            axle_length: robot.axle_length,
        }
    }

    /// The pose step of one encoder count, length (`None` without `encoder_steps`).
    pub fn position_step(&self) -> Option<f64> {
        self.encoder_steps
            .map(|n| 2.0 * PI * self.wheel_radius / f64::from(n))
    }

    /// What the controller measures of the true state `truth` at period `k`.
    pub fn measure(&self, k: u64, truth: &PlantState) -> Measured {
        let n = self.normals(k);
        let mut s = PlantState {
            x: truth.x + self.position_std * n[0],
            y: truth.y + self.position_std * n[1],
            theta: truth.theta + self.heading_std * n[2],
            v: truth.v + self.speed_std * n[3],
            omega: truth.omega + self.yaw_rate_std * n[4],
        };
        if let Some(q) = self.position_step() {
            let q_theta = q / self.axle_length;
            s.x = (s.x / q).round() * q;
            s.y = (s.y / q).round() * q;
            s.theta = (s.theta / q_theta).round() * q_theta;
        }
        let (r, l) = (self.wheel_radius, self.axle_length);
        let mut w_r = (s.v + l * s.omega / 2.0) / r;
        let mut w_l = (s.v - l * s.omega / 2.0) / r;
        if let Some(step) = self.wheel_speed_step {
            w_r = (w_r / step).round() * step;
            w_l = (w_l / step).round() * step;
            s.v = r * (w_r + w_l) / 2.0;
            s.omega = r * (w_r - w_l) / l;
        }
        Measured {
            state: s,
            wheel_speeds: (w_r, w_l),
        }
    }

    /// Six independent standard normals of period `k` (five are used).
    fn normals(&self, k: u64) -> [f64; 6] {
        let mut out = [0.0; 6];
        let base = splitmix64(self.seed ^ splitmix64(k));
        for pair in 0..3 {
            let u1 = unit(splitmix64(base.wrapping_add(2 * pair as u64)));
            let u2 = unit(splitmix64(base.wrapping_add(2 * pair as u64 + 1)));
            let radius = (-2.0 * u1.ln()).sqrt();
            let (s, c) = (2.0 * PI * u2).sin_cos();
            out[2 * pair] = radius * c;
            out[2 * pair + 1] = radius * s;
        }
        out
    }
}

/// SplitMix64's output function of `z` (Steele, Lea & Flood 2014): a bijective 64-bit mix.
#[inline]
fn splitmix64(z: u64) -> u64 {
    let mut z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A uniform number in (0, 1) from 64 random bits (53 of them, never 0 or 1).
#[inline]
fn unit(bits: u64) -> f64 {
    ((bits >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot() -> RobotParams {
        RobotParams {
            wheel_radius: 0.033,
            axle_length: 0.287,
            mass: 1.8,
            inertia: 0.025,
        }
    }

    fn truth() -> PlantState {
        PlantState {
            x: 0.1234567,
            y: -0.0456789,
            theta: 0.3,
            v: 0.05,
            omega: -0.2,
        }
    }

    #[test]
    fn the_noise_of_a_period_depends_on_the_seed_and_the_period_only() {
        let mut n = MeasurementNoise::for_robot(&robot(), 7);
        n.position_std = 1e-3;
        n.speed_std = 1e-3;
        let a = n.measure(42, &truth());
        for _ in 0..3 {
            assert_eq!(n.measure(42, &truth()), a, "read again, the same sample");
        }
        assert_ne!(n.measure(43, &truth()), a);
        let mut other = n;
        other.seed = 8;
        assert_ne!(other.measure(42, &truth()), a);
    }

    #[test]
    fn the_normals_have_the_moments_of_a_standard_normal() {
        let n = MeasurementNoise::for_robot(&robot(), 1);
        let (mut sum, mut sq, mut count) = (0.0, 0.0, 0.0);
        let mut beyond_3 = 0;
        for k in 0..100_000 {
            for z in n.normals(k) {
                sum += z;
                sq += z * z;
                count += 1.0;
                beyond_3 += (z.abs() > 3.0) as u32;
            }
        }
        let mean = sum / count;
        let var = sq / count - mean * mean;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "variance {var}");
        // P(|z| > 3) = 0.27 %: 1620 of 600 000 expected.
        assert!((1300..1950).contains(&beyond_3), "{beyond_3}");
    }

    #[test]
    fn encoder_steps_quantise_the_pose_and_the_velocities_agree_with_the_wheels() {
        let mut n = MeasurementNoise::for_robot(&robot(), 0);
        n.encoder_steps = Some(4096);
        n.wheel_speed_step = Some(0.229 * 2.0 * PI / 60.0);
        let m = n.measure(0, &truth());
        let q = 2.0 * PI * 0.033 / 4096.0;
        for c in [m.state.x, m.state.y] {
            assert!(
                ((c / q) - (c / q).round()).abs() < 1e-9,
                "{c} in steps of {q}"
            );
        }
        assert!((m.state.x - truth().x).abs() <= q / 2.0 + 1e-15);
        let step = n.wheel_speed_step.unwrap();
        let (w_r, w_l) = m.wheel_speeds;
        assert!(((w_r / step) - (w_r / step).round()).abs() < 1e-9);
        assert!((m.state.v - 0.033 * (w_r + w_l) / 2.0).abs() < 1e-15);
        assert!((m.state.omega - 0.033 * (w_r - w_l) / 0.287).abs() < 1e-15);
        // Without noise or steps the measurement is the truth.
        let exact = MeasurementNoise::for_robot(&robot(), 0).measure(5, &truth());
        assert_eq!(exact.state, truth());
    }
}
