//! A precise end for the listen window: a POSIX timer that signals the loop thread.
//!
//! # Why this exists
//!
//! Between ticks the plant blocks in `Listener::wait_timeout` on the command event so that it can
//! timestamp each command as it arrives. iceoryx2 0.10 implements that wait as a `recv` on a unix
//! datagram socket with `SO_RCVTIMEO`, and the kernel runs socket timeouts on the jiffy clock:
//! with `CONFIG_HZ=250` (this VM) *any* timeout below 4 ms sleeps 4–12 ms (measured: a 50 µs
//! timeout returns after ≈ 8 ms). Ending the window by the timeout would miss the next tick by
//! several periods.
//!
//! So the window is ended by a signal instead: [`TickAlarm`] is a `CLOCK_MONOTONIC` POSIX timer
//! (`timer_create` with `SIGEV_THREAD_ID`, so only the loop thread is signalled) armed at an
//! absolute time shortly before the tick. Its signal has a no-op handler installed *without*
//! `SA_RESTART`; a socket `recv` with a timeout is never restarted anyway (signal(7)), so the wait
//! returns `WaitError::Interrupted` on time (hrtimer precision: measured 20–70 µs late at p99, the
//! same as `clock_nanosleep`). The [`Ticker`](rtdrive_rt::Ticker) then sleeps the last few µs to
//! the tick itself, so wake lateness is still the ticker's.
//!
//! The timer re-fires every `repeat_ns` after its first expiry until disarmed: if the signal
//! lands in the instant between the loop's "is there time left" check and the `recv` (the
//! classic lost-wake-up race, which no iceoryx2 call lets us close), the next expiry ends the
//! wait instead of the jiffy timeout.
//!
//! Arming and disarming are one `timer_settime` each; no allocation.

use std::io;
use std::sync::OnceLock;

/// Offset of the alarm's signal above `SIGRTMIN` (glibc reserves the first two RT signals
/// internally and shifts `SIGRTMIN` past them).
pub const SIGNAL_OFFSET: i32 = 4;

extern "C" fn on_alarm(_: libc::c_int) {}

/// The signal number of the alarm.
pub fn alarm_signal() -> i32 {
    libc::SIGRTMIN() + SIGNAL_OFFSET
}

fn install_handler() -> io::Result<()> {
    static INSTALLED: OnceLock<i32> = OnceLock::new();
    let errno = *INSTALLED.get_or_init(|| {
        // SAFETY: a zeroed sigaction is valid; the handler is async-signal-safe (does
        // nothing); no SA_RESTART so blocking calls return EINTR.
        let rc = unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_alarm as extern "C" fn(libc::c_int) as usize;
            sa.sa_flags = 0;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(alarm_signal(), &sa, std::ptr::null_mut())
        };
        if rc == 0 {
            0
        } else {
            io::Error::last_os_error()
                .raw_os_error()
                .unwrap_or(libc::EINVAL)
        }
    });
    match errno {
        0 => Ok(()),
        e => Err(io::Error::from_raw_os_error(e)),
    }
}

fn timespec(ns: u64) -> libc::timespec {
    libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    }
}

/// A POSIX timer that interrupts blocking calls of the thread that created it.
///
/// Not `Send`: it signals the thread it was created on.
#[derive(Debug)]
pub struct TickAlarm {
    timer: libc::timer_t,
    armed: bool,
}

impl TickAlarm {
    /// Creates a disarmed alarm aimed at the calling thread.
    pub fn for_current_thread() -> io::Result<Self> {
        install_handler()?;
        // SAFETY: sigevent is plain data (zeroed = valid); gettid names the calling thread;
        // `timer` is a valid out-pointer.
        let timer = unsafe {
            let mut sev: libc::sigevent = std::mem::zeroed();
            sev.sigev_notify = libc::SIGEV_THREAD_ID;
            sev.sigev_signo = alarm_signal();
            sev.sigev_notify_thread_id = libc::gettid();
            let mut timer: libc::timer_t = std::ptr::null_mut();
            if libc::timer_create(libc::CLOCK_MONOTONIC, &mut sev, &mut timer) != 0 {
                return Err(io::Error::last_os_error());
            }
            timer
        };
        Ok(TickAlarm {
            timer,
            armed: false,
        })
    }

    /// Fires at `at_ns` (`CLOCK_MONOTONIC`, absolute), then every `repeat_ns` until
    /// [`disarm`](Self::disarm)ed (0: once).
    pub fn arm(&mut self, at_ns: u64, repeat_ns: u64) -> io::Result<()> {
        let spec = libc::itimerspec {
            it_interval: timespec(repeat_ns),
            it_value: timespec(at_ns.max(1)),
        };
        // SAFETY: valid timer and itimerspec; old value not wanted.
        let rc = unsafe {
            libc::timer_settime(self.timer, libc::TIMER_ABSTIME, &spec, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(io::Error::last_os_error());
        }
        self.armed = true;
        Ok(())
    }

    /// Stops the timer (no-op when not armed).
    pub fn disarm(&mut self) {
        if !self.armed {
            return;
        }
        let spec = libc::itimerspec {
            it_interval: timespec(0),
            it_value: timespec(0),
        };
        // SAFETY: valid timer; a zero it_value disarms. Cannot fail with valid arguments.
        unsafe {
            libc::timer_settime(self.timer, 0, &spec, std::ptr::null_mut());
        }
        self.armed = false;
    }
}

impl Drop for TickAlarm {
    fn drop(&mut self) {
        // SAFETY: the timer was created by timer_create and is deleted once.
        unsafe {
            libc::timer_delete(self.timer);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rtdrive_rt::monotonic_now_ns;

    #[test]
    fn interrupts_a_blocking_sleep_of_this_thread() {
        let mut alarm = TickAlarm::for_current_thread().unwrap();
        let start = monotonic_now_ns();
        alarm.arm(start + 2_000_000, 1_000_000).unwrap();
        // A relative nanosleep returns EINTR on the signal.
        let ts = timespec(2_000_000_000);
        let mut rem = timespec(0);
        // SAFETY: valid pointers.
        let rc = unsafe { libc::nanosleep(&ts, &mut rem) };
        let elapsed = monotonic_now_ns() - start;
        alarm.disarm();
        assert_eq!(rc, -1);
        assert!(elapsed >= 2_000_000);
        assert!(
            elapsed < 1_000_000_000,
            "interrupted long before 2 s: {elapsed} ns"
        );
    }
}
