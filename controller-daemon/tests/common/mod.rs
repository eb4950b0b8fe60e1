//! What the controller daemon's tests share: the daemon started as its unit starts it, and a
//! fake plant that publishes states and reads the commands.

#![allow(dead_code)]

use rtdrive_ipc::{
    open_node, CommandSubscriber, ControllerStatus, IpcConfig, IpcNode, StatePublisher,
    StateSample, StatusSubscriber, WheelTorqueCommand,
};
use std::process::{Child, Command, Stdio};

/// A controller of its own instance and iceoryx2 root, and a fake plant beside it.
pub struct Rig {
    pub child: Child,
    pub root: String,
    /// The daemon's stderr (a file: a pipe nobody reads would block it once full).
    pub log: std::path::PathBuf,
    _node: IpcNode,
    states: StatePublisher,
    commands: CommandSubscriber,
    status_rx: StatusSubscriber<ControllerStatus>,
    last_status: Option<ControllerStatus>,
    init: rtdrive_control::PlantState,
    seq: u64,
}

pub const SCENARIO: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../config/dynamic-adaptive.toml"
);

impl Rig {
    /// Starts `rtdrive-controller` (realtime clock) with `env` added to its environment.
    pub fn start(tag: &str, env: &[(&str, &str)]) -> Rig {
        Rig::start_with(tag, env, &[])
    }

    /// [`Rig::start`] with more arguments (`--out DIR`, `--record FILE`).
    pub fn start_with(tag: &str, env: &[(&str, &str)], args: &[&str]) -> Rig {
        let pid = std::process::id();
        let instance = format!("{tag}{pid}");
        let root = format!("/tmp/rtdrive-{tag}{pid}/");
        let mut ipc = IpcConfig::for_instance(instance.clone());
        ipc.root_path = root.clone();
        // A prefix of its own: the node-counter segment is one per prefix on the machine.
        ipc.prefix = format!("{tag}{pid:x}_").chars().take(12).collect();
        let log = std::env::temp_dir().join(format!("rtdrive-{tag}{pid}.log"));
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_rtdrive-controller"));
        cmd.args(["--scenario", SCENARIO, "--instance", &instance])
            .args(["--clock", "realtime"])
            .args(["--service-set", &format!("ipc.root_path=\"{root}\"")])
            // The law's commands are what these tests look at: start active.
            .args(["--service-set", "controller.start=\"active\""])
            .args(["--service-set", &format!("ipc.prefix=\"{}\"", ipc.prefix)])
            .args(args)
            .stderr(Stdio::from(std::fs::File::create(&log).unwrap()));
        for (k, v) in env {
            cmd.env(k, v);
        }
        let child = cmd.spawn().unwrap();
        // The fake plant pairs with the controller as the plant does: from `pairing.json`.
        let runtime = rtdrive_edge::runtime::InstanceDir::of(&ipc);
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        let pairing = loop {
            if let Some(p) = runtime.pairing().ok().flatten().and_then(|r| r.pairing()) {
                break p;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "the controller wrote no pairing into {}",
                runtime.path().display()
            );
            std::thread::sleep(std::time::Duration::from_millis(5));
        };
        let rt = ipc.rt(pairing);
        let node = open_node(&ipc, "rtdrive-test-fake-plant").unwrap();
        let states = StatePublisher::create(&node, &rt).unwrap();
        let commands = CommandSubscriber::create(&node, &rt).unwrap();
        let status_rx = StatusSubscriber::<ControllerStatus>::create(&node, &ipc).unwrap();
        let init = rtdrive_config::load(SCENARIO).unwrap().setup.initial_state;
        Rig {
            child,
            root,
            log,
            _node: node,
            states,
            commands,
            status_rx,
            last_status: None,
            init,
            seq: 0,
        }
    }

    /// Publishes the next state (a simulated plant standing at the initial pose).
    pub fn publish_state(&mut self) {
        let s = StateSample {
            seq: self.seq,
            t_pub_ns: rtdrive_rt::monotonic_now_ns(),
            sim_time_s: self.seq as f64 * 1e-3,
            x: self.init.x,
            y: self.init.y,
            theta: self.init.theta,
            v: self.init.v,
            omega: self.init.omega,
            flags: StateSample::VALID_POSE | StateSample::VALID_VELOCITY | StateSample::SIMULATED,
            ..Default::default()
        };
        self.states.publish(&s).unwrap();
        self.states.notify().unwrap();
        self.seq += 1;
    }

    /// The commands received since the last call.
    pub fn commands(&mut self) -> Vec<WheelTorqueCommand> {
        let mut v = Vec::new();
        while let Some(c) = self.commands.try_receive().unwrap() {
            v.push(c);
        }
        v
    }

    /// The controller's newest status, if one came.
    pub fn status(&mut self) -> Option<rtdrive_ipc::ControllerStatus> {
        if let Ok(Some(s)) = self.status_rx.take_latest() {
            self.last_status = Some(s);
        }
        self.last_status
    }

    /// What the daemon wrote to stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Sends `signal` to the daemon.
    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on the child's pid.
        assert_eq!(unsafe { libc::kill(self.child.id() as i32, signal) }, 0);
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.root);
        let _ = std::fs::remove_file(&self.log);
    }
}
