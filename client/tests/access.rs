//! Another user's rtdrive: the client refuses with "permission denied" naming the owner and the
//! user to run as, before it touches iceoryx2's files (a node it created there would be files
//! the service user could not remove).

use std::os::unix::process::CommandExt;
use std::process::Command;

#[test]
fn status_as_another_user_is_permission_denied_naming_the_user_to_run_as() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: running the client as another user needs root");
        return;
    }
    let root = format!("/tmp/rtdrive-access-{}/", std::process::id());
    std::fs::create_dir_all(&root).unwrap();
    let before: Vec<_> = std::fs::read_dir(&root).unwrap().collect();
    // A copy the other user can reach (the checkout may sit in a directory only root enters).
    let bin = std::env::temp_dir().join(format!("rtdrive-access-bin-{}", std::process::id()));
    std::fs::copy(env!("CARGO_BIN_EXE_rtdrive"), &bin).unwrap();
    let out = Command::new(&bin)
        .args(["status", "--instance", "robot1", "--service-set"])
        .arg(format!("ipc.root_path=\"{root}\""))
        // `nobody` on Debian.
        .uid(65534)
        .gid(65534)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let after = std::fs::read_dir(&root).unwrap().count();
    std::fs::remove_file(&bin).unwrap();
    std::fs::remove_dir_all(&root).unwrap();
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(&format!("{root} belongs to user root")),
        "{stderr}"
    );
    assert!(stderr.contains("not to nobody"), "{stderr}");
    assert!(stderr.contains("permission denied"), "{stderr}");
    assert!(stderr.contains("sudo -u root rtdrive"), "{stderr}");
    assert_eq!(after, before.len(), "the client created nothing");
}
