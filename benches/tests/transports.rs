//! The product's loop over each transport the benchmark compares.
//!
//! The controller cycle and the plant core are one code ([`rtdrive_loop`]), so their decisions
//! are the same over every transport by construction; what can still differ is the transport
//! itself: draining to the newest state, waking, losing or reordering data. These tests run the
//! shared loop over the bench's socket transports (and its iceoryx2 link) in one process:
//!
//! * a lockstep run over UDS gives every row of `rtdrive sim` bit for bit (the daemons' lockstep
//!   over iceoryx2 is held to the same in `client/tests/runtime.rs`);
//! * a realtime run over UDS, UDP and iceoryx2, released by the state and by the offset timer,
//!   keeps the counters' invariants of `rtdrive_loop::plant::Counters` and
//!   `rtdrive_loop::controller::LoopCounters`, whatever the timing of this shared machine.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Barrier};
use std::time::Duration;

use rtdrive_benches::socket_loop::{ControllerLink, PlantLink};
use rtdrive_benches::transport::{free_udp_ports, Endpoint};
use rtdrive_config::service::ServiceConfig;
use rtdrive_control::sim::Row;
use rtdrive_control::Setup;
use rtdrive_loop::backend::SimulatorBackend;
use rtdrive_loop::controller::{
    run_lockstep, run_on_state, run_realtime, ControlCycle, CounterSnapshot, Ended, LoopCounters,
    Outlets,
};
use rtdrive_loop::plant::{CoreConfig, Counters, EndReason, PlantCore, SharedStatus};
use rtdrive_loop::plant_loop::PlantLoop;
use rtdrive_rt::cycle::CycleHistograms;
use rtdrive_rt::Handoff;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Clock {
    Lockstep,
    OnState,
    Offset,
}

/// What one run of the pair left.
struct Outcome {
    ended: Ended,
    end: EndReason,
    controller: CounterSnapshot,
    plant: Counters,
    rows: Vec<Row>,
    /// Cycle records the controller handed to its recorder ring.
    cycle_records: u64,
    /// Of them, the ones that carried a state age (a state received and acted on, or stale).
    state_ages: u64,
}

fn setup(file: &str, overrides: &[&str]) -> Setup {
    rtdrive_config::load_with_overrides(rtdrive_testkit::config_path(file), overrides)
        .unwrap_or_else(|e| panic!("{file}: {e}"))
        .setup
}

fn uds_endpoints(tag: &str) -> (Endpoint, Endpoint, tempdir::Dir) {
    let dir = tempdir::Dir::new(tag);
    let (c, p) = (dir.path.join("ctl.sock"), dir.path.join("plant.sock"));
    (
        Endpoint::Uds {
            own: c.clone(),
            peer: p.clone(),
        },
        Endpoint::Uds { own: p, peer: c },
        dir,
    )
}

fn udp_endpoints() -> (Endpoint, Endpoint) {
    let (c, p) = free_udp_ports().unwrap();
    (
        Endpoint::Udp { own: c, peer: p },
        Endpoint::Udp { own: p, peer: c },
    )
}

fn iceoryx2_endpoints(ipc: &rtdrive_testkit::IsolatedIpc) -> (Endpoint, Endpoint) {
    let ep = |node: &str| Endpoint::Iceoryx2 {
        instance: ipc.config.instance.clone(),
        root_path: ipc.config.root_path.clone(),
        node: node.into(),
    };
    (ep("ctl"), ep("plant"))
}

/// Runs the shared controller cycle and plant loop of `setup` against each other over the two
/// endpoints, each on its own thread (no real-time settings: the invariants must hold under any
/// timing).
fn run_pair(setup: &Setup, controller: &Endpoint, plant: &Endpoint, clock: Clock) -> Outcome {
    let service = ServiceConfig::default();
    let timing = service.timing(setup.rate_hz);
    let never = AtomicBool::new(false);
    let opened = Barrier::new(2);
    std::thread::scope(|s| {
        let plant_side = s.spawn(|| {
            let link = PlantLink::open(plant, true, true).expect("plant link");
            let (records, _records_rx) = Handoff::new(1 << 14).unwrap().split();
            let (events, _events_rx) = Handoff::new(1 << 14).unwrap().split();
            let cfg = CoreConfig::for_setup(
                setup,
                service.plant.watchdog_periods,
                clock != Clock::Lockstep,
            );
            let mut core = PlantCore::new(
                cfg,
                SimulatorBackend::from_setup(setup),
                records,
                events,
                Arc::new(SharedStatus::default()),
            );
            core.start().unwrap();
            let mut plant = PlantLoop::new(core, link);
            opened.wait();
            let end = match clock {
                Clock::Lockstep => plant.run_lockstep(&never, Duration::from_secs(10)),
                Clock::OnState | Clock::Offset => {
                    plant.run_realtime(&never, service.plant_timing(setup.rate_hz))
                }
            }
            .expect("plant loop");
            (end, plant.core().counters())
        });
        let controller_side = s.spawn(|| {
            let mut link =
                ControllerLink::open(controller, clock != Clock::Offset, true).expect("link");
            // Rings that hold the whole run: nothing is dropped, nothing needs draining.
            let (outlets, mut rx) = Outlets::with_capacity(setup.steps as usize + 16).unwrap();
            let counters = Arc::new(LoopCounters::default());
            let mut cycle = ControlCycle::for_setup(setup, timing, Arc::clone(&counters), outlets);
            opened.wait();
            let ended = match clock {
                Clock::Lockstep => run_lockstep(&mut cycle, &mut link, &never),
                Clock::OnState => run_on_state(&mut cycle, &mut link, &never),
                Clock::Offset => run_realtime(&mut cycle, &mut link, &timing, &never).unwrap(),
            };
            let mut hist = CycleHistograms::with_bucket_count(1000).unwrap();
            let cycle_records = rx.records.drain_into(&mut hist) as u64;
            let state_ages = hist.summary(rtdrive_rt::cycle::Measure::StateAge).count;
            let mut out = Vec::new();
            rx.rows.drain(|r| out.push(r));
            (ended, counters.snapshot(), out, cycle_records, state_ages)
        });
        let (end, plant) = plant_side.join().unwrap();
        let (ended, controller, rows, cycle_records, state_ages) = controller_side.join().unwrap();
        Outcome {
            ended,
            end,
            controller,
            plant,
            rows,
            cycle_records,
            state_ages,
        }
    })
}

/// Every field of a row as its bit pattern (Debug of an `f64` round-trips exactly, so equal text
/// is equal bits, the sign of zero included).
fn bits(r: &Row) -> String {
    format!("{r:?}")
}

/// The row without its `velocity`: on the kinematic plant (6.1) the offline simulator records
/// the velocity the plant takes under the coming input, which no controller can see; the loop
/// records the velocity of the state it received (see [`assert_velocity_is_the_states`]).
fn bits_but_velocity(r: &Row) -> String {
    bits(&Row {
        velocity: (0.0, 0.0),
        ..*r
    })
}

fn assert_velocity_is_the_states(what: &str, i: usize, r: &Row) {
    assert_eq!(
        (r.velocity.0.to_bits(), r.velocity.1.to_bits()),
        (r.state.v.to_bits(), r.state.omega.to_bits()),
        "{what}: row {i}"
    );
}

#[test]
fn lockstep_over_uds_gives_every_row_of_the_offline_simulator_bit_for_bit() {
    let cases: [(&str, &[&str]); 3] = [
        // Long enough for the approach->track switch (t = 3.4 s).
        ("tracking-bounded-torque.toml", &["duration_s=4"]),
        ("dynamic-actuator-adaptive.toml", &["duration_s=2"]),
        ("parking-velocity-limits.toml", &["duration_s=2"]),
    ];
    for (file, overrides) in cases {
        let what = format!("{file} {overrides:?}");
        let setup = setup(file, overrides);
        let mut reference = Vec::new();
        rtdrive_control::sim::run(&setup, |r| reference.push(*r));
        let (ctl, plant, _dir) = uds_endpoints("lockstep");
        let out = run_pair(&setup, &ctl, &plant, Clock::Lockstep);
        assert_eq!(out.end, EndReason::Completed, "{what}");
        assert_eq!(out.ended, Ended::EndOfRun, "{what}");
        assert_eq!(out.rows.len(), reference.len(), "{what}: rows");
        let kinematic = setup.law == rtdrive_control::scenario::LawKind::Kinematic;
        for (i, (a, b)) in out.rows.iter().zip(&reference).enumerate() {
            if kinematic {
                assert_eq!(
                    bits_but_velocity(a),
                    bits_but_velocity(b),
                    "{what}: row {i}"
                );
                assert_velocity_is_the_states(&what, i, a);
            } else {
                assert_eq!(bits(a), bits(b), "{what}: row {i}");
            }
        }
        let (c, p) = (&out.controller, &out.plant);
        assert_eq!(c.steps, setup.steps, "{what}");
        assert_eq!(c.cycles, setup.steps + 1, "{what}: one cycle per state");
        assert_eq!((c.stale, c.invalid, c.skipped_states), (0, 0, 0), "{what}");
        assert_eq!(p.commands, setup.steps, "{what}");
        assert_eq!((p.missing_commands, p.late_commands), (0, 0), "{what}");
    }
}

/// The invariants of one realtime run that no timing can break.
fn assert_realtime_invariants(what: &str, setup: &Setup, out: &Outcome) {
    let c = &out.controller;
    assert_eq!(out.end, EndReason::Completed, "{what}");
    assert_eq!(
        out.ended,
        Ended::EndOfRun,
        "{what}: the controller saw END_OF_RUN"
    );
    rtdrive_testkit::assert_loop_counters(what, setup.steps, c, &out.plant);
    // One record per cycle, with a state age for each state acted on and each stale cycle.
    assert_eq!(out.cycle_records, c.cycles, "{what}");
    assert!(out.state_ages >= c.steps + c.stale, "{what}");
    assert_eq!(
        out.rows.len() as u64,
        c.steps,
        "{what}: one row per law step"
    );
}

#[test]
fn realtime_runs_over_every_transport_keep_the_counter_invariants() {
    let setup = setup(
        "tracking-bounded-torque.toml",
        &["rate_hz=1000", "duration_s=0.4"],
    );
    let ipc = rtdrive_testkit::IsolatedIpc::new("loops");
    for clock in [Clock::OnState, Clock::Offset] {
        for transport in ["uds", "udp", "iceoryx2"] {
            let what = format!("{transport} {clock:?}");
            let (_dir, (ctl, plant)) = match transport {
                "uds" => {
                    let (c, p, d) = uds_endpoints("rt");
                    (Some(d), (c, p))
                }
                "udp" => (None, udp_endpoints()),
                _ => (None, iceoryx2_endpoints(&ipc)),
            };
            let out = run_pair(&setup, &ctl, &plant, clock);
            assert_realtime_invariants(&what, &setup, &out);
            assert!(out.controller.steps > 0, "{what}: the law never ran");
        }
    }
}

/// A directory of the test's own under the system temp dir, removed when dropped (UDS paths must
/// stay short).
mod tempdir {
    pub struct Dir {
        pub path: std::path::PathBuf,
    }
    impl Dir {
        pub fn new(tag: &str) -> Self {
            use std::sync::atomic::{AtomicU32, Ordering};
            static N: AtomicU32 = AtomicU32::new(0);
            let n = N.fetch_add(1, Ordering::Relaxed);
            let path = std::env::temp_dir()
                .join(format!("rtdrive-loops-{}-{tag}-{n}", std::process::id()));
            std::fs::create_dir_all(&path).unwrap();
            Dir { path }
        }
    }
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}
