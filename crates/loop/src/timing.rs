//! The loop's time: the period in both units, the controller's release timing, the plant's
//! listen guard, and where the real-time grid starts.
//!
//! Each of these is written once here; the daemons, the bench's socket loops and the service
//! file's defaults all take them from this module, so a rounding rule cannot differ between
//! two processes that must agree on the same grid.

/// One period of the loop, in both units the loop needs.
///
/// `s` is what a simulator integrates over and must be exactly the offline simulator's
/// `Setup::period()` (`1 / rate_hz`), or a lockstep run would not reproduce `rtdrive sim` bit
/// for bit; `ns` (`round(1e9 / rate_hz)`) spaces the real-time grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Period {
    /// Nanoseconds between ticks of the real-time grid.
    pub ns: u64,
    /// Seconds of simulated time per period.
    pub s: f64,
}

impl Period {
    /// The period of a loop running at `rate_hz`.
    pub fn from_rate(rate_hz: f64) -> Self {
        Period {
            ns: period_ns(rate_hz),
            s: 1.0 / rate_hz,
        }
    }
}

/// `round(1e9 / rate_hz)`: the real-time grid's spacing.
pub fn period_ns(rate_hz: f64) -> u64 {
    (1e9 / rate_hz).round() as u64
}

/// What releases the controller's cycle in the realtime clock (`[controller] release`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReleaseMode {
    /// The state itself: the cycle blocks on the state event and runs as soon as a fresh state
    /// arrives (stale path when none has arrived by the plant's tick + `max_state_age`).
    /// The end-to-end delay is the wake-up, not a fixed offset.
    #[default]
    OnState,
    /// The controller's own timer, `release_offset` after each plant tick; the newest state is
    /// read without blocking.
    Offset,
}

impl ReleaseMode {
    /// `on_state` / `offset`.
    pub fn as_str(self) -> &'static str {
        match self {
            ReleaseMode::OnState => "on_state",
            ReleaseMode::Offset => "offset",
        }
    }
}

/// The controller's timing at one rate (from the service file's `[controller]` table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct LoopTiming {
    /// The grid's period.
    pub period_ns: u64,
    /// Offset-released controller: release this long after each plant tick.
    pub release_offset_ns: u64,
    /// A state older than this is stale.
    pub max_state_age_ns: u64,
    /// A cycle that ends later than this after its release is a miss.
    pub deadline_ns: u64,
    /// State-released controller: how long before each expected plant tick it stops
    /// blocking and starts polling for the state (see [`state_poll_ns`](Self::state_poll_ns)).
    pub state_poll_lead_ns: u64,
    /// State-released controller: how long after each expected plant tick it keeps polling
    /// for the state before it blocks on the state event again; 0: it only blocks.
    pub state_poll_ns: u64,
}

impl LoopTiming {
    /// The defaults at `rate_hz`: release a quarter period after the tick, states stale after
    /// two periods, a deadline of one period, no poll window (block only; the service file's
    /// defaults add one: [`with_state_poll`](Self::with_state_poll)). `None` takes the default
    /// for that field.
    pub fn at_rate(
        rate_hz: f64,
        release_offset_ns: Option<u64>,
        max_state_age_ns: Option<u64>,
        deadline_ns: Option<u64>,
    ) -> Self {
        let period_ns = period_ns(rate_hz);
        LoopTiming {
            period_ns,
            release_offset_ns: release_offset_ns.unwrap_or(period_ns / 4),
            max_state_age_ns: max_state_age_ns.unwrap_or(2 * period_ns),
            deadline_ns: deadline_ns.unwrap_or(period_ns),
            state_poll_lead_ns: 0,
            state_poll_ns: 0,
        }
    }

    /// The same timing with a state poll window from `lead_ns` before each expected plant tick
    /// to `window_ns` after it (`window_ns` 0: none).
    pub fn with_state_poll(mut self, lead_ns: u64, window_ns: u64) -> Self {
        self.state_poll_lead_ns = if window_ns == 0 { 0 } else { lead_ns };
        self.state_poll_ns = window_ns;
        self
    }
}

/// The default state poll window at `period_ns`: from `min(40 µs, period / 10)` before the
/// expected tick to `min(100 µs, period / 4)` after it. The lead covers the controller's own
/// timer wake-up tail (p99 ≈ 40 µs at 1 kHz on the reference VM), so the window is open before
/// the state comes. Why a window at all and why these bounds: `docs/runtime.md`, "Poll windows".
pub fn default_state_poll(period_ns: u64) -> (u64, u64) {
    ((period_ns / 10).min(40_000), (period_ns / 4).min(100_000))
}

/// The default command poll window of the plant at `period_ns`: `min(50 µs, period / 4)` after
/// each state's publish.
pub fn default_command_poll(period_ns: u64) -> u64 {
    (period_ns / 4).min(50_000)
}

/// Timing of the plant's real-time listen window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RealtimeTiming {
    /// The listen window closes this long before each tick (the ticker sleeps the rest).
    pub guard_ns: u64,
    /// After publishing a state, poll for the command answering it this long before blocking
    /// on the command event; 0: block only.
    pub command_poll_ns: u64,
}

impl RealtimeTiming {
    /// Upper bound of the default guard.
    pub const MAX_GUARD_NS: u64 = 50_000;

    /// The default for `period_ns`: guard `min(50 µs, period / 10)`.
    ///
    /// The guard is meant to cover `wait_until`'s lateness after its deadline (timer expiry and
    /// wake-up of the loop thread) plus the drain after it, so that the tick is released by the
    /// ticker's `clock_nanosleep`. On the reference VM (2 vCPU, no PREEMPT_RT) that lateness is
    /// 13–15 µs at p50, 26–50 µs at p99, ≈ 100 µs at worst (`plant-daemon/tests/wait_precision.rs`):
    /// the 50 µs guard at 1 kHz and the 20 µs guard at 5 kHz let the ticker release 99.5 % and
    /// 96 % of the ticks. At 10 kHz the 10 µs guard is below even the median lateness: nearly
    /// every window ends a few µs after the tick is due (`listen_overruns` ≈ ticks) and the
    /// tick goes out straight after the wait returns (plant wake lateness p50 5 µs, p99 19 µs).
    /// That measured better than a 20 µs guard (`period / 5`), which pays two timer wake-ups per
    /// period (three 5 s runs each: loop utilisation 0.49 instead of 0.33, 1.7–2.6 % instead
    /// of 0.5–0.7 % missing commands, 186–392 instead of 36–109 skipped ticks).
    ///
    /// A window that ends after the tick only delays that tick by the excess. Commands
    /// arriving inside the guard are drained right after the tick and judged by their
    /// `t_publish_ns`, so the guard costs no command, only the arrival timestamp of one that
    /// answers within it (a controller released a quarter period after the tick answers well
    /// before).
    pub fn for_period(period_ns: u64) -> Self {
        RealtimeTiming {
            guard_ns: (period_ns / 10).min(Self::MAX_GUARD_NS),
            command_poll_ns: 0,
        }
    }

    /// The same timing with a command poll window of `window_ns` after each publish.
    pub fn with_command_poll(mut self, window_ns: u64) -> Self {
        self.command_poll_ns = window_ns;
        self
    }
}

/// The plant tick a state published at `t_pub_ns` answers: the grid point at or before it (the
/// plant publishes a tick's state after the tick, well within the period).
pub fn tick_of(t_pub_ns: u64, period_ns: u64) -> u64 {
    t_pub_ns / period_ns * period_ns
}

/// The first grid point `k · period_ns` at least two periods after `now_ns`.
pub fn grid_start(now_ns: u64, period_ns: u64) -> u64 {
    now_ns
        .saturating_add(2 * period_ns)
        .div_ceil(period_ns)
        .saturating_mul(period_ns)
}

/// The first controller release of an offset-released controller started at `now_ns`: the
/// next grid point after `now_ns`, plus the release offset.
pub fn first_release(now_ns: u64, timing: &LoopTiming) -> u64 {
    let p = timing.period_ns;
    (now_ns / p + 1) * p + timing.release_offset_ns
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_start_is_on_the_grid_two_periods_ahead() {
        let p = 1_000_000;
        for now in [0, 1, 999_999, 1_000_000, 5_432_100] {
            let g = grid_start(now, p);
            assert_eq!(g % p, 0);
            assert!(g >= now + 2 * p && g < now + 3 * p, "now {now} → {g}");
        }
    }

    #[test]
    fn guard_is_small() {
        assert_eq!(RealtimeTiming::for_period(1_000_000).guard_ns, 50_000);
        assert_eq!(RealtimeTiming::for_period(200_000).guard_ns, 20_000);
        assert_eq!(RealtimeTiming::for_period(100_000).guard_ns, 10_000);
    }

    #[test]
    fn period_rounds_to_the_nearest_ns() {
        assert_eq!(Period::from_rate(1000.0).ns, 1_000_000);
        assert_eq!(Period::from_rate(3000.0).ns, 333_333);
        assert_eq!(Period::from_rate(7.0).ns, 142_857_143);
        assert_eq!(Period::from_rate(7.0).s, 1.0 / 7.0);
    }

    #[test]
    fn default_timing_is_quarter_offset_two_period_age_one_period_deadline() {
        let t = LoopTiming::at_rate(1000.0, None, None, None);
        assert_eq!(
            t,
            LoopTiming {
                period_ns: 1_000_000,
                release_offset_ns: 250_000,
                max_state_age_ns: 2_000_000,
                deadline_ns: 1_000_000,
                state_poll_lead_ns: 0,
                state_poll_ns: 0,
            }
        );
        assert_eq!(default_state_poll(1_000_000), (40_000, 100_000));
        assert_eq!(default_state_poll(200_000), (20_000, 50_000));
        assert_eq!(default_state_poll(100_000), (10_000, 25_000));
        assert_eq!(default_command_poll(1_000_000), 50_000);
        assert_eq!(default_command_poll(100_000), 25_000);
        assert_eq!(t.with_state_poll(5, 0).state_poll_lead_ns, 0);
        assert_eq!(first_release(2_500_000, &t), 3_250_000);
    }
}
