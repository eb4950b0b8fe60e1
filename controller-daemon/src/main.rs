//! `rtdrive-controller`: the control loop as a daemon. See `docs/runtime.md`.

use clap::Parser;
use rtdrive_controller::run::{run, RunError};
use rtdrive_edge::args::DaemonArgs;
use rtdrive_edge::exit::{Exit, EXIT_CODES_HELP};
use std::process::ExitCode;

/// The RT thread's small allocations (iceoryx2's per-loan `Rc`) come from a preallocated pool.
#[global_allocator]
static ALLOCATOR: rtdrive_rt::rt_alloc::RtAllocator = rtdrive_rt::rt_alloc::RtAllocator::new();

/// The rtdrive control loop: reads robot states, runs the control law, publishes wheel commands.
#[derive(Debug, Parser)]
#[command(name = "rtdrive-controller", version, after_help = EXIT_CODES_HELP)]
struct Cli {
    #[command(flatten)]
    args: DaemonArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let config = match cli.args.load() {
        Ok(c) => c,
        Err(e) => {
            rtdrive_edge::log::line("rtdrive-controller", format_args!("error: {e}"));
            return Exit::BadConfig.into();
        }
    };
    let exit = match run(config) {
        Ok(()) => Exit::Success,
        Err(e) => {
            rtdrive_edge::log::line("rtdrive-controller", format_args!("error: {e}"));
            match e {
                RunError::Realtime(_) => Exit::RealtimeNotMet,
                RunError::OutputIncomplete(_) => Exit::OutputIncomplete,
                _ => Exit::RuntimeFailure,
            }
        }
    };
    exit.into()
}
