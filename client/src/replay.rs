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

use anyhow::{anyhow, bail, Result};
use clap::Args;
use rtdrive_config::service::Clock;
use rtdrive_control::sim::Row;
use rtdrive_ipc::{Setpoint, StateSample, WheelTorqueCommand};
use rtdrive_loop::controller::{
    ControlCycle, CycleLog, Event, FaultInput, Flow, LoopCounters, Outlets, Start,
};
use rtdrive_loop::transport::{ControllerTransport, Newest, Wake};
use rtdrive_record::{CommandSent, Estimates, Record, RecordedMessage, Streamed};
use rtdrive_rt::{Consumer, CycleRecord, Handoff, Release};
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::Outcome;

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
    /// States, commands or estimates found after a later cycle's (never written by the
    /// daemons: such a file was reordered): not replayed.
    pub out_of_order_records: u64,
    /// Per channel: `command.u0`, `command.u1`, `estimate.wheel_radius`, …
    pub channels: BTreeMap<String, Channel>,
    /// The recording was cut (a killed writer): only its complete chunks were replayed.
    pub truncated: Option<String>,
    /// What of the recording was found damaged and skipped (one line), if anything: a replay
    /// of a damaged file compared only what was readable, and is not bit-exact.
    pub damaged: Option<String>,
    /// Chunks skipped for a failed CRC, decompression or parse.
    pub skipped_chunks: u64,
    /// Cycles whose recorded command was compared with the replay's (or found missing on one
    /// side).
    pub compared_cycles: u64,
    /// The last cycle of a truncated recording, which the cut may have split: not replayed.
    pub cut_cycles: u64,
    /// How the replayed cycle ended (`end_of_run`, `mismatch`, or `recording_ended`).
    pub ended: String,
}

impl ReplayReport {
    /// Every command and estimate came back bit for bit, of an undamaged recording, and at least
    /// one cycle was compared.
    pub fn exact(&self) -> bool {
        self.complete()
            && self.unmatched_commands == 0
            && self.command_header_mismatches == 0
            && self.out_of_order_records == 0
            && self.channels.values().all(|c| c.differing == 0)
    }

    /// The replay compared something, and everything the recording held: no cycle compared,
    /// or a damaged recording (a chunk skipped in the middle, a CRC that fails), leaves nothing
    /// to call exact. A torn tail (a killed writer) is the documented truncation, not damage.
    pub fn complete(&self) -> bool {
        self.damaged.is_none() && self.compared_cycles > 0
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

fn lines(s: Option<&String>) -> Vec<String> {
    s.map(|s| {
        s.lines()
            .filter(|l| !l.is_empty())
            .map(str::to_string)
            .collect()
    })
    .unwrap_or_default()
}

/// What the first pass over a recording collects: the run's description and the setpoints,
/// the only inputs the controller's file may write out of cycle order (they come through the
/// loop's event ring, drained apart from the cycle log).
#[derive(Debug, Default)]
struct RunDescription {
    /// The controller's `rtdrive.run` metadata.
    run: BTreeMap<String, String>,
    scenario: Option<String>,
    service: Option<String>,
    /// Setpoints by the cycle that polled them.
    setpoints: BTreeMap<u64, Vec<Setpoint>>,
    setpoint_count: u64,
}

fn describe(file: &Path) -> Result<RunDescription> {
    let mut d = RunDescription::default();
    let text = |data: &[u8]| String::from_utf8_lossy(data).into_owned();
    let summary = rtdrive_record::stream_file(file, |item| {
        match item {
            Streamed::Metadata(name, m)
                if name == "rtdrive.run"
                    && m.get("role").map(String::as_str) == Some("controller")
                    && d.run.is_empty() =>
            {
                d.run = m;
            }
            Streamed::Attachment(a) if a.name == "scenario.toml" && d.scenario.is_none() => {
                d.scenario = Some(text(&a.data));
            }
            Streamed::Attachment(a) if a.name == "service.toml" && d.service.is_none() => {
                d.service = Some(text(&a.data));
            }
            Streamed::Message(RecordedMessage {
                record: Record::Setpoint(sp),
                ..
            }) => {
                d.setpoints.entry(sp.cycle).or_default().push(sp.setpoint());
                d.setpoint_count += 1;
            }
            _ => {}
        }
        ControlFlow::Continue(())
    })
    .map_err(|e| read_error(file, e))?;
    // Damage and truncation are reported by the second pass, which reads the same.
    let _ = summary;
    Ok(d)
}

/// A read error as one line that names the file once.
fn read_error(file: &Path, e: rtdrive_record::ReadError) -> anyhow::Error {
    match e {
        rtdrive_record::ReadError::Io { .. } => anyhow!("{e}"),
        other => anyhow!("cannot read {}: {other}", file.display()),
    }
}

/// Replays the recording `file` with the extra scenario `overrides`.
pub fn replay(file: &Path, overrides: &[String]) -> Result<ReplayReport> {
    Prepared::open(file, overrides)?.run(|_| {}, |_| {})
}

/// A replay ready to run: the recording's scenario (with the overrides) and service loaded.
///
/// The file is streamed twice, never held in memory: once here for the run's description and
/// its setpoints, once by [`Prepared::run`] for the cycles. A cycle's state, command and
/// estimates come from one log entry of the loop and lie together in cycle order in a
/// controller's file and in a merged one (log times: the cycle's clock reading, then its
/// publish time), so each cycle is replayed as soon as the next one begins.
pub struct Prepared {
    /// The replayed scenario.
    pub scenario: rtdrive_config::LoadedScenario,
    file: PathBuf,
    overrides: Vec<String>,
    clock: Clock,
    timing: rtdrive_config::service::LoopTiming,
    keep_estimates: bool,
    resume_after_restart: bool,
    rest_wheel_speed: f64,
    /// How the recorded controller started (`None`: a recording from before the operating
    /// states, which started active).
    start: Option<Start>,
    described: RunDescription,
}

impl Prepared {
    /// Reads the run's description from `file` and loads its scenario with `overrides`.
    pub fn open(file: &Path, overrides: &[String]) -> Result<Prepared> {
        let mut described = describe(file)?;
        let run = std::mem::take(&mut described.run);
        // What the file itself holds is input, not configuration: a recording without a
        // controller's run, or whose scenario or service does not load, is a file this build
        // cannot replay (exit 1); only the operator's own --set is a usage error (exit 2).
        if run.is_empty() {
            bail!(
                "{}: no controller recording in this file (no `rtdrive.run` metadata with role = controller)",
                file.display()
            );
        }
        let scenario_text = described
            .scenario
            .take()
            .ok_or_else(|| anyhow!("{}: no scenario.toml attachment", file.display()))?;
        let recorded_overrides = lines(run.get("scenario_overrides"));
        let name = format!("{} (scenario.toml attachment)", file.display());
        let recorded = rtdrive_config::load_str(&scenario_text, &name, &recorded_overrides)
            .map_err(|e| anyhow!("the recorded scenario does not load: {e}"))?;
        let scenario = if overrides.is_empty() {
            recorded
        } else {
            let mut all_overrides = recorded_overrides;
            all_overrides.extend(overrides.iter().cloned());
            rtdrive_config::load_str(&scenario_text, &name, &all_overrides)?
        };
        let service_overrides = lines(run.get("service_overrides"));
        let service = match described.service.take() {
            Some(text) => {
                let dir =
                    std::env::temp_dir().join(format!("rtdrive-replay-{}", std::process::id()));
                std::fs::create_dir_all(&dir)?;
                let p = dir.join("service.toml");
                std::fs::write(&p, text)?;
                let s = rtdrive_config::load_service(Some(&p), &service_overrides);
                let _ = std::fs::remove_dir_all(&dir);
                s.map_err(|e| anyhow!("the recorded service file does not load: {e}"))?
            }
            None => rtdrive_config::load_service(None, &service_overrides)
                .map_err(|e| anyhow!("the recorded service overrides do not load: {e}"))?,
        };
        let clock = match run.get("clock").map(String::as_str) {
            Some("lockstep") => Clock::Lockstep,
            Some("realtime") => Clock::Realtime,
            other => bail!("{}: unknown recorded clock {other:?}", file.display()),
        };
        let timing = service.timing(scenario.setup.rate_hz);
        let start = rtdrive_edge::record::start_of_metadata(&run)
            .map_err(|e| anyhow!("{}: the recorded start: {e}", file.display()))?;
        Ok(Prepared {
            scenario,
            file: file.to_path_buf(),
            overrides: overrides.to_vec(),
            clock,
            timing,
            keep_estimates: service.controller.keep_estimates_on_plant_restart,
            resume_after_restart: service.controller.resume_after_restart,
            rest_wheel_speed: service.controller.rest_wheel_speed,
            start,
            described,
        })
    }

    /// Replays the cycles, handing every row the replayed cycle produced (the rows the live
    /// controller wrote to its CSV) to `on_row` and every message of the file to `on_message`,
    /// in file order.
    pub fn run(
        self,
        mut on_row: impl FnMut(&Row),
        mut on_message: impl FnMut(&RecordedMessage),
    ) -> Result<ReplayReport> {
        let Prepared {
            scenario,
            file,
            overrides,
            clock,
            timing,
            keep_estimates,
            resume_after_restart,
            rest_wheel_speed,
            start,
            mut described,
        } = self;
        let report = ReplayReport {
            file: file.clone(),
            clock: clock.as_str().into(),
            open_loop: !overrides.is_empty(),
            overrides,
            setpoints: described.setpoint_count,
            ended: "recording_ended".into(),
            ..Default::default()
        };
        let cap = 1024;
        let (records, records_rx) = Handoff::new(cap)?.split();
        let (rows, rows_rx) = Handoff::new(cap)?.split();
        let (events, events_rx) = Handoff::new(cap)?.split();
        let (log, log_rx) = Handoff::<CycleLog>::new(cap)?.split();
        let counters = Arc::new(LoopCounters::default());
        let cycle = ControlCycle::for_setup(
            &scenario.setup,
            timing,
            counters,
            Outlets {
                records,
                rows,
                events,
                log,
            },
        )
        .keep_estimates_on_restart(keep_estimates)
        .resume_after_restart(resume_after_restart)
        .rest_wheel_speed(rest_wheel_speed);
        let cycle = match start {
            Some(start) => cycle.with_start(start),
            None => cycle,
        };
        let faults = Arc::new(FaultInput::default());
        let cycle = cycle.fault_input(Arc::clone(&faults));
        let mut replayer = Replayer {
            cycle,
            faults,
            clock,
            io: ReplayTransport::default(),
            last_t_pub: 0,
            report,
            records_rx,
            rows_rx,
            events_rx,
            log_rx,
            setpoints: std::mem::take(&mut described.setpoints),
            current: None,
            done: false,
        };
        let read = rtdrive_record::stream_file(&file, |item| {
            let Streamed::Message(m) = item else {
                return ControlFlow::Continue(());
            };
            on_message(&m);
            let index = match &m.record {
                Record::State(s) => s.cycle,
                Record::Command(c) => c.cycle,
                Record::Estimates(e) => e.cycle,
                _ => return ControlFlow::Continue(()),
            };
            replayer.take(index, m.record, &mut on_row);
            ControlFlow::Continue(())
        })
        .map_err(|e| read_error(&file, e))?;
        replayer.finish(&mut on_row, read.truncated.is_some());
        let mut report = replayer.report;
        report.truncated = read.truncated;
        report.skipped_chunks = read.damage.skipped_chunks;
        report.damaged = read.damage.is_damaged().then(|| read.damage.to_string());
        Ok(report)
    }
}

/// The replay's state between two recorded cycles.
struct Replayer {
    cycle: ControlCycle,
    /// The faults the live cycle read from outside (a plant of another scenario), fed back.
    faults: Arc<FaultInput>,
    clock: Clock,
    io: ReplayTransport,
    last_t_pub: u64,
    report: ReplayReport,
    records_rx: Consumer<CycleRecord>,
    rows_rx: Consumer<Row>,
    events_rx: Consumer<Event>,
    log_rx: Consumer<CycleLog>,
    /// Setpoints of the cycles not replayed yet.
    setpoints: BTreeMap<u64, Vec<Setpoint>>,
    /// The cycle being gathered: its index and inputs.
    current: Option<(u64, CycleIn)>,
    /// The replayed cycle ended (end of run, mismatch): later records are not replayed.
    done: bool,
}

impl Replayer {
    /// One record of cycle `index`: a new index replays the cycles before it.
    fn take(&mut self, index: u64, record: Record, on_row: &mut impl FnMut(&Row)) {
        match &self.current {
            Some((i, _)) if *i == index => {}
            Some((i, _)) if *i > index => {
                self.report.out_of_order_records += 1;
                return;
            }
            _ => {
                if let Some((i, input)) = self.current.take() {
                    self.replay_cycle(i, input, on_row);
                }
                self.replay_setpoint_cycles_before(index, on_row);
                let setpoints = self.setpoints.remove(&index).unwrap_or_default();
                self.current = Some((
                    index,
                    CycleIn {
                        setpoints,
                        ..Default::default()
                    },
                ));
            }
        }
        let Some((_, c)) = self.current.as_mut() else {
            return;
        };
        match record {
            Record::State(s) => {
                c.state = Some(s.sample());
                c.clock_ns = Some(s.t_recv_ns);
                self.report.states += 1;
            }
            Record::Command(cmd) => {
                c.clock_ns = Some(cmd.clock_ns);
                c.command = Some(cmd);
                self.report.recorded_commands += 1;
            }
            Record::Estimates(e) => c.estimates = Some(e),
            _ => {}
        }
    }

    /// Cycles before `index` that only polled a setpoint (no state taken, nothing sent).
    fn replay_setpoint_cycles_before(&mut self, index: u64, on_row: &mut impl FnMut(&Row)) {
        while let Some(entry) = self.setpoints.first_entry() {
            if *entry.key() >= index {
                break;
            }
            let (i, setpoints) = entry.remove_entry();
            let input = CycleIn {
                setpoints,
                ..Default::default()
            };
            self.replay_cycle(i, input, on_row);
        }
    }

    /// The end of the file: the last cycle gathered and any setpoint cycles after it. In a
    /// file cut short by a killed writer the last cycle gathered may be cut too (its state in
    /// the last complete chunk, its command in the torn one): it is not replayed, and neither
    /// is anything after it.
    fn finish(&mut self, on_row: &mut impl FnMut(&Row), truncated: bool) {
        if truncated {
            if self.current.take().is_some() {
                self.report.cut_cycles += 1;
            }
            return;
        }
        if let Some((i, input)) = self.current.take() {
            self.replay_cycle(i, input, on_row);
        }
        self.replay_setpoint_cycles_before(u64::MAX, on_row);
    }

    fn replay_cycle(&mut self, index: u64, input: CycleIn, on_row: &mut impl FnMut(&Row)) {
        if self.done {
            return;
        }
        if let Some(c) = &input.command {
            self.faults.set(
                rtdrive_ipc::FaultCause::try_from(c.fault_input)
                    .unwrap_or(rtdrive_ipc::FaultCause::DriveFault),
            );
        }
        let io = &mut self.io;
        io.setpoints.extend(input.setpoints.iter().copied());
        io.state = input.state;
        if let Some(s) = &input.state {
            self.last_t_pub = s.t_pub_ns;
        }
        // A cycle that only polled a setpoint took no state and commanded nothing: it judged
        // the last state fresh, which a clock at that state's publish time reproduces.
        io.clock_ns = input.clock_ns.unwrap_or(self.last_t_pub);
        let flow = match self.clock {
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
                self.cycle.on_release(io, release)
            }
            Clock::Lockstep => match input.state {
                Some(s) => {
                    io.state = None;
                    self.cycle.on_sample(io, &s, index)
                }
                None => Flow::Continue,
            },
        };
        let report = &mut self.report;
        report.cycles += 1;
        self.records_rx.drain(|_| {});
        self.rows_rx.drain(|r| on_row(&r));
        self.events_rx.drain(|_| {});
        let mut last_log = None;
        self.log_rx.drain(|l| last_log = Some(l));
        let recomputed = io.published.pop();
        report.recomputed_commands += u64::from(recomputed.is_some());
        io.published.clear();
        report.compared_cycles += u64::from(input.command.is_some());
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
        if let (Some(e), Some(l)) = (&input.estimates, last_log) {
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
                self.done = true;
            }
        }
    }
}

/// `rtdrive replay`.
pub fn run(args: &ReplayArgs) -> Result<Outcome> {
    let report = replay(&args.file, &args.overrides)?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print(&report);
    }
    if let Some(problem) = incomplete(&report) {
        eprintln!("error: {problem}");
        return Ok(Outcome::Failed);
    }
    Ok(if report.open_loop || report.exact() {
        Outcome::Success
    } else {
        Outcome::Failed
    })
}

/// Why the replay of `r` cannot vouch for the recording (one line), if it cannot.
pub fn incomplete(r: &ReplayReport) -> Option<String> {
    if let Some(d) = &r.damaged {
        return Some(format!(
            "{}: the recording is damaged: {d}; only what was readable was replayed",
            r.file.display()
        ));
    }
    (r.compared_cycles == 0).then(|| {
        format!(
            "{}: no recorded cycle to compare ({} cycles, {} commands recorded)",
            r.file.display(),
            r.cycles,
            r.recorded_commands
        )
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
        println!(
            "note: the recording is truncated ({t}); its complete chunks were replayed{}",
            if r.cut_cycles > 0 {
                ", but for their last cycle, which the cut may have split"
            } else {
                ""
            }
        );
    }
    if let Some(d) = &r.damaged {
        println!("the recording is damaged: {d}");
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
    if r.out_of_order_records > 0 {
        println!(
            "{} records came after a later cycle's and were not replayed",
            r.out_of_order_records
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
            } else if r.damaged.is_some() {
                "NOT bit-exact: the recording is damaged"
            } else if r.compared_cycles == 0 {
                "NOT bit-exact: no cycle compared"
            } else {
                "NOT bit-exact"
            }
        );
    }
}
