//! Whether the host ran this test: the tests that drive a wire-level emulator in wall-clock time
//! depend on the host scheduling the emulator's ordinary threads, and on a shared VM the host
//! sometimes does not (for tens of seconds at a time the emulator's bus answered at a sixth of
//! its rate, both real-time daemons missed periods by the hundred, and one stall lasted 77 ms).
//! No code of the product can cause or cure that, but it fails those tests like a defect would.
//!
//! [`HostWatch`] measures it independently of the code under test: a probe thread of this
//! process that sleeps 1 ms at a time and counts each wake-up [`PROBE_GAP`] or more late, and
//! the hypervisor's steal time from `/proc/stat` over the same interval. [`retry_if_disturbed`]
//! repeats a failed attempt only when that measurement shows the host was disturbed while it
//! ran, at most [`ATTEMPTS`] in all, printing every failed attempt with its measurement; a
//! failure on an undisturbed host, or of the last attempt, fails the test as it is.
//!
//! Why a probe gap says "the host": the product's real-time threads each use a small share of
//! one core and sleep between cycles, so an ordinary thread waits behind them microseconds, not
//! 20 ms; a real-time thread that spun would keep failing every attempt (and the kernel would
//! log its throttling), so it is not hidden by a repeat.

use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A probe wake-up this much later than its 1 ms sleep counts as a host disturbance.
pub const PROBE_GAP: Duration = Duration::from_millis(20);

/// Steal time at or above this share of all CPUs' time over an attempt counts as disturbed.
pub const STEAL_PCT: f64 = 5.0;

/// Attempts [`retry_if_disturbed`] makes at most.
pub const ATTEMPTS: u32 = 3;

/// Before a repeat, [`retry_if_disturbed`] waits for this long an undisturbed stretch...
pub const QUIET_STRETCH: Duration = Duration::from_secs(5);

/// ...for at most this long, then repeats anyway.
pub const QUIET_WAIT_MAX: Duration = Duration::from_secs(120);

/// CPU time of all CPUs from `/proc/stat` (USER_HZ ticks): the total and the steal.
fn cpu_ticks() -> Option<(u64, u64)> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let line = stat.lines().find(|l| l.starts_with("cpu "))?;
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|f| f.parse().ok())
        .collect();
    // user nice system idle iowait irq softirq steal (guest time is inside user).
    let total = v.iter().take(8).sum();
    Some((total, *v.get(7)?))
}

#[derive(Default)]
struct Probe {
    gaps: AtomicU64,
    longest_ns: AtomicU64,
}

/// The probe thread and the `/proc/stat` reading at its start.
pub struct HostWatch {
    stop: Arc<AtomicBool>,
    probe: Arc<Probe>,
    thread: Option<std::thread::JoinHandle<()>>,
    start_ticks: Option<(u64, u64)>,
}

/// What the host did during a [`HostWatch`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HostReport {
    /// Probe wake-ups [`PROBE_GAP`] or more late.
    pub probe_gaps: u64,
    /// The latest probe wake-up, past its sleep.
    pub longest_gap: Duration,
    /// Steal time as a share of all CPUs' time, %; `None` without `/proc/stat`.
    pub steal_pct: Option<f64>,
}

impl HostReport {
    /// The host stopped running this process for [`PROBE_GAP`] or more, or stole
    /// [`STEAL_PCT`] or more of the CPUs.
    pub fn disturbed(&self) -> bool {
        self.probe_gaps > 0 || self.steal_pct.is_some_and(|s| s >= STEAL_PCT)
    }
}

impl std::fmt::Display for HostReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} probe wake-up(s) {} ms or more late (latest {:.1} ms), steal ",
            self.probe_gaps,
            PROBE_GAP.as_millis(),
            self.longest_gap.as_secs_f64() * 1e3
        )?;
        match self.steal_pct {
            Some(s) => write!(f, "{s:.1} % of the CPUs"),
            None => write!(f, "not measured (under a tick)"),
        }
    }
}

impl HostWatch {
    /// Starts the probe.
    pub fn start() -> HostWatch {
        let stop = Arc::new(AtomicBool::new(false));
        let probe = Arc::new(Probe::default());
        let (s, p) = (stop.clone(), probe.clone());
        let thread = std::thread::Builder::new()
            .name("host-probe".into())
            .spawn(move || {
                let nap = Duration::from_millis(1);
                while !s.load(Ordering::Relaxed) {
                    let before = Instant::now();
                    std::thread::sleep(nap);
                    let late = before.elapsed().saturating_sub(nap);
                    if late >= PROBE_GAP {
                        p.gaps.fetch_add(1, Ordering::Relaxed);
                    }
                    p.longest_ns
                        .fetch_max(late.as_nanos() as u64, Ordering::Relaxed);
                }
            })
            .expect("the host probe thread");
        HostWatch {
            stop,
            probe,
            thread: Some(thread),
            start_ticks: cpu_ticks(),
        }
    }

    /// Stops the probe and says what it saw.
    pub fn finish(mut self) -> HostReport {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let steal_pct = match (self.start_ticks, cpu_ticks()) {
            (Some((t0, s0)), Some((t1, s1))) if t1 > t0 => {
                Some(100.0 * s1.saturating_sub(s0) as f64 / (t1 - t0) as f64)
            }
            _ => None,
        };
        HostReport {
            probe_gaps: self.probe.gaps.load(Ordering::Relaxed),
            longest_gap: Duration::from_nanos(self.probe.longest_ns.load(Ordering::Relaxed)),
            steal_pct,
        }
    }
}

impl Drop for HostWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Runs `attempt` under a [`HostWatch`], and again (up to [`ATTEMPTS`] in all) when it panicked
/// while the host was [disturbed](HostReport::disturbed). Every attempt's host report is
/// printed; a repeat, and the outcome of a repeated test, go to stderr directly, past the test
/// harness's capture, so a passing test's repeats are in the log too. A panic on an undisturbed
/// host, or in the last attempt, is the test's.
pub fn retry_if_disturbed<T>(name: &str, attempt: impl FnMut() -> T) -> T {
    retry_when(name, HostReport::disturbed, attempt)
}

/// [`retry_if_disturbed`] with the judgement of a host report given (its self-tests judge a
/// host undisturbed whatever it did: a steal tick in a 1 ms attempt reads as 50 %).
fn retry_when<T>(
    name: &str,
    disturbed: impl Fn(&HostReport) -> bool,
    mut attempt: impl FnMut() -> T,
) -> T {
    for n in 1..=ATTEMPTS {
        let watch = HostWatch::start();
        let outcome = catch_unwind(AssertUnwindSafe(&mut attempt));
        let host = watch.finish();
        match outcome {
            Ok(value) => {
                let line = format!("{name}: attempt {n} passed; host: {host}");
                if n == 1 {
                    println!("{line}");
                } else {
                    uncaptured(&line);
                }
                return value;
            }
            Err(panic) if disturbed(&host) && n < ATTEMPTS => {
                drop(panic);
                let (waited, quiet) = wait_for_quiet();
                uncaptured(&format!(
                    "{name}: attempt {n} failed while the host was disturbed ({host}); repeating \
                     after {:.1} s{}",
                    waited.as_secs_f64(),
                    if quiet {
                        " of waiting for a quiet stretch"
                    } else {
                        ", the host still disturbed"
                    }
                ));
            }
            Err(panic) => {
                uncaptured(&format!("{name}: attempt {n} failed; host: {host}"));
                resume_unwind(panic);
            }
        }
    }
    unreachable!("the last attempt returns or panics")
}

/// A line on stderr that the test harness does not capture.
fn uncaptured(line: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "host: {line}");
}

/// Waits until the host was undisturbed for [`QUIET_STRETCH`], or [`QUIET_WAIT_MAX`] passed:
/// how long it waited and whether the stretch came.
fn wait_for_quiet() -> (Duration, bool) {
    let start = Instant::now();
    while start.elapsed() < QUIET_WAIT_MAX {
        let watch = HostWatch::start();
        std::thread::sleep(QUIET_STRETCH);
        if !watch.finish().disturbed() {
            return (start.elapsed(), true);
        }
    }
    (start.elapsed(), false)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    /// One at a time: the stall one stops the whole process.
    static SERIAL: Mutex<()> = Mutex::new(());

    #[test]
    fn a_failure_on_an_undisturbed_host_is_not_repeated() {
        let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
        let mut calls = 0;
        let r = catch_unwind(AssertUnwindSafe(|| {
            retry_when(
                "self-test, a defect on a quiet host",
                |_| false,
                || {
                    calls += 1;
                    panic!("a defect");
                },
            )
        }));
        assert!(r.is_err());
        assert_eq!(calls, 1);
    }

    #[test]
    fn an_attempt_during_which_the_process_was_not_run_is_repeated() {
        let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
        let mut calls = 0;
        let value = retry_if_disturbed("self-test, an attempt stopped for 100 ms", || {
            calls += 1;
            if calls == 1 {
                stop_this_process_for_100_ms();
                panic!("failed while stopped");
            }
            calls
        });
        assert_eq!(value, 2);
    }

    /// A child SIGSTOPs this process and SIGCONTs it 100 ms later: none of its threads, the
    /// probe included, runs meanwhile, as in a stall of the host.
    fn stop_this_process_for_100_ms() {
        let pid = std::process::id();
        let mut child = std::process::Command::new("sh")
            .args([
                "-c",
                &format!("kill -STOP {pid}; sleep 0.1; kill -CONT {pid}"),
            ])
            .spawn()
            .expect("sh");
        let _ = child.wait();
    }

    #[test]
    fn a_report_is_disturbed_by_one_probe_gap_or_steal_at_the_bound() {
        let quiet = HostReport {
            probe_gaps: 0,
            longest_gap: Duration::from_micros(300),
            steal_pct: Some(1.0),
        };
        assert!(!quiet.disturbed());
        assert!(HostReport {
            steal_pct: Some(STEAL_PCT),
            ..quiet
        }
        .disturbed());
        assert!(HostReport {
            probe_gaps: 1,
            ..quiet
        }
        .disturbed());
    }
}
