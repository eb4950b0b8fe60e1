//! The conformance suite every [`PlantBackend`] must pass.
//!
//! # Overview
//!
//! Each check is a function that takes a *factory* (a closure returning a fresh, un-started
//! backend of a robot **at rest**) and a [`Spec`] (the period, an input that pushes the robot
//! forward, one that turns it, tolerances), drives fresh backends through the calls of the
//! [contract](crate::backend#contract) and returns `Err` with what it saw when a rule is broken.
//! [`run_all`] runs every check and returns one [`Outcome`] per check.
//!
//! # Why
//!
//! The plant loop trusts its backend on the points listed in the contract (zero means no effort,
//! `disable` really cuts the torque, wheel angles agree with wheel speeds so that the controlled
//! stop can hold a position, samples are finite and flagged honestly, time moves forward),
//! and a hardware bridge is the part of the system that is hardest to test on the robot. Writing
//! the rules down as executable checks lets the simulator prove them now
//! (`tests/conformance.rs`) and lets a bridge run the very same functions against its
//! hardware-in-the-loop fake, so "it behaves like the simulator where it matters" is a test
//! result rather than a hope.
//!
//! The checks only use the trait, never the simulator's internals, and their tolerances are
//! relative to the motion they provoke, so a fake with friction or sensor noise can pass them.

use rtdrive_control::PlantInput;

use crate::backend::{BackendError, Period, PlantBackend, Sample, StartContext};
use crate::stop::{motion_of, PlantStop, StopCause, StopConfig};

pub mod stops;

/// What the checks need to know about the robot under test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spec {
    /// Period of every `advance`.
    pub period: Period,
    /// Periods each check runs (at least 2; a few hundred gives visible motion).
    pub periods: usize,
    /// An input (of an accepted kind) that drives the robot forward along its heading.
    pub forward: PlantInput,
    /// An input (of an accepted kind) that turns the robot (non-zero yaw rate).
    pub turn: PlantInput,
    /// Absolute tolerance for "did not move" (m, rad, m/s, rad/s): 0 for a simulator.
    pub rest_tolerance: f64,
    /// Relative tolerance of the wheel-speed/velocity consistency check.
    pub wheel_tolerance: f64,
    /// The controlled stop the plant core runs over this backend (its input kind that of
    /// `forward`).
    pub stop: StopConfig,
    /// How far a held robot may move from where its stop ended it, m.
    pub hold_tolerance_m: f64,
}

impl Spec {
    /// A spec for the simulator: exact rest, tight wheel consistency, a held robot within a
    /// micrometre.
    pub fn exact(
        period: Period,
        periods: usize,
        forward: PlantInput,
        turn: PlantInput,
        stop: StopConfig,
    ) -> Self {
        Spec {
            period,
            periods,
            forward,
            turn,
            rest_tolerance: 0.0,
            wheel_tolerance: 1e-9,
            stop,
            hold_tolerance_m: 1e-6,
        }
    }
}

/// A broken rule: which check, and what was seen.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    /// The check's name.
    pub check: &'static str,
    /// What went wrong.
    pub message: String,
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.check, self.message)
    }
}

impl std::error::Error for Failure {}

/// The result of one check.
pub type CheckResult = Result<(), Failure>;

/// One check's name and result, from [`run_all`].
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// The check's name.
    pub check: &'static str,
    /// Its result.
    pub result: CheckResult,
}

/// A check of the suite.
pub type Check<B> = fn(&mut dyn FnMut() -> B, &Spec) -> CheckResult;

/// Every check, by name.
pub fn checks<B: PlantBackend>() -> Vec<(&'static str, Check<B>)> {
    vec![
        ("calls_before_start_fail", calls_before_start_fail::<B>),
        (
            "start_sample_is_valid_and_at_rest",
            start_sample_is_valid_and_at_rest::<B>,
        ),
        ("zero_input_keeps_rest", zero_input_keeps_rest::<B>),
        (
            "forward_input_moves_forward",
            forward_input_moves_forward::<B>,
        ),
        ("state_stays_finite", state_stays_finite::<B>),
        (
            "wheel_speeds_match_velocity",
            wheel_speeds_match_velocity::<B>,
        ),
        (
            "wheel_angles_follow_wheel_speeds",
            wheel_angles_follow_wheel_speeds::<B>,
        ),
        ("disable_cuts_the_effort", disable_cuts_the_effort::<B>),
        (
            "enable_after_disable_resumes",
            enable_after_disable_resumes::<B>,
        ),
        (
            "controlled_stop_comes_to_rest_within_its_bound_and_holds",
            controlled_stop_comes_to_rest_within_its_bound_and_holds::<B>,
        ),
        (
            "rejects_foreign_and_non_finite_inputs",
            rejects_foreign_and_non_finite_inputs::<B>,
        ),
        (
            "time_is_monotone_and_flags_constant",
            time_is_monotone_and_flags_constant::<B>,
        ),
        (
            "input_is_held_between_applies",
            input_is_held_between_applies::<B>,
        ),
    ]
}

/// Runs every check on fresh backends from `make`.
pub fn run_all<B: PlantBackend>(mut make: impl FnMut() -> B, spec: &Spec) -> Vec<Outcome> {
    checks::<B>()
        .into_iter()
        .map(|(check, f)| Outcome {
            check,
            result: f(&mut make, spec),
        })
        .collect()
}

fn fail(check: &'static str, message: impl Into<String>) -> Failure {
    Failure {
        check,
        message: message.into(),
    }
}

fn started<B: PlantBackend>(
    check: &'static str,
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> Result<(B, Sample), Failure> {
    let mut b = make();
    let ctx = StartContext {
        period: spec.period,
        realtime: false,
        torque_off: false,
    };
    let s = b
        .start(&ctx)
        .map_err(|e| fail(check, format!("start failed: {e}")))?;
    Ok((b, s))
}

fn call<T>(check: &'static str, what: &str, r: Result<T, BackendError>) -> Result<T, Failure> {
    r.map_err(|e| fail(check, format!("{what} failed: {e}")))
}

/// Drives `n` periods under `input` (applied once, then held); returns every sample.
fn drive<B: PlantBackend>(
    check: &'static str,
    b: &mut B,
    input: &PlantInput,
    n: usize,
    period: Period,
) -> Result<Vec<Sample>, Failure> {
    call(check, "apply", b.apply(input))?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        call(check, "advance", b.advance(period))?;
        out.push(call(check, "sample", b.sample())?);
    }
    Ok(out)
}

fn sample_finite(s: &Sample) -> bool {
    s.t_s.is_finite()
        && (!s.validity.pose
            || [s.state.x, s.state.y, s.state.theta]
                .iter()
                .all(|v| v.is_finite()))
        && (!s.validity.velocity || (s.state.v.is_finite() && s.state.omega.is_finite()))
        && (!s.validity.wheels || s.wheel_speeds.iter().all(|v| v.is_finite()))
}

fn speed(s: &Sample) -> f64 {
    s.state.v.abs()
}

/// `apply`, `advance` and `sample` before `start` fail with [`BackendError::NotStarted`].
pub fn calls_before_start_fail<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "calls_before_start_fail";
    let mut b = make();
    let zero = spec.forward.zero_like();
    for (what, r) in [
        ("apply", b.apply(&zero).map(|_| ())),
        ("advance", b.advance(spec.period).map(|_| ())),
        ("sample", b.sample().map(|_| ())),
    ] {
        if r != Err(BackendError::NotStarted) {
            return Err(fail(C, format!("{what} before start returned {r:?}")));
        }
    }
    b.disable(); // must not panic either
    Ok(())
}

/// The first sample is finite, at t = 0, flags pose and velocity valid and shows a robot at rest.
pub fn start_sample_is_valid_and_at_rest<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "start_sample_is_valid_and_at_rest";
    let (_b, s) = started(C, make, spec)?;
    if !(s.validity.pose && s.validity.velocity) {
        return Err(fail(
            C,
            format!("pose/velocity not valid: {:?}", s.validity),
        ));
    }
    if !sample_finite(&s) {
        return Err(fail(C, format!("non-finite start sample {s:?}")));
    }
    if s.t_s != 0.0 {
        return Err(fail(C, format!("start sample at t = {}, not 0", s.t_s)));
    }
    if s.state.v.abs() > spec.rest_tolerance || s.state.omega.abs() > spec.rest_tolerance {
        return Err(fail(
            C,
            format!(
                "factory must build a robot at rest; v = {}, omega = {}",
                s.state.v, s.state.omega
            ),
        ));
    }
    Ok(())
}

/// The zero input keeps a robot at rest where it is, for `spec.periods` periods.
pub fn zero_input_keeps_rest<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "zero_input_keeps_rest";
    let (mut b, s0) = started(C, make, spec)?;
    let tol = spec.rest_tolerance;
    for (k, s) in drive(
        C,
        &mut b,
        &spec.forward.zero_like(),
        spec.periods,
        spec.period,
    )?
    .iter()
    .enumerate()
    {
        let moved = (s.state.x - s0.state.x)
            .abs()
            .max((s.state.y - s0.state.y).abs())
            .max((s.state.theta - s0.state.theta).abs());
        if moved > tol || s.state.v.abs() > tol || s.state.omega.abs() > tol {
            return Err(fail(
                C,
                format!(
                    "period {}: robot moved under zero input: {:?}",
                    k + 1,
                    s.state
                ),
            ));
        }
    }
    Ok(())
}

/// The forward input moves the robot along its initial heading, and its speed grows from 0.
pub fn forward_input_moves_forward<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "forward_input_moves_forward";
    let (mut b, s0) = started(C, make, spec)?;
    let samples = drive(C, &mut b, &spec.forward, spec.periods, spec.period)?;
    let last = samples.last().ok_or_else(|| fail(C, "spec.periods is 0"))?;
    let (c, s) = (s0.state.theta.cos(), s0.state.theta.sin());
    let along = (last.state.x - s0.state.x) * c + (last.state.y - s0.state.y) * s;
    let across = -(last.state.x - s0.state.x) * s + (last.state.y - s0.state.y) * c;
    if along <= spec.rest_tolerance {
        return Err(fail(
            C,
            format!(
                "moved {along} m along the heading after {} periods",
                spec.periods
            ),
        ));
    }
    if across.abs() > 1e-3 * along + spec.rest_tolerance {
        return Err(fail(
            C,
            format!("a straight forward input drifted {across} m sideways (forward {along} m)"),
        ));
    }
    if last.state.v <= 0.0 {
        return Err(fail(
            C,
            format!("forward speed {} after the push", last.state.v),
        ));
    }
    Ok(())
}

/// Under the forward and the turning input every valid quantity stays finite.
pub fn state_stays_finite<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "state_stays_finite";
    for input in [spec.forward, spec.turn] {
        let (mut b, _) = started(C, make, spec)?;
        for (k, s) in drive(C, &mut b, &input, spec.periods, spec.period)?
            .iter()
            .enumerate()
        {
            if !sample_finite(s) {
                return Err(fail(C, format!("period {} under {input:?}: {s:?}", k + 1)));
            }
        }
    }
    Ok(())
}

/// Valid wheel speeds agree with (ν, ω) and the geometry, while turning.
pub fn wheel_speeds_match_velocity<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "wheel_speeds_match_velocity";
    let (mut b, _) = started(C, make, spec)?;
    let g = b.info().geometry;
    let mut turned = false;
    for (k, s) in drive(C, &mut b, &spec.turn, spec.periods, spec.period)?
        .iter()
        .enumerate()
    {
        if !(s.validity.wheels && s.validity.velocity) {
            continue;
        }
        turned |= s.state.omega.abs() > spec.rest_tolerance;
        let want = g.wheel_speeds(s.state.v, s.state.omega);
        for (side, (got, want)) in ["right", "left"]
            .iter()
            .zip(s.wheel_speeds.iter().zip(want.iter()))
        {
            let scale = want.abs().max(1.0);
            if (got - want).abs() > spec.wheel_tolerance * scale {
                return Err(fail(
                    C,
                    format!(
                        "period {}: {side} wheel {got} rad/s, (v, omega) = ({}, {}) gives {want}",
                        k + 1,
                        s.state.v,
                        s.state.omega
                    ),
                ));
            }
        }
    }
    if !turned {
        return Err(fail(C, "the turning input produced no yaw rate"));
    }
    Ok(())
}

/// While turning, each wheel's angle changes by the integral of its measured speed (within 5 %
/// and 0.01 rad): the controlled stop holds the robot by these angles.
pub fn wheel_angles_follow_wheel_speeds<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "wheel_angles_follow_wheel_speeds";
    let (mut b, s0) = started(C, make, spec)?;
    if !s0.validity.wheels {
        return Err(fail(C, "the start sample has no valid wheels"));
    }
    let mut prev = s0;
    let mut integral = [0.0; 2];
    for s in drive(C, &mut b, &spec.turn, spec.periods, spec.period)? {
        if !(s.validity.wheels && prev.validity.wheels) {
            prev = s;
            continue;
        }
        for (w, sum) in integral.iter_mut().enumerate() {
            *sum += 0.5 * (prev.wheel_speeds[w] + s.wheel_speeds[w]) * spec.period.s;
        }
        prev = s;
    }
    for (w, side) in ["right", "left"].iter().enumerate() {
        let turned = prev.wheel_angles[w] - s0.wheel_angles[w];
        if !turned.is_finite() || (turned - integral[w]).abs() > 0.05 * turned.abs() + 0.01 {
            return Err(fail(
                C,
                format!(
                    "{side} wheel turned {turned} rad by its angles, {} rad by its speeds",
                    integral[w]
                ),
            ));
        }
    }
    if integral[0].abs().max(integral[1].abs()) <= 0.01 {
        return Err(fail(
            C,
            format!("the turning input barely turned the wheels: {integral:?} rad"),
        ));
    }
    Ok(())
}

/// After `disable` nothing pushes: the speeds never grow (the robot coasts, brakes or, driven
/// by speeds, stops), not even under an `apply` of the forward input, until `enable`.
pub fn disable_cuts_the_effort<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "disable_cuts_the_effort";
    let (mut b, _) = started(C, make, spec)?;
    let pushed = drive(C, &mut b, &spec.forward, spec.periods, spec.period)?;
    let v_stop = pushed.last().map(speed).unwrap_or(0.0);
    let w_stop = pushed.last().map(|s| s.state.omega.abs()).unwrap_or(0.0);
    b.disable();
    b.disable(); // idempotent
    let tol = spec.rest_tolerance + 1e-12 * v_stop.max(1.0);
    let after = drive(C, &mut b, &spec.forward, spec.periods, spec.period)?;
    for (k, s) in after.iter().enumerate() {
        if speed(s) > v_stop + tol || s.state.omega.abs() > w_stop + tol {
            return Err(fail(
                C,
                format!(
                    "period {} after disable (and the forward input applied): speed {} (was \
                     {v_stop}), yaw rate {} (was {w_stop})",
                    k + 1,
                    s.state.v,
                    s.state.omega
                ),
            ));
        }
    }
    // A speed drive that still drove would hold its speed: without torque it rolls out.
    let speed_drive = matches!(spec.forward, PlantInput::WheelSpeeds { .. });
    let end = after.last().map(speed).unwrap_or(0.0);
    if speed_drive && end > 0.9 * v_stop + tol {
        return Err(fail(
            C,
            format!("a speed drive still moves at {end} m/s after disable (was {v_stop})"),
        ));
    }
    Ok(())
}

/// `enable` after `disable` brings the drives back: the forward input pushes again.
pub fn enable_after_disable_resumes<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "enable_after_disable_resumes";
    let (mut b, s0) = started(C, make, spec)?;
    b.disable();
    call(C, "enable", b.enable())?;
    let samples = drive(C, &mut b, &spec.forward, spec.periods, spec.period)?;
    let last = samples.last().ok_or_else(|| fail(C, "spec.periods is 0"))?;
    let along = (last.state.x - s0.state.x) * s0.state.theta.cos()
        + (last.state.y - s0.state.y) * s0.state.theta.sin();
    if along <= spec.rest_tolerance || last.state.v <= 0.0 {
        return Err(fail(
            C,
            format!(
                "after disable + enable + apply(forward): moved {along} m, v = {}",
                last.state.v
            ),
        ));
    }
    Ok(())
}

/// The plant core's controlled stop over this backend, from the speed the forward input gave:
/// the robot comes to rest within `v²/(2A) + v·A/(2J) + v·T` (T one period: the stop's first
/// command acts from the next), plus 10 % and `rest_tolerance`, never passes that bound on its
/// way, and is then held within `hold_tolerance_m` for one second.
pub fn controlled_stop_comes_to_rest_within_its_bound_and_holds<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "controlled_stop_comes_to_rest_within_its_bound_and_holds";
    let (mut b, _) = started(C, make, spec)?;
    let g = b.info().geometry;
    let dt = spec.period.s;
    let pushed = drive(C, &mut b, &spec.forward, spec.periods, spec.period)?;
    let mut now = *pushed.last().ok_or_else(|| fail(C, "spec.periods is 0"))?;
    if !now.validity.wheels {
        return Err(fail(C, "no valid wheels when the stop began"));
    }
    let began = motion_of(&now, &g);
    if began.v <= spec.rest_tolerance {
        return Err(fail(
            C,
            format!("the forward input gave no speed ({})", began.v),
        ));
    }
    let lim = &spec.stop.motion.linear;
    let bound = 1.1 * (lim.stop_distance(began.v) + began.v * dt) + spec.rest_tolerance;
    let profile_s = began.v / lim.accel + lim.accel / lim.jerk;
    let hold = (1.0 / dt).ceil() as usize;
    let budget = ((3.0 * profile_s + 2.0) / dt).ceil() as usize + hold;
    let mut stop = PlantStop::begin(&spec.stop, g, dt, &now, StopCause::Held);
    let mut rested: Option<(usize, f64)> = None;
    let mut farthest: f64 = 0.0;
    let mut held_within: f64 = 0.0;
    for k in 0..budget {
        let (u, _) = stop.input(&now);
        call(C, "apply", b.apply(&u))?;
        call(C, "advance", b.advance(spec.period))?;
        now = call(C, "sample", b.sample())?;
        if !now.validity.wheels {
            continue;
        }
        let travel = motion_of(&now, &g).s - began.s;
        farthest = farthest.max(travel);
        if travel < -spec.rest_tolerance - spec.hold_tolerance_m {
            return Err(fail(
                C,
                format!("period {}: the stop reversed to {travel} m", k + 1),
            ));
        }
        match rested {
            None if stop.at_rest(&now) => rested = Some((k, travel)),
            Some((at, rest)) => {
                held_within = held_within.max((travel - rest).abs());
                if k - at >= hold {
                    break;
                }
            }
            None => {}
        }
    }
    let Some((at, rest)) = rested else {
        return Err(fail(
            C,
            format!("not at rest after {budget} periods from {} m/s", began.v),
        ));
    };
    if rest > bound || farthest > bound {
        return Err(fail(
            C,
            format!(
                "from {} m/s: at rest after {rest} m (farthest {farthest} m), bound {bound} m",
                began.v
            ),
        ));
    }
    if held_within > spec.hold_tolerance_m {
        return Err(fail(
            C,
            format!(
                "held after period {}: moved {held_within} m, tolerance {} m",
                at + 1,
                spec.hold_tolerance_m
            ),
        ));
    }
    Ok(())
}

/// An input of a kind the backend does not take, or a non-finite one, is refused and leaves the
/// previous input in force.
pub fn rejects_foreign_and_non_finite_inputs<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "rejects_foreign_and_non_finite_inputs";
    let candidates = [
        PlantInput::WheelSpeeds {
            right: 1.0,
            left: 1.0,
        },
        PlantInput::WheelTorques {
            right: 1.0,
            left: 1.0,
        },
        PlantInput::ForceMoment {
            force: 1.0,
            moment: 0.0,
        },
    ];
    // Reference: zero input held.
    let (mut reference, _) = started(C, make, spec)?;
    let want = drive(C, &mut reference, &spec.forward.zero_like(), 3, spec.period)?;
    // One backend at a time: a hardware bridge holds its bus alone.
    drop(reference);

    let (mut b, _) = started(C, make, spec)?;
    call(C, "apply", b.apply(&spec.forward.zero_like()))?;
    let inputs = b.info().inputs;
    for input in candidates.iter().filter(|i| !inputs.accepts(i)) {
        match b.apply(input) {
            Err(BackendError::InputMismatch { .. }) => {}
            other => {
                return Err(fail(
                    C,
                    format!("apply({input:?}) of a foreign kind returned {other:?}"),
                ))
            }
        }
    }
    let nan = match spec.forward {
        PlantInput::WheelSpeeds { .. } => PlantInput::WheelSpeeds {
            right: f64::NAN,
            left: 0.0,
        },
        PlantInput::WheelTorques { .. } => PlantInput::WheelTorques {
            right: f64::NAN,
            left: 0.0,
        },
        PlantInput::ForceMoment { .. } => PlantInput::ForceMoment {
            force: f64::INFINITY,
            moment: 0.0,
        },
    };
    if b.apply(&nan) != Err(BackendError::NonFiniteInput) {
        return Err(fail(
            C,
            format!("apply({nan:?}) was not refused as non-finite"),
        ));
    }
    for (k, w) in want.iter().enumerate() {
        call(C, "advance", b.advance(spec.period))?;
        let s = call(C, "sample", b.sample())?;
        let d = (s.state.x - w.state.x)
            .abs()
            .max((s.state.v - w.state.v).abs());
        if d > spec.rest_tolerance {
            return Err(fail(
                C,
                format!(
                    "period {}: a refused input changed the motion ({:?} vs {:?})",
                    k + 1,
                    s.state,
                    w.state
                ),
            ));
        }
    }
    Ok(())
}

/// Sample time increases strictly by about one period per `advance`, measurement timestamps never
/// decrease, and the validity of a healthy backend does not flicker.
pub fn time_is_monotone_and_flags_constant<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "time_is_monotone_and_flags_constant";
    let (mut b, s0) = started(C, make, spec)?;
    let mut prev = s0;
    for (k, s) in drive(C, &mut b, &spec.forward, spec.periods, spec.period)?
        .iter()
        .enumerate()
    {
        if s.t_s <= prev.t_s {
            return Err(fail(
                C,
                format!("period {}: t went from {} to {}", k + 1, prev.t_s, s.t_s),
            ));
        }
        if let (Some(a), Some(b)) = (prev.measured_ns, s.measured_ns) {
            if b < a {
                return Err(fail(
                    C,
                    format!("period {}: measured_ns went back from {a} to {b}", k + 1),
                ));
            }
        }
        if prev.measured_ns.is_some() != s.measured_ns.is_some() {
            return Err(fail(
                C,
                format!(
                    "period {}: measured_ns switched between Some and None",
                    k + 1
                ),
            ));
        }
        if s.validity != s0.validity {
            return Err(fail(
                C,
                format!(
                    "period {}: validity {:?} differs from the start's {:?}",
                    k + 1,
                    s.validity,
                    s0.validity
                ),
            ));
        }
        prev = *s;
    }
    let expected = spec.periods as f64 * spec.period.s;
    if (prev.t_s - expected).abs() > 0.5 * spec.period.s {
        return Err(fail(
            C,
            format!(
                "after {} periods t = {} s, expected about {expected} s",
                spec.periods, prev.t_s
            ),
        ));
    }
    Ok(())
}

/// One `apply` acts over every following period until the next (zero-order hold): driving N
/// periods after one `apply` equals re-applying the same input every period.
pub fn input_is_held_between_applies<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "input_is_held_between_applies";
    let (mut once, _) = started(C, make, spec)?;
    let held = drive(C, &mut once, &spec.forward, spec.periods, spec.period)?;
    drop(once);
    let (mut every, _) = started(C, make, spec)?;
    for (k, h) in held.iter().enumerate() {
        call(C, "apply", every.apply(&spec.forward))?;
        call(C, "advance", every.advance(spec.period))?;
        let s = call(C, "sample", every.sample())?;
        let d = (s.state.x - h.state.x)
            .abs()
            .max((s.state.y - h.state.y).abs())
            .max((s.state.v - h.state.v).abs());
        let scale = h.state.x.abs().max(h.state.v.abs()).max(1.0);
        if d > spec.rest_tolerance + 1e-9 * scale {
            return Err(fail(
                C,
                format!(
                    "period {}: held input gave {:?}, re-applied input {:?}",
                    k + 1,
                    h.state,
                    s.state
                ),
            ));
        }
    }
    Ok(())
}
