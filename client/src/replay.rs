//! `rtdrive replay FILE.mcap [--set KEY=VALUE ...]`: the recorded controller, re-run offline on
//! the recorded states, compared with what it recorded.
//!
//! The replay runs the product's own cycle, `rtdrive_loop::controller::ControlCycle`, over
//! [`ReplayTransport`], a `ControllerTransport` that hands the cycle, cycle by recorded cycle,
//! the state it took, the setpoints it polled and the clock reading it judged the state's age
//! by (`ControllerTransport::clock_ns`; the live transports read `CLOCK_MONOTONIC` there). The
//! law, gains and initial estimates come from the recording's `scenario.toml` attachment with
//! the recorded overrides, the timing (staleness bound) from its `service.toml`. So the same
//! fresh/stale/invalid decisions are taken on the same inputs, and for a recording of this build
//! every command and estimate comes back bit for bit (difference 0.0).
//!
//! With `--set` the scenario is changed before the replay: the answer is what those gains would
//! have commanded on the same inputs — open loop: the recorded states are not what the robot
//! would have done under the new commands.

use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use rtdrive_config::service::Clock;
use rtdrive_control::sim::Row;
use rtdrive_ipc::{Setpoint, StateSample, WheelTorqueCommand};
use rtdrive_loop::controller::{ControlCycle, CycleLog, Flow, LoopCounters, Outlets};
use rtdrive_loop::transport::{ControllerTransport, Newest, Wake};
use rtdrive_record::{CommandSent, Estimates, Record, Recording};
use rtdrive_rt::{Handoff, Release};
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::Arc;

use crate::{BadConfig, Outcome};

/// `rtdrive replay`.
#[derive(Debug, Clone, Args)]
pub struct ReplayArgs {
    /// The recording (a controller's file, or a merged run).
    pub file: PathBuf,
    /// Change a scenario key before replaying (e.g. `--set gains.k1=2`): open-loop what-if.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Print the result as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The largest difference on one channel.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Channel {
    /// Values compared.
    pub compared: u64,
    /// max |recorded − recomputed|; 0.0 for equal values (NaN = NaN counts as equal).
    pub max_abs_diff: f64,
    /// Values whose bits differ.
    pub differing: u64,
}

impl Channel {
    fn add(&mut self, recorded: f64, recomputed: f64) {
        self.compared += 1;
        if recorded.to_bits() == recomputed.to_bits() {
            return;
        }
        self.differing += 1;
        let d = if recorded.is_nan() && recomputed.is_nan() {
            0.0
        } else if recorded.is_nan() || recomputed.is_nan() {
            f64::INFINITY
        } else {
            (recorded - recomputed).abs()
        };
        self.max_abs_diff = self.max_abs_diff.max(d);
    }
}

/// What a replay found.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ReplayReport {
    pub file: PathBuf,
    pub clock: String,
    pub overrides: Vec<String>,
    /// `--set` was given: open loop.
    pub open_loop: bool,
    pub cycles: u64,
    pub states: u64,
    pub setpoints: u64,
    pub recorded_commands: u64,
    pub recomputed_commands: u64,
    /// Cycles where one side commanded and the other did not.
    pub unmatched_commands: u64,
    /// Commands whose answers_seq, mode or flags differ.
    pub command_header_mismatches: u64,
    /// Per channel: `command.u0`, `command.u1`, `estimate.wheel_radius`, …
    pub channels: BTreeMap<String, Channel>,
    /// The recording was cut (a killed writer): only its complete chunks were replayed.
    pub truncated: Option<String>,
    /// How the replayed cycle ended (`end_of_run`, `mismatch`, or `recording_ended`).
    pub ended: String,
}

impl ReplayReport {
    /// Every command and estimate came back bit for bit.
    pub fn exact(&self) -> bool {
        self.unmatched_commands == 0
            && self.command_header_mismatches == 0
            && self.channels.values().all(|c| c.differing == 0)
    }
}

/// What one recorded cycle gave the loop.
#[derive(Debug, Default, Clone)]
struct CycleIn {
    state: Option<StateSample>,
    clock_ns: Option<u64>,
    setpoints: Vec<Setpoint>,
    command: Option<CommandSent>,
    estimates: Option<Estimates>,
}

/// The replay's transport: one recorded cycle's inputs at a time; commands are collected.
#[derive(Debug, Default)]
pub struct ReplayTransport {
    state: Option<StateSample>,
    setpoints: VecDeque<Setpoint>,
    clock_ns: u64,
    published: Vec<WheelTorqueCommand>,
}

/// The replay transport cannot fail.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("replay transport")]
pub struct NoError;

impl ControllerTransport for ReplayTransport {
    type Error = NoError;

    fn take_newest_state(&mut self) -> Result<Option<Newest<StateSample>>, NoError> {
        Ok(self.state.take().map(|value| Newest { value, skipped: 0 }))
    }

    fn next_state(&mut self) -> Result<Option<StateSample>, NoError> {
        Ok(self.state.take())
    }

    fn next_setpoint(&mut self) -> Result<Option<Setpoint>, NoError> {
        Ok(self.setpoints.pop_front())
    }

    fn publish_command(&mut self, command: &WheelTorqueCommand) -> Result<(), NoError> {
        self.published.push(*command);
        Ok(())
    }

    fn wait_for_state_until(&mut self, _deadline_ns: u64) -> Result<Wake, NoError> {
        Ok(Wake::Ready)
    }

    fn clock_ns(&mut self) -> u64 {
        self.clock_ns
    }
}

fn controller_run_info(rec: &Recording) -> BTreeMap<String, String> {
    rec.metadata
        .iter()
        .find(|(n, m)| {
            n == "rtdrive.run" && m.get("role").map(String::as_str) == Some("controller")
        })
        .map(|(_, m)| m.clone())
        .unwrap_or_default()
}

fn attachment(rec: &Recording, name: &str) -> Option<String> {
    rec.attachments
        .iter()
        .find(|a| a.name == name)
        .map(|a| String::from_utf8_lossy(&a.data).into_owned())
}

fn lines(s: Option<&String>) -> Vec<String> {
    s.map(|s| {
        s.lines()
            .filter(|l| !l.is_empty())
            .map(str::to_string)
            .collect()
    })
    .unwrap_or_default()
}

/// Replays `rec` with the extra scenario `overrides`.
pub fn replay(rec: &Recording, file: PathBuf, overrides: &[String]) -> Result<ReplayReport> {
    replay_rows(rec, file, overrides, |_| {}).map(|(r, _)| r)
}

/// [`replay`], handing every row the replayed cycle produced (the rows the live controller
/// wrote to its CSV) to `on_row`; also returns the replayed scenario.
pub fn replay_rows(
    rec: &Recording,
    file: PathBuf,
    overrides: &[String],
    mut on_row: impl FnMut(&Row),
) -> Result<(ReplayReport, rtdrive_config::LoadedScenario)> {
    let run = controller_run_info(rec);
    if run.is_empty() {
        bail!(BadConfig(format!(
            "{}: no controller recording in this file (no `rtdrive.run` metadata with role = controller)",
            file.display()
        )));
    }
    let scenario_text = attachment(rec, "scenario.toml")
        .ok_or_else(|| anyhow!("{}: no scenario.toml attachment", file.display()))?;
    let mut all_overrides = lines(run.get("scenario_overrides"));
    all_overrides.extend(overrides.iter().cloned());
    let name = format!("{} (scenario.toml attachment)", file.display());
    let scenario = rtdrive_config::load_str(&scenario_text, &name, &all_overrides)?;
    let service_overrides = lines(run.get("service_overrides"));
    let service = match attachment(rec, "service.toml") {
        Some(text) => {
            let dir = std::env::temp_dir().join(format!("rtdrive-replay-{}", std::process::id()));
            std::fs::create_dir_all(&dir)?;
            let p = dir.join("service.toml");
            std::fs::write(&p, text)?;
            let s = rtdrive_config::load_service(Some(&p), &service_overrides);
            let _ = std::fs::remove_dir_all(&dir);
            s?
        }
        None => rtdrive_config::load_service(None, &service_overrides)?,
    };
    let clock = match run.get("clock").map(String::as_str) {
        Some("lockstep") => Clock::Lockstep,
        Some("realtime") => Clock::Realtime,
        other => bail!("{}: unknown recorded clock {other:?}", file.display()),
    };
    let setup = &scenario.setup.clone();
    let timing = service.timing(setup.rate_hz);

    // The recorded cycles, in cycle order.
    let mut cycles: BTreeMap<u64, CycleIn> = BTreeMap::new();
    let mut report = ReplayReport {
        file,
        clock: clock.as_str().into(),
        overrides: overrides.to_vec(),
        open_loop: !overrides.is_empty(),
        truncated: rec.truncated.clone(),
        ..Default::default()
    };
    for m in &rec.messages {
        match &m.record {
            Record::State(s) => {
                let c = cycles.entry(s.cycle).or_default();
                c.state = Some(s.sample());
                c.clock_ns = Some(s.t_recv_ns);
                report.states += 1;
            }
            Record::Command(cmd) => {
                let c = cycles.entry(cmd.cycle).or_default();
                c.clock_ns = Some(cmd.clock_ns);
                c.command = Some(cmd.clone());
                report.recorded_commands += 1;
            }
            Record::Setpoint(sp) => {
                cycles
                    .entry(sp.cycle)
                    .or_default()
                    .setpoints
                    .push(sp.setpoint());
                report.setpoints += 1;
            }
            Record::Estimates(e) => {
                cycles.entry(e.cycle).or_default().estimates = Some(e.clone());
            }
            _ => {}
        }
    }

    let cap = 1024;
    let (records, mut records_rx) = Handoff::new(cap)?.split();
    let (rows, mut rows_rx) = Handoff::new(cap)?.split();
    let (events, mut events_rx) = Handoff::new(cap)?.split();
    let (log, mut log_rx) = Handoff::<CycleLog>::new(cap)?.split();
    let counters = Arc::new(LoopCounters::default());
    let mut cycle = ControlCycle::for_setup(
        setup,
        timing,
        counters,
        Outlets {
            records,
            rows,
            events,
            log,
        },
    )
    .keep_estimates_on_restart(service.controller.keep_estimates_on_plant_restart);
    let mut io = ReplayTransport::default();
    let mut last_t_pub = 0;
    report.ended = "recording_ended".into();
    for (&index, input) in &cycles {
        io.setpoints.extend(input.setpoints.iter().copied());
        io.state = input.state;
        if let Some(s) = &input.state {
            last_t_pub = s.t_pub_ns;
        }
        // A cycle that only polled a setpoint took no state and commanded nothing: it judged
        // the last state fresh, which a clock at that state's publish time reproduces.
        io.clock_ns = input.clock_ns.unwrap_or(last_t_pub);
        let flow = match clock {
            Clock::Realtime => {
                let (planned, actual) = match &input.command {
                    Some(c) => (
                        c.t_release_ns
                            .saturating_sub(c.wake_lateness_ns.max(0) as u64),
                        c.t_release_ns,
                    ),
                    None => (io.clock_ns, io.clock_ns),
                };
                let release = Release {
                    index,
                    planned_ns: planned,
                    actual_ns: actual,
                    skipped: 0,
                };
                cycle.on_release(&mut io, release)
            }
            Clock::Lockstep => match input.state {
                Some(s) => {
                    io.state = None;
                    cycle.on_sample(&mut io, &s, index)
                }
                None => Flow::Continue,
            },
        };
        report.cycles += 1;
        records_rx.drain(|_| {});
        rows_rx.drain(|r| on_row(&r));
        events_rx.drain(|_| {});
        let mut logs = Vec::new();
        log_rx.drain(|l| logs.push(l));
        let recomputed = io.published.pop();
        report.recomputed_commands += u64::from(recomputed.is_some());
        io.published.clear();
        match (&input.command, recomputed) {
            (Some(r), Some(c)) => {
                let ch = &mut report.channels;
                ch.entry("command.u0".into()).or_default().add(r.u0, c.u[0]);
                ch.entry("command.u1".into()).or_default().add(r.u1, c.u[1]);
                if (r.answers_seq, r.mode, r.flags) != (c.answers_seq, c.mode, c.flags) {
                    report.command_header_mismatches += 1;
                }
            }
            (None, None) => {}
            _ => report.unmatched_commands += 1,
        }
        if let (Some(e), Some(l)) = (&input.estimates, logs.last()) {
            let pairs = [
                ("estimate.wheel_radius", e.wheel_radius, l.estimates[0]),
                ("estimate.axle_length", e.axle_length, l.estimates[1]),
                ("estimate.mass", e.mass, l.estimates[2]),
                ("estimate.inertia", e.inertia, l.estimates[3]),
            ];
            for (name, recorded, recomputed) in pairs {
                if let Some(v) = recorded {
                    report
                        .channels
                        .entry(name.into())
                        .or_default()
                        .add(v, recomputed);
                }
            }
        }
        match flow {
            Flow::Continue => {}
            Flow::EndOfRun => {
                report.ended = "end_of_run".into();
                break;
            }
            Flow::Mismatch => {
                report.ended = "mismatch".into();
                break;
            }
        }
    }
    Ok((report, scenario))
}

/// `rtdrive replay`.
pub fn run(args: &ReplayArgs) -> Result<Outcome> {
    let rec = rtdrive_record::read_file(&args.file)
        .with_context(|| format!("cannot read {}", args.file.display()))?;
    let report = replay(&rec, args.file.clone(), &args.overrides)?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print(&report);
    }
    Ok(if report.open_loop || report.exact() {
        Outcome::Success
    } else {
        Outcome::Failed
    })
}

fn print(r: &ReplayReport) {
    println!(
        "replay of {} ({} clock): {} cycles, {} states, {} setpoints; {} commands recorded, {} recomputed",
        r.file.display(),
        r.clock,
        r.cycles,
        r.states,
        r.setpoints,
        r.recorded_commands,
        r.recomputed_commands
    );
    if let Some(t) = &r.truncated {
        println!("note: the recording is truncated ({t}); its complete chunks were replayed");
    }
    if r.open_loop {
        println!(
            "open loop with {}: the recorded states are fed back unchanged, so this is what these \
             settings would have commanded on the same inputs, not what the robot would have done",
            r.overrides.join(" ")
        );
    }
    println!(
        "{:<24} {:>10} {:>10} {:>14}",
        "channel", "compared", "differing", "max |rec - new|"
    );
    for (name, c) in &r.channels {
        println!(
            "{name:<24} {:>10} {:>10} {:>14e}",
            c.compared, c.differing, c.max_abs_diff
        );
    }
    if r.unmatched_commands > 0 || r.command_header_mismatches > 0 {
        println!(
            "{} cycles commanded on one side only; {} commands differ in answers_seq/mode/flags",
            r.unmatched_commands, r.command_header_mismatches
        );
    }
    if !r.open_loop {
        println!(
            "{}",
            if r.exact() {
                "bit-exact: every command and estimate reproduced"
            } else {
                "NOT bit-exact"
            }
        );
    }
}
