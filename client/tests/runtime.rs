//! The real-time runtime end to end: `rtdrive run`/`demo`/`status`/`goal`/`stop` with the real
//! daemon binaries, checked on outcomes, counts and structure only — never on timings (the
//! machine is shared and noisy).
//!
//! Every test uses its own instance name `r<pid>-<n>` under the iceoryx2 root and prefix of this
//! test process (`common`: `/tmp/rtdrive-runtime-<pid>/`, `r<pid>_`), so runs never see each
//! other or a developer's instance. The restart and kill campaigns are in `faults.rs`.
//! Tests that start daemons take a lock and run one at a time: they pin real-time threads to
//! both cores, and two at once would only make each other slower.

mod common;

use common::{
    bin_dir, config, daemons, instance, ipc, ipc_args, operator, poll, rtdrive, run_lockstep,
    signal, spawn_daemon, spawn_rtdrive, status_json, stderr, stdout, temp_dir, wait_exit,
    wait_status, with_ipc,
};
use rtdrive_ipc::{node_name, open_node, CommandSubscriber, Role, WheelTorqueCommand};
use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Output};
use std::time::Duration;

/// The last stdout line as JSON.
fn last_json(o: &Output) -> Value {
    let text = stdout(o);
    let line = text.lines().last().unwrap_or_else(|| {
        panic!("no stdout; stderr:\n{}", stderr(o));
    });
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}\nstderr:\n{}", stderr(o)))
}

fn run_args<'a>(inst: &'a str, ipc: &'a [String]) -> Vec<&'a str> {
    with_ipc(&["--instance", inst], ipc)
}

fn lockstep_run(cfg: &Path, overrides: &[String], inst: &str) -> Output {
    lockstep_run_into(cfg, overrides, inst, None)
}

/// A lockstep `rtdrive run` of `cfg` with `--set` `overrides`, into `--out` `out` if given.
fn lockstep_run_into(cfg: &Path, overrides: &[String], inst: &str, out: Option<&Path>) -> Output {
    let sets = ipc_args();
    let mut args = vec![
        "run",
        cfg.to_str().unwrap(),
        "--clock",
        "lockstep",
        "--json",
    ];
    if let Some(dir) = out {
        args.extend(["--out", dir.to_str().unwrap()]);
    }
    args.extend(run_args(inst, &sets));
    for o in overrides {
        args.extend(["--set", o.as_str()]);
    }
    rtdrive(&args)
}

fn sim(cfg: &Path, overrides: &[String]) -> Value {
    let mut args = vec!["sim", cfg.to_str().unwrap(), "--json"];
    for o in overrides {
        args.extend(["--set", o.as_str()]);
    }
    let out = rtdrive(&args);
    assert!(out.status.success(), "sim: {}", stderr(&out));
    serde_json::from_str(&stdout(&out)).unwrap()
}

fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= 1e-9 * a.abs().max(b.abs())
}

/// Same final pose and final error (1e-9 relative), same steps, same switches, same estimates.
/// (The final error of a run driven by velocity commands is measured against their reference,
/// which only the controller has: its report carries it.)
fn assert_equal_outcomes(what: &str, run: &Value, sim: &Value) {
    for k in ["x", "y", "theta"] {
        let (a, b) = (
            run["final"][k].as_f64().unwrap(),
            sim["final"][k].as_f64().unwrap(),
        );
        assert!(close(a, b), "{what}: final.{k}: run {a} vs sim {b}");
    }
    let (a, b) = (
        run["final_error"].as_f64().unwrap(),
        sim["final_error"].as_f64().unwrap(),
    );
    assert!(close(a, b), "{what}: final_error: run {a} vs sim {b}");
    assert_eq!(run["steps"], sim["steps"], "{what}: steps");
    assert_eq!(run["duration_s"], sim["duration_s"], "{what}: duration_s");
    assert_eq!(run["switches"], sim["switches"], "{what}: switches");
    assert_eq!(
        run["diverged_at"], sim["diverged_at"],
        "{what}: diverged_at"
    );
    let (re, se) = (
        run["estimates"].as_object().unwrap(),
        sim["estimates"].as_object().unwrap(),
    );
    assert_eq!(re.len(), se.len(), "{what}: estimates");
    for (k, v) in se {
        assert!(
            close(re[k].as_f64().unwrap(), v.as_f64().unwrap()),
            "{what}: estimate {k}"
        );
    }
    for k in ["scenario", "law", "variant", "rate_hz"] {
        assert_eq!(run[k], sim[k], "{what}: {k}");
    }
}

#[test]
fn lockstep_runs_of_every_paper_scenario_equal_the_offline_simulator() {
    let _one = daemons();
    let short = vec!["duration_s=2".to_string()];
    let cases: Vec<(&str, Vec<String>)> = vec![
        ("parking-velocity-limits.toml", short.clone()),
        ("parking-guaranteed-limits.toml", short.clone()),
        ("dynamic-adaptive.toml", short.clone()),
        ("dynamic-actuator-adaptive.toml", short.clone()),
        ("dynamic-actuator-adaptive-si.toml", short.clone()),
        // Long enough for the approach->track switch (t = 3.4 s).
        ("tracking-bounded-torque.toml", vec!["duration_s=4".into()]),
        (
            "tracking-bounded-torque.toml",
            vec!["duration_s=2".into(), "variant=backstepping".into()],
        ),
        // Not a paper scenario: scripted velocity commands (SPEC §11), received by the control
        // cycle at the same samples as by the offline simulator, through the timeout at 6.6 s.
        (
            "tracking-velocity-commands.toml",
            vec!["duration_s=8".into()],
        ),
    ];
    for (file, overrides) in cases {
        let what = format!("{file} {overrides:?}");
        let cfg = config(file);
        let out = lockstep_run(&cfg, &overrides, &instance());
        assert!(out.status.success(), "{what}: {}", stderr(&out));
        let run = last_json(&out);
        let reference = sim(&cfg, &overrides);
        assert_equal_outcomes(&what, &run, &reference);
        assert_eq!(run["clock"], "lockstep", "{what}");
        let d = &run["deadlines"];
        assert_eq!(d["clock"], "lockstep");
        let steps = run["steps"].as_u64().unwrap();
        // One cycle per sample: every period's state, then the END_OF_RUN one.
        assert_eq!(d["cycles"].as_u64().unwrap(), steps + 1, "{what}");
        assert_eq!(
            d["controller"]["counters"]["steps"].as_u64().unwrap(),
            steps,
            "{what}"
        );
        assert_eq!(d["stale_samples"], 0, "{what}");
        assert_eq!(d["late_commands"], 0, "{what}");
        assert_eq!(d["watchdog_trips"], 0, "{what}");
    }
    let tracking = sim(
        &config("tracking-bounded-torque.toml"),
        &["duration_s=4".to_string()],
    );
    assert_eq!(
        tracking["switches"].as_array().unwrap().len(),
        1,
        "the tracking case must include a switch"
    );
}

/// The loop delay of SPEC §7.1 over IPC: the plant daemon's simulator delays each command by
/// `loop.delay_us` exactly as `rtdrive sim` does, so a lockstep run still equals the offline
/// simulator bit for bit — final pose, estimates, command peaks, switches — for no delay, a
/// fraction of a period and more than one period.
#[test]
fn lockstep_runs_with_a_loop_delay_equal_the_offline_simulator_bit_for_bit() {
    let _one = daemons();
    let cases: Vec<(&str, Vec<&str>)> = vec![
        // 6.4 through its approach->track switch at 3.4 s, force/moment commands.
        (
            "tracking-bounded-torque.toml",
            vec!["duration_s=4", "loop.delay_us=0"],
        ),
        (
            "tracking-bounded-torque.toml",
            vec!["duration_s=4", "loop.delay_us=250"],
        ),
        (
            "tracking-bounded-torque.toml",
            vec!["duration_s=4", "loop.delay_us=2500"],
        ),
        // 6.2, wheel torques, 1.5 periods at 200 Hz.
        (
            "dynamic-adaptive.toml",
            vec!["duration_s=2", "rate_hz=200", "loop.delay_us=7500"],
        ),
        // 6.1, wheel speeds on the kinematic plant, exactly one period.
        (
            "parking-velocity-limits.toml",
            vec!["duration_s=2", "loop.delay_us=1000"],
        ),
    ];
    let mut finals = Vec::new();
    for (file, overrides) in cases {
        let overrides: Vec<String> = overrides.into_iter().map(String::from).collect();
        let what = format!("{file} {overrides:?}");
        let cfg = config(file);
        let out = lockstep_run(&cfg, &overrides, &instance());
        assert!(out.status.success(), "{what}: {}", stderr(&out));
        let run = last_json(&out);
        let reference = sim(&cfg, &overrides);
        // serde_json prints the shortest exact form of an f64: equal values are equal bits.
        for key in [
            "final",
            "estimates",
            "switches",
            "steps",
            "diverged_at",
            "delay_us",
        ] {
            assert_eq!(run[key], reference[key], "{what}: {key} (run vs sim)");
        }
        for (k, v) in reference["max_abs"].as_object().unwrap() {
            if k != "v" && k != "omega" {
                assert_eq!(&run["max_abs"][k], v, "{what}: max_abs.{k}");
            }
        }
        assert_eq!(run["deadlines"]["late_commands"], 0, "{what}");
        assert_eq!(run["deadlines"]["watchdog_trips"], 0, "{what}");
        finals.push(reference["final"].clone());
    }
    assert_eq!(
        finals[0]["x"],
        sim(
            &config("tracking-bounded-torque.toml"),
            &["duration_s=4".into()]
        )["final"]["x"]
    );
    assert_ne!(finals[0], finals[1], "250 µs of delay changes 6.4");
    assert_ne!(finals[1], finals[2], "2.5 periods differ from 250 µs");
}

/// `text` with its `[[goals]]` replaced by `goals` (TOML), `from` replaced by `to`.
fn with_goals(text: &str, goals: &str, edits: &[(&str, &str)]) -> String {
    let mut text = match text.find("[[goals]]") {
        Some(i) => text[..i].to_string(),
        None => format!("{text}\n"),
    };
    for (from, to) in edits {
        assert!(text.contains(from), "no `{from}`");
        text = text.replacen(from, to, 1);
    }
    text + goals
}

/// `[noise]`, `[[goals]]` and `[adaptation]` over IPC: the plant daemon's simulator measures each
/// period with the same seeded noise and encoder steps as `rtdrive sim`, however often it reads
/// its sample, and the control cycle switches goals at the same samples, so a lockstep run still
/// equals the offline simulator bit for bit: the estimates, the calibration (with the time each
/// estimate sat on a bound), and the final pose the plant measured.
#[test]
fn lockstep_runs_with_noise_goals_and_projection_equal_the_offline_simulator_bit_for_bit() {
    let _one = daemons();
    let dir = temp_dir("noise-goals");
    let goals = "[[goals]]\nt = 1.0\nx = 0.1\ny = 0.05\ntheta = 0.3\n\n\
                 [[goals]]\nt = 2.0\nx = -0.05\ny = 0.1\ntheta = -0.5\n";
    let long_run = std::fs::read_to_string(config("long-run-regulation.toml")).unwrap();
    // Three seconds, two goals, the inertia bounds tight enough to be met (Î starts on one).
    let dynamic = with_goals(
        &long_run,
        goals,
        &[
            ("duration_s = 3600", "duration_s = 3"),
            ("inertia = [0.01, 0.1]", "inertia = [0.02, 0.04]"),
        ],
    );
    // The kinematic law: wheel speeds on the kinematic plant, 1/R̂ and L̂/R̂ projected (6.1 in mm;
    // its estimates move inward, away from the bounds they start on).
    let parking = std::fs::read_to_string(config("parking-velocity-limits.toml")).unwrap();
    let kinematic = with_goals(
        &parking,
        "[[goals]]\nt = 1.0\nx = 20.0\ny = -10.0\ntheta = 0.2\n",
        &[
            ("duration_s = 500", "duration_s = 2"),
            (
                "[limits]",
                "[adaptation]\nprojection = true\nwheel_radius = [90.0, 190.0]\n\
                 axle_length = [150.0, 600.0]\n\n[noise]\nseed = 3\nposition_std = 0.05\n\
                 heading_std = 0.001\nencoder_steps = 4096\nwheel_speed_step = 0.024\n\n\
                 [limits]",
            ),
        ],
    );
    for (name, text) in [("dynamic", dynamic), ("kinematic", kinematic)] {
        let cfg = dir.join(format!("{name}.toml"));
        std::fs::write(&cfg, &text).unwrap();
        let out_dir = dir.join(format!("{name}-run"));
        let out = lockstep_run_into(&cfg, &[], &instance(), Some(&out_dir));
        assert!(out.status.success(), "{name}: {}", stderr(&out));
        let run = last_json(&out);
        let sim_file = dir.join(format!("{name}-sim.toml"));
        let args = [
            "sim",
            cfg.to_str().unwrap(),
            "--json",
            "--estimates",
            sim_file.to_str().unwrap(),
        ];
        let o = rtdrive(&args);
        assert!(o.status.success(), "{name}: sim: {}", stderr(&o));
        let reference: Value = serde_json::from_str(&stdout(&o)).unwrap();
        for key in ["estimates", "switches", "steps", "diverged_at"] {
            assert_eq!(run[key], reference[key], "{name}: {key} (run vs sim)");
        }
        // The plant publishes what it measures: its final state is the simulator's last
        // measurement, not the truth.
        assert_eq!(run["final"], reference["final_measured"], "{name}: final");
        assert_ne!(run["final"], reference["final"], "{name}: the noise shows");
        let goals = reference["goals"].as_array().unwrap();
        assert!(goals.len() >= 2, "{name}: the goals came into force");
        let on_bounds = &reference["calibration"]["on_bounds"];
        let held = on_bounds.as_array().is_some_and(|a| !a.is_empty());
        assert!(
            held || name == "kinematic",
            "{name}: no estimate met a bound"
        );
        let ranges = reference["estimate_range"].as_object().unwrap();
        for (k, r) in ranges {
            assert_eq!(r["inside"], true, "{name}: {k}");
        }
        // The calibration, byte for byte, says which estimates sat on a bound.
        let from_run = std::fs::read_to_string(out_dir.join("estimates.toml")).unwrap();
        let from_sim = std::fs::read_to_string(&sim_file).unwrap();
        assert_eq!(from_run, from_sim, "{name}: estimates.toml, run vs sim");
        assert_eq!(
            from_run.contains("# NOT TO BE TRUSTED"),
            held,
            "{name}: {from_run}"
        );
    }
}

#[test]
fn realtime_run_reports_every_histogram_and_consistent_counters() {
    let _one = daemons();
    let dir = temp_dir("realtime");
    let inst = instance();
    let sets = ipc_args();
    let cfg = config("parking-velocity-limits.toml");
    let mut args = vec![
        "run",
        cfg.to_str().unwrap(),
        "--clock",
        "realtime",
        "--set",
        "duration_s=3",
        "--json",
        "--out",
        dir.to_str().unwrap(),
    ];
    args.extend(run_args(&inst, &sets));
    let out = rtdrive(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let run = last_json(&out);
    assert_eq!(run["steps"], 3000);
    assert_eq!(run["clock"], "realtime");
    let d = &run["deadlines"];
    let c = &d["controller"]["counters"];
    let n = |v: &Value| v.as_u64().unwrap();
    let cycles = n(&d["cycles"]);
    let ticks = n(&d["plant"]["counters"]["ticks"]);
    // Every release is one of: a law step, a stale or invalid sample, no new sample, waiting
    // for the plant's first sample, or the END_OF_RUN sample that ends the loop.
    assert_eq!(
        cycles,
        n(&c["steps"])
            + n(&c["stale"])
            + n(&c["invalid"])
            + n(&c["no_new_sample"])
            + n(&c["waiting_for_plant"])
            + 1,
        "{d}"
    );
    // Once the plant runs, the controller cycles once per tick; a stall makes both skip
    // (differently), so count the skipped ones too. A state-released controller that was itself
    // not scheduled for more than a period (its wake-up lateness says so) has no count of the
    // periods it slept through, which the plant counts as skipped ticks: then the plant's
    // skipped ticks bound the difference.
    let running = cycles - n(&c["waiting_for_plant"]) + n(&c["skipped_periods"]);
    let skipped_ticks = n(&d["plant"]["counters"]["skipped_ticks"]);
    let samples = ticks + skipped_ticks;
    let controller_stalled =
        n(&d["controller"]["histograms"]["wake_lateness"]["max"]) > n(&d["period_ns"]);
    let slack = 20 + if controller_stalled { skipped_ticks } else { 0 };
    assert!(
        running.abs_diff(samples) <= slack,
        "controller {running} vs plant {samples} (controller stalled: {controller_stalled}): {d}"
    );
    assert_eq!(n(&d["plant"]["counters"]["periods"]), 3000);
    // The invariants every transport's loop keeps (benches/tests/transports.rs), from the
    // daemons' own files.
    let file = |f: &str| -> Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join(f)).unwrap()).unwrap()
    };
    let counters = |f: &str| file(f)["counters"].clone();
    rtdrive_testkit::assert_loop_counters(
        "product over iceoryx2",
        3000,
        &serde_json::from_value(counters("controller.json")).unwrap(),
        &serde_json::from_value(counters("plant.json")).unwrap(),
    );
    for (role, names) in [
        (
            "controller",
            &["wake_lateness", "compute", "state_age", "cycle_end"][..],
        ),
        ("plant", &["wake_lateness", "e2e"]),
    ] {
        let h = d[role]["histograms"].as_object().unwrap();
        for name in names {
            let s = &h[*name];
            assert!(n(&s["count"]) > 2500, "{role} {name}: {s}");
            for w in ["min", "p50", "p90", "p99", "p999", "p9999", "max"].windows(2) {
                assert!(n(&s[w[0]]) <= n(&s[w[1]]), "{role} {name}: {s}");
            }
            for ext in ["hgrm", "hist", "png"] {
                let f = dir.join(format!("{role}-{name}.{ext}"));
                assert!(f.exists(), "{}", f.display());
            }
        }
    }
    assert_eq!(
        n(&d["controller"]["histograms"]["wake_lateness"]["count"]),
        cycles
    );
    let misses = n(&d["misses"]);
    let missing = n(&d["missing_commands"]);
    let verdict = if misses == 0 && missing == 0 {
        "PASS"
    } else {
        "FAIL"
    };
    assert_eq!(d["verdict"], verdict);
    assert_eq!(
        d["summary"],
        format!(
            "deadlines: {verdict} {misses} {}, {missing} missing {} in {cycles} cycles at 1000 Hz",
            if misses == 1 { "miss" } else { "misses" },
            if missing == 1 { "command" } else { "commands" }
        )
    );
    assert!(stderr(&out).contains(d["summary"].as_str().unwrap()));
    assert_eq!(d["controller"]["rt"]["steps"].as_array().unwrap().len(), 6);
    assert_eq!(d["plant"]["rt"]["steps"].as_array().unwrap().len(), 6);
    // The run's files.
    let csv = std::fs::read_to_string(dir.join("run.csv")).unwrap();
    assert_eq!(
        csv.lines().count() as u64 - 1,
        n(&c["steps"]),
        "one CSV row per law step"
    );
    assert!(csv.starts_with("t,x,y,theta,v,omega,wheel_speed_r,"));
    for f in ["controller.json", "plant.json", "summary.json", "run.png"] {
        assert!(dir.join(f).exists(), "{f}");
    }
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary, run);
    let hgrm = std::fs::read_to_string(dir.join("plant-e2e.hgrm")).unwrap();
    assert!(hgrm.contains("Percentile") && hgrm.contains("#[Max"));
}

#[test]
fn text_report_ends_with_the_verdict_line() {
    let _one = daemons();
    let inst = instance();
    let sets = ipc_args();
    let cfg = config("dynamic-adaptive.toml");
    let mut args = vec!["run", cfg.to_str().unwrap(), "--set", "duration_s=1"];
    args.extend(run_args(&inst, &sets));
    let out = rtdrive(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(
        text.starts_with("scenario 6.2: law dynamic, variant adaptive"),
        "{text}"
    );
    for part in [
        "deadline report: instance ",
        "controller wake_lateness",
        "controller cycle_end",
        "plant e2e",
        "late commands",
        "watchdog trips",
        "real-time settings:",
        "sched_fifo",
        "cores: controller on ",
    ] {
        assert!(text.contains(part), "{part}: {text}");
    }
    let last = text.lines().last().unwrap();
    assert!(
        last.starts_with("deadlines: PASS 0 misses, 0 missing commands in ")
            || last.starts_with("deadlines: FAIL "),
        "{last}"
    );
    assert!(last.ends_with(" cycles at 1000 Hz"), "{last}");
}

#[test]
fn demo_runs_the_built_in_scenario() {
    let _one = daemons();
    let inst = instance();
    let sets = ipc_args();
    let mut args = vec!["demo", "--json", "--set", "duration_s=2"];
    args.extend(run_args(&inst, &sets));
    let out = rtdrive(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let run = last_json(&out);
    assert_eq!(run["scenario"], "6.4");
    assert_eq!(run["law"], "tracking");
    assert_eq!(run["clock"], "realtime");
    assert_eq!(run["steps"], 2000);
    assert!(run["deadlines"]["verdict"].is_string());
    assert_eq!(
        stdout(&out).lines().count(),
        1,
        "only the JSON line on stdout"
    );
}

/// The realtime pair of `cfg` for `inst`, as a service manager starts it (controller first),
/// once the plant has run `ticks` periods; `active` too when `resume` (the operator's go).
fn start_pair(
    cfg: &Path,
    inst: &str,
    dir: &Path,
    ticks: u64,
    resume: bool,
) -> (common::Spawned, common::Spawned) {
    start_pair_with(cfg, inst, dir, ticks, resume, &[])
}

/// [`start_pair`] with `extra` arguments for the plant.
fn start_pair_with(
    cfg: &Path,
    inst: &str,
    dir: &Path,
    ticks: u64,
    resume: bool,
    plant_extra: &[&str],
) -> (common::Spawned, common::Spawned) {
    let long = ["--set", "duration_s=600", "--clock", "realtime"];
    let controller = spawn_daemon("rtdrive-controller", cfg, inst, &long, dir);
    // The client finds daemons it did not start by their instance name.
    wait_status(inst, "the controller", |_| true);
    let plant_args: Vec<&str> = long.iter().chain(plant_extra).copied().collect();
    let plant = spawn_daemon("rtdrive-plant", cfg, inst, &plant_args, dir);
    wait_status(inst, "the plant to run", |s| {
        s["plant"]["ticks"].as_u64().unwrap_or(0) > ticks
            && s["controller"]["cycles"].as_u64().unwrap_or(0) > ticks
    });
    if resume {
        operator(&["resume"], inst);
        wait_status(inst, "active", |s| s["operating_state"] == "active");
    }
    (controller, plant)
}

#[test]
fn killing_the_plant_makes_the_controller_command_zero_on_stale_state() {
    let _one = daemons();
    let dir = temp_dir("kill-plant");
    let inst = instance();
    let cfg = config("parking-velocity-limits.toml");
    let (mut controller, mut plant) = start_pair(&cfg, &inst, &dir, 300, false);
    let s = status_json(&inst).expect("a status");
    assert_eq!(s["controller"]["mode"], "regulate");
    assert_eq!(s["plant_pids"][0], plant.0.id());
    assert_eq!(s["controller_pids"][0], controller.0.id());

    // A goal reaches the running controller.
    let sets = ipc_args();
    let out = rtdrive(&with_ipc(
        &["goal", "100", "-50", "0.5", "--instance", &inst],
        &sets,
    ));
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("sent goal (100, -50, 0.5) to instance"),
        "{}",
        stdout(&out)
    );

    let ipc = ipc(&inst);
    let node = open_node(&ipc, &node_name(Role::Bench, &ipc.instance_name().unwrap())).unwrap();
    let mut commands = CommandSubscriber::create(&node, &ipc).unwrap();
    // A law command while the plant runs (a command of one late state may be the stale zero).
    let before = poll(Duration::from_millis(20), || {
        commands
            .take_latest()
            .unwrap()
            .filter(|c| !c.has(WheelTorqueCommand::STALE_INPUT))
    })
    .expect("law commands while the plant runs");
    assert!(!before.has(WheelTorqueCommand::STALE_INPUT), "{before:?}");
    let stale_before = s["controller"]["stale"].as_u64().unwrap();

    signal(&plant.0, libc::SIGKILL);
    let _ = wait_exit(&mut plant.0);
    std::thread::sleep(Duration::from_millis(300));
    let after = commands
        .take_latest()
        .unwrap()
        .expect("commands after the plant died");
    assert!(after.has(WheelTorqueCommand::STALE_INPUT), "{after:?}");
    assert_eq!(after.u, [0.0, 0.0], "{after:?}");
    assert_eq!(
        after.control_mode().unwrap(),
        rtdrive_ipc::ControlMode::SafeStop
    );
    let s = wait_status(&inst, "stale cycles", |s| {
        s["controller"]["stale"].as_u64().unwrap() > stale_before + 100
    });
    assert!(s["plant_pids"].as_array().unwrap().is_empty(), "{s}");

    // `stop` ends the controller, which still writes its report.
    let out = rtdrive(&with_ipc(&["stop", "--instance", &inst], &sets));
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("sent stop to instance"), "{text}");
    assert!(
        text.contains(&format!(
            "sent SIGTERM to rtdrive-controller pid {}",
            controller.0.id()
        )),
        "{text}"
    );
    assert!(text.contains(&format!("instance {inst} stopped")), "{text}");
    assert!(wait_exit(&mut controller.0).success());
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("controller.json")).unwrap())
            .unwrap();
    assert!(
        report["counters"]["stale"].as_u64().unwrap() > 100,
        "{}",
        report["counters"]
    );
    assert!(
        report["counters"]["setpoints"].as_u64().unwrap() >= 2,
        "goal and stop"
    );
    assert_eq!(report["ended_by"], "signal");
    drop(commands);
    drop(node);
}

#[test]
fn killing_the_controller_makes_the_plant_watchdog_zero_the_input() {
    let _one = daemons();
    let dir = temp_dir("kill-controller");
    let inst = instance();
    let cfg = config("dynamic-adaptive.toml");
    let (mut controller, mut plant) = start_pair(&cfg, &inst, &dir, 300, false);
    signal(&controller.0, libc::SIGKILL);
    let _ = wait_exit(&mut controller.0);
    std::thread::sleep(Duration::from_millis(300));

    // Without a controller, `status` says what is left.
    let sets = ipc_args();
    let out = rtdrive(&with_ipc(&["status", "--instance", &inst], &sets));
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains(&format!("instance `{inst}` has a running plant")),
        "{}",
        stderr(&out)
    );

    signal(&plant.0, libc::SIGTERM);
    assert!(wait_exit(&mut plant.0).success());
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("plant.json")).unwrap()).unwrap();
    let c = &report["counters"];
    assert!(c["watchdog_trips"].as_u64().unwrap() >= 1, "{c}");
    assert!(c["watchdog_periods_zeroed"].as_u64().unwrap() > 100, "{c}");
    assert!(c["missing_commands"].as_u64().unwrap() > 100, "{c}");
}

#[test]
fn two_instances_run_side_by_side_without_crosstalk() {
    let _one = daemons();
    let cases = [
        ("dynamic-adaptive.toml", instance()),
        ("tracking-bounded-torque.toml", instance()),
    ];
    let overrides = ["duration_s=2".to_string()];
    let children: Vec<Child> = cases
        .iter()
        .map(|(file, inst)| {
            let cfg = config(file);
            let args = ["run", cfg.to_str().unwrap(), "--clock", "lockstep"];
            spawn_rtdrive(
                &[&args[..], &["--json", "--set", &overrides[0]]].concat(),
                inst,
            )
        })
        .collect();
    for ((file, _), child) in cases.iter().zip(children) {
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{file}: {}", stderr(&out));
        assert_equal_outcomes(file, &last_json(&out), &sim(&config(file), &overrides));
    }
}

#[test]
fn ctrl_c_stops_both_daemons_and_still_reports() {
    let _one = daemons();
    let inst = instance();
    let cfg = config("parking-velocity-limits.toml");
    let args = [
        "run",
        cfg.to_str().unwrap(),
        "--json",
        "--set",
        "duration_s=600",
    ];
    let child = spawn_rtdrive(&args, &inst);
    wait_status(&inst, "the run", |s| {
        s["plant"]["ticks"].as_u64().unwrap_or(0) > 200
    });
    signal(&child, libc::SIGINT);
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let run = last_json(&out);
    assert!(run["steps"].as_u64().unwrap() > 200);
    // The plant ends its run with an END_OF_RUN sample, which may reach the controller first.
    let c_end = &run["deadlines"]["controller"]["ended_by"];
    assert!(c_end == "signal" || c_end == "end_of_run", "{c_end}");
    assert_eq!(run["deadlines"]["plant"]["ended_by"], "signal");
    assert!(
        stderr(&out).contains("stopped by signal"),
        "{}",
        stderr(&out)
    );
    assert!(status_json(&inst).is_none(), "the daemons are gone");
}

#[test]
fn bad_config_exits_2_before_any_daemon_starts() {
    // Stand-in daemons that leave a mark if they are ever started.
    let dir = temp_dir("fake-daemons");
    let mark = dir.join("started");
    for name in ["rtdrive-controller", "rtdrive-plant"] {
        let p = dir.join(name);
        std::fs::write(&p, format!("#!/bin/sh\ntouch {}\n", mark.display())).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let bad = dir.join("bad-mass.toml");
    let text = std::fs::read_to_string(config("tracking-bounded-torque.toml")).unwrap();
    std::fs::write(&bad, text.replace("mass = 5.0", "mass = -5.0")).unwrap();
    let sets = ipc_args();
    let inst = instance();
    let good = config("tracking-bounded-torque.toml");
    for (args, message) in [
        (
            vec!["run", bad.to_str().unwrap()],
            format!(
                "{}: key `robot.mass`: must be in (0, inf), got -5",
                bad.display()
            ),
        ),
        (
            vec!["run", good.to_str().unwrap(), "--set", "gains.nope=1"],
            "key `gains.nope`: unknown key (allowed: ".to_string(),
        ),
        (
            vec!["demo", "--set", "rate_hz=-1"],
            "<built-in demo scenario>: key `rate_hz`".to_string(),
        ),
        (
            vec![
                "run",
                good.to_str().unwrap(),
                "--service-set",
                "plant.watchdog_periods=0",
            ],
            "key `plant.watchdog_periods`: must be in [1, 1000], got 0".to_string(),
        ),
        (
            vec!["run", good.to_str().unwrap(), "--instance", "no spaces"],
            "invalid rtdrive instance name".to_string(),
        ),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_rtdrive"))
            .args(&args)
            .args(&sets)
            .args(if args.contains(&"--instance") {
                vec![]
            } else {
                vec!["--instance", inst.as_str()]
            })
            .env("RTDRIVE_BIN_DIR", &dir)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert!(
            stderr(&out).contains(&message),
            "{args:?}: {}",
            stderr(&out)
        );
        assert!(stdout(&out).is_empty());
    }
    assert!(!mark.exists(), "a daemon was started");
    assert_eq!(
        rtdrive(&["run", "--clock", "sometimes"]).status.code(),
        Some(2)
    );
    assert_eq!(rtdrive(&["goal", "1", "2"]).status.code(), Some(2));
}

#[test]
fn a_missing_daemon_exits_1_naming_it_and_where_it_looked() {
    let sets = ipc_args();
    let inst = instance();
    let out = Command::new(env!("CARGO_BIN_EXE_rtdrive"))
        .args(["demo", "--instance", &inst])
        .args(&sets)
        .env("RTDRIVE_BIN_DIR", "/nonexistent")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains("cannot find the daemon `rtdrive-controller`: looked in /nonexistent (from RTDRIVE_BIN_DIR)"),
        "{err}"
    );
    // Only the plant missing: it is the one named.
    let dir = temp_dir("only-controller");
    std::os::unix::fs::symlink(
        bin_dir().join("rtdrive-controller"),
        dir.join("rtdrive-controller"),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_rtdrive"))
        .args(["demo", "--instance", &inst])
        .args(&sets)
        .env("RTDRIVE_BIN_DIR", &dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("cannot find the daemon `rtdrive-plant`"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn an_instance_already_running_exits_1() {
    let _one = daemons();
    let dir = temp_dir("already-running");
    let inst = instance();
    let cfg = config("parking-velocity-limits.toml");
    // A lockstep controller waits for its plant without using the CPU.
    let mut controller = spawn_daemon(
        "rtdrive-controller",
        &cfg,
        &inst,
        &["--clock", "lockstep"],
        &dir,
    );
    wait_status(&inst, "the controller", |_| true);
    let sets = ipc_args();
    let out = rtdrive(&with_ipc(
        &["run", cfg.to_str().unwrap(), "--instance", &inst],
        &sets,
    ));
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains(&format!(
            "instance `{inst}` is already running (rtdrive-controller pid {}",
            controller.0.id()
        )),
        "{}",
        stderr(&out)
    );
    signal(&controller.0, libc::SIGTERM);
    assert!(wait_exit(&mut controller.0).success());
}

#[test]
fn status_goal_and_stop_without_an_instance_exit_1() {
    let sets = ipc_args();
    let inst = instance();
    for cmd in ["status", "stop"] {
        let out = rtdrive(&with_ipc(&[cmd, "--instance", &inst], &sets));
        assert_eq!(out.status.code(), Some(1), "{cmd}");
        assert!(
            stderr(&out).contains(&format!("no running instance `{inst}`")),
            "{cmd}: {}",
            stderr(&out)
        );
    }
    let out = rtdrive(&with_ipc(
        &["goal", "1", "2", "3", "--instance", &inst],
        &sets,
    ));
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains(&format!("no running instance `{inst}`")));
}

#[test]
fn help_of_the_runtime_commands() {
    for cmd in ["run", "demo", "status", "goal", "stop"] {
        let out = rtdrive(&[cmd, "--help"]);
        assert!(out.status.success(), "{cmd}");
        let help = stdout(&out);
        assert!(help.contains("--instance"), "{cmd}: {help}");
        assert!(help.contains("Exit codes:"), "{cmd}: {help}");
    }
    let help = stdout(&rtdrive(&["run", "--help"]));
    for flag in [
        "--clock",
        "--set",
        "--service",
        "--service-set",
        "--out",
        "--json",
        "--verbose",
    ] {
        assert!(help.contains(flag), "{flag}");
    }
}

#[test]
fn a_run_csv_stays_under_its_cap_and_the_rows_left_out_are_counted() {
    let _one = daemons();
    let dir = temp_dir("csv-cap");
    let inst = instance();
    let sets = ipc_args();
    let cfg = config("tracking-bounded-torque.toml");
    const CAP: u64 = 50_000;
    let cap = format!("record.csv_max_bytes={CAP}");
    let mut args = vec![
        "run",
        cfg.to_str().unwrap(),
        "--clock",
        "lockstep",
        "--set",
        "duration_s=5",
        "--out",
        dir.to_str().unwrap(),
        "--service-set",
        &cap,
    ];
    args.extend(run_args(&inst, &sets));
    let out = rtdrive(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let csv = dir.join("run.csv");
    let size = std::fs::metadata(&csv).unwrap().len();
    assert!(size <= CAP, "run.csv is {size} bytes, cap {CAP}");
    let rows = std::fs::read_to_string(&csv).unwrap().lines().count() as u64 - 1;
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("controller.json")).unwrap())
            .unwrap();
    let over = report["csv_rows_over_cap"].as_u64().unwrap();
    assert!(
        over > 0 && rows > 0,
        "{rows} rows written, {over} over the cap"
    );
    assert_eq!(rows + over, report["counters"]["steps"].as_u64().unwrap());
    let log = std::fs::read_to_string(dir.join("controller.log")).unwrap();
    assert!(
        log.contains("run.csv reached record.csv_max_bytes"),
        "{log}"
    );
}

/// A restart into the same `--out` does not truncate the run before: its `run.csv` (another
/// law here, so another header: no appending) is kept whole as `run.previous.csv`.
#[test]
fn a_restart_into_the_same_out_keeps_the_previous_runs_csv_whole() {
    let _one = daemons();
    let dir = temp_dir("csv-restart");
    let first = run_lockstep(
        &config("tracking-bounded-torque.toml"),
        &instance(),
        1.0,
        &dir,
    );
    assert!(first.status.success(), "{}", stderr(&first));
    let before = std::fs::read_to_string(dir.join("run.csv")).unwrap();
    let rows = before.lines().count() - 1;
    assert!(rows >= 900, "{rows} rows");
    let second = run_lockstep(&config("dynamic-adaptive.toml"), &instance(), 0.5, &dir);
    assert!(second.status.success(), "{}", stderr(&second));
    assert_eq!(
        std::fs::read_to_string(dir.join("run.previous.csv")).unwrap(),
        before,
        "the first run's CSV, whole"
    );
    let after = std::fs::read_to_string(dir.join("run.csv")).unwrap();
    assert_ne!(
        after.lines().next(),
        before.lines().next(),
        "another header"
    );
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("controller.json")).unwrap())
            .unwrap();
    assert_eq!(
        (after.lines().count() - 1) as u64,
        report["counters"]["steps"].as_u64().unwrap()
    );
    let log = std::fs::read_to_string(dir.join("controller.log")).unwrap_or_default();
    assert!(log.contains("kept the previous run's"), "{log}");
}

#[test]
fn an_unlimited_scenario_is_warned_of_by_both_daemons_at_every_start() {
    let _one = daemons();
    let dir = temp_dir("unlimited");
    let text = std::fs::read_to_string(config("tracking-bounded-torque.toml")).unwrap();
    let limits = "tau_v_max = 100.0\ntau_omega_max = 50.0\n";
    assert!(text.contains(limits));
    let cfg = dir.join("unlimited.toml");
    std::fs::write(&cfg, text.replacen(limits, "unlimited = true\n", 1)).unwrap();
    let out_dir = dir.join("out");
    let out = lockstep_run_into(
        &cfg,
        &["duration_s=0.2".into()],
        &instance(),
        Some(&out_dir),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("limits.unlimited = true"),
        "{}",
        stderr(&out)
    );
    for role in ["controller", "plant"] {
        let log = std::fs::read_to_string(out_dir.join(format!("{role}.log"))).unwrap();
        assert!(
            log.lines()
                .any(|l| l.contains("warning: ") && l.contains("limits.unlimited = true")),
            "{role}.log:\n{log}"
        );
    }
}

#[test]
fn a_goal_outside_any_robots_range_is_refused_with_exit_2_before_an_instance_is_looked_for() {
    // No daemon runs on this instance: the refusal comes first, naming the range.
    let inst = instance();
    for args in [
        &["goal", "1e308", "1e308", "0"][..],
        &["goal", "NaN", "0", "0"][..],
        &["goal", "--reference", "0", "0", "0", "1e300", "0"][..],
    ] {
        let mut all = args.to_vec();
        all.extend(["--instance", &inst]);
        let out = rtdrive(&all);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        let err = stderr(&out);
        assert!(
            err.contains("outside any robot's range") || err.contains("must be finite"),
            "{args:?}: {err}"
        );
    }
}

/// The real-time threads' system calls beyond their cycle's, as the seccomp watch of each
/// daemon wrote them (`rtdrive_edge::test_hook::SyscallWatch`): `None` while it is not armed,
/// `Some(Err(why))` when the kernel has no such watch.
fn watched_calls(path: &Path) -> Option<Result<Vec<String>, String>> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut lines = text.lines();
    match lines.next() {
        Some(l) if l.starts_with("armed") => Some(Ok(lines.map(str::to_string).collect())),
        Some(l) if l.starts_with("unsupported") => Some(Err(l.to_string())),
        _ => None,
    }
}

/// A daemon with the syscall watch armed after `after` cycles, writing to `file`.
fn spawn_watched(
    name: &str,
    cfg: &Path,
    inst: &str,
    dir: &Path,
    file: &Path,
    after: u64,
) -> common::Spawned {
    let out = dir.join(name);
    std::fs::create_dir_all(&out).unwrap();
    let mut c = Command::new(bin_dir().join(name));
    c.args(["--scenario", cfg.to_str().unwrap(), "--instance", inst])
        .args(ipc_args())
        .args(common::start_args(name))
        .args(["--out", out.to_str().unwrap()])
        .args(["--set", "duration_s=600", "--clock", "realtime"])
        .env(rtdrive_edge::test_hook::SYSCALLS_ENV, file)
        .env(
            rtdrive_edge::test_hook::SYSCALLS_AFTER_ENV,
            after.to_string(),
        )
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(out.join(format!("{name}.log"))).unwrap());
    common::Spawned(c.spawn().unwrap())
}

/// Rounds of foreign clients; each round is one process's node with five publishers and five
/// subscribers on the services a gateway or a script uses.
const FOREIGN_ROUNDS: usize = 20;

/// One round of foreign clients: a node, five publishers (two setpoint, two pose, one on the
/// telemetry state) that each send three samples, five subscribers (the telemetry state and
/// command, both statuses, the setpoints) that each receive for a while, all dropped at the end.
fn foreign_round(ipc: &rtdrive_ipc::IpcConfig, round: usize) -> (usize, usize) {
    use rtdrive_ipc::{
        ControllerStatus, PlantStatus, PosePublisher, PoseSample, Setpoint, SetpointKind,
        SetpointPublisher, SetpointSubscriber, StatePublisher, StateSample, StateSubscriber,
        StatusSubscriber,
    };
    let node = open_node(
        ipc,
        &format!("rtdrive-bench-{}-foreign{round}", ipc.instance),
    )
    .unwrap();
    let (mut publishers, mut subscribers) = (0, 0);
    let setpoints: Vec<SetpointPublisher> = (0..2)
        .filter_map(|_| SetpointPublisher::create(&node, ipc).ok())
        .collect();
    let poses: Vec<PosePublisher> = (0..2)
        .filter_map(|_| PosePublisher::create(&node, ipc).ok())
        .collect();
    let state = StatePublisher::create(&node, ipc).ok();
    publishers += setpoints.len() + poses.len() + usize::from(state.is_some());
    let mut states = StateSubscriber::create(&node, ipc).ok();
    let mut commands = CommandSubscriber::create(&node, ipc).ok();
    let mut status = StatusSubscriber::<ControllerStatus>::create(&node, ipc).ok();
    let mut plant_status = StatusSubscriber::<PlantStatus>::create(&node, ipc).ok();
    let mut setpoint_rx = SetpointSubscriber::create(&node, ipc).ok();
    subscribers += [
        states.is_some(),
        commands.is_some(),
        status.is_some(),
        plant_status.is_some(),
        setpoint_rx.is_some(),
    ]
    .iter()
    .filter(|b| **b)
    .count();
    for k in 0..3u64 {
        for p in &setpoints {
            // A stop: it changes nothing the operating states would not allow.
            let mut sp = Setpoint::new(SetpointKind::Stop);
            sp.seq = k + 1;
            let _ = p.publish(&sp);
        }
        for p in &poses {
            let _ = p.publish(&PoseSample {
                seq: k + 1,
                ..Default::default()
            });
        }
        if let Some(p) = &state {
            let _ = p.publish(&StateSample {
                seq: k + 1,
                ..Default::default()
            });
        }
        std::thread::sleep(Duration::from_millis(5));
        if let Some(s) = &mut states {
            let _ = s.take_latest();
        }
        if let Some(s) = &mut commands {
            let _ = s.take_latest();
        }
        if let Some(s) = &mut status {
            let _ = s.take_latest();
        }
        if let Some(s) = &mut plant_status {
            let _ = s.take_latest();
        }
        if let Some(s) = &mut setpoint_rx {
            let _ = s.take_latest();
        }
    }
    drop((
        setpoints,
        poses,
        state,
        states,
        commands,
        status,
        plant_status,
        setpoint_rx,
    ));
    drop(node);
    (publishers, subscribers)
}

/// 100 foreign publishers and 100 foreign subscribers join and leave, one process's node after
/// another, during a 1 kHz run. Each daemon's real-time thread runs under a seccomp watch
/// (user notification: nothing refused, every call beyond the cycle's own written down): from
/// the watch's start until the foreign clients are gone, neither thread calls anything beyond
/// the clock, the timer sleep, the waits and the event sockets, and the plant's watchdog never
/// trips. Then the controller is replaced: the plant's thread joins the new pair's services and
/// its watch sees that file-system work — the watch is not blind.
#[test]
fn foreign_clients_joining_and_leaving_cost_the_real_time_threads_no_system_call() {
    let _one = daemons();
    let dir = temp_dir("syscalls");
    let inst = instance();
    let cfg = config("dynamic-adaptive.toml");
    let ctl_file = dir.join("controller.syscalls");
    let plant_file = dir.join("plant.syscalls");
    let mut controller = spawn_watched("rtdrive-controller", &cfg, &inst, &dir, &ctl_file, 1500);
    wait_status(&inst, "the controller", |_| true);
    let mut plant = spawn_watched("rtdrive-plant", &cfg, &inst, &dir, &plant_file, 1500);
    let armed = poll(Duration::from_millis(20), || {
        Some((watched_calls(&ctl_file)?, watched_calls(&plant_file)?))
    })
    .expect("both watches armed");
    let (ctl_before, plant_before) = match armed {
        (Ok(c), Ok(p)) => (c.len(), p.len()),
        (c, p) => {
            println!("SKIPPED: no seccomp watch on this kernel: {c:?} {p:?}");
            return;
        }
    };
    // The plant's watchdog trips, and the periods its timer skipped (plant time runs on by
    // periods, ticks count the wake-ups: dynamic-adaptive.toml runs at 1 kHz), which only a
    // stall of its thread makes.
    let trips = |what: &str| {
        let p = &wait_status(&inst, what, |s| s["plant"]["ticks"].as_u64().is_some())["plant"];
        let periods = (p["sim_time_s"].as_f64().unwrap() * 1000.0).round() as u64;
        let ticks = p["ticks"].as_u64().unwrap();
        (
            p["watchdog_trips"].as_u64().unwrap(),
            periods.saturating_sub(ticks),
        )
    };
    let (trips_before, skipped_before) = trips("the plant's status");
    let ipc = ipc(&inst);
    let (mut publishers, mut subscribers) = (0, 0);
    let mut rounds = Vec::new();
    for round in 0..FOREIGN_ROUNDS {
        let begun = rtdrive_rt::monotonic_now_ns();
        let (p, s) = foreign_round(&ipc, round);
        rounds.push((begun, rtdrive_rt::monotonic_now_ns()));
        publishers += p;
        subscribers += s;
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    let ctl_calls = watched_calls(&ctl_file).unwrap().unwrap();
    let plant_calls = watched_calls(&plant_file).unwrap().unwrap();
    let (trips_after, skipped_after) = trips("the plant's status after the foreign clients");
    // A call's name and the file it names, without its time.
    fn summarise(calls: &[String]) -> std::collections::BTreeMap<String, usize> {
        let mut n = std::collections::BTreeMap::new();
        for c in calls {
            let key: Vec<&str> = c.split(' ').filter(|w| !w.starts_with('@')).collect();
            *n.entry(key.join(" ")).or_default() += 1;
        }
        n
    }
    // Each call with when it came: in which foreign round (or after which), ms into it.
    let placed = |calls: &[String]| -> Vec<String> {
        calls
            .iter()
            .map(|c| {
                let at = c
                    .rsplit_once(" @")
                    .and_then(|(_, t)| t.parse::<u64>().ok())
                    .unwrap_or(0);
                let i = rounds.partition_point(|r| r.0 <= at);
                let place = match i.checked_sub(1).map(|k| (k, rounds[k])) {
                    None => "before the rounds".to_string(),
                    Some((k, (b, e))) if at <= e => {
                        format!("in round {k}, {:.1} ms in", (at - b) as f64 / 1e6)
                    }
                    Some((k, (_, e))) => {
                        format!("{:.1} ms after round {k}", (at - e) as f64 / 1e6)
                    }
                };
                format!("{} ({place})", c.split(" @").next().unwrap_or(c))
            })
            .collect()
    };

    // The positive control: a new controller, a new pair; the plant's thread joins it.
    signal(&controller.0, libc::SIGTERM);
    let ended = wait_exit(&mut controller.0);
    assert!(
        ended.success(),
        "the watched controller: {ended:?}, calls {:#?}",
        placed(&ctl_calls)
    );
    // What the plant's thread did as the old pair's ports went (not the control: that is the
    // new pair's).
    std::thread::sleep(Duration::from_millis(300));
    let before_new = watched_calls(&plant_file).unwrap().unwrap().len();
    let mut controller = spawn_daemon(
        "rtdrive-controller",
        &cfg,
        &inst,
        &["--set", "duration_s=600", "--clock", "realtime"],
        &dir,
    );
    let new_pid = controller.0.id();
    // The plant's thread opens the new pair's connections: the watch sees those openat calls.
    let joined = poll(Duration::from_millis(20), || {
        let calls = watched_calls(&plant_file)?.ok()?;
        calls[before_new..]
            .iter()
            .any(|c| c.starts_with("257 openat") && c.contains(".connection"))
            .then_some(calls)
    });
    // Signalled once it runs its loop (its status published), not while it starts.
    wait_status(&inst, "the new controller", |s| {
        s["controller"]["pid"].as_u64() == Some(u64::from(new_pid))
    });
    signal(&controller.0, libc::SIGTERM);
    assert!(wait_exit(&mut controller.0).success());
    signal(&plant.0, libc::SIGTERM);
    assert!(wait_exit(&mut plant.0).success());

    println!(
        "{publishers} foreign publishers, {subscribers} foreign subscribers in {FOREIGN_ROUNDS} \
         nodes: controller RT thread {:?} ({} before), plant RT thread {:?} ({} before); plant \
         watchdog trips {trips_before} -> {trips_after}; a new controller: the plant's thread {:?}",
        summarise(&ctl_calls[ctl_before..]),
        ctl_before,
        summarise(&plant_calls[plant_before..]),
        plant_before,
        joined.as_ref().map(|c| summarise(&c[before_new..]))
    );
    assert_eq!((publishers, subscribers), (100, 100));
    assert!(
        ctl_calls.is_empty() && plant_calls.is_empty(),
        "system calls beyond the cycle's: controller {:#?}, plant {:#?}",
        placed(&ctl_calls),
        placed(&plant_calls)
    );
    let _ = (ctl_before, plant_before);
    // No system call on either RT thread (above) leaves a host stall as the one cause of a
    // trip: the plant's timer then skipped periods too, and the trips are said, not judged.
    if trips_after > trips_before && skipped_after > skipped_before {
        println!(
            "the plant's timer skipped {} periods meanwhile (a stall of the host, not a system \
             call): its {} watchdog trips are not judged",
            skipped_after - skipped_before,
            trips_after - trips_before
        );
    } else {
        assert_eq!(trips_after, trips_before, "the plant's watchdog tripped");
    }
    assert!(
        joined.is_some(),
        "the plant's watch saw nothing of the new pair's services"
    );
}

/// A Python iceoryx2 client (PyPI `iceoryx2` 0.10.0, its own ctypes layouts) reads the
/// documented telemetry services of a running pair — states in order, of one incarnation, and
/// the controller's commands stamped with its pairing — and then stops the active robot with a
/// Stop setpoint of its own: the controller goes `held`. Skips with a message when python3 or
/// the package is missing.
#[test]
fn a_python_iceoryx2_client_reads_the_telemetry_states_and_commands() {
    let _one = daemons();
    let dir = temp_dir("python-telemetry");
    let inst = instance();
    let cfg = config("dynamic-adaptive.toml");
    let (mut controller, mut plant) = start_pair(&cfg, &inst, &dir, 200, true);
    let script = rtdrive_testkit::repo_path("client/tests/python/telemetry_client.py");
    let ipc = ipc(&inst);
    let out = Command::new("python3")
        .arg(&script)
        .args([&ipc.root_path, &ipc.prefix, &inst, "2", "stop"])
        .output();
    let stopped = out.as_ref().is_ok_and(|o| o.status.success()).then(|| {
        wait_status(&inst, "held after the Python client's stop", |s| {
            s["operating_state"] == "held"
        })
    });
    signal(&controller.0, libc::SIGTERM);
    let _ = wait_exit(&mut controller.0);
    signal(&plant.0, libc::SIGTERM);
    let _ = wait_exit(&mut plant.0);
    let out = match out {
        Ok(o) if o.status.code() == Some(3) => {
            println!("SKIPPED: the Python client: {}", stderr(&o).trim());
            return;
        }
        Ok(o) => o,
        Err(e) => {
            println!("SKIPPED: cannot run python3 ({e})");
            return;
        }
    };
    assert!(out.status.success(), "{}", stderr(&out));
    let got = last_json(&out);
    let pairing = rtdrive_edge::runtime::InstanceDir::of(&ipc)
        .pairing()
        .unwrap()
        .and_then(|r| r.pairing())
        .unwrap();
    println!("python client: {got}");
    assert!(got["states"].as_u64().unwrap() > 500, "{got}");
    assert_eq!(got["state_seq_increasing"], true, "{got}");
    assert_eq!(got["incarnations"].as_array().unwrap().len(), 1, "{got}");
    assert!(got["commands"].as_u64().unwrap() > 500, "{got}");
    assert_eq!(got["origins"], serde_json::json!([pairing.0]), "{got}");
    assert_eq!(got["stop_sent"], true, "{got}");
    assert!(stopped.is_some(), "held after the Python client's stop");
}

/// `rtdrive drive 0.3 0.2 --for 6` against a pair on `config/velocity-drive.toml` (the
/// 6.4 law; `[motion]`: 0.5 m/s², 2.5 m/s³, 1 rad/s², 5 rad/s³): the limits allow the step
/// in 0.8 s (v: 0.3/0.5 + 0.5/2.5) and 0.4 s (ω); over the drive's last second the measured
/// speeds lie within 2 % of the command. After the drive's zero twist the robot comes to rest
/// within the shaper's stopping time (0.8 s) plus a second of the law's settling, and stays
/// `active`. The same command to a pair running a regulation law is refused, exit 2.
/// The odometry of a robot driven along an arc: its wheel positions agree with its pose (the
/// heading is r·(φ_r − φ_l)/L, the mean wheel travel r·(φ_r + φ_l)/2 at least the straight
/// distance covered), `rtdrive status` shows it, and the service's samples come at `hz` by
/// their stamps.
fn odometry_matches_the_pose_and_comes_at_its_rate(
    status: &serde_json::Value,
    text: &str,
    samples: &[rtdrive_ipc::Odometry],
    hz: f64,
) {
    let o = &status["odometry"];
    let f = |k: &str, i: usize| o[k][i].as_f64().unwrap_or_else(|| panic!("{k}: {o}"));
    let (x, y, theta) = (f("pose", 0), f("pose", 1), f("pose", 2));
    let (pr, pl) = (f("wheel_positions", 0), f("wheel_positions", 1));
    // velocity-drive.toml: wheel radius 0.1, axle 0.5; started at the origin, heading 0.
    let (r, l) = (0.1, 0.5);
    let heading = r * (pr - pl) / l;
    let travel = r * (pr + pl) / 2.0;
    println!(
        "odometry: pose ({x:.4}, {y:.4}, {theta:.4}), wheel positions ({pr:.3}, {pl:.3}) rad: \
         heading from the wheels {heading:.4}, mean travel {travel:.4} m, {} states ({} lost); \
         {} samples on the service",
        o["states"],
        o["states_lost"],
        samples.len()
    );
    assert!(theta > 0.5, "the robot turned: {o}");
    assert!(
        (heading - theta).abs() <= 2e-3 * theta.abs(),
        "heading {theta} against {heading} from the wheels: {o}"
    );
    assert!(travel >= x.hypot(y) && travel < 1.2 * x.hypot(y), "{o}");
    assert!(f("twist", 0).abs() < 5e-3, "at rest: {o}");
    assert!(o["stamp_ns"].as_u64().unwrap() > 0 && o["states"].as_u64().unwrap() > 1000);
    assert_eq!(o["pose_source"], "odometry");
    assert!(
        text.contains("odometry at t = ") && text.contains("wheels (right, left)"),
        "{text}"
    );
    // The samples' stamps: the median interval is the period (the states come every
    // millisecond, so each is within a millisecond of its due time).
    assert!(samples.len() > 100, "{} odometry samples", samples.len());
    let mut gaps: Vec<u64> = samples
        .windows(2)
        .map(|w| w[1].t_state_ns - w[0].t_state_ns)
        .collect();
    gaps.sort_unstable();
    let median = gaps[gaps.len() / 2] as f64 * 1e-9;
    println!("odometry interval median {:.2} ms at {hz} Hz", median * 1e3);
    assert!(
        (median - 1.0 / hz).abs() < 1.5e-3,
        "median interval {median} s"
    );
    assert!(samples.windows(2).all(|w| w[1].seq > w[0].seq));
}

#[test]
fn rtdrive_drive_steps_the_simulated_robot_to_the_commanded_twist_and_stops_it_at_the_end() {
    let _one = daemons();
    // A host stall (a VM's, of 100 ms and more) slows the robot behind its reference, and the
    // law then drives faster than the command to close the gap: an attempt in which the daemons
    // themselves saw one (over 10 stale states or 2 trips of the plant's watchdog: a stall of
    // tens of ms) is said and repeated; the last is judged whatever happened.
    for attempt in 1..=3 {
        match drive_an_arc_and_stop(attempt == 3) {
            Ok(()) => break,
            Err(why) => eprintln!("rtdrive_drive: attempt {attempt} disturbed ({why}); repeating"),
        }
    }
    // A regulation law refuses it, before sending anything.
    let dir = temp_dir("drive-regulation");
    let sets = ipc_args();
    let inst = instance();
    let cfg = config("dynamic-adaptive.toml");
    let reg = dir.join("regulation");
    std::fs::create_dir_all(&reg).unwrap();
    let long = ["--set", "duration_s=600", "--clock", "realtime"];
    let mut controller = spawn_daemon("rtdrive-controller", &cfg, &inst, &long, &reg);
    let status = wait_status(&inst, "the regulating controller", |s| {
        s["controller"]["pid"].is_u64()
    });
    let out = rtdrive(&with_ipc(
        &["drive", "0.1", "0", "--for", "1", "--instance", &inst],
        &sets,
    ));
    signal(&controller.0, libc::SIGTERM);
    let _ = wait_exit(&mut controller.0);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("regulation law"), "{}", stderr(&out));
    assert_eq!(
        status["controller"]["velocity_commands"], "refused: a regulation law",
        "{status}"
    );
}

/// `rtdrive drive 0.3 0.2 --for 6` on the simulated robot of velocity-drive.toml: the twist
/// reached within 2 %, rest after the end, the odometry consistent. `Err` (unless `last`) when
/// the daemons saw the host stall them during the drive: then nothing is judged.
fn drive_an_arc_and_stop(last: bool) -> Result<(), String> {
    let dir = temp_dir("drive");
    let inst = instance();
    let cfg = config("velocity-drive.toml");
    // The odometry at a rate other than the default, to see the setting act.
    let plant_sets = ["--service-set", "plant.odometry_hz=25"];
    let (mut controller, mut plant) = start_pair_with(&cfg, &inst, &dir, 200, true, &plant_sets);

    // Every telemetry state with the time it was taken, and every odometry sample, until told
    // to stop.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let states = {
        let (ipc, stop) = (ipc(&inst), std::sync::Arc::clone(&stop));
        std::thread::spawn(move || {
            let node = open_node(&ipc, &format!("rtdrive-bench-{}-states", ipc.instance)).unwrap();
            let mut rx = rtdrive_ipc::StateSubscriber::builder(&node, &ipc)
                .buffer_size(rtdrive_ipc::qos::TELEMETRY_STATE.subscriber_max_buffer_size)
                .create()
                .unwrap();
            let mut odometry_rx = rtdrive_ipc::OdometrySubscriber::builder(&node, &ipc)
                .buffer_size(rtdrive_ipc::qos::ODOMETRY.subscriber_max_buffer_size)
                .create()
                .unwrap();
            let (mut got, mut odometry) = (Vec::new(), Vec::new());
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                while let Ok(Some(s)) = rx.try_receive() {
                    got.push((rtdrive_rt::monotonic_now_ns(), s.v, s.omega));
                }
                while let Ok(Some(o)) = odometry_rx.try_receive() {
                    odometry.push(o);
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            (got, odometry)
        })
    };
    let sets = ipc_args();
    let before = status_json(&inst).expect("a status before the drive");
    let started = rtdrive_rt::monotonic_now_ns();
    let out = rtdrive(&with_ipc(
        &["drive", "0.3", "0.2", "--for", "6", "--instance", &inst],
        &sets,
    ));
    let ended = rtdrive_rt::monotonic_now_ns();
    std::thread::sleep(Duration::from_millis(2500));
    let after = status_json(&inst).expect("a status after the drive");
    let text = operator(&["status"], &inst);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let (got, odometry) = states.join().unwrap();
    signal(&controller.0, libc::SIGTERM);
    let _ = wait_exit(&mut controller.0);
    signal(&plant.0, libc::SIGTERM);
    let _ = wait_exit(&mut plant.0);
    assert!(out.status.success(), "{}\n{}", stdout(&out), stderr(&out));
    if let (Some(stall), false) = (stall_between(&before, &after), last) {
        return Err(format!("{stall} during the drive"));
    }

    let window = |from: u64, to: u64| -> Vec<(f64, f64)> {
        got.iter()
            .filter(|(t, ..)| (from..to).contains(t))
            .map(|&(_, v, w)| (v, w))
            .collect()
    };
    // The drive's last second, before its zero twist (sent as it ends).
    let steady = window(ended - 1_300_000_000, ended - 300_000_000);
    assert!(
        steady.len() > 500,
        "{} states in the last second",
        steady.len()
    );
    let mean = |f: fn(&(f64, f64)) -> f64| steady.iter().map(f).sum::<f64>() / steady.len() as f64;
    let (v, w) = (mean(|s| s.0), mean(|s| s.1));
    let worst_v = steady.iter().map(|s| (s.0 - 0.3).abs()).fold(0.0, f64::max);
    let worst_w = steady.iter().map(|s| (s.1 - 0.2).abs()).fold(0.0, f64::max);
    // The first state at rest after the end: |v| < 5 mm/s, |ω| < 0.01 rad/s.
    let rest = got
        .iter()
        .find(|(t, v, w)| *t > ended && v.abs() < 5e-3 && w.abs() < 1e-2)
        .map(|(t, ..)| (t - ended) as f64 / 1e9);
    println!(
        "drive 0.3 0.2 for 6 s ({:.2} s with the command's start-up): over its last second v = \
         {v:.4} (worst {worst_v:.4} off), omega = {w:.4} (worst {worst_w:.4} off); at rest {rest:?} s \
         after it ended; then {} ({} velocity commands applied, {} timed out)",
        (ended - started) as f64 / 1e9,
        after["operating_state"],
        after["controller"]["velocity_applied"],
        after["controller"]["velocity_timeouts"]
    );
    assert!(
        (v - 0.3).abs() <= 0.02 * 0.3,
        "v {v} over the last second (worst {worst_v} off)"
    );
    assert!(
        (w - 0.2).abs() <= 0.02 * 0.2,
        "omega {w} over the last second (worst {worst_w} off)"
    );
    let rest = rest.expect("the robot came to rest after the drive");
    assert!(rest <= 0.8 + 1.0, "at rest {rest} s after the end");
    assert_eq!(after["operating_state"], "active", "{after}");
    assert!(
        after["controller"]["velocity_applied"].as_u64().unwrap() >= 100,
        "{after}"
    );
    assert!(
        stdout(&out).contains("commanded v = 0.3"),
        "{}",
        stdout(&out)
    );
    odometry_matches_the_pose_and_comes_at_its_rate(&after, &text, &odometry, 25.0);
    Ok(())
}

/// A stall of tens of ms the daemons saw between two `rtdrive status --json` (over 10 stale
/// states, or more than 2 trips of the plant's watchdog), said as such; `None` without one.
fn stall_between(before: &Value, now: &Value) -> Option<String> {
    let grew = |who: &str, what: &str| {
        now[who][what].as_u64().unwrap_or(0) - before[who][what].as_u64().unwrap_or(0)
    };
    let (stale, trips) = (grew("controller", "stale"), grew("plant", "watchdog_trips"));
    (stale > 10 || trips > 2).then(|| format!("{stale} stale states, {trips} watchdog trips"))
}

/// A tmux server of its own (`-L`), killed when dropped.
struct Tmux {
    socket: String,
}

impl Tmux {
    fn cmd(&self, args: &[&str]) -> Output {
        Command::new("tmux")
            .args(["-L", &self.socket])
            .args(args)
            .output()
            .expect("tmux runs")
    }

    /// What the pane shows now.
    fn screen(&self) -> String {
        stdout(&self.cmd(&["capture-pane", "-p", "-t", "teleop"]))
    }

    /// Types `keys` (tmux key names) one by one, as a person would.
    fn type_keys(&self, keys: &[&str]) {
        for k in keys {
            let out = self.cmd(&["send-keys", "-t", "teleop", k]);
            assert!(out.status.success(), "send-keys {k}: {}", stderr(&out));
            std::thread::sleep(Duration::from_millis(150));
        }
    }

    /// Waits up to 20 s for the pane to show `what`.
    fn wait_for(&self, what: &str) -> String {
        poll(Duration::from_millis(100), || {
            let s = self.screen();
            s.contains(what).then_some(s)
        })
        .unwrap_or_else(|| panic!("the pane never showed {what:?}:\n{}", self.screen()))
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.cmd(&["kill-server"]);
    }
}

/// A shell word of `s` (single-quoted).
fn shell_word(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

#[test]
fn rtdrive_teleop_under_tmux_drives_the_simulated_robot_forward_turns_it_and_stops_it_with_the_keys(
) {
    if Command::new("tmux").arg("-V").output().is_err() {
        println!("skipped: tmux is not installed (.ci/run installs it)");
        return;
    }
    let _one = daemons();
    // As the drive test: an attempt the daemons saw stalled by the host is said and repeated.
    for attempt in 1..=3 {
        match teleop_forward_turn_stop(attempt == 3) {
            Ok(()) => break,
            Err(why) => eprintln!("rtdrive_teleop: attempt {attempt} disturbed ({why}); repeating"),
        }
    }
}

/// The teleop under tmux: Up ×4, Left ×2, space, q. `Err` (unless `last`) when the daemons saw
/// the host stall them before a measurement.
fn teleop_forward_turn_stop(last: bool) -> Result<(), String> {
    let dir = temp_dir("teleop");
    let inst = instance();
    let cfg = config("velocity-drive.toml");
    let (mut controller, mut plant) = start_pair(&cfg, &inst, &dir, 200, true);

    // The teleop in a terminal of tmux's, as a person runs it; the pane stays after it ends.
    let sets = ipc_args();
    let mut argv = vec![
        bin_dir().join("rtdrive").display().to_string(),
        "teleop".into(),
        "--instance".into(),
        inst.clone(),
    ];
    argv.extend(sets.iter().cloned());
    let line = argv
        .iter()
        .map(|a| shell_word(a))
        .collect::<Vec<_>>()
        .join(" ");
    let shell = format!("{line}; echo \"teleop exited $?\"; sleep 60");
    let tmux = Tmux {
        socket: format!("rtdrive-test-{}", inst),
    };
    let out = tmux.cmd(&[
        "new-session",
        "-d",
        "-s",
        "teleop",
        "-x",
        "200",
        "-y",
        "20",
        &shell,
    ]);
    assert!(out.status.success(), "tmux: {}", stderr(&out));
    tmux.wait_for("space stops, q quits");
    tmux.wait_for("| active");
    let before = status_json(&inst).expect("a status");
    let disturbed = || -> Result<(), String> {
        let now = status_json(&inst).expect("a status");
        match (stall_between(&before, &now), last) {
            (Some(stall), false) => Err(stall),
            _ => Ok(()),
        }
    };

    // The measured twist of the newest state, averaged over 200 ms of telemetry.
    let measured = |what: &str| -> (f64, f64) {
        let ipc = ipc(&inst);
        let node = open_node(&ipc, &format!("rtdrive-bench-{}-tele", ipc.instance)).unwrap();
        let mut rx = rtdrive_ipc::StateSubscriber::builder(&node, &ipc)
            .buffer_size(rtdrive_ipc::qos::TELEMETRY_STATE.subscriber_max_buffer_size)
            .create()
            .unwrap();
        let (mut n, mut v, mut w) = (0, 0.0, 0.0);
        let until = std::time::Instant::now() + Duration::from_millis(200);
        while std::time::Instant::now() < until {
            while let Ok(Some(s)) = rx.try_receive() {
                (n, v, w) = (n + 1, v + s.v, w + s.omega);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        assert!(n > 50, "{what}: {n} states in 200 ms");
        let m = (v / n as f64, w / n as f64);
        println!("teleop {what}: measured v = {:.4}, omega = {:.4}", m.0, m.1);
        m
    };

    // Forward: four presses of Up, 0.05 m/s each. The shaper reaches 0.2 m/s in well under a
    // second ([motion] accel_max 0.5, jerk_max 2.5); 3 s leaves the law its settling.
    tmux.type_keys(&["Up", "Up", "Up", "Up"]);
    tmux.wait_for("commanded v = +0.200, omega = +0.000");
    std::thread::sleep(Duration::from_secs(3));
    let (v, w) = measured("forward");
    disturbed()?;
    // Forward at the keys' speed, within 10 % (after a stall of the host the robot catches
    // up with its reference).
    assert!(
        (v - 0.2).abs() <= 0.1 * 0.2 && w.abs() < 0.02,
        "forward: {v}, {w}"
    );
    // The pane shows the measured speed too.
    let screen = poll(Duration::from_millis(100), || {
        let s = tmux.screen();
        (s.contains("measured v = +0.1") || s.contains("measured v = +0.2")).then_some(s)
    })
    .unwrap_or_else(|| panic!("no measured speed in the pane:\n{}", tmux.screen()));
    assert!(screen.contains("| active"), "{screen}");

    // A left turn: two presses of Left, 0.1 rad/s each, at the same speed.
    tmux.type_keys(&["Left", "Left"]);
    tmux.wait_for("commanded v = +0.200, omega = +0.200");
    std::thread::sleep(Duration::from_secs(3));
    let (v, w) = measured("turning");
    disturbed()?;
    assert!((v - 0.2).abs() <= 0.1 * 0.2, "turning: v {v}");
    assert!((w - 0.2).abs() <= 0.1 * 0.2, "turning: omega {w}");

    // Space stops: the robot comes to rest along the shaper and stays active.
    tmux.type_keys(&["Space"]);
    tmux.wait_for("commanded v = +0.000, omega = +0.000");
    std::thread::sleep(Duration::from_millis(2500));
    let (v, w) = measured("stopped");
    assert!(v.abs() < 5e-3 && w.abs() < 1e-2, "after space: {v}, {w}");
    let s = status_json(&inst).expect("a status");
    assert_eq!(s["operating_state"], "active", "{s}");
    let applied = s["controller"]["velocity_applied"].as_u64().unwrap();
    assert!(applied > 100, "{s}");

    // q quits, and the teleop ends with 0.
    tmux.type_keys(&["q"]);
    let screen = tmux.wait_for("teleop exited");
    println!("the pane at the end:\n{screen}");
    assert!(screen.contains("teleop exited 0"), "{screen}");
    assert!(screen.contains("teleop ended"), "{screen}");
    drop(tmux);
    signal(&controller.0, libc::SIGTERM);
    let _ = wait_exit(&mut controller.0);
    signal(&plant.0, libc::SIGTERM);
    let _ = wait_exit(&mut plant.0);
    Ok(())
}
