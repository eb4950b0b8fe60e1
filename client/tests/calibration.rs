//! Calibration output end to end: the final estimates of an adaptive run as the `[estimate]`
//! table of its scenario — `estimates.toml` beside `controller.json` in the run directory of
//! `rtdrive run --out DIR` (written by the controller daemon, also when stopped by a signal) and
//! the file of `rtdrive sim --estimates FILE` — pasted into the scenario it came from, loads with
//! the config loader and gives back the values the run ended with.
//!
//! Runs use the paper's 6.2 (`config/dynamic-adaptive.toml`): at 3 s its inertia estimate is
//! negative (-3.02), which the loader refuses, so the file keeps the scenario's Î; at 5 s both
//! estimates are physical.

mod common;

use common::{
    config, daemons, instance, rtdrive, run_lockstep, signal, spawn_rtdrive, stderr, stdout,
    temp_dir, wait_status,
};
use rtdrive_control::scenario::EstimateKey;
use rtdrive_testkit::paste_estimate_table;
use serde_json::Value;
use std::path::Path;

/// The scenario file with `estimates` pasted over its `[estimate]` table, as loaded.
fn load_pasted(scenario: &Path, estimates: &Path) -> rtdrive_config::LoadedScenario {
    let text = std::fs::read_to_string(scenario).unwrap();
    let table = std::fs::read_to_string(estimates)
        .unwrap_or_else(|e| panic!("{}: {e}", estimates.display()));
    let pasted = paste_estimate_table(&text, &table);
    assert_ne!(pasted, text, "the table was replaced");
    rtdrive_config::load_str(&pasted, "pasted", &[] as &[&str])
        .unwrap_or_else(|e| panic!("{e}\n{pasted}"))
}

fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= 1e-12 * a.abs().max(b.abs())
}

fn sim_estimates(file: &Path, duration: &str) -> (Value, String) {
    let cfg = config("dynamic-adaptive.toml");
    let set = format!("duration_s={duration}");
    let out = rtdrive(&[
        "sim",
        cfg.to_str().unwrap(),
        "--set",
        &set,
        "--estimates",
        file.to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: Value = serde_json::from_str(&stdout(&out)).unwrap();
    (json, std::fs::read_to_string(file).unwrap())
}

#[test]
fn a_lockstep_run_leaves_estimates_toml_that_loads_into_its_scenario_and_equals_the_simulators() {
    let _one = daemons();
    let dir = temp_dir("lockstep");
    let out = dir.join("run");
    let cfg = config("dynamic-adaptive.toml");
    let o = run_lockstep(&cfg, &instance(), 3.0, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    let file = out.join("estimates.toml");
    assert!(file.exists(), "no {}", file.display());

    // Pasted into the scenario, the table loads: m̂ as the run ended, Î the scenario's own,
    // as the final Î (negative) is not physical.
    let loaded = load_pasted(&cfg, &file);
    let report = common::json_file(&out.join("controller.json"));
    let final_mass = report["outcome"]["estimates"]["mass"].as_f64().unwrap();
    let final_inertia = report["outcome"]["estimates"]["inertia"].as_f64().unwrap();
    assert!(
        final_inertia < 0.0,
        "the 3 s run ends with Î < 0: {final_inertia}"
    );
    let e = loaded.scenario.estimate;
    assert!(close(e.mass.unwrap(), final_mass), "{e:?} vs {final_mass}");
    assert_eq!(e.inertia, Some(7.0), "the scenario's Î stays");
    assert_eq!((e.wheel_radius, e.axle_length), (Some(100.0), Some(500.0)));
    // The loader gives the controller exactly the written estimates.
    let start = loaded.setup.controller.estimates();
    assert_eq!(start.mass.map(f64::to_bits), e.mass.map(f64::to_bits));

    // The file says what was left out and why; so do the report, the log and the output.
    let text = std::fs::read_to_string(&file).unwrap();
    let reason = format!("estimate.inertia must be in (0, inf), got {final_inertia}");
    assert!(
        text.contains(&format!(
            "#   inertia = {final_inertia:?} left out: {reason}"
        )),
        "{text}"
    );
    let cal = &report["calibration"];
    assert_eq!(cal["file"], file.to_str().unwrap());
    assert_eq!(cal["omitted"][0]["key"], "inertia");
    assert_eq!(cal["omitted"][0]["reason"], reason.as_str());
    let log = std::fs::read_to_string(out.join("controller.log")).unwrap();
    assert!(
        log.contains(&format!(
            "warning: estimates.toml: inertia = {final_inertia:?} left out: {reason}"
        )),
        "{log}"
    );
    let printed = stdout(&o);
    assert!(
        printed.contains(&format!(
            "calibration: wrote {}, the [estimate] table for {}",
            file.display(),
            cfg.display()
        )),
        "{printed}"
    );
    assert!(printed.contains("Î inertia"), "{printed}");
    assert!(
        printed.contains("not physical: estimate.inertia"),
        "{printed}"
    );

    // A lockstep run reproduces the simulator bit for bit, and so does its calibration.
    let (_, from_sim) = sim_estimates(&dir.join("sim.toml"), "3");
    assert_eq!(text, from_sim, "the daemon's file and the simulator's");
}

#[test]
fn the_simulators_table_starts_the_next_run_from_the_final_estimates() {
    let dir = temp_dir("sim");
    let file = dir.join("estimates.toml");
    let (json, text) = sim_estimates(&file, "5");
    let cal = &json["calibration"];
    assert_eq!(cal["file"], file.to_str().unwrap());
    assert_eq!(
        cal["omitted"],
        serde_json::json!([]),
        "both physical at 5 s"
    );
    let loaded = load_pasted(&config("dynamic-adaptive.toml"), &file);
    let start = loaded.setup.controller.estimates();
    for key in [EstimateKey::Mass, EstimateKey::Inertia] {
        let ended = json["estimates"][key.name()].as_f64().unwrap();
        let next = start.get(key).unwrap();
        assert!(close(next, ended), "{}: {next} vs {ended}", key.name());
        // The text holds the shortest form that reads back as the very same number.
        assert!(
            text.contains(&format!("\n{} = {next:?}  #", key.name())),
            "{text}"
        );
    }
    // And the scenario with the table pasted runs.
    let pasted = dir.join("next.toml");
    let scenario = std::fs::read_to_string(config("dynamic-adaptive.toml")).unwrap();
    std::fs::write(&pasted, paste_estimate_table(&scenario, &text)).unwrap();
    let out = rtdrive(&["sim", pasted.to_str().unwrap(), "--set", "duration_s=1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("m̂ mass"), "{}", stdout(&out));
}

#[test]
fn a_run_stopped_by_a_signal_still_leaves_its_estimates() {
    let _one = daemons();
    let out = temp_dir("signal").join("run");
    let cfg = config("dynamic-adaptive.toml");
    let inst = instance();
    let child = spawn_rtdrive(
        &["run", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()],
        &inst,
    );
    wait_status(&inst, "the run", |s| {
        s["controller"]["sim_time_s"].as_f64().unwrap_or(0.0) > 0.5
    });
    signal(&child, libc::SIGTERM);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let report = common::json_file(&out.join("controller.json"));
    let steps = report["counters"]["steps"].as_u64().unwrap();
    assert!(steps > 0 && steps < 60_000, "stopped early: {steps} steps");
    let file = out.join("estimates.toml");
    let text = std::fs::read_to_string(&file).unwrap_or_else(|e| panic!("{e}: {}", stderr(&o)));
    assert!(text.contains(&format!("after {steps} law steps")), "{text}");
    let loaded = load_pasted(&cfg, &file);
    let mass = report["outcome"]["estimates"]["mass"].as_f64().unwrap();
    assert!(close(loaded.scenario.estimate.mass.unwrap(), mass));
}

#[test]
fn a_law_without_estimates_writes_no_table() {
    let _one = daemons();
    let out = temp_dir("tracking").join("run");
    let cfg = config("tracking-bounded-torque.toml");
    let o = run_lockstep(&cfg, &instance(), 0.2, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("controller.json").exists());
    assert!(!out.join("estimates.toml").exists());
    let log = std::fs::read_to_string(out.join("controller.log")).unwrap();
    assert!(
        log.contains("law tracking estimates no parameters: no estimates.toml"),
        "{log}"
    );
    assert!(!stdout(&o).contains("calibration:"), "{}", stdout(&o));

    let file = out.join("sim.toml");
    let o = rtdrive(&[
        "sim",
        cfg.to_str().unwrap(),
        "--estimates",
        file.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("--estimates: law tracking estimates no parameters"),
        "{}",
        stderr(&o)
    );
    assert!(!file.exists());
}
