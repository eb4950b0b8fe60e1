//! Scenarios: the typed form of a TOML scenario file, and its validation into runnable parts.
//!
//! A scenario names the law, its variant, the controller rate, the true robot, the controller's
//! initial estimates, the initial state, the gains and the limits (keys follow SPEC symbols in
//! snake_case). [`Scenario::build`] checks every value against its allowed range and returns a
//! [`Setup`]: a ready [`Controller`], the plant to drive, and the warnings a user should read
//! (for example a ρ0 that cannot guarantee the velocity limits). Parsing files lives elsewhere;
//! this module does no I/O.

use crate::angles::Polar;
use crate::controller::{Controller, Law};
use crate::delay::{LoopDelay, MAX_DELAY_PERIODS};
use crate::dynamic::{DynamicGains, DynamicParams, DynamicRegulator, DynamicVariant};
use crate::kinematic::{
    check_rho0, KinematicGains, KinematicRegulator, KinematicVariant, Rho0Verdict, WheelGeometry,
};
use crate::plant::{PlantInput, PlantModel, PlantState, RobotParams};
use crate::tracking::{d_max_rule, Reference, Tracker, TrackingGains, TrackingVariant};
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    pub wheel_radius: f64,
    pub axle_length: f64,
    pub mass: Option<f64>,
    pub inertia: Option<f64>,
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
    /// physical parameter is finite and positive; the laws' estimates need not stay so (they
    /// are never projected, SPEC §4.2).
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
}

impl Setup {
    /// Period in seconds.
    pub fn period(&self) -> f64 {
        1.0 / self.rate_hz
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
        let (controller, plant_model, initial_state) = match law {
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
                let rs = self.reference.ok_or_else(|| {
                    err(
                        "reference",
                        "missing: law `tracking` requires a [reference] table",
                    )
                })?;
                let (pmax, smax, wmax) =
                    (bounds.position_max, bounds.speed_max, bounds.yaw_rate_max);
                let reference = Reference {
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
                (
                    Controller::new(Law::Tracking { tracker, reference }, 0.0, 0.0),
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
