//! `rtdrive-controller`: the control loop as a daemon. See `docs/runtime.md`.

use clap::Parser;
use rtdrive_config::daemon::DaemonArgs;
use rtdrive_controller::run::{run, RunError};
use std::process::ExitCode;

/// The RT thread's small allocations (iceoryx2's per-loan `Rc`) come from a preallocated pool.
#[global_allocator]
static ALLOCATOR: rtdrive_rt::rt_alloc::RtAllocator = rtdrive_rt::rt_alloc::RtAllocator::new();

const EXIT_CODES: &str = "Exit codes: 0 run finished or stopped by a signal; 1 runtime failure; \
2 bad configuration or usage; 3 real-time requirement not met (require_realtime = true).";

/// The rtdrive control loop: reads robot states, runs the control law, publishes wheel commands.
#[derive(Debug, Parser)]
#[command(name = "rtdrive-controller", version, after_help = EXIT_CODES)]
struct Cli {
    #[command(flatten)]
    args: DaemonArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let config = match cli.args.load() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("rtdrive-controller: error: {e}");
            return ExitCode::from(2);
        }
    };
    match run(config) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e @ RunError::Realtime(_)) => {
            eprintln!("rtdrive-controller: error: {e}");
            ExitCode::from(3)
        }
        Err(e @ RunError::Mismatch) => {
            eprintln!("rtdrive-controller: error: {e}");
            ExitCode::from(2)
        }
        Err(e @ RunError::AlreadyRunning(_)) => {
            eprintln!("rtdrive-controller: error: {e}");
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("rtdrive-controller: error: {e}");
            ExitCode::from(1)
        }
    }
}
