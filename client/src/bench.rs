//! `rtdrive bench`: the latency benchmark suite (timer baseline and cyclictest, the product's
//! loop, the same loop over UDS and UDP, raw one-way IPC cost).
//!
//! The harness lives in the `rtdrive-benches` crate (`rtdrive_benches::harness`, with the
//! measuring processes of `rtdrive-bench-peer`), beside the other benchmarks; this module only
//! hands it the arguments and turns the outcome into the client's exit code: success when every
//! table cell has a value, a runtime failure when a stage failed, bad usage for bad arguments.

use crate::Outcome;
use anyhow::Result;
use rtdrive_benches::harness::{self, HarnessError};

pub use rtdrive_benches::harness::BenchArgs;

pub fn run(args: &BenchArgs) -> Result<Outcome> {
    match harness::run(args) {
        Ok(report) if report.missing_cells.is_empty() => Ok(Outcome::Success),
        Ok(report) => {
            eprintln!(
                "error: {} value(s) missing (a stage failed; see the report above)",
                report.missing_cells.len()
            );
            Ok(Outcome::Failed)
        }
        Err(HarnessError::Usage(why)) => {
            eprintln!("error: {why}");
            Ok(Outcome::BadConfig)
        }
        Err(e) => Err(e.into()),
    }
}
