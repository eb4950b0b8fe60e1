//! The exit codes of every rtdrive binary, defined once.
//!
//! | code | [`Exit`] | meaning |
//! | --- | --- | --- |
//! | 0 | [`Exit::Success`] | finished, or stopped by a signal (SIGTERM/SIGINT/SIGHUP) |
//! | 1 | [`Exit::RuntimeFailure`] | a fault at run time, including a simulation that diverged |
//! | 2 | [`Exit::BadConfig`] | bad configuration or usage (the message names file, key, range) |
//! | 3 | [`Exit::RealtimeNotMet`] | `require_realtime = true` and a real-time setting failed |
//! | 4 | [`Exit::Fault`] | a fault latched and ended the daemon (the plant: a drive fault, a lost bus); started again it comes up faulted, drives off, until `rtdrive reset` |
//! | 5 | [`Exit::OutputIncomplete`] | the run went on to its end, but an output is incomplete (a full disk, a recording error) |
//!
//! Scripts and systemd units branch on these: the units restart a daemon on 1 and 4 (a restart
//! can help, and motion still needs an operator), never on 2, 3 or 5
//! (`RestartPreventExitStatus=2 3 5`: a restart cannot fix a configuration, a machine, or a
//! full disk, and would start the run again), so the three binaries must agree.

/// How a binary ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Exit {
    /// 0: finished, or stopped by a signal.
    Success = 0,
    /// 1: a runtime failure.
    RuntimeFailure = 1,
    /// 2: bad configuration or usage.
    BadConfig = 2,
    /// 3: a real-time requirement was not met.
    RealtimeNotMet = 3,
    /// 4: a latched fault ended the daemon.
    Fault = 4,
    /// 5: the run ended, with an incomplete output.
    OutputIncomplete = 5,
}

/// The table above, for `--help`.
pub const EXIT_CODES_HELP: &str = "\
Exit codes:
  0  success (finished, or stopped by SIGTERM/SIGINT/SIGHUP)
  1  runtime failure, including a simulation that diverged
  2  bad configuration or usage
  3  a real-time requirement was not met (require_realtime = true)
  4  a latched fault ended the daemon (started again: faulted, until `rtdrive reset`)
  5  the run ended, but an output is incomplete (e.g. a full disk)";

impl Exit {
    /// The process exit code.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The `Exit` of a child's exit code, if it is one of ours.
    pub fn from_code(code: i32) -> Option<Exit> {
        match code {
            0 => Some(Exit::Success),
            1 => Some(Exit::RuntimeFailure),
            2 => Some(Exit::BadConfig),
            3 => Some(Exit::RealtimeNotMet),
            4 => Some(Exit::Fault),
            5 => Some(Exit::OutputIncomplete),
            _ => None,
        }
    }
}

impl From<Exit> for std::process::ExitCode {
    fn from(e: Exit) -> Self {
        std::process::ExitCode::from(e.code())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip_and_match_the_help() {
        for e in [
            Exit::Success,
            Exit::RuntimeFailure,
            Exit::BadConfig,
            Exit::RealtimeNotMet,
            Exit::Fault,
            Exit::OutputIncomplete,
        ] {
            assert_eq!(Exit::from_code(i32::from(e.code())), Some(e));
            assert!(EXIT_CODES_HELP.contains(&format!("  {}  ", e.code())));
        }
        assert_eq!(Exit::from_code(7), None);
        assert_eq!(Exit::from_code(6), None);
    }
}
