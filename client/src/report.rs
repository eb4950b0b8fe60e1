//! What a run reports: one [`Report`] built from the setup and the run summary, printed either as
//! a single JSON object (for scripts) or as a short text summary (for a person calibrating a
//! robot, who mostly wants the estimates R̂, L̂, m̂, Î and whether limits held).

use rtdrive_config::calibration::CalibrationReport;
use rtdrive_control::scenario::{EstimateKey, Setup};
use rtdrive_control::sim::{switch_label, GoalOutcome, RunSummary};
use rtdrive_record::channels::{self, Channel};
use serde::{Serialize, Serializer};
use std::io::{self, Write};

/// Named values serialised as a JSON object in their given order.
#[derive(Debug, Clone, PartialEq)]
pub struct Named(pub Vec<(&'static str, f64)>);

impl Serialize for Named {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_map(self.0.iter().map(|(k, v)| (k, v)))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

/// One estimate's range over a run beside its bounds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EstimateRange {
    pub min: f64,
    pub max: f64,
    /// The interval the law keeps the estimate in when it projects (`[adaptation]`; for L̂ of
    /// the kinematic and actuator laws the ratio of two projected intervals); `None` without
    /// bounds.
    pub bounds: Option<[f64; 2]>,
    /// The interval as configured in `[adaptation]`.
    pub configured: Option<[f64; 2]>,
    /// Whether `[min, max]` lies inside `bounds` (`None` without bounds).
    pub inside: Option<bool>,
}

/// Estimate ranges serialised as a JSON object in the `[estimate]` key order.
#[derive(Debug, Clone, PartialEq)]
pub struct Ranges(pub Vec<(&'static str, EstimateRange)>);

impl Serialize for Ranges {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_map(self.0.iter().map(|(k, v)| (k, v)))
    }
}

/// How the run did at one of its goals (`[[goals]]`), judged on the true pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GoalReport {
    /// When the goal came into force (0: the scenario's own goal, the origin).
    pub t: f64,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    /// The first time within `goal_tolerance` of it.
    pub reached_at: Option<f64>,
    /// Distance to it when the next goal came, or at the end.
    pub error_at_end: f64,
    pub heading_error_at_end: f64,
    /// `error_at_end <= goal_tolerance` (`None` without a tolerance).
    pub within_tolerance: Option<bool>,
}

impl GoalReport {
    fn new(g: &GoalOutcome, tolerance: Option<f64>) -> Self {
        GoalReport {
            t: g.t,
            x: g.goal.x,
            y: g.goal.y,
            theta: g.goal.theta,
            reached_at: g.reached_at,
            error_at_end: g.error_at_end,
            heading_error_at_end: g.heading_error_at_end,
            within_tolerance: tolerance.map(|tol| g.error_at_end <= tol),
        }
    }
}

/// The outcome of `rtdrive sim`, as printed by `--json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub scenario: String,
    pub variant: &'static str,
    pub law: &'static str,
    pub rate_hz: f64,
    /// The loop delay d of SPEC §7.1 (`loop.delay_us`), µs.
    pub delay_us: f64,
    /// Periods run.
    pub steps: u64,
    /// Simulated time run (the configured duration unless the run diverged).
    pub duration_s: f64,
    #[serde(rename = "final")]
    pub final_pose: Pose,
    pub final_error: f64,
    /// Largest |value| per period of each input channel, then v and omega.
    pub max_abs: Named,
    pub estimates: Named,
    /// Each estimate's minimum and maximum over the run beside its bounds (`rtdrive sim`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimate_range: Option<Ranges>,
    /// `adaptation.projection`, when the scenario bounds its estimates.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub projection: Option<bool>,
    /// With `[noise]`: the plant's measurement of the final state (`final` is the true one).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub final_measured: Option<Pose>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goal_tolerance: Option<f64>,
    /// With `[[goals]]`: each goal that came into force, the origin first.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goals: Option<Vec<GoalReport>>,
    pub diverged_at: Option<f64>,
    pub switches: Vec<(f64, String)>,
    pub saturated_steps: u64,
    pub warnings: Vec<String>,
    /// The final estimates as the scenario's `[estimate]` table, and its file (`None`: the law
    /// estimates nothing).
    pub calibration: Option<CalibrationReport>,
}

impl Report {
    pub fn new(setup: &Setup, summary: &RunSummary) -> Self {
        let peaks = &summary.peaks;
        let max_abs = channels::inputs(setup.law)
            .iter()
            .chain(channels::VELOCITIES)
            .map(|c: &Channel| (c.name, (c.peak)(peaks)))
            .collect();
        let s = &summary.final_state;
        let pair = |b: Option<(f64, f64)>| b.map(|(lo, hi)| [lo, hi]);
        let ranges: Vec<(&'static str, EstimateRange)> = EstimateKey::ALL
            .into_iter()
            .filter_map(|k| {
                let (min, max) = summary.estimate_range.get(k)?;
                let a = setup.adaptation.as_ref();
                let bounds = a.and_then(|a| a.estimate_bounds(k));
                Some((
                    k.name(),
                    EstimateRange {
                        min,
                        max,
                        bounds: pair(bounds),
                        configured: pair(a.and_then(|a| a.configured(k))),
                        inside: bounds.map(|(lo, hi)| lo <= min && max <= hi),
                    },
                ))
            })
            .collect();
        Report {
            scenario: setup.name.clone(),
            variant: setup.variant.as_str(),
            law: setup.law.as_str(),
            rate_hz: setup.rate_hz,
            delay_us: setup.delay_us,
            steps: summary.steps,
            duration_s: summary.final_time,
            final_pose: Pose {
                x: s.x,
                y: s.y,
                theta: s.theta,
            },
            final_error: summary.final_error,
            max_abs: Named(max_abs),
            estimates: Named(summary.estimates.named().collect()),
            estimate_range: (!ranges.is_empty()).then_some(Ranges(ranges)),
            projection: setup.adaptation.map(|a| a.projection),
            final_measured: summary.final_measured.map(|m| Pose {
                x: m.x,
                y: m.y,
                theta: m.theta,
            }),
            goal_tolerance: setup.goal_tolerance,
            goals: (!summary.goals.is_empty()).then(|| {
                summary
                    .goals
                    .iter()
                    .map(|g| GoalReport::new(g, setup.goal_tolerance))
                    .collect()
            }),
            diverged_at: summary.diverged_at,
            switches: summary
                .switches
                .iter()
                .map(|(t, s)| (*t, switch_label(s)))
                .collect(),
            saturated_steps: summary.saturated_steps,
            warnings: setup.warnings.clone(),
            calibration: None,
        }
    }

    /// The report as one pretty-printed JSON object and a newline.
    pub fn write_json(&self, out: &mut impl Write) -> io::Result<()> {
        serde_json::to_writer_pretty(&mut *out, self)?;
        writeln!(out)
    }

    /// A short human summary (warnings are printed separately, to stderr).
    pub fn write_text(&self, out: &mut impl Write) -> io::Result<()> {
        let delay = if self.delay_us > 0.0 {
            format!(", loop delay {} µs", num(self.delay_us))
        } else {
            String::new()
        };
        writeln!(
            out,
            "scenario {}: law {}, variant {}, {} Hz{delay}, {} steps ({} s simulated)",
            self.scenario,
            self.law,
            self.variant,
            self.rate_hz,
            self.steps,
            num(self.duration_s)
        )?;
        let p = &self.final_pose;
        writeln!(
            out,
            "final pose:  x = {}, y = {}, theta = {} rad; error = {}",
            num(p.x),
            num(p.y),
            num(p.theta),
            num(self.final_error)
        )?;
        let peaks: Vec<String> = self
            .max_abs
            .0
            .iter()
            .map(|(k, v)| format!("|{k}| = {}", num(*v)))
            .collect();
        writeln!(out, "peaks:       {}", peaks.join(", "))?;
        writeln!(
            out,
            "saturated:   {} of {} steps",
            self.saturated_steps, self.steps
        )?;
        if self.estimates.0.is_empty() {
            writeln!(out, "estimates:   none (this law estimates no parameters)")?;
        } else {
            writeln!(
                out,
                "estimates:   in the scenario's units, those of its [robot] table"
            )?;
            for (name, value) in &self.estimates.0 {
                match EstimateKey::from_name(name) {
                    Some(key) => writeln!(out, "  {}", estimate_line(key, *value))?,
                    None => writeln!(out, "  {name:<16} {}", num(*value))?,
                }
            }
        }
        if let Some(ranges) = &self.estimate_range {
            let how = match self.projection {
                Some(true) => "projected onto its bounds",
                Some(false) => "bounds monitored, not projected",
                None => "no bounds",
            };
            writeln!(out, "range:       each estimate over the run ({how})")?;
            for (name, r) in &ranges.0 {
                let symbol = EstimateKey::from_name(name).map_or("", |k| k.symbol());
                let bounds = match (r.bounds, r.inside) {
                    (Some([lo, hi]), Some(inside)) => format!(
                        "  bounds [{}, {}]: {}",
                        num(lo),
                        num(hi),
                        if inside { "inside" } else { "LEFT THEM" }
                    ),
                    _ => String::new(),
                };
                writeln!(
                    out,
                    "  {} min {:<12} max {:<12}{bounds}",
                    pad(&format!("{symbol} {name}"), 16),
                    num(r.min),
                    num(r.max)
                )?;
            }
        }
        if let Some(goals) = &self.goals {
            let tol = self
                .goal_tolerance
                .map_or("no goal_tolerance".to_string(), |t| {
                    let met = goals
                        .iter()
                        .filter(|g| g.within_tolerance == Some(true))
                        .count();
                    format!(
                        "{met} of {} within goal_tolerance = {}",
                        goals.len(),
                        num(t)
                    )
                });
            writeln!(out, "goals:       {tol}")?;
            for g in goals {
                writeln!(
                    out,
                    "  t = {:<9} goal ({}, {}, {}): error at its end {}, heading {} rad{}",
                    num(g.t),
                    num(g.x),
                    num(g.y),
                    num(g.theta),
                    num(g.error_at_end),
                    num(g.heading_error_at_end),
                    g.reached_at
                        .map_or(String::new(), |t| format!(", reached at {} s", num(t)))
                )?;
            }
        }
        for (t, label) in &self.switches {
            writeln!(out, "switch:      t = {} s, {label}", num(*t))?;
        }
        if let Some(t) = self.diverged_at {
            writeln!(out, "diverged:    at t = {t:.2} s")?;
        }
        Ok(())
    }

    /// Where the calibration went: the file and the estimates left out of it, or `missing`
    /// (`is not written (… writes it)`) when there is no file. Nothing for a law without
    /// estimates.
    pub fn write_calibration(&self, out: &mut impl Write, missing: &str) -> io::Result<()> {
        let Some(c) = &self.calibration else {
            return Ok(());
        };
        let source = &c.calibration.source;
        match (&c.file, &c.error) {
            (Some(file), _) => writeln!(
                out,
                "calibration: wrote {file}, the [estimate] table for {source}"
            )?,
            (None, Some(e)) => writeln!(out, "calibration: not written: {e}")?,
            (None, None) => writeln!(
                out,
                "calibration: the [estimate] table for {source} {missing}"
            )?,
        }
        for line in c.calibration.omitted_lines() {
            writeln!(out, "  {line}")?;
        }
        for line in c.calibration.on_bound_lines() {
            writeln!(out, "  not to be trusted: {line}")?;
        }
        Ok(())
    }
}

/// `R̂ wheel_radius   176.411      length        physical`: an estimate with its symbol, name, unit
/// and whether the loader would accept it as an `[estimate]` value ([`EstimateKey::check`]).
pub fn estimate_line(key: EstimateKey, value: f64) -> String {
    let verdict = match key.check(value) {
        Ok(_) => "physical".to_string(),
        Err(e) => format!("not physical: {} {}", e.key, e.problem),
    };
    format!(
        "{} {:<12} {:<13} {verdict}",
        pad(&format!("{} {}", key.symbol(), key.name()), 16),
        num(value),
        key.unit()
    )
}

/// `text` padded to `width` columns; combining marks (the hat of R̂) take none.
fn pad(text: &str, width: usize) -> String {
    let columns = text
        .chars()
        .filter(|c| !('\u{300}'..='\u{36f}').contains(c))
        .count();
    format!("{text}{}", " ".repeat(width.saturating_sub(columns)))
}

/// About six significant digits, without exponent for everyday magnitudes.
pub fn num(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let magnitude = x.abs().log10().floor();
    if !(-4.0..15.0).contains(&magnitude) {
        return format!("{x:.5e}");
    }
    let decimals = (5.0 - magnitude).clamp(0.0, 9.0) as usize;
    let s = format!("{x:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::{estimate_line, num};
    use rtdrive_control::scenario::EstimateKey;

    #[test]
    fn estimates_are_shown_with_name_unit_and_whether_they_are_physical() {
        assert_eq!(
            estimate_line(EstimateKey::WheelRadius, 176.41133306613313),
            "R̂ wheel_radius   176.411      length        physical"
        );
        assert_eq!(
            estimate_line(EstimateKey::Inertia, -3.0241650912228115),
            "Î inertia        -3.02417     mass·length²  not physical: estimate.inertia must be in \
             (0, inf), got -3.0241650912228115"
        );
    }

    #[test]
    fn numbers_are_short() {
        assert_eq!(num(0.0), "0");
        assert_eq!(num(100.0), "100");
        assert_eq!(num(std::f64::consts::PI), "3.14159");
        assert_eq!(num(2.718281828e6), "2718282");
        assert_eq!(num(-0.000123456789), "-0.000123457");
        assert_eq!(num(1.5e-9), "1.50000e-9");
        assert_eq!(num(f64::NAN), "NaN");
    }
}
