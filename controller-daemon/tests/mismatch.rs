//! A plant that runs another scenario is a configuration error: the controller reads the plant's
//! status (scenario digest and period), stops, and exits 2 naming both.

use rtdrive_ipc::{open_node, IpcConfig, PlantStatus, PlantStatusPublisher};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn a_plant_with_another_scenario_digest_stops_the_controller_with_exit_2() {
    let pid = std::process::id();
    let instance = format!("mm{pid}");
    let root = format!("/tmp/rtdrive-mm{pid}/");
    let mut ipc = IpcConfig::for_instance(instance.clone());
    ipc.root_path = root.clone();
    ipc.prefix = format!("mm{pid:x}_");
    let scenario = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/tracking-bounded-torque.toml"
    );
    let mut child = Command::new(env!("CARGO_BIN_EXE_rtdrive-controller"))
        .args([
            "--scenario",
            scenario,
            "--instance",
            &instance,
            "--clock",
            "lockstep",
        ])
        .args(["--service-set", &format!("ipc.root_path=\"{root}\"")])
        .args(["--service-set", &format!("ipc.prefix=\"{}\"", ipc.prefix)])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let node = open_node(&ipc, "rtdrive-test-fake-plant").unwrap();
    let status = PlantStatusPublisher::create(&node, &ipc).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let code = loop {
        let _ = status.publish(&PlantStatus {
            seq: 1,
            scenario_digest: 0x1234,
            period_ns: 1_000_000,
            pid,
            ..Default::default()
        });
        if let Some(s) = child.try_wait().unwrap() {
            break s.code();
        }
        assert!(Instant::now() < deadline, "the controller did not stop");
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("configs disagree") && stderr.contains("0000000000001234"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&root);
}
