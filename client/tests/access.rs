//! Another user's rtdrive: the client refuses with "permission denied" naming the owner and the
//! user to run as, before it touches iceoryx2's files (a node it created there would be files
//! the service user could not remove); and another user cannot overwrite the running instance's
//! shared memory, nor create the next boot's before the daemons do.

mod common;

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

/// `sh -c CMD` as user `nobody` (uid and gid 65534 on Debian, no supplementary groups: the
/// standard library drops root's when it changes the uid).
fn as_nobody(cmd: &str) -> std::process::Output {
    Command::new("sh")
        .args(["-c", cmd])
        .uid(65534)
        .gid(65534)
        .output()
        .unwrap()
}

/// The node-counter segments of `prefix` in `/dev/shm`.
fn segments(prefix: &str) -> Vec<std::path::PathBuf> {
    let mut c = rtdrive_ipc::IpcConfig::for_instance("x");
    c.prefix = prefix.to_string();
    rtdrive_ipc::global_segments(&c)
}

/// The shared memory belongs to the service: with `ipc.boot_prefix` the running instance's
/// node-counter segment is closed to other users (so `nobody` cannot overwrite it), the prefix
/// lives in a root path `nobody` cannot enter, and after a reboot (the root path and
/// `/dev/shm` emptied) a new prefix is drawn, so the segment `nobody` planted under the prefix
/// it saw keeps nothing from starting — as it does with the prefix fixed.
#[test]
fn another_user_can_neither_overwrite_the_running_segment_nor_create_the_next_boots_first() {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: running as another user needs root");
        return;
    }
    let _one = common::daemons();
    let pid = std::process::id();
    let root = format!("/tmp/rtdrive-bootp-{pid}/");
    let _ = std::fs::remove_dir_all(&root);
    let inst = format!("bootp{pid}");
    let out = common::temp_dir("boot-prefix");
    let cfg = common::config("parking-velocity-limits.toml");
    let sets = [
        format!("ipc.root_path=\"{root}\""),
        "ipc.boot_prefix=true".to_string(),
    ];
    let set_args: Vec<&str> = sets.iter().flat_map(|s| ["--service-set", s]).collect();
    let start = |role: &str| {
        let child = Command::new(common::bin_dir().join(format!("rtdrive-{role}")))
            .args(["--scenario", cfg.to_str().unwrap(), "--instance", &inst])
            .args(["--clock", "realtime", "--set", "duration_s=600"])
            .args(&set_args)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(out.join(format!("{role}.log"))).unwrap())
            .spawn()
            .unwrap();
        common::Spawned(child)
    };
    let status_ok = || {
        let mut args = vec!["status", "--json", "--instance", &inst];
        args.extend(&set_args);
        common::rtdrive(&args).status.success()
    };
    let running = || {
        common::poll(std::time::Duration::from_millis(100), || {
            status_ok().then_some(())
        })
    };

    let mut controller = start("controller");
    let mut plant = start("plant");
    assert!(running().is_some(), "the instance did not start");
    let prefix_file = format!("{root}shm-prefix");
    let prefix = std::fs::read_to_string(&prefix_file).unwrap();
    let prefix = prefix.split_whitespace().next().unwrap().to_string();
    let segment = segments(&prefix)
        .pop()
        .expect("the running instance's segment");
    let meta = std::fs::metadata(&segment).unwrap();
    assert_eq!(
        (meta.mode() & 0o777, meta.uid()),
        (0o600, 0),
        "{}",
        segment.display()
    );

    // nobody cannot overwrite the running instance's segment …
    let before = std::fs::read(&segment).unwrap();
    let o = as_nobody(&format!(
        "printf 'garbage garbage garbage' > {}",
        segment.display()
    ));
    assert!(
        !o.status.success(),
        "nobody wrote into {}",
        segment.display()
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("Permission denied"));
    assert_eq!(std::fs::read(&segment).unwrap(), before);
    // … nor read the prefix, nor create anything in the root path.
    for cmd in [
        format!("cat {prefix_file}"),
        format!("ls {root}"),
        format!("touch {root}x"),
    ] {
        let o = as_nobody(&cmd);
        assert!(!o.status.success(), "nobody could: {cmd}");
    }
    // The instance still makes nodes: the status (a new node) answers.
    assert!(status_ok(), "the instance no longer answers");
    for d in [&mut controller, &mut plant] {
        common::signal(&d.0, libc::SIGTERM);
        assert!(common::wait_exit(&mut d.0).success());
    }

    // A reboot empties the root path (/run/rtdrive, a tmpfs) and /dev/shm …
    std::fs::remove_dir_all(&root).unwrap();
    for s in segments(&prefix) {
        std::fs::remove_file(s).unwrap();
    }
    // … after which nobody creates the segment under the prefix it saw before it.
    let planted = segment.clone();
    let o = as_nobody(&format!(
        "printf '' > {0} && chmod 666 {0}",
        planted.display()
    ));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::metadata(&planted).unwrap().uid(), 65534);

    // The daemons draw a new prefix and start.
    let controller = start("controller");
    let plant = start("plant");
    assert!(
        running().is_some(),
        "the instance did not start after the reboot"
    );
    let next = std::fs::read_to_string(&prefix_file).unwrap();
    let next = next.split_whitespace().next().unwrap().to_string();
    assert_ne!(next, prefix, "the same prefix after a reboot");
    drop((controller, plant));

    // The same plant with the prefix fixed keeps a daemon from starting (what the per-boot
    // prefix prevents).
    let fixed_root = format!("/tmp/rtdrive-bootf-{pid}/");
    let o = Command::new(common::bin_dir().join("rtdrive-controller"))
        .args(["--scenario", cfg.to_str().unwrap(), "--instance", &inst])
        .args(["--service-set", &format!("ipc.root_path=\"{fixed_root}\"")])
        .args(["--service-set", &format!("ipc.prefix=\"{prefix}\"")])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{text}");
    assert!(text.contains("belongs to user nobody"), "{text}");

    let _ = std::fs::remove_file(&planted);
    for s in segments(&next) {
        let _ = std::fs::remove_file(s);
    }
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&fixed_root);
    let _ = std::fs::remove_dir_all(&out);
}
