//! The fault suite: the real daemons under crashes and restarts (SIGKILL), stop signals, SIGSTOP,
//! two starts of one instance at the same moment, mutated configuration files, foreign
//! payloads on their services, hostile recordings, and a hardware plant's bus and pose under
//! other processes (on the DYNAMIXEL emulator). Nothing is stubbed: every test runs
//! `rtdrive-controller` and `rtdrive-plant` as a service manager would, and reads what they
//! report, record and publish.
//!
//! Every assertion is on counts and on bounds in periods, never on wall times (the reference VM
//! is shared and noisy: stalls of 2–10 ms happen). Waits poll for a state with a generous
//! timeout that only catches a hang. Each test writes its counts to the test output also when it
//! passes (`faults: …` lines, written to stderr directly: libtest captures only the print
//! macros).
//!
//! `RTDRIVE_FAULT_RESTARTS=N` (default 20) sets the kills of the two kill campaigns, so the long
//! campaign is the same code: `RTDRIVE_FAULT_RESTARTS=100 cargo test -p rtdrive --test faults --
//! --test-threads=1`. `RTDRIVE_FAULT_SEED=S` changes the seed of the two fuzzers (each case is
//! named in a failure, and the same seed gives the same cases).

mod common;

use common::{
    config, daemons, instance, ipc, ipc_args, json_file, operator, poll, prefix, root_path, signal,
    spawn_daemon, spawn_daemon_logged, temp_dir, wait_exit, wait_status, Spawned,
};
use rtdrive_control::PlantInput;
use rtdrive_ipc::{
    live_pid, node_name, open_node, CommandKind, CommandPublisher, CommandSubscriber, ControlMode,
    IpcConfig, IpcNode, Listener, Pairing, PlantStatus, Role, ServiceKind, StatePublisher,
    StateSample, StateSubscriber, StatusSubscriber, WheelTorqueCommand,
};
use rtdrive_record::{
    read_file, CommandSent, EventKind, PlantTick, Record, Recording, StateReceived, Topic,
};
use rtdrive_testkit::Rng;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Child;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// One line of counts in the test output, also when the test passes.
macro_rules! summary {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), "faults: {}", format_args!($($arg)*));
    }};
}

/// Kills per campaign: `RTDRIVE_FAULT_RESTARTS`, default 20.
fn restarts() -> usize {
    let n = std::env::var("RTDRIVE_FAULT_RESTARTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20);
    assert!(n >= 1, "RTDRIVE_FAULT_RESTARTS must be at least 1");
    n
}

/// The fuzzers' seed: `RTDRIVE_FAULT_SEED`, default a fixed one (CI runs the same cases).
fn seed() -> u64 {
    std::env::var("RTDRIVE_FAULT_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0x5eed_f0f0_fa17)
}

/// A run long enough never to end by itself, on the wall clock: it ends by a signal.
const REALTIME: [&str; 4] = ["--set", "duration_s=600", "--clock", "realtime"];

/// Periods a daemon runs before a fault is injected, and after a recovery before the next one.
const SETTLE_PERIODS: u64 = 300;

/// `PlantStatus::flags` bit of the plant daemon: the watchdog is zeroing the input
/// (`status_flags::WATCHDOG_ACTIVE` in plant-daemon/src/monitor.rs).
const WATCHDOG_ACTIVE: u32 = 1 << 0;
/// `PlantStatus::flags` bit: the plant's run is over (`status_flags::ENDED`).
const PLANT_ENDED: u32 = 1 << 1;

/// `[plant] watchdog_periods` of the built-in service defaults the tests run with.
fn watchdog_periods() -> u64 {
    u64::from(
        rtdrive_config::load_service(None, &[] as &[&str])
            .unwrap()
            .plant
            .watchdog_periods,
    )
}

/// Daemon `name` on `cfg` for `inst`, on the wall clock until a signal, with `--out out` and
/// `--record rec`.
fn spawn_recorded(name: &str, cfg: &Path, inst: &str, rec: &Path, out: &Path) -> Spawned {
    spawn_recorded_with(name, cfg, inst, rec, out, &[])
}

/// [`spawn_recorded`] with `extra` arguments.
fn spawn_recorded_with(
    name: &str,
    cfg: &Path,
    inst: &str,
    rec: &Path,
    out: &Path,
    extra: &[&str],
) -> Spawned {
    let record = ["--record", rec.to_str().unwrap()];
    spawn_daemon(
        name,
        cfg,
        inst,
        &[&REALTIME[..], &record[..], extra].concat(),
        out,
    )
}

/// A controller that resumes after a restart nobody asked for: the unattended choice, under
/// which restarted daemons are back in control at once.
const RESUME_AFTER_RESTART: [&str; 2] = ["--service-set", "controller.resume_after_restart=true"];

fn now_ns() -> u64 {
    rtdrive_rt::monotonic_now_ns()
}

/// A daemon's log for a failure message: its panic, if it has one, and its last lines.
fn log_tail(p: &Path) -> String {
    let text = std::fs::read_to_string(p).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    let mut out: Vec<&str> = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        if l.contains("panicked at") {
            out.extend(&lines[i..(i + 2).min(lines.len())]);
            out.push("…");
        }
    }
    out.extend(&lines[lines.len().saturating_sub(20)..]);
    format!("{}:\n{}", p.display(), out.join("\n"))
}

/// Waits for the exit of `child`, which was sent a stop signal or is expected to stop (or
/// panics after 20 s naming `what` with its log).
fn wait_exit_logged(child: &mut Child, what: &str, log: &Path) -> std::process::ExitStatus {
    poll(Duration::from_millis(20), || child.try_wait().unwrap()).unwrap_or_else(|| {
        panic!(
            "{what}: still running 20 s after it should have stopped\n{}",
            log_tail(log)
        )
    })
}

// ---------------------------------------------------------------------------------------------
// What iceoryx2 leaves on the machine, and the test's own ports.

/// The iceoryx2 entries of this test process: every file and directory under its root path, and
/// the `/dev/shm` objects with its prefix (no other process uses either).
#[derive(Debug, Clone, PartialEq, Eq)]
struct IoxFiles {
    root: BTreeSet<String>,
    shm: BTreeSet<String>,
}

impl IoxFiles {
    fn now() -> IoxFiles {
        fn walk(dir: &Path, base: &Path, out: &mut BTreeSet<String>) {
            for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
                let p = e.path();
                out.insert(p.strip_prefix(base).unwrap_or(&p).display().to_string());
                if e.file_type().is_ok_and(|t| t.is_dir()) {
                    walk(&p, base, out);
                }
            }
        }
        let root = PathBuf::from(root_path());
        let mut files = BTreeSet::new();
        walk(&root, &root, &mut files);
        let prefix = prefix();
        let shm = std::fs::read_dir("/dev/shm")
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| e.file_name().into_string().ok())
            .filter(|n| n.starts_with(&prefix))
            .collect();
        IoxFiles { root: files, shm }
    }

    fn counts(&self) -> (usize, usize) {
        (self.root.len(), self.shm.len())
    }

    /// The entries only one of the two has.
    fn diff(&self, later: &IoxFiles) -> String {
        let side = |a: &BTreeSet<String>, b: &BTreeSet<String>| {
            a.difference(b).cloned().collect::<Vec<_>>().join(", ")
        };
        format!(
            "gone: [{}] [{}]; new: [{}] [{}]",
            side(&self.root, &later.root),
            side(&self.shm, &later.shm),
            side(&later.root, &self.root),
            side(&later.shm, &self.shm)
        )
    }
}

/// The test's own iceoryx2 node on an instance (named as a bench harness's, so that nobody takes
/// it for a daemon), with a subscriber of the plant's status.
struct Watch {
    ipc: IpcConfig,
    plant: StatusSubscriber<PlantStatus>,
    last: Option<PlantStatus>,
    // Declared last: dropped after the ports.
    node: IpcNode,
}

impl Watch {
    fn new(inst: &str) -> Watch {
        let ipc = ipc(inst);
        let node = open_node(&ipc, &node_name(Role::Bench, &ipc.instance_name().unwrap())).unwrap();
        let plant = StatusSubscriber::<PlantStatus>::create(&node, &ipc).unwrap();
        Watch {
            ipc,
            plant,
            last: None,
            node,
        }
    }

    /// A subscriber of the controller's commands (their telemetry copy).
    fn commands(&self) -> CommandSubscriber {
        CommandSubscriber::create(&self.node, &self.ipc).unwrap()
    }

    /// The pair's real-time config of the running controller (from its `pairing.json`): the test
    /// plays the plant it pairs with.
    fn controller_pairing(&self) -> (IpcConfig, Pairing) {
        let dir = rtdrive_edge::runtime::InstanceDir::of(&self.ipc);
        let pairing = poll(Duration::from_millis(10), || {
            dir.pairing().ok().flatten().and_then(|r| r.pairing())
        })
        .expect("the controller wrote its pairing");
        (self.ipc.rt(pairing), pairing)
    }

    /// Pairs this test process with the plant as its controller (writes `pairing.json`, as a
    /// starting controller does) and returns the pair's real-time config.
    fn pair_as_controller(&self) -> (IpcConfig, Pairing) {
        let pairing = Pairing::draw();
        let rt = self.ipc.rt(pairing);
        (rt, pairing)
    }

    /// Writes `pairing` for this process (after its ports are on the pair's services).
    fn announce(&self, pairing: Pairing) {
        rtdrive_edge::runtime::InstanceDir::of(&self.ipc)
            .write_pairing(&rtdrive_edge::runtime::PairingRecord::of_this_process(
                pairing,
            ))
            .unwrap();
    }

    /// Polls the plant's status until `ok` holds (or panics after 20 s: a hang, or at once when
    /// the plant says its run is over: nothing more will come).
    fn wait_plant(&mut self, what: &str, ok: impl Fn(&PlantStatus) -> bool) -> PlantStatus {
        let found = poll(Duration::from_millis(20), || {
            if let Ok(Some(s)) = self.plant.take_latest() {
                self.last = Some(s);
            }
            let found = self.last.filter(&ok);
            if let (None, Some(last)) = (found, self.last) {
                assert!(
                    last.flags & PLANT_ENDED == 0,
                    "waiting for {what}, the plant ended its run (its log says why): {last:?}"
                );
            }
            found
        });
        found.unwrap_or_else(|| {
            panic!(
                "timed out waiting for {what}; the plant's last status: {:?}",
                self.last
            )
        })
    }
}

/// Waits for the exit of `child` and asserts it is 0, naming `what` and its log.
fn assert_exit_0(child: &mut Child, what: &str, log: &Path) {
    let status = wait_exit_logged(child, what, log);
    assert!(status.success(), "{what}: {status}\n{}", log_tail(log));
}

// ---------------------------------------------------------------------------------------------
// Reading the recordings.

fn recording(p: &Path) -> Recording {
    read_file(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The plant's periods as it recorded them, in tick order; asserts none is missing.
fn plant_ticks(rec: &Recording) -> Vec<PlantTick> {
    let mut ticks: Vec<PlantTick> = rec
        .of(Topic::PlantTick)
        .filter_map(|m| match &m.record {
            Record::PlantTick(t) => Some(t.clone()),
            _ => None,
        })
        .collect();
    ticks.sort_by_key(|t| t.tick);
    for (i, t) in ticks.iter().enumerate() {
        assert_eq!(t.tick, i as u64 + 1, "the plant's tick log has a gap");
    }
    ticks
}

/// A run of consecutive periods without a fresh command, from the plant's tick log.
#[derive(Debug, Clone, Copy, Default)]
struct MissingRun {
    first_tick: u64,
    held: u64,
    zeroed: u64,
    /// A held period came after a zeroed one in the run (the watchdog let go without a command).
    held_after_zero: bool,
    /// Fresh commands came back after it.
    closed: bool,
}

impl MissingRun {
    /// The watchdog zeroed the input exactly at the configured number of missing periods: the
    /// previous input was held for `watchdog_periods − 1` periods, every one after was zero.
    fn zeroed_within(&self, watchdog_periods: u64) -> bool {
        if self.zeroed == 0 {
            self.held < watchdog_periods
        } else {
            self.held == watchdog_periods - 1 && !self.held_after_zero
        }
    }
}

fn missing_runs(ticks: &[PlantTick]) -> Vec<MissingRun> {
    let mut runs = Vec::new();
    let mut run: Option<MissingRun> = None;
    for t in ticks {
        if t.fresh {
            if let Some(mut r) = run.take() {
                r.closed = true;
                runs.push(r);
            }
            continue;
        }
        let r = run.get_or_insert(MissingRun {
            first_tick: t.tick,
            ..Default::default()
        });
        if t.watchdog_zeroed {
            r.zeroed += 1;
        } else {
            r.held_after_zero |= r.zeroed > 0;
            r.held += 1;
        }
    }
    runs.extend(run);
    runs
}

/// How a controller began answering one plant incarnation, from its recording: the first state
/// of it that it took, and its commands to that plant up to and including its first law command.
#[derive(Debug, Clone)]
struct Beginning {
    state: StateReceived,
    /// Never empty: the last is the first law command.
    commands: Vec<CommandSent>,
}

/// A VM stall that a [`Beginning`] measured: a cycle whose state was more than a period old
/// when taken, or that was released more than a period late.
#[derive(Debug, Clone, Copy)]
struct Stall {
    answers_seq: u64,
    state_age_us: f64,
    wake_lateness_us: f64,
}

impl std::fmt::Display for Stall {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(
            f,
            "the cycle answering seq {}: state {:.0} us old, released {:.0} us late",
            self.answers_seq, self.state_age_us, self.wake_lateness_us
        )
    }
}

impl Beginning {
    /// For `incarnation` (`None`: the first one in the recording).
    fn of(rec: &Recording, incarnation: Option<u32>) -> Option<Beginning> {
        let state = rec.of(Topic::State).find_map(|m| match &m.record {
            Record::State(s) if incarnation.is_none_or(|i| s.incarnation == i) => Some(s.clone()),
            _ => None,
        })?;
        let mut commands = Vec::new();
        for m in rec.of(Topic::Command) {
            if let Record::Command(c) = &m.record {
                if c.incarnation == state.incarnation {
                    commands.push(c.clone());
                    if is_law(c.flags, c.mode) {
                        return Some(Beginning { state, commands });
                    }
                }
            }
        }
        None
    }

    fn first(&self) -> &CommandSent {
        &self.commands[0]
    }

    fn law(&self) -> &CommandSent {
        self.commands.last().unwrap()
    }

    /// How many states after the first one it took its first law command answers (0: that one).
    fn law_index(&self) -> u64 {
        self.law().answers_seq.saturating_sub(self.state.seq)
    }

    /// The first stall among its cycles up to the first law command, if one was measured.
    fn stall(&self, period_ns: u64) -> Option<Stall> {
        self.commands
            .iter()
            .find(|c| c.state_age_ns > period_ns || c.wake_lateness_ns > period_ns as i64)
            .map(|c| Stall {
                answers_seq: c.answers_seq,
                state_age_us: c.state_age_ns as f64 / 1e3,
                wake_lateness_us: c.wake_lateness_ns as f64 / 1e3,
            })
    }
}

/// The bound of the restart tests: the first law command answers one of the first five states.
const RESUME_STATES: u64 = 5;

/// How a run of restarts resumed: see [`Resumed::of`].
#[derive(Debug)]
struct Resumed {
    n: usize,
    /// How many answered one of the first [`RESUME_STATES`] states with their first law command.
    within: usize,
    /// The others that measured a stall: (index, the stall).
    late: Vec<(u64, Stall)>,
    /// The others, which measured none: (index, their commands up to the first law one).
    unexplained: Vec<(u64, Vec<CommandSent>)>,
}

impl Resumed {
    /// The late ones, each with its index and the stall it measured.
    fn late_ones(&self) -> String {
        let each: Vec<String> = self
            .late
            .iter()
            .map(|(k, st)| format!("{k} ({st})"))
            .collect();
        format!("[{}]", each.join("; "))
    }

    /// Of `beginnings`, with `index` the number of states before the one a first law command
    /// answers.
    fn of(beginnings: &[Beginning], index: impl Fn(&Beginning) -> u64, period_ns: u64) -> Self {
        let mut r = Resumed {
            n: beginnings.len(),
            within: 0,
            late: Vec::new(),
            unexplained: Vec::new(),
        };
        for b in beginnings {
            let k = index(b);
            if k < RESUME_STATES {
                r.within += 1;
            } else if let Some(stall) = b.stall(period_ns) {
                r.late.push((k, stall));
            } else {
                r.unexplained.push((k, b.commands.clone()));
            }
        }
        r
    }

    /// Every late one measured a stall (a VM stall delays any controller; without one, a late
    /// resume is the controller's own fault), and at least three in four are within the bound
    /// (a count, not a max: these machines stall for 2–10 ms now and then).
    fn assert(&self, what: &str) {
        assert!(
            self.unexplained.is_empty(),
            "{what}: resumed after more than {RESUME_STATES} states with no stall measured \
             (index, commands up to the first law one): {:?}",
            self.unexplained
        );
        assert!(
            self.within * 4 >= self.n * 3,
            "{what}: only {}/{} within {RESUME_STATES} states; late ones: {}",
            self.within,
            self.n,
            self.late_ones()
        );
    }
}

const SAFE_FLAGS: u32 = WheelTorqueCommand::STALE_INPUT
    | WheelTorqueCommand::INVALID_INPUT
    | WheelTorqueCommand::LEAVING;

/// A law command: not one of the safe outputs, nor the hold of a held, stopping or faulted
/// instance.
fn is_law(flags: u32, mode: u32) -> bool {
    flags & SAFE_FLAGS == 0
        && mode != ControlMode::Hold as u32
        && mode != ControlMode::SafeStop as u32
}

/// Polls a controller's recording until its first law command is in a complete chunk (SIGKILL
/// keeps what was flushed; a chunk closes within about a second of log time).
fn wait_beginning(p: &Path) -> Beginning {
    poll(Duration::from_millis(100), || {
        read_file(p).ok().and_then(|r| Beginning::of(&r, None))
    })
    .unwrap_or_else(|| panic!("no law command in {} after 20 s", p.display()))
}

// ---------------------------------------------------------------------------------------------
// 1. The plant killed and restarted.

/// Every plant but the last dies by SIGKILL (a crash) and the next one starts at once, as
/// systemd's `Restart=` starts it, under one controller that runs throughout, with
/// `resume_after_restart = true` (the unattended choice; by default the instance is held after a
/// plant restart: `by_default_a_restart_nobody_asked_for_holds_the_robot_until_resume`); the last
/// is stopped by SIGTERM, after which the controller waits for the next plant until its own
/// SIGTERM. Each new plant (a new incarnation) is under control from its first states, and the
/// dead plants leave nothing behind in iceoryx2.
#[test]
fn with_resume_after_restart_a_restarted_plant_is_under_control_within_five_periods_of_its_first_sample(
) {
    let _one = daemons();
    let kills = restarts();
    let dir = temp_dir("restart-plant");
    let inst = instance();
    let cfg = config("dynamic-adaptive.toml");
    let rec_path = dir.join("controller.mcap");
    let mut controller = spawn_recorded_with(
        "rtdrive-controller",
        &cfg,
        &inst,
        &rec_path,
        &dir,
        &RESUME_AFTER_RESTART,
    );
    wait_status(&inst, "the controller", |_| true);
    // The plants are watched through the test's own node, which lives throughout: a client
    // process per look would leave its connections to be cleaned up while the files are counted.
    let mut watch = Watch::new(&inst);
    let plants = kills + 1;
    let mut files = Vec::new();
    for i in 0..plants {
        let out = dir.join(format!("plant-{i}"));
        std::fs::create_dir_all(&out).unwrap();
        let mut plant = spawn_daemon("rtdrive-plant", &cfg, &inst, &REALTIME, &out);
        let pid = plant.0.id();
        watch.wait_plant("the new plant under control", |p| {
            p.pid == pid && p.commands > SETTLE_PERIODS
        });
        // After the first restart and after the last: the dead plants' nodes are cleaned up by
        // the next one's start.
        if i == 1 {
            files.push(IoxFiles::now());
        }
        if i == plants - 1 {
            files.push(IoxFiles::now());
        }
        if i + 1 < plants {
            signal(&plant.0, libc::SIGKILL);
            let _ = wait_exit(&mut plant.0);
        } else {
            signal(&plant.0, libc::SIGTERM);
            assert_exit_0(
                &mut plant.0,
                "the last plant",
                &out.join("rtdrive-plant.log"),
            );
        }
    }
    // The last plant stopped before its run was over: the controller waits for the next one.
    std::thread::sleep(Duration::from_millis(200));
    assert!(
        controller.0.try_wait().unwrap().is_none(),
        "the controller ended with a plant stopped by a signal:\n{}",
        log_tail(&dir.join("rtdrive-controller.log"))
    );
    signal(&controller.0, libc::SIGTERM);
    assert_exit_0(
        &mut controller.0,
        "the controller at its SIGTERM",
        &dir.join("rtdrive-controller.log"),
    );
    let last = json_file(&dir.join(format!("plant-{}/plant.json", plants - 1)));
    let last_first_tick = last["counters"]["first_command_tick"].as_u64();

    // The controller's view of every restart, and per plant incarnation its first law command
    // (not a safe output): it answers one of that plant's first five states.
    let rec = recording(&rec_path);
    let restarts_seen: Vec<u64> = rec
        .of(Topic::ControllerEvent)
        .filter_map(|m| match &m.record {
            Record::ControllerEvent(e) if e.event_kind() == EventKind::PlantRestarted => {
                Some(e.seq)
            }
            _ => None,
        })
        .collect();
    let mut incarnations = Vec::new();
    for m in rec.of(Topic::Command) {
        if let Record::Command(cmd) = &m.record {
            if !incarnations.contains(&cmd.incarnation) {
                incarnations.push(cmd.incarnation);
            }
        }
    }
    let beginnings: Vec<Beginning> = incarnations
        .iter()
        .filter_map(|&i| Beginning::of(&rec, Some(i)))
        .collect();
    assert_eq!(
        beginnings.len(),
        plants,
        "a law command for every plant: {incarnations:?}"
    );
    let period_ns = watch.last.unwrap().period_ns;
    // Counted from the new plant's first state, seq 0.
    let resumed = Resumed::of(&beginnings, |b| b.law().answers_seq, period_ns);
    let (within, late) = (resumed.within, resumed.late_ones());
    let max_seq = beginnings.iter().map(|b| b.law().answers_seq).max();
    let report = json_file(&dir.join("controller.json"));
    let (before, after) = (files[0].counts(), files[1].counts());
    summary!(
        "plant kill -9 x{kills}: restarts seen {}/{kills}, first law command answering one of the plant's \
         first {RESUME_STATES} states {within}/{plants} plants, the others (seq, the stall they measured) \
         {late}, max first law command at seq {max_seq:?}, last plant's first commanded tick \
         {last_first_tick:?}, iceoryx2 files after the first restart {} after the last {}, /dev/shm {} and {}",
        restarts_seen.len(),
        before.0,
        after.0,
        before.1,
        after.1
    );
    // The plant's own view of the last one: the first period it applied a command to.
    let last_stall = beginnings.last().unwrap().stall(period_ns);
    assert!(
        last_first_tick.is_some_and(|t| t <= RESUME_STATES) || last_stall.is_some(),
        "the last plant's first commanded period ended at tick {last_first_tick:?}: {}",
        last["counters"]
    );
    assert_eq!(restarts_seen.len(), kills, "{restarts_seen:?}");
    resumed.assert("plant restarts");
    assert_eq!(
        report["counters"]["plant_restarts"].as_u64(),
        Some(kills as u64),
        "{}",
        report["counters"]
    );
    assert_eq!(
        before,
        after,
        "iceoryx2 files changed over {kills} plant restarts: {}",
        files[0].diff(&files[1])
    );
}

// ---------------------------------------------------------------------------------------------
// 2. The controller killed and restarted.

/// One plant runs throughout; every controller but the last dies by SIGKILL and the next starts
/// once the plant has noticed, with `resume_after_restart = true` (the unattended choice; by
/// default a restarted controller is held: `a_hold_survives_every_controller_kill_and_restart_…`).
/// While no controller runs, the plant's watchdog zeroes the input after exactly
/// `watchdog_periods` missing periods; each new controller's first law command answers one of
/// the first five states it took (its very first command is the law's too, unless the first
/// state it took was already stale: then the safe zero, as the rules say).
///
/// The robot is one with drive limits (6.3 in SI units, 10 N·m a wheel): it coasts while no
/// controller runs, and a new controller meets the error that built up meanwhile. The paper's
/// 6.2 run in its own units has no limits, and a new controller's unclamped answer to that
/// error can drive the sampled loop to divergence, which ends the plant's run (1 of 14 runs
/// here).
#[test]
fn each_killed_controller_trips_the_plant_watchdog_and_with_resume_after_restart_each_restarted_one_controls_from_its_first_states(
) {
    let _one = daemons();
    let kills = restarts();
    let wp = watchdog_periods();
    let dir = temp_dir("restart-controller");
    let inst = instance();
    let cfg = config("dynamic-actuator-adaptive-si.toml");
    let rec_of = |i: usize| dir.join(format!("controller-{i}.mcap"));
    let out_of = |i: usize| dir.join(format!("controller-{i}"));
    let start_controller = |i: usize| {
        let out = out_of(i);
        std::fs::create_dir_all(&out).unwrap();
        let rec = rec_of(i);
        spawn_recorded_with(
            "rtdrive-controller",
            &cfg,
            &inst,
            &rec,
            &out,
            &RESUME_AFTER_RESTART,
        )
    };
    let mut controller = start_controller(0);
    wait_status(&inst, "the controller", |_| true);
    let plant_dir = dir.join("plant");
    std::fs::create_dir_all(&plant_dir).unwrap();
    let plant_rec = dir.join("plant.mcap");
    let mut plant = spawn_recorded("rtdrive-plant", &cfg, &inst, &plant_rec, &plant_dir);
    let mut watch = Watch::new(&inst);
    watch.wait_plant("the plant under control", |p| p.commands > SETTLE_PERIODS);
    let mut files = Vec::new();
    let mut answers = Vec::new();
    for i in 0..kills {
        answers.push(wait_beginning(&rec_of(i)));
        let killed_at = now_ns();
        signal(&controller.0, libc::SIGKILL);
        let _ = wait_exit(&mut controller.0);
        // The plant noticed: a status made after the kill says its watchdog zeroes the input;
        // then it runs on without a controller for a while.
        let zeroing = watch.wait_plant("the plant's watchdog", |p| {
            p.t_ns > killed_at && p.flags & WATCHDOG_ACTIVE != 0
        });
        watch.wait_plant("zeroed periods", |p| {
            p.ticks >= zeroing.ticks + 100 && p.flags & WATCHDOG_ACTIVE != 0
        });
        controller = start_controller(i + 1);
        let restarted_at = now_ns();
        let back = watch.wait_plant("fresh commands again", |p| {
            p.t_ns > restarted_at && p.flags & WATCHDOG_ACTIVE == 0
        });
        watch.wait_plant("the new controller in control", |p| {
            p.commands > back.commands + SETTLE_PERIODS
        });
        if i == 0 {
            files.push(IoxFiles::now());
        }
    }
    files.push(IoxFiles::now());
    answers.push(wait_beginning(&rec_of(kills)));
    signal(&controller.0, libc::SIGTERM);
    assert_exit_0(
        &mut controller.0,
        "the last controller",
        &out_of(kills).join("rtdrive-controller.log"),
    );
    signal(&plant.0, libc::SIGTERM);
    assert_exit_0(
        &mut plant.0,
        "the plant",
        &plant_dir.join("rtdrive-plant.log"),
    );

    let report = json_file(&plant_dir.join("plant.json"));
    let c = &report["counters"];
    let trips = c["watchdog_trips"].as_u64().unwrap();
    let ticks = plant_ticks(&recording(&plant_rec));
    let runs = missing_runs(&ticks);
    // The kills: runs of at least 100 zeroed periods that fresh commands ended. Noise (a stall of
    // a few ms) zeroes a few periods at most; the final run, after the last controller's LEAVING
    // command, never ends.
    let kill_runs: Vec<&MissingRun> = runs
        .iter()
        .filter(|r| r.closed && r.zeroed >= 100)
        .collect();
    let kill_runs_ok = kill_runs.iter().filter(|r| r.zeroed_within(wp)).count();
    let all_ok = runs.iter().filter(|r| r.zeroed_within(wp)).count();
    // Its first command is the law's unless the first state it took was already stale (a stall
    // of the new process): then the safe zero, and the law from the next fresh state.
    let n = answers.len();
    let first_law = answers
        .iter()
        .filter(|b| is_law(b.first().flags, b.first().mode))
        .count();
    let max_index = answers.iter().map(Beginning::law_index).max().unwrap_or(0);
    let period_ns = watch.last.unwrap().period_ns;
    let resumed = Resumed::of(&answers, Beginning::law_index, period_ns);
    let (law_ok, late) = (resumed.within, resumed.late_ones());
    let (before, after) = (files[0].counts(), files[1].counts());
    summary!(
        "controller kill -9 x{kills}: watchdog trips {trips} (kills {} + leaving/noise {}), zeroed within \
         watchdog ({wp} periods) {kill_runs_ok}/{kills} kills and {all_ok}/{} missing runs, each new \
         controller's first law command answering one of the first {RESUME_STATES} states it took \
         {law_ok}/{n}, the others (index, the stall they measured) {late} (max index {max_index}; \
         its very first command the law's {first_law}/{n}), iceoryx2 files \
         after the first restart {} after the last {}, /dev/shm {} and {}",
        kill_runs.len(),
        trips.saturating_sub(kill_runs.len() as u64),
        runs.len(),
        before.0,
        after.0,
        before.1,
        after.1
    );
    assert_eq!(
        kill_runs.len(),
        kills,
        "one long zeroed run per kill: {runs:?}"
    );
    assert!(trips >= kills as u64, "{c}");
    assert_eq!(
        all_ok,
        runs.len(),
        "every run of missing commands zeroes the input after {wp} periods: {runs:?}"
    );
    assert_eq!(
        c["controller_left"], 1,
        "the last controller's LEAVING: {c}"
    );
    assert_plant_invariants(c);
    resumed.assert("controller restarts");
    let last = json_file(&out_of(kills).join("controller.json"));
    assert_eq!(last["ended_by"], "signal");
    assert_eq!(
        before,
        after,
        "iceoryx2 files changed over {kills} controller restarts: {}",
        files[0].diff(&files[1])
    );
}

/// Where a foreign command publisher's commands start (`seq`): no controller's reach it in a test.
const FOREIGN_SEQ0: u64 = 1 << 50;

/// The crash of the field report: the controller SIGKILLed and, at once, a foreign process
/// publishing the largest push the limits allow, answering the plant's newest state with its
/// incarnation copied: on the documented command service (`telemetry/command`) and on the dead
/// controller's own real-time service (its name read from `pairing.json`), stamped with no
/// origin, a random one and — 50 ms after the kill — the dead controller's pairing itself. The
/// plant applies none of it (its recording names the command of every period), the robot does
/// not speed up, and a controller started while the foreign process goes on holds its services
/// at once (no `ExceedsMaxSupportedPublishers`) and is obeyed within a second.
#[test]
fn a_foreign_command_publisher_after_a_controller_crash_gets_nothing_applied_and_the_restarted_controller_its_place_at_once(
) {
    let _one = daemons();
    let dir = temp_dir("foreign-after-crash");
    let inst = instance();
    let cfg = config("tracking-bounded-torque.toml");
    let setup = rtdrive_config::load_with_overrides(&cfg, &["duration_s=600"])
        .unwrap()
        .setup;
    let push = setup.limits.tau_v_max.unwrap_or(50.0);
    let out_of = |i: usize| dir.join(format!("controller-{i}"));
    let start_controller = |i: usize| {
        std::fs::create_dir_all(out_of(i)).unwrap();
        spawn_daemon(
            "rtdrive-controller",
            &cfg,
            &inst,
            &[&REALTIME[..], &RESUME_AFTER_RESTART[..]].concat(),
            &out_of(i),
        )
    };
    let mut controller = start_controller(0);
    wait_status(&inst, "the controller", |_| true);
    let plant_rec = dir.join("plant.mcap");
    let mut plant = spawn_recorded("rtdrive-plant", &cfg, &inst, &plant_rec, &dir);
    let mut watch = Watch::new(&inst);
    watch.wait_plant("the plant under control", |p| p.commands > 300);
    let (dead_rt, dead) = watch.controller_pairing();

    let stop = Arc::new(AtomicBool::new(false));
    let killed = Arc::new(AtomicBool::new(false));
    let foreign = {
        let (ipc, stop, killed) = (watch.ipc.clone(), Arc::clone(&stop), Arc::clone(&killed));
        std::thread::spawn(move || {
            let node = open_node(&ipc, &format!("rtdrive-bench-{}-foreign", ipc.instance)).unwrap();
            let mut states = StateSubscriber::create(&node, &ipc).unwrap();
            let documented = CommandPublisher::create(&node, &ipc).unwrap();
            let mut on_dead: Option<CommandPublisher> = None;
            let (mut sent, mut refused_slot, mut seq) = (0u64, 0u64, FOREIGN_SEQ0);
            let mut rng = Rng::new(seed() ^ 0xf0_4e16);
            let mut killed_at = None;
            let mut max_speed = 0.0f64;
            while !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_micros(500));
                if killed_at.is_none() && killed.load(Ordering::Acquire) {
                    killed_at = Some(Instant::now());
                }
                let Some(at) = killed_at else { continue };
                if on_dead.is_none() {
                    match CommandPublisher::create(&node, &dead_rt) {
                        Ok(p) => on_dead = Some(p),
                        Err(_) => refused_slot += 1,
                    }
                }
                let Ok(Some(s)) = states.take_latest() else {
                    continue;
                };
                max_speed = max_speed.max(s.v.abs());
                seq += 1;
                let origin = if at.elapsed() > Duration::from_millis(50) && seq % 2 == 0 {
                    dead.0
                } else if seq % 3 == 0 {
                    rng.next_u64()
                } else {
                    0
                };
                let now = now_ns();
                let c = WheelTorqueCommand {
                    seq,
                    answers_seq: s.seq,
                    t_release_ns: now,
                    t_publish_ns: now,
                    u: [push, 0.0],
                    kind: CommandKind::ForceMoment as u32,
                    mode: ControlMode::Track as u32,
                    flags: 0,
                    incarnation: s.incarnation,
                    origin,
                };
                for p in std::iter::once(&documented).chain(on_dead.as_ref()) {
                    if p.publish_and_notify(&c).is_ok() {
                        sent += 1;
                    }
                }
            }
            (sent, refused_slot, on_dead.is_some(), max_speed)
        })
    };
    let speed_before = watch.wait_plant("a status", |_| true);
    let _ = speed_before;
    signal(&controller.0, libc::SIGKILL);
    killed.store(true, Ordering::Release);
    let _ = wait_exit(&mut controller.0);
    let killed_ns = now_ns();
    // The foreign process has the field to itself for a second.
    std::thread::sleep(Duration::from_secs(1));
    let before_restart = watch.wait_plant("the plant without a controller", |p| {
        p.t_ns > killed_ns && p.flags & WATCHDOG_ACTIVE != 0
    });
    let mut controller = start_controller(1);
    let restarted = Instant::now();
    let back = watch.wait_plant("the restarted controller obeyed", |p| {
        p.commands > before_restart.commands && p.flags & WATCHDOG_ACTIVE == 0
    });
    let obeyed_after = restarted.elapsed();
    watch.wait_plant("the restarted controller in control", |p| {
        p.commands > back.commands + 500
    });
    stop.store(true, Ordering::Relaxed);
    let (sent, refused_slot, took_dead_slot, max_speed) = foreign.join().unwrap();
    signal(&controller.0, libc::SIGTERM);
    let log1 = out_of(1).join("rtdrive-controller.log");
    assert_exit_0(&mut controller.0, "the restarted controller", &log1);
    signal(&plant.0, libc::SIGTERM);
    assert_exit_0(&mut plant.0, "the plant", &dir.join("rtdrive-plant.log"));

    let log = std::fs::read_to_string(&log1).unwrap();
    assert!(
        !log.contains("ExceedsMaxSupportedPublishers") && !log.contains("error"),
        "the restarted controller was kept out:\n{log}"
    );
    let ticks = plant_ticks(&recording(&plant_rec));
    let foreign_applied = ticks
        .iter()
        .filter(|t| t.fresh && t.command_seq >= FOREIGN_SEQ0)
        .count();
    let report = json_file(&dir.join("plant.json"));
    let c = &report["counters"];
    summary!(
        "foreign commands after a controller crash: {sent} sent ({} the dead controller's slot \
         taken, {refused_slot} refused), {foreign_applied} applied, {} refused as of another \
         origin; the robot's speed at most {max_speed:.3} m/s; the restarted controller obeyed \
         {:.0} ms after its start",
        if took_dead_slot { "with" } else { "without" },
        c["other_origin_commands"],
        obeyed_after.as_secs_f64() * 1e3
    );
    assert!(sent > 500, "the foreign process published: {sent}");
    assert_eq!(foreign_applied, 0, "foreign commands applied: {c}");
    assert!(
        c["other_origin_commands"].as_u64().unwrap_or(0) > 0 || !took_dead_slot,
        "{c}"
    );
    assert!(
        obeyed_after < Duration::from_secs(5),
        "the restarted controller was obeyed only after {obeyed_after:?}"
    );
    assert!(max_speed < 2.0, "the robot sped up to {max_speed} m/s");
}

/// Two foreign publishers flood the setpoint service with goals, each as fast as a 1 ms burst
/// of 10 allows (~10 kHz), for 3 s of a 1 kHz run; the operator's `stop --hold` and `resume`
/// are sent in the middle of it. The controller's setpoint thread takes each publisher's
/// targets at most at `controller.setpoint_rate_hz` (100 Hz), counts the rest superseded, logs
/// the flood once a second, and the operator's commands go through: the status says
/// `stopping`, then `active`. The plant gets a command every period.
#[test]
fn a_setpoint_flood_is_taken_at_the_configured_rate_logged_once_a_second_and_the_operator_still_stops_and_resumes(
) {
    let _one = daemons();
    let dir = temp_dir("setpoint-flood");
    let inst = instance();
    let cfg = config("dynamic-adaptive.toml");
    let mut controller = spawn_daemon("rtdrive-controller", &cfg, &inst, &REALTIME, &dir);
    wait_status(&inst, "the controller", |_| true);
    let mut plant = spawn_daemon("rtdrive-plant", &cfg, &inst, &REALTIME, &dir);
    let mut watch = Watch::new(&inst);
    watch.wait_plant("the plant under control", |p| p.commands > SETTLE_PERIODS);
    operator(&["resume"], &inst);
    wait_status(&inst, "active", |s| s["operating_state"] == "active");

    const PUBLISHERS: usize = 2;
    let stop = Arc::new(AtomicBool::new(false));
    let flooders: Vec<_> = (0..PUBLISHERS)
        .map(|i| {
            let (ipc, stop) = (watch.ipc.clone(), Arc::clone(&stop));
            std::thread::spawn(move || {
                let node =
                    open_node(&ipc, &format!("rtdrive-bench-{}-flood{i}", ipc.instance)).unwrap();
                let p = rtdrive_ipc::SetpointPublisher::create(&node, &ipc).unwrap();
                let (start, mut sent) = (Instant::now(), 0u64);
                while !stop.load(Ordering::Relaxed) {
                    for _ in 0..10 {
                        sent += 1;
                        let mut sp = rtdrive_ipc::Setpoint::new(rtdrive_ipc::SetpointKind::Goal);
                        sp.seq = sent;
                        if p.publish(&sp).is_err() {
                            sent -= 1;
                        }
                    }
                    std::thread::sleep(Duration::from_millis(1));
                }
                (sent, start.elapsed())
            })
        })
        .collect();
    std::thread::sleep(Duration::from_millis(1000));
    operator(&["stop", "--hold"], &inst);
    // The controlled stop of a moving robot takes its time: stopping is the stop taken.
    let held = wait_status(&inst, "stopping during the flood", |s| {
        s["operating_state"] == "stopping" || s["operating_state"] == "held"
    });
    operator(&["resume"], &inst);
    let resumed = wait_status(&inst, "active during the flood", |s| {
        s["operating_state"] == "active"
    });
    std::thread::sleep(Duration::from_millis(1500));
    stop.store(true, Ordering::Relaxed);
    let flooded: Vec<(u64, Duration)> = flooders.into_iter().map(|t| t.join().unwrap()).collect();
    std::thread::sleep(Duration::from_millis(300));
    signal(&controller.0, libc::SIGTERM);
    let log_path = dir.join("rtdrive-controller.log");
    assert_exit_0(&mut controller.0, "the controller", &log_path);
    signal(&plant.0, libc::SIGTERM);
    assert_exit_0(&mut plant.0, "the plant", &dir.join("rtdrive-plant.log"));

    let report = json_file(&dir.join("controller.json"));
    let t = &report["setpoint_thread"];
    let feed = &t["feed"];
    let n = |v: &Value, k: &str| v[k].as_u64().unwrap_or_else(|| panic!("{k}: {t}"));
    let sent: u64 = flooded.iter().map(|f| f.0).sum();
    let longest = flooded.iter().map(|f| f.1).max().unwrap();
    let log = std::fs::read_to_string(&log_path).unwrap();
    let flood_lines = log.matches("warning: setpoint flood").count();
    let rate_hz = 100.0;
    // Each publisher's targets at most once per 1/rate, over the flood and the run before it
    // (the operator's commands are not targets).
    let bound = PUBLISHERS as f64 * (longest.as_secs_f64() * rate_hz + 2.0);
    let p = &json_file(&dir.join("plant.json"))["counters"];
    summary!(
        "setpoint flood: {sent} goals from {PUBLISHERS} publishers in {:.2} s ({:.0}/s each), {} \
         received, {} taken (bound {bound:.0}), {} superseded, {} operator commands ({} dropped), \
         {} flood seconds, {flood_lines} log lines; stopping at plant tick {}, active again at {}",
        longest.as_secs_f64(),
        sent as f64 / PUBLISHERS as f64 / longest.as_secs_f64(),
        n(feed, "received"),
        n(feed, "targets_taken"),
        n(feed, "targets_superseded"),
        n(feed, "operator_commands"),
        n(feed, "operator_dropped"),
        n(t, "flood_seconds"),
        held["plant"]["ticks"],
        resumed["plant"]["ticks"]
    );
    assert!(
        sent as f64 > PUBLISHERS as f64 * 2000.0 * longest.as_secs_f64(),
        "the flood was a flood: {sent} in {longest:?}"
    );
    assert!(n(feed, "targets_taken") as f64 <= bound, "{t}");
    assert!(n(feed, "targets_superseded") * 2 > sent, "{t}");
    assert!(
        n(feed, "operator_commands") >= 3,
        "resume, stop, resume: {t}"
    );
    assert_eq!(n(feed, "operator_dropped"), 0, "{t}");
    let seconds = longest.as_secs_f64();
    assert!(
        n(t, "flood_seconds") as f64 >= seconds - 1.5
            && n(t, "flood_seconds") as f64 <= seconds + 1.5,
        "a flood counted once a second over {seconds:.1} s: {t}"
    );
    assert_eq!(
        flood_lines as u64,
        n(t, "flood_seconds") * PUBLISHERS as u64,
        "one log line per flooding publisher and second:\n{log}"
    );
    assert_plant_invariants(p);
    assert_eq!(p["invalid_commands"], 0, "{p}");
}

// ---------------------------------------------------------------------------------------------
// 2b. A hold, and restarts nobody asked for.

/// The commands of a controller's recording, once at least `n` of them are in complete chunks
/// (a controller killed by SIGKILL keeps what it flushed).
fn recorded_commands(p: &Path, n: usize) -> Vec<CommandSent> {
    poll(Duration::from_millis(100), || {
        let rec = read_file(p).ok()?;
        let c: Vec<CommandSent> = rec
            .of(Topic::Command)
            .filter_map(|m| match &m.record {
                Record::Command(c) => Some(c.clone()),
                _ => None,
            })
            .collect();
        (c.len() >= n).then_some(c)
    })
    .unwrap_or_else(|| panic!("fewer than {n} commands in {} after 20 s", p.display()))
}

/// `rtdrive goal`, then `rtdrive stop --hold`, then the controller killed by SIGKILL (what a
/// crash or systemd's watchdog kill does) and started again at once, as its unit's `Restart=`
/// does, N times: every command of every restarted controller is the hold (no law command while
/// held), `rtdrive status --json` says `held`, and after `rtdrive resume` the law drives to the
/// goal given before the restarts (the status's goal distance is the distance to it, not to the
/// scenario's goal).
#[test]
fn a_hold_survives_every_controller_kill_and_restart_and_the_goal_given_before_is_the_goal_after() {
    let _one = daemons();
    let kills = restarts();
    let dir = temp_dir("hold-restart");
    let inst = instance();
    let cfg = config("dynamic-actuator-adaptive-si.toml");
    let rec_of = |i: usize| dir.join(format!("controller-{i}.mcap"));
    let start_controller = |i: usize| {
        let out = dir.join(format!("controller-{i}"));
        std::fs::create_dir_all(&out).unwrap();
        spawn_recorded("rtdrive-controller", &cfg, &inst, &rec_of(i), &out)
    };
    let mut controller = start_controller(0);
    wait_status(&inst, "the controller", |_| true);
    let plant_dir = dir.join("plant");
    std::fs::create_dir_all(&plant_dir).unwrap();
    let mut plant = spawn_recorded(
        "rtdrive-plant",
        &cfg,
        &inst,
        &dir.join("plant.mcap"),
        &plant_dir,
    );
    let mut watch = Watch::new(&inst);
    watch.wait_plant("the plant under control", |p| p.commands > SETTLE_PERIODS);
    const GOAL: (f64, f64) = (2.0, 3.0);
    operator(&["goal", "2", "3", "0"], &inst);
    let held = operator(&["stop", "--hold"], &inst);
    assert!(held.contains("held") || held.contains("stopping"), "{held}");
    let s = wait_status(&inst, "the hold", |s| {
        s["operating_state"] == "held" || s["operating_state"] == "stopping"
    });
    let mut law_commands = Vec::new();
    let mut held_status = 0;
    for i in 0..kills {
        signal(&controller.0, libc::SIGKILL);
        let _ = wait_exit(&mut controller.0);
        controller = start_controller(i + 1);
        let pid = controller.0.id();
        let status = wait_status(&inst, "the restarted controller", |s| {
            s["controller"]["pid"] == pid
        });
        held_status += usize::from(status["operating_state"] == "held");
        // It answers the plant, with the hold only.
        let sent = recorded_commands(&rec_of(i + 1), 50);
        law_commands.push(sent.iter().filter(|c| is_law(c.flags, c.mode)).count());
    }
    let clean = law_commands.iter().filter(|&&n| n == 0).count();
    let word = std::fs::read_to_string(
        rtdrive_edge::runtime::InstanceDir::of(&ipc(&inst))
            .path()
            .join("operator.json"),
    )
    .unwrap();
    // The operator's go: the law runs again, toward the goal given before the restarts.
    let resumed = operator(&["resume"], &inst);
    let last = kills;
    let sent = poll(Duration::from_millis(100), || {
        let c = recorded_commands(&rec_of(last), 1);
        (c.iter().filter(|c| is_law(c.flags, c.mode)).count() >= 50).then_some(c)
    })
    .expect("no law commands after rtdrive resume");
    signal(&controller.0, libc::SIGTERM);
    assert_exit_0(
        &mut controller.0,
        "the last controller",
        &dir.join(format!("controller-{last}/rtdrive-controller.log")),
    );
    signal(&plant.0, libc::SIGTERM);
    assert_exit_0(
        &mut plant.0,
        "the plant",
        &plant_dir.join("rtdrive-plant.log"),
    );
    // The status's goal distance after the resume, against the recorded state of the same
    // plant time: the distance to (2, 3), not to the scenario's goal at the origin.
    let rec = recording(&rec_of(last));
    let states: BTreeMap<u64, StateReceived> = rec
        .of(Topic::State)
        .filter_map(|m| match &m.record {
            Record::State(s) => Some((s.sim_time_s.to_bits(), s.clone())),
            _ => None,
        })
        .collect();
    let mut matched = 0;
    let mut worst: f64 = 0.0;
    for m in rec.of(Topic::ControllerStatus) {
        let Record::ControllerStatus(st) = &m.record else {
            continue;
        };
        if st.operating_state_name != "active" || !st.error_norm.is_finite() {
            continue;
        }
        if let Some(x) = states.get(&st.sim_time_s.to_bits()) {
            let to_goal = (x.x - GOAL.0).hypot(x.y - GOAL.1);
            worst = worst.max((st.error_norm - to_goal).abs());
            assert!(
                (st.error_norm - x.x.hypot(x.y)).abs() > 1e-3,
                "the law regulates to the scenario's goal: {st:?}"
            );
            matched += 1;
        }
    }
    let law_total = sent.iter().filter(|c| is_law(c.flags, c.mode)).count();
    summary!(
        "hold, controller kill -9 x{kills}: restarted controllers without a law command while held \
         {clean}/{kills} (law commands each {law_commands:?}), `status --json` held \
         {held_status}/{kills} (first: {}); after resume {law_total} law commands, goal distance \
         = distance to (2, 3) in {matched} statuses (worst {worst:.1e} m); kept word: {}",
        s["operating_state"],
        word.replace('\n', " ")
    );
    assert_eq!(clean, kills, "{law_commands:?}");
    assert_eq!(held_status, kills);
    assert!(resumed.contains("active"), "{resumed}");
    assert!(matched > 0, "no status after the resume matched a state");
    assert!(worst < 1e-9, "{worst}");
}

/// With the built-in settings, a plant killed and restarted (a crash, `Restart=`) leaves a
/// moving instance held: the restarted plant gets the hold, not the law, until `rtdrive
/// resume`; the same for a killed and restarted controller.
#[test]
fn by_default_a_restart_nobody_asked_for_holds_the_robot_until_resume() {
    let _one = daemons();
    let dir = temp_dir("default-held");
    let inst = instance();
    let cfg = config("dynamic-actuator-adaptive-si.toml");
    let rec = |name: &str| dir.join(format!("{name}.mcap"));
    let out = |name: &str| {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        d
    };
    let mut controller = spawn_recorded("rtdrive-controller", &cfg, &inst, &rec("c0"), &out("c0"));
    wait_status(&inst, "the controller", |_| true);
    let mut plant = spawn_recorded("rtdrive-plant", &cfg, &inst, &rec("p0"), &out("p0"));
    let mut watch = Watch::new(&inst);
    watch.wait_plant("the plant under control", |p| p.commands > SETTLE_PERIODS);
    // The plant crashes and its unit starts it again.
    signal(&plant.0, libc::SIGKILL);
    let _ = wait_exit(&mut plant.0);
    plant = spawn_recorded("rtdrive-plant", &cfg, &inst, &rec("p1"), &out("p1"));
    let pid = plant.0.id();
    let incarnation = watch
        .wait_plant("the new plant answered", |p| {
            p.pid == pid && p.commands > SETTLE_PERIODS
        })
        .incarnation;
    let s = wait_status(&inst, "held after the plant's restart", |s| {
        s["operating_state"] == "held"
    });
    assert_eq!(s["controller"]["state_reason"], "plant_restarted", "{s}");
    operator(&["resume"], &inst);
    let to_new = |c: &&CommandSent| c.incarnation == incarnation;
    let sent = poll(Duration::from_millis(100), || {
        let c = recorded_commands(&rec("c0"), 1);
        (c.iter()
            .filter(to_new)
            .filter(|c| is_law(c.flags, c.mode))
            .count()
            >= 20)
            .then_some(c)
    })
    .expect("no law command to the new plant after the resume");
    let new: Vec<&CommandSent> = sent.iter().filter(to_new).collect();
    let first_law = new.iter().position(|c| is_law(c.flags, c.mode)).unwrap();
    // The controller crashes and its unit starts it again.
    signal(&controller.0, libc::SIGKILL);
    let _ = wait_exit(&mut controller.0);
    controller = spawn_recorded("rtdrive-controller", &cfg, &inst, &rec("c1"), &out("c1"));
    let pid = controller.0.id();
    let s = wait_status(&inst, "the restarted controller", |s| {
        s["controller"]["pid"] == pid
    });
    assert_eq!(s["operating_state"], "held", "{s}");
    assert_eq!(
        s["controller"]["state_reason"], "unrequested_restart",
        "{s}"
    );
    let held = recorded_commands(&rec("c1"), 50);
    let law_held = held.iter().filter(|c| is_law(c.flags, c.mode)).count();
    operator(&["resume"], &inst);
    poll(Duration::from_millis(100), || {
        let c = recorded_commands(&rec("c1"), 1);
        (c.iter().filter(|c| is_law(c.flags, c.mode)).count() >= 20).then_some(())
    })
    .expect("no law command after resuming the restarted controller");
    signal(&controller.0, libc::SIGTERM);
    signal(&plant.0, libc::SIGTERM);
    assert_exit_0(
        &mut controller.0,
        "the controller",
        &out("c1").join("rtdrive-controller.log"),
    );
    assert_exit_0(
        &mut plant.0,
        "the plant",
        &out("p1").join("rtdrive-plant.log"),
    );
    let holds = new[..first_law]
        .iter()
        .filter(|c| c.mode == ControlMode::Hold as u32)
        .count();
    summary!(
        "restarts nobody asked for: after a plant kill, {first_law} commands to the new plant \
         before the resume ({holds} of them the hold, the rest the stale zero) and none of the \
         law; after a controller kill, held (unrequested_restart), law commands while held \
         {law_held} of {}",
        held.len()
    );
    assert!(
        holds > 100,
        "before the resume the hold reached the new plant ({holds} of {first_law})"
    );
    assert_eq!(law_held, 0);
}

// ---------------------------------------------------------------------------------------------
// 3. Stop signals.

/// A controller and a plant of `inst` on `cfg`, each with `--out` and `--record` under `dir`,
/// running until the plant has had `SETTLE_PERIODS` fresh commands.
struct Pair {
    controller: Spawned,
    plant: Spawned,
    dir: PathBuf,
    watch: Watch,
}

impl Pair {
    fn start(dir: &Path, inst: &str, cfg: &Path) -> Pair {
        let spawn = |name: &str, role: &str| {
            let out = dir.join(role);
            std::fs::create_dir_all(&out).unwrap();
            let rec = dir.join(format!("{role}.mcap"));
            spawn_recorded(name, cfg, inst, &rec, &out)
        };
        let controller = spawn("rtdrive-controller", "controller");
        wait_status(inst, "the controller", |_| true);
        let plant = spawn("rtdrive-plant", "plant");
        let mut watch = Watch::new(inst);
        watch.wait_plant("the plant under control", |p| p.commands > SETTLE_PERIODS);
        Pair {
            controller,
            plant,
            dir: dir.to_path_buf(),
            watch,
        }
    }

    /// Waits for the exit of `role` and asserts it is 0.
    fn assert_exit_0(&mut self, role: &str, what: &str) {
        let log = self.log(role);
        let child = match role {
            "controller" => &mut self.controller.0,
            _ => &mut self.plant.0,
        };
        assert_exit_0(child, what, &log);
    }

    fn log(&self, role: &str) -> PathBuf {
        self.dir.join(role).join(format!("rtdrive-{role}.log"))
    }

    fn report(&self, role: &str) -> Value {
        json_file(&self.dir.join(role).join(format!("{role}.json")))
    }

    fn recording(&self, role: &str) -> Recording {
        recording(&self.dir.join(format!("{role}.mcap")))
    }
}

/// The keys every report has, and its counters and histograms as objects.
fn assert_complete_report(r: &Value, role: &str) {
    for key in [
        "role",
        "pid",
        "instance",
        "clock",
        "rate_hz",
        "rt",
        "counters",
        "histograms",
    ] {
        assert!(!r[key].is_null(), "{role}.json lacks `{key}`: {r}");
    }
    assert_eq!(r["role"], role);
    assert!(
        r["counters"].is_object() && r["histograms"].is_object(),
        "{r}"
    );
}

/// The plant's counters add up as docs/runtime.md ("Reports") says: every period had a fresh
/// command or was missing one; the grid's ticks and the skipped ones make up the periods and
/// tick 0.
fn assert_plant_invariants(c: &Value) {
    let n = |k: &str| c[k].as_u64().unwrap_or_else(|| panic!("counter {k}: {c}"));
    assert_eq!(n("commands") + n("missing_commands"), n("periods"), "{c}");
    assert_eq!(n("ticks") + n("skipped_ticks"), n("periods") + 1, "{c}");
}

/// Every command the plant received is counted once more, as applied, superseded, late,
/// invalid or the controller's leaving one (`rtdrive_loop::plant::Counters`); the difference
/// otherwise.
fn received_accounted(c: &Value) -> Result<(), String> {
    let n = |k: &str| c[k].as_u64().unwrap_or(0);
    let counted = n("commands")
        + n("superseded_commands")
        + n("late_commands")
        + n("invalid_commands")
        + n("controller_left");
    if counted == n("commands_received") {
        Ok(())
    } else {
        Err(format!(
            "{} commands received, {counted} counted as applied + superseded + late + invalid + \
             controller_left: {c}",
            n("commands_received")
        ))
    }
}

/// SIGTERM, SIGINT and SIGHUP to the controller and to the plant (six runs): exit 0 and a
/// complete report ending "signal"; the controller's last command, as the plant and any
/// subscriber see it, is the safe zero flagged LEAVING and the plant holds zero from then on;
/// a signalled plant ends its run with a final state, which ends the controller's run too.
#[test]
fn sigterm_sigint_and_sighup_stop_each_daemon_with_exit_0_a_complete_report_and_a_safe_end() {
    let _one = daemons();
    let cfg = config("tracking-bounded-torque.toml");
    let signals = [
        (libc::SIGTERM, "SIGTERM"),
        (libc::SIGINT, "SIGINT"),
        (libc::SIGHUP, "SIGHUP"),
    ];
    let (mut exits, mut reports, mut leaving, mut held_zero, mut plant_ends) = (0, 0, 0, 0, 0);
    let setup = rtdrive_config::load(&cfg).unwrap().setup;
    let mut zero_periods = Vec::new();
    let mut stop_distances = Vec::new();
    let mut unaccounted = Vec::new();
    for (sig, name) in signals {
        // The controller signalled.
        let inst = instance();
        let mut pair = Pair::start(&temp_dir(&format!("signal-controller-{name}")), &inst, &cfg);
        let mut commands = pair.watch.commands();
        signal(&pair.controller.0, sig);
        pair.assert_exit_0("controller", name);
        let seen = commands.take_latest().unwrap();
        let report = pair.report("controller");
        assert_complete_report(&report, "controller");
        assert_eq!(report["ended_by"], "signal", "{name}");
        let last = seen.unwrap_or_else(|| panic!("{name}: no command seen"));
        assert!(last.has(WheelTorqueCommand::LEAVING), "{name}: {last:?}");
        assert_eq!(last.u, [0.0, 0.0], "{name}: {last:?}");
        assert_eq!(last.control_mode(), Ok(ControlMode::SafeStop), "{name}");
        signal(&pair.plant.0, libc::SIGTERM);
        pair.assert_exit_0("plant", "the plant");
        let plant = pair.report("plant");
        assert_eq!(plant["counters"]["controller_left"], 1, "{name}: {plant}");
        assert_plant_invariants(&plant["counters"]);
        if let Err(e) = received_accounted(&plant["counters"]) {
            unaccounted.push(format!("{name} to the controller: {e}"));
        }
        let rec = pair.recording("controller");
        let sent: Vec<&CommandSent> = rec
            .of(Topic::Command)
            .filter_map(|m| match &m.record {
                Record::Command(c) => Some(c),
                _ => None,
            })
            .collect();
        let n_leaving = sent
            .iter()
            .filter(|c| c.flags & WheelTorqueCommand::LEAVING != 0)
            .count();
        assert_eq!(n_leaving, 1, "{name}: exactly one LEAVING command");
        assert!(
            sent.last()
                .is_some_and(|c| c.flags & WheelTorqueCommand::LEAVING != 0),
            "{name}: the recording's last command is the LEAVING one"
        );
        // From the LEAVING command on, the plant stops the robot under control (its own
        // stop, not the controller's zero): the stop begins within two periods of the last
        // fresh command, and the robot comes to rest within the `[motion]` bound before the
        // plant lets go.
        let ticks = plant_ticks(&pair.recording("plant"));
        let last_fresh = ticks.iter().rposition(|t| t.fresh).unwrap();
        let after = &ticks[last_fresh + 1..];
        let stop = &plant["stop"];
        let began = stop["began_tick"].as_u64().unwrap_or(u64::MAX);
        let v0 = stop["v0"].as_f64().unwrap_or(f64::NAN);
        let bound = 1.1 * (setup.motion.linear.stop_distance(v0) + 2.0 * v0.abs() / setup.rate_hz);
        let travelled = stop["travelled_m"].as_f64().unwrap_or(f64::INFINITY);
        assert!(
            stop["cause"] == "controller_left"
                && began <= ticks[last_fresh].tick + 2
                && stop["at_rest"] == true
                && travelled <= bound,
            "{name}: the plant's stop after LEAVING: {stop} (last fresh command at tick {}, \
             bound {bound} m)",
            ticks[last_fresh].tick
        );
        stop_distances.push(format!(
            "{v0:.2} m/s -> {travelled:.3} m (bound {bound:.3})"
        ));
        zero_periods.push(after.len());
        exits += 2;
        reports += 1;
        leaving += 1;
        held_zero += 1;

        // The plant signalled.
        let inst = instance();
        let mut pair = Pair::start(&temp_dir(&format!("signal-plant-{name}")), &inst, &cfg);
        signal(&pair.plant.0, sig);
        pair.assert_exit_0("plant", name);
        let report = pair.report("plant");
        assert_complete_report(&report, "plant");
        assert_eq!(report["end"], "signal", "{name}: {report}");
        assert_plant_invariants(&report["counters"]);
        if let Err(e) = received_accounted(&report["counters"]) {
            unaccounted.push(format!("{name} to the plant: {e}"));
        }
        let ended = pair
            .recording("plant")
            .of(Topic::PlantEvent)
            .filter_map(|m| match &m.record {
                Record::PlantEvent(e) if e.event_kind() == EventKind::RunEnded => {
                    Some(e.reason.clone())
                }
                _ => None,
            })
            .collect::<Vec<_>>();
        assert_eq!(ended, ["signal"], "{name}: the plant's run-ended events");
        // Its final state says the plant stops before its run is over (END_OF_RUN and
        // STOPPED_EARLY): the controller waits for the next plant, until its own signal.
        std::thread::sleep(Duration::from_millis(300));
        assert!(
            pair.controller.0.try_wait().unwrap().is_none(),
            "{name}: the controller ended with the plant"
        );
        signal(&pair.controller.0, libc::SIGTERM);
        pair.assert_exit_0("controller", "the controller after the plant's end");
        let c = pair.report("controller");
        assert_eq!(c["ended_by"], "signal");
        let left = pair
            .recording("controller")
            .of(Topic::ControllerEvent)
            .filter(|m| {
                matches!(&m.record, Record::ControllerEvent(e)
                    if e.event_kind() == EventKind::PlantLeft && e.reason == "stopped early")
            })
            .count();
        assert_eq!(left, 1, "{name}: the controller saw the plant leave");
        exits += 2;
        reports += 1;
        plant_ends += 1;
    }
    summary!(
        "signals SIGTERM/SIGINT/SIGHUP x controller, plant: exit 0 {exits}/12 daemons, reports complete \
         with ended_by signal {reports}/6, controller's last command LEAVING zero {leaving}/3, plant's \
         controlled stop at once and at rest within its bound {held_zero}/3 ({stop_distances:?}; \
         {zero_periods:?} periods until stopped), signalled plant ended \
         with a final state that left the controller waiting {plant_ends}/3, plant's received commands \
         all counted {}/6",
        6 - unaccounted.len()
    );
    assert!(unaccounted.is_empty(), "{}", unaccounted.join("\n"));
}

// ---------------------------------------------------------------------------------------------
// 4. Two starts at once.

/// Two controllers of one instance started at the same moment (each with its own `--out`), ten
/// times, and then two plants: exactly one runs; the other exits 1 naming the first one's pid and
/// writes nothing.
#[test]
fn of_two_daemons_started_at_once_on_one_instance_exactly_one_runs_and_the_other_exits_1_naming_it()
{
    let _one = daemons();
    let cfg = config("tracking-bounded-torque.toml");
    const ROUNDS: usize = 10;
    let mut problems = Vec::new();
    let mut tally = Vec::new();
    for (name, role, r) in [
        ("rtdrive-controller", "controller", Role::Controller),
        ("rtdrive-plant", "plant", Role::Plant),
    ] {
        let (mut one_ok, mut named_ok, mut empty_ok) = (0, 0, 0);
        for round in 0..ROUNDS {
            let inst = instance();
            let base = temp_dir(&format!("twins-{role}-{round}"));
            let outs = [base.join("a"), base.join("b")];
            let logs = [base.join("a.log"), base.join("b.log")];
            for o in &outs {
                std::fs::create_dir_all(o).unwrap();
            }
            // Spawned back to back, then waited for.
            let mut twins = [0, 1]
                .map(|k| spawn_daemon_logged(name, &cfg, &inst, &REALTIME, &outs[k], &logs[k]));
            let exited = poll(Duration::from_millis(10), || {
                let done: Vec<(usize, std::process::ExitStatus)> = (0..2)
                    .filter_map(|k| twins[k].0.try_wait().unwrap().map(|s| (k, s)))
                    .collect();
                (!done.is_empty()).then_some(done)
            })
            .unwrap_or_default();
            let what = format!("{role} round {round}");
            match exited.as_slice() {
                [(loser, status)] => {
                    let winner = 1 - loser;
                    let pid = twins[winner].0.id() as i32;
                    // The survivor runs: it is the instance's live `role`.
                    let _ = poll(Duration::from_millis(10), || {
                        let live = live_pid(&ipc(&inst), r).ok().flatten() == Some(pid);
                        (live || twins[winner].0.try_wait().unwrap().is_some()).then_some(())
                    });
                    let running = twins[winner].0.try_wait().unwrap().is_none()
                        && live_pid(&ipc(&inst), r).ok().flatten() == Some(pid);
                    if running && status.code() == Some(1) {
                        one_ok += 1;
                    } else {
                        problems.push(format!(
                            "{what}: the loser exited {status}, the survivor running: {running}\n{}",
                            log_tail(&logs[winner])
                        ));
                    }
                    let err = std::fs::read_to_string(&logs[*loser]).unwrap_or_default();
                    let expected =
                        format!("instance `{inst}` already has a running {role} (pid {pid})");
                    if err.contains(&expected) {
                        named_ok += 1;
                    } else {
                        problems.push(format!("{what}: expected `{expected}` in:\n{err}"));
                    }
                    let written: Vec<_> = std::fs::read_dir(&outs[*loser])
                        .unwrap()
                        .flatten()
                        .map(|e| e.file_name())
                        .collect();
                    if written.is_empty() {
                        empty_ok += 1;
                    } else {
                        problems.push(format!("{what}: the loser wrote {written:?}"));
                    }
                    signal(&twins[winner].0, libc::SIGTERM);
                    let status = wait_exit_logged(&mut twins[winner].0, &what, &logs[winner]);
                    if !status.success() {
                        problems.push(format!("{what}: the survivor exited {status}"));
                    }
                }
                [] => problems.push(format!(
                    "{what}: both are still running after 20 s\n{}\n{}",
                    log_tail(&logs[0]),
                    log_tail(&logs[1])
                )),
                both => problems.push(format!(
                    "{what}: both exited: {both:?}\n{}\n{}",
                    log_tail(&logs[0]),
                    log_tail(&logs[1])
                )),
            }
        }
        tally.push(format!(
            "{role}s one survivor {one_ok}/{ROUNDS}, loser exit 1 naming the survivor {named_ok}/{ROUNDS}, \
             loser --out empty {empty_ok}/{ROUNDS}"
        ));
    }
    summary!("two starts at once x{ROUNDS}: {}", tally.join("; "));
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

// ---------------------------------------------------------------------------------------------
// 5. SIGSTOP / SIGCONT.

/// A stopped plant (SIGSTOP) publishes nothing: the controller commands the safe zero on stale
/// state, and law commands come back after SIGCONT; both daemons then stop on SIGTERM with exit 0.
#[test]
fn a_stopped_plant_gets_zero_commands_on_stale_state_and_law_commands_after_sigcont() {
    let _one = daemons();
    let inst = instance();
    let cfg = config("tracking-bounded-torque.toml");
    let timing = rtdrive_config::load_service(None, &[] as &[&str])
        .unwrap()
        .timing(rtdrive_config::load(&cfg).unwrap().setup.rate_hz);
    let mut pair = Pair::start(&temp_dir("sigstop-plant"), &inst, &cfg);
    let mut commands = pair.watch.commands();
    let s = wait_status(&inst, "the controller's counters", |_| true);
    let stale_before = s["controller"]["stale"].as_u64().unwrap();
    let stopped_at = now_ns();
    signal(&pair.plant.0, libc::SIGSTOP);
    wait_status(&inst, "stale cycles", |s| {
        s["controller"]["stale"].as_u64().unwrap() > stale_before + SETTLE_PERIODS
    });
    // What the plant would find when it comes back.
    let seen = commands
        .take_latest()
        .unwrap()
        .expect("commands while stopped");
    let continued_at = now_ns();
    signal(&pair.plant.0, libc::SIGCONT);
    let back = pair
        .watch
        .wait_plant("the plant running again", |p| p.t_ns > continued_at);
    pair.watch.wait_plant("fresh commands again", |p| {
        p.commands > back.commands + SETTLE_PERIODS
    });
    signal(&pair.controller.0, libc::SIGTERM);
    pair.assert_exit_0("controller", "the controller");
    signal(&pair.plant.0, libc::SIGTERM);
    pair.assert_exit_0("plant", "the plant");
    let p = pair.report("plant")["counters"].clone();
    // Every command the controller made while the plant was stopped, judged by the cycle's own
    // clock once the last state published before the stop was too old (`max_state_age` and one
    // period after the stop), is the safe zero flagged stale; after SIGCONT the law runs again.
    let rec = pair.recording("controller");
    let sent: Vec<&CommandSent> = rec
        .of(Topic::Command)
        .filter_map(|m| match &m.record {
            Record::Command(c) => Some(c),
            _ => None,
        })
        .collect();
    // The stop counts from the last state taken before SIGCONT, not from the test's clock
    // reading before SIGSTOP: a test thread preempted between the two would let fresh states in.
    let last_state_before_stop = rec
        .of(Topic::State)
        .filter_map(|m| match &m.record {
            Record::State(s) if s.t_pub_ns < continued_at => Some(s.t_pub_ns),
            _ => None,
        })
        .max()
        .expect("states before the stop");
    assert!(last_state_before_stop >= stopped_at - timing.period_ns);
    let stale_from = last_state_before_stop + timing.max_state_age_ns + timing.period_ns;
    let during: Vec<&&CommandSent> = sent
        .iter()
        .filter(|c| c.clock_ns > stale_from && c.clock_ns < continued_at)
        .collect();
    let during_ok = during
        .iter()
        .filter(|c| c.flags & WheelTorqueCommand::STALE_INPUT != 0 && [c.u0, c.u1] == [0.0; 2])
        .count();
    let after: Vec<&&CommandSent> = sent.iter().filter(|c| c.clock_ns > continued_at).collect();
    let law_after = after.iter().filter(|c| is_law(c.flags, c.mode)).count();
    summary!(
        "SIGSTOP plant: commands while stopped {} of which stale zero {during_ok} (the newest as \
         the plant finds it: {:?} u {:?}), after SIGCONT {} of which law commands {law_after}, \
         plant skipped ticks {}, both exit 0 on SIGTERM, plant's received commands all counted {}",
        during.len(),
        seen.control_mode(),
        seen.u,
        after.len(),
        p["skipped_ticks"],
        received_accounted(&p).is_ok()
    );
    assert!(
        seen.has(WheelTorqueCommand::STALE_INPUT) && seen.u == [0.0, 0.0],
        "{seen:?}"
    );
    assert!(during.len() as u64 >= SETTLE_PERIODS, "{}", during.len());
    assert_eq!(
        during_ok,
        during.len(),
        "a command on stale state that is not the safe zero: {:?}",
        during
            .iter()
            .find(|c| c.flags & WheelTorqueCommand::STALE_INPUT == 0)
    );
    assert!(law_after > 0, "no law command after SIGCONT");
    assert!(
        p["skipped_ticks"].as_u64().unwrap() >= SETTLE_PERIODS,
        "the stopped plant skipped its ticks: {p}"
    );
    assert_plant_invariants(&p);
}

/// A stopped controller (SIGSTOP) answers nothing: the plant's watchdog zeroes the input after
/// its periods, and after SIGCONT the plant applies the controller's commands again; both daemons
/// then stop on SIGTERM with exit 0.
#[test]
fn a_stopped_controller_trips_the_plant_watchdog_and_is_obeyed_again_after_sigcont() {
    let _one = daemons();
    let inst = instance();
    let wp = watchdog_periods();
    let cfg = config("tracking-bounded-torque.toml");
    let mut pair = Pair::start(&temp_dir("sigstop-controller"), &inst, &cfg);
    let before = pair.watch.wait_plant("a status", |_| true);
    let stopped_at = now_ns();
    signal(&pair.controller.0, libc::SIGSTOP);
    let zeroing = pair.watch.wait_plant("the plant's watchdog", |p| {
        p.t_ns > stopped_at && p.flags & WATCHDOG_ACTIVE != 0
    });
    pair.watch.wait_plant("zeroed periods", |p| {
        p.ticks >= zeroing.ticks + SETTLE_PERIODS && p.flags & WATCHDOG_ACTIVE != 0
    });
    let continued_at = now_ns();
    signal(&pair.controller.0, libc::SIGCONT);
    let back = pair.watch.wait_plant("fresh commands again", |p| {
        p.t_ns > continued_at && p.flags & WATCHDOG_ACTIVE == 0
    });
    let obeyed = pair.watch.wait_plant("the controller in control", |p| {
        p.commands > back.commands + SETTLE_PERIODS
    });
    signal(&pair.controller.0, libc::SIGTERM);
    pair.assert_exit_0("controller", "the controller");
    signal(&pair.plant.0, libc::SIGTERM);
    pair.assert_exit_0("plant", "the plant");
    let p = pair.report("plant")["counters"].clone();
    let runs = missing_runs(&plant_ticks(&pair.recording("plant")));
    let stop_runs: Vec<&MissingRun> = runs
        .iter()
        .filter(|r| r.closed && r.zeroed >= SETTLE_PERIODS)
        .collect();
    summary!(
        "SIGSTOP controller: watchdog trips {} -> {} (plant status), zeroed periods {}, the stop's run (tick, held, zeroed) \
         {:?}, zeroed within watchdog ({wp} periods) {}/{} missing runs, commands applied after SIGCONT {}, \
         plant's received commands all counted {}",
        before.watchdog_trips,
        p["watchdog_trips"],
        p["watchdog_periods_zeroed"],
        stop_runs.first().map(|r| (r.first_tick, r.held, r.zeroed)),
        runs.iter().filter(|r| r.zeroed_within(wp)).count(),
        runs.len(),
        obeyed.commands - back.commands,
        received_accounted(&p).is_ok()
    );
    assert_eq!(
        stop_runs.len(),
        1,
        "one long zeroed run, the stop: {runs:?}"
    );
    assert!(
        runs.iter().all(|r| r.zeroed_within(wp)),
        "every run of missing commands zeroes the input after {wp} periods: {runs:?}"
    );
    assert!(zeroing.watchdog_trips > before.watchdog_trips);
    assert_plant_invariants(&p);
}

// ---------------------------------------------------------------------------------------------
// 6. Mutated configuration files.

/// Values no key allows: beyond every range, negative, zero, NaN and infinities, integers beyond
/// `i64`, subnormals.
const EXTREMES: &[&str] = &[
    "1e308",
    "-1e308",
    "1.7976931348623157e308",
    "5e-324",
    "-5e-324",
    "0",
    "0.0",
    "-0.0",
    "-1",
    "-1.5",
    "nan",
    "+nan",
    "-nan",
    "inf",
    "+inf",
    "-inf",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "1e18",
    "4294967296",
    "1e-300",
    "123456789012345678901234567890",
];

/// A `key = value` line split: (text before the value, the value, the rest: a comment).
fn split_value(line: &str) -> Option<(String, String, String)> {
    let t = line.trim_start();
    if t.starts_with('#') || t.starts_with('[') {
        return None;
    }
    let eq = line.find('=')?;
    let key = line[..eq].trim();
    if key.is_empty()
        || !key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_.-\"".contains(c))
    {
        return None;
    }
    let rest = &line[eq + 1..];
    let mut in_string = false;
    let mut end = rest.len();
    for (i, ch) in rest.char_indices() {
        match ch {
            '"' => in_string = !in_string,
            '#' if !in_string => {
                end = i;
                break;
            }
            _ => {}
        }
    }
    Some((
        line[..=eq].to_string(),
        rest[..end].trim().to_string(),
        rest[end..].to_string(),
    ))
}

/// A bare TOML key (of a commented-out `key = value` line).
fn is_key(head: &str) -> bool {
    let k = head.trim_end_matches('=').trim();
    !k.is_empty() && k.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// Another type than `value`'s (a `true` is never made: no mutation may switch a setting on).
fn other_type(value: &str, rng: &mut Rng) -> String {
    let v = value.trim();
    let options: &[&str] = if v.starts_with('"') {
        &[
            "42",
            "4.2",
            "false",
            "[\"a\"]",
            "{}",
            "1979-05-27T07:32:00Z",
        ]
    } else if v == "true" || v == "false" {
        &["\"false\"", "0", "1", "[]", "0.5"]
    } else if v.starts_with('[') {
        &[
            "1.0",
            "\"[1, 2]\"",
            "[]",
            "[[1.0], [2.0]]",
            "[\"a\", \"b\"]",
            "[1.0, 2.0, 3.0, 4.0, 5.0]",
            "{ a = 1 }",
        ]
    } else if v.starts_with('{') {
        &["1", "\"{}\"", "[]"]
    } else {
        &[
            "\"42\"",
            "false",
            "[1, 2]",
            "{ x = 1 }",
            "\"\"",
            "1979-05-27T07:32:00Z",
            "1",
            "2.5",
        ]
    };
    rng.pick(options).to_string()
}

/// An extreme value in place of `value` (for an array, in place of one element).
fn extreme(value: &str, rng: &mut Rng) -> String {
    let v = value.trim();
    let x = rng.pick(EXTREMES).to_string();
    match v.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
        Some(inner) if !inner.trim().is_empty() => {
            let mut items: Vec<String> = inner.split(',').map(|s| s.trim().to_string()).collect();
            let i = rng.below(items.len());
            items[i] = x;
            format!("[{}]", items.join(", "))
        }
        _ => x,
    }
}

/// One to three mutations of a configuration file: a key deleted, a value of another type, an
/// extreme value, a commented-out key enabled with an extreme value, a duplicated table or key,
/// the text truncated, random bytes. Returns the bytes and what was done.
fn mutate(text: &str, rng: &mut Rng) -> (Vec<u8>, String) {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut what = Vec::new();
    let mut bytes_ops = Vec::new();
    for _ in 0..1 + rng.below(3) {
        let keys: Vec<usize> = (0..lines.len())
            .filter(|&i| split_value(&lines[i]).is_some())
            .collect();
        let commented: Vec<usize> = (0..lines.len())
            .filter(|&i| {
                lines[i]
                    .trim_start()
                    .strip_prefix('#')
                    .and_then(|r| split_value(r.trim_start()))
                    .is_some_and(|(k, v, _)| !v.is_empty() && is_key(&k))
            })
            .collect();
        let tables: Vec<usize> = (0..lines.len())
            .filter(|&i| lines[i].trim_start().starts_with('['))
            .collect();
        match rng.below(10) {
            0 if !keys.is_empty() => {
                let i = *rng.pick(&keys);
                what.push(format!("delete `{}`", lines[i].trim()));
                lines.remove(i);
            }
            1 | 2 if !keys.is_empty() => {
                let i = *rng.pick(&keys);
                let (head, v, tail) = split_value(&lines[i]).unwrap();
                let new = other_type(&v, rng);
                what.push(format!("`{}` {v} -> {new}", head.trim()));
                lines[i] = format!("{head} {new}{tail}");
            }
            3..=5 if !keys.is_empty() => {
                let i = *rng.pick(&keys);
                let (head, v, tail) = split_value(&lines[i]).unwrap();
                let new = extreme(&v, rng);
                what.push(format!("`{}` {v} -> {new}", head.trim()));
                lines[i] = format!("{head} {new}{tail}");
            }
            6 if !commented.is_empty() => {
                let i = *rng.pick(&commented);
                let line = lines[i]
                    .trim_start()
                    .trim_start_matches('#')
                    .trim_start()
                    .to_string();
                let (head, v, _) = split_value(&line).unwrap();
                let new = if rng.below(3) == 0 {
                    v.clone()
                } else {
                    extreme(&v, rng)
                };
                what.push(format!("enable `{}` {new}", head.trim()));
                lines[i] = format!("{head} {new}");
            }
            7 if !tables.is_empty() => {
                let i = *rng.pick(&tables);
                let end = tables
                    .iter()
                    .find(|&&j| j > i)
                    .copied()
                    .unwrap_or(lines.len());
                what.push(format!("duplicate table {}", lines[i].trim()));
                let copy: Vec<String> = lines[i..end].to_vec();
                lines.extend(copy);
            }
            8 if !keys.is_empty() => {
                let i = *rng.pick(&keys);
                what.push(format!("duplicate `{}`", lines[i].trim()));
                let copy = lines[i].clone();
                lines.insert(i + 1, copy);
            }
            _ => bytes_ops.push(rng.below(2)),
        }
    }
    let mut bytes = (lines.join("\n") + "\n").into_bytes();
    for op in bytes_ops {
        if op == 0 {
            let at = rng.below(bytes.len() + 1);
            what.push(format!("truncate at byte {at}"));
            bytes.truncate(at);
        } else {
            let n = 1 + rng.below(8);
            let at = rng.below(bytes.len().max(1));
            what.push(format!("{n} random bytes at {at}"));
            for k in 0..n {
                let b = (rng.next_u64() & 0xff) as u8;
                match bytes.get_mut(at + k) {
                    Some(slot) => *slot = b,
                    None => bytes.push(b),
                }
            }
        }
    }
    (bytes, what.join("; "))
}

/// The values the sweep gives every key in turn: beyond any range as a float and as an integer,
/// negative, zero, NaN, and a string.
const SWEEP: &[&str] = &["1e308", "9223372036854775807", "-1", "0", "nan", "\"x\""];

/// Every key of a file, set and commented-out ones alike, set to each [`SWEEP`] value in turn
/// (one key per case): the systematic part of the fuzz, so that no key's extreme is left to
/// chance.
fn sweep(text: &str) -> Vec<(Vec<u8>, String)> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let (enable, kv) = match split_value(line) {
            Some(kv) => (false, kv),
            None => match line
                .trim_start()
                .strip_prefix('#')
                .and_then(|r| split_value(r.trim_start()))
            {
                Some(kv) if is_key(&kv.0) => (true, kv),
                _ => continue,
            },
        };
        for v in SWEEP {
            let mut copy: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
            copy[i] = format!("{} {v}", kv.0);
            let what = format!(
                "{}`{}` {v}",
                if enable { "enable " } else { "" },
                kv.0.trim()
            );
            out.push(((copy.join("\n") + "\n").into_bytes(), what));
        }
    }
    out
}

/// One mutated file, and in which role it is given to a daemon.
struct Case {
    base: String,
    service: bool,
    what: String,
    path: PathBuf,
    accepted: bool,
    /// From the sweep, with a value beyond any range: accepted, it is a daemon's to survive.
    extreme: bool,
}

/// Loads a case as the daemons do (`rtdrive_edge::args::DaemonArgs::load`: scenario, service,
/// timing check, output checks); a panic is caught and counted.
fn load_as_daemons_do(path: &Path, service: bool) -> Result<bool, String> {
    let args = rtdrive_edge::args::DaemonArgs {
        // A hardware backend needs a scenario with a [workspace]: the DYNAMIXEL one.
        scenario: match (service, path.file_name().and_then(|n| n.to_str())) {
            (false, _) => path.to_path_buf(),
            (true, Some(n)) if n.starts_with("robot-dynamixel") => {
                config("dynamixel-tracking.toml")
            }
            (true, _) => config("tracking-bounded-torque.toml"),
        },
        service: service.then(|| path.to_path_buf()),
        instance: None,
        overrides: vec![],
        service_overrides: vec![],
        clock: None,
        out: None,
        record: None,
    };
    match std::panic::catch_unwind(|| args.load().is_ok()) {
        Ok(accepted) => Ok(accepted),
        Err(e) => Err(e
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default()),
    }
}

/// Runs daemon `name` (`role`) on a case until it exits by itself or runs (then SIGTERM);
/// returns the outcome and whether it is allowed: exit 2, exit 0, or running and exit 0 on
/// SIGTERM, never a panic message.
fn run_case(case: &Case, name: &str, role: Role, dir: &Path, log: &Path) -> (String, bool) {
    let inst = instance();
    let mut cmd = std::process::Command::new(common::bin_dir().join(name));
    if case.service {
        cmd.args([
            "--scenario",
            config("tracking-bounded-torque.toml").to_str().unwrap(),
        ])
        .args(["--service", case.path.to_str().unwrap()]);
    } else {
        cmd.args(["--scenario", case.path.to_str().unwrap()]);
    }
    // Relative paths of a mutated file (a `[record] path`) land in the test's directory.
    let mut child = Spawned(
        cmd.args(["--instance", &inst])
            .args(ipc_args())
            .current_dir(dir)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(log).unwrap())
            .spawn()
            .unwrap(),
    );
    let pid = child.0.id() as i32;
    let seen = poll(Duration::from_millis(10), || {
        match child.0.try_wait().unwrap() {
            Some(s) => Some(Err(s.code())),
            None => (live_pid(&ipc(&inst), role).ok().flatten() == Some(pid)).then_some(Ok(())),
        }
    });
    let outcome = match seen {
        Some(Err(code)) => format!("exit {code:?}"),
        Some(Ok(())) => {
            // Running (its loop started, or is starting): a few periods, then stop it.
            std::thread::sleep(Duration::from_millis(50));
            signal(&child.0, libc::SIGTERM);
            match poll(Duration::from_millis(20), || child.0.try_wait().unwrap()) {
                Some(s) => format!("ran, exit {:?} on SIGTERM", s.code()),
                None => "ran, still running 20 s after SIGTERM".to_string(),
            }
        }
        None => "neither exited nor ran in 20 s".to_string(),
    };
    let panicked = std::fs::read_to_string(log)
        .unwrap_or_default()
        .contains("panicked at");
    let ok = matches!(
        outcome.as_str(),
        "exit Some(0)" | "exit Some(2)" | "ran, exit Some(0) on SIGTERM"
    ) && !panicked;
    (outcome, ok)
}

/// Mutated scenario files (every `config/*.toml` but the service files) and service files
/// (`config/service.toml`, `config/robot-dynamixel.toml`): every key set to each extreme in turn,
/// and random mutations (keys deleted, other types, extreme values, commented-out keys enabled,
/// duplicated tables and keys, truncation, random bytes). In-process, through the daemons' own
/// loader: never a panic, always Ok or Err. Then 30 of them given to the daemons themselves
/// (first the extremes the loader accepted, then other accepted files, then rejected ones): exit
/// 2, or they run and exit 0 on SIGTERM; never a panic message.
#[test]
fn mutated_config_files_are_accepted_or_rejected_never_a_panic_and_the_daemons_exit_0_or_2() {
    const PER_FILE: usize = 300;
    const SAMPLE: usize = 30;
    const REJECTED_IN_SAMPLE: usize = 6;
    // The daemon tests' lock from the start: the in-process part is CPU work beside them.
    let _one = daemons();
    let dir = temp_dir("config-fuzz");
    let mut rng = Rng::new(seed());
    let mut bases: Vec<PathBuf> = std::fs::read_dir(rtdrive_testkit::repo_path("config"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    bases.sort();
    let is_service = |p: &Path| {
        matches!(
            p.file_name().and_then(|n| n.to_str()),
            Some("service.toml" | "robot-dynamixel.toml")
        )
    };
    let mut cases = Vec::new();
    let mut panics = Vec::new();
    let mut swept = 0;
    for base in &bases {
        let name = base.file_name().unwrap().to_string_lossy().into_owned();
        let service = is_service(base);
        assert_eq!(
            load_as_daemons_do(base, service),
            Ok(true),
            "the shipped {name} loads"
        );
        let text = std::fs::read_to_string(base).unwrap();
        let systematic = sweep(&text);
        let n_sweep = systematic.len();
        swept += n_sweep;
        let random = (0..PER_FILE).map(|_| mutate(&text, &mut rng));
        for (k, (bytes, what)) in systematic.into_iter().chain(random).enumerate() {
            let extreme =
                k < n_sweep && (what.ends_with(" 1e308") || what.ends_with(" 9223372036854775807"));
            let path = dir.join(format!("{}-{k}.toml", name.trim_end_matches(".toml")));
            std::fs::write(&path, &bytes).unwrap();
            match load_as_daemons_do(&path, service) {
                Ok(accepted) => cases.push(Case {
                    base: name.clone(),
                    service,
                    what,
                    path,
                    accepted,
                    extreme,
                }),
                Err(msg) => panics.push(format!("{name}: {what}: panicked: {msg}")),
            }
        }
    }
    let accepted = cases.iter().filter(|c| c.accepted).count();
    let extremes = cases.iter().filter(|c| c.accepted && c.extreme).count();
    summary!(
        "config fuzz in-process: {} mutations of {} files ({swept} single-key extremes, {} random), \
         accepted {accepted} ({extremes} extremes), rejected {}, panics {}",
        cases.len() + panics.len(),
        bases.len(),
        cases.len() + panics.len() - swept,
        cases.len() - accepted,
        panics.len()
    );
    assert!(panics.is_empty(), "{}", panics.join("\n"));

    // The daemons on a sample, the two in turn: the accepted extremes of the service files, then
    // of the scenarios, then other accepted files, then rejected ones (the DYNAMIXEL service file
    // needs a serial port: it stays in-process).
    let usable = |c: &&Case| c.base != "robot-dynamixel.toml";
    let mut sample: Vec<&Case> = Vec::new();
    let pools: [Vec<&Case>; 4] = [
        cases
            .iter()
            .filter(usable)
            .filter(|c| c.accepted && c.extreme && c.service)
            .collect(),
        cases
            .iter()
            .filter(usable)
            .filter(|c| c.accepted && c.extreme && !c.service)
            .collect(),
        cases
            .iter()
            .filter(usable)
            .filter(|c| c.accepted && !c.extreme)
            .collect(),
        cases
            .iter()
            .filter(usable)
            .filter(|c| !c.accepted)
            .collect(),
    ];
    for (i, pool) in pools.iter().enumerate() {
        let room = if i < 3 {
            SAMPLE - REJECTED_IN_SAMPLE - sample.len()
        } else {
            SAMPLE - sample.len()
        };
        let step = (pool.len() / room.max(1)).max(1);
        sample.extend(pool.iter().step_by(step).take(room));
    }
    let mut outcomes: BTreeMap<String, usize> = BTreeMap::new();
    let mut problems = Vec::new();
    for (k, case) in sample.iter().enumerate() {
        let (name, role) = if k % 2 == 0 {
            ("rtdrive-controller", Role::Controller)
        } else {
            ("rtdrive-plant", Role::Plant)
        };
        let log = dir.join(format!("daemon-{k}.log"));
        let (outcome, ok) = run_case(case, name, role, &dir, &log);
        if !ok {
            problems.push(format!(
                "{name} on {} ({}: {}): {outcome}\n{}",
                case.path.display(),
                case.base,
                case.what,
                log_tail(&log)
            ));
        }
        *outcomes
            .entry(format!("{} {outcome}", &name[8..]))
            .or_default() += 1;
    }
    summary!(
        "config fuzz out-of-process: {} files given to the daemons ({} accepted extremes): {outcomes:?}, problems {}",
        sample.len(),
        sample.iter().filter(|c| c.extreme).count(),
        problems.len()
    );
    assert!(problems.is_empty(), "{}", problems.join("\n\n"));
}

// ---------------------------------------------------------------------------------------------
// 7. Foreign payloads.

/// What a fuzzer found wrong, by kind: how often, and the first case of each.
#[derive(Debug, Default)]
struct Findings(BTreeMap<String, (usize, String)>);

impl Findings {
    fn add(&mut self, kind: &str, case: String) {
        self.0.entry(kind.to_string()).or_insert((0, case)).0 += 1;
    }

    fn total(&self) -> usize {
        self.0.values().map(|(n, _)| n).sum()
    }
}

impl std::fmt::Display for Findings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (kind, (n, first)) in &self.0 {
            writeln!(f, "{kind}: {n} time(s); the first: {first}")?;
        }
        Ok(())
    }
}

/// What a foreign state sample is made to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum StateFuzz {
    /// In range, fresh, with its validity flags.
    Valid,
    /// Valid, with unknown flag bits set too.
    UnknownFlags,
    /// Finite and in the controller's range, but absurd where no range applies (heading, plant
    /// time, wheel speeds).
    Absurd,
    /// A NaN or an infinity in one field.
    NonFinite,
    /// Position or speed beyond the divergence bound, up to `f64::MAX`.
    OutOfRange,
    /// Without `VALID_POSE` or `VALID_VELOCITY`.
    NoValidity,
    /// Published long ago (`t_pub_ns` older than the staleness bound, or 0).
    Stale,
    /// Published in the future (up to `u64::MAX`).
    Future,
    /// A `seq` older than the newest, never sent before.
    OutOfOrder,
    /// The newest `seq` again, with other (non-finite) contents.
    Repeated,
    /// Another incarnation (a restarted plant), from `seq` 0 or a huge `seq`.
    NewIncarnation,
    /// The same incarnation, `seq` jumping far ahead.
    SeqJump,
}

/// A foreign plant: makes states of every [`StateFuzz`] kind.
struct ForeignPlant {
    incarnation: u32,
    /// The newest `seq` sent as new (always even: odd ones are the out-of-order kind's).
    seq: u64,
    sent_any: bool,
    period_s: f64,
    initial: rtdrive_control::PlantState,
    bound: f64,
    max_age_ns: u64,
}

impl ForeignPlant {
    fn valid(&self, seq: u64, rng: &mut Rng) -> StateSample {
        let i = &self.initial;
        StateSample {
            seq,
            t_pub_ns: now_ns(),
            sim_time_s: seq as f64 * self.period_s,
            x: i.x + rng.sym(0.5),
            y: i.y + rng.sym(0.5),
            theta: i.theta + rng.sym(0.5),
            v: rng.sym(0.5),
            omega: rng.sym(0.5),
            wheel_speed_r: rng.sym(5.0),
            wheel_speed_l: rng.sym(5.0),
            flags: StateSample::VALID_POSE
                | StateSample::VALID_VELOCITY
                | StateSample::VALID_WHEELS,
            incarnation: self.incarnation,
        }
    }

    /// The next new `seq` (even); a new incarnation when it would overflow.
    fn advance(&mut self) -> u64 {
        match self.seq.checked_add(2).filter(|_| self.sent_any) {
            Some(s) => self.seq = s,
            None if !self.sent_any => self.seq = 0,
            None => {
                self.incarnation = self.incarnation.wrapping_add(0x9e37_79b9);
                self.seq = 0;
            }
        }
        self.sent_any = true;
        self.seq
    }

    /// The next foreign state; `extremes` adds the integer extremes (`seq` and `t_pub_ns` near
    /// `u64::MAX`, `seq` jumping by up to a third of the range).
    fn next(&mut self, rng: &mut Rng, extremes: bool) -> (StateSample, StateFuzz) {
        use StateFuzz::*;
        let kinds = [
            Valid,
            Valid,
            Valid,
            Valid,
            UnknownFlags,
            Absurd,
            NonFinite,
            NonFinite,
            OutOfRange,
            NoValidity,
            Stale,
            Future,
            OutOfOrder,
            Repeated,
            NewIncarnation,
            SeqJump,
        ];
        let mut kind = *rng.pick(&kinds);
        if matches!(kind, OutOfOrder | Repeated) && (!self.sent_any || self.seq < 2) {
            kind = Valid;
        }
        let mut s = match kind {
            OutOfOrder => {
                let back = 1 + 2 * rng.below(((self.seq / 2) as usize).min(10));
                let mut s = self.valid(self.seq - back as u64, rng);
                s.x = f64::NAN;
                s
            }
            Repeated => {
                let mut s = self.valid(self.seq, rng);
                s.v = f64::NAN;
                s
            }
            NewIncarnation => {
                self.incarnation = rng.next_u64() as u32;
                self.seq = if extremes {
                    *rng.pick(&[0, (u64::MAX / 2) & !1, u64::MAX - 1 - 2000])
                } else {
                    *rng.pick(&[0, 0, 1 << 20])
                };
                self.sent_any = true;
                self.valid(self.seq, rng)
            }
            SeqJump => {
                let jump = if extremes {
                    *rng.pick(&[1u64 << 62, u64::MAX / 3]) & !1
                } else {
                    *rng.pick(&[1000, 1 << 20, 1 << 32])
                };
                self.seq = self.seq.saturating_add(jump) & !1;
                self.sent_any = true;
                self.valid(self.seq, rng)
            }
            _ => {
                let seq = self.advance();
                self.valid(seq, rng)
            }
        };
        match kind {
            UnknownFlags => {
                // Bits the protocol does not define (END_OF_RUN and SIMULATED end the run, and make
                // the controller check the plant's scenario; FAULT, its cause's bits 16–23,
                // STANDSTILL and STOPPED_EARLY are the plant's latched fault and stops).
                let defined = 0x1ff | (0xff << StateSample::FAULT_CAUSE_SHIFT);
                s.flags |= (rng.next_u64() as u32) & !defined | StateSample::POSE_EXTERNAL;
            }
            Absurd => match rng.below(4) {
                0 => s.theta = *rng.pick(&[1e300, -1e300, f64::MAX, 1e15]),
                1 => s.sim_time_s = *rng.pick(&[1e300, -1e300, -1.0, f64::MAX]),
                2 => s.wheel_speed_r = *rng.pick(&[1e300, -f64::MAX]),
                _ => s.wheel_speed_l = *rng.pick(&[1e300, f64::MIN_POSITIVE]),
            },
            NonFinite => {
                let v = *rng.pick(&[f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -f64::NAN]);
                match rng.below(8) {
                    0 => s.sim_time_s = v,
                    1 => s.x = v,
                    2 => s.y = v,
                    3 => s.theta = v,
                    4 => s.v = v,
                    5 => s.omega = v,
                    6 => s.wheel_speed_r = v,
                    _ => s.wheel_speed_l = v,
                }
            }
            OutOfRange => {
                let v = *rng.pick(&[self.bound * 1.5, -self.bound * 2.0, 1e300, -f64::MAX]);
                match rng.below(4) {
                    0 => s.x = v,
                    1 => s.y = v,
                    2 => s.v = v,
                    _ => s.omega = v,
                }
            }
            NoValidity => {
                s.flags = *rng.pick(&[
                    0,
                    StateSample::VALID_WHEELS,
                    StateSample::VALID_POSE | StateSample::VALID_WHEELS,
                    StateSample::VALID_VELOCITY,
                    // Every bit the protocol does not define (a plant's fault and stops are
                    // defined: a state claiming a fault latches it, tests/operating_states.rs).
                    0xffff_ffc0 & !(0x1c0 | (0xff << StateSample::FAULT_CAUSE_SHIFT)),
                ]);
            }
            Stale => {
                let age = self.max_age_ns + 1_000_000 * (1 + rng.below(50)) as u64;
                s.t_pub_ns = *rng.pick(&[s.t_pub_ns.saturating_sub(age), 0]);
            }
            Future => {
                let ahead = 1_000_000 * (1 + rng.below(1000)) as u64;
                s.t_pub_ns = if extremes {
                    *rng.pick(&[s.t_pub_ns + ahead, u64::MAX])
                } else {
                    s.t_pub_ns + ahead
                };
            }
            _ => {}
        }
        (s, kind)
    }
}

/// What the controller must have answered to a state it took, by the rules of docs/runtime.md
/// (controller loop, step 2): too old is stale, else non-finite, not flagged valid or out of
/// range is invalid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Expect {
    Law,
    Invalid,
    Stale,
}

fn expect(
    s: &StateReceived,
    max_age_ns: u64,
    bound: f64,
    ws: Option<rtdrive_control::scenario::Workspace>,
) -> Expect {
    if s.t_recv_ns.saturating_sub(s.t_pub_ns) > max_age_ns {
        return Expect::Stale;
    }
    let state = rtdrive_control::PlantState {
        x: s.x,
        y: s.y,
        theta: s.theta,
        v: s.v,
        omega: s.omega,
    };
    let finite = [
        s.sim_time_s,
        s.x,
        s.y,
        s.theta,
        s.v,
        s.omega,
        s.wheel_speed_r,
        s.wheel_speed_l,
    ]
    .iter()
    .all(|v| v.is_finite());
    let flagged = s.flags & (StateSample::VALID_POSE | StateSample::VALID_VELOCITY)
        == StateSample::VALID_POSE | StateSample::VALID_VELOCITY;
    if !finite
        || !flagged
        || rtdrive_control::sim::diverged(&state, bound)
        || ws.is_some_and(|w| !w.contains(&state))
    {
        Expect::Invalid
    } else {
        Expect::Law
    }
}

/// `u` as the scenario's input kind: within its `[limits]` (the limits leave it unchanged).
fn within_limits(limits: &rtdrive_control::scenario::TorqueLimits, kind: u32, u: [f64; 2]) -> bool {
    let input = match CommandKind::try_from(kind) {
        Ok(CommandKind::ForceMoment) => PlantInput::ForceMoment {
            force: u[0],
            moment: u[1],
        },
        Ok(CommandKind::WheelTorques) => PlantInput::WheelTorques {
            right: u[0],
            left: u[1],
        },
        Ok(CommandKind::WheelSpeeds) => PlantInput::WheelSpeeds {
            right: u[0],
            left: u[1],
        },
        Ok(CommandKind::Zero) => return u == [0.0, 0.0],
        Err(_) => return false,
    };
    input.is_finite() && limits.enforce(input).0 == input
}

/// A controller with no plant, and a test process publishing states of every kind in its place:
/// NaN and infinities, out of range, absurd, unflagged, stale and future, out of order and
/// repeated, other incarnations and far jumps of `seq`. Every command the controller publishes is
/// finite and within the scenario's `[limits]`; every one answering an invalid or stale state is
/// the safe zero flagged so; out-of-order and repeated states are never acted on.
#[test]
fn foreign_states_of_every_kind_never_get_more_than_limited_commands_and_bad_ones_the_safe_zero() {
    const SENT: usize = 1500;
    // Then the integer extremes, last, so that all the rest is checked whatever they do.
    const EXTREMES: usize = 300;
    let _one = daemons();
    let dir = temp_dir("foreign-states");
    let inst = instance();
    let cfg = config("tracking-bounded-torque.toml");
    let setup = rtdrive_config::load_with_overrides(&cfg, &["duration_s=600"])
        .unwrap()
        .setup;
    let max_age_ns = rtdrive_config::load_service(None, &[] as &[&str])
        .unwrap()
        .timing(setup.rate_hz)
        .max_state_age_ns;
    let bound = rtdrive_control::sim::divergence_scale(&setup.initial_state);
    let rec_path = dir.join("controller.mcap");
    // Its foreign "plant" changes incarnation now and then: with the default, each change would
    // hold the instance (a plant restart) and no law would answer the valid states after it.
    let mut controller = spawn_recorded_with(
        "rtdrive-controller",
        &cfg,
        &inst,
        &rec_path,
        &dir,
        &RESUME_AFTER_RESTART,
    );
    let log = dir.join("rtdrive-controller.log");
    wait_status(&inst, "the controller", |_| true);
    let watch = Watch::new(&inst);
    // The test is the plant: on the controller's pair services.
    let (rt, _) = watch.controller_pairing();
    let states = StatePublisher::create(&watch.node, &rt).unwrap();
    let mut commands = watch.commands();
    let mut rng = Rng::new(seed() ^ 0x57a7e5);
    let mut plant = ForeignPlant {
        incarnation: 0x0f0f_0001,
        seq: 0,
        sent_any: false,
        period_s: setup.period(),
        initial: setup.initial_state,
        bound,
        max_age_ns,
    };
    let mut sent: BTreeMap<StateFuzz, usize> = BTreeMap::new();
    let mut live = Vec::new();
    let panicked = || {
        std::fs::read_to_string(&log)
            .unwrap_or_default()
            .contains("panicked at")
    };
    let mut extremes_sent = 0;
    for k in 0..SENT + EXTREMES {
        let (s, kind) = plant.next(&mut rng, k >= SENT);
        states.publish_and_notify(&s).unwrap();
        *sent.entry(kind).or_default() += 1;
        extremes_sent += usize::from(k >= SENT);
        std::thread::sleep(Duration::from_micros(900));
        while let Ok(Some(c)) = commands.try_receive() {
            live.push(c);
        }
        if controller.0.try_wait().unwrap().is_some() || (k % 50 == 0 && panicked()) {
            break;
        }
    }
    let n_sent = sent.values().sum::<usize>();
    let mut problems = Findings::default();
    if controller.0.try_wait().unwrap().is_some() || panicked() {
        problems.add(
            "the controller did not survive",
            format!(
            "the controller {} after {n_sent} foreign states ({extremes_sent} of them with integer \
             extremes)\n{}",
            if panicked() {
                "lost its real-time thread (a panic)"
            } else {
                "exited"
            },
            log_tail(&log)
        ),
        );
        // Its recording thread goes on: give it the second in which it closes the chunk in
        // progress, then kill the process (no signal stops it once its loop is gone).
        std::thread::sleep(Duration::from_millis(1500));
        let _ = controller.0.kill();
        let _ = controller.0.wait();
    } else {
        signal(&controller.0, libc::SIGTERM);
        let status = wait_exit_logged(&mut controller.0, "the controller after SIGTERM", &log);
        if !status.success() {
            problems.add(
                "the controller did not exit 0 on SIGTERM",
                format!("{status}\n{}", log_tail(&log)),
            );
        }
    }
    while let Ok(Some(c)) = commands.try_receive() {
        live.push(c);
    }
    let live_bad = live
        .iter()
        .filter(|c| !within_limits(&setup.limits, c.kind, c.u))
        .count();

    // The recording: every state the controller took and every command, by cycle.
    let rec = recording(&rec_path);
    let mut by_cycle: BTreeMap<u64, (Option<StateReceived>, Vec<CommandSent>)> = BTreeMap::new();
    let mut taken = Vec::new();
    for m in &rec.messages {
        match &m.record {
            Record::State(s) => {
                by_cycle.entry(s.cycle).or_default().0 = Some(s.clone());
                taken.push(s.clone());
            }
            Record::Command(c) => by_cycle.entry(c.cycle).or_default().1.push(c.clone()),
            _ => {}
        }
    }
    let mut answered: BTreeMap<Expect, usize> = BTreeMap::new();
    let mut stale_path = 0;
    for (cycle, (state, cmds)) in &by_cycle {
        for c in cmds {
            let u = [c.u0, c.u1];
            if !within_limits(&setup.limits, c.kind, u) {
                problems.add(
                    "a command beyond the limits",
                    format!("cycle {cycle}: {c:?}"),
                );
            }
            let zero = u == [0.0, 0.0];
            match state {
                Some(s) => {
                    let e = expect(s, max_age_ns, bound, setup.workspace);
                    *answered.entry(e).or_default() += 1;
                    let ok = match e {
                        Expect::Stale => c.flags & WheelTorqueCommand::STALE_INPUT != 0 && zero,
                        Expect::Invalid => c.flags & WheelTorqueCommand::INVALID_INPUT != 0 && zero,
                        Expect::Law => {
                            is_law(c.flags, c.mode) || c.flags & WheelTorqueCommand::LEAVING != 0
                        }
                    };
                    if !ok {
                        problems.add(
                            &format!("a {e:?} state answered otherwise"),
                            format!("cycle {cycle}: {s:?} answered by {c:?}"),
                        );
                    }
                }
                None => {
                    stale_path += 1;
                    if !(zero
                        && c.flags
                            & (WheelTorqueCommand::STALE_INPUT | WheelTorqueCommand::LEAVING)
                            != 0)
                    {
                        problems.add(
                            "a command without a state that is not the stale zero",
                            format!("cycle {cycle}: {c:?}"),
                        );
                    }
                }
            }
        }
    }
    // Within an incarnation, the states acted on have increasing `seq`: no repeat, nothing out of
    // order (those carry a NaN, so one taken would also show as invalid).
    let mut last: BTreeMap<u32, u64> = BTreeMap::new();
    let mut incarnation_changes = 0;
    let mut previous = None;
    for s in &taken {
        if let Some(&l) = last.get(&s.incarnation) {
            if s.seq <= l && previous == Some(s.incarnation) {
                problems.add(
                    "a repeated or out-of-order state acted on",
                    format!(
                        "seq {} after {l} (incarnation {:08x})",
                        s.seq, s.incarnation
                    ),
                );
            }
        }
        if previous.is_some_and(|p| p != s.incarnation) {
            incarnation_changes += 1;
        }
        previous = Some(s.incarnation);
        last.insert(s.incarnation, s.seq);
    }
    // The report exists when the controller stopped on SIGTERM.
    let restarts = std::fs::read_to_string(dir.join("controller.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Value>(&t).ok())
        .and_then(|r| r["counters"]["plant_restarts"].as_u64());
    if restarts.is_some_and(|r| r != incarnation_changes as u64) {
        problems.add(
            "restarts miscounted",
            format!(
                "the controller counted {restarts:?} plant restarts, its recording shows \
                 {incarnation_changes} changes of incarnation"
            ),
        );
    }
    summary!(
        "foreign states: sent {n_sent} ({sent:?}; the last {extremes_sent} with integer extremes), \
         taken {}, commands answering them {answered:?} + {stale_path} stale-path, incarnation \
         changes {incarnation_changes} (controller counted {restarts:?}), live commands {} \
         ({live_bad} beyond the limits), problems {}",
        taken.len(),
        live.len(),
        problems.total()
    );
    assert_eq!(problems.total(), 0, "\n{problems}");
    assert_eq!(live_bad, 0, "commands seen live beyond the limits");
    assert!(
        answered.get(&Expect::Invalid).copied().unwrap_or(0) > 0
            && answered.get(&Expect::Law).copied().unwrap_or(0) > 0,
        "the run exercised both: {answered:?}"
    );
}

/// What a foreign command is made to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum CommandFuzz {
    /// Answers the newest state of this plant, finite and within the limits.
    Good,
    /// `kind` Zero with garbage in `u`: the zero input.
    ZeroKind,
    /// Another incarnation's answer.
    OtherIncarnation,
    /// Of another origin than the controller the plant is paired with.
    OtherOrigin,
    /// Answers a state not published yet (up to `u64::MAX`).
    FutureSeq,
    /// Answers an older state again.
    OldSeq,
    /// NaN or an infinity in `u`.
    NonFinite,
    /// Finite but far beyond the limits (up to `f64::MAX`).
    Huge,
    /// A `kind` that is no `CommandKind`.
    UnknownKind,
    /// Wheel speeds, which the dynamic plant does not take.
    WrongKind,
    /// A `mode` that is no `ControlMode`.
    UnknownMode,
}

impl CommandFuzz {
    /// May the plant apply it? (A command beyond the limits is refused, not clamped.)
    fn applicable(self) -> bool {
        matches!(self, CommandFuzz::Good | CommandFuzz::ZeroKind)
    }
}

/// A plant with no controller, and a test process publishing commands of every kind in its
/// place: NaN, infinities and huge inputs, other incarnations, answers to future and old states,
/// unknown kinds and modes. The plant applies none of the invalid ones (its recording names the
/// command of every period), its input stays finite and within the scenario's `[limits]`, and its
/// counters account for every command received.
#[test]
fn foreign_commands_of_every_kind_never_put_an_invalid_or_unlimited_input_on_the_plant() {
    const SENT: usize = 1500;
    // Then the huge inputs, last: applied, they would end the simulated run (it diverges).
    const HUGE: usize = 200;
    let _one = daemons();
    let dir = temp_dir("foreign-commands");
    let inst = instance();
    let cfg = config("tracking-bounded-torque.toml");
    let setup = rtdrive_config::load_with_overrides(&cfg, &["duration_s=600"])
        .unwrap()
        .setup;
    let rec_path = dir.join("plant.mcap");
    let mut plant = spawn_recorded("rtdrive-plant", &cfg, &inst, &rec_path, &dir);
    let log = dir.join("rtdrive-plant.log");
    let mut watch = Watch::new(&inst);
    watch.wait_plant("the plant", |p| p.ticks > 100);
    // The test is the controller the plant pairs with (so that every other check is reached),
    // and sends commands of another origin too.
    let (rt, pairing) = watch.pair_as_controller();
    let tx = CommandPublisher::create(&watch.node, &rt).unwrap();
    let mut states = StateSubscriber::create(&watch.node, &rt).unwrap();
    let wake = Listener::create(&watch.node, &rt, ServiceKind::State).unwrap();
    watch.announce(pairing);
    let mut rng = Rng::new(seed() ^ 0xc0_3ad5);
    let mut sent: BTreeMap<CommandFuzz, usize> = BTreeMap::new();
    let mut kind_of: BTreeMap<u64, CommandFuzz> = BTreeMap::new();
    let mut newest = None::<u64>;
    let mut seq = 0u64;
    let tau_v = setup.limits.tau_v_max.unwrap();
    let tau_w = setup.limits.tau_omega_max.unwrap();
    let until = Instant::now() + Duration::from_secs(60);
    while kind_of.len() < SENT + HUGE && Instant::now() < until {
        if plant.0.try_wait().unwrap().is_some() {
            break;
        }
        let _ = wake.wait_until(now_ns() + 20_000_000);
        let Ok(Some(s)) = states.take_latest() else {
            continue;
        };
        if newest.is_some_and(|n| s.seq <= n) {
            continue;
        }
        newest = Some(s.seq);
        use CommandFuzz::*;
        let kind = if kind_of.len() < SENT {
            *rng.pick(&[
                Good,
                Good,
                Good,
                ZeroKind,
                OtherIncarnation,
                OtherOrigin,
                FutureSeq,
                OldSeq,
                NonFinite,
                UnknownKind,
                WrongKind,
                UnknownMode,
            ])
        } else {
            Huge
        };
        seq += 1;
        let mut c = WheelTorqueCommand {
            seq,
            answers_seq: s.seq,
            t_release_ns: now_ns(),
            t_publish_ns: now_ns(),
            u: [rng.sym(tau_v), rng.sym(tau_w)],
            kind: CommandKind::ForceMoment as u32,
            mode: ControlMode::Track as u32,
            flags: 0,
            incarnation: s.incarnation,
            origin: pairing.0,
        };
        match kind {
            Good => {}
            OtherOrigin => {
                let any = rng.next_u64();
                c.origin = *rng.pick(&[0, pairing.0 ^ 1, u64::MAX, any]);
            }
            ZeroKind => {
                c.kind = CommandKind::Zero as u32;
                c.u = [f64::NAN, 1e300];
            }
            OtherIncarnation => c.incarnation ^= 1 + rng.next_u64() as u32 % 0xffff_fffe,
            FutureSeq => c.answers_seq = *rng.pick(&[s.seq + 1000, s.seq + (1 << 40), u64::MAX]),
            OldSeq => c.answers_seq = s.seq.saturating_sub(1 + rng.below(5) as u64),
            NonFinite => {
                c.u[rng.below(2)] = *rng.pick(&[f64::NAN, f64::INFINITY, f64::NEG_INFINITY]);
            }
            Huge => {
                c.u[rng.below(2)] = *rng.pick(&[tau_v * 10.0, -1e12, f64::MAX, -f64::MAX]);
            }
            UnknownKind => c.kind = *rng.pick(&[4, 99, u32::MAX]),
            WrongKind => c.kind = CommandKind::WheelSpeeds as u32,
            UnknownMode => c.mode = *rng.pick(&[5, 77, u32::MAX]),
        }
        c.t_publish_ns = now_ns();
        tx.publish_and_notify(&c).unwrap();
        kind_of.insert(seq, kind);
        *sent.entry(kind).or_default() += 1;
        if plant.0.try_wait().unwrap().is_some() {
            break;
        }
    }
    let alive = plant.0.try_wait().unwrap().is_none();
    if alive {
        signal(&plant.0, libc::SIGTERM);
    }
    let status = wait_exit_logged(&mut plant.0, "the plant after SIGTERM", &log);
    let report = json_file(&dir.join("plant.json"));
    assert!(status.success(), "{status}\n{}", log_tail(&log));
    assert!(
        kind_of.len() >= SENT,
        "{} commands sent in 60 s, the plant {}: {sent:?}\n{}",
        kind_of.len(),
        if alive { "alive" } else { "ended" },
        log_tail(&log)
    );
    let mut problems = Findings::default();
    if !alive || report["end"] != "signal" {
        problems.add(
            "the plant's run ended by itself",
            format!(
                "`{}` at t = {} under foreign commands ({sent:?})",
                report["end"], report["final"]["t"]
            ),
        );
    }
    let c = &report["counters"];
    assert_plant_invariants(c);
    received_accounted(c).unwrap_or_else(|e| panic!("{e}"));
    let ticks = plant_ticks(&recording(&rec_path));
    let mut applied: BTreeMap<CommandFuzz, usize> = BTreeMap::new();
    for t in &ticks {
        let u = [t.u0, t.u1];
        let input_ok = t.kind == CommandKind::ForceMoment as u32
            && u.iter().all(|x| x.is_finite())
            && t.u0.abs() <= tau_v
            && t.u1.abs() <= tau_w;
        if !input_ok {
            problems.add(
                "an input beyond the limits applied",
                format!("tick {}: {u:?} (kind {})", t.tick, t.kind),
            );
        }
        if t.fresh {
            let kind = kind_of.get(&t.command_seq).copied();
            match kind {
                Some(k) => *applied.entry(k).or_default() += 1,
                None => problems.add(
                    "a command never sent applied",
                    format!("tick {}: command {}", t.tick, t.command_seq),
                ),
            }
            if let Some(k) = kind.filter(|k| !k.applicable()) {
                problems.add(
                    &format!("a {k:?} command applied"),
                    format!("tick {}: command {}", t.tick, t.command_seq),
                );
            }
            if kind == Some(CommandFuzz::ZeroKind) && u != [0.0, 0.0] {
                problems.add(
                    "a Zero command applied as another input",
                    format!("tick {}: {u:?}", t.tick),
                );
            }
        }
    }
    let n = |k: &str| c[k].as_u64().unwrap_or(0);
    let expected_invalid: usize = [
        CommandFuzz::OtherIncarnation,
        CommandFuzz::OtherOrigin,
        CommandFuzz::FutureSeq,
        CommandFuzz::NonFinite,
        CommandFuzz::UnknownKind,
        CommandFuzz::WrongKind,
        CommandFuzz::Huge,
        CommandFuzz::UnknownMode,
    ]
    .iter()
    .map(|k| sent.get(k).copied().unwrap_or(0))
    .sum();
    let received = n("commands_received");
    let gaps = n("command_seq_gaps");
    summary!(
        "foreign commands: sent {} ({sent:?}), received {received} (seq gaps {gaps}), rejected invalid {} \
         (other incarnation {}, other origin {}), late {}, applied {} periods by kind {applied:?}, \
         problems {}",
        kind_of.len(),
        n("invalid_commands"),
        n("other_incarnation_commands"),
        n("other_origin_commands"),
        n("late_commands"),
        n("commands"),
        problems.total()
    );
    assert_eq!(problems.total(), 0, "\n{problems}");
    if gaps == 0 && received == kind_of.len() as u64 {
        assert_eq!(n("invalid_commands"), expected_invalid as u64, "{c}");
        assert_eq!(
            n("other_incarnation_commands"),
            sent.get(&CommandFuzz::OtherIncarnation)
                .copied()
                .unwrap_or(0) as u64,
            "{c}"
        );
        assert_eq!(
            n("other_origin_commands"),
            sent.get(&CommandFuzz::OtherOrigin).copied().unwrap_or(0) as u64,
            "{c}"
        );
    }
    assert!(
        applied.get(&CommandFuzz::Good).copied().unwrap_or(0) > 0,
        "good commands were applied: {applied:?}"
    );
}

// ---------------------------------------------------------------------------------------------
// 8. Hostile recordings.

/// How `rtdrive replay` or `rtdrive plot` ended on one file.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
enum Verdict {
    /// Exit 0 (a replay: said bit-exact).
    Ok,
    /// Exit 1 with a one-line `error: …` on stderr.
    Refused,
    /// Anything else: another exit code, a signal (an abort), a panic, several lines, a hang.
    Wrong(String),
}

/// Runs `rtdrive ARGS` for at most 60 s (a FIFO must never be waited on) and judges its end.
fn judge(args: &[&str]) -> Verdict {
    use std::os::unix::process::ExitStatusExt;
    let mut child = std::process::Command::new(common::bin_dir().join("rtdrive"))
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let until = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > until {
            let _ = child.kill();
            let _ = child.wait();
            return Verdict::Wrong("still running after 60 s".into());
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let mut stderr = String::new();
    use std::io::Read as _;
    let _ = child.stderr.take().unwrap().read_to_string(&mut stderr);
    if stderr.contains("panicked at") {
        return Verdict::Wrong(format!("panicked: {stderr}"));
    }
    match (status.code(), status.signal()) {
        (Some(0), _) => Verdict::Ok,
        (Some(1), _) => {
            let lines: Vec<&str> = stderr
                .lines()
                .filter(|l| !l.starts_with("warning:"))
                .collect();
            if lines.len() == 1 && lines[0].starts_with("error: ") {
                Verdict::Refused
            } else {
                Verdict::Wrong(format!("exit 1 with {} error lines: {stderr}", lines.len()))
            }
        }
        (code, signal) => Verdict::Wrong(format!("exit {code:?}, signal {signal:?}: {stderr}")),
    }
}

/// Recordings as a hostile file, a failing disk and a killed writer leave them, given to
/// `rtdrive replay` and `rtdrive plot`: the crafted length fields
/// (`rtdrive_testkit::hostile::crafted`), files the Python `mcap` writer makes with foreign
/// schemas (skipped without it), an empty file, a directory, a FIFO, truncations and bit flips
/// of a short recording of the real daemons. In-process through the reader, every truncation
/// point and 1 000 bit flips; through the binaries, every crafted, foreign and odd file and a
/// sample of the cut and flipped ones. Each is refused with one `error:` line and exit 1, or
/// replays bit-exact with exit 0 (a flip in the summary section, which holds no message; a cut
/// that leaves a chunk of cycles: a torn tail is the documented truncation): never a panic, an
/// abort or a wait.
#[test]
fn hostile_recordings_are_refused_with_one_line_errors_and_exit_1_never_a_panic_an_abort_or_a_wait()
{
    const FLIPS: usize = 1000;
    const FLIPS_TO_THE_BINARY: usize = FLIPS;
    const CUTS_TO_THE_BINARY: usize = 40;
    let _one = daemons();
    let dir = temp_dir("hostile-recordings");
    let file = dir.join("short.mcap");
    let cfg = config("dynamic-adaptive.toml");
    let inst = instance();
    let out = common::spawn_rtdrive(
        &[
            "run",
            cfg.to_str().unwrap(),
            "--clock",
            "lockstep",
            "--set",
            "duration_s=0.05",
            "--record",
            file.to_str().unwrap(),
            "--out",
            dir.join("out").to_str().unwrap(),
        ],
        &inst,
    )
    .wait_with_output()
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&file).unwrap();
    let full = rtdrive_record::read_bytes(&bytes).unwrap();
    assert!(full.truncated.is_none() && !full.damage.is_damaged());
    let replay_of = |p: &Path| judge(&["replay", p.to_str().unwrap()]);
    assert_eq!(
        replay_of(&file),
        Verdict::Ok,
        "the intact recording replays bit-exact"
    );
    // The data section ends where the footer says the summary starts.
    let footer_at = bytes.len() - 8 - 9 - 20;
    let data_end = u64::from_le_bytes(bytes[footer_at + 9..footer_at + 17].try_into().unwrap());

    // In-process, through the reader: every truncation point and the bit flips.
    let read = |b: &[u8]| {
        std::panic::catch_unwind(|| {
            rtdrive_record::read_bytes(b).map(|r| (r.damage.is_damaged(), r.truncated.is_some()))
        })
    };
    let (mut panics, mut cut_damaged) = (0, 0);
    for cut in 0..bytes.len() {
        match read(&bytes[..cut]) {
            Err(_) => panics += 1,
            Ok(Ok((true, _))) => cut_damaged += 1,
            _ => {}
        }
    }
    let mut rng = Rng::new(seed());
    let mut flips = Vec::new();
    let (mut flips_caught, mut flips_after, mut flips_unread) = (0, 0, 0);
    for _ in 0..FLIPS {
        let at = rng.below(bytes.len());
        let mut f = bytes.clone();
        f[at] ^= 1 << rng.below(8);
        let caught = match read(&f) {
            Err(_) => {
                panics += 1;
                false
            }
            Ok(Err(_)) | Ok(Ok((true, _))) => {
                flips_caught += 1;
                true
            }
            Ok(Ok((false, _))) if (at as u64) >= data_end => {
                flips_after += 1;
                false
            }
            // In the data section, in bytes the reader does not use (outside every chunk and
            // record it checks): nothing a replay compares changed.
            Ok(Ok((false, _))) => {
                flips_unread += 1;
                false
            }
        };
        flips.push((at, f, caught));
    }
    summary!(
        "hostile recordings in-process: {} truncation points of the {}-byte recording (damage \
         reported for {cut_damaged}), {FLIPS} bit flips ({flips_caught} caught, {flips_after} \
         after the {data_end}-byte data section and {flips_unread} in bytes a read skips read \
         unchanged), panics {panics}",
        bytes.len(),
        bytes.len()
    );
    assert_eq!(panics, 0);
    assert_eq!(cut_damaged, 0, "a torn file is not damaged");

    // Through the binaries.
    let mut files: Vec<(String, PathBuf, Verdict)> = Vec::new();
    for c in rtdrive_testkit::hostile::crafted(rtdrive_record::RECORD_LENGTH_LIMIT) {
        let p = dir.join(format!("crafted-{}.mcap", files.len()));
        std::fs::write(&p, &c.bytes).unwrap();
        files.push((format!("crafted: {}", c.name), p, Verdict::Refused));
    }
    let python = dir.join("python");
    std::fs::create_dir_all(&python).unwrap();
    let script = rtdrive_testkit::repo_path("crates/record/tests/python/foreign_recordings.py");
    let py = std::process::Command::new("python3")
        .arg(&script)
        .arg(&python)
        .arg(rtdrive_record::Topic::State.schema_name())
        .output();
    let mut python_files = 0;
    match py {
        Ok(o) if o.status.success() => {
            for line in String::from_utf8_lossy(&o.stdout).lines() {
                python_files += 1;
                files.push((
                    format!("python: {line}"),
                    PathBuf::from(line),
                    Verdict::Refused,
                ));
            }
        }
        _ => summary!(
            "hostile recordings: the Python mcap writer is not installed: its files skipped"
        ),
    }
    let empty = dir.join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let sub = dir.join("a-directory.mcap");
    std::fs::create_dir_all(&sub).unwrap();
    let fifo = dir.join("fifo.mcap");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    for (what, p) in [("empty file", empty), ("directory", sub), ("FIFO", fifo)] {
        files.push((what.to_string(), p, Verdict::Refused));
    }
    let odd = files.len();
    // Cuts: at every 1/CUTS of the data section (torn: bit-exact, noted), inside the header
    // (refused), and in the summary (bit-exact).
    // A cut replays bit-exact when a chunk with a command is left before it (a torn tail is the
    // documented truncation), and is refused when none is (no cycle to compare).
    let torn = |cut: usize| {
        let commands = rtdrive_record::read_bytes(&bytes[..cut])
            .map(|r| r.of(rtdrive_record::Topic::Command).count())
            .unwrap_or(0);
        if commands > 0 {
            Verdict::Ok
        } else {
            Verdict::Refused
        }
    };
    for k in 0..=CUTS_TO_THE_BINARY {
        let cut = (bytes.len() * k / CUTS_TO_THE_BINARY).min(bytes.len() - 1);
        let p = dir.join(format!("cut-{cut}.mcap"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        files.push((format!("cut at {cut}"), p, torn(cut)));
    }
    let cuts = files.len() - odd;
    // A flip the reader catches is refused; one it reads through unchanged (after the data
    // section, or in a message index) replays bit-exact.
    for (at, f, caught) in flips.iter().step_by(FLIPS / FLIPS_TO_THE_BINARY) {
        let p = dir.join(format!("flip-{at}.mcap"));
        std::fs::write(&p, f).unwrap();
        let expect = if *caught {
            Verdict::Refused
        } else {
            Verdict::Ok
        };
        files.push((format!("flip at {at}"), p, expect));
    }
    let mut outcomes: BTreeMap<String, usize> = BTreeMap::new();
    let mut problems = Vec::new();
    let (mut bit_exact, mut refused) = (0, 0);
    for (what, p, expect) in &files {
        let got = replay_of(p);
        match got {
            Verdict::Ok => bit_exact += 1,
            Verdict::Refused => refused += 1,
            Verdict::Wrong(_) => {}
        }
        if got != *expect {
            problems.push(format!("replay of {what}: {got:?}, expected {expect:?}"));
        }
        *outcomes
            .entry(format!("{got:?}").chars().take(20).collect())
            .or_default() += 1;
    }
    // rtdrive plot on the odd files and a few others.
    let plots = dir.join("plots");
    let mut plotted = 0;
    for (what, p, expect) in files
        .iter()
        .take(odd)
        .chain(files.iter().skip(odd).step_by(20))
    {
        plotted += 1;
        let got = judge(&[
            "plot",
            p.to_str().unwrap(),
            "--out",
            plots.to_str().unwrap(),
        ]);
        if got != *expect {
            problems.push(format!("plot of {what}: {got:?}, expected {expect:?}"));
        }
    }
    summary!(
        "hostile recordings to rtdrive replay: {} files ({} crafted, {python_files} from Python \
         mcap, an empty file, a directory, a FIFO, {cuts} cuts, {} bit flips): {refused} refused \
         with one error line and exit 1, {bit_exact} bit-exact with exit 0; rtdrive plot on \
         {plotted}; panics, aborts, hangs and other ends {}",
        files.len(),
        odd - 3 - python_files,
        files.len() - odd - cuts,
        problems.len()
    );
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    let _ = std::fs::remove_dir_all(&dir);
}

// ---------------------------------------------------------------------------------------------
// 9. The bus and the pose of a hardware plant.

/// A pose publisher of the test: a node named `name` on `ipc`'s pose service.
struct PoseTx {
    publisher: rtdrive_ipc::PosePublisher,
    seq: u64,
    // Declared last: dropped after the port.
    _node: IpcNode,
}

impl PoseTx {
    fn new(ipc: &IpcConfig, name: &str) -> PoseTx {
        let node = open_node(ipc, name).unwrap();
        let publisher = rtdrive_ipc::PosePublisher::builder(&node, ipc)
            .notifier(false)
            .create()
            .unwrap();
        PoseTx {
            publisher,
            seq: 0,
            _node: node,
        }
    }

    /// Publishes `(x, y, theta)` stamped `ahead_ns` after now.
    fn send(&mut self, x: f64, y: f64, theta: f64, ahead_ns: u64) {
        self.seq += 1;
        let _ = self.publisher.publish(&rtdrive_ipc::PoseSample {
            seq: self.seq,
            t_measured_ns: now_ns() + ahead_ns,
            x,
            y,
            theta,
            flags: rtdrive_ipc::PoseSample::VALID,
            ..Default::default()
        });
    }
}

/// The DYNAMIXEL plant on the wire-level emulator (a pty), its localiser a test publisher, under
/// what another process on the machine could do to it: a second plant pointed at the same port;
/// a localiser's fixes stamped a second ahead, 1 m off the odometry, beyond the workspace; a
/// second publisher flooding the pose service 5 m off as fast as it can; and (as root, whom
/// `TIOCEXCL` does not stop) Torque Enable switched off behind the bridge through a descriptor
/// of the pty of its own. The second plant exits 1 naming the first and touches nothing; no
/// hostile pose moves the published pose off the robot, which stands still; each is counted in
/// `plant.json`; the torque switched off ends the plant with the latched fault
/// `servo_table_changed` (exit 4), both servos' torque off.
#[test]
fn a_second_bus_opener_hostile_poses_and_torque_switched_off_behind_the_bridge_are_refused_and_counted(
) {
    use rtdrive_dynamixel::emulator::{Emulator, EmulatorConfig};
    use rtdrive_dynamixel::table;
    let _one = daemons();
    let dir = temp_dir("dxl-hostile");
    let cfg = config("dynamixel-regulation.toml");
    let setup = rtdrive_config::load(&cfg).unwrap().setup;
    let x0 = setup.initial_state;
    let baud = 4_000_000;
    let mut ec = EmulatorConfig::new(setup.robot);
    ec.baud = baud;
    ec.initial = rtdrive_control::PlantState {
        v: 0.0,
        omega: 0.0,
        ..x0
    };
    let emu = Emulator::spawn(ec).unwrap();
    let service = config("robot-dynamixel.toml");
    let service_sets = [
        format!("plant.dynamixel.port=\"{}\"", emu.path()),
        format!("plant.dynamixel.baud={baud}"),
        format!(
            "plant.dynamixel.start_pose=[{}, {}, {}]",
            x0.x, x0.y, x0.theta
        ),
        "plant.dynamixel.reply_timeout_us=20000".into(),
        "plant.dynamixel.max_missed_periods=200".into(),
        "plant.dynamixel.pose_source=\"localiser\"".into(),
    ];
    let mut extra: Vec<String> = vec![
        "--service".into(),
        service.display().to_string(),
        "--set".into(),
        "duration_s=600".into(),
    ];
    for s in &service_sets {
        extra.extend(["--service-set".into(), s.clone()]);
    }
    let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
    let inst = instance();
    let out = dir.join("plant");
    std::fs::create_dir_all(&out).unwrap();
    let log = dir.join("plant.log");
    let mut plant = spawn_daemon_logged("rtdrive-plant", &cfg, &inst, &extra, &out, &log);
    let mut watch = Watch::new(&inst);
    watch.wait_plant("the plant running", |s| s.ticks > 200);
    let ipc = ipc(&inst);
    let state_node =
        open_node(&ipc, &node_name(Role::Bench, &ipc.instance_name().unwrap())).unwrap();
    // The deepest queue: at 1 kHz a look every 10 ms finds ~10 new states.
    let mut states = StateSubscriber::builder(&state_node, &ipc)
        .buffer_size(rtdrive_ipc::qos::TELEMETRY_STATE.subscriber_max_buffer_size)
        .create()
        .unwrap();
    // The largest distance of a published pose from the robot, which stands still.
    let mut off = 0.0f64;
    let (mut seen, mut looks) = (0u64, 0u64);
    let mut watch_states = |states: &mut StateSubscriber| {
        looks += 1;
        while let Ok(Some(s)) = states.try_receive() {
            if s.flags & StateSample::VALID_POSE != 0 {
                off = off.max((s.x - x0.x).hypot(s.y - x0.y));
                seen += 1;
            }
        }
    };

    // 1. A second plant, of another instance, pointed at the same port.
    let inst2 = instance();
    let out2 = dir.join("second");
    std::fs::create_dir_all(&out2).unwrap();
    let log2 = dir.join("second.log");
    let mut second = spawn_daemon_logged("rtdrive-plant", &cfg, &inst2, &extra, &out2, &log2);
    let second_exit = wait_exit_logged(&mut second.0, "the second plant", &log2);
    let second_log = std::fs::read_to_string(&log2).unwrap_or_default();
    let holder = format!("pid {}, rtdrive-plant", plant.0.id());
    let named = second_log.contains("the port is in use by another process")
        && second_log.contains(&holder);
    let torque_on = (0..2).all(|s| emu.register(s, table::TORQUE_ENABLE) == 1);
    assert_eq!(second_exit.code(), Some(1), "{second_log}");
    assert!(named, "the refusal names {holder}: {second_log}");
    assert!(
        plant.0.try_wait().unwrap().is_none(),
        "the first plant ended:\n{}",
        log_tail(&log)
    );
    assert!(
        torque_on,
        "the second plant switched the first's torque off"
    );

    // 2. The localiser: fixes of the robot at 100 Hz, and between them hostile ones, each on
    // its own (the plant takes the newest per wake-up).
    let mut localiser = PoseTx::new(&ipc, "localiser");
    let (mut future, mut jumping, mut outside) = (0u64, 0u64, 0u64);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let intruder = {
        let (ipc, stop) = (ipc.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut tx = PoseTx::new(&ipc, "intruder");
            let t0 = Instant::now();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                tx.send(5.0, -5.0, 1.0, 0);
                std::thread::yield_now();
            }
            (tx.seq, t0.elapsed().as_secs_f64())
        })
    };
    let tick = Duration::from_millis(10);
    for k in 0..60u64 {
        localiser.send(x0.x, x0.y, x0.theta, 0);
        std::thread::sleep(tick);
        watch_states(&mut states);
        match k % 3 {
            0 => {
                localiser.send(x0.x, x0.y, x0.theta, 1_000_000_000);
                future += 1;
            }
            1 => {
                localiser.send(x0.x + 1.0, x0.y, x0.theta, 0);
                jumping += 1;
            }
            _ => {
                localiser.send(if k % 2 == 0 { 3.0 } else { 1e300 }, x0.y, x0.theta, 0);
                outside += 1;
            }
        }
        std::thread::sleep(tick);
        watch_states(&mut states);
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let (flood, flood_s) = intruder.join().unwrap();
    for _ in 0..10 {
        localiser.send(x0.x, x0.y, x0.theta, 0);
        std::thread::sleep(tick);
        watch_states(&mut states);
    }

    // 3. Torque switched off behind the bridge (root only: TIOCEXCL refuses everyone else).
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    let tamper = if root {
        let mut buf = [0u8; 32];
        let n = rtdrive_dynamixel::protocol::write(&mut buf, 2, table::TORQUE_ENABLE.addr, &[0])
            .unwrap();
        use std::io::Write as _;
        std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(emu.path())
            .unwrap()
            .write_all(&buf[..n])
            .unwrap();
        let status = wait_exit_logged(
            &mut plant.0,
            "the plant after its torque was switched off",
            &log,
        );
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        assert_eq!(status.code(), Some(4), "{}", log_tail(&log));
        assert!(
            text.contains("torque switched off behind the bridge"),
            "{}",
            log_tail(&log)
        );
        assert!(
            (0..2).all(|s| emu.register(s, table::TORQUE_ENABLE) == 0),
            "torque off on both servos"
        );
        format!(
            "plant exit {:?}, fault servo_table_changed, both servos' torque off",
            status.code()
        )
    } else {
        signal(&plant.0, libc::SIGTERM);
        assert_exit_0(&mut plant.0, "the plant", &log);
        "skipped (needs root: TIOCEXCL refuses other users' descriptors)".into()
    };
    watch_states(&mut states);
    let report = json_file(&out.join("plant.json"));
    let p = &report["pose"];
    let n = |k: &str| {
        p[k].as_u64()
            .unwrap_or_else(|| panic!("plant.json pose.{k}: {p}"))
    };
    summary!(
        "dynamixel bus: a second plant on the port exit {:?}, naming the holder ({holder}): \
         {named}, the first's torque on after it: {torque_on}; torque switched off behind the \
         bridge: {tamper}",
        second_exit.code(),
    );
    summary!(
        "dynamixel poses: the source sent {future} stamped 1 s ahead, {jumping} 1 m off, \
         {outside} beyond the workspace; a second publisher {flood} ({:.0}/s) 5 m off; the plant \
         counted future {}, jumps {}, outside {}, foreign {} (+{} overwritten unread), \
         superseded {}, taken {}; {seen} published poses in {looks} looks, at most {off:.2e} m \
         from the robot",
        flood as f64 / flood_s,
        n("future"),
        n("jumps"),
        n("outside"),
        n("foreign"),
        n("overwritten"),
        n("superseded"),
        n("accepted"),
    );
    // Each hostile fix is judged once, unless a stall of the receiver or the loop let the next
    // fix replace it unjudged (newest wins): never more, and most of them.
    for (k, sent) in [("future", future), ("jumps", jumping), ("outside", outside)] {
        assert!(
            n(k) <= sent && n(k) * 2 >= sent,
            "{k}: {} of {sent} counted: {p}",
            n(k)
        );
    }
    assert_eq!(n("relocalizations"), 0, "{p}");
    assert!(
        (n("foreign") + n("overwritten")) * 10 >= flood * 9,
        "{flood} sent by the second publisher: {p}"
    );
    // A pose in every state (a refused fix does not invalidate it), ~10 states a look: 4 leave
    // room for the plant's and the test's stalls.
    assert!(
        seen >= 4 * looks,
        "{seen} states with a pose in {looks} looks"
    );
    assert!(
        off < 1e-3,
        "a hostile pose moved the published pose {off} m"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
