//! # rtdrive-controller
//!
//! The controller daemon: the hard-rate loop that reads the newest robot state, runs the
//! configured control law and publishes the wheel command, over zero-copy iceoryx2 services.
//! The protocol is `docs/runtime.md`; this crate is only the wiring:
//!
//! * [`transport`] — the iceoryx2 ports of the real-time thread behind
//!   `rtdrive_loop::transport::ControllerTransport`. The cycle itself (drain, check, step, clamp,
//!   publish, record) is `rtdrive_loop::controller`, shared with the bench's socket loops.
//! * [`recorder`] — the non-real-time side: histograms, status publishing, logs, the CSV, the
//!   report files.
//! * [`mcap`] — the run's MCAP recording (`--record`), from the RT thread's cycle logs.
//! * [`run`] — starts both threads, applies the real-time settings, and ends cleanly on
//!   END_OF_RUN or a signal.
//!
//! The law itself is `rtdrive_control::Controller`, shared with the offline simulator.

/// One log line of the controller ([`rtdrive_edge::log`]): `log!("warning: …", …)`.
macro_rules! log {
    ($($arg:tt)*) => {
        rtdrive_edge::log::line("rtdrive-controller", format_args!($($arg)*))
    };
}
pub(crate) use log;

pub mod mcap;
pub mod recorder;
pub mod report;
pub mod run;
pub mod setpoints;
pub mod start;
pub mod transport;
