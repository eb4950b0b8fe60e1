//! # rtdrive-benches
//!
//! The project's benchmarks, in two parts:
//!
//! * `benches/compute.rs` (criterion) times one step of each control law and one plant period:
//!   the compute budget inside a control cycle. Run with `cargo bench -p rtdrive-benches`.
//! * The latency harness behind `rtdrive bench` ([`harness`]): on the same two cores and with
//!   the same real-time settings, back to back, it measures the machine's timer floor
//!   (our cyclictest-equivalent loop, and `cyclictest` itself when installed), the product's
//!   controller and plant daemons as `rtdrive run` starts them, the same loop over Unix domain
//!   and UDP sockets, and each transport's raw one-way cost in a ping-pong, and reports them side
//!   by side as full HDR histograms, with the ratios that matter.
//!
//! ## Why a harness of its own
//!
//! Tail latency is the claim, and tail latency is easy to misreport: a mean hides the tail,
//! 100 samples have no p99.9, and two numbers from different runs or machines cannot be divided.
//! The harness therefore records every sample into an HdrHistogram, runs every contender in the
//! same invocation on the same cores, and puts the machine's own limit (the timer baseline)
//! beside the product so each ratio says how much of the latency is ours and how much is the
//! machine's. The comparison transports live here, not in the product: they exist to be measured
//! against.
//!
//! ## Modules
//!
//! * [`harness`] — `rtdrive bench`: arguments, stages, orchestration;
//! * [`peer`] — the measuring processes (`rtdrive-bench-peer`);
//! * [`transport`] and [`wire`] — UDS/UDP/iceoryx2 links carrying the product's payload bytes;
//! * [`files`] — the `.json`/`.hgrm`/`.hist` files of each process, written and read back;
//! * [`stats`] — percentiles from bucket histograms, table rows, ratios;
//! * [`cyclictest`] — running the reference tool and reading its `-h` histogram;
//! * [`product`] — running `rtdrive run` and reading what it leaves;
//! * [`machine`] — the machine description (`machine.json`);
//! * [`load`] — the optional CPU and memory stressor;
//! * [`report`] — the text/Markdown tables, `summary.json` and the goals;
//! * [`plot`] — the PNG plots;
//! * [`clock`] — the `CLOCK_MONOTONIC` grid.

use rtdrive_control::scenario::Scenario;
use std::path::Path;

pub mod clock;
pub mod cyclictest;
pub mod files;
pub mod harness;
pub mod instance_args;
pub mod load;
pub mod machine;
pub mod peer;
pub mod product;
pub mod report;
pub mod rounds;
pub mod socket_loop;
pub mod stats;
pub mod transport;
pub mod wire;

/// Loads `config/<name>` of this repository.
pub fn scenario(name: &str) -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}
