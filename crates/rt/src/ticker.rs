//! Absolute-deadline periodic timer on `CLOCK_MONOTONIC`.
//!
//! # Overview
//!
//! [`Ticker`] releases a control loop at `first_release + k * period` for
//! k = 0, 1, 2, … It sleeps with `clock_nanosleep(CLOCK_MONOTONIC,
//! TIMER_ABSTIME, …)` to the *planned* release time, so the schedule is
//! computed from the first release alone and never accumulates drift.
//!
//! # Why
//!
//! * **Absolute deadlines instead of relative sleeps.** A relative
//!   `sleep(period)` after each cycle adds the cycle's own run time plus the
//!   wake-up latency to every period, so the loop drifts and its rate depends
//!   on load. Sleeping *to* an absolute instant makes jitter non-cumulative.
//! * **Block, never spin.** On a kernel without `PREEMPT_RT`, busy-polling in
//!   a `SCHED_FIFO` thread trips RT throttling (the kernel takes the CPU away
//!   for ~50 ms per second). `clock_nanosleep` blocks in the kernel until
//!   the deadline, which is both cheaper and better for latency.
//! * **Skip and re-phase rather than burst.** If the loop fell behind by a
//!   period or more (a VM stall, a debugger, a page fault storm), firing all
//!   missed releases back to back would run the controller several times on
//!   the same stale input and overload the thread exactly when it is already
//!   late. Instead, [`Ticker::wait`] counts the missed releases in
//!   [`Release::skipped`] and sleeps to the next release that is still in the
//!   future, keeping the original phase (`planned = first + index * period`).
//!   A release that is late by *less* than one period is fired immediately and
//!   shows up as wake lateness instead.
//! * **Real-time safe.** [`Ticker::wait`] does no allocation and makes no
//!   system calls other than `clock_gettime` (vDSO) and `clock_nanosleep`.

use thiserror::Error;

const NANOS_PER_SEC: u64 = 1_000_000_000;

/// Reads `CLOCK_MONOTONIC` in nanoseconds.
///
/// This is a vDSO call on Linux (no kernel entry), does not allocate and is
/// safe to call from a real-time thread.
#[inline]
pub fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always
    // exists on Linux, so the call cannot fail with valid arguments.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    // CLOCK_MONOTONIC is never negative.
    (ts.tv_sec as u64)
        .saturating_mul(NANOS_PER_SEC)
        .saturating_add(ts.tv_nsec as u64)
}

/// CPU time the calling thread has used (user + system, `CLOCK_THREAD_CPUTIME_ID`), seconds;
/// `None` if the clock cannot be read.
pub fn thread_cpu_s() -> Option<f64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    (rc == 0).then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
}

/// Errors from constructing a [`Ticker`].
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TickerError {
    /// A zero period would release infinitely often.
    #[error("ticker period must be greater than zero")]
    ZeroPeriod,
    /// The release schedule would overflow the `u64` nanosecond clock.
    #[error("first release {first_release_ns} ns plus period {period_ns} ns overflows the clock")]
    Overflow {
        /// Requested period.
        period_ns: u64,
        /// Requested first release.
        first_release_ns: u64,
    },
}

/// One release of the periodic loop, as returned by [`Ticker::wait`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Release {
    /// Period number since the first release: `planned_ns ==
    /// first_release_ns + index * period_ns`. Skipped periods advance it too.
    pub index: u64,
    /// The planned (absolute, `CLOCK_MONOTONIC`) release time in ns.
    pub planned_ns: u64,
    /// When the thread actually ran after waking, in ns. Always `>=
    /// planned_ns`.
    pub actual_ns: u64,
    /// Number of releases that were skipped before this one because the loop
    /// fell behind by one period or more. 0 in normal operation.
    pub skipped: u64,
}

impl Release {
    /// Wake-up lateness: `actual_ns - planned_ns`.
    #[inline]
    pub fn lateness_ns(&self) -> u64 {
        self.actual_ns.saturating_sub(self.planned_ns)
    }
}

/// Absolute-deadline periodic timer. See the [module docs](self).
#[derive(Debug, Clone)]
pub struct Ticker {
    period_ns: u64,
    first_release_ns: u64,
    /// Index of the next release to hand out.
    next_index: u64,
    /// Planned time of the next release.
    next_ns: u64,
}

impl Ticker {
    /// Creates a ticker whose first release is at `first_release_ns`
    /// (`CLOCK_MONOTONIC`, see [`monotonic_now_ns`]) and which then releases
    /// every `period_ns`.
    pub fn new(period_ns: u64, first_release_ns: u64) -> Result<Self, TickerError> {
        if period_ns == 0 {
            return Err(TickerError::ZeroPeriod);
        }
        if first_release_ns.checked_add(period_ns).is_none() {
            return Err(TickerError::Overflow {
                period_ns,
                first_release_ns,
            });
        }
        Ok(Self {
            period_ns,
            first_release_ns,
            next_index: 0,
            next_ns: first_release_ns,
        })
    }

    /// Creates a ticker whose first release is one period from now.
    pub fn starting_now(period_ns: u64) -> Result<Self, TickerError> {
        let now = monotonic_now_ns();
        let first = now.checked_add(period_ns).ok_or(TickerError::Overflow {
            period_ns,
            first_release_ns: now,
        })?;
        Self::new(period_ns, first)
    }

    /// The period in ns.
    #[inline]
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The first planned release in ns.
    #[inline]
    pub fn first_release_ns(&self) -> u64 {
        self.first_release_ns
    }

    /// The planned time of the release the next [`wait`](Self::wait) will
    /// aim for (before any skipping).
    #[inline]
    pub fn next_release_ns(&self) -> u64 {
        self.next_ns
    }

    /// The index the next release will have (before any skipping).
    #[inline]
    pub fn next_index(&self) -> u64 {
        self.next_index
    }

    /// Sleeps until the next planned release and returns it.
    ///
    /// * If the release is still in the future, blocks in
    ///   `clock_nanosleep(TIMER_ABSTIME)` (retrying on `EINTR`).
    /// * If it is in the past by less than one period, returns immediately
    ///   (the delay shows up as lateness).
    /// * If it is in the past by one period or more, every release that is
    ///   already due is skipped (counted in [`Release::skipped`]) and the
    ///   ticker sleeps to the first release that is still in the future.
    ///
    /// Never allocates; only calls `clock_gettime` and `clock_nanosleep`.
    pub fn wait(&mut self) -> Release {
        let now = monotonic_now_ns();
        let mut skipped = 0u64;
        let behind = now.saturating_sub(self.next_ns);
        if behind >= self.period_ns {
            // Releases next, next+P, …, next+(behind/P)*P are all <= now.
            skipped = behind / self.period_ns + 1;
            self.advance(skipped);
        }
        let planned = self.next_ns;
        let index = self.next_index;
        let actual = if planned > now {
            sleep_until(planned)
        } else {
            now
        };
        self.advance(1);
        Release {
            index,
            planned_ns: planned,
            actual_ns: actual,
            skipped,
        }
    }

    #[inline]
    fn advance(&mut self, periods: u64) {
        self.next_index = self.next_index.saturating_add(periods);
        self.next_ns = self
            .next_ns
            .saturating_add(periods.saturating_mul(self.period_ns));
    }
}

/// Blocks until `CLOCK_MONOTONIC >= deadline_ns`, returns the time read after
/// waking.
fn sleep_until(deadline_ns: u64) -> u64 {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / NANOS_PER_SEC) as libc::time_t,
        tv_nsec: (deadline_ns % NANOS_PER_SEC) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec, the remaining-time pointer may be
        // null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        let now = monotonic_now_ns();
        if now >= deadline_ns {
            return now;
        }
        if rc != 0 && rc != libc::EINTR {
            // Cannot happen with a normalised timespec on CLOCK_MONOTONIC;
            // fall back to a relative sleep so we still never return early
            // and never spin.
            std::thread::sleep(std::time::Duration::from_nanos(deadline_ns - now));
        }
        // EINTR (or a spurious early return): sleep again to the same
        // absolute deadline.
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_period_is_rejected() {
        assert_eq!(Ticker::new(0, 0).unwrap_err(), TickerError::ZeroPeriod);
        assert!(matches!(
            Ticker::new(10, u64::MAX - 5),
            Err(TickerError::Overflow { .. })
        ));
    }

    #[test]
    fn releases_in_the_past_are_skipped_with_phase_kept() {
        // First release long in the past: the first wait must skip and keep
        // the phase `first + index * period`.
        let period = 100_000;
        let first = monotonic_now_ns().saturating_sub(10 * period);
        let mut t = Ticker::new(period, first).unwrap();
        let r = t.wait();
        assert!(r.skipped >= 10);
        assert_eq!(r.index, r.skipped);
        assert_eq!(r.planned_ns, first + r.index * period);
        assert!(r.actual_ns >= r.planned_ns);
    }

    #[test]
    fn monotonic_clock_advances() {
        let a = monotonic_now_ns();
        let b = monotonic_now_ns();
        assert!(b >= a);
        assert!(a > 0);
    }
}
