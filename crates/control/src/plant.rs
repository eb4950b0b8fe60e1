//! Robot models: the Cartesian unicycle the controllers drive (SPEC §7).
//!
//! The plant is deliberately *not* written in the controller's polar coordinates: a real robot
//! is Cartesian, has no singularity at the goal, and takes wheel commands. Two models exist: the
//! kinematic one (wheel-speed inputs, velocities follow the command instantly) and the dynamic one
//! (wheel torques or body force/moment, with mass and inertia). Both integrate with classic RK4 in
//! sub-steps of at most 1 ms over each control period, under a zero-order-hold input.

use nalgebra::Vector5;

/// The true robot: wheel radius R, axle length L, mass m, yaw inertia I.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotParams {
    pub wheel_radius: f64,
    pub axle_length: f64,
    pub mass: f64,
    pub inertia: f64,
}

/// Wheel friction, the same on each wheel: a torque `−b·w − c·tanh(w/w_c)` on a wheel turning
/// at w (viscous b, Coulomb c, regularised over [`COULOMB_SPEED`] so that the model stays
/// smooth for RK4). Zero by default: the paper's robots have none.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelFriction {
    /// Viscous friction b, N·m·s/rad (torque per wheel speed).
    pub viscous: f64,
    /// Coulomb friction c, N·m.
    pub coulomb: f64,
}

/// The wheel speed over which Coulomb friction builds up, rad/s: `tanh(w/w_c)` reaches 0.76 of
/// it at w_c. Small beside any speed the robot drives at, large enough for RK4 at 1 ms
/// sub-steps on robots of a few kilograms.
pub const COULOMB_SPEED: f64 = 0.01;

impl WheelFriction {
    /// Whether there is none.
    pub fn is_zero(&self) -> bool {
        self.viscous == 0.0 && self.coulomb == 0.0
    }

    /// The friction torque on a wheel turning at `w`.
    pub fn torque(&self, w: f64) -> f64 {
        -self.viscous * w - self.coulomb * (w / COULOMB_SPEED).tanh()
    }
}

/// A floor inclined by `angle` (rad), falling steepest towards the world heading `downhill`
/// (rad): gravity pulls the robot along its heading θ with `m g sin(angle) cos(θ − downhill)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Slope {
    /// Inclination, rad.
    pub angle: f64,
    /// World heading of the steepest descent, rad.
    pub downhill: f64,
}

/// Standard gravity, m/s².
pub const GRAVITY: f64 = 9.80665;

/// What resists or pushes the dynamic robot besides its inputs: wheel friction and the floor's
/// slope. None by default.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Resistance {
    pub friction: WheelFriction,
    pub slope: Slope,
}

impl Resistance {
    /// Whether there is none (the paper's model, exactly).
    pub fn is_none(&self) -> bool {
        self.friction.is_zero() && self.slope.angle == 0.0
    }

    /// Body force and moment of friction and slope on robot `p` at heading `theta` with body
    /// speeds (v, ω).
    pub fn force_moment(&self, p: &RobotParams, theta: f64, v: f64, omega: f64) -> (f64, f64) {
        let wr = (v + p.axle_length * omega / 2.0) / p.wheel_radius;
        let wl = (v - p.axle_length * omega / 2.0) / p.wheel_radius;
        let (tr, tl) = (self.friction.torque(wr), self.friction.torque(wl));
        let gravity = if self.slope.angle == 0.0 {
            0.0
        } else {
            p.mass * GRAVITY * self.slope.angle.sin() * (theta - self.slope.downhill).cos()
        };
        (
            (tr + tl) / p.wheel_radius + gravity,
            p.axle_length * (tr - tl) / (2.0 * p.wheel_radius),
        )
    }
}

/// What the controller commands, held constant over one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlantInput {
    /// Wheel angular speeds (w_r, w_l).
    WheelSpeeds { right: f64, left: f64 },
    /// Wheel torques (τ_r, τ_l).
    WheelTorques { right: f64, left: f64 },
    /// Body force and yaw moment (τ_v, τ_ω).
    ForceMoment { force: f64, moment: f64 },
}

impl PlantInput {
    /// The same kind of input with zero magnitude: the safe output.
    pub fn zero_like(&self) -> PlantInput {
        match self {
            PlantInput::WheelSpeeds { .. } => PlantInput::WheelSpeeds {
                right: 0.0,
                left: 0.0,
            },
            PlantInput::WheelTorques { .. } => PlantInput::WheelTorques {
                right: 0.0,
                left: 0.0,
            },
            PlantInput::ForceMoment { .. } => PlantInput::ForceMoment {
                force: 0.0,
                moment: 0.0,
            },
        }
    }

    /// The two components, in the order of the variant.
    pub fn components(&self) -> [f64; 2] {
        match *self {
            PlantInput::WheelSpeeds { right, left } | PlantInput::WheelTorques { right, left } => {
                [right, left]
            }
            PlantInput::ForceMoment { force, moment } => [force, moment],
        }
    }

    pub fn is_finite(&self) -> bool {
        self.components().iter().all(|c| c.is_finite())
    }
}

/// Which equations of motion the plant integrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantModel {
    /// x' = ν cos θ, y' = ν sin θ, θ' = ω with (ν, ω) set by the wheel speeds.
    Kinematic,
    /// The same plus ν' = F/m, ω' = M/I.
    Dynamic,
}

/// The robot's state: pose and body velocities.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PlantState {
    pub x: f64,
    pub y: f64,
    /// Integrated (continuous) heading.
    pub theta: f64,
    /// Forward speed ν.
    pub v: f64,
    pub omega: f64,
}

impl PlantState {
    fn to_vector(self) -> Vector5<f64> {
        Vector5::new(self.x, self.y, self.theta, self.v, self.omega)
    }

    fn from_vector(s: &Vector5<f64>) -> Self {
        PlantState {
            x: s[0],
            y: s[1],
            theta: s[2],
            v: s[3],
            omega: s[4],
        }
    }

    pub fn is_finite(&self) -> bool {
        self.to_vector().iter().all(|c| c.is_finite())
    }
}

/// Why an input cannot drive a model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("a kinematic plant takes wheel speeds, not torques")]
pub struct InputMismatch;

/// The simulated unicycle.
#[derive(Debug, Clone)]
pub struct Unicycle {
    params: RobotParams,
    model: PlantModel,
    state: PlantState,
    max_substep: f64,
    /// Friction and slope (dynamic model only; none by default).
    resistance: Resistance,
}

impl Unicycle {
    pub fn new(params: RobotParams, model: PlantModel, initial: PlantState) -> Self {
        Unicycle {
            params,
            model,
            state: initial,
            max_substep: 1e-3,
            resistance: Resistance::default(),
        }
    }

    /// The same robot with friction and a slope (they act on the dynamic model only: the
    /// kinematic one imposes its wheel speeds).
    pub fn with_resistance(mut self, resistance: Resistance) -> Self {
        self.resistance = resistance;
        self
    }

    pub fn resistance(&self) -> &Resistance {
        &self.resistance
    }

    pub fn params(&self) -> &RobotParams {
        &self.params
    }

    pub fn model(&self) -> PlantModel {
        self.model
    }

    pub fn state(&self) -> PlantState {
        self.state
    }

    /// Sets the state (tests, resets).
    pub fn set_state(&mut self, s: PlantState) {
        self.state = s;
    }

    /// Wheel angular speeds (w_r, w_l) of the current body velocities.
    pub fn wheel_speeds(&self) -> (f64, f64) {
        let p = &self.params;
        let s = &self.state;
        (
            (s.v + p.axle_length * s.omega / 2.0) / p.wheel_radius,
            (s.v - p.axle_length * s.omega / 2.0) / p.wheel_radius,
        )
    }

    /// Body velocities (ν, ω) while `input` is held: the kinematic model's follow the wheel
    /// speeds at once; the dynamic model's are its state.
    pub fn velocity_under(&self, input: &PlantInput) -> (f64, f64) {
        match (self.model, *input) {
            (PlantModel::Kinematic, PlantInput::WheelSpeeds { right, left }) => {
                let p = &self.params;
                (
                    p.wheel_radius * (right + left) / 2.0,
                    p.wheel_radius * (right - left) / p.axle_length,
                )
            }
            _ => (self.state.v, self.state.omega),
        }
    }

    /// Body force and moment of an input on the dynamic model: the true wheel-torque map.
    pub fn force_moment(&self, input: &PlantInput) -> Result<(f64, f64), InputMismatch> {
        let p = &self.params;
        match *input {
            PlantInput::WheelTorques { right, left } => Ok((
                (right + left) / p.wheel_radius,
                p.axle_length * (right - left) / (2.0 * p.wheel_radius),
            )),
            PlantInput::ForceMoment { force, moment } => Ok((force, moment)),
            PlantInput::WheelSpeeds { .. } => Err(InputMismatch),
        }
    }

    /// Number of RK4 sub-steps for a period of `dt` seconds (h ≤ 1 ms).
    pub fn substeps(&self, dt: f64) -> usize {
        ((dt / self.max_substep) * (1.0 - 1e-12)).ceil().max(1.0) as usize
    }

    /// Advances the robot by `dt` seconds under a held input.
    pub fn advance(&mut self, input: &PlantInput, dt: f64) -> Result<(), InputMismatch> {
        let n = self.substeps(dt);
        let h = dt / n as f64;
        match (self.model, *input) {
            (PlantModel::Kinematic, PlantInput::WheelSpeeds { right, left }) => {
                let p = &self.params;
                // The physical round trip through the wheels (SPEC §3.2, numerical note).
                let nu = p.wheel_radius * (right + left) / 2.0;
                let omega = p.wheel_radius * (right - left) / p.axle_length;
                let mut s = self.state.to_vector();
                s[3] = nu;
                s[4] = omega;
                let f = |s: &Vector5<f64>| {
                    Vector5::new(nu * s[2].cos(), nu * s[2].sin(), omega, 0.0, 0.0)
                };
                for _ in 0..n {
                    s = rk4(&f, &s, h);
                }
                self.state = PlantState::from_vector(&s);
                Ok(())
            }
            (PlantModel::Kinematic, _) => Err(InputMismatch),
            (PlantModel::Dynamic, input) => {
                let (force, moment) = self.force_moment(&input)?;
                let p = self.params;
                let (acc, alpha) = (force / p.mass, moment / p.inertia);
                let mut s = self.state.to_vector();
                if self.resistance.is_none() {
                    // The paper's model, operation for operation.
                    let f = |s: &Vector5<f64>| {
                        Vector5::new(s[3] * s[2].cos(), s[3] * s[2].sin(), s[4], acc, alpha)
                    };
                    for _ in 0..n {
                        s = rk4(&f, &s, h);
                    }
                } else {
                    let r = self.resistance;
                    let f = |s: &Vector5<f64>| {
                        let (fr, mr) = r.force_moment(&p, s[2], s[3], s[4]);
                        Vector5::new(
                            s[3] * s[2].cos(),
                            s[3] * s[2].sin(),
                            s[4],
                            acc + fr / p.mass,
                            alpha + mr / p.inertia,
                        )
                    };
                    for _ in 0..n {
                        s = rk4(&f, &s, h);
                    }
                }
                self.state = PlantState::from_vector(&s);
                Ok(())
            }
        }
    }
}

/// One classic Runge–Kutta step.
#[inline]
pub fn rk4<F: Fn(&Vector5<f64>) -> Vector5<f64>>(f: &F, s: &Vector5<f64>, h: f64) -> Vector5<f64> {
    let k1 = f(s);
    let k2 = f(&(s + k1 * (h / 2.0)));
    let k3 = f(&(s + k2 * (h / 2.0)));
    let k4 = f(&(s + k3 * h));
    s + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROBOT: RobotParams = RobotParams {
        wheel_radius: 0.1,
        axle_length: 0.5,
        mass: 10.0,
        inertia: 1.0,
    };

    #[test]
    fn straight_line_and_turn_in_place() {
        let mut p = Unicycle::new(
            ROBOT,
            PlantModel::Kinematic,
            PlantState {
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
            },
        );
        p.advance(
            &PlantInput::WheelSpeeds {
                right: 10.0,
                left: 10.0,
            },
            1.0,
        )
        .unwrap();
        assert!((p.state().x - 1.0).abs() < 1e-12 && p.state().y.abs() < 1e-12);
        p.advance(
            &PlantInput::WheelSpeeds {
                right: 1.0,
                left: -1.0,
            },
            1.0,
        )
        .unwrap();
        assert!((p.state().theta - 0.4).abs() < 1e-12);
        assert!((p.state().x - 1.0).abs() < 1e-12);
    }

    #[test]
    fn wheel_torques_give_force_and_moment() {
        let p = Unicycle::new(
            ROBOT,
            PlantModel::Dynamic,
            PlantState {
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
            },
        );
        let (f, m) = p
            .force_moment(&PlantInput::WheelTorques {
                right: 1.0,
                left: 0.5,
            })
            .unwrap();
        assert!((f - 15.0).abs() < 1e-12 && (m - 1.25).abs() < 1e-12);
        assert!(p
            .force_moment(&PlantInput::WheelSpeeds {
                right: 0.0,
                left: 0.0
            })
            .is_err());
    }

    #[test]
    fn friction_brings_a_coasting_robot_to_rest_and_a_slope_pulls_it_downhill() {
        let start = PlantState {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
            v: 1.0,
            omega: 0.5,
        };
        let zero = PlantInput::WheelTorques {
            right: 0.0,
            left: 0.0,
        };
        let friction = WheelFriction {
            viscous: 0.05,
            coulomb: 0.2,
        };
        let mut p = Unicycle::new(ROBOT, PlantModel::Dynamic, start).with_resistance(Resistance {
            friction,
            slope: Slope::default(),
        });
        for _ in 0..5000 {
            p.advance(&zero, 1e-3).unwrap();
        }
        let s = p.state();
        assert!(s.v.abs() < 1e-3 && s.omega.abs() < 1e-3, "{s:?}");
        assert!(s.x > 0.05, "it coasted before it stopped: {s:?}");
        // Without friction it coasts on.
        let mut free = Unicycle::new(ROBOT, PlantModel::Dynamic, start);
        free.advance(&zero, 5.0).unwrap();
        assert_eq!(free.state().v, 1.0);
        // Downhill along +x, heading +x, from rest: it accelerates at g sin(5°).
        let slope = Slope {
            angle: 5f64.to_radians(),
            downhill: 0.0,
        };
        let rest = PlantState {
            v: 0.0,
            omega: 0.0,
            ..start
        };
        let mut hill =
            Unicycle::new(ROBOT, PlantModel::Dynamic, rest).with_resistance(Resistance {
                friction: WheelFriction::default(),
                slope,
            });
        hill.advance(&zero, 1.0).unwrap();
        let g = GRAVITY * slope.angle.sin();
        assert!((hill.state().v - g).abs() < 1e-9, "{:?}", hill.state());
        // Friction above the slope's pull keeps it where it is (up to the regularisation).
        let pull = ROBOT.mass * g * ROBOT.wheel_radius / 2.0;
        let mut held =
            Unicycle::new(ROBOT, PlantModel::Dynamic, rest).with_resistance(Resistance {
                friction: WheelFriction {
                    viscous: 0.0,
                    coulomb: 2.0 * pull,
                },
                slope,
            });
        held.advance(&zero, 5.0).unwrap();
        assert!(held.state().x.abs() < 0.01, "{:?}", held.state());
    }

    #[test]
    fn substeps_keep_h_at_most_1ms() {
        let p = Unicycle::new(
            ROBOT,
            PlantModel::Dynamic,
            PlantState {
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
            },
        );
        assert_eq!(p.substeps(1e-3), 1);
        assert_eq!(p.substeps(1e-4), 1);
        assert_eq!(p.substeps(1e-2), 10);
        assert_eq!(p.substeps(2e-3), 2);
    }
}
