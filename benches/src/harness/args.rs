//! What `rtdrive bench` is asked to do: its command line ([`BenchArgs`], [`StageKind`]) and the
//! stage and round lengths derived from it ([`Plan`]).
//!
//! Separate because it is what callers see of the harness besides `run` (the client flattens
//! [`BenchArgs`] into `rtdrive bench`), and it is checked once, before anything runs: nothing
//! in here starts a process or touches a file.

use std::path::PathBuf;

use super::cpu::QUIET_WAIT;
use super::HarnessError;
use crate::peer::ReleaseArg;
use crate::transport::TransportKind;

/// Stages that `--skip` can leave out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StageKind {
    /// The cyclictest reference run.
    Cyclictest,
    /// The product's daemons.
    Product,
    /// The comparison loops over other transports.
    Loops,
    /// The ping-pong stages.
    Pingpong,
}

/// Benchmark latency: the product's loop against the machine's timer floor and other transports.
///
/// Runs, interleaved in short rounds on the same two cores (plant on CPU 0, controller on CPU 1)
/// with the product's real-time settings: a timer baseline (cyclictest-equivalent loop) and
/// cyclictest itself if installed; the product's controller and plant daemons (`rtdrive run`,
/// realtime clock) in each release mode (on_state, offset); the same loop over Unix domain and
/// UDP sockets in each release mode; then a ping-pong per transport for the raw one-way IPC
/// cost. Each contender's rounds are merged exactly (raw HdrHistograms added). Prints one table per rate (count, min, p50, p90, p99, p99.9,
/// p99.99, max, misses, in µs) with the ratios product ÷ other, and writes every histogram
/// (.hgrm, cyclictest-style .hist), machine.json, summary.json and PNG plots under --out.
/// Needs root for SCHED_FIFO, mlockall and /dev/cpu_dma_latency (it runs degraded without and
/// says so).
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Loop rates in Hz, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "1000,2000,5000,10000",
        value_name = "HZ,..."
    )]
    pub rates: Vec<f64>,

    /// Length of every stage in seconds [default: 30 at 1 kHz, 10 at other rates and for the
    /// ping-pong stages].
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,

    /// Smoke run: 1 s per stage.
    #[arg(long, conflicts_with = "duration")]
    pub quick: bool,

    /// Directory for the results.
    #[arg(long, value_name = "DIR", default_value = "rtdrive-bench")]
    pub out: PathBuf,

    /// Run a CPU and memory stressor on both cores during the whole run (stress-ng if
    /// installed, else a built-in one), as OSADL's latency plots do.
    #[arg(long)]
    pub load: bool,

    /// Scenario of the loops [default: config/tracking-bounded-torque.toml, else the built-in
    /// copy of it].
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,

    /// Transports of the comparison loops (uds, udp, iceoryx2 — the last through the bench
    /// peers, as a check of the peers against the product).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "uds,udp",
        value_name = "LIST"
    )]
    pub transports: Vec<TransportKind>,

    /// Stages to leave out (cyclictest, product, loops, pingpong).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    pub skip: Vec<StageKind>,

    /// Directory of the rtdrive binaries [default: beside this executable].
    #[arg(long, value_name = "DIR")]
    pub bin_dir: Option<PathBuf>,

    /// Before each stage, wait up to this long for both cores to be quiet (under 10% busy for
    /// half a second); 0 disables the wait. Not done under --load.
    #[arg(long, value_name = "SECONDS", default_value_t = QUIET_WAIT.as_secs_f64())]
    pub quiet_wait: f64,

    /// Do not draw the PNG plots.
    #[arg(long)]
    pub no_plots: bool,

    /// Length of one round in seconds: the contenders of a rate run interleaved in rounds of
    /// this length (A B C … A B C …) until each has run its stage length; each contender's
    /// rounds are merged exactly [default: 2; 0.5 with --quick].
    #[arg(long, value_name = "SECONDS")]
    pub round_s: Option<f64>,

    /// What releases the controller of the product and of the socket loops (`on_state`,
    /// `offset`, and `on_state_block`: on_state without the poll windows, the experiment
    /// that shows what they save): each mode is a contender of its own.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "on_state,offset",
        value_name = "LIST"
    )]
    pub release_modes: Vec<ReleaseArg>,
}

/// The durations of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// `(rate, stage length in s)`.
    pub rates: Vec<(f64, f64)>,
    /// Length of each ping-pong stage.
    pub pingpong_s: f64,
    /// Longest round (each rate's stage length is cut into equal rounds no longer than this).
    pub round_s: f64,
}

impl Plan {
    /// `(rounds, length of each)` for a stage of `stage_s` seconds.
    pub fn rounds(&self, stage_s: f64) -> (usize, f64) {
        let n = (stage_s / self.round_s - 1e-9).ceil().max(1.0) as usize;
        (n, stage_s / n as f64)
    }
}

impl Plan {
    /// Checks the arguments and derives the stage lengths.
    pub fn from_args(args: &BenchArgs) -> Result<Plan, HarnessError> {
        if args.rates.is_empty() {
            return Err(HarnessError::Usage(
                "--rates needs at least one rate".into(),
            ));
        }
        for &r in &args.rates {
            if !(r.is_finite() && (1.0..=100_000.0).contains(&r)) {
                return Err(HarnessError::Usage(format!(
                    "rate {r} Hz is outside 1 ..= 100000 Hz"
                )));
            }
        }
        if !(args.quiet_wait.is_finite() && (0.0..=3600.0).contains(&args.quiet_wait)) {
            return Err(HarnessError::Usage(format!(
                "--quiet-wait {} must be in [0, 3600] seconds",
                args.quiet_wait
            )));
        }
        if let Some(d) = args.duration {
            if !(d.is_finite() && d > 0.0 && d <= 86_400.0) {
                return Err(HarnessError::Usage(format!(
                    "--duration {d} must be in (0, 86400] seconds"
                )));
            }
        }
        let stage = |rate: f64| match (args.quick, args.duration) {
            (true, _) => 1.0,
            (false, Some(d)) => d,
            (false, None) if rate == 1000.0 => 30.0,
            (false, None) => 10.0,
        };
        let round_s = args.round_s.unwrap_or(if args.quick { 0.5 } else { 2.0 });
        if !(round_s.is_finite() && (0.1..=3600.0).contains(&round_s)) {
            return Err(HarnessError::Usage(format!(
                "--round-s {round_s} must be in [0.1, 3600] seconds"
            )));
        }
        if args.release_modes.is_empty() {
            return Err(HarnessError::Usage(
                "--release-modes needs at least one of on_state, offset".into(),
            ));
        }
        Ok(Plan {
            round_s,
            rates: args.rates.iter().map(|&r| (r, stage(r))).collect(),
            pingpong_s: match (args.quick, args.duration) {
                (true, _) => 1.0,
                (false, Some(d)) => d,
                (false, None) => 10.0,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        bench: BenchArgs,
    }

    fn parse(args: &[&str]) -> BenchArgs {
        let mut v = vec!["bench"];
        v.extend_from_slice(args);
        Cli::try_parse_from(v).unwrap().bench
    }

    #[test]
    fn default_plan_is_30_s_at_1_khz_and_10_s_above() {
        let p = Plan::from_args(&parse(&[])).unwrap();
        assert_eq!(
            p.rates,
            vec![
                (1000.0, 30.0),
                (2000.0, 10.0),
                (5000.0, 10.0),
                (10000.0, 10.0)
            ]
        );
        assert_eq!(p.pingpong_s, 10.0);
    }

    #[test]
    fn quick_and_duration_and_rates() {
        let p = Plan::from_args(&parse(&["--quick", "--rates", "1000,10000"])).unwrap();
        assert_eq!(p.rates, vec![(1000.0, 1.0), (10000.0, 1.0)]);
        assert_eq!(p.pingpong_s, 1.0);
        let p = Plan::from_args(&parse(&["--duration", "3"])).unwrap();
        assert!(p.rates.iter().all(|r| r.1 == 3.0));
        assert!(Plan::from_args(&parse(&["--rates", "0"])).is_err());
        assert!(Plan::from_args(&parse(&["--duration=-1"])).is_err());
        let a = parse(&[
            "--transports",
            "uds,iceoryx2",
            "--skip",
            "cyclictest,pingpong",
        ]);
        assert_eq!(
            a.transports,
            vec![TransportKind::Uds, TransportKind::Iceoryx2]
        );
        assert_eq!(a.skip, vec![StageKind::Cyclictest, StageKind::Pingpong]);
    }
}
