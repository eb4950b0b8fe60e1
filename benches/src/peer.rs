//! The measuring processes of the harness (`rtdrive-bench-peer`): timer baseline, the control
//! loop over a comparison transport, and the two ends of a ping-pong.
//!
//! # Overview
//!
//! | `--role` | core (default) | what it does | files |
//! | --- | --- | --- | --- |
//! | `timer` | 1 | cyclictest's loop: absolute `clock_nanosleep` at the controller's release times, records wake-up lateness only | `timer.json`, `timer-wake_lateness.*` |
//! | `plant` | 0 | the plant side of the loop: ticks on the grid, advances the real `Unicycle`, publishes the state, waits for the answer until the next tick | `plant.json`, `plant-{wake_lateness,e2e}.*` |
//! | `controller` | 1 | the controller side: wakes on its own timer a release offset after the tick, reads the newest state without blocking, runs the real `Controller` and the torque limits, publishes the command | `controller.json`, `controller-{wake_lateness,compute,state_age,cycle_end}.*` |
//! | `pinger` | 0 | sends a state, waits for the command answering it, records round trip and one-way (= round trip / 2) | `pinger.json`, `pinger-{oneway,round_trip}.*` |
//! | `ponger` | 1 | answers every state with a command | `ponger.json` |
//!
//! Every process applies the product's real-time settings (`ServiceConfig::default()`:
//! `SCHED_FIFO` 80, `mlockall`, 512 KiB stack pre-fault, 1 ns timer slack,
//! `/dev/cpu_dma_latency` held at 0) to its measuring thread, pinned to `--cpu`;
//! `--fifo-priority 0` keeps `SCHED_OTHER` (for spinning receivers).
//!
//! # Why
//!
//! The comparison loop must differ from the product *only* in the transport, so it follows
//! `docs/runtime.md` rule for rule: the same grid, release offset, staleness limit and deadline
//! (`ServiceConfig::timing`), the same law and plant (`rtdrive_control`), the same payloads, the
//! same wake-up strategy (plant blocks until the command or a guard of `min(50 µs, period/10)`
//! before the next tick, controller on its own absolute timer reading the newest state
//! non-blockingly), the same records
//! ([`CycleRecord`] → [`Handoff`] → [`CycleHistograms`] on a non-RT thread draining every 10 ms),
//! and the same file names. The timer baseline is the floor under all of it: what a loop that
//! does nothing but wake up gets from this kernel on this core.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use rtdrive_config::service::{LoopTiming, ServiceConfig};
use rtdrive_control::{Controller, Measurement, PlantInput, Unicycle};
use rtdrive_ipc::{CommandKind, ControlMode, StateSample, WheelTorqueCommand};
use rtdrive_rt::cycle::{CycleHistograms, Measure, MeasureHistogram};
use rtdrive_rt::{CycleRecord, DeadlineMonitor, Handoff, Producer, Release, RtSettings, Ticker};
use thiserror::Error;

use crate::clock::{grid_at_or_after, monotonic_now_ns, period_ns, sleep_until};
use crate::files::{write_measure, write_report, FilesError, PeerReport};
use crate::transport::{Endpoint, Link, LinkError, TransportKind};

/// Root path of the iceoryx2 files of bench instances.
pub const IOX_ROOT: &str = "/tmp/rtdrive-bench/";

/// Which process this is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Role {
    /// Timer baseline.
    Timer,
    /// Loop, plant side.
    Plant,
    /// Loop, controller side.
    Controller,
    /// Ping-pong, measuring side.
    Pinger,
    /// Ping-pong, answering side.
    Ponger,
}

impl Role {
    /// File name prefix.
    pub fn name(self) -> &'static str {
        match self {
            Role::Timer => "timer",
            Role::Plant => "plant",
            Role::Controller => "controller",
            Role::Pinger => "pinger",
            Role::Ponger => "ponger",
        }
    }
}

/// How a ping-pong receiver waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WaitMode {
    /// Blocking receive (sockets) or listener wake-up (iceoryx2); run under `SCHED_FIFO`.
    Block,
    /// Busy-polling non-blocking receive; run under `SCHED_OTHER` (RT throttling otherwise).
    Spin,
}

impl WaitMode {
    /// `block` / `spin`.
    pub fn name(self) -> &'static str {
        match self {
            WaitMode::Block => "block",
            WaitMode::Spin => "spin",
        }
    }
}

/// Command line of `rtdrive-bench-peer` (started by the harness, not by people).
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "rtdrive-bench-peer",
    version,
    about = "A measuring process of `rtdrive bench` (started by the harness)."
)]
pub struct PeerArgs {
    /// Which process this is.
    #[arg(long, value_enum)]
    pub role: Role,
    /// Transport (all roles but `timer`).
    #[arg(long, value_enum)]
    pub transport: Option<TransportKind>,
    /// Ping-pong receive strategy.
    #[arg(long, value_enum, default_value = "block")]
    pub wait: WaitMode,
    /// Loop rate in Hz (timer, plant, controller).
    #[arg(long)]
    pub rate: Option<f64>,
    /// Length of the stage in seconds.
    #[arg(long)]
    pub duration: f64,
    /// Absolute `CLOCK_MONOTONIC` start of the stage, ns (the same for both processes).
    #[arg(long)]
    pub start_ns: u64,
    /// Scenario file (plant, controller).
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Core of the measuring thread.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// `SCHED_FIFO` priority; 0 keeps `SCHED_OTHER`.
    #[arg(long, default_value_t = RtSettings::DEFAULT_PRIORITY)]
    pub fifo_priority: u8,
    /// Directory for the report and histograms.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// This end: a socket path (uds) or a port on 127.0.0.1 (udp).
    #[arg(long)]
    pub own: Option<String>,
    /// The other end: a socket path (uds) or a port on 127.0.0.1 (udp).
    #[arg(long)]
    pub peer: Option<String>,
    /// iceoryx2 instance name.
    #[arg(long)]
    pub instance: Option<String>,
    /// 1 µs buckets of the `.hist` files.
    #[arg(long, default_value_t = 10_000)]
    pub buckets: usize,
    /// Ping-pong round trips discarded at the start (connection set-up, cold caches).
    #[arg(long, default_value_t = 1_000)]
    pub warmup: u64,
}

/// Errors of a peer.
#[derive(Debug, Error)]
pub enum PeerError {
    /// Bad or missing arguments.
    #[error("usage: {0}")]
    Usage(String),
    /// The scenario could not be loaded.
    #[error(transparent)]
    Config(#[from] rtdrive_config::ConfigError),
    /// The transport failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// Writing the files failed.
    #[error(transparent)]
    Files(#[from] FilesError),
    /// A histogram or ring could not be created.
    #[error("setup: {0}")]
    Setup(String),
    /// The measuring thread failed.
    #[error("measuring thread: {0}")]
    Thread(String),
}

fn usage(what: &str) -> PeerError {
    PeerError::Usage(what.to_string())
}

fn setup_err(e: impl std::fmt::Display) -> PeerError {
    PeerError::Setup(e.to_string())
}

impl PeerArgs {
    /// The product's RT settings with this peer's core and policy.
    pub fn rt_settings(&self) -> RtSettings {
        let base = ServiceConfig::default().controller.rt;
        RtSettings {
            cpu: self.cpu,
            fifo_priority: (self.fifo_priority > 0).then_some(self.fifo_priority),
            ..base
        }
    }

    fn rate(&self) -> Result<f64, PeerError> {
        match self.rate {
            Some(r) if r.is_finite() && r > 0.0 => Ok(r),
            _ => Err(usage("--rate HZ (> 0) is required for this role")),
        }
    }

    fn duration_ns(&self) -> Result<u64, PeerError> {
        if self.duration.is_finite() && self.duration > 0.0 {
            Ok((self.duration * 1e9).round() as u64)
        } else {
            Err(usage("--duration must be > 0"))
        }
    }

    /// The endpoint of this process from `--transport/--own/--peer/--instance`.
    pub fn endpoint(&self) -> Result<Endpoint, PeerError> {
        let kind = self
            .transport
            .ok_or_else(|| usage("--transport is required for this role"))?;
        let need = |v: &Option<String>, what: &str| {
            v.clone()
                .ok_or_else(|| usage(&format!("--{what} is required for --transport {kind}")))
        };
        Ok(match kind {
            TransportKind::Uds => Endpoint::Uds {
                own: need(&self.own, "own")?.into(),
                peer: need(&self.peer, "peer")?.into(),
            },
            TransportKind::Udp => {
                let port = |s: String| {
                    s.parse::<u16>()
                        .map_err(|_| usage(&format!("bad udp port {s:?}")))
                };
                Endpoint::Udp {
                    own: port(need(&self.own, "own")?)?,
                    peer: port(need(&self.peer, "peer")?)?,
                }
            }
            TransportKind::Iceoryx2 => Endpoint::Iceoryx2 {
                instance: need(&self.instance, "instance")?,
                root_path: IOX_ROOT.into(),
                node: format!("bench-{}", self.role.name()),
            },
        })
    }

    fn base_report(&self) -> PeerReport {
        PeerReport {
            role: self.role.name().into(),
            transport: self.transport.map(|t| t.name().to_string()),
            wait: Some(match self.role {
                Role::Pinger | Role::Ponger => self.wait.name().to_string(),
                _ => "timer".to_string(),
            }),
            rate_hz: self.rate,
            period_ns: self.rate.map(period_ns),
            duration_s: self.duration,
            cpu: self.cpu,
            ..PeerReport::default()
        }
    }
}

/// Runs the role. See the [module docs](self).
pub fn run(args: &PeerArgs) -> Result<(), PeerError> {
    std::fs::create_dir_all(&args.out).map_err(|source| {
        PeerError::Files(FilesError::Io {
            path: args.out.clone(),
            source,
        })
    })?;
    match args.role {
        Role::Timer => timer(args),
        Role::Plant => loop_process(args, LoopSide::Plant),
        Role::Controller => loop_process(args, LoopSide::Controller),
        Role::Pinger => pinger(args),
        Role::Ponger => ponger(args),
    }
}

/// What the measuring thread hands back.
struct RtOutcome {
    rt: serde_json::Value,
    all_applied: bool,
    ended_by: String,
}

fn apply_rt(settings: &RtSettings) -> (rtdrive_rt::RtReport, serde_json::Value, bool) {
    let report = rtdrive_rt::apply(settings);
    let json = serde_json::to_value(&report).unwrap_or(serde_json::Value::Null);
    let ok = report.all_applied();
    (report, json, ok)
}

fn spawn_rt<T: Send + 'static>(
    name: &str,
    f: impl FnOnce() -> Result<T, PeerError> + Send + 'static,
) -> Result<std::thread::JoinHandle<Result<T, PeerError>>, PeerError> {
    std::thread::Builder::new()
        .name(name.into())
        .stack_size(8 << 20)
        .spawn(f)
        .map_err(|e| PeerError::Thread(e.to_string()))
}

fn join<T>(h: std::thread::JoinHandle<Result<T, PeerError>>) -> Result<T, PeerError> {
    h.join().map_err(|_| PeerError::Thread("panicked".into()))?
}

// ---------------------------------------------------------------------------------------------
// Timer baseline
// ---------------------------------------------------------------------------------------------

fn timer(a: &PeerArgs) -> Result<(), PeerError> {
    let rate = a.rate()?;
    let p = period_ns(rate);
    let offset = ServiceConfig::default().timing(rate).release_offset_ns;
    let dur = a.duration_ns()?;
    let settings = a.rt_settings();
    let (start, buckets) = (a.start_ns, a.buckets);
    let h = spawn_rt("bench-timer", move || {
        let mut hist = MeasureHistogram::new(buckets).map_err(setup_err)?;
        let (report, rt, all_applied) = apply_rt(&settings);
        let first = grid_at_or_after(start, p) + offset;
        let end = first + dur;
        let mut ticker = Ticker::new(p, first).map_err(setup_err)?;
        let mut c = BTreeMap::new();
        let (mut releases, mut late, mut skipped) = (0u64, 0u64, 0u64);
        loop {
            let r = ticker.wait();
            if r.planned_ns >= end {
                break;
            }
            // Recorded on the RT thread like cyclictest does: preallocated, no allocation.
            hist.record(r.lateness_ns(), r.index);
            releases += 1;
            skipped += r.skipped;
            late += u64::from(r.lateness_ns() > p);
        }
        drop(report);
        c.insert("releases".to_string(), releases);
        c.insert("late_beyond_period".to_string(), late);
        c.insert("skipped_periods".to_string(), skipped);
        c.insert("misses".to_string(), late + skipped);
        Ok((
            hist,
            c,
            RtOutcome {
                rt,
                all_applied,
                ended_by: "end_of_run".into(),
            },
        ))
    })?;
    let (hist, counters, out) = join(h)?;
    write_measure(&a.out, "timer", "wake_lateness", &hist)?;
    let mut report = a.base_report();
    report
        .histograms
        .insert("wake_lateness".into(), hist.summary());
    report.counters = counters;
    report.rt = out.rt;
    report.rt_all_applied = out.all_applied;
    report.ended_by = out.ended_by;
    write_report(&a.out, &report)?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// The control loop over a comparison transport
// ---------------------------------------------------------------------------------------------

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LoopSide {
    Plant,
    Controller,
}

/// Relaxed atomic counters shared between the RT thread and the recorder.
#[derive(Debug, Default)]
struct Counters {
    names: Vec<(&'static str, AtomicU64)>,
}

impl Counters {
    fn new(names: &[&'static str]) -> Self {
        Counters {
            names: names.iter().map(|n| (*n, AtomicU64::new(0))).collect(),
        }
    }

    /// Increments counter `i` (an index into the names given to `new`).
    #[inline]
    fn bump(&self, i: usize) {
        self.names[i].1.fetch_add(1, Ordering::Relaxed);
    }

    fn snapshot(&self) -> BTreeMap<String, u64> {
        self.names
            .iter()
            .map(|(n, v)| (n.to_string(), v.load(Ordering::Relaxed)))
            .collect()
    }
}

mod ctl {
    pub const NAMES: &[&str] = &[
        "cycles",
        "steps",
        "misses",
        "stale",
        "invalid",
        "no_new_sample",
        "waiting_for_plant",
        "commands",
        "publish_errors",
        "receive_errors",
    ];
    pub const CYCLES: usize = 0;
    pub const STEPS: usize = 1;
    pub const MISSES: usize = 2;
    pub const STALE: usize = 3;
    pub const INVALID: usize = 4;
    pub const NO_NEW: usize = 5;
    pub const WAITING: usize = 6;
    pub const COMMANDS: usize = 7;
    pub const PUBLISH_ERR: usize = 8;
    pub const RECEIVE_ERR: usize = 9;
}

mod plt {
    pub const NAMES: &[&str] = &[
        "ticks",
        "commands",
        "late_commands",
        "missing_commands",
        "watchdog_trips",
        "watchdog_periods_zeroed",
        "publish_errors",
        "receive_errors",
        "periods",
    ];
    pub const TICKS: usize = 0;
    pub const COMMANDS: usize = 1;
    pub const LATE: usize = 2;
    pub const MISSING: usize = 3;
    pub const TRIPS: usize = 4;
    pub const ZEROED: usize = 5;
    pub const PUBLISH_ERR: usize = 6;
    pub const RECEIVE_ERR: usize = 7;
    pub const PERIODS: usize = 8;
}

fn command_kind(input: &PlantInput) -> CommandKind {
    match input {
        PlantInput::WheelSpeeds { .. } => CommandKind::WheelSpeeds,
        PlantInput::WheelTorques { .. } => CommandKind::WheelTorques,
        PlantInput::ForceMoment { .. } => CommandKind::ForceMoment,
    }
}

/// The input a command carries, in the kind the plant takes (`like`).
fn input_of(c: &WheelTorqueCommand, like: &PlantInput) -> PlantInput {
    let [a, b] = c.u;
    match like {
        PlantInput::WheelSpeeds { .. } => PlantInput::WheelSpeeds { right: a, left: b },
        PlantInput::WheelTorques { .. } => PlantInput::WheelTorques { right: a, left: b },
        PlantInput::ForceMoment { .. } => PlantInput::ForceMoment {
            force: a,
            moment: b,
        },
    }
}

/// The controller side of one cycle: the rules of `docs/runtime.md`, "Controller loop".
struct LoopController {
    controller: Controller,
    limits: rtdrive_control::scenario::TorqueLimits,
    kind: CommandKind,
    timing: LoopTiming,
    range_bound: f64,
    monitor: DeadlineMonitor,
    last_seq: Option<u64>,
    last_t_pub_ns: u64,
    stale: bool,
    command_seq: u64,
    counters: Arc<Counters>,
}

impl LoopController {
    fn new(setup: &rtdrive_control::Setup, timing: LoopTiming, counters: Arc<Counters>) -> Self {
        LoopController {
            controller: setup.controller.clone(),
            limits: setup.limits,
            kind: command_kind(&setup.controller.safe_input()),
            timing,
            range_bound: rtdrive_control::sim::divergence_scale(&setup.initial_state),
            monitor: DeadlineMonitor::new(timing.deadline_ns),
            last_seq: None,
            last_t_pub_ns: 0,
            stale: false,
            command_seq: 0,
            counters,
        }
    }

    fn valid(&self, s: &StateSample) -> bool {
        let b = self.range_bound;
        s.is_finite()
            && s.has(StateSample::VALID_POSE | StateSample::VALID_VELOCITY)
            && s.x.abs() <= b
            && s.y.abs() <= b
            && s.v.abs() <= b
            && s.omega.abs() <= b
    }

    /// One release; returns the record and whether the plant ended the run.
    fn on_release(
        &mut self,
        link: &mut Link<WheelTorqueCommand, StateSample>,
        release: Release,
    ) -> (CycleRecord, bool) {
        let mut rec = CycleRecord::from_release(&release);
        self.counters.bump(ctl::CYCLES);
        // Drain to the newest sample, never blocking.
        let mut newest: Option<StateSample> = None;
        loop {
            match link.try_recv() {
                Ok(Some(s)) => newest = Some(s),
                Ok(None) => break,
                Err(_) => {
                    self.counters.bump(ctl::RECEIVE_ERR);
                    break;
                }
            }
        }
        let now = monotonic_now_ns();
        let mut end_of_run = false;
        match newest {
            Some(s) if self.last_seq.is_none_or(|last| s.seq > last) => {
                let age = now.saturating_sub(s.t_pub_ns);
                rec.set_state_age_ns(Some(age));
                self.last_seq = Some(s.seq);
                self.last_t_pub_ns = s.t_pub_ns;
                if s.has(StateSample::END_OF_RUN) {
                    end_of_run = true;
                } else if age > self.timing.max_state_age_ns {
                    rec.mark_stale_input();
                    self.command_safe(link, s.seq, release, WheelTorqueCommand::STALE_INPUT);
                } else if !self.valid(&s) {
                    rec.mark_invalid_input();
                    self.command_safe(link, s.seq, release, WheelTorqueCommand::INVALID_INPUT);
                } else {
                    if self.stale {
                        self.stale = false;
                        self.controller.set_adaptation_frozen(false);
                    }
                    let start = monotonic_now_ns();
                    let m = Measurement {
                        t: s.sim_time_s,
                        x: s.x,
                        y: s.y,
                        theta: s.theta,
                        v: s.v,
                        omega: s.omega,
                    };
                    let step = self.controller.step(&m);
                    let (applied, saturated) = self.limits.enforce(step.input);
                    rec.set_compute(start, monotonic_now_ns());
                    self.counters.bump(ctl::STEPS);
                    let mode = match step.mode {
                        rtdrive_control::Mode::Regulate => ControlMode::Regulate,
                        rtdrive_control::Mode::Approach => ControlMode::Approach,
                        rtdrive_control::Mode::Track => ControlMode::Track,
                    };
                    let flags = if saturated {
                        WheelTorqueCommand::SATURATED
                    } else {
                        0
                    };
                    self.publish(link, applied, s.seq, release, mode, flags);
                }
            }
            _ => match self.last_seq {
                None => self.counters.bump(ctl::WAITING),
                Some(last) => {
                    let age = now.saturating_sub(self.last_t_pub_ns);
                    if age > self.timing.max_state_age_ns {
                        rec.set_state_age_ns(Some(age));
                        rec.mark_stale_input();
                        self.command_safe(link, last, release, WheelTorqueCommand::STALE_INPUT);
                    } else {
                        self.counters.bump(ctl::NO_NEW);
                    }
                }
            },
        }
        rec.set_cycle_end(monotonic_now_ns());
        if self.monitor.classify(&mut rec) {
            self.counters.bump(ctl::MISSES);
        }
        (rec, end_of_run)
    }

    fn command_safe(
        &mut self,
        link: &mut Link<WheelTorqueCommand, StateSample>,
        answers: u64,
        release: Release,
        flag: u32,
    ) {
        if flag == WheelTorqueCommand::STALE_INPUT {
            self.counters.bump(ctl::STALE);
            self.stale = true;
        } else {
            self.counters.bump(ctl::INVALID);
        }
        self.controller.set_adaptation_frozen(true);
        let safe = self.controller.safe_input();
        self.publish(link, safe, answers, release, ControlMode::SafeStop, flag);
    }

    fn publish(
        &mut self,
        link: &mut Link<WheelTorqueCommand, StateSample>,
        input: PlantInput,
        answers: u64,
        release: Release,
        mode: ControlMode,
        flags: u32,
    ) {
        self.command_seq += 1;
        let c = WheelTorqueCommand {
            seq: self.command_seq,
            answers_seq: answers,
            t_release_ns: release.actual_ns,
            t_publish_ns: monotonic_now_ns(),
            u: input.components(),
            kind: self.kind as u32,
            mode: mode as u32,
            flags,
        };
        if link.send(&c).is_ok() {
            self.counters.bump(ctl::COMMANDS);
        } else {
            self.counters.bump(ctl::PUBLISH_ERR);
        }
    }
}

/// The plant side: the rules of `docs/runtime.md`, "Plant loop, realtime clock".
struct LoopPlant {
    plant: Unicycle,
    period_s: f64,
    steps: u64,
    watchdog_periods: u32,
    zero: PlantInput,
    held: PlantInput,
    without_command: u32,
    tripped: bool,
    scale: f64,
    counters: Arc<Counters>,
}

impl LoopPlant {
    fn new(setup: &rtdrive_control::Setup, counters: Arc<Counters>) -> Self {
        let zero = setup.controller.safe_input().zero_like();
        LoopPlant {
            plant: Unicycle::new(setup.robot, setup.plant_model, setup.initial_state),
            period_s: setup.period(),
            steps: setup.steps,
            watchdog_periods: ServiceConfig::default().plant.watchdog_periods,
            zero,
            held: zero,
            without_command: 0,
            tripped: false,
            scale: rtdrive_control::sim::divergence_scale(&setup.initial_state),
            counters,
        }
    }

    fn sample(&self, seq: u64, end: bool) -> StateSample {
        let s = self.plant.state();
        let (wr, wl) = self.plant.wheel_speeds();
        let mut flags = StateSample::VALID_POSE
            | StateSample::VALID_VELOCITY
            | StateSample::VALID_WHEELS
            | StateSample::SIMULATED;
        if end {
            flags |= StateSample::END_OF_RUN;
        }
        StateSample {
            seq,
            t_pub_ns: monotonic_now_ns(),
            sim_time_s: seq as f64 * self.period_s,
            x: s.x,
            y: s.y,
            theta: s.theta,
            v: s.v,
            omega: s.omega,
            wheel_speed_r: wr,
            wheel_speed_l: wl,
            flags,
        }
    }

    /// Applies the answer to the period just ended (or holds / trips the watchdog) and
    /// advances the plant over `periods` periods (more than one after skipped ticks: those
    /// periods had no command either). Counts, like the product, one command or one missing
    /// command per period. Returns false if the state diverged.
    fn advance(&mut self, answer: Option<&WheelTorqueCommand>, periods: u64) -> bool {
        let periods = periods.max(1);
        for _ in 0..periods {
            self.counters.bump(plt::PERIODS);
        }
        let fresh = match answer {
            Some(c) if c.is_finite() && periods == 1 => {
                self.held = input_of(c, &self.zero);
                self.without_command = 0;
                self.tripped = false;
                self.counters.bump(plt::COMMANDS);
                true
            }
            _ => false,
        };
        if !fresh {
            for _ in 0..periods {
                self.counters.bump(plt::MISSING);
                self.without_command = self.without_command.saturating_add(1);
                if self.without_command >= self.watchdog_periods {
                    if !self.tripped {
                        self.tripped = true;
                        self.counters.bump(plt::TRIPS);
                    }
                    self.held = self.zero;
                    self.counters.bump(plt::ZEROED);
                }
            }
        }
        let dt = self.period_s * periods as f64;
        if self.plant.advance(&self.held, dt).is_err() {
            return false;
        }
        !rtdrive_control::sim::diverged(&self.plant.state(), self.scale)
    }
}

fn loop_process(a: &PeerArgs, side: LoopSide) -> Result<(), PeerError> {
    let rate = a.rate()?;
    let dur = a.duration_ns()?;
    let scenario = a
        .scenario
        .clone()
        .ok_or_else(|| usage("--scenario FILE is required for the loop roles"))?;
    let overrides = [
        format!("rate_hz={rate}"),
        format!("duration_s={}", a.duration),
    ];
    let setup = rtdrive_config::load_with_overrides(&scenario, &overrides)?.setup;
    let timing = ServiceConfig::default().timing(rate);
    let endpoint = a.endpoint()?;
    let settings = a.rt_settings();
    let start = a.start_ns;
    let names = match side {
        LoopSide::Plant => plt::NAMES,
        LoopSide::Controller => ctl::NAMES,
    };
    let counters = Arc::new(Counters::new(names));
    let (tx, mut rx) = Handoff::<CycleRecord>::new(1 << 16)
        .map_err(setup_err)?
        .split();
    let mut hist = CycleHistograms::with_bucket_count(a.buckets).map_err(setup_err)?;
    let done = Arc::new(AtomicBool::new(false));
    let h = {
        let (counters, done) = (Arc::clone(&counters), Arc::clone(&done));
        spawn_rt("bench-loop-rt", move || {
            let r = match side {
                LoopSide::Plant => {
                    plant_rt(&setup, timing, &endpoint, &settings, start, tx, counters)
                }
                LoopSide::Controller => controller_rt(
                    &setup, timing, &endpoint, &settings, start, dur, tx, counters,
                ),
            };
            done.store(true, Ordering::Release);
            r
        })?
    };
    // The recorder: drains the ring like the product's non-RT thread does.
    while !done.load(Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(10));
        rx.drain_into(&mut hist);
    }
    let out = join(h)?;
    rx.drain_into(&mut hist);
    let (role, measures): (&str, &[(Measure, &str)]) = match side {
        LoopSide::Plant => (
            "plant",
            &[
                (Measure::WakeLateness, "wake_lateness"),
                (Measure::EndToEnd, "e2e"),
            ],
        ),
        LoopSide::Controller => (
            "controller",
            &[
                (Measure::WakeLateness, "wake_lateness"),
                (Measure::Compute, "compute"),
                (Measure::StateAge, "state_age"),
                (Measure::Response, "cycle_end"),
            ],
        ),
    };
    let mut report = a.base_report();
    for (m, name) in measures {
        write_measure(&a.out, role, name, hist.measure(*m))?;
        report.histograms.insert(name.to_string(), hist.summary(*m));
    }
    report.counters = counters.snapshot();
    report.records = Some(*hist.counters());
    report.rt = out.rt;
    report.rt_all_applied = out.all_applied;
    report.ended_by = out.ended_by;
    write_report(&a.out, &report)?;
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn controller_rt(
    setup: &rtdrive_control::Setup,
    timing: LoopTiming,
    endpoint: &Endpoint,
    settings: &RtSettings,
    start: u64,
    dur: u64,
    mut records: Producer<CycleRecord>,
    counters: Arc<Counters>,
) -> Result<RtOutcome, PeerError> {
    // The controller never blocks on its input: no listener.
    let mut link = Link::<WheelTorqueCommand, StateSample>::open(endpoint, false, true)?;
    let mut cycle = LoopController::new(setup, timing, counters);
    let (report, rt, all_applied) = apply_rt(settings);
    let p = timing.period_ns;
    let first = grid_at_or_after(start, p) + timing.release_offset_ns;
    // If the plant's END_OF_RUN never arrives, stop a little after the planned end.
    let hard_end = first + dur + 2_000_000_000;
    let mut ticker = Ticker::new(p, first).map_err(setup_err)?;
    let ended_by = loop {
        let release = ticker.wait();
        if release.planned_ns > hard_end {
            break "deadline";
        }
        let (rec, end) = cycle.on_release(&mut link, release);
        let _ = records.push(rec);
        if end {
            break "end_of_run";
        }
    };
    drop(report);
    Ok(RtOutcome {
        rt,
        all_applied,
        ended_by: ended_by.into(),
    })
}

/// The product plant's guard between the end of its listen window and the next tick:
/// `min(50 µs, period / 10)`.
pub fn listen_guard_ns(period_ns: u64) -> u64 {
    (period_ns / 10).min(50_000)
}

fn plant_rt(
    setup: &rtdrive_control::Setup,
    timing: LoopTiming,
    endpoint: &Endpoint,
    settings: &RtSettings,
    start: u64,
    mut records: Producer<CycleRecord>,
    counters: Arc<Counters>,
) -> Result<RtOutcome, PeerError> {
    // The plant blocks on its input until the command or the next tick.
    let mut link = Link::<StateSample, WheelTorqueCommand>::open(endpoint, true, true)?;
    let mut plant = LoopPlant::new(setup, Arc::clone(&counters));
    let (report, rt, all_applied) = apply_rt(settings);
    let p = timing.period_ns;
    let first = grid_at_or_after(start, p);
    let mut ticker = Ticker::new(p, first).map_err(setup_err)?;
    let mut answer: Option<WheelTorqueCommand> = None;
    let mut last_index = 0u64;
    let mut ended_by = "end_of_run";
    loop {
        let release = ticker.wait();
        let j = release.index;
        let mut rec = CycleRecord::from_release(&release);
        counters.bump(plt::TICKS);
        // Anything that arrived after the tick answers an earlier period: late.
        loop {
            match link.try_recv() {
                Ok(Some(_)) => counters.bump(plt::LATE),
                Ok(None) => break,
                Err(_) => {
                    counters.bump(plt::RECEIVE_ERR);
                    break;
                }
            }
        }
        let end = j >= plant.steps;
        if j > 0 {
            let start_adv = monotonic_now_ns();
            if !plant.advance(answer.as_ref(), j - last_index) {
                ended_by = "diverged";
            }
            rec.set_compute(start_adv, monotonic_now_ns());
        }
        answer = None;
        last_index = j;
        let sample = plant.sample(j, end || ended_by == "diverged");
        if link.send(&sample).is_err() {
            counters.bump(plt::PUBLISH_ERR);
        }
        if end || ended_by == "diverged" {
            let _ = records.push(rec);
            break;
        }
        // Wait for the command answering j until a guard before the next tick, as the
        // product's plant does (docs/runtime.md, plant loop step 4).
        let close = ticker.next_release_ns().saturating_sub(listen_guard_ns(p));
        while answer.is_none() {
            if monotonic_now_ns() >= close {
                break;
            }
            match link.wait_readable_until(close) {
                Ok(true) => {}
                Ok(false) => break,
                Err(_) => {
                    counters.bump(plt::RECEIVE_ERR);
                    break;
                }
            }
            loop {
                match link.try_recv() {
                    Ok(Some(c)) => {
                        let t_recv = monotonic_now_ns();
                        if c.answers_seq == j {
                            rec.set_end_to_end_ns(Some(t_recv.saturating_sub(sample.t_pub_ns)));
                            answer = Some(c);
                        } else {
                            counters.bump(plt::LATE);
                        }
                    }
                    Ok(None) => break,
                    Err(_) => {
                        counters.bump(plt::RECEIVE_ERR);
                        break;
                    }
                }
            }
        }
        rec.set_cycle_end(monotonic_now_ns());
        let _ = records.push(rec);
    }
    drop(report);
    Ok(RtOutcome {
        rt,
        all_applied,
        ended_by: ended_by.into(),
    })
}

// ---------------------------------------------------------------------------------------------
// Ping-pong
// ---------------------------------------------------------------------------------------------

/// How long a receiver waits for one reply before counting it lost.
pub const REPLY_TIMEOUT: Duration = Duration::from_millis(100);

fn receive<Tx, Rx>(link: &mut Link<Tx, Rx>, wait: WaitMode) -> Result<Option<Rx>, LinkError>
where
    Tx: rtdrive_ipc::Payload + crate::wire::Wire,
    Rx: rtdrive_ipc::Payload + crate::wire::Wire,
{
    match wait {
        WaitMode::Block => link.recv_blocking(REPLY_TIMEOUT),
        WaitMode::Spin => {
            let deadline = monotonic_now_ns() + REPLY_TIMEOUT.as_nanos() as u64;
            let mut n = 0u32;
            loop {
                if let Some(v) = link.try_recv()? {
                    return Ok(Some(v));
                }
                n = n.wrapping_add(1);
                if n.is_multiple_of(256) && monotonic_now_ns() >= deadline {
                    return Ok(None);
                }
                std::hint::spin_loop();
            }
        }
    }
}

fn pinger(a: &PeerArgs) -> Result<(), PeerError> {
    let dur = a.duration_ns()?;
    let endpoint = a.endpoint()?;
    let settings = a.rt_settings();
    let (start, wait, buckets, warmup) = (a.start_ns, a.wait, a.buckets, a.warmup);
    let h = spawn_rt("bench-pinger", move || {
        let mut oneway = MeasureHistogram::new(buckets).map_err(setup_err)?;
        let mut rtt = MeasureHistogram::new(buckets).map_err(setup_err)?;
        let mut link = Link::<StateSample, WheelTorqueCommand>::open(
            &endpoint,
            wait == WaitMode::Block,
            wait == WaitMode::Block,
        )?;
        link.set_blocking_timeout(REPLY_TIMEOUT)?;
        let (report, rt, all_applied) = apply_rt(&settings);
        sleep_until(start);
        let end = start + dur;
        let (mut seq, mut lost, mut stray, mut errors) = (0u64, 0u64, 0u64, 0u64);
        while monotonic_now_ns() < end {
            seq += 1;
            let t0 = monotonic_now_ns();
            let ping = StateSample {
                seq,
                t_pub_ns: t0,
                flags: StateSample::VALID_POSE | StateSample::VALID_VELOCITY,
                ..StateSample::default()
            };
            if link.send(&ping).is_err() {
                errors += 1;
                sleep_until(t0 + 1_000_000);
                continue;
            }
            let answered = loop {
                match receive(&mut link, wait) {
                    Ok(Some(c)) if c.answers_seq == seq => break true,
                    Ok(Some(_)) => stray += 1,
                    Ok(None) => break false,
                    Err(_) => {
                        errors += 1;
                        break false;
                    }
                }
            };
            let t1 = monotonic_now_ns();
            if !answered {
                lost += 1;
                continue;
            }
            if seq > warmup {
                let d = t1 - t0;
                rtt.record(d, seq);
                oneway.record(d / 2, seq);
            }
        }
        // Tell the ponger to stop (a few times: datagrams may be dropped when queues are full).
        for _ in 0..3 {
            let _ = link.send(&StateSample {
                seq: seq + 1,
                t_pub_ns: monotonic_now_ns(),
                flags: StateSample::END_OF_RUN,
                ..StateSample::default()
            });
        }
        drop(report);
        let mut c = BTreeMap::new();
        c.insert("round_trips".to_string(), rtt.summary().count);
        c.insert("sent".to_string(), seq);
        c.insert("warmup_discarded".to_string(), warmup.min(seq));
        c.insert("lost".to_string(), lost);
        c.insert("stray_replies".to_string(), stray);
        c.insert("errors".to_string(), errors);
        c.insert("misses".to_string(), lost + errors);
        Ok((
            oneway,
            rtt,
            c,
            RtOutcome {
                rt,
                all_applied,
                ended_by: "end_of_run".into(),
            },
        ))
    })?;
    let (oneway, rtt, counters, out) = join(h)?;
    write_measure(&a.out, "pinger", "oneway", &oneway)?;
    write_measure(&a.out, "pinger", "round_trip", &rtt)?;
    let mut report = a.base_report();
    report.histograms.insert("oneway".into(), oneway.summary());
    report.histograms.insert("round_trip".into(), rtt.summary());
    report.counters = counters;
    report.rt = out.rt;
    report.rt_all_applied = out.all_applied;
    report.ended_by = out.ended_by;
    write_report(&a.out, &report)?;
    Ok(())
}

fn ponger(a: &PeerArgs) -> Result<(), PeerError> {
    let dur = a.duration_ns()?;
    let endpoint = a.endpoint()?;
    let settings = a.rt_settings();
    let (start, wait) = (a.start_ns, a.wait);
    let h = spawn_rt("bench-ponger", move || {
        let mut link = Link::<WheelTorqueCommand, StateSample>::open(
            &endpoint,
            wait == WaitMode::Block,
            wait == WaitMode::Block,
        )?;
        link.set_blocking_timeout(REPLY_TIMEOUT)?;
        let (report, rt, all_applied) = apply_rt(&settings);
        let hard_end = start + dur + 5_000_000_000;
        let (mut answered, mut errors) = (0u64, 0u64);
        let ended_by = loop {
            match receive(&mut link, wait) {
                Ok(Some(s)) if s.has(StateSample::END_OF_RUN) => break "end_of_run",
                Ok(Some(s)) => {
                    let c = WheelTorqueCommand {
                        seq: s.seq,
                        answers_seq: s.seq,
                        t_release_ns: s.t_pub_ns,
                        t_publish_ns: monotonic_now_ns(),
                        ..WheelTorqueCommand::default()
                    };
                    if link.send(&c).is_ok() {
                        answered += 1;
                    } else {
                        errors += 1;
                    }
                }
                Ok(None) => {}
                Err(_) => errors += 1,
            }
            if monotonic_now_ns() > hard_end {
                break "deadline";
            }
        };
        drop(report);
        let mut c = BTreeMap::new();
        c.insert("answered".to_string(), answered);
        c.insert("errors".to_string(), errors);
        Ok((
            c,
            RtOutcome {
                rt,
                all_applied,
                ended_by: ended_by.into(),
            },
        ))
    })?;
    let (counters, out) = join(h)?;
    let mut report = a.base_report();
    report.counters = counters;
    report.rt = out.rt;
    report.rt_all_applied = out.all_applied;
    report.ended_by = out.ended_by;
    write_report(&a.out, &report)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn peer_args_parse_and_build_endpoints() {
        let a = PeerArgs::try_parse_from([
            "peer",
            "--role",
            "plant",
            "--transport",
            "udp",
            "--rate",
            "1000",
            "--duration",
            "1",
            "--start-ns",
            "5",
            "--out",
            "/tmp/x",
            "--own",
            "4000",
            "--peer",
            "4001",
            "--cpu",
            "0",
        ])
        .unwrap();
        assert_eq!(
            a.endpoint().unwrap(),
            Endpoint::Udp {
                own: 4000,
                peer: 4001
            }
        );
        let s = a.rt_settings();
        assert_eq!(s.cpu, Some(0));
        assert_eq!(s.fifo_priority, Some(RtSettings::DEFAULT_PRIORITY));
        assert!(s.lock_memory && s.hold_cpu_dma_latency);
        let spin = PeerArgs {
            fifo_priority: 0,
            ..a.clone()
        };
        assert_eq!(spin.rt_settings().fifo_priority, None);
        let bad = PeerArgs {
            own: Some("x".into()),
            ..a
        };
        assert!(matches!(bad.endpoint(), Err(PeerError::Usage(_))));
    }

    #[test]
    fn listen_guard_is_the_products() {
        assert_eq!(listen_guard_ns(1_000_000), 50_000);
        assert_eq!(listen_guard_ns(100_000), 10_000);
    }

    #[test]
    fn commands_map_back_to_the_plants_input_kind() {
        let c = WheelTorqueCommand {
            u: [1.0, 2.0],
            ..Default::default()
        };
        let like = PlantInput::ForceMoment {
            force: 0.0,
            moment: 0.0,
        };
        assert_eq!(
            input_of(&c, &like),
            PlantInput::ForceMoment {
                force: 1.0,
                moment: 2.0
            }
        );
        assert_eq!(command_kind(&like), CommandKind::ForceMoment);
    }
}
