//! `rtdrive`: the command-line client of rtdrive.
//!
//! This file only parses the command line, dispatches to a subcommand module and turns the result
//! into an exit code; each subcommand lives in its own module: `sim` (offline), `run` and `demo`
//! (the two daemons as child processes), `status`, `goal`, `drive`, `teleop`, `stop`, `resume` and
//! `reset` (an instance that is already running, found by name), and `bench` (the latency benchmarks; default cargo feature `bench`:
//! `cargo install --no-default-features` builds a CLI for robots that does not link the harness).
//!
//! Exit codes (also in `rtdrive --help`):
//!
//! | code | meaning |
//! | ---- | ------- |
//! | 0 | success |
//! | 1 | runtime failure, including a simulation that diverged |
//! | 2 | bad configuration or usage (including command-line errors) |
//! | 3 | a real-time requirement was not met (a daemon with `require_realtime = true` could not apply its settings) |

#[cfg(feature = "bench")]
mod bench;
mod daemon_report;
mod deadlines;
mod instance;
mod latency_plot;
mod launch;
mod live;
mod plot;
mod rec_plot;
mod replay;
mod report;
mod run;
mod sim;
mod teleop;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

use rtdrive_edge::exit::{Exit, EXIT_CODES_HELP};

/// Real-time control of differential-drive robots: simulate, run and inspect scenarios.
#[derive(Debug, Parser)]
#[command(name = "rtdrive", version, after_long_help = EXIT_CODES_HELP)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    Sim(sim::SimArgs),
    Run(run::RunArgs),
    Demo(run::DemoArgs),
    /// Re-run the recorded controller on the recorded states and compare.
    Replay(replay::ReplayArgs),
    /// Draw a recording's trajectory, input and latency plots.
    Plot(rec_plot::PlotArgs),
    Status(instance::StatusArgs),
    Goal(instance::GoalArgs),
    Drive(instance::DriveArgs),
    Teleop(teleop::TeleopArgs),
    Stop(instance::StopArgs),
    Resume(instance::ResumeArgs),
    Reset(instance::ResetArgs),
    #[cfg(feature = "bench")]
    Bench(bench::BenchArgs),
}

/// How a command that ran to its end went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Success,
    /// The run finished but failed (e.g. diverged); the command has already said why.
    Failed,
    /// The run ended on a configuration error found while it ran (e.g. a daemon saw its peer
    /// run another rate or scenario); the command has already said why.
    BadConfig,
    /// A daemon could not apply its real-time settings and `require_realtime` is set.
    RealtimeNotMet,
}

/// A configuration or usage error found by the client itself (exit 2), beside the
/// [`rtdrive_config::ConfigError`]s of the files.
#[derive(Debug)]
pub struct BadConfig(pub String);

impl std::fmt::Display for BadConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadConfig {}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(args) => sim::run(&args),
        Command::Run(args) => run::run(&args),
        Command::Demo(args) => run::demo(&args),
        Command::Replay(args) => replay::run(&args),
        Command::Plot(args) => rec_plot::run(&args),
        Command::Status(args) => instance::status(&args),
        Command::Goal(args) => instance::goal(&args),
        Command::Drive(args) => instance::drive(&args),
        Command::Teleop(args) => teleop::run(&args),
        Command::Stop(args) => instance::stop(&args),
        Command::Resume(args) => instance::resume(&args),
        Command::Reset(args) => instance::reset(&args),
        #[cfg(feature = "bench")]
        Command::Bench(args) => bench::run(&args),
    };
    let exit = match result {
        Ok(Outcome::Success) => Exit::Success,
        Ok(Outcome::Failed) => Exit::RuntimeFailure,
        Ok(Outcome::BadConfig) => Exit::BadConfig,
        Ok(Outcome::RealtimeNotMet) => Exit::RealtimeNotMet,
        Err(err) => {
            eprintln!("error: {err:#}");
            if err.downcast_ref::<rtdrive_config::ConfigError>().is_some()
                || err.downcast_ref::<BadConfig>().is_some()
            {
                Exit::BadConfig
            } else {
                Exit::RuntimeFailure
            }
        }
    };
    exit.into()
}
