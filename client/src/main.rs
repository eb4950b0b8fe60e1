//! `rtdrive`: the command-line client of rtdrive.
//!
//! This file only parses the command line, dispatches to a subcommand module and turns the result
//! into an exit code; each subcommand lives in its own module so later ones (`run`, `demo`,
//! `status`, `goal`, `stop`, `bench`) slot in beside `sim`.
//!
//! Exit codes (also in `rtdrive --help`):
//!
//! | code | meaning |
//! | ---- | ------- |
//! | 0 | success |
//! | 1 | runtime failure, including a simulation that diverged |
//! | 2 | bad configuration or usage (including command-line errors) |
//! | 3 | reserved: a real-time requirement was not met |

mod plot;
mod report;
mod sim;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

const EXIT_CODES_HELP: &str = "\
Exit codes:
  0  success
  1  runtime failure, including a simulation that diverged
  2  bad configuration or usage
  3  reserved: a real-time requirement was not met";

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
}

/// How a command that ran to its end went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Success,
    /// The run finished but failed (e.g. diverged); the command has already said why.
    Failed,
}

/// Exit codes; see the module documentation.
mod exit {
    pub const RUNTIME_FAILURE: u8 = 1;
    pub const BAD_CONFIG: u8 = 2;
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(args) => sim::run(&args),
    };
    match result {
        Ok(Outcome::Success) => ExitCode::SUCCESS,
        Ok(Outcome::Failed) => ExitCode::from(exit::RUNTIME_FAILURE),
        Err(err) => {
            eprintln!("error: {err:#}");
            if err.downcast_ref::<rtdrive_config::ConfigError>().is_some() {
                ExitCode::from(exit::BAD_CONFIG)
            } else {
                ExitCode::from(exit::RUNTIME_FAILURE)
            }
        }
    }
}
