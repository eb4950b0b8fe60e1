//! One controller for every law: the sampled-data step of SPEC §7.
//!
//! A daemon and the offline simulator both hold a [`Controller`] and call [`Controller::step`]
//! once per period with the measured state. The step does, in order: update the lift (regulation),
//! update the mode (tracking), compute the command and the estimate rates from the sample, and
//! integrate the estimates by forward Euler. Keeping this order in one place is what lets the
//! real-time loop reproduce the offline runs bit for bit. The step allocates nothing.

use crate::angles::{Lift, Polar, Pose};
use crate::dynamic::{DynamicRegulator, DynamicState};
use crate::kinematic::KinematicRegulator;
use crate::plant::PlantInput;
use crate::projection::OnBounds;
use crate::tracking::{Reference, ReferenceState, Switch, Tracker, TrackingMode, TrackingState};
use crate::velocity::{Start, Twist, VelocityError, VelocityReference};

/// What the controller measures at a sample: time, pose and body velocities (physical ν).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    pub t: f64,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub omega: f64,
}

impl Measurement {
    pub fn is_finite(&self) -> bool {
        [self.t, self.x, self.y, self.theta, self.v, self.omega]
            .iter()
            .all(|c| c.is_finite())
    }
}

/// The parameter estimates a user reads; `None` where the law does not estimate the quantity.
/// The same four quantities as the `[estimate]` table a run starts from, so one type: a run's
/// final estimates are the next run's table.
pub use crate::scenario::EstimateSection as Estimates;

/// The mode a controller is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Regulate,
    Approach,
    Track,
}

impl From<TrackingMode> for Mode {
    fn from(m: TrackingMode) -> Self {
        match m {
            TrackingMode::Approach => Mode::Approach,
            TrackingMode::Track => Mode::Track,
        }
    }
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Regulate => "regulate",
            Mode::Approach => "approach",
            Mode::Track => "track",
        }
    }
}

/// The designed body-level quantities of a step, for recording.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Designed {
    /// Designed forward/yaw velocities (kinematic law), physical units.
    pub nu_d: f64,
    pub omega_d: f64,
    /// Designed force and moment (dynamic and tracking laws).
    pub tau_v: f64,
    pub tau_omega: f64,
}

/// The result of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    pub input: PlantInput,
    pub mode: Mode,
    pub designed: Designed,
    /// Distance to the goal (regulation) or to the reference (tracking).
    pub error: f64,
    /// The reference at this sample (tracking).
    pub reference: Option<ReferenceState>,
    /// A mode change that happened at this sample.
    pub switch: Option<Switch>,
    /// The lifted polar state the law used (regulation).
    pub polar: Option<Polar>,
    /// Steps each estimate has spent at its bounds so far, this step included (SPEC §7.3; all
    /// zero without `[adaptation]`).
    pub on_bounds: OnBounds,
}

/// The law a controller runs.
#[derive(Debug, Clone)]
pub enum Law {
    Kinematic(KinematicRegulator),
    Dynamic(DynamicRegulator),
    Tracking {
        tracker: Tracker,
        /// The constant-twist reference (§6.6), tracked unless velocity control is engaged.
        reference: Reference,
        /// The reference of velocity commands (SPEC §11): tracked when engaged.
        velocity: VelocityReference,
    },
}

/// Why a velocity command was refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CommandRefusal {
    /// Regulation laws go to a pose; only the tracking laws follow velocity commands.
    #[error("the law regulates to a goal pose: velocity commands need a tracking law")]
    RegulationLaw,
    #[error(transparent)]
    Invalid(VelocityError),
}

/// Smallest ρ the dynamic law divides by (v = ν/ρ); far below any goal tolerance.
const RHO_FLOOR: f64 = 1e-12;

/// A law with its measurement processing.
#[derive(Debug, Clone)]
pub struct Controller {
    law: Law,
    lift: Lift,
}

impl Controller {
    /// A controller whose lift starts from the lifted angles (φ0, β0); tracking ignores them.
    pub fn new(law: Law, phi0: f64, beta0: f64) -> Self {
        Controller {
            law,
            lift: Lift::new(phi0, beta0),
        }
    }

    pub fn law(&self) -> &Law {
        &self.law
    }

    pub fn law_mut(&mut self) -> &mut Law {
        &mut self.law
    }

    /// One control period (SPEC §7 steps 2–5).
    pub fn step(&mut self, m: &Measurement) -> StepOutput {
        match &mut self.law {
            Law::Kinematic(k) => {
                let q = self.lift.update(Pose {
                    x: m.x,
                    y: m.y,
                    theta: m.theta,
                });
                let out = k.step(q, Some((m.v, m.omega)));
                StepOutput {
                    input: PlantInput::WheelSpeeds {
                        right: out.wheel_speed_r,
                        left: out.wheel_speed_l,
                    },
                    mode: Mode::Regulate,
                    designed: Designed {
                        nu_d: out.nu_d,
                        omega_d: out.omega_d,
                        ..Designed::default()
                    },
                    error: q.rho,
                    reference: None,
                    switch: None,
                    polar: Some(q),
                    on_bounds: k.on_bounds(),
                }
            }
            Law::Dynamic(d) => {
                let q = self.lift.update(Pose {
                    x: m.x,
                    y: m.y,
                    theta: m.theta,
                });
                let s = DynamicState {
                    polar: q,
                    v: m.v / q.rho.max(RHO_FLOOR),
                    omega: m.omega,
                };
                let out = d.step(s);
                StepOutput {
                    input: PlantInput::WheelTorques {
                        right: out.tau_r,
                        left: out.tau_l,
                    },
                    mode: Mode::Regulate,
                    designed: Designed {
                        tau_v: out.tau_v,
                        tau_omega: out.tau_omega,
                        ..Designed::default()
                    },
                    error: q.rho,
                    reference: None,
                    switch: None,
                    polar: Some(q),
                    on_bounds: d.on_bounds(),
                }
            }
            Law::Tracking {
                tracker,
                reference,
                velocity,
            } => {
                if velocity.is_engaged() && !velocity.is_started() {
                    // Velocity control begins (or resumes) where the robot is. The caller checks
                    // its samples; a non-finite one leaves the reference unstarted and the law's
                    // output non-finite, which the limits turn into the safe output.
                    let _ = velocity.begin(&Start {
                        x: m.x,
                        y: m.y,
                        theta: m.theta,
                        v: m.v,
                        omega: m.omega,
                    });
                }
                let r = if velocity.is_engaged() {
                    velocity.step()
                } else {
                    reference.at(m.t)
                };
                let s = TrackingState {
                    x: m.x,
                    y: m.y,
                    theta: m.theta,
                    v: m.v,
                    omega: m.omega,
                };
                let (out, switch) = tracker.step(&s, &r);
                StepOutput {
                    input: PlantInput::ForceMoment {
                        force: out.tau_v,
                        moment: out.tau_omega,
                    },
                    mode: out.mode.into(),
                    designed: Designed {
                        tau_v: out.tau_v,
                        tau_omega: out.tau_omega,
                        ..Designed::default()
                    },
                    error: out.dist,
                    reference: Some(r),
                    switch,
                    polar: None,
                    on_bounds: OnBounds::default(),
                }
            }
        }
    }

    /// Restarts the lift from a pose's principal angles (a new goal: the old lifted angles
    /// belong to the old goal frame).
    pub fn restart_lift(&mut self, pose: Pose) {
        let q = Polar::from_pose(pose);
        self.lift = Lift::new(q.phi, crate::angles::wrap(q.beta));
    }

    /// Starts the run again from `initial` (the law as the scenario made it): lift, tracking
    /// mode and the integrators' run state; the current tracking reference stays. With
    /// `keep_estimates` the adapted parameter estimates stay too (they describe the robot, not
    /// the run). Copies plain data only: no allocation.
    pub fn restart_from(&mut self, initial: &Controller, keep_estimates: bool) {
        let mut fresh = initial.clone();
        match (&mut fresh.law, &self.law) {
            (Law::Kinematic(f), Law::Kinematic(c)) if keep_estimates => f.keep_estimate_of(c),
            (Law::Dynamic(f), Law::Dynamic(c)) if keep_estimates => f.keep_estimate_of(c),
            (
                Law::Tracking {
                    reference: f,
                    velocity: fv,
                    ..
                },
                Law::Tracking {
                    reference: c,
                    velocity: cv,
                    ..
                },
            ) => {
                *f = *c;
                // Velocity control stays selected; it starts again from the next sample, with
                // no command in force until a new one comes.
                *fv = *cv;
                fv.restart();
            }
            _ => {}
        }
        *self = fresh;
    }

    /// The safe output: the zero of the law's input kind.
    pub fn safe_input(&self) -> PlantInput {
        match self.law {
            Law::Kinematic(_) => PlantInput::WheelSpeeds {
                right: 0.0,
                left: 0.0,
            },
            Law::Dynamic(_) => PlantInput::WheelTorques {
                right: 0.0,
                left: 0.0,
            },
            Law::Tracking { .. } => PlantInput::ForceMoment {
                force: 0.0,
                moment: 0.0,
            },
        }
    }

    /// Freezes (or resumes) adaptation, e.g. while inputs are stale.
    pub fn set_adaptation_frozen(&mut self, frozen: bool) {
        match &mut self.law {
            Law::Kinematic(k) => k.set_frozen(frozen),
            Law::Dynamic(d) => d.set_frozen(frozen),
            Law::Tracking { .. } => {}
        }
    }

    /// Replaces the tracking reference (a new setpoint), leaving velocity control. No effect on
    /// regulation laws.
    pub fn set_reference(&mut self, new: Reference) {
        if let Law::Tracking {
            reference,
            velocity,
            ..
        } = &mut self.law
        {
            *reference = new;
            velocity.disengage();
        }
    }

    /// A velocity command received now (SPEC §11): a tracking law engages velocity control (its
    /// reference starts from the next sample's measured pose) and shapes toward the twist. A
    /// regulation law refuses it, as does a non-finite twist.
    pub fn command_velocity(&mut self, twist: Twist) -> Result<(), CommandRefusal> {
        match &mut self.law {
            Law::Tracking { velocity, .. } => {
                if !twist.is_finite() {
                    return Err(CommandRefusal::Invalid(VelocityError::NotFinite {
                        v: twist.v,
                        omega: twist.omega,
                    }));
                }
                velocity.engage();
                velocity.command(twist).map_err(CommandRefusal::Invalid)
            }
            _ => Err(CommandRefusal::RegulationLaw),
        }
    }

    /// Whether the tracking law follows the reference of velocity commands (engaged and
    /// started from a measured pose), not the scenario's or a setpoint's arc.
    pub fn reference_from_commands(&self) -> bool {
        self.velocity_reference()
            .is_some_and(|v| v.is_engaged() && v.is_started())
    }

    /// The velocity reference generator of a tracking law.
    pub fn velocity_reference(&self) -> Option<&VelocityReference> {
        match &self.law {
            Law::Tracking { velocity, .. } => Some(velocity),
            _ => None,
        }
    }

    /// The reference a tracking law follows at `t`: the velocity reference's current sample
    /// when velocity control is engaged and started (`t` is then not consulted: it is stepped
    /// by period), else the constant-twist reference at `t`.
    pub fn tracking_reference_at(&self, t: f64) -> Option<ReferenceState> {
        match &self.law {
            Law::Tracking {
                reference,
                velocity,
                ..
            } => Some(if velocity.is_engaged() && velocity.is_started() {
                velocity.state()
            } else {
                reference.at(t)
            }),
            _ => None,
        }
    }

    /// Steps each estimate has spent at its bounds (the law's order; zero without bounds).
    pub fn on_bounds(&self) -> OnBounds {
        match &self.law {
            Law::Kinematic(k) => k.on_bounds(),
            Law::Dynamic(d) => d.on_bounds(),
            Law::Tracking { .. } => OnBounds::default(),
        }
    }

    /// The current parameter estimates.
    pub fn estimates(&self) -> Estimates {
        match &self.law {
            Law::Kinematic(k) => {
                let e = k.estimate();
                Estimates {
                    wheel_radius: Some(e.wheel_radius),
                    axle_length: Some(e.axle_length),
                    ..Estimates::default()
                }
            }
            Law::Dynamic(d) => {
                let e = d.estimate();
                let mut out = Estimates {
                    mass: Some(e.mass),
                    inertia: Some(e.inertia),
                    ..Estimates::default()
                };
                if d.adapts_actuator() {
                    out.wheel_radius = Some(e.wheel_radius);
                    out.axle_length = Some(e.wheel_radius / e.wheel_radius_over_axle);
                }
                out
            }
            Law::Tracking { .. } => Estimates::default(),
        }
    }
}
