//! A disk that fills during a run: the controller says so when it happens, not at exit, and
//! still writes its report, with no temporary file left. `run.csv` is pointed at `/dev/full`,
//! where every write fails with ENOSPC, as on a full disk. The loop goes on; the exit code at the
//! end is 5. (A recording on a full disk fails at once: its header and attachments are written
//! at start, and the daemon exits 1 naming it.)

mod common;

use std::time::{Duration, Instant};

#[test]
fn a_full_disk_is_logged_while_the_loop_runs_and_the_report_is_still_written() {
    let out = std::env::temp_dir().join(format!("rtdrive-full-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).unwrap();
    std::os::unix::fs::symlink("/dev/full", out.join("run.csv")).unwrap();
    let mut rig = common::Rig::start_with("full", &[], &["--out", out.to_str().unwrap()]);
    // States at ~1 kHz until the failure is in the log, while the daemon still runs.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        assert!(
            rig.child.try_wait().unwrap().is_none(),
            "the controller ended early:\n{}",
            rig.stderr()
        );
        let log = rig.stderr();
        if log.contains("error: run.csv stopped at t = ") {
            assert!(log.contains("No space left on device"), "{log}");
            break;
        }
        assert!(
            Instant::now() < deadline,
            "no full-disk error logged during the run:\n{log}"
        );
        rig.publish_state();
        rig.commands();
        std::thread::sleep(Duration::from_millis(1));
    }
    let report = stopped_incomplete(&mut rig, deadline, &out);
    assert!(
        report["csv_error"]
            .as_str()
            .is_some_and(|e| e.contains("No space left")),
        "{}",
        report["csv_error"]
    );
    assert_eq!(report["ended_by"], "signal");
    assert!(
        has_hgrm(&out),
        "the histograms were written after the report"
    );
    let temps = temporary_files(&out);
    assert!(temps.is_empty(), "temporary files left: {temps:?}");
    let _ = std::fs::remove_dir_all(&out);
}

/// SIGTERM, the exit awaited (states kept coming), and `controller.json`: an incomplete output
/// is exit 5 (the units never restart on it), reported, never hidden.
fn stopped_incomplete(
    rig: &mut common::Rig,
    deadline: Instant,
    out: &std::path::Path,
) -> serde_json::Value {
    rig.signal(libc::SIGTERM);
    let status = loop {
        if let Some(s) = rig.child.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "the controller did not stop");
        rig.publish_state();
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(status.code(), Some(5), "{}", rig.stderr());
    serde_json::from_str(&std::fs::read_to_string(out.join("controller.json")).unwrap()).unwrap()
}

/// The `.tmp` files in `dir`.
fn temporary_files(dir: &std::path::Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect()
}

fn has_hgrm(dir: &std::path::Path) -> bool {
    std::fs::read_dir(dir)
        .unwrap()
        .filter_map(Result::ok)
        .any(|e| e.file_name().to_string_lossy().ends_with(".hgrm"))
}

/// The recording meets a full disk mid-run (a small tmpfs that another writer fills; root only,
/// as CI runs): said when it happens, the loop goes on, and once there is room again the report
/// gets out, names the error, and the exit code is 1.
#[test]
fn a_recording_that_fills_the_disk_is_logged_when_it_happens_and_the_exit_code_says_so() {
    use rtdrive_testkit::tmpfs::{fill, Tmpfs};
    let base = std::env::temp_dir().join(format!("rtdrive-fullrec-{}", std::process::id()));
    let disk = match Tmpfs::mount(&base, 4 << 20) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("not run: could not mount a tmpfs for the full disk ({e}); needs root");
            return;
        }
    };
    let out = disk.dir().to_path_buf();
    let rec = out.join("controller.mcap");
    let mut rig = common::Rig::start_with(
        "fullrec",
        &[],
        &[
            "--out",
            out.to_str().unwrap(),
            "--record",
            rec.to_str().unwrap(),
        ],
    );
    let deadline = Instant::now() + Duration::from_secs(60);
    let step = |rig: &mut common::Rig, what: &str| {
        assert!(
            rig.child.try_wait().unwrap().is_none(),
            "the controller ended early:\n{}",
            rig.stderr()
        );
        assert!(Instant::now() < deadline, "{what}:\n{}", rig.stderr());
        rig.publish_state();
        std::thread::sleep(Duration::from_millis(1));
        rig.commands().len()
    };
    while std::fs::metadata(&rec).map_or(0, |m| m.len()) < 4096 {
        step(&mut rig, "no recording");
    }
    let filler = out.join("filler");
    let filled = fill(&filler);
    while !rig.stderr().contains("error: recording stopped:") {
        step(&mut rig, "no full-disk error logged during the run");
    }
    assert!(
        rig.stderr().contains("No space left on device"),
        "{}",
        rig.stderr()
    );
    // The loop goes on: commands still answer states, and the status says an output failed.
    let mut answered = 0;
    for _ in 0..300 {
        answered += step(&mut rig, "the loop stopped");
    }
    assert!(answered > 0, "no command after the recording stopped");
    while rig
        .status()
        .is_none_or(|s| s.flags & rtdrive_ipc::ControllerStatus::OUTPUT_FAILED == 0)
    {
        step(&mut rig, "no status flagged the failed output");
    }
    std::fs::remove_file(&filler).unwrap();
    let report = stopped_incomplete(&mut rig, deadline, &out);
    let error = report["recording"]["error"].as_str().unwrap_or_default();
    assert!(error.contains("No space left"), "{}", report["recording"]);
    assert!(has_hgrm(&out));
    let temps = temporary_files(&out);
    assert!(temps.is_empty(), "temporary files left: {temps:?}");
    eprintln!(
        "outputs: filler {filled} bytes; {answered} commands after the recording stopped; {error}"
    );
}
