//! Setpoints from other processes into the control cycle, at a bounded cost.
//!
//! # Overview
//!
//! The controller's real-time thread never touches the setpoint service: a port there would
//! connect to every publisher that comes and goes, on whichever thread calls it, with the
//! file-system work and the mappings that costs (iceoryx2 0.10 connects lazily). A non-RT
//! thread receives the setpoints instead and hands them over through two wait-free channels:
//!
//! * **targets** (goals, references, and anything that is not an operator's command) go into a
//!   [`TargetCell`], a seqlock holding the newest one: the cycle reads it once per poll and takes
//!   it when its version moved. Each publisher's targets are taken at most at
//!   `setpoint_rate_hz` ([`SetpointFeed`]): a faster publisher's newest target waits for its turn
//!   and replaces the one waiting before it (newest wins), and that is counted as a flood;
//! * **operator commands** (`Stop`, `Resume`, `Reset`) go into a ring in order and are never
//!   dropped on the way: what the ring cannot take now waits on the non-RT side and goes first
//!   next time. They are not rate-limited; a run of identical ones is one command.
//!
//! [`SetpointInlet`] is the cycle's end: [`SetpointInlet::take`] returns the operator commands
//! first, in order, then the new target if there is one. It allocates nothing, takes no lock and
//! makes no system call.
//!
//! # Why not the ring for everything
//!
//! The RT → non-RT rings drop the newest item when full, which is right for records and wrong
//! here: a flood of targets would fill the ring and the operator's stop behind it would be the
//! one dropped. A cell cannot fill; a ring that only operator commands use, with a non-RT side
//! that waits rather than drops, cannot lose one.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{fence, AtomicU64, Ordering};
use std::sync::Arc;

use rtdrive_ipc::{Setpoint, SetpointKind};
use rtdrive_rt::handoff::HandoffError;
use rtdrive_rt::{Consumer, Handoff, Producer};

/// Words of a [`Setpoint`] (144 bytes).
const WORDS: usize = core::mem::size_of::<Setpoint>() / 8;
const _: () = assert!(core::mem::size_of::<Setpoint>() == WORDS * 8);

/// Operator commands the ring holds before the non-RT side waits.
pub const OPERATOR_RING: usize = 1024;
/// Operator commands the non-RT side keeps waiting when the cycle takes none (its loop ended or
/// stalled); beyond that the oldest waiting one is dropped and counted.
pub const OPERATOR_BACKLOG: usize = 4096;
/// A publisher's lane is forgotten after this long without a setpoint, ns.
const LANE_IDLE_NS: u64 = 10_000_000_000;

/// Whether `sp` is an operator's command (never rate-limited, never dropped).
pub fn is_operator_command(sp: &Setpoint) -> bool {
    matches!(
        sp.setpoint_kind(),
        Ok(SetpointKind::Stop | SetpointKind::Resume | SetpointKind::Reset)
    )
}

/// The newest target, wait-free for its one writer and its readers (a seqlock).
#[derive(Debug)]
pub struct TargetCell {
    /// Even: stable; odd: a write is under way. 0: never written.
    version: AtomicU64,
    words: [AtomicU64; WORDS],
}

impl Default for TargetCell {
    fn default() -> Self {
        TargetCell {
            version: AtomicU64::new(0),
            words: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }
}

impl TargetCell {
    /// Stores `sp` (one writer). Wait-free, no allocation.
    pub fn store(&self, sp: &Setpoint) {
        // SAFETY: `Setpoint` is `repr(C)`, 144 bytes of u64/f64/u32 fields without padding
        // (asserted in rtdrive-ipc), so it is exactly 18 initialised u64 words.
        let words: [u64; WORDS] = unsafe { core::mem::transmute(*sp) };
        let v = self.version.load(Ordering::Relaxed);
        self.version.store(v.wrapping_add(1), Ordering::Relaxed);
        fence(Ordering::Release);
        for (cell, w) in self.words.iter().zip(words) {
            cell.store(w, Ordering::Relaxed);
        }
        self.version.store(v.wrapping_add(2), Ordering::Release);
    }

    /// The newest target and its version, if one was stored.
    pub fn load(&self) -> Option<(u64, Setpoint)> {
        loop {
            let v0 = self.version.load(Ordering::Acquire);
            if v0 == 0 {
                return None;
            }
            if v0 % 2 == 1 {
                core::hint::spin_loop();
                continue;
            }
            let words: [u64; WORDS] =
                std::array::from_fn(|i| self.words[i].load(Ordering::Relaxed));
            fence(Ordering::Acquire);
            if self.version.load(Ordering::Relaxed) == v0 {
                // SAFETY: every bit pattern of 18 u64 words is a valid `Setpoint` (see `store`).
                return Some((v0, unsafe {
                    core::mem::transmute::<[u64; WORDS], Setpoint>(words)
                }));
            }
        }
    }
}

/// The cycle's end of the setpoint channels. See the [module docs](self).
#[derive(Debug)]
pub struct SetpointInlet {
    operator: Consumer<Setpoint>,
    targets: Arc<TargetCell>,
    seen: u64,
}

impl SetpointInlet {
    /// The next setpoint for the cycle: the oldest operator command waiting, else the newest
    /// target if it is new since the last call. Wait-free, no allocation, no system call.
    pub fn take(&mut self) -> Option<Setpoint> {
        if let Some(sp) = self.operator.pop() {
            return Some(sp);
        }
        match self.targets.load() {
            Some((v, sp)) if v != self.seen => {
                self.seen = v;
                Some(sp)
            }
            _ => None,
        }
    }
}

/// What one publisher sent lately.
#[derive(Debug, Clone, Copy, Default)]
struct Lane {
    /// When its last target was taken (0: never).
    taken_ns: u64,
    /// Its newest target not taken yet.
    waiting: Option<Setpoint>,
    /// When it last sent anything.
    seen_ns: u64,
    /// In the current second: targets received, and those replaced by a newer one unseen.
    received: u64,
    superseded: u64,
    /// The publisher's pid as it gives it (for the log only).
    sender_pid: u32,
}

/// Counts of a [`SetpointFeed`] over its life.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FeedCounters {
    /// Setpoints received from the service.
    pub received: u64,
    /// Targets handed to the cycle.
    pub targets_taken: u64,
    /// Targets replaced by a newer one of the same publisher before their turn (a flood).
    pub targets_superseded: u64,
    /// Operator commands handed to the cycle.
    pub operator_commands: u64,
    /// Operator commands identical to the one before them, taken as that one.
    pub operator_repeats: u64,
    /// Operator commands dropped because the cycle took none for [`OPERATOR_BACKLOG`] of them
    /// (its loop had ended or stalled).
    pub operator_dropped: u64,
}

/// A publisher that sent faster than it is taken, over the last second (for the log).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Flood {
    /// The publisher port.
    pub publisher: u128,
    /// The pid it gives in its setpoints.
    pub sender_pid: u32,
    /// Targets it sent in that second.
    pub received: u64,
    /// Of those, replaced by a newer one before their turn.
    pub superseded: u64,
}

/// The non-RT end: takes setpoints with the publisher they came from, applies the per-publisher
/// rate to targets and hands everything to the cycle. See the [module docs](self).
#[derive(Debug)]
pub struct SetpointFeed {
    operator: Producer<Setpoint>,
    backlog: VecDeque<Setpoint>,
    last_operator: Option<Setpoint>,
    targets: Arc<TargetCell>,
    min_interval_ns: u64,
    lanes: HashMap<u128, Lane>,
    counters: FeedCounters,
}

/// The two ends of the setpoint channels, for targets taken at most at `rate_hz` per publisher.
pub fn setpoint_channel(rate_hz: f64) -> Result<(SetpointFeed, SetpointInlet), HandoffError> {
    let (tx, rx) = Handoff::new(OPERATOR_RING)?.split();
    let targets = Arc::new(TargetCell::default());
    let min_interval_ns = if rate_hz.is_finite() && rate_hz > 0.0 {
        (1e9 / rate_hz).round() as u64
    } else {
        0
    };
    Ok((
        SetpointFeed {
            operator: tx,
            backlog: VecDeque::new(),
            last_operator: None,
            targets: Arc::clone(&targets),
            min_interval_ns,
            lanes: HashMap::new(),
            counters: FeedCounters::default(),
        },
        SetpointInlet {
            operator: rx,
            targets,
            seen: 0,
        },
    ))
}

impl SetpointFeed {
    /// Takes `sp`, received at `now_ns` from `publisher`.
    pub fn offer(&mut self, sp: Setpoint, publisher: u128, now_ns: u64) {
        self.counters.received += 1;
        if is_operator_command(&sp) {
            self.operator_command(sp);
            return;
        }
        let lane = self.lanes.entry(publisher).or_default();
        lane.seen_ns = now_ns;
        lane.received += 1;
        lane.sender_pid = sp.sender_pid;
        if lane.taken_ns == 0 || now_ns.saturating_sub(lane.taken_ns) >= self.min_interval_ns {
            lane.taken_ns = now_ns;
            lane.waiting = None;
            self.counters.targets_taken += 1;
            self.targets.store(&sp);
        } else {
            if lane.waiting.replace(sp).is_some() {
                lane.superseded += 1;
                self.counters.targets_superseded += 1;
            }
        }
    }

    fn operator_command(&mut self, sp: Setpoint) {
        // A run of the same command is that command once (a stop repeated is one stop): what
        // bounds a flood of one kind without changing what the operator asked.
        let same = self.last_operator.is_some_and(|last| {
            last.kind == sp.kind && last.flags == sp.flags && last.pose == sp.pose
        });
        self.last_operator = Some(sp);
        if same && (!self.backlog.is_empty() || self.operator.free_slots() < OPERATOR_RING) {
            // The previous one has not been taken yet: this one adds nothing.
            self.counters.operator_repeats += 1;
            return;
        }
        self.backlog.push_back(sp);
        if self.backlog.len() > OPERATOR_BACKLOG {
            self.backlog.pop_front();
            self.counters.operator_dropped += 1;
        }
        self.push_backlog();
    }

    fn push_backlog(&mut self) {
        while self.operator.free_slots() > 0 {
            let Some(sp) = self.backlog.pop_front() else {
                break;
            };
            if self.operator.push(sp) {
                self.counters.operator_commands += 1;
            }
        }
    }

    /// Hands over what waited: operator commands the ring had no room for, and each
    /// publisher's waiting target once its turn came. Call it every round of the non-RT thread.
    pub fn flush(&mut self, now_ns: u64) {
        self.push_backlog();
        let interval = self.min_interval_ns;
        let mut newest: Option<(u64, Setpoint)> = None;
        let mut taken = 0;
        for lane in self.lanes.values_mut() {
            if lane.waiting.is_some() && now_ns.saturating_sub(lane.taken_ns) >= interval {
                let sp = lane.waiting.take().unwrap_or_default();
                lane.taken_ns = now_ns;
                taken += 1;
                // Of several publishers' waiting targets, the one sent last wins.
                if newest.is_none_or(|(t, _)| sp.t_sent_ns >= t) {
                    newest = Some((sp.t_sent_ns, sp));
                }
            }
        }
        if let Some((_, sp)) = newest {
            self.counters.targets_taken += 1;
            self.counters.targets_superseded += taken - 1;
            self.targets.store(&sp);
        }
        self.lanes
            .retain(|_, l| l.waiting.is_some() || now_ns.saturating_sub(l.seen_ns) < LANE_IDLE_NS);
    }

    /// The publishers that flooded since the last call (targets replaced before their turn),
    /// and starts a new period. Call it once a second, for the log.
    pub fn floods(&mut self) -> Vec<Flood> {
        let mut out = Vec::new();
        for (key, lane) in &mut self.lanes {
            if lane.superseded > 0 {
                out.push(Flood {
                    publisher: *key,
                    sender_pid: lane.sender_pid,
                    received: lane.received,
                    superseded: lane.superseded,
                });
            }
            lane.received = 0;
            lane.superseded = 0;
        }
        out.sort_by_key(|f| f.publisher);
        out
    }

    /// Counters over the feed's life.
    pub fn counters(&self) -> FeedCounters {
        self.counters
    }

    /// Operator commands waiting on this side for room in the ring.
    pub fn backlog(&self) -> usize {
        self.backlog.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn goal(x: f64, t: u64) -> Setpoint {
        Setpoint {
            kind: SetpointKind::Goal as u32,
            goal: [x, 0.0, 0.0],
            t_sent_ns: t,
            ..Default::default()
        }
    }

    fn op(kind: SetpointKind, seq: u64) -> Setpoint {
        Setpoint {
            kind: kind as u32,
            seq,
            ..Default::default()
        }
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn the_cell_hands_over_the_newest_target_once() {
        let cell = TargetCell::default();
        assert!(cell.load().is_none());
        let (mut feed, mut inlet) = setpoint_channel(100.0).unwrap();
        assert_eq!(inlet.take(), None);
        feed.offer(goal(1.0, 1), 7, 10 * MS);
        assert_eq!(inlet.take().map(|s| s.goal[0]), Some(1.0));
        assert_eq!(inlet.take(), None, "taken once");
        cell.store(&goal(2.5, 3));
        assert_eq!(cell.load().map(|(_, s)| s.goal[0]), Some(2.5));
    }

    #[test]
    fn a_flooding_publisher_is_taken_at_the_rate_newest_first_and_counted() {
        // 100 Hz: one target per 10 ms per publisher. A flood at 10 kHz for 100 ms.
        let (mut feed, mut inlet) = setpoint_channel(100.0).unwrap();
        let mut taken = Vec::new();
        for k in 0..1000u64 {
            let now = 10 * MS + k * 100_000;
            feed.offer(goal(k as f64, now), 1, now);
            if k % 10 == 9 {
                feed.flush(now);
                while let Some(sp) = inlet.take() {
                    taken.push(sp.goal[0]);
                }
            }
        }
        let c = feed.counters();
        assert_eq!(c.received, 1000);
        assert!(
            (10..=11).contains(&taken.len()),
            "at most the rate: {} taken",
            taken.len()
        );
        assert_eq!(c.targets_taken as usize, taken.len());
        assert!(c.targets_superseded > 950, "{c:?}");
        // Each one taken was the newest sent before its turn.
        assert!(taken.windows(2).all(|w| w[1] > w[0] + 8.0), "{taken:?}");
        let floods = feed.floods();
        assert_eq!(floods.len(), 1);
        assert_eq!(floods[0].publisher, 1);
        assert!(floods[0].superseded > 950);
        assert!(feed.floods().is_empty(), "a new period starts");
    }

    #[test]
    fn another_publishers_target_is_not_held_back_by_a_flood() {
        let (mut feed, mut inlet) = setpoint_channel(100.0).unwrap();
        feed.offer(goal(1.0, 1), 1, MS);
        assert!(inlet.take().is_some());
        // Publisher 1 floods; publisher 2 sends once in the middle: taken at once.
        for k in 0..50u64 {
            feed.offer(goal(100.0 + k as f64, MS + k), 1, MS + k * 10_000);
        }
        feed.offer(goal(-3.0, MS + 60), 2, MS + 600_000);
        assert_eq!(inlet.take().map(|s| s.goal[0]), Some(-3.0));
    }

    #[test]
    fn operator_commands_under_a_target_flood_are_never_dropped_and_keep_their_order() {
        let (mut feed, mut inlet) = setpoint_channel(100.0).unwrap();
        let kinds = [
            SetpointKind::Stop,
            SetpointKind::Reset,
            SetpointKind::Resume,
        ];
        let mut sent = Vec::new();
        for k in 0..3000u64 {
            let now = MS + k * 50_000;
            feed.offer(goal(k as f64, now), 9, now);
            if k % 100 == 0 {
                let sp = op(kinds[(k / 100) as usize % 3], k);
                sent.push(sp.seq);
                feed.offer(sp, 5, now);
            }
        }
        // The cycle took nothing yet: far more than the ring holds is waiting on the feed's side.
        let mut got = Vec::new();
        for _ in 0..10 {
            feed.flush(u64::MAX / 2);
            while let Some(sp) = inlet.take() {
                if is_operator_command(&sp) {
                    got.push(sp.seq);
                }
            }
        }
        assert_eq!(got, sent, "every operator command, in order");
        assert_eq!(feed.counters().operator_dropped, 0);
    }

    #[test]
    fn operator_commands_beyond_the_ring_wait_on_the_feed_side_not_dropped() {
        let (mut feed, mut inlet) = setpoint_channel(100.0).unwrap();
        let kinds = [SetpointKind::Stop, SetpointKind::Resume];
        for k in 0..(OPERATOR_RING as u64 + 500) {
            feed.offer(op(kinds[k as usize % 2], k), 1, MS);
        }
        assert_eq!(feed.backlog(), 500);
        let mut n = 0;
        while inlet.take().is_some() {
            n += 1;
        }
        assert_eq!(n, OPERATOR_RING);
        feed.flush(2 * MS);
        while inlet.take().is_some() {
            n += 1;
        }
        assert_eq!(n, OPERATOR_RING + 500);
        assert_eq!(feed.counters().operator_commands as usize, n);
    }

    #[test]
    fn a_repeated_operator_command_not_yet_taken_is_one_command() {
        let (mut feed, mut inlet) = setpoint_channel(100.0).unwrap();
        for k in 0..10_000 {
            feed.offer(op(SetpointKind::Stop, k), 1, MS);
        }
        assert_eq!(inlet.take().map(|s| s.seq), Some(0));
        assert_eq!(inlet.take(), None);
        assert_eq!(feed.counters().operator_repeats, 9_999);
        // Taken, the next stop is a command again.
        feed.offer(op(SetpointKind::Stop, 10_000), 1, MS);
        assert_eq!(inlet.take().map(|s| s.seq), Some(10_000));
    }
}
