//! A crashed daemon's resources are reclaimed when a new node is created, so a
//! restarted plant can take the single publisher slot again while the controller's
//! subscriber keeps running.
//!
//! The "plant" is this test binary re-run as a child process (selected by an
//! environment variable) that creates a publisher and then exits without cleanup.

mod common;

use std::process::{Command, Stdio};

use common::TestEnv;
use rtdrive_ipc::*;

const CHILD_ENV: &str = "RTDRIVE_IPC_TEST_CRASH_CHILD";

/// Child side: become the plant, publish once, exit without dropping anything.
fn crash_child(spec: &str) -> ! {
    let mut parts = spec.split('|');
    let (instance, root_path, prefix) = (
        parts.next().unwrap(),
        parts.next().unwrap(),
        parts.next().unwrap(),
    );
    let mut config = IpcConfig::for_instance(instance);
    config.root_path = root_path.to_owned();
    config.prefix = prefix.to_owned();
    let instance = config.instance_name().unwrap();
    let node = open_node(&config, &node_name(Role::Plant, &instance)).unwrap();
    let tx = StatePublisher::create(&node, &config).unwrap();
    tx.publish(&StateSample {
        seq: 1,
        ..Default::default()
    })
    .unwrap();
    // exit() runs no destructors: the node and port are left behind as by a crash
    // (without the core dump of abort()).
    std::process::exit(3);
}

#[test]
fn crashed_publisher_is_replaced_after_restart() {
    if let Ok(spec) = std::env::var(CHILD_ENV) {
        crash_child(&spec);
    }

    let env = TestEnv::new("restart");
    let cfg = &env.config;
    let instance = cfg.instance_name().unwrap();
    let controller = open_node(cfg, &node_name(Role::Controller, &instance)).unwrap();
    let mut state_rx = StateSubscriber::create(&controller, cfg).unwrap();

    let status = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "crashed_publisher_is_replaced_after_restart",
            "--nocapture",
        ])
        .env(
            CHILD_ENV,
            format!("{}|{}|{}", cfg.instance, cfg.root_path, cfg.prefix),
        )
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(!status.success(), "child was expected to exit with 3");

    assert_eq!(state_rx.take_latest().unwrap().map(|s| s.seq), Some(1));
    let dead: Vec<_> = list_processes(cfg)
        .unwrap()
        .into_iter()
        .filter(|p| p.role == Role::Plant)
        .collect();
    assert_eq!(dead.len(), 1, "{dead:?}");
    assert_eq!(dead[0].liveness, Liveness::Dead);
    assert!(!role_alive(cfg, Role::Plant).unwrap());

    // The restarted plant: creating its node removes the dead one's resources, which
    // frees the service's only publisher slot.
    let plant = open_node(cfg, &node_name(Role::Plant, &instance)).unwrap();
    let tx = StatePublisher::create(&plant, cfg).unwrap();
    assert!(role_alive(cfg, Role::Plant).unwrap());
    assert!(list_processes(cfg)
        .unwrap()
        .iter()
        .all(|p| p.liveness == Liveness::Alive));

    tx.publish(&StateSample {
        seq: 1,
        ..Default::default()
    })
    .unwrap();
    assert_eq!(state_rx.take_latest().unwrap().map(|s| s.seq), Some(1));
    assert_eq!(
        state_rx.stats().restarts,
        1,
        "seq restarted with the new plant"
    );
}
