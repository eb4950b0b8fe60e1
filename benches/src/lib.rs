//! # rtdrive-benches
//!
//! The project's benchmarks: `benches/compute.rs` (criterion) times one step of each control law
//! and one plant period, the compute budget inside a control cycle. Run with
//! `cargo bench -p rtdrive-benches`.
//!
//! This library holds what the benchmarks share: loading the shipped scenarios.

use rtdrive_control::scenario::Scenario;
use std::path::Path;

/// Loads `config/<name>` of this repository.
pub fn scenario(name: &str) -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}
