//! Scenarios: the typed form of a TOML scenario file, and its validation into runnable parts.
//!
//! A scenario names the law, its variant, the controller rate, the true robot, the controller's
//! initial estimates, the initial state, the gains and the limits (keys follow SPEC symbols in
//! snake_case), and optionally bounds on the estimates and their projection (`[adaptation]`,
//! SPEC §7.3), the measurement noise of the simulated robot (`[noise]`, §7.4) and the goals of a
//! regulation run (`[[goals]]`, §7.5) or the velocity commands of a tracking run (`[[commands]]`,
//! §11). [`Scenario::build`] checks every value against its allowed range and returns a
//! [`Setup`]: a ready [`Controller`], the plant to drive, and the warnings a user should read
//! (for example a ρ0 that cannot guarantee the velocity limits). Parsing files lives elsewhere;
//! this module does no I/O.

use crate::angles::Polar;
use crate::controller::{Controller, Law};
use crate::delay::{LoopDelay, MAX_DELAY_PERIODS};
use crate::dynamic::{DynamicGains, DynamicParams, DynamicRegulator, DynamicVariant};
use crate::goals::{Goal, GoalSchedule};
use crate::kinematic::{
    check_rho0, KinematicGains, KinematicRegulator, KinematicVariant, Rho0Verdict, WheelGeometry,
};
use crate::noise::MeasurementNoise;
use crate::plant::{PlantInput, PlantModel, PlantState, RobotParams, WheelFriction};
use crate::projection::{Parameter, ParameterBound, Projection, DEFAULT_BOUNDARY_LAYER};
use crate::shaper::{AxisLimits, MotionLimits};
use crate::tracking::{d_max_rule, Reference, Tracker, TrackingGains, TrackingVariant};
use crate::velocity::{CommandSchedule, ScriptedCommand, Twist, VelocityReference};
use core::f64::consts::PI;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// The law a scenario runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LawKind {
    /// Kinematic regulation with wheel-speed adaptation (6.1).
    Kinematic,
    /// Dynamic regulation with mass/inertia adaptation (6.2).
    Dynamic,
    /// Dynamic regulation with mass/inertia and wheel-torque adaptation (6.3).
    DynamicActuator,
    /// Tracking with bounded torques (6.4).
    Tracking,
}

impl LawKind {
    pub fn as_str(self) -> &'static str {
        match self {
            LawKind::Kinematic => "kinematic",
            LawKind::Dynamic => "dynamic",
            LawKind::DynamicActuator => "dynamic_actuator",
            LawKind::Tracking => "tracking",
        }
    }

    fn variants(self) -> &'static [Variant] {
        match self {
            LawKind::Kinematic => &[
                Variant::Adaptive,
                Variant::AdaptiveQ,
                Variant::Native,
                Variant::Ideal,
            ],
            LawKind::Dynamic | LawKind::DynamicActuator => {
                &[Variant::Adaptive, Variant::Native, Variant::Ideal]
            }
            LawKind::Tracking => &[Variant::Switching, Variant::Backstepping],
        }
    }
}

/// The form of the law (SPEC §8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    Adaptive,
    AdaptiveQ,
    Native,
    Ideal,
    Switching,
    Backstepping,
}

impl Variant {
    pub fn as_str(self) -> &'static str {
        match self {
            Variant::Adaptive => "adaptive",
            Variant::AdaptiveQ => "adaptive_q",
            Variant::Native => "native",
            Variant::Ideal => "ideal",
            Variant::Switching => "switching",
            Variant::Backstepping => "backstepping",
        }
    }
}

/// `[robot]`: the true robot (the plant's parameters).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    pub wheel_radius: f64,
    pub axle_length: f64,
    pub mass: Option<f64>,
    pub inertia: Option<f64>,
    /// Viscous friction of each wheel, N·m·s/rad (default 0; dynamic model only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheel_viscous_friction: Option<f64>,
    /// Coulomb friction of each wheel, N·m (default 0; dynamic model only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheel_coulomb_friction: Option<f64>,
}

/// `[motion]`: the limits of the motion shaper (`crate::shaper`), in the scenario's units:
/// every controlled stop follows them, and so do velocity commands. Not `[limits]`: its
/// `v_max`/`omega_max` are the kinematic law's design bounds. Every key has a default derived
/// from the robot and its drive limits (docs/runtime.md, "Controlled stops").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct MotionSection {
    /// Largest |v|.
    pub v_max: Option<f64>,
    /// Largest |ω|.
    pub omega_max: Option<f64>,
    /// Largest |dv/dt|.
    pub accel_max: Option<f64>,
    /// Largest |dω/dt|.
    pub omega_accel_max: Option<f64>,
    /// Largest |d²v/dt²|.
    pub jerk_max: Option<f64>,
    /// Largest |d²ω/dt²|.
    pub omega_jerk_max: Option<f64>,
}

/// `[estimate]`: the controller's initial estimates (and, as `controller::Estimates`, the
/// law's current ones).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimateSection {
    pub wheel_radius: Option<f64>,
    pub axle_length: Option<f64>,
    pub mass: Option<f64>,
    pub inertia: Option<f64>,
}

impl EstimateSection {
    /// The value of `key`, if the table has it.
    pub fn get(&self, key: EstimateKey) -> Option<f64> {
        match key {
            EstimateKey::WheelRadius => self.wheel_radius,
            EstimateKey::AxleLength => self.axle_length,
            EstimateKey::Mass => self.mass,
            EstimateKey::Inertia => self.inertia,
        }
    }

    /// (name, value) pairs of the values present, in a fixed order (the `[estimate]` keys).
    pub fn named(&self) -> impl Iterator<Item = (&'static str, f64)> {
        let e = *self;
        EstimateKey::ALL
            .into_iter()
            .filter_map(move |k| e.get(k).map(|v| (k.name(), v)))
    }

    /// As a fixed array with NaN for the absent ones (wire formats).
    pub fn to_array(&self) -> [f64; 4] {
        [self.wheel_radius, self.axle_length, self.mass, self.inertia]
            .map(|v| v.unwrap_or(f64::NAN))
    }
}

/// A key of `[estimate]`: one of the parameters the adaptive laws estimate (SPEC §10.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimateKey {
    /// R̂, the wheel radius.
    WheelRadius,
    /// L̂, the axle length (the distance between the wheels).
    AxleLength,
    /// m̂, the mass.
    Mass,
    /// Î, the yaw inertia.
    Inertia,
}

impl EstimateKey {
    /// Every key, in the order of the `[estimate]` table, of
    /// [`Estimates`](crate::controller::Estimates) and of the status arrays.
    pub const ALL: [EstimateKey; 4] = [
        EstimateKey::WheelRadius,
        EstimateKey::AxleLength,
        EstimateKey::Mass,
        EstimateKey::Inertia,
    ];

    /// The key's name in the `[estimate]` table: `wheel_radius`, `axle_length`, `mass`,
    /// `inertia`.
    pub fn name(self) -> &'static str {
        match self {
            EstimateKey::WheelRadius => "wheel_radius",
            EstimateKey::AxleLength => "axle_length",
            EstimateKey::Mass => "mass",
            EstimateKey::Inertia => "inertia",
        }
    }

    /// The dotted key errors name: `estimate.wheel_radius`, ….
    pub fn key(self) -> &'static str {
        match self {
            EstimateKey::WheelRadius => "estimate.wheel_radius",
            EstimateKey::AxleLength => "estimate.axle_length",
            EstimateKey::Mass => "estimate.mass",
            EstimateKey::Inertia => "estimate.inertia",
        }
    }

    /// The SPEC's symbol: R̂, L̂, m̂, Î.
    pub fn symbol(self) -> &'static str {
        match self {
            EstimateKey::WheelRadius => "R̂",
            EstimateKey::AxleLength => "L̂",
            EstimateKey::Mass => "m̂",
            EstimateKey::Inertia => "Î",
        }
    }

    /// The unit, in the scenario's own units (those of its `[robot]` table: m or mm, kg or the
    /// paper's units): `length`, `mass` or `mass·length²`.
    pub fn unit(self) -> &'static str {
        match self {
            EstimateKey::WheelRadius | EstimateKey::AxleLength => "length",
            EstimateKey::Mass => "mass",
            EstimateKey::Inertia => "mass·length²",
        }
    }

    /// The key named `name` in the `[estimate]` table.
    pub fn from_name(name: &str) -> Option<EstimateKey> {
        EstimateKey::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The rule [`Scenario::build`] applies to `estimate.<key>` (every law that uses the key
    /// applies this one): the value as accepted, or the error the loader gives for it. A
    /// physical parameter is finite and positive; the laws' estimates need not stay so (the
    /// paper's laws never project them, SPEC §4.2; a scenario may, §7.3).
    pub fn check(self, value: f64) -> Result<f64, ScenarioError> {
        positive(value, self.key())
    }
}

/// `[initial]`: the start state; polar (lifted angles as given) for regulation, Cartesian for
/// tracking. `v` is the forward speed ν in both.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialSection {
    pub rho: Option<f64>,
    pub phi: Option<f64>,
    pub beta: Option<f64>,
    pub x: Option<f64>,
    pub y: Option<f64>,
    pub theta: Option<f64>,
    pub v: Option<f64>,
    pub omega: Option<f64>,
}

/// `[reference]`: the reference unicycle of a tracking scenario.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceSection {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub omega: f64,
}

/// `[gains]`: every gain of every law; each law requires its own.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainsSection {
    pub lambda: Option<f64>,
    pub sigma: Option<f64>,
    /// Kinematic Γ = diag(γ1, γ2).
    pub gamma: Option<[f64; 2]>,
    /// Γ_d = diag(γ_m, γ_I).
    pub gamma_d: Option<[f64; 2]>,
    /// Γ_a = diag(γ_a1, γ_a2).
    pub gamma_a: Option<[f64; 2]>,
    /// Dynamic laws: the estimates hold while ρ is below this (default 0: always adapt).
    pub adapt_min_rho: Option<f64>,
    /// K_b = diag(kb1, kb2).
    pub kb: Option<[f64; 2]>,
    pub kbv: Option<f64>,
    pub kbw: Option<f64>,
    pub ke3: Option<f64>,
    pub ks3: Option<f64>,
    pub kalpha: Option<f64>,
    pub sat: Option<f64>,
    pub vmax_track: Option<f64>,
    pub d_min: Option<f64>,
    pub d_max: Option<f64>,
}

/// `[limits]`: velocity-design limits (kinematic law), the ρ0 of the velocity scaling, and the
/// torque limits enforced on every command.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsSection {
    /// Bound on the designed |ν_d| (kinematic), or the robot's speed limit (tracking, bounds only).
    pub v_max: Option<f64>,
    /// Bound on the designed |ω_d| (kinematic), or the robot's yaw-rate limit (tracking).
    pub omega_max: Option<f64>,
    /// Limit on |τ_v| (force) enforced before a command leaves the controller.
    pub tau_v_max: Option<f64>,
    /// Limit on |τ_ω| (moment) enforced before a command leaves the controller.
    pub tau_omega_max: Option<f64>,
    /// Limit on each |wheel torque| for wheel-torque laws.
    pub tau_wheel_max: Option<f64>,
    /// Limit on each |wheel speed| for the wheel-speed law, rad/s.
    pub wheel_speed_max: Option<f64>,
    /// ρ0 of the velocity scaling k_v = v_max/ρ0 (kinematic).
    pub rho0: Option<f64>,
    /// Run without the limits the law's input kind requires (a warning at every start):
    /// for reproducing a paper run whose torques no drive has, never on hardware.
    #[serde(default)]
    pub unlimited: bool,
}

/// `[workspace]`: the physical range of the robot's states, in the scenario's units (m or mm,
/// as its `[robot]`): initial state, reference and goals must lie in it, and the controller
/// rejects a measured state outside it (invalid: the safe output).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceSection {
    /// Bound on |x| and |y|.
    pub position_max: f64,
    /// Bound on |v|.
    pub speed_max: f64,
    /// Bound on |ω|, rad/s.
    pub yaw_rate_max: f64,
}

/// The range initial states, references and goals must lie in when a scenario has no
/// `[workspace]`: larger than any robot's in either unit the scenarios use (1e6 mm is 1 km,
/// 1e6 m a thousand), so that only a mistyped value (`1e308`) is refused.
pub const DEFAULT_WORKSPACE: Workspace = Workspace {
    position_max: 1.0e6,
    speed_max: 1.0e4,
    yaw_rate_max: 1.0e3,
};

/// A validated `[workspace]` (or [`DEFAULT_WORKSPACE`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workspace {
    pub position_max: f64,
    pub speed_max: f64,
    pub yaw_rate_max: f64,
}

impl Workspace {
    /// Whether a position lies inside.
    pub fn contains_position(&self, x: f64, y: f64) -> bool {
        x.abs() <= self.position_max && y.abs() <= self.position_max
    }

    /// Whether a state (position and speeds) lies inside.
    pub fn contains(&self, s: &PlantState) -> bool {
        self.contains_position(s.x, s.y)
            && s.v.abs() <= self.speed_max
            && s.omega.abs() <= self.yaw_rate_max
    }
}

/// `[loop]`: how the sampled loop runs besides its rate (SPEC §7.1).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopSection {
    /// Dead time d between the sample at t_k and its command taking effect, µs (default 0);
    /// at most [`MAX_DELAY_PERIODS`] periods.
    pub delay_us: Option<f64>,
}

/// A scenario as written in a TOML file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// A short name shown in reports (e.g. "6.1").
    pub scenario: String,
    pub law: LawKind,
    pub variant: Variant,
    pub rate_hz: f64,
    pub duration_s: f64,
    pub robot: RobotSection,
    #[serde(default)]
    pub estimate: EstimateSection,
    pub initial: InitialSection,
    pub reference: Option<ReferenceSection>,
    #[serde(default)]
    pub gains: GainsSection,
    #[serde(default)]
    pub limits: LimitsSection,
    /// The `[workspace]` table (optional: [`DEFAULT_WORKSPACE`] bounds the inputs without it).
    pub workspace: Option<WorkspaceSection>,
    /// The `[loop]` table.
    #[serde(default, rename = "loop")]
    pub timing: LoopSection,
    /// The `[adaptation]` table: bounds on the estimates and their projection (SPEC §7.3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adaptation: Option<AdaptationSection>,
    /// The `[noise]` table: what the simulated robot's measurements add to the truth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise: Option<NoiseSection>,
    /// `[[goals]]`: the poses a regulation run is sent to, by plant time.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub goals: Vec<GoalSection>,
    /// Distance to a goal within which it counts as reached (reports only; the laws have no
    /// tolerance).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_tolerance: Option<f64>,
    /// The `[motion]` table: the shaper's limits (controlled stops, velocity commands).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion: Option<MotionSection>,
    /// `[[commands]]`: the velocity commands a tracking run receives, by plant time (SPEC §11).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub commands: Vec<CommandSection>,
    /// How long a velocity command stays in force, ms (default [`DEFAULT_CMD_TIMEOUT_MS`]; 0:
    /// until the next one). Tracking laws only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cmd_timeout_ms: Option<f64>,
}

/// The default command timeout, ms (diff_drive_controller's).
pub const DEFAULT_CMD_TIMEOUT_MS: f64 = 500.0;

/// One of `[[commands]]`: from plant time `t` on (until the next, or the timeout), the twist
/// (v, ω), in the scenario's units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandSection {
    pub t: f64,
    pub v: f64,
    pub omega: f64,
}

/// `[adaptation]`: physical bounds `[lo, hi]` on the estimates, in the scenario's units, and
/// whether the law projects its estimates onto them (SPEC §7.3). The library converts them into
/// the law's own coordinates (1/R and L/R, R and R/L). With `projection = false` the bounds are
/// only monitored and reported.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdaptationSection {
    /// Project the estimates onto the bounds (`false`: only monitor them).
    pub projection: bool,
    pub wheel_radius: Option<[f64; 2]>,
    pub axle_length: Option<[f64; 2]>,
    pub mass: Option<[f64; 2]>,
    pub inertia: Option<[f64; 2]>,
    /// Share of each interval's half-width the projection's boundary layer takes, in (0, 1)
    /// (default [`DEFAULT_BOUNDARY_LAYER`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub boundary_layer: Option<f64>,
}

impl AdaptationSection {
    /// The bounds given for `key`.
    pub fn get(&self, key: EstimateKey) -> Option<[f64; 2]> {
        match key {
            EstimateKey::WheelRadius => self.wheel_radius,
            EstimateKey::AxleLength => self.axle_length,
            EstimateKey::Mass => self.mass,
            EstimateKey::Inertia => self.inertia,
        }
    }
}

/// `[noise]`: measurement noise and quantisation of the simulated robot ([`crate::noise`]); the
/// plant daemon's simulator applies the same. Absent keys add nothing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseSection {
    /// The seed, in [0, 2^63): equal seeds give equal runs.
    pub seed: i64,
    /// Standard deviation on x and y (length).
    pub position_std: Option<f64>,
    /// Standard deviation on θ, rad.
    pub heading_std: Option<f64>,
    /// Standard deviation on ν (length/s).
    pub speed_std: Option<f64>,
    /// Standard deviation on ω, rad/s.
    pub yaw_rate_std: Option<f64>,
    /// Encoder counts per wheel revolution, in [1, 2^32): the pose in the steps of encoder
    /// odometry.
    pub encoder_steps: Option<i64>,
    /// The wheel speeds' unit, rad/s (e.g. 0.229 rpm = 0.023981 rad/s).
    pub wheel_speed_step: Option<f64>,
}

/// One of `[[goals]]`: from plant time `t` on, regulate to (x, y, θ) (world frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalSection {
    pub t: f64,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

/// A value out of its allowed range, or missing, named by its dotted key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("key `{key}`: {problem}")]
pub struct ScenarioError {
    pub key: String,
    pub problem: String,
}

fn err(key: &str, problem: impl Into<String>) -> ScenarioError {
    ScenarioError {
        key: key.to_string(),
        problem: problem.into(),
    }
}

fn require<T: Copy>(v: Option<T>, key: &str, law: LawKind) -> Result<T, ScenarioError> {
    v.ok_or_else(|| err(key, format!("missing: law `{}` requires it", law.as_str())))
}

fn finite(v: f64, key: &str) -> Result<f64, ScenarioError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(err(key, format!("must be a finite number, got {v}")))
    }
}

fn positive(v: f64, key: &str) -> Result<f64, ScenarioError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(err(key, format!("must be in (0, inf), got {v}")))
    }
}

fn non_negative(v: f64, key: &str) -> Result<f64, ScenarioError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(err(key, format!("must be in [0, inf), got {v}")))
    }
}

fn in_range(v: f64, key: &str, lo: f64, hi: f64) -> Result<f64, ScenarioError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(err(key, format!("must be in [{lo}, {hi}], got {v}")))
    }
}

/// `|v| <= max`, or an error naming `key`, the range and where it comes from.
fn within(v: f64, key: &str, max: f64, from: &str) -> Result<f64, ScenarioError> {
    if v.abs() <= max {
        Ok(v)
    } else {
        Err(err(
            key,
            format!("must be in [-{max}, {max}] ({from}), got {v}"),
        ))
    }
}

fn positive_pair(v: [f64; 2], key: &str) -> Result<Vector2<f64>, ScenarioError> {
    for (i, c) in v.iter().enumerate() {
        if !(c.is_finite() && *c > 0.0) {
            return Err(err(
                key,
                format!("both entries must be in (0, inf), got {c} at index {i}"),
            ));
        }
    }
    Ok(Vector2::new(v[0], v[1]))
}

/// Limits enforced on every command, on the last line before it leaves a controller.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TorqueLimits {
    pub tau_v_max: Option<f64>,
    pub tau_omega_max: Option<f64>,
    pub tau_wheel_max: Option<f64>,
    pub wheel_speed_max: Option<f64>,
}

impl TorqueLimits {
    /// Clamps an input to the limits; returns the input and whether anything was clamped.
    /// A non-finite input becomes the zero input: it must never reach a motor.
    pub fn enforce(&self, input: PlantInput) -> (PlantInput, bool) {
        if !input.is_finite() {
            return (input.zero_like(), true);
        }
        let clamp = |x: f64, lim: Option<f64>| match lim {
            Some(l) if x.abs() > l => (x.clamp(-l, l), true),
            _ => (x, false),
        };
        match input {
            PlantInput::ForceMoment { force, moment } => {
                let (f, a) = clamp(force, self.tau_v_max);
                let (m, b) = clamp(moment, self.tau_omega_max);
                (
                    PlantInput::ForceMoment {
                        force: f,
                        moment: m,
                    },
                    a || b,
                )
            }
            PlantInput::WheelTorques { right, left } => {
                let (r, a) = clamp(right, self.tau_wheel_max);
                let (l, b) = clamp(left, self.tau_wheel_max);
                (PlantInput::WheelTorques { right: r, left: l }, a || b)
            }
            PlantInput::WheelSpeeds { right, left } => {
                let (r, a) = clamp(right, self.wheel_speed_max);
                let (l, b) = clamp(left, self.wheel_speed_max);
                (PlantInput::WheelSpeeds { right: r, left: l }, a || b)
            }
        }
    }
}

/// A validated scenario, ready to run.
#[derive(Debug, Clone)]
pub struct Setup {
    pub name: String,
    pub law: LawKind,
    pub variant: Variant,
    pub rate_hz: f64,
    pub duration_s: f64,
    /// Number of control periods: round(duration · rate).
    pub steps: u64,
    pub controller: Controller,
    pub robot: RobotParams,
    pub plant_model: PlantModel,
    pub initial_state: PlantState,
    pub limits: TorqueLimits,
    /// The section as configured, for reports and plots.
    pub configured_limits: LimitsSection,
    /// The physical range: `[workspace]` as configured, `None` without one (then inputs are
    /// bounded by [`DEFAULT_WORKSPACE`] and states only by the divergence test).
    pub workspace: Option<Workspace>,
    /// `loop.delay_us` as configured (0 when absent).
    pub delay_us: f64,
    /// The loop delay (SPEC §7.1): `loop.delay_us` split into whole periods and an offset.
    pub delay: LoopDelay,
    /// What a user should know before trusting the run (e.g. unguaranteed limits).
    pub warnings: Vec<String>,
    /// `[adaptation]` as validated: the bounds and whether the law projects onto them.
    pub adaptation: Option<Adaptation>,
    /// `[noise]` as validated: what the simulated robot's measurements add to the truth.
    pub noise: Option<MeasurementNoise>,
    /// `[[goals]]`: the goals by plant time (empty: the origin throughout).
    pub goals: GoalSchedule,
    /// `goal_tolerance`, if set.
    pub goal_tolerance: Option<f64>,
    /// `[motion]` as validated, its defaults filled in: what every controlled stop follows.
    pub motion: MotionLimits,
    /// `[[commands]]`: the velocity commands by plant time (empty: none scripted).
    pub commands: CommandSchedule,
    /// `cmd_timeout_ms` as validated, in seconds (0: no timeout).
    pub cmd_timeout_s: f64,
    /// The true robot's wheel friction (`[robot]`; zero unless configured).
    pub friction: WheelFriction,
}

/// A validated `[adaptation]` (SPEC §7.3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Adaptation {
    /// The law projects its estimates onto the bounds (`false`: it only monitors them).
    pub projection: bool,
    /// The boundary layer's share of each interval's half-width.
    pub boundary_layer: f64,
    /// The bounds as configured, by `[estimate]` key ([`EstimateKey::ALL`] order), in the
    /// scenario's units.
    pub configured: [Option<(f64, f64)>; 4],
    /// The interval each estimate the law reports stays in when projected, by `[estimate]` key:
    /// the configured one, except L̂ of the kinematic and actuator laws, which is a ratio of two
    /// projected estimates (L̂ = η̂2/η̂1, R̂/(R/L)^) and so stays in the ratio of their intervals.
    pub estimate_bounds: [Option<(f64, f64)>; 4],
    /// The law's estimates in its own coordinates and order (the order of
    /// [`OnBounds`](crate::projection::OnBounds)).
    pub parameters: [Option<ParameterBound>; 4],
}

impl Adaptation {
    /// The configured bounds of `key`.
    pub fn configured(&self, key: EstimateKey) -> Option<(f64, f64)> {
        self.configured[key as usize]
    }

    /// The interval the law's estimate of `key` stays in when projected.
    pub fn estimate_bounds(&self, key: EstimateKey) -> Option<(f64, f64)> {
        self.estimate_bounds[key as usize]
    }
}

/// The `[estimate]` keys a law adapts.
pub fn estimated_keys(law: LawKind) -> &'static [EstimateKey] {
    match law {
        LawKind::Kinematic => &[EstimateKey::WheelRadius, EstimateKey::AxleLength],
        LawKind::Dynamic => &[EstimateKey::Mass, EstimateKey::Inertia],
        LawKind::DynamicActuator => &EstimateKey::ALL,
        LawKind::Tracking => &[],
    }
}

impl RobotParams {
    /// The true value of `key` (NaN where the scenario has none: mass and inertia of a
    /// kinematic robot).
    pub fn get(&self, key: EstimateKey) -> f64 {
        match key {
            EstimateKey::WheelRadius => self.wheel_radius,
            EstimateKey::AxleLength => self.axle_length,
            EstimateKey::Mass => self.mass,
            EstimateKey::Inertia => self.inertia,
        }
    }
}

/// `[lo, hi]` with `0 < lo < hi`, both finite, or the error naming `key`.
fn bound_pair(v: [f64; 2], key: &str) -> Result<(f64, f64), ScenarioError> {
    let [lo, hi] = v;
    if lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi {
        Ok((lo, hi))
    } else {
        Err(err(
            key,
            format!(
                "must be [lo, hi] with 0 < lo < hi (a physical interval), got [{lo:?}, {hi:?}]"
            ),
        ))
    }
}

impl Scenario {
    /// Validates `[adaptation]` against the law, the robot and the initial estimates, and
    /// converts its bounds into the law's coordinates.
    fn adaptation(
        &self,
        law: LawKind,
        robot: &RobotParams,
    ) -> Result<Option<Adaptation>, ScenarioError> {
        let Some(a) = &self.adaptation else {
            return Ok(None);
        };
        if law == LawKind::Tracking {
            return Err(err(
                "adaptation",
                "law `tracking` estimates no parameters: remove the [adaptation] table",
            ));
        }
        let boundary_layer = match a.boundary_layer {
            None => DEFAULT_BOUNDARY_LAYER,
            Some(v) if v.is_finite() && v > 0.0 && v < 1.0 => v,
            Some(v) => {
                return Err(err(
                    "adaptation.boundary_layer",
                    format!("must be in (0, 1) (a share of each interval's half-width), got {v:?}"),
                ))
            }
        };
        let key_of = |k: EstimateKey| format!("adaptation.{}", k.name());
        let mut configured = [None; 4];
        for k in EstimateKey::ALL {
            if let Some(v) = a.get(k) {
                configured[k as usize] = Some(bound_pair(v, &key_of(k))?);
            }
        }
        for &k in estimated_keys(law) {
            if configured[k as usize].is_none() {
                return Err(err(
                    &key_of(k),
                    format!(
                        "missing: law `{}` estimates {} ({}), and [adaptation] bounds every estimate \
                            of the law: give its physical interval [lo, hi]",
                        law.as_str(),
                        k.symbol(),
                        k.name()
                    ),
                ));
            }
        }
        for k in EstimateKey::ALL {
            let (Some((lo, hi)), truth) = (configured[k as usize], robot.get(k)) else {
                continue;
            };
            if !truth.is_nan() && !(lo..=hi).contains(&truth) {
                return Err(err(
                    &format!("robot.{}", k.name()),
                    format!(
                        "must lie inside its own bounds {} = [{lo:?}, {hi:?}] (the projection of the \
                            estimates assumes the true parameters inside them, SPEC §7.3), got {truth:?}",
                        key_of(k)
                    ),
                ));
            }
        }
        if a.projection {
            for &k in estimated_keys(law) {
                let (lo, hi) = configured[k as usize].expect("checked above");
                if let Some(v) = self.estimate.get(k) {
                    if !(lo..=hi).contains(&v) {
                        return Err(err(
                            k.key(),
                            format!(
                                "must lie inside {} = [{lo:?}, {hi:?}]: projection = true keeps the \
                                    estimates there, got {v:?}",
                                key_of(k)
                            ),
                        ));
                    }
                }
            }
        }
        let c = |k: EstimateKey| configured[k as usize].unwrap_or((f64::NAN, f64::NAN));
        let bound = |p: Parameter, lo: f64, hi: f64| ParameterBound::new(p, lo, hi, boundary_layer);
        let (r, l, m, i) = (
            c(EstimateKey::WheelRadius),
            c(EstimateKey::AxleLength),
            c(EstimateKey::Mass),
            c(EstimateKey::Inertia),
        );
        // The law's coordinates and the true values in them.
        let (parameters, truths): ([Option<ParameterBound>; 4], [f64; 4]) = match law {
            LawKind::Kinematic => (
                [
                    bound(Parameter::InverseWheelRadius, 1.0 / r.1, 1.0 / r.0),
                    bound(Parameter::AxleOverWheelRadius, l.0 / r.1, l.1 / r.0),
                    None,
                    None,
                ],
                [
                    1.0 / robot.wheel_radius,
                    robot.axle_length / robot.wheel_radius,
                    f64::NAN,
                    f64::NAN,
                ],
            ),
            LawKind::Dynamic => (
                [
                    bound(Parameter::Mass, m.0, m.1),
                    bound(Parameter::Inertia, i.0, i.1),
                    None,
                    None,
                ],
                [robot.mass, robot.inertia, f64::NAN, f64::NAN],
            ),
            _ => (
                [
                    bound(Parameter::Mass, m.0, m.1),
                    bound(Parameter::Inertia, i.0, i.1),
                    bound(Parameter::WheelRadius, r.0, r.1),
                    bound(Parameter::WheelRadiusOverAxle, r.0 / l.1, r.1 / l.0),
                ],
                [
                    robot.mass,
                    robot.inertia,
                    robot.wheel_radius,
                    robot.wheel_radius / robot.axle_length,
                ],
            ),
        };
        let needed = match law {
            LawKind::Kinematic | LawKind::Dynamic => 2,
            _ => 4,
        };
        if let Some(i) = (0..needed).find(|&i| parameters[i].is_none()) {
            let keys = match (law, i) {
                (LawKind::Kinematic, 0) => "adaptation.wheel_radius",
                (LawKind::Kinematic, _) | (_, 3) => "adaptation.axle_length",
                (_, 0) => "adaptation.mass",
                (_, 1) => "adaptation.inertia",
                _ => "adaptation.wheel_radius",
            };
            return Err(err(
                keys,
                "the bounds do not convert into a finite interval of the law's estimate \
                 (1/R, L/R or R/L overflows): give physical bounds",
            ));
        }
        if a.projection {
            for (b, truth) in parameters.iter().zip(truths) {
                let Some(b) = b else { continue };
                let (lo, hi) = b.inner();
                if !(lo..=hi).contains(&truth) {
                    let robot_key = match b.parameter {
                        Parameter::InverseWheelRadius | Parameter::WheelRadius => {
                            "robot.wheel_radius"
                        }
                        Parameter::Mass => "robot.mass",
                        Parameter::Inertia => "robot.inertia",
                        _ => "robot.axle_length",
                    };
                    return Err(err(
                        robot_key,
                        format!(
                            "the robot's {} = {truth:?} lies outside [{lo:?}, {hi:?}], its bounds [{:?}, {:?}] less \
                             the projection's boundary layer (adaptation.boundary_layer = \
                             {boundary_layer:?}): the projection's argument assumes the true \
                             parameters there (SPEC §7.3); widen the bounds in [adaptation]",
                            b.parameter.name(),
                            b.lo,
                            b.hi
                        ),
                    ));
                }
            }
        }
        let mut estimate_bounds = [None; 4];
        let pair = |b: &Option<ParameterBound>| b.map(|b| (b.lo, b.hi));
        match law {
            LawKind::Kinematic => {
                if let (Some((e1lo, e1hi)), Some((e2lo, e2hi))) =
                    (pair(&parameters[0]), pair(&parameters[1]))
                {
                    // R̂ = 1/η̂1 and L̂ = η̂2/η̂1, as the law reports them.
                    estimate_bounds[EstimateKey::WheelRadius as usize] =
                        Some((1.0 / e1hi, 1.0 / e1lo));
                    estimate_bounds[EstimateKey::AxleLength as usize] =
                        Some((e2lo / e1hi, e2hi / e1lo));
                }
            }
            LawKind::Dynamic => {
                estimate_bounds[EstimateKey::Mass as usize] = pair(&parameters[0]);
                estimate_bounds[EstimateKey::Inertia as usize] = pair(&parameters[1]);
            }
            _ => {
                estimate_bounds[EstimateKey::Mass as usize] = pair(&parameters[0]);
                estimate_bounds[EstimateKey::Inertia as usize] = pair(&parameters[1]);
                estimate_bounds[EstimateKey::WheelRadius as usize] = pair(&parameters[2]);
                if let (Some((rlo, rhi)), Some((qlo, qhi))) =
                    (pair(&parameters[2]), pair(&parameters[3]))
                {
                    // L̂ = R̂/(R/L)^, as the law reports it.
                    estimate_bounds[EstimateKey::AxleLength as usize] =
                        Some((rlo / qhi, rhi / qlo));
                }
            }
        }
        Ok(Some(Adaptation {
            projection: a.projection,
            boundary_layer,
            configured,
            estimate_bounds,
            parameters,
        }))
    }

    /// Validates `[noise]`.
    fn noise(
        &self,
        robot: &RobotParams,
        bounds: &Workspace,
        where_from: &str,
    ) -> Result<Option<MeasurementNoise>, ScenarioError> {
        let Some(n) = &self.noise else {
            return Ok(None);
        };
        // A standard deviation beyond the range of the quantity it blurs is a typo.
        let std = |v: Option<f64>, key: &str, max: f64, from: &str| match v {
            None => Ok(0.0),
            Some(v) if v.is_finite() && (0.0..=max).contains(&v) => Ok(v),
            Some(v) => Err(err(key, format!("must be in [0, {max}] ({from}), got {v}"))),
        };
        let seed = u64::try_from(n.seed).map_err(|_| {
            err(
                "noise.seed",
                format!("must be in [0, {}], got {}", i64::MAX, n.seed),
            )
        })?;
        let mut m = MeasurementNoise::for_robot(robot, seed);
        m.position_std = std(
            n.position_std,
            "noise.position_std",
            bounds.position_max,
            where_from,
        )?;
        m.heading_std = std(n.heading_std, "noise.heading_std", PI, "a heading")?;
        m.speed_std = std(n.speed_std, "noise.speed_std", bounds.speed_max, where_from)?;
        m.yaw_rate_std = std(
            n.yaw_rate_std,
            "noise.yaw_rate_std",
            bounds.yaw_rate_max,
            where_from,
        )?;
        m.encoder_steps = match n.encoder_steps {
            None => None,
            Some(c) => Some(u32::try_from(c).ok().filter(|&c| c >= 1).ok_or_else(|| {
                err(
                    "noise.encoder_steps",
                    format!(
                        "must be in [1, {}] counts per wheel revolution, got {c}",
                        u32::MAX
                    ),
                )
            })?),
        };
        m.wheel_speed_step = n
            .wheel_speed_step
            .map(|v| positive(v, "noise.wheel_speed_step"))
            .transpose()?;
        Ok(Some(m))
    }

    /// Validates `[[goals]]` and `goal_tolerance`.
    fn goal_schedule(
        &self,
        law: LawKind,
        bounds: &Workspace,
        where_from: &str,
        warnings: &mut Vec<String>,
    ) -> Result<(Vec<Goal>, Option<f64>), ScenarioError> {
        if law == LawKind::Tracking && !self.goals.is_empty() {
            return Err(err(
                "goals",
                "law `tracking` follows its [reference]: [[goals]] are for the regulation laws",
            ));
        }
        let mut goals = Vec::with_capacity(self.goals.len());
        let mut previous: Option<f64> = None;
        for (i, g) in self.goals.iter().enumerate() {
            let key = |k: &str| format!("goals[{i}].{k}");
            let t = non_negative(g.t, &key("t"))?;
            if let Some(p) = previous.filter(|&p| t <= p) {
                return Err(err(
                    &key("t"),
                    format!(
                        "must come after goals[{}].t = {p}: goals are listed in time order, got {t}",
                        i - 1
                    ),
                ));
            }
            previous = Some(t);
            let x = within(
                finite(g.x, &key("x"))?,
                &key("x"),
                bounds.position_max,
                where_from,
            )?;
            let y = within(
                finite(g.y, &key("y"))?,
                &key("y"),
                bounds.position_max,
                where_from,
            )?;
            let theta = finite(g.theta, &key("theta"))?;
            goals.push(Goal {
                t,
                pose: crate::angles::Pose { x, y, theta },
            });
        }
        let late = goals.iter().filter(|g| g.t >= self.duration_s).count();
        if late > 0 {
            warnings.push(format!(
                "goals: {late} of the {} [[goals]] come at or after the run's end (duration_s = {}) \
                    and never come into force",
                goals.len(),
                self.duration_s
            ));
        }
        let tolerance = self
            .goal_tolerance
            .map(|v| positive(v, "goal_tolerance"))
            .transpose()?;
        Ok((goals, tolerance))
    }

    /// Validates `cmd_timeout_ms` (seconds out) and `[[commands]]` against the law and the
    /// shaper's speed limits.
    fn command_schedule(
        &self,
        law: LawKind,
        motion: &MotionLimits,
        warnings: &mut Vec<String>,
    ) -> Result<(Vec<ScriptedCommand>, f64), ScenarioError> {
        if law != LawKind::Tracking {
            let key = if !self.commands.is_empty() {
                Some("commands")
            } else if self.cmd_timeout_ms.is_some() {
                Some("cmd_timeout_ms")
            } else {
                None
            };
            if let Some(key) = key {
                return Err(err(
                    key,
                    format!(
                        "law `{}` regulates to a goal pose: velocity commands drive the reference of \
                         law `tracking` (a regulation run takes [[goals]])",
                        law.as_str()
                    ),
                ));
            }
        }
        let max_ms = crate::velocity::MAX_CMD_TIMEOUT_S * 1e3;
        let timeout_ms = in_range(
            self.cmd_timeout_ms.unwrap_or(DEFAULT_CMD_TIMEOUT_MS),
            "cmd_timeout_ms",
            0.0,
            max_ms,
        )
        .map_err(|e| err(&e.key, format!("{} (0 disables the timeout)", e.problem)))?;
        let mut commands = Vec::with_capacity(self.commands.len());
        let mut previous: Option<f64> = None;
        for (i, c) in self.commands.iter().enumerate() {
            let key = |k: &str| format!("commands[{i}].{k}");
            let t = non_negative(c.t, &key("t"))?;
            if let Some(p) = previous.filter(|&p| t <= p) {
                return Err(err(
                    &key("t"),
                    format!(
                        "must come after commands[{}].t = {p}: commands are listed in time order, got {t}",
                        i - 1
                    ),
                ));
            }
            previous = Some(t);
            let v = within(
                finite(c.v, &key("v"))?,
                &key("v"),
                motion.linear.speed,
                "motion.v_max, the shaper's speed limit",
            )?;
            let omega = within(
                finite(c.omega, &key("omega"))?,
                &key("omega"),
                motion.angular.speed,
                "motion.omega_max, the shaper's yaw-rate limit",
            )?;
            commands.push(ScriptedCommand {
                t,
                twist: Twist { v, omega },
            });
        }
        let late = commands.iter().filter(|c| c.t >= self.duration_s).count();
        if late > 0 {
            warnings.push(format!(
                "commands: {late} of the {} [[commands]] come at or after the run's end \
                 (duration_s = {}) and are never received",
                commands.len(),
                self.duration_s
            ));
        }
        Ok((commands, timeout_ms * 1e-3))
    }
}

impl Setup {
    /// The simulated true robot of this scenario at its initial state: its model, and its
    /// wheel friction.
    pub fn plant(&self) -> crate::plant::Unicycle {
        crate::plant::Unicycle::new(self.robot, self.plant_model, self.initial_state)
            .with_resistance(crate::plant::Resistance {
                friction: self.friction,
                slope: Default::default(),
            })
    }

    /// Period in seconds.
    pub fn period(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// The state the scenario's simulator publishes first: the initial state, as measured
    /// through `[noise]` at period 0 when there is noise.
    pub fn first_sample(&self) -> PlantState {
        self.noise.map_or(self.initial_state, |n| {
            n.measure(0, &self.initial_state).state
        })
    }
}

impl Scenario {
    /// Validates every value and builds the controller and plant.
    pub fn build(&self) -> Result<Setup, ScenarioError> {
        let law = self.law;
        if self.scenario.trim().is_empty() {
            return Err(err("scenario", "must be a non-empty name"));
        }
        if !law.variants().contains(&self.variant) {
            let allowed: Vec<_> = law.variants().iter().map(|v| v.as_str()).collect();
            return Err(err(
                "variant",
                format!(
                    "`{}` is not a variant of law `{}` (allowed: {})",
                    self.variant.as_str(),
                    law.as_str(),
                    allowed.join(", ")
                ),
            ));
        }
        let rate_hz = in_range(self.rate_hz, "rate_hz", 1.0, 1.0e6)?;
        let duration_s = positive(self.duration_s, "duration_s")?;
        let steps_f = (duration_s * rate_hz).round();
        if !(1.0..=1.0e10).contains(&steps_f) {
            return Err(err(
                "duration_s",
                format!("duration_s × rate_hz must give between 1 and 1e10 periods, got {steps_f}"),
            ));
        }
        let delay_us = self.timing.delay_us.unwrap_or(0.0);
        let delay = {
            let key = "loop.delay_us";
            let us = delay_us;
            let max_us = f64::from(MAX_DELAY_PERIODS) * 1e6 / rate_hz;
            LoopDelay::new(us * 1e-6, rate_hz).ok_or_else(|| {
                err(
                    key,
                    format!(
                        "must be in [0, {max_us}] µs (0 to {MAX_DELAY_PERIODS} periods at rate_hz = {rate_hz}), got {us}"
                    ),
                )
            })?
        };
        let r = &self.robot;
        let wheel_radius = positive(r.wheel_radius, "robot.wheel_radius")?;
        let axle_length = positive(r.axle_length, "robot.axle_length")?;
        let needs_dynamics = law != LawKind::Kinematic;
        let mass = match r.mass {
            Some(m) => positive(m, "robot.mass")?,
            None if needs_dynamics => {
                return Err(require(None::<f64>, "robot.mass", law).unwrap_err())
            }
            None => f64::NAN,
        };
        let inertia = match r.inertia {
            Some(i) => positive(i, "robot.inertia")?,
            None if needs_dynamics => {
                return Err(require(None::<f64>, "robot.inertia", law).unwrap_err())
            }
            None => f64::NAN,
        };
        let robot = RobotParams {
            wheel_radius,
            axle_length,
            mass,
            inertia,
        };
        let l = &self.limits;
        let limits = TorqueLimits {
            tau_v_max: l
                .tau_v_max
                .map(|v| positive(v, "limits.tau_v_max"))
                .transpose()?,
            tau_omega_max: l
                .tau_omega_max
                .map(|v| positive(v, "limits.tau_omega_max"))
                .transpose()?,
            tau_wheel_max: l
                .tau_wheel_max
                .map(|v| positive(v, "limits.tau_wheel_max"))
                .transpose()?,
            wheel_speed_max: l
                .wheel_speed_max
                .map(|v| positive(v, "limits.wheel_speed_max"))
                .transpose()?,
        };
        let required: &[(&str, Option<f64>)] = match law {
            LawKind::Kinematic => &[("limits.wheel_speed_max", limits.wheel_speed_max)],
            LawKind::Dynamic | LawKind::DynamicActuator => {
                &[("limits.tau_wheel_max", limits.tau_wheel_max)]
            }
            LawKind::Tracking => &[
                ("limits.tau_v_max", limits.tau_v_max),
                ("limits.tau_omega_max", limits.tau_omega_max),
            ],
        };
        let mut unlimited_warning = None;
        if l.unlimited {
            unlimited_warning = Some(format!(
                "limits.unlimited = true: commands of law `{}` leave without the drive limits it \
                 needs ({}); never run this on hardware",
                law.as_str(),
                required.iter().map(|r| r.0).collect::<Vec<_>>().join(", ")
            ));
        } else if let Some((key, _)) = required.iter().find(|r| r.1.is_none()) {
            return Err(err(
                key,
                format!(
                    "missing: law `{}` commands {}, and every command is clamped to the drive's \
                     limit before it leaves; set it (in (0, inf)) or `limits.unlimited = true` \
                     to run without (a warning at every start)",
                    law.as_str(),
                    match law {
                        LawKind::Kinematic => "wheel speeds",
                        LawKind::Dynamic | LawKind::DynamicActuator => "wheel torques",
                        LawKind::Tracking => "force and moment",
                    }
                ),
            ));
        }
        let workspace = match &self.workspace {
            Some(w) => Some(Workspace {
                position_max: positive(w.position_max, "workspace.position_max")?,
                speed_max: positive(w.speed_max, "workspace.speed_max")?,
                yaw_rate_max: positive(w.yaw_rate_max, "workspace.yaw_rate_max")?,
            }),
            None => None,
        };
        let bounds = workspace.unwrap_or(DEFAULT_WORKSPACE);
        let where_from = if workspace.is_some() {
            "[workspace]"
        } else {
            "the default range (set [workspace] for the robot's own)"
        };
        let g = &self.gains;
        let i = &self.initial;
        let mut warnings = Vec::new();
        let model_of_law = if law == LawKind::Kinematic {
            PlantModel::Kinematic
        } else {
            PlantModel::Dynamic
        };
        let motion = self.motion_limits(model_of_law, &robot, &limits, &bounds)?;
        let (commands, cmd_timeout_s) = self.command_schedule(law, &motion, &mut warnings)?;
        let (mut controller, plant_model, initial_state) = match law {
            LawKind::Kinematic | LawKind::Dynamic | LawKind::DynamicActuator => {
                let rho = non_negative(require(i.rho, "initial.rho", law)?, "initial.rho")?;
                let phi = finite(require(i.phi, "initial.phi", law)?, "initial.phi")?;
                let beta = finite(require(i.beta, "initial.beta", law)?, "initial.beta")?;
                let v = finite(require(i.v, "initial.v", law)?, "initial.v")?;
                let omega = finite(require(i.omega, "initial.omega", law)?, "initial.omega")?;
                for (key, val) in [
                    ("initial.x", i.x),
                    ("initial.y", i.y),
                    ("initial.theta", i.theta),
                ] {
                    if val.is_some() {
                        return Err(err(
                            key,
                            "regulation scenarios start from initial.rho/phi/beta; remove it",
                        ));
                    }
                }
                let pose = Polar { rho, phi, beta }.to_pose();
                let start = PlantState {
                    x: pose.x,
                    y: pose.y,
                    theta: pose.theta,
                    v,
                    omega,
                };
                let lambda = positive(require(g.lambda, "gains.lambda", law)?, "gains.lambda")?;
                let sigma = non_negative(require(g.sigma, "gains.sigma", law)?, "gains.sigma")?;
                let e = &self.estimate;
                let estimate = |k: EstimateKey| k.check(require(e.get(k), k.key(), law)?);
                let est_r = estimate(EstimateKey::WheelRadius)?;
                let est_l = estimate(EstimateKey::AxleLength)?;
                let law_impl = if law == LawKind::Kinematic {
                    let gamma =
                        positive_pair(require(g.gamma, "gains.gamma", law)?, "gains.gamma")?;
                    let v_max = positive(require(l.v_max, "limits.v_max", law)?, "limits.v_max")?;
                    let omega_max = positive(
                        require(l.omega_max, "limits.omega_max", law)?,
                        "limits.omega_max",
                    )?;
                    let rho0 = positive(require(l.rho0, "limits.rho0", law)?, "limits.rho0")?;
                    match check_rho0(lambda, sigma, v_max, omega_max, rho, rho0) {
                        Rho0Verdict::Guaranteed { .. } => {}
                        Rho0Verdict::TooSmall { configured, needed } => warnings.push(format!(
                            "limits: configured rho0 = {configured} cannot guarantee |nu_d| <= {v_max} and \
                             |omega_d| <= {omega_max}: the limits need rho0 >= {needed:.2} (SPEC §3.4)"
                        )),
                        Rho0Verdict::SigmaTooLarge { sigma, sigma_max } => {
                            // The least any sigma allows: the rule at sigma = 0.
                            let floor = crate::kinematic::rho0_needed(lambda, 0.0, v_max, omega_max, rho)
                                .unwrap_or(f64::INFINITY);
                            warnings.push(format!(
                                "limits: configured rho0 = {rho0} cannot guarantee |omega_d| <= {omega_max}: \
                                 sigma = {sigma} must be below omega_max/pi = {sigma_max:.4} for any rho0 to do so, \
                                 and even sigma -> 0 needs rho0 >= {floor:.2} (SPEC §3.4)"
                            ))
                        }
                    }
                    if matches!(self.variant, Variant::Adaptive | Variant::AdaptiveQ) {
                        warnings.push(format!(
                            "limits: with adaptation the applied velocities are bounded by twice the designed \
                             ones (|nu| <= {}, |omega| <= {}) while |eta_err/eta| < 1 (SPEC §2)",
                            2.0 * v_max,
                            2.0 * omega_max
                        ));
                    }
                    let variant = match self.variant {
                        Variant::Adaptive => KinematicVariant::Adaptive,
                        Variant::AdaptiveQ => KinematicVariant::AdaptiveQ,
                        Variant::Native => KinematicVariant::Native,
                        _ => KinematicVariant::Ideal,
                    };
                    Law::Kinematic(KinematicRegulator::new(
                        KinematicGains {
                            k_v: v_max / rho0,
                            lambda,
                            sigma,
                            gamma,
                        },
                        variant,
                        WheelGeometry {
                            wheel_radius: est_r,
                            axle_length: est_l,
                        },
                        WheelGeometry {
                            wheel_radius,
                            axle_length,
                        },
                        rate_hz,
                    ))
                } else {
                    let kb = positive_pair(require(g.kb, "gains.kb", law)?, "gains.kb")?;
                    let gamma_d =
                        positive_pair(require(g.gamma_d, "gains.gamma_d", law)?, "gains.gamma_d")?;
                    let adapt_actuator = law == LawKind::DynamicActuator;
                    let gamma_a = if adapt_actuator {
                        positive_pair(require(g.gamma_a, "gains.gamma_a", law)?, "gains.gamma_a")?
                    } else {
                        Vector2::new(1.0, 1.0)
                    };
                    let est_m = estimate(EstimateKey::Mass)?;
                    let est_i = estimate(EstimateKey::Inertia)?;
                    let variant = match self.variant {
                        Variant::Adaptive => DynamicVariant::Adaptive,
                        Variant::Native => DynamicVariant::Native,
                        _ => DynamicVariant::Ideal,
                    };
                    Law::Dynamic(DynamicRegulator::new(
                        DynamicGains {
                            lambda,
                            sigma,
                            kb,
                            gamma_d,
                            gamma_a,
                            adapt_min_rho: g
                                .adapt_min_rho
                                .map(|v| non_negative(v, "gains.adapt_min_rho"))
                                .transpose()?
                                .unwrap_or(0.0),
                        },
                        variant,
                        adapt_actuator,
                        DynamicParams {
                            mass: est_m,
                            inertia: est_i,
                            wheel_radius: est_r,
                            wheel_radius_over_axle: est_r / est_l,
                        },
                        DynamicParams {
                            mass,
                            inertia,
                            wheel_radius,
                            wheel_radius_over_axle: wheel_radius / axle_length,
                        },
                        rate_hz,
                    ))
                };
                let model = if law == LawKind::Kinematic {
                    PlantModel::Kinematic
                } else {
                    PlantModel::Dynamic
                };
                (Controller::new(law_impl, phi, beta), model, start)
            }
            LawKind::Tracking => {
                let x = finite(require(i.x, "initial.x", law)?, "initial.x")?;
                let y = finite(require(i.y, "initial.y", law)?, "initial.y")?;
                let theta = finite(require(i.theta, "initial.theta", law)?, "initial.theta")?;
                let v = finite(require(i.v, "initial.v", law)?, "initial.v")?;
                let omega = finite(require(i.omega, "initial.omega", law)?, "initial.omega")?;
                for (key, val) in [
                    ("initial.rho", i.rho),
                    ("initial.phi", i.phi),
                    ("initial.beta", i.beta),
                ] {
                    if val.is_some() {
                        return Err(err(
                            key,
                            "tracking scenarios start from initial.x/y/theta; remove it",
                        ));
                    }
                }
                let (pmax, smax, wmax) =
                    (bounds.position_max, bounds.speed_max, bounds.yaw_rate_max);
                let reference = match (self.reference, self.commands.is_empty()) {
                    (Some(rs), true) => Reference {
                        x0: within(
                            finite(rs.x, "reference.x")?,
                            "reference.x",
                            pmax,
                            where_from,
                        )?,
                        y0: within(
                            finite(rs.y, "reference.y")?,
                            "reference.y",
                            pmax,
                            where_from,
                        )?,
                        theta0: finite(rs.theta, "reference.theta")?,
                        v: within(
                            finite(rs.v, "reference.v")?,
                            "reference.v",
                            smax,
                            where_from,
                        )?,
                        omega: within(
                            finite(rs.omega, "reference.omega")?,
                            "reference.omega",
                            wmax,
                            where_from,
                        )?,
                    },
                    (None, true) => return Err(err(
                        "reference",
                        "missing: law `tracking` requires a [reference] table (a constant twist \
                             from a start pose) or [[commands]] (velocity commands)",
                    )),
                    (Some(_), false) => return Err(err(
                        "reference",
                        "a run with [[commands]] tracks the reference of its velocity commands, \
                             started from the initial pose: remove the [reference] table",
                    )),
                    // Velocity commands: the constant-twist reference is the start pose at rest
                    // (what the law would hold if velocity control were left). The initial
                    // pose is checked against the workspace below.
                    (None, false) => Reference {
                        x0: x,
                        y0: y,
                        theta0: theta,
                        v: 0.0,
                        omega: 0.0,
                    },
                };
                let p = |v: Option<f64>, key: &str| -> Result<f64, ScenarioError> {
                    positive(require(v, key, law)?, key)
                };
                let gains = TrackingGains {
                    kbv: p(g.kbv, "gains.kbv")?,
                    kbw: p(g.kbw, "gains.kbw")?,
                    ke3: p(g.ke3, "gains.ke3")?,
                    ks3: p(g.ks3, "gains.ks3")?,
                    kalpha: p(g.kalpha, "gains.kalpha")?,
                    sat: p(g.sat, "gains.sat")?,
                    vmax_track: p(g.vmax_track, "gains.vmax_track")?,
                    d_min: p(g.d_min, "gains.d_min")?,
                    d_max: p(g.d_max, "gains.d_max")?,
                };
                if gains.d_min >= gains.d_max {
                    return Err(err(
                        "gains.d_min",
                        format!(
                            "must be below gains.d_max = {}, got {}",
                            gains.d_max, gains.d_min
                        ),
                    ));
                }
                let rule = d_max_rule(gains.d_min, gains.ke3);
                if gains.d_max < 0.99 * rule {
                    warnings.push(format!(
                        "gains: d_max = {} is inside the tracker's level set radius sqrt(d_min^2 + 4 ke3) = {rule:.4}: \
                         the hysteresis may switch back (SPEC §6.5)",
                        gains.d_max
                    ));
                }
                let variant = if self.variant == Variant::Backstepping {
                    TrackingVariant::Backstepping
                } else {
                    TrackingVariant::Switching
                };
                let tracker = Tracker::new(gains, variant, mass, inertia);
                let mut velocity = VelocityReference::new(motion, 1.0 / rate_hz, cmd_timeout_s)
                    .map_err(|e| err("cmd_timeout_ms", e.to_string()))?;
                if !commands.is_empty() {
                    // Scripted commands: velocity control from the first sample on.
                    velocity.engage();
                }
                (
                    Controller::new(
                        Law::Tracking {
                            tracker,
                            reference,
                            velocity,
                        },
                        0.0,
                        0.0,
                    ),
                    PlantModel::Dynamic,
                    PlantState {
                        x,
                        y,
                        theta,
                        v,
                        omega,
                    },
                )
            }
        };
        let adaptation = self.adaptation(law, &robot)?;
        if let Some(a) = &adaptation {
            if matches!(self.variant, Variant::Adaptive | Variant::AdaptiveQ) {
                match controller.law_mut() {
                    Law::Kinematic(k) => {
                        let p = Projection::new([a.parameters[0], a.parameters[1]], a.projection);
                        *k = k.clone().with_projection(p);
                    }
                    Law::Dynamic(d) => {
                        *d = d
                            .clone()
                            .with_projection(Projection::new(a.parameters, a.projection));
                    }
                    Law::Tracking { .. } => {}
                }
            }
        }
        let noise = self.noise(&robot, &bounds, where_from)?;
        let (goals, goal_tolerance) =
            self.goal_schedule(law, &bounds, where_from, &mut warnings)?;
        let polar = law != LawKind::Tracking;
        let (kx, ky) = if polar {
            ("initial.rho", "initial.rho")
        } else {
            ("initial.x", "initial.y")
        };
        within(initial_state.x, kx, bounds.position_max, where_from)?;
        within(initial_state.y, ky, bounds.position_max, where_from)?;
        within(initial_state.v, "initial.v", bounds.speed_max, where_from)?;
        within(
            initial_state.omega,
            "initial.omega",
            bounds.yaw_rate_max,
            where_from,
        )?;
        warnings.extend(unlimited_warning);
        if plant_model == PlantModel::Kinematic
            && (limits.tau_v_max.is_some() || limits.tau_omega_max.is_some())
        {
            warnings.push(
                "limits: torque limits have no effect on a kinematic (wheel-speed) law".into(),
            );
        }
        let friction = self.friction(plant_model, &mut warnings)?;
        Ok(Setup {
            name: self.scenario.clone(),
            law,
            variant: self.variant,
            rate_hz,
            duration_s,
            steps: steps_f as u64,
            controller,
            robot,
            plant_model,
            initial_state,
            limits,
            configured_limits: self.limits,
            workspace,
            delay_us,
            delay,
            warnings,
            adaptation,
            noise,
            goals: GoalSchedule::new(goals, 1.0 / rate_hz),
            goal_tolerance,
            motion,
            commands: CommandSchedule::new(commands, 1.0 / rate_hz),
            cmd_timeout_s,
            friction,
        })
    }

    /// `[robot]`'s wheel friction, checked.
    fn friction(
        &self,
        model: PlantModel,
        warnings: &mut Vec<String>,
    ) -> Result<WheelFriction, ScenarioError> {
        let r = &self.robot;
        let get = |v: Option<f64>, key: &str| v.map(|v| non_negative(v, key)).transpose();
        let friction = WheelFriction {
            viscous: get(r.wheel_viscous_friction, "robot.wheel_viscous_friction")?.unwrap_or(0.0),
            coulomb: get(r.wheel_coulomb_friction, "robot.wheel_coulomb_friction")?.unwrap_or(0.0),
        };
        if model == PlantModel::Kinematic && !friction.is_zero() {
            warnings.push(
                "robot: wheel friction has no effect on a kinematic (wheel-speed) plant".into(),
            );
        }
        Ok(friction)
    }

    /// `[motion]` with its defaults: speeds from `[limits]` (else the workspace), accelerations
    /// half of what the drive limits give the robot (a wheel-speed robot: from rest to its
    /// speed limit in half a second), jerks ten times the accelerations per second. An
    /// acceleration beyond the drive's authority is refused: a stop that asks more than the
    /// drive has would not follow its profile.
    fn motion_limits(
        &self,
        model: PlantModel,
        robot: &RobotParams,
        limits: &TorqueLimits,
        bounds: &Workspace,
    ) -> Result<MotionLimits, ScenarioError> {
        let m = self.motion.unwrap_or_default();
        let l = &self.limits;
        let (r, axle) = (robot.wheel_radius, robot.axle_length);
        let wheel_speed = limits.wheel_speed_max;
        let v_default = l
            .v_max
            .or(wheel_speed.map(|w| w * r))
            .unwrap_or(bounds.speed_max)
            .min(bounds.speed_max);
        let w_default = l
            .omega_max
            .or(wheel_speed.map(|w| 2.0 * w * r / axle))
            .unwrap_or(bounds.yaw_rate_max)
            .min(bounds.yaw_rate_max);
        let v_max = m
            .v_max
            .map(|v| positive(v, "motion.v_max"))
            .transpose()?
            .unwrap_or(v_default);
        let omega_max = m
            .omega_max
            .map(|v| positive(v, "motion.omega_max"))
            .transpose()?
            .unwrap_or(w_default);
        // What the drive limits let the robot reach: (largest dv/dt, largest dω/dt).
        let authority = match model {
            PlantModel::Kinematic => (None, None),
            PlantModel::Dynamic => {
                let per_wheel = limits.tau_wheel_max;
                let linear = limits
                    .tau_v_max
                    .or(per_wheel.map(|t| 2.0 * t / r))
                    .map(|f| f / robot.mass);
                let angular = limits
                    .tau_omega_max
                    .or(per_wheel.map(|t| t * axle / r))
                    .map(|mo| mo / robot.inertia);
                (linear, angular)
            }
        };
        let accel_default = |auth: Option<f64>, speed: f64| match (model, auth) {
            (PlantModel::Dynamic, Some(a)) => 0.5 * a,
            // No drive limit (`limits.unlimited`): a paper run with torques no drive has.
            (PlantModel::Dynamic, None) => 1.0,
            (PlantModel::Kinematic, _) => 2.0 * speed,
        };
        let accel = |v: Option<f64>, key: &str, auth: Option<f64>, speed: f64, what: &str| {
            let a = match v {
                Some(v) => positive(v, key)?,
                None => accel_default(auth, speed),
            };
            match auth {
                Some(max) if a > max => Err(err(
                    key,
                    format!(
                        "must be in (0, {max}] ({what} the drive limits give the robot), got {a}"
                    ),
                )),
                _ => Ok(a),
            }
        };
        let accel_max = accel(
            m.accel_max,
            "motion.accel_max",
            authority.0,
            v_max,
            "the acceleration",
        )?;
        let omega_accel_max = accel(
            m.omega_accel_max,
            "motion.omega_accel_max",
            authority.1,
            omega_max,
            "the angular acceleration",
        )?;
        let jerk = |v: Option<f64>, key: &str, a: f64| match v {
            Some(v) => positive(v, key),
            None => Ok(10.0 * a),
        };
        Ok(MotionLimits {
            linear: AxisLimits {
                speed: v_max,
                accel: accel_max,
                jerk: jerk(m.jerk_max, "motion.jerk_max", accel_max)?,
            },
            angular: AxisLimits {
                speed: omega_max,
                accel: omega_accel_max,
                jerk: jerk(m.omega_jerk_max, "motion.omega_jerk_max", omega_accel_max)?,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wheel_speeds_are_clamped_to_their_limit_and_reported_saturated() {
        let limits = TorqueLimits {
            wheel_speed_max: Some(2.0),
            ..Default::default()
        };
        let (out, saturated) = limits.enforce(PlantInput::WheelSpeeds {
            right: 3.5,
            left: -1.0,
        });
        assert_eq!(
            out,
            PlantInput::WheelSpeeds {
                right: 2.0,
                left: -1.0
            }
        );
        assert!(saturated);
        let (out, saturated) = limits.enforce(PlantInput::WheelSpeeds {
            right: f64::NAN,
            left: 1.0,
        });
        assert_eq!(
            out,
            PlantInput::WheelSpeeds {
                right: 0.0,
                left: 0.0
            }
        );
        assert!(saturated, "a non-finite command becomes zero");
    }
}
