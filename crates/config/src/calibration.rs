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
//!   it refuses (Î can end negative: the laws never project their estimates) is left out, with
//!   the loader's reason, and the scenario's own value stays in its place;
//! * keys the law uses but does not estimate (the dynamic law's wheel radius and axle length)
//!   keep the scenario's values, so the table is complete for the law;
//! * numbers are written in the shortest form that reads back as the same `f64`, so a pasted
//!   table gives the controller the very estimates the run ended with.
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

use rtdrive_control::scenario::{EstimateKey, LawKind, Scenario, Variant};
use rtdrive_control::Estimates;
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
        }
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
