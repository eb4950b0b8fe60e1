//! A power cut keeps what was renamed into place: every atomic write (reports, histograms,
//! `estimates.toml`, the bridge's `odometry.json`) and every kept previous file (`run.csv` →
//! `run.previous.csv`) is followed by an `fsync` of its directory. Seen in the system calls of a
//! child process under `strace`; skipped with a message without it.

use std::path::PathBuf;

use rtdrive_edge::files::{keep_previous, write_bytes_atomically};

const CHILD: &str = "RTDRIVE_DURABILITY_CHILD";

#[test]
#[ignore = "child process of the durability test"]
fn atomic_writes_child() {
    let Ok(dir) = std::env::var(CHILD) else {
        return;
    };
    let dir = PathBuf::from(dir);
    write_bytes_atomically(&dir.join("controller.json"), b"{}").unwrap();
    write_bytes_atomically(&dir.join("controller.json"), b"{\"again\": 1}").unwrap();
    write_bytes_atomically(&dir.join("odometry.json"), b"{\"pose\": [0, 0, 0]}").unwrap();
    std::fs::write(dir.join("run.csv"), "t,x\n0,1\n").unwrap();
    assert!(keep_previous(&dir.join("run.csv")).unwrap().is_some());
}

#[test]
fn every_rename_into_place_is_followed_by_an_fsync_of_its_directory() {
    let dir = std::env::temp_dir().join(format!("rtdrive-durability-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let exe = std::env::current_exe().unwrap();
    let trace = match rtdrive_testkit::strace::trace_test(
        &exe,
        "atomic_writes_child",
        &[(CHILD, dir.to_str().unwrap())],
        "openat,rename,renameat,renameat2,fsync,fdatasync",
    ) {
        Err(why) => {
            eprintln!("skipped: {why}");
            let _ = std::fs::remove_dir_all(&dir);
            return;
        }
        Ok(trace) => trace.unwrap(),
    };
    let (renames, unsynced) = rtdrive_testkit::strace::unsynced_renames(&trace);
    assert_eq!(renames, 4, "{}", trace.join("\n"));
    assert!(
        unsynced.is_empty(),
        "renames without a directory fsync: {unsynced:?}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
