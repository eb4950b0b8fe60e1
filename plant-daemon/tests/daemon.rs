//! The real `rtdrive-plant` binary against a minimal controller played by the test.
//!
//! Every test has its own instance and iceoryx2 root path (see `common`), runs for half a
//! second of simulated time or less, and checks counts and outcomes, never timings.

mod common;

use std::time::{Duration, Instant};

use common::{code, counter, wait_with_limit, Env, MiniController};
use rtdrive_control::Measurement;
use rtdrive_ipc::{CommandKind, PlantStatus, StateSample, StatusSubscriber};
use rtdrive_loop::command::command_kind_of;

const LIMIT: Duration = Duration::from_secs(60);

fn setup(overrides: &[&str]) -> rtdrive_control::Setup {
    rtdrive_config::load_with_overrides(common::scenario(), overrides)
        .unwrap()
        .setup
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Serves states until END_OF_RUN or the plant exits; returns the final state.
fn serve_until_end(
    ctl: &mut MiniController,
    child: &mut std::process::Child,
    mut answer: impl FnMut(&StateSample) -> Option<(u32, [f64; 2])>,
) -> StateSample {
    let start = Instant::now();
    loop {
        if let Some(end) = ctl.serve(Duration::from_millis(20), &mut answer) {
            return end;
        }
        if let Some(status) = child.try_wait().unwrap() {
            // Exited: take what is left in the queue.
            if let Some(end) = ctl.serve(Duration::from_millis(1), &mut answer) {
                return end;
            }
            panic!("plant exited ({status}) without an END_OF_RUN state");
        }
        assert!(start.elapsed() < LIMIT, "no END_OF_RUN within {LIMIT:?}");
    }
}

#[test]
fn lockstep_with_zero_commands_ends_after_exactly_steps_periods() {
    let env = Env::new("lockz");
    let s = setup(&["duration_s=0.5"]);
    let kind = command_kind_of(&s.controller.safe_input()) as u32;
    let node = env.node();
    let mut ctl = MiniController::open(&node, &env.ipc);
    let mut child = env
        .plant(&["--clock", "lockstep", "--set", "duration_s=0.5"])
        .spawn()
        .unwrap();
    let end = serve_until_end(&mut ctl, &mut child, |_| Some((kind, [0.0, 0.0])));
    let out = wait_with_limit(child, LIMIT);
    assert_eq!(code(out.status, &out.stderr), 0, "{}", stderr(&out));

    // Every state 0..=steps arrived once, in order; the last one ends the run.
    let seqs: Vec<u64> = ctl.states.iter().map(|s| s.seq).collect();
    assert_eq!(seqs, (0..=s.steps).collect::<Vec<_>>());
    assert_eq!(end.seq, s.steps);
    assert!(end.has(StateSample::END_OF_RUN | StateSample::SIMULATED | StateSample::VALID_POSE));
    assert!((end.sim_time_s - 0.5).abs() < 1e-12);
    assert!(ctl
        .states
        .iter()
        .all(|st| st.x == 10.0 && st.y == 0.0 && st.v == 0.0 && st.omega == 0.0));

    let r = env.report();
    assert_eq!(r["role"], "plant");
    assert_eq!(r["clock"], "lockstep");
    assert_eq!(r["end"], "completed");
    assert_eq!(r["period_ns"], 1_000_000);
    assert_eq!(r["instance"].as_str(), Some(env.ipc.instance.as_str()));
    assert_eq!(counter(&r, "ticks"), s.steps + 1);
    assert_eq!(counter(&r, "periods"), s.steps);
    assert_eq!(counter(&r, "commands"), s.steps);
    assert_eq!(counter(&r, "commands_received"), s.steps);
    for zero in [
        "missing_commands",
        "late_commands",
        "invalid_commands",
        "watchdog_trips",
        "watchdog_periods_zeroed",
        "superseded_commands",
    ] {
        assert_eq!(counter(&r, zero), 0, "{zero}");
    }
    assert_eq!(r["histograms"]["e2e"]["count"], s.steps);
    assert_eq!(r["histograms"]["wake_lateness"]["count"], 0);
    assert_eq!(r["final"]["x"], 10.0);
    assert_eq!(r["final"]["t"], 0.5);
    assert!(r["diverged_at"].is_null());
    for f in [
        "plant-e2e.hgrm",
        "plant-e2e.hist",
        "plant-wake_lateness.hgrm",
        "plant-wake_lateness.hist",
    ] {
        assert!(env.out.join(f).is_file(), "{f} missing");
    }
}

#[test]
fn lockstep_reproduces_the_offline_simulator_exactly() {
    let env = Env::new("lockx");
    let s = setup(&["duration_s=0.3"]);
    let node = env.node();
    let mut ctl = MiniController::open(&node, &env.ipc);
    let mut controller = s.controller.clone();
    let mut child = env
        .plant(&["--clock", "lockstep", "--set", "duration_s=0.3"])
        .spawn()
        .unwrap();
    let limits = s.limits;
    let end = serve_until_end(&mut ctl, &mut child, |st| {
        let step = controller.step(&Measurement {
            t: st.sim_time_s,
            x: st.x,
            y: st.y,
            theta: st.theta,
            v: st.v,
            omega: st.omega,
        });
        let (applied, _) = limits.enforce(step.input);
        Some((command_kind_of(&applied) as u32, applied.components()))
    });
    let out = wait_with_limit(child, LIMIT);
    assert_eq!(code(out.status, &out.stderr), 0, "{}", stderr(&out));

    let offline = rtdrive_control::sim::run(&s, |_| {});
    let f = offline.final_state;
    assert_eq!(end.seq, offline.steps);
    assert_eq!(
        (end.x, end.y, end.theta, end.v, end.omega),
        (f.x, f.y, f.theta, f.v, f.omega),
        "lockstep must reproduce rtdrive sim bit for bit"
    );
    let r = env.report();
    assert_eq!(r["final"]["x"].as_f64(), Some(f.x));
    assert_eq!(r["final"]["omega"].as_f64(), Some(f.omega));
    assert!(f.x != 10.0, "the controller moved the robot");
}

#[test]
fn realtime_without_controller_trips_the_watchdog_and_applies_zero() {
    let env = Env::new("rtwd");
    let s = setup(&["duration_s=0.5"]);
    let node = env.node();
    let mut ctl = MiniController::open(&node, &env.ipc);
    let mut child = env.plant(&["--set", "duration_s=0.5"]).spawn().unwrap();
    let end = serve_until_end(&mut ctl, &mut child, |_| None);
    let out = wait_with_limit(child, LIMIT);
    let err = stderr(&out);
    assert_eq!(code(out.status, &out.stderr), 0, "{err}");
    assert_eq!(end.seq, s.steps);
    assert!(err.contains("watchdog tripped"), "{err}");
    assert_eq!(
        err.matches("watchdog tripped").count(),
        1,
        "logged once per trip"
    );

    let r = env.report();
    assert_eq!(r["clock"], "realtime");
    assert_eq!(r["end"], "completed");
    let trips = counter(&r, "watchdog_trips");
    assert!(trips >= 1);
    assert_eq!(trips, 1, "no command ever arrived: one trip");
    assert_eq!(counter(&r, "commands"), 0);
    assert_eq!(counter(&r, "periods"), s.steps);
    assert_eq!(counter(&r, "missing_commands"), s.steps);
    let wd = 3; // default watchdog_periods
    assert_eq!(counter(&r, "watchdog_periods_zeroed"), s.steps - (wd - 1));
    // The robot at rest stayed exactly at rest: only zero was ever applied.
    let i = s.initial_state;
    for (k, v) in [
        ("x", i.x),
        ("y", i.y),
        ("theta", i.theta),
        ("v", 0.0),
        ("omega", 0.0),
    ] {
        assert_eq!(r["final"][k].as_f64(), Some(v), "final.{k}");
    }
    assert_eq!(
        r["histograms"]["wake_lateness"]["count"].as_u64(),
        Some(counter(&r, "ticks")),
        "one wake per tick"
    );
    assert_eq!(r["rt"]["steps"][5]["name"], "sched_fifo");
}

#[test]
fn realtime_with_a_controller_applies_its_commands() {
    let env = Env::new("rtctl");
    let s = setup(&["duration_s=0.5"]);
    let kind = CommandKind::ForceMoment as u32;
    let node = env.node();
    let mut ctl = MiniController::open(&node, &env.ipc);
    let mut child = env.plant(&["--set", "duration_s=0.5"]).spawn().unwrap();
    // A gentle constant push: the robot must move forward (+x at theta = 0).
    serve_until_end(&mut ctl, &mut child, |_| Some((kind, [1.0, 0.0])));
    let out = wait_with_limit(child, LIMIT);
    assert_eq!(code(out.status, &out.stderr), 0, "{}", stderr(&out));
    let r = env.report();
    let (commands, missing, periods) = (
        counter(&r, "commands"),
        counter(&r, "missing_commands"),
        counter(&r, "periods"),
    );
    println!(
        "commands {commands}, missing {missing}, late {}, e2e {}",
        counter(&r, "late_commands"),
        r["histograms"]["e2e"]
    );
    assert_eq!(periods, s.steps);
    assert_eq!(commands + missing, periods);
    assert!(commands > 0, "no command was applied: {r}");
    assert!(r["histograms"]["e2e"]["count"].as_u64().unwrap() > 0);
    assert!(r["final"]["x"].as_f64().unwrap() > s.initial_state.x);
    // Commands still in flight when the run ended are received but never classified.
    assert!(
        counter(&r, "commands_received")
            >= counter(&r, "commands")
                + counter(&r, "late_commands")
                + counter(&r, "superseded_commands")
                + counter(&r, "invalid_commands")
    );
    assert_eq!(counter(&r, "invalid_commands"), 0);
}

#[test]
fn sigterm_mid_run_publishes_end_of_run_writes_the_report_and_exits_0() {
    let env = Env::new("term");
    let node = env.node();
    let mut ctl = MiniController::open(&node, &env.ipc);
    let mut status_rx = StatusSubscriber::<PlantStatus>::create(&node, &env.ipc).unwrap();
    let mut child = env.plant(&["--set", "duration_s=30"]).spawn().unwrap();
    // Wait for the loop to run (states arriving) and a status report, then stop it.
    let start = Instant::now();
    let mut status = None;
    while ctl.states.len() < 50 || status.is_none() {
        assert!(ctl.serve(Duration::from_millis(20), |_| None).is_none());
        if let Some(s) = status_rx.take_latest().unwrap() {
            status = Some(s);
        }
        assert!(
            start.elapsed() < LIMIT,
            "no states or status from the plant"
        );
        assert!(child.try_wait().unwrap().is_none(), "plant exited early");
    }
    let status = status.unwrap();
    assert_eq!(status.pid, child.id());
    assert!(status.watchdog_trips >= 1, "{status:?}");
    assert_eq!(status.commands, 0);
    // SAFETY: plain kill(2) of our own child.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let end = serve_until_end(&mut ctl, &mut child, |_| None);
    let out = wait_with_limit(child, LIMIT);
    assert_eq!(code(out.status, &out.stderr), 0, "{}", stderr(&out));

    let r = env.report();
    assert_eq!(r["end"], "signal");
    let (ticks, periods) = (counter(&r, "ticks"), counter(&r, "periods"));
    assert!(periods < 30_000);
    // The next tick after the signal was the last: ticks 0..=periods (less any the grid skipped
    // while the loop was stalled), the final state on the grid.
    assert_eq!(ticks + counter(&r, "skipped_ticks"), periods + 1);
    assert_eq!(end.seq, periods);
    assert!(end.has(StateSample::END_OF_RUN | StateSample::VALID_POSE));
    assert!((end.sim_time_s - periods as f64 * 1e-3).abs() < 1e-12);
    assert_eq!(r["final"]["t"].as_f64(), Some(end.sim_time_s));
    assert!(ctl.states.windows(2).all(|w| w[0].seq < w[1].seq));
    assert!(env.out.join("plant-wake_lateness.hgrm").is_file());
}

#[test]
fn sigterm_while_lockstep_waits_ends_at_once() {
    let env = Env::new("termls");
    let node = env.node();
    let mut ctl = MiniController::open(&node, &env.ipc);
    // No answers: the plant waits up to 10 s for the command answering state 0.
    let mut child = env
        .plant(&[
            "--clock",
            "lockstep",
            "--service-set",
            "plant.lockstep_timeout_ms=10000",
        ])
        .spawn()
        .unwrap();
    let start = Instant::now();
    while ctl.states.is_empty() {
        assert!(ctl.serve(Duration::from_millis(20), |_| None).is_none());
        assert!(start.elapsed() < LIMIT);
    }
    // SAFETY: plain kill(2) of our own child.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let end = serve_until_end(&mut ctl, &mut child, |_| None);
    let out = wait_with_limit(child, Duration::from_secs(5));
    assert_eq!(code(out.status, &out.stderr), 0, "{}", stderr(&out));
    assert_eq!(end.seq, 1);
    let r = env.report();
    assert_eq!(r["end"], "signal");
    assert_eq!(
        (
            counter(&r, "ticks"),
            counter(&r, "periods"),
            counter(&r, "missing_commands")
        ),
        (2, 1, 1)
    );
    assert_eq!(
        counter(&r, "watchdog_trips"),
        0,
        "a signal is not a watchdog timeout"
    );
}

#[test]
fn bad_configuration_exits_2_naming_the_file_and_key() {
    let env = Env::new("badcfg");
    let scenario = common::scenario();
    let file = scenario.display().to_string();
    let cases: &[(&[&str], &[&str])] = &[
        (&["--set", "robot.mass=-1"], &[&file, "robot.mass"]),
        (&["--set", "gains.nope=1"], &[&file, "gains.nope"]),
        (
            &["--service-set", "plant.watchdog_periods=0"],
            &["<built-in service defaults>", "plant.watchdog_periods"],
        ),
        (
            &["--service-set", "plant.clock=sometimes"],
            &["<built-in service defaults>", "plant.clock"],
        ),
    ];
    for (args, needles) in cases {
        let out = env.plant(args).output().unwrap();
        let err = stderr(&out);
        assert_eq!(code(out.status, &out.stderr), 2, "{args:?}: {err}");
        assert!(err.starts_with("error: "), "{args:?}: {err}");
        for n in *needles {
            assert!(err.contains(n), "{args:?}: `{n}` not in {err}");
        }
        assert!(!env.out.join("plant.json").exists());
    }
    // A missing scenario file and a bad instance name.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rtdrive-plant"))
        .args(["--scenario", "/nonexistent/scenario.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("/nonexistent/scenario.toml"));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rtdrive-plant"))
        .arg("--scenario")
        .arg(&scenario)
        .args(["--instance", "no spaces"])
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--instance") && err.contains("ipc.instance"),
        "{err}"
    );
}

/// The servos' Bus Watchdog is the one stop that does not depend on this computer: a service
/// file that turns it off is refused with exit 2 naming the key, before any port is opened.
#[test]
fn a_bridge_without_its_bus_watchdog_exits_2_naming_the_key_and_one_allowed_is_warned_of_at_start()
{
    let env = Env::new("nowd");
    let service = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/robot-dynamixel.toml"
    );
    let out = env
        .plant(&[
            "--service",
            service,
            "--service-set",
            "plant.dynamixel.bus_watchdog_ms=0",
        ])
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_eq!(code(out.status, &out.stderr), 2, "{err}");
    assert!(
        err.contains("plant.dynamixel.bus_watchdog_ms") && err.contains("allow_no_bus_watchdog"),
        "{err}"
    );
    assert!(!env.out.join("plant.json").exists());
    // Allowed, it is said at every start, before the bus is opened (here a port that does not
    // exist: the start goes no further).
    let out = env
        .plant(&[
            "--service",
            service,
            "--service-set",
            "plant.dynamixel.bus_watchdog_ms=0",
            "--service-set",
            "plant.dynamixel.allow_no_bus_watchdog=true",
            "--service-set",
            "plant.dynamixel.port=\"/dev/rtdrive-no-such-port\"",
            // A hardware backend needs the scenario's geofence.
            "--set",
            "workspace.position_max=100",
            "--set",
            "workspace.speed_max=10",
            "--set",
            "workspace.yaw_rate_max=10",
        ])
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_ne!(out.status.code(), Some(0), "{err}");
    assert!(
        err.contains("warning: plant.dynamixel.bus_watchdog_ms = 0 (allow_no_bus_watchdog = true)")
            && err.contains("the wheels keep their last goal"),
        "{err}"
    );
}

#[test]
fn a_second_plant_on_a_running_instance_names_the_first_and_writes_nothing() {
    let env = Env::new("second");
    let node = env.node();
    let mut ctl = MiniController::open(&node, &env.ipc);
    let mut first = env.plant(&["--set", "duration_s=30"]).spawn().unwrap();
    let start = Instant::now();
    while ctl.states.len() < 20 {
        assert!(ctl.serve(Duration::from_millis(20), |_| None).is_none());
        assert!(start.elapsed() < LIMIT, "no states from the first plant");
    }
    let other_out = env.out.with_extension("second");
    let out = env.plant_to(&other_out, &[]).output().unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!("already has a running plant (pid {})", first.id())),
        "{err}"
    );
    assert!(
        !other_out.join("plant.json").exists() && !env.out.join("plant.json").exists(),
        "the loser wrote nothing, into neither directory"
    );
    assert!(
        first.try_wait().unwrap().is_none(),
        "the first plant runs on"
    );
    // SAFETY: plain kill(2) of our own child.
    assert_eq!(unsafe { libc::kill(first.id() as i32, libc::SIGTERM) }, 0);
    serve_until_end(&mut ctl, &mut first, |_| None);
    let _ = wait_with_limit(first, LIMIT);
    let _ = std::fs::remove_dir_all(&other_out);
}

#[test]
fn an_output_directory_that_cannot_be_written_exits_2_before_the_run() {
    let scenario = common::scenario();
    // A regular file where a directory should be (as root, permission bits cannot refuse).
    let file = std::env::temp_dir().join(format!("rtdrive-not-a-dir-{}", std::process::id()));
    std::fs::write(&file, b"x").unwrap();
    for (flag, target) in [
        ("--out", file.join("out")),
        ("--record", file.join("run.mcap")),
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_rtdrive-plant"))
            .arg("--scenario")
            .arg(&scenario)
            .arg(flag)
            .arg(&target)
            .output()
            .unwrap();
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{flag}: {err}");
        assert!(
            err.contains(flag) && err.contains("is not a directory"),
            "{flag}: {err}"
        );
        assert!(
            !err.contains("loop started"),
            "refused before the loop: {err}"
        );
    }
    let _ = std::fs::remove_file(&file);
}

#[test]
fn failed_rt_step_with_require_realtime_exits_3() {
    let env = Env::new("rtreq");
    // No machine has CPU 1000: the affinity step fails.
    let out = env
        .plant(&[
            "--service-set",
            "plant.rt.cpu=1000",
            "--service-set",
            "plant.require_realtime=true",
        ])
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_eq!(code(out.status, &out.stderr), 3, "{err}");
    assert!(
        err.contains("cpu_affinity") && err.contains("FAILED"),
        "{err}"
    );
    let r = env.report();
    assert_eq!(r["end"], "realtime_not_met");
    assert_eq!(r["rt"]["steps"][0]["outcome"]["status"], "failed");
    assert_eq!(counter(&r, "ticks"), 0);

    // Without the requirement the same setup runs degraded and says so.
    let out = env
        .plant(&[
            "--service-set",
            "plant.rt.cpu=1000",
            "--set",
            "duration_s=0.05",
        ])
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_eq!(code(out.status, &out.stderr), 0, "{err}");
    assert!(err.contains("without the full real-time setup"), "{err}");
}
