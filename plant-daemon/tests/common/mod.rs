//! Shared helpers of the integration tests: a private instance and root path per test, the
//! plant binary with light RT settings, and a minimal controller.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

use rtdrive_edge::runtime::{InstanceDir, PairingRecord};
use rtdrive_ipc::{
    open_node, CommandPublisher, IpcConfig, IpcNode, Listener, Pairing, ServiceKind, StateSample,
    StateSubscriber, WheelTorqueCommand,
};

/// The scenario every test runs (dynamic tracking, 1 kHz, force/moment inputs).
pub fn scenario() -> PathBuf {
    rtdrive_testkit::config_path("tracking-bounded-torque.toml")
}

/// A test's instance, root path and output directory; removes them when dropped.
pub struct Env {
    pub ipc: IpcConfig,
    /// The pairing of this test's controller side (threads of this process).
    pub pairing: Pairing,
    /// `ipc` on the pair's real-time services.
    pub rt: IpcConfig,
    pub out: PathBuf,
    /// Removes the root path when the test ends.
    _isolated: rtdrive_testkit::IsolatedIpc,
}

impl Env {
    /// Instance `<tag>-<pid>`, root `/tmp/rtdrive-test-<pid>-<tag>/` (≤ 48 bytes).
    pub fn new(tag: &str) -> Self {
        let pid = std::process::id();
        let isolated = rtdrive_testkit::IsolatedIpc::new(tag);
        let out = std::env::temp_dir().join(format!("rtdrive-plant-out-{pid}-{tag}"));
        let _ = std::fs::remove_dir_all(&out);
        let pairing = Pairing::draw();
        Env {
            ipc: isolated.config.clone(),
            pairing,
            rt: isolated.config.rt(pairing),
            out,
            _isolated: isolated,
        }
    }

    /// The plant binary with this env's instance, root path and `--out`, short light RT
    /// settings (SCHED_FIFO at a low priority, nothing locked or pinned) and `extra` args.
    pub fn plant(&self, extra: &[&str]) -> Command {
        self.plant_to(&self.out, extra)
    }

    /// [`plant`](Self::plant) with another `--out` directory.
    pub fn plant_to(&self, out: &Path, extra: &[&str]) -> Command {
        let mut c = Command::new(env!("CARGO_BIN_EXE_rtdrive-plant"));
        c.arg("--scenario")
            .arg(scenario())
            .arg("--instance")
            .arg(&self.ipc.instance)
            .arg("--service-set")
            .arg(format!("ipc.root_path={}", self.ipc.root_path))
            .arg("--service-set")
            .arg(format!("ipc.prefix={}", self.ipc.prefix))
            .arg("--out")
            .arg(out);
        for s in [
            "plant.rt.fifo_priority=10",
            "plant.rt.lock_memory=false",
            "plant.rt.prefault_stack_bytes=65536",
            "plant.rt.hold_cpu_dma_latency=false",
        ] {
            c.arg("--service-set").arg(s);
        }
        c.args(extra);
        c.stdout(Stdio::piped()).stderr(Stdio::piped());
        c
    }

    /// Writes this env's pairing for this process into the instance's runtime directory, as a
    /// starting controller does: a plant then applies commands of origin `self.pairing`.
    pub fn pair(&self) {
        pair_with(&self.ipc, self.pairing);
    }

    /// Opens a node named like a benchmark harness of this instance.
    pub fn node(&self) -> IpcNode {
        open_node(&self.ipc, &format!("rtdrive-bench-{}", self.ipc.instance)).unwrap()
    }

    /// `DIR/plant.json`, parsed.
    pub fn report(&self) -> serde_json::Value {
        let path = self.out.join("plant.json");
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        serde_json::from_str(&text).unwrap()
    }
}

impl Drop for Env {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.out);
    }
}

/// Waits for `child` at most `limit`; kills it and panics when it takes longer.
pub fn wait_with_limit(mut child: Child, limit: Duration) -> Output {
    let start = Instant::now();
    loop {
        match child.try_wait().unwrap() {
            Some(_) => return child.wait_with_output().unwrap(),
            None if start.elapsed() > limit => {
                let _ = child.kill();
                let out = child.wait_with_output().unwrap();
                panic!(
                    "plant still running after {limit:?}; stderr:\n{}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            None => std::thread::sleep(Duration::from_millis(10)),
        }
    }
}

/// Exit code, with stderr in the panic message when killed by a signal.
pub fn code(status: ExitStatus, stderr: &[u8]) -> i32 {
    status.code().unwrap_or_else(|| {
        panic!(
            "plant killed by a signal: {status}; stderr:\n{}",
            String::from_utf8_lossy(stderr)
        )
    })
}

/// Writes `pairing` for this process into `ipc`'s runtime directory (as a controller does).
pub fn pair_with(ipc: &IpcConfig, pairing: Pairing) {
    InstanceDir::of(ipc)
        .write_pairing(&PairingRecord::of_this_process(pairing))
        .unwrap();
}

/// A minimal controller: answers every state with a command of its choice, on the pair's
/// real-time services of a pairing of its own (written for the plant, as a controller does).
pub struct MiniController {
    pub pairing: Pairing,
    pub state_rx: StateSubscriber,
    pub state_wake: Listener,
    pub cmd_tx: CommandPublisher,
    pub seq: u64,
    /// Every state received, in order.
    pub states: Vec<StateSample>,
}

impl MiniController {
    /// Opens the ports on `node` (before the plant starts, so nothing is missed).
    pub fn open(node: &IpcNode, ipc: &IpcConfig) -> Self {
        let pairing = Pairing::draw();
        let rt = ipc.rt(pairing);
        let ctl = MiniController {
            pairing,
            state_rx: StateSubscriber::builder(node, &rt)
                .buffer_size(16)
                .create()
                .unwrap(),
            state_wake: Listener::create(node, &rt, ServiceKind::State).unwrap(),
            cmd_tx: CommandPublisher::create(node, &rt).unwrap(),
            seq: 0,
            states: Vec::new(),
        };
        pair_with(ipc, pairing);
        ctl
    }

    /// Waits up to `wait` for states and answers each with `answer(state)` (`None`: no
    /// answer). Returns the END_OF_RUN state once it arrives.
    pub fn serve(
        &mut self,
        wait: Duration,
        mut answer: impl FnMut(&StateSample) -> Option<(u32, [f64; 2])>,
    ) -> Option<StateSample> {
        let _ = self.state_wake.wait_timeout(wait);
        while let Some(s) = self.state_rx.try_receive().unwrap() {
            self.states.push(s);
            if s.has(StateSample::END_OF_RUN) {
                return Some(s);
            }
            if let Some((kind, u)) = answer(&s) {
                self.seq += 1;
                let now = rtdrive_rt::monotonic_now_ns();
                self.cmd_tx
                    .publish(&WheelTorqueCommand {
                        seq: self.seq,
                        answers_seq: s.seq,
                        t_release_ns: now,
                        t_publish_ns: now,
                        u,
                        kind,
                        mode: 0,
                        flags: 0,
                        incarnation: s.incarnation,
                        origin: self.pairing.0,
                    })
                    .unwrap();
                self.cmd_tx.notify().unwrap();
            }
        }
        None
    }
}

/// A counter of the report.
pub fn counter(report: &serde_json::Value, name: &str) -> u64 {
    report["counters"][name]
        .as_u64()
        .unwrap_or_else(|| panic!("counter {name} missing in {report}"))
}

/// A started plant loop (simulator, the test scenario) on its own node, paired with
/// `env.pairing` (a controller of this process on `env.rt`). The consumers of its record, event
/// and telemetry rings are kept alive but never read (the rings are large enough for a test).
pub fn plant_loop(
    env: &Env,
    realtime: bool,
) -> rtdrive_plant::driver::PlantLoop<rtdrive_loop::backend::SimulatorBackend> {
    use rtdrive_loop::backend::SimulatorBackend;
    use rtdrive_loop::plant::{CoreConfig, PlantCore, SharedStatus};
    use rtdrive_plant::driver::{LoopPorts, PairingSlot, PlantLoop};
    let setup = rtdrive_config::load(scenario()).unwrap().setup;
    let node =
        rtdrive_ipc::open_node(&env.ipc, &format!("rtdrive-plant-{}", env.ipc.instance)).unwrap();
    let slot = std::sync::Arc::new(PairingSlot::default());
    slot.wanted
        .store(env.pairing.0, std::sync::atomic::Ordering::Release);
    let (telemetry, telemetry_rx) = rtdrive_rt::Handoff::new(4096).unwrap().split();
    let mut ports = LoopPorts::new(node, &env.ipc, slot, telemetry);
    let (rec, rec_rx) = rtdrive_rt::Handoff::new(4096).unwrap().split();
    let (ev, ev_rx) = rtdrive_rt::Handoff::new(4096).unwrap().split();
    std::mem::forget((rec_rx, ev_rx, telemetry_rx));
    let mut cfg = CoreConfig::for_setup(&setup, 3, realtime);
    cfg.origin = ports.pair_now().unwrap();
    let mut core = PlantCore::new(
        cfg,
        SimulatorBackend::from_setup(&setup),
        rec,
        ev,
        std::sync::Arc::new(SharedStatus::default()),
    );
    core.start().unwrap();
    PlantLoop::new(core, ports)
}
