//! The systemd units restart a daemon on exactly the exit codes `docs/install.md` ("Exit codes
//! and restarts") says they do, and that table names every exit code the binaries have.
//!
//! systemd is not PID 1 where the tests run, so the units' restart settings are read from
//! `deploy/systemd/` and judged by the rules of systemd.service(5): `Restart=on-failure`
//! restarts after a non-zero exit code, a signal other than SIGHUP, SIGINT, SIGTERM and SIGPIPE,
//! and a watchdog timeout; `RestartPreventExitStatus=` keeps the codes it lists from restarting,
//! `RestartForceExitStatus=` restarts on them whatever `Restart=` says.

use rtdrive_edge::exit::Exit;
use std::collections::BTreeMap;

/// A unit's restart settings.
#[derive(Debug, Default)]
struct RestartSettings {
    restart: String,
    prevent: Vec<String>,
    force: Vec<String>,
}

impl RestartSettings {
    fn of(unit: &str) -> RestartSettings {
        let path = rtdrive_testkit::repo_path(&format!("deploy/systemd/{unit}"));
        let text = std::fs::read_to_string(&path).unwrap();
        let mut s = RestartSettings::default();
        let mut section = String::new();
        for line in text.lines().map(str::trim) {
            if line.starts_with('[') {
                section = line.to_string();
                continue;
            }
            if section != "[Service]" || line.starts_with('#') {
                continue;
            }
            let Some((k, v)) = line.split_once('=') else {
                continue;
            };
            let words = || v.split_whitespace().map(str::to_string).collect::<Vec<_>>();
            match k {
                "Restart" => s.restart = v.trim().to_string(),
                "RestartPreventExitStatus" => s.prevent.extend(words()),
                "RestartForceExitStatus" => s.force.extend(words()),
                _ => {}
            }
        }
        s
    }

    /// Whether systemd restarts the unit after `end`: an exit code, or `signal`.
    fn restarts(&self, end: &str) -> bool {
        if self.force.iter().any(|c| c == end) {
            return true;
        }
        if self.prevent.iter().any(|c| c == end) {
            return false;
        }
        match self.restart.as_str() {
            "always" => true,
            "on-failure" | "on-abnormal" if end == "signal" => true,
            "on-failure" => end != "0",
            "no" | "" => false,
            other => panic!("Restart={other}: not judged by this test"),
        }
    }
}

/// The rows of the exit-code table of docs/install.md: exit → (controller, plant) restarted.
fn documented() -> BTreeMap<String, (bool, bool)> {
    let text = std::fs::read_to_string(rtdrive_testkit::repo_path("docs/install.md")).unwrap();
    let table = text
        .split("### Exit codes and restarts")
        .nth(1)
        .expect("docs/install.md has the section \"Exit codes and restarts\"");
    let yes = |cell: &str| match cell.trim() {
        "yes" => true,
        "no" => false,
        other => panic!("a restart cell must say yes or no, not {other:?}"),
    };
    table
        .lines()
        .skip_while(|l| !l.starts_with("| exit |"))
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let cells: Vec<&str> = l.trim_matches('|').split('|').collect();
            assert_eq!(cells.len(), 4, "{l}");
            (cells[0].trim().to_string(), (yes(cells[2]), yes(cells[3])))
        })
        .collect()
}

#[test]
fn the_units_restart_exactly_as_the_exit_code_table_in_docs_install_md_says() {
    let table = documented();
    let controller = RestartSettings::of("rtdrive-controller@.service");
    let plant = RestartSettings::of("rtdrive-plant@.service");
    let codes = [
        Exit::Success,
        Exit::RuntimeFailure,
        Exit::BadConfig,
        Exit::RealtimeNotMet,
        Exit::Fault,
        Exit::OutputIncomplete,
    ];
    for e in codes {
        assert!(
            table.contains_key(&e.code().to_string()),
            "exit code {} ({e:?}) is missing from the table: {table:?}",
            e.code()
        );
    }
    assert!(table.contains_key("signal"), "{table:?}");
    assert_eq!(
        table.len(),
        codes.len() + 1,
        "a row the binaries do not have: {table:?}"
    );
    for (end, (c, p)) in &table {
        assert_eq!(
            controller.restarts(end),
            *c,
            "controller unit on {end}: {controller:?}"
        );
        assert_eq!(plant.restarts(end), *p, "plant unit on {end}: {plant:?}");
    }
    // What the table says in words, pinned here too.
    assert_eq!(table["4"], (true, true), "a fault exit restarts (faulted)");
    assert_eq!(
        table["5"],
        (false, false),
        "an incomplete output restarts nothing"
    );
}

#[test]
fn the_judge_follows_systemd_service_5() {
    let s = RestartSettings {
        restart: "on-failure".into(),
        prevent: vec!["2".into()],
        force: vec!["0".into()],
    };
    assert!(s.restarts("1") && s.restarts("signal") && s.restarts("0"));
    assert!(!s.restarts("2"));
    let plain = RestartSettings {
        restart: "on-failure".into(),
        ..Default::default()
    };
    assert!(!plain.restarts("0"));
}

/// Every `key=value` of a unit's `[Service]` section, in order (comments left out).
fn service_settings(unit: &str) -> Vec<(String, String)> {
    let path = rtdrive_testkit::repo_path(&format!("deploy/systemd/{unit}"));
    let text = std::fs::read_to_string(&path).unwrap();
    let mut section = String::new();
    let mut out = Vec::new();
    for line in text.lines().map(str::trim) {
        if line.starts_with('[') {
            section = line.to_string();
            continue;
        }
        if section != "[Service]" || line.starts_with('#') {
            continue;
        }
        if let Some((k, v)) = line.split_once('=') {
            out.push((k.trim().to_string(), v.trim().to_string()));
        }
    }
    out
}

fn values<'a>(settings: &'a [(String, String)], key: &str) -> Vec<&'a str> {
    settings
        .iter()
        .filter(|(k, _)| k == key)
        .map(|(_, v)| v.as_str())
        .collect()
}

#[test]
fn the_plant_unit_reaches_its_devices_through_an_allow_list_and_not_the_dialout_group() {
    let plant = service_settings("rtdrive-plant@.service");
    for (k, v) in &plant {
        assert!(
            !v.split_whitespace().any(|w| w == "dialout"),
            "{k}={v}: the plant is not in dialout (its adapter is group rtdrive's)"
        );
    }
    assert_eq!(values(&plant, "DevicePolicy"), ["closed"]);
    let allowed = values(&plant, "DeviceAllow");
    for want in ["char-tty* rw", "char-pts rw", "/dev/cpu_dma_latency rw"] {
        assert!(
            allowed.contains(&want),
            "DeviceAllow={want} missing: {allowed:?}"
        );
    }
    assert_eq!(allowed.len(), 3, "no other device: {allowed:?}");
    // With an allow-list of its own, ProtectClock= (which adds char-rtc r) costs nothing.
    assert_eq!(values(&plant, "ProtectClock"), ["yes"]);
    let controller = service_settings("rtdrive-controller@.service");
    assert_eq!(values(&controller, "DevicePolicy"), ["closed"]);
    assert_eq!(
        values(&controller, "DeviceAllow"),
        ["/dev/cpu_dma_latency rw"]
    );
    for s in [&plant, &controller] {
        assert_eq!(values(s, "PrivateNetwork"), ["yes"]);
        assert_eq!(values(s, "IPAddressDeny"), ["any"]);
    }
}

#[test]
fn the_packaged_udev_rule_gives_the_u2d2_by_usb_id_to_group_rtdrive() {
    let rules = std::fs::read_to_string(rtdrive_testkit::repo_path("deploy/udev/60-rtdrive.rules"))
        .unwrap();
    let adapter: Vec<&str> = rules
        .lines()
        .filter(|l| !l.trim_start().starts_with('#') && l.contains("idVendor"))
        .collect();
    assert_eq!(adapter.len(), 1, "{adapter:?}");
    let rule = adapter[0];
    for part in [
        r#"SUBSYSTEM=="tty""#,
        r#"ATTRS{idVendor}=="0403""#,
        r#"ATTRS{idProduct}=="6014""#,
        r#"GROUP="rtdrive""#,
        r#"MODE="0660""#,
    ] {
        assert!(rule.contains(part), "{part} missing from {rule}");
    }
    // The package ships that file (beside the units).
    let script =
        std::fs::read_to_string(rtdrive_testkit::repo_path("scripts/package-deb.sh")).unwrap();
    assert!(
        script.contains(
            "deploy/udev/60-rtdrive.rules \"$root/usr/lib/udev/rules.d/60-rtdrive.rules\""
        ),
        "scripts/package-deb.sh installs deploy/udev/60-rtdrive.rules"
    );
}

/// `systemd-analyze security --offline=yes` of a unit file as installed for instance robot1
/// (`None` without systemd-analyze: reported, not a failure).
fn security_score(unit: &str, dir: &std::path::Path) -> Option<String> {
    let instance = unit.replace("@.service", "@robot1.service");
    std::fs::copy(
        rtdrive_testkit::repo_path(&format!("deploy/systemd/{unit}")),
        dir.join(&instance),
    )
    .unwrap();
    let out = std::process::Command::new("systemd-analyze")
        .args(["security", "--offline=yes", &instance])
        .current_dir(dir)
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let line = text
        .lines()
        .find(|l| l.contains("Overall exposure level"))?;
    // `→ Overall exposure level for rtdrive-plant@robot1.service: 1.1 OK 🙂`
    let score = line.rsplit(": ").next()?.split_whitespace().next()?;
    Some(score.to_string())
}

#[test]
fn docs_install_md_gives_each_units_measured_security_score_and_no_device_list_left_out_on_purpose()
{
    let docs = std::fs::read_to_string(rtdrive_testkit::repo_path("docs/install.md")).unwrap();
    let not_set = docs
        .split("Not set, on purpose:")
        .nth(1)
        .map(|t| t.split("\n\n").next().unwrap_or(""))
        .unwrap_or("");
    assert!(
        !not_set.contains("DevicePolicy")
            && !not_set.contains("DeviceAllow")
            && !not_set.contains("device allow-list"),
        "docs/install.md still leaves the plant's device allow-list out: {not_set}"
    );
    let unit = std::fs::read_to_string(rtdrive_testkit::repo_path(
        "deploy/systemd/rtdrive-plant@.service",
    ))
    .unwrap();
    // The comment: its first line's rest and the comment lines after it.
    let mut lines = unit
        .split("Not set, on purpose:")
        .nth(1)
        .unwrap_or("")
        .lines();
    let first = lines.next().unwrap_or("").to_string();
    let unit_not_set: String = std::iter::once(first)
        .chain(lines.take_while(|l| l.starts_with('#')).map(str::to_string))
        .collect::<Vec<_>>()
        .join("\n");
    assert!(
        !unit_not_set.contains("DevicePolicy"),
        "the plant unit still leaves DevicePolicy= out: {unit_not_set}"
    );
    let dir = std::env::temp_dir().join(format!("rtdrive-units-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (unit, name) in [
        ("rtdrive-controller@.service", "controller"),
        ("rtdrive-plant@.service", "plant"),
    ] {
        let Some(score) = security_score(unit, &dir) else {
            eprintln!("skipped: no systemd-analyze to measure {unit}");
            continue;
        };
        eprintln!("systemd-analyze security --offline=yes: {unit} {score}");
        let said = format!("the {name} unit {score}");
        assert!(
            docs.contains("`systemd-analyze security --offline=yes`") && docs.contains(&said),
            "docs/install.md must say `systemd-analyze security --offline=yes` rates \"{said}\" \
             (the measured score)"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
