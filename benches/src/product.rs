//! The product's loop as `rtdrive run` starts it, and what it leaves behind.
//!
//! # Overview
//!
//! [`Launcher::find`] looks beside the current executable (and in `--bin-dir`) for the client
//! `rtdrive` with a working `run` subcommand; [`run`] then executes
//!
//! ```text
//! rtdrive run SCENARIO --clock realtime --json --out DIR --set duration_s=D --set rate_hz=R \
//!     --instance benchPIDnN --service-set controller.release=on_state|offset [--service-set …]
//! ```
//!
//! and reads `DIR/controller.json` and `DIR/plant.json` with their `.hgrm`/`.hist` files
//! (`docs/runtime.md`, "Processes and files") through [`crate::files::RoleFiles`]. If no client
//! with `run` is found but the daemons are, it starts `rtdrive-controller` and `rtdrive-plant`
//! directly with the arguments `docs/runtime.md` defines (controller first), and says so in the
//! report.
//!
//! # Why
//!
//! The product must be measured exactly as users run it: the real daemons, their own service
//! defaults (plant on CPU 0, controller on CPU 1, `SCHED_FIFO` 80, `mlockall`,
//! `cpu_dma_latency` 0 — the settings the comparison peers copy), their own files. Running the
//! client as a subprocess keeps the harness independent of how the client launches them.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use crate::files::RoleFiles;
use crate::harness::wait_timeout;

/// How the product's daemons are started.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Launcher {
    /// `rtdrive run …`.
    Client(PathBuf),
    /// The two daemons directly (no client with `run` found).
    Daemons {
        /// `rtdrive-controller`.
        controller: PathBuf,
        /// `rtdrive-plant`.
        plant: PathBuf,
    },
}

fn client_has_run(path: &Path) -> bool {
    Command::new(path)
        .args(["run", "--help"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

impl Launcher {
    /// Finds a launcher in `dirs` (in order): the client first, else both daemons.
    pub fn find(bin_dir: Option<&std::path::Path>) -> Result<Launcher, String> {
        let find = |name: &str| rtdrive_edge::bins::locate("executable", name, bin_dir);
        if let Ok(c) = find("rtdrive") {
            if client_has_run(&c) {
                return Ok(Launcher::Client(c));
            }
        }
        match (find("rtdrive-controller"), find("rtdrive-plant")) {
            (Ok(controller), Ok(plant)) => Ok(Launcher::Daemons { controller, plant }),
            (Err(e), _) | (_, Err(e)) => Err(format!(
                "neither `rtdrive` with a `run` subcommand nor both daemons found: {e}"
            )),
        }
    }

    /// For the report.
    pub fn describe(&self) -> String {
        match self {
            Launcher::Client(p) => format!("{} run", p.display()),
            Launcher::Daemons { controller, plant } => format!(
                "{} and {} started directly (no client with `run` found)",
                controller.display(),
                plant.display()
            ),
        }
    }

    /// The command lines for one stage (on iceoryx2 instance `instance`, so the benchmark
    /// never meets a robot's running daemons), with the release mode's service settings
    /// `release` (`key=value` each, passed as `--service-set`: `controller.release=…` and
    /// the poll windows).
    pub fn commands(
        &self,
        scenario: &Path,
        rate_hz: f64,
        duration_s: f64,
        dir: &Path,
        instance: &str,
        release: &[String],
    ) -> Vec<(PathBuf, Vec<String>)> {
        let mut sets = vec![
            "--set".to_string(),
            format!("duration_s={duration_s}"),
            "--set".to_string(),
            format!("rate_hz={rate_hz}"),
            "--instance".to_string(),
            instance.to_string(),
        ];
        for kv in release {
            sets.extend(["--service-set".to_string(), kv.clone()]);
        }
        match self {
            Launcher::Client(p) => {
                let mut a = vec![
                    "run".to_string(),
                    scenario.display().to_string(),
                    "--clock".into(),
                    "realtime".into(),
                    "--json".into(),
                    "--out".into(),
                    dir.display().to_string(),
                ];
                a.extend(sets);
                vec![(p.clone(), a)]
            }
            Launcher::Daemons { controller, plant } => {
                let mut a = vec![
                    "--scenario".to_string(),
                    scenario.display().to_string(),
                    "--clock".into(),
                    "realtime".into(),
                    "--out".into(),
                    dir.display().to_string(),
                ];
                a.extend(sets);
                // Started directly, the controller would start held (a service does): the
                // benchmark measures the law's loop, as `rtdrive run` starts it.
                let mut c = a.clone();
                c.extend([
                    "--service-set".to_string(),
                    "controller.start=\"active\"".to_string(),
                ]);
                vec![(controller.clone(), c), (plant.clone(), a)]
            }
        }
    }
}

/// The product stage's outcome.
#[derive(Debug, Clone, Default)]
pub struct ProductRun {
    /// The command lines run.
    pub commands: Vec<String>,
    /// `controller.json` and its histograms.
    pub controller: Option<RoleFiles>,
    /// `plant.json` and its histograms.
    pub plant: Option<RoleFiles>,
    /// Problems (a failed exit, a missing file), empty when all went well.
    pub problems: Vec<String>,
}

fn spawn(bin: &Path, args: &[String], dir: &Path, log: &str) -> std::io::Result<Child> {
    let out = std::fs::File::create(dir.join(format!("{log}.out")))?;
    let err = std::fs::File::create(dir.join(format!("{log}.log")))?;
    let mut cmd = Command::new(bin);
    // The client takes the daemons from the directory it was found in.
    if let Some(d) = bin.parent() {
        cmd.env("RTDRIVE_BIN_DIR", d);
    }
    cmd.args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
}

/// Sends SIGTERM (the daemons then write their files), waits, then kills.
fn stop(child: &mut Child) {
    // SAFETY: signalling our own child by its pid.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
    if !matches!(wait_timeout(child, Duration::from_secs(5)), Ok(Some(_))) {
        let _ = child.kill();
        let _ = child.wait();
    }
}

/// Runs one product stage into `dir` on iceoryx2 instance `instance`, the controller released
/// by the service settings `release` ([`Launcher::commands`]), and reads its files.
pub fn run(
    launcher: &Launcher,
    scenario: &Path,
    rate_hz: f64,
    duration_s: f64,
    dir: &Path,
    instance: &str,
    release: &[String],
) -> ProductRun {
    let mut r = ProductRun::default();
    if let Err(e) = std::fs::create_dir_all(dir) {
        r.problems
            .push(format!("cannot create {}: {e}", dir.display()));
        return r;
    }
    let commands = launcher.commands(scenario, rate_hz, duration_s, dir, instance, release);
    r.commands = commands
        .iter()
        .map(|(b, a)| format!("{} {}", b.display(), a.join(" ")))
        .collect();
    let timeout = Duration::from_secs_f64(duration_s) + Duration::from_secs(30);
    let mut children = Vec::new();
    for (i, (bin, args)) in commands.iter().enumerate() {
        let log = match (launcher, i) {
            (Launcher::Client(_), _) => "rtdrive-run",
            (_, 0) => "controller",
            _ => "plant",
        };
        match spawn(bin, args, dir, log) {
            Ok(c) => children.push((log, c)),
            Err(e) => r
                .problems
                .push(format!("cannot start {}: {e}", bin.display())),
        }
        if matches!(launcher, Launcher::Daemons { .. }) && i == 0 {
            // The controller first, so it is listening when the plant's first tick comes.
            std::thread::sleep(Duration::from_millis(300));
        }
    }
    let deadline = std::time::Instant::now() + timeout;
    for (name, child) in &mut children {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        match wait_timeout(child, left) {
            Ok(Some(s)) if s.success() => {}
            Ok(Some(s)) => r.problems.push(format!(
                "{name} exited with {s} (see {}/{name}.log)",
                dir.display()
            )),
            Ok(None) => {
                r.problems
                    .push(format!("{name} still running after {timeout:?}: stopped"));
                stop(child);
            }
            Err(e) => r.problems.push(format!("waiting for {name}: {e}")),
        }
    }
    for role in ["controller", "plant"] {
        match RoleFiles::read(dir, role) {
            Ok(f) => {
                if role == "controller" {
                    r.controller = Some(f);
                } else {
                    r.plant = Some(f);
                }
            }
            Err(e) => r.problems.push(e.to_string()),
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn client_command_line_is_the_documented_one() {
        let l = Launcher::Client("/bin/rtdrive".into());
        let c = l.commands(
            Path::new("config/tracking-bounded-torque.toml"),
            2000.0,
            10.0,
            Path::new("/o"),
            "b1",
            &["controller.release=offset".to_string()],
        );
        assert_eq!(c.len(), 1);
        assert_eq!(
            c[0].1.join(" "),
            "run config/tracking-bounded-torque.toml --clock realtime --json --out /o \
             --set duration_s=10 --set rate_hz=2000 --instance b1 \
             --service-set controller.release=offset"
        );
        let d = Launcher::Daemons {
            controller: "/c".into(),
            plant: "/p".into(),
        };
        let c = d.commands(
            Path::new("s.toml"),
            1000.0,
            1.5,
            Path::new("/o"),
            "b1",
            &crate::peer::ReleaseArg::OnStateBlock.service_sets(),
        );
        assert_eq!(c.len(), 2);
        assert!(c[1]
            .1
            .join(" ")
            .starts_with("--scenario s.toml --clock realtime"));
        assert!(c[1].1.join(" ").ends_with(
            "--service-set controller.release=on_state --service-set controller.state_poll_us=0 \
             --service-set plant.command_poll_us=0"
        ));
        assert!(Launcher::find(Some(std::path::Path::new("/nonexistent"))).is_err());
    }
}
