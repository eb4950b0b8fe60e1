//! A plant that runs another scenario is a configuration fault: the controller reads the
//! plant's status (scenario digest and period), names both, latches the fault
//! `scenario_mismatch` (no motion) and stays up, holding, until a matching plant is there and an
//! operator resets it; a signal still ends it with exit 0.

use rtdrive_ipc::{
    open_node, ControllerStatus, FaultCause, IpcConfig, OperatingState, PlantStatus,
    PlantStatusPublisher, StatusSubscriber,
};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn a_plant_with_another_scenario_digest_latches_a_mismatch_fault_and_the_controller_holds() {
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
    let log = std::env::temp_dir().join(format!("rtdrive-mm{pid}.log"));
    let mut child = Command::new(env!("CARGO_BIN_EXE_rtdrive-controller"))
        .args([
            "--scenario",
            scenario,
            "--instance",
            &instance,
            "--clock",
            "realtime",
        ])
        .args(["--service-set", &format!("ipc.root_path=\"{root}\"")])
        .args(["--service-set", &format!("ipc.prefix=\"{}\"", ipc.prefix)])
        .stderr(Stdio::from(std::fs::File::create(&log).unwrap()))
        .spawn()
        .unwrap();
    let node = open_node(&ipc, "rtdrive-test-fake-plant").unwrap();
    let status = PlantStatusPublisher::create(&node, &ipc).unwrap();
    let mut controller = StatusSubscriber::<ControllerStatus>::create(&node, &ipc).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let faulted = loop {
        let _ = status.publish(&PlantStatus {
            seq: 1,
            scenario_digest: 0x1234,
            period_ns: 1_000_000,
            pid,
            ..Default::default()
        });
        assert!(
            child.try_wait().unwrap().is_none(),
            "the controller ended: {}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        if let Ok(Some(s)) = controller.take_latest() {
            if s.operating() == Ok(OperatingState::Fault) {
                break s;
            }
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            panic!(
                "no fault latched: {}",
                std::fs::read_to_string(&log).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(faulted.fault(), Ok(FaultCause::ScenarioMismatch));
    // A signal still ends it cleanly.
    // SAFETY: kill(2) of our own child.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let code = child.wait().unwrap().code();
    let stderr = std::fs::read_to_string(&log).unwrap_or_default();
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        stderr.contains("configs disagree")
            && stderr.contains("0000000000001234")
            && stderr.contains("scenario_mismatch"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_file(&log);
}
