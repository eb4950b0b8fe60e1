//! The plant's controlled stop over any backend: wheel angles and speeds in, the backend's own
//! input kind out, within the scenario's limits.
//!
//! # Overview
//!
//! [`PlantStop`] wraps the pure [`rtdrive_control::stop::Stop`] for the plant core: it reads a
//! [`Sample`]'s wheel angles and speeds through the backend's nominal [`Geometry`], and turns the
//! stop's body force and moment (or body speeds) into the input kind the scenario's law uses
//! — force/moment, wheel torques or wheel speeds — clamped by the scenario's `[limits]` on the
//! last line, like every command. [`StopConfig`] is what a stop needs to know, fixed for a run.
//!
//! # Why one stop for every path
//!
//! Held, stopping, stale or invalid input, a controller that left or went silent (the
//! watchdog), a fault that leaves the drives working, the end of the run: each must bring the
//! robot to rest under control and keep it there (stop category 1), and none may depend on the
//! controller. One stop, owned by the plant core, serves them all, and is tested once per path.

use rtdrive_control::scenario::TorqueLimits;
use rtdrive_control::shaper::MotionLimits;
use rtdrive_control::stop::{Stop, StopDrive, StopOutput, StopTuning, WheelMotion};
use rtdrive_control::PlantInput;
use serde::Serialize;

use crate::backend::{Geometry, Sample};

/// The stop's default feedback bandwidth, Hz.
pub const DEFAULT_STOP_BANDWIDTH_HZ: f64 = 3.0;

/// A robot counts as at rest for this long before the end of a run switches its torque off, s.
pub const REST_CONFIRM_S: f64 = 0.1;

/// Why a stop began.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopCause {
    /// The controller holds the robot (`held`, `stopping`, a latched fault on its side).
    Held,
    /// The controller's input was stale or invalid (its safe stop).
    SafeStop,
    /// The controller left (its last command, `LEAVING`).
    ControllerLeft,
    /// No fresh command for the watchdog's periods (the controller is gone or stalled).
    Watchdog,
    /// A fault latched in the plant that leaves the drives working.
    Fault,
    /// The run ended (completed, or ended by a signal).
    EndOfRun,
}

impl StopCause {
    pub fn as_str(self) -> &'static str {
        match self {
            StopCause::Held => "held",
            StopCause::SafeStop => "safe_stop",
            StopCause::ControllerLeft => "controller_left",
            StopCause::Watchdog => "watchdog",
            StopCause::Fault => "fault",
            StopCause::EndOfRun => "end_of_run",
        }
    }
}

/// What a stop needs to know, fixed for a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopConfig {
    /// The shaper's limits (`[motion]`).
    pub motion: MotionLimits,
    /// The stop's feedback bandwidth, Hz (`[stop] bandwidth_hz`).
    pub bandwidth_hz: f64,
    /// What the stop commands: body effort (mass and inertia) or body speeds.
    pub drive: StopDrive,
    /// The input kind it commands (that of the scenario's law; its zero).
    pub output: PlantInput,
    /// The scenario's `[limits]`, enforced on the stop's every output.
    pub limits: TorqueLimits,
    /// Both wheels slower than this, with the profile ended: at rest, rad/s.
    pub rest_wheel_speed: f64,
    /// Torque off after this long at rest while the run goes on (`[stop] torque_off_after_s`;
    /// `None`: never while it runs).
    pub torque_off_after_s: Option<f64>,
    /// The end of a run waits at most this long for the robot to come to rest before its
    /// torque goes off regardless, s.
    pub settle_max_s: f64,
}

impl StopConfig {
    /// The stop of `setup`'s robot: its `[motion]`, its law's input kind and `[limits]`, effort
    /// from its mass and inertia (a dynamic robot) or speeds (a kinematic one).
    pub fn for_setup(setup: &rtdrive_control::Setup, rest_wheel_speed: f64) -> Self {
        let output = setup.controller.safe_input();
        let drive = match output {
            PlantInput::WheelSpeeds { .. } => StopDrive::Speed,
            _ => StopDrive::Effort {
                mass: setup.robot.mass,
                inertia: setup.robot.inertia,
            },
        };
        StopConfig {
            motion: setup.motion,
            bandwidth_hz: DEFAULT_STOP_BANDWIDTH_HZ,
            drive,
            output,
            limits: setup.limits,
            rest_wheel_speed,
            torque_off_after_s: None,
            settle_max_s: 10.0,
        }
    }
}

impl StopConfig {
    /// A stop for `robot` without a scenario (tests, examples): the motion limits a scenario
    /// without `[limits]` or `[motion]` gets (1 m/s², 1 rad/s², jerks ten times that per
    /// second), commanding `output`'s kind, no limits on it.
    pub fn for_robot(robot: &rtdrive_control::RobotParams, output: PlantInput, rest: f64) -> Self {
        use rtdrive_control::shaper::AxisLimits;
        let axis = |speed: f64| AxisLimits {
            speed,
            accel: 1.0,
            jerk: 10.0,
        };
        StopConfig {
            motion: MotionLimits {
                linear: axis(1.0e4),
                angular: axis(1.0e3),
            },
            bandwidth_hz: DEFAULT_STOP_BANDWIDTH_HZ,
            drive: match output {
                PlantInput::WheelSpeeds { .. } => StopDrive::Speed,
                _ => StopDrive::Effort {
                    mass: robot.mass,
                    inertia: robot.inertia,
                },
            },
            output,
            limits: TorqueLimits::default(),
            rest_wheel_speed: rest,
            torque_off_after_s: None,
            settle_max_s: 10.0,
        }
    }
}

/// A stop in progress over a backend. See the [module docs](self).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantStop {
    stop: Stop,
    cause: StopCause,
    geometry: Geometry,
    output: PlantInput,
    limits: TorqueLimits,
    rest_wheel_speed: f64,
    /// The last valid motion (a sample without valid wheels repeats nothing: the feedback
    /// waits for the next).
    last: WheelMotion,
}

impl PlantStop {
    /// A stop beginning at `sample`, stepped every `dt`.
    pub fn begin(
        cfg: &StopConfig,
        geometry: Geometry,
        dt: f64,
        sample: &Sample,
        cause: StopCause,
    ) -> Self {
        let now = motion_of(sample, &geometry);
        let tuning = StopTuning {
            bandwidth_hz: cfg.bandwidth_hz,
            drive: cfg.drive,
        };
        PlantStop {
            stop: Stop::begin(cfg.motion, tuning, dt, &now),
            cause,
            geometry,
            output: cfg.output,
            limits: cfg.limits,
            rest_wheel_speed: cfg.rest_wheel_speed,
            last: now,
        }
    }

    /// Why it began.
    pub fn cause(&self) -> StopCause {
        self.cause
    }

    /// The motion it began from.
    pub fn start(&self) -> &WheelMotion {
        self.stop.start()
    }

    /// The input for the coming period from `sample`, clamped to the limits; and whether the
    /// clamp cut it.
    pub fn input(&mut self, sample: &Sample) -> (PlantInput, bool) {
        let valid = sample.validity.wheels;
        let now = valid.then(|| motion_of(sample, &self.geometry));
        if let Some(m) = now {
            self.last = m;
        }
        let out = self.stop.step(now.as_ref());
        let g = &self.geometry;
        let input = match (out, self.output) {
            (StopOutput::Effort { force, moment }, PlantInput::ForceMoment { .. }) => {
                PlantInput::ForceMoment { force, moment }
            }
            (StopOutput::Effort { force, moment }, _) => {
                let fr = force * g.wheel_radius;
                let mr = 2.0 * moment * g.wheel_radius / g.axle_length;
                PlantInput::WheelTorques {
                    right: (fr + mr) / 2.0,
                    left: (fr - mr) / 2.0,
                }
            }
            (StopOutput::Speed { v, omega }, _) => {
                let [right, left] = g.wheel_speeds(v, omega);
                PlantInput::WheelSpeeds { right, left }
            }
        };
        self.limits.enforce(input)
    }

    /// The profile has ended: the stop holds the position it stopped at.
    pub fn holding(&self) -> bool {
        self.stop.holding()
    }

    /// Holding, and both wheels of `sample` measured slower than the rest speed.
    pub fn at_rest(&self, sample: &Sample) -> bool {
        let slow = |w: f64| w.is_finite() && w.abs() <= self.rest_wheel_speed;
        self.holding()
            && sample.validity.wheels
            && slow(sample.wheel_speeds[0])
            && slow(sample.wheel_speeds[1])
    }

    /// Distance rolled and angle turned since the stop began, by the last valid wheels.
    pub fn travel(&self) -> [f64; 2] {
        let s = self.stop.start();
        [self.last.s - s.s, self.last.psi - s.psi]
    }

    /// Where the stop's profile ends (and the robot is held), from where it began.
    pub fn planned_travel(&self) -> [f64; 2] {
        self.stop.reference_travel()
    }
}

/// The stop's coordinates of a sample: wheel angles and speeds through `g`.
pub fn motion_of(sample: &Sample, g: &Geometry) -> WheelMotion {
    WheelMotion::of_wheels(
        sample.wheel_angles,
        sample.wheel_speeds,
        g.wheel_radius,
        g.axle_length,
    )
}
