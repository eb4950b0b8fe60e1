//! Recording and replay with the real daemons: `--record` on `rtdrive run` and on the daemons,
//! the message counts against the daemons' own counters, `rtdrive replay` bit-exact on
//! lockstep, realtime and injected stale/invalid states, `rtdrive plot` from the file alone,
//! and what SIGTERM and SIGKILL leave behind. Counts and bit-exact values only, no timings.

mod common;

use common::{assert_bit_exact, bin_dir, config, daemons, poll, replay, rtdrive, stderr, stdout};
use rtdrive_ipc::{
    open_node, ControllerStatus, IpcConfig, StatePublisher, StateSample, StatusSubscriber,
};
use rtdrive_record::{read_file, Record, Topic};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

fn root_path() -> String {
    format!("/tmp/rtdrive-r{}/", std::process::id())
}

fn root_arg() -> String {
    format!("ipc.root_path={}", root_path())
}

/// This test process's own prefix: iceoryx2's node-counter segment is one per prefix on the
/// machine, whatever the root path.
fn prefix() -> String {
    format!("r{:x}_", std::process::id())
}

fn prefix_arg() -> String {
    format!("ipc.prefix={}", prefix())
}

fn instance() -> String {
    static N: AtomicUsize = AtomicUsize::new(0);
    format!(
        "r{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "rtdrive-recording-test-{}/{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn json_file(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// `rtdrive run CONFIG --record FILE --out DIR` with `extra` arguments; returns (file, dir).
fn recorded_run(name: &str, cfg: &str, extra: &[&str]) -> (PathBuf, PathBuf) {
    let dir = temp_dir(name);
    let out = dir.join("out");
    let file = dir.join("run.mcap");
    let inst = instance();
    let root = root_arg();
    let prefix = prefix_arg();
    let cfg = config(cfg);
    let mut args = vec![
        "run",
        cfg.to_str().unwrap(),
        "--record",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--instance",
        &inst,
        "--service-set",
        &root,
        "--service-set",
        &prefix,
    ];
    args.extend(extra);
    let o = rtdrive(&args);
    assert!(o.status.success(), "run failed: {}", stderr(&o));
    (file, out)
}

fn count(rec: &rtdrive_record::Recording, t: Topic) -> u64 {
    rec.counts.get(t.name()).copied().unwrap_or(0)
}

#[test]
fn a_recorded_lockstep_run_has_the_daemons_counts_and_replays_bit_exact() {
    let _one = daemons();
    let (file, out) = recorded_run(
        "lockstep",
        "dynamic-adaptive.toml",
        &["--clock", "lockstep", "--set", "duration_s=3"],
    );
    let rec = read_file(&file).unwrap();
    assert!(rec.truncated.is_none());
    let c = json_file(&out.join("controller.json"));
    let p = json_file(&out.join("plant.json"));
    let cc = &c["counters"];
    // Every command the loop published, every state it took (steps + the final one).
    assert_eq!(
        count(&rec, Topic::Command),
        cc["commands"].as_u64().unwrap()
    );
    assert_eq!(
        count(&rec, Topic::State),
        cc["cycles"].as_u64().unwrap(),
        "lockstep: one state per cycle"
    );
    assert_eq!(count(&rec, Topic::Estimates), cc["steps"].as_u64().unwrap());
    assert_eq!(
        count(&rec, Topic::PlantTick),
        p["counters"]["periods"].as_u64().unwrap()
    );
    // Each period under a fresh command carries that command's receive time and e2e latency.
    let with_e2e = rec
        .of(Topic::PlantTick)
        .filter(|m| matches!(&m.record, Record::PlantTick(t) if t.fresh && t.received_ns > 0))
        .count() as u64;
    assert_eq!(with_e2e, p["counters"]["commands"].as_u64().unwrap());
    assert_eq!(c["recording"]["dropped_cycle_logs"], 0);
    assert_eq!(p["recording"]["dropped_cycle_logs"], 0);
    for t in [
        Topic::Pose,
        Topic::Transform,
        Topic::Reference,
        Topic::ControllerStatus,
    ] {
        assert!(count(&rec, t) > 0, "{}", t.name());
    }
    let names: Vec<&str> = rec.attachments.iter().map(|a| a.name.as_str()).collect();
    assert!(names.contains(&"scenario.toml"), "{names:?}");
    // Estimates of the dynamic adaptive law: m̂ and Î.
    let Some(Record::Estimates(e)) = rec.of(Topic::Estimates).last().map(|m| &m.record) else {
        panic!("no estimates")
    };
    assert!(e.mass.is_some() && e.inertia.is_some());

    python_reads_the_same(&file, &rec);

    let v = replay(&file, &[]);
    assert_bit_exact(&v, 2999);
    assert_eq!(v["ended"], "end_of_run");

    // What-if: other gains give other commands on the same inputs (open loop).
    let w = replay(&file, &["gains.kb=[2.0, 2.0]"]);
    assert_eq!(w["open_loop"], true);
    assert!(
        w["channels"]["command.u0"]["max_abs_diff"]
            .as_f64()
            .unwrap()
            > 0.0,
        "{w}"
    );

    // The plots from the recording alone.
    let plots = file.parent().unwrap().join("plots");
    let o = rtdrive(&[
        "plot",
        file.to_str().unwrap(),
        "--out",
        plots.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in [
        "run.png",
        "controller-compute.png",
        "controller-state_age.png",
        "controller-cycle_end.png",
        "plant-wake_lateness.png",
        "plant-e2e.png",
    ] {
        assert!(plots.join(f).metadata().unwrap().len() > 1000, "{f}");
    }
}

/// The Python `mcap` + `mcap-protobuf-support` packages read `file` with the channel list,
/// counts, schemas and attachments the Rust reader found (which the caller has checked against
/// the daemons' counters). Skips with a message when python3 or the packages are missing.
fn python_reads_the_same(file: &Path, rec: &rtdrive_record::Recording) {
    let counts: serde_json::Map<String, Value> = rec
        .counts
        .iter()
        .map(|(k, v)| (k.clone(), Value::from(*v)))
        .collect();
    let schemas: serde_json::Map<String, Value> = rec
        .counts
        .keys()
        .map(|k| {
            let t = Topic::from_name(k).unwrap();
            (k.clone(), Value::from(t.schema_name()))
        })
        .collect();
    let attachments: Vec<&str> = rec.attachments.iter().map(|a| a.name.as_str()).collect();
    let expected = serde_json::json!({
        "counts": counts, "schemas": schemas, "fields": {}, "attachments": attachments,
    });
    let expected_path = file.with_extension("expected.json");
    std::fs::write(&expected_path, expected.to_string()).unwrap();
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../crates/record/tests/python/check_recording.py"
    );
    let output = match Command::new("python3")
        .arg(script)
        .arg(file)
        .arg(&expected_path)
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            println!("SKIPPED the Python read: cannot run python3 ({e})");
            return;
        }
    };
    let out = String::from_utf8_lossy(&output.stdout);
    if output.status.code() == Some(77) {
        println!("SKIPPED the Python read: {}", out.trim());
        return;
    }
    assert!(
        output.status.success(),
        "python check failed:\n{out}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// A realtime run that an operator holds (`rtdrive stop --hold`) and resumes (`rtdrive resume`)
/// while it runs: the setpoints and the operating states are recorded, and the replay, which
/// starts its cycle as the recording says and feeds the setpoints back in their cycles, is bit
/// exact through the hold.
#[test]
fn a_recorded_realtime_run_held_and_resumed_replays_bit_exact() {
    let _one = daemons();
    let dir = temp_dir("realtime");
    let out = dir.join("out");
    let file = dir.join("run.mcap");
    let inst = instance();
    let root = root_arg();
    let cfg = config("tracking-bounded-torque.toml");
    let mut run = Command::new(env!("CARGO_BIN_EXE_rtdrive"))
        .args([
            "run",
            cfg.to_str().unwrap(),
            "--record",
            file.to_str().unwrap(),
        ])
        .args(["--out", out.to_str().unwrap(), "--instance", &inst])
        .args([
            "--service-set",
            &root,
            "--clock",
            "realtime",
            "--set",
            "duration_s=4",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let operator = |verb: &[&str]| {
        let mut a = verb.to_vec();
        a.extend(["--instance", &inst, "--service-set", &root]);
        let o = rtdrive(&a);
        assert!(o.status.success(), "rtdrive {verb:?}: {}", stderr(&o));
    };
    let status = |what: &str| -> Value {
        let a = [
            "status",
            "--json",
            "--instance",
            &inst,
            "--service-set",
            &root,
        ];
        poll(Duration::from_millis(50), || {
            let o = rtdrive(&a);
            o.status
                .success()
                .then(|| serde_json::from_str::<Value>(&String::from_utf8_lossy(&o.stdout)).ok())
                .flatten()
                .filter(|v| v["controller"]["cycles"].as_u64() > Some(500))
        })
        .unwrap_or_else(|| panic!("no status: {what}"))
    };
    status("the run under way");
    operator(&["stop", "--hold"]);
    std::thread::sleep(Duration::from_millis(300));
    operator(&["resume"]);
    let ended = wait_exit(&mut run);
    let mut err = String::new();
    std::io::Read::read_to_string(run.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(ended.success(), "run failed: {err}");
    let rec = read_file(&file).unwrap();
    let c = json_file(&out.join("controller.json"));
    assert_eq!(
        count(&rec, Topic::Command),
        c["counters"]["commands"].as_u64().unwrap()
    );
    assert_eq!(count(&rec, Topic::Setpoint), 2, "the stop and the resume");
    let states: Vec<String> = rec
        .of(Topic::Operating)
        .filter_map(|m| match &m.record {
            rtdrive_record::Record::Operating(t) => Some(t.to_name.clone()),
            _ => None,
        })
        .collect();
    assert_eq!(
        states.first().map(String::as_str),
        Some("stopping"),
        "{states:?}"
    );
    assert_eq!(
        states.last().map(String::as_str),
        Some("active"),
        "{states:?}"
    );
    assert_eq!(c["operating"]["start"], "active");
    let v = replay(&file, &[]);
    assert_bit_exact(&v, 1500);
    eprintln!("recording: operating states of the held and resumed run {states:?}");
}

fn spawn(name: &str, cfg: &Path, inst: &str, extra: &[&str], dir: &Path) -> Child {
    let root = root_arg();
    Command::new(bin_dir().join(name))
        .args(["--scenario", cfg.to_str().unwrap(), "--instance", inst])
        .args(common::start_args(name))
        .args(["--service-set", &root, "--out", dir.to_str().unwrap()])
        .args(["--service-set", &prefix_arg()])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(
            std::fs::File::create(dir.join(format!("{name}.log"))).unwrap(),
        ))
        .spawn()
        .unwrap()
}

fn wait_exit(child: &mut Child) -> std::process::ExitStatus {
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(Instant::now() < until, "daemon did not exit");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn wait_for_file(p: &Path, min_bytes: u64) {
    let until = Instant::now() + Duration::from_secs(20);
    while p.metadata().map_or(0, |m| m.len()) < min_bytes {
        assert!(Instant::now() < until, "{} never grew", p.display());
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn sigterm_leaves_complete_files_and_sigkill_readable_ones() {
    let _one = daemons();
    let dir = temp_dir("signals");
    let inst = instance();
    let cfg = config("parking-velocity-limits.toml");
    let c_file = dir.join("controller.mcap");
    let p_file = dir.join("plant.mcap");
    let long = ["--set", "duration_s=600", "--clock", "realtime"];
    let mut controller = spawn(
        "rtdrive-controller",
        &cfg,
        &inst,
        &[&long[..], &["--record", c_file.to_str().unwrap()]].concat(),
        &dir,
    );
    std::thread::sleep(Duration::from_millis(500));
    let mut plant = spawn(
        "rtdrive-plant",
        &cfg,
        &inst,
        &[&long[..], &["--record", p_file.to_str().unwrap()]].concat(),
        &dir,
    );
    // Past the first 1 s flush of each file.
    wait_for_file(&c_file, 64 << 10);
    wait_for_file(&p_file, 16 << 10);
    std::thread::sleep(Duration::from_millis(1500));
    // SIGKILL the plant: its file is readable up to its last complete chunk.
    unsafe { libc::kill(plant.id() as i32, libc::SIGKILL) };
    let _ = wait_exit(&mut plant);
    // SIGTERM the controller: a complete file with its summary.
    std::thread::sleep(Duration::from_millis(300));
    unsafe { libc::kill(controller.id() as i32, libc::SIGTERM) };
    assert!(wait_exit(&mut controller).success());

    let c = read_file(&c_file).unwrap();
    assert!(c.truncated.is_none(), "{:?}", c.truncated);
    let report = json_file(&dir.join("controller.json"));
    assert_eq!(
        count(&c, Topic::Command),
        report["counters"]["commands"].as_u64().unwrap()
    );
    assert_eq!(report["recording"]["error"], Value::Null);
    // The controller saw the plant vanish: stale events and safe commands are in the file.
    assert!(c.of(Topic::ControllerEvent).any(|m| matches!(
        &m.record,
        Record::ControllerEvent(e) if e.kind == "stale_began"
    )));
    let p = read_file(&p_file).unwrap();
    assert!(p.truncated.is_some(), "a killed writer leaves no summary");
    assert!(
        count(&p, Topic::PlantTick) > 500,
        "{} ticks recovered",
        count(&p, Topic::PlantTick)
    );
    // The ticks recovered are a gap-free prefix of the run.
    let ticks: Vec<u64> = p
        .of(Topic::PlantTick)
        .filter_map(|m| match &m.record {
            Record::PlantTick(t) => Some(t.tick),
            _ => None,
        })
        .collect();
    assert!(
        ticks.windows(2).all(|w| w[1] == w[0] + 1),
        "gaps in the ticks"
    );
    assert_eq!(ticks[0], 1);
}

/// A controller killed by SIGKILL leaves its last chunk torn: that tail is the documented
/// truncation, so the file replays bit-exact with the truncation noted. The same file with one
/// byte of its first chunk changed is damaged: the chunk is skipped and counted, the chunks
/// after it are still read, and the replay is not bit-exact and exits 1 with one error line.
#[test]
fn a_recording_torn_by_sigkill_replays_bit_exact_and_one_with_a_bad_chunk_is_not() {
    let _one = daemons();
    let dir = temp_dir("torn");
    let inst = instance();
    let cfg = config("parking-velocity-limits.toml");
    let file = dir.join("controller.mcap");
    let long = ["--set", "duration_s=600", "--clock", "realtime"];
    let mut controller = spawn(
        "rtdrive-controller",
        &cfg,
        &inst,
        &[&long[..], &["--record", file.to_str().unwrap()]].concat(),
        &dir,
    );
    let mut plant = spawn("rtdrive-plant", &cfg, &inst, &long, &dir);
    // Past the first few 1 s flushes: several complete chunks.
    wait_for_file(&file, 64 << 10);
    std::thread::sleep(Duration::from_millis(2500));
    unsafe { libc::kill(controller.id() as i32, libc::SIGKILL) };
    let _ = wait_exit(&mut controller);
    unsafe { libc::kill(plant.id() as i32, libc::SIGTERM) };
    assert!(wait_exit(&mut plant).success());

    let rec = read_file(&file).unwrap();
    assert!(rec.truncated.is_some(), "a killed writer leaves no summary");
    assert!(!rec.damage.is_damaged(), "{}", rec.damage);
    let o = rtdrive(&["replay", file.to_str().unwrap()]);
    let out = stdout(&o);
    assert!(o.status.success(), "{out}\n{}", stderr(&o));
    assert!(out.contains("note: the recording is truncated"), "{out}");
    assert!(out.contains("bit-exact: every command"), "{out}");

    // One byte of the second chunk's compressed data changed (the first declares the channels).
    let bytes = std::fs::read(&file).unwrap();
    let mut chunks = Vec::new();
    let mut at = 8;
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if bytes[at] == 0x06 {
            chunks.push(at);
        }
        at += 9 + len;
    }
    assert!(chunks.len() >= 3, "{} chunks", chunks.len());
    let mut damaged = bytes.clone();
    damaged[chunks[1] + 9 + 200] ^= 0x20;
    let bad = dir.join("damaged.mcap");
    std::fs::write(&bad, &damaged).unwrap();
    let d = read_file(&bad).unwrap();
    assert_eq!(d.damage.skipped_chunks, 1, "{}", d.damage);
    assert!(
        count(&d, Topic::Command) > 0,
        "the chunks after it are read"
    );
    let o = rtdrive(&["replay", bad.to_str().unwrap(), "--json"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let v: Value = serde_json::from_str(stdout(&o).lines().last().unwrap()).unwrap();
    assert_eq!(v["skipped_chunks"], 1, "{v}");
    assert!(v["compared_cycles"].as_u64().unwrap() > 0, "{v}");
    let err = stderr(&o);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.starts_with("error: ") && err.contains("the recording is damaged"),
        "{err}"
    );
    let o = rtdrive(&["replay", bad.to_str().unwrap()]);
    assert!(
        stdout(&o).contains("NOT bit-exact: the recording is damaged"),
        "{}",
        stdout(&o)
    );
}

/// Two instances started in the same second and recording into one directory (`[record]
/// path`) leave a file each per daemon: their names carry the pid, and each is created with
/// `O_EXCL`, never over another.
#[test]
fn two_starts_in_one_second_into_one_recording_directory_leave_a_file_each() {
    let _one = daemons();
    let dir = temp_dir("same-second");
    let recordings = dir.join("recordings");
    let cfg = config("dynamic-adaptive.toml");
    let record = format!("record.path=\"{}\"", recordings.display());
    let runs: Vec<Child> = (0..2)
        .map(|k| {
            let out = dir.join(format!("out{k}"));
            Command::new(bin_dir().join("rtdrive"))
                .args(["run", cfg.to_str().unwrap(), "--clock", "lockstep"])
                .args(["--set", "duration_s=0.3", "--instance", &instance()])
                .args(["--out", out.to_str().unwrap()])
                .args(["--service-set", &root_arg(), "--service-set", &record])
                .args(["--service-set", &prefix_arg()])
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for r in runs {
        let o = r.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let mut names: Vec<String> = std::fs::read_dir(&recordings)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 4, "{names:?}");
    for role in ["controller", "plant"] {
        let of_role: Vec<&String> = names.iter().filter(|n| n.starts_with(role)).collect();
        assert_eq!(of_role.len(), 2, "{names:?}");
        let secs: Vec<&str> = of_role
            .iter()
            .map(|n| n.split('-').nth(1).unwrap())
            .collect();
        println!("{role}: {of_role:?} (same second: {})", secs[0] == secs[1]);
    }
    for n in &names {
        let r = read_file(recordings.join(n)).unwrap();
        assert!(r.truncated.is_none() && !r.damage.is_damaged(), "{n}");
    }
}

/// A test publisher stands in for the plant, paired with the controller as a plant is: fresh
/// states, NaN and out-of-range ones, a gap that makes the controller go stale, then
/// END_OF_RUN. The replay takes the same decisions.
#[test]
fn replay_of_injected_stale_and_invalid_states_is_bit_exact() {
    let _one = daemons();
    let dir = temp_dir("injected");
    let inst = instance();
    let cfg = config("dynamic-adaptive.toml");
    let file = dir.join("controller.mcap");
    let mut controller = spawn(
        "rtdrive-controller",
        &cfg,
        &inst,
        &["--clock", "realtime", "--record", file.to_str().unwrap()],
        &dir,
    );
    let mut ipc = IpcConfig::for_instance(&inst);
    ipc.root_path = root_path();
    ipc.prefix = prefix();
    let node = open_node(&ipc, "rtdrive-test-publisher").unwrap();
    // It pairs with the controller as a plant does, from `pairing.json`: the controller's loop
    // reads the pair's state service only.
    let runtime = rtdrive_edge::runtime::InstanceDir::of(&ipc);
    let pairing = poll(Duration::from_millis(5), || {
        runtime.pairing().ok().flatten().and_then(|r| r.pairing())
    })
    .expect("the controller wrote its pairing");
    let tx = StatePublisher::create(&node, &ipc.rt(pairing)).unwrap();
    let scenario = rtdrive_config::load_with_overrides(&cfg, &[] as &[&str]).unwrap();
    let init = scenario.setup.initial_state;
    // The controller's loop runs (its state subscriber exists) once its status counts cycles.
    let mut status = StatusSubscriber::<ControllerStatus>::create(&node, &ipc).unwrap();
    poll(Duration::from_millis(20), || {
        status.take_latest().unwrap().filter(|s| s.cycles > 0)
    })
    .expect("the controller's loop runs");
    let flags = StateSample::VALID_POSE | StateSample::VALID_VELOCITY | StateSample::SIMULATED;
    let period = 1e-3;
    let now = || rtdrive_rt::monotonic_now_ns();
    let mut published = 0u64;
    for seq in 0..1500u64 {
        let mut s = StateSample {
            seq,
            t_pub_ns: now(),
            sim_time_s: seq as f64 * period,
            x: init.x,
            y: init.y,
            theta: init.theta,
            v: init.v,
            omega: init.omega,
            flags,
            ..Default::default()
        };
        match seq % 100 {
            37 => s.x = f64::NAN,
            71 => s.y = 1e30,
            _ => {}
        }
        if seq == 900 {
            // A gap far beyond max_state_age: the controller goes stale, then recovers.
            std::thread::sleep(Duration::from_millis(30));
            s.t_pub_ns = now();
        }
        // Published and notified as the plant does: the controller is released by the state.
        tx.publish(&s).unwrap();
        tx.notify().unwrap();
        published += 1;
        std::thread::sleep(Duration::from_micros(1000));
    }
    let end = StateSample {
        seq: 1500,
        t_pub_ns: now(),
        sim_time_s: 1.5,
        flags: flags | StateSample::END_OF_RUN,
        x: init.x,
        y: init.y,
        theta: init.theta,
        ..Default::default()
    };
    tx.publish(&end).unwrap();
    tx.notify().unwrap();
    assert!(wait_exit(&mut controller).success());
    assert!(published == 1500);
    let report = json_file(&dir.join("controller.json"));
    let cc = &report["counters"];
    assert!(cc["invalid"].as_u64().unwrap() >= 20, "{cc}");
    assert!(cc["stale"].as_u64().unwrap() >= 5, "{cc}");
    let rec = read_file(&file).unwrap();
    assert_eq!(
        count(&rec, Topic::Command),
        cc["commands"].as_u64().unwrap()
    );
    let events: Vec<String> = rec
        .of(Topic::ControllerEvent)
        .filter_map(|m| match &m.record {
            Record::ControllerEvent(e) => Some(e.kind.clone()),
            _ => None,
        })
        .collect();
    assert!(events.iter().any(|k| k == "invalid_state"), "{events:?}");
    assert!(events.iter().any(|k| k == "stale_began"), "{events:?}");
    let v = replay(&file, &[]);
    assert_bit_exact(&v, 1000);
}

/// A synthetic controller recording of `cycles` lockstep cycles (state, command, estimates
/// each) of the demo scenario; the commands are not the law's, so the replay is not exact, but
/// it runs every cycle.
fn long_recording(path: &Path, cycles: u64) {
    use rtdrive_record::{CommandSent, CycleTiming, Estimates, Recorder, RecorderOptions, RunInfo};
    let mut info =
        RunInfo::new("controller").attach_toml("scenario.toml", rtdrive_config::DEMO_SCENARIO);
    info.run.insert("clock".into(), "lockstep".into());
    let mut rec = Recorder::create(path, RecorderOptions::default(), info).unwrap();
    let valid = StateSample::VALID_POSE | StateSample::VALID_VELOCITY | StateSample::VALID_WHEELS;
    for k in 1..=cycles {
        let t = 1_000_000 * k;
        let phase = k as f64 * 1e-3;
        let s = StateSample {
            seq: k,
            t_pub_ns: t,
            sim_time_s: phase,
            x: phase.cos(),
            y: phase.sin(),
            theta: phase,
            v: 0.1,
            omega: 0.1,
            flags: valid,
            ..Default::default()
        };
        let mut state = rtdrive_record::StateReceived::new(&s, t + 20_000);
        state.cycle = k;
        rec.write(&Record::State(state)).unwrap();
        let cmd = rtdrive_ipc::WheelTorqueCommand {
            seq: k,
            answers_seq: k,
            t_publish_ns: t + 30_000,
            u: [0.01 * phase.sin(), -0.01 * phase.cos()],
            ..Default::default()
        };
        let mut sent = CommandSent::new(&cmd, CycleTiming::default());
        sent.cycle = k;
        rec.write(&Record::Command(sent)).unwrap();
        let mut e = Estimates::from_status_array(t + 30_000, phase, [f64::NAN, f64::NAN, 2.0, 0.5]);
        e.cycle = k;
        rec.write(&Record::Estimates(e)).unwrap();
    }
    rec.finish().unwrap();
}

/// `rtdrive replay` on `file`: its report and its peak resident set (kB, from `wait4`).
// The child is reaped by `wait4`, which `Child::wait` cannot do: it returns no rusage.
#[allow(clippy::zombie_processes)]
fn replay_peak_rss_kb(file: &Path) -> (Value, i64) {
    let child = Command::new(env!("CARGO_BIN_EXE_rtdrive"))
        .args(["replay", file.to_str().unwrap(), "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let pid = child.id() as libc::pid_t;
    // Read the pipes before reaping so a full pipe cannot block the child.
    let out = {
        use std::io::Read;
        let mut s = String::new();
        child.stdout.unwrap().read_to_string(&mut s).unwrap();
        s
    };
    let mut status = 0;
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `pid` is our child, not reaped yet; `status` and `usage` are valid out-pointers.
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(r, pid, "wait4: {}", std::io::Error::last_os_error());
    let v: Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    (v, usage.ru_maxrss)
}

/// The replay streams the file: ten times the cycles take no more memory (holding the file's
/// messages would add ≈ 100 MB at 200 000 cycles).
#[test]
fn replay_memory_does_not_grow_with_the_length_of_the_recording() {
    let dir = temp_dir("long");
    let (short, long) = (dir.join("short.mcap"), dir.join("long.mcap"));
    long_recording(&short, 20_000);
    long_recording(&long, 200_000);
    let (vs, rss_short) = replay_peak_rss_kb(&short);
    let (vl, rss_long) = replay_peak_rss_kb(&long);
    println!(
        "replay peak RSS: {rss_short} kB for 20 000 cycles ({} B file), {rss_long} kB for 200 000 ({} B)",
        short.metadata().unwrap().len(),
        long.metadata().unwrap().len()
    );
    assert_eq!(vs["cycles"], 20_000, "{vs}");
    assert_eq!(vl["cycles"], 200_000, "{vl}");
    assert_eq!(vl["states"], 200_000, "{vl}");
    assert!(
        rss_long < rss_short + 16 * 1024,
        "peak RSS {rss_short} kB → {rss_long} kB for ten times the cycles"
    );
}
