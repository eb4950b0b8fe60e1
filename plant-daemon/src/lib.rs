//! # rtdrive-plant
//!
//! The plant daemon of rtdrive: the robot side of the control loop. It publishes the robot's
//! state on the absolute real-time grid (or step by step in lockstep), applies the controller's
//! commands with a watchdog, and reports what it saw (`docs/runtime.md` is the protocol).
//!
//! The robot itself is a `rtdrive_loop::backend::PlantBackend`: today the simulated unicycle of
//! `rtdrive-control` (`SimulatorBackend`), later a bridge to motor drives, which must pass the
//! same `rtdrive_loop::conformance` suite. The per-tick rules (fresh/late/missing commands, the
//! watchdog, the end of the run) and the clocks around them are `rtdrive_loop::plant` and
//! `rtdrive_loop::plant_loop`, shared with the bench's socket loops; this crate is the daemon
//! around them.
//!
//! | module | role | thread |
//! | --- | --- | --- |
//! | [`driver`] | the iceoryx2 ports of the loop thread behind `PlantTransport` | loop |
//! | [`monitor`] | histograms, log lines, `PlantStatus` | non-RT |
//! | [`telemetry`] | every state republished for other processes; which controller the loop is paired with | non-RT |
//! | [`report`] | `plant.json`, `.hgrm`, `.hist`, written atomically | non-RT |
//! | [`app`] | configuration, threads, exit codes | main |
//!
//! The loop thread allocates nothing per tick except the one small block iceoryx2 0.10 makes
//! inside every `publish` (`tests/no_alloc.rs`), formats nothing and never spins.

pub mod app;
pub mod bridge;
pub mod driver;
pub mod mcap;
pub mod monitor;
pub mod report;
pub mod telemetry;
