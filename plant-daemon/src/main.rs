//! `rtdrive-plant`: the plant daemon. See the crate docs of `rtdrive_plant` and
//! `docs/runtime.md`.
//!
//! Exit codes: 0 ok (run finished or stopped by a signal), 1 runtime failure, 2 bad
//! configuration or usage, 3 real-time requirement not met.

use std::process::ExitCode;

use clap::Parser;
use rtdrive_config::ConfigError;
use rtdrive_edge::args::DaemonArgs;
use rtdrive_plant::app::{self, Exit};

/// The loop thread's small allocations (iceoryx2's per-loan `Rc`) come from a preallocated pool.
#[global_allocator]
static ALLOCATOR: rtdrive_rt::rt_alloc::RtAllocator = rtdrive_rt::rt_alloc::RtAllocator::new();

/// The rtdrive plant daemon: simulated robot (or hardware bridge) of the real-time loop.
#[derive(Debug, Parser)]
#[command(name = "rtdrive-plant", version, after_help = rtdrive_edge::exit::EXIT_CODES_HELP)]
struct Cli {
    #[command(flatten)]
    daemon: DaemonArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let exit = match app::run(&cli.daemon) {
        Ok(exit) => exit,
        Err(e) => {
            rtdrive_edge::log::line("", format_args!("error: {e:#}"));
            if e.downcast_ref::<ConfigError>().is_some() {
                Exit::BadConfig
            } else {
                Exit::RuntimeFailure
            }
        }
    };
    exit.into()
}
