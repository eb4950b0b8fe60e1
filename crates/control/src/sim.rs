//! The offline sampled-data simulation: controller and plant in one loop, as fast as it runs.
//!
//! Each period k: measure the plant at t_k, step the controller (SPEC §7), enforce the torque
//! limits, hand a [`Row`] to the caller, and integrate the plant over [t_k, t_{k+1}) under the held
//! command — with a loop delay d (SPEC §7.1), under the commands that land in that period
//! ([`DelayLine`]). A run whose state turns non-finite or leaves every plausible range stops with
//! `diverged_at` set instead of panicking: at too low a rate the sampled loop of a stiff scenario
//! really does diverge (SPEC §10), and that is a result to report, not a crash.
//!
//! With `[noise]` the controller measures the state through [`MeasurementNoise`] (the plant
//! daemon's simulator measures the same way), while the rows, the final pose and the goals are
//! judged on the true state. With `[[goals]]` the goal in force changes by plant time
//! ([`GoalSchedule`]) exactly as it does in the real-time control cycle. With `[[commands]]` the
//! velocity commands are received by plant time ([`CommandSchedule`]), each at its sample before
//! the law's step, and the tracking law follows the reference they generate (SPEC §11), advanced
//! once per period inside [`Controller::step`](crate::Controller::step).

use crate::angles::{wrap, Pose};
use crate::controller::{Estimates, Measurement, StepOutput};
use crate::delay::DelayLine;
use crate::goals::{in_goal_frame, GoalSchedule, ORIGIN};
use crate::noise::MeasurementNoise;
use crate::plant::{PlantInput, PlantState};
use crate::projection::OnBounds;
use crate::scenario::{EstimateKey, Setup};
use crate::tracking::{Switch, TrackingMode};
use crate::velocity::CommandSchedule;

/// One control period as recorded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Sample time t_k.
    pub t: f64,
    /// The plant state at t_k: the true state in the offline simulator, the sample received in
    /// the real-time control cycle (the same unless the scenario has `[noise]`).
    pub state: PlantState,
    /// Wheel speeds of the state.
    pub wheel_speeds: (f64, f64),
    /// Body velocities (ν, ω) at t_k: the state's for a dynamic plant, those the wheel speeds
    /// acting at t_k produce for a kinematic one (whose velocities follow the command at once;
    /// without a delay, the applied command's).
    pub velocity: (f64, f64),
    /// What the controller computed.
    pub step: StepOutput,
    /// The command after the limits (it acts from t_k + d, SPEC §7.1).
    pub applied: PlantInput,
    pub saturated: bool,
    /// Estimates after the step's update.
    pub estimates: Estimates,
    /// The step's reference came from velocity commands (SPEC §11), not the scenario's.
    pub reference_from_commands: bool,
}

/// Largest absolute values over a run (NaN-free: 0 where the quantity does not apply).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Peaks {
    pub v: f64,
    pub omega: f64,
    pub wheel_speed_r: f64,
    pub wheel_speed_l: f64,
    pub tau_v: f64,
    pub tau_omega: f64,
    pub tau_r: f64,
    pub tau_l: f64,
    pub nu_d: f64,
    pub omega_d: f64,
}

impl Peaks {
    /// Folds one row into the peaks.
    pub fn update(&mut self, r: &Row) {
        let up = |m: &mut f64, x: f64| *m = m.max(x.abs());
        up(&mut self.v, r.velocity.0);
        up(&mut self.omega, r.velocity.1);
        match r.applied {
            PlantInput::WheelSpeeds { right, left } => {
                up(&mut self.wheel_speed_r, right);
                up(&mut self.wheel_speed_l, left);
                up(&mut self.nu_d, r.step.designed.nu_d);
                up(&mut self.omega_d, r.step.designed.omega_d);
            }
            PlantInput::WheelTorques { right, left } => {
                up(&mut self.tau_r, right);
                up(&mut self.tau_l, left);
                up(&mut self.tau_v, r.step.designed.tau_v);
                up(&mut self.tau_omega, r.step.designed.tau_omega);
            }
            PlantInput::ForceMoment { force, moment } => {
                up(&mut self.tau_v, force);
                up(&mut self.tau_omega, moment);
            }
        }
    }
}

/// The smallest and largest value of each estimate over a run (the initial one included), by
/// `[estimate]` key ([`EstimateKey::ALL`] order); `None` where the law has no such estimate.
/// NaN values are skipped (the final estimates show a non-finite one).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EstimateRanges {
    pub ranges: [Option<(f64, f64)>; 4],
}

impl EstimateRanges {
    /// Folds one set of estimates in.
    pub fn update(&mut self, e: &Estimates) {
        for (k, range) in EstimateKey::ALL.into_iter().zip(&mut self.ranges) {
            if let Some(v) = e.get(k).filter(|v| !v.is_nan()) {
                *range = Some(range.map_or((v, v), |(lo, hi)| (lo.min(v), hi.max(v))));
            }
        }
    }

    /// The range of `key`.
    pub fn get(&self, key: EstimateKey) -> Option<(f64, f64)> {
        self.ranges[key as usize]
    }
}

/// How a run did at one goal: the interval of plant time it was in force, judged on the true
/// pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalOutcome {
    /// When the goal came into force (0 for the scenario's own goal, the origin).
    pub t: f64,
    pub goal: Pose,
    /// The first sample within `goal_tolerance` of it (`None`: never, or no tolerance set).
    pub reached_at: Option<f64>,
    /// Distance to it when the next goal came, or at the end of the run.
    pub error_at_end: f64,
    /// Heading error (wrapped) then, rad.
    pub heading_error_at_end: f64,
}

impl GoalOutcome {
    fn new(t: f64, goal: Pose) -> Self {
        GoalOutcome {
            t,
            goal,
            reached_at: None,
            error_at_end: f64::NAN,
            heading_error_at_end: f64::NAN,
        }
    }

    fn observe(&mut self, t: f64, s: &PlantState, tolerance: Option<f64>) {
        let d = (s.x - self.goal.x).hypot(s.y - self.goal.y);
        if self.reached_at.is_none() && tolerance.is_some_and(|tol| d <= tol) {
            self.reached_at = Some(t);
        }
    }

    fn close(&mut self, s: &PlantState) {
        self.error_at_end = (s.x - self.goal.x).hypot(s.y - self.goal.y);
        self.heading_error_at_end = wrap(s.theta - self.goal.theta);
    }
}

/// The outcome of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    /// Periods run (fewer than planned if the run diverged).
    pub steps: u64,
    pub final_time: f64,
    pub final_state: PlantState,
    /// Distance to goal or to the reference at the final time.
    pub final_error: f64,
    pub estimates: Estimates,
    /// Time at which the state became non-finite or exploded.
    pub diverged_at: Option<f64>,
    pub switches: Vec<(f64, Switch)>,
    pub peaks: Peaks,
    pub saturated_steps: u64,
    /// Each estimate's smallest and largest value over the run.
    pub estimate_range: EstimateRanges,
    /// Steps each estimate spent at its bounds (the law's order; zero without `[adaptation]`).
    pub on_bounds: OnBounds,
    /// With `[noise]`: what the plant measured of the final state (what a plant publishes as
    /// its last sample), beside the true [`final_state`](Self::final_state).
    pub final_measured: Option<PlantState>,
    /// With `[[goals]]`: one entry per goal that came into force, the origin first.
    pub goals: Vec<GoalOutcome>,
}

/// How far beyond its start a state may go before the run counts as diverged: a factor on the
/// initial scale (distance to goal or reference, and speeds).
pub const DIVERGENCE_FACTOR: f64 = 1e6;

/// The divergence bound of a run that starts from `initial`: [`DIVERGENCE_FACTOR`] times its
/// initial scale (distance from the origin plus speeds, at least 1). Public so that the plant
/// daemon ends its runs by exactly the test [`run`] uses.
pub fn divergence_scale(initial: &PlantState) -> f64 {
    DIVERGENCE_FACTOR * (1.0 + initial.x.hypot(initial.y) + initial.v.abs() + initial.omega.abs())
}

/// Whether `s` is non-finite or beyond `scale` (from [`divergence_scale`]) in position or speed:
/// the test after every period of [`run`].
pub fn diverged(s: &PlantState, scale: f64) -> bool {
    !s.is_finite() || s.x.abs().max(s.y.abs()) > scale || s.v.abs() > scale || s.omega.abs() > scale
}

/// What the controller measures of the true state `s` at period `k`.
fn measured(noise: &Option<MeasurementNoise>, k: u64, s: PlantState) -> PlantState {
    noise.as_ref().map_or(s, |n| n.measure(k, &s).state)
}

/// Runs a scenario; `on_row` sees every period.
pub fn run(setup: &Setup, mut on_row: impl FnMut(&Row)) -> RunSummary {
    let mut controller = setup.controller.clone();
    let mut plant = setup.plant();
    let mut line = DelayLine::new(setup.delay, controller.safe_input());
    let dt = setup.period();
    let s0 = setup.initial_state;
    let scale = divergence_scale(&s0);
    let mut peaks = Peaks::default();
    let mut switches = Vec::new();
    let mut saturated_steps = 0;
    let mut diverged_at = None;
    let mut steps = 0;
    let mut estimate_range = EstimateRanges::default();
    estimate_range.update(&controller.estimates());
    // Scripted goals: the control cycle's order (ControlCycle::handle_sample): consult the
    // schedule by the sample's time, measure in the goal frame, restart the lift on a new goal.
    let mut schedule: GoalSchedule = setup.goals.clone();
    let scripted = !schedule.is_empty();
    let mut goal = ORIGIN;
    let mut goals = Vec::new();
    let mut commands: CommandSchedule = setup.commands.clone();
    if scripted {
        goals.push(GoalOutcome::new(0.0, ORIGIN));
    }
    for k in 0..setup.steps {
        let t = k as f64 * dt;
        let state = plant.state();
        let seen = measured(&setup.noise, k, state);
        let mut restart_lift = false;
        if let Some(next) = schedule.update(t) {
            if next != goal {
                goal = next;
                restart_lift = true;
                if let Some(last) = goals.last_mut() {
                    last.close(&state);
                }
                goals.push(GoalOutcome::new(t, goal));
            }
        }
        let m = if scripted {
            let p = in_goal_frame(&goal, seen.x, seen.y, seen.theta);
            Measurement {
                t,
                x: p.x,
                y: p.y,
                theta: p.theta,
                v: seen.v,
                omega: seen.omega,
            }
        } else {
            Measurement {
                t,
                x: seen.x,
                y: seen.y,
                theta: seen.theta,
                v: seen.v,
                omega: seen.omega,
            }
        };
        if restart_lift {
            controller.restart_lift(Pose {
                x: m.x,
                y: m.y,
                theta: m.theta,
            });
        }
        if let Some(twist) = commands.due(t) {
            // Validated against the law and the limits when the scenario was built.
            let _ = controller.command_velocity(twist);
        }
        let step = controller.step(&m);
        let (applied, saturated) = setup.limits.enforce(step.input);
        if let Some(sw) = step.switch {
            switches.push((t, sw));
        }
        line.set(applied);
        let velocity = plant.velocity_under(&line.acting_at_start());
        let row = Row {
            t,
            state,
            wheel_speeds: plant.wheel_speeds(),
            velocity,
            step,
            applied,
            saturated,
            estimates: controller.estimates(),
            reference_from_commands: controller.reference_from_commands(),
        };
        peaks.update(&row);
        estimate_range.update(&row.estimates);
        saturated_steps += saturated as u64;
        if let Some(g) = goals.last_mut() {
            g.observe(t, &state, setup.goal_tolerance);
        }
        on_row(&row);
        if line.advance(&mut plant, dt).is_err() {
            // Setup pairs every law with a plant that takes its input; unreachable by design.
            diverged_at = Some(t);
            break;
        }
        steps = k + 1;
        if diverged(&plant.state(), scale) {
            diverged_at = Some((k + 1) as f64 * dt);
            break;
        }
    }
    let final_time = steps as f64 * dt;
    let fs = plant.state();
    let final_error = match controller.tracking_reference_at(final_time) {
        Some(r) => (r.x - fs.x).hypot(r.y - fs.y),
        None if scripted => (fs.x - goal.x).hypot(fs.y - goal.y),
        _ => fs.x.hypot(fs.y),
    };
    if let Some(g) = goals.last_mut() {
        g.observe(final_time, &fs, setup.goal_tolerance);
        g.close(&fs);
    }
    RunSummary {
        steps,
        final_time,
        final_state: fs,
        final_error,
        estimates: controller.estimates(),
        diverged_at,
        switches,
        peaks,
        saturated_steps,
        estimate_range,
        on_bounds: controller.on_bounds(),
        final_measured: setup.noise.map(|n| n.measure(steps, &fs).state),
        goals,
    }
}

/// "approach->track" style label of a switch.
pub fn switch_label(s: &Switch) -> String {
    let n = |m: TrackingMode| m.as_str();
    format!("{}->{}", n(s.from), n(s.to))
}
