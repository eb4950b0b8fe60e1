//! `rtdrive-bench-peer`: one measuring process of `rtdrive bench` (timer baseline, a side of the
//! comparison loop, or an end of a ping-pong). The harness starts it; see
//! `rtdrive_benches::peer` for the roles and the files each writes.

use clap::Parser;
use rtdrive_benches::peer::{run, PeerArgs, PeerError};
use std::process::ExitCode;

fn main() -> ExitCode {
    let args = PeerArgs::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e @ PeerError::Usage(_)) => {
            eprintln!("rtdrive-bench-peer: error: {e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("rtdrive-bench-peer ({:?}): error: {e}", args.role);
            ExitCode::from(1)
        }
    }
}
