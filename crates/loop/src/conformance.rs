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
//! `safe_stop` really stops pushing, samples are finite and flagged honestly, time moves forward),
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
}

impl Spec {
    /// A spec for the simulator: exact rest, tight wheel consistency.
    pub fn exact(period: Period, periods: usize, forward: PlantInput, turn: PlantInput) -> Self {
        Spec {
            period,
            periods,
            forward,
            turn,
            rest_tolerance: 0.0,
            wheel_tolerance: 1e-9,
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
            "safe_stop_zeroes_the_effect",
            safe_stop_zeroes_the_effect::<B>,
        ),
        (
            "apply_after_safe_stop_resumes",
            apply_after_safe_stop_resumes::<B>,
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
    b.safe_stop(); // must not panic either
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

/// After `safe_stop` the input has no effect: speeds no longer grow (torque drives coast or
/// brake), and a speed drive is at rest from the second period on.
///
/// Why the second: the first sample after `safe_stop` may have been measured before the zero
/// goal took effect. A bus delivers the write after its wire time, a servo's velocity loop
/// needs time to brake, and an emulator thread the host did not schedule for a period reads the
/// stop and the next period's request in one go. From then on the zero goal has been in force
/// for a whole period.
pub fn safe_stop_zeroes_the_effect<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "safe_stop_zeroes_the_effect";
    let (mut b, _) = started(C, make, spec)?;
    let pushed = drive(C, &mut b, &spec.forward, spec.periods, spec.period)?;
    let v_stop = pushed.last().map(speed).unwrap_or(0.0);
    let w_stop = pushed.last().map(|s| s.state.omega.abs()).unwrap_or(0.0);
    b.safe_stop();
    b.safe_stop(); // idempotent
    let speed_drive = b.info().inputs.accepts(&spec.forward)
        && matches!(spec.forward, PlantInput::WheelSpeeds { .. });
    let tol = spec.rest_tolerance + 1e-12 * v_stop.max(1.0);
    for k in 0..spec.periods {
        call(C, "advance", b.advance(spec.period))?;
        let s = call(C, "sample", b.sample())?;
        if speed(&s) > v_stop + tol || s.state.omega.abs() > w_stop + tol {
            return Err(fail(
                C,
                format!(
                    "period {} after safe_stop: speed {} (was {v_stop}), yaw rate {} (was {w_stop})",
                    k + 1,
                    s.state.v,
                    s.state.omega
                ),
            ));
        }
        if speed_drive && k >= 1 && speed(&s) > tol {
            return Err(fail(
                C,
                format!(
                    "period {} after safe_stop: a speed-driven robot still moves at {}",
                    k + 1,
                    s.state.v
                ),
            ));
        }
    }
    Ok(())
}

/// `apply` after `safe_stop` resumes: the robot is pushed again, without any re-arming call.
pub fn apply_after_safe_stop_resumes<B: PlantBackend>(
    make: &mut dyn FnMut() -> B,
    spec: &Spec,
) -> CheckResult {
    const C: &str = "apply_after_safe_stop_resumes";
    let (mut b, s0) = started(C, make, spec)?;
    b.safe_stop();
    let samples = drive(C, &mut b, &spec.forward, spec.periods, spec.period)?;
    let last = samples.last().ok_or_else(|| fail(C, "spec.periods is 0"))?;
    let along = (last.state.x - s0.state.x) * s0.state.theta.cos()
        + (last.state.y - s0.state.y) * s0.state.theta.sin();
    if along <= spec.rest_tolerance || last.state.v <= 0.0 {
        return Err(fail(
            C,
            format!(
                "after safe_stop + apply(forward): moved {along} m, v = {}",
                last.state.v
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
