//! What a power cut keeps of a recording: the file's name (its directory is synced right after
//! the file is created, at the start and at every rotation) and, with
//! `RecorderOptions::sync_on_flush`, every second of log time (an `fdatasync` at each
//! time-based flush). Seen in the system calls of a child process under `strace`; skipped with
//! a message without it. And the names: a recorder with `create_new` never opens a file that
//! exists.

mod common;

use std::path::PathBuf;

use common::*;
use rtdrive_record::*;

const CHILD: &str = "RTDRIVE_RECORD_DURABILITY_CHILD";

/// Seconds of log time the child records, one time-based flush per second.
const SECONDS: u64 = 5;

#[test]
#[ignore = "child process of the durability test"]
fn synced_recorder_child() {
    let Ok(dir) = std::env::var(CHILD) else {
        return;
    };
    let path = PathBuf::from(dir).join("controller-1-2.mcap");
    let options = RecorderOptions {
        sync_on_flush: true,
        create_new: true,
        ..Default::default()
    };
    let mut rec = Recorder::create(&path, options, RunInfo::new("controller")).unwrap();
    // 10 cycles per second of log time.
    for k in 0..SECONDS * 10 {
        for r in cycle(k, 1_000_000_000 + 100_000_000 * k) {
            rec.write(&r).unwrap();
        }
    }
    rec.finish().unwrap();
}

#[test]
fn a_synced_recording_syncs_its_directory_at_creation_and_its_data_at_every_flush() {
    let dir = temp_dir("durability");
    let exe = std::env::current_exe().unwrap();
    let trace = match rtdrive_testkit::strace::trace_test(
        &exe,
        "synced_recorder_child",
        &[(CHILD, dir.to_str().unwrap())],
        "openat,fsync,fdatasync",
    ) {
        Err(why) => {
            eprintln!("skipped: {why}");
            return;
        }
        Ok(trace) => trace.unwrap(),
    };
    let file = dir.join("controller-1-2.mcap");
    let created = trace
        .iter()
        .position(|l| l.contains(file.to_str().unwrap()) && l.contains("O_EXCL"))
        .unwrap_or_else(|| {
            panic!(
                "no O_EXCL creation of {}:\n{}",
                file.display(),
                trace.join("\n")
            )
        });
    let fd = trace[created]
        .rsplit("= ")
        .next()
        .unwrap()
        .trim()
        .to_string();
    let dir_synced = rtdrive_testkit::strace::dir_syncs(&trace)
        .iter()
        .any(|(i, p)| *i > created && std::path::Path::new(p) == dir);
    assert!(
        dir_synced,
        "the directory is not synced after the creation:\n{}",
        trace.join("\n")
    );
    // The writer's descriptor is duplicated for syncing: count the data syncs of any fd after
    // the creation, less the directory's.
    let data_syncs = trace[created..]
        .iter()
        .filter(|l| l.contains("fdatasync(") && l.trim_end().ends_with("= 0"))
        .count();
    assert!(
        data_syncs as u64 >= SECONDS - 1,
        "{data_syncs} fdatasync calls for {SECONDS} s of log time (fd {fd}):\n{}",
        trace.join("\n")
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_recorder_that_must_not_overwrite_passes_over_every_name_that_exists() {
    let dir = temp_dir("create-new");
    let base = dir.join("controller-1700000000-42.mcap");
    std::fs::write(&base, b"another start's recording").unwrap();
    std::fs::write(rotated_path(&base, 1), b"and its rotation").unwrap();
    let options = RecorderOptions {
        create_new: true,
        ..Default::default()
    };
    let mut rec = Recorder::create(&base, options.clone(), RunInfo::new("controller")).unwrap();
    assert_eq!(rec.current_path(), Some(rotated_path(&base, 2).as_path()));
    for r in cycle(0, 1_000) {
        rec.write(&r).unwrap();
    }
    // Its own rotation goes on past the names of a second recorder of the same base.
    let mut second = Recorder::create(&base, options, RunInfo::new("controller")).unwrap();
    assert_eq!(
        second.current_path(),
        Some(rotated_path(&base, 3).as_path())
    );
    rec.rotate().unwrap();
    assert_eq!(rec.current_path(), Some(rotated_path(&base, 4).as_path()));
    second.write(&cycle(1, 2_000)[0]).unwrap();
    let first = rec.finish().unwrap();
    second.finish().unwrap();
    assert_eq!(std::fs::read(&base).unwrap(), b"another start's recording");
    assert_eq!(
        std::fs::read(rotated_path(&base, 1)).unwrap(),
        b"and its rotation"
    );
    assert_eq!(first.files.len(), 2);
    for i in [2, 3, 4] {
        read_file(rotated_path(&base, i)).unwrap();
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
