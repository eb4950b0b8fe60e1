//! # rtdrive-plant
//!
//! The plant daemon of rtdrive: the robot side of the control loop. It publishes the robot's
//! state on the absolute real-time grid (or step by step in lockstep), applies the controller's
//! commands with a watchdog, and reports what it saw (`docs/runtime.md` is the protocol).
//!
//! The robot itself is a [`backend::PlantBackend`]: today the simulated unicycle of
//! `rtdrive-control` ([`backend::SimulatorBackend`]), later a bridge to motor drives, which must
//! pass the same [`conformance`] suite.
//!
//! | module | role | thread |
//! | --- | --- | --- |
//! | [`backend`] | the robot: trait, contract, simulator | loop |
//! | [`conformance`] | executable contract for backends | tests |
//! | [`command`] | wire command → plant input | loop |
//! | [`core`] | per-tick rules: fresh/late/missing commands, watchdog, end of run | loop |
//! | [`driver`] | ports and clocks around the core (realtime, lockstep) | loop |
//! | [`monitor`] | histograms, log lines, `PlantStatus` | non-RT |
//! | [`report`] | `plant.json`, `.hgrm`, `.hist`, written atomically | non-RT |
//! | [`app`] | configuration, threads, exit codes | main |
//!
//! The loop thread allocates nothing per tick except the one small block iceoryx2 0.10 makes
//! inside every `publish` (`tests/no_alloc.rs`), formats nothing and never spins.

pub mod app;
pub mod backend;
pub mod command;
pub mod conformance;
pub mod core;
pub mod driver;
pub mod monitor;
pub mod report;
