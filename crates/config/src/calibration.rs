//! Calibration output: a run's final estimates as the `[estimate]` table of the scenario it ran.
//!
//! The adaptive laws estimate some of the robot's parameters (R̂ and L̂ the kinematic law, m̂ and
//! Î the dynamic law, all four with actuator adaptation), so every run of one ends with a
//! calibration. [`Calibration::new`] turns the final estimates and the scenario into the table
//! that, pasted over the scenario's own `[estimate]` table, starts the next run from them:
//!
//! * the keys and units are the loader's: `wheel_radius`, `axle_length`, `mass`, `inertia`, in
//!   the scenario's own units (the laws work in them, so the numbers need no conversion);
//! * only values the loader accepts are written: each final estimate is checked by the
//!   loader's own rule ([`EstimateKey::check`], the one [`Scenario::build`] applies), and one
//!   it refuses (Î can end negative: the paper's laws never project their estimates) is left
//!   out, with the loader's reason, and the scenario's own value stays in its place;
//! * keys the law uses but does not estimate (the dynamic law's wheel radius and axle length)
//!   keep the scenario's values, so the table is complete for the law;
//! * numbers are written in the shortest form that reads back as the same `f64`, so a pasted
//!   table gives the controller the very estimates the run ended with;
//! * an estimate that sat on one of its `[adaptation]` bounds during the run (the projection held
//!   it there, or, unprojected, it lay beyond) is named with the bound and for how long
//!   ([`Calibration::with_on_bounds`]): the bound, not the data, set it, and such a calibration
//!   is not to be trusted.
//!
//! This is pure: the controller daemon and `rtdrive sim` write [`Calibration::to_toml`] through
//! `rtdrive_edge::files::write_calibration`; the client prints it.
//!
//! ```
//! use rtdrive_config::calibration::Calibration;
//! use rtdrive_control::Estimates;
//!
//! let loaded = rtdrive_config::load_str(
//!     include_str!("../../../config/dynamic-adaptive.toml"), "6.2.toml", &[] as &[&str],
//! ).unwrap();
//! let end = Estimates { mass: Some(43.1), inertia: Some(-0.5), ..Default::default() };
//! let c = Calibration::new(&loaded.scenario, &loaded.source, &end, 60_000);
//! assert!(c.to_toml().contains("\nmass = 43.1  # m̂: final estimate\n"));
//! assert_eq!(c.omitted[0].reason, "estimate.inertia must be in (0, inf), got -0.5");
//! ```

use rtdrive_control::projection::{OnBounds, Parameter, Side};
use rtdrive_control::scenario::{EstimateKey, LawKind, Scenario, Variant};
use rtdrive_control::{Estimates, Setup};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// The file a daemon writes the calibration into, in its `--out` directory.
pub const FILE_NAME: &str = "estimates.toml";

/// Where a value of the written table comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Origin {
    /// The law's final estimate.
    Estimate,
    /// The law does not estimate the key (it uses the scenario's value as given).
    NotEstimated,
    /// The final estimate was left out (the loader refuses it): the scenario's value.
    LeftOut,
}

/// One line of the written `[estimate]` table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    pub key: EstimateKey,
    pub value: f64,
    pub origin: Origin,
}

/// A final estimate left out of the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Omitted {
    pub key: EstimateKey,
    /// The final estimate; `None` when it is not a finite number (the reason says which).
    pub value: Option<f64>,
    /// Why: the loader's own error for the value, e.g.
    /// `estimate.inertia must be in (0, inf), got -0.5`.
    pub reason: String,
}

/// An estimate that sat on one of its bounds during the run (SPEC §7.3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OnBound {
    /// The estimate, in the law's own coordinate (`mass`, `1/wheel_radius`, …).
    pub parameter: Parameter,
    pub bound: Side,
    /// The bound, in the law's coordinate.
    pub value: f64,
    /// Law steps it sat there, and the plant time they span.
    pub steps: u64,
    pub seconds: f64,
    /// `true`: the projection held it at the bound; `false` (`adaptation.projection = false`):
    /// it lay beyond the bound.
    pub projected: bool,
}

/// The final estimates of a run as the `[estimate]` table of its scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The scenario's name (`scenario = "…"`).
    pub scenario: String,
    /// The scenario file (as given; the name a built-in scenario goes by).
    pub source: String,
    pub law: LawKind,
    pub variant: Variant,
    /// Law steps the estimates are the result of.
    pub steps: u64,
    /// The table as written, in the loader's key order.
    pub table: Vec<Entry>,
    /// The final estimates left out, with the reason.
    pub omitted: Vec<Omitted>,
    /// The estimates that sat on a bound during the run (empty: none did, or no bounds).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub on_bounds: Vec<OnBound>,
}

impl Calibration {
    /// The table for `scenario` (as it ran: after overrides) from the law's final `estimates`
    /// (`None`: the law does not estimate the key) after `steps` law steps; `source` names the
    /// scenario file.
    pub fn new(scenario: &Scenario, source: &str, estimates: &Estimates, steps: u64) -> Self {
        let mut table = Vec::new();
        let mut omitted = Vec::new();
        for key in EstimateKey::ALL {
            let configured = scenario.estimate.get(key);
            let (value, origin) = match estimates.get(key) {
                Some(v) => match key.check(v) {
                    Ok(v) => (Some(v), Origin::Estimate),
                    Err(e) => {
                        omitted.push(Omitted {
                            key,
                            value: v.is_finite().then_some(v),
                            reason: format!("{} {}", e.key, e.problem),
                        });
                        (configured, Origin::LeftOut)
                    }
                },
                None => (configured, Origin::NotEstimated),
            };
            if let Some(value) = value {
                table.push(Entry { key, value, origin });
            }
        }
        Calibration {
            scenario: scenario.scenario.clone(),
            source: source.to_string(),
            law: scenario.law,
            variant: scenario.variant,
            steps,
            table,
            omitted,
            on_bounds: Vec::new(),
        }
    }

    /// Adds the estimates that sat on their bounds: `counts` (a run's
    /// [`OnBounds`](rtdrive_control::projection::OnBounds), from its last step) against the
    /// bounds of `setup`, the scenario that ran.
    pub fn with_on_bounds(mut self, setup: &Setup, counts: &OnBounds) -> Self {
        let Some(a) = &setup.adaptation else {
            return self;
        };
        for (i, b) in a.parameters.iter().enumerate() {
            let Some(b) = b else { continue };
            for (bound, value) in [(Side::Lower, b.lo), (Side::Upper, b.hi)] {
                let steps = counts.steps(i, bound);
                if steps > 0 {
                    self.on_bounds.push(OnBound {
                        parameter: b.parameter,
                        bound,
                        value,
                        steps,
                        seconds: steps as f64 / setup.rate_hz,
                        projected: a.projection,
                    });
                }
            }
        }
        self
    }

    /// One line per estimate that sat on a bound: `m̂ (mass) on its lower bound 1.0 for 12.5 s
    /// (12500 of 60000 law steps), held there by the projection`.
    pub fn on_bound_lines(&self) -> Vec<String> {
        self.on_bounds
            .iter()
            .map(|o| {
                let (at, how) = if o.projected {
                    ("on", "held there by the projection")
                } else {
                    ("beyond", "not projected (adaptation.projection = false)")
                };
                format!(
                    "{} ({}) {at} its {} bound {} for {} s ({} of {} law steps), {how}",
                    o.parameter.symbol(),
                    o.parameter.name(),
                    o.bound.as_str(),
                    short(o.value),
                    o.seconds,
                    o.steps,
                    self.steps
                )
            })
            .collect()
    }

    /// Whether the law estimates anything (the tracking law does not: it has nothing to write).
    pub fn has_estimates(&self) -> bool {
        !self.omitted.is_empty() || self.table.iter().any(|e| e.origin == Origin::Estimate)
    }

    /// The value the table gives `key`, if it has the key.
    pub fn value(&self, key: EstimateKey) -> Option<f64> {
        self.table.iter().find(|e| e.key == key).map(|e| e.value)
    }

    /// One line per estimate left out: `inertia = -0.5 left out: estimate.inertia must be in
    /// (0, inf), got -0.5; the scenario's 7.0 kept`.
    pub fn omitted_lines(&self) -> Vec<String> {
        self.omitted
            .iter()
            .map(|o| {
                let value = o.value.map(|v| format!(" = {}", toml_float(v)));
                let kept = match self.value(o.key) {
                    Some(v) => format!("the scenario's {} kept", toml_float(v)),
                    None => "the scenario has none".to_string(),
                };
                format!(
                    "{}{} left out: {}; {kept}",
                    o.key.name(),
                    value.unwrap_or_default(),
                    o.reason
                )
            })
            .collect()
    }

    /// The `[estimate]` table as TOML text, with comments saying what it is, its units, and
    /// which estimates were left out and why.
    pub fn to_toml(&self) -> String {
        let mut s = String::new();
        let source = comment_safe(&self.source);
        let _ = writeln!(
            s,
            "# Final estimates of scenario {} (law {}, variant {}) after {} law steps.",
            comment_safe(&self.scenario),
            self.law.as_str(),
            self.variant.as_str(),
            self.steps
        );
        let _ = writeln!(
            s,
            "# To start the next run from them, replace the [estimate] table of {source} with this one."
        );
        s += "# Units: the scenario's own, those of its [robot] table (";
        s += &EstimateKey::ALL
            .iter()
            .map(|k| format!("{}: {}", k.name(), k.unit()))
            .collect::<Vec<_>>()
            .join(", ");
        s += ").\n";
        match self.variant {
            Variant::Native => {
                s += "# Variant native does not adapt: these are the estimates it started from.\n"
            }
            Variant::Ideal => {
                s += "# Variant ideal runs on the true parameters ([robot]): these are those.\n"
            }
            _ => {}
        }
        if self.steps == 0 {
            s += "# No law step ran: these are the initial estimates.\n";
        }
        if !self.on_bounds.is_empty() {
            s += "# NOT TO BE TRUSTED: estimates sat on their [adaptation] bounds during the run, so the\n\
                  # bounds, not the data, set them (SPEC §7.3):\n";
            for line in self.on_bound_lines() {
                let _ = writeln!(s, "#   {}", comment_safe(&line));
            }
        }
        if !self.omitted.is_empty() {
            s += "# Left out, as the loader refuses them (not physical):\n";
            for line in self.omitted_lines() {
                let _ = writeln!(s, "#   {}", comment_safe(&line));
            }
        }
        s += "[estimate]\n";
        for e in &self.table {
            let why = match e.origin {
                Origin::Estimate => "final estimate".to_string(),
                Origin::NotEstimated => {
                    format!(
                        "not estimated by law {}: the scenario's value",
                        self.law.as_str()
                    )
                }
                Origin::LeftOut => {
                    "final estimate left out (see above): the scenario's value".into()
                }
            };
            let _ = writeln!(
                s,
                "{} = {}  # {}: {why}",
                e.key.name(),
                toml_float(e.value),
                e.key.symbol()
            );
        }
        s
    }
}

/// A calibration and what became of its file, as the reports carry it (`controller.json`,
/// the `--json` output of `rtdrive sim` and `rtdrive run`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationReport {
    /// The file written, if one was.
    pub file: Option<String>,
    /// Why the file could not be written, if it could not.
    pub error: Option<String>,
    #[serde(flatten)]
    pub calibration: Calibration,
}

/// `x` as a TOML float in the shortest form that reads back as the same `f64` (Rust's `{:?}`:
/// always a fraction or an exponent, so never read as an integer). `x` must be finite.
pub fn toml_float(x: f64) -> String {
    format!("{x:?}")
}

/// `x` to six significant digits, without trailing zeros (a bound in a sentence).
fn short(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let magnitude = x.abs().log10().floor();
    if !(-4.0..15.0).contains(&magnitude) {
        return format!("{x:.5e}");
    }
    let decimals = (5.0 - magnitude).max(0.0) as usize;
    let s = format!("{x:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// `text` on one comment line: control characters (a newline in a path) become `?`.
fn comment_safe(text: &str) -> String {
    text.chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rtdrive_testkit::paste_estimate_table;

    const DYNAMIC: &str = include_str!("../../../config/dynamic-adaptive.toml");
    const KINEMATIC: &str = include_str!("../../../config/parking-velocity-limits.toml");
    const ACTUATOR_SI: &str = include_str!("../../../config/dynamic-actuator-adaptive-si.toml");
    const LONG_RUN: &str = include_str!("../../../config/long-run-regulation.toml");

    fn scenario(text: &str) -> Scenario {
        crate::load_str(text, "scenario.toml", &[] as &[&str])
            .unwrap()
            .scenario
    }

    #[test]
    fn a_negative_inertia_is_left_out_with_the_loaders_reason_and_the_scenarios_value_kept() {
        let s = scenario(DYNAMIC);
        let end = Estimates {
            mass: Some(42.8032567792066),
            inertia: Some(-3.0241650912228115),
            ..Default::default()
        };
        let c = Calibration::new(&s, "config/dynamic-adaptive.toml", &end, 3000);
        assert_eq!(
            c.omitted,
            [Omitted {
                key: EstimateKey::Inertia,
                value: Some(-3.0241650912228115),
                reason: "estimate.inertia must be in (0, inf), got -3.0241650912228115".into(),
            }]
        );
        assert_eq!(
            c.to_toml(),
            "# Final estimates of scenario 6.2 (law dynamic, variant adaptive) after 3000 law steps.\n\
             # To start the next run from them, replace the [estimate] table of config/dynamic-adaptive.toml with this one.\n\
             # Units: the scenario's own, those of its [robot] table (wheel_radius: length, axle_length: length, mass: mass, inertia: mass·length²).\n\
             # Left out, as the loader refuses them (not physical):\n\
             #   inertia = -3.0241650912228115 left out: estimate.inertia must be in (0, inf), got -3.0241650912228115; the scenario's 7.0 kept\n\
             [estimate]\n\
             wheel_radius = 100.0  # R̂: not estimated by law dynamic: the scenario's value\n\
             axle_length = 500.0  # L̂: not estimated by law dynamic: the scenario's value\n\
             mass = 42.8032567792066  # m̂: final estimate\n\
             inertia = 7.0  # Î: final estimate left out (see above): the scenario's value\n"
        );
        assert!(c.has_estimates());
        // The pasted table loads, with the estimate that was physical and the kept value.
        let pasted = paste_estimate_table(DYNAMIC, &c.to_toml());
        let back = crate::load_str(&pasted, "pasted", &[] as &[&str]).unwrap();
        assert_eq!(back.scenario.estimate.mass, Some(42.8032567792066));
        assert_eq!(back.scenario.estimate.inertia, Some(7.0));
    }

    #[test]
    fn every_estimate_the_loader_refuses_is_left_out_and_only_those() {
        let s = scenario(ACTUATOR_SI);
        let end = Estimates {
            wheel_radius: Some(0.0),
            axle_length: Some(f64::NAN),
            mass: Some(f64::INFINITY),
            inertia: Some(5e-324),
        };
        let c = Calibration::new(&s, "si.toml", &end, 1);
        let reasons: Vec<_> = c.omitted.iter().map(|o| o.reason.as_str()).collect();
        assert_eq!(
            reasons,
            [
                "estimate.wheel_radius must be in (0, inf), got 0",
                "estimate.axle_length must be in (0, inf), got NaN",
                "estimate.mass must be in (0, inf), got inf",
            ]
        );
        assert_eq!(c.omitted[1].value, None, "NaN is not a value to report");
        // The smallest positive double is physical by the loader's rule, and survives the text.
        assert_eq!(c.value(EstimateKey::Inertia), Some(5e-324));
        assert_eq!(c.value(EstimateKey::WheelRadius), Some(0.174));
        let back = crate::load_str(
            &paste_estimate_table(ACTUATOR_SI, &c.to_toml()),
            "p",
            &[] as &[&str],
        )
        .unwrap();
        assert_eq!(back.scenario.estimate.inertia, Some(5e-324));
        assert_eq!(back.scenario.estimate.mass, Some(76.0));
    }

    #[test]
    fn a_law_without_estimates_has_nothing_to_write() {
        let s = scenario(crate::DEMO_SCENARIO);
        let c = Calibration::new(&s, "demo", &Estimates::default(), 10);
        assert!(!c.has_estimates());
        assert!(c.table.is_empty() && c.omitted.is_empty());
    }

    #[test]
    fn variants_that_do_not_adapt_say_so() {
        let s = crate::load_str(KINEMATIC, "k", &["variant=native"])
            .unwrap()
            .scenario;
        let end = Estimates {
            wheel_radius: Some(190.0),
            axle_length: Some(150.0),
            ..Default::default()
        };
        let text = Calibration::new(&s, "k", &end, 0).to_toml();
        assert!(text.contains("\n# Variant native does not adapt"), "{text}");
        assert!(text.contains("\n# No law step ran"), "{text}");
    }

    #[test]
    fn the_written_table_pasted_into_its_scenario_gives_back_every_estimate_bit_for_bit() {
        // Values whose decimal forms are long, tiny, huge or exact.
        let awkward = [
            0.1 + 0.2,
            1.0 / 3.0,
            176.41133306613313,
            139.27336647036794,
            f64::MIN_POSITIVE,
            1e-7,
            1.2345678901234567e20,
            f64::MAX,
            100.0,
        ];
        for (file, text) in [
            ("dynamic-adaptive.toml", DYNAMIC),
            ("parking-velocity-limits.toml", KINEMATIC),
            ("dynamic-actuator-adaptive-si.toml", ACTUATOR_SI),
        ] {
            let s = scenario(text);
            for (i, a) in awkward.iter().enumerate() {
                let b = awkward[(i + 3) % awkward.len()];
                let end = match s.law {
                    LawKind::Kinematic => Estimates {
                        wheel_radius: Some(*a),
                        axle_length: Some(b),
                        ..Default::default()
                    },
                    LawKind::Dynamic => Estimates {
                        mass: Some(*a),
                        inertia: Some(b),
                        ..Default::default()
                    },
                    _ => Estimates {
                        wheel_radius: Some(*a),
                        axle_length: Some(b),
                        mass: Some(b),
                        inertia: Some(*a),
                    },
                };
                let c = Calibration::new(&s, file, &end, 1);
                assert!(c.omitted.is_empty(), "{file}: {:?}", c.omitted);
                let pasted = paste_estimate_table(text, &c.to_toml());
                let back = crate::load_str(&pasted, file, &[] as &[&str])
                    .unwrap_or_else(|e| panic!("{file}: {e}\n{pasted}"));
                for key in EstimateKey::ALL {
                    let want = end.get(key).or(s.estimate.get(key));
                    assert_eq!(
                        back.scenario.estimate.get(key).map(f64::to_bits),
                        want.map(f64::to_bits),
                        "{file}: {}",
                        key.name()
                    );
                }
                // Everything but the table is the scenario as it was.
                let mut rest = back.scenario.clone();
                rest.estimate = s.estimate;
                assert_eq!(rest, s, "{file}");
            }
        }
    }

    #[test]
    fn estimates_that_sat_on_their_bounds_are_named_with_the_bound_and_for_how_long() {
        let loaded = crate::load_str(LONG_RUN, "long-run-regulation.toml", &[] as &[&str]).unwrap();
        let end = Estimates {
            wheel_radius: Some(0.045),
            axle_length: Some(0.3),
            mass: Some(1.5),
            inertia: Some(0.01),
        };
        let plain = Calibration::new(&loaded.scenario, &loaded.source, &end, 3_600_000);
        // The law's order: m̂, Î, R̂, (R/L)^.
        let counts = OnBounds {
            lower: [0, 37_458, 0, 0],
            upper: [0, 9_470, 28_645, 0],
        };
        let c = plain.clone().with_on_bounds(&loaded.setup, &counts);
        assert_eq!(
            c.on_bound_lines(),
            [
                "Î (inertia) on its lower bound 0.01 for 37.458 s (37458 of 3600000 law steps), \
                 held there by the projection",
                "Î (inertia) on its upper bound 0.1 for 9.47 s (9470 of 3600000 law steps), held \
                 there by the projection",
                "R̂ (wheel_radius) on its upper bound 0.045 for 28.645 s (28645 of 3600000 law \
                 steps), held there by the projection",
            ]
        );
        let text = c.to_toml();
        assert!(
            text.contains(
                "# NOT TO BE TRUSTED: estimates sat on their [adaptation] bounds during the run, so the\n\
                 # bounds, not the data, set them (SPEC §7.3):\n\
                 #   Î (inertia) on its lower bound 0.01 for 37.458 s"
            ),
            "{text}"
        );
        // The table itself is the same, and still loads.
        assert_eq!(c.table, plain.table);
        let pasted = paste_estimate_table(LONG_RUN, &text);
        assert!(crate::load_str(&pasted, "p", &[] as &[&str]).is_ok());
        // Unprojected, the same counts are steps beyond the bound.
        let monitored = crate::load_str(LONG_RUN, "l", &["adaptation.projection=false"]).unwrap();
        let c = Calibration::new(&monitored.scenario, "l", &end, 10).with_on_bounds(
            &monitored.setup,
            &OnBounds {
                lower: [3, 0, 0, 0],
                upper: [0; 4],
            },
        );
        assert_eq!(
            c.on_bound_lines(),
            [
                "m̂ (mass) beyond its lower bound 1 for 0.003 s (3 of 10 law steps), not projected \
              (adaptation.projection = false)"
            ]
        );
        // Nothing on a bound, or no bounds: nothing said, and no key in the JSON.
        let none = plain.with_on_bounds(&loaded.setup, &OnBounds::default());
        assert!(none.on_bounds.is_empty());
        assert!(!serde_json::to_string(&none).unwrap().contains("on_bounds"));
        assert!(!none.to_toml().contains("TRUSTED"));
    }

    #[test]
    fn floats_are_written_as_toml_floats() {
        for x in [100.0, -0.5, 1e-7, 1e300, 5e-324, 0.30000000000000004] {
            let text = format!("x = {}", toml_float(x));
            let t: toml::Table = text.parse().unwrap();
            assert_eq!(
                t["x"].as_float().map(f64::to_bits),
                Some(x.to_bits()),
                "{text}"
            );
        }
    }
}
