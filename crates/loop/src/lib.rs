//! # rtdrive-loop
//!
//! The control loop of rtdrive, written once: the controller's cycle and the plant's core as
//! state machines over two small transport traits. The rules of `docs/runtime.md` — fresh,
//! stale and invalid states; on-time, late and missing commands; the watchdog; the listen window;
//! limits on the last line before publishing — live here and nowhere else.
//!
//! Nothing in this crate opens a port, a socket or a serial line. The daemons wrap these state
//! machines in thin iceoryx2 drivers; the latency bench wraps the *same* code in Unix and UDP
//! socket drivers; so two transports compared by the bench differ only in the transport.
//!
//! | module | what | thread |
//! | --- | --- | --- |
//! | [`transport`] | the two traits a transport implements, [`Wake`](transport::Wake) | loop |
//! | [`timing`] | period, release timing, listen guard, grid start | — |
//! | [`controller`] | one control cycle: drain, check, step, clamp, publish, record; the realtime and lockstep runs | controller loop |
//! | [`operating`] | the operating states (held, active, stopping, fault): whether the law's output is applied | controller loop |
//! | [`plant`] | per-tick rules: fresh/late/missing commands, watchdog, end of run | plant loop |
//! | [`plant_loop`] | the plant's clocks around the core: tick, publish, listen window | plant loop |
//! | [`stop`] | the controlled stop over any backend: wheels in, the law's input kind out | plant loop |
//! | [`backend`] | the robot: trait, contract, simulator | plant loop |
//! | [`conformance`] | the executable contract every backend passes | tests |
//! | [`command`] | wire ⇄ law conversions: command kinds, plant inputs, modes | both |
//!
//! Nothing here allocates after construction, locks or formats text in a cycle: results leave
//! through wait-free rings ([`rtdrive_rt::Producer`]) and relaxed atomic counters.
//!
//! ## Example
//!
//! A plant core and a simulator, ticked by hand (no transport at all):
//!
//! ```
//! use std::sync::Arc;
//! use rtdrive_control::{plant::PlantModel, PlantInput, PlantState, RobotParams};
//! use rtdrive_loop::backend::SimulatorBackend;
//! use rtdrive_loop::plant::{CoreConfig, PlantCore, SharedStatus};
//! use rtdrive_loop::timing::Period;
//! use rtdrive_rt::{Handoff, Release};
//!
//! let robot = RobotParams { wheel_radius: 0.1, axle_length: 0.5, mass: 5.0, inertia: 1.0 };
//! let start = PlantState { x: 0.0, y: 0.0, theta: 0.0, v: 0.0, omega: 0.0 };
//! let backend = SimulatorBackend::new(robot, PlantModel::Dynamic, start);
//! let (records, _records_rx) = Handoff::new(16).unwrap().split();
//! let (events, _events_rx) = Handoff::new(16).unwrap().split();
//! let zero = PlantInput::ForceMoment { force: 0.0, moment: 0.0 };
//! let cfg = CoreConfig {
//!     period: Period::from_rate(1000.0),
//!     steps: 10,
//!     watchdog_periods: 3,
//!     zero,
//!     divergence_scale: rtdrive_control::sim::divergence_scale(&start),
//!     realtime: false,
//!     incarnation: 1,
//!     limits: Default::default(),
//!     latched_fault: None,
//!     stop: rtdrive_loop::stop::StopConfig::for_robot(&robot, zero, 0.05),
//! };
//! let mut core = PlantCore::new(cfg, backend, records, events, Arc::new(SharedStatus::default()));
//! core.start().unwrap();
//! let tick = core.tick(&Release::default()).unwrap();
//! assert_eq!(tick.sample.seq, 0);
//! assert_eq!(tick.sample.incarnation, 1);
//! ```

pub mod backend;
pub mod command;
pub mod conformance;
pub mod controller;
pub mod operating;
pub mod plant;
pub mod plant_loop;
pub mod stop;
pub mod timing;
pub mod transport;
