//! A disk that fills during a run: the plant says so when it happens, not at exit, and its loop
//! goes on (its status says an output failed); once there is room again its report gets out and
//! says what is missing, no temporary file is left, and the exit code is 5 (an output is
//! incomplete: the units never restart on it). The disk is a small tmpfs
//! mounted over the run's `--out` (root only, as CI runs; elsewhere the test says it could not
//! mount one and checks nothing).

mod common;

use common::{code, wait_with_limit, Env};
use rtdrive_testkit::tmpfs::{fill, Tmpfs};
use std::process::Stdio;
use std::time::{Duration, Instant};

const LIMIT: Duration = Duration::from_secs(60);

#[test]
fn a_recording_that_fills_the_disk_is_logged_when_it_happens_and_the_exit_code_says_so() {
    let env = Env::new("fullrec");
    let out = env.out.join("disk");
    let disk = match Tmpfs::mount(&out, 4 << 20) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("not run: could not mount a tmpfs for the full disk ({e}); needs root");
            return;
        }
    };
    let log_path = env.out.join("plant.log");
    let rec = disk.dir().join("plant.mcap");
    let mut child = env
        .plant_to(
            disk.dir(),
            &["--set", "duration_s=60", "--record", rec.to_str().unwrap()],
        )
        .stderr(Stdio::from(std::fs::File::create(&log_path).unwrap()))
        .spawn()
        .unwrap();
    let log = || std::fs::read_to_string(&log_path).unwrap_or_default();
    let start = Instant::now();
    // The recording has begun: the file and its first chunk are out.
    while std::fs::metadata(&rec).map_or(0, |m| m.len()) < 4096 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "plant ended:\n{}",
            log()
        );
        assert!(start.elapsed() < LIMIT, "no recording:\n{}", log());
        std::thread::sleep(Duration::from_millis(20));
    }
    // Another writer fills the disk.
    let filler = disk.dir().join("filler");
    let filled = fill(&filler);
    while !log().contains("error: recording stopped:") {
        assert!(
            child.try_wait().unwrap().is_none(),
            "plant ended:\n{}",
            log()
        );
        assert!(
            start.elapsed() < LIMIT,
            "no full-disk error logged during the run:\n{}",
            log()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let said = log();
    assert!(said.contains("No space left on device"), "{said}");
    // The loop goes on, and its status says an output failed.
    let node = rtdrive_ipc::open_node(&env.ipc, "rtdrive-test-status-reader").unwrap();
    let mut status =
        rtdrive_ipc::StatusSubscriber::<rtdrive_ipc::PlantStatus>::create(&node, &env.ipc).unwrap();
    let mut flagged = None;
    while flagged.is_none() {
        if let Ok(Some(s)) = status.take_latest() {
            if s.flags & rtdrive_ipc::PlantStatus::OUTPUT_FAILED != 0 {
                flagged = Some(s.ticks);
            }
        }
        assert!(
            start.elapsed() < LIMIT,
            "no status flagged the failed output:\n{}",
            log()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    let later = status.take_latest().ok().flatten().map_or(0, |s| s.ticks);
    assert!(
        child.try_wait().unwrap().is_none() && later > flagged.unwrap(),
        "the loop stopped with its output:\n{}",
        log()
    );
    // Room again (the other writer's file removed), then the end of the run.
    std::fs::remove_file(&filler).unwrap();
    // SAFETY: plain kill(2) of our own child.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let done = wait_with_limit(child, LIMIT);
    let said = log();
    assert_eq!(
        code(done.status, &done.stderr),
        5,
        "an incomplete recording is an incomplete output (5), not a failure that restarts:\n{said}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(disk.dir().join("plant.json")).unwrap())
            .unwrap();
    assert_eq!(report["end"], "signal");
    let error = report["recording"]["error"].as_str().unwrap_or_default();
    assert!(error.contains("No space left"), "{}", report["recording"]);
    assert!(disk.dir().join("plant-wake_lateness.hgrm").is_file());
    let names: Vec<String> = std::fs::read_dir(disk.dir())
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        !names.iter().any(|n| n.ends_with(".tmp")),
        "temporary files left: {names:?}"
    );
    // What the recording holds is readable up to its last complete chunk.
    let recorded = rtdrive_record::read_file(&rec).expect("the recording reads");
    let ticks = recorded.of(rtdrive_record::Topic::PlantTick).count();
    assert!(ticks > 0, "no tick in the recording");
    eprintln!("outputs: {ticks} ticks readable in the recording");
    eprintln!(
        "outputs: the filler took {filled} bytes; recording stopped: {error}; files {names:?}"
    );
}
