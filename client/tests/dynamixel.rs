//! `rtdrive run` with `[plant] backend = "dynamixel"` against the wire-level emulator on a pty
//! (started here, in-process): the real controller and plant daemons, the real bridge, real
//! bytes at the configured baud. The truth is the emulator's own robot.

mod common;

use common::{assert_bit_exact, config, daemons, replay, rtdrive, stderr, stdout};
use rtdrive_control::{PlantState, RobotParams};
use rtdrive_dynamixel::emulator::{Emulator, EmulatorConfig};
use rtdrive_dynamixel::table;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rtdrive-dxl-test-{}/{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The scenario's true robot and start, from the file.
fn scenario() -> (PathBuf, rtdrive_config::LoadedScenario) {
    let path = config("dynamixel-tracking.toml");
    let loaded = rtdrive_config::load(&path).unwrap();
    (path, loaded)
}

/// Watches the emulator and keeps the true pose at the moment the bridge disabled torque (the
/// end of the run; afterwards the robot coasts).
struct EndWatch {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Option<PlantState>>>,
}

fn watch_end(emu: Arc<Emulator>) -> EndWatch {
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    let thread = std::thread::spawn(move || {
        let mut was_on = false;
        let mut last = None;
        while !s2.load(Ordering::Relaxed) {
            let on = emu.register(0, table::TORQUE_ENABLE) == 1;
            let st = emu.state();
            if was_on && !on {
                return Some(last.unwrap_or(st));
            }
            was_on |= on;
            last = Some(st);
            std::thread::sleep(std::time::Duration::from_micros(500));
        }
        None
    });
    EndWatch {
        stop,
        thread: Some(thread),
    }
}

impl EndWatch {
    fn pose(mut self) -> Option<PlantState> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().and_then(|t| t.join().ok()).flatten()
    }
}

struct Outcome {
    run: Value,
    /// Published (odometry) final position against the emulator's true one, m.
    odometry_error: f64,
    true_error: f64,
    emu_limited: u64,
}

fn run_on_emulator(
    name: &str,
    baud: u32,
    robot: RobotParams,
    extra: &[String],
    record: Option<&Path>,
) -> Outcome {
    let (cfg, loaded) = scenario();
    let setup = &loaded.setup;
    let mut ec = EmulatorConfig::new(robot);
    ec.baud = baud;
    ec.initial = PlantState {
        v: 0.0,
        omega: 0.0,
        ..setup.initial_state
    };
    let emu = Arc::new(Emulator::spawn(ec).expect("emulator"));
    let dir = temp_dir(name);
    let inst = format!("dxl{}-{name}", std::process::id());
    let root = format!("ipc.root_path=/tmp/rtdrive-dxl{}/", std::process::id());
    let service = config("robot-dynamixel.toml");
    let s0 = setup.initial_state;
    let mut sets = vec![
        root,
        format!("plant.dynamixel.port=\"{}\"", emu.path()),
        format!("plant.dynamixel.baud={baud}"),
        format!(
            "plant.dynamixel.start_pose=[{}, {}, {}]",
            s0.x, s0.y, s0.theta
        ),
        // Generous: the 2-vCPU VM is noisy, and a late reply must not end the run.
        "plant.dynamixel.reply_timeout_us=20000".into(),
        "plant.dynamixel.max_missed_periods=200".into(),
    ];
    sets.extend(extra.iter().cloned());
    let mut args: Vec<String> = vec![
        "run".into(),
        cfg.display().to_string(),
        "--service".into(),
        service.display().to_string(),
        "--instance".into(),
        inst,
        "--json".into(),
        "--out".into(),
        dir.display().to_string(),
    ];
    for s in &sets {
        args.extend(["--service-set".into(), s.clone()]);
    }
    if let Some(file) = record {
        args.extend(["--record".into(), file.display().to_string()]);
    }
    let watch = watch_end(emu.clone());
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = rtdrive(&argv);
    let end_pose = watch.pose();
    assert!(
        out.status.success(),
        "{name}: {}\n{}",
        stderr(&out),
        stdout(&out)
    );
    let run: Value = serde_json::from_str(stdout(&out).lines().last().unwrap()).unwrap();
    // Zero torque at the end, in the emulator's control table.
    for s in 0..2 {
        assert_eq!(
            emu.register(s, table::TORQUE_ENABLE),
            0,
            "{name}: servo {s}"
        );
        assert_eq!(emu.register(s, table::GOAL_CURRENT), 0, "{name}: servo {s}");
    }
    let truth = end_pose.expect("the bridge disabled torque at the end");
    let t_end = setup.steps as f64 / setup.rate_hz;
    let r = match setup.controller.law() {
        rtdrive_control::controller::Law::Tracking { reference, .. } => reference.at(t_end),
        _ => panic!("a tracking scenario"),
    };
    println!(
        "{name}: truth at end {truth:?}, reference {r:?}, run final {}",
        run["final"]
    );
    let f = &run["final"];
    let (fx, fy) = (f["x"].as_f64().unwrap(), f["y"].as_f64().unwrap());
    Outcome {
        odometry_error: (fx - truth.x).hypot(fy - truth.y),
        run,
        true_error: (r.x - truth.x).hypot(r.y - truth.y),
        emu_limited: emu.stats().current_limited,
    }
}

/// The wire time of one period's transaction at `baud` (10 bits a byte, Return Delay Time 0 as
/// the bridge sets it): the Sync Write of both Goal Currents, the Fast Sync Read request, and
/// its combined status of both servos' present block.
fn transaction_wire_ns(baud: u32) -> u64 {
    use rtdrive_dynamixel::protocol;
    let mut buf = [0u8; 128];
    let ids = [1u8, 2];
    let goals =
        protocol::sync_write(&mut buf, table::GOAL_CURRENT.addr, &ids, &[[0u8; 2]; 2]).unwrap();
    let f = table::PRESENT_BLOCK;
    let read = protocol::fast_sync_read(&mut buf, f.addr, f.len, &ids).unwrap();
    let data = [0u8; 10];
    let status =
        protocol::fast_sync_status(&mut buf, &[(1, 0, &data[..]), (2, 0, &data[..])]).unwrap();
    rtdrive_dynamixel::serial::wire_time_ns(goals + read + status, baud)
}

fn sim_error() -> f64 {
    let out = rtdrive(&[
        "sim",
        config("dynamixel-tracking.toml").to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: Value = serde_json::from_str(&stdout(&out)).unwrap();
    v["final_error"].as_f64().unwrap()
}

#[test]
fn run_with_the_dynamixel_backend_drives_the_emulator_and_ends_at_zero_torque() {
    let _one = daemons();
    let (_, loaded) = scenario();
    let file = temp_dir("bridge4m-rec").join("run.mcap");
    let o = run_on_emulator("bridge4m", 4_000_000, loaded.setup.robot, &[], Some(&file));
    let plant = &o.run["deadlines"]["plant"]["counters"];
    println!(
        "odometry vs truth at the end: {:.3e} m; plant counters {plant}",
        o.odometry_error
    );
    assert_eq!(o.run["steps"], loaded.setup.steps);
    // The robot moved (the reference runs 3 m in 30 s) and the bridge's odometry followed it.
    let f = &o.run["final"];
    let moved = (f["x"].as_f64().unwrap() - loaded.setup.initial_state.x)
        .hypot(f["y"].as_f64().unwrap() - loaded.setup.initial_state.y);
    assert!(moved > 0.5, "moved {moved} m: {}", o.run);
    assert!(
        o.odometry_error < 1e-3,
        "odometry {} m off",
        o.odometry_error
    );
    // Every period's bus transaction is in the plant's `bus_rtt` histogram, and none is shorter
    // than its bytes take on the wire.
    let rtt = &o.run["deadlines"]["plant"]["histograms"]["bus_rtt"];
    let count = rtt["count"].as_u64().expect("a bus_rtt histogram");
    // One transaction per tick (not per period: after a stall the skipped periods are counted,
    // not measured), each complete unless its reply timed out.
    let ticks = plant["ticks"].as_u64().unwrap();
    assert!(
        count <= ticks + 1 && count * 10 >= ticks * 9,
        "{count} round trips in {ticks} ticks"
    );
    let wire = transaction_wire_ns(4_000_000);
    let (min, p50) = (rtt["min"].as_u64().unwrap(), rtt["p50"].as_u64().unwrap());
    println!("bus_rtt at 4 Mbps: {rtt}; wire time of the transaction {wire} ns");
    assert!(
        min >= wire,
        "a round trip of {min} ns beats the wire's {wire} ns"
    );
    assert!(
        p50 < 1_000_000,
        "bus_rtt p50 {p50} ns is not inside the period"
    );
    // The recorded bridge run replays bit for bit: the controller's decisions depend only on the
    // states it received, whatever the bus did.
    let v = replay(&file, &[]);
    assert_bit_exact(&v, loaded.setup.steps / 2);
}

#[test]
#[ignore = "quiet VM: 2.7e-3 m and 2.6e-3 m against 2.2e-3 m in `rtdrive sim` (bound 4.4e-3); \
            beside a concurrent cargo build the emulated 100 ms Bus Watchdog tripped (the \
            emulator runs in the test process at normal priority) and ended the run; run with \
            --include-ignored"]
fn tracking_on_the_emulator_at_4_and_4_5_mbps_matches_the_simulator() {
    let _one = daemons();
    let (_, loaded) = scenario();
    let sim = sim_error();
    for baud in [4_000_000u32, 4_500_000] {
        let o = run_on_emulator(&format!("track{baud}"), baud, loaded.setup.robot, &[], None);
        let c = &o.run["deadlines"]["controller"]["counters"];
        println!(
            "{baud} baud: true final tracking error {:.3e} m (sim {sim:.3e} m), saturated {}, \
             emulator Current-Limit clamps {}",
            o.true_error, c["saturated"], o.emu_limited
        );
        assert_eq!(c["saturated"], 0, "{baud}: {}", o.run);
        assert_eq!(o.emu_limited, 0, "{baud}");
        assert!(
            o.true_error <= 2.0 * sim,
            "{baud}: true error {} > 2 × sim {sim}",
            o.true_error
        );
    }
}
