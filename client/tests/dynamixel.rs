//! `rtdrive run` with `[plant] backend = "dynamixel"` against the wire-level emulator on a pty
//! (started here, in-process): the real controller and plant daemons, the real bridge, real
//! bytes at the configured baud. The truth is the emulator's own robot.

mod common;

use common::{assert_bit_exact, bin_dir, config, daemons, replay, rtdrive, stderr, stdout};
use rtdrive_control::PlantState;
use rtdrive_dynamixel::emulator::{EmuStats, Emulator, EmulatorConfig, PoseFeed};
use rtdrive_dynamixel::table;
use rtdrive_testkit::host::retry_if_disturbed;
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

/// A scenario file of `config/`, loaded.
fn scenario(file: &str) -> (PathBuf, rtdrive_config::LoadedScenario) {
    let path = config(file);
    let loaded = rtdrive_config::load(&path).unwrap();
    (path, loaded)
}

const TRACKING: &str = "dynamixel-tracking.toml";
const REGULATION: &str = "dynamixel-regulation.toml";

/// Watches the emulator and keeps the true pose at the moment the bridge enabled torque (the
/// start of the run, just before its first reading) or disabled it (the end of the run;
/// afterwards the robot coasts).
struct TorqueWatch {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Option<PlantState>>>,
}

fn watch_torque(emu: Arc<Emulator>, until_on: bool) -> TorqueWatch {
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    let thread = std::thread::spawn(move || {
        let mut was = emu.register(0, table::TORQUE_ENABLE) == 1;
        let mut last = None;
        while !s2.load(Ordering::Relaxed) {
            let on = emu.register(0, table::TORQUE_ENABLE) == 1;
            let st = emu.state();
            if on != was && on == until_on {
                return Some(if until_on { st } else { last.unwrap_or(st) });
            }
            was = on;
            last = Some(st);
            std::thread::sleep(std::time::Duration::from_micros(500));
        }
        None
    });
    TorqueWatch {
        stop,
        thread: Some(thread),
    }
}

impl TorqueWatch {
    fn pose(mut self) -> Option<PlantState> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().and_then(|t| t.join().ok()).flatten()
    }
}

struct Outcome {
    run: Value,
    /// Published final position against the emulator's true one, m.
    odometry_error: f64,
    /// The emulator's true pose when the bridge disabled torque.
    truth: PlantState,
    /// Its true pose one second after the run ended (a robot left rolling is still moving).
    truth_after: PlantState,
    /// Its true pose when the bridge enabled torque (just before its first reading).
    truth_at_start: PlantState,
    /// The loop's dead time as the servos saw it (`Emulator::dead_times_ns`): p50, p90, p99, ns.
    dead_time_ns: [u64; 3],
    emu: EmuStats,
}

/// How a run on the emulator is set up (the emulator's robot is the scenario's `[robot]`).
struct EmulatorRun<'a> {
    name: &'a str,
    scenario: &'a str,
    baud: u32,
    /// `--set` values (the scenario).
    sets: &'a [String],
    record: Option<&'a Path>,
    /// The emulator publishes the true pose on the run's `pose` service, as motion capture would.
    pose_feed: bool,
    /// An emulator that lives on after the run (default: one of its own, at the scenario's
    /// `[initial]`), and the run's `--out` (default: a fresh one).
    emulator: Option<Arc<Emulator>>,
    out: Option<PathBuf>,
}

impl<'a> EmulatorRun<'a> {
    fn new(name: &'a str, scenario_file: &'a str, baud: u32) -> Self {
        EmulatorRun {
            name,
            scenario: scenario_file,
            baud,
            sets: &[],
            record: None,
            pose_feed: false,
            emulator: None,
            out: None,
        }
    }
}

/// The emulator of a scenario's `[robot]` at `baud`, the robot at rest at `[initial]`.
fn emulator_for(setup: &rtdrive_control::Setup, baud: u32) -> Arc<Emulator> {
    let mut ec = EmulatorConfig::new(setup.robot);
    ec.friction = setup.friction;
    ec.baud = baud;
    ec.initial = PlantState {
        v: 0.0,
        omega: 0.0,
        ..setup.initial_state
    };
    Arc::new(Emulator::spawn(ec).expect("emulator"))
}

fn run_on_emulator(spec: EmulatorRun<'_>) -> Outcome {
    let EmulatorRun {
        name, baud, record, ..
    } = spec;
    // The emulated robot is the scenario's with the run's `--set` values (friction among them).
    let cfg = config(spec.scenario);
    let loaded = rtdrive_config::load_with_overrides(&cfg, spec.sets).unwrap();
    let setup = &loaded.setup;
    let emu = spec
        .emulator
        .clone()
        .unwrap_or_else(|| emulator_for(setup, baud));
    let dir = spec.out.clone().unwrap_or_else(|| temp_dir(name));
    let inst = format!("dxl{}-{name}", std::process::id());
    let root_path = format!("/tmp/rtdrive-dxl{}/", std::process::id());
    let root = format!("ipc.root_path={root_path}");
    // A prefix of its own: iceoryx2's node-counter segment is one per prefix on the machine.
    let prefix = format!("x{:x}_", std::process::id());
    let feed = spec.pose_feed.then(|| {
        let mut ipc = rtdrive_ipc::IpcConfig::for_instance(inst.clone());
        ipc.root_path = root_path.clone();
        ipc.prefix = prefix.clone();
        emu.publish_pose(PoseFeed::new(ipc)).expect("pose feed")
    });
    let service = config("robot-dynamixel.toml");
    let s0 = setup.initial_state;
    let mut sets = vec![
        root,
        format!("ipc.prefix={prefix}"),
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
    if spec.pose_feed {
        // The emulator's feed is the one pose source (its node's name).
        sets.push("plant.dynamixel.pose_source=\"rtdrive-dxl-emu\"".into());
    }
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
    for s in spec.sets {
        args.extend(["--set".into(), s.clone()]);
    }
    if let Some(file) = record {
        args.extend(["--record".into(), file.display().to_string()]);
    }
    let readings_before = emu.dead_times_ns(0).len();
    let start_watch = watch_torque(emu.clone(), true);
    let watch = watch_torque(emu.clone(), false);
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = rtdrive(&argv);
    let end_pose = watch.pose();
    let start_pose = start_watch.pose();
    std::thread::sleep(std::time::Duration::from_secs(1));
    let truth_after = emu.state();
    if let Some(feed) = feed {
        let published = feed.stop().expect("the pose feed ran");
        println!("{name}: {published} poses published");
    }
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
    let emu_stats = emu.stats();
    let (readings, dead) = emu.dead_time_quantiles_ns(readings_before, [0.5, 0.9, 0.99]);
    let steps = run["steps"].as_u64().unwrap();
    assert!(
        readings as u64 >= steps / 2,
        "{name}: {readings} dead times of {steps} periods"
    );
    let dead_time_ns = dead.map(Option::unwrap);
    println!(
        "{name}: dead time (servo sample -> first goal write after it) over {readings} readings: p50 \
         {:.1} µs, p90 {:.1} µs, p99 {:.1} µs",
        dead_time_ns[0] as f64 / 1e3,
        dead_time_ns[1] as f64 / 1e3,
        dead_time_ns[2] as f64 / 1e3
    );
    println!(
        "{name}: truth at end {truth:?}, run final {}, emulator {emu_stats:?}",
        run["final"]
    );
    // Where the bridge's odometry put the robot when torque went off: after the end's
    // controlled stop (`settled`), or the last published state when no stop ran.
    let plant = common::json_file(&dir.join("plant.json"));
    let f = if plant["settled"].is_object() {
        &plant["settled"]
    } else {
        &run["final"]
    };
    let (fx, fy) = (f["x"].as_f64().unwrap(), f["y"].as_f64().unwrap());
    Outcome {
        odometry_error: (fx - truth.x).hypot(fy - truth.y),
        run,
        truth,
        truth_after,
        truth_at_start: start_pose.expect("the bridge enabled torque at the start"),
        emu: emu_stats,
        dead_time_ns,
    }
}

/// Distance of the true end pose from the tracking reference at the end of the run, m.
fn tracking_error(o: &Outcome) -> f64 {
    let (_, loaded) = scenario(TRACKING);
    let setup = &loaded.setup;
    let t_end = setup.steps as f64 / setup.rate_hz;
    let r = match setup.controller.law() {
        rtdrive_control::controller::Law::Tracking { reference, .. } => reference.at(t_end),
        _ => panic!("a tracking scenario"),
    };
    (r.x - o.truth.x).hypot(r.y - o.truth.y)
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

/// `rtdrive sim`'s final tracking error of the tracking scenario with `sets`.
fn sim_error(sets: &[String]) -> f64 {
    let file = config(TRACKING);
    let mut args = vec!["sim", file.to_str().unwrap(), "--json"];
    for s in sets {
        args.extend(["--set", s.as_str()]);
    }
    let out = rtdrive(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: Value = serde_json::from_str(&stdout(&out)).unwrap();
    v["final_error"].as_f64().unwrap()
}

#[test]
fn run_with_the_dynamixel_backend_drives_the_emulator_and_leaves_the_robot_at_rest_with_torque_off()
{
    let _one = daemons();
    retry_if_disturbed(
        "run_with_the_dynamixel_backend_drives_the_emulator_and_leaves_the_robot_at_rest_with_torque_off",
        || {
            let (_, loaded) = scenario(TRACKING);
            let file = temp_dir("bridge4m-rec").join("run.mcap");
            let o = run_on_emulator(EmulatorRun {
                record: Some(&file),
                ..EmulatorRun::new("bridge4m", TRACKING, 4_000_000)
            });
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
            // The run's end stopped the robot under control before torque went off: it stands,
            // and one second later it has not rolled.
            let (t, a) = (o.truth, o.truth_after);
            let rolled = (a.x - t.x).hypot(a.y - t.y);
            println!(
                "at torque off: v {:.2e} m/s, omega {:.2e} rad/s; rolled {rolled:.2e} m in the next 1 s \
                 (v then {:.2e} m/s)",
                t.v, t.omega, a.v
            );
            assert!(t.v.abs() < 0.01 && t.omega.abs() < 0.1, "moving at torque off: {t:?}");
            assert!(a.v.abs() < 0.01 && rolled < 0.005, "rolled {rolled} m after the end: {a:?}");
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
            // The recording alone draws the bus round trips, one per measured period as the plant's
            // own histogram counts them (the start's reading is the histogram's, not a period's).
            let plots = file.parent().unwrap().join("plots");
            let p = rtdrive(&[
                "plot",
                file.to_str().unwrap(),
                "--out",
                plots.to_str().unwrap(),
            ]);
            assert!(p.status.success(), "{}", stderr(&p));
            let drawn = stdout(&p)
                .lines()
                .find(|l| l.contains("plant-bus_rtt.png"))
                .and_then(|l| l.split_whitespace().rev().nth(1)?.parse::<u64>().ok())
                .unwrap_or_else(|| panic!("no plant-bus_rtt plot: {}", stdout(&p)));
            assert!(
                drawn <= count && drawn + 1 >= count,
                "{drawn} round trips drawn, {count} in the plant's histogram"
            );
            for f in [
                "plant-bus_rtt.png",
                "plant-wake_lateness.png",
                "controller-cycle_end.png",
            ] {
                assert!(plots.join(f).metadata().unwrap().len() > 1000, "{f}");
            }
        },
    );
}

#[test]
fn tracking_on_the_emulator_at_4_and_4_5_mbps_and_at_2_mbps_at_500_hz_matches_the_simulator() {
    let _one = daemons();
    // The busiest period's 126 bytes (the table check included) need 2.52 Mbps at 1 kHz and
    // 1.26 Mbps at 500 Hz (a slower bus is refused at start): 2 Mbps, the next standard baud,
    // runs the same scenario at 500 Hz. Each run is its own attempt on a disturbed host.
    for (baud, rate) in [(4_000_000u32, 1000), (4_500_000, 1000), (2_000_000, 500)] {
        let name = format!("track{baud}");
        retry_if_disturbed(&name, || {
            let sets = [format!("rate_hz={rate}")];
            let sim = sim_error(&sets);
            let o = run_on_emulator(EmulatorRun {
                sets: &sets,
                ..EmulatorRun::new(&name, TRACKING, baud)
            });
            let c = &o.run["deadlines"]["controller"]["counters"];
            let error = tracking_error(&o);
            let [d50, d90, d99] = o.dead_time_ns.map(|d| d as f64 / 1e3);
            println!(
                "{baud} baud, {rate} Hz: true final tracking error {error:.3e} m (sim {sim:.3e} \
                 m), saturated {}, emulator Current-Limit clamps {}, host stalls {}, dead time \
                 p50 {d50:.1} / p90 {d90:.1} / p99 {d99:.1} µs",
                c["saturated"], o.emu.current_limited, o.emu.host_stalls
            );
            assert_eq!(c["saturated"], 0, "{baud}: {}", o.run);
            assert_eq!(o.emu.current_limited, 0, "{baud}");
            assert!(
                error <= 2.0 * sim,
                "{baud}: true error {error} > 2 × sim {sim}"
            );
        });
    }
}

const VELOCITY: &str = "dynamixel-velocity.toml";

#[test]
fn a_velocity_step_on_the_emulator_is_tracked_within_5_percent_at_steady_state() {
    let _one = daemons();
    retry_if_disturbed("velocity-step", || {
        // The README's "hardware bridge" path: `rtdrive run` of the scenario with the service
        // file of the bridge, the emulator on a pty. The step is scripted (`[[commands]]`:
        // 0.08 m/s and 0.3 rad/s from 0 s, zero at 8 s), so it lands at the same plant time in
        // every run.
        let (_, loaded) = scenario(VELOCITY);
        let emu = emulator_for(&loaded.setup, 4_000_000);
        // The true twist every 5 ms from torque on, by the time since then.
        let stop = Arc::new(AtomicBool::new(false));
        let sampler = {
            let (emu, stop) = (emu.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut got = Vec::new();
                let mut on_at = None;
                while !stop.load(Ordering::Relaxed) {
                    let on = emu.register(0, table::TORQUE_ENABLE) == 1;
                    if on && on_at.is_none() {
                        on_at = Some(std::time::Instant::now());
                    }
                    if let Some(t0) = on_at {
                        let st = emu.state();
                        got.push((t0.elapsed().as_secs_f64(), st.v, st.omega));
                    }
                    std::thread::sleep(std::time::Duration::from_millis(5));
                }
                got
            })
        };
        let o = run_on_emulator(EmulatorRun {
            emulator: Some(emu.clone()),
            ..EmulatorRun::new("velocity-step", VELOCITY, 4_000_000)
        });
        stop.store(true, Ordering::Relaxed);
        let got = sampler.join().unwrap();
        // Steady state: from 4 s (the shaper reaches the step in under 1 s, the law settles in
        // about 2 s more) to 7.5 s, before the zero command.
        let steady: Vec<_> = got.iter().filter(|s| (4.0..7.5).contains(&s.0)).collect();
        assert!(
            steady.len() > 300,
            "{} samples at steady state",
            steady.len()
        );
        let n = steady.len() as f64;
        let (v, w) = (
            steady.iter().map(|s| s.1).sum::<f64>() / n,
            steady.iter().map(|s| s.2).sum::<f64>() / n,
        );
        let mut off_v: Vec<f64> = steady.iter().map(|s| (s.1 - 0.08).abs() / 0.08).collect();
        let mut off_w: Vec<f64> = steady.iter().map(|s| (s.2 - 0.3).abs() / 0.3).collect();
        off_v.sort_by(f64::total_cmp);
        off_w.sort_by(f64::total_cmp);
        let p95 = |v: &[f64]| v[(v.len() * 95) / 100];
        let c = &o.run["deadlines"]["controller"]["counters"];
        println!(
            "velocity step on the emulator: steady v = {v:.4} m/s, omega = {w:.4} rad/s (p95 \
             off {:.2} %, {:.2} %; worst {:.2} %, {:.2} %) over {} samples; saturated {}, \
             Current-Limit clamps {}; at torque off v = {:.2e}",
            100.0 * p95(&off_v),
            100.0 * p95(&off_w),
            100.0 * off_v.last().unwrap(),
            100.0 * off_w.last().unwrap(),
            steady.len(),
            c["saturated"],
            o.emu.current_limited,
            o.truth.v
        );
        assert!((v - 0.08).abs() <= 0.05 * 0.08, "steady v {v}");
        assert!((w - 0.3).abs() <= 0.05 * 0.3, "steady omega {w}");
        assert!(p95(&off_v) <= 0.05 && p95(&off_w) <= 0.05, "p95 off");
        assert_eq!(o.emu.current_limited, 0);
        // The zero command at 8 s brought the robot to rest before the end (11 s).
        assert!(
            o.truth.v.abs() < 0.01 && o.truth.omega.abs() < 0.05,
            "{:?}",
            o.truth
        );
    });
}

/// Distance of the true end pose from the regulation goal (the origin), m.
fn goal_distance(p: &PlantState) -> f64 {
    p.x.hypot(p.y)
}

#[test]
fn an_external_pose_lets_adaptation_reach_the_goal_that_odometry_with_a_wrong_radius_misses() {
    let _one = daemons();
    retry_if_disturbed(
        "an_external_pose_lets_adaptation_reach_the_goal_that_odometry_with_a_wrong_radius_misses",
        || {
            let (_, loaded) = scenario(REGULATION);
            let est = &loaded.scenario.estimate;
            let (r_true, r_nominal) = (loaded.setup.robot.wheel_radius, est.wheel_radius.unwrap());
            // The bridge's odometry uses the nominal radius: 10 % off the emulator's truth.
            assert!(((r_nominal - r_true) / r_true - 0.1).abs() < 1e-9);
            let rho0 = goal_distance(&loaded.setup.initial_state);
            // Without wheel friction: the paper's regulation law has no friction compensation,
            // and from 0.15 m its torques stay below the XM430-sized Coulomb friction of the
            // scenario's robot (measured: it stalls after 1.7 cm, pose or no pose). What is
            // tested here is the pose.
            let frictionless = [
                "robot.wheel_coulomb_friction=0.0".to_string(),
                "robot.wheel_viscous_friction=0.0".to_string(),
            ];
            let odometry = run_on_emulator(EmulatorRun {
                sets: &frictionless,
                ..EmulatorRun::new("reg-odometry", REGULATION, 4_000_000)
            });
            let fed = run_on_emulator(EmulatorRun {
                pose_feed: true,
                sets: &frictionless,
                ..EmulatorRun::new("reg-pose", REGULATION, 4_000_000)
            });
            let (miss, reach) = (goal_distance(&odometry.truth), goal_distance(&fed.truth));
            let external = |o: &Outcome| {
                o.run["deadlines"]["plant"]["counters"]["external_pose_states"].clone()
            };
            let saturated =
                |o: &Outcome| o.run["deadlines"]["controller"]["counters"]["saturated"].clone();
            println!(
        "start {rho0:.4} m from the goal; true final distance on odometry alone {miss:.3e} m \
         (published {:.3e} m, heading {:.4} rad), with the external pose {reach:.3e} m (heading \
         {:.4} rad); external-pose states {} / {}; saturated {} / {}",
        goal_distance(&PlantState {
            x: odometry.run["final"]["x"].as_f64().unwrap(),
            y: odometry.run["final"]["y"].as_f64().unwrap(),
            ..odometry.truth
        }),
        odometry.truth.theta,
        fed.truth.theta,
        external(&odometry),
        external(&fed),
        saturated(&odometry),
        saturated(&fed),
    );
            for o in [&odometry, &fed] {
                assert_eq!(o.emu.current_limited, 0, "{:?}", o.emu);
            }
            // Odometry alone: the controller brings its *believed* pose to the goal, the robot stops
            // short by about the radius error's share of the way (1 − 1/1.1 of ρ0).
            assert!(
                miss > 0.04 * rho0,
                "odometry alone ended {miss} m from the goal"
            );
            // With the external pose the truth converges.
            assert!(
                reach < 0.1 * miss,
                "with the external pose {reach} m against {miss} m"
            );
        },
    );
}

/// The controller's first state of a recording.
fn first_state(file: &Path) -> rtdrive_record::StateReceived {
    let rec = rtdrive_record::read_file(file).unwrap();
    let first = rec
        .of(rtdrive_record::Topic::State)
        .find_map(|m| match &m.record {
            rtdrive_record::Record::State(s) => Some(s.clone()),
            _ => None,
        });
    first.expect("a state")
}

#[test]
fn a_restarted_bridge_starts_from_its_saved_odometry_where_the_robot_stands_not_at_start_pose() {
    let _d = daemons();
    retry_if_disturbed("a_restarted_bridge_starts_from_its_saved_odometry_where_the_robot_stands_not_at_start_pose", || {
    let (_, loaded) = scenario(TRACKING);
    let s0 = loaded.setup.initial_state;
    let baud = 4_000_000;
    let emu = emulator_for(&loaded.setup, baud);
    let out = temp_dir("restart");
    let short = ["duration_s=2".to_string()];
    let first = run_on_emulator(EmulatorRun {
        sets: &short,
        emulator: Some(emu.clone()),
        out: Some(out.clone()),
        ..EmulatorRun::new("restart-1", TRACKING, baud)
    });
    // robot-dynamixel.toml keeps the odometry in --out.
    let saved: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("odometry.json")).unwrap()).unwrap();
    let pose: Vec<f64> = serde_json::from_value(saved["pose"].clone()).unwrap();
    let end = first.truth;
    println!("saved {saved}; the robot at the end of the run {end:?}");
    assert!(
        (pose[0] - end.x).hypot(pose[1] - end.y) < 5e-3,
        "saved {pose:?}, truth at the end {end:?}"
    );
    assert!(
        (end.x - s0.x).hypot(end.y - s0.y) > 0.05,
        "the first run did not move the robot: {end:?}"
    );

    // Between the runs the unpowered robot coasts on: the restarted bridge must count that too.
    let rec = out.join("restart-2.mcap");
    let second = run_on_emulator(EmulatorRun {
        sets: &short,
        emulator: Some(emu.clone()),
        out: Some(out.clone()),
        record: Some(&rec),
        ..EmulatorRun::new("restart-2", TRACKING, baud)
    });
    let log = std::fs::read_to_string(out.join("plant.log")).unwrap_or_default();
    let resumed = log.lines().find(|l| l.contains("odometry: resumed"));
    println!("{resumed:?}");
    assert!(resumed.is_some(), "plant.log:\n{log}");
    let s = first_state(&rec);
    let truth = second.truth_at_start;
    let off = (s.x - truth.x).hypot(s.y - truth.y);
    println!(
        "second run's first state ({}, {}, {}), {off:.2e} m from the truth at its start {truth:?} \
         ({:.3} m from the end of the first run)",
        s.x,
        s.y,
        s.theta,
        (truth.x - end.x).hypot(truth.y - end.y)
    );
    assert!(off < 5e-3, "{off} m");
    assert!((s.theta - truth.theta).abs() < 0.02);
    });
}

/// `rtdrive ARGS --instance INST` on the common iceoryx2 setup; its output.
fn client(args: &[&str], inst: &str) -> std::process::Output {
    let sets = common::ipc_args();
    let mut a = args.to_vec();
    a.extend(["--instance", inst]);
    rtdrive(&common::with_ipc(&a, &sets))
}

/// Whether both emulated servos have torque off, `n` times in a row, `every` apart.
fn torque_stays_off(emu: &Emulator, n: usize, every: std::time::Duration) -> bool {
    (0..n).all(|_| {
        std::thread::sleep(every);
        (0..2).all(|s| emu.register(s, table::TORQUE_ENABLE) == 0)
    })
}

/// The arguments both daemons take to run `setup` on the bridge against `emu` at 4 Mbps, as a
/// service would (config/robot-dynamixel.toml, the port, the start pose, a long run).
fn daemon_args_on(emu: &Emulator, setup: &rtdrive_control::Setup) -> Vec<String> {
    let s0 = setup.initial_state;
    [
        "--service".to_string(),
        config("robot-dynamixel.toml").display().to_string(),
        "--service-set".into(),
        format!("plant.dynamixel.port=\"{}\"", emu.path()),
        "--service-set".into(),
        "plant.dynamixel.baud=4000000".into(),
        "--service-set".into(),
        format!(
            "plant.dynamixel.start_pose=[{}, {}, {}]",
            s0.x, s0.y, s0.theta
        ),
        "--set".into(),
        "duration_s=600".into(),
    ]
    .into()
}

/// A bus that goes silent (the adapter unplugged) ends the bridge with exit 4 and the fault
/// `bus_lost` kept for the next plant; with no bus left there is no working drive, so the stop
/// is category 0: the servos' own Bus Watchdog stops the wheels.
#[test]
fn a_lost_bus_ends_the_plant_with_exit_4_and_its_fault_kept_and_the_servos_watchdog_stops_the_wheels(
) {
    let _d = daemons();
    retry_if_disturbed("a_lost_bus_ends_the_plant_with_exit_4", || {
        use rtdrive_dynamixel::emulator::Faults;
        use std::time::Duration;
        let (cfg, loaded) = scenario(TRACKING);
        let emu = emulator_for(&loaded.setup, 4_000_000);
        let dir = temp_dir("bus-lost");
        let inst = common::instance();
        let owned = daemon_args_on(&emu, &loaded.setup);
        let args: Vec<&str> = owned.iter().map(String::as_str).collect();
        let mut controller = common::spawn_daemon("rtdrive-controller", &cfg, &inst, &args, &dir);
        common::wait_status(&inst, "the controller", |_| true);
        let mut plant = common::spawn_daemon("rtdrive-plant", &cfg, &inst, &args, &dir);
        common::wait_status(&inst, "control", |s| {
            s["plant"]["commands"].as_u64() > Some(300) && s["operating_state"] == "active"
        });
        let moving = emu.wheel_speeds();
        emu.set_faults(Faults {
            vanish_at_s: Some(0.0),
            ..Faults::default()
        });
        let status = common::wait_exit(&mut plant.0);
        let log = std::fs::read_to_string(dir.join("rtdrive-plant.log")).unwrap();
        let kept = rtdrive_edge::runtime::InstanceDir::of(&common::ipc(&inst))
            .latched_fault()
            .unwrap();
        let s = common::wait_status(&inst, "the controller's fault", |s| {
            s["operating_state"] == "fault"
        });
        // The servos' Bus Watchdog (100 ms in robot-dynamixel.toml) has stopped the wheels.
        std::thread::sleep(Duration::from_millis(400));
        let watchdog = [0, 1].map(|s| emu.register(s, table::BUS_WATCHDOG));
        let stopped = emu.wheel_speeds();
        common::signal(&controller.0, libc::SIGTERM);
        let c_exit = common::wait_exit(&mut controller.0);
        println!(
            "bus lost: wheels at {moving:?} rad/s before; plant exit {:?}, kept fault {kept:?}, \
             controller {} ({}); Bus Watchdog registers {watchdog:?}, wheels then {stopped:?}; \
             controller exit {c_exit}",
            status.code(),
            s["operating_state"],
            s["controller"]["fault_cause"]
        );
        assert!(moving[0].abs() > 0.5, "the robot drove before: {moving:?}");
        assert_eq!(status.code(), Some(4), "{log}");
        assert_eq!(kept.map(|k| k.cause), Some("bus_lost".to_string()), "{log}");
        assert_eq!(s["controller"]["fault_cause"], "bus_lost", "{s}");
        assert!(
            log.contains("bus_lost") || log.contains("bus lost"),
            "{log}"
        );
        assert_eq!(watchdog, [table::WATCHDOG_TRIPPED as u32; 2]);
        assert!(stopped.iter().all(|w| w.abs() < 1e-6), "{stopped:?}");
    });
}

/// A servo's hardware error (an overload) ends the bridge with exit 4 and the fault kept in the
/// runtime directory; the plant started again, as its unit's `Restart=` starts it, comes up with
/// torque off and applies nothing: no torque is enabled and no law command is sent until
/// `rtdrive reset` (which reboots the servo and brings torque back, the robot held) and then
/// `rtdrive resume`. `rtdrive resume` before the reset is refused.
#[test]
fn a_plant_ended_by_a_servo_fault_restarts_with_torque_off_and_moves_only_after_reset_and_resume() {
    let _d = daemons();
    retry_if_disturbed(
        "a_plant_ended_by_a_servo_fault_restarts_with_torque_off_and_moves_only_after_reset_and_resume",
        || {
            use rtdrive_dynamixel::emulator::Faults;
            use std::time::{Duration, Instant};
            let (cfg, loaded) = scenario(TRACKING);
            let baud = 4_000_000;
            let emu = emulator_for(&loaded.setup, baud);
            let dir = temp_dir("servo-fault");
            let inst = common::instance();
            let mut owned = daemon_args_on(&emu, &loaded.setup);
            owned.extend([
                "--service-set".into(),
                "plant.dynamixel.reply_timeout_us=20000".into(),
            ]);
            let common_args: Vec<&str> = owned.iter().map(String::as_str).collect();
            let rec = dir.join("controller.mcap");
            let mut ctl_args = common_args.to_vec();
            ctl_args.extend(["--record", rec.to_str().unwrap()]);
            let ctl_out = dir.join("controller");
            std::fs::create_dir_all(&ctl_out).unwrap();
            let mut controller =
                common::spawn_daemon("rtdrive-controller", &cfg, &inst, &ctl_args, &ctl_out);
            common::wait_status(&inst, "the controller", |_| true);
            let plant_out = dir.join("plant");
            std::fs::create_dir_all(&plant_out).unwrap();
            let spawn_plant = |log: &str| {
                common::spawn_daemon_logged(
                    "rtdrive-plant",
                    &cfg,
                    &inst,
                    &common_args,
                    &plant_out,
                    &plant_out.join(log),
                )
            };
            let mut plant = spawn_plant("plant-1.log");
            common::wait_status(&inst, "control", |s| {
                s["plant"]["commands"].as_u64() > Some(300) && s["operating_state"] == "active"
            });
            // The left servo overloads: the bridge stops on the named fault, exit 4.
            emu.set_faults(Faults {
                overload_at_s: Some(0.0),
                overload_servo: 1,
                ..Faults::default()
            });
            let status = common::wait_exit(&mut plant.0);
            let t_fault = rtdrive_rt::monotonic_now_ns();
            let log1 = std::fs::read_to_string(plant_out.join("plant-1.log")).unwrap();
            assert_eq!(status.code(), Some(4), "{log1}");
            let kept = rtdrive_edge::runtime::InstanceDir::of(&common::ipc(&inst))
                .latched_fault()
                .unwrap()
                .expect("the fault is kept for the next plant");
            assert_eq!(kept.cause, "servo_hardware_error", "{kept:?}");
            let s = common::wait_status(&inst, "the controller's fault", |s| {
                s["operating_state"] == "fault"
            });
            assert_eq!(s["controller"]["fault_cause"], "servo_hardware_error", "{s}");
            // The plant again, as systemd starts it: faulted, torque off, nothing applied.
            let mut plant = spawn_plant("plant-2.log");
            let pid = plant.0.id();
            let s = common::wait_status(&inst, "the restarted plant", |s| {
                s["plant"]["pid"] == pid && s["plant"]["ticks"].as_u64() > Some(200)
            });
            assert_eq!(s["plant"]["fault_cause"], "servo_hardware_error", "{s}");
            assert_eq!(s["plant"]["torque_off"], true, "{s}");
            let off_before_reset = torque_stays_off(&emu, 50, Duration::from_millis(10));
            // Resume is refused while the fault is latched.
            let refused = client(&["resume"], &inst);
            assert_eq!(refused.status.code(), Some(1), "{}", stderr(&refused));
            let off_after_refused_resume = torque_stays_off(&emu, 20, Duration::from_millis(10));
            // The reset: the servo rebooted, torque back, the robot held.
            let reset = client(&["reset"], &inst);
            assert!(reset.status.success(), "{}\n{}", stdout(&reset), stderr(&reset));
            let hw = emu.register(1, table::HARDWARE_ERROR_STATUS);
            let torque = [0, 1].map(|s| emu.register(s, table::TORQUE_ENABLE));
            let s = common::status_json(&inst).unwrap();
            assert_eq!(s["operating_state"], "held", "{s}");
            assert!(
                rtdrive_edge::runtime::InstanceDir::of(&common::ipc(&inst))
                    .latched_fault()
                    .unwrap()
                    .is_none(),
                "the reset cleared the kept fault"
            );
            std::thread::sleep(Duration::from_millis(300));
            let t_resume = rtdrive_rt::monotonic_now_ns();
            let resumed = client(&["resume"], &inst);
            assert!(resumed.status.success(), "{}", stderr(&resumed));
            let until = Instant::now() + Duration::from_secs(10);
            while emu.register(0, table::GOAL_CURRENT) == 0 && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(10));
            }
            let moving = emu.register(0, table::GOAL_CURRENT) != 0;
            std::thread::sleep(Duration::from_millis(300));
            common::signal(&controller.0, libc::SIGTERM);
            common::signal(&plant.0, libc::SIGTERM);
            let c_exit = common::wait_exit(&mut controller.0);
            let p_exit = common::wait_exit(&mut plant.0);
            let rec = rtdrive_record::read_file(&rec).unwrap();
            let law = |c: &rtdrive_record::CommandSent| {
                c.mode != rtdrive_ipc::ControlMode::Hold as u32
                    && c.mode != rtdrive_ipc::ControlMode::SafeStop as u32
            };
            let (mut between, mut law_between, mut law_after) = (0, 0, 0);
            for m in rec.of(rtdrive_record::Topic::Command) {
                if let rtdrive_record::Record::Command(c) = &m.record {
                    if c.t_publish_ns > t_fault && c.t_publish_ns < t_resume {
                        between += 1;
                        law_between += usize::from(law(c));
                    } else if c.t_publish_ns > t_resume {
                        law_after += usize::from(law(c));
                    }
                }
            }
            println!(
                "servo fault: plant exit {:?}; restarted plant torque off before the reset {off_before_reset}, \
                 after a refused resume {off_after_refused_resume}; after the reset Hardware Error \
                 Status {hw}, Torque Enable {torque:?}; commands between the fault and the resume \
                 {between}, of them law {law_between}; law commands after the resume {law_after}; \
                 the emulator's goal current nonzero after the resume {moving}; exits {c_exit} {p_exit}",
                status.code()
            );
            assert!(off_before_reset && off_after_refused_resume);
            assert_eq!((hw, torque), (0, [1, 1]));
            assert!(between > 100, "{between}");
            assert_eq!(law_between, 0);
            assert!(law_after > 0 && moving);
            assert!(c_exit.success() && p_exit.success(), "{c_exit} {p_exit}");
        },
    );
}

/// A geofence that means something: a scenario without `[workspace]` run on the hardware
/// backend is refused at start (exit 2) by `rtdrive run` and by each daemon, naming the scenario
/// file and the key, before a port is opened; the shipped DYNAMIXEL scenarios have theirs.
#[test]
fn a_scenario_without_a_workspace_on_the_hardware_backend_is_refused_at_start_naming_file_and_key()
{
    let _one = daemons();
    let paper = config("tracking-bounded-torque.toml");
    let service = config("robot-dynamixel.toml");
    let root = format!("ipc.root_path=/tmp/rtdrive-dxlfence{}/", std::process::id());
    let port = "plant.dynamixel.port=\"/dev/null\"";
    let check = |o: std::process::Output, what: &str| {
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{what}: {err}");
        assert!(
            err.contains("tracking-bounded-torque.toml"),
            "{what}: {err}"
        );
        assert!(err.contains("key `workspace`"), "{what}: {err}");
        assert!(
            err.contains("plant.backend = \"dynamixel\""),
            "{what}: {err}"
        );
    };
    let args = [
        "run",
        paper.to_str().unwrap(),
        "--service",
        service.to_str().unwrap(),
        "--service-set",
        &root,
        "--service-set",
        port,
    ];
    check(rtdrive(&args), "rtdrive run");
    for daemon in ["rtdrive-controller", "rtdrive-plant"] {
        let o = std::process::Command::new(bin_dir().join(daemon))
            .args(["--scenario", paper.to_str().unwrap()])
            .args(["--service", service.to_str().unwrap()])
            .args(["--service-set", &root, "--service-set", port])
            .output()
            .unwrap();
        check(o, daemon);
    }
    for s in [TRACKING, REGULATION] {
        let (_, loaded) = scenario(s);
        assert!(loaded.setup.workspace.is_some(), "{s} has its [workspace]");
    }
}
