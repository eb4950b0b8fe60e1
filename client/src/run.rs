//! `rtdrive run` and `rtdrive demo`: a scenario on the real-time runtime, the controller and the
//! plant as two daemons talking over shared memory, with a live status line and, at the end, the
//! outcome in the shape of `rtdrive sim` plus the deadline report.
//!
//! The client is only the conductor; the daemons do the work and write the numbers
//! (`docs/runtime.md`). The order is fixed so that a failure is caught where it is cheapest:
//!
//! 1. validate the scenario and the service file exactly as `rtdrive sim` and the daemons do
//!    (exit 2, before anything starts), find both executables, refuse an instance that is
//!    already running (exit 1);
//! 2. start the controller, wait for its first `ControllerStatus` (it publishes one right after
//!    its setup; ~10 s timeout, with its log's tail on failure), send the scenario's setpoint,
//!    start the plant;
//! 3. watch both statuses until the run ends (END_OF_RUN), a daemon fails, or Ctrl-C/SIGTERM,
//!    which is forwarded as SIGTERM so that both still write their reports;
//! 4. read `controller.json` and `plant.json` from the run directory (`--out`, or a temporary one
//!    removed afterwards) and print the report; with `--out`, add `summary.json` and the plots.
//!
//! Why the outcome is rebuilt from the files rather than from the status stream: the files are
//! complete (every period is in the histograms and the CSV) while statuses are samples, and the
//! same files come back from a robot, so one code path reports both.

use crate::daemon_report::{self, ControllerReport, PlantReport};
use crate::deadlines::Deadlines;
use crate::launch::{self, Daemon};
use crate::live::{self, Monitor, StatusLine};
use crate::plot::PlotRecorder;
use crate::report::Report;
use crate::{BadConfig, Outcome};
use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use rtdrive_control::scenario::Setup;
use rtdrive_edge::args::{ClockArg, DaemonArgs, DaemonConfig};
use rtdrive_ipc::{IpcConfig, Liveness, Role};
use serde::Serialize;
use std::ffi::OsString;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How long the controller may take from start to its first status.
const CONTROLLER_READY_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a daemon may go on after its peer ended before it is asked to stop.
const PEER_GRACE: Duration = Duration::from_secs(3);
/// How long a daemon may take to stop after SIGTERM before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(10);
/// Lines of a daemon's log shown when it fails.
const LOG_TAIL: usize = 15;

/// What `run` and `demo` share.
#[derive(Debug, Clone, Args)]
pub struct RunOptions {
    /// Override a value of the scenario, as for `rtdrive sim`: a dotted key and a TOML value,
    /// e.g. `--set duration_s=5`. Repeatable; applied in order.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,

    /// Service file (TOML): instance, cores, real-time settings, staleness, watchdog
    /// (config/service.toml documents every key); built-in defaults if absent.
    #[arg(long, value_name = "FILE")]
    pub service: Option<PathBuf>,

    /// Override a service key, e.g. `--service-set controller.rt.cpu=1` (repeatable).
    #[arg(long = "service-set", value_name = "KEY=VALUE")]
    pub service_overrides: Vec<String>,

    /// Instance name: the daemons' services are rtdrive/<NAME>/...; default: the service file's
    /// `[ipc] instance` (built in: `default`).
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,

    /// Write the daemons' reports, histograms (.hgrm and 1 µs .hist), the run's CSV, their logs,
    /// the final estimates as an `[estimate]` table (estimates.toml, adaptive laws), summary.json
    /// and plots (run.png, one latency PNG per histogram) into DIR.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,

    /// Print the summary as one JSON line on stdout (the `rtdrive sim --json` object plus
    /// `clock`, `instance` and `deadlines`) instead of the text report.
    #[arg(long)]
    pub json: bool,

    /// Record the run as MCAP: each daemon records its own view into the run dir
    /// (controller.mcap, plant.mcap), merged into FILE at the end (open it in Foxglove; replay it
    /// with `rtdrive replay FILE`).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,

    /// Copy the daemons' logs to stderr as they come (they always go to files in the run dir).
    #[arg(long, short)]
    pub verbose: bool,
}

/// Run a scenario on the real-time runtime and report its outcome and deadlines.
///
/// Starts the controller daemon, then the plant daemon (on the cores of the service file;
/// defaults: controller on CPU 1, plant on CPU 0), sends the scenario's setpoint, shows a live
/// status line on stderr, and at the end prints the outcome (as `rtdrive sim` does) and the
/// deadline report: latency percentiles of every histogram, misses, stale samples, late
/// commands, the real-time settings applied and the cores used, then a verdict line
/// `deadlines: PASS 0 misses in N cycles at R Hz` (or FAIL). Ctrl-C stops both daemons and
/// still reports. Without CONFIG it runs the built-in demo scenario (6.4, bounded-torque
/// tracking).
#[derive(Debug, Args)]
#[command(after_long_help = crate::EXIT_CODES_HELP)]
pub struct RunArgs {
    /// Scenario file (TOML); default: the built-in demo scenario (config/tracking-bounded-torque.toml).
    #[arg(value_name = "CONFIG")]
    pub config: Option<PathBuf>,

    /// realtime: one period per period of wall-clock time (the default of the service file);
    /// lockstep: the plant advances when the command arrives, as fast as possible, and the run
    /// reproduces `rtdrive sim` exactly.
    #[arg(long, value_enum)]
    pub clock: Option<ClockArg>,

    #[command(flatten)]
    pub options: RunOptions,
}

/// Run the built-in demo: bounded-torque tracking (paper 6.4), 1 kHz, realtime, 25 s.
///
/// Needs no file: the scenario is built in. Runs both daemons on the realtime clock, shows a live
/// status line, and prints the outcome and the deadline report (see `rtdrive run --help`).
#[derive(Debug, Args)]
#[command(after_long_help = crate::EXIT_CODES_HELP)]
pub struct DemoArgs {
    #[command(flatten)]
    pub options: RunOptions,
}

/// Where the scenario comes from.
enum Source<'a> {
    File(&'a Path),
    Demo,
}

pub fn run(args: &RunArgs) -> Result<Outcome> {
    let source = match &args.config {
        Some(p) => Source::File(p),
        None => Source::Demo,
    };
    execute(source, args.clock, &args.options)
}

pub fn demo(args: &DemoArgs) -> Result<Outcome> {
    execute(Source::Demo, Some(ClockArg::Realtime), &args.options)
}

/// The `--json` object: `rtdrive sim`'s plus the runtime's.
#[derive(Debug, Serialize)]
struct RunJson<'a> {
    #[serde(flatten)]
    report: &'a Report,
    clock: &'a str,
    instance: &'a str,
    deadlines: &'a Deadlines,
}

/// The run directory: `--out`, or a temporary one removed at the end unless the run failed.
struct RunDir {
    path: PathBuf,
    temporary: bool,
    keep: bool,
}

impl RunDir {
    fn new(out: Option<&Path>) -> Result<RunDir> {
        let (path, temporary) = match out {
            Some(p) => (p.to_path_buf(), false),
            None => {
                let nanos = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.subsec_nanos())
                    .unwrap_or(0);
                let p = std::env::temp_dir()
                    .join(format!("rtdrive-run-{}-{nanos:09}", std::process::id()));
                (p, true)
            }
        };
        std::fs::create_dir_all(&path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        Ok(RunDir {
            path,
            temporary,
            keep: false,
        })
    }
}

impl Drop for RunDir {
    fn drop(&mut self) {
        if self.temporary {
            if self.keep {
                eprintln!(
                    "note: the daemons' files are kept in {}",
                    self.path.display()
                );
            } else {
                let _ = std::fs::remove_dir_all(&self.path);
            }
        }
    }
}

/// Everything a run needs, validated before anything starts.
struct Plan {
    setup: Setup,
    config: DaemonConfig,
    /// The scenario file the daemons read (the built-in demo is written into the run dir).
    scenario_path: PathBuf,
    controller_exe: PathBuf,
    plant_exe: PathBuf,
}

fn plan(source: &Source, dir: &Path, clock: Option<ClockArg>, o: &RunOptions) -> Result<Plan> {
    // The scenario first, with errors naming the file the user gave (or the built-in demo).
    let loaded = match source {
        Source::File(p) => rtdrive_config::load_with_overrides(p, &o.overrides)?,
        Source::Demo => rtdrive_config::load_str(
            rtdrive_config::DEMO_SCENARIO,
            "<built-in demo scenario>",
            &o.overrides,
        )?,
    };
    let scenario_path = match source {
        Source::File(p) => p.to_path_buf(),
        Source::Demo => {
            let p = dir.join("scenario.toml");
            std::fs::write(&p, rtdrive_config::DEMO_SCENARIO)
                .with_context(|| format!("cannot write {}", p.display()))?;
            p
        }
    };
    // Then everything else exactly as the daemons will load it.
    let mut config = DaemonArgs {
        scenario: scenario_path.clone(),
        service: o.service.clone(),
        instance: o.instance.clone(),
        overrides: o.overrides.clone(),
        service_overrides: o.service_overrides.clone(),
        clock,
        out: None,
        record: None,
    }
    .load()?;
    config.scenario = loaded;
    let controller_exe = launch::locate(launch::CONTROLLER)?;
    let plant_exe = launch::locate(launch::PLANT)?;
    Ok(Plan {
        setup: config.scenario.setup.clone(),
        config,
        scenario_path,
        controller_exe,
        plant_exe,
    })
}

/// Fails if a controller or a plant of the instance is alive.
pub fn ensure_not_running(ipc: &IpcConfig) -> Result<()> {
    rtdrive_ipc::check_ownership(ipc)?;
    let running: Vec<String> = rtdrive_ipc::list_processes(ipc)
        .map_err(|e| anyhow!("cannot look for running daemons: {e}"))?
        .into_iter()
        .filter(|p| {
            p.liveness == Liveness::Alive
                && p.instance.as_str() == ipc.instance
                && matches!(p.role, Role::Controller | Role::Plant)
        })
        .map(|p| format!("{} pid {}", p.executable, p.pid))
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    if !running.is_empty() {
        bail!(
            "instance `{}` is already running ({}); stop it with `rtdrive stop --instance {}` or \
             choose another name with --instance",
            ipc.instance,
            running.join(", "),
            ipc.instance
        );
    }
    Ok(())
}

/// The arguments both daemons get.
fn daemon_args(
    scenario: &Path,
    config: &DaemonConfig,
    o: &RunOptions,
    dir: &Path,
) -> Vec<OsString> {
    let mut a: Vec<OsString> = vec!["--scenario".into(), scenario.into()];
    a.extend([
        "--instance".into(),
        config.service.ipc.instance.clone().into(),
    ]);
    if let Some(s) = &o.service {
        a.extend(["--service".into(), s.into()]);
    }
    // A supervised run at a terminal starts active (a service starts held); the user's own
    // `--service-set controller.start=…` comes later and wins.
    a.extend([
        "--service-set".into(),
        format!("controller.start={SUPERVISED_START:?}").into(),
    ]);
    for s in &o.service_overrides {
        a.extend(["--service-set".into(), s.into()]);
    }
    for s in &o.overrides {
        a.extend(["--set".into(), s.into()]);
    }
    a.extend([
        "--clock".into(),
        config.service.plant.clock.as_str().into(),
        "--out".into(),
        dir.into(),
    ]);
    a
}

/// The operating state a supervised run's controller starts in.
const SUPERVISED_START: &str = "active";

/// A daemon that ended during start-up: the error, with its log.
fn startup_failure(d: &mut Daemon, what: &str) -> anyhow::Error {
    let status = d.exited();
    let tail = d.log_tail(LOG_TAIL);
    let why = status.map(launch::describe).unwrap_or_default();
    let msg = format!(
        "{} {what}{}; its log ({}) ends with:\n{}",
        d.name,
        if why.is_empty() {
            String::new()
        } else {
            format!(" ({why})")
        },
        d.log.display(),
        indent(&tail)
    );
    match status.and_then(|s| s.code()) {
        Some(2) => BadConfig(msg).into(),
        _ => anyhow!(msg),
    }
}

fn indent(text: &str) -> String {
    if text.trim().is_empty() {
        return "  (empty)".into();
    }
    text.lines()
        .map(|l| format!("  {l}"))
        .collect::<Vec<_>>()
        .join("\n")
}

fn execute(source: Source, clock: Option<ClockArg>, o: &RunOptions) -> Result<Outcome> {
    // 1. Validate, find, check — nothing has started yet.
    let mut dir = RunDir::new(o.out.as_deref())?;
    let plan = plan(&source, &dir.path, clock, o)?;
    let setup = &plan.setup;
    for w in &setup.warnings {
        eprintln!("warning: {w}");
    }
    let service = &plan.config.service;
    let ipc = &service.ipc;
    let clock = service.plant.clock;
    ensure_not_running(ipc)?;
    // A supervised run is a new life of the instance: no operator's word, no marker of an
    // earlier controller, no fault an earlier run latched (a drive that still has one reports
    // it again at its bring-up).
    match rtdrive_edge::runtime::InstanceDir::of(ipc).start_new_life() {
        Ok(Some(f)) => eprintln!(
            "note: a fault an earlier run of instance {} latched ({}: {}) is reset by this \
             supervised run",
            ipc.instance, f.cause, f.detail
        ),
        Ok(None) => {}
        Err(e) => eprintln!("warning: {e}"),
    }
    eprintln!(
        "note: a supervised run starts active: the robot moves from the first state (a service \
         starts held until `rtdrive resume`; docs/runtime.md, \"Operating states\")"
    );
    if service.controller.rt.cpu.is_some() && service.controller.rt.cpu == service.plant.rt.cpu {
        eprintln!(
            "warning: the controller and the plant are both pinned to CPU {}: they will compete for it",
            service.controller.rt.cpu.unwrap_or(0)
        );
    }
    let interrupted = Arc::new(AtomicBool::new(false));
    for s in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(s, Arc::clone(&interrupted))
            .context("cannot install the signal handler")?;
    }
    let mut monitor = Monitor::open(ipc).map_err(|e| anyhow!("ipc: {e}"))?;
    let args = daemon_args(&plan.scenario_path, &plan.config, o, &dir.path);
    let role_args = |role: &str| -> Vec<OsString> {
        let mut a = args.clone();
        if o.record.is_some() {
            a.extend([
                "--record".into(),
                dir.path.join(format!("{role}.mcap")).into(),
            ]);
        }
        a
    };

    // 2. Controller, its first status, the setpoint, then the plant.
    let mut controller = Daemon::spawn(
        launch::CONTROLLER,
        &plan.controller_exe,
        &role_args("controller"),
        &dir.path.join("controller.log"),
        o.verbose,
    )
    .with_context(|| format!("cannot start {}", plan.controller_exe.display()))?;
    let pid = controller.pid();
    let ready = monitor.wait_for_controller(Some(pid), CONTROLLER_READY_TIMEOUT, || {
        controller.exited().is_some() || interrupted.load(Ordering::Relaxed)
    });
    if ready.is_none() {
        dir.keep = true;
        if let Some(status) = controller.exited() {
            let e = startup_failure(&mut controller, "ended during start-up");
            if status.code() == Some(3) {
                eprintln!("error: {e:#}");
                return Ok(Outcome::RealtimeNotMet);
            }
            return Err(e);
        }
        if interrupted.load(Ordering::Relaxed) {
            controller.stop(STOP_GRACE);
            bail!("interrupted while the controller was starting");
        }
        controller.stop(STOP_GRACE);
        return Err(startup_failure(
            &mut controller,
            &format!(
                "published no status within {} s of starting",
                CONTROLLER_READY_TIMEOUT.as_secs()
            ),
        ));
    }
    let mut plant = Daemon::spawn(
        launch::PLANT,
        &plan.plant_exe,
        &role_args("plant"),
        &dir.path.join("plant.log"),
        o.verbose,
    )
    .with_context(|| format!("cannot start {}", plan.plant_exe.display()))?;

    // 3. Watch until both have ended.
    let mut line = StatusLine::new(!o.verbose);
    let mut first_end: Option<Instant> = None;
    let mut stopping_since: Option<Instant> = None;
    let signalled = loop {
        let signalled = interrupted.load(Ordering::Relaxed);
        if signalled && stopping_since.is_none() {
            line.clear();
            eprintln!(
                "stopping: SIGTERM to {} and {}",
                launch::CONTROLLER,
                launch::PLANT
            );
            stopping_since = Some(Instant::now());
            controller.terminate();
            plant.terminate();
        }
        monitor.poll();
        line.show(&live::status_text(
            monitor.controller.as_ref(),
            monitor.plant.as_ref(),
            Some(setup.duration_s),
        ));
        let (c_done, p_done) = (controller.exited().is_some(), plant.exited().is_some());
        if c_done && p_done {
            break signalled;
        }
        if c_done || p_done {
            let t = *first_end.get_or_insert_with(Instant::now);
            // The controller ending first means it failed: the plant would only watchdog on.
            // The plant ending first is the normal end: the controller follows on END_OF_RUN.
            if stopping_since.is_none() && (c_done || t.elapsed() >= PEER_GRACE) {
                stopping_since = Some(Instant::now());
                controller.terminate();
                plant.terminate();
            }
        }
        if stopping_since.is_some_and(|t| t.elapsed() >= STOP_GRACE) {
            controller.stop(Duration::ZERO);
            plant.stop(Duration::ZERO);
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    line.clear();
    drop(line);

    // 4. The reports.
    let c_status = controller.exited();
    let p_status = plant.exited();
    let controller_report: Option<ControllerReport> =
        daemon_report::read(&dir.path.join("controller.json")).ok();
    let plant_report: Option<PlantReport> = daemon_report::read(&dir.path.join("plant.json")).ok();
    let mut failures = Vec::new();
    for (d, status) in [(&controller, c_status), (&plant, p_status)] {
        if let Some(s) = status {
            let by_us = d.was_terminated() && s.code() == Some(0);
            if !s.success() && !by_us {
                failures.push((d.name, s, d.log_tail(LOG_TAIL), d.log.clone()));
            }
        }
    }
    for (name, s, tail, log) in &failures {
        eprintln!(
            "error: {name} {}; its log ({}) ends with:\n{}",
            launch::describe(*s),
            log.display(),
            indent(tail)
        );
    }
    let Some(c) = controller_report else {
        dir.keep = true;
        bail!(
            "{} wrote no report ({}); see its log {}",
            launch::CONTROLLER,
            dir.path.join("controller.json").display(),
            controller.log.display()
        );
    };
    let mut notes = Vec::new();
    if plant_report.is_none() {
        notes.push(format!(
            "{} wrote no report: the final pose is unknown (its log: {})",
            launch::PLANT,
            plant.log.display()
        ));
    }
    let disagreements = disagreements(setup, &c, plant_report.as_ref());
    let summary = daemon_report::run_summary(setup, &c, plant_report.as_ref());
    let mut report = Report::new(setup, &summary);
    report.warnings.extend(notes.iter().cloned());
    // The controller wrote the calibration into the run directory; a temporary one goes.
    report.calibration = c.calibration.clone().map(|mut cal| {
        if dir.temporary {
            cal.file = None;
        }
        cal
    });
    let deadlines = Deadlines::new(&c, plant_report.as_ref());
    if signalled {
        eprintln!("note: stopped by signal before the end of the scenario; the report covers the run so far");
    }
    for n in &notes {
        eprintln!("warning: {n}");
    }
    for d in &disagreements {
        eprintln!("error: the controller and the plant disagree: {d}");
    }

    if o.out.is_some() {
        write_outputs(&dir.path, setup, &summary, &report, &c, &deadlines)?;
    }
    if let Some(file) = &o.record {
        // Each daemon's file and, with a size cap, its rotated continuations.
        let inputs: Vec<PathBuf> = ["controller.mcap", "plant.mcap"]
            .iter()
            .flat_map(|n| {
                let base = dir.path.join(n);
                (0..)
                    .map(move |i| rtdrive_record::rotated_path(&base, i))
                    .take_while(|p| p.exists())
            })
            .collect();
        let merged = rtdrive_record::merge(&inputs, file, &Default::default())
            .with_context(|| format!("cannot merge the recordings into {}", file.display()))?;
        for t in &merged.truncated_inputs {
            eprintln!(
                "warning: {} was truncated; its complete chunks were merged",
                t.display()
            );
        }
        if merged.out_of_order > 0 {
            eprintln!(
                "warning: {} messages lay more than {} s of log time behind their file's newest; \
                 they were merged where they were met, out of log-time order",
                merged.out_of_order,
                rtdrive_record::reader::MERGE_WINDOW_NS / 1_000_000_000
            );
        }
        eprintln!(
            "recorded {} messages into {}",
            merged.counts.values().sum::<u64>(),
            file.display()
        );
    }

    let mut stdout = std::io::stdout().lock();
    if o.json {
        let json = RunJson {
            report: &report,
            clock: clock.as_str(),
            instance: &ipc.instance,
            deadlines: &deadlines,
        };
        serde_json::to_writer(&mut stdout, &json).context("cannot write to stdout")?;
        writeln!(stdout).context("cannot write to stdout")?;
        eprintln!("{}", deadlines.summary);
    } else {
        report
            .write_text(&mut stdout)
            .context("cannot write to stdout")?;
        // The calibration before the deadline report: its verdict line stays the last line.
        report
            .write_calibration(
                &mut stdout,
                "is not kept (--out DIR keeps it as DIR/estimates.toml)",
            )
            .context("cannot write to stdout")?;
        writeln!(stdout).context("cannot write to stdout")?;
        deadlines
            .write_text(&mut stdout)
            .context("cannot write to stdout")?;
    }
    stdout.flush().context("cannot write to stdout")?;

    if !failures.is_empty() || !disagreements.is_empty() {
        dir.keep = true;
        let code = |c| failures.iter().any(|f| f.1.code() == Some(c));
        return Ok(if code(3) {
            Outcome::RealtimeNotMet
        } else if code(2) || !disagreements.is_empty() {
            Outcome::BadConfig
        } else {
            Outcome::Failed
        });
    }
    if let Some(t) = summary.diverged_at {
        eprintln!(
            "error: diverged at t = {t:.2} s (rate_hz = {}): the sampled loop is unstable at this rate; \
             hint: raise rate_hz",
            setup.rate_hz
        );
        return Ok(Outcome::Failed);
    }
    Ok(Outcome::Success)
}

/// What the two reports (and the scenario the client loaded) disagree on.
pub fn disagreements(setup: &Setup, c: &ControllerReport, p: Option<&PlantReport>) -> Vec<String> {
    let mut v = Vec::new();
    if !c.scenario.is_empty() && c.scenario != setup.name {
        v.push(format!(
            "the controller ran scenario {} but the client loaded {}",
            c.scenario, setup.name
        ));
    }
    if let Some(p) = p {
        if let Some(s) = p.scenario.as_deref().filter(|s| *s != c.scenario) {
            v.push(format!(
                "the controller ran scenario {} but the plant ran {s}",
                c.scenario
            ));
        }
        if p.rate_hz > 0.0 && c.rate_hz > 0.0 && p.rate_hz != c.rate_hz {
            v.push(format!(
                "the controller ran at {} Hz but the plant at {} Hz",
                c.rate_hz, p.rate_hz
            ));
        }
        if !p.instance.is_empty() && p.instance != c.instance {
            v.push(format!(
                "the controller is instance {} but the plant is {}",
                c.instance, p.instance
            ));
        }
        if !p.clock.is_empty() && p.clock != c.clock {
            v.push(format!(
                "the controller ran the {} clock but the plant the {} clock",
                c.clock, p.clock
            ));
        }
    }
    v
}

/// `--out DIR`: `summary.json`, `run.png` from the CSV, and a latency plot per histogram.
fn write_outputs(
    dir: &Path,
    setup: &Setup,
    summary: &rtdrive_control::sim::RunSummary,
    report: &Report,
    c: &ControllerReport,
    deadlines: &Deadlines,
) -> Result<()> {
    let json = RunJson {
        report,
        clock: &c.clock,
        instance: &c.instance,
        deadlines,
    };
    let path = dir.join("summary.json");
    let text = serde_json::to_string_pretty(&json)?;
    std::fs::write(&path, text + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;

    let mut warnings = std::collections::BTreeSet::new();
    let csv = dir.join("run.csv");
    if csv.exists() {
        let mut plot = PlotRecorder::new(setup);
        match plot.record_csv(&csv) {
            Ok(_) => {
                let png = dir.join("run.png");
                if let Some(w) = plot
                    .render(&png, setup, summary)
                    .with_context(|| format!("cannot draw {}", png.display()))?
                {
                    warnings.insert(w);
                }
            }
            Err(e) => eprintln!("warning: no run.png: {e:#}"),
        }
    }
    let mut hists: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "hist"))
        .collect();
    hists.sort();
    for hist in hists {
        let stem = hist
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let png = hist.with_extension("png");
        let title = format!(
            "{} {stem} ({} Hz)",
            setup.name,
            crate::report::num(setup.rate_hz)
        );
        match crate::latency_plot::draw(&hist, &png, &title) {
            Ok(Some(w)) => {
                warnings.insert(w);
            }
            Ok(None) => {}
            Err(e) => eprintln!("warning: no {}: {e:#}", png.display()),
        }
    }
    for w in warnings {
        eprintln!("warning: {w}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disagreeing_reports_are_named() {
        let setup = rtdrive_config::load_str(rtdrive_config::DEMO_SCENARIO, "demo", &[] as &[&str])
            .unwrap()
            .setup;
        let c = ControllerReport {
            scenario: "6.4".into(),
            instance: "a".into(),
            clock: "realtime".into(),
            rate_hz: 1000.0,
            ..Default::default()
        };
        let same = PlantReport {
            scenario: Some("6.4".into()),
            instance: "a".into(),
            clock: "realtime".into(),
            rate_hz: 1000.0,
            ..Default::default()
        };
        assert!(disagreements(&setup, &c, Some(&same)).is_empty());
        assert!(disagreements(&setup, &c, None).is_empty());
        let other = PlantReport {
            scenario: Some("6.2".into()),
            rate_hz: 500.0,
            clock: "lockstep".into(),
            ..same
        };
        assert_eq!(
            disagreements(&setup, &c, Some(&other)),
            [
                "the controller ran scenario 6.4 but the plant ran 6.2",
                "the controller ran at 1000 Hz but the plant at 500 Hz",
                "the controller ran the realtime clock but the plant the lockstep clock",
            ]
        );
    }
}
