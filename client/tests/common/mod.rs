//! Helpers the client's integration tests share: the shipped scenarios, the binary under test,
//! and the daemons started by a test — each test binary in an iceoryx2 setup of its own (root
//! path `/tmp/rtdrive-<test>-<pid>/`, prefix `<t><pid>_`), one instance per test.
#![allow(dead_code)]

use rtdrive_ipc::IpcConfig;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// `config/<name>` of this repository.
pub fn config(name: &str) -> PathBuf {
    rtdrive_testkit::config_path(name)
}

/// Runs `rtdrive` with `args` to completion.
pub fn rtdrive(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rtdrive"))
        .args(args)
        .output()
        .unwrap()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The directory of the `rtdrive` under test (the daemons are built next to it).
pub fn bin_dir() -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_rtdrive"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// Builds the daemons beside the `rtdrive` under test (once per test process) and serialises
/// the tests that start them.
pub fn daemons() -> MutexGuard<'static, ()> {
    static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());
    rtdrive_testkit::build_product_binaries(&bin_dir());
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// `rtdrive replay FILE --json`.
pub fn replay(file: &Path, sets: &[&str]) -> Value {
    let mut args = vec!["replay", file.to_str().unwrap(), "--json"];
    for s in sets {
        args.extend(["--set", s]);
    }
    let o = rtdrive(&args);
    let text = stdout(&o);
    let v: Value = serde_json::from_str(text.lines().last().unwrap_or("null"))
        .unwrap_or_else(|e| panic!("{e}: {text}\n{}", stderr(&o)));
    assert!(
        o.status.success() || !sets.is_empty(),
        "replay failed: {v}\n{}",
        stderr(&o)
    );
    v
}

/// Every command and estimate of the replay equals the recording's, bit for bit.
pub fn assert_bit_exact(v: &Value, min_commands: u64) {
    assert_eq!(v["unmatched_commands"], 0, "{v}");
    assert_eq!(v["command_header_mismatches"], 0, "{v}");
    assert_eq!(v["recorded_commands"], v["recomputed_commands"], "{v}");
    assert!(
        v["recorded_commands"].as_u64().unwrap() >= min_commands,
        "{v}"
    );
    let channels = v["channels"].as_object().unwrap();
    assert!(channels.contains_key("command.u0"), "{v}");
    for (name, c) in channels {
        assert_eq!(c["max_abs_diff"].as_f64(), Some(0.0), "{name}: {v}");
        assert_eq!(c["differing"], 0, "{name}: {v}");
    }
}

/// The test binary's name (`runtime`, `faults`, …): its iceoryx2 setup and temporary files are
/// named after it.
fn tag() -> &'static str {
    env!("CARGO_CRATE_NAME")
}

/// This test process's iceoryx2 root path.
pub fn root_path() -> String {
    format!("/tmp/rtdrive-{}-{}/", tag(), std::process::id())
}

/// This test process's iceoryx2 prefix (files and `/dev/shm` objects): its own, so that
/// shared memory of other runs on the machine never counts as its own.
pub fn prefix() -> String {
    format!("{}{}_", &tag()[..1], std::process::id())
}

/// `--service-set` values that put a daemon or a client into this test process's setup.
pub fn ipc_sets() -> [String; 2] {
    [
        format!("ipc.root_path={}", root_path()),
        format!("ipc.prefix={}", prefix()),
    ]
}

/// [`ipc_sets`] as arguments: `--service-set ROOT --service-set PREFIX`.
pub fn ipc_args() -> Vec<String> {
    ipc_sets()
        .into_iter()
        .flat_map(|s| ["--service-set".to_string(), s])
        .collect()
}

/// The configuration a test's own ports use to meet the daemons of `inst`.
pub fn ipc(inst: &str) -> IpcConfig {
    let mut c = IpcConfig::for_instance(inst);
    c.root_path = root_path();
    c.prefix = prefix();
    c
}

/// A fresh instance name.
pub fn instance() -> String {
    static N: AtomicUsize = AtomicUsize::new(0);
    format!(
        "{}{}-{}",
        &tag()[..1],
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// An empty directory of this test process.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "rtdrive-{}-test-{}/{name}",
        tag(),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A daemon started by the test itself, as a service manager would; killed if still running
/// when dropped.
pub struct Spawned(pub Child);

impl Drop for Spawned {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts daemon `name` on `cfg` for `inst` with `--out out`, its stderr into `out/<name>.log`.
pub fn spawn_daemon(name: &str, cfg: &Path, inst: &str, extra: &[&str], out: &Path) -> Spawned {
    spawn_daemon_logged(
        name,
        cfg,
        inst,
        extra,
        out,
        &out.join(format!("{name}.log")),
    )
}

/// A controller started by a test starts active (a service starts held: the tests of the
/// operating states set `controller.start` themselves, after this, which wins).
pub fn start_args(name: &str) -> Vec<&'static str> {
    if name == "rtdrive-controller" {
        vec!["--service-set", "controller.start=\"active\""]
    } else {
        Vec::new()
    }
}

/// [`spawn_daemon`] with its stderr into `log`.
pub fn spawn_daemon_logged(
    name: &str,
    cfg: &Path,
    inst: &str,
    extra: &[&str],
    out: &Path,
    log: &Path,
) -> Spawned {
    let child = Command::new(bin_dir().join(name))
        .args(["--scenario", cfg.to_str().unwrap(), "--instance", inst])
        .args(ipc_args())
        .args(start_args(name))
        .args(["--out", out.to_str().unwrap()])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(std::fs::File::create(log).unwrap()))
        .spawn()
        .unwrap();
    Spawned(child)
}

/// `rtdrive ARGS --instance INST` on the test's iceoryx2 root, running, its output piped: a run
/// the test watches and stops.
pub fn spawn_rtdrive(args: &[&str], inst: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_rtdrive"))
        .args(args)
        .args(["--instance", inst])
        .args(ipc_args())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// `rtdrive run CFG --clock lockstep --set duration_s=D --out OUT` of instance `inst` on the
/// test's iceoryx2 root, to its end.
pub fn run_lockstep(cfg: &Path, inst: &str, duration_s: f64, out: &Path) -> Output {
    let duration = format!("duration_s={duration_s}");
    let args = [
        "run",
        cfg.to_str().unwrap(),
        "--clock",
        "lockstep",
        "--set",
        &duration,
        "--out",
        out.to_str().unwrap(),
    ];
    spawn_rtdrive(&args, inst).wait_with_output().unwrap()
}

/// `rtdrive status --json` of `inst`, when it succeeds (a controller runs).
pub fn status_json(inst: &str) -> Option<Value> {
    let sets = ipc_args();
    let out = rtdrive(&with_ipc(&["status", "--json", "--instance", inst], &sets));
    out.status
        .success()
        .then(|| serde_json::from_str(&stdout(&out)).unwrap())
}

/// Polls `rtdrive status` until `ok` holds (or panics after 20 s).
pub fn wait_status(inst: &str, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
    poll(Duration::from_millis(100), || status_json(inst).filter(&ok))
        .unwrap_or_else(|| panic!("timed out waiting for {what}"))
}

/// Calls `f` every `every` until it gives a value, for at most 20 s (a hang); `None` then.
pub fn poll<T>(every: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= until {
            return None;
        }
        std::thread::sleep(every);
    }
}

/// Sends `sig` to `child`.
pub fn signal(child: &Child, sig: i32) {
    assert_eq!(unsafe { libc::kill(child.id() as i32, sig) }, 0);
}

/// Waits for `child` to exit (or panics after 20 s).
pub fn wait_exit(child: &mut Child) -> ExitStatus {
    poll(Duration::from_millis(20), || child.try_wait().unwrap()).expect("daemon did not exit")
}

/// A JSON file.
pub fn json_file(p: &Path) -> Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}: {text}", p.display()))
}

/// `args` followed by `ipc` (from [`ipc_args`]), for [`rtdrive`].
pub fn with_ipc<'a>(args: &[&'a str], ipc: &'a [String]) -> Vec<&'a str> {
    let mut v = args.to_vec();
    v.extend(ipc.iter().map(String::as_str));
    v
}

/// `rtdrive ARGS --instance INST` on the test's iceoryx2 setup, to its end; panics unless it
/// succeeds. Its standard output.
pub fn operator(args: &[&str], inst: &str) -> String {
    let sets = ipc_args();
    let mut a = args.to_vec();
    a.extend(["--instance", inst]);
    let out = rtdrive(&with_ipc(&a, &sets));
    assert!(
        out.status.success(),
        "rtdrive {}: {}\n{}",
        args.join(" "),
        stdout(&out),
        stderr(&out)
    );
    stdout(&out)
}
