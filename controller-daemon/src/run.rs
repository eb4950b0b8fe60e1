//! Starts the real-time thread and the recorder, and ends both cleanly.
//!
//! The RT thread creates its own iceoryx2 node and ports (ports are single-threaded) on this
//! start's pairing services, applies the real-time settings to itself, reports them, and runs the
//! loop until the plant's END_OF_RUN or a signal. The setpoint thread ([`crate::setpoints`])
//! receives what other processes send and republishes the commands. The main thread is the
//! recorder: it writes the pairing for the plant once the RT thread holds its services, drains
//! the rings, publishes status, and writes the files when the loop is over — also after SIGTERM,
//! so nothing is lost.

use crate::mcap::McapSink;
use crate::recorder::{Identity, Recorder};
use crate::report::{ControllerReport, LoopTimingJson, Outcome};
use crate::transport::IpcControllerTransport;
use rtdrive_config::service::{Clock, ReleaseMode};
use rtdrive_edge::args::DaemonConfig;
use rtdrive_edge::claim::claim_instance;
use rtdrive_edge::runtime::{InstanceDir, PairingRecord};
use rtdrive_edge::shutdown::shutdown_flag;
use rtdrive_edge::systemd::SystemdNotifier;
use rtdrive_ipc::{
    node_name, open_node, ClaimError, ControllerStatusPublisher, FaultCause, Pairing, PlantStatus,
    Role, StatusSubscriber, WheelTorqueCommand,
};
use rtdrive_loop::controller::{
    self, ControlCycle, Ended, FaultInput, LoopCounters, Outlets, Start,
};
use rtdrive_loop::inlet::{setpoint_channel, SetpointInlet};
use rtdrive_rt::{Handoff, Producer};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

/// Why the daemon could not run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Another controller holds the instance, or iceoryx2's files are another user's.
    #[error(transparent)]
    Claim(#[from] ClaimError),
    #[error("real-time requirement not met (require_realtime = true): {0}")]
    Realtime(String),
    #[error("ipc: {0}")]
    Ipc(#[from] IpcSetupError),
    /// The loop ran to its end, but an output (report, recording, `run.csv`, calibration) is
    /// incomplete.
    #[error("an output is incomplete: {0:#}")]
    OutputIncomplete(anyhow::Error),
    #[error(transparent)]
    Other(#[from] anyhow::Error),
}

/// An iceoryx2 step of the daemon's set-up that failed.
#[derive(Debug, thiserror::Error)]
pub enum IpcSetupError {
    #[error("{0}")]
    Config(#[from] rtdrive_ipc::ConfigError),
    #[error("cannot open the node: {0}")]
    Node(#[from] rtdrive_ipc::NodeError),
    #[error("cannot open a port: {0}")]
    Port(#[from] rtdrive_ipc::OpenError),
}

impl IpcSetupError {
    fn into_run<E: Into<IpcSetupError>>(e: E) -> RunError {
        RunError::Ipc(e.into())
    }
}

/// What the RT thread tells the main thread once it is set up.
struct Ready {
    rt: serde_json::Value,
    rt_lines: Vec<String>,
    all_applied: bool,
}

/// Capacity of the command ring to the setpoint thread (4 s at 1 kHz).
const TELEMETRY_CAPACITY: usize = 4096;

/// Blocks in the RT thread's allocation pool (64 B each): far more than the loop holds at once.
const RT_POOL_BLOCKS: usize = 4096;

/// `ControllerStatus::law` of a law family.
pub fn law_id(law: rtdrive_control::scenario::LawKind) -> u32 {
    use rtdrive_control::scenario::LawKind;
    match law {
        LawKind::Kinematic => 1,
        LawKind::Dynamic => 2,
        LawKind::DynamicActuator => 3,
        LawKind::Tracking => 4,
    }
}

/// Raises its flag when dropped, by a return or by a panic's unwinding.
struct RaiseOnDrop(Arc<AtomicBool>);

impl Drop for RaiseOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
    }
}

/// Runs the controller until the end of the run or a signal.
pub fn run(config: DaemonConfig) -> Result<(), RunError> {
    let setup = config.scenario.setup.clone();
    let service = config.service.clone();
    let ipc = service.ipc.clone();
    let timing = service.timing(setup.rate_hz);
    let clock = service.plant.clock;
    // Exactly one controller per instance, decided before anything is opened or written.
    let _claim = claim_instance("rtdrive-controller", &ipc, Role::Controller)?;
    // How to start: from the operator's last word, held after a restart nobody asked for.
    let runtime = InstanceDir::of(&ipc);
    let decision = crate::start::decide(
        service.controller.start,
        service.controller.resume_after_restart,
        runtime.operator_word().map_err(|e| e.to_string()),
        runtime.previous_controller().map_err(|e| e.to_string()),
        config.scenario.digest(),
        rtdrive_rt::monotonic_now_ns(),
    );
    for line in &decision.lines {
        crate::log!("{line}");
    }
    if let Err(e) = runtime.controller_started() {
        crate::log!(
            "warning: cannot mark this controller as running in {}: {e}; a crash of it would \
             not be told from a clean stop",
            runtime.path().display()
        );
    }
    let start = decision.start;
    let fault_input = Arc::new(FaultInput::default());
    // Every start says so again: `[limits] unlimited = true`, a limit the law leaves open.
    for w in &setup.warnings {
        crate::log!("warning: {w}");
    }
    let shutdown = shutdown_flag().map_err(anyhow::Error::from)?;
    let counters = Arc::new(LoopCounters::default());
    let cap = service.controller.handoff_capacity;
    // Every ring as large as the records' (events too: a burst of setpoints or stale/invalid
    // changes must not be dropped for want of room).
    let (outlets, inlets) = Outlets::with_capacity(cap).map_err(anyhow::Error::from)?;
    let csv = config.out.as_ref().map(|d| d.join("run.csv"));
    if let Some(dir) = &config.out {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", dir.display()))?;
    }
    let mut recorder = Recorder::new(
        inlets,
        Arc::clone(&counters),
        &setup,
        Identity {
            scenario_digest: config.scenario.digest(),
            period_ns: timing.period_ns,
            law: law_id(setup.law),
            clock: u32::from(clock == Clock::Lockstep),
        },
        csv.as_deref().map(|p| (p, service.record.csv_max_bytes)),
        match config.record_path("controller") {
            Some(path) => {
                crate::log!("recording into {}", path.display());
                Some(McapSink::create(&path, &config, &start)?)
            }
            None => None,
        },
    )?;
    recorder.set_operator_word(runtime.clone(), decision.word, start.state, start.reason);

    // This start's pairing: the RT services it opens, the origin of its commands.
    let pairing = Pairing::draw();
    let (feed, inlet) =
        setpoint_channel(service.controller.setpoint_rate_hz).map_err(anyhow::Error::from)?;
    let (telemetry_tx, telemetry_rx) = Handoff::<WheelTorqueCommand>::new(TELEMETRY_CAPACITY)
        .map_err(anyhow::Error::from)?
        .split();
    let setpoints_done = Arc::new(AtomicBool::new(false));
    let setpoint_thread = crate::setpoints::spawn(
        ipc.clone(),
        feed,
        service.controller.setpoint_rate_hz,
        telemetry_rx,
        Arc::clone(&setpoints_done),
    )
    .map_err(anyhow::Error::from)?;

    let (ready_tx, ready_rx) = mpsc::channel::<Ready>();
    let rt_done = Arc::new(AtomicBool::new(false));
    let thread = {
        let (setup, service, shutdown, counters, rt_done, faults) = (
            setup.clone(),
            service.clone(),
            Arc::clone(&shutdown),
            Arc::clone(&counters),
            Arc::clone(&rt_done),
            Arc::clone(&fault_input),
        );
        std::thread::Builder::new()
            .name("rtdrive-ctl-rt".into())
            .stack_size(8 << 20)
            .spawn(move || {
                // Raised however the thread ends, a panic included: the main thread then stops
                // waiting, joins it and reports the panic instead of spinning forever.
                let _done = RaiseOnDrop(rt_done);
                rt_main(RtThread {
                    setup: &setup,
                    service: &service,
                    clock,
                    start,
                    faults,
                    shutdown,
                    counters,
                    outlets,
                    pairing,
                    setpoints: inlet,
                    telemetry: telemetry_tx,
                    ready: ready_tx,
                })
            })
            .map_err(anyhow::Error::from)?
    };

    // The status publisher lives on this (non-RT) thread, on its own node.
    let status_node = open_node(
        &ipc,
        &format!(
            "{}-status",
            node_name(
                Role::Controller,
                &ipc.instance_name().map_err(IpcSetupError::into_run)?
            )
        ),
    )
    .map_err(IpcSetupError::into_run)?;
    let status_tx =
        ControllerStatusPublisher::create(&status_node, &ipc).map_err(IpcSetupError::into_run)?;

    let ready = match ready_rx.recv() {
        Ok(r) => r,
        // The thread dropped the sender: its set-up failed, and its result says why.
        Err(_) => {
            setpoints_done.store(true, Ordering::Release);
            let _ = setpoint_thread.join();
            return Err(match thread.join() {
                Ok(Err(e)) => e,
                _ => RunError::Other(anyhow::anyhow!("the real-time thread ended during setup")),
            });
        }
    };
    // The RT thread holds the pair's services (their one publisher and subscriber slots): now
    // the plant may learn their name.
    match runtime.write_pairing(&PairingRecord::of_this_process(pairing)) {
        Ok(()) => crate::log!(
            "pairing {pairing}: the plant applies this controller's commands only, on \
             rtdrive/{}/rt/{pairing}/",
            ipc.instance
        ),
        Err(e) => {
            crate::log!(
                "error: cannot write the pairing into {}: {e}; no plant can pair with this \
                 controller: stopping",
                runtime.path().display()
            );
            shutdown.store(true, Ordering::Release);
        }
    }
    for line in &ready.rt_lines {
        crate::log!("rt: {line}");
    }
    if !ready.all_applied {
        crate::log!("warning: some real-time settings were not applied (see above); running on");
    }
    crate::log!(
        "instance `{}`, scenario {} ({} {}), {} Hz, clock {}, release {}",
        ipc.instance,
        setup.name,
        setup.law.as_str(),
        setup.variant.as_str(),
        setup.rate_hz,
        clock.as_str(),
        match service.controller.release {
            ReleaseMode::OnState => "on state".to_string(),
            ReleaseMode::Offset => format!("offset {} us", timing.release_offset_ns / 1000),
        }
    );
    recorder.publish_status(&status_tx);
    let mut systemd = SystemdNotifier::new();
    systemd.ready_when_running(&format!(
        "controlling {} at {} Hz",
        setup.name, setup.rate_hz
    ));

    let status_every = Duration::from_secs_f64(1.0 / service.controller.status_hz);
    let mut last_status = std::time::Instant::now();
    // The plant's status says which scenario and period it runs: a plant started from another
    // file (any backend, any start order) is a configuration fault: latched, no motion, until a
    // matching plant is there and an operator resets it.
    let mut plant_status = StatusSubscriber::<PlantStatus>::create(&status_node, &ipc).ok();
    let ours = (config.scenario.digest(), timing.period_ns);
    let mut mismatch = false;
    while !rt_done.load(Ordering::Acquire) {
        if let Some(Ok(Some(ps))) = plant_status.as_mut().map(|s| s.take_latest()) {
            let differs = ps.scenario_digest != 0 && (ps.scenario_digest, ps.period_ns) != ours;
            if differs && !mismatch {
                crate::log!(
                    "error: the plant (pid {}) runs scenario digest {:016x} at period {} ns, \
                     this controller {:016x} at {} ns: the controller and plant configs disagree; \
                     FAULT scenario_mismatch latched (no motion; start the plant from the same \
                     files, then `rtdrive reset`)",
                    ps.pid,
                    ps.scenario_digest,
                    ps.period_ns,
                    ours.0,
                    ours.1
                );
                fault_input.set(FaultCause::ScenarioMismatch);
            } else if !differs && mismatch {
                crate::log!(
                    "the plant (pid {}) runs this controller's scenario again: the mismatch is \
                     gone (the fault stays latched until `rtdrive reset`)",
                    ps.pid
                );
                fault_input.set(FaultCause::None);
            }
            mismatch = differs;
        }
        std::thread::sleep(Duration::from_millis(10));
        recorder.drain();
        systemd.progress(counters.snapshot().cycles);
        if last_status.elapsed() >= status_every {
            last_status = std::time::Instant::now();
            recorder.publish_status(&status_tx);
        }
    }
    systemd.stopping();
    let ended = match thread.join() {
        Ok(r) => r,
        Err(_) => Err(RunError::Other(anyhow::anyhow!(
            "the real-time thread panicked"
        ))),
    };
    setpoints_done.store(true, Ordering::Release);
    let setpoint_counters = setpoint_thread.join().unwrap_or_default();
    {
        let f = &setpoint_counters.feed;
        crate::log!(
            "setpoints: {} received, {} targets taken, {} superseded by a newer one of their \
             publisher (a flood, {} second(s)), {} operator commands ({} repeats, {} dropped); \
             {} commands republished ({} dropped)",
            f.received,
            f.targets_taken,
            f.targets_superseded,
            setpoint_counters.flood_seconds,
            f.operator_commands,
            f.operator_repeats,
            f.operator_dropped,
            setpoint_counters.commands_published,
            setpoint_counters.commands_dropped
        );
    }
    recorder.drain();
    recorder.publish_status(&status_tx);
    let report = ControllerReport {
        role: "controller".into(),
        pid: std::process::id(),
        instance: ipc.instance.clone(),
        scenario: setup.name.clone(),
        law: setup.law.as_str().into(),
        variant: setup.variant.as_str().into(),
        clock: clock.as_str().into(),
        rate_hz: setup.rate_hz,
        timing: LoopTimingJson::new(timing, service.controller.release),
        cpu: service.controller.rt.cpu,
        rt: ready.rt,
        rt_all_applied: ready.all_applied,
        counters: recorder.counters(),
        records: Default::default(),
        dropped_rows: 0,
        dropped_events: 0,
        histograms: Default::default(),
        outcome: Outcome::default(),
        csv_error: None,
        csv_rows_over_cap: 0,
        ended_by: match &ended {
            Ok((Ended::EndOfRun, _)) => "end_of_run".into(),
            Ok((Ended::Signal, _)) => "signal".into(),
            Err(e) => format!("error: {e}"),
        },
        rt_loop_allocations: ended.as_ref().map(|(_, a)| *a).unwrap_or_default(),
        recording: None,
        main_thread_cpu_s: None,
        calibration: None,
        operating: Default::default(),
        setpoint_thread: setpoint_counters,
    };
    let outputs = recorder.finish(report, config.out.as_deref(), &config.scenario);
    ended?;
    // A clean end: the next start of a controller was asked for.
    if let Err(e) = runtime.controller_ended() {
        crate::log!(
            "warning: cannot clear this controller's marker in {}: {e}",
            runtime.path().display()
        );
    }
    outputs.map_err(RunError::OutputIncomplete)
}

/// What the real-time thread is given.
struct RtThread<'a> {
    setup: &'a rtdrive_control::Setup,
    service: &'a rtdrive_config::service::ServiceConfig,
    clock: Clock,
    start: Start,
    faults: Arc<FaultInput>,
    shutdown: Arc<AtomicBool>,
    counters: Arc<LoopCounters>,
    outlets: Outlets,
    pairing: Pairing,
    setpoints: SetpointInlet,
    telemetry: Producer<WheelTorqueCommand>,
    ready: mpsc::Sender<Ready>,
}

/// The real-time thread: ports, RT setup, loop.
fn rt_main(t: RtThread<'_>) -> Result<(Ended, LoopAllocations), RunError> {
    let RtThread {
        setup,
        service,
        clock,
        start,
        faults,
        shutdown,
        counters,
        outlets,
        pairing,
        setpoints,
        telemetry,
        ready,
    } = t;
    // A failed set-up returns its error and drops `ready`: the main thread then joins this
    // thread for the reason.
    let ipc = &service.ipc;
    let instance = ipc.instance_name().map_err(IpcSetupError::into_run)?;
    let node =
        open_node(ipc, &node_name(Role::Controller, &instance)).map_err(IpcSetupError::into_run)?;
    let mut io = IpcControllerTransport::open(&node, &ipc.rt(pairing), setpoints, telemetry)
        .map_err(IpcSetupError::into_run)?;
    io.stall = rtdrive_edge::test_hook::StallHook::from_env().map_err(anyhow::Error::from)?;
    io.syscalls = rtdrive_edge::test_hook::SyscallWatch::from_env().map_err(anyhow::Error::from)?;
    let timing = service.timing(setup.rate_hz);
    let c = &service.controller;
    let mut cycle = ControlCycle::for_setup(setup, timing, counters, outlets)
        .keep_estimates_on_restart(c.keep_estimates_on_plant_restart)
        .resume_after_restart(c.resume_after_restart)
        .rest_wheel_speed(c.rest_wheel_speed)
        .fault_input(faults)
        .with_origin(pairing.0)
        .with_start(start);
    // The loop's only allocations (inside iceoryx2's publish) come from this thread's pool.
    rtdrive_rt::rt_alloc::reserve_for_current_thread(RT_POOL_BLOCKS)
        .map_err(anyhow::Error::from)?;
    // Real-time settings last: everything above may allocate and fault pages in.
    let report = rtdrive_rt::apply(&service.controller.rt);
    let all_applied = report.all_applied();
    let rt_lines = report.to_string().lines().map(str::to_string).collect();
    let rt = serde_json::to_value(&report).unwrap_or(serde_json::Value::Null);
    if service.controller.require_realtime && !all_applied {
        return Err(RunError::Realtime(report.to_string()));
    }
    let _ = ready.send(Ready {
        rt,
        rt_lines,
        all_applied,
    });

    let before = rtdrive_rt::rt_alloc::thread_stats();
    let ended = run_loop(
        &mut cycle,
        &mut io,
        &timing,
        clock,
        service.controller.release,
        &shutdown,
    );
    // Stopped by a signal (`rtdrive stop`, systemd): the last command is the safe output
    // flagged LEAVING, and the plant zeroes its input at once. At the plant's own end
    // (END_OF_RUN) there is nobody left to tell.
    if !matches!(ended, Ok(Ended::EndOfRun)) {
        cycle.leave(&mut io);
    }
    if let Some(watch) = &io.syscalls {
        watch.end();
    }
    let after = rtdrive_rt::rt_alloc::thread_stats();
    drop(report);
    ended.map(|e| {
        (
            e,
            LoopAllocations {
                pool: after.pool_allocations - before.pool_allocations,
                system: after.system_allocations - before.system_allocations,
                pool_exhausted: after.exhausted - before.exhausted,
            },
        )
    })
}

/// Allocations the RT thread made during its loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct LoopAllocations {
    /// Served by the thread's pool (iceoryx2's per-publish bookkeeping).
    pub pool: u64,
    /// Calls into the system allocator: 0 in steady state.
    pub system: u64,
    /// Of those, small allocations that found the pool empty.
    pub pool_exhausted: u64,
}

fn run_loop(
    cycle: &mut ControlCycle,
    io: &mut IpcControllerTransport,
    timing: &rtdrive_config::service::LoopTiming,
    clock: Clock,
    release: ReleaseMode,
    shutdown: &AtomicBool,
) -> Result<Ended, RunError> {
    Ok(match (clock, release) {
        (Clock::Realtime, ReleaseMode::OnState) => controller::run_on_state(cycle, io, shutdown),
        (Clock::Realtime, ReleaseMode::Offset) => {
            controller::run_realtime(cycle, io, timing, shutdown).map_err(anyhow::Error::from)?
        }
        (Clock::Lockstep, _) => controller::run_lockstep(cycle, io, shutdown),
    })
}
