//! `rtdrive sim` end to end: runs the real binary on the shipped scenarios and checks its outputs
//! and exit codes.

mod common;

use common::{config, rtdrive, stderr, stdout};
use serde_json::Value;
use std::path::PathBuf;
use std::process::Command;

fn temp_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rtdrive-sim-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn json_report_of_the_tracking_scenario() {
    let cfg = config("tracking-bounded-torque.toml");
    let out = rtdrive(&["sim", cfg.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report: Value = serde_json::from_str(&stdout(&out)).expect("stdout is one JSON object");
    assert_eq!(report["scenario"], "6.4");
    assert_eq!(report["law"], "tracking");
    assert_eq!(report["variant"], "switching");
    assert_eq!(report["rate_hz"], 1000.0);
    assert_eq!(report["steps"], 25000);
    assert_eq!(report["duration_s"], 25.0);
    for k in ["x", "y", "theta"] {
        assert!(report["final"][k].is_f64(), "final.{k}");
    }
    assert!(report["final_error"].as_f64().unwrap() < 0.03);
    let max_abs = report["max_abs"].as_object().unwrap();
    let keys: Vec<&str> = max_abs.keys().map(String::as_str).collect();
    assert_eq!(keys.len(), 4);
    for k in ["tau_v", "tau_omega", "v", "omega"] {
        assert!(max_abs[k].as_f64().unwrap() > 0.0, "max_abs.{k}");
    }
    assert!(max_abs["tau_v"].as_f64().unwrap() <= 100.0);
    assert_eq!(report["estimates"], serde_json::json!({}));
    assert_eq!(report["diverged_at"], Value::Null);
    let switches = report["switches"].as_array().unwrap();
    assert_eq!(switches.len(), 1);
    assert!(switches[0][0].as_f64().unwrap() > 0.0);
    assert_eq!(switches[0][1], "approach->track");
    assert!(report["saturated_steps"].is_u64());
    assert!(report["warnings"].is_array());
}

#[test]
fn json_lists_the_estimates_of_the_law() {
    let cfg = config("dynamic-actuator-adaptive.toml");
    // The paper's 6.3 data diverges at 1 kHz; 0.1 s is enough to see the estimates.
    let out = rtdrive(&[
        "sim",
        cfg.to_str().unwrap(),
        "--json",
        "--set",
        "duration_s=0.1",
    ]);
    let text = stdout(&out);
    let report: Value = serde_json::from_str(&text).unwrap();
    let estimates = report["estimates"].as_object().unwrap();
    assert_eq!(estimates.len(), 4);
    let max_abs = report["max_abs"].as_object().unwrap();
    assert_eq!(max_abs.len(), 6);
    // Keys come in a fixed order (serde_json's map sorts them, so read the text).
    let position = |key: &str| {
        text.find(&format!("\"{key}\":"))
            .unwrap_or_else(|| panic!("{key}"))
    };
    for order in [
        &["wheel_radius", "axle_length", "mass", "inertia"][..],
        &["tau_v", "tau_omega", "tau_r", "tau_l", "v", "omega"],
    ] {
        assert!(
            order.windows(2).all(|w| position(w[0]) < position(w[1])),
            "{order:?} in {text}"
        );
    }
}

#[test]
fn csv_has_a_header_and_one_row_per_period() {
    let dir = temp_dir();
    for (cfg, header) in [
        (
            "tracking-bounded-torque.toml",
            "t,x,y,theta,v,omega,tau_v,tau_omega,xr,yr,thetar,mode,saturated",
        ),
        (
            "parking-velocity-limits.toml",
            "t,x,y,theta,v,omega,wheel_speed_r,wheel_speed_l,nu_d,omega_d,est_wheel_radius,est_axle_length,saturated",
        ),
        (
            "dynamic-adaptive.toml",
            "t,x,y,theta,v,omega,tau_v,tau_omega,tau_r,tau_l,est_mass,est_inertia,saturated",
        ),
    ] {
        let csv = dir.join(cfg.replace(".toml", ".csv"));
        let out = rtdrive(&[
            "sim",
            config(cfg).to_str().unwrap(),
            "--set",
            "duration_s=1",
            "--csv",
            csv.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{cfg}: {}", stderr(&out));
        let text = std::fs::read_to_string(&csv).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(header), "{cfg}");
        let rows: Vec<&str> = lines.collect();
        assert_eq!(rows.len(), 1000, "{cfg}: one row per period at 1 kHz for 1 s");
        let columns = header.split(',').count();
        assert!(rows.iter().all(|r| r.split(',').count() == columns), "{cfg}");
        let last: Vec<&str> = rows[999].split(',').collect();
        assert_eq!(last[0].parse::<f64>().unwrap(), 0.999);
        assert!(matches!(*last.last().unwrap(), "0" | "1"));
        if cfg.starts_with("tracking") {
            assert_eq!(rows[0].split(',').nth(11), Some("approach"));
        }
    }
}

#[test]
fn plot_writes_a_png() {
    let png = temp_dir().join("tracking.png");
    let cfg = config("tracking-bounded-torque.toml");
    let out = rtdrive(&[
        "sim",
        cfg.to_str().unwrap(),
        "--set",
        "duration_s=5",
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let bytes = std::fs::read(&png).unwrap();
    assert!(bytes.len() > 1000);
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn plot_without_a_font_still_draws() {
    let png = temp_dir().join("no-font.png");
    let cfg = config("parking-velocity-limits.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_rtdrive"))
        .args([
            "sim",
            cfg.to_str().unwrap(),
            "--set",
            "duration_s=2",
            "--plot",
            png.to_str().unwrap(),
        ])
        .env("RTDRIVE_FONT", "")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("warning: RTDRIVE_FONT is empty; the plot has no text"));
    assert_eq!(&std::fs::read(&png).unwrap()[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn bad_config_exits_2_naming_file_and_key() {
    let bad = temp_dir().join("bad-mass.toml");
    let text = std::fs::read_to_string(config("tracking-bounded-torque.toml")).unwrap();
    std::fs::write(&bad, text.replace("mass = 5.0", "mass = -5.0")).unwrap();
    let out = rtdrive(&["sim", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains(&format!(
            "{}: key `robot.mass`: must be in (0, inf), got -5",
            bad.display()
        )),
        "{err}"
    );
    assert!(stdout(&out).is_empty());

    let cfg = config("tracking-bounded-torque.toml");
    let out = rtdrive(&["sim", cfg.to_str().unwrap(), "--set", "gains.nope=1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("key `gains.nope`: unknown key (allowed: "),
        "{}",
        stderr(&out)
    );
    let out = rtdrive(&["sim", cfg.to_str().unwrap(), "--set", "rate_hz"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("override `rate_hz`: expected KEY=VALUE"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn diverged_run_exits_1_with_a_hint_and_still_reports() {
    let csv = temp_dir().join("diverged.csv");
    let cfg = config("dynamic-adaptive.toml");
    let out = rtdrive(&[
        "sim",
        cfg.to_str().unwrap(),
        "--set",
        "rate_hz=100",
        "--json",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains("diverged at t = 3.") && err.contains("(rate_hz = 100)"),
        "{err}"
    );
    assert!(err.contains("raise rate_hz"), "{err}");
    let report: Value = serde_json::from_str(&stdout(&out)).unwrap();
    let t = report["diverged_at"].as_f64().unwrap();
    assert!((t - 3.9).abs() < 0.1, "diverged_at = {t}");
    let steps = report["steps"].as_u64().unwrap();
    let rows = std::fs::read_to_string(&csv).unwrap().lines().count() as u64 - 1;
    assert_eq!(rows, steps);
}

#[test]
fn usage_errors_exit_2() {
    assert_eq!(rtdrive(&["sim", "--no-such-flag"]).status.code(), Some(2));
    assert_eq!(rtdrive(&["sim"]).status.code(), Some(2));
    assert_eq!(rtdrive(&["frobnicate"]).status.code(), Some(2));
    let cfg = config("tracking-bounded-torque.toml");
    assert_eq!(
        rtdrive(&["sim", cfg.to_str().unwrap(), "--plot", "x.jpg"])
            .status
            .code(),
        Some(2)
    );
}

#[test]
fn help_documents_the_exit_codes() {
    for args in [&["--help"][..], &["sim", "--help"]] {
        let out = rtdrive(args);
        assert!(out.status.success());
        let help = stdout(&out);
        assert!(
            help.contains("Exit codes:") && help.contains("2  bad configuration or usage"),
            "{help}"
        );
    }
}

#[test]
fn text_summary_names_the_estimates() {
    let cfg = config("parking-velocity-limits.toml");
    let out = rtdrive(&["sim", cfg.to_str().unwrap(), "--set", "duration_s=1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(
        text.contains("scenario 6.1: law kinematic, variant adaptive, 1000 Hz, 1000 steps"),
        "{text}"
    );
    assert!(
        text.contains("R̂ wheel_radius") && text.contains("L̂ axle_length"),
        "{text}"
    );
    assert!(
        !text.contains("warning"),
        "warnings belong on stderr: {text}"
    );
    assert!(
        stderr(&out).lines().all(|l| l.starts_with("warning: ")),
        "{}",
        stderr(&out)
    );
    assert!(stderr(&out).contains("warning: limits: configured rho0 = 660"));
}

fn sim_json(file: &str, sets: &[&str]) -> Value {
    let cfg = config(file);
    let mut args = vec!["sim", cfg.to_str().unwrap(), "--json"];
    for s in sets {
        args.extend(["--set", s]);
    }
    let out = rtdrive(&args);
    assert!(out.status.success(), "{file} {sets:?}: {}", stderr(&out));
    serde_json::from_str(&stdout(&out)).unwrap()
}

/// The estimates of a report that left their bounds at some time: `(name, min, max, [lo, hi])`.
fn estimates_outside(report: &Value) -> Vec<(String, f64, f64, Vec<f64>)> {
    let ranges = report["estimate_range"]
        .as_object()
        .expect("estimate_range");
    let mut out = Vec::new();
    for (name, r) in ranges {
        let (min, max) = (r["min"].as_f64().unwrap(), r["max"].as_f64().unwrap());
        let bounds: Vec<f64> = r["bounds"]
            .as_array()
            .unwrap_or_else(|| panic!("{name} has no bounds"))
            .iter()
            .map(|b| b.as_f64().unwrap())
            .collect();
        assert!(min <= max, "{name}");
        if min < bounds[0] || max > bounds[1] {
            out.push((name.clone(), min, max, bounds));
        }
    }
    out
}

/// Done when of the projection: an hour at 1 kHz of `long-run-regulation.toml` (noise, encoder
/// steps, twelve goals, parked between them) keeps every estimate inside its bounds throughout
/// and reaches every goal within its tolerance; the same hour unprojected leaves the bounds.
/// (The whole hour, not a shorter horizon: it simulates in about 2.5 s.)
#[test]
fn an_hour_of_the_long_run_keeps_the_estimates_inside_their_bounds_and_reaches_every_goal() {
    let file = "long-run-regulation.toml";
    let projected = sim_json(file, &[]);
    assert_eq!(projected["steps"], 3_600_000, "the whole hour at 1 kHz");
    assert_eq!(projected["duration_s"], 3600.0);
    assert_eq!(projected["diverged_at"], Value::Null);
    assert_eq!(projected["projection"], true);
    let ranges = projected["estimate_range"].as_object().unwrap();
    assert_eq!(ranges.len(), 4, "the actuator law estimates R̂, L̂, m̂, Î");
    assert_eq!(estimates_outside(&projected), [], "projected");
    for (name, r) in ranges {
        assert_eq!(r["inside"], true, "{name}");
        // Physical throughout: every estimate stayed positive.
        assert!(r["min"].as_f64().unwrap() > 0.0, "{name}");
    }
    let tolerance = projected["goal_tolerance"].as_f64().unwrap();
    let goals = projected["goals"].as_array().unwrap();
    assert_eq!(goals.len(), 12, "the origin and the eleven [[goals]]");
    for g in goals {
        let error = g["error_at_end"].as_f64().unwrap();
        assert!(error <= tolerance, "goal at t = {}: {error} m", g["t"]);
        assert_eq!(g["within_tolerance"], true);
        let reached = g["reached_at"].as_f64().expect("reached");
        assert!(reached >= g["t"].as_f64().unwrap());
    }
    // Noisy measurements: the plant's last one differs from the truth, by about the noise.
    let (truth, seen) = (&projected["final"], &projected["final_measured"]);
    let dx = truth["x"].as_f64().unwrap() - seen["x"].as_f64().unwrap();
    assert!(dx != 0.0 && dx.abs() < 1e-3, "measured final x off by {dx}");

    let unprojected = sim_json(file, &["adaptation.projection=false"]);
    assert_eq!(unprojected["steps"], 3_600_000);
    assert_eq!(unprojected["projection"], false);
    let left = estimates_outside(&unprojected);
    println!("without projection, estimates outside their bounds: {left:?}");
    assert!(
        !left.is_empty(),
        "without projection the estimates stayed inside their bounds: the scenario shows no drift"
    );
    // What the projection prevented: estimates of the wrong sign, and goals missed.
    assert!(left.iter().any(|(_, min, _, _)| *min < 0.0), "{left:?}");
    let calibration = &unprojected["calibration"]["on_bounds"];
    assert!(
        calibration.as_array().is_some_and(|a| !a.is_empty()),
        "the calibration says the estimates left their bounds: {calibration}"
    );
}

#[test]
fn ten_minutes_of_the_long_run_at_10_khz_keep_the_estimates_inside_their_bounds() {
    let sets = ["rate_hz=10000", "duration_s=600"];
    let projected = sim_json("long-run-regulation.toml", &sets);
    assert_eq!(projected["steps"], 6_000_000);
    assert_eq!(estimates_outside(&projected), []);
    let goals = projected["goals"].as_array().unwrap();
    assert_eq!(goals.len(), 2, "the origin and the goal at 300 s");
    assert!(
        goals.iter().all(|g| g["within_tolerance"] == true),
        "{goals:?}"
    );
    let unprojected = sim_json(
        "long-run-regulation.toml",
        &[sets[0], sets[1], "adaptation.projection=false"],
    );
    assert!(!estimates_outside(&unprojected).is_empty());
}

#[test]
fn estimate_ranges_are_reported_with_or_without_bounds() {
    // A paper scenario: ranges, no bounds, none of the other keys.
    let r = sim_json("dynamic-adaptive.toml", &["duration_s=3"]);
    let ranges = r["estimate_range"].as_object().unwrap();
    let keys: Vec<&str> = ranges.keys().map(String::as_str).collect();
    assert_eq!(keys.len(), 2);
    let mass = &ranges["mass"];
    assert_eq!(mass["bounds"], Value::Null);
    assert_eq!(mass["inside"], Value::Null);
    // The initial estimates (m̂ 21, Î 7) and the final ones lie in the ranges.
    for (key, initial) in [("mass", 21.0), ("inertia", 7.0)] {
        let (min, max) = (
            ranges[key]["min"].as_f64().unwrap(),
            ranges[key]["max"].as_f64().unwrap(),
        );
        let last = r["estimates"][key].as_f64().unwrap();
        assert!(min <= initial && initial <= max, "{key}: {min} {max}");
        assert!(min <= last && last <= max, "{key}: {min} {max} {last}");
    }
    assert!(
        ranges["inertia"]["min"].as_f64().unwrap() < 0.0,
        "Î turns negative in 6.2"
    );
    for key in ["projection", "final_measured", "goals", "goal_tolerance"] {
        assert!(r.get(key).is_none(), "{key}");
    }
    // The tracking law estimates nothing.
    let r = sim_json("tracking-bounded-torque.toml", &["duration_s=1"]);
    assert!(r.get("estimate_range").is_none());
    // A robot scenario with bounds: every estimate stays in them, and L̂ in the ratio of the
    // projected intervals, wider than the one configured.
    let r = sim_json("dynamixel-regulation.toml", &[]);
    assert_eq!(estimates_outside(&r), []);
    let l = &r["estimate_range"]["axle_length"];
    assert_eq!(l["configured"], serde_json::json!([0.2, 0.4]));
    assert!(l["bounds"][0].as_f64().unwrap() < 0.2 && l["bounds"][1].as_f64().unwrap() > 0.4);
}

/// The height of a PNG, from its IHDR chunk.
fn png_height(bytes: &[u8]) -> u32 {
    u32::from_be_bytes(bytes[20..24].try_into().unwrap())
}

#[test]
fn the_plot_of_an_adaptive_law_draws_its_estimates_below_the_inputs() {
    let dir = temp_dir();
    for (file, height) in [
        ("long-run-regulation.toml", 1280),
        ("tracking-bounded-torque.toml", 900),
    ] {
        let png = dir.join(file.replace(".toml", ".png"));
        let cfg = config(file);
        let out = rtdrive(&[
            "sim",
            cfg.to_str().unwrap(),
            "--set",
            "duration_s=5",
            "--plot",
            png.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(png_height(&bytes), height, "{file}");
    }
}
