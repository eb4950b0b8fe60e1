//! The daemons' log lines: one line per event on stderr, which systemd sends to the journal.
//!
//! A line is `ROLE: MESSAGE`; a message that starts with `error` or `warning` has that severity,
//! any other is informational. When stderr is the journal (systemd sets `JOURNAL_STREAM` to the
//! device and inode of the stream it connected; the daemon checks that stderr is that stream),
//! each line is prefixed with its syslog level, `<3>` error, `<4>` warning, `<6>` info, which
//! journald strips and stores as the priority, so `journalctl -p warning` finds them. Nothing is
//! coloured. A line is written with one `write` so lines of two threads never interleave.

use std::io::Write;
use std::sync::OnceLock;

/// Syslog severity of a message, from its first word.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Severity {
    Error = 3,
    Warning = 4,
    Info = 6,
}

impl Severity {
    /// `error…` → error, `warning…` → warning, anything else → info.
    pub fn of(message: &str) -> Severity {
        if message.starts_with("error") {
            Severity::Error
        } else if message.starts_with("warning") {
            Severity::Warning
        } else {
            Severity::Info
        }
    }
}

/// Whether stderr is the stream `JOURNAL_STREAM` names (`DEVICE:INODE`).
fn stderr_is_journal() -> bool {
    static JOURNAL: OnceLock<bool> = OnceLock::new();
    *JOURNAL.get_or_init(|| {
        let Ok(v) = std::env::var("JOURNAL_STREAM") else {
            return false;
        };
        let Some((dev, ino)) = v.split_once(':') else {
            return false;
        };
        let (Ok(dev), Ok(ino)) = (dev.parse::<u64>(), ino.parse::<u64>()) else {
            return false;
        };
        // SAFETY: fstat writes into the zeroed struct; fd 2 is stderr.
        let mut st: libc::stat = unsafe { std::mem::zeroed() };
        (unsafe { libc::fstat(2, &mut st) } == 0) && st.st_dev == dev && st.st_ino == ino
    })
}

/// The line for `message` of `role` (empty: no role prefix), with the level prefix when
/// `journal`.
pub fn format_line(role: &str, message: &str, journal: bool) -> String {
    let mut line = String::with_capacity(role.len() + message.len() + 8);
    if journal {
        line.push_str(&format!("<{}>", Severity::of(message) as u8));
    }
    if !role.is_empty() {
        line.push_str(role);
        line.push_str(": ");
    }
    // One event, one line: a message with line breaks continues on the same line.
    line.push_str(&message.replace('\n', " | "));
    line.push('\n');
    line
}

/// Writes one log line of `role` (not from a real-time thread: it formats and allocates).
pub fn line(role: &str, args: std::fmt::Arguments<'_>) {
    let text = format_line(role, &args.to_string(), stderr_is_journal());
    let _ = std::io::stderr().lock().write_all(text.as_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn severity_comes_from_the_first_word_and_the_prefix_only_for_the_journal() {
        assert_eq!(
            format_line("rtdrive-plant", "warning: 3 late command(s)", true),
            "<4>rtdrive-plant: warning: 3 late command(s)\n"
        );
        assert_eq!(
            format_line("rtdrive-plant", "error: bus silent", true),
            "<3>rtdrive-plant: error: bus silent\n"
        );
        assert_eq!(
            format_line("rtdrive-controller", "cycle 5: first state", true),
            "<6>rtdrive-controller: cycle 5: first state\n"
        );
        assert_eq!(
            format_line("rtdrive-controller", "error: a\nb", false),
            "rtdrive-controller: error: a | b\n"
        );
    }
}
