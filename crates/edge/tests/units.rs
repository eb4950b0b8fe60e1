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
