//! The measuring processes of the harness (`rtdrive-bench-peer`): timer baseline, the control
//! loop over a comparison transport, and the two ends of a ping-pong.
//!
//! # Overview
//!
//! | `--role` | core (default) | what it does | files |
//! | --- | --- | --- | --- |
//! | `timer` | 1 | cyclictest's loop: absolute `clock_nanosleep` at the controller's release times, records wake-up lateness only | `timer.json`, `timer-wake_lateness.*` |
//! | `plant` | 0 | the plant side of the loop: ticks on the grid, advances the real `Unicycle`, publishes the state, waits for the answer until the next tick | `plant.json`, `plant-{wake_lateness,e2e}.*` |
//! | `controller` | 1 | the controller side: `--release on_state` (default) polls for the state in a bounded window around each expected tick and blocks in `ppoll` on its socket otherwise (`run_on_state`; `--release on_state_block` only blocks, and so does the plant role for its commands); `--release offset` wakes on its own timer a release offset after the tick and reads the newest state without blocking (`run_realtime`); then runs the real `Controller` and the torque limits, publishes the command | `controller.json`, `controller-{wake_lateness,compute,state_age,cycle_end}.*` |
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
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use rtdrive_config::service::ServiceConfig;
use rtdrive_ipc::{StateSample, WheelTorqueCommand};
use rtdrive_loop::backend::{Period, SimulatorBackend};
use rtdrive_loop::controller::{ControlCycle, Ended, LoopCounters, Outlets};
use rtdrive_loop::plant::{CoreConfig, PlantCore, SharedStatus};
use rtdrive_loop::plant_loop::PlantLoop;
use rtdrive_rt::cycle::{CycleHistograms, Measure, MeasureHistogram};
use rtdrive_rt::{CycleRecord, Handoff, Producer, RtSettings, Ticker};
use thiserror::Error;

use crate::clock::{grid_at_or_after, monotonic_now_ns, period_ns, sleep_until};
use crate::files::{write_measure, write_report, FilesError, PeerReport};
use crate::socket_loop::{ControllerLink, PlantLink};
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

/// What releases the loop's controller (`--release`): the product's two modes
/// (`[controller] release`, `docs/runtime.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ReleaseArg {
    /// Blocks in `ppoll` on the socket until the state arrives:
    /// [`run_on_state`](rtdrive_loop::controller::run_on_state).
    #[default]
    #[value(name = "on_state")]
    OnState,
    /// Its own absolute timer, a release offset after the tick:
    /// [`run_realtime`](rtdrive_loop::controller::run_realtime).
    #[value(name = "offset")]
    Offset,
    /// `on_state` without the poll windows (`[controller] state_poll_us = 0`, `[plant]
    /// command_poll_us = 0`): both sides block on every wait, so each state and each command
    /// costs a wake-up of a sleeping thread; the experiment that isolates what the windows save.
    #[value(name = "on_state_block")]
    OnStateBlock,
}

impl ReleaseArg {
    /// `on_state` / `offset` (the service file's spelling).
    pub fn name(self) -> &'static str {
        match self {
            ReleaseArg::OnState => "on_state",
            ReleaseArg::Offset => "offset",
            ReleaseArg::OnStateBlock => "on_state_block",
        }
    }

    /// The service file's settings of this mode, `key=value` (`--service-set`).
    pub fn service_sets(self) -> Vec<String> {
        match self {
            ReleaseArg::OnState => vec!["controller.release=on_state".into()],
            ReleaseArg::Offset => vec!["controller.release=offset".into()],
            ReleaseArg::OnStateBlock => vec![
                "controller.release=on_state".into(),
                "controller.state_poll_us=0".into(),
                "plant.command_poll_us=0".into(),
            ],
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
    /// What releases the controller role's cycle (the product's `[controller] release`).
    #[arg(long, value_enum, default_value = "on_state")]
    pub release: ReleaseArg,
    /// Do not hold `/dev/cpu_dma_latency` at 0 (an experiment: what the idle-state exit costs
    /// a wake-up).
    #[arg(long)]
    pub no_cpu_dma_latency: bool,
    /// Pinger: send each ping on an absolute grid of this many µs (sleeping in between, as a
    /// loop does) instead of back to back; 0 = back to back.
    #[arg(long, default_value_t = 0)]
    pub interval_us: u64,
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
    /// A histogram, ring, clock or backend could not be set up.
    #[error("setup: {0}")]
    Setup(#[from] SetupError),
    /// The measuring thread failed.
    #[error("measuring thread: {0}")]
    Thread(String),
}

fn usage(what: &str) -> PeerError {
    PeerError::Usage(what.to_string())
}

/// What can fail while a measuring role sets up (before its loop runs).
#[derive(Debug, Error)]
pub enum SetupError {
    /// A histogram's bucket count is out of range.
    #[error(transparent)]
    Histogram(#[from] rtdrive_rt::cycle::HistogramError),
    /// A hand-off ring's capacity is out of range.
    #[error(transparent)]
    Ring(#[from] rtdrive_rt::handoff::HandoffError),
    /// The release clock could not start.
    #[error(transparent)]
    Ticker(#[from] rtdrive_rt::ticker::TickerError),
    /// The simulator backend did not start.
    #[error(transparent)]
    Backend(#[from] rtdrive_loop::backend::BackendError),
}

fn setup_err(e: impl Into<SetupError>) -> PeerError {
    PeerError::Setup(e.into())
}

impl PeerArgs {
    /// The product's RT settings with this peer's core and policy.
    pub fn rt_settings(&self) -> RtSettings {
        let base = ServiceConfig::default().controller.rt;
        RtSettings {
            cpu: self.cpu,
            fifo_priority: (self.fifo_priority > 0).then_some(self.fifo_priority),
            hold_cpu_dma_latency: base.hold_cpu_dma_latency && !self.no_cpu_dma_latency,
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
                Role::Controller => self.release.name().to_string(),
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

/// What a loop side's RT thread hands back besides the common outcome: its counters.
struct LoopOutcome {
    rt: RtOutcome,
    counters: BTreeMap<String, u64>,
}

fn counters_of(value: impl serde::Serialize) -> BTreeMap<String, u64> {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::Object(m)) => m
            .into_iter()
            .filter_map(|(k, v)| v.as_u64().map(|n| (k, n)))
            .collect(),
        _ => BTreeMap::new(),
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
    // The built-in service defaults with the mode's settings, as the product's daemons get
    // them from `--service-set`.
    let service = rtdrive_config::load_service(None, &a.release.service_sets())?;
    let endpoint = a.endpoint()?;
    let settings = a.rt_settings();
    let start = a.start_ns;
    let release = a.release;
    let (tx, mut rx) = Handoff::<CycleRecord>::new(1 << 16)
        .map_err(setup_err)?
        .split();
    let mut hist = CycleHistograms::with_bucket_count(a.buckets).map_err(setup_err)?;
    let done = Arc::new(AtomicBool::new(false));
    // Raised by this (non-RT) thread if the plant's END_OF_RUN never reaches the controller.
    let give_up = Arc::new(AtomicBool::new(false));
    let h = {
        let (done, give_up) = (Arc::clone(&done), Arc::clone(&give_up));
        spawn_rt("bench-loop-rt", move || {
            let r = match side {
                LoopSide::Plant => plant_rt(&setup, &service, &endpoint, &settings, start, tx),
                LoopSide::Controller => controller_rt(
                    &setup, &service, &endpoint, &settings, start, release, tx, &give_up,
                ),
            };
            done.store(true, Ordering::Release);
            r
        })?
    };
    // The recorder: drains the ring like the product's non-RT thread does.
    let hard_end = grid_at_or_after(start, period_ns(rate)) + dur + 2_000_000_000;
    while !done.load(Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(10));
        rx.drain_into(&mut hist);
        if monotonic_now_ns() > hard_end {
            give_up.store(true, Ordering::Relaxed);
        }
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
    report.counters = out.counters;
    report.records = Some(*hist.counters());
    report.rt = out.rt.rt;
    report.rt_all_applied = out.rt.all_applied;
    report.ended_by = out.rt.ended_by;
    write_report(&a.out, &report)?;
    Ok(())
}

/// The controller side: the product's [`ControlCycle`], released by the product's
/// [`run_on_state`](rtdrive_loop::controller::run_on_state) (blocking in `ppoll` on the socket
/// until the state arrives) or [`run_realtime`](rtdrive_loop::controller::run_realtime) (its own
/// timer, a release offset after the tick), over a socket.
#[allow(clippy::too_many_arguments)]
fn controller_rt(
    setup: &rtdrive_control::Setup,
    service: &ServiceConfig,
    endpoint: &Endpoint,
    settings: &RtSettings,
    start: u64,
    release: ReleaseArg,
    records: Producer<CycleRecord>,
    give_up: &AtomicBool,
) -> Result<LoopOutcome, PeerError> {
    // The offset-released controller never blocks on its input; the state-released one waits
    // on it (an iceoryx2 link then needs its listener).
    let mut link = ControllerLink::open(endpoint, release != ReleaseArg::Offset, true)?;
    let timing = service.timing(setup.rate_hz);
    let counters = Arc::new(LoopCounters::default());
    // Rows and events are the recorder's business; the bench drops them (the rings never block).
    let (rows, _rows_rx) = Handoff::new(1024).map_err(setup_err)?.split();
    let (events, _events_rx) = Handoff::new(1024).map_err(setup_err)?.split();
    let (log, _log_rx) = Handoff::new(1024).map_err(setup_err)?.split();
    let mut cycle = ControlCycle::for_setup(
        setup,
        timing,
        Arc::clone(&counters),
        Outlets {
            records,
            rows,
            events,
            log,
        },
    );
    let (report, rt, all_applied) = apply_rt(settings);
    // Half a period before the plant's tick 0, so that the first release answers it.
    let p = timing.period_ns;
    sleep_until(grid_at_or_after(start, p).saturating_sub(p / 2));
    let ended = match release {
        ReleaseArg::Offset => {
            rtdrive_loop::controller::run_realtime(&mut cycle, &mut link, &timing, give_up)
                .map_err(setup_err)?
        }
        ReleaseArg::OnState | ReleaseArg::OnStateBlock => {
            rtdrive_loop::controller::run_on_state(&mut cycle, &mut link, give_up)
        }
    };
    drop(report);
    Ok(LoopOutcome {
        rt: RtOutcome {
            rt,
            all_applied,
            ended_by: match ended {
                Ended::EndOfRun => "end_of_run",
                Ended::Signal => "deadline",
            }
            .into(),
        },
        counters: counters_of(counters.snapshot()),
    })
}

/// The plant side: the product's [`PlantCore`] and simulator backend, on the product's realtime
/// clock and listen window ([`PlantLoop::run_realtime`]), over a socket.
fn plant_rt(
    setup: &rtdrive_control::Setup,
    service: &ServiceConfig,
    endpoint: &Endpoint,
    settings: &RtSettings,
    start: u64,
    records: Producer<CycleRecord>,
) -> Result<LoopOutcome, PeerError> {
    let link = PlantLink::open(endpoint, true, true)?;
    let period = Period::from_rate(setup.rate_hz);
    let backend = SimulatorBackend::from_setup(setup);
    let (events, _events_rx) = Handoff::new(1024).map_err(setup_err)?.split();
    let cfg = CoreConfig::for_setup(setup, service.plant.watchdog_periods, true);
    let mut core = PlantCore::new(
        cfg,
        backend,
        records,
        events,
        Arc::new(SharedStatus::default()),
    );
    core.start().map_err(setup_err)?;
    let mut plant = PlantLoop::new(core, link);
    let (report, rt, all_applied) = apply_rt(settings);
    // Tick 0 two periods after the common start, as the product's plant starts its grid.
    sleep_until(start.saturating_sub(2 * period.ns));
    let never = AtomicBool::new(false);
    let ended = plant.run_realtime(&never, service.plant_timing(setup.rate_hz));
    drop(report);
    let ended_by = match ended {
        Ok(end) => end.as_str().to_string(),
        Err(e) => format!("error: {e}"),
    };
    Ok(LoopOutcome {
        rt: RtOutcome {
            rt,
            all_applied,
            ended_by,
        },
        counters: {
            let mut c = counters_of(plant.core().counters());
            // States a full controller queue dropped (UDS; the run goes on, as over iceoryx2).
            c.insert(
                "states_dropped_full_queue".into(),
                plant.transport().dropped_full(),
            );
            c
        },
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
    let interval_ns = a.interval_us * 1_000;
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
            if interval_ns > 0 {
                // The ponger has slept since the last reply, as the loop's peer has.
                sleep_until(start + seq * interval_ns);
            }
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
                        incarnation: s.incarnation,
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
}
