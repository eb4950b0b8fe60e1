//! The daemon around the loop: configuration, the two threads, exit codes, output files.
//!
//! # Overview
//!
//! [`run`] is everything `main` does after parsing the command line:
//!
//! 1. Load the scenario and service files ([`DaemonArgs::load`]; a failure is a
//!    [`ConfigError`], exit 2), check that the backend fits the scenario and the clock, and
//!    register the shutdown flag (SIGTERM/SIGINT/SIGHUP) before anything can take long.
//! 2. Spawn the **loop thread**. Its first act is `rtdrive_rt::apply(&plant.rt)` (affinity,
//!    `mlockall`, stack pre-fault, timer slack, `/dev/cpu_dma_latency`, `SCHED_FIFO`, in that
//!    order); it sends the step-by-step [`RtReport`] back and waits. This thread logs every step
//!    as applied or failed with the reason; with `require_realtime = true` and a failed step it
//!    tells the loop thread to give up and exits 3. Otherwise the loop thread opens its own node
//!    and ports (after `mlockall`, so their shared memory is locked too), starts the backend and
//!    runs the loop on the chosen clock.
//! 3. Meanwhile this (non-RT) thread opens its own node for `PlantStatus`, and at `status_hz`
//!    drains the loop's rings, logs and publishes status ([`Monitor`]); the telemetry thread
//!    ([`crate::telemetry`]) republishes every state for other processes and tells the loop
//!    which controller it is paired with.
//! 4. When the loop thread is done (end of run, divergence, signal or fault), join it, drain
//!    once more and write `--out DIR` ([`crate::report`]). Exit 0, or 1 on a runtime failure.
//!
//! # Why this shape
//!
//! Only the loop thread runs at real-time priority, and it never formats or logs: every line on
//! stderr comes from here. Setup failures that happen on the loop thread (RT steps, opening
//! ports) travel back as values, so the decision to exit and the message are made in one place.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

use rtdrive_config::service::{BackendKind, Clock};
use rtdrive_config::ConfigError;
use rtdrive_control::Setup;
use rtdrive_dynamixel::DynamixelBackend;
use rtdrive_edge::args::DaemonArgs;
use rtdrive_edge::runtime::InstanceDir;
use rtdrive_ipc::{
    node_name, open_node, FaultCause, IpcConfig, IpcNode, NodeError, OpenError,
    PlantStatusPublisher, Role,
};
use rtdrive_rt::{monotonic_now_ns, Handoff, RtReport, RtSettings};

use crate::driver::{LoopError, LoopPorts, PairingSlot, PlantLoop};
use crate::monitor::{log, Monitor};
use crate::report::{
    self, CpuReport, FinalState, LoopAllocations, PlantReport, ReportCounters, Usage,
};
use rtdrive_loop::backend::{
    input_kind_name, BackendError, Period, PlantBackend, SimulatorBackend,
};
use rtdrive_loop::plant::{CoreConfig, Counters, EndReason, PlantCore, SharedStatus};
use rtdrive_loop::timing::RealtimeTiming;

pub use rtdrive_edge::exit::Exit;

/// Capacity of the RT → non-RT rings (16 s of 1 kHz records; events are rarer).
const RING_CAPACITY: usize = 16384;
/// Stack of the loop thread (the default pre-fault is 512 KiB).
const LOOP_STACK_BYTES: usize = 8 << 20;
/// Capacity of the state ring to the telemetry thread (4 s at 1 kHz).
const TELEMETRY_CAPACITY: usize = 4096;
/// Blocks of the loop thread's allocation pool (64 B each; the loop holds at most one at a time).
const RT_POOL_BLOCKS: usize = 4096;

/// A failure before the loop could run.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// Creating the loop thread's node failed.
    #[error(transparent)]
    Node(#[from] NodeError),
    /// Opening a port failed (e.g. another plant already publishes on this instance).
    #[error(transparent)]
    Open(#[from] OpenError),
    /// The backend did not start.
    #[error("backend failed to start: {0}")]
    Backend(#[from] BackendError),
    /// The loop thread's allocation pool could not be reserved.
    #[error("loop thread allocation pool: {0}")]
    Pool(#[from] rtdrive_rt::rt_alloc::ReserveError),
    /// The test hook's signal handler could not be installed.
    #[error("test hook: {0}")]
    TestHook(#[from] std::io::Error),
}

/// Everything the loop thread hands back.
struct LoopOutcome {
    end: Option<EndReason>,
    error: Option<String>,
    /// The fault a backend's error latched (the daemon then exits 4).
    fault: Option<FaultCause>,
    counters: Counters,
    command_seq_gaps: u64,
    final_state: FinalState,
    diverged_at: Option<f64>,
    first_tick_ns: Option<u64>,
    loop_cpu: Option<usize>,
    loop_thread: Option<Usage>,
    loop_wall_s: Option<f64>,
    allocations: LoopAllocations,
    stop: Option<rtdrive_loop::plant::StopRecord>,
    settled_state: Option<FinalState>,
}

enum Go {
    Run,
    Abort,
}

/// Runs the daemon; `Err` only for errors that are not the run's own outcome (these are
/// reported by `main` as exit 1, a [`ConfigError`] as exit 2).
pub fn run(args: &DaemonArgs) -> anyhow::Result<Exit> {
    let cfg = args.load()?;
    // One plant per instance: a second one would fail on iceoryx2's publisher limit, after
    // writing into the first one's --out. Claimed before anything is opened or written.
    let _claim =
        rtdrive_edge::claim::claim_instance("rtdrive-plant", &cfg.service.ipc, Role::Plant)?;
    match cfg.service.plant.backend {
        BackendKind::Simulator => {
            let setup = cfg.scenario.setup.clone();
            let probe = SimulatorBackend::from_setup(&setup);
            run_with(
                args,
                &cfg,
                &probe,
                move |_node, _ipc| Ok(SimulatorBackend::from_setup(&setup)),
                None,
                None,
            )
        }
        BackendKind::Dynamixel => {
            let (mut dxl, law, pose_input) = crate::bridge::dynamixel_config(&cfg)?;
            let odometry = crate::bridge::OdometryFile::open(&cfg);
            dxl.resume = odometry.as_ref().and_then(|o| o.saved());
            let anchor_out = odometry.as_ref().map(|o| o.cell());
            let probe = DynamixelBackend::new(dxl.clone(), law);
            // The port, before anything else is started: another plant's (or an exclusive
            // opener's) is refused here with whom it belongs to, having changed nothing on it.
            // A port that cannot be opened otherwise (an unplugged adapter) is the bridge's
            // start to find: a lost bus, latched.
            let port = match rtdrive_dynamixel::serial::SerialPort::open(&dxl.port, dxl.baud) {
                Ok(p) => {
                    log(format_args!(
                        "serial port {}: opened for this plant alone (flock, TIOCEXCL)",
                        dxl.port
                    ));
                    Some(p)
                }
                Err(e @ rtdrive_dynamixel::serial::OpenError::Busy { .. }) => {
                    return Err(anyhow::anyhow!("plant.dynamixel.port: {e}"));
                }
                Err(e) => {
                    log(format_args!("error: plant.dynamixel.port: {e}"));
                    None
                }
            };
            // The external pose, received off the loop thread (one source, a bounded rate).
            let pose = match pose_input {
                true => Some(crate::bridge::pose_input(&cfg, &dxl)?),
                false => None,
            };
            let pose_ends = pose
                .as_ref()
                .map(|p| (Arc::clone(&p.cell), Arc::clone(&p.counters)));
            let pose_counters = pose.as_ref().map(|p| Arc::clone(&p.counters));
            let make = move |_node: &IpcNode, _ipc: &IpcConfig| {
                let mut b = DynamixelBackend::new(dxl, law);
                if let Some(port) = port {
                    b.set_port(port);
                }
                if let Some((cell, counters)) = pose_ends {
                    b.set_pose_input(cell, counters);
                }
                if let Some(cell) = anchor_out {
                    b.set_anchor_output(cell);
                }
                Ok(b)
            };
            let exit = run_with(args, &cfg, &probe, make, odometry, pose_counters);
            if let Some(p) = pose {
                log(format_args!(
                    "pose: {}",
                    crate::bridge::pose_counts_line(&p.stop())
                ));
            }
            exit
        }
    }
}

/// What builds the backend on the loop thread (after `mlockall`, with the thread's node, so a
/// backend may own thread-bound iceoryx2 ports).
pub trait MakeBackend<B>: FnOnce(&IpcNode, &IpcConfig) -> Result<B, StartError> + Send {}
impl<B, F: FnOnce(&IpcNode, &IpcConfig) -> Result<B, StartError> + Send> MakeBackend<B> for F {}

fn run_with<B: PlantBackend, P: PlantBackend>(
    args: &DaemonArgs,
    cfg: &rtdrive_edge::args::DaemonConfig,
    probe: &P,
    make: impl MakeBackend<B> + 'static,
    mut odometry: Option<crate::bridge::OdometryFile>,
    pose: Option<Arc<rtdrive_dynamixel::pose::PoseCounters>>,
) -> anyhow::Result<Exit> {
    let setup = &cfg.scenario.setup;
    let service = &cfg.service;
    let plant = &service.plant;
    let clock = plant.clock;
    let realtime = clock == Clock::Realtime;

    let info = probe.info();
    let backend_name = probe.name();
    let zero = setup.controller.safe_input();
    if !info.inputs.accepts(&zero) {
        let (file, key) = match plant.dynamixel.as_ref().and_then(|d| d.mode) {
            Some(_) => (
                args.service
                    .as_ref()
                    .map_or("<service>".to_string(), |p| p.display().to_string()),
                "plant.dynamixel.mode",
            ),
            None => (cfg.scenario.source.clone(), "law"),
        };
        return Err(ConfigError::Key {
            file,
            key: key.into(),
            problem: format!(
                "the {} backend in this mode does not take the {} inputs of law `{}`",
                backend_name,
                input_kind_name(&zero),
                setup.law.as_str()
            ),
        }
        .into());
    }
    if !realtime && !info.supports_lockstep {
        return Err(ConfigError::Key {
            file: "--clock".into(),
            key: "plant.clock".into(),
            problem: format!("the {} backend runs on the wall clock only", backend_name),
        }
        .into());
    }
    let shutdown = rtdrive_edge::shutdown::shutdown_flag()
        .map_err(|e| anyhow::anyhow!("cannot install signal handlers: {e}"))?;

    log(format_args!(
        "scenario `{}` ({} / {}), {} Hz, {} periods, clock {}, backend {}, instance `{}`",
        setup.name,
        setup.law.as_str(),
        setup.variant.as_str(),
        setup.rate_hz,
        setup.steps,
        clock.as_str(),
        backend_name,
        service.ipc.instance
    ));
    for w in &setup.warnings {
        log(format_args!("warning: {w}"));
    }

    let mut core_cfg = CoreConfig::for_setup(setup, plant.watchdog_periods, realtime);
    core_cfg.stop = service
        .stop
        .config_for(setup, service.controller.rest_wheel_speed);
    core_cfg.incarnation = new_incarnation();
    // No command is applied until a controller pairs with this plant (`pairing.json`).
    core_cfg.origin = rtdrive_loop::controller::UNPAIRED;
    log(format_args!(
        "incarnation {:08x} (stamped on every state; commands must echo it)",
        core_cfg.incarnation
    ));
    // A fault an earlier plant of this instance latched stays latched: this start keeps the
    // drives off until an operator's reset finds its cause gone.
    let runtime = InstanceDir::of(&service.ipc);
    core_cfg.latched_fault = match runtime.latched_fault() {
        Ok(None) => None,
        Ok(Some(f)) => {
            log(format_args!(
                "FAULT latched by an earlier plant ({}, incarnation {}, {}): starting with the \
                 drives off and no command applied until `rtdrive reset`",
                f.cause,
                f.incarnation,
                if f.detail.is_empty() {
                    "no detail".to_string()
                } else {
                    f.detail.clone()
                }
            ));
            Some(f.fault_cause())
        }
        Err(e) => {
            log(format_args!(
                "FAULT: the latched fault cannot be read ({e}); taken as a drive fault: starting \
                 with the drives off until `rtdrive reset`"
            ));
            Some(FaultCause::DriveFault)
        }
    };
    let (rec_tx, rec_rx) = Handoff::new(RING_CAPACITY)?.split();
    let (ev_tx, ev_rx) = Handoff::new(RING_CAPACITY)?.split();
    let record_path = cfg.record_path("plant");
    let (tick_tx, tick_rx) = Handoff::new(RING_CAPACITY)?.split();
    let (telemetry_tx, telemetry_rx) = Handoff::new(TELEMETRY_CAPACITY)?.split();
    let slot = Arc::new(PairingSlot::default());
    let telemetry_done = Arc::new(AtomicBool::new(false));
    let telemetry = crate::telemetry::spawn(
        service.ipc.clone(),
        InstanceDir::of(&service.ipc),
        Arc::clone(&slot),
        telemetry_rx,
        Arc::clone(&telemetry_done),
        service.plant.odometry_hz,
    )?;
    let tick_log = record_path.is_some().then_some(tick_tx);
    let shared = Arc::new(SharedStatus::default());
    let mut monitor = Monitor::new(rec_rx, ev_rx, Arc::clone(&shared), realtime, info.simulated)?;
    monitor.set_runtime_dir(runtime);
    if let Some(p) = pose {
        monitor.set_pose_counters(p);
    }
    monitor.set_identity(
        cfg.scenario.digest(),
        (1e9 / cfg.scenario.setup.rate_hz).round() as u64,
        core_cfg.incarnation,
    );
    if let Some(path) = &record_path {
        log(format_args!("recording into {}", path.display()));
        monitor
            .set_recording(tick_rx, crate::mcap::McapSink::create(path, cfg)?)
            .map_err(|e| anyhow::anyhow!("cannot start the recording thread: {e}"))?;
    }

    let (ready_tx, ready_rx) = mpsc::sync_channel::<RtReport>(1);
    let (go_tx, go_rx) = mpsc::sync_channel::<Go>(1);
    let (done_tx, done_rx) = mpsc::sync_channel::<()>(1);
    let loop_thread = {
        let rt = plant.rt.clone();
        let ipc = service.ipc.clone();
        let shutdown = Arc::clone(&shutdown);
        let lockstep_timeout = Duration::from_millis(plant.lockstep_timeout_ms);
        let realtime_timing = service.plant_timing(cfg.scenario.setup.rate_hz);
        std::thread::Builder::new()
            .name("plant-loop".into())
            .stack_size(LOOP_STACK_BYTES)
            .spawn(move || {
                let outcome = loop_thread_main(LoopThread {
                    rt,
                    ipc,
                    core_cfg,
                    make,
                    records: rec_tx,
                    events: ev_tx,
                    ticks: tick_log,
                    slot,
                    telemetry: telemetry_tx,
                    shared,
                    shutdown: &shutdown,
                    lockstep_timeout,
                    realtime_timing,
                    ready: ready_tx,
                    go: go_rx,
                });
                let _ = done_tx.send(());
                outcome
            })?
    };

    // RT setup report: log every step, enforce require_realtime.
    let rt_report = ready_rx.recv().ok();
    match &rt_report {
        Some(r) => log_rt_report(r),
        None => log(format_args!(
            "loop thread ended before reporting its RT setup"
        )),
    }
    let rt_failed = rt_report.as_ref().is_none_or(|r| !r.all_applied());
    if plant.require_realtime && rt_failed {
        let _ = go_tx.send(Go::Abort);
        let _ = loop_thread.join();
        telemetry_done.store(true, std::sync::atomic::Ordering::Release);
        let _ = telemetry.join();
        log(format_args!(
            "error: [plant] require_realtime = true and a real-time step failed; exiting"
        ));
        if let Some(dir) = &cfg.out {
            let outcome = not_run(setup);
            write_report(
                dir,
                cfg,
                backend_name,
                rt_report.as_ref(),
                &outcome,
                &monitor,
                "realtime_not_met",
            );
        }
        return Ok(Exit::RealtimeNotMet);
    }
    if rt_failed {
        log(format_args!(
            "warning: running without the full real-time setup (require_realtime = false)"
        ));
    }

    // The non-RT thread's own node and status publisher.
    let status_node = match open_node(&service.ipc, &plant_node_name(&service.ipc)) {
        Ok(n) => Some(n),
        Err(e) => {
            log(format_args!("warning: no PlantStatus: {e}"));
            None
        }
    };
    if let Some(node) = &status_node {
        match PlantStatusPublisher::create(node, &service.ipc) {
            Ok(p) => monitor.set_status_publisher(p),
            Err(e) => log(format_args!("warning: no PlantStatus: {e}")),
        }
    }
    let _ = go_tx.send(Go::Run);

    let status_period = Duration::from_secs_f64(1.0 / plant.status_hz);
    let mut systemd = rtdrive_edge::systemd::SystemdNotifier::new();
    systemd.ready_when_running(&format!(
        "plant {} at {} Hz",
        cfg.scenario.setup.name, cfg.scenario.setup.rate_hz
    ));
    // Until the loop thread says it is done (or vanished).
    while let Err(mpsc::RecvTimeoutError::Timeout) = done_rx.recv_timeout(status_period) {
        monitor.poll();
        systemd.progress(monitor.progress());
        if let Some(o) = odometry.as_mut() {
            o.poll();
        }
    }
    systemd.stopping();
    let outcome = loop_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the loop thread panicked"))?;
    telemetry_done.store(true, std::sync::atomic::Ordering::Release);
    let telemetry = telemetry.join().unwrap_or_default();
    log(format_args!(
        "telemetry: {} states republished ({} dropped, {} publish errors), {} pairing(s), \
         {} controller(s) gone",
        telemetry.states_published,
        telemetry.states_dropped,
        telemetry.publish_errors,
        telemetry.pairings,
        telemetry.controllers_gone
    ));
    if let Some(o) = odometry.as_mut() {
        o.finish();
    }
    if let Some(e) = &outcome.error {
        monitor.set_fault_detail(e.clone());
    }
    monitor.poll();
    if let Some(cause) = outcome.fault {
        // Also when the backend never started (no event latched it): the next start knows.
        monitor.latch_fault_now(cause);
    }
    // An incomplete recording (a full disk during the run) is an incomplete output (exit 5);
    // the loop ran on.
    let recording_error = monitor.finish_recording().and_then(|r| r.error);
    if let Some(e) = &recording_error {
        log(format_args!("error: the recording is incomplete: {e}"));
    }

    let failed = outcome.error.is_some() || outcome.end == Some(EndReason::Failed);
    if let Some(e) = &outcome.error {
        log(format_args!("error: {e}"));
    }
    let c = &outcome.counters;
    let a = &outcome.allocations;
    log(format_args!(
        "loop thread allocations: {} from its pool, {} from the system allocator \
         (connection changes: a peer port appeared or vanished){}",
        a.pool,
        a.system,
        if a.pool_exhausted > 0 {
            " — POOL EXHAUSTED"
        } else {
            ""
        }
    ));
    log(format_args!(
        "{} ticks, {} periods: {} commands, {} missing, {} late, {} invalid, {} watchdog trip(s) ({} periods zeroed)",
        c.ticks,
        c.periods,
        c.commands,
        c.missing_commands,
        c.late_commands,
        c.invalid_commands,
        c.watchdog_trips,
        c.watchdog_periods_zeroed
    ));
    for (name, s) in monitor.summaries() {
        if s.count > 0 {
            log(format_args!("{name}: {s}"));
        }
    }
    let end = outcome.end.map_or("failed", EndReason::as_str);
    let report_written = match &cfg.out {
        Some(dir) => write_report(
            dir,
            cfg,
            backend_name,
            rt_report.as_ref(),
            &outcome,
            &monitor,
            end,
        ),
        None => true,
    };
    drop(status_node);
    Ok(if outcome.fault.is_some() {
        log(format_args!(
            "exiting with code 4 (a latched fault): started again, the plant keeps the drives off \
             until `rtdrive reset`"
        ));
        Exit::Fault
    } else if failed {
        Exit::RuntimeFailure
    } else if recording_error.is_some() || !report_written {
        Exit::OutputIncomplete
    } else {
        Exit::Success
    })
}

fn plant_node_name(ipc: &IpcConfig) -> String {
    match ipc.instance_name() {
        Ok(i) => node_name(Role::Plant, &i),
        Err(_) => "rtdrive-plant".into(),
    }
}

fn log_rt_report(r: &RtReport) {
    for step in &r.steps {
        log(format_args!("rt: {step}"));
    }
    match (&r.in_force, &r.in_force_error) {
        (Some(f), _) => log(format_args!("rt: in force on the loop thread: {f}")),
        (None, Some(e)) => log(format_args!("rt: cannot query what is in force: {e}")),
        (None, None) => {}
    }
}

fn not_run(setup: &Setup) -> LoopOutcome {
    let s = setup.initial_state;
    LoopOutcome {
        end: None,
        error: None,
        fault: None,
        counters: Counters::default(),
        command_seq_gaps: 0,
        final_state: FinalState {
            x: s.x,
            y: s.y,
            theta: s.theta,
            v: s.v,
            omega: s.omega,
            t: 0.0,
        },
        diverged_at: None,
        first_tick_ns: None,
        loop_cpu: None,
        loop_thread: None,
        loop_wall_s: None,
        allocations: LoopAllocations::default(),
        stop: None,
        settled_state: None,
    }
}

/// Writes `--out DIR`; logs and returns false on failure.
fn write_report(
    dir: &Path,
    cfg: &rtdrive_edge::args::DaemonConfig,
    backend: &'static str,
    rt: Option<&RtReport>,
    outcome: &LoopOutcome,
    monitor: &Monitor,
    end: &'static str,
) -> bool {
    let setup = &cfg.scenario.setup;
    let loop_utilization = match (outcome.loop_thread, outcome.loop_wall_s) {
        (Some(u), Some(w)) if w > 0.0 => Some((u.user_s + u.system_s) / w),
        _ => None,
    };
    let report = PlantReport {
        role: "plant",
        pid: std::process::id(),
        instance: cfg.service.ipc.instance.clone(),
        clock: cfg.service.plant.clock.as_str(),
        rate_hz: setup.rate_hz,
        period_ns: Period::from_rate(setup.rate_hz).ns,
        scenario: setup.name.clone(),
        backend,
        require_realtime: cfg.service.plant.require_realtime,
        rt,
        cpu: CpuReport {
            loop_cpu: outcome.loop_cpu,
            loop_thread: outcome.loop_thread,
            loop_wall_s: outcome.loop_wall_s,
            loop_utilization,
            process: Usage::process(),
        },
        histograms: monitor.summaries().into_iter().collect(),
        counters: ReportCounters {
            loop_counters: outcome.counters,
            command_seq_gaps: outcome.command_seq_gaps,
            dropped_records: monitor.dropped_records(),
            dropped_events: monitor.dropped_events(),
        },
        final_state: outcome.final_state,
        diverged_at: outcome.diverged_at,
        end,
        first_tick_ns: outcome.first_tick_ns,
        rt_loop_allocations: outcome.allocations,
        error: outcome.error.clone(),
        fault: outcome.fault.map(FaultCause::as_str),
        warnings: &setup.warnings,
        recording: monitor.recording_report(),
        stop: outcome.stop,
        settled: outcome.settled_state,
        pose: monitor.pose_counts(),
    };
    match report::write_outputs(dir, &report, monitor) {
        Ok(files) => {
            log(format_args!(
                "wrote {} files to {}",
                files.len(),
                dir.display()
            ));
            true
        }
        Err(e) => {
            log(format_args!("error: {e}"));
            false
        }
    }
}

struct LoopThread<'a, M> {
    rt: RtSettings,
    ipc: IpcConfig,
    core_cfg: CoreConfig,
    make: M,
    records: rtdrive_rt::Producer<rtdrive_rt::CycleRecord>,
    events: rtdrive_rt::Producer<rtdrive_loop::plant::PlantEvent>,
    ticks: Option<rtdrive_rt::Producer<rtdrive_loop::plant::TickLog>>,
    slot: Arc<PairingSlot>,
    telemetry: rtdrive_rt::Producer<rtdrive_ipc::StateSample>,
    shared: Arc<SharedStatus>,
    shutdown: &'a AtomicBool,
    lockstep_timeout: Duration,
    realtime_timing: RealtimeTiming,
    ready: mpsc::SyncSender<RtReport>,
    go: mpsc::Receiver<Go>,
}

/// The loop thread: RT setup, wait for the go, ports, backend, loop.
fn loop_thread_main<B: PlantBackend, M: MakeBackend<B>>(t: LoopThread<'_, M>) -> LoopOutcome {
    let mut report = rtdrive_rt::apply(&t.rt);
    // Keep the /dev/cpu_dma_latency request for as long as the loop runs.
    let _dma_guard = report.take_cpu_dma_latency_guard();
    let _ = t.ready.send(report);
    let mut outcome = LoopOutcome {
        end: None,
        error: None,
        fault: None,
        counters: Counters::default(),
        command_seq_gaps: 0,
        final_state: FinalState::default(),
        diverged_at: None,
        first_tick_ns: None,
        loop_cpu: None,
        loop_thread: None,
        loop_wall_s: None,
        allocations: LoopAllocations::default(),
        stop: None,
        settled_state: None,
    };
    if !matches!(t.go.recv(), Ok(Go::Run)) {
        return outcome;
    }
    let started = (|| -> Result<_, StartError> {
        let node = open_node(&t.ipc, &plant_node_name(&t.ipc))?;
        let mut ports = LoopPorts::new(node, &t.ipc, t.slot, t.telemetry);
        ports.stall = rtdrive_edge::test_hook::StallHook::from_env()?;
        ports.syscalls = rtdrive_edge::test_hook::SyscallWatch::from_env()?;
        let backend = (t.make)(ports.node(), &t.ipc)?;
        let mut core_cfg = t.core_cfg;
        // A controller that already runs: its services are joined before the first tick.
        core_cfg.origin = ports.pair_now()?;
        let mut core = PlantCore::new(core_cfg, backend, t.records, t.events, t.shared);
        if let Some(ticks) = t.ticks {
            core.set_tick_log(ticks);
        }
        core.start()?;
        // From here on the thread's small allocations (only iceoryx2's, inside publish) come
        // from its own pool: no lock, no system call.
        rtdrive_rt::rt_alloc::reserve_for_current_thread(RT_POOL_BLOCKS)?;
        Ok(PlantLoop::new(core, ports))
    })();
    let mut plant = match started {
        Ok(v) => v,
        Err(e) => {
            outcome.end = Some(EndReason::Failed);
            // A robot that cannot be brought up (its bus gone, a drive's fault) is a fault
            // latched for the next start; an IPC or pool failure is not the robot's.
            if let StartError::Backend(b) = &e {
                outcome.fault = Some(b.fault_cause());
            }
            outcome.error = Some(e.to_string());
            return outcome;
        }
    };
    let t0 = monotonic_now_ns();
    let alloc_before = rtdrive_rt::rt_alloc::thread_stats();
    let result: Result<EndReason, LoopError> = if t.core_cfg.realtime {
        plant.run_realtime(t.shutdown, t.realtime_timing)
    } else {
        plant.run_lockstep(t.shutdown, t.lockstep_timeout)
    };
    let t1 = monotonic_now_ns();
    if let Some(watch) = &plant.transport().syscalls {
        watch.end();
    }
    let alloc_after = rtdrive_rt::rt_alloc::thread_stats();
    outcome.allocations = LoopAllocations {
        pool: alloc_after.pool_allocations - alloc_before.pool_allocations,
        system: alloc_after.system_allocations - alloc_before.system_allocations,
        pool_exhausted: alloc_after.exhausted - alloc_before.exhausted,
    };
    if let Err(e) = &result {
        outcome.error = Some(format!("loop: {e}"));
        // The backend's error is the robot's fault: it latches, in the last state and for the
        // next start of the plant.
        outcome.fault = match e {
            LoopError::Backend(b) => Some(b.fault_cause()),
            _ => None,
        };
        plant.fail(outcome.fault);
    }
    let core = plant.core();
    let (sample, s) = core.last_sample();
    let st = sample.state;
    outcome.end = core.end();
    outcome.counters = core.counters();
    outcome.command_seq_gaps = plant.command_seq_gaps();
    outcome.final_state = FinalState {
        x: st.x,
        y: st.y,
        theta: st.theta,
        v: st.v,
        omega: st.omega,
        t: s,
    };
    outcome.diverged_at = core.diverged_at();
    outcome.first_tick_ns = core.first_tick_ns();
    outcome.stop = core.stop_record();
    if outcome.counters.settle_periods > 0 {
        let st = core.current_sample().state;
        outcome.settled_state = Some(FinalState {
            x: st.x,
            y: st.y,
            theta: st.theta,
            v: st.v,
            omega: st.omega,
            t: s + outcome.counters.settle_periods as f64 * core.config().period.s,
        });
    }
    outcome.loop_cpu = report::current_cpu();
    outcome.loop_thread = Usage::thread();
    let from = core.first_tick_ns().unwrap_or(t0).min(t1);
    outcome.loop_wall_s = Some((t1 - from) as f64 * 1e-9);
    drop(plant);
    outcome
}

/// A random, non-zero incarnation for this start of the plant (`getrandom`; the clock and the
/// pid if the kernel has no entropy to give).
fn new_incarnation() -> u32 {
    let mut buf = [0u8; 4];
    // SAFETY: writes at most 4 bytes into `buf`.
    let n = unsafe { libc::getrandom(buf.as_mut_ptr().cast(), buf.len(), libc::GRND_NONBLOCK) };
    let mut id = if n == 4 {
        u32::from_ne_bytes(buf)
    } else {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        (t ^ (t >> 32) ^ u64::from(std::process::id()).rotate_left(16)) as u32
    };
    if id == 0 {
        id = 1;
    }
    id
}
