//! [`FakeSystemd`]: a test that plays systemd for a `Type=notify` daemon.
//!
//! It binds the `NOTIFY_SOCKET` datagram socket, gives the daemon `WATCHDOG_USEC` and the stall
//! hook's variable, and plays one schedule: run, stall the real-time thread alone (SIGUSR2 with
//! `RTDRIVE_TEST_STALL_MS`), run again, SIGTERM. Then [`FakeSystemd::assert_protocol`] checks
//! what the daemon said: `READY=1` once, after its loop ran; `WATCHDOG=1` at twice the rate the
//! watchdog needs, none while the loop was stalled, again after it; `STOPPING=1` after SIGTERM.
//! The controller and the plant are held to the same checks.

use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::process::ExitStatus;
use std::time::{Duration, Instant};

/// `WATCHDOG_USEC` the daemon is given: pets are due every 200 ms.
pub const WATCHDOG_USEC: u64 = 400_000;
/// How long the real-time thread is stalled.
pub const STALL_MS: u64 = 1500;
/// How long the daemon runs after `READY=1` before the stall, and again after it.
const RUN: Duration = Duration::from_millis(1500);

/// The socket and what came on it, with the time since [`FakeSystemd::bind`].
pub struct FakeSystemd {
    path: PathBuf,
    socket: UnixDatagram,
    start: Instant,
    /// Every datagram, with its arrival time.
    pub messages: Vec<(Duration, String)>,
}

/// When the schedule stalled and stopped the daemon.
#[derive(Debug, Clone, Copy)]
pub struct Played {
    /// SIGUSR2 sent.
    pub stalled_at: Duration,
    /// SIGTERM sent.
    pub terminated_at: Duration,
}

impl FakeSystemd {
    /// Binds a socket of this test (`tag`, pid) in the temp directory.
    pub fn bind(tag: &str) -> FakeSystemd {
        let path =
            std::env::temp_dir().join(format!("rtdrive-notify-{tag}-{}.sock", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let socket = UnixDatagram::bind(&path).unwrap();
        socket.set_nonblocking(true).unwrap();
        FakeSystemd {
            path,
            socket,
            start: Instant::now(),
            messages: Vec::new(),
        }
    }

    /// The environment the daemon needs: `NOTIFY_SOCKET`, `WATCHDOG_USEC` (no `WATCHDOG_PID`:
    /// sd-notify then accepts it for the daemon's own pid) and the armed stall hook.
    pub fn env(&self) -> Vec<(String, String)> {
        vec![
            ("NOTIFY_SOCKET".into(), self.path.to_str().unwrap().into()),
            ("WATCHDOG_USEC".into(), WATCHDOG_USEC.to_string()),
            ("RTDRIVE_TEST_STALL_MS".into(), STALL_MS.to_string()),
        ]
    }

    /// Takes what has come on the socket.
    pub fn poll(&mut self) {
        let mut buf = [0u8; 4096];
        while let Ok(n) = self.socket.recv(&mut buf) {
            self.messages.push((
                self.start.elapsed(),
                String::from_utf8_lossy(&buf[..n]).into_owned(),
            ));
        }
    }

    /// Whether `READY=1` has come.
    pub fn ready(&self) -> bool {
        !self.at("READY=1").is_empty()
    }

    /// Plays the schedule on the daemon `pid`: calls `step` about every millisecond (with `true`
    /// until SIGTERM is sent), which does the test's own part and returns the daemon's exit
    /// status once it has ended; asserts it exits 0.
    pub fn play(
        &mut self,
        pid: u32,
        mut step: impl FnMut(&Self, bool) -> Option<ExitStatus>,
    ) -> Played {
        let signal = |sig| {
            // SAFETY: kill(2) on the daemon's pid.
            assert_eq!(unsafe { libc::kill(pid as i32, sig) }, 0);
        };
        let mut stalled_at = None;
        let mut terminated_at = None;
        loop {
            let now = self.start.elapsed();
            assert!(
                now < Duration::from_secs(30),
                "no exit: {:?}",
                self.messages
            );
            self.poll();
            if let Some(status) = step(self, terminated_at.is_none()) {
                assert!(status.success(), "{status}");
                break;
            }
            // RUN counts from READY, not from the spawn: a slow start must not shorten it.
            let ready_at = self.at("READY=1").first().copied();
            if stalled_at.is_none() && ready_at.is_some_and(|r| now > r + RUN) {
                signal(libc::SIGUSR2);
                stalled_at = Some(now);
            }
            if let (Some(s), None) = (stalled_at, terminated_at) {
                if now > s + Duration::from_millis(STALL_MS) + RUN {
                    signal(libc::SIGTERM);
                    terminated_at = Some(now);
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        self.poll();
        Played {
            stalled_at: stalled_at.expect("the daemon became ready"),
            terminated_at: terminated_at.expect("the daemon ran to SIGTERM"),
        }
    }

    /// Arrival times of the datagrams that have the line `what`.
    pub fn at(&self, what: &str) -> Vec<Duration> {
        self.messages
            .iter()
            .filter(|(_, m)| m.lines().any(|l| l == what))
            .map(|(t, _)| *t)
            .collect()
    }

    /// Checks the protocol (see the module docs) against the schedule `played`.
    pub fn assert_protocol(&self, played: Played) {
        let messages = &self.messages;
        let ready = self.at("READY=1");
        assert_eq!(ready.len(), 1, "{messages:?}");
        let pets = self.at("WATCHDOG=1");
        let stall_end = played.stalled_at + Duration::from_millis(STALL_MS);
        // Before the stall: every WATCHDOG_USEC / 2 from READY (one late pet allowed).
        let before = pets
            .iter()
            .filter(|t| **t > ready[0] && **t < played.stalled_at)
            .count();
        let expected = (played.stalled_at - ready[0]).as_micros() as u64 / (WATCHDOG_USEC / 2);
        assert!(
            before as u64 + 1 >= expected && expected >= 3,
            "{before} pets before the stall, {expected} due: {messages:?}"
        );
        // While the loop alone is stalled: none. A pet the loop earned before the stall may come
        // up to a pet interval and a notifier poll late, and is stamped when this test polls:
        // the first WATCHDOG_USEC (two pet intervals) are left out, 1.1 s are checked.
        let grace = Duration::from_micros(WATCHDOG_USEC);
        let during = pets
            .iter()
            .filter(|t| **t > played.stalled_at + grace && **t < stall_end)
            .count();
        assert_eq!(during, 0, "pets while the loop was stalled: {messages:?}");
        let after = pets
            .iter()
            .filter(|t| **t > stall_end && **t < played.terminated_at)
            .count();
        assert!(after >= 3, "{after} pets after the stall: {messages:?}");
        let stopping = self.at("STOPPING=1");
        assert_eq!(stopping.len(), 1, "{messages:?}");
        assert!(stopping[0] >= played.terminated_at, "{messages:?}");
    }
}

impl Drop for FakeSystemd {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}
