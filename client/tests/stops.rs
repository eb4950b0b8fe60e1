//! The operator's stop on a running instance: `rtdrive stop --hold` brings the simulated robot
//! of the paper's 6.4 run to rest under control, within the distance its `[motion]` limits
//! allow, and the plant holds it there (the real daemons on the wall clock).

mod common;

use common::{
    config, daemons, json_file, operator, signal, spawn_daemon, temp_dir, wait_exit, wait_status,
    Spawned,
};
use rtdrive_record::{read_file, Record, StateReceived, Topic};
use std::path::Path;
use std::time::Duration;

fn spawn(name: &str, cfg: &Path, inst: &str, dir: &Path, role: &str) -> Spawned {
    let out = dir.join(role);
    std::fs::create_dir_all(&out).unwrap();
    let rec = dir.join(format!("{role}.mcap"));
    spawn_daemon(
        name,
        cfg,
        inst,
        &[
            "--set",
            "duration_s=600",
            "--clock",
            "realtime",
            "--record",
            rec.to_str().unwrap(),
        ],
        &out,
    )
}

fn states(p: &Path) -> Vec<StateReceived> {
    let rec = read_file(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let mut v: Vec<StateReceived> = rec
        .of(Topic::State)
        .filter_map(|m| match &m.record {
            Record::State(s) => Some(s.clone()),
            _ => None,
        })
        .collect();
    v.sort_by_key(|s| s.seq);
    v
}

/// `rtdrive stop --hold` while the 6.4 robot drives at speed: the plant's controlled stop
/// brings it to rest (|v| < 0.01 m/s) within `v²/(2a) + v·a/(2j) + v·T` plus 10 % of its
/// `[motion]` limits, and holds it within 5 mm while the instance stays held.
#[test]
fn stop_hold_brings_the_simulated_robot_to_rest_within_its_bound_and_holds_it() {
    let _one = daemons();
    let dir = temp_dir("stop-hold");
    let inst = common::instance();
    let cfg = config("tracking-bounded-torque.toml");
    let setup = rtdrive_config::load(&cfg).unwrap().setup;
    let mut controller = spawn("rtdrive-controller", &cfg, &inst, &dir, "controller");
    wait_status(&inst, "the controller", |_| true);
    let mut plant = spawn("rtdrive-plant", &cfg, &inst, &dir, "plant");
    // Up to speed: the approach of 6.4 runs at its torque bound for its first seconds.
    wait_status(&inst, "the robot under way", |s| {
        s["plant"]["sim_time_s"].as_f64().is_some_and(|t| t >= 3.0)
    });
    let said = operator(&["stop", "--hold"], &inst);
    let held = wait_status(&inst, "the robot at rest", |s| {
        s["plant"]["standstill"] == true
    });
    assert!(
        held["operating_state"] == "held" || held["operating_state"] == "stopping",
        "{said}\n{held}"
    );
    // Held for a while: the plant keeps the wheels where they stopped.
    std::thread::sleep(Duration::from_secs(3));
    let still = common::status_json(&inst).expect("a status");
    signal(&controller.0, libc::SIGTERM);
    assert!(wait_exit(&mut controller.0).success());
    signal(&plant.0, libc::SIGTERM);
    assert!(wait_exit(&mut plant.0).success());
    assert_eq!(still["plant"]["standstill"], true, "{still}");

    let report = json_file(&dir.join("plant/plant.json"));
    let stop = &report["stop"];
    assert_eq!(stop["cause"], "held", "{stop}");
    assert_eq!(stop["at_rest"], true, "{stop}");
    let v0 = stop["v0"].as_f64().unwrap();
    let travelled = stop["travelled_m"].as_f64().unwrap();
    let dt = 1.0 / setup.rate_hz;
    let bound = 1.1 * (setup.motion.linear.stop_distance(v0) + v0.abs() * dt);
    println!(
        "stop --hold on 6.4 from {v0:.3} m/s: at rest after {travelled:.4} m (bound {bound:.4} m), \
         {} periods",
        stop["periods_to_rest"]
    );
    assert!(v0 >= 0.3, "the stop began at {v0} m/s: not at speed");
    assert!(
        travelled <= bound,
        "{travelled} m against {bound} m: {stop}"
    );

    // The states the controller received while held: at rest and not creeping.
    let rest_tick =
        stop["began_tick"].as_u64().unwrap() + stop["periods_to_rest"].as_u64().unwrap();
    let after: Vec<_> = states(&dir.join("controller.mcap"))
        .into_iter()
        .filter(|s| s.sim_time_s >= rest_tick as f64 * dt)
        .collect();
    assert!(
        after.len() as f64 >= 2.0 / dt,
        "{} states after rest",
        after.len()
    );
    let first = &after[0];
    let fastest = after.iter().map(|s| s.v.abs()).fold(0.0, f64::max);
    let drift = after
        .iter()
        .map(|s| (s.x - first.x).hypot(s.y - first.y))
        .fold(0.0, f64::max);
    println!(
        "held for {:.1} s: |v| at most {fastest:.2e} m/s, drift at most {drift:.2e} m",
        after.len() as f64 * dt
    );
    assert!(fastest < 0.01, "|v| reached {fastest} m/s while held");
    assert!(drift < 0.005, "drifted {drift} m while held");
}
