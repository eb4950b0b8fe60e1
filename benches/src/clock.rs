//! Time helpers shared by the peers: the `CLOCK_MONOTONIC` grid and absolute sleeps.
//!
//! Every process of a stage is given the same absolute start instant (`--start-ns`) and derives
//! its schedule from the grid `k · period` of `CLOCK_MONOTONIC`, exactly like the product's
//! daemons (`docs/runtime.md`, "Time base"): the plant ticks on grid points, the controller
//! releases a fixed offset after them. Two processes thus agree on every tick without talking,
//! and a peer whose start-up ran late simply skips the ticks it missed.

pub use rtdrive_rt::monotonic_now_ns;

const NANOS_PER_SEC: u64 = 1_000_000_000;

/// The first grid point `k · period_ns` at or after `t_ns`.
pub fn grid_at_or_after(t_ns: u64, period_ns: u64) -> u64 {
    assert!(period_ns > 0, "period must be positive");
    t_ns.div_ceil(period_ns).saturating_mul(period_ns)
}

/// Sleeps with `clock_nanosleep(TIMER_ABSTIME)` until `deadline_ns`; returns at once if it
/// has passed.
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / NANOS_PER_SEC) as libc::time_t,
        tv_nsec: (deadline_ns % NANOS_PER_SEC) as libc::c_long,
    };
    while monotonic_now_ns() < deadline_ns {
        // SAFETY: a valid timespec; the remaining-time pointer may be null with TIMER_ABSTIME.
        unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            );
        }
    }
}

/// `round(1e9 / rate_hz)`, the product's period (`docs/runtime.md`).
pub fn period_ns(rate_hz: f64) -> u64 {
    (1e9 / rate_hz).round() as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_rounds_up_to_period_multiples() {
        assert_eq!(grid_at_or_after(0, 1000), 0);
        assert_eq!(grid_at_or_after(1, 1000), 1000);
        assert_eq!(grid_at_or_after(1000, 1000), 1000);
        assert_eq!(grid_at_or_after(1001, 1000), 2000);
        assert_eq!(period_ns(1000.0), 1_000_000);
        assert_eq!(period_ns(3000.0), 333_333);
    }

    #[test]
    fn sleeping_to_the_past_returns() {
        sleep_until(0);
        let t = monotonic_now_ns();
        sleep_until(t + 100_000);
        assert!(monotonic_now_ns() >= t + 100_000);
    }
}
