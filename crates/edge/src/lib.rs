//! # rtdrive-edge
//!
//! What every rtdrive binary shares at its edge, where the process meets the operating system:
//!
//! | module | what |
//! | --- | --- |
//! | [`args`] | the daemons' command line and the files it names |
//! | [`claim`] | one daemon per instance and role, and the clean-up after dead ones |
//! | [`shutdown`] | the flag SIGTERM/SIGINT/SIGHUP raise |
//! | [`systemd`] | readiness, status and the progress-gated watchdog of `Type=notify` units |
//! | [`exit`] | the one exit-code table of all binaries |
//! | [`files`] | atomic writes of reports, histograms and the calibration (`estimates.toml`) |
//! | [`runtime`] | the instance's runtime directory: the operator's last word, the controller's presence, the plant's latched fault |
//! | [`bins`] | finding rtdrive's other executables |
//!
//! # Why a crate of its own
//!
//! None of this is configuration or control: it is the part of a daemon that only makes sense in
//! a process. Keeping it apart leaves `rtdrive-config` to the scenario and service files, lets the
//! three binaries agree on exit codes and file handling by construction, and keeps `anyhow`-style
//! edge concerns out of the libraries below.
//!
//! ```
//! use rtdrive_edge::exit::Exit;
//! assert_eq!(Exit::BadConfig.code(), 2);
//! ```

pub mod args;
pub mod bins;
pub mod claim;
pub mod exit;
pub mod files;
pub mod log;
pub mod record;
pub mod runtime;
pub mod shutdown;
pub mod systemd;
pub mod test_hook;
